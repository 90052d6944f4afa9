"""Benchmark harness (mponav.evaluation.bench, `mponav bench`): trials, protocol, frames.

The frame-convention checks run on a real BROAD trial (skipped when the data is absent):
the reference fed back as an estimate, directly and through each peer's conversion, gives
zero error, and the quaternion a peer library would give on the raw sensor axes matches
the reader's body→NED reference.  Runs use one trial truncated to ~20 s (a copy in a
temporary folder, never in the repository).
"""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest

from mponav.errors import ConfigError, LogFormatError
from mponav.estimators import peers
from mponav.estimators.base import Estimate
from mponav.evaluation import bench
from mponav.rotation import q_multiply, q_wxyz_from_C_nb

TRIAL = "04_undisturbed_slow_rotation_with_breaks_A.mat"


def _broad_dir():
    from mponav.io.datadir import dataset_path

    try:
        return dataset_path("broad")
    except LogFormatError as exc:
        pytest.skip(f"BROAD data not available: {exc}")


@pytest.fixture(scope="module")
def broad_file():
    p = _broad_dir() / TRIAL
    if not p.is_file():
        pytest.skip(f"BROAD trial {TRIAL} not in the data directory ({p})")
    return p


@pytest.fixture(scope="module")
def short_data_dir(broad_file, tmp_path_factory):
    """A data directory holding one BROAD trial cut to the samples around the start of
    its movement phase (25 s), with the fields the reader needs."""
    import scipy.io

    f = scipy.io.loadmat(str(broad_file))
    mv = np.asarray(f["movement"]).ravel()
    k0 = max(int(np.flatnonzero(mv)[0]) - 2000, 0)
    n = int(25 * float(np.ravel(f["sampling_rate"])[0]))
    sl = slice(k0, k0 + n)
    keys = ("imu_gyr", "imu_acc", "imu_mag", "opt_quat", "movement")
    out = {k: np.asarray(f[k])[sl] for k in keys}
    out["sampling_rate"] = f["sampling_rate"]
    base = tmp_path_factory.mktemp("data")
    (base / "broad").mkdir()
    scipy.io.savemat(str(base / "broad" / TRIAL), out)
    return base


@pytest.fixture(scope="module")
def broad_log(short_data_dir):
    from mponav.io import read_log

    return read_log(short_data_dir / "broad" / TRIAL)


# ---- trial selection ---------------------------------------------------------------------

def test_parse_trials():
    assert bench.parse_trials("1,2,32") == [1, 2, 32]
    assert bench.parse_trials("5-8, 1,6") == [1, 5, 6, 7, 8]
    assert bench.parse_trials(None) is None and bench.parse_trials(" ") is None
    for bad in ("1,x", "3-1", "1-", ","):
        with pytest.raises(ConfigError, match="--trials"):
            bench.parse_trials(bad)


def test_missing_dataset_folder_is_a_clear_error(tmp_path):
    with pytest.raises(LogFormatError, match="no broad/ folder"):
        bench.bench_items("broad", tmp_path)
    with pytest.raises(LogFormatError, match="ansfl-quadrotor"):
        bench.bench_items("flight", tmp_path)
    (tmp_path / "broad").mkdir()
    with pytest.raises(LogFormatError, match="no BROAD trial files"):
        bench.bench_items("broad", tmp_path)
    with pytest.raises(ConfigError, match="unknown benchmark dataset"):
        bench.bench_items("boat", tmp_path)


@pytest.mark.realdata
def test_all_shared_broad_trials_are_found():
    base = _broad_dir().parent
    items = bench.bench_items("broad", base)
    nums = [bench.broad_trial_number(p) for _, p, _ in items]
    assert nums == sorted(nums) and len(nums) == len(set(nums)) >= 1
    picked = bench.bench_items("broad", base, [nums[-1], nums[0]])
    assert [bench.broad_trial_number(p) for _, p, _ in picked] == [nums[0], nums[-1]]
    with pytest.raises(ConfigError, match="not in"):
        bench.bench_items("broad", base, [999])


# ---- frame conventions on a real trial ---------------------------------------------------

def _as_estimate(log, q):
    return Estimate("reference", log.imu.t, q, 0.0)


@pytest.mark.realdata
def test_reference_as_estimate_gives_zero_error(broad_log):
    ref = broad_log.reference
    r = bench.evaluate("broad", _as_estimate(broad_log, ref.q_wxyz), broad_log)
    assert r["n"] > 1000
    for k in ("total_rmse_deg", "heading_rmse_deg", "inclination_rmse_deg"):
        assert r[k] < 1e-6, (k, r)


@pytest.mark.realdata
@pytest.mark.parametrize("frame", ["ENU", "NWU", "NED"])
def test_reference_through_each_peer_conversion_gives_zero_error(broad_log, frame):
    ref = broad_log.reference.q_wxyz
    q_lib = peers.q_peer_from_nb(ref, frame)
    r = bench.evaluate("broad", _as_estimate(broad_log, peers.q_nb_from_peer(q_lib, frame)),
                       broad_log)
    assert r["total_rmse_deg"] < 1e-6
    # and a wrong frame is seen: the test can fail
    other = {"ENU": "NWU", "NWU": "NED", "NED": "ENU"}[frame]
    bad = bench.evaluate("broad", _as_estimate(broad_log, peers.q_nb_from_peer(q_lib, other)),
                         broad_log)
    assert bad["total_rmse_deg"] > 30.0


@pytest.mark.realdata
def test_library_frames_agree_with_the_raw_broad_quaternion(short_data_dir, broad_log):
    """Independent of the reader's constants: ``opt_quat`` rotates raw IMU axes (z up) into
    ENU; a library fed FRD = (x, −y, −z) returns earth ← FRD = earth ← ENU ⊗ opt ⊗ IMU ← FRD."""
    import scipy.io

    f = scipy.io.loadmat(str(short_data_dir / "broad" / TRIAL))
    opt = np.asarray(f["opt_quat"], float)
    q_imu_frd = q_wxyz_from_C_nb(np.diag([1.0, -1.0, -1.0]))
    q_enu_frd = q_multiply(opt, q_imu_frd)
    nwu_from_enu = q_wxyz_from_C_nb(np.array([[0.0, 1, 0], [-1, 0, 0], [0, 0, 1]]))
    ned_from_enu = q_wxyz_from_C_nb(np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]]))
    cases = {"ENU": q_enu_frd, "NWU": q_multiply(nwu_from_enu, q_enu_frd),
             "NED": q_multiply(ned_from_enu, q_enu_frd)}
    for frame, q in cases.items():
        est = _as_estimate(broad_log, peers.q_nb_from_peer(q, frame))
        r = bench.evaluate("broad", est, broad_log)
        assert r["total_rmse_deg"] < 1e-6, frame


@pytest.mark.realdata
def test_vqf_through_the_adapter_equals_vqf_on_raw_axes_against_opt_quat(short_data_dir, broad_log):
    """The BROAD authors' way (VQF on the raw IMU axes, error against ``opt_quat`` in ENU)
    and the harness (FRD in, body→NED out, error against the reader's reference) agree."""
    if importlib.util.find_spec("vqf") is None:
        pytest.skip("peer package 'vqf' is not installed")
    import scipy.io
    from vqf import VQF

    from mponav.evaluation.metrics import broad_errors

    f = scipy.io.loadmat(str(short_data_dir / "broad" / TRIAL))
    fs = float(np.ravel(f["sampling_rate"])[0])
    raw = VQF(1.0 / fs).updateBatch(*(np.ascontiguousarray(f[k], dtype=float)
                                      for k in ("imu_gyr", "imu_acc", "imu_mag")))["quat9D"]
    e = broad_errors(raw, np.asarray(f["opt_quat"], float))["total"]
    mv = np.asarray(f["movement"]).ravel() != 0
    e = e[mv & np.isfinite(e)]
    expected = np.degrees(np.sqrt(np.mean(e**2)))
    from mponav.estimators import make_estimator

    got = bench.evaluate("broad", make_estimator("vqf").run(broad_log), broad_log)
    assert abs(got["total_rmse_deg"] - expected) < 1e-3 * expected + 1e-6


# ---- harness and CLI ---------------------------------------------------------------------

def _methods():
    peers_here = [m for m, pkg in (("vqf", "vqf"), ("madgwick", "ahrs"))
                  if importlib.util.find_spec(pkg)]
    return ["ekf", *peers_here]


@pytest.mark.realdata
def test_run_bench_on_one_short_trial(short_data_dir):
    methods = _methods()
    notes = []
    calls = []
    res = bench.run_bench("broad", data=short_data_dir, methods=methods,
                          progress=lambda d, t, label: calls.append((d, t)), on_note=notes.append)
    (trial,) = res["trials"]
    assert set(res["trials"][trial]) == set(methods) == set(res["mean"])
    for m in methods:
        r = res["trials"][trial][m]
        assert 0 <= r["inclination_rmse_deg"] <= r["total_rmse_deg"] < 20.0
        assert r["runtime_s"] > 0 and r["samples"] > 5000
        assert res["mean"][m]["total_rmse_deg"] == r["total_rmse_deg"]  # one trial
    assert calls[-1] == (len(methods), len(methods))
    assert res["params"]["ekf"] == {k: v for k, v in bench.BROAD_PARAMS["ekf"].items()}
    text = bench.format_bench(res)
    assert "mean over 1 trial(s)" in text and trial in text
    from mponav.evaluation.report import write_json

    json.loads(write_json(res, short_data_dir / "out.json").read_text())


def test_profiles_do_not_change_the_global_defaults():
    from mponav.estimators.ahrs_core import AhrsParams

    est = bench.make_bench_estimators("car", ["ekf"])["ekf"]
    assert est.params == AhrsParams().replace(**bench.CAR_PARAMS["ekf"])
    # the profile did not leak into the defaults
    assert AhrsParams().acc_lowpass_s != bench.CAR_PARAMS["ekf"]["acc_lowpass_s"]
    b = bench.make_bench_estimators("broad", ["ekf"])["ekf"]
    assert b.params == AhrsParams().replace(**bench.BROAD_PARAMS["ekf"])


@pytest.mark.realdata
def test_cli_bench(short_data_dir, tmp_path, capsys):
    from mponav.cli.main import main

    out = tmp_path / "b.json"
    rc = main(["bench", "broad", "--data", str(short_data_dir), "--methods", "ekf",
               "--json", str(out)])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "mean over 1 trial(s)" in cap.out
    assert f"data: {short_data_dir}" in cap.err
    assert "bench: 1/1 runs" in cap.err  # off a terminal: progress lines, not silence
    assert json.loads(out.read_text())["trials"]
    rc = main(["bench", "broad", "--data", str(tmp_path), "--methods", "ekf"])
    cap = capsys.readouterr()
    assert rc == 2 and cap.err.count("\n") == 1 and "no broad/ folder" in cap.err
    rc = main(["bench", "broad", "--data", str(short_data_dir), "--trials", "77"])
    cap = capsys.readouterr()
    assert rc == 2 and "not in" in cap.err and "Traceback" not in cap.err


def test_yaw_offset_removal_takes_out_a_constant():
    """A constant 7° yaw offset plus a small wobble: the offset is found and removed."""
    from mponav.log import ImuStream, ReferenceStream, SensorLog
    from mponav.rotation import q_wxyz_from_euler

    n = 2000
    t = np.arange(n) * 0.01
    e_ref = np.column_stack([np.zeros(n), np.zeros(n), np.radians(170.0) + 0.1 * np.sin(t)])
    wob = np.radians(1.0) * np.sin(2 * np.pi * 0.5 * t)  # whole periods: zero mean, symmetric
    e_est = e_ref + np.column_stack([np.zeros(n), np.zeros(n), np.radians(7.0) + wob])
    log = SensorLog(imu=ImuStream(t, np.zeros((n, 3)), np.zeros((n, 3))),
                    reference=ReferenceStream(t, q_wxyz_from_euler(e_ref), valid=np.ones(n, bool)))
    r = bench.evaluate("flight", Estimate("x", t, q_wxyz_from_euler(e_est), 0.1), log)
    y = r["yaw_offset_removed"]
    assert abs(y["offset_deg"] - 7.0) < 1e-9
    assert abs(y["rmse_deg"] - np.degrees(np.sqrt(np.mean(wob**2)))) < 0.01
    assert r["yaw"]["mae_deg"] > 6.0


@pytest.mark.realdata
def test_car_bench_runs_every_method():
    from mponav.io.datadir import dataset_path

    try:
        dataset_path("comma2k19")
    except LogFormatError as exc:
        pytest.skip(f"comma2k19 data not available: {exc}")
    res = bench.run_bench("car", methods=_methods())
    (trial,) = res["trials"]
    for r in res["trials"][trial].values():
        assert r["roll"]["n"] > 500 and np.isfinite(r["yaw"]["rmse_deg"])
    assert "yaw" in bench.format_bench(res)


def test_peers_get_the_same_sensors_as_mponav():
    """Fair peers: where the profile leaves the magnetometer out of every mponav method
    (the car), the peers run 6-D; otherwise 9-D."""
    pytest.importorskip("vqf")
    from mponav.evaluation.bench import make_bench_estimators

    car = make_bench_estimators("car", ["ekf", "mpo", "vqf"])
    assert car["vqf"].use_mag is False
    assert make_bench_estimators("car", ["ekf", "vqf"], {"ekf": {}})["vqf"].use_mag is True
    assert make_bench_estimators("broad", ["ekf", "vqf"])["vqf"].use_mag is True
