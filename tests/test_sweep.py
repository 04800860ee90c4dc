import json

import numpy as np
import pytest

from o2diag.cli import main
from o2diag.exceptions import ParameterError
from o2diag.jobs import load_grid
from o2diag.narx.sweep import THESIS_GRID, SweepConfig, run_sweep, sweep_csv


def _data(n=1500):
    rng = np.random.default_rng(0)
    u = rng.uniform(-1, 1, (n, 2))
    y = np.zeros(n)
    for t in range(2, n):
        y[t] = 0.6 * y[t - 1] + 0.3 * np.tanh(2 * u[t - 1, 0]) + 0.2 * u[t - 2, 1] * u[t - 1, 0]
    return [u[:800], u[800:]], [y[:800], y[800:]]


GRID = [SweepConfig(1, 2, (4,), 0.2, "lm"), SweepConfig(2, 2, (4,), 0.2, "scg"),
        SweepConfig(3, 3, (3, 3), 0.2, "br")]


def test_thesis_grid_is_table_4_8():
    assert len(THESIS_GRID) == 29 and 7 not in {c.number for c in THESIS_GRID}
    m28 = next(c for c in THESIS_GRID if c.number == 28)
    assert (m28.delay, m28.hidden, m28.trainer) == (5, (8, 8), "lm")
    assert {c.trainer for c in THESIS_GRID} == {"lm", "gdx", "br", "scg"}


def test_sweep_scores_and_same_table_with_workers():
    us, ys = _data()
    serial = run_sweep(us, ys, GRID, epochs=30)
    lm = serial[0]
    assert lm.r_test > 0.99 and lm.closed_loop_fit_test > 80 and lm.epochs == 30
    parallel = run_sweep(us, ys, GRID, epochs=30, workers=2)
    for a, b in zip(serial, parallel, strict=True):
        assert (a.r_train, a.r_test, a.mse, a.closed_loop_fit_test) == \
            (b.r_train, b.r_test, b.mse, b.closed_loop_fit_test)
    lines = sweep_csv(serial).splitlines()
    assert lines[0].startswith("#,R train,R val,R test,MSE,delay,hidden")
    assert lines[3].split(",")[6] == "3-3"


def test_grid_files(tmp_path):
    path = tmp_path / "grid.toml"
    path.write_text('[[config]]\ndelay = 3\nhidden = [6]\ntrainer = "lm"\n')
    (cfg,) = load_grid(str(path))
    assert (cfg.number, cfg.delay, cfg.hidden, cfg.trainer) == (1, 3, (6,), "lm")
    path.write_text('[[config]]\nhidden = [6]\n')
    with pytest.raises(ParameterError, match="needs delay, hidden and trainer"):
        load_grid(str(path))
    with pytest.raises(ParameterError, match="sweep grid is empty"):
        run_sweep(*_data(), configs=[])


def test_cli_sweep(tmp_path, capsys):
    data = tmp_path / "map.mf4"
    assert main(["simulate", "--cycle", "steady_map", "--raster", "0.1", "-o", str(data)]) == 0
    capsys.readouterr()
    grid = tmp_path / "g.toml"
    grid.write_text('[[config]]\nnumber = 28\ndelay = 2\nhidden = [3]\ntrainer = "lm"\n')
    assert main(["sweep", str(data), "--grid", str(grid), "--epochs", "5", "--json",
                 "--workdir", str(tmp_path / "wd")]) == 0
    result = json.loads(capsys.readouterr().out)
    assert [r["number"] for r in result["rows"]] == [28]
    assert (tmp_path / "wd" / "sweep.csv").read_text().startswith("#,R train")
    assert main(["sweep", str(data), "--workers", "2", "--scheduler", "tcp://x:1"]) == 2


def test_thesis_rows_by_number():
    from o2diag.exceptions import ParameterError
    from o2diag.jobs import load_grid

    rows = load_grid("thesis:28,3")
    assert [r.number for r in rows] == [28, 3] and rows[0].hidden == (8, 8)
    with pytest.raises(ParameterError, match="no row"):
        load_grid("thesis:99")
