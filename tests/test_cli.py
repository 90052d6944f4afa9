"""The command line: outputs in closed form with a fake estimator, one-line errors with exit
status 2 for broken inputs, and a few short end-to-end runs with the real simulator and EKF."""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest

import mponav.estimators as estimators
import mponav.io
from mponav import __version__
from mponav.cli import main as cli
from mponav.estimators.base import Estimate
from mponav.evaluation.metrics import resample_estimate
from mponav.log import ImuStream, MagStream, ReferenceStream, SensorLog
from mponav.rotation import euler_from_q_wxyz, q_from_rotvec, q_multiply, q_wxyz_from_euler

YAW_ERROR_DEG = 2.0
FAKE_RUNTIME_S = 0.25


# ---- a fake estimator: the reference attitude with a known constant heading error ----------

class FakeAhrs:
    """Returns the log's reference ⊗ a constant earth-frame yaw error of YAW_ERROR_DEG."""

    last_mag_cal = None
    behaviour = "ok"

    def run(self, log, *, progress=False, mag_cal=None):
        FakeAhrs.last_mag_cal = mag_cal
        if self.behaviour == "boom":
            raise RuntimeError("something broke inside")
        if self.behaviour == "interrupt":
            raise KeyboardInterrupt
        if callable(progress):
            progress(0.5)
            progress(1.0)
        ref = log.reference
        q = resample_estimate(Estimate("ref", ref.t, ref.q_wxyz), log.imu.t)
        dq = q_from_rotvec(np.array([0.0, 0.0, np.radians(YAW_ERROR_DEG)]))
        notes = ["fake note about the run", "no GPS: fake's own words on the same topic"]
        return Estimate("fake", log.imu.t, q_multiply(dq, q), runtime_s=FAKE_RUNTIME_S,
                        info={"notes": notes})


class BoomAhrs(FakeAhrs):
    behaviour = "boom"


class InterruptAhrs(FakeAhrs):
    behaviour = "interrupt"


@pytest.fixture
def fake_methods(monkeypatch):
    mod = types.ModuleType("mponav_test_fake_estimators")
    mod.FakeAhrs, mod.BoomAhrs, mod.InterruptAhrs = FakeAhrs, BoomAhrs, InterruptAhrs
    monkeypatch.setitem(sys.modules, mod.__name__, mod)
    for name, cls in (("fake", "FakeAhrs"), ("boom", "BoomAhrs"), ("interrupt", "InterruptAhrs")):
        monkeypatch.setitem(estimators.METHODS, name, (mod.__name__, cls, f"test {name}"))
    FakeAhrs.last_mag_cal = None
    return mod


def synthetic_log(*, reference=True, skipped=None) -> SensorLog:
    """10 s at 100 Hz (1001 samples); yaw sweeps through ±180°; reference at 50 Hz on the IMU grid."""
    t = np.arange(1001) / 100.0
    euler = np.column_stack([0.3 * np.sin(t), 0.2 * np.cos(0.5 * t), np.pi - 1.0 + 0.4 * t])
    imu = ImuStream(t, np.zeros((len(t), 3)), np.tile([0.0, 0.0, -9.81], (len(t), 1)))
    mag = MagStream(t[::2], np.tile([20.0, 0.0, 40.0], (len(t[::2]), 1)))
    ref = ReferenceStream(t[::2], q_wxyz_from_euler(euler[::2])) if reference else None
    meta = {"name": "synthetic", "skipped_samples": dict(skipped or {})}
    return SensorLog(imu=imu, mag=mag, gps=None, reference=ref, meta=meta)


@pytest.fixture
def patched_log(monkeypatch, tmp_path):
    """A folder path whose 'reading' returns the synthetic log set in ``holder['log']``."""
    holder = {"log": synthetic_log()}
    folder = tmp_path / "synthetic"
    folder.mkdir()

    def read_log(path, format=None, **opts):
        return holder["log"]

    monkeypatch.setattr(mponav.io, "read_log", read_log, raising=False)
    holder["path"] = str(folder)
    return holder


def run_cli(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(err: str) -> str:
    lines = [l for l in err.splitlines() if l.startswith("mponav: error:")]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


# ---- compare / run with the fake estimator -------------------------------------------------

def test_compare_prints_table_and_writes_json(fake_methods, patched_log, capsys, tmp_path):
    js = tmp_path / "out" / "report.json"
    code, out, err = run_cli(capsys, "compare", patched_log["path"], "--methods", "fake",
                             "--json", str(js))
    assert code == 0, err
    row = next(l for l in out.splitlines() if l.startswith("fake"))
    vals = [float(x) for x in row.split()[1:]]
    # roll, pitch mean/std 0; yaw mean 2, std 0; RMSE 0, 0, 2; runtime
    assert vals == pytest.approx([0, 0, 0, 0, YAW_ERROR_DEG, 0, 0, 0, YAW_ERROR_DEG,
                                  FAKE_RUNTIME_S], abs=1e-4)
    rep = json.loads(js.read_text())
    assert rep["log"] == patched_log["path"] and rep["samples"] == 1001
    m = rep["methods"]["fake"]
    assert set(m["yaw"]) >= {"mae_deg", "std_deg", "rmse_deg", "max_deg"}
    assert m["yaw"]["mae_deg"] == pytest.approx(YAW_ERROR_DEG, abs=1e-9)
    assert m["yaw"]["max_deg"] == pytest.approx(YAW_ERROR_DEG, abs=1e-9)
    assert m["roll"]["rmse_deg"] == pytest.approx(0.0, abs=1e-9)
    assert m["runtime_s"] == FAKE_RUNTIME_S
    assert m["samples_per_s"] == pytest.approx(1001 / FAKE_RUNTIME_S, rel=1e-12)
    assert m["quaternion"]["heading_rmse_deg"] == pytest.approx(YAW_ERROR_DEG, abs=1e-9)
    # Missing GPS said once before running (the fake's note on the same topic is not repeated);
    # the fake's other note is shown and kept in the JSON.
    assert err.count("no GPS") == 1 and "acceleration compensation" in err
    assert "fake: fake note about the run" in err
    assert any("no GPS" in n for n in rep["notes"]) and "fake note about the run" in rep["notes"]


def test_compare_plots_and_quiet(fake_methods, patched_log, capsys, tmp_path):
    code, out, err = run_cli(capsys, "-q", "compare", patched_log["path"], "--methods",
                             "fake,fake", "--plot", str(tmp_path / "plots"))
    assert code == 0
    assert err == ""  # quiet: no notes, no "wrote"
    assert sum(l.startswith("fake") for l in out.splitlines()) == 1  # repeats dropped
    for name in ("attitude.png", "errors.png"):
        assert (tmp_path / "plots" / name).read_bytes()[:4] == b"\x89PNG"
    # -q after the subcommand works too
    code, out, err = run_cli(capsys, "compare", patched_log["path"], "-m", "fake", "-q",
                             "--broad-errors")
    assert code == 0 and err == ""
    rows = [l.split() for l in out.splitlines() if l.startswith("fake")]
    assert len(rows) == 2  # the Euler table and the quaternion table
    assert [float(x) for x in rows[1][1:]] == pytest.approx([YAW_ERROR_DEG, YAW_ERROR_DEG, 0.0],
                                                            abs=1e-4)


def test_skipped_samples_are_reported(fake_methods, patched_log, capsys):
    patched_log["log"] = synthetic_log(skipped={"imu": 3, "mag": 0})
    code, out, err = run_cli(capsys, "compare", patched_log["path"], "--methods", "fake")
    assert code == 0
    assert "skipped 3 non-finite imu samples" in err and "mag sample" not in err


def test_run_writes_the_csv(fake_methods, patched_log, capsys, tmp_path):
    path = tmp_path / "deep" / "est.csv"
    code, out, err = run_cli(capsys, "run", patched_log["path"], "--method", "fake",
                             "--out", str(path))
    assert code == 0, err
    lines = path.read_text().splitlines()
    assert lines[0] == "t_s,roll_deg,pitch_deg,yaw_deg,qw,qx,qy,qz,heading_true"
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    log = patched_log["log"]
    assert data.shape == (len(log.imu), 9)
    np.testing.assert_allclose(data[:, 0], log.imu.t, rtol=0, atol=1e-6)
    # Rows on the reference grid: the reference Euler angles with yaw + 2°, in degrees.
    want = np.degrees(log.reference.euler())
    want[:, 2] = (want[:, 2] + YAW_ERROR_DEG + 180.0) % 360.0 - 180.0
    got = data[::2, 1:4]
    np.testing.assert_allclose(got, want, rtol=0, atol=2e-6)
    q = data[:, 4:8]
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-8)
    assert (q[:, 0] >= 0).all()
    np.testing.assert_allclose(np.degrees(euler_from_q_wxyz(q)), data[:, 1:4], atol=1e-5)


def test_mag_cal_file_is_read_and_passed(fake_methods, patched_log, capsys, tmp_path):
    from mponav.calibration import HarmonicCalibration, save_calibration

    cal = tmp_path / "cal.json"
    save_calibration(cal, HarmonicCalibration(0.1, 0.02, -0.03, 0.0, 0.01))
    code, _, err = run_cli(capsys, "compare", patched_log["path"], "-m", "fake",
                           "--mag-cal", str(cal))
    assert code == 0, err
    got = FakeAhrs.last_mag_cal
    assert isinstance(got, HarmonicCalibration) and (got.A, got.E) == (0.1, 0.01)
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    code, _, err = run_cli(capsys, "compare", patched_log["path"], "-m", "fake",
                           "--mag-cal", str(bad))
    assert code == 2 and str(bad) in one_line_error(err)
    code, _, err = run_cli(capsys, "compare", patched_log["path"], "-m", "fake",
                           "--mag-cal", str(tmp_path / "nope.json"))
    assert code == 2 and "nope.json" in one_line_error(err)


# ---- errors --------------------------------------------------------------------------------

def test_compare_without_reference_exits_2(fake_methods, patched_log, capsys):
    patched_log["log"] = synthetic_log(reference=False)
    code, out, err = run_cli(capsys, "compare", patched_log["path"], "--methods", "fake")
    assert code == 2
    line = one_line_error(err)
    assert patched_log["path"] in line and "no reference" in line


def test_unknown_method_names_it_and_lists_available(fake_methods, patched_log, capsys):
    code, _, err = run_cli(capsys, "compare", patched_log["path"], "--methods", "fake,nosuch")
    assert code == 2
    line = one_line_error(err)
    assert "'nosuch'" in line and "fake" in line
    code, _, err = run_cli(capsys, "run", patched_log["path"], "-m", "nosuch", "-o", "x.csv")
    assert code == 2 and "'nosuch'" in one_line_error(err)


def test_missing_log_exits_2(fake_methods, capsys, tmp_path):
    missing = tmp_path / "no" / "such" / "log"
    code, _, err = run_cli(capsys, "compare", str(missing), "--methods", "fake")
    assert code == 2 and str(missing) in one_line_error(err)


def test_unexpected_error_is_one_line_unless_debug(fake_methods, patched_log, capsys):
    code, _, err = run_cli(capsys, "compare", patched_log["path"], "--methods", "boom")
    assert code == 1
    line = one_line_error(err)
    assert "RuntimeError" in line and "something broke inside" in line and "--debug" in line
    with pytest.raises(RuntimeError, match="something broke"):
        cli.main(["--debug", "compare", patched_log["path"], "--methods", "boom"])


def test_keyboard_interrupt_exits_130(fake_methods, patched_log, capsys):
    code, _, err = run_cli(capsys, "compare", patched_log["path"], "--methods", "interrupt")
    assert code == 130
    assert err.splitlines()[-1] == "mponav: interrupted" and "Traceback" not in err


@pytest.mark.parametrize("argv", [
    [],
    ["compare"],
    ["compare", "x"],
    ["simulate", "boat", "--out", "d"],
    ["simulate", "car", "--out", "d", "--gps-outage", "5"],
    ["simulate", "car", "--out", "d", "--gps-outage", "9:3"],
    ["simulate", "car", "--out", "d", "--duration", "-1"],
    ["compare", "x", "--methods", "ekf", "--skip", "abc"],
    ["nosuchcommand"],
])
def test_usage_errors_exit_2(capsys, argv):
    code, out, err = run_cli(capsys, *argv)
    assert code == 2
    assert "Traceback" not in err


def test_version(capsys):
    code, out, err = run_cli(capsys, "--version")
    assert code == 0 and out.strip() == f"mponav {__version__}"


def test_parser_has_every_command():
    minimal = {"demo": [], "simulate": ["car", "--out", "d"], "run": ["L", "-m", "x", "-o", "o"],
               "compare": ["L", "-m", "x"], "convert": ["a", "b"]}
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert set(sub.choices) == set(cli.COMMANDS)
    for name, args in minimal.items():
        ns = parser.parse_args([name, *args])
        assert ns._handler is cli.COMMANDS[name].handler


# ---- broken native logs on disk (the reader raises, the CLI must surface it) ---------------

def _csv(path: Path, header: str, rows) -> None:
    with open(path, "w", newline="") as fh:
        fh.write(header + "\n")
        for r in rows:
            fh.write(",".join(repr(float(x)) for x in r) + "\n")


def write_native_by_hand(folder: Path, n: int = 200) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    t = np.arange(n) / 100.0
    z = np.zeros(n)
    _csv(folder / "imu.csv", "t,gyr_x,gyr_y,gyr_z,acc_x,acc_y,acc_z",
         np.column_stack([t, z, z, z, z, z, z - 9.81]))
    _csv(folder / "mag.csv", "t,mag_x,mag_y,mag_z", np.column_stack([t, z + 20, z, z + 40]))
    tg = t[::100]
    _csv(folder / "gps.csv", "t,lat,lon,alt,vn,ve,vd",
         np.column_stack([tg, tg * 0 + 35.7, tg * 0 + 51.4, tg * 0 + 1200, tg * 0, tg * 0, tg * 0]))
    _csv(folder / "reference.csv", "t,roll,pitch,yaw", np.column_stack([t, z, z, z + 30]))
    (folder / "meta.json").write_text(json.dumps({"name": "hand", "units": {"mag": "uT"}}))
    return folder


def _edit(path: Path, fn) -> None:
    lines = path.read_text().splitlines()
    path.write_text("\n".join(fn(lines)) + "\n")


def _replace_field(lines, row, col, text):
    f = lines[row].split(",")
    f[col] = text
    lines[row] = ",".join(f)
    return lines


BROKEN = {
    # name: (file to break, how, words expected in the message)
    "malformed": ("imu.csv", lambda L: _replace_field(L, 5, 2, "abc"), ["line 6", "abc"]),
    "truncated": ("imu.csv", lambda L: L[:-1] + [L[-1][: len(L[-1]) // 2]], ["line"]),
    "misnamed": ("imu.csv", lambda L: [L[0].replace("gyr_x", "gyro_x")] + L[1:], ["gyr_x"]),
    "non_monotonic": ("imu.csv", lambda L: L[:10] + [L[11], L[10]] + L[12:], ["increasing"]),
    "all_nan_mag": ("mag.csv", lambda L: [L[0]] + ["{},nan,nan,nan".format(l.split(",")[0])
                                                   for l in L[1:]], ["NaN"]),
    "empty_file": ("gps.csv", lambda L: [], ["empty"]),
    "bad_meta": ("meta.json", lambda L: ["{broken"], ["JSON"]),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_broken_native_log_exits_2_naming_file_and_problem(case, fake_methods,
                                                           capsys, tmp_path):
    folder = write_native_by_hand(tmp_path / case)
    fname, how, words = BROKEN[case]
    _edit(folder / fname, how)
    code, out, err = run_cli(capsys, "compare", str(folder), "--methods", "fake")
    assert code == 2, err
    line = one_line_error(err)
    assert fname in line, line
    for w in words:
        assert w.lower() in line.lower(), line


def test_good_hand_written_native_log_runs(fake_methods, capsys, tmp_path):
    folder = write_native_by_hand(tmp_path / "good")
    code, out, err = run_cli(capsys, "compare", str(folder), "--methods", "fake")
    assert code == 0, err
    row = next(l for l in out.splitlines() if l.startswith("fake"))
    assert float(row.split()[5]) == pytest.approx(YAW_ERROR_DEG, abs=1e-4)


def test_empty_folder(fake_methods, capsys, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    out = str(tmp_path / "o.csv")
    code, _, err = run_cli(capsys, "run", str(empty), "-m", "fake", "-o", out)
    assert code == 2 and "unknown log format" in one_line_error(err)
    code, _, err = run_cli(capsys, "run", str(empty), "-m", "fake", "-o", out, "--format", "native")
    assert code == 2 and "imu.csv" in one_line_error(err)
    assert not Path(out).exists()


def test_convert_and_reader_options(capsys, tmp_path):
    src = write_native_by_hand(tmp_path / "src")
    dst = tmp_path / "dst"
    code, _, err = run_cli(capsys, "convert", str(src), str(dst), "--format", "native")
    assert code == 0, err
    a, b = mponav.io.read_log(src), mponav.io.read_log(dst)
    np.testing.assert_array_equal(a.imu.gyr_b, b.imu.gyr_b)
    np.testing.assert_allclose(a.reference.q_wxyz, b.reference.q_wxyz, rtol=0, atol=1e-15)
    code, _, err = run_cli(capsys, "convert", str(src), str(dst))
    assert code == 2 and str(dst) in one_line_error(err)  # refuses to overwrite
    code, _, err = run_cli(capsys, "convert", str(src), str(dst), "--overwrite")
    assert code == 0, err
    code, _, err = run_cli(capsys, "convert", str(src), str(tmp_path / "x"), "--opt", "nosuch=1")
    assert code == 2 and "nosuch" in one_line_error(err)
    code, _, err = run_cli(capsys, "convert", str(src), str(tmp_path / "x"), "--format", "zzz")
    assert code == 2 and "zzz" in one_line_error(err)


def test_reader_option_parsing():
    assert cli._reader_option("dot=1") == ("dot", 1)
    assert cli._reader_option("gps_rate_hz=0.5") == ("gps_rate_hz", 0.5)
    assert cli._reader_option("frame=FLU") == ("frame", "FLU")
    assert cli._reader_option('columns={"t": "time"}') == ("columns", {"t": "time"})
    import argparse

    for bad in ("novalue", "=3", "a b=1"):
        with pytest.raises(argparse.ArgumentTypeError):
            cli._reader_option(bad)


# ---- subprocess: the real entry point, exit codes, no traceback ----------------------------

def _subprocess(*argv, cwd=None):
    return subprocess.run([sys.executable, "-m", "mponav", *argv], capture_output=True,
                          text=True, cwd=cwd, timeout=120)


def test_subprocess_missing_file_exit_2_without_traceback(tmp_path):
    r = _subprocess("run", str(tmp_path / "nothing"), "--method", "ekf", "--out", "x.csv")
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert r.stderr.startswith("mponav: error:") and "nothing" in r.stderr
    r = _subprocess("compare", "--methods")
    assert r.returncode == 2 and "Traceback" not in r.stderr


def test_subprocess_broken_log_exit_2(tmp_path):
    folder = write_native_by_hand(tmp_path / "b")
    _edit(folder / "imu.csv", BROKEN["non_monotonic"][1])
    r = _subprocess("compare", str(folder), "--methods", "ekf")
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and "imu.csv" in r.stderr


# ---- end to end with the real simulator and EKF (short logs) -------------------------------

def test_simulate_then_run_and_compare_with_ekf(capsys, tmp_path):
    log_dir = tmp_path / "car"
    code, _, err = run_cli(capsys, "simulate", "car", "--out", str(log_dir), "--seed", "3",
                           "--duration", "30", "--gps-outage", "12:18")
    assert code == 0, err
    assert (log_dir / "imu.csv").is_file() and (log_dir / "reference.csv").is_file()
    code, _, err = run_cli(capsys, "simulate", "car", "--out", str(log_dir))
    assert code == 2 and str(log_dir) in one_line_error(err)  # refuses to overwrite

    csv_path = tmp_path / "ekf.csv"
    code, _, err = run_cli(capsys, "run", str(log_dir), "--method", "ekf", "--out", str(csv_path))
    assert code == 0, err
    with open(csv_path) as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["t_s", "roll_deg", "pitch_deg", "yaw_deg", "qw", "qx", "qy", "qz",
                       "heading_true"]
    assert len(rows) - 1 == 3000  # 30 s at 100 Hz, one row per IMU sample

    js = tmp_path / "r.json"
    code, out, err = run_cli(capsys, "compare", str(log_dir), "--methods", "ekf",
                             "--json", str(js), "--plot", str(tmp_path / "plots"))
    assert code == 0, err
    rep = json.loads(js.read_text())
    m = rep["methods"]["ekf"]
    assert rep["samples"] == 3000
    # A working AHRS on a 30 s drive: roll/pitch within a few degrees.
    assert m["roll"]["mae_deg"] < 5 and m["pitch"]["mae_deg"] < 5
    assert m["runtime_s"] > 0 and m["samples_per_s"] > 0
    assert (tmp_path / "plots" / "errors.png").is_file()


def test_demo_runs_every_available_method(capsys, tmp_path, monkeypatch):
    monkeypatch.setattr(cli, "DEMO_SCENARIOS", {
        "car": {"seed": 1, "duration_s": 20.0}, "flight": {"seed": 2, "duration_s": 20.0}})
    out_dir = tmp_path / "demo"
    code, out, err = run_cli(capsys, "demo", "--out", str(out_dir))
    assert code == 0, err
    methods = [m for m in cli.DEMO_METHODS if m in estimators.available_methods()]
    assert {"ekf", "mpo", "mpo-paper"} <= set(methods)
    for scenario in ("car", "flight"):
        rep = json.loads((out_dir / scenario / "report.json").read_text())
        assert sorted(rep["methods"]) == sorted(methods)
        assert (out_dir / scenario / "plots" / "attitude.png").is_file()
    assert sum(l.startswith("ekf") for l in out.splitlines()) == 2
    code, _, err = run_cli(capsys, "-q", "demo", "--out", str(out_dir))  # re-run replaces
    assert code == 0, err


# ---- the output CSV: units in the header, heading flag, --extra columns ---------------------

def test_run_csv_units_heading_flag_and_extra_columns(capsys, tmp_path):
    from mponav.estimators.ekf import EkfAhrs
    from mponav.io import read_log, write_native
    from mponav.sim import simulate

    folder = tmp_path / "car"
    write_native(simulate("car", seed=6, duration_s=20.0), folder)
    out = tmp_path / "ekf.csv"
    code, _, err = run_cli(capsys, "run", folder, "-m", "ekf", "-o", out, "--extra", "bias,std")
    assert code == 0, err
    header = out.read_text().splitlines()[0].split(",")
    assert header[:8] == ["t_s", "roll_deg", "pitch_deg", "yaw_deg", "qw", "qx", "qy", "qz"]
    assert header[8:] == ["heading_true", "bg_x_dps", "bg_y_dps", "bg_z_dps",
                          "att_n_std_deg", "att_e_std_deg", "att_d_std_deg",
                          "bg_x_std_dps", "bg_y_std_dps", "bg_z_std_dps"]
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    # the log states its declination: the yaw is from true north
    assert (data[:, 8] == 1).all() and "heading_true = 1" in err
    est = EkfAhrs().run(read_log(folder))  # the same run, in Python
    assert data.shape[0] == len(est.t)
    np.testing.assert_allclose(data[:, 9:12], np.degrees(est.extra["gyro_bias_b"]), atol=1e-6)
    sd = np.sqrt(est.extra["P_diag"])
    np.testing.assert_allclose(data[:, 12:15], np.degrees(sd[:, :3]), rtol=1e-5)
    np.testing.assert_allclose(data[:, 15:18], np.degrees(sd[:, 3:]), rtol=1e-5)
    assert data[-1, 14] < data[0, 14]  # the heading std shrinks as the filter converges

    # without a declination, a date or a place the heading is magnetic: flag 0
    meta = json.loads((folder / "meta.json").read_text())
    for k in ("declination_rad", "date"):
        meta.pop(k, None)
    (folder / "meta.json").write_text(json.dumps(meta))
    code, _, err = run_cli(capsys, "run", folder, "-m", "ekf", "-o", out)
    assert code == 0, err
    lines = out.read_text().splitlines()
    assert lines[0].split(",")[-1] == "heading_true" and "heading_true = 0" in err
    assert (np.loadtxt(out, delimiter=",", skiprows=1)[:, 8] == 0).all()
    # --declination makes it true again; the MPO has no covariance: a note, no std columns
    code, _, err = run_cli(capsys, "run", folder, "-m", "mpo", "-o", out, "--declination", "4.5",
                           "--extra", "std")
    assert code == 0, err
    assert out.read_text().splitlines()[0].split(",")[-1] == "heading_true"
    assert "mpo has no covariance" in err
    assert (np.loadtxt(out, delimiter=",", skiprows=1)[:, 8] == 1).all()
    code, _, err = run_cli(capsys, "run", folder, "-m", "ekf", "-o", out, "--extra", "bias,sigma")
    assert code == 2 and "--extra" in one_line_error(err)
    # no magnetometer and no GPS: no absolute heading, -1 (a number: the rows stay finite)
    (folder / "mag.csv").unlink()
    (folder / "gps.csv").unlink()
    code, _, err = run_cli(capsys, "run", folder, "-m", "ekf", "-o", out)
    assert code == 0, err
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert (data[:, 8] == -1).all() and np.isfinite(data).all() and "relative to the start" in err


def test_columns_option_implies_generic_csv_on_convert(capsys, tmp_path):
    from mponav.io import read_log

    p = tmp_path / "own.csv"
    t = np.arange(300) / 100.0
    z = np.zeros(len(t))
    _csv(p, "time,wx,wy,wz,fx,fy,fz", np.column_stack([t, z, z, z + 0.1, z, z, z + 1.0]))
    m = tmp_path / "own.toml"
    m.write_text('t = "time"\nt_unit = "s"\nframe = "FLU"\n[gyr]\ncolumns = ["wx", "wy", "wz"]\n'
                 'unit = "deg/s"\n[acc]\ncolumns = ["fx", "fy", "fz"]\nunit = "g"\n')
    code, _, err = run_cli(capsys, "convert", p, tmp_path / "native", "--columns", m)
    assert code == 0, err
    log = read_log(tmp_path / "native")
    np.testing.assert_allclose(log.imu.gyr_b[:, 2], -np.radians(0.1), rtol=1e-9)
    np.testing.assert_allclose(log.imu.acc_b[:, 2], -9.80665, rtol=1e-9)


# ---- command-line wording: options, not keyword arguments --------------------------------

def test_cli_messages_name_options_not_keyword_arguments(capsys, tmp_path):
    from mponav.io import write_native
    from mponav.sim import simulate

    log = simulate("car", seed=0, duration_s=5.0)
    write_native(log, tmp_path / "log")
    # converting onto an existing log: the option to pass, not overwrite=True
    code, _, err = run_cli(capsys, "convert", tmp_path / "log", tmp_path / "log")
    assert code == 2 and "--overwrite" in one_line_error(err) and "overwrite=True" not in err
    # a folder with a GPS file but no imu.csv: what is missing, and --format
    only_gps = tmp_path / "only-gps"
    only_gps.mkdir()
    (only_gps / "gps.csv").write_text((tmp_path / "log" / "gps.csv").read_text())
    code, _, err = run_cli(capsys, "run", only_gps, "-m", "ekf", "-o", tmp_path / "o.csv")
    line = one_line_error(err)
    assert code == 2 and "no imu.csv" in line and "--format F" in line and "format=" not in line
    # a file format named for a folder
    code, _, err = run_cli(capsys, "run", tmp_path / "log", "-f", "ulog", "-m", "ekf", "-o", tmp_path / "o.csv")
    assert code == 2 and "is a folder; format 'ulog' reads one file" in one_line_error(err)
    # an empty method list: a plain reason, not argparse's "invalid _methods_list value"
    code, _, err = run_cli(capsys, "compare", tmp_path / "log", "-m", "")
    assert code == 2 and "give at least one method name" in err and "_methods_list" not in err


def test_help_lists_the_formats_and_the_methods(capsys):
    from mponav.estimators import METHODS
    from mponav.io import FORMATS

    code, out, _ = run_cli(capsys, "run", "--help")
    flat = " ".join(out.split())
    assert code == 0
    assert all(f in flat for f in FORMATS) and all(m in flat.replace("- ", "-") for m in METHODS)


def test_run_of_an_ins_that_never_aligns_is_an_error_not_rows_of_nan(capsys, tmp_path):
    """A moving car whose GPS fixes but the first are implausible (altitude 1000x, dropped by
    the reader): no fix after the alignment time, so the INS cannot align; exit 2 with the
    reason, not a file of NaN rows (run) or a misleading "no overlap" (compare)."""
    from mponav.io import write_native
    from mponav.sim import simulate

    d = tmp_path / "log"
    write_native(simulate("car", seed=0, duration_s=60.0).slice_time(30.0, 50.0), d)
    lines = (d / "gps.csv").read_text().splitlines()
    col = lines[0].split(",").index("alt")
    rows = [r.split(",") for r in lines[1:]]
    for r in rows[1:]:
        r[col] = str(float(r[col]) * 1000 + 2e5)
    (d / "gps.csv").write_text("\n".join([lines[0], *(",".join(r) for r in rows)]) + "\n")
    out = tmp_path / "est.csv"
    code, _, err = run_cli(capsys, "run", d, "-m", "ins-ekf", "-o", out)
    assert code == 2 and not out.exists()
    assert "ins-ekf gave no estimate (never aligned" in one_line_error(err) and str(d) in err
    # compare says the same, not that the estimate and the reference do not overlap
    code, _, err = run_cli(capsys, "compare", d, "--methods", "ekf,ins-ekf")
    assert code == 2
    assert "ins-ekf gave no estimate (never aligned" in one_line_error(err) and str(d) in err
