import json

import numpy as np
import pytest

from o2diag.cli import main
from o2diag.exceptions import ParameterError
from o2diag.ident.tables import linear_fit_table
from o2diag.recording import Recording
from o2diag.sim import simulate


@pytest.fixture(scope="module")
def mapping():
    return simulate("steady_map", raster=0.1, random_state=1)


def _arx_system(n=4000, seed=0):
    """A recording whose output is an ARX of two inputs, at two engine speeds."""
    rng = np.random.default_rng(seed)
    u = rng.standard_normal((n, 2))
    y = np.zeros(n)
    for t in range(2, n):
        y[t] = 0.6 * y[t - 1] + 0.8 * u[t - 1, 0] - 0.3 * u[t - 2, 1] + 0.02 * rng.standard_normal()
    speed = np.where(np.arange(n) < n // 2, 1000.0, 2000.0)
    return Recording.from_arrays(np.arange(n) * 0.1, {"air_mass": 200 + 20 * u[:, 0],
                                                     "fuel_mass": 14 + u[:, 1],
                                                     "engine_speed": speed,
                                                     "lambda_sensor": 1.0 + 0.05 * y},
                                 {"air_mass": "mg/stroke", "fuel_mass": "mg/stroke",
                                  "engine_speed": "rpm", "lambda_sensor": "-"})


def test_table_on_a_known_arx_system():
    table = linear_fit_table(_arx_system(), [("air_mass", "fuel_mass")], arx_orders=range(1, 3),
                             arx_delays=range(0, 3), n4sid_max_order=3, impulse_length=15)
    assert table.ranges == ["all", "<1250", "1250-1750", "1750-2300", "2300-2850", ">=2850"]
    arx_all = next(r for r in table.rows if r.model_class == "arx" and r.range == "all")
    assert arx_all.fit_simulation > 95 and arx_all.fit_prediction > 95
    assert arx_all.model.endswith(", 2, 1)")  # nb = 2, nk = 1 (na by validation fit)
    n4 = next(r for r in table.rows if r.model_class == "n4sid" and r.range == "<1250")
    assert n4.fit_simulation > 90
    empty = [r for r in table.rows if r.range == "2300-2850"]
    assert all(r.note == "no usable data" and np.isnan(r.fit_simulation) for r in empty)
    csv = table.to_csv().splitlines()
    assert csv[0].startswith("inputs,model_class,model,range") and len(csv) == 1 + 3 * 6
    json.dumps(table.to_dict(), allow_nan=False)


def test_the_table_on_two_workers_is_the_table_in_one_process():
    kwargs = {"arx_orders": range(1, 3), "arx_delays": range(0, 3), "n4sid_max_order": 3,
              "impulse_length": 15}
    rec = _arx_system()
    one = linear_fit_table(rec, [("air_mass", "fuel_mass"), ("air_mass",)], **kwargs)
    two = linear_fit_table(rec, [("air_mass", "fuel_mass"), ("air_mass",)], workers=2,
                           **kwargs)
    assert one.to_csv() == two.to_csv()
    assert one.to_dict() == two.to_dict()
    for inputs, (time, y, sims) in one.validation.items():
        other = two.validation[inputs]
        assert np.array_equal(time, other[0]) and np.array_equal(y, other[1])
        assert all(np.array_equal(v, other[2][k]) for k, v in sims.items())


def test_table_on_simulated_mapping_data_and_the_thesis_verdict(mapping):
    """Linear models are not enough for λ: far from a perfect simulation fit (thesis ≤ 40 %
    on the whole range, ≤ 52 % per range)."""
    table = linear_fit_table(mapping, [("air_mass", "fuel_mass", "lambda_controller")],
                             arx_orders=range(1, 4), arx_delays=range(0, 4), n4sid_max_order=4,
                             impulse_length=15)
    sims = [r.fit_simulation for r in table.rows if np.isfinite(r.fit_simulation)]
    assert sims and max(sims) < 75
    assert ("air_mass", "fuel_mass", "lambda_controller") in table.searches


def test_table_errors(mapping):
    with pytest.raises(ParameterError, match=r"input\(s\) \['torque_x'\] not in"):
        linear_fit_table(mapping, [("torque_x",)])
    with pytest.raises(ParameterError, match="no output channel 'nope'"):
        linear_fit_table(mapping, output="nope")


def test_cli_linear_writes_tables_and_figures(tmp_path, capsys):
    from o2diag.io import write_recording

    path = tmp_path / "sys.mf4"
    write_recording(_arx_system(), path)
    code = main(["linear", str(path), "--inputs", "air_mass,fuel_mass", "--plots",
                 str(tmp_path / "plots"), "--workdir", str(tmp_path / "wd"), "--json"])
    assert code == 0
    result = json.loads(capsys.readouterr().out)
    assert {r["model_class"] for r in result["rows"]} == {"impulse", "n4sid", "arx"}
    names = {p.name for p in (tmp_path / "plots").iterdir()}
    assert {"linear_arx_structure_1.png", "linear_best_fit_1.png"} <= names
    assert (tmp_path / "wd" / "linear.csv").read_text().startswith("inputs,")
    assert main(["linear", str(path), "--inputs", "bogus"]) == 2
    assert "bogus" in capsys.readouterr().err
