"""o2diag: model-based diagnosis of wideband exhaust oxygen sensors (UEGO).

The package reads like the pipeline of DESIGN.md: ``sim`` (a simulator of the engine, the
closed-loop λ controller and the sensor with its six OBD fault patterns), ``io`` (measurement
files), and later stages. Shared basics: :mod:`o2diag.conventions` (canonical channels, units,
array convention), :mod:`o2diag.exceptions`, :mod:`o2diag.recording` (the in-memory type every
stage passes on).

``import o2diag`` is fast and silent: heavy modules (asammdf, numba kernels) load on first use.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("o2diag")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
