"""The user guide's walk-through on the shared real logs, run verbatim (its shell blocks of
section 7) in a folder laid out like the repository beside ../shared: it must end with exit
0, without a traceback, in reports that show every diagnosed trip and say what is weak."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
GUIDE = ROOT / "docs" / "user_guide.md"


def _walkthrough_blocks() -> list[str]:
    text = GUIDE.read_text(encoding="utf-8")
    section = text[text.index("## 7. Walk-through"):]
    section = section[:section.index("\n## ", 5)]
    return re.findall(r"```bash\n(.*?)```", section, flags=re.S)


def _run_verbatim(script: str, repo: Path) -> None:
    """Run a shell block of the guide in ``repo`` with this interpreter's o2diag: exit 0,
    no traceback."""
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}"
                                 f"{os.environ.get('PATH', '')}", "COLUMNS": "80"}
    run = subprocess.run(["bash", "-euo", "pipefail", "-c", script], cwd=repo, env=env,
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    assert "Traceback" not in run.stdout + run.stderr


def _start_block() -> str:
    text = GUIDE.read_text(encoding="utf-8")
    section = text[text.index("## Start here"):]
    section = section[:section.index("\n## ", 5)]
    blocks = re.findall(r"```bash\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 1
    return blocks[0]


START_LOGS = {"bmw_mhd": "bmw_n55_mhd_2020-02-25_drive_13hz.csv",
              "med17_ds1": "audi_rs3_med17_ds1_2023-05-19_90hz.csv",
              "mx5_speeduino": "speeduino_mx5_2020-08-16_long.mlg"}


@pytest.mark.parametrize("log", sorted(START_LOGS))
def test_start_page_runs_on_each_shared_log(shared_dir, tmp_path, log):
    """The guide's first page, map → train → calibrate --inject → diagnose → report, as
    written (only the log chosen), with no map written by hand."""
    script = _start_block()
    first, rest = script.split("\n", 1)
    assert first.startswith("LOG=../shared/data/logs/")
    script = f"LOG=../shared/data/logs/{START_LOGS[log]}\n{rest}"
    repo = tmp_path / "repo"
    repo.mkdir()
    (tmp_path / "shared").symlink_to(shared_dir)
    _run_verbatim(script, repo)
    work = repo / "work"
    assert "# " in (work / "map.toml").read_text(encoding="utf-8")
    verdicts = [json.loads(line) for line in
                (work / "diagnosis.ndjson").read_text(encoding="utf-8").splitlines()]
    assert verdicts and all(v["verdict"] in ("ok", "fault", "not_evaluated")
                            for v in verdicts)
    if log == "med17_ds1":  # 54 s: two pieces, nothing calibrates, nothing decided
        assert {v["verdict"] for v in verdicts} == {"not_evaluated"}
    page = (work / "report.html").read_text(encoding="utf-8")
    for v in verdicts:
        assert f"{v['name']}</td>" in page


def test_the_guide_has_a_walkthrough():
    blocks = _walkthrough_blocks()
    assert len(blocks) == 2
    assert all("o2diag report" in b and "o2diag diagnose" in b for b in blocks)


@pytest.mark.parametrize("block", [0, 1], ids=["bmw_mhd", "mx5_speeduino"])
def test_walkthrough_runs_verbatim(shared_dir, tmp_path, block):
    repo = tmp_path / "repo"
    repo.mkdir()
    (repo / "examples").symlink_to(ROOT / "examples")
    (tmp_path / "shared").symlink_to(shared_dir)
    script = _walkthrough_blocks()[block]
    _run_verbatim(script, repo)
    workdir = repo / ("work" if block == 0 else "mx5")
    verdicts = [json.loads(line) for line in
                (workdir / "diagnosis.ndjson").read_text(encoding="utf-8").splitlines()]
    assert len(verdicts) == (5 if block == 0 else 3)
    page = (workdir / "report.html").read_text(encoding="utf-8")
    summary = page[page.index("Summary: diagnosed trips"):page.index("<h2 id='data'>")]
    for v in verdicts:
        assert f"{v['name']}</td>" in summary
    # both runs are weak (models fitted on one log, a handful of trips): the report says so
    assert "Warnings (results are weak" in summary
    assert "healthy trips: 0 false alarms in" in summary
