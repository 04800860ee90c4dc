"""Documentation checked by tests (python-control's habit): doctests run, every public
function's parameters are documented, and none swallows unknown keywords."""

import doctest
import importlib
import inspect
import pkgutil
import re

import pytest

import o2diag

MODULES = sorted(m.name for m in pkgutil.walk_packages(o2diag.__path__, "o2diag."))


def _public_callables():
    for name in MODULES:
        module = importlib.import_module(name)
        for attr in getattr(module, "__all__", []):
            obj = getattr(module, attr)
            if inspect.isfunction(obj) and obj.__module__ == name:
                yield f"{name}.{attr}", obj
            elif inspect.isclass(obj) and obj.__module__ == name:
                for meth_name, meth in vars(obj).items():
                    if inspect.isfunction(meth) and not meth_name.startswith("_"):
                        yield f"{name}.{attr}.{meth_name}", meth


@pytest.mark.parametrize("name", MODULES)
def test_doctests(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0


def _documented(doc: str) -> set[str]:
    """Names on numpydoc parameter lines: ``name : type`` or ``a, b : type``."""
    names = set()
    for line in doc.splitlines():
        head, sep, _ = line.strip().partition(" : ")
        if sep and re.fullmatch(r"[\w, ]+", head):
            names.update(n.strip() for n in head.split(","))
    return names


def test_every_parameter_is_documented():
    missing = []
    for qualname, func in _public_callables():
        documented = _documented(inspect.getdoc(func) or "")
        for p in inspect.signature(func).parameters.values():
            if p.name not in ("self", "cls") and p.name not in documented:
                missing.append(f"{qualname}({p.name})")
    assert not missing, "undocumented parameters: " + ", ".join(missing)


def test_no_keyword_swallowing():
    # set_params(**params) is scikit-learn's protocol; it refuses unknown names itself
    def swallows(f):
        return any(p.kind is p.VAR_KEYWORD for p in inspect.signature(f).parameters.values())

    swallowing = [q for q, f in _public_callables()
                  if not q.endswith(".set_params") and swallows(f)]
    assert not swallowing


def test_import_is_light():
    import subprocess
    import sys

    code = ("import sys, o2diag, o2diag.recording, o2diag.conventions;"
            "print(sorted(m for m in ('asammdf', 'numba', 'matplotlib', 'pyarrow', 'typer')"
            " if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
    assert out.stderr == ""


def test_the_report_reads_results_and_imports_no_job():
    """Data flows one way: the report assembles what the jobs wrote; of the jobs, only
    ``jobs.report`` imports the report's assembly (figures for ``--plots`` are drawing)."""
    import ast
    from pathlib import Path

    src = Path(o2diag.__file__).parent

    def imports(path):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        return {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}

    for path in (src / "report").glob("*.py"):
        assert not {m for m in imports(path) if m.startswith("o2diag.jobs")}, path
    for path in (src / "jobs").glob("*.py"):
        if path.name != "report.py":
            assert "o2diag.report.html" not in imports(path), path


def test_the_user_guide_tables_every_canonical_channel():
    """The guide's channel table names every canonical channel with its unit."""
    from pathlib import Path

    from o2diag.conventions import CANONICAL_CHANNELS

    guide = (Path(__file__).resolve().parents[1] / "docs" / "user_guide.md").read_text(
        encoding="utf-8")
    table = guide[guide.index("| channel | unit | what it enables |"):]
    table = table[:table.index("\n\n")]
    rows = {}
    for line in table.splitlines()[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        for name in re.findall(r"`(\w+)`", cells[0]):
            rows[name] = cells[1]
    for spec in CANONICAL_CHANNELS:
        assert spec.name in rows, spec.name
        unit = {"-": "-", "degC": "degC"}.get(spec.unit, spec.unit)
        assert unit in rows[spec.name] or spec.kind == "flag", (spec.name, rows[spec.name])


def test_the_sensors_nominal_time_constant_is_written_once():
    """τ_nom 0.075 s is o2diag.conventions.TAU_NOMINAL, the profile's default; the monitor,
    the jobs and the CLI name it instead of writing the number."""
    from pathlib import Path

    src = Path(o2diag.__file__).parent
    hits = []
    for path in [*(src / "monitor").glob("*.py"), *(src / "jobs").glob("*.py"), src / "cli.py"]:
        if path.name == "config.py":  # the configuration module documents its defaults
            continue
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            code = line.split("#", 1)[0]
            if re.search(r"(?<![\d.])0\.075(?!\d)", code):
                hits.append(f"{path.name}:{n}")
    assert not hits, hits
