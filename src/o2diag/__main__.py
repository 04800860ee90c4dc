"""``python -m o2diag``: the command line (:mod:`o2diag.cli`)."""

from o2diag.cli import main

if __name__ == "__main__":
    main()
