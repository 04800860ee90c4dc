"""train → calibrate → diagnose → evaluate on CSV trips with a channel map and channel names
and units other than o2diag's own (the issue's "done when")."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from o2diag.cli import main
from o2diag.exceptions import FileFormatError
from o2diag.jobs import read_labels

#: o2diag channel → (the logger's name, its unit, factor from o2diag's unit to it)
LOGGER = {
    "engine_speed": ("nEng", "1/min", 1.0),
    "vehicle_speed": ("vVeh", "km/h", 1.0),
    "air_mass": ("mAirCyl", "mg/Hub", 1.0),
    "fuel_mass": ("mFuCyl", "mg/Hub", 1.0),
    "maf": ("dmAirHfm", "g/s", 1000.0 / 3600.0),
    "rail_pressure": ("pRail", "MPa", 0.1),
    "lambda_controller": ("facLamCtl", "%", 100.0),
    "lambda_sensor": ("lamSnsUp", "-", 1.0),
    "coolant_temperature": ("tCoolant", "degC", 1.0),
    "fuel_cut": ("stDFCO", "-", 1.0),
    "sensor_ready": ("stSnsRdy", "-", 1.0),
}

MAP = """
[options]
raster = 0.1

[channels]
engine_speed = "nEng"
vehicle_speed = "vVeh"
air_mass = "mAirCyl"
fuel_mass = "mFuCyl"
maf = "dmAirHfm"
rail_pressure = "pRail"
lambda_controller = { name = "facLamCtl", convention = "percent_neutral_100" }
lambda_sensor = "lamSnsUp"
coolant_temperature = "tCoolant"
fuel_cut = { name = "stDFCO", kind = "flag" }
sensor_ready = { name = "stSnsRdy", kind = "flag" }
"""


def _write_csv(path, seed, fault=None):
    from o2diag.sim import Fault, SensorParams, simulate

    rec = simulate("nedc", fault=Fault(*fault) if fault else None,
                   sensor=SensorParams().sample(seed), raster=0.02, random_state=seed)
    cols = {"Zeit": rec.time}
    units = {"Zeit": "s"}
    for ours, (name, unit, factor) in LOGGER.items():
        cols[name] = rec[ours] * factor
        units[name] = unit
    frame = pd.DataFrame(cols)
    with open(path, "w", encoding="utf-8", newline="") as fh:
        fh.write(";".join(frame.columns) + "\n")
        fh.write(";".join(units[c] for c in frame.columns) + "\n")
        frame.to_csv(fh, sep=";", header=False, index=False, float_format="%.6g")


@pytest.fixture(scope="module")
def trips(tmp_path_factory):
    root = tmp_path_factory.mktemp("csv_trips")
    # the time channel named under [channels], as DESIGN.md §3 lists it
    (root / "logger.toml").write_text(MAP.replace('[channels]', '[channels]\ntime = "Zeit"'),
                                      encoding="utf-8")
    for i, seed in enumerate((3, 4, 5, 6)):
        _write_csv(root / f"healthy{i}.csv", seed)
    _write_csv(root / "faulty_slow.csv", 7, ("symmetric_slow", 3.0))
    _write_csv(root / "faulty_delay.csv", 8, ("lean_to_rich_delay", 0.3))
    return root


@pytest.fixture(scope="module")
def chain(trips):
    """train → calibrate → diagnose through the command line, once for the module."""
    import contextlib
    import io

    cmap = str(trips / "logger.toml")
    model = str(trips / "model.o2m")
    calibrated = str(trips / "calibrated.o2m")
    outputs = {}
    for name, args in (
        ("train", ["train", str(trips / "healthy0.csv"), "--channels", cmap, "--delays", "3",
                   "--hidden", "4", "--epochs", "15", "-o", model, "--json"]),
        ("calibrate", ["calibrate", model, *(str(trips / f"healthy{i}.csv") for i in (1, 2, 3)),
                       "--channels", cmap, "-o", calibrated, "--json"]),
        ("diagnose", ["diagnose", calibrated, str(trips / "healthy0.csv"),
                      str(trips / "faulty_slow.csv"), str(trips / "faulty_delay.csv"),
                      "--channels", cmap, "--json", "--workdir", str(trips),
                      "--plots", str(trips / "figures"), "--workers", "2"]),
    ):
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            code = main(args)
        assert code == 0, name
        outputs[name] = buf.getvalue()
    return trips, cmap, calibrated, outputs


def test_train_calibrate_diagnose_evaluate_on_foreign_csv(chain, capsys):
    trips, cmap, calibrated, out = chain
    trained = json.loads(out["train"])
    assert trained["inputs"] == ["air_mass", "fuel_mass", "maf", "rail_pressure",
                                 "lambda_controller"]
    cal = json.loads(out["calibrate"])
    assert cal["held_out"]["transitions"]["false_alarm_trips"]["count"] == 0
    verdicts = [json.loads(line) for line in out["diagnose"].strip().splitlines()]
    assert [v["verdict"] for v in verdicts] == ["ok", "fault", "fault"]
    assert [v["pattern"] for v in verdicts] == [None, "symmetric_slow", "lean_to_rich_delay"]
    assert verdicts[1]["dtc"]["codes"] == ["P0133"]
    # another code on the next trip: both pending, neither failed twice in a row
    assert verdicts[2]["dtc"] == {"codes": ["P015B"], "confirmed": [], "pending": ["P015B"],
                                  "status": "pending"}
    assert (trips / "diagnosis.ndjson").read_text().count("\n") == 3
    assert (trips / "figures" / "faulty_delay_timeline.png").stat().st_size > 10_000
    assert (trips / "figures" / "fuel_cut_off_answers.png").is_file()
    est = verdicts[2]["directions"]["lean_to_rich"]["extra_delay_s"]
    assert est == pytest.approx(0.3, abs=0.06)
    labels = trips / "labels.csv"
    labels.write_text("file,fault,severity,aged\nhealthy0.csv,,,false\n"
                      "faulty_slow.csv,symmetric_slow,3,false\n"
                      "faulty_delay.csv,lean_to_rich_delay,0.3,false\n")
    assert main(["evaluate", calibrated, "--labels", str(labels), "--channels", cmap,
                 "--json", "--workdir", str(trips)]) == 0
    ev = json.loads(capsys.readouterr().out)["rules"]["transitions"]
    assert ev["detection"]["must_detect"]["count"] == 2
    assert ev["false_alarms"]["healthy"] == {"count": 0, "n": 1, "rate": 0.0,
                                             "interval": [0.0, 0.975]}
    assert ev["isolation"]["accuracy"]["count"] == 2
    assert (trips / "evaluation.json").is_file()


def _report(chain, tmp_path):
    trips, cmap, calibrated, _ = chain
    out = tmp_path / "report.html"
    assert main(["report", str(trips), "-o", str(out), "--model", calibrated,
                 "--channels", cmap]) == 0
    return out


def test_report_is_self_contained(chain, tmp_path):
    import base64
    import io
    import re

    from matplotlib.image import imread

    page = _report(chain, tmp_path).read_text(encoding="utf-8")
    for section in ("Data", "Model card", "Monitor calibration", "Residuals and decisions",
                    "Trips", "Evaluation", "Fig 5.6", "Fig 5.7", "faulty_delay.csv",
                    "Rise share in closed loop"):
        assert section in page, section
    refs = re.findall(r"""(?:src|href)\s*=\s*['"]([^'"]*)['"]""", page)
    outside = [r[:40] for r in refs if not r.startswith(("data:", "#"))]
    assert refs and not outside, outside  # images inline, links only within the page
    assert "@import" not in page and "url(" not in page
    images = re.findall(r"src='data:image/png;base64,([^']*)'", page)
    assert len(images) >= 8
    for data in images:
        pixels = imread(io.BytesIO(base64.b64decode(data)), format="png")
        assert pixels.ndim == 3 and float(pixels[..., :3].std()) > 0.01  # not blank
    assert "not in this workdir" in page  # stages not run here are named, not hidden


def test_report_renders_in_a_browser(chain, tmp_path):
    import shutil
    import subprocess

    browser = next((b for b in ("chromium", "chromium-browser", "google-chrome")
                    if shutil.which(b)), None)
    if browser is None:
        pytest.skip("no headless browser (Debian: apt-get install chromium); the static "
                    "check of the report still ran")
    page = _report(chain, tmp_path)
    shot = tmp_path / "shot.png"
    subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu",
                    "--hide-scrollbars", "--virtual-time-budget=10000",
                    "--window-size=1200,1600",
                    f"--screenshot={shot}", page.as_uri()],
                   check=False, capture_output=True, timeout=120)
    assert shot.is_file(), "the browser wrote no screenshot"
    from matplotlib.image import imread

    pixels = imread(shot)
    assert pixels.shape[0] >= 1000 and float(pixels[..., :3].std()) > 0.02


def test_monitor_commands_refuse_bad_input(trips, tmp_path, capsys):
    cmap = str(trips / "logger.toml")
    uncalibrated = tmp_path / "u.o2m"
    assert main(["train", str(trips / "healthy0.csv"), "--channels", cmap, "--delays", "2",
                 "--hidden", "3", "--epochs", "3", "-o", str(uncalibrated)]) == 0
    capsys.readouterr()
    assert main(["diagnose", str(uncalibrated), str(trips / "healthy1.csv")]) == 2
    assert "no monitor calibration" in capsys.readouterr().err
    bad = tmp_path / "broken.csv"
    bad.write_text("Zeit;nEng\ns;1/min\n0;800\n0.02;abc\n")
    assert main(["calibrate", str(uncalibrated), str(bad), str(bad), "--channels", cmap]) == 2
    assert "broken.csv" in capsys.readouterr().err
    assert main(["evaluate", str(uncalibrated)]) == 2
    assert "--labels FILE, --simulate N or --healthy LOG" in capsys.readouterr().err
    labels = tmp_path / "labels.csv"
    labels.write_text("file,fault\nx.csv,slow_sensor\n")
    with pytest.raises(FileFormatError, match="line 2: fault 'slow_sensor'"):
        read_labels(labels)
    labels.write_text("file,fault,severity\nx.csv,symmetric_slow,\n")
    with pytest.raises(FileFormatError, match="needs a severity"):
        read_labels(labels)


def test_parallel_diagnosis_and_recalibration_are_identical(chain, tmp_path):
    """The same verdicts in this process and on two worker processes; the same calibration
    twice gives byte-identical model files (no time stamps, no absolute paths inside)."""
    import contextlib
    import io

    def verdicts(text):  # every field but the wall times
        docs = [json.loads(line) for line in text.strip().splitlines()]
        stages = {"reading", "answers", "residuals", "estimation", "decision"}
        assert all(set(d.pop("timings")) == stages for d in docs)
        return docs

    trips, cmap, calibrated, out = chain
    files = [str(trips / f) for f in ("healthy0.csv", "faulty_slow.csv", "faulty_delay.csv")]
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["diagnose", calibrated, *files, "--channels", cmap, "--json",
                     "--workers", "1"]) == 0  # the chain ran on two workers
    assert verdicts(buf.getvalue()) == verdicts(out["diagnose"])
    # every one of these trips decides both directions, so carrying over changes nothing
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["diagnose", calibrated, *files, "--channels", cmap, "--json",
                     "--carry-over"]) == 0
    assert verdicts(buf.getvalue()) == verdicts(out["diagnose"])
    again = tmp_path / "again.o2m"
    assert main(["calibrate", str(trips / "model.o2m"),
                 *(str(trips / f"healthy{i}.csv") for i in (1, 2, 3)), "--channels", cmap,
                 "-o", str(again), "--json"]) == 0
    assert again.read_bytes() == (trips / "calibrated.o2m").read_bytes()
    from o2diag.narx.modelfile import model_document

    assert str(trips) not in json.dumps(model_document(again))


def test_a_committee_trains_calibrates_and_diagnoses_like_one_network(trips, tmp_path, capsys):
    cmap = str(trips / "logger.toml")
    model, cal = tmp_path / "c.o2m", tmp_path / "cc.o2m"
    assert main(["train", str(trips / "healthy0.csv"), "--channels", cmap, "--delays", "3",
                 "--hidden", "4", "--epochs", "10", "--committee", "1", "-o", str(model),
                 "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["committee"] == 4
    assert main(["calibrate", str(model), *(str(trips / f"healthy{i}.csv") for i in (1, 2)),
                 "-o", str(cal), "--json"]) == 0
    capsys.readouterr()
    assert main(["diagnose", str(cal), str(trips / "faulty_delay.csv"), "--json"]) == 0
    verdict = json.loads(capsys.readouterr().out)
    assert verdict["verdict"] == "fault" and verdict["pattern"] == "lean_to_rich_delay"


def test_calibrate_with_injected_parts_places_thresholds_from_them(chain, tmp_path, capsys):
    """`calibrate --inject`: copies of the healthy trips with the six must-detect faults
    place the cut-off rule's thresholds between the healthy answers and theirs, a
    worst-acceptable copy of each passes, and the calibrated model still passes the healthy
    trip and finds both faults."""
    trips, cmap, _, _ = chain
    target = tmp_path / "injected.o2m"
    assert main(["calibrate", str(trips / "model.o2m"),
                 *(str(trips / f"healthy{i}.csv") for i in (1, 2, 3)), "--channels", cmap,
                 "--inject", "-o", str(target), "--json"]) == 0
    cal = json.loads(capsys.readouterr().out)
    # three healthy trips, six patterns and a worst-acceptable part each
    assert cal["trips"]["faulty"] == 3 * 7
    assert any("injected copies" in n and "worst-acceptable" in n for n in cal["notes"])
    for rule in ("transitions", "combined"):
        assert cal["held_out"][rule]["must_pass_copies_failed"] == {
            **cal["held_out"][rule]["must_pass_copies_failed"], "count": 0, "n": 3}
    th = cal["thresholds"]["transitions"]
    bounds = {b for d in th["bound_by"].values() for b in d.values()}
    assert "between healthy and injected" in bounds
    assert "grey-zone middle" not in bounds
    # the calibrated cut-off rule finds the must-detect copies that placed it (in sample; μ1
    # is their lower quartile, so a copy that reads less than most may pass)
    found = cal["held_out"]["transitions"]["must_detect_copies_found"]
    assert found["n"] == 3 * 6 and found["rate"] >= 0.9
    # what each form does to the answers, stored to name delay against slow
    assert set(th["form_signatures"]) == {"rich_to_lean", "lean_to_rich"}
    for sig in th["form_signatures"].values():
        assert sig["delay"][0] > 1.0  # a delay copy reads late by more than an answer's spread
    assert main(["diagnose", str(target), str(trips / "healthy0.csv"),
                 str(trips / "faulty_slow.csv"), str(trips / "faulty_delay.csv"),
                 "--channels", cmap, "--json"]) == 0
    verdicts = [json.loads(line) for line in capsys.readouterr().out.strip().splitlines()]
    assert [v["verdict"] for v in verdicts] == ["ok", "fault", "fault"]
    # the rise-share test is stored with the combined rule, and each diagnosis shows it
    share = cal["thresholds"]["combined"]["asymmetry"]
    assert share is not None and share["trips"] == 3
    for v in verdicts:
        assert v["rise_share"]["steps"] > 0
        assert set(v["rise_share"]["directions"]) == {"rich_to_lean", "lean_to_rich"}
    # the text output says what it decides
    assert main(["calibrate", str(trips / "model.o2m"),
                 *(str(trips / f"healthy{i}.csv") for i in (1, 2, 3)), "--channels", cmap,
                 "-o", str(tmp_path / "text.o2m")]) == 0
    assert "  combined: rise-share test, from 3 healthy trips" in capsys.readouterr().out
    # the calibration measures its own power per direction; here it is capable
    power = cal["held_out"]["combined"]["capability"]
    assert set(power) == {"rich_to_lean", "lean_to_rich"}
    for d in power.values():  # 4 patterns act in each direction, 3 copies each
        assert d["n"] + d["undecided"] == 3 * 4 and d["n"] == d["found"] + d["passed"]
        assert d["n"] and d["found"] >= 0.9 * d["n"]
    # a calibration that found few of its lean-to-rich copies: a pass there is no evidence
    from o2diag.narx import load, save

    net, meta = load(target)
    weakened = meta["monitor"]["held_out"]["combined"]["capability"]["lean_to_rich"]
    weakened.update(found=2, count=2, passed=weakened["n"] - 2)
    weak = tmp_path / "weak.o2m"
    save(net, weak, meta)
    assert main(["diagnose", str(weak), str(trips / "healthy0.csv"),
                 str(trips / "faulty_delay.csv"), "--channels", cmap, "--json"]) == 0
    healthy, faulty = [json.loads(line) for line in
                       capsys.readouterr().out.strip().splitlines()]
    assert healthy["verdict"] == "not_evaluated"
    assert (f"found 2 of the {weakened['n']} must-detect copies it decided in the "
            "lean-to-rich direction") in healthy["reason"] and "passed: " in healthy["reason"]
    assert healthy["directions"]["lean_to_rich"]["capable"] is False
    assert healthy["directions"]["rich_to_lean"]["capable"] is True
    assert faulty["verdict"] == "fault"  # a fault found is evidence whatever the power


def test_evaluate_with_injected_faults_gives_the_severity_curve(chain, capsys):
    """`evaluate --healthy`: a healthy log as logged and with the six patterns at four
    severities injected, judged by the calibrated model: no false alarm, the must-detect
    copies found, and detection growing with severity."""
    trips, cmap, calibrated, _ = chain
    assert main(["evaluate", calibrated, "--healthy", str(trips / "healthy0.csv"),
                 "--channels", cmap, "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["injected"]["copies"] == 6 * 4 and res["injected"]["trips"] == 1
    ev = res["rules"][res["default_rule"]]
    assert ev["false_alarms"]["healthy"]["count"] == 0
    must = ev["detection"]["must_detect"]
    assert must["n"] == 12 and must["count"] >= 10, must
    for rows in ev["severity_curve"].values():
        found = [r["count"] for r in rows]  # in order of severity
        assert found[-1] >= found[0]


def test_calibrate_takes_a_monitor_profile(chain, tmp_path, capsys):
    """Every constant of the monitor can come from a TOML profile; it is stored in the model,
    and a profile with an unknown setting is refused in one line naming the file."""
    trips, cmap, _, _ = chain
    profile = tmp_path / "profile.toml"
    profile.write_text("[monitor]\ntau_nominal = 0.1\nmust_detect_delay = 0.4\n"
                       "decision = \"m_of_n\"\nwindow = 40\n", encoding="utf-8")
    target = tmp_path / "profiled.o2m"
    assert main(["calibrate", str(trips / "model.o2m"),
                 *(str(trips / f"healthy{i}.csv") for i in (1, 2, 3)), "--channels", cmap,
                 "--profile", str(profile), "--false-alarm", "1e-4", "-o", str(target),
                 "--json"]) == 0
    capsys.readouterr()
    from o2diag.narx import load

    _, meta = load(target)
    config = meta["monitor"]["config"]
    # the profile's window holds: no command-line default overrides it
    assert (config["tau_nominal"], config["must_detect_delay"], config["decision"],
            config["false_alarm"], config["window"]) == (0.1, 0.4, "m_of_n", 1e-4, 40)
    assert "sequential" not in meta["monitor"]["thresholds"]["transitions"]
    bad = tmp_path / "bad.toml"
    bad.write_text("[monitor]\ntau_nominl = 0.1\n", encoding="utf-8")
    assert main(["calibrate", str(trips / "model.o2m"), str(trips / "healthy1.csv"),
                 "--profile", str(bad), "-o", str(tmp_path / "x.o2m")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "bad.toml" in err and "tau_nominl" in err
    assert not (tmp_path / "x.o2m").exists()


def test_one_bad_log_is_named_and_skipped_the_others_diagnosed(chain, tmp_path, capsys):
    trips, cmap, calibrated, out = chain
    bad = tmp_path / "broken.csv"
    bad.write_text("time,rpm\n0,1\n", encoding="utf-8")
    code = main(["diagnose", calibrated, str(trips / "healthy0.csv"), str(bad),
                 str(trips / "faulty_slow.csv"), "--channels", cmap, "--json"])
    got = capsys.readouterr()
    assert code == 2
    errors = [line for line in got.err.splitlines() if line.startswith("o2diag: error:")]
    assert len(errors) == 1 and "broken.csv" in errors[0] and "skipped" in errors[0]
    before = {d["file"]: d for d in map(json.loads, out["diagnose"].strip().splitlines())}
    after = [json.loads(line) for line in got.out.strip().splitlines()]
    assert [d["file"] for d in after] == ["healthy0.csv", "faulty_slow.csv"]
    for d in after:
        assert (d["verdict"], d["pattern"]) == (before[d["file"]]["verdict"],
                                                before[d["file"]]["pattern"])
    # one log alone that cannot be read is the command's error, as before
    assert main(["diagnose", calibrated, str(bad), "--channels", cmap, "--json"]) == 2
    assert capsys.readouterr().out == ""


def test_a_cache_carries_analyses_from_diagnosis_to_evaluation(chain, tmp_path, monkeypatch):
    """diagnose_files then evaluate_labels on the same files with one cache: each file is
    analysed once, and both results equal those made without it."""
    import o2diag.jobs._shared as shared
    from o2diag.jobs import diagnose_files, evaluate_labels

    trips, cmap, calibrated, _ = chain
    files = [trips / "healthy0.csv", trips / "faulty_delay.csv"]
    labels = tmp_path / "labels.csv"
    labels.write_text("file,fault,severity,aged,onset_s\n"
                      f"{files[0]},,,false,\n{files[1]},lean_to_rich_delay,0.3,false,\n",
                      encoding="utf-8")
    plain_d = diagnose_files(calibrated, files, cmap)
    plain_e = evaluate_labels(calibrated, labels, cmap)
    analysed: list[str] = []
    real = shared.map_tasks

    def counting(fn, items, *args, **kwargs):
        analysed.extend(items)
        return real(fn, items, *args, **kwargs)

    monkeypatch.setattr(shared, "map_tasks", counting)
    cache: dict = {}
    cached_d = diagnose_files(calibrated, files, cmap, cache=cache)
    cached_e = evaluate_labels(calibrated, labels, cmap, cache=cache)
    assert sorted(analysed) == sorted(str(f.resolve()) for f in files)  # once each
    strip = ("timings",)
    assert [{k: v for k, v in d.items() if k not in strip} for d in cached_d] == \
        [{k: v for k, v in d.items() if k not in strip} for d in plain_d]
    assert cached_e == plain_e
