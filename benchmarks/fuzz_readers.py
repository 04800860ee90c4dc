"""Fuzz harness over every reader: mutated MF4 (MDF 4 and 3), CSV, Parquet, MSL and MLG (v1,
v2) files must load or end in a typed o2diag error naming the file, within bounded time.

    python benchmarks/fuzz_readers.py [--cases 10000] [--seed 0]

Seeds are small valid files of each format; each case applies one or more mutations
(truncation, bit flips, overwritten / deleted / duplicated spans; for text: garbage rows,
another delimiter, text or NaN/inf in numeric cells, time stamps backwards or duplicated,
duplicate and non-ASCII channel names, constant and empty channels; for MLG: hostile field
counts, record lengths and versions) and calls :func:`o2diag.io.load_measurement`. Prints the
cases run, the outcomes by type, the slowest case and the crashes (any exception that is not
an ``O2DiagError``), which must be 0. ``run`` is importable (``tests/test_fuzz.py`` runs a
short campaign in the default suite).
"""

from __future__ import annotations

import argparse
import io
import signal
import struct
import tempfile
import time
import traceback
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

CASE_SECONDS = 5.0


# --- seed files -----------------------------------------------------------------------------
def _recording(n: int = 60) -> Any:
    from o2diag.recording import Recording

    t = np.arange(n) * 0.02
    data = {"engine_speed": 1500 + 10 * np.sin(t), "lambda_sensor": 1 + 0.01 * np.cos(3 * t),
            "fuel_cut": (t > 0.6).astype(float), "air_mass": 200 + t}
    units = {"engine_speed": "rpm", "lambda_sensor": "-", "fuel_cut": "-",
             "air_mass": "mg/stroke"}
    return Recording.from_arrays(t, data, units)


def _mlg(version: int, n: int = 40) -> bytes:
    fields = [("Time", 4, "s", 0.001), ("RPM", 2, "rpm", 1.0), ("Lambda", 2, "", 0.001),
              ("CLT", 1, "C", 1.0)]
    desc = b""
    for name, kind, unit, scale in fields:
        d = bytes([kind]) + name.encode().ljust(34, b"\0") + unit.encode().ljust(10, b"\0")
        d += b"\0" + struct.pack(">ff", scale, 0.0) + b"\0"
        if version == 2:
            d += b"".ljust(34, b"\0")
        desc += d
    record_length = 4 + 2 + 2 + 1
    header_size = 22 if version == 1 else 24
    begin = header_size + len(desc) + 8
    if version == 1:
        header = b"MLVLG\0" + struct.pack(">HIHIHH", 1, 0, 0, begin, record_length, len(fields))
    else:
        header = b"MLVLG\0" + struct.pack(">HIIIHH", 2, 0, 0, begin, record_length,
                                          len(fields))
    body = header + desc + b"info\0\0\0\0"
    for i in range(n):
        rec = struct.pack(">IHHB", 20 * i, 1500 + i, 1000 + (i % 7), 90)
        body += bytes([0, i % 256]) + struct.pack(">H", i) + rec + bytes([sum(rec) % 256])
        if i == n // 2:
            body += bytes([1, 0, 0, 0]) + b"marker".ljust(50, b"\0")
    return body


def _msl(n: int = 40) -> bytes:
    lines = ['"speeduino 202207"', '"Capture Date: today"', "Time\tRPM\tLambda\tDFCO",
             "s\trpm\t\t"]
    for i in range(n):
        lines.append(f"{0.025 * i:.3f}\t{1500 + i}\t{1.0 + 0.001 * (i % 5):.3f}\t"
                     f"{'Off' if i % 9 else 'On'}")
        if i == n // 3:
            lines.append("MARK 001 - DROPOUT")
    return ("\n".join(lines) + "\n").encode()


def _foreign_csv(n: int = 40) -> bytes:
    lines = ["Zeit;nMot;lamSns;tKuehl", "s;U/min;-;grad C"]
    lines += [f"{0.02 * i:.2f};{1500 + i};{1 + 0.001 * i:.3f};90".replace(".", ",")
              for i in range(n)]
    return ("\r\n".join(lines) + "\r\n").encode("latin-1")


def seeds(folder: Path) -> dict[str, bytes]:
    """One small valid file per format, as bytes keyed by file name."""
    from asammdf import MDF, Signal

    from o2diag.io import write_recording

    rec = _recording()
    out = {}
    for ext in (".mf4", ".csv", ".parquet"):
        path = write_recording(rec, folder / f"own{ext}")
        out[f"own{ext}"] = path.read_bytes()
    t = np.arange(50) * 0.02
    for version, name in (("4.10", "foreign.mf4"), ("3.30", "foreign.mdf")):
        with MDF(version=version) as mdf:
            mdf.append([Signal(1500 + t, t, name="nEng", unit="1/min"),
                        Signal(1 + 0 * t, t, name="lamSnsUp", unit="-")])
            mdf.save(folder / name, overwrite=True)
        out[name] = (folder / name).read_bytes()
    out["foreign.csv"] = _foreign_csv()
    out["log.msl"] = _msl()
    out["v1.mlg"] = _mlg(1)
    out["v2.mlg"] = _mlg(2)
    return out


# --- mutations ------------------------------------------------------------------------------
def _binary(data: bytes, rng: np.random.Generator) -> bytes:
    b = bytearray(data)
    if not b:
        return bytes(b)
    op = int(rng.integers(6))
    n = len(b)
    if op == 0:  # truncate
        return bytes(b[: int(rng.integers(0, n))])
    if op == 1:  # bit flips
        for _ in range(int(rng.integers(1, 9))):
            i = int(rng.integers(n))
            b[i] ^= 1 << int(rng.integers(8))
        return bytes(b)
    i = int(rng.integers(n))
    span = int(rng.integers(1, max(2, min(64, n - i + 1))))
    if op == 2:  # overwrite a span with noise
        b[i:i + span] = rng.integers(0, 256, span, dtype=np.uint8).tobytes()
        return bytes(b)
    if op == 3:  # delete a span
        del b[i:i + span]
        return bytes(b)
    if op == 4:  # duplicate a span
        b[i:i] = b[i:i + span]
        return bytes(b)
    b[i:i + 4] = rng.choice([b"\xff\xff\xff\xff", b"\0\0\0\0", b"\x7f\xff\xff\xff"])
    return bytes(b)


def _text(data: bytes, rng: np.random.Generator, sep: str) -> bytes:
    text = data.decode("latin-1")
    lines = text.splitlines()
    op = int(rng.integers(11))
    body = list(range(2, len(lines))) or [0]
    k = int(rng.choice(body))
    if op == 0:
        lines.insert(k, "".join(chr(int(c)) for c in rng.integers(32, 127, 30)))
    elif op == 1:
        lines = [ln.replace(sep, rng.choice([",", "\t", "|", " "])) for ln in lines]
    elif op == 2 and k < len(lines):
        cells = lines[k].split(sep)
        cells[int(rng.integers(len(cells)))] = rng.choice(["abc", "", "1e999", "--", "0x1F"])
        lines[k] = sep.join(cells)
    elif op == 3 and k < len(lines):
        cells = lines[k].split(sep)
        cells[int(rng.integers(len(cells)))] = rng.choice(["nan", "inf", "-inf", "NaN"])
        lines[k] = sep.join(cells)
    elif op == 4 and len(lines) > 6:  # time backwards
        a, b = sorted(rng.choice(body, 2, replace=False))
        lines[a], lines[b] = lines[b], lines[a]
    elif op == 5 and k < len(lines):  # duplicated time stamps
        lines.insert(k, lines[k])
    elif op == 6:  # duplicate and non-ASCII channel names
        hdr = 0 if "Time" not in text else next(i for i, ln in enumerate(lines)
                                                if ln.startswith("Time"))
        cells = lines[hdr].split(sep)
        if len(cells) > 2:
            cells[-1] = rng.choice([cells[1], "λ-Sonde °C", "", "n\u00e9\u00e9"])
        lines[hdr] = sep.join(cells)
    elif op == 7:  # header (and units) only
        lines = lines[: int(rng.integers(0, 3))]
    elif op == 8:  # a constant or empty channel
        col = int(rng.integers(1, 3))
        for i in body:
            if i < len(lines):
                cells = lines[i].split(sep)
                if col < len(cells):
                    cells[col] = "" if rng.random() < 0.5 else "7"
                lines[i] = sep.join(cells)
    elif op == 9:  # ragged rows
        if k < len(lines):
            lines[k] = lines[k] + sep + "1" + sep + "2"
    else:
        return _binary(data, rng)
    return ("\n".join(lines) + "\n").encode("latin-1", errors="replace")


def _mlg_header(data: bytes, rng: np.random.Generator) -> bytes:
    b = bytearray(data)
    version = struct.unpack(">H", b[6:8])[0]
    op = int(rng.integers(4))
    if op == 0:
        b[6:8] = struct.pack(">H", int(rng.choice([0, 3, 65535])))
    elif op == 1:  # a field count that claims far more than the file holds
        at = 20 if version == 1 else 22
        b[at:at + 2] = struct.pack(">H", 65535)
    elif op == 2:  # record length
        at = 18 if version == 1 else 20
        b[at:at + 2] = struct.pack(">H", int(rng.integers(0, 65536)))
    else:  # data start beyond the file
        at = 14 if version == 1 else 16
        b[at:at + 4] = struct.pack(">I", 0xFFFFFFF0)
    return bytes(b)


def mutate(name: str, data: bytes, rng: np.random.Generator) -> bytes:
    """One case: one to three mutations suited to the format."""
    out = data
    for _ in range(int(rng.integers(1, 4))):
        if name.endswith(".csv"):
            out = _text(out, rng, ";" if name.startswith("foreign") else ",")
        elif name.endswith(".msl"):
            out = _text(out, rng, "\t")
        elif name.endswith(".mlg") and rng.random() < 0.3 and len(out) >= 24:
            out = _mlg_header(out, rng)
        else:
            out = _binary(out, rng)
    return out


# --- the campaign ---------------------------------------------------------------------------
class _Timeout(Exception):
    pass


def _alarm(signum: int, frame: Any) -> None:
    raise _Timeout


def run(cases: int = 10000, seed: int = 0, folder: Path | None = None) -> dict[str, Any]:
    """Run the campaign; returns cases, outcomes by type, crashes, timing.

    Parameters
    ----------
    cases : int
        Number of mutated files to load.
    seed : int
        Seed of every mutation.
    folder : Path, optional
        Scratch folder (default a temporary one).
    """
    import warnings

    from o2diag.exceptions import O2DiagError
    from o2diag.io import load_measurement

    rng = np.random.default_rng(seed)
    outcomes: Counter[str] = Counter()
    crashes: list[dict[str, str]] = []
    slowest = (0.0, "")
    with tempfile.TemporaryDirectory(dir=folder) as tmp_name:
        tmp = Path(tmp_name)
        base = seeds(tmp)
        names = sorted(base)
        old = signal.signal(signal.SIGALRM, _alarm)
        t_all = time.perf_counter()
        try:
            for i in range(cases):
                name = names[i % len(names)]
                data = mutate(name, base[name], rng)
                path = tmp / f"case{i % 50}_{name}"
                path.write_bytes(data)
                t0 = time.perf_counter()
                signal.setitimer(signal.ITIMER_REAL, CASE_SECONDS)
                try:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        load_measurement(path)
                    outcomes["Recording"] += 1
                except O2DiagError as exc:
                    outcomes[type(exc).__name__] += 1
                    if path.name not in str(exc):
                        crashes.append({"case": str(i), "seed_file": name,
                                        "error": f"message does not name the file: {exc}"})
                except _Timeout:
                    outcomes["timeout"] += 1
                    crashes.append({"case": str(i), "seed_file": name, "error": "timeout"})
                except Exception as exc:  # a crash is what we count
                    outcomes["crash"] += 1
                    buf = io.StringIO()
                    traceback.print_exception(exc, limit=-3, file=buf)
                    crashes.append({"case": str(i), "seed_file": name,
                                    "error": f"{type(exc).__name__}: {exc}",
                                    "trace": buf.getvalue()[-600:]})
                finally:
                    signal.setitimer(signal.ITIMER_REAL, 0)
                dt = time.perf_counter() - t0
                if dt > slowest[0]:
                    slowest = (dt, name)
        finally:
            signal.signal(signal.SIGALRM, old)
        seconds = time.perf_counter() - t_all
    import gc

    gc.collect()  # a decoder that corrupted memory would crash here, not hide
    return {"cases": cases, "seconds": seconds, "outcomes": dict(outcomes),
            "crashes": crashes, "slowest_case_s": slowest[0], "slowest_format": slowest[1]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=10000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    result = run(args.cases, args.seed)
    print(f"{result['cases']} cases in {result['seconds']:.1f} s; slowest case "
          f"{result['slowest_case_s'] * 1000:.0f} ms ({result['slowest_format']})")
    for k, v in sorted(result["outcomes"].items(), key=lambda kv: -kv[1]):
        print(f"  {k:20s} {v}")
    print(f"crashes: {len(result['crashes'])}")
    for c in result["crashes"][:20]:
        print("  ", c["seed_file"], c["error"][:200])
        if "trace" in c:
            print("    ", c["trace"].replace("\n", "\n     ")[-400:])


if __name__ == "__main__":
    main()
