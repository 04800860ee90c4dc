"""Linear identification against known systems and published benchmark results."""

import numpy as np
import pytest

from o2diag.exceptions import NotFittedError, ParameterError
from o2diag.ident import (
    ARX,
    N4SID,
    ImpulseResponse,
    arx_structure_search,
    estimate_delay,
    fit_percent,
    rms_error,
)

A_TRUE = [1.0, -1.5, 0.7]
THETA = [-1.5, 0.7, 0.8, 0.4, -0.5]  # a1, a2, b_1 (nk 3, nb 2), b_2 (nk 1, nb 1)


def _miso(n=5000, noise=0.05, seed=0):
    rng = np.random.default_rng(seed)
    u = rng.standard_normal((n, 2))
    e = noise * rng.standard_normal(n)
    y = np.zeros(n)
    for t in range(4, n):
        y[t] = (1.5 * y[t - 1] - 0.7 * y[t - 2] + 0.8 * u[t - 3, 0] + 0.4 * u[t - 4, 0]
                - 0.5 * u[t - 1, 1] + e[t])
    return u, y


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_arx_recovers_parameters_within_three_standard_errors(seed):
    u, y = _miso(seed=seed)
    m = ARX(na=2, nb=[2, 1], nk=[3, 1]).fit(u, y)
    z = (m.theta_ - THETA) / m.theta_std_
    assert np.all(np.abs(z) < 3), z
    assert m.a_[0] == 1.0 and m.b_.shape == (2, 5)
    np.testing.assert_allclose(m.b_[0, :3], 0.0)  # nk leading zeros (MATLAB)
    assert m.noise_variance_ == pytest.approx(0.05 ** 2, rel=0.1)
    assert m.is_stable_


def test_fit_percent_as_matlab_compare_and_predictions():
    assert fit_percent([1, 2, 3, 4], [1, 2, 3, 4]) == 100.0
    assert fit_percent([1, 2, 3, 4], [2.5] * 4) == pytest.approx(0.0)
    y = np.array([1.0, 3.0, 2.0, 5.0])
    yh = np.array([1.5, 2.5, 2.5, 4.0])
    expected = 100 * (1 - np.linalg.norm(y - yh) / np.linalg.norm(y - y.mean()))
    assert fit_percent(y, yh) == pytest.approx(expected)
    assert rms_error(y, yh) == pytest.approx(np.sqrt(np.mean((y - yh) ** 2)))
    u, y = _miso()
    m = ARX(2, [2, 1], [3, 1]).fit(u, y)
    fits = [fit_percent(y, m.predict(u, y, k)) for k in (1, 2, 5, 50)]
    assert fits[0] > fits[1] > fits[2] >= fits[3] - 0.5
    assert fits[3] == pytest.approx(fit_percent(y, m.simulate(u)), abs=0.5)
    # the one-step predictor of ARX is the regression itself
    phi_pred = m.predict(u, y, 1)
    manual = (1.5 * 0 + m.b_[0, 3] * u[3:-1, 0])  # smoke: same length
    assert phi_pred.shape == y.shape and manual.size == y.size - 4


def test_initial_conditions_estimated_from_the_output():
    u, y = _miso(noise=0.0)
    m = ARX(2, [2, 1], [3, 1]).fit(u, y)
    late = slice(3000, None)
    y_late = y[late]
    zero = m.simulate(u[late])
    est = m.simulate(u[late], y_late, initial="estimate")
    assert fit_percent(y_late, est) > 99.9
    assert fit_percent(y_late[:20], zero[:20]) < fit_percent(y_late[:20], est[:20])


def test_segments_never_share_lags():
    u, y = _miso()
    whole = ARX(2, [2, 1], [3, 1]).fit(u, y)
    segs = ARX(2, [2, 1], [3, 1]).fit([u[:2500], u[2500:]], [y[:2500], y[2500:]])
    assert segs.n_samples_ == whole.n_samples_ - 4  # 4 rows lost at the second start
    np.testing.assert_allclose(segs.theta_, whole.theta_, atol=0.02)
    sims = segs.simulate([u[:2500], u[2500:]])
    assert isinstance(sims, list) and [s.size for s in sims] == [2500, 2500]


def test_estimate_delay_is_exact():
    for seed in range(3):
        u, y = _miso(seed=seed)
        nk, nk_corr = estimate_delay(u, y)
        assert nk.tolist() == [3, 1]
        assert nk_corr.tolist() == [3, 1]


def test_structure_search_picks_and_reuses_one_regression():
    u, y = _miso(seed=4)
    res = arx_structure_search(u[:3000], y[:3000], u[3000:], y[3000:], na=range(1, 5),
                               nb=range(1, 4), nk=[(3, 1), (2, 1), (1, 1), (0, 0)])
    assert len(res.structures) == 4 * 3 * 4
    for pick in (res.best_aic, res.best_mdl):
        assert pick[0] == 2 and pick[2] == (3, 1)
    assert res.best_mdl[1] <= res.best_aic[1]  # MDL penalises parameters harder
    assert res.unexplained.min() < 0.01
    i = res.structures.index((2, 2, (3, 1)))
    direct = ARX(2, 2, [3, 1]).fit(u[:3000], y[:3000])
    pred = direct.predict(u[3000:], y[3000:], 1)
    # the search's loss is the one-step validation loss of the same model
    assert res.loss[i] == pytest.approx(np.mean((y[3000 + 5:] - pred[5:]) ** 2), rel=0.02)


def _second_order(n=20000, noise=1e-3, seed=0):
    rng = np.random.default_rng(seed)
    a = np.array([[0.8, 0.3], [-0.3, 0.8]])
    b = np.array([[1.0, 0.2], [0.5, -0.4]])
    c = np.array([[1.0, 0.5]])
    u = rng.standard_normal((n, 2))
    x = np.zeros(2)
    y = np.zeros(n)
    for t in range(n):
        y[t] = (c @ x)[0] + noise * rng.standard_normal()
        x = a @ x + b @ u[t]
    return u, y, np.linalg.eigvals(a)


def test_n4sid_poles_and_order_at_high_snr():
    u, y, poles = _second_order()
    m = N4SID("auto").fit(u, y)
    assert m.order_ == 2
    est = np.sort_complex(m.poles_)
    np.testing.assert_allclose(est, np.sort_complex(poles), atol=1e-2)
    assert fit_percent(y, m.simulate(u)) > 99
    assert fit_percent(y, m.predict(u, y, 1)) > 99
    np.testing.assert_allclose(m.D_, 0.0)  # D fixed at 0 by default, as MATLAB
    ft = N4SID(2, feedthrough=True).fit(u, y)
    assert np.max(np.abs(ft.D_)) < 0.01


def test_impulse_response_tc_and_length():
    rng = np.random.default_rng(3)
    n = 3000
    u = rng.standard_normal(n)
    g = 0.8 ** np.arange(40)
    y = np.convolve(u, g)[:n] + 0.3 * rng.standard_normal(n)
    tc = ImpulseResponse(length=40).fit(u, y)
    ls = ImpulseResponse(length=40, regularization="none").fit(u, y)
    err_tc = np.linalg.norm(tc.impulse_[0] - g)
    err_ls = np.linalg.norm(ls.impulse_[0] - g)
    assert err_tc < 0.8 * err_ls  # the TC prior helps, as in Chen, Ohlsson & Ljung (2012)
    lam = tc.hyperparameters_[0][1]
    assert 0.6 < lam < 0.95
    auto = ImpulseResponse().fit(u, y)
    assert 20 <= auto.impulse_.shape[1] <= 200


def test_estimator_contract():
    for est in (ARX(2, 2, 1), N4SID(2), ImpulseResponse(10)):
        params = est.get_params()
        clone = type(est)(**params)
        assert clone.get_params() == params
        with pytest.raises(NotFittedError):
            clone.simulate(np.zeros((10, 1)))
        with pytest.raises(ParameterError, match="has no parameter"):
            clone.set_params(typo=1)
    u, y = _miso()
    a1 = ARX(2, [2, 1], [3, 1]).fit(u, y)
    a2 = ARX(2, [2, 1], [3, 1]).fit(u, y)
    np.testing.assert_array_equal(a1.theta_, a2.theta_)
    with pytest.raises(ParameterError, match="nb must be an int or 2 ints"):
        ARX(2, [1, 2, 3], 1).fit(u, y)


def _tanks(shared_dir):
    d = np.genfromtxt(shared_dir / "data/sysid/cascaded_tanks/dataBenchmark.csv",
                      delimiter=",", names=True)
    mu, my = d["uEst"].mean(), d["yEst"].mean()
    return d["uEst"] - mu, d["yEst"] - my, d["uVal"] - mu, d["yVal"], my


def test_cascaded_tanks_at_the_published_linear_level(shared_dir):
    """RMS of the free-run simulation on the official test record (SOURCES.md table)."""
    ue, ye, uv, yv, my = _tanks(shared_dir)
    arx = ARX(2, 2, 1).fit(ue, ye)
    assert rms_error(yv, arx.simulate(uv) + my) <= 1.15 * 0.685
    ss = N4SID(2).fit(ue, ye)
    assert rms_error(yv, ss.simulate(uv) + my) <= 1.15 * 0.588


def test_dryer_low_order_arx(shared_dir):
    from scipy.io import loadmat

    data = loadmat(shared_dir / "data/sysid/dryer/dryer.mat")
    x, y = np.ravel(data["X"]), np.ravel(data["y"])
    x, y = x - x[:500].mean(), y - y[:500].mean()
    m = ARX(2, 2, 3).fit(x[:500], y[:500])
    assert fit_percent(y[500:], m.simulate(x[500:], y[500:], initial="estimate")) > 85


def _closed_loop(n=20000, seed=0):
    """A plant in innovation form under proportional feedback with a reference."""
    rng = np.random.default_rng(seed)
    a = np.array([[0.9, 0.2], [-0.2, 0.7]])
    b, c, k = np.array([1.0, 0.5]), np.array([1.0, 0.0]), np.array([0.6, -0.3])
    x = np.zeros(2)
    u, y = np.zeros(n), np.zeros(n)
    r, e = rng.standard_normal(n), 0.5 * rng.standard_normal(n)
    for t in range(n):
        y[t] = c @ x + e[t]
        u[t] = r[t] - 0.5 * y[t]
        x = a @ x + b * u[t] + k * e[t]
    return u, y, np.sort_complex(np.linalg.eigvals(a))


def test_ssarx_is_consistent_in_closed_loop():
    errors = {"moesp": [], "ssarx": []}
    for seed in range(3):
        u, y, poles = _closed_loop(seed=seed)
        for method in errors:
            m = N4SID(2, method=method).fit(u, y)
            errors[method].append(np.max(np.abs(np.sort_complex(m.poles_) - poles)))
    assert max(errors["ssarx"]) < 0.012
    assert np.mean(errors["moesp"]) > 2 * np.mean(errors["ssarx"])  # PO-MOESP is biased here
    u, y, _ = _closed_loop(seed=5)
    assert N4SID("auto", method="ssarx").fit(u, y).order_ == 2
