"""Every car or sensor constant of the monitor is a profile setting, and every other number of
the method is named in its configuration module (o2diag.monitor.config)."""

import ast
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest

from o2diag.monitor.config import DEFAULT, MonitorConfig, load_profile
from o2diag.monitor.residuals import in_training_ranges

MONITOR = Path(__file__).resolve().parents[1] / "src" / "o2diag" / "monitor"
#: What may stand as a literal: counts and factors that say what they are (halves, pairs,
#: percent, per mille) and round-off guards.
PLAIN = {0, 1, 2, 3, 4, 10, 100, 1000, -1, 0.5}


def _literals(source: str) -> list[tuple[int, float]]:
    """(line, value) of each numeric literal that is not plain."""
    return [(n.lineno, n.value) for n in ast.walk(ast.parse(source))
            if isinstance(n, ast.Constant) and isinstance(n.value, int | float)
            and not isinstance(n.value, bool)
            and n.value not in PLAIN and not 0 < abs(n.value) <= 1e-6]


@pytest.mark.parametrize("path", sorted(p.name for p in MONITOR.glob("*.py")
                                        if p.name != "config.py"))
def test_no_numeric_literal_outside_the_configuration(path):
    source = (MONITOR / path).read_text(encoding="utf-8")
    lines = source.splitlines()
    found = [f"{path}:{line}: {value!r} in {lines[line - 1].strip()}"
             for line, value in _literals(source)]
    assert not found, ("numbers to name in o2diag.monitor.config (a MonitorConfig field where "
                       "a car, sensor or logger sets it):\n" + "\n".join(found))


def test_the_check_finds_a_car_constant_and_passes_plain_numbers():
    source = ('def f(x, y=0.25):\n    """Above 1.2."""\n'
              "    return x > 400 and 2 * y < 1e-9 + 0.5\n")
    assert _literals(source) == [(1, 0.25), (3, 400)]


def test_every_setting_is_documented_and_loads_from_a_profile(tmp_path):
    doc = MonitorConfig.__doc__ or ""
    missing = [f.name for f in fields(MonitorConfig)
               if f"{f.name} :" not in doc and f"{f.name}," not in doc]
    assert not missing, missing
    profile = tmp_path / "car.toml"
    profile.write_text("[monitor]\nrunning_speed = 550.0\nlean_clamp_min = 1.6\n"
                       "detect_margin = 1.5\n", encoding="utf-8")
    cfg = load_profile(profile)
    assert (cfg.running_speed, cfg.lean_clamp_min, cfg.detect_margin) == (550.0, 1.6, 1.5)
    assert cfg.tail_floor_delay == DEFAULT.tail_floor_delay
    assert MonitorConfig.from_dict(cfg.to_dict()) == cfg


def test_the_lean_clamp_is_the_profiles():
    """A reading held at λ 1.5 is a clamp for the default profile (clamps above 1.2), not for
    one whose ECU clamps above 1.6: there the plateau is the gas's and is judged."""
    y = np.r_[np.full(20, 1.0), np.full(10, 1.5), np.full(20, 1.0)]
    t = np.arange(y.size) * 0.1
    default = in_training_ranges({"lambda_sensor": y}, "lambda_sensor", t, None)
    other = in_training_ranges({"lambda_sensor": y}, "lambda_sensor", t, None,
                               lean_clamp=1.6)
    assert not default[20:30].any() and default[:20].all()
    assert other.all()
