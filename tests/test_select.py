import numpy as np
import pytest

from o2diag.exceptions import ParameterError
from o2diag.recording import Recording
from o2diag.select import principal_components, rank_inputs


def test_pca_recovers_known_loadings_and_variances():
    """Data built from a known correlation matrix: the PCA returns its eigenvectors and
    eigenvalue shares."""
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.standard_normal((4, 4)))
    eig = np.array([2.2, 1.2, 0.45, 0.15])  # sums to 4: a correlation matrix's trace
    corr = q @ np.diag(eig) @ q.T
    d = np.sqrt(np.diag(corr))
    corr = corr / np.outer(d, d)  # exact unit diagonal
    w, v = np.linalg.eigh(corr)
    w, v = w[::-1], v[:, ::-1]
    x = rng.multivariate_normal(np.zeros(4), corr, size=200_000) * [1, 10, 0.1, 3] + [1, 2, 3, 4]
    names = ["a", "b", "c", "d"]
    rec = Recording.from_arrays(np.arange(x.shape[0]) * 0.1, dict(zip(names, x.T, strict=True)),
                                dict.fromkeys(names, "-"))
    res = principal_components(rec, names)
    np.testing.assert_allclose(res.explained_variance_ratio, w / w.sum(), atol=0.01)
    for j in range(3):
        assert abs(abs(res.loadings[:, j] @ v[:, j]) - 1) < 2e-3
    assert res.n_components_for(0.9) == 3 if (w[:2].sum() / 4) < 0.9 else 2
    table = res.table(3)
    assert table[-1][0] == "explained %" and len(table) == 5


def test_pca_drops_constant_inputs_and_needs_two():
    t = np.arange(100) * 0.1
    rec = Recording.from_arrays(t, {"a": np.sin(t), "b": np.ones(100), "c": np.cos(t)},
                                dict.fromkeys("abc", "-"))
    res = principal_components(rec, ["a", "b", "c"])
    assert res.dropped == {"b": "constant"}
    with pytest.raises(ParameterError, match="at least two varying inputs"):
        principal_components(rec, ["a", "b"])


def test_ranking_finds_the_input_that_drives_the_output():
    rng = np.random.default_rng(2)
    n = 5000
    driver = np.cumsum(rng.standard_normal(n))
    other = np.cumsum(rng.standard_normal(n))
    lam = np.r_[np.zeros(3), driver[:-3]] * 0.01 + 1  # driver leads by 3 samples
    rec = Recording.from_arrays(np.arange(n) * 0.1,
                                {"fuel_mass": driver, "throttle": other, "lambda_sensor": lam,
                                 "lambda_controller": 1 + 0.001 * other},
                                {"fuel_mass": "mg/stroke", "throttle": "%",
                                 "lambda_sensor": "-", "lambda_controller": "-"})
    ranks = rank_inputs(rec)
    assert ranks[0].channel == "fuel_mass"
    assert ranks[0].lag == pytest.approx(0.3)
    assert ranks[0].correlation > 0.9
    ctrl = next(r for r in ranks if r.channel == "lambda_controller")
    assert "caution" in ctrl.reason
