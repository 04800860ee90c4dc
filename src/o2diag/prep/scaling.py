"""Scalers fitted on training data and stored with a model (thesis eq. 4.4, 4.5).

Thin subclasses of scikit-learn's scalers (fit / transform / inverse_transform; NaN is ignored
in fit) that save to and load from plain JSON-ready dicts.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sklearn.preprocessing import MinMaxScaler as _MinMax
from sklearn.preprocessing import StandardScaler as _Standard

from o2diag.exceptions import ParameterError

__all__ = ["MinMaxScaler", "ZScoreScaler", "scaler_from_dict"]


class ZScoreScaler(_Standard):
    """z-score normalisation x' = (x − mean) / std (thesis eq. 4.4), per column."""

    def to_dict(self) -> dict[str, Any]:
        """The fitted scaler as a JSON-ready dict."""
        return {"kind": "zscore", "mean": self.mean_.tolist(), "scale": self.scale_.tolist()}


class MinMaxScaler(_MinMax):
    """Min-max normalisation onto ``feature_range`` (thesis eq. 4.5: [0, 1]; MATLAB's
    mapminmax: [−1, 1]), per column."""

    def to_dict(self) -> dict[str, Any]:
        """The fitted scaler as a JSON-ready dict."""
        return {"kind": "minmax", "feature_range": list(self.feature_range),
                "data_min": self.data_min_.tolist(), "data_max": self.data_max_.tolist()}


def scaler_from_dict(data: dict[str, Any]) -> ZScoreScaler | MinMaxScaler:
    """A fitted scaler from :meth:`ZScoreScaler.to_dict` or :meth:`MinMaxScaler.to_dict`.

    Parameters
    ----------
    data : dict
        The saved scaler.
    """
    kind = data.get("kind")
    if kind == "zscore":
        mean = np.asarray(data["mean"], dtype=np.float64)
        scale = np.asarray(data["scale"], dtype=np.float64)
        if mean.shape != scale.shape or mean.ndim != 1:
            raise ParameterError("z-score scaler: mean and scale must be equal-length lists")
        z = ZScoreScaler()
        z.mean_, z.scale_, z.var_ = mean, scale, scale ** 2
        z.n_features_in_ = mean.size
        z.n_samples_seen_ = 0
        return z
    if kind == "minmax":
        lo = np.asarray(data["data_min"], dtype=np.float64)
        hi = np.asarray(data["data_max"], dtype=np.float64)
        fr = tuple(float(v) for v in data["feature_range"])
        if lo.shape != hi.shape or lo.ndim != 1 or len(fr) != 2:
            raise ParameterError("min-max scaler: data_min, data_max and feature_range malformed")
        m = MinMaxScaler(feature_range=fr)
        m.fit(np.vstack([lo, hi]))
        return m
    raise ParameterError(f"unknown scaler kind {kind!r}; expected 'zscore' or 'minmax'")
