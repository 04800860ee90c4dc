"""``o2diag sweep``: the NARX configuration search of thesis Table 4.8."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from o2diag._files import write_json, write_text
from o2diag.exceptions import ParameterError as O2DiagErrorAlias
from o2diag.jobs.training import MODEL28_INPUTS, training_data

__all__ = ["load_grid", "sweep_models"]

def load_grid(spec: str) -> list[Any]:
    """``"thesis"`` (Table 4.8), some of its rows (``"thesis:14,28"``), or a TOML file of
    ``[[config]]`` tables with ``number``, ``delay``, ``hidden`` (list), ``trainer`` and
    optionally ``learning_rate``.

    Parameters
    ----------
    spec : str
        The preset name or the file.
    """
    import tomllib

    from o2diag.narx.sweep import THESIS_GRID, SweepConfig

    if spec == "thesis":
        return list(THESIS_GRID)
    if spec.startswith("thesis:"):
        try:
            numbers = [int(v) for v in spec.split(":", 1)[1].split(",") if v.strip()]
        except ValueError:
            raise O2DiagErrorAlias(f"grid {spec!r} must read like thesis:14,28") from None
        rows = {c.number: c for c in THESIS_GRID}
        unknown = sorted(set(numbers) - set(rows))
        if unknown or not numbers:
            raise O2DiagErrorAlias(f"grid {spec!r}: Table 4.8 has no row(s) {unknown}; rows "
                                   f"are {min(rows)}–{max(rows)}")
        return [rows[n] for n in numbers]
    try:
        data = tomllib.loads(Path(spec).read_text(encoding="utf-8"))
    except OSError as exc:
        raise O2DiagErrorAlias(f"{spec}: cannot read the grid ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise O2DiagErrorAlias(f"{spec}: not valid TOML ({exc})") from None
    configs = []
    for i, entry in enumerate(data.get("config", []), start=1):
        try:
            configs.append(SweepConfig(int(entry.get("number", i)), int(entry["delay"]),
                                       tuple(int(h) for h in entry["hidden"]),
                                       float(entry.get("learning_rate", 0.01)),
                                       str(entry["trainer"])))
        except (KeyError, TypeError, ValueError) as exc:
            raise O2DiagErrorAlias(f"{spec}: [[config]] {i} needs delay, hidden and trainer "
                                   f"({exc})") from None
    if not configs:
        raise O2DiagErrorAlias(f"{spec}: no [[config]] table")
    return configs


def sweep_models(files: Sequence[str | Path], grid: str = "thesis", channel_map: Any = None,
                 raster: float = 0.1, inputs: Sequence[str] | None = None,
                 output: str = "lambda_sensor", epochs: int = 200, workers: int | None = None,
                 scheduler: str | None = None, workdir: Path | None = None,
                 progress: Any = None) -> dict[str, Any]:
    """Run the NARX configuration search on measurements (thesis Table 4.8).

    Parameters
    ----------
    files : sequence of path-like
        Training measurements.
    grid : str
        ``"thesis"`` or a TOML grid file (:func:`load_grid`).
    channel_map : ChannelMap or path-like, optional
        See :func:`o2diag.io.load_measurement`.
    raster : float
        Model raster T_s. [s]
    inputs : sequence of str, optional
        Input channels; default the thesis's, those logged.
    output : str
        Modelled channel.
    epochs : int
        Epoch cap for every trainer.
    workers : int, optional
        Local dask cluster size.
    scheduler : str, optional
        Address of an existing dask scheduler.
    workdir : Path, optional
        Folder for ``sweep.json`` and ``sweep.csv``.
    progress : callable, optional
        Wraps the iteration over finished rows.
    """
    from dataclasses import asdict

    from o2diag.jobs.reading import load_trips
    from o2diag.narx.sweep import run_sweep, sweep_csv

    configs = load_grid(grid)
    # the trips of every file, with the map's derived channels (the [engine] air charge)
    recs = [r[0] for f in files for _, r in load_trips(f, channel_map, (raster,))]
    wanted = list(inputs) if inputs else list(MODEL28_INPUTS)
    present = [c for c in wanted if all(c in r.channels for r in recs)]
    if not present:
        raise O2DiagErrorAlias(f"none of the inputs {wanted} is in the files")
    longest = max(c.delay for c in configs)
    us, ys, _ = training_data(recs, present, output, max(3.0, 3 * longest * raster))
    rows = run_sweep(us, ys, configs, epochs=epochs, workers=workers, scheduler=scheduler,
                     progress=progress)
    result = {"kind": "sweep", "version": 1,
              "files": [Path(f).name for f in files], "inputs": present, "epochs": epochs,
              "rows": [asdict(r) for r in rows]}
    if workdir is not None:
        write_json(workdir / "sweep.json", result)
        write_text(workdir / "sweep.csv", sweep_csv(rows))
    return result
