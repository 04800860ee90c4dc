"""The dependency declarations: pinned checkers, runtime ranges whose floors CI runs on."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
_REQUIREMENT = re.compile(r"^([A-Za-z0-9_.-]+)(\[[^\]]*\])?\s*(.*)$")


def _requirements(lines: list[str]) -> dict[str, str]:
    out = {}
    for line in lines:
        match = _REQUIREMENT.match(line.strip())
        assert match, f"unreadable requirement {line!r}"
        out[match.group(1).lower()] = match.group(3).strip()
    return out


def _project() -> dict:
    with open(ROOT / "pyproject.toml", "rb") as fh:
        return tomllib.load(fh)["project"]


def test_every_runtime_dependency_has_a_floor_that_ci_pins():
    runtime = _requirements(_project()["dependencies"])
    oldest = {}
    for line in (ROOT / ".ci" / "oldest.txt").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            name, _, version = line.partition("==")
            oldest[name.strip().lower()] = version.strip()
    assert set(oldest) == set(runtime), "oldest.txt and pyproject.toml name different packages"
    for name, spec in runtime.items():
        assert re.fullmatch(r">=[0-9][0-9.]*", spec), f"{name}: {spec!r} is not one lower bound"
        assert Version(spec[2:]) == Version(oldest[name]), \
            f"{name}: pyproject says {spec}, oldest.txt {oldest[name]}"


def test_test_and_check_tools_are_pinned():
    extras = _project()["optional-dependencies"]
    tools = _requirements(extras["test"]) | _requirements(
        [r for r in extras["dev"] if not r.startswith("o2diag")])
    assert {"pytest", "hypothesis", "ruff", "mypy"} <= set(tools)
    for name, spec in tools.items():
        assert re.fullmatch(r"==[0-9][0-9a-z.]*", spec), f"{name}: {spec!r} is not a pin"
    assert "o2diag[test]" in extras["dev"], "the dev extra installs the test tools too"


def test_ci_runs_the_readme_commands_and_the_oldest_versions():
    ci = (ROOT / ".ci" / "run").read_text()
    readme = (ROOT / "README.md").read_text()
    for command in ('python3 -m pip install . && o2diag demo',
                    'python3 -m pip install ".[dev]" && python3 -m pytest'):
        assert command in readme and command in ci
    assert "-c .ci/oldest.txt" in ci
