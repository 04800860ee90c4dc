"""The linear baselines the NARX benchmarks compare with, fitted and simulated one way."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from o2diag.ident import ARX, N4SID, ImpulseResponse
from o2diag.ident.structure import arx_structure_search
from o2diag.prep import ZScoreScaler


def linear_simulations(u_tr: Sequence[np.ndarray], y_tr: Sequence[np.ndarray],
                       u_te: Sequence[np.ndarray], y_te: Sequence[np.ndarray],
                       n4sid: bool = True, arx: bool = True, impulse_nk: Sequence[int] = (0,)
                       ) -> dict[str, list[np.ndarray]]:
    """ARX (structure by validation fit on the training data's last 30 %), N4SID (SSARX) and a
    20-tap impulse response, fitted on z-scored training data, each test stretch simulated
    with its initial state estimated (MATLAB compare's default); results in output units.
    ``n4sid=False`` / ``arx=False`` leave those out (the ARX's structure search is the slow
    part). ``impulse_nk``: per entry nk, an impulse response on taps nk … 19 (0: the 20-tap
    one, ``impulse(20)``; 1: ``impulse(1-19)``, without the present sample)."""
    sx = ZScoreScaler().fit(np.vstack(u_tr))
    sy = ZScoreScaler().fit(np.concatenate(y_tr)[:, None])
    ue = [sx.transform(u) for u in u_tr]
    ye = [sy.transform(y[:, None])[:, 0] for y in y_tr]
    ut = [sx.transform(u) for u in u_te]
    yt = [sy.transform(y[:, None])[:, 0] for y in y_te]
    models: dict[str, Any] = {}
    if arx:
        cut = [int(0.7 * y.size) for y in ye]
        search = arx_structure_search([u[:c] for u, c in zip(ue, cut, strict=True)],
                                      [y[:c] for y, c in zip(ye, cut, strict=True)],
                                      [u[c:] for u, c in zip(ue, cut, strict=True)],
                                      [y[c:] for y, c in zip(ye, cut, strict=True)],
                                      na=range(1, 6), nb=range(1, 6), nk=range(0, 6))
        na, nb, nk = search.best_fit
        models[f"ARX({na}, {nb}, {nk[0]})"] = ARX(na, nb, list(nk))
    if n4sid:
        models["N4SID"] = N4SID("auto", max_order=8, method="ssarx")
    for nk in impulse_nk:
        models["impulse(20)" if nk == 0 else f"impulse({nk}-19)"] = ImpulseResponse(
            length=20 - nk, nk=nk)
    out = {}
    for name, model in models.items():
        model.fit(ue, ye)
        out[name] = [sy.inverse_transform(s[:, None])[:, 0]
                     for s in model.simulate(ut, yt, initial="estimate")]
    return out
