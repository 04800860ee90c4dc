import json

import pytest

from o2diag.cli import main
from o2diag.conventions import CANONICAL_CHANNELS


def test_simulate_writes_mf4_with_canonical_channels(tmp_path, capsys):
    from asammdf import MDF

    out = tmp_path / "t.mf4"
    code = main(["simulate", "--cycle", "wltc", "--fault", "rich_to_lean_slow:4", "--seed", "3",
                 "-o", str(out), "--json"])
    assert code == 0
    result = json.loads(capsys.readouterr().out)
    assert result["fault"] == {"pattern": "rich_to_lean_slow", "severity": 4.0, "onset_s": 0.0}
    assert result["summary"]["distance"] == pytest.approx(23.27, rel=0.005)
    with MDF(str(out)) as mdf:
        names = {ch.name for group in mdf.groups for ch in group.channels}
        for spec in CANONICAL_CHANNELS:
            assert spec.name in names
            assert mdf.get(spec.name).unit == spec.unit


def test_same_seed_identical_file(tmp_path):
    a, b = tmp_path / "a.parquet", tmp_path / "b.parquet"
    for path in (a, b):
        assert main(["simulate", "--cycle", "urban", "--seed", "5", "--raster", "0.1",
                     "-o", str(path)]) == 0
    assert a.read_bytes() == b.read_bytes()
    c = tmp_path / "c.parquet"
    assert main(["simulate", "--cycle", "urban", "--seed", "6", "--raster", "0.1",
                 "-o", str(c)]) == 0
    assert c.read_bytes() != a.read_bytes()


@pytest.mark.parametrize(("args", "message"), [
    (["--fault", "sticky_delay:0.3"], "unknown fault pattern 'sticky_delay'"),
    (["--fault", "symmetric_delay:-0.2"], "extra delay -0.2 s must be within"),
    (["--cycle", "ftp75"], "unknown cycle 'ftp75'"),
    (["--start", "lukewarm"], "start 'lukewarm'"),
    (["--raster", "0.001"], "raster 0.001 s must be at least"),
    (["--aged", "x"], "--aged 'x' must read FACTOR"),
    (["--seed", "abc"], "--seed"),
    (["--no-such-option"], "--no-such-option"),
])
def test_bad_options_one_line_exit_2_no_file(tmp_path, capsys, args, message):
    out = tmp_path / "t.mf4"
    code = main(["simulate", "-o", str(out), *args])
    err = capsys.readouterr().err
    assert code == 2
    assert message in err
    assert err.count("\n") == 1 and err.startswith("o2diag: error: ")
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("target", ["t.xlsx", "."])
def test_unwritable_output(tmp_path, capsys, monkeypatch, target):
    monkeypatch.chdir(tmp_path)
    code = main(["simulate", "-o", target])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert list(tmp_path.iterdir()) == []


def test_output_folders_are_created_and_files_are_no_folders(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("x")
    (tmp_path / "m.o2m").mkdir()
    for args in (["simulate", "-o", "afile/t.mf4"], ["train", "x.mf4", "-o", "afile/m.o2m"],
                 ["inspect", "x.mf4", "--workdir", "afile"], ["train", "x.mf4", "-o", "m.o2m"]):
        assert main(args) == 2, args
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and ("afile" in err or "is a folder" in err), err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "m.o2m"]
    assert main(["simulate", "--cycle", "nedc", "-o", "new/dir/t.csv"]) == 0
    assert (tmp_path / "new" / "dir" / "t.csv").is_file()


def test_help_exits_zero(capsys):
    assert main(["--help"]) == 0
    assert "simulate" in capsys.readouterr().out


def test_train_writes_a_model_that_loads_back(tmp_path, capsys):
    import numpy as np

    from o2diag.narx import load

    data = tmp_path / "map.mf4"
    assert main(["simulate", "--cycle", "steady_map", "--raster", "0.1", "-o", str(data)]) == 0
    capsys.readouterr()
    model = tmp_path / "m.o2m"
    assert main(["train", str(data), "-o", str(model), "--epochs", "20", "--hidden", "4",
                 "--json", "--plots", str(tmp_path / "plots")]) == 0
    assert {p.name for p in (tmp_path / "plots").iterdir()} == {"narx_blocks.png",
                                                                 "narx_regression.png"}
    result = json.loads(capsys.readouterr().out)
    assert result["inputs"] == ["air_mass", "fuel_mass", "maf", "rail_pressure",
                                "lambda_controller"]
    assert not any("present sample" in w for w in result["warnings"])
    net, meta = load(model)
    assert meta["raster"] == 0.1 and meta["inputs"] == result["inputs"]
    assert set(meta["training_ranges"]) >= {"air_mass", "lambda_sensor", "|dlambda_sensor/dt|"}
    again, _ = load(model)
    u = np.zeros((50, 5))
    np.testing.assert_array_equal(net.simulate(u, np.ones(5)), again.simulate(u, np.ones(5)))
    assert result["linear_term"] is False and net.network_.n_linear == 0
    linear = tmp_path / "lin.o2m"
    assert main(["train", str(data), "-o", str(linear), "--epochs", "20", "--hidden", "4",
                 "--linear-term", "--restarts", "2", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["linear_term"] is True and len(result["restart_scores"]) == 2
    kept = [n for n in result["notes"] if "of 2 kept" in n]
    assert len(kept) == 1 and f"restart {1 + int(np.argmin(result['restart_scores']))}" in kept[0]
    lin, _ = load(linear)
    assert lin.linear_term and lin.network_.sizes[1] == 5  # 4 tanh neurons and a linear one
    # a nonlinear FIR: the inputs' present and past samples, no λ fed back
    fir = tmp_path / "fir.o2m"
    assert main(["train", str(data), "-o", str(fir), "--epochs", "20", "--hidden", "4",
                 "--input-delays", "0-3,5", "--feedback-delays", "0", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["output_lags"] == [] and result["input_lags"] == [[0, 1, 2, 3, 5]] * 5
    assert any("controller's present sample" in w for w in result["warnings"])
    nfir, _ = load(fir)
    assert nfir.output_lags_ == [] and nfir.max_lag_ == 5 and nfir.network_.sizes[0] == 25
    assert main(["train", str(data), "-o", str(fir), "--input-delays", "0-x"]) == 2
    assert main(["train", str(data), "-o", str(tmp_path / "m.bin")]) == 2
    assert main(["train", str(data), "-o", str(model), "--hidden", "x"]) == 2
    assert main(["train", str(data), "-o", str(model), "--inputs", "air_mass,nope"]) == 2


def test_version_bare_command_and_flags_anywhere(capsys, tmp_path):
    from o2diag import __version__

    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"o2diag {__version__}"
    assert main([]) == 0
    assert "Usage: o2diag" in capsys.readouterr().out
    out = tmp_path / "t.csv"
    assert main(["simulate", "--cycle", "nedc", "-o", str(out), "-q"]) == 0  # -q after it
    capsys.readouterr()
    assert main(["train", str(out), "--epochs", "1", "--delays", "2", "--hidden", "2", "-o",
                 str(tmp_path / "m.o2m"), "-v"]) == 0                      # -v after it
    assert "o2diag: INFO: training a NARX" in capsys.readouterr().err
    assert main(["simulate", "--help"]) == 0
    assert "[s]" in capsys.readouterr().out  # units in brackets survive the help's markup


def test_truncated_text_logs_are_refused_unless_allowed(tmp_path, capsys, monkeypatch):
    from o2diag.io.raw import ALLOW_TRUNCATED_ENV

    monkeypatch.delenv(ALLOW_TRUNCATED_ENV, raising=False)
    path = tmp_path / "cut.csv"
    path.write_text("time,rpm,lam\n0,1000,1\n0.1,1000,1\n0.2,1000,1\n0.3,10")
    assert main(["inspect", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cut off in the middle of line 5" in err
    assert "3 whole rows" in err
    assert main(["inspect", str(path), "--allow-truncated", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)[0]
    assert report["samples"] == 3 and any("cut off" in n for n in report["notes"])
    msl = tmp_path / "cut.msl"
    msl.write_text('"speeduino"\nTime\tRPM\tAFR\ns\trpm\tAFR\n0\t900\t14.7\n0.1\t900\t14.7\n'
                   "0.2\t9")
    monkeypatch.delenv(ALLOW_TRUNCATED_ENV, raising=False)
    assert main(["inspect", str(msl)]) == 2
    assert "cut off in the middle" in capsys.readouterr().err


def test_unreachable_scheduler_is_one_error(monkeypatch):
    import o2diag._parallel
    from o2diag.exceptions import ParameterError

    monkeypatch.setattr(o2diag._parallel, "SCHEDULER_TIMEOUT", 1.0)
    with pytest.raises(ParameterError, match=r"cannot reach the dask scheduler tcp://127\.0"):
        o2diag._parallel.map_tasks(abs, [1, -2], scheduler="tcp://127.0.0.1:9")


@pytest.mark.parametrize("json_flag", [[], ["--json"]])
def test_folders_as_logs_and_misspelled_maps_are_one_line(tmp_path, capsys, json_flag):
    folder = tmp_path / "logs"
    folder.mkdir()
    assert main(["inspect", str(folder), *json_flag]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "is a folder, expected a measurement file" in err
    log = tmp_path / "t.csv"
    log.write_text("time,rpm,lam\n0,900,1\n0.1,900,1\n0.2,900,1\n0.3,900,1\n")
    bad = tmp_path / "map.toml"
    bad.write_text('[channels]\nengine_speed = "rpm"\nlamda_sensor = "lam"\n')
    assert main(["inspect", str(log), "--channels", str(bad), *json_flag]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "did you mean 'lambda_sensor'" in err


def test_report_of_a_workdir_that_only_inspect_wrote(tmp_path, capsys):
    """o2diag 0.1's inspect.json was a list: the report reads it, names every missing stage
    with its command, and shows no trip it does not have."""
    work = tmp_path / "work"
    log = tmp_path / "t.csv"
    log.write_text("time,rpm,lam\n" + "".join(f"{0.1 * i:.1f},1500,1.0\n" for i in range(300)))
    assert main(["inspect", str(log), "--workdir", str(work)]) == 0
    assert json.loads((work / "inspect.json").read_text())["kind"] == "inspection"
    (work / "inspect.json").write_text(json.dumps([{"lines": [], "pca": None}]))
    assert main(["report", str(work), "-o", str(work / "r.html")]) == 0
    page = (work / "r.html").read_text(encoding="utf-8")
    assert "diagnosis.ndjson not in this workdir: o2diag diagnose" in page
    assert "model.o2m not in this workdir" in page


def test_option_names_mean_one_thing_across_commands():
    """-o/--output is always a file or folder to write, --workdir is on every command that
    writes a result, --inject is calibrate's flag only, --onset the fault's start."""
    import typer

    from o2diag.cli import app

    group = typer.main.get_command(app)
    writes = {"simulate", "demo", "inspect", "linear", "calibrate", "diagnose", "evaluate",
              "inject"}
    for name, command in group.commands.items():  # type: ignore[attr-defined]
        visible = {o: p for p in command.params if not getattr(p, "hidden", False)
                   for o in p.opts}
        if "--output" in visible:
            assert "-o" in visible and visible["--output"] is visible["-o"], name
            out = visible["--output"]
            desc = getattr(out, "type_descriptor", None)  # typer ≥ 0.2x; else click's type
            assert desc.is_path if desc is not None else out.type.name == "path", name
        if name in writes:
            assert "--workdir" in visible, name
        if "--inject" in visible:
            assert name == "calibrate" and visible["--inject"].is_flag, name
        assert "--fault-onset" not in visible or "--onset" in visible, name
