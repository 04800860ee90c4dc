"""Figures of the early stages: spectrum with its lines (Fig 4.7), PCA explained variance
(Fig 4.5) and loading plot PC1 vs PC2 (Fig 4.6), ARX structure selection (Fig 4.14), measured
against simulated (Figs 4.8–4.13). Each writes one PNG (or SVG) atomically."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from o2diag._files import atomic_path
from o2diag.prep.spectrum import Line, Spectrum
from o2diag.select.pca import PCAResult

__all__ = ["plot_best_fit", "plot_explained_variance", "plot_loadings", "plot_narx_splits",
           "plot_regression", "plot_spectrum", "plot_structure_search"]


def _canvas(width: float, height: float) -> Any:
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), layout="constrained")


def _figure(width: float = 7.0, height: float = 4.0) -> tuple[Any, Any]:
    fig = _canvas(width, height)
    return fig, fig.add_subplot()


def _save(fig: Any, path: str | os.PathLike[str]) -> Path:
    target = Path(path)
    with atomic_path(target) as tmp:
        fig.savefig(tmp, dpi=110)
    return target


def plot_spectrum(spectrum: Spectrum, lines: list[Line], path: str | os.PathLike[str],
                  title: str = "Amplitude spectrum", unit: str = "-") -> Path:
    """Amplitude spectrum with the detected lines marked (thesis Fig 4.7).

    Parameters
    ----------
    spectrum : Spectrum
        From :mod:`o2diag.prep.spectrum`.
    lines : list of Line
        Detected lines.
    path : path-like
        Target image.
    title : str
        Figure title.
    unit : str
        Unit of the signal.
    """
    fig, ax = _figure()
    ax.semilogy(spectrum.frequency[1:], spectrum.amplitude[1:], lw=0.8, label="amplitude")
    for ln in lines:
        moving = {True: ", moves with operating point", False: ", fixed",
                  None: ""}[ln.moves_with_operating_point]
        ax.axvline(ln.frequency, color="C3", ls="--", lw=0.8)
        ax.annotate(f"{ln.frequency:.2f} Hz{moving}", (ln.frequency, ln.amplitude),
                    fontsize=8, xytext=(4, 4), textcoords="offset points")
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel(f"amplitude [{unit}]")
    ax.set_title(f"{title} (cf. thesis Fig 4.7)")
    return _save(fig, path)


def plot_explained_variance(result: PCAResult, path: str | os.PathLike[str]) -> Path:
    """Explained variance per principal component and cumulative (thesis Fig 4.5).

    Parameters
    ----------
    result : PCAResult
        From :func:`o2diag.select.principal_components`.
    path : path-like
        Target image.
    """
    import numpy as np

    fig, ax = _figure()
    k = np.arange(1, result.explained_variance_ratio.size + 1)
    ax.bar(k, 100 * result.explained_variance_ratio, label="per component")
    ax.plot(k, 100 * np.cumsum(result.explained_variance_ratio), "o-", color="C1",
            label="cumulative")
    ax.set_xlabel("principal component")
    ax.set_ylabel("explained variance [%]")
    ax.set_title("PCA of the candidate inputs (cf. thesis Fig 4.5)")
    ax.legend()
    return _save(fig, path)


def plot_loadings(result: PCAResult, path: str | os.PathLike[str]) -> Path:
    """Loading plot PC1 vs PC2 (thesis Fig 4.6).

    Parameters
    ----------
    result : PCAResult
        From :func:`o2diag.select.principal_components`.
    path : path-like
        Target image.
    """
    fig, ax = _figure(6.0, 6.0)
    for i, name in enumerate(result.channels):
        x, y = result.loadings[i, 0], result.loadings[i, 1]
        ax.arrow(0, 0, x, y, head_width=0.02, length_includes_head=True, color="C0")
        ax.annotate(name, (x, y), fontsize=8)
    ax.axhline(0, color="0.7", lw=0.5)
    ax.axvline(0, color="0.7", lw=0.5)
    ev = 100 * result.explained_variance_ratio
    ax.set_xlabel(f"PC1 loading ({ev[0]:.1f} %)")
    ax.set_ylabel(f"PC2 loading ({ev[1]:.1f} %)")
    ax.set_xlim(-1, 1)
    ax.set_ylim(-1, 1)
    ax.set_title("Loadings PC1 vs PC2 (cf. thesis Fig 4.6)")
    return _save(fig, path)


def plot_structure_search(search: Any, path: str | os.PathLike[str],
                          title: str = "ARX structure selection") -> Path:
    """Unexplained output variance against the number of parameters, with the picks by
    validation fit, AIC and MDL marked (thesis Fig 4.14).

    Parameters
    ----------
    search : StructureSearch
        From :func:`o2diag.ident.arx_structure_search`.
    path : path-like
        Target image.
    title : str
        Figure title.
    """
    import numpy as np

    fig, ax = _figure()
    npar = np.asarray(search.n_parameters)
    unexplained = 100 * np.asarray(search.unexplained)
    best = {}
    for k in np.unique(npar):
        sel = np.flatnonzero(npar == k)
        best[int(k)] = float(unexplained[sel].min())
    ax.plot(list(best), list(best.values()), "o-", ms=3, color="C0",
            label="best per number of parameters")
    for label, pick, color in (("best validation fit", search.best_fit, "C2"),
                               ("AIC", search.best_aic, "C1"), ("MDL", search.best_mdl, "C3")):
        i = search.structures.index(pick)
        na, nb, nk = pick
        ax.plot(npar[i], unexplained[i], "s", ms=9, mfc="none", mew=2, color=color,
                label=f"{label}: na={na}, nb={nb}, nk={nk[0] if len(set(nk)) == 1 else nk}")
    ax.set_xlabel("number of parameters")
    ax.set_ylabel("unexplained output variance [%]")
    ax.set_title(f"{title} (cf. thesis Fig 4.14)", fontsize=9)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_best_fit(time: Any, measured: Any, simulated: dict[str, Any],
                  path: str | os.PathLike[str], title: str = "Measured and simulated",
                  unit: str = "z-score") -> Path:
    """Measured output against each model's free-run simulation (thesis Figs 4.8–4.13).

    Parameters
    ----------
    time : array
        Time stamps of the validation samples. [s]
    measured : array
        Measured output.
    simulated : dict of str to array
        Simulated output per model name.
    path : path-like
        Target image.
    title : str
        Figure title.
    unit : str
        Unit of the output axis.
    """
    import numpy as np

    from o2diag.ident import fit_percent

    fig, ax = _figure(9.0, 4.0)
    x = np.arange(len(measured))
    ax.plot(x, measured, color="k", lw=0.8, label="measured")
    for name, y in simulated.items():
        ax.plot(x, y, lw=0.8, label=f"{name}: fit {fit_percent(measured, y):.1f} %")
    ax.set_xlabel(f"validation sample (stretches joined; {len(time)} samples)")
    ax.set_ylabel(f"output [{unit}]")
    ax.set_title(f"{title} (cf. thesis Figs 4.8–4.13)", fontsize=9)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_narx_splits(splits: dict[str, tuple[Any, Any]], path: str | os.PathLike[str],
                     unit: str = "-") -> Path:
    """Measured output against the NARX's one-step output on each block (thesis Figs
    4.18–4.19).

    Parameters
    ----------
    splits : dict of str to (measured, predicted)
        Per block (``train``, ``val``, ``test``) the measured and model outputs.
    path : path-like
        Target image.
    unit : str
        Unit of the output.
    """
    fig = _canvas(9.0, 2.6 * len(splits))
    axes = fig.subplots(len(splits), 1, squeeze=False)[:, 0]
    for ax, (name, (y, p)) in zip(axes, splits.items(), strict=True):
        ax.plot(y, color="k", lw=0.7, label="measured")
        ax.plot(p, color="C0", lw=0.7, label="NARX (one step)")
        ax.set_ylabel(f"{name} [{unit}]")
        ax.legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("sample")
    fig.suptitle("NARX response per block (cf. thesis Figs 4.18–4.19)", fontsize=10)
    return _save(fig, path)


def plot_regression(splits: dict[str, tuple[Any, Any]], path: str | os.PathLike[str]) -> Path:
    """Model output against measured output with the correlation R per block (thesis
    Fig 4.20).

    Parameters
    ----------
    splits : dict of str to (measured, predicted)
        Per block the measured and model outputs.
    path : path-like
        Target image.
    """
    import numpy as np

    fig = _canvas(3.2 * len(splits), 3.4)
    axes = fig.subplots(1, len(splits), squeeze=False)[0]
    for ax, (name, (y, p)) in zip(axes, splits.items(), strict=True):
        r = float(np.corrcoef(y, p)[0, 1]) if len(y) > 2 else float("nan")
        ax.plot(y, p, ".", ms=1.5, alpha=0.5)
        lo, hi = float(np.min(y)), float(np.max(y))
        ax.plot([lo, hi], [lo, hi], color="C3", lw=0.8)
        ax.set_title(f"{name}: R = {r:.3f}", fontsize=9)
        ax.set_xlabel("measured")
    axes[0].set_ylabel("NARX output")
    fig.suptitle("Regression (cf. thesis Fig 4.20)", fontsize=10)
    return _save(fig, path)
