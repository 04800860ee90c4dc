"""``o2diag map`` on the shared real logs: the proposed map names the same column as the
hand-written example map for every channel the example maps, or says why it chose
differently; it loads as it is, and the CLI writes it atomically."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest

from o2diag.cli import main
from o2diag.io import read_raw
from o2diag.io.channelmap import channel_map_from_dict, load_channel_map
from o2diag.io.proposal import TARGETS, known_names, propose_channel_map

ROOT = Path(__file__).resolve().parents[1]
LOGS = {
    "bmw_mhd": "bmw_n55_mhd_2020-02-25_drive_13hz.csv",
    "audi_med17_ds1": "audi_rs3_med17_ds1_2023-05-19_90hz.csv",
    "speeduino_mx5": "speeduino_mx5_2020-08-16_long.mlg",
    "speeduino_scudderfish": "speeduino_scudderfish_2025-05-17_16-58-50_nogps.msl",
}


@pytest.mark.parametrize("example", sorted(LOGS))
def test_proposal_agrees_with_the_example_map(shared_dir, example):
    raw = read_raw(shared_dir / "data/logs" / LOGS[example])
    proposal = propose_channel_map([raw])
    cmap = load_channel_map(ROOT / "examples" / f"{example}.toml")
    compared = 0
    for src in cmap.sources:
        if src.target not in TARGETS:
            continue  # a channel of the example's own naming (boost_pressure, rl_w)
        column = raw.find(src.name, src.target)
        chosen = proposal.choices.get(src.target)
        if chosen is not None and chosen.column == column:
            compared += 1
            continue
        # chosen differently: the proposal refused the example's column and says why
        reasons = dict(proposal.refused.get(src.target, []))
        assert column in reasons, (example, src.target, column, chosen)
        assert reasons[column], (example, src.target)
    assert compared >= 6
    # the map loads as it is and reads the log
    from o2diag.io.raw import build_recording

    rec = build_recording(raw, channel_map_from_dict(proposal.to_dict(), "proposed"))
    assert {"lambda_sensor", "throttle"} <= set(rec.channels)


def test_the_choices_differ_from_the_examples_only_where_the_log_says_so(shared_dir):
    mx5 = propose_channel_map([read_raw(shared_dir / "data/logs" / LOGS["speeduino_mx5"])])
    assert dict(mx5.refused["fuel_cut"])["DFCO"] == "never set in this log"
    assert "vehicle_speed" in mx5.missing  # logged, but 0 throughout
    # Lambda and AFR both fit: the first is chosen, the other listed as ambiguous
    assert mx5.choices["lambda_sensor"].column == "Lambda"
    assert mx5.alternatives["lambda_sensor"] == ["AFR"]
    assert "# Also fit" in mx5.to_toml()
    scud = propose_channel_map([read_raw(shared_dir / "data/logs"
                                         / LOGS["speeduino_scudderfish"])])
    assert "constant" in dict(scud.refused["lambda_controller"])["Gego"]
    bmw = propose_channel_map([read_raw(shared_dir / "data/logs" / LOGS["bmw_mhd"])])
    # the throttle channel logs degrees with 1600° artefacts: the pedal stands in
    assert bmw.choices["throttle"].column == "Accel Ped. Pos. (%)"
    assert "unit '*'" in dict(bmw.refused["throttle"])["Throttle Position (*)"]
    # a boost gauge clipped at 0 is not the manifold pressure
    assert "manifold_pressure" not in bmw.choices
    audi = propose_channel_map([read_raw(shared_dir / "data/logs" / LOGS["audi_med17_ds1"])])
    # the computed injection time does not fall in overrun; the HDEV fuel flow does
    assert "injector_pulse_width" not in audi.choices
    assert "not cut in overrun" in dict(audi.refused["injector_pulse_width"])[
        "Inj puls all(ti_l)(ms)"]
    assert audi.choices["fuel_flow"].column.endswith("(dmkrhdev_w)(g/min)")


def test_every_target_has_names_and_what_it_loses():
    table = known_names()
    assert set(TARGETS) <= set(table)
    for target in TARGETS:
        assert table[target]["names"], target
        assert table[target]["loses"], target


def test_map_cli_writes_a_map_that_loads(shared_dir, tmp_path, capsys):
    log = shared_dir / "data/logs" / LOGS["bmw_mhd"]
    out = tmp_path / "maps" / "bmw.toml"
    assert main(["map", str(log), "-o", str(out)]) == 0
    text = out.read_text(encoding="utf-8")
    assert "# " in text and "[channels]" in text
    cmap = load_channel_map(out)
    assert {s.target for s in cmap.sources} >= {"engine_speed", "lambda_sensor",
                                                  "lambda_setpoint", "lambda_controller"}
    printed = capsys.readouterr().out
    assert "fuel cut-offs read from: lambda_setpoint" in printed
    assert main(["map", str(log), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["kind"] == "channel_map_proposal"
    assert tomllib.loads(result["toml"])["channels"]["lambda_sensor"] == "Lambda bank 1"
    assert result["channels"]["throttle"]["column"] == "Accel Ped. Pos. (%)"
    # a bad output name is refused before any work, nothing written
    assert main(["map", str(log), "-o", str(tmp_path / "bmw.txt")]) == 2
    assert not (tmp_path / "bmw.txt").exists()


def test_inspect_without_a_map_names_the_map_command(shared_dir, capsys):
    log = shared_dir / "data/logs" / LOGS["audi_med17_ds1"]
    assert main(["inspect", str(log)]) == 0
    assert "o2diag map" in capsys.readouterr().err
