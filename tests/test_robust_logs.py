"""Readers that survive real logs: repeated timestamps in any stream, a reference whose time
goes back, meta.json fields of the wrong type, a missing optional peer package, and reader
warnings printed as notes.  The CLI runs in-process with the real EKF on short hand-made logs."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from test_cli import one_line_error, run_cli  # the suite's CLI helpers

from mponav.errors import ConfigError, LogFormatError
from mponav.estimators import available_methods, make_estimator
from mponav.io import read_log
from mponav.log import ImuStream, ReferenceStream, SensorLog, log_notes, sanitize

N = 300  # 3 s at 100 Hz


def _csv(path: Path, header: str, rows: np.ndarray) -> None:
    path.write_text(header + "\n" + "\n".join(",".join(repr(float(x)) for x in r) for r in rows) + "\n")


def hand_log(folder: Path, meta: dict | None = None) -> Path:
    """A level, static, north-facing native log with every stream (GPS at 1 Hz)."""
    folder.mkdir(parents=True, exist_ok=True)
    t = np.arange(N) / 100.0
    z = np.zeros(N)
    _csv(folder / "imu.csv", "t,gyr_x,gyr_y,gyr_z,acc_x,acc_y,acc_z",
         np.column_stack([t, z, z, z, z, z, z - 9.81]))
    _csv(folder / "mag.csv", "t,mag_x,mag_y,mag_z", np.column_stack([t, z + 20, z, z + 40]))
    tg = t[::100]
    o = np.zeros(len(tg))
    _csv(folder / "gps.csv", "t,lat,lon,alt,vn,ve,vd", np.column_stack([tg, o + 35.7, o + 51.4, o + 1200, o, o, o]))
    _csv(folder / "reference.csv", "t,roll,pitch,yaw", np.column_stack([t, z, z, z]))
    (folder / "meta.json").write_text(json.dumps(meta if meta is not None else {"name": "hand"}))
    return folder


def _edit(path: Path, fn) -> None:
    lines = path.read_text().splitlines()
    path.write_text("\n".join(fn(lines)) + "\n")


def _repeat_line(k: int):
    """Repeat data row k (line k + 2) right after itself."""
    return lambda L: L[: k + 2] + [L[k + 1]] + L[k + 2:]




# ---- repeated and backward timestamps ----------------------------------------------------

@pytest.fixture
def duplicated_log(tmp_path):
    folder = hand_log(tmp_path / "dup")
    for fname, k in (("imu.csv", 10), ("mag.csv", 20), ("gps.csv", 1), ("reference.csv", 30)):
        _edit(folder / fname, _repeat_line(k))
    return folder


def test_duplicated_timestamps_in_every_stream_are_dropped_and_counted(duplicated_log):
    log = read_log(duplicated_log)
    assert log.meta["duplicate_samples"] == {"imu": 1, "mag": 1, "gps": 1, "reference": 1}
    assert len(log.imu) == N and len(log.mag) == N and len(log.gps) == 3 and len(log.reference) == N
    for s in (log.imu, log.mag, log.gps, log.reference):
        assert (np.diff(s.t) > 0).all()
    notes = log_notes(log)
    for stream, line in (("imu", 13), ("mag", 23), ("gps", 4), ("reference", 33)):
        hit = [n for n in notes if n.startswith(f"1 duplicated {stream} timestamp dropped")]
        assert len(hit) == 1 and f"line {line}" in hit[0], notes
    # non-finite counts are not mixed with the duplicates
    assert log.meta["skipped_samples"] == {}
    assert sanitize(log, duplicated_log).meta["duplicate_samples"] == log.meta["duplicate_samples"]


def test_run_and_compare_a_log_with_duplicates(duplicated_log, capsys, tmp_path):
    out_csv = tmp_path / "ekf.csv"
    code, _, err = run_cli(capsys, "run", duplicated_log, "-m", "ekf", "-o", out_csv)
    assert code == 0, err
    assert "note: 1 duplicated imu timestamp dropped" in err
    # run only estimates: it does not read reference.csv, so it has nothing to say of it
    assert "reference" not in err.split("streams:")[-1].split("\n")[0]
    assert "duplicated reference timestamp" not in err
    assert len(out_csv.read_text().splitlines()) == N + 1
    code, out, err = run_cli(capsys, "compare", duplicated_log, "--methods", "ekf")
    assert code == 0, err
    assert err.count("duplicated gps timestamp") == 1  # said once, before the run
    assert "note: 1 duplicated reference timestamp dropped" in err  # compare scores on it
    assert any(l.startswith("ekf") for l in out.splitlines())


def test_backward_reference_time_does_not_stop_the_run(capsys, tmp_path):
    folder = hand_log(tmp_path / "back")
    # data rows 40 and 41 swapped: one sample goes back; a lone spike forward at row 100
    def edit(L):
        L[41], L[42] = L[42], L[41]
        f = L[101].split(",")
        f[0] = "99.0"
        L[101] = ",".join(f)
        return L

    _edit(folder / "reference.csv", edit)
    log = read_log(folder)
    assert log.meta["out_of_order_samples"] == {"reference": 2}  # the fewest: one of the pair, the spike
    assert len(log.reference) == N - 2 and (np.diff(log.reference.t) > 0).all()
    assert 99.0 not in log.reference.t
    code, out, err = run_cli(capsys, "compare", folder, "--methods", "ekf")
    assert code == 0, err
    assert "note: 2 reference samples dropped where the reference time goes back" in err
    assert "line 4" in err  # the first one dropped, by its file line


def test_non_finite_reference_time_is_dropped(tmp_path):
    folder = hand_log(tmp_path / "nan_t")
    _edit(folder / "reference.csv", lambda L: L[:5] + ["nan" + L[5][L[5].index(","):]] + L[6:])
    log = read_log(folder)
    assert len(log.reference) == N - 1 and log.meta["skipped_samples"] == {"reference": 1}


def test_backward_sensor_time_is_still_an_error_naming_file_and_line(tmp_path):
    folder = hand_log(tmp_path / "imu_back")
    # a comment line first: the message must give the file line, not the data row
    _edit(folder / "imu.csv", lambda L: ["# exported by hand"] + L[:21] + [L[22], L[21]] + L[23:])
    with pytest.raises(LogFormatError) as e:
        read_log(folder)
    assert e.value.path == str(folder / "imu.csv")
    assert "not increasing" in e.value.problem and "line 24" in e.value.problem, e.value.problem  # t=0.20 is on line 24


def test_sanitize_in_memory_log_reference_defects():
    t = np.arange(10.0)
    q = np.tile([1.0, 0.0, 0.0, 0.0], (10, 1))
    imu = ImuStream(t, np.zeros((10, 3)), np.tile([0.0, 0.0, -9.81], (10, 1)))
    tr = t.copy()
    tr[3], tr[4] = tr[4], tr[3]
    tr[7] = tr[6]
    log = sanitize(SensorLog(imu=imu, reference=ReferenceStream(tr, q), meta={"skipped_samples": {"imu": "many"}}))
    assert log.meta["duplicate_samples"] == {"reference": 1}
    assert log.meta["out_of_order_samples"] == {"reference": 1}
    assert log.meta["skipped_samples"] == {}  # "many" is not a count
    assert any("row 4" in n for n in log.meta["notes"])  # rows without a file: 1-based sample index
    everything_nan = SensorLog(imu=imu, reference=ReferenceStream(np.full(10, np.nan), q))
    assert sanitize(everything_nan).reference is None


# ---- meta.json fields of the wrong type ----------------------------------------------------

BAD_META = {
    # name: (meta.json text, words expected in the one-line error)
    "notes_number": ('{"notes": 5}', ["'notes'", "a number"]),
    "notes_list_of_numbers": ('{"notes": ["ok", 3]}', ["'notes'"]),
    "declination_string": ('{"declination_rad": "0.1"}', ["'declination_rad'", "a string"]),
    "declination_nan": ('{"declination_rad": NaN}', ["'declination_rad'", "nan"]),
    "declination_degrees": ('{"declination_rad": 7.5}', ["'declination_rad'", "degrees?"]),
    "declination_bool": ('{"declination_rad": true}', ["'declination_rad'"]),
    "mag_unit_unknown": ('{"mag_unit": "furlongs"}', ["magnetometer unit 'furlongs'"]),
    "mag_unit_number": ('{"mag_unit": 5}', ["'mag_unit'"]),
    "name_number": ('{"name": 3}', ["'name'"]),
    "heading_reference": ('{"heading_reference": "north"}', ["'heading_reference'", "north"]),
    "position_known": ('{"position_known": "yes"}', ["'position_known'"]),
    "date": ('{"date": "yesterday"}', ["'date'", "iso date"]),
    "deep_loadable": ('{"a": ' + "[" * 100 + "]" * 100 + "}", ["nested"]),
    "deep_recursion": ('{"a": ' + "[" * 200000 + "]" * 200000 + "}", ["nested too deeply"]),
    "huge_integer": ('{"x": ' + "1" * 5000 + "}", ["json"]),
}


@pytest.mark.parametrize("case", sorted(BAD_META))
def test_bad_meta_json_is_one_line_exit_2(case, capsys, tmp_path):
    folder = hand_log(tmp_path / case)
    text, words = BAD_META[case]
    (folder / "meta.json").write_text(text)
    code, _, err = run_cli(capsys, "compare", folder, "--methods", "ekf")
    assert code == 2, err
    line = one_line_error(err)
    assert "meta.json" in line, line
    for w in words:
        assert w.lower() in line.lower(), line


def test_meta_json_not_utf8(capsys, tmp_path):
    folder = hand_log(tmp_path / "latin1")
    (folder / "meta.json").write_bytes('{"name": "Düsseldorf"}'.encode("latin-1"))
    code, _, err = run_cli(capsys, "run", folder, "-m", "ekf", "-o", tmp_path / "o.csv")
    assert code == 2
    line = one_line_error(err)
    assert "meta.json" in line and "UTF-8" in line and "0xfc" in line


def test_meta_json_notes_string_is_one_note(capsys, tmp_path):
    folder = hand_log(tmp_path / "s", {"notes": "the IMU was taped to the dashboard"})
    log = read_log(folder)
    assert log.meta["notes"][0] == "the IMU was taped to the dashboard"
    code, _, err = run_cli(capsys, "run", folder, "-m", "ekf", "-o", tmp_path / "o.csv")
    assert code == 0, err
    assert err.count("note: the IMU was taped to the dashboard") == 1


@pytest.mark.parametrize("value", [{"imu": 5}, [1, 2], {"imu": "many"}, 7])
def test_meta_json_skipped_samples_is_never_a_count(value, capsys, tmp_path):
    folder = hand_log(tmp_path / "sk", {"skipped_samples": value})
    log = read_log(folder)
    assert log.meta["skipped_samples"] == {}  # recounted: the files have no non-finite row
    if value == {"imu": 5}:
        assert log.meta["skipped_samples_in_source"] == {"imu": 5}
    else:
        assert any("'skipped_samples' ignored" in n for n in log.meta["notes"])
    code, _, err = run_cli(capsys, "run", folder, "-m", "ekf", "-o", tmp_path / "o.csv")
    assert code == 0, err
    assert "non-finite" not in err and "skipped 5" not in err


def test_written_log_does_not_recount_what_the_source_skipped(tmp_path):
    """A converted log keeps the source's counts as information, not as its own."""
    from mponav.io import write_native

    folder = hand_log(tmp_path / "src")
    _edit(folder / "imu.csv", lambda L: L[:5] + ["0.04,nan,0,0,0,0,-9.81"] + L[6:])
    log = read_log(folder)
    assert log.meta["skipped_samples"] == {"imu": 1}
    back = read_log(write_native(log, tmp_path / "dst"))
    assert back.meta["skipped_samples"] == {} and back.meta["skipped_samples_in_source"] == {"imu": 1}


# ---- a missing optional peer package -------------------------------------------------------

@pytest.mark.parametrize("method,package", [("vqf", "vqf"), ("vqf-offline", "vqf"),
                                            ("fusion", "imufusion"), ("madgwick", "ahrs")])
def test_missing_peer_package_is_a_config_error_with_the_install_command(method, package, monkeypatch):
    monkeypatch.setitem(sys.modules, package, None)  # `import package` now raises ImportError
    with pytest.raises(ConfigError) as e:
        make_estimator(method)
    msg = str(e.value)
    assert f"pip install {package}" in msg and 'pip install -e ".[peers]"' in msg and repr(method) in msg
    assert method not in available_methods()


def test_missing_peer_in_compare_and_bench_exits_2(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "vqf", None)
    folder = hand_log(tmp_path / "log")
    code, _, err = run_cli(capsys, "compare", folder, "--methods", "ekf,vqf")
    assert code == 2
    line = one_line_error(err)
    assert "vqf" in line and 'pip install -e ".[peers]"' in line
    data = tmp_path / "data"
    (data / "broad").mkdir(parents=True)
    (data / "broad" / "01_fake.mat").write_bytes(b"")  # listed, never read: the methods come first
    code, _, err = run_cli(capsys, "bench", "broad", "--data", data, "--methods", "vqf")
    assert code == 2
    line = one_line_error(err)
    assert "vqf" in line and "pip install vqf" in line


# ---- reader warnings are printed as notes --------------------------------------------------

def test_generic_csv_reader_warning_is_printed(capsys, tmp_path):
    p = tmp_path / "zup.csv"
    t = np.arange(N) / 100.0
    z = np.zeros(N)
    _csv(p, "time,gx,gy,gz,ax,ay,az", np.column_stack([t, z, z, z, z, z, z + 9.81]))  # z up, read as FRD
    opts = ["--opt", 'columns={"t": "time", "gyr": ["gx", "gy", "gz"], "acc": ["ax", "ay", "az"]}',
            "--opt", 'units={"t": "s", "gyr": "rad/s", "acc": "m/s^2"}']
    code, _, err = run_cli(capsys, "run", p, "--format", "generic-csv", *opts, "-m", "ekf",
                           "-o", tmp_path / "o.csv")
    assert code == 0, err
    warned = [l for l in err.splitlines() if l.startswith("note: warning: the accelerometer reads")]
    assert len(warned) == 1, err


def test_native_meta_warnings_printed_once(capsys, tmp_path):
    folder = hand_log(tmp_path / "w", {"warnings": ["accelerometer sign looks wrong"],
                                       "notes": ["hand made", "hand made"]})
    code, _, err = run_cli(capsys, "run", folder, "-m", "ekf", "-o", tmp_path / "o.csv")
    assert code == 0, err
    assert err.count("note: warning: accelerometer sign looks wrong") == 1
    assert err.count("note: hand made") == 1


def _sim_log(seconds=20.0):
    from mponav.sim import simulate

    return simulate("car", seed=3, duration_s=seconds)


@pytest.mark.parametrize("method", ["ekf", "mpo", "ins-ekf", "ins-mpo"])
def test_a_gps_velocity_with_one_nan_component_is_treated_as_missing(method):
    """Isolated NaN samples are skipped: one NaN east velocity made the EKF's update fail
    (LinAlgError) and the MPO's design refuse a non-finite F."""
    log = _sim_log()
    log.gps.v_n[5, 1] = np.nan
    sanitize(log)
    assert np.isnan(log.gps.v_n[5]).all() and np.isfinite(log.gps.lat[5])
    assert any("1 GPS velocity with a non-finite component" in n for n in log.meta["notes"])
    est = make_estimator(method).run(log)
    assert np.isfinite(est.q_wxyz[len(est.t) // 2 :]).all()
    again = sanitize(log)  # idempotent
    assert sum("non-finite component" in n for n in again.meta["notes"]) == 1


@pytest.mark.parametrize("method", ["ekf", "mpo", "ins-ekf", "ins-mpo"])
def test_a_zero_magnetometer_field_is_no_measurement(method):
    """A magnetometer reading exactly zero (dead, disconnected) ended in ZeroDivisionError
    in every filter: all-zero drops the stream, a few zero samples are dropped and counted."""
    log = _sim_log()
    log.mag.mag_b[:] = 0.0
    sanitize(log)
    assert log.mag is None and any("every sample reads a zero field" in n for n in log.meta["notes"])
    assert np.isfinite(make_estimator(method).run(log).q_wxyz[-100:]).all()
    log = _sim_log()
    n = len(log.mag)
    log.mag.mag_b[10:13] = 0.0
    sanitize(log)
    assert len(log.mag) == n - 3
    assert any("3 magnetometer samples reading a zero field dropped" in m for m in log.meta["notes"])


def test_run_writes_one_row_per_input_imu_row_for_a_native_log(capsys, tmp_path):
    """Rows the reader drops for their values (non-finite, implausible) are NaN rows of the
    output at their times, so that output row i is input row i (every reader: log.sanitize
    keeps their times in meta["imu_dropped_t"])."""
    from mponav.io import write_native
    from mponav.sim import simulate

    write_native(simulate("car", seed=0, duration_s=5.0), tmp_path / "log")
    imu = tmp_path / "log" / "imu.csv"
    lines = imu.read_text().splitlines()
    n_in = len(lines) - 1
    for row, col, text in ((101, 2, "nan"), (201, 4, "1e9")):
        f = lines[row].split(",")
        f[col] = text
        lines[row] = ",".join(f)
    imu.write_text("\n".join(lines) + "\n")
    out = tmp_path / "o.csv"
    code, _, err = run_cli(capsys, "run", tmp_path / "log", "-m", "ekf", "-o", out)
    assert code == 0, err
    data = np.genfromtxt(out, delimiter=",", skip_header=1)
    assert data.shape[0] == n_in
    nan_rows = np.flatnonzero(np.isnan(data[:, 1]))
    np.testing.assert_array_equal(nan_rows, [100, 200])
    t_in = np.array([float(l.split(",")[0]) for l in lines[1:]])
    np.testing.assert_allclose(data[:, 0], t_in, atol=1e-6)
    assert "2 rows are NaN" in err
