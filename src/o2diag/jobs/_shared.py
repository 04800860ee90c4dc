"""What the monitor's jobs share: the channel map a command uses, the calibrated model, the
analysis of logs (one task per file, serially or on dask.distributed), trips."""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

from o2diag._parallel import map_tasks
from o2diag.exceptions import FileFormatError, O2DiagError, ParameterError
from o2diag.io.channelmap import (
    ChannelMap,
    as_channel_map,
    stored_channel_map,
)
from o2diag.jobs.reading import analyse_file
from o2diag.monitor.analysis import TripAnalysis
from o2diag.monitor.calibration import Calibration
from o2diag.monitor.config import MonitorConfig
from o2diag.prep.trips import TripRule

__all__ = ["load_calibrated", "resolve_channel_map"]

Progress = Callable[[Iterable[Any]], Iterable[Any]]


_log = logging.getLogger(__name__)


def _analyse_file_task(path: str, model: Any, meta: dict[str, Any], config: MonitorConfig,
                       channel_map: Any, trips: TripRule | None, skip: bool = False
                       ) -> list[TripAnalysis] | str:
    try:
        analyses = analyse_file(path, model, meta, config, channel_map, trips=trips)
    except O2DiagError as exc:  # a file that cannot be read or analysed, said in one line
        if not skip:
            raise
        return " ".join(str(exc).split())
    for a in analyses:
        _log.info("%s: %d fuel cut-off edges (%d evaluable), %d steady and %d event windows",
                  a.name, len(a.transitions), sum(t.evaluable for t in a.transitions),
                  len(a.steady), len(a.events))
    return analyses


def _analyse_files(files: Sequence[str | Path], model: Any, meta: dict[str, Any],
                   config: MonitorConfig, channel_map: Any, workers: int | None,
                   scheduler: str | None, progress: Progress | None,
                   trips: TripRule | None = None,
                   cache: dict[Any, list[TripAnalysis]] | None = None
                   ) -> list[list[TripAnalysis]]:
    """The trips of each file, in the files' order (absolute paths: dask workers may run in
    another folder). ``cache``, where given, belongs to this model: it holds analyses by file
    (and its state), configuration, map and trip rule; those are reused, the others made and
    added (a caller that diagnoses and then evaluates the same files analyses them once)."""
    paths = [str(Path(f).resolve()) for f in files]
    if cache is None:
        return map_tasks(_analyse_file_task, paths, (model, meta, config, channel_map, trips),
                         workers, scheduler, progress)
    keys = [_cache_key(p, meta, config, channel_map, trips) for p in paths]
    todo = [p for p, k in zip(paths, keys, strict=True) if k not in cache]
    done = map_tasks(_analyse_file_task, todo, (model, meta, config, channel_map, trips),
                     workers, scheduler, progress) if todo else []
    fresh = dict(zip(todo, done, strict=True))
    for p, k in zip(paths, keys, strict=True):
        if p in fresh:
            cache[k] = fresh[p]
    return [cache[k] for k in keys]


def _cache_key(path: str, meta: dict[str, Any], config: MonitorConfig, channel_map: Any,
               trips: TripRule | None) -> tuple[Any, ...]:
    """What an analysis depends on besides the model: the file (and its state), the model's
    inputs, output, raster and ranges, the configuration, the map and the trip rule."""
    import json

    stat = Path(path).stat()
    model_key = json.dumps({k: meta.get(k) for k in ("inputs", "output", "raster",
                                                     "training_ranges")},
                           sort_keys=True, default=str)
    return (path, stat.st_mtime_ns, stat.st_size, model_key, repr(config),
            repr(channel_map), repr(trips))


def _analyse_files_skipping(files: Sequence[str | Path], model: Any, meta: dict[str, Any],
                            config: MonitorConfig, channel_map: Any, workers: int | None,
                            scheduler: str | None, progress: Progress | None,
                            trips: TripRule | None = None
                            ) -> list[list[TripAnalysis] | str]:
    """As :func:`_analyse_files`, but a file that cannot be read or analysed gives its
    one-line error message in its place instead of stopping the others."""
    return map_tasks(_analyse_file_task, [str(Path(f).resolve()) for f in files],
                     (model, meta, config, channel_map, trips, True), workers, scheduler,
                     progress)


def resolve_channel_map(meta: dict[str, Any], channel_map: Any, model_path: str | Path
                        ) -> tuple[ChannelMap | None, str]:
    """The channel map a command uses: ``--channels`` where given (it overrides the model's,
    and says so), else the one stored in the model file, else none.

    Parameters
    ----------
    meta : dict
        The model file's metadata.
    channel_map : ChannelMap, path-like or None
        What the user gave.
    model_path : path-like
        The model file, for messages.

    Returns
    -------
    ChannelMap or None
        The map.
    str
        Where it came from, one line for results and logs.
    """
    stored = stored_channel_map(meta.get("channel_map"), Path(model_path).name)
    given = as_channel_map(channel_map)
    if given is not None:
        if stored is not None:
            note = (f"--channels {given.name} overrides the channel map stored in "
                    f"{Path(model_path).name} ({stored.name.split(' (')[0]})")
            _log.warning(note)
            return given, note
        return given, f"--channels {given.name}"
    if stored is not None:
        return stored, f"the channel map stored in {Path(model_path).name}"
    return None, "no channel map (files with o2diag's channel names)"


def _flatten(per_file: list[list[TripAnalysis]]) -> list[TripAnalysis]:
    return [a for trips in per_file for a in trips]


def _cut_off_notes(analyses: Sequence[TripAnalysis]) -> list[str]:
    """One line per file whose log shows no fuel cut-off at all."""
    files = sorted({a.file or a.name for a in analyses if a.fuel_cut_source is None})
    return [f"{f}: no fuel cut-off can be read (no cut-off flag, injection time, fuel mass "
            "or flow, or λ target is mapped): the transitions rule cannot time this log's "
            "answers" for f in files]


def load_calibrated(model_path: str | Path) -> tuple[Any, dict[str, Any], Calibration]:
    """A model file with its monitor calibration.

    Parameters
    ----------
    model_path : path-like
        A model written by ``o2diag calibrate``.
    """
    from o2diag.narx import load

    model, meta = load(model_path)
    if not meta.get("monitor"):
        raise ParameterError(f"{model_path}: the model has no monitor calibration; run "
                             "o2diag calibrate MODEL.o2m HEALTHY... first")
    try:
        cal = Calibration.from_dict(meta["monitor"])
    except ParameterError as exc:
        raise FileFormatError(f"{model_path}: {exc}") from None
    return model, meta, cal
