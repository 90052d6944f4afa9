"""Fuzzing the command line with broken logs (issue 13): exit 0 with finite output, or exit 2
with ONE line naming the file; never exit 1, a traceback or a raw Python warning.

A hypothesis fuzz over small native CSV logs (and a few BROAD / ULog byte mutations), then
one regression test per input failure the mutation fuzzer (benchmarks/fuzz_cli.py) found.
The CLI runs in-process (``mponav.cli.main.main``)."""

from __future__ import annotations

import contextlib
import io
import json
import re
import shutil
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
from _datadir import in_data_dir  # the configured data directory
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from test_cli import _edit  # the suite's CSV editing helpers
from test_cli import _replace_field as _set
from test_robust_logs import N, hand_log  # a level, static, 3 s native log with every stream

from mponav.cli.main import main
from mponav.errors import LogFormatError
from mponav.io import read_log
from mponav.io._util import read_numeric_csv

FILES = ("imu.csv", "mag.csv", "gps.csv", "reference.csv")
SPECIAL = ["nan", "inf", "-inf", "1e308", "-1e308", "1e20", "", "abc", "1e400", "0x1F", "1,5",
           "9" * 400, "-0", "1e-320", " ", "٣", "+-1"]


def cli(*argv) -> tuple[int, str, str, list]:
    """(exit code, stdout, stderr, warnings that escaped main)."""
    out, err = io.StringIO(), io.StringIO()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue(), list(caught)


def check_promise(log_path, code, out, err, caught, out_csv=None) -> None:
    assert code in (0, 2), err
    assert "Traceback" not in err and "Traceback" not in out
    assert not caught, [str(w.message) for w in caught]
    assert not any(l.lstrip().startswith(("Warning", "warnings.warn")) or "Warning: " in l
                   and not l.startswith("note:") for l in (err + out).splitlines()), err + out
    errors = [l for l in err.splitlines() if l.startswith("mponav: error:")]
    if code == 2:
        assert len(errors) == 1, err
        assert str(log_path) in errors[0] or Path(log_path).name in errors[0], errors[0]
    else:
        assert not errors, err
        if out_csv is not None:
            a = np.loadtxt(out_csv, delimiter=",", skiprows=1, ndmin=2)
            fin = np.isfinite(a).all(axis=1)
            assert fin.any()
            # after the start-up, a non-finite row is only an input row the reader dropped,
            # and the run said how many ("N rows are NaN: the reader dropped their IMU input")
            said = re.search(r"(\d+) rows? (?:is|are) NaN: the reader dropped", err)
            assert int((~fin[np.argmax(fin):]).sum()) <= (int(said.group(1)) if said else 0), err


@pytest.fixture(scope="module")
def base_log(tmp_path_factory):
    folder = hand_log(tmp_path_factory.mktemp("fuzz") / "base",
                      {"name": "hand", "declination_rad": 0.05, "date": "2024-05-01"})
    assert cli("run", folder, "-m", "ekf", "-o", folder.parent / "o.csv")[0] == 0  # compiles
    return folder


# ---- the hypothesis fuzz over native logs ------------------------------------------------

def _apply(folder: Path, op) -> None:
    kind, fname, a, b, value = op
    p = folder / fname
    if fname == "meta.json":
        meta = json.loads(p.read_text())
        meta[a] = value
        p.write_text(json.dumps(meta))
        return
    if not p.is_file():
        return
    raw = p.read_bytes()
    lines = raw.decode("utf-8", errors="surrogateescape").split("\n")
    rows = [i for i in range(1, len(lines)) if lines[i]]
    if not rows or not raw:  # an earlier truncation left no data row
        return
    r = rows[a % len(rows)]
    fields = lines[r].split(",")
    if kind == "cell":
        fields[b % len(fields)] = value
        lines[r] = ",".join(fields)
    elif kind == "extra-field":
        fields.insert(b % (len(fields) + 1), "1.5")
        lines[r] = ",".join(fields)
    elif kind == "drop-field":
        del fields[b % len(fields)]
        lines[r] = ",".join(fields)
    elif kind == "dup-row":
        lines.insert(r, lines[r])
    elif kind == "del-row":
        del lines[r]
    elif kind == "time-shift":
        for i in rows[rows.index(r):]:
            f = lines[i].split(",")
            try:
                f[0] = repr(float(f[0]) + float(value))
            except ValueError:  # a field an earlier operation broke (or a shift that is no number)
                continue
            lines[i] = ",".join(f)
    elif kind == "truncate":
        p.write_bytes(raw[: max(1, (a * 7919) % len(raw))])
        return
    elif kind == "flip":
        i = (a * 7919) % len(raw)
        p.write_bytes(raw[:i] + bytes([raw[i] ^ (1 + b % 255)]) + raw[i + 1:])
        return
    p.write_bytes("\n".join(lines).encode("utf-8", errors="surrogateescape"))


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats(allow_nan=False)
    | st.text(max_size=8), lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=5), c, max_size=3),
    max_leaves=6)
csv_ops = st.tuples(
    st.sampled_from(["cell", "cell", "extra-field", "drop-field", "dup-row", "del-row",
                     "time-shift", "truncate", "flip"]),
    st.sampled_from(FILES), st.integers(0, 10**6), st.integers(0, 10**6),
    st.sampled_from(SPECIAL + ["1e6", "-1e3", "3600", "1e9", "91", "400"]))
meta_ops = st.tuples(
    st.just("meta"), st.just("meta.json"),
    st.sampled_from(["declination_rad", "notes", "warnings", "location", "units", "frames",
                     "date", "name", "mag_unit", "skipped_samples", "position_known",
                     "heading_reference"]),
    st.just(0), json_values)
COMMANDS = [("run", "-m", "ekf"), ("run", "-m", "mpo"), ("compare", "--methods", "ekf"),
            ("convert",)]


@settings(max_examples=600, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(ops=st.lists(csv_ops | meta_ops, min_size=1, max_size=3), command=st.sampled_from(COMMANDS))
def test_fuzz_native_logs_through_the_cli(base_log, ops, command):
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "log"
        shutil.copytree(base_log, folder)
        for op in ops:
            _apply(folder, op)
        out_csv = Path(tmp) / "o.csv"
        extra = {"run": ["-o", out_csv], "compare": [], "convert": [Path(tmp) / "conv"]}[command[0]]
        code, out, err, caught = cli(command[0], folder, *command[1:], *extra)
        event(f"{command[0]}: exit {code}")
        check_promise(folder, code, out, err, caught, out_csv if command[0] == "run" else None)
        if command[0] == "convert" and code == 0:
            read_log(Path(tmp) / "conv")  # what convert writes reads back


def _broad_fields(n=600, fs=100.0):
    q = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    return {"imu_gyr": np.zeros((n, 3)) + 1e-3, "imu_acc": np.tile([0.0, 0.0, 9.81], (n, 1)),
            "imu_mag": np.tile([20.0, 0.0, -40.0], (n, 1)), "opt_quat": q,
            "movement": np.ones((n, 1)), "sampling_rate": np.array([[fs]])}


def _savemat(path, fields):
    import scipy.io

    scipy.io.savemat(str(path), fields)
    return path


@settings(max_examples=60, deadline=None, derandomize=True, database=None)
@given(pos=st.integers(0, 10**9), flips=st.integers(1, 40), cut=st.booleans())
def test_fuzz_broad_mat_bytes(pos, flips, cut):
    with tempfile.TemporaryDirectory() as tmp:
        p = _savemat(Path(tmp) / "trial.mat", _broad_fields())
        b = bytearray(p.read_bytes())
        if cut:
            b = b[: pos % len(b)]
        else:
            for k in range(flips):
                b[(pos + 7919 * k) % len(b)] ^= 0x5A
        p.write_bytes(bytes(b))
        code, out, err, caught = cli("run", p, "-m", "ekf", "-o", Path(tmp) / "o.csv",
                                     "--format", "broad")
        check_promise(p, code, out, err, caught, Path(tmp) / "o.csv")


ULOG = in_data_dir("px4-ulog", "sample.ulg")


@pytest.mark.skipif(not ULOG.is_file(), reason=f"real data absent: {ULOG}")
@settings(max_examples=25, deadline=None, derandomize=True, database=None)
@given(pos=st.integers(0, 10**9), n=st.sampled_from([1, 20, 200]), cut=st.booleans())
def test_fuzz_ulog_bytes(pos, n, cut):
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "s.ulg"
        b = bytearray(ULOG.read_bytes())
        if cut:
            b = b[: 16 + pos % (len(b) - 16)]
        else:
            for k in range(n):
                b[16 + (pos + 104729 * k) % (len(b) - 16)] ^= 0xA5
        p.write_bytes(bytes(b))
        code, out, err, caught = cli("run", p, "-m", "ekf", "-o", Path(tmp) / "o.csv")
        check_promise(p, code, out, err, caught, Path(tmp) / "o.csv")


# ---- regressions: each input failure the fuzzer found --------------------------------------



def _exit2(folder, *argv, words=()):
    code, out, err, caught = cli(*argv)
    check_promise(folder, code, out, err, caught)
    assert code == 2, err
    line = next(l for l in err.splitlines() if l.startswith("mponav: error:"))
    for w in words:
        assert w in line, line
    return line


@pytest.mark.parametrize("every_row", [False, True])
def test_a_row_with_one_field_more_than_the_header_is_refused(tmp_path, every_row):
    """loadtxt read the header's width and silently dropped the extra field (shifting the
    values after it); every column is read now."""
    folder = hand_log(tmp_path / "log")
    if every_row:
        _edit(folder / "imu.csv", lambda L: [L[0]] + [l + ",7" for l in L[1:]])
    else:
        _edit(folder / "imu.csv", lambda L: L[:40] + ["0.385,1.5," + L[40].split(",", 1)[1]] + L[41:])
    _exit2(folder, "run", folder, "-m", "ekf", "-o", tmp_path / "o.csv",
           words=["imu.csv", "line 2" if every_row else "line 41", "8 fields but the header has 7"])


def test_a_trailing_delimiter_is_still_tolerated(tmp_path):
    p = tmp_path / "x.csv"
    p.write_text("a,b,\n1,2,\n3,4,\n")
    names, d = read_numeric_csv(p)
    assert names == ["a", "b"] and d.tolist() == [[1, 2], [3, 4]]
    p.write_text("a,b,\n1,2,\n3,4,5\n")
    with pytest.raises(LogFormatError, match="line 3 has 3 fields"):
        read_numeric_csv(p)


def test_a_file_cut_inside_its_last_number_drops_that_row_with_a_note(tmp_path):
    folder = hand_log(tmp_path / "log")
    text = (folder / "imu.csv").read_text()
    (folder / "imu.csv").write_text(text.rstrip("\n")[:-2])  # "-9.81" -> "-9."
    log = read_log(folder)
    assert len(log.imu) == N - 1
    assert any("imu.csv: line 301 (the last) has no line end" in n for n in log.meta["notes"])
    code, out, err, caught = cli("convert", folder, tmp_path / "conv")
    check_promise(folder, code, out, err, caught)
    assert code == 0 and "note: imu.csv: line 301 (the last) has no line end" in err
    with pytest.raises(LogFormatError, match="no line end"):  # a caller keeping no notes
        read_numeric_csv(folder / "imu.csv")


@pytest.mark.parametrize("col,value", [("lat", "91"), ("lat", "-91"), ("lon", "400"), ("alt", "1e7")])
def test_an_out_of_range_gps_fix_is_dropped_and_counted(tmp_path, col, value):
    folder = hand_log(tmp_path / "log")
    j = "t,lat,lon,alt".split(",").index(col)
    _edit(folder / "gps.csv", lambda L: _set(L, 2, j, value))
    log = read_log(folder)
    assert len(log.gps) == 2 and log.meta["implausible_samples"] == {"gps": 1}
    assert any(n.startswith("1 gps sample with an implausible value dropped") and "line 3" in n
               for n in log.meta["notes"])
    _edit(folder / "gps.csv", lambda L: [L[0]] + [_set([l], 0, j, value)[0] for l in L[1:]])
    _exit2(folder, "run", folder, "-m", "ekf", "-o", tmp_path / "o.csv",
           words=["gps.csv", "every sample holds an implausible value"])


def test_an_out_of_range_reference_position_is_treated_as_missing(tmp_path):
    folder = hand_log(tmp_path / "log")
    t = np.arange(N) / 100.0
    rows = [f"{float(x)!r},0.0,0.0,0.0,{91.0 if i == 5 else 35.7},{400.0 if i == 6 else 51.4},1200.0"
            for i, x in enumerate(t)]
    (folder / "reference.csv").write_text("t,roll,pitch,yaw,lat,lon,alt\n" + "\n".join(rows) + "\n")
    log = read_log(folder)
    assert np.isnan(log.reference.lat[[5, 6]]).all() and np.isfinite(log.reference.lat[7])
    assert any("2 reference positions out of range" in n and "line 7" in n for n in log.meta["notes"])


@pytest.mark.parametrize("col,value", [(1, "1e20"), (5, "1e308"), (6, "-2e5")])
def test_an_implausible_imu_value_is_dropped_with_a_note(tmp_path, col, value):
    """gyr_x = 1e20 rad/s or acc_y = 1e308 ended in an estimator's LinAlgError (exit 1)."""
    folder = hand_log(tmp_path / "log")
    _edit(folder / "imu.csv", lambda L: _set(L, 100, col, value))
    out_csv = tmp_path / "o.csv"
    for method in ("ekf", "mpo"):
        code, out, err, caught = cli("run", folder, "-m", method, "-o", out_csv)
        check_promise(folder, code, out, err, caught, out_csv)
        assert code == 0 and "note: 1 imu sample with an implausible value dropped" in err
        assert "first at line 101" in err and value.replace("1e", "1e+").replace("2e5", "200000") in err


def test_an_implausible_magnetometer_value_is_dropped(tmp_path):
    folder = hand_log(tmp_path / "log")
    _edit(folder / "mag.csv", lambda L: _set(L, 10, 2, "1e308"))
    log = read_log(folder)
    assert len(log.mag) == N - 1 and log.meta["implausible_samples"] == {"mag": 1}


@pytest.mark.parametrize("value", ["1e308", "1e12"])
def test_an_implausible_last_imu_time_is_refused(tmp_path, value):
    """t = 1e308 in the last row gave a NaN last row of the estimate."""
    folder = hand_log(tmp_path / "log")
    _edit(folder / "imu.csv", lambda L: _set(L, len(L) - 1, 0, value))
    _exit2(folder, "run", folder, "-m", "ekf", "-o", tmp_path / "o.csv",
           words=["imu.csv", "implausible timestamp", "line 301"])


def test_imu_time_gaps_are_noted_and_an_hour_long_one_refused(tmp_path):
    """A gap of 1e9 s inside the IMU ended in the EKF's LinAlgError (exit 1)."""
    folder = hand_log(tmp_path / "log")
    shift = lambda d: (lambda L: L[:151] + [_set([l], 0, 0, repr(float(l.split(",")[0]) + d))[0]
                                            for l in L[151:]])
    _edit(folder / "imu.csv", shift(5.0))
    log = read_log(folder)
    assert any(n.startswith("1 imu time gap longer than 1 s (the longest 5.01 s") and "line 152" in n
               for n in log.meta["notes"])
    _edit(folder / "imu.csv", shift(1e9))
    _exit2(folder, "compare", folder, "--methods", "ekf,mpo",
           words=["imu.csv", "time gap of 1e+09 s", "line 152", "split the log"])


def test_a_stream_apart_from_the_imu_is_dropped_and_the_ins_error_names_the_log(tmp_path):
    folder = hand_log(tmp_path / "log")
    _edit(folder / "gps.csv", lambda L: [L[0]] + [_set([l], 0, 0, repr(float(l.split(",")[0]) + 1e6))[0]
                                                  for l in L[1:]])
    log = read_log(folder)
    assert log.gps is None and any(n.startswith("gps stream dropped: its time") for n in log.meta["notes"])
    line = _exit2(folder, "run", folder, "-m", "ins-ekf", "-o", tmp_path / "o.csv")
    assert line.startswith(f"mponav: error: {folder}: ") and "GPS" in line


@pytest.mark.parametrize("meta,words", [
    ({"location": "here"}, ["'location'", "an object"]),
    ({"location": {"lat_deg": 91, "lon_deg": 0}}, ["'location'", "latitude 91"]),
    ({"location": {"lat_deg": "x", "lon_deg": 0}}, ["'location'", "lat_deg"]),
    ({"units": {"mag": "uT"}, "mag_unit": "nT"}, ["'mag_unit'", "disagree"]),
    ({"mag_unit": "NaN"}, ["magnetometer unit 'NaN'"]),
    ({"declination_rad": 100}, ["'declination_rad'", "degrees?"]),
])
def test_meta_json_values_the_estimators_read_are_checked(tmp_path, meta, words):
    folder = hand_log(tmp_path / "log", meta)
    _exit2(folder, "run", folder, "-m", "ekf", "-o", tmp_path / "o.csv", words=["meta.json", *words])


def test_an_accelerometer_in_the_wrong_unit_gets_a_note(tmp_path):
    folder = hand_log(tmp_path / "log", {"units": {"acc": "g"}})  # m/s^2 data declared as g
    log = read_log(folder)
    assert any(n.startswith("the accelerometer's median norm is 96.2 m/s^2") for n in log.meta["notes"])


def test_convert_prints_what_the_reader_dropped(tmp_path):
    folder = hand_log(tmp_path / "log")
    _edit(folder / "imu.csv", lambda L: _set(L, 7, 2, "nan"))
    code, out, err, caught = cli("convert", folder, tmp_path / "conv")
    check_promise(folder, code, out, err, caught)
    assert "note: skipped 1 non-finite imu sample (kept 299)" in err


def test_a_python_warning_becomes_a_note(tmp_path, monkeypatch):
    import mponav.io.native as native

    folder = hand_log(tmp_path / "log")
    real = native.read_native

    def noisy(path):
        warnings.warn("something odd in the reader", RuntimeWarning)
        return real(path)

    monkeypatch.setattr(native, "read_native", noisy)
    code, out, err, caught = cli("convert", folder, tmp_path / "conv")
    check_promise(folder, code, out, err, caught)
    assert code == 0 and "note: reading: RuntimeWarning: something odd in the reader" in err


@pytest.mark.parametrize("field,value,words", [
    ("sampling_rate", "abc", ["'sampling_rate'", "text"]),
    ("sampling_rate", np.zeros(0), ["'sampling_rate'", "one number"]),
    ("sampling_rate", np.array([[285.7, 100.0]]), ["'sampling_rate'", "one number"]),
    ("sampling_rate", 1e-300, ["'sampling_rate'", "within [10, 100000]"]),
    ("sampling_rate", np.array([[True]]), ["'sampling_rate'", "is 1"]),  # a .mat stores uint8
    ("imu_gyr", "abc", ["'imu_gyr'", "text"]),
    ("imu_acc", np.ones((600, 3)) + 1j, ["'imu_acc'", "complex"]),
    ("opt_quat", np.tile([np.inf, 0.0, 0.0, 0.0], (600, 1)), ["'opt_quat'", "not a unit quaternion"]),
    ("opt_quat", np.tile([1e308, 0.0, 0.0, 0.0], (600, 1)), ["'opt_quat'", "not a unit quaternion"]),
])
def test_broad_fields_of_the_wrong_type_are_refused(tmp_path, field, value, words):
    p = _savemat(tmp_path / "trial.mat", {**_broad_fields(), field: value})
    _exit2(p, "run", p, "-m", "ekf", "-o", tmp_path / "o.csv", words=["trial.mat", *words])


def test_a_corrupted_broad_hdf5_is_refused(tmp_path):
    h5py = pytest.importorskip("h5py")
    p = tmp_path / "trial.hdf5"
    with h5py.File(p, "w") as h:
        for k, v in _broad_fields().items():
            h.create_dataset(k, data=v)
    b = bytearray(p.read_bytes())
    for i in range(800, len(b), 97):  # the object headers and data
        b[i] ^= 0xFF
    p.write_bytes(bytes(b))
    _exit2(p, "run", p, "-m", "ekf", "-o", tmp_path / "o.csv", "--format", "broad",
           words=["trial.hdf5"])


@pytest.mark.skipif(not ULOG.is_file(), reason=f"real data absent: {ULOG}")
def test_a_ulog_cut_short_says_so_and_converts_back(tmp_path):
    p = tmp_path / "half.ulg"
    data = ULOG.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    log = read_log(p)
    assert any(n.startswith("the file ends inside a message") for n in log.meta["notes"])
    assert log.meta["heading_reference"] == "magnetic"  # a value the native reader accepts
    code, out, err, caught = cli("convert", p, tmp_path / "conv")
    check_promise(p, code, out, err, caught)
    assert code == 0 and "note: the file ends inside a message" in err
    assert read_log(tmp_path / "conv").meta["heading_reference"] == "magnetic"
    assert not any(n.startswith("the file ends") for n in read_log(ULOG).meta.get("notes", []))


@pytest.mark.skipif(not ULOG.is_file(), reason=f"real data absent: {ULOG}")
def test_pyulog_prints_become_notes_not_stdout(tmp_path):
    p = tmp_path / "flipped.ulg"
    b = bytearray(ULOG.read_bytes())
    for k in range(200):  # seed 1, case 18 of the fuzzer: "no subscription found for message id"
        b[16 + (12345 + 104729 * k) % (len(b) - 16)] ^= 0xA5
    p.write_bytes(bytes(b))
    code, out, err, caught = cli("convert", p, tmp_path / "conv")
    check_promise(p, code, out, err, caught)
    assert "Warning" not in out
