"""Mutation fuzzer of the command line: every broken input must be exit 2 with one line.

The promise checked (``mponav run|compare|calibrate|convert``): a failure of the input is
exit status 2 with ONE line ``mponav: error: FILE: problem`` that names the file; exit 1
("unexpected ...") only for real bugs; no traceback and no raw Python warning on stderr; a
run that succeeds writes finite numbers; a converted log reads back.

Small valid logs are the seeds: a native folder (a 20 s slice of the simulated car, with
every stream), 15 s of a BROAD trial (5 s at rest, 10 s moving) as ``.mat`` and ``.hdf5``, the PX4
``sample.ulg``, all copied into a temporary folder (never into the repository).  Each case
applies one to three seeded mutations (byte flips, truncation inside a row / a number / at
half, duplicated / removed / extra rows, fields and columns, swapped columns, NaN / Inf /
huge / negative values, time jumps and reversals, out-of-range latitude / longitude /
altitude / declination, wrong types in meta.json, non-UTF-8 bytes, BROAD fields of the
wrong type or shape, ...) and runs one command in-process (``mponav.cli.main.main``) in a
worker process, with a timeout per case (a worker that hangs is killed and replaced).

Besides exit 1, tracebacks and raw warnings, a case is flagged ``silent`` when its
mutation must be noticed (an extra field, a cut number, latitude 91°, a NaN, ...) but the
run exits 0 with exactly the notes of the unmutated log.

    python3 benchmarks/fuzz_cli.py [--cases N] [--seed S] [--jobs 1] [--timeout 60]
    python3 benchmarks/fuzz_cli.py --seed S --case K [--keep DIR] [--debug]   # one case again

Needs /work/shared/data (or ``--data DIR``); the formats whose files are absent are left out.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import contextlib
import io
import json
import math
import multiprocessing as mp
import random
import re
import shutil
import signal
import sys
import tempfile
import time
import traceback
import warnings
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
FORMATS = ("native", "broad-mat", "broad-hdf5", "ulog")
FORMAT_WEIGHTS = {"native": 0.58, "broad-mat": 0.14, "broad-hdf5": 0.1, "ulog": 0.18}
COMMANDS = ("run", "compare", "calibrate", "convert")
COMMAND_WEIGHTS = (0.4, 0.3, 0.15, 0.15)
BROAD_TRIAL = "01_undisturbed_slow_rotation_A.mat"
BROAD_START = 8226  # 5 s of rest before the first movement sample (9656), then 10 s of movement
BROAD_SAMPLES = 4287  # 15 s at 285.714 Hz
NATIVE_FILES = ("imu.csv", "mag.csv", "gps.csv", "reference.csv", "meta.json")
PROBLEMS = ("exit-1", "exit-other", "timeout", "traceback", "raw-warning", "error-lines",
            "no-file", "nonfinite-output", "roundtrip", "silent", "warning-note")


# ---- the seed logs -----------------------------------------------------------------------

def make_bases(root: Path, data: Path) -> dict[str, Path]:
    """The unmutated logs, written under ``root/base``; {format: path}."""
    base = root / "base"
    base.mkdir(parents=True, exist_ok=True)
    out = {}
    from mponav.io import write_native
    from mponav.sim import simulate

    log = simulate("car", seed=0, duration_s=95.0).slice_time(74.0, 94.0)  # a 200° loop
    for k in ("truth", "program", "imu_model", "mag_model", "gps_model", "imu_discretisation"):
        log.meta.pop(k, None)
    log.meta["notes"] = ["a 20 s slice of the simulated car"]
    out["native"] = write_native(log, base / "native", overwrite=True)
    trial = data / "broad" / BROAD_TRIAL
    if trial.is_file():
        import scipy.io

        f = scipy.io.loadmat(str(trial))
        fields = {k: (v[BROAD_START:BROAD_START + BROAD_SAMPLES] if isinstance(v, np.ndarray) and v.ndim == 2
                      and v.shape[0] > 1000 else v) for k, v in f.items() if not k.startswith("__")}
        out["broad-mat"] = base / "broad.mat"
        scipy.io.savemat(str(out["broad-mat"]), fields)
        try:
            import h5py  # noqa: F401

            out["broad-hdf5"] = base / "broad.hdf5"
            _write_hdf5(out["broad-hdf5"], fields)
        except ImportError:
            pass
    ulg = data / "px4-ulog" / "sample.ulg"
    if ulg.is_file():
        try:
            import pyulog  # noqa: F401

            out["ulog"] = base / "sample.ulg"
            shutil.copyfile(ulg, out["ulog"])
        except ImportError:
            pass
    return out


def _write_hdf5(path: Path, fields: dict) -> None:
    import h5py

    with h5py.File(path, "w") as h:
        for k, v in fields.items():
            a = np.asarray(v)
            if a.dtype.kind == "U":
                h.create_dataset(k, data=np.array([s.encode("utf-8") for s in a.ravel()]))
            elif a.dtype.kind == "O":
                h.create_dataset(k, data=np.array([str(x).encode() for x in a.ravel()]))
            else:
                h.create_dataset(k, data=a)


def _load_broad(path: Path) -> dict:
    if path.suffix == ".mat":
        import scipy.io

        return {k: v for k, v in scipy.io.loadmat(str(path)).items() if not k.startswith("__")}
    import h5py

    with h5py.File(path, "r") as h:
        return {k: h[k][()] for k in h}


def _save_broad(path: Path, fields: dict) -> None:
    if path.suffix == ".mat":
        import scipy.io

        scipy.io.savemat(str(path), fields)
    else:
        path.unlink(missing_ok=True)
        _write_hdf5(path, fields)


# ---- mutations ---------------------------------------------------------------------------
# Each takes (path of the case's log, rng) and returns (description, must_be_noticed).

SPECIAL_VALUES = ["nan", "NaN", "inf", "-inf", "1e308", "-1e308", "1e20", "-1e20", "1e6",
                  "-5", "0", "", "abc", "1e400", "0x1F", "1,5", "  ", "+-1", "1_000", "٣",
                  "1e-320", "-0", "9" * 400, "nan(0)", "Infinity", "1.5.2", "1e", "—"]
#: Values a reader must notice (refuse, or skip and say so) in a sensor column.
NOTICED_VALUES = {"nan", "NaN", "inf", "-inf", "1e308", "-1e308", "1e20", "-1e20", "",
                  "abc", "1e400", "0x1F", "1,5", "  ", "+-1", "9" * 400, "Infinity",
                  "1.5.2", "1e", "—", "nan(0)"}
TIME_JUMPS = [1.0, 100.0, 1e6, 1e9, 1e12, 1e300, -1e3, -0.5, 3600.0]
BAD_JSON_VALUES = [5, -1, 1e308, "abc", "", None, True, False, [], [1, "a"], {}, {"imu": "many"},
                   {"x": {"y": 1}}, 100, 3.5, -7, "NaN", [[[]]], {"lat_deg": 91, "lon_deg": 0},
                   {"lat_deg": "x"}, "2021-13-45", "9" * 30]
META_KEYS = ["name", "source", "notes", "warnings", "mag_unit", "declination_rad",
             "heading_reference", "position_known", "date", "start_time_utc", "start_date",
             "skipped_samples", "duplicate_samples", "out_of_order_samples", "units", "frames",
             "location", "start", "vehicle", "rates_hz", "duration_s", "timestamp_repairs",
             "reference_kind", "licence", "gps_decimation", "seed"]


def _lines(p: Path) -> list[str]:
    return p.read_bytes().decode("utf-8", errors="surrogateescape").split("\n")


def _write_lines(p: Path, lines: list[str]) -> None:
    p.write_bytes("\n".join(lines).encode("utf-8", errors="surrogateescape"))


def _data_rows(lines):
    return [i for i in range(1, len(lines)) if lines[i].strip()]


def _csv_files(folder: Path):
    return [folder / f for f in NATIVE_FILES[:4] if (folder / f).is_file()]


def _pick_csv(folder, rng, prefer=None):
    files = _csv_files(folder)
    if prefer:
        pref = [f for f in files if f.name in prefer]
        files = pref or files
    return rng.choice(files) if files else None


def m_byte_flip(folder, rng):
    p = rng.choice([f for f in (folder / n for n in NATIVE_FILES) if f.is_file()])
    b = bytearray(p.read_bytes())
    n = rng.choice([1, 1, 2, 5, 20])
    for _ in range(n):
        i = rng.randrange(len(b))
        b[i] ^= rng.randrange(1, 256)
    p.write_bytes(bytes(b))
    return f"{p.name}: {n} random byte(s) flipped", False


def m_truncate(folder, rng):
    p = _pick_csv(folder, rng)
    b = p.read_bytes()
    kind = rng.choice(["in-row", "in-number", "half", "in-header", "empty", "header-only"])
    if kind == "in-row":
        cut = rng.randrange(len(b) // 4, len(b) - 1)
        while cut > 0 and b[cut - 1:cut] in (b"\n",):
            cut -= 1
        b = b[:cut]
    elif kind == "in-number":  # inside the last number of the last line: no line end
        end = b.rstrip(b"\n")
        k = len(end) - rng.randint(1, 3)
        while k > 0 and end[k - 1:k] in (b",", b"\n"):
            k -= 1
        b = end[:k]
    elif kind == "half":
        b = b[: len(b) // 2]
    elif kind == "in-header":
        b = b[: rng.randint(1, max(1, b.index(b"\n") - 1))]
    elif kind == "empty":
        b = b""
    else:
        b = b[: b.index(b"\n") + 1]
    p.write_bytes(b)
    return f"{p.name}: truncated {kind}", kind in ("in-number", "empty", "header-only", "in-header")


def m_rows(folder, rng):
    p = _pick_csv(folder, rng)
    L = _lines(p)
    rows = _data_rows(L)
    i = rng.choice(rows)
    kind = rng.choice(["dup", "remove", "extra-garbage", "blank", "comment", "shuffle", "reverse",
                       "dup-block"])
    noticed = False
    if kind == "dup":
        L.insert(i, L[i])
        noticed = True
    elif kind == "remove":
        del L[i]
    elif kind == "extra-garbage":
        n = len(L[0].split(","))
        L.insert(i, ",".join(rng.choice(SPECIAL_VALUES + ["1", "2.5"]) for _ in range(n)))
    elif kind == "blank":
        L.insert(i, "")
    elif kind == "comment":
        L.insert(i, "# a comment, " + L[i])
    elif kind == "shuffle":
        j = rng.choice(rows)
        L[i], L[j] = L[j], L[i]
        noticed = i != j and L[i] != L[j]
    elif kind == "reverse":
        body = [L[r] for r in rows]
        for r, v in zip(rows, reversed(body)):
            L[r] = v
        noticed = len(rows) > 1
    else:
        k = rng.randint(2, 20)
        L[i:i] = L[i:i + k]
        noticed = True
    _write_lines(p, L)
    return f"{p.name}: row {kind} at line {i + 1}", noticed


def m_fields(folder, rng):
    p = _pick_csv(folder, rng)
    L = _lines(p)
    i = rng.choice(_data_rows(L))
    f = L[i].split(",")
    kind = rng.choice(["extra", "missing", "extra-empty", "extra-every-row"])
    if kind == "extra":
        f.insert(rng.randrange(len(f) + 1), rng.choice(["1.0", "0", "-3.5", "nan"]))
        L[i] = ",".join(f)
    elif kind == "missing":
        del f[rng.randrange(len(f))]
        L[i] = ",".join(f)
    elif kind == "extra-empty":
        L[i] = L[i] + ","
    else:
        for r in _data_rows(L):
            L[r] = L[r] + ",7"
    _write_lines(p, L)
    noticed = kind in ("extra", "missing", "extra-every-row")
    return f"{p.name}: {kind} field at line {i + 1}", noticed


def m_columns(folder, rng):
    p = _pick_csv(folder, rng)
    L = _lines(p)
    head = L[0].split(",")
    kind = rng.choice(["dup-name", "remove", "extra", "swap", "rename", "reorder", "upper"])
    a, b = rng.sample(range(len(head)), 2) if len(head) > 1 else (0, 0)
    if kind == "dup-name":
        head[a] = head[b]
        L[0] = ",".join(head)
    elif kind == "remove":
        for r in range(len(L)):
            f = L[r].split(",")
            if len(f) > a:
                del f[a]
            L[r] = ",".join(f)
    elif kind == "extra":
        L[0] += ",extra_col"
        for r in _data_rows(L):
            L[r] += "," + rng.choice(["1", "nan", "", "x"])
    elif kind == "swap":  # the header names swap: the data of the two columns swap
        head[a], head[b] = head[b], head[a]
        L[0] = ",".join(head)
    elif kind == "rename":
        head[a] = head[a] + "_"
        L[0] = ",".join(head)
    elif kind == "reorder":  # columns moved with their data: nothing wrong
        order = list(range(len(head)))
        rng.shuffle(order)
        for r in [0, *_data_rows(L)]:
            f = L[r].split(",")
            if len(f) == len(order):
                L[r] = ",".join(f[j] for j in order)
    else:
        L[0] = L[0].upper()
    _write_lines(p, L)
    return f"{p.name}: column {kind} ({head[a] if a < len(head) else a})", kind == "dup-name"


def _set_cells(p, rng, col=None, value=None, where=None):
    L = _lines(p)
    head = [h.strip() for h in L[0].split(",")]
    j = head.index(col) if col in head else (rng.randrange(len(head)) if col is None else None)
    if j is None:
        return None
    rows = _data_rows(L)
    where = where or rng.choice(["one", "one", "last", "first", "block", "all"])
    sel = {"one": [rng.choice(rows)], "last": rows[-1:], "first": rows[:1],
           "block": rows[(k := rng.randrange(len(rows))): k + rng.randint(2, 50)],
           "all": rows}[where]
    for r in sel:
        f = L[r].split(",")
        if j < len(f):
            f[j] = value(f[j]) if callable(value) else value
            L[r] = ",".join(f)
    _write_lines(p, L)
    return head[j], where


def m_value(folder, rng):
    p = _pick_csv(folder, rng)
    v = rng.choice(SPECIAL_VALUES)
    got = _set_cells(p, rng, value=v)
    col, where = got
    noticed = v in NOTICED_VALUES and col not in ("valid",) and not (
        p.name == "gps.csv" and col in ("speed", "course"))
    if p.name == "reference.csv" and v in ("nan", "NaN", "", "  ", "nan(0)") and col != "t":
        noticed = False  # a NaN reference sample is kept (lost tracking) and skipped in scoring
    return f"{p.name}: {col} = {v!r} ({where})", noticed


def m_scale(folder, rng):
    p = _pick_csv(folder, rng)
    k = rng.choice([-1.0, 1000.0, 1e-3, 0.0, 1e12])
    got = _set_cells(p, rng, value=lambda s: repr(float(s) * k) if _isfloat(s) else s,
                     where=rng.choice(["all", "block"]))
    col, where = got
    L = _lines(p)
    j = [h.strip() for h in L[0].split(",")].index(col)
    vals = [abs(float(f[j])) for r in _data_rows(L) if len(f := L[r].split(",")) > j and _isfloat(f[j])]
    big = max((v for v in vals if math.isfinite(v)), default=0.0) > 1e10  # beyond every limit
    return f"{p.name}: {col} x {k:g} ({where})", big and col not in ("valid", "course", "speed")


def _isfloat(s):
    try:
        float(s)
        return True
    except ValueError:
        return False


def m_time(folder, rng):
    p = _pick_csv(folder, rng)
    L = _lines(p)
    head = [h.strip() for h in L[0].split(",")]
    if "t" not in head:
        return f"{p.name}: no t column", False
    j = head.index("t")
    rows = _data_rows(L)
    kind = rng.choice(["jump", "jump-last", "swap", "constant", "back", "negative", "nan-last"])
    d = rng.choice(TIME_JUMPS)
    k = rng.randrange(len(rows))

    def shift(r, delta=None, value=None):
        f = L[r].split(",")
        f[j] = repr(float(f[j]) + delta) if value is None else value
        L[r] = ",".join(f)

    if kind == "jump":
        for r in rows[k:]:
            shift(r, d)
    elif kind == "jump-last":
        shift(rows[-1], value=rng.choice(["1e308", "1e12", repr(float(L[rows[-1]].split(",")[j]) + d)]))
    elif kind == "swap" and len(rows) > 2:
        a = rows[min(k, len(rows) - 2)]
        fa, fb = L[a].split(","), L[a + 1].split(",")
        fa[j], fb[j] = fb[j], fa[j]
        L[a], L[a + 1] = ",".join(fa), ",".join(fb)
    elif kind == "constant":
        for r in rows:
            shift(r, value="5.0")
    elif kind == "back":
        shift(rows[k], -abs(d))
    elif kind == "negative":
        for r in rows:
            shift(r, -1e6)
    else:
        shift(rows[-1], value="nan")
    _write_lines(p, L)
    return f"{p.name}: time {kind} ({d:g} from data row {k + 1})", _time_noticed(p.name, kind, d, k, L, j)


def _time_noticed(fname, kind, d, k, L, j) -> bool:
    """Whether a time mutation must show (an error or a note) on the 20 s native seed log."""
    sensor, ref = fname != "reference.csv", fname == "reference.csv"
    gap_noted = fname in ("imu.csv", "mag.csv")  # a gap above 1 s gets a note; GPS outages don't
    huge = abs(d) >= 1e10
    if kind in ("constant", "back", "swap", "nan-last"):
        return True  # duplicates, a step back or a NaN time: an error or a note
    if kind == "negative":
        return sensor  # the stream no longer overlaps the IMU (a reference only scores)
    if kind == "jump-last":
        rows = _data_rows(L)
        v = float(L[rows[-1]].split(",")[j])
        prev = float(L[rows[-2]].split(",")[j]) if len(rows) > 1 else -math.inf
        if abs(v) >= 1e10 or v <= prev:
            return True  # implausible, or not increasing
        return gap_noted and v - prev >= 1.0
    # "jump": rows k.. shifted by d
    if huge:
        return True
    if k > 0:
        return d < 0 or (gap_noted and d >= 1.0)
    return sensor and abs(d) >= 20.0  # all rows shifted past the other streams


def m_geo(folder, rng):
    p = _pick_csv(folder, rng, prefer=("gps.csv", "reference.csv"))
    col, v = rng.choice([("lat", "91"), ("lat", "-91"), ("lat", "1000"), ("lon", "400"),
                         ("lon", "-200"), ("lon", "1e6"), ("alt", "1e7"), ("alt", "-1e6"),
                         ("lat", "90"), ("lon", "359.9"), ("lon", "-180")])
    got = _set_cells(p, rng, col=col, value=v)
    if got is None:
        return f"{p.name}: no {col} column", False
    noticed = v not in ("90", "359.9", "-180")
    return f"{p.name}: {col} = {v} ({got[1]})", noticed


def m_encoding(folder, rng):
    p = rng.choice([f for f in (folder / n for n in NATIVE_FILES) if f.is_file()])
    b = p.read_bytes()
    kind = rng.choice(["non-utf8", "bom", "crlf", "nul", "latin1-header", "utf16"])
    if kind == "non-utf8":
        i = rng.randrange(len(b))
        b = b[:i] + bytes([rng.choice([0xff, 0xfe, 0xc3, 0x80, 0xe9])]) + b[i:]
    elif kind == "bom":
        b = b"\xef\xbb\xbf" + b
    elif kind == "crlf":
        b = b.replace(b"\n", b"\r\n")
    elif kind == "nul":
        i = rng.randrange(len(b))
        b = b[:i] + b"\x00" * rng.randint(1, 8) + b[i:]
    elif kind == "latin1-header":
        b = b.replace(b"t,", "té,".encode("latin-1"), 1)
    else:
        b = b.decode("utf-8", errors="replace").encode("utf-16")
    p.write_bytes(b)
    noticed = kind in ("utf16",)
    return f"{p.name}: encoding {kind}", noticed


def m_files(folder, rng):
    name = rng.choice(NATIVE_FILES)
    p = folder / name
    kind = rng.choice(["delete", "directory", "empty"])
    if p.exists():
        p.unlink()
    if kind == "directory":
        p.mkdir()
    elif kind == "empty":
        p.write_bytes(b"")
    noticed = kind != "delete" or name in ("imu.csv", "mag.csv", "gps.csv")
    return f"{name}: {kind}", noticed and not (name == "reference.csv" and kind == "delete")


def m_meta(folder, rng):
    p = folder / "meta.json"
    try:
        meta = json.loads(p.read_text(encoding="utf-8"))
        if not isinstance(meta, dict):
            meta = {}
    except (OSError, ValueError):
        meta = {}
    kind = rng.choice(["key", "key", "key", "declination", "location", "units", "frames",
                       "not-json", "non-utf8", "array", "deep", "huge-int", "duplicate-key"])
    noticed = True
    if kind == "key":
        key, v = rng.choice(META_KEYS), rng.choice(BAD_JSON_VALUES)
        meta[key] = v
        text = json.dumps(meta)
        desc = f"meta.json: {key} = {json.dumps(v)[:40]}"
        noticed = key in ("notes", "warnings", "mag_unit", "declination_rad",
                          "heading_reference", "position_known", "date", "start_time_utc",
                          "start_date", "skipped_samples", "units", "frames", "location",
                          "duplicate_samples", "out_of_order_samples")
        noticed = noticed and not (key in ("notes", "warnings") and v in ("", []))
        noticed = noticed and not (key == "declination_rad" and (v is None or (
            isinstance(v, (int, float)) and not isinstance(v, bool) and abs(v) <= math.pi)))
        noticed = noticed or (key in ("name", "source") and not isinstance(v, str))
        noticed = noticed and not (key in ("skipped_samples", "duplicate_samples",
                                           "out_of_order_samples") and isinstance(v, dict) and all(
            isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in v.values()))
        # frames without "body"/"nav" state nothing: the format's FRD/NED hold (readers keep
        # descriptive entries there, e.g. "reference" or "mounting_deg")
        noticed = noticed and not (key in ("frames",) and isinstance(v, dict)
                                   and not ({"body", "nav"} & set(v)))
        noticed = noticed and not (key in ("units",) and v in ({},))
        noticed = noticed and not (key in ("date", "start_time_utc", "start_date") and v is None)
        noticed = noticed and not (key in ("position_known",) and isinstance(v, bool))
        noticed = noticed and not (key in ("location",) and v is None)
    elif kind == "declination":
        v = rng.choice([100, 3.2, -7, 1e308, "abc", [0.1], "Infinity"])
        meta["declination_rad"] = v
        text, desc = json.dumps(meta), f"meta.json: declination_rad = {v!r}"
    elif kind == "location":
        v = rng.choice([{"lat_deg": 91, "lon_deg": 0}, {"lat_deg": 0, "lon_deg": 400},
                        {"lat_deg": "x", "lon_deg": 1}, [1, 2], "here", {"lat_deg": 10}])
        meta["location"] = v
        meta.pop("declination_rad", None)
        text, desc = json.dumps(meta), f"meta.json: location = {v!r}"
    elif kind == "units":
        v = rng.choice([{"mag": "furlongs"}, {"t": "ms"}, {"gyr": "deg/s"}, {"acc": "g"},
                        {"t": 5}, {"mag": None}, 5, [], "nT", {"gyr": ["rad/s"]}])
        meta["units"] = v
        text, desc = json.dumps(meta), f"meta.json: units = {v!r}"
        # a valid unit that is wrong for the data shows only where it breaks plausibility
        noticed = v not in ("nT",) and not (isinstance(v, dict) and (
            v.get("t") == "ms" or v.get("gyr") == "deg/s"))
    elif kind == "frames":
        v = rng.choice([{"body": "FLU"}, {"nav": "ENU"}, "FRD", 5, {"body": 5}, {"body": None}])
        meta["frames"] = v
        text, desc = json.dumps(meta), f"meta.json: frames = {v!r}"
    elif kind == "not-json":
        text = json.dumps(meta)[: rng.randrange(1, 60)]
        desc = "meta.json: cut JSON"
    elif kind == "non-utf8":
        p.write_bytes(json.dumps({**meta, "name": "Düsseldorf"}, ensure_ascii=False).encode("latin-1", "replace"))
        return "meta.json: latin-1 text", True
    elif kind == "array":
        text, desc = "[1, 2, 3]", "meta.json: a JSON array"
    elif kind == "deep":
        d = rng.choice([40, 1000, 100000])
        text, desc = '{"x": ' + "[" * d + "]" * d + "}", f"meta.json: nested {d} deep"
    elif kind == "huge-int":
        text, desc = '{"seed": ' + "7" * 5000 + "}", "meta.json: a 5000-digit integer"
    else:
        text = json.dumps(meta)[:-1] + ', "name": 5, "name": "x"}'
        desc, noticed = "meta.json: a duplicated key (the last wins)", False
    p.write_text(text, encoding="utf-8")
    return desc, noticed


NATIVE_MUTATIONS = [
    (m_byte_flip, 2), (m_truncate, 2), (m_rows, 2), (m_fields, 2), (m_columns, 2),
    (m_value, 4), (m_scale, 1), (m_time, 3), (m_geo, 2), (m_encoding, 1), (m_files, 1),
    (m_meta, 4),
]


# BROAD (.mat / .hdf5) field-level and byte-level mutations

def _bytes_flip(path, rng, *, lo=0):
    b = bytearray(path.read_bytes())
    n = rng.choice([1, 3, 20, 200])
    for _ in range(n):
        i = rng.randrange(min(lo, len(b) - 1), len(b))
        b[i] ^= rng.randrange(1, 256)
    path.write_bytes(bytes(b))
    return f"{path.name}: {n} random byte(s) flipped"


def _bytes_truncate(path, rng):
    b = path.read_bytes()
    kind = rng.choice(["half", "random", "header", "last-byte"])
    cut = {"half": len(b) // 2, "random": rng.randrange(1, len(b)),
           "header": rng.randrange(1, min(2048, len(b))), "last-byte": len(b) - 1}[kind]
    path.write_bytes(b[:cut])
    return f"{path.name}: truncated {kind} ({cut} of {len(b)} bytes)"


def b_field(path, rng):
    f = _load_broad(path)
    key = rng.choice(["imu_gyr", "imu_acc", "imu_mag", "opt_quat", "movement", "sampling_rate",
                      "info"])
    a = np.asarray(f[key]) if key in f else np.zeros(0)
    kind = rng.choice(["string", "empty", "1-D", "3-D", "columns", "transpose", "rows", "int",
                       "complex", "bool", "missing", "scalar", "object"])
    noticed = True
    if kind == "string":
        f[key] = "abc"
    elif kind == "empty":
        f[key] = np.zeros((0, 3))
    elif kind == "1-D":
        f[key] = a.ravel()
        noticed = key not in ("movement", "sampling_rate", "info")
    elif kind == "3-D":
        f[key] = np.repeat(np.atleast_2d(a)[None], 2, axis=0)
    elif kind == "columns":
        f[key] = np.atleast_2d(a)[:, :2] if np.atleast_2d(a).shape[1] > 2 else np.hstack([np.atleast_2d(a)] * 2)
    elif kind == "transpose":
        f[key] = np.atleast_2d(a).T
        noticed = False
    elif kind == "rows":
        f[key] = np.atleast_2d(a)[: max(1, len(a) // 2)]
        noticed = key not in ("sampling_rate", "info")
    elif kind == "int":
        x = a.astype(float) if a.dtype.kind in "fiub" else np.zeros(3)
        f[key] = np.round(np.nan_to_num(x, posinf=0.0, neginf=0.0)).clip(-2**31, 2**31 - 1).astype(np.int32)
        noticed = False  # rounded values are values (a rounded quaternion may even be unit)
    elif kind == "complex":
        f[key] = (a.astype(float) if a.dtype.kind in "fiub" else np.zeros(3)) + 1j
    elif kind == "bool":
        f[key] = (a.astype(float) if a.dtype.kind in "fiub" else np.zeros(3)) > 0
        noticed = key not in ("movement",) and path.suffix != ".mat"  # a .mat stores uint8
    elif kind == "missing":
        f.pop(key, None)
        noticed = key != "info"
    elif kind == "scalar":
        f[key] = np.array(1.0)
        noticed = key not in ("sampling_rate",)
    else:
        f[key] = np.array([["a", 1.0]], dtype=object) if path.suffix == ".mat" else "xyz"
    if key == "info":
        noticed = kind not in ("missing",) and False
    try:
        _save_broad(path, f)
    except Exception as e:  # the container cannot hold it: leave the file as it is
        return f"{path.name}: {key} {kind} (not writable: {type(e).__name__})", False
    return f"{path.name}: field {key} {kind}", noticed


def b_values(path, rng):
    f = _load_broad(path)
    key = rng.choice(["imu_gyr", "imu_acc", "imu_mag", "opt_quat", "movement"])
    a = np.array(np.real(f[key]), dtype=float)  # an earlier mutation may have made it complex
    v = rng.choice([np.nan, np.inf, -np.inf, 1e308, -1e308, 1e20, 1e6, 0.0, -5.0, 3.0])
    where = rng.choice(["one", "block", "all", "column", "last"])
    n = len(a)
    k = rng.randrange(n)
    if where == "one":
        a[k, rng.randrange(a.shape[1])] = v
    elif where == "block":
        a[k:k + rng.randint(2, 100)] = v
    elif where == "all":
        a[:] = v
    elif where == "column":
        a[:, rng.randrange(a.shape[1])] = v
    else:
        a[-1] = v
    f[key] = a.astype(f[key].dtype) if key == "movement" and np.isfinite(v) and v in (0.0, 3.0) else a
    _save_broad(path, f)
    noticed = (not np.isfinite(v) or abs(v) >= 1e20) and key != "movement"
    if key == "opt_quat" and np.isnan(v):
        noticed = where == "all"  # lost tracking is kept and skipped in scoring
    if key == "opt_quat" and v in (0.0, -5.0, 3.0, 1e6):
        noticed = True  # not a unit quaternion
    if key == "imu_mag" and v == 0.0:
        noticed = where in ("block", "all", "last")  # a zero field needs all three axes
    return f"{path.name}: {key} = {v:g} ({where})", noticed


def b_rate(path, rng):
    f = _load_broad(path)
    v = rng.choice([0.0, -1.0, 1e-300, 1e300, np.nan, np.inf, 1e6, 1e-3, "abc", np.zeros(0),
                    np.array([[285.7, 100.0]]), 2.0**53])
    f["sampling_rate"] = v
    try:
        _save_broad(path, f)
    except Exception as e:
        return f"{path.name}: sampling_rate {v!r} (not writable: {type(e).__name__})", False
    return f"{path.name}: sampling_rate = {v!r}", True


def b_bytes(path, rng):
    if rng.random() < 0.5:
        return _bytes_flip(path, rng, lo=rng.choice([0, 128, 4096])), False
    desc = _bytes_truncate(path, rng)
    return desc, "last-byte" not in desc  # the last byte of a .mat may be padding


BROAD_MUTATIONS = [(b_field, 3), (b_values, 3), (b_rate, 1), (b_bytes, 3)]


# ULog: bytes only

def u_flip(path, rng):
    return _bytes_flip(path, rng, lo=rng.choice([0, 100, 5000, 50000])), False


def u_truncate(path, rng):
    return _bytes_truncate(path, rng), True


def u_block(path, rng):
    b = bytearray(path.read_bytes())
    i = rng.randrange(len(b))
    n = rng.choice([16, 256, 4096, 65536])
    kind = rng.choice(["zero", "ff", "duplicate", "delete", "insert"])
    if kind == "zero":
        b[i:i + n] = bytes(len(b[i:i + n]))
    elif kind == "ff":
        b[i:i + n] = b"\xff" * len(b[i:i + n])
    elif kind == "duplicate":
        b[i:i] = b[i:i + n]
    elif kind == "delete":
        del b[i:i + n]
    else:
        b[i:i] = bytes(rng.randrange(256) for _ in range(min(n, 256)))
    path.write_bytes(bytes(b))
    return f"{path.name}: {n} bytes {kind} at offset {i}", False


ULOG_MUTATIONS = [(u_flip, 4), (u_truncate, 2), (u_block, 3)]
MUTATIONS = {"native": NATIVE_MUTATIONS, "broad-mat": BROAD_MUTATIONS,
             "broad-hdf5": BROAD_MUTATIONS, "ulog": ULOG_MUTATIONS}


# ---- cases -------------------------------------------------------------------------------

def _weighted(rng, items):
    fns, w = zip(*items)
    return rng.choices(fns, weights=w)[0]


def make_case(bases: dict, root: Path, seed: int, k: int) -> dict:
    """Case ``k`` of ``seed``: its files under ``root/cases/k`` and the CLI arguments."""
    rng = random.Random(f"mponav-fuzz:{seed}:{k}")
    fmts = [f for f in FORMATS if f in bases]
    fmt = rng.choices(fmts, weights=[FORMAT_WEIGHTS[f] for f in fmts])[0]
    command = rng.choices(COMMANDS, weights=COMMAND_WEIGHTS)[0]
    d = root / "cases" / str(k)
    if d.exists():
        shutil.rmtree(d)
    d.mkdir(parents=True)
    src = bases[fmt]
    log = d / src.name
    if src.is_dir():
        shutil.copytree(src, log)
    else:
        shutil.copyfile(src, log)
    n_mut = rng.choices([1, 2, 3], weights=[0.7, 0.2, 0.1])[0]
    muts, must_by_file = [], {}
    for _ in range(n_mut):
        fn = _weighted(rng, MUTATIONS[fmt])
        try:
            desc, must = fn(log, rng)
        except Exception as e:  # a mutation that does not apply (e.g. its file was deleted)
            desc, must = f"{fn.__name__}: not applicable ({type(e).__name__})", False
        muts.append(desc)
        fname = desc.split(":", 1)[0]
        # a rewritten meta.json or a deleted / emptied file replaces what was done to it before
        if fn in (m_meta, m_files) or fname not in must_by_file:
            must_by_file[fname] = must
        else:
            must_by_file[fname] = must_by_file[fname] or must
    noticed = any(must_by_file.values())
    argv, method = _argv(command, fmt, log, d, rng)
    return {"id": k, "format": fmt, "command": command, "method": method, "mutations": muts,
            "must_notice": noticed, "argv": argv, "log": str(log), "dir": str(d)}


def _argv(command, fmt, log, d, rng):
    extra = []
    if rng.random() < 0.1:
        extra += ["--format", {"native": "native", "broad-mat": "broad", "broad-hdf5": "broad",
                               "ulog": "ulog"}[fmt]]
    if command == "run":
        method = rng.choices(["ekf", "mpo", "ins-ekf", "ins-mpo"], weights=[0.45, 0.3, 0.15, 0.1])[0]
        if rng.random() < 0.1:
            extra += rng.choice([["--declination", "3.5"], ["--location", "52.5,13.4"],
                                 ["--date", "2020-01-01"], ["--location", "52.5,13.4", "--date", "2021-06-01"]])
        return ["run", log, "-m", method, "-o", d / "out.csv", *extra], method
    if command == "compare":
        method = rng.choice(["ekf", "ekf", "ekf,mpo", "mpo"])
        return ["compare", log, "--methods", method, "--json", d / "report.json", *extra], method
    if command == "calibrate":
        method = rng.choice(["hard-iron", "ellipsoid", "harmonic"])
        if method == "harmonic" and (fmt != "native" or rng.random() < 0.3):
            extra += ["--reference", "reference"]
            method = "harmonic-ref"
        return ["calibrate", log, "--method", method.split("-ref")[0], "-o", d / "cal.json",
                *extra], method
    return ["convert", log, d / "converted", *extra], ""


# ---- running one case --------------------------------------------------------------------

_WARNING_LINE = re.compile(r"^\S.*:\d+: \w*Warning: |^\w*Warning: ", re.M)
_STDOUT_WARNING = re.compile(r"^(\S.*:\d+: )?\w*(Warning|Error)\b", re.M | re.I)
_WARNING_NOTE = re.compile(r"^note: (.*: )?\w+Warning: ", re.M)


def run_argv(argv, *, debug=False) -> dict:
    """Run the CLI in-process: exit code, stdout, stderr and the warnings that escaped."""
    from mponav.cli.main import main

    out, err = io.StringIO(), io.StringIO()
    argv = [str(a) for a in argv] + (["--debug"] if debug else [])
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(argv)
            except SystemExit as e:
                code = e.code if isinstance(e.code, int) else 2
            except BaseException:  # noqa: BLE001 - a crash of main itself is a finding
                err.write(traceback.format_exc())
                code = -1
    return {"code": code, "stdout": out.getvalue(), "stderr": err.getvalue(),
            "warnings": [f"{w.category.__name__}: {w.message}" for w in caught],
            "seconds": time.perf_counter() - t0}


#: the run's note on output rows left NaN because the reader dropped their IMU input
_DROPPED_ROWS = re.compile(r"note: (\d+) rows? (?:is|are) NaN: the reader dropped")


def _notes(stderr: str) -> set[str]:
    """The notes, and the line that names the log's streams (a stream file that is gone is
    said there: ``convert`` has no note for a log without GPS, which is a valid log)."""
    return {l if l.startswith("note:") else l[l.index("; streams: ") + 2:]
            for l in stderr.splitlines() if l.startswith("note:") or "; streams: " in l}


def check(case: dict, r: dict, baseline: dict | None) -> list[str]:
    """The promises ``r`` breaks (:data:`PROBLEMS`)."""
    probs = []
    code, err = r["code"], r["stderr"]
    if code == 1:
        probs.append("exit-1")
    elif code not in (0, 2):
        probs.append("exit-other")
    if "Traceback" in err:
        probs.append("traceback")
    if r["warnings"] or _WARNING_LINE.search(err) or _STDOUT_WARNING.search(r["stdout"]):
        probs.append("raw-warning")
    if _WARNING_NOTE.search(err):  # a Python warning the CLI turned into a note: a numerics smell
        probs.append("warning-note")
    errors = [l for l in err.splitlines() if l.startswith("mponav: error:")]
    if code == 2:
        if len(errors) != 1:
            probs.append("error-lines")
        elif not _names_file(errors[0], case):
            probs.append("no-file")
    elif code == 0:
        if errors:
            probs.append("error-lines")
        if not _output_finite(case, r):
            probs.append("nonfinite-output")
        if case["command"] == "convert" and not _reads_back(case):
            probs.append("roundtrip")
        if case["must_notice"] and baseline is not None and baseline["code"] == 0 \
                and _notes(err) <= _notes(baseline["stderr"]):
            probs.append("silent")
    return probs


def _names_file(line: str, case: dict) -> bool:
    log = case["log"]
    return log in line or Path(log).name in line


def _output_finite(case, r) -> bool:
    d = Path(case["dir"])
    cmd = case["command"]
    try:
        if cmd == "run":  # finite from the first estimate on (an INS aligns first: NaN, noted),
            # but for the rows whose IMU input the reader dropped, which the CLI counts
            a = np.loadtxt(d / "out.csv", delimiter=",", skiprows=1, ndmin=2)
            fin = np.isfinite(a).all(axis=1)
            said = _DROPPED_ROWS.search(r["stderr"])
            allowed = int(said.group(1)) if said else 0
            return (a.size > 0 and fin.any()
                    and int(np.count_nonzero(~fin[np.argmax(fin):])) <= allowed)
        if cmd == "compare":
            return not re.search(r"\bnan\b|\binf\b", r["stdout"], re.I)
        if cmd == "calibrate":
            text = (d / "cal.json").read_text()
            return not re.search(r"NaN|Infinity", text)
    except Exception:  # noqa: BLE001
        return False
    return True


def _reads_back(case) -> bool:
    from mponav.io import read_log

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            read_log(Path(case["dir"]) / "converted")
        return True
    except Exception:  # noqa: BLE001
        return False


def _base_argv(command, fmt, log, d, m):
    if command == "run":
        return ["run", log, "-m", m, "-o", d / "out.csv"]
    if command == "compare":
        return ["compare", log, "--methods", m, "--json", d / "report.json"]
    if command == "calibrate":
        ref = ["--reference", "reference"] if m == "harmonic-ref" else []
        return ["calibrate", log, "--method", m.split("-ref")[0], "-o", d / "cal.json", *ref]
    return ["convert", log, d / "converted"]


BASE_METHODS = {"run": ["ekf", "mpo", "ins-ekf", "ins-mpo"], "compare": ["ekf", "ekf,mpo", "mpo"],
                "calibrate": ["hard-iron", "ellipsoid", "harmonic", "harmonic-ref"], "convert": [""]}


def baselines(bases: dict, root: Path) -> dict:
    """The unmutated run of every format x command x method (the notes to compare with);
    also compiles (or loads) every numba kernel before the workers fork."""
    out = {}
    for fmt in bases:
        for command in COMMANDS:
            for m in BASE_METHODS[command]:
                d = root / "baseline" / f"{fmt}-{command}-{m}".replace(",", "+")
                d.mkdir(parents=True, exist_ok=True)
                out[(fmt, command, m)] = run_argv(_base_argv(command, fmt, bases[fmt], d, m))
    return out


def run_case(bases, root, seed, k, base_runs, *, keep=False) -> dict:
    case = make_case(bases, root, seed, k)
    r = run_argv(case["argv"])
    b = base_runs.get((case["format"], case["command"], case["method"]))
    probs = check(case, r, b)
    first_err = next((l for l in r["stderr"].splitlines() if l.startswith("mponav: error:")), "")
    rec = {**{k2: v for k2, v in case.items() if k2 not in ("dir",)},
           "argv": [str(a) for a in case["argv"]], "code": r["code"], "problems": probs,
           "error": first_err, "seconds": round(r["seconds"], 3),
           "warnings": r["warnings"][:3],
           "traceback": r["stderr"][-1500:] if "Traceback" in r["stderr"] else ""}
    if not keep:
        shutil.rmtree(case["dir"], ignore_errors=True)
    return rec


# ---- workers -----------------------------------------------------------------------------

def _worker(conn, bases, root, seed, base_runs):
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    while True:
        k = conn.recv()
        if k is None:
            return
        try:
            rec = run_case(bases, root, seed, k, base_runs)
        except BaseException as e:  # noqa: BLE001 - the fuzzer's own failure, say it
            rec = {"id": k, "format": "?", "command": "?", "code": -2, "problems": ["fuzzer"],
                   "error": f"{type(e).__name__}: {e}", "mutations": [], "seconds": 0}
        conn.send(rec)


class Worker:
    def __init__(self, ctx, args):
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker, args=(child, *args), daemon=True)
        self.proc.start()
        self.case = None
        self.started = 0.0

    def send(self, k):
        self.case, self.started = k, time.monotonic()
        self.conn.send(k)

    def kill(self):
        if self.proc.is_alive():
            os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.join(5)


def fuzz(bases, root, seed, cases, jobs, timeout, base_runs, progress=True):
    ctx = mp.get_context("fork")
    args = (bases, root, seed, base_runs)
    workers = [Worker(ctx, args) for _ in range(max(1, jobs))]
    todo = list(range(cases))[::-1]
    results = []
    said = 0
    t0 = time.monotonic()
    try:
        while todo or any(w.case is not None for w in workers):
            for i, w in enumerate(workers):
                if w.case is None and todo:
                    w.send(todo.pop())
            for i, w in enumerate(workers):
                if w.case is None:
                    continue
                if w.conn.poll(0.01):
                    try:
                        results.append(w.conn.recv())
                    except EOFError:  # the worker died
                        results.append(_dead(w.case, "worker died", bases, root, seed))
                        w.kill()
                        workers[i] = w = Worker(ctx, args)
                    w.case = None
                elif not w.proc.is_alive():
                    results.append(_dead(w.case, f"worker died (exit {w.proc.exitcode})",
                                         bases, root, seed))
                    workers[i] = Worker(ctx, args)
                elif time.monotonic() - w.started > timeout:
                    w.kill()
                    results.append(_dead(w.case, f"timeout after {timeout:g} s", bases, root, seed,
                                         problem="timeout"))
                    workers[i] = Worker(ctx, args)
            if progress and len(results) >= said + 250:
                said = len(results) - len(results) % 250
                rate = len(results) / (time.monotonic() - t0)
                print(f"  {len(results)}/{cases} cases, {rate:.1f}/s", file=sys.stderr, flush=True)
    finally:
        for w in workers:
            try:
                w.conn.send(None)
            except (BrokenPipeError, OSError):
                pass
            w.proc.join(2)
            w.kill()
    return sorted(results, key=lambda r: r["id"]), time.monotonic() - t0


def _dead(k, why, bases, root, seed, problem="exit-other"):
    case = make_case(bases, root, seed, k)  # for its description
    shutil.rmtree(case["dir"], ignore_errors=True)
    return {"id": k, "format": case["format"], "command": case["command"], "method": case["method"],
            "mutations": case["mutations"], "argv": [str(a) for a in case["argv"]], "code": None,
            "problems": [problem], "error": why, "seconds": None}


# ---- report ------------------------------------------------------------------------------

def table(results) -> str:
    codes = ["0", "2", "1", "other"]
    rows = defaultdict(Counter)
    for r in results:
        c = r["code"]
        key = str(c) if c in (0, 1, 2) else "other"
        rows[(r["format"], r["command"])][key] += 1
    lines = [f"{'format':<11} {'command':<10} " + " ".join(f"{'exit ' + c:>10}" for c in codes)
             + f" {'total':>7}"]
    for (fmt, cmd) in sorted(rows):
        cnt = rows[(fmt, cmd)]
        lines.append(f"{fmt:<11} {cmd:<10} " + " ".join(f"{cnt[c]:>10}" for c in codes)
                     + f" {sum(cnt.values()):>7}")
    tot = Counter()
    for c in rows.values():
        tot.update(c)
    lines.append(f"{'all':<11} {'':<10} " + " ".join(f"{tot[c]:>10}" for c in codes)
                 + f" {sum(tot.values()):>7}")
    return "\n".join(lines)


def report(results, seed, elapsed, *, out=sys.stdout, limit=200) -> int:
    print(f"{len(results)} cases (seed {seed}) in {elapsed:.0f} s "
          f"({len(results) / max(elapsed, 1e-9):.2f} cases/s)\n", file=out)
    print(table(results), file=out)
    probs = Counter(p for r in results for p in r["problems"])
    print("\nproblems: " + (", ".join(f"{p} {probs[p]}" for p in PROBLEMS if probs[p]) or "none"),
          file=out)
    bad = [r for r in results if r["problems"]]
    for r in bad[:limit]:
        print(f"\n#{r['id']} {r['format']} {r['command']} {r.get('method', '')}: "
              f"{', '.join(r['problems'])} (exit {r['code']})", file=out)
        print("  mutations: " + "; ".join(r["mutations"]), file=out)
        if r.get("error"):
            print("  " + r["error"][:300], file=out)
        if r.get("warnings"):
            print("  warnings: " + " | ".join(w[:150] for w in r["warnings"]), file=out)
        print(f"  reproduce: python3 benchmarks/fuzz_cli.py --seed {seed} --case {r['id']} "
              f"--keep /tmp/mponav-fuzz-{r['id']}", file=out)
    if len(bad) > limit:
        print(f"\n... and {len(bad) - limit} more", file=out)
    return 1 if bad else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", type=int, default=500, help="number of cases (default 500)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds per case (default 60)")
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, help="the shared data folder")
    ap.add_argument("--case", type=int, default=None, help="run only this case, in the foreground")
    ap.add_argument("--keep", type=Path, default=None,
                    help="with --case: keep the case's files in this folder")
    ap.add_argument("--debug", action="store_true", help="with --case: pass --debug to the CLI")
    ap.add_argument("--json", type=Path, default=None, help="write every case's record here")
    ap.add_argument("--formats", default=",".join(FORMATS), help="formats to fuzz")
    args = ap.parse_args(argv)

    root = Path(args.keep) if args.keep is not None else Path(tempfile.mkdtemp(prefix="mponav-fuzz-"))
    root.mkdir(parents=True, exist_ok=True)
    try:
        bases = make_bases(root, args.data)
        wanted = set(args.formats.split(","))
        bases = {k: v for k, v in bases.items() if k in wanted}
        missing = [f for f in FORMATS if f in wanted and f not in bases]
        if missing:
            print(f"note: no seed log for {', '.join(missing)} (data in {args.data}?)", file=sys.stderr)
        if args.case is not None:
            case = make_case(bases, root, args.seed, args.case)
            print(f"case {args.case}: {case['format']} {case['command']}; "
                  + "; ".join(case["mutations"]))
            print("  mponav " + " ".join(map(str, case["argv"])))
            r = run_argv(case["argv"], debug=args.debug)
            sys.stdout.write(r["stdout"])
            sys.stderr.write(r["stderr"])
            for w in r["warnings"]:
                print(f"escaped warning: {w}", file=sys.stderr)
            probs = check(case, r, None)
            print(f"exit {r['code']}; problems: {', '.join(probs) or 'none'}; files in {case['dir']}")
            return 0
        print(f"seed logs: {', '.join(f'{k} ({v.name})' for k, v in bases.items())}; "
              "warming up (the baseline runs)", file=sys.stderr, flush=True)
        base_runs = baselines(bases, root)
        for key, r in base_runs.items():
            if r["code"] not in (0, 2) or "Traceback" in r["stderr"]:
                print(f"note: the unmutated {key} exits {r['code']}: {r['stderr'][-300:]}",
                      file=sys.stderr)
        results, elapsed = fuzz(bases, root, args.seed, args.cases, args.jobs, args.timeout, base_runs)
        if args.json is not None:
            args.json.write_text(json.dumps(results, indent=1, default=str))
        return report(results, args.seed, elapsed)
    finally:
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
