"""One self-contained HTML report of a workdir (``o2diag report WORKDIR -o report.html``).

The stages write their results into the workdir (DESIGN.md §4): ``model.o2m`` (the model, its
training summary and, once calibrated, the monitor), ``inspect.json``, ``linear.json``,
``sweep.json``, ``calibration.json``, ``diagnosis.ndjson``, ``evaluation.json``, the figures the
stage commands drew with ``--plots WORKDIR/figures``, and the trips (named by ``labels.csv`` or
``diagnosis.ndjson``). The report assembles what is there — a missing stage is named with the
command that makes it — and draws the data and monitor figures itself from the model and the
trips. Every figure is embedded as a ``data:`` URI; the file loads nothing from anywhere.
"""

from __future__ import annotations

import base64
import html
import json
import re
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from o2diag import __version__
from o2diag._files import write_text
from o2diag.exceptions import FileFormatError

__all__ = ["build_report"]

_CSS = """
body{font-family:-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:2em auto;
max-width:1100px;color:#222;line-height:1.4}
h1{border-bottom:2px solid #444}h2{border-bottom:1px solid #bbb;margin-top:2em}
table{border-collapse:collapse;margin:0.8em 0;font-size:0.85em}
th,td{border:1px solid #ccc;padding:3px 7px;text-align:right}
th{background:#f0f0f0}td.l,th.l{text-align:left}td{vertical-align:top}
figure{margin:1em 0}figcaption{font-size:0.85em;color:#555}
img{max-width:100%;border:1px solid #eee}
.missing{color:#a33;font-style:italic}.ok{color:#070}.fault{color:#b00;font-weight:bold}
.note{font-size:0.85em;color:#555}
"""

_MAX_TRIPS = 8


def _esc(x: object) -> str:
    return html.escape(str(x))


def _fmt(x: object, digits: int = 3) -> str:
    if x is None:
        return "–"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, float):
        if not np.isfinite(x):
            return "–"
        return f"{x:.{digits}g}" if abs(x) >= 1e4 or (x != 0 and abs(x) < 1e-3) else \
            f"{x:.{digits}f}"
    return _esc(x)


#: How the summary names each threshold value (format, unit).
_THRESHOLD_WORDS = {"extra_delay_s": ("ΔT", "{:.3f} s"), "tau_factor": ("k", "{:.2f}"),
                    "J_mu": ("J_μ", "{:.4f} λ"), "J_sigma": ("J_σ", "{:.4f} λ")}


def _threshold_words(values: object) -> str:
    """A rule's thresholds in words: per part and direction, each value with its symbol and
    unit (``transitions: rich-to-lean ΔT 0.174 s, k 1.69; …``); parts without thresholds
    read 'not calibrated'."""
    if values is None:
        return "not calibrated"
    if not isinstance(values, dict):
        return str(values)
    if set(values) <= set(_THRESHOLD_WORDS):
        return ", ".join(f"{_THRESHOLD_WORDS[k][0]} "
                         + ("–" if v is None else _THRESHOLD_WORDS[k][1].format(v))
                         for k, v in values.items())
    return "; ".join(f"{str(k).replace('_', '-')}: {_threshold_words(v)}"
                     for k, v in values.items())


def _table(header: Sequence[str], rows: Sequence[Sequence[object]], left: int = 1) -> str:
    head = "".join(f"<th class='l'>{_esc(h)}</th>" if i < left else f"<th>{_esc(h)}</th>"
                   for i, h in enumerate(header))
    body = "".join("<tr>" + "".join(
        f"<td class='l'>{_fmt(c)}</td>" if i < left else f"<td>{_fmt(c)}</td>"
        for i, c in enumerate(r)) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _figure(path: Path, caption: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    kind = "svg+xml" if path.suffix == ".svg" else "png"
    return (f"<figure><img alt='{_esc(caption)}' src='data:image/{kind};base64,{data}'>"
            f"<figcaption>{_esc(caption)}</figcaption></figure>")


def _h2(title: str) -> str:
    anchor = re.sub(r"[^a-z0-9]+", "-", title.lower()).strip("-")
    return f"<h2 id='{anchor}'>{_esc(title)}</h2>"


def _missing(what: str, command: str) -> str:
    return f"<p class='missing'>{_esc(what)} not in this workdir: {_esc(command)}</p>"


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise FileFormatError(f"{path}: not a readable result file ({exc})") from None


def _rate(r: dict[str, Any] | None) -> str:
    if not r or not r.get("n"):
        return "– (0)"
    lo, hi = r["interval"]
    return f"{r['count']}/{r['n']} = {100 * r['rate']:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"


def _stage_figures(workdir: Path, patterns: Sequence[tuple[str, str]]) -> str:
    out = []
    folder = workdir / "figures"
    for pattern, caption in patterns:
        for path in sorted(folder.glob(pattern)) if folder.is_dir() else []:
            out.append(_figure(path, f"{caption} ({path.name})"))
    return "".join(out)


def _unit_of(channel: str, output: str) -> str:
    """The canonical unit of a channel of the training ranges (|dλ/dt| in 1/s)."""
    from o2diag.conventions import canonical_unit

    if channel.startswith("|d"):
        return "1/s"
    return canonical_unit(channel) or "-"


def _model_card(meta: dict[str, Any], doc: dict[str, Any]) -> str:
    committee = None
    if doc.get("kind") == "narx_committee":  # describe its best-scored member
        rms = doc["committee"]["fold_rms"]
        best = int(np.argmin(rms))
        committee = (f"{len(doc['members'])} members (held-out folds × seeds), simulating as "
                     f"their median; member {best} shown, held-out RMS {rms[best]:.4g}")
        doc = {**doc, **doc["members"][best]}
    params = doc.get("params", {})
    metrics = doc.get("metrics", {})
    rows: list[tuple[str, Any]] = [("committee", committee)] if committee else []
    rows += [("inputs", ", ".join(meta.get("inputs", []))), ("output", meta.get("output")),
            ("raster T_s [s]", meta.get("raster")),
            ("input lags [samples]", json.dumps(doc.get("input_lags"))),
            ("output lags [samples]", json.dumps(doc.get("output_lags"))),
            ("layers", " – ".join(str(s) for s in doc.get("sizes", []))),
            ("activation", params.get("activation")), ("trainer", params.get("trainer")),
            ("training", params.get("training")),
            ("stop", doc.get("training", {}).get("stop")),
            ("epochs", doc.get("training", {}).get("epochs")),
            ("training files", ", ".join(meta.get("training_files", []))),
            ("closed-loop fit on training data [%]", meta.get("closed_loop_fit_percent_train")),
            ("closed-loop fit on the held-out test blocks [%]",
             meta.get("closed_loop_fit_percent_test")),
            ("model written by o2diag", doc.get("o2diag_version")),
            ("report written by o2diag", __version__)]
    out = _table(["", ""], rows, left=2)
    out += _table(["split", "R", "MSE (normalized)", "samples"],
                  [(k, v.get("R"), v.get("mse"), v.get("n")) for k, v in metrics.items()])
    ranges = meta.get("training_ranges") or {}
    out += _table(["channel", "unit", "training min", "training max"],
                  [(k, _unit_of(k, meta.get("output", "lambda_sensor")), v[0], v[1])
                   for k, v in ranges.items()], left=2)
    for note in meta.get("notes", []):
        out += f"<p class='note'>{_esc(note)}</p>"
    return out


def _calibration(cal: Any) -> str:
    from o2diag.monitor.calibration import budget_line

    th = cal.thresholds
    out = f"<p>{_esc(budget_line(cal.data.get('budget')))}.</p>"
    values = th["transitions"]["values"]
    if values:
        rows = [(d.replace("_", "-"), v["extra_delay_s"], v["tau_factor"],
                 th["transitions"]["bound_by"][d]["extra_delay_s"],
                 th["transitions"]["bound_by"][d]["tau_factor"])
                for d, v in values.items()]
        out += _table(["direction", "J_delay [s]", "J_factor [-]", "J_delay set by",
                       "J_factor set by"], rows)
        out += (f"<p>Per-trip false-alarm target {th['transitions']['false_alarm_target']:g}; "
                f"window failure probability {th['transitions']['window_failure_probability']:.3g}"
                f"; per-trip false alarm of a must-pass sensor at these thresholds "
                f"{th['transitions']['trip_false_alarm_must_pass']:.2g}; maturation "
                f"{th['transitions']['maturation'][0]} of the last "
                f"{th['transitions']['maturation'][1]} windows.</p>")
    for note in th["transitions"].get("notes", []):
        out += f"<p class='note'>{_esc(note)}</p>"
    seq_rows = [(name, d.replace("_", "-"), key, t["mu0"], t["mu1"], t["sigma_within"],
                 t["sigma_between"], t["z_fail"], t["z_pass"])
                for name in ("active", "transitions", "model")
                for d, tests in ((th.get(name) or {}).get("sequential") or {}).items()
                for key, t in tests.items()]
    if seq_rows:
        out += ("<p>Sequential tests: per rule, direction and statistic, the trip's running "
                "median of its windows fails above μ0 + z_fail·sd and passes below "
                "μ1 − z_pass·sd (and the middle of μ0 and μ1), sd = √(π/2·σ_w²/k + σ_b²) "
                "after k windows.</p>")
        out += _table(["rule", "direction", "statistic", "μ0 (must pass)", "μ1 (must detect)",
                       "σ_w", "σ_b", "z_fail", "z_pass"], seq_rows)
    for note in (th.get("model") or {}).get("notes", []):
        out += f"<p class='note'>model: {_esc(note)}</p>"
    out += _table(["rule", "J_μ", "J_σ"],
                  [(r, th[r]["values"]["J_mu"], th[r]["values"]["J_sigma"])
                   for r in ("thesis", "residual_events")])
    if cal.reference is not None:
        ref = cal.reference
        out += _table(["direction", "T_ref = a + b·1000/n: a [s]", "b", "τ_ref: a [s]", "b",
                       "engine speed [rpm]", "answers"],
                      [(d.replace("_", "-"), *ref.dead_time[d], *ref.time_constant[d],
                        f"{ref.speed_range[d][0]:.0f}–{ref.speed_range[d][1]:.0f}",
                        ref.n_events[d]) for d in ref.dead_time])
    ho = cal.held_out
    if ho:
        out += _table(["rule", "held-out healthy trips: false alarms",
                       "worst-acceptable copies failed", "must-detect copies found (in sample)"],
                      [(r, _rate(v.get("false_alarm_trips"))
                        if (v.get("false_alarm_trips") or {}).get("n") or "folds" not in v
                        else "not validated (no fold could calibrate it)",
                        _rate(v.get("must_pass_copies_failed")),
                        _rate(v.get("must_detect_copies_found"))) for r, v in ho.items()])
    out += (f"<p class='note'>Calibrated on {len(cal.data.get('healthy', []))} healthy trips"
            + (f" and {len(cal.data.get('faulty', []))} faulty trips" if cal.data.get("faulty")
               else "") + ".</p>")
    return out


def _iumpr(iumpr: dict[str, Any]) -> str:
    num, den = iumpr["numerator"], iumpr["denominator"]
    ratio = f" = {num / den:.2f}" if den else ""
    return f"{num} / {den}{ratio}"


def _grey_zone(cal: Any) -> str:
    """The grey zone's two ends as the calibration's profile sets them."""
    from o2diag.monitor.config import MonitorConfig

    c = cal.config if cal is not None else MonitorConfig()
    return (f"must-pass (ΔT {c.must_pass_delay:g} s, k {c.must_pass_factor:g}) and "
            f"must-detect (ΔT {c.must_detect_delay:g} s, k {c.must_detect_factor:g})")


def _evaluation(ev: dict[str, Any], title: str, grey: str) -> str:
    rules = list(ev["rules"])
    rows: list[list[object]] = []
    for name, key in (("false alarms, healthy", lambda r: r["false_alarms"]["healthy"]),
                      ("false alarms, aged within specification",
                       lambda r: r["false_alarms"]["aged"]),
                      ("detected, must-detect faults", lambda r: r["detection"]["must_detect"]),
                      ("detected, must-detect faults on trips that matured",
                       lambda r: r["detection"]["must_detect_matured"]),
                      ("right pattern, detected must-detect faults",
                       lambda r: r["isolation"]["accuracy_must_detect"]),
                      ("right pattern, all detected faults (grey zone too)",
                       lambda r: r["isolation"]["accuracy"]),
                      ("sensor blamed, non-sensor faults",
                       lambda r: r["false_isolation_non_sensor"]),
                      ("not evaluated", lambda r: r["not_evaluated"]),
                      ("matured on IUMPR-denominator trips",
                       lambda r: r["iumpr"]["matured_among_denominator_trips"])):
        rows.append([name, *(_rate(key(ev["rules"][r])) for r in rules)])
    rows.append(["IUMPR = numerator (trips whose decision matured) / denominator (trips "
                 "meeting CARB's general denominator)",
                 *(_iumpr(ev["rules"][r]["iumpr"]) for r in rules)])
    out = f"<h3>{_esc(title)}</h3>"
    out += _table(["count/n = rate [95 % Clopper–Pearson]",
                   *(r + (" (default)" if r == ev["default_rule"] else "") for r in rules)],
                  rows, left=len(rules) + 1)
    default = ev["rules"][ev["default_rule"]]
    curve = [(p, row["severity"], _rate(row), row.get("not_evaluated", 0))
             for p, rows_ in default["severity_curve"].items() for row in rows_]
    if curve:
        out += ("<p>Detection against severity (default rule; ΔT in s, k as factor; on the "
                f"trips whose decision matured). Grey zone: between {_esc(grey)}.</p>")
        out += _table(["pattern", "severity", "detected", "not evaluated"], curve, left=3)
    conf = default["isolation"]["confusion"]
    if conf:
        preds = sorted({p for v in conf.values() for p in v})
        out += "<p>Isolation confusion matrix (rows: truth, columns: named pattern):</p>"
        out += _table(["truth", *preds], [(t, *(v.get(p, 0) for p in preds))
                                          for t, v in conf.items()])
    rel = default["isolation"]["reliability"]
    if rel:
        out += _table(["stated confidence", "mean", "accuracy"],
                      [(f"{r['confidence'][0]:.2f}–{r['confidence'][1]:.2f}",
                        r["mean_confidence"], _rate(r["accuracy"])) for r in rel])
    by = default["iumpr"]["by_trip_type"]
    out += _table(["trip type", "trips", "numerator", "denominator"],
                  [(k, v["trips"], v["numerator"], v["denominator"]) for k, v in by.items()])
    ttd = default["time_to_detection_s"]
    if ttd.get("n"):
        out += (f"<p>Time to detection: median {ttd['median']:.0f} s, longest "
                f"{ttd['max']:.0f} s ({ttd['n']} faults).</p>")
    return out


def _truth(workdir: Path) -> dict[str, str]:
    """The truth of each log a labels file names (by file name), where there is one."""
    labels = workdir / "labels.csv"
    if not labels.is_file():
        return {}
    from o2diag.monitor.evaluate import read_labels

    return {p.name: lab.fault or ("aged" if lab.aged else "healthy")
            for p, lab in read_labels(labels)}


def _diagnoses(workdir: Path) -> list[dict[str, Any]]:
    """What ``o2diag diagnose --workdir`` decided, one entry per trip."""
    diag = workdir / "diagnosis.ndjson"
    if not diag.is_file():
        return []
    try:
        return [json.loads(line) for line in diag.read_text(encoding="utf-8").splitlines()
                if line.strip()]
    except (OSError, ValueError) as exc:
        raise FileFormatError(f"{diag}: not a readable result file ({exc})") from None


def _summary(diagnoses: list[dict[str, Any]], meta: dict[str, Any] | None) -> str:
    """The verdicts as ``diagnose`` gave them (never recomputed), and what is weak, first in
    the report."""
    out = _h2("Summary: diagnosed trips")
    warnings = list((meta or {}).get("warnings") or [])
    warnings += list((meta or {}).get("calibration_warnings") or [])
    warnings += [f"{d.get('name', d['file'])}: {w}" for d in diagnoses
                 for w in d.get("warnings", [])]
    if warnings:
        out += ("<div class='missing'><p>Warnings (results are weak where these say):</p><ul>"
                + "".join(f"<li>{_esc(w)}</li>" for w in warnings) + "</ul></div>")
    if meta:
        fit_test = meta.get("closed_loop_fit_percent_test")
        out += ("<p>Model: " + _esc(", ".join(meta.get("inputs", []))) + f" → "
                f"{_esc(meta.get('output'))}; closed-loop fit on its held-out test blocks "
                f"{_fmt(fit_test)} %, on its training data "
                f"{_fmt(meta.get('closed_loop_fit_percent_train'))} %.</p>")
        monitor = meta.get("monitor") or {}
        rule = (monitor.get("config") or {}).get("rule")
        th = (monitor.get("thresholds") or {}).get(rule or "", {})
        if th:
            bound = th.get("bound_by")
            by = ("" if not bound else
                  f"set by {bound if isinstance(bound, str) else json.dumps(bound)}, ")
            out += (f"<p>Default rule {_esc(rule)}; thresholds "
                    f"{_esc(_threshold_words(th.get('values')))} ({_esc(by)}calibrated on "
                    f"{len((monitor.get('data') or {}).get('healthy', []))} healthy "
                    "trips).</p>")
    if not diagnoses:
        return out + _missing("diagnosis.ndjson", "o2diag diagnose MODEL TRIP... --workdir "
                                                  "WORKDIR")
    counts: dict[str, int] = {}
    for d in diagnoses:
        counts[d["verdict"]] = counts.get(d["verdict"], 0) + 1
    out += ("<p>" + f"{len(diagnoses)} trip(s) from "
            f"{len({d['file'] for d in diagnoses})} file(s): "
            + ", ".join(f"{n} {v}" for v, n in sorted(counts.items())) + ".</p>")
    rows = []
    for d in diagnoses:
        codes = ",".join(d.get("dtc", {}).get("codes", []))
        start = d.get("trip_start_s")
        rows.append((d.get("name", d["file"]), None if start is None else f"{start:.1f}",
                     d["verdict"],
                     d.get("pattern"), d.get("rule"), codes or None, d["reason"]))
    return out + _table(["trip", "start [s]", "verdict", "pattern", "rule", "DTC", "reason"],
                        rows, left=7)


def _monitor_sections(workdir: Path, diagnoses: list[dict[str, Any]], cal: Any, tmp: Path
                      ) -> str:
    """Residuals, decision planes and trips, drawn from the trip records ``diagnose --workdir``
    wrote, with the verdicts it gave: nothing is analysed or decided again."""
    from o2diag.monitor.records import load_trip_record
    from o2diag.report.monitor_figures import (
        plot_decision_plane,
        plot_residual_distributions,
        plot_transition_plane,
        plot_trip_timeline,
    )

    diagnoses = [d for d in diagnoses if d.get("record")][:_MAX_TRIPS]
    if not diagnoses:
        return _missing("trip records", "o2diag diagnose MODEL TRIP... --workdir WORKDIR")
    analyses = [load_trip_record(workdir / "trips" / str(d["record"])) for d in diagnoses]
    truth = _truth(workdir)
    labels = [truth.get(Path(str(d["file"])).name, "unlabelled") for d in diagnoses]
    cls = ["healthy" if lab in ("healthy", "aged", "unlabelled") else "faulty"
           for lab in labels]
    out = _h2("Residuals and decisions")
    res = {c: np.concatenate([a.trace.residual[a.trace.evaluable] for a, k in
                              zip(analyses, cls, strict=True) if k == c] or [np.zeros(0)])
           for c in ("healthy", "faulty")}
    out += _figure(plot_residual_distributions({k: v for k, v in res.items() if v.size},
                                               tmp / "residuals.png"),
                   "Fig 5.6: residual distributions of healthy (incl. aged) and faulty trips "
                   "— look for how far the faulty spread leaves the healthy one")
    for rule, title, attr in (("thesis", "Steady closed-loop windows (the thesis's rule)",
                               "steady"),
                              ("residual_events", "Windows after λ events", "events")):
        th = cal.thresholds[rule]["values"]
        wins = {c: [w for a, k in zip(analyses, cls, strict=True) if k == c
                    for w in getattr(a, attr)] for c in ("healthy", "faulty")}
        out += _figure(plot_decision_plane(wins, th["J_mu"], th["J_sigma"],
                                           tmp / f"plane_{rule}.png", title),
                       f"Fig 5.7: decision plane, rule {rule} — a window fails in the upper "
                       "right corner, beyond both thresholds")
    tw = {c: [w for a, k in zip(analyses, cls, strict=True) if k == c
              for w in cal.transition_windows(a)] for c in ("healthy", "faulty")}
    out += _figure(plot_transition_plane(tw, cal.thresholds["transitions"]["values"],
                                         tmp / "transitions.png"),
                   "The default rule: every evaluated fuel cut-off answer of the trips shown "
                   "— healthy answers belong below and left of the thresholds")
    if cal.rule("active").calibrated:
        aw = {c: [w for a, k in zip(analyses, cls, strict=True) if k == c
                  for w in cal.answers(a, "active")] for c in ("healthy", "faulty")}
        out += _figure(plot_transition_plane(aw, cal.thresholds["active"]["values"],
                                             tmp / "active.png",
                                             ("set point stepped lean", "set point stepped rich")),
                       "The active test: every evaluated answer to a set-point step of the "
                       "trips shown — healthy answers belong below and left of the thresholds")
    out += _h2("Trips")
    rows = []
    for a, lab, d in zip(analyses, labels, diagnoses, strict=True):
        est = d["directions"]
        rows.append((a.name, lab, d["verdict"], d["pattern"], d["reason"], d["confidence"],
                     est["rich_to_lean"]["extra_delay_s"], est["rich_to_lean"]["tau_factor"],
                     est["lean_to_rich"]["extra_delay_s"], est["lean_to_rich"]["tau_factor"]))
    out += _table(["trip", "truth", "verdict", "pattern", "reason", "confidence",
                   "R→L ΔT̂ [s]", "R→L k̂", "L→R ΔT̂ [s]", "L→R k̂"], rows, left=5)
    model_rows = []
    for a, d in zip(analyses, diagnoses, strict=True):
        me = d.get("model_estimates") or {}
        if not me.get("stretches"):
            continue
        md = me["directions"]
        mj = me.get("joint") or {}  # absent in diagnoses written before it
        model_rows.append((a.name, "healthy trips" if me.get("calibrated", True)
                           else "none (raw, not used)", me["stretches"], me.get("unexplained_s"),
                           md["rich_to_lean"]["extra_delay_s"], md["rich_to_lean"]["tau_factor"],
                           md["rich_to_lean"]["n"],
                           md["lean_to_rich"]["extra_delay_s"], md["lean_to_rich"]["tau_factor"],
                           md["lean_to_rich"]["n"],
                           *((mj.get(x) or {}).get(k) for x in ("rich_to_lean", "lean_to_rich")
                             for k in ("extra_delay_s", "tau_factor"))))
    if model_rows:
        out += ("<p>Model-based estimates: per direction, the median over the trip's "
                "stretches of the extra dead time and time-constant factor that map the "
                "healthy-sensor model's λ̂ onto the measured λ, against the healthy trips' "
                "own bias (the rules <code>model</code> and <code>combined</code> decide "
                "on them); then the same with both directions fitted together, which names "
                "the directions of a fault they found. <i>Left out</i>: seconds where the "
                "reading lay beyond every value a delay or lag of λ̂ can make (the model "
                "strayed), which take no part. <i>Against</i>: where the model rule is "
                "not calibrated (its model's held-out fit is below <code>model_min_fit</code>) "
                "the estimates are raw, against λ̂ alone, and do not decide.</p>")
        out += _table(["trip", "against", "stretches", "left out [s]", "R→L ΔT̂ [s]", "R→L k̂",
                       "R→L n", "L→R ΔT̂ [s]", "L→R k̂", "L→R n", "R→L ΔT̂ both [s]",
                       "R→L k̂ both", "L→R ΔT̂ both [s]", "L→R k̂ both"], model_rows, left=2)
    share_rows = []
    for a, d in zip(analyses, diagnoses, strict=True):
        rs = d.get("rise_share") or {}  # absent in diagnoses written before it
        dirs = rs.get("directions")
        if not dirs:
            continue
        share_rows.append((a.name, rs["share"], rs["steps"], rs["blocks"],
                           *(dirs[x][k] for x in ("rich_to_lean", "lean_to_rich")
                             for k in ("deviation", "boundary")),
                           ", ".join(x.replace("_", "-") for x in ("rich_to_lean", "lean_to_rich")
                                     if dirs[x]["failed"]) or "none"))
    if share_rows:
        out += ("<p>Rise share in closed loop: the share of the reading's moving steps that "
                "rise in φ = 1/λ, and per direction its deviation toward a sensor slow there "
                "against the rise-share test's boundary (a one-sided lag stretches the moves "
                "in its direction; a dead time, or a lag in both directions, does not move "
                "the share).</p>")
        out += _table(["trip", "share", "steps", "blocks", "R→L deviation", "R→L boundary",
                       "L→R deviation", "L→R boundary", "fails"], share_rows, left=1)
    for a, d in zip(analyses, diagnoses, strict=True):
        img = plot_trip_timeline(a, d, tmp / f"{d['record']}.png")
        out += _figure(img, f"{a.name}: λ, λ̂, residual and the answers the decision judged "
                            f"(red: flagged by it); {d['verdict']} — {d['reason']} — look "
                            "for answers in red and for λ leaving λ̂")
    return out


def build_report(workdir: str | Path, output: str | Path, model_path: str | Path | None = None,
                 channel_map: Any = None) -> Path:
    """Assemble the report of a workdir into one self-contained HTML file, atomically.

    Parameters
    ----------
    workdir : path-like
        Where the stages wrote their results.
    output : path-like
        The HTML file.
    model_path : path-like, optional
        Default ``WORKDIR/model.o2m``.
    channel_map : ChannelMap or path-like, optional
        The training data's channel map (to draw it); default the one stored in the model.
    """
    from o2diag.io import load_measurement
    from o2diag.io.channelmap import as_channel_map, stored_channel_map
    from o2diag.monitor.calibration import Calibration
    from o2diag.narx import load
    from o2diag.narx.modelfile import model_document
    from o2diag.prep import derive_from_map
    from o2diag.report.monitor_figures import plot_drive_traces, plot_normalized

    workdir = Path(workdir)
    if not workdir.is_dir():
        raise FileFormatError(f"{workdir}: no such workdir")
    model_file = Path(model_path) if model_path else workdir / "model.o2m"
    parts = [f"<h1>o2diag report: {_esc(workdir.name)}</h1>",
             f"<p class='note'>o2diag {__version__}; results of the workdir "
             f"{_esc(workdir.name)}.</p>"]
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        meta = doc = cal = None
        if model_file.is_file():
            _, meta = load(model_file)
            doc = model_document(model_file)
            if meta.get("monitor"):
                cal = Calibration.from_dict(meta["monitor"])
            if channel_map is None:
                channel_map = stored_channel_map(meta.get("channel_map"))
        diagnoses = _diagnoses(workdir)  # read once: the summary and the trips show it
        parts.append(_summary(diagnoses, meta))
        # data overview
        parts.append(_h2("Data"))
        training = [workdir / f for f in (meta or {}).get("training_files", [])
                    if (workdir / f).is_file()]
        if training:
            cmap = as_channel_map(channel_map)  # read once for every training file
            for i, path in enumerate(training[:3]):
                rec = derive_from_map(load_measurement(path, cmap, 0.1), cmap)
                parts.append(_figure(plot_drive_traces(rec, tmp / f"train{i}.png",
                                                       f"Training data {path.name}"),
                                     f"Figs 4.2–4.4: training data {path.name} — it "
                                     "must hold the operating points, fuel cut-offs and "
                                     "tip-ins the trips will hold"))
                if i == 0 and meta:
                    parts.append(_figure(plot_normalized(rec, [*meta["inputs"], meta["output"]],
                                                         tmp / "normalized.png", path.name),
                                         "Figs 5.4–5.5: model inputs and output, "
                                         "normalized — look for inputs that move with λ"))
        elif named := list((meta or {}).get("training_files") or []):
            names = ", ".join(str(f) for f in named[:3]) + (" …" if len(named) > 3 else "")
            parts.append(_missing(f"the training data ({names}, named by the model)",
                                  "the report draws the training files that lie in the "
                                  "workdir; copy or link them there"))
        else:
            parts.append(_missing("training data", "o2diag train FILE... -o WORKDIR/model.o2m "
                                  "with the files in WORKDIR"))
        # spectrum and PCA
        parts.append(_h2("Noise and input selection"))
        insp = workdir / "inspect.json"
        if insp.is_file():
            report = _read_json(insp)
            if isinstance(report, dict) and isinstance(report.get("files"), list):
                report = report["files"][0] if report["files"] else {}
            elif isinstance(report, list):  # inspect.json of o2diag 0.1: a list of files
                report = report[0] if report else {}
            lines = report.get("lines") or []
            parts.append(_table(["line [Hz]", "amplitude", "moves with operating point"],
                                [(ln.get("frequency"), ln.get("amplitude"),
                                  ln.get("moves_with_operating_point")) for ln in lines])
                         if lines else "<p>No narrow-band line in λ.</p>")
            pca = report.get("pca")
            if pca and pca.get("table"):
                ratio = pca.get("explained_variance_ratio", [])
                head = ["channel", *(f"PC{i + 1} ({100 * r:.1f} %)"
                                     for i, r in enumerate(ratio[:len(pca["table"][0]) - 1]))]
                parts.append("<p>Table 4.1: loadings of the principal components of the "
                             "candidate inputs (explained variance in brackets)</p>")
                parts.append(_table(head, pca["table"]))
        else:
            parts.append(_missing("inspect.json", "o2diag inspect FILE --workdir WORKDIR"))
        parts.append(_stage_figures(workdir, [
            ("*_spectrum.png", "Fig 4.7: spectrum of λ — a narrow line that moves with engine "
                               "speed is the controller's limit cycle, not noise"),
            ("*_pca_explained.png", "Fig 4.5: explained variance — how many components carry "
                                    "the inputs' variance"),
            ("*_pca_loadings.png", "Fig 4.6: loadings — inputs that point the same way carry "
                                   "the same information")]))
        # linear
        parts.append(_h2("Linear identification (Tables 4.2–4.7)"))
        lin = workdir / "linear.json"
        if lin.is_file():
            rows = _read_json(lin).get("rows", [])
            parts.append(_table(["inputs", "model", "engine-speed range", "fit simulation [%]",
                                 "fit prediction [%]"],
                                [(", ".join(r.get("inputs", [])), r.get("model"),
                                  r.get("range"), r.get("fit_simulation"),
                                  r.get("fit_prediction")) for r in rows], left=3))
        else:
            parts.append(_missing("linear.json", "o2diag linear FILE... --workdir WORKDIR"))
        parts.append(_stage_figures(workdir, [("linear_arx_structure_*.png",
                                               "Fig 4.14: ARX structure selection — the knee "
                                               "where more parameters stop helping"),
                                              ("linear_best_fit_*.png",
                                               "Figs 4.8–4.13: measured against simulated — "
                                               "where the linear model loses λ")]))
        # NARX
        parts.append(_h2("NARX model (Table 4.8, Figs 4.18–4.20)"))
        sweep = workdir / "sweep.json"
        if sweep.is_file():
            rows = _read_json(sweep).get("rows", [])
            parts.append(_table(["#", "R train", "R val", "R test", "MSE", "delay", "hidden",
                                 "trainer", "closed-loop fit test [%]"],
                                [(r["number"], r["r_train"], r["r_validation"], r["r_test"],
                                  r["mse"], r["delay"], "-".join(map(str, r["hidden"])),
                                  r["trainer"], r["closed_loop_fit_test"]) for r in rows]))
        else:
            parts.append(_missing("sweep.json (the Table 4.8 search)",
                                  "o2diag sweep FILE... --workdir WORKDIR"))
        parts.append(_stage_figures(workdir, [("narx_blocks.png", "Figs 4.18–4.19: measured "
                                               "and model output per split — the test block "
                                               "is the one the training never fitted"),
                                              ("narx_regression.png", "Fig 4.20: regression "
                                               "— one-step R; judge the model by the "
                                               "closed-loop fit instead")]))
        parts.append(_h2("Model card"))
        if meta is not None and doc is not None:
            parts.append(_model_card(meta, doc))
        else:
            parts.append(_missing("model.o2m", "o2diag train FILE... -o WORKDIR/model.o2m"))
        # monitor
        parts.append(_h2("Monitor calibration"))
        if cal is not None:
            parts.append(_calibration(cal))
            parts.append(_monitor_sections(workdir, diagnoses, cal, tmp))
        else:
            parts.append(_missing("a calibrated monitor", "o2diag calibrate MODEL HEALTHY... "
                                  "-o WORKDIR/model.o2m"))
        parts.append(_h2("Evaluation"))
        evf = workdir / "evaluation.json"
        if evf.is_file():
            ev = _read_json(evf)
            if "rules" in ev:
                parts.append(_evaluation(ev, "Labelled trips", _grey_zone(cal)))
            else:
                for name, part in ev.items():
                    if isinstance(part, dict) and "rules" in part:
                        parts.append(_evaluation(part, {"files": "The labelled trip files",
                                                        "fleet": "A fresh simulated fleet"}
                                                 .get(name, name), _grey_zone(cal)))
        else:
            parts.append(_missing("evaluation.json", "o2diag evaluate MODEL --labels "
                                  "labels.csv --workdir WORKDIR"))
    heads = re.findall(r"<h2 id='([^']*)'>([^<]*)</h2>", "".join(parts))
    toc = ("<nav><p>" + " · ".join(f"<a href='#{a}'>{t}</a>" for a, t in heads)
           + "</p></nav>")
    parts.insert(2, toc)
    page = ("<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
            f"<title>o2diag report {_esc(workdir.name)}</title><style>{_CSS}</style></head>"
            f"<body>{''.join(parts)}</body></html>\n")
    return write_text(output, page)
