"""The ``o2diag`` command line: composes the stages, holds no numerics.

Every command takes ``--json`` (machine-readable output on stdout). Any o2diag error, bad
option or unreadable file ends in one line on stderr and exit code 2 (DESIGN.md §4).
"""

from __future__ import annotations

import json
import os
import re
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer

from o2diag.conventions import TAU_NOMINAL
from o2diag.exceptions import O2DiagError, ParameterError

app = typer.Typer(
    name="o2diag",
    help="Model-based diagnosis of wideband exhaust oxygen sensors (UEGO) for OBD.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # help texts keep their units in brackets ("[s]", "[hPa]")
)

# typer ≥ 0.20 vendors its own click; find the usage-error base class either way
_USAGE_ERROR: type[Exception] = next(c for c in typer.BadParameter.__mro__
                                     if c.__name__ == "UsageError")
_ANSI = re.compile(r"\x1b\[[0-9;]*m")

JsonOpt = Annotated[bool, typer.Option("--json", help="Machine-readable JSON on stdout.")]
WorkersOpt = Annotated[int | None, typer.Option(help="Local worker processes (default: one "
                                                     "per core; 1: in this process).")]
T = TypeVar("T")


def _emit_json(payload: Any) -> None:
    sys.stdout.write(json.dumps(payload, indent=2, sort_keys=True, allow_nan=False) + "\n")


def _check_output(path: Path, suffixes: tuple[str, ...] | None = None,
                  what: str = "output") -> None:
    """Fail before any work when ``path`` cannot be written; create its folder.

    ``suffixes``: the endings the file may have (default: a recording's formats)."""
    if suffixes is None:
        from o2diag.io import format_of

        format_of(path)
    elif path.suffix.lower() not in suffixes:
        raise ParameterError(f"{path}: {what} ends in {' or '.join(suffixes)}")
    if path.is_dir():
        raise ParameterError(f"{path}: is a folder, expected a file name")
    parent = path.parent if str(path.parent) else Path(".")
    _make_folders(parent)
    if not os.access(parent, os.W_OK):
        raise ParameterError(f"{path}: cannot write, folder {parent} is not writable")


def _make_folders(*folders: Path | None) -> None:
    """Create the output folders that were given."""
    for folder in folders:
        if folder is None:
            continue
        if folder.exists() and not folder.is_dir():
            raise ParameterError(f"{folder}: is a file, expected a folder")
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ParameterError(f"{folder}: cannot create the folder ({exc.strerror})"
                                 ) from None


_STATE = {"quiet": False}


def _version(value: bool) -> None:
    if value:
        from o2diag import __version__

        typer.echo(f"o2diag {__version__}")
        raise typer.Exit(0)


@app.callback()
def _options(
    verbose: Annotated[int, typer.Option("-v", "--verbose", count=True,
                                         help="Log the stages' steps (-vv: debug).")] = 0,
    quiet: Annotated[bool, typer.Option("-q", "--quiet", help="Errors only: no progress "
                                                              "bars, no notes.")] = False,
    version: Annotated[bool, typer.Option("--version", is_eager=True, callback=_version,
                                          help="Print the version and exit.")] = False,
    allow_truncated: Annotated[bool, typer.Option(
        "--allow-truncated", help="Read text logs cut off mid-row up to their last whole row "
                                  "(refused otherwise).")] = False,
) -> None:
    """Model-based diagnosis of wideband exhaust oxygen sensors (UEGO) for OBD."""
    import logging


    level = (logging.ERROR if quiet else logging.DEBUG if verbose >= 2
             else logging.INFO if verbose == 1 else logging.WARNING)
    logging.basicConfig(level=level, format="o2diag: %(levelname)s: %(message)s",
                        stream=sys.stderr, force=True)
    logging.getLogger("o2diag").setLevel(level)
    for noisy in ("distributed", "asammdf", "matplotlib", "numba", "numexpr"):
        logging.getLogger(noisy).setLevel(max(level, logging.WARNING))
    # dask sets its own loggers when it is imported (later, on --workers): say so in its config
    os.environ.setdefault("DASK_LOGGING__DISTRIBUTED",
                          "debug" if verbose >= 2 else "error" if quiet else "warning")
    _STATE["quiet"] = quiet
    if allow_truncated:  # the readers (and dask workers started later) see it
        from o2diag.io.raw import ALLOW_TRUNCATED_ENV

        os.environ[ALLOW_TRUNCATED_ENV] = "1"


def _progress(items: Sequence[T], label: str, quiet: bool) -> Iterable[T]:
    """Iterate with a rich progress bar on a terminal; silent otherwise, with --json or with
    --quiet."""
    if quiet or _STATE["quiet"] or not sys.stderr.isatty():
        yield from items
        return
    from rich.progress import Progress

    with Progress(transient=True) as bar:
        task = bar.add_task(label, total=len(items))
        for item in items:
            yield item
            bar.advance(task)


def _status(label: str, quiet: bool) -> Any:
    """A rich spinner for one long step on a terminal; nothing otherwise."""
    import contextlib

    if quiet or _STATE["quiet"] or not sys.stderr.isatty():
        return contextlib.nullcontext()
    from rich.console import Console

    return Console(stderr=True).status(label)


def _int_option(text: str, name: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise ParameterError(f"{name} {text!r} must be a whole number or 'auto'") from None


def _parse_aged(text: str | None) -> tuple[float, float]:
    if text is None:
        return 1.0, 0.0
    k, sep, delay = text.partition(":")
    try:
        return float(k), float(delay) if sep else 0.0
    except ValueError:
        raise ParameterError(f"--aged {text!r} must read FACTOR[:DELAY], e.g. 1.4:0.03") from None


ActiveTestOpt = Annotated[str | None, typer.Option(
    help="The ECU runs an active A/F test once per trip: AMPLITUDE[:PERIOD[:SWITCHES[:AFTER]]], "
         "the λ set point stepped to 1 ± AMPLITUDE, reversed SWITCHES times every half PERIOD "
         "s, from AFTER s on, warm, at 1000–4000 rpm and 10–50 % load (default 0.03:1.6:10:60 "
         "for 0.03).")]


@app.command()
def simulate(
    output: Annotated[Path, typer.Option("-o", "--output",
                                         help="File to write: .mf4, .csv or .parquet.")],
    cycle: Annotated[str, typer.Option(help="wltc, nedc, steady_map, sweep, urban, "
                                            "idle_heavy, highway, or a CSV speed trace "
                                            "(time_s, speed_kmh).")] = "wltc",
    fault: Annotated[str | None, typer.Option(
        help="PATTERN:SEVERITY, e.g. lean_to_rich_delay:0.3 (ΔT in s) or symmetric_slow:3 "
             "(factor k on τ_nom).")] = None,
    fault_onset: Annotated[float, typer.Option("--onset", "--fault-onset",
                                               help="Fault active from this time [s].")] = 0.0,
    seed: Annotated[int, typer.Option(help="Seed of every random choice.")] = 0,
    raster: Annotated[float, typer.Option(help="Logging raster [s].")] = 0.01,
    dt: Annotated[float, typer.Option(help="Internal step, ≤ 0.01 s [s].")] = 0.005,
    ambient_temperature: Annotated[float, typer.Option(help="[°C]")] = 20.0,
    altitude: Annotated[float, typer.Option(help="[m]; sets the ambient pressure.")] = 0.0,
    ambient_pressure: Annotated[float | None, typer.Option(help="[hPa]; overrides altitude.")]
    = None,
    start: Annotated[str, typer.Option(help="warm or cold.")] = "warm",
    part_variation: Annotated[bool, typer.Option(
        help="Draw a healthy production sensor (τ0 within ±25 %, offset, gain) and injector "
             "bias from the seed.")] = False,
    tau0: Annotated[float | None, typer.Option(help="This sensor's time constant [s].")] = None,
    aged: Annotated[str | None, typer.Option(
        help="Aged within specification: FACTOR[:DELAY], τ = FACTOR·τ_nom, extra dead time "
             "DELAY [s].")] = None,
    lean_limit: Annotated[float, typer.Option(help="Lean clamp of the λ reading [-].")] = 2.0,
    disturbance: Annotated[float, typer.Option(
        help="Amplitude of a narrow-band disturbance on λ [-] (0 = off).")] = 0.0,
    disturbance_frequency: Annotated[float, typer.Option(help="[Hz]")] = 2.45,
    fuel_cut: Annotated[bool, typer.Option(
        "--fuel-cut/--no-fuel-cut", help="Overrun fuel cut-off (DFCO) enabled; "
                                          "--no-fuel-cut as on ECUs with DFCO off.")] = True,
    active_test: ActiveTestOpt = None,
    workdir: Annotated[Path | None, typer.Option(help="Also write simulation.json (the trip's "
                                                      "summary) here.")] = None,
    json_out: JsonOpt = False,
) -> None:
    """Simulate one trip of the car with a healthy or faulty sensor and write it."""
    from o2diag.faults import Fault, parse_fault
    from o2diag.jobs.simulation import simulate_trip
    from o2diag.sim.params import Environment, parse_active_test

    _check_output(output)
    _make_folders(workdir)
    flt = parse_fault(fault) if fault else None
    if flt is not None and fault_onset:
        flt = Fault(flt.pattern, flt.severity, fault_onset)
    env = Environment(ambient_temperature=ambient_temperature, altitude=altitude,
                      ambient_pressure=ambient_pressure, start=start)
    result = simulate_trip(output, cycle, flt, seed, raster, dt, env, part_variation, tau0,
                           _parse_aged(aged), lean_limit, disturbance, disturbance_frequency,
                           fuel_cut, None if active_test is None
                           else parse_active_test(active_test), workdir)
    summary = result["summary"]
    if json_out:
        _emit_json(result)
    else:
        typer.echo(f"wrote {output}: {result['cycle']}, "
                   f"{summary['duration']:.0f} s, {summary['distance']:.2f} km, "
                   f"λ within ±3 % for {100 * (summary['lambda_within_3pct'] or 0):.1f} % of "
                   f"closed-loop time, {summary['fuel_cuts']} fuel cut-offs")


@app.command()
def demo(
    workdir: Annotated[Path, typer.Option(help="Folder for the demo's files.")]
    = Path("o2diag-demo"),
    seed: Annotated[int, typer.Option(help="Seed of every random choice.")] = 0,
    raster: Annotated[float, typer.Option(help="Logging raster of the trips [s].")] = 0.01,
    workers: WorkersOpt = None,
    json_out: JsonOpt = False,
) -> None:
    """The whole job on the embedded default: simulate training data and test trips, train
    Model 28, compare linear models, calibrate the monitor and evaluate it on trips the model
    never saw."""
    from o2diag.jobs import run_demo

    workers = _parallel(workers, None)
    workdir.mkdir(parents=True, exist_ok=True)
    if not os.access(workdir, os.W_OK):
        raise ParameterError(f"{workdir}: folder is not writable")
    result = run_demo(workdir, seed=seed, raster=raster,
                      progress=lambda items, label: _progress(items, label, json_out),
                      workers=workers)
    if json_out:
        _emit_json(result)
        return
    _print_demo(result, workdir)


@app.command(name="map")
def map_(
    files: Annotated[list[Path], typer.Argument(help="Measurement files: .mf4, .mdf, .dat, "
                                                     ".csv, .parquet, .msl, .mlg.")],
    output: Annotated[Path | None, typer.Option("-o", "--output",
                                                help="Write the map here (.toml); default: "
                                                     "print it.")] = None,
    delimiter: Annotated[str | None, typer.Option(help="CSV column separator (detected).")]
    = None,
    decimal: Annotated[str | None, typer.Option(help="CSV decimal mark (detected).")] = None,
    json_out: JsonOpt = False,
) -> None:
    """Propose a channel map from the log(s): each channel's column, unit and convention,
    with the evidence as comments; what is missing and what the monitor loses without it."""
    from o2diag.jobs import propose_map

    if output is not None:
        _check_output(output, (".toml",), "the channel map")
    result = propose_map(list(files), output, delimiter, decimal)
    if json_out:
        _emit_json(result)
        return
    if output is None:
        sys.stdout.write(result["toml"])
        return
    from rich.console import Console

    console = Console()
    console.print(f"{output}: {len(result['channels'])} channels mapped from "
                  f"{', '.join(result['files'])}", markup=False, highlight=False)
    for target, c in result["channels"].items():
        console.print(f"  {target} <- {c['column']}", markup=False, highlight=False)
    if result["missing"]:
        console.print(f"  not found: {', '.join(result['missing'])} (the map's comments say "
                      "what each would add)", markup=False, highlight=False)
    source = result["check"]["fuel_cut_source"] or (
        "flag" if "fuel_cut" in result["channels"] else None)
    console.print(f"  fuel cut-offs read from: {source or 'nothing (none can be seen)'}",
                  markup=False, highlight=False)


@app.command()
def inspect(
    files: Annotated[list[Path], typer.Argument(help="Measurement files: .mf4, .mdf, .dat, "
                                                     ".csv, .parquet, .msl, .mlg.")],
    channels: Annotated[Path | None, typer.Option("--channels",
                                                  help="TOML channel map.")] = None,
    raster: Annotated[float | None, typer.Option(help="Target raster [s] (default: the "
                                                      "map's, else 0.1 s).")] = None,
    channel: Annotated[str, typer.Option(help="Channel whose spectrum is analysed.")]
    = "lambda_sensor",
    plots: Annotated[Path | None, typer.Option(help="Folder for the figures.")] = None,
    workdir: Annotated[Path | None, typer.Option(help="Also write inspect.json here.")] = None,
    delimiter: Annotated[str | None, typer.Option(help="CSV column separator (detected).")]
    = None,
    decimal: Annotated[str | None, typer.Option(help="CSV decimal mark (detected).")] = None,
    json_out: JsonOpt = False,
) -> None:
    """Channels, units and ranges, sample rates and logging gaps, narrow-band lines, PCA."""
    from o2diag.jobs import inspect_file

    _make_folders(plots, workdir)
    results = [inspect_file(f, channels, raster, channel, plots, delimiter, decimal)
               for f in _progress(files, "inspecting", json_out)]
    if workdir is not None:
        from o2diag._files import write_json

        write_json(workdir / "inspect.json", {"kind": "inspection", "version": 1,
                                              "files": results}, allow_nan=False)
    if json_out:
        _emit_json(results)
        return
    for r in results:
        _print_inspection(r)
    if channels is None and not _STATE["quiet"]:
        typer.echo("o2diag: no --channels: channel names are kept as the file writes them; "
                   f"`o2diag map {files[0]} -o map.toml` proposes a channel map", err=True)


@app.command()
def linear(
    files: Annotated[list[Path], typer.Argument(help="Mapping data (several files = several "
                                                     "experiments).")],
    channels: Annotated[Path | None, typer.Option("--channels",
                                                  help="TOML channel map.")] = None,
    inputs: Annotated[str | None, typer.Option(
        help='Input sets, e.g. "air_mass,fuel_mass;air_mass,fuel_mass,maf".')] = None,
    by: Annotated[str, typer.Option(help="Operating-point channel of the ranges ('none' for "
                                         "the whole range only).")] = "engine_speed",
    channel: Annotated[str, typer.Option("--channel", help="Modelled channel.")]
    = "lambda_sensor",
    output_old: Annotated[str | None, typer.Option("--output", hidden=True)] = None,
    raster: Annotated[float, typer.Option(help="Model raster T_s [s].")] = 0.1,
    plots: Annotated[Path | None, typer.Option(help="Folder for Figs 4.8–4.14.")] = None,
    workdir: Annotated[Path | None, typer.Option(help="Also write linear.json and linear.csv "
                                                      "here.")] = None,
    workers: WorkersOpt = None,
    json_out: JsonOpt = False,
) -> None:
    """Impulse response, N4SID and ARX per input set and engine-speed range (Tables 4.2–4.7)."""
    from o2diag.jobs import linear_tables

    sets = None
    if inputs:
        sets = [tuple(c.strip() for c in part.split(",") if c.strip())
                for part in inputs.split(";") if part.strip()]
    _make_folders(plots, workdir)
    result = linear_tables(files, channels, raster, sets, None if by == "none" else by,
                           output_old or channel, plots, workdir, _parallel(workers, None))
    if json_out:
        _emit_json(result)
        return
    _print_linear(result)


@app.command()
def train(
    files: Annotated[list[Path], typer.Argument(help="Training measurements (healthy sensor).")],
    output_model: Annotated[Path, typer.Option("-o", "--output", help="Model file (.o2m).")],
    channels: Annotated[Path | None, typer.Option("--channels",
                                                  help="TOML channel map.")] = None,
    inputs: Annotated[str | None, typer.Option(
        help="Comma-separated inputs (default: air_mass, fuel_mass, maf, rail_pressure, "
             "lambda_controller, those logged).")] = None,
    delays: Annotated[str, typer.Option(
        help="Input and feedback delays [samples], or 'auto': spans from the data's impulse "
             "responses (delay + about 3 τ), input lags sparse.")] = "5",
    input_delays: Annotated[str | None, typer.Option(
        help="The inputs' lags instead of --delays, e.g. 0-19 (0: the present sample) or "
             "1-3,5,7.")] = None,
    feedback_delays: Annotated[str | None, typer.Option(
        help="The fed-back λ's lags instead of --delays; 0: none (a nonlinear FIR, MATLAB's "
             "timedelaynet).")] = None,
    hidden: Annotated[str, typer.Option(help="Neurons per hidden layer, e.g. 8,8.")] = "8,8",
    trainer: Annotated[str, typer.Option(help="lm, br, scg or gdx.")] = "lm",
    restarts: Annotated[int, typer.Option(help="Initialisations (--seed, --seed + 1, …), "
                                               "each trained the whole way; the best "
                                               "closed-loop simulation of the training and "
                                               "validation blocks among the locally stable "
                                               "ones is kept.")]
    = 1,
    committee: Annotated[int, typer.Option(
        help="0: one network; N: a committee of 4 held-out folds × N seeds, simulating as "
             "the members' median (saved in the model file, used by diagnose).")] = 0,
    linear_term: Annotated[bool, typer.Option(
        "--linear-term/--no-linear-term",
        help="A linear neuron in each hidden layer beside the tanh ones (MATLAB "
             "idSigmoidNetwork's linear term): off the training range the model follows "
             "its linear part instead of saturating.")] = False,
    epochs: Annotated[int, typer.Option(help="Largest number of epochs (1000: MATLAB "
                                             "trainlm's default; validation stops most "
                                             "runs far earlier).")] = 1000,
    raster: Annotated[float, typer.Option(help="Model raster T_s [s].")] = 0.1,
    seed: Annotated[int, typer.Option(help="Seed of the initial weights.")] = 0,
    closed_loop: Annotated[bool, typer.Option(
        "--closed-loop/--open-loop",
        help="After the open-loop training, fine-tune on the closed-loop simulation error "
             "(default; the model runs closed loop) or stop there (MATLAB's train).")]
    = True,
    plots: Annotated[Path | None, typer.Option(help="Folder for Figs 4.18–4.20.")] = None,
    workdir: Annotated[Path | None, typer.Option(help="Also write training.json here.")]
    = None,
    json_out: JsonOpt = False,
) -> None:
    """Train the NARX model of the healthy sensor (default: the thesis's Model 28)."""
    from o2diag.jobs import train_model
    from o2diag.narx.lags import parse_lags

    _check_output(output_model, (".o2m",), "a model file")
    try:
        layers = tuple(int(v) for v in hidden.split(",") if v.strip())
    except ValueError:
        raise ParameterError(f"--hidden {hidden!r} must read like 8,8") from None
    names = [c.strip() for c in inputs.split(",") if c.strip()] if inputs else None
    _make_folders(plots, workdir)
    with _status(f"training the NARX ({trainer}, up to {epochs} epochs)", json_out):
        result = train_model(files, output_model, channels, raster, names,
                             delays=delays if delays == "auto" else _int_option(delays,
                                                                                 "--delays"),
                             hidden=layers, trainer=trainer, restarts=restarts, epochs=epochs,
                             committee=committee, linear_term=linear_term,
                             random_state=seed, training="closed" if closed_loop else "open",
                             plots=plots,
                             input_delays=None if input_delays is None
                             else parse_lags(input_delays),
                             output_delays=None if feedback_delays is None
                             else parse_lags(feedback_delays))
    if workdir is not None:
        from o2diag._files import write_json

        write_json(workdir / "training.json", result)
    if json_out:
        _emit_json(result)
        return
    m = result["metrics"]
    typer.echo(f"wrote {result['model']}: inputs {', '.join(result['inputs'])}; open-loop R "
               f"train / val / test {m['train']['R']:.3f} / "
               f"{m.get('val', {}).get('R', float('nan')):.3f} / "
               f"{m.get('test', {}).get('R', float('nan')):.3f}; closed-loop fit on the "
               f"training data {result['closed_loop_fit_percent_train']:.1f} %, on its "
               f"held-out test blocks {result['closed_loop_fit_percent_test']:.1f} %; "
               f"{result['stop']} after {result['epochs']} epochs")
    rho = result["closed_loop_stability"]
    typer.echo(f"closed-loop stability along the training data: spectral radius median "
               f"{rho['median']:.2f}, 99th percentile {rho['p99']:.2f}, above 1 on "
               f"{100 * rho['share_above_1']:.1f} % of the steps")
    for note in result["notes"]:
        typer.echo(f"note: {note}")
    for warning in result["warnings"]:
        typer.echo(f"warning: {warning}")


@app.command()
def sweep(
    files: Annotated[list[Path], typer.Argument(help="Training measurements.")],
    grid: Annotated[str, typer.Option(help="'thesis' (Table 4.8), some rows ('thesis:14,28') "
                                           "or a TOML grid file.")]
    = "thesis",
    channels: Annotated[Path | None, typer.Option("--channels",
                                                  help="TOML channel map.")] = None,
    inputs: Annotated[str | None, typer.Option(help="Comma-separated inputs.")] = None,
    epochs: Annotated[int, typer.Option(help="Epoch cap for every trainer (200 keeps the "
                                             "29-row search within minutes; BR, which never "
                                             "stops early, would run 1000).")] = 200,
    workers: WorkersOpt = None,
    scheduler: Annotated[str | None, typer.Option(help="Address of a dask scheduler.")]
    = None,
    raster: Annotated[float, typer.Option(help="Model raster T_s [s].")] = 0.1,
    workdir: Annotated[Path | None, typer.Option(help="Also write sweep.json and sweep.csv "
                                                      "here.")] = None,
    json_out: JsonOpt = False,
) -> None:
    """The NARX configuration search of thesis Table 4.8, serial or on dask."""
    from o2diag.jobs import sweep_models

    workers = _parallel(workers, scheduler)
    _make_folders(workdir)
    names = [c.strip() for c in inputs.split(",") if c.strip()] if inputs else None
    result = sweep_models(files, grid, channels, raster, names, epochs=epochs,
                          workers=workers, scheduler=scheduler, workdir=workdir,
                          progress=_bar("sweep", json_out))
    if json_out:
        _emit_json(result)
        return
    from rich.console import Console

    table = _table("NARX search (cf. thesis Table 4.8); closed-loop fit on the test "
                        "blocks")
    for col in ("#", "R train", "R val", "R test", "MSE", "delay", "hidden", "LR", "trainer",
                "sim fit %", "epochs", "s"):
        table.add_column(col)
    for r in result["rows"]:
        table.add_row(str(r["number"]), f"{r['r_train']:.3f}", f"{r['r_validation']:.3f}",
                      f"{r['r_test']:.3f}", f"{r['mse']:.4f}", str(r["delay"]),
                      "-".join(str(h) for h in r["hidden"]), f"{r['learning_rate']:g}",
                      r["trainer"], f"{r['closed_loop_fit_test']:.1f}", str(r["epochs"]),
                      f"{r['seconds']:.1f}")
    Console().print(table)


def _table(title: str) -> Any:
    """A rich table whose cells wrap rather than end in "…" on narrow terminals (piped
    output, CI logs), and whose text is never read as markup (units in brackets stay)."""
    from rich.markup import escape
    from rich.table import Table

    class _Folding(Table):
        def add_column(self, header: Any = "", *args: Any,
                       **kwargs: Any) -> None:
            kwargs.setdefault("overflow", "fold")
            super().add_column(escape(header), *args, **kwargs)

        def add_row(self, *cells: Any, **kwargs: Any) -> None:
            super().add_row(*(escape(c) if isinstance(c, str) else c for c in cells),
                            **kwargs)

    return _Folding(title=escape(title))


def _bar(label: str, quiet: bool) -> Any:
    """A progress wrapper for the stages' ``progress`` argument (None when quiet)."""
    if quiet:
        return None

    def wrap(items: Iterable[Any]) -> Iterable[Any]:
        yield from _progress(list(items), label, quiet)

    return wrap


def _parallel(workers: int | None, scheduler: str | None) -> int | None:
    """The local workers a command runs on: ``--workers``, else every core this process may
    use; none with ``--scheduler``."""
    from o2diag._parallel import available_cores

    if workers is not None and scheduler is not None:
        raise ParameterError("give --workers or --scheduler, not both")
    if scheduler is not None:
        return None
    if workers is not None and workers < 1:
        raise ParameterError(f"--workers {workers} must be ≥ 1")
    return workers if workers is not None else available_cores()


SchedulerOpt = Annotated[str | None, typer.Option(help="Address of a dask scheduler.")]
ChannelsOpt = Annotated[Path | None, typer.Option("--channels", help="TOML channel map of "
                                                                     "the trips.")]
WorkdirOpt = Annotated[Path | None, typer.Option(help="Also write the result as JSON here.")]
TripPauseOpt = Annotated[float | None, typer.Option(
    help="A trip ends where the engine is off or the log pauses longer than this, in s "
         "(default: the channel map's, else 60).")]
TripLengthOpt = Annotated[float | None, typer.Option(
    help="Cut longer trips into pieces of at most this length, in s (one long drive for "
         "calibration; pieces are no OBD driving cycles).")]


@app.command()
def calibrate(
    model: Annotated[Path, typer.Argument(help="Trained model (.o2m).")],
    healthy: Annotated[list[Path], typer.Argument(help="Trips with a healthy sensor.")],
    faulty: Annotated[list[Path] | None, typer.Option(
        "--faulty", help="A trip with a known sensor fault (repeatable).")] = None,
    false_alarm: Annotated[float | None, typer.Option(
        help="Per-trip false-alarm probability (default: the profile's, 1e-3).")] = None,
    profile: Annotated[Path | None, typer.Option(
        help="Monitor profile (TOML, a [monitor] table of settings: tau_nominal, "
             "must_pass_delay, must_detect_factor, coolant_min, …); stored in the model.")]
    = None,
    rule: Annotated[str | None, typer.Option(
        help="Default decision rule: combined (per direction, the answers to an active "
             "test's set-point steps, then the fuel cut-off answers, then the model-based "
             "estimates, where each decides), active, transitions, model, "
             "thesis or residual_events (default: combined; residual_events where neither "
             "of its parts can be calibrated).")] = None,
    window: Annotated[str | None, typer.Option(
        help="Residual window N: samples of T_s (50) or seconds (5s); default: the "
             "profile's, else 50.")] = None,
    decision: Annotated[str | None, typer.Option(
        help="How the fuel cut-off rule decides a direction: m_of_n (3 of the last 4 "
             "answers fail) or sequential (a sequential test of the answers' running "
             "median: two clear answers decide; default: the profile's, "
             "sequential).")] = None,
    inject: Annotated[bool, typer.Option(
        "--inject", help="Threshold parts from the healthy logs: copies of every healthy trip "
                         "with each of the six patterns injected at the must-detect severity "
                         "place the thresholds.")] = False,
    output: Annotated[Path | None, typer.Option("-o", "--output", help="Calibrated model; "
                                                "default: replace MODEL atomically.")] = None,
    channels: ChannelsOpt = None,
    trip_pause: TripPauseOpt = None,
    trip_length: TripLengthOpt = None,
    workers: WorkersOpt = None,
    scheduler: SchedulerOpt = None,
    workdir: WorkdirOpt = None,
    json_out: JsonOpt = False,
) -> None:
    """Calibrate the monitor's thresholds from data for a stated false-alarm probability.

    Every trip of every log counts; the channel map stored in the model is used unless
    --channels is given."""
    from o2diag._files import write_json
    from o2diag.jobs import calibrate_model
    from o2diag.monitor import MonitorConfig

    workers = _parallel(workers, scheduler)
    if output is not None:
        _check_output(output, (".o2m",), "a model file")
    _make_folders(workdir)
    from dataclasses import replace

    from o2diag.monitor.config import load_profile

    config = load_profile(profile) if profile is not None else MonitorConfig()
    if false_alarm is not None:
        config = replace(config, false_alarm=false_alarm)
    if decision is not None:
        config = replace(config, decision=decision)
    result = calibrate_model(model, healthy, faulty or [], output, channels, config,
                             workers, scheduler, _bar("analysing logs", json_out), window,
                             trip_pause, trip_length, rule, inject)
    if workdir is not None:
        write_json(workdir / "calibration.json", result)
    if json_out:
        _emit_json(result)
        return
    trips = result["trips"]
    typer.echo(f"wrote {result['model']} (rule {result['rule']}, false alarm "
               f"{config.false_alarm:g} per trip; {trips['healthy']} healthy and {trips['faulty']} "
               f"faulty trips from {trips['files']} file(s))")
    typer.echo("  " + result["budget_line"])
    for rule_name, what in (("active", "answers to set-point steps"),
                            ("transitions", "fuel cut-off answers"),
                            ("model", "model-based estimates")):
        if rule_name == "active" and not result["thresholds"][rule_name].get("values") \
                and not result["data"].get("active_answers"):
            continue  # no active test in the healthy logs: nothing to say beyond the budget
        th = result["thresholds"][rule_name]["values"]
        if th is None:
            typer.echo(f"  {rule_name}: not calibrated ("
                       + "; ".join(result["thresholds"][rule_name].get("notes", [])) + ")")
            continue
        looks = result["thresholds"][rule_name].get("looks")
        how = (f"fault when the running median of {looks} windows has" if looks
               else "fault when")
        for d, v in th.items():
            typer.echo(f"  {rule_name} ({what}), {d.replace('_', '-')}: {how} extra "
                       f"dead time ≥ {v['extra_delay_s']:.3f} s or time-constant factor ≥ "
                       f"{v['tau_factor']:.2f}")
    for note in result["thresholds"]["combined"].get("notes", []):
        if note.startswith("rise-share test"):
            typer.echo(f"  combined: {note}")
    for rule_name in ("thesis", "residual_events"):
        v = result["thresholds"][rule_name]["values"]
        if v["J_mu"] is None:
            typer.echo(f"  {rule_name}: not calibrated ("
                       + "; ".join(result["thresholds"][rule_name].get("notes", [])) + ")")
        else:
            typer.echo(f"  {rule_name}: J_mu {v['J_mu']:.4f}, J_sigma {v['J_sigma']:.4f}")
    for note in result["notes"]:
        typer.echo(f"note: {note}")
    for warning in result["warnings"]:
        typer.echo(f"warning: {warning}")
    for rule_name, ho in result["held_out"].items():
        r = ho.get("false_alarm_trips")
        if r is None:
            continue
        skipped = ho.get("folds_not_validated", 0)
        if not r["n"]:
            typer.echo(f"  held-out healthy trips, rule {rule_name}: not validated (no fold "
                       "of the healthy trips could calibrate it)")
            continue
        typer.echo(f"  held-out healthy trips, rule {rule_name}: {r['count']} false alarms in "
                   f"{r['n']} (95 % CI {r['interval'][0]:.3f}–{r['interval'][1]:.3f})"
                   + (f"; {skipped} of {ho['folds']} folds could not calibrate it and are "
                      "not counted" if skipped else ""))


@app.command()
def diagnose(
    model: Annotated[Path, typer.Argument(help="Calibrated model (.o2m).")],
    trips: Annotated[list[Path], typer.Argument(help="Trips, in driving order.")],
    rule: Annotated[str | None, typer.Option(help="Decision rule: combined, transitions, "
                                                  "model, thesis or residual_events "
                                                  "(default: the calibration's).")] = None,
    channels: ChannelsOpt = None,
    trip_pause: TripPauseOpt = None,
    trip_length: TripLengthOpt = None,
    workers: WorkersOpt = None,
    scheduler: SchedulerOpt = None,
    workdir: WorkdirOpt = None,
    plots: Annotated[Path | None, typer.Option(help="Folder for a timeline per trip and the "
                                                    "fuel cut-off answers' plane.")] = None,
    carry_over: Annotated[bool, typer.Option(
        "--carry-over", help="A direction a trip leaves undecided for too few answers "
                             "hands them on to the next trip, as OBD carries an incomplete "
                             "test over driving cycles (the trips in the order given).")]
    = False,
    json_out: Annotated[bool, typer.Option("--json", help="One JSON object per trip "
                                                          "(NDJSON) on stdout.")] = False,
) -> None:
    """One verdict per trip: ok, fault (with the pattern), implausible or not_evaluated.

    A log that holds several drives gives one verdict per drive; the channel map stored in
    the model is used unless --channels is given. Of several logs, one that cannot be read
    is named in one line and skipped, the others diagnosed, and the exit code is 2."""
    from o2diag.jobs import diagnose_files

    workers = _parallel(workers, scheduler)
    _make_folders(workdir, plots)
    skipped: list[tuple[str, str]] = []
    results = diagnose_files(model, trips, channels, rule, workers, scheduler,
                             _bar("diagnosing", json_out), plots, trip_pause, trip_length,
                             records=workdir / "trips" if workdir is not None else None,
                             carry_over=carry_over, skipped=skipped if len(trips) > 1 else None)
    for _, message in skipped:  # each bad log in one line; the others are diagnosed
        sys.stderr.write(f"o2diag: error: {message} (skipped; the other logs are "
                         "diagnosed)\n")
    _print_diagnoses(results, workdir, json_out)
    if skipped:
        raise typer.Exit(code=2)


def _print_diagnoses(results: list[dict[str, Any]], workdir: Path | None,
                     json_out: bool) -> None:
    from o2diag.jobs import write_diagnoses

    # stdout is the same with or without --workdir; the workdir's copy names the records
    lines = [json.dumps({k: v for k, v in r.items() if k != "record"}, sort_keys=True,
                        allow_nan=False) for r in results]
    if workdir is not None:
        write_diagnoses(results, workdir)
    if json_out:
        sys.stdout.write("".join(line + "\n" for line in lines))
        return
    from rich.console import Console

    console = Console()
    if console.width < 120:  # piped output, CI logs: a block per trip instead of a table
        for r in results:
            _print_diagnosis_block(r)
        return
    table = _table("Diagnosis")
    for col in ("trip", "start [s]", "verdict", "pattern", "conf.", "R→L ΔT [s] / k",
                "L→R ΔT [s] / k", "DTC", "reason"):
        table.add_column(col)
    for r in results:
        cells = []
        for d in ("rich_to_lean", "lean_to_rich"):
            e = r["directions"][d]
            cells.append("-" if e["extra_delay_s"] is None else
                         f"{e['extra_delay_s']:+.3f} / {e['tau_factor']:.2f}")
        conf = "-" if r["confidence"] is None else f"{r['confidence']:.2f}"
        dtc = ",".join(r["dtc"]["codes"]) + (f" ({r['dtc']['status']})" if r["dtc"]["status"]
                                              else "")
        start = "-" if r["trip_start_s"] is None else f"{r['trip_start_s']:.0f}"
        table.add_row(r["name"], start, r["verdict"], r["pattern"] or "-", conf, *cells,
                      dtc or "-", r["reason"])
    console.print(table)
    for r in results:
        for warning in r.get("warnings", []):
            typer.echo(f"warning: {r['name']}: {warning}")


def _print_diagnosis_block(r: dict[str, Any]) -> None:
    """One diagnosis as a few plain lines (narrow terminals)."""
    start = "" if r["trip_start_s"] is None else f" (from {r['trip_start_s']:.0f} s)"
    pattern = f" {r['pattern']}" if r["pattern"] else ""
    conf = "" if r["confidence"] is None else f", confidence {r['confidence']:.2f}"
    typer.echo(f"{r['name']}{start}: {r['verdict']}{pattern}{conf}")
    for d in ("rich_to_lean", "lean_to_rich"):
        e = r["directions"][d]
        if e["extra_delay_s"] is not None:
            typer.echo(f"  {d.replace('_', '-')}: extra dead time {e['extra_delay_s']:+.3f} s, "
                       f"time-constant factor {e['tau_factor']:.2f} ({e['n']} answers)")
    if r["dtc"]["codes"]:
        typer.echo(f"  trouble codes: {', '.join(r['dtc']['codes'])} ({r['dtc']['status']})")
    typer.echo(f"  reason: {r['reason']}")
    for note in r["notes"]:
        typer.echo(f"  note: {note}")
    for warning in r.get("warnings", []):
        typer.echo(f"  warning: {warning}")


@app.command()
def plan(
    model: Annotated[Path, typer.Argument(help="Model calibrated on healthy trips that held an "
                                               "active test (.o2m).")],
    raster: Annotated[float | None, typer.Option(
        help="The logger's raster: each level holds a whole number of frames [s].")] = None,
    output: Annotated[Path | None, typer.Option("-o", "--output",
                                                help="Write the plan here (JSON).")] = None,
    json_out: JsonOpt = False,
) -> None:
    """The shortest active test (λ set-point square wave) that finds each must-detect pattern
    with 95 % probability on the calibrated car: amplitude, period, reversals, duration, and
    its cost in λ·s away from stoichiometry."""
    from o2diag.jobs.plan import plan_test

    if output is not None:
        _check_output(output, (".json",), "a JSON file")
    result = plan_test(model, raster, output)
    if json_out:
        _emit_json(result)
        return
    each = result["answers"]
    typer.echo(f"active test: λ 1 ± {result['amplitude']:g}, period {result['period_s']:.2f} s, "
               f"{result['switches']} reversals ({each['rich_to_lean']} rich-to-lean and "
               f"{each['lean_to_rich']} lean-to-rich answers at full step), "
               f"{result['duration_s']:.1f} s, cost {result['cost_lambda_s']:.3f} λ·s; finds "
               f"each must-detect pattern with probability {result['detect_probability']:g}")
    cal = result["calibrated"]
    typer.echo(f"  calibrated at λ 1 ± {cal['amplitude']:.3f}, {cal['engine_speed']:.0f} rpm")
    for note in result["assumptions"]:
        typer.echo(f"  assumes: {note}")
    if output is not None:
        typer.echo(f"wrote {output}")


@app.command()
def evaluate(
    model: Annotated[Path, typer.Argument(help="Calibrated model (.o2m).")],
    labels: Annotated[Path | None, typer.Option(help="labels.csv naming the trips and their "
                                                     "truth.")] = None,
    simulate_n: Annotated[int | None, typer.Option(
        "--simulate", help="Evaluate on a simulated fleet with N healthy trips (and aged, "
                           "faulty, non-sensor trips in proportion).")] = None,
    seed: Annotated[int, typer.Option(help="Seed of the simulated fleet.")] = 1,
    fuel_cut: Annotated[bool, typer.Option(
        "--fuel-cut/--no-fuel-cut", help="With --simulate: the fleet's cars cut the fuel in "
                                          "overrun (--no-fuel-cut: DFCO off).")] = True,
    active_test: ActiveTestOpt = None,
    healthy: Annotated[list[Path] | None, typer.Option(
        "--healthy", help="A log of a healthy sensor (repeatable): its trips as logged and "
                          "with each of the six patterns injected at four severities give "
                          "the severity curve on your own car.")] = None,
    inject_old: Annotated[list[Path] | None, typer.Option("--inject", hidden=True)] = None,
    channels: ChannelsOpt = None,
    workers: WorkersOpt = None,
    scheduler: SchedulerOpt = None,
    workdir: WorkdirOpt = None,
    json_out: JsonOpt = False,
) -> None:
    """Detection, false alarms, isolation, time to detection and IUMPR, with intervals."""
    from o2diag._files import write_json
    from o2diag.jobs import evaluate_labels, evaluate_simulated
    from o2diag.jobs.evaluation import evaluate_injected

    workers = _parallel(workers, scheduler)
    inject: list[str | Path] = [*(healthy or []), *(inject_old or [])]  # --inject: former name
    if sum(x is not None for x in (labels, simulate_n, inject or None)) != 1:
        raise ParameterError("give one of --labels FILE, --simulate N or --healthy LOG")
    if active_test is not None and simulate_n is None:
        raise ParameterError("--active-test is a setting of the simulated fleet: give it with "
                             "--simulate N")
    _make_folders(workdir)
    bar = _bar("evaluating", json_out)
    if inject:
        result = evaluate_injected(model, inject, None, channels, workers, scheduler, bar)
    elif labels is not None:
        result = evaluate_labels(model, labels, channels, workers, scheduler, bar)
    else:
        assert simulate_n is not None
        from o2diag.sim import parse_active_test

        result = evaluate_simulated(model, simulate_n, seed, workers, scheduler, bar,
                                    fuel_cut=fuel_cut, active_test=None if active_test is None
                                    else parse_active_test(active_test))
    result = {"kind": "evaluation", "version": 1, **result}
    if workdir is not None:
        write_json(workdir / "evaluation.json", result)
    if json_out:
        _emit_json(result)
        return
    _print_evaluation(result)


@app.command()
def inject(
    trips: Annotated[list[Path], typer.Argument(help="Logs of a healthy sensor.")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Folder for the faulted "
                                                                "copies and labels.csv.")],
    fault: Annotated[list[str], typer.Option(
        "--fault", help="PATTERN:SEVERITY, repeatable, e.g. lean_to_rich_delay:0.3 (ΔT in s) "
                        "or symmetric_slow:3 (k on τ_nom).")],
    onset: Annotated[float, typer.Option(help="Fault active from this time of each trip's "
                                              "log [s].")] = 0.0,
    tau_nominal: Annotated[float, typer.Option(
        help="τ_nom of the nominal sensor for slow faults [s] (default: an LSU-class "
             "value).")] = TAU_NOMINAL,
    file_format: Annotated[str, typer.Option("--format", help="mf4, csv or parquet.")]
    = "mf4",
    channels: ChannelsOpt = None,
    trip_pause: TripPauseOpt = None,
    trip_length: TripLengthOpt = None,
    workdir: WorkdirOpt = None,
    json_out: JsonOpt = False,
) -> None:
    """Copies of recorded trips with a sensor fault added to λ as a fault-simulation box
    would (on φ = 1/λ, the log's raster, refresh and quantization kept), and labels.csv."""
    from o2diag.faults import Fault, parse_fault
    from o2diag.jobs.injection import inject_files
    from o2diag.prep.trips import TripRule

    faults = [parse_fault(f) for f in fault]
    faults = [Fault(f.pattern, f.severity, onset) for f in faults]
    if output.exists() and not output.is_dir():
        raise ParameterError(f"{output}: is a file, expected a folder")
    from o2diag.io.channelmap import as_channel_map

    cmap = as_channel_map(channels)
    _make_folders(workdir)
    result = inject_files(trips, faults, output, cmap, tau_nominal,
                          "." + file_format.lower().lstrip("."),
                          TripRule.from_map(cmap, trip_pause, trip_length))
    if workdir is not None:
        from o2diag._files import write_json

        write_json(workdir / "injection.json", {"kind": "injection", "version": 1, **result})
    if json_out:
        _emit_json(result)
        return
    typer.echo(f"wrote {len(result['files'])} faulted cop"
               f"{'y' if len(result['files']) == 1 else 'ies'} and labels.csv into {output}")
    for note in result["notes"]:
        typer.echo(f"note: {note}")


@app.command()
def report(
    workdir: Annotated[Path, typer.Argument(help="Folder the stages wrote into (--workdir).")],
    output: Annotated[Path, typer.Option("-o", "--output", help="The HTML file.")]
    = Path("report.html"),
    model: Annotated[Path | None, typer.Option(help="Model file (default WORKDIR/model.o2m).")]
    = None,
    channels: ChannelsOpt = None,
    json_out: JsonOpt = False,
) -> None:
    """One self-contained HTML report of a workdir: data, spectrum, PCA, linear and NARX
    results, model card, calibration, residuals, decision planes, trips, evaluation."""
    from o2diag.jobs.report import write_report

    _check_output(output, (".html", ".htm"), "the report")
    with _status("building the report (re-analysing the trips shown)", json_out):
        path = write_report(workdir, output, model, channels)
    if json_out:
        _emit_json({"report": str(path), "bytes": path.stat().st_size})
        return
    typer.echo(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")


def _fmt_rate(r: dict[str, Any]) -> str:
    if not r["n"]:
        return "– (0 trips)"
    lo, hi = r["interval"]
    return f"{r['count']}/{r['n']} = {100 * r['rate']:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"


def _print_evaluation(result: dict[str, Any]) -> None:
    from rich.console import Console

    console = Console()
    table = _table("Evaluation (count/n = rate, 95 % Clopper–Pearson interval)")
    table.add_column("measure")
    rules = list(result["rules"])
    for rule in rules:
        table.add_column(rule + (" (default)" if rule == result["default_rule"] else ""))
    rows = [("false alarms, healthy", lambda r: r["false_alarms"]["healthy"]),
            ("false alarms, aged within spec.", lambda r: r["false_alarms"]["aged"]),
            ("detected, must-detect faults", lambda r: r["detection"]["must_detect"]),
            ("detected, must-detect, matured trips",
             lambda r: r["detection"]["must_detect_matured"]),
            ("right pattern, detected must-detect",
             lambda r: r["isolation"]["accuracy_must_detect"]),
            ("right pattern, all detected faults", lambda r: r["isolation"]["accuracy"]),
            ("sensor blamed, non-sensor faults", lambda r: r["false_isolation_non_sensor"]),
            ("not evaluated (all trips)", lambda r: r["not_evaluated"]),
            ("matured, IUMPR-denominator trips",
             lambda r: r["iumpr"]["matured_among_denominator_trips"])]
    for name, get in rows:
        table.add_row(name, *(_fmt_rate(get(result["rules"][rule])) for rule in rules))
    table.add_row("IUMPR (numerator / denominator)",
                  *(f"{r['iumpr']['numerator']}/{r['iumpr']['denominator']}"
                    + ("" if r["iumpr"]["denominator"] else " (no trip meets the denominator)")
                    for r in result["rules"].values()))
    console.print(table)
    default = result["rules"][result["default_rule"]]
    per = _table(f"Rule {result['default_rule']}: detection per pattern and severity")
    for col in ("pattern", "severity", "detected (matured trips)", "not evaluated"):
        per.add_column(col)
    for p, rows_ in default["severity_curve"].items():
        for row in rows_:
            per.add_row(p, f"{row['severity']:g}", _fmt_rate(row), str(row["not_evaluated"]))
    console.print(per)


def _print_linear(result: dict[str, Any]) -> None:
    from rich.console import Console

    rows = result["rows"]
    ranges = list(dict.fromkeys(r["range"] for r in rows))
    table = _table(f"Fit % of {result['output']} on validation data: simulation "
                        "(one-step prediction) — cf. thesis Tables 4.2–4.7")
    table.add_column("inputs")
    table.add_column("model")
    for label in ranges:
        table.add_column(label)
    groups: dict[tuple[str, str], dict[str, dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(("+".join(r["inputs"]), r["model_class"]), {})[r["range"]] = r
    for (inputs, cls), cells in groups.items():
        def cell(r: dict[str, Any] | None) -> str:
            if r is None or r["fit_simulation"] is None:
                return "-"
            return f"{r['model']}: {r['fit_simulation']:.1f} ({r['fit_prediction']:.1f})"
        table.add_row(inputs, cls, *(cell(cells.get(label)) for label in ranges))
    Console().print(table)


def _print_inspection(r: dict[str, Any]) -> None:
    from rich.console import Console

    console = Console()
    rate = (f"logged at {r['source_rate_hz']:.1f} Hz (median), " if r["source_rate_hz"]
            else "")
    console.print(f"[bold]{r['file']}[/bold]: {rate}{r['segments']} segment(s), "
                  f"{r['duration']:.1f} s on a {r['raster']:g} s raster, {len(r['gaps'])} "
                  f"gap(s), {r['markers']} marker(s)", markup=True, highlight=False)
    if r["logger"]:
        console.print(f"  logger: {r['logger']}", markup=False)
    for t in r["trips"]:
        console.print(f"  trip {t['index']}: {t['start']:.1f} → {t['stop']:.1f} s "
                      f"({t['duration']:.0f} s)", markup=False)
    cut = r["fuel_cut"]
    if cut["source"] is not None:
        console.print(f"  fuel cut-offs: {cut['events']} found from {cut['source']}, "
                      f"{cut['at_least_1s']} of ≥ 1 s ({cut['complete_at_least_1s']} of them "
                      "with both edges inside the log)", markup=False)
    if r["coolant"] is not None:
        c = r["coolant"]
        console.print(f"  coolant: {c['start']:.0f} → {c['end']:.0f} °C (range {c['min']:.0f} "
                      f"… {c['max']:.0f} °C)", markup=False)
    for w in r["warnings"]:
        console.print(f"  warning: {w}", markup=False)
    for g in r["gaps"][:10]:
        console.print(f"  gap {g['start']:.2f} → {g['end']:.2f} s ({g['length']:.2f} s)")
    if len(r["gaps"]) > 10:
        console.print(f"  … {len(r['gaps']) - 10} more gaps")
    table = _table("channels")
    for col in ("channel", "unit", "min", "max", "mean", "source rate [Hz]", "NaN %"):
        table.add_column(col)
    for c in r["channels"]:
        def fmt(v: float | None) -> str:
            return "-" if v is None else f"{v:.4g}"
        table.add_row(c["name"], c["unit"], fmt(c["min"]), fmt(c["max"]), fmt(c["mean"]),
                      f"{c['source_rate_hz']:.1f}", f"{100 * c['nan_share']:.1f}")
    console.print(table)
    for key, title in (("derived", "derived"), ("fallbacks", "fallback")):
        for name, how in r[key].items():
            console.print(f"  {title}: {name} = {how}")
    for ln in r["lines"]:
        moving = {True: "moves with engine speed", False: "fixed across engine speed",
                  None: "not tracked"}[ln["moves_with_operating_point"]]
        console.print(f"  line {ln['frequency']:.3f} Hz, {ln['amplitude']:.3g}, "
                      f"{ln['prominence_db']:.1f} dB above the floor, {moving}")
    if r["pca"] is not None:
        pca = _table("PCA on the correlation matrix (cf. thesis Table 4.1)")
        rows = r["pca"]["table"]
        pca.add_column("input")
        for k in range(len(rows[0]) - 1):
            pca.add_column(f"PC{k + 1}")
        for row in rows:
            pca.add_row(str(row[0]), *(f"{v:.3f}" if row[0] != "explained %" else f"{v:.1f}"
                                       for v in row[1:]))
        console.print(pca)
    for rk in r["ranking"][:6]:
        console.print(f"  {rk['channel']}: {rk['reason']}")


def _print_demo(result: dict[str, Any], workdir: Path) -> None:
    from rich.console import Console

    console = Console()
    trips = _table("Simulated trips")
    for col in ("file", "fault", "km", "λ ±3 % [%]", "fuel cuts", "idle air [mg]"):
        trips.add_column(col)
    for t in result["trips"]:
        s = t["summary"]
        trips.add_row(t["file"], t["label"], f"{s['distance']:.2f}",
                      f"{100 * (s['lambda_within_3pct'] or 0):.1f}", str(s["fuel_cuts"]),
                      "-" if s["idle_air_mass"] is None else f"{s['idle_air_mass']:.0f}")
    console.print(trips)
    steps = _table("Forced fuel steps at 1500 rpm, 60 N·m: measured from λ")
    for col in ("sensor", "delay L→R [s]", "delay R→L [s]", "τ L→R [s]", "τ R→L [s]"):
        steps.add_column(col)
    for row in result["step_tests"]:
        steps.add_row(row["label"], *(f"{row[k]:.3f}" for k in
                                      ("delay_lean_to_rich", "delay_rich_to_lean",
                                       "tau_lean_to_rich", "tau_rich_to_lean")))
    console.print(steps)
    if "residuals" in result:
        t = result["train"]
        console.print(f"NARX (Model 28, closed-loop fine-tuned) on the training data: "
                      f"open-loop R test {t['metrics'].get('test', {}).get('R', float('nan')):.3f},"
                      f" closed-loop fit {t['closed_loop_fit_percent_train']:.1f} %; best linear "
                      f"simulation fit on the whole range: "
                      + ", ".join(f"{k} {v:.1f} %" for k, v in result["linear_best_fit_all"]
                                  .items()))
        res = _table("Closed-loop residual r = λ − λ̂ on each test trip (the monitor's "
                          "input)")
        for col in ("file", "sensor", "RMS", "std"):
            res.add_column(col)
        for row in result["residuals"]:
            res.add_row(row["file"], row["label"], f"{row['residual_rms']:.4f}",
                        f"{row['residual_std']:.4f}")
        console.print(res)
    if "evaluation" in result:
        cal = result["calibration"]["thresholds"]["transitions"]["values"]
        console.print("Monitor calibrated on a simulated healthy fleet ("
                      + ", ".join(f"{d.replace('_', '-')}: ΔT ≥ {v['extra_delay_s']:.3f} s or "
                                  f"k ≥ {v['tau_factor']:.2f}" for d, v in cal.items()) + ")")
        for name, ev in (("the WLTC test trips", result["evaluation"]["files"]),
                         ("a fresh simulated fleet", result["evaluation"]["fleet"])):
            console.print(f"Evaluation on {name}:")
            _print_evaluation(ev)
    times = result.get("timings") or {}
    if times:
        console.print("wall time per stage: " + ", ".join(f"{k} {v:.1f} s"
                                                          for k, v in times.items())
                      + f" (total {sum(times.values()):.1f} s)")
    console.print(f"files, summary and report.html in {workdir}")


def _one_line(what: object) -> str:
    return " ".join(str(what).split()) or type(what).__name__


_GLOBAL_FLAGS = ("-q", "--quiet", "-v", "-vv", "-vvv", "--verbose", "--allow-truncated")


def _hoist_global_flags(args: list[str]) -> list[str]:
    """``-v`` / ``-q`` anywhere on the line, as if given before the command."""
    flags = [a for a in args if a in _GLOBAL_FLAGS]
    rest = [a for a in args if a not in _GLOBAL_FLAGS]
    return flags + rest


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``o2diag`` console script; returns the exit code."""
    command: Any = typer.main.get_command(app)
    args = list(argv) if argv is not None else sys.argv[1:]
    if not args:  # bare o2diag: the help, not an error
        import click

        with click.Context(command, info_name="o2diag") as ctx:
            sys.stdout.write(_ANSI.sub("", command.get_help(ctx)) + "\n")
        return 0
    try:
        # without standalone mode, a command's typer.Exit comes back as its exit code
        code = command.main(args=_hoist_global_flags(args), prog_name="o2diag",
                            standalone_mode=False)
        if isinstance(code, int) and code:
            return code
    except typer.Exit as exc:
        return int(exc.exit_code)
    except _USAGE_ERROR as exc:
        text = _ANSI.sub("", exc.format_message())  # type: ignore[attr-defined]
        sys.stderr.write(f"o2diag: error: {_one_line(text)}\n")
        return 2
    except typer.Abort:
        sys.stderr.write("o2diag: aborted\n")
        return 130
    except O2DiagError as exc:
        sys.stderr.write(f"o2diag: error: {_one_line(exc)}\n")
        return 2
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
