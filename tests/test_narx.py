"""NARX: Jacobian against finite differences, trainers, closed-loop recursion against an
independent reference, division, restarts, determinism, model files."""

import io
import json
import warnings
import zipfile

import numpy as np
import pytest

from o2diag.exceptions import FileFormatError, NotFittedError, ParameterError
from o2diag.ident import fit_percent
from o2diag.narx import NARX, NARXCommittee, Network, load, nguyen_widrow, save


def _system(n=3000, seed=0, noise=0.0):
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1, 1, (n, 2))
    y = np.zeros(n)
    for t in range(2, n):
        y[t] = (0.6 * y[t - 1] + 0.3 * np.tanh(2 * u[t - 1, 0]) + 0.2 * u[t - 2, 1] * u[t - 1, 0]
                + noise * rng.standard_normal())
    return u, y


def _numeric_jacobian(net, theta, x):
    """d output / d θ by central differences of the network's forward pass."""
    numeric = np.empty((x.shape[0], theta.size))
    for k in range(theta.size):
        step = np.zeros_like(theta)
        step[k] = 1e-6
        numeric[:, k] = (net.forward(theta + step, x) - net.forward(theta - step, x)) / 2e-6
    return numeric


@pytest.mark.parametrize("activation", ["tanh", "sigmoid", "relu", "linear"])
def test_jacobian_matches_finite_differences(activation):
    rng = np.random.default_rng(1)
    net = Network(6, (5, 4), activation)
    theta = nguyen_widrow(net, rng)
    x = rng.standard_normal((30, 6))
    y, jac = net.jacobian(theta, x)
    np.testing.assert_allclose(y, net.forward(theta, x))
    np.testing.assert_allclose(jac, _numeric_jacobian(net, theta, x), atol=1e-7)



def test_jacobian_buffer_threads_state_and_gradient_agree():
    """The trainers' fast paths (reused buffer, forward pass, row blocks in threads, and the
    back-propagated gradient of SCG/GDX) give the plain Jacobian's numbers."""
    rng = np.random.default_rng(2)
    net = Network(7, (6, 5))
    theta = nguyen_widrow(net, rng)
    x = rng.standard_normal((5003, 7))
    t = rng.standard_normal(5003)
    y, jac = net.jacobian(theta, x)
    buffer = np.full((5003, net.n_parameters), np.nan, order="F")
    state = net.layer_state(theta, np.asfortranarray(x))
    y2, jac2 = net.jacobian(theta, x, buffer, state, threads=3)
    assert jac2 is buffer
    np.testing.assert_array_equal(jac2, jac)
    np.testing.assert_array_equal(y2, y)
    _, je = net.gradient(theta, x, t)
    np.testing.assert_allclose(je, jac.T @ (t - y), rtol=1e-10, atol=1e-9)
    with pytest.raises(ParameterError, match="Fortran order"):
        net.jacobian(theta, x, np.empty((5003, net.n_parameters)))
    # a state made at other weights is not used
    other = net.layer_state(theta + 0.1, x)
    np.testing.assert_array_equal(net.jacobian(theta, x, None, other)[1], jac)

def test_nguyen_widrow_magnitudes():
    net = Network(10, (8, 8))
    theta = nguyen_widrow(net, np.random.default_rng(0))
    (w1, b1), (w2, _), _ = net.unpack(theta)
    np.testing.assert_allclose(np.linalg.norm(w1, axis=1), 0.7 * 8 ** (1 / 10))
    np.testing.assert_allclose(np.linalg.norm(w2, axis=1), 0.7 * 8 ** (1 / 8))
    assert np.all(np.abs(b1) <= 0.7 * 8 ** (1 / 10) + 1e-12)


@pytest.mark.parametrize(("trainer", "floor"), [("lm", 90.0), ("br", 90.0), ("scg", 70.0),
                                                ("gdx", 15.0)])  # gdx is the weakest (Table 4.8)
def test_trainers_learn_a_known_nonlinear_system(trainer, floor):
    u, y = _system(noise=0.005)
    model = NARX(2, 2, (6,), trainer=trainer, epochs=300 if trainer != "gdx" else 1500,
                 learning_rate=0.2).fit(u, y)
    hist = model.history_
    assert hist.train[-1] < hist.train[0]
    assert fit_percent(y, model.simulate(u, y[:2])) > floor
    assert fit_percent(y, model.predict(u, y)) > floor
    assert set(model.metrics_) == {"train", "val", "test"}
    if trainer == "br":
        assert 1 < hist.gamma < model.network_.n_parameters  # effective parameters


def test_lm_validation_stop_keeps_the_best_weights():
    u, y = _system(noise=0.05)
    model = NARX(3, 3, (12,), epochs=500, max_fail=3).fit(u, y)
    hist = model.history_
    assert hist.stop.startswith("validation stop")
    best = hist.best_epoch
    assert hist.validation[best - 1] == min(hist.validation)
    assert len(hist.validation) == best + 3


def test_closed_loop_recursion_matches_an_independent_loop():
    u, y = _system(n=600)
    model = NARX([1, 2], [1, 3], (5, 4), epochs=20).fit(u, y)
    sim = model.simulate(u, y[:3])
    # reference: scale, recurse with the network's own forward pass in Python, unscale
    lo, hi = model.scale_min_, model.scale_max_
    us = (u - lo[:2]) / (hi[:2] - lo[:2])
    ys = list((y[:3] - lo[2]) / (hi[2] - lo[2]))
    for t in range(3, u.shape[0]):
        reg = [ys[t - 1], ys[t - 3]] + [us[t - lag, j] for j in range(2) for lag in (1, 2)]
        ys.append(model.network_.forward(model.theta_, np.array([reg]))[0])
    ref = lo[2] + np.array(ys) * (hi[2] - lo[2])
    ref[:3] = y[:3]
    np.testing.assert_allclose(sim, ref, rtol=1e-10, atol=1e-12)


def test_segments_division_and_restarts():
    u, y = _system(n=3000)
    segs_u, segs_y = [u[:1500], u[1500:]], [y[:1500], y[1500:]]
    m = NARX(2, 2, (5,), epochs=30).fit(segs_u, segs_y)
    rows = 1500 - 2
    assert m.metrics_["train"]["n"] == 2 * round(0.7 * rows)
    sims = m.simulate(segs_u, [segs_y[0][:2], segs_y[1][:5]])
    assert [s.size for s in sims] == [1500, 1500]
    np.testing.assert_array_equal(sims[1][:2], segs_y[1][:2])
    one = NARX(2, 2, (5,), epochs=30, restarts=1).fit(u, y)
    three = NARX(2, 2, (5,), epochs=30, restarts=3).fit(u, y)
    err = [np.mean((y - mod.simulate(u, y[:2])) ** 2) for mod in (one, three)]
    assert err[1] <= err[0] * (1 + 1e-9)


def test_restarts_are_trained_closed_loop_and_chosen_by_their_free_run(monkeypatch):
    """Each restart is fine-tuned closed loop before the choice, and the kept one is the
    restart whose free run of the training and validation blocks is the best (checked
    against the public simulate on those blocks, unscaled) among the locally stable ones."""
    import o2diag.narx.model as narx_model
    from o2diag.prep.segments import block_split_indices

    u, y = _system(n=1500, noise=0.02)
    tuned = []
    original = narx_model.train_closed_loop

    def recording(model, *args, **kwargs):
        theta, hist = original(model, *args, **kwargs)
        tuned.append(theta.copy())
        return theta, hist

    monkeypatch.setattr(narx_model, "train_closed_loop", recording)
    model = NARX(2, 2, (5,), epochs=15, restarts=3, training="closed",
                 closed_loop_epochs=3, random_state=1).fit(u, y)
    assert len(tuned) == 3 and len(model.restart_scores_) == 3
    train_rows, val_rows, _ = block_split_indices(y.size - 2)
    blocks = [(0, 2 + train_rows.stop), (val_rows.start, 2 + val_rows.stop)]
    span = model.scale_max_[-1] - model.scale_min_[-1]
    kept = model.theta_.copy()
    scores = []
    for theta in tuned:
        model.theta_ = theta
        sq = [(model.simulate(u[a:b], y[a:a + 2])[2:] - y[a + 2:b]) ** 2 for a, b in blocks]
        scores.append(np.concatenate(sq).mean() / span ** 2)
    np.testing.assert_allclose(scores, model.restart_scores_, rtol=1e-9)
    assert all(r["share_above_1"] <= 0.01 for r in model.restart_stability_)
    assert model.chosen_restart_ == int(np.argmin(scores))
    assert len(set(np.round(scores, 12))) == 3  # the restarts differ: the choice is real
    np.testing.assert_array_equal(kept, tuned[model.chosen_restart_])
    alone = NARX(**{**model.get_params(), "restarts": 1,
                    "random_state": 1 + model.chosen_restart_}).fit(u, y)
    np.testing.assert_array_equal(alone.theta_, kept)  # restart i is random_state + i alone
    # a restart whose closed loop is locally unstable along the training data is passed over
    # for a stable one however well it simulates, and kept only where all are unstable
    best = int(np.argmin(scores))
    calls = []

    def marked(m, segs):
        calls.append(None)
        unstable = len(calls) - 1 == best
        return {"median": 0.5, "p99": 1.2 if unstable else 0.9, "max": 1.3 if unstable else 0.95,
                "share_above_1": 0.2 if unstable else 0.0}

    monkeypatch.setattr(narx_model, "closed_loop_stability", marked)
    again = NARX(**model.get_params()).fit(u, y)
    assert again.restart_scores_ == model.restart_scores_
    second = int(np.argsort(scores)[1])
    assert again.chosen_restart_ == second and again.closed_loop_stability_["p99"] == 0.9
    monkeypatch.setattr(narx_model, "closed_loop_stability",
                        lambda m, segs: {"median": 1.1, "p99": 1.2, "max": 1.3,
                                         "share_above_1": 0.6})
    assert NARX(**model.get_params()).fit(u, y).chosen_restart_ == best


def test_determinism_and_contract():
    u, y = _system(n=800)
    a = NARX(2, 2, (4,), epochs=15, random_state=3).fit(u, y)
    b = NARX(**a.get_params()).fit(u, y)
    np.testing.assert_array_equal(a.theta_, b.theta_)
    c = NARX(2, 2, (4,), epochs=15, random_state=4).fit(u, y)
    assert not np.array_equal(a.theta_, c.theta_)
    with pytest.raises(NotFittedError):
        NARX().simulate(u, y[:5])
    with pytest.raises(ParameterError, match="trainer 'adam'"):
        NARX(trainer="adam").fit(u, y)
    with pytest.raises(ParameterError, match="y_init has 1 samples"):
        a.simulate(u, y[:1])


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    u, y = _system(n=800)
    model = NARX(2, 3, (4, 3), epochs=15).fit(u, y)
    path = tmp_path_factory.mktemp("m") / "model.o2m"
    save(model, path, {"raster": 0.1, "inputs": ["air_mass", "fuel_mass"]})
    return model, path, u, y


def test_model_file_round_trip(saved, tmp_path):
    model, path, u, y = saved
    back, meta = load(path)
    assert meta == {"raster": 0.1, "inputs": ["air_mass", "fuel_mass"]}
    np.testing.assert_array_equal(back.theta_, model.theta_)
    np.testing.assert_array_equal(back.simulate(u, y[:3]), model.simulate(u, y[:3]))
    again = tmp_path / "again.o2m"
    save(back, again, meta)
    assert again.read_bytes() == path.read_bytes()


def _rewrite(path, target, members):
    with zipfile.ZipFile(target, "w") as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return target


def test_model_files_that_are_refused(saved, tmp_path):
    _, path, _, _ = saved
    with zipfile.ZipFile(path) as zf:
        good = {n: zf.read(n) for n in zf.namelist()}
    doc = json.loads(good["model.json"])

    def npz(**arrays):
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        return buf.getvalue()

    cases = {
        "json": ({**good, "model.json": b"{not json"}, "not valid JSON"),
        "extra": ({**good, "../evil.py": b"print(1)"}, "exactly model.json and weights.npz"),
        "missing": ({"model.json": good["model.json"]}, "exactly model.json"),
        "version": ({**good, "model.json": json.dumps({**doc, "format_version": 99}).encode()},
                    "format version 99"),
        "shape": ({**good, "weights.npz": npz(theta=np.zeros(5))}, "theta has 5 weights"),
        "object": ({**good, "weights.npz": npz(theta=np.array([{"a": 1}], dtype=object))},
                   "not a plain numeric array"),
        "arrays": ({**good, "weights.npz": npz(theta=np.zeros(3), extra=np.zeros(2))},
                   "exactly 'theta'"),
    }
    for name, (members, message) in cases.items():
        bad = _rewrite(path, tmp_path / f"{name}.o2m", members)
        with pytest.raises(FileFormatError, match=message):
            load(bad)
    (tmp_path / "plain.o2m").write_bytes(b"hello")
    with pytest.raises(FileFormatError, match="not a zip archive"):
        load(tmp_path / "plain.o2m")
    # a compressed member whose deflate stream is damaged: one typed error naming it
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo("weights.npz")
    start = info.header_offset + 30 + len(info.filename) + len(info.extra)
    assert info.compress_type == zipfile.ZIP_DEFLATED and info.compress_size > 60
    data[start + 10:start + 50] = bytes(b ^ 0xFF for b in data[start + 10:start + 50])
    (tmp_path / "deflate.o2m").write_bytes(bytes(data))
    with pytest.raises(FileFormatError, match=r"member weights\.npz is damaged"):
        load(tmp_path / "deflate.o2m")
    assert not (tmp_path / "evil.py").exists() and not (tmp_path.parent / "evil.py").exists()


def test_recurrent_jacobian_matches_finite_differences_of_the_simulation():
    u, y = _system(n=300)
    m = NARX([1, 2], [1, 3], (4,), epochs=10).fit(u, y)
    _, jac, numeric = _simulation_jacobians(m, u, y)
    np.testing.assert_allclose(jac, numeric, atol=1e-7)


def _simulation_jacobians(m, u, y):
    """The simulated taps, the recurrent Jacobian d ŷ / d θ of the closed loop (through
    the model's own tap bounds) and its central finite differences."""
    from o2diag.ident._data import tapped_delays
    from o2diag.narx.closed_loop import recurrent_jacobian
    from o2diag.narx.closed_training import _feedback

    (us, ys), = m._scale([(u, y)])
    k = m.max_lag_
    sim = m._simulate_scaled(us, ys[:k])
    phi, _ = tapped_delays(us, sim, m.output_lags_, m.input_lags_)
    _, direct, dx = m.network_.jacobians(m.theta_, m._bounded(phi))
    n_lags = len(m.output_lags_)
    jac = recurrent_jacobian(np.ascontiguousarray(direct),
                             np.ascontiguousarray(_feedback(m, phi, dx, n_lags)),
                             np.asarray(m.output_lags_), k)
    theta = m.theta_.copy()
    numeric = np.empty_like(jac)
    for p in range(theta.size):
        step = np.zeros_like(theta)
        step[p] = 1e-6
        m.theta_ = theta + step
        a = m._simulate_scaled(us, ys[:k])
        m.theta_ = theta - step
        b = m._simulate_scaled(us, ys[:k])
        numeric[:, p] = (a[k:] - b[k:]) / 2e-6
    m.theta_ = theta
    return phi, jac, numeric


def test_closed_loop_training_helps_under_output_noise():
    rng = np.random.default_rng(0)
    n = 3000
    u = rng.uniform(-1, 1, (n, 2))
    y_true = np.zeros(n)
    for t in range(2, n):
        y_true[t] = (0.8 * y_true[t - 1] + 0.3 * np.tanh(2 * u[t - 1, 0])
                     + 0.2 * u[t - 2, 1] * u[t - 1, 0])
    y = y_true + 0.05 * rng.standard_normal(n)  # noise on the measured output
    fits = {}
    for mode in ("open", "closed"):
        m = NARX(2, 2, (6,), epochs=100, closed_loop_epochs=30).fit(u, y, mode=mode)
        fits[mode] = fit_percent(y_true, m.simulate(u, y[:2]))
    assert fits["closed"] > fits["open"] + 1.0
    assert m.closed_loop_history_.train[-1] <= m.closed_loop_history_.train[0]


def test_committee_members_folds_and_median():
    u, y = _system(1600, seed=3, noise=0.01)
    proto = NARX(2, 2, (4,), epochs=40, training="closed", closed_loop_epochs=10)
    committee = NARXCommittee([proto],
                              folds=3, seeds=2).fit(u[:1200], y[:1200])
    assert len(committee.members_) == 6
    assert [m["fold"] for m in committee.members_info_] == [0, 0, 1, 1, 2, 2]
    assert [m["random_state"] for m in committee.members_info_] == [0, 1] * 3
    assert np.all(np.isfinite(committee.fold_rms_)) and np.all(committee.fold_rms_ > 0)
    # each member's fit % on its own held-out fold (fold 1: samples 400…800), recomputed
    first = committee.members_[2]
    held = slice(400, 800)
    kf = first.max_lag_
    own = fit_percent(y[held][kf:], first.simulate(u[held], y[held][:kf])[kf:])
    assert committee.fold_fit_[2] == pytest.approx(own, abs=1e-9)
    assert committee.fold_fit_[2] == pytest.approx(
        100 * (1 - committee.fold_rms_[2] / np.std(y[held][kf:])), abs=1e-6)
    k = committee.max_lag_
    sim = committee.simulate(u[1200:], y[1200:1200 + k])
    members = committee.member_simulations(u[1200:], y[1200:1200 + k])
    np.testing.assert_array_equal(sim, np.median(members, axis=0))
    np.testing.assert_array_equal(sim[:k], y[1200:1200 + k])
    assert fit_percent(y[1200:], sim) > 80  # the known system, simulated freely
    again = NARXCommittee([proto], folds=3, seeds=2).fit(u[:1200], y[:1200])
    np.testing.assert_array_equal(again.simulate(u[1200:], y[1200:1200 + k]), sim)
    # members with restarts share no initial weights: member seeds step by the restarts
    twice = NARXCommittee([NARX(2, 2, (3,), epochs=3, restarts=2)], folds=2,
                          seeds=2).fit(u[:600], y[:600])
    assert [m["random_state"] for m in twice.members_info_] == [0, 2] * 2
    with pytest.raises(ParameterError, match="folds"):
        NARXCommittee([proto], folds=1).fit(u, y)
    with pytest.raises(NotFittedError):
        _ = NARXCommittee().max_lag_


def test_shooting_windows_cover_the_segment_from_measured_initial_windows():
    from o2diag.narx.closed_training import shooting_windows

    u = np.arange(100.0)[:, None]
    y = np.arange(100.0)
    wins = shooting_windows([(u, y)], k=3, horizon=20)
    assert [w[1][0] for w in wins] == [0.0, 20.0, 40.0, 60.0, 80.0]  # k = 3 samples before
    simulated = np.concatenate([w[1][3:] for w in wins])
    np.testing.assert_array_equal(simulated, y[3:])  # every step simulated exactly once
    assert shooting_windows([(u, y)], k=3, horizon=500) == [(u, y)]


def test_companion_radius_matches_the_roots_of_a_known_recursion():
    from o2diag.narx.closed_training import _companion_radius

    # y(t) = 1.5 y(t-1) - 0.56 y(t-2): roots 0.8 and 0.7; 0.5 y(t-1) + 0.5 y(t-3): root 1
    gains = np.array([[1.5, -0.56, 0.0], [0.5, 0.0, 0.5], [1.1, 0.0, 0.0]])
    rho = _companion_radius(gains, np.array([1, 2, 3]))
    np.testing.assert_allclose(rho, [0.8, 1.0, 1.1], atol=1e-9)
    sparse = _companion_radius(np.array([[0.0, 0.81]]), np.array([1, 2]))
    np.testing.assert_allclose(sparse, [0.9], atol=1e-9)


def test_lm_step_rejects_a_trial_that_overflows():
    from o2diag.narx.trainers import lm_step

    theta = np.zeros(2)
    calls = []

    def evaluate(trial):
        calls.append(trial)
        if len(calls) < 3:
            return float(np.exp(np.float64(1e4))), None  # overflow → inf, no warning
        return 0.5, "ok"

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _, perf, mu, extra = lm_step(np.eye(2), np.ones(2), theta, 1.0, 1e-3, evaluate)
    assert extra == "ok" and perf == 0.5 and len(calls) == 3
    assert mu == pytest.approx(1e-3 * 10 * 10 * 0.1)


def test_closed_loop_training_on_a_duffing_oscillator_never_diverges():
    """x'' + 2ζω x' + ω² x + α x³ = u, a band-limited random input, a test record 20 % larger
    than the training record: no warning, a finite simulation, and far better than the
    output's own spread."""
    from scipy.signal import butter, sosfilt

    from o2diag.narx import NARX

    def duffing(amplitude, seed, n=3000, dt=0.05):
        rng = np.random.default_rng(seed)
        u = amplitude * sosfilt(butter(4, 0.15, output="sos"), rng.standard_normal(n))
        x = v = 0.0
        out = np.empty(n)
        for i in range(n):  # semi-implicit Euler, 4 substeps
            for _ in range(4):
                a = u[i] - 2 * 0.1 * 1.0 * v - x - 1.0 * x ** 3
                v += a * dt / 4
                x += v * dt / 4
            out[i] = x
        return u[:, None], out + 0.002 * rng.standard_normal(n)

    u, y = duffing(1.0, 0)
    ut, yt = duffing(1.2, 1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model = NARX(4, 4, (8,), epochs=60, random_state=0, training="closed",
                     closed_loop_epochs=20).fit(u, y)
        sim = model.simulate(ut, yt[:model.max_lag_])
    assert np.all(np.isfinite(sim))
    rms = float(np.sqrt(np.mean((sim - yt) ** 2)))
    assert rms < 0.25 * float(np.std(yt)), rms
    assert model.closed_loop_stability_["share_above_1"] < 0.05


def test_auto_lags_span_the_delay_and_decay_of_a_known_system(tmp_path):
    from o2diag.narx.lags import data_lags, sparse_lags

    rng = np.random.default_rng(0)
    u = rng.standard_normal((4000, 2))
    y = np.zeros(4000)
    for t in range(8, 4000):  # input 0 after 3 samples, decaying by 0.6; input 1 after 1
        y[t] = 0.6 * y[t - 1] + u[t - 3, 0] + 0.3 * u[t - 1, 1]
    y += 0.01 * rng.standard_normal(4000)
    sel = data_lags([u], [y], max_span=20)
    assert sel["delay"] == [3, 1]
    # 95 % of 0.6^(2k)'s energy lies within 3 lags after the delay
    assert 5 <= sel["span"][0] <= 7 and 3 <= sel["span"][1] <= 5
    assert sel["input_lags"][0] == sparse_lags(sel["span"][0])
    model = NARX("auto", "auto", (4,), epochs=30, random_state=0).fit(u, y)
    assert model.input_lags_ == sel["input_lags"]
    assert model.lag_selection_["span"] == sel["span"]
    save(model, tmp_path / "m.o2m")
    back, _ = load(tmp_path / "m.o2m")
    assert back.input_lags_ == model.input_lags_ and back.output_lags_ == model.output_lags_
    np.testing.assert_array_equal(back.simulate(u[:200], y[:back.max_lag_]),
                                  model.simulate(u[:200], y[:model.max_lag_]))
    with pytest.raises(ParameterError, match="'auto'"):
        NARX("five", 2, (3,)).fit(u, y)


def test_committee_model_file_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(3)
    u = rng.standard_normal((1500, 1))
    y = np.zeros(1500)
    for t in range(2, 1500):
        y[t] = 0.7 * y[t - 1] + 0.5 * np.tanh(u[t - 1, 0])
    committee = NARXCommittee([NARX(2, 2, (3,), epochs=10)], folds=2, seeds=2).fit(u, y)
    path = save(committee, tmp_path / "c.o2m", {"note": "x"})
    back, meta = load(path)
    assert isinstance(back, NARXCommittee) and meta == {"note": "x"}
    assert len(back.members_) == 4 and back.members_info_ == committee.members_info_
    np.testing.assert_array_equal(back.fold_rms_, committee.fold_rms_)
    np.testing.assert_array_equal(back.fold_fit_, committee.fold_fit_)
    np.testing.assert_array_equal(back.simulate(u, y[:2]), committee.simulate(u, y[:2]))
    median, q25, q75 = back.spread(u, y[:2])
    assert np.all(q25 <= median) and np.all(median <= q75)
    with zipfile.ZipFile(path) as z:
        doc = json.loads(z.read("model.json"))
        weights = z.read("weights.npz")
    doc["members"] = doc["members"][:3]  # a member's weights without its description
    bad = tmp_path / "bad.o2m"
    with zipfile.ZipFile(bad, "w") as z:
        z.writestr("model.json", json.dumps(doc))
        z.writestr("weights.npz", weights)
    with pytest.raises(FileFormatError, match=r"weights\.npz must hold exactly"):
        load(bad)


def _python_closed_loop(model, u, y0, bound):
    """The closed loop in plain Python: scale, recurse through the network's own forward
    pass with the fed-back taps clipped to ``bound`` (or not), unscale."""
    lo, hi = model.scale_min_, model.scale_max_
    us = (u - lo[:2]) / (hi[:2] - lo[:2])
    ys = list((y0 - lo[2]) / (hi[2] - lo[2]))
    for t in range(3, u.shape[0]):
        fed_back = np.array([ys[t - 1], ys[t - 3]])
        if bound is not None:
            fed_back = np.clip(fed_back, *bound)
        reg = np.concatenate([fed_back, [us[t - lag, j] for j in range(2) for lag in (1, 2)]])
        ys.append(model.network_.forward(model.theta_, reg[None, :])[0])
    ref = lo[2] + np.array(ys) * (hi[2] - lo[2])
    ref[:3] = y0
    return ref


def test_bounded_taps_on_inputs_beyond_the_training_range():
    """With a regressor margin the network sees its fed-back taps clipped to the training
    range widened by it (the inputs' taps as they are); the compiled loop, the Python loop
    and the dynamic derivatives agree where the clip is active, and without a margin nothing
    is clipped."""
    u, y = _system(n=600)
    big = 2.5 * u  # far beyond the training range: the clip is active on many steps
    bounded = NARX([1, 2], [1, 3], (5, 4), epochs=20, regressor_margin=0.05).fit(u, y)
    free = NARX([1, 2], [1, 3], (5, 4), epochs=20, regressor_margin=None).fit(u, y)
    assert bounded.regressor_bounds() == pytest.approx((-0.05, 1.05))
    np.testing.assert_allclose(bounded.theta_, free.theta_)  # in range: the same training
    sim = bounded.simulate(big, y[:3])
    np.testing.assert_allclose(sim, _python_closed_loop(bounded, big, y[:3], (-0.05, 1.05)),
                               rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(free.simulate(big, y[:3]),
                               _python_closed_loop(free, big, y[:3], None), rtol=1e-10,
                               atol=1e-12)
    assert not np.allclose(sim, free.simulate(big, y[:3]))
    # the dynamic derivatives through the clipped taps, against finite differences
    phi, jac, numeric = _simulation_jacobians(bounded, big, y)
    assert np.mean((phi[:, :2] < -0.05) | (phi[:, :2] > 1.05)) > 0.01
    np.testing.assert_allclose(jac, numeric, atol=1e-6)
    with pytest.raises(ParameterError, match="regressor_margin"):
        NARX(2, 2, (3,), regressor_margin=-0.1).fit(u, y)


@pytest.mark.parametrize("activation", ["tanh", "relu"])
def test_linear_neurons_jacobian_and_closed_loop_match_references(activation):
    """A network with a linear neuron a layer: its Jacobian against finite differences, its
    compiled closed loop against the Python loop, and the model file round trip."""
    rng = np.random.default_rng(3)
    net = Network(6, (5, 4), activation, n_linear=1)
    assert net.sizes == (6, 6, 5, 1)
    theta = nguyen_widrow(net, rng)
    x = rng.standard_normal((30, 6))
    z1 = x @ net.unpack(theta)[0][0].T + net.unpack(theta)[0][1]
    layer = net.layer_state(theta, x)
    np.testing.assert_array_equal(layer.acts[1][:, -1], z1[:, -1])  # passed on unbent
    _, jac = net.jacobian(theta, x)
    np.testing.assert_allclose(jac, _numeric_jacobian(net, theta, x), atol=1e-7)
    u, y = _system(n=600)
    model = NARX([1, 2], [1, 3], (5, 4), epochs=20, activation=activation,
                 linear_term=True).fit(u, y)
    big = 2.5 * u
    np.testing.assert_allclose(model.simulate(big, y[:3]),
                               _python_closed_loop(model, big, y[:3], None), rtol=1e-10,
                               atol=1e-12)
    # the loop without the precomputed first layer (taken for segments within the lags)
    from o2diag.narx.closed_loop import ACTIVATION_CODES, simulate_closed

    (us, ys), = model._scale([(big, y)])
    direct = simulate_closed(model.theta_, np.asarray(model.network_.sizes, np.int64),
                             ACTIVATION_CODES[activation], np.ascontiguousarray(us), ys[:3],
                             np.asarray([1, 3]), np.asarray([1, 2, 1, 2]), np.asarray([0, 2, 4]),
                             *model.regressor_bounds(), 1)
    np.testing.assert_allclose(direct, model._simulate_scaled(us, ys[:3]), rtol=1e-10,
                               atol=1e-12)


def test_a_linear_term_extrapolates_a_linear_system_beyond_the_training_range(tmp_path):
    """Trained on inputs in ±1 of a linear system, simulated on inputs three times larger:
    the plain network saturates, the one with a linear term follows (and its model file
    gives the same simulation)."""
    rng = np.random.default_rng(4)
    u = rng.uniform(-1, 1, (3000, 1))
    ut = 3.0 * rng.uniform(-1, 1, (1000, 1))

    def linear(v):
        y = np.zeros(v.shape[0])
        for t in range(2, y.size):
            y[t] = 0.7 * y[t - 1] - 0.1 * y[t - 2] + 0.5 * v[t - 1, 0]
        return y

    y, yt = linear(u), linear(ut)
    errors = {}
    for flag in (False, True):
        m = NARX(2, 2, (4,), epochs=100, linear_term=flag, random_state=0).fit(u, y)
        errors[flag] = float(np.sqrt(np.mean((m.simulate(ut, yt[:2]) - yt) ** 2)))
    assert errors[True] < 0.01 * np.std(yt)
    assert errors[False] > 10 * errors[True]
    save(m, tmp_path / "m.o2m", {"raster": 0.1})
    back, _ = load(tmp_path / "m.o2m")
    assert back.linear_term and back.network_.n_linear == 1
    np.testing.assert_array_equal(back.simulate(ut, yt[:2]), m.simulate(ut, yt[:2]))


@pytest.mark.slow
def test_cascaded_tanks_committee_with_a_linear_term_beats_the_polynomial_narx(shared_dir):
    """Cascaded Tanks (SOURCES.md): lags from the ARX structure that predicts the estimation
    record's last quarter best; a committee of one-hidden-layer networks with a linear term,
    4 folds × 4 seeds, chosen and stopped on the estimation record alone; its median free
    run on the test record is at or below the published polynomial NARX's 0.413 V."""
    from o2diag.ident.structure import arx_structure_search

    d = np.genfromtxt(shared_dir / "data/sysid/cascaded_tanks/dataBenchmark.csv",
                      delimiter=",", names=True)
    ue, ye, uv, yv = d["uEst"], d["yEst"], d["uVal"], d["yVal"]
    z = [(v - v.mean()) / v.std() for v in (ue, ye)]
    q = 3 * ue.size // 4
    na, nb, nk = arx_structure_search([z[0][:q, None]], [z[1][:q]], [z[0][q:, None]],
                                      [z[1][q:]], na=range(1, 13), nb=range(1, 13),
                                      nk=range(0, 3)).best_fit
    shift = int(nk[0])
    structures = [NARX(list(range(max(shift, 1), shift + nb)), na, (h,), epochs=300,
                       training="closed", closed_loop_epochs=150, regressor_margin=0.1,
                       linear_term=True) for h in (6, 8, 10)]
    committee = NARXCommittee(structures, folds=4, seeds=4).fit(ue[:, None], ye)
    k = committee.max_lag_
    test_rms = float(np.sqrt(np.mean((committee.simulate(uv[:, None], yv[:k]) - yv) ** 2)))
    assert test_rms <= 0.413, test_rms


def test_a_network_without_output_feedback_learns_a_nonlinear_fir_with_a_present_tap(
        tmp_path):
    """``output_delays=0`` with input lag 0 (MATLAB's ``timedelaynet(0:2, …)``): a static
    nonlinearity of the present and a past input, y(t) = tanh(0.8 u(t) − 0.5 u(t − 2)), is
    recovered; simulating is predicting (nothing is fed back), the closed loop's spectral
    radius is 0, and the model file simulates the same. Without the present tap it cannot be
    learned."""
    rng = np.random.default_rng(7)
    u = rng.uniform(-1.5, 1.5, (2000, 1))
    ut = rng.uniform(-1.5, 1.5, (500, 1))

    def system(v):
        y = np.zeros(v.shape[0])
        y[2:] = np.tanh(0.8 * v[2:, 0] - 0.5 * v[:-2, 0])
        return y

    y, yt = system(u), system(ut)
    m = NARX([0, 1, 2], 0, (4,), epochs=100, random_state=0).fit(u, y)
    assert m.output_lags_ == [] and m.max_lag_ == 2 and m.network_.sizes[0] == 3
    sim = m.simulate(ut, yt[:2])
    assert fit_percent(yt[2:], sim[2:]) > 99.0
    np.testing.assert_allclose(sim[2:], m.predict(ut, yt)[2:], atol=1e-12)
    assert m.closed_loop_stability_["max"] == 0.0
    save(m, tmp_path / "fir.o2m", {"raster": 0.1})
    back, _ = load(tmp_path / "fir.o2m")
    np.testing.assert_array_equal(back.simulate(ut, yt[:2]), sim)
    # the past taps alone miss the present input
    late = NARX([1, 2], 0, (4,), epochs=100, random_state=0).fit(u, y)
    assert fit_percent(yt[2:], late.simulate(ut, yt[:2])[2:]) < 60.0
    for bad in ({"output_delays": [0, 1]}, {"output_delays": -1}, {"input_delays": -1},
                {"input_delays": [-1, 2]}):
        with pytest.raises(ParameterError):
            NARX(**{"input_delays": 2, "output_delays": 2, **bad}).fit(u, y)
