"""PCA on the correlation matrix (thesis Table 4.1, Figs 4.5–4.6) and an output-aware ranking.

PCA looks only at the inputs: it shows which candidates carry the same information (PC1 of the
thesis loads air, fuel, torque, MAF, throttle, rail and manifold pressure; PC2 engine and
vehicle speed; PC3 the λ controller). Whether an input helps predict λ is a different
question, so :func:`rank_inputs` ranks candidates by their lagged correlation with λ and says
why. The λ controller output carries the measured λ back (DESIGN.md §2.2): it is ranked, and
flagged.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from o2diag.exceptions import ParameterError
from o2diag.recording import Recording

__all__ = ["CANDIDATE_INPUTS", "InputRank", "PCAResult", "principal_components", "rank_inputs"]

#: The thesis's candidate inputs (DESIGN.md §2.2), in its order.
CANDIDATE_INPUTS = ("vehicle_speed", "engine_speed", "torque", "air_mass", "fuel_mass", "maf",
                    "rail_pressure", "manifold_pressure", "manifold_temperature", "throttle",
                    "lambda_controller")

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PCAResult:
    """Principal components of standardized inputs.

    Attributes
    ----------
    channels : the inputs, in the loadings' row order
    explained_variance_ratio : per component [-]
    loadings : eigenvectors, shape (n_channels, n_components)
    n_samples : samples used (rows with any NaN dropped)
    dropped : channels left out (constant or missing), with the reason
    """

    channels: tuple[str, ...]
    explained_variance_ratio: FloatArray
    loadings: FloatArray
    n_samples: int
    dropped: dict[str, str] = field(default_factory=dict)

    def n_components_for(self, share: float = 0.9) -> int:
        """Smallest number of components explaining at least ``share`` of the variance.

        Parameters
        ----------
        share : float
            Cumulative share wanted. [-]
        """
        return int(np.searchsorted(np.cumsum(self.explained_variance_ratio), share) + 1)

    def table(self, n_components: int = 3) -> list[list[Any]]:
        """Rows in the layout of thesis Table 4.1: channel, PC1 … PCk loadings; last row the
        explained variance [%].

        Parameters
        ----------
        n_components : int
            Number of components shown.
        """
        k = min(n_components, self.loadings.shape[1])
        rows: list[list[Any]] = [[c, *np.round(self.loadings[i, :k], 3).tolist()]
                                 for i, c in enumerate(self.channels)]
        rows.append(["explained %", *np.round(100 * self.explained_variance_ratio[:k],
                                              1).tolist()])
        return rows

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return {"channels": list(self.channels),
                "explained_variance_ratio": self.explained_variance_ratio.tolist(),
                "loadings": self.loadings.tolist(), "n_samples": self.n_samples,
                "dropped": dict(self.dropped)}


def principal_components(recording: Recording, channels: tuple[str, ...] | list[str] | None
                         = None, n_components: int | None = None) -> PCAResult:
    """PCA on the correlation matrix of the inputs (standardized data, scikit-learn's PCA).

    Parameters
    ----------
    recording : Recording
        The data.
    channels : sequence of str, optional
        Inputs; default the :data:`CANDIDATE_INPUTS` present.
    n_components : int, optional
        Components kept; default all.

    Notes
    -----
    Each loading vector's sign is fixed so that its largest entry is positive (PCA leaves it
    free), which makes results comparable between runs.
    """
    from sklearn.decomposition import PCA
    from sklearn.preprocessing import StandardScaler

    wanted = list(channels) if channels is not None else [c for c in CANDIDATE_INPUTS
                                                          if c in recording.channels]
    dropped: dict[str, str] = {}
    usable = []
    for c in wanted:
        if c not in recording.channels:
            dropped[c] = "not in the recording"
            continue
        x = recording[c]
        if np.nanstd(x) <= 1e-12 * max(1.0, float(np.nanmax(np.abs(x)))):
            dropped[c] = "constant"
            continue
        usable.append(c)
    if len(usable) < 2:
        raise ParameterError(f"PCA needs at least two varying inputs; have {usable} "
                             f"(dropped: {dropped})")
    matrix = np.column_stack([recording[c] for c in usable])
    matrix = matrix[np.all(np.isfinite(matrix), axis=1)]
    if matrix.shape[0] <= len(usable):
        raise ParameterError(f"PCA needs more complete samples ({matrix.shape[0]}) than "
                             f"inputs ({len(usable)})")
    z = StandardScaler().fit_transform(matrix)
    pca = PCA(n_components=n_components, svd_solver="full").fit(z)
    loadings = pca.components_.T.copy()
    for j in range(loadings.shape[1]):
        if loadings[np.argmax(np.abs(loadings[:, j])), j] < 0:
            loadings[:, j] *= -1
    return PCAResult(tuple(usable), pca.explained_variance_ratio_.copy(), loadings,
                     matrix.shape[0], dropped)


@dataclass(frozen=True)
class InputRank:
    """One candidate input's relation to the output.

    Attributes
    ----------
    channel : the input
    correlation : largest |correlation| of the input with the output over the lags [-]
    lag : lag of that correlation; positive means the input leads [s]
    reason : one line saying why it ranks where it does
    """

    channel: str
    correlation: float
    lag: float
    reason: str


def _lagged_correlation(x: FloatArray, y: FloatArray, max_lag: int) -> tuple[float, int]:
    best, best_lag = 0.0, 0
    for lag in range(max_lag + 1):
        a, b = x[: x.size - lag], y[lag:]
        ok = np.isfinite(a) & np.isfinite(b)
        if ok.sum() < 10 or np.std(a[ok]) == 0 or np.std(b[ok]) == 0:
            continue
        r = float(np.corrcoef(a[ok], b[ok])[0, 1])
        if abs(r) > abs(best):
            best, best_lag = r, lag
    return best, best_lag


def rank_inputs(recording: Recording, output: str = "lambda_sensor",
                candidates: tuple[str, ...] | list[str] | None = None, max_lag: float = 1.0,
                ) -> list[InputRank]:
    """Rank candidate inputs by their lagged correlation with the output, strongest first.

    Correlations are of first differences within each segment (the dynamics, not the
    operating point), for input leads of 0 … ``max_lag``.

    Parameters
    ----------
    recording : Recording
        The data.
    output : str
        The modelled output (sensor λ).
    candidates : sequence of str, optional
        Inputs; default the :data:`CANDIDATE_INPUTS` present.
    max_lag : float
        Largest lead of the input over the output considered. [s]
    """
    names = [c for c in (candidates or CANDIDATE_INPUTS) if c in recording.channels
             and c != output]
    lags = round(max_lag / recording.raster)
    ranks = []
    for c in names:
        xs = [np.diff(v) for v in recording.segment_values(c)]
        ys = [np.diff(v) for v in recording.segment_values(output)]
        x = np.concatenate([np.r_[v, np.full(lags, np.nan)] for v in xs])
        y = np.concatenate([np.r_[v, np.full(lags, np.nan)] for v in ys])
        r, lag = _lagged_correlation(x, y, lags)
        lead = lag * recording.raster
        reason = f"|r| = {abs(r):.2f} with Δ{output} when leading by {lead:.2f} s"
        if c == "lambda_controller":
            reason += ("; caution: it is computed from the measured λ and can carry a fault "
                       "back into the prediction")
        elif abs(r) < 0.05:
            reason += "; little linear relation to the output's changes"
        ranks.append(InputRank(c, abs(r), lead, reason))
    return sorted(ranks, key=lambda rk: -rk.correlation)
