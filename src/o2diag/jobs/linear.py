"""``o2diag linear``: the thesis's linear-model tables (4.2–4.7) on the user's logs."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from o2diag._files import write_json

__all__ = ["linear_tables"]

def linear_tables(files: Sequence[str | Path], channel_map: Any = None,
                  raster: float | None = 0.1, input_sets: Sequence[Sequence[str]] | None = None,
                  by: str | None = "engine_speed", output: str = "lambda_sensor",
                  plots: Path | None = None, workdir: Path | None = None,
                  workers: int | None = None) -> dict[str, Any]:
    """The thesis's linear tables (4.2–4.7) for measurements, with Figs 4.8–4.14.

    Parameters
    ----------
    files : sequence of path-like
        Mapping data (several files count as several experiments).
    channel_map : ChannelMap or path-like, optional
        See :func:`o2diag.io.load_measurement`.
    raster : float, optional
        Model raster T_s [s] (default 0.1 s, DESIGN.md §2.1).
    input_sets : sequence of sequences of str, optional
        Input combinations; default those of :data:`o2diag.ident.tables.DEFAULT_INPUT_SETS`.
    by : str or None
        Operating-point channel for the ranges.
    output : str
        Modelled channel.
    plots : Path, optional
        Folder for the figures.
    workdir : Path, optional
        Folder for ``linear.json`` and ``linear.csv``.
    workers : int, optional
        Local worker processes, one input set and range per task (None: in this process);
        the tables do not depend on it.
    """
    from o2diag.ident.tables import linear_fit_table
    from o2diag.jobs.reading import load_trips

    # the trips of every file, with the map's derived channels (the [engine] air charge)
    recs = [r[0] for f in files for _, r in load_trips(f, channel_map, (raster,))]
    table = linear_fit_table(recs, input_sets, output=output, by=by, workers=workers)
    if plots is not None:
        from o2diag.report.figures import plot_best_fit, plot_structure_search

        for k, (inputs, search) in enumerate(table.searches.items(), start=1):
            plot_structure_search(search, plots / f"linear_arx_structure_{k}.png",
                                  f"ARX on {', '.join(inputs)}")
        for k, (inputs, (time, y, sims)) in enumerate(table.validation.items(), start=1):
            plot_best_fit(time, y, sims, plots / f"linear_best_fit_{k}.png",
                          f"{output} from {', '.join(inputs)}")
    result = {"kind": "linear", "version": 1, **table.to_dict()}
    result["files"] = [Path(f).name for f in files]
    if workdir is not None:
        write_json(workdir / "linear.json", result)
        table.write_csv(workdir / "linear.csv")
    return result
