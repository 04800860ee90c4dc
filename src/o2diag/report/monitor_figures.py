"""Figures of the data and of the monitor: drive traces (thesis Figs 4.2–4.4), normalized data
(Figs 5.4–5.5), residual distributions with normal fits (Fig 5.6), the decision plane of
eq. 5.4 (Fig 5.7), the fuel cut-off answers against their thresholds, and a timeline per
trip. Each writes one PNG (or SVG) atomically."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from o2diag.monitor.analysis import TripAnalysis
from o2diag.monitor.reference import DIRECTIONS, TransitionWindow
from o2diag.monitor.windows import ResidualWindow
from o2diag.recording import Recording
from o2diag.report.figures import _canvas, _save

__all__ = ["plot_decision_plane", "plot_drive_traces", "plot_normalized",
           "plot_residual_distributions", "plot_transition_plane", "plot_trip_timeline"]

_TRACES = (("vehicle_speed", "vehicle speed [km/h]"), ("engine_speed", "engine speed [rpm]"),
           ("torque", "torque [N·m]"), ("air_mass", "air mass [mg/stroke]"),
           ("lambda_sensor", "λ [-]"))


def plot_drive_traces(recording: Recording, path: str | os.PathLike[str], title: str) -> Path:
    """The recording's operating points over time (thesis Figs 4.2–4.4 style).

    Parameters
    ----------
    recording : Recording
        A trip or a training measurement.
    path : path-like
        Target image.
    title : str
        What the recording is.
    """
    rows = [(c, label) for c, label in _TRACES if c in recording.channels]
    fig = _canvas(8.0, 1.6 * max(len(rows), 1) + 0.6)
    axes = fig.subplots(len(rows), 1, sharex=True, squeeze=False)[:, 0]
    for ax, (c, label) in zip(axes, rows, strict=True):
        for seg in recording.segments:
            ax.plot(seg.time, seg.data[c], lw=0.6, color="C0")
        ax.set_ylabel(label, fontsize=8)
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title(f"{title} (cf. thesis Figs 4.2–4.4)")
    return _save(fig, path)


def plot_normalized(recording: Recording, channels: Sequence[str],
                    path: str | os.PathLike[str], title: str) -> Path:
    """Channels min-max normalized to [−1, 1] (thesis eq. 4.5; Figs 5.4–5.5).

    Parameters
    ----------
    recording : Recording
        The data.
    channels : sequence of str
        Inputs and output to show.
    path : path-like
        Target image.
    title : str
        What the data are.
    """
    shown = [c for c in channels if c in recording.channels]
    fig = _canvas(8.0, 1.1 + 0.9 * max(len(shown), 1))
    axes = fig.subplots(max(len(shown), 1), 1, sharex=True, squeeze=False)[:, 0]
    for i, (c, ax) in enumerate(zip(shown, axes, strict=False)):  # one strip per channel
        x = recording[c]
        lo, hi = np.nanmin(x), np.nanmax(x)
        scale = (hi - lo) or 1.0
        ax.plot(recording.time, 2 * (x - lo) / scale - 1, lw=0.5, color=f"C{i}")
        ax.set_ylim(-1.1, 1.1)
        ax.set_yticks([-1, 1])
        ax.set_ylabel(c, rotation=0, ha="right", va="center", fontsize=7)
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title(f"{title}, min-max normalized to [−1, 1] (eq. 4.5; cf. Figs 5.4–5.5)",
                      fontsize=9)
    return _save(fig, path)


def plot_residual_distributions(residuals: Mapping[str, np.ndarray],
                                path: str | os.PathLike[str]) -> Path:
    """Histograms of r = λ − λ̂ per trip class with normal fits (thesis Fig 5.6).

    Parameters
    ----------
    residuals : mapping
        Label → residual samples.
    path : path-like
        Target image.
    """
    from scipy.stats import norm

    fig = _canvas(7.0, 4.0)
    ax = fig.add_subplot()
    finite = [v[np.isfinite(v)] for v in residuals.values()]
    both = np.concatenate(finite) if finite else np.zeros(1)
    lim = float(np.percentile(np.abs(both), 99.5)) or 0.05
    bins = np.linspace(-lim, lim, 80)
    for i, (label, r) in enumerate(residuals.items()):
        r = r[np.isfinite(r)]
        if r.size < 2:
            continue
        mu, sd = float(r.mean()), float(r.std())
        ax.hist(r, bins=bins, density=True, alpha=0.35, color=f"C{i}")
        ax.plot(bins, norm.pdf(bins, mu, sd), color=f"C{i}",
                label=f"{label}: μ = {mu:+.4f}, σ = {sd:.4f}")
    ax.set_xlabel("residual r = λ − λ̂ [-]")
    ax.set_ylabel("density [1/λ]")
    ax.legend(fontsize=7)
    ax.set_title("Residual distributions with normal fits (cf. thesis Fig 5.6)")
    return _save(fig, path)


def plot_decision_plane(windows: Mapping[str, Sequence[ResidualWindow]],
                        j_mu: float | None, j_sigma: float | None,
                        path: str | os.PathLike[str], title: str) -> Path:
    """Residual windows in the |μ_r|–σ_r plane with J_μ and J_σ (eq. 5.4; thesis Fig 5.7).

    Parameters
    ----------
    windows : mapping
        Label → windows.
    j_mu, j_sigma : float or None
        Thresholds (None: not calibrated).
    path : path-like
        Target image.
    title : str
        Which windows (steady or after events).
    """
    fig = _canvas(6.0, 4.5)
    ax = fig.add_subplot()
    for i, (label, ws) in enumerate(windows.items()):
        if ws:
            ax.scatter([abs(w.mean) for w in ws], [w.std for w in ws], s=6, alpha=0.6,
                       color=f"C{i}", label=label)
    if j_mu is not None and j_sigma is not None:
        ax.axvline(j_mu, color="k", ls="--", lw=0.8)
        ax.axhline(j_sigma, color="k", ls="--", lw=0.8)
        ax.annotate("fault region", (j_mu, j_sigma), xytext=(6, 6), textcoords="offset points",
                    fontsize=8)
    ax.set_xscale("symlog", linthresh=1e-3)
    mus = [abs(w.mean) for ws in windows.values() for w in ws]
    sds = [w.std for ws in windows.values() for w in ws if w.std > 0]
    right = max([*mus, j_mu or 0.0, 1e-3]) * 2.5  # room for the thresholds and their label
    ax.set_xlim(0.0, right)  # |μ_r| is never negative
    if sds or j_sigma:
        ax.set_ylim(min([*sds, j_sigma or np.inf]) / 1.5, max([*sds, j_sigma or 0.0]) * 2.5)
    ax.set_yscale("log")
    ax.set_xlabel("|μ_r| [-]")
    ax.set_ylabel("σ_r [-]")
    ax.legend(fontsize=7)
    ax.set_title(f"{title}\nJ_μ ≤ |μ_r| and J_σ ≤ σ_r (eq. 5.4; cf. Fig 5.7)", fontsize=9)
    return _save(fig, path)


def plot_transition_plane(windows: Mapping[str, Sequence[TransitionWindow]],
                          thresholds: Mapping[str, Any] | None,
                          path: str | os.PathLike[str],
                          edges: tuple[str, str] = ("cut-off entry", "cut-off exit")) -> Path:
    """Answers to fuel cut-offs (or to set-point steps): extra dead time against time-constant
    factor per direction, with the rule's thresholds.

    Parameters
    ----------
    windows : mapping
        Label → the trips' evaluated answers.
    thresholds : mapping or None
        Per direction ``{"extra_delay_s": J, "tau_factor": J}``.
    path : path-like
        Target image.
    edges : (str, str)
        What makes λ rise and fall, for the titles.
    """
    fig = _canvas(9.0, 4.2)
    axes = fig.subplots(1, 2, sharey=True)
    for ax, d in zip(axes, DIRECTIONS, strict=True):
        for i, (label, ws) in enumerate(windows.items()):
            mine = [w for w in ws if w.direction == d]
            if mine:
                ax.scatter([w.tau_factor for w in mine], [w.extra_delay for w in mine], s=8,
                           alpha=0.6, color=f"C{i}", label=label)
        if thresholds:
            ax.axvline(thresholds[d]["tau_factor"], color="k", ls="--", lw=0.8)
            ax.axhline(thresholds[d]["extra_delay_s"], color="k", ls="--", lw=0.8)
        ax.set_xlabel("time-constant factor f = k̂ [-]")
        what = f"λ rising, {edges[0]}" if d == DIRECTIONS[0] else f"λ falling, {edges[1]}"
        ax.set_title(f"{d.replace('_', '-')} ({what})", fontsize=9)
    axes[0].set_ylabel("extra dead time e = ΔT̂ [s]")
    if axes[1].get_legend_handles_labels()[0]:  # no answers, no legend
        axes[1].legend(fontsize=7)
    fig.suptitle("Fuel cut-off answers against the thresholds (fault: e ≥ J_delay or "
                 "f ≥ J_factor)", fontsize=10)
    return _save(fig, path)


def plot_trip_timeline(analysis: TripAnalysis, diagnosis: Mapping[str, Any],
                       path: str | os.PathLike[str]) -> Path:
    """λ, λ̂, residual with its evaluable samples, and the answers the decision judged over
    one trip, in red where the decision flagged them, with the verdict.

    The flags are the diagnosis's own (``windows``, :func:`~o2diag.monitor.diagnose.
    decided_windows`), never recomputed from a model file's current thresholds; a diagnosis
    that stored none shows no answers and says so.

    Parameters
    ----------
    analysis : TripAnalysis
        The trip.
    diagnosis : mapping
        Its :func:`~o2diag.monitor.diagnose.diagnose` object.
    path : path-like
        Target image.
    """
    tr = analysis.trace
    fig = _canvas(9.0, 6.0)
    ax1, ax2, ax3 = fig.subplots(3, 1, sharex=True)
    ax1.plot(tr.time, tr.measured, lw=0.5, label="λ measured", color="C0")
    ax1.plot(tr.time, tr.predicted, lw=0.5, label="λ̂ closed-loop NARX", color="C1")
    both = np.r_[tr.measured, tr.predicted]
    both = both[np.isfinite(both)]
    if both.size:  # every reading in view (a reading far from 1 is the finding), clamps cut
        lo = float(np.percentile(both, 0.2))
        hi = min(2.1, float(np.percentile(both, 99.8)))
        pad = 0.05 * max(hi - lo, 0.02)
        ax1.set_ylim(lo - pad, max(hi, lo + 0.02) + pad)
    ax1.set_ylabel("λ [-]")
    ax1.legend(fontsize=7, loc="upper right")
    ax2.plot(tr.time, tr.residual, lw=0.5, color="C2")
    ev = tr.evaluable
    ax2.fill_between(tr.time, 0, 1, where=~ev, transform=ax2.get_xaxis_transform(),
                     color="0.85", lw=0, label="not evaluated")
    ax2.set_ylabel("r = λ − λ̂ [-]")
    ax2.legend(fontsize=7, loc="upper right")
    stored = diagnosis.get("windows")
    answers = [w for w in stored or [] if w.get("tau_factor") is not None
               and w.get("extra_delay_s") is not None]
    for d, marker in zip(DIRECTIONS, ("^", "v"), strict=True):
        mine = [w for w in answers if w["direction"] == d]
        if not mine:
            continue
        fail = [bool(w["failed"]) for w in mine]
        times = [w["time"] for w in mine]
        ax3.scatter(times, [w["tau_factor"] for w in mine], marker=marker, s=14,
                    c=["C3" if f else "C0" for f in fail], label=f"f {d.replace('_', '-')}")
        ax3.scatter(times, [1 + w["extra_delay_s"] / 0.1 for w in mine],
                    marker=marker, s=14, facecolors="none",
                    edgecolors=["C3" if f else "0.4" for f in fail])
    ax3.set_ylabel("f (filled), 1 + e/0.1 s (open)", fontsize=8)
    ax3.set_xlabel("time [s]")
    if answers:
        ax3.legend(fontsize=7, loc="upper right")
    else:
        ax3.text(0.5, 0.5, "no judged answer" if stored is not None
                 else "the diagnosis stored no judged answers", transform=ax3.transAxes,
                 ha="center", va="center", fontsize=8, color="0.4")
    verdict = diagnosis["verdict"] + (f", {diagnosis['pattern']}" if diagnosis.get("pattern")
                                      else "")
    ax1.set_title(f"{analysis.name}: {verdict} (red: answers the decision flagged)",
                  fontsize=10)
    return _save(fig, path)
