"""Readers on the real datasets (skipped with the missing path when the data is absent).

Frames and units are checked against physics and each dataset's independent reference:
gravity at rest, magnetometer heading, specific force predicted by the reference, DOT vs DJI
attitude, and the ANSFL clock offset found from the data.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from mponav.errors import LogFormatError
from mponav.io import convert, detect_format, read_log
from mponav.io.datadir import DATASETS, ENV_VAR, data_dir, dataset_path
from mponav.log import SensorLog
from mponav.rotation import (
    C_nb_from_euler,
    C_nb_from_q_wxyz,
    euler_from_q_wxyz,
    q_conjugate,
    q_multiply,
    q_wxyz_from_euler,
    wrap_pi,
)

pytestmark = pytest.mark.realdata

G = 9.81


def need(name: str, *parts: str) -> Path:
    try:
        return dataset_path(name, *parts)
    except LogFormatError as e:
        pytest.skip(f"real data absent: {e}")


def _broad_trials() -> list[Path]:
    try:
        return sorted(dataset_path("broad").glob("*.mat"))
    except LogFormatError:
        return []


def _gravity_angle_deg(acc_b: np.ndarray, q_wxyz: np.ndarray) -> np.ndarray:
    """Angle between the measured specific force and C_nbᵀ [0, 0, -g]."""
    pred = np.einsum("nji,j->ni", C_nb_from_q_wxyz(q_wxyz), [0.0, 0.0, -1.0])
    c = np.sum(acc_b * pred, axis=1) / np.linalg.norm(acc_b, axis=1)
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def _tilt_mag_heading(mag_b, euler):
    """Magnetometer heading (rad) after removing roll and pitch."""
    C = C_nb_from_euler(np.column_stack([euler[:, 0], euler[:, 1], np.zeros(len(euler))]))
    m = np.einsum("nij,nj->ni", C, mag_b)
    return np.arctan2(-m[:, 1], m[:, 0])


def _interp_rows(t, tp, a):
    return np.column_stack([np.interp(t, tp, a[:, i]) for i in range(a.shape[1])])


# ---------------------------------------------------------------------------------------------
# Data directory


def test_data_dir_explicit_env_and_missing(tmp_path, monkeypatch):
    assert data_dir(tmp_path) == tmp_path
    with pytest.raises(LogFormatError, match="given explicitly"):
        data_dir(tmp_path / "nope")
    monkeypatch.setenv(ENV_VAR, str(tmp_path))
    assert data_dir() == tmp_path
    with pytest.raises(LogFormatError, match="not found") as e:
        dataset_path("broad")
    assert e.value.path == str(tmp_path / "broad")
    monkeypatch.setenv(ENV_VAR, str(tmp_path / "missing"))
    with pytest.raises(LogFormatError, match=ENV_VAR):
        data_dir()
    with pytest.raises(LogFormatError, match="unknown dataset"):
        dataset_path("kitti")


# ---------------------------------------------------------------------------------------------
# BROAD


@pytest.mark.parametrize("path", _broad_trials() or [None], ids=lambda p: p.stem[:2] if p else "absent")
def test_broad_trial(path):
    if path is None:
        need("broad", "01_undisturbed_slow_rotation_A.mat")
    log = read_log(path)
    assert detect_format(path) == "broad"
    fs = log.meta["sampling_rate_hz"]
    assert abs(fs - 285.714) < 1e-3
    np.testing.assert_allclose(log.imu.t, np.arange(len(log.imu)) / fs, rtol=0, atol=1e-12)
    assert log.meta["heading_reference"] == "magnetic" and log.meta["position_known"] is False
    assert log.meta["licence"] == "CC BY 4.0" and "trial" in log.meta
    ref = log.reference
    assert np.isfinite(ref.q_wxyz).all(axis=1).mean() > 0.8
    assert 0.2 < ref.valid.mean() < 1.0  # the movement mask
    # |B| about 43-45 µT in the lab (the attached-magnet trials are disturbed)
    if "undisturbed" in path.stem:
        assert 40 < np.median(np.linalg.norm(log.mag.mag_b, axis=1)) < 48

    # Gravity at rest: FRD accelerometer vs the converted optical reference.
    ok = np.isfinite(ref.q_wxyz).all(axis=1)
    rest = ok & (np.linalg.norm(log.imu.gyr_b, axis=1) < 0.03) & (
        np.abs(np.linalg.norm(log.imu.acc_b, axis=1) - G) < 0.2)
    assert rest.sum() > 1000
    ang = _gravity_angle_deg(log.imu.acc_b[rest], ref.q_wxyz[rest])
    assert np.median(ang) < 1.0 and np.percentile(ang, 95) < 2.0
    # Reference heading vs a tilt-compensated magnetometer heading (north is magnetic north).
    if "undisturbed" in path.stem:
        e = euler_from_q_wxyz(ref.q_wxyz[ok])
        d = np.degrees(wrap_pi(_tilt_mag_heading(log.mag.mag_b[ok], e) - e[:, 2]))
        assert abs(np.median(d)) < 5.0
        # and the field points down (dip about 68° in Berlin): z of the NED field > 0
        C = C_nb_from_q_wxyz(ref.q_wxyz[ok])
        m_n = np.einsum("nij,nj->ni", C, log.mag.mag_b[ok])
        dip = np.degrees(np.median(np.arctan2(m_n[:, 2], np.hypot(m_n[:, 0], m_n[:, 1]))))
        assert 60 < dip < 75


def _synthetic_broad_fields(rng, n=600, fs=285.714):
    """Fields of a BROAD trial from a known motion: acc/mag consistent with opt_quat exactly."""
    from mponav.rotation import Q_NED_FROM_ENU

    t = np.arange(n) / fs
    e = np.column_stack([0.3 * np.sin(t), 0.2 * np.cos(2 * t), 1.0 + 0.5 * t])  # body FRD → NED
    q_nb = q_wxyz_from_euler(e)
    # opt_quat: sensor(z up) → ENU = q_ENU←NED ⊗ q_nb ⊗ q_FRD←sensor
    q_opt = q_multiply(q_multiply(q_conjugate(Q_NED_FROM_ENU), q_nb), np.array([0.0, 1.0, 0.0, 0.0]))
    C_opt = C_nb_from_q_wxyz(q_opt)  # sensor → ENU
    acc = np.einsum("nji,j->ni", C_opt, [0.0, 0.0, G])  # +g along up at rest
    b_enu = np.array([0.0, 19.0, -40.0])  # magnetic north, pointing down
    mag = np.einsum("nji,j->ni", C_opt, b_enu)
    q_opt[5] = np.nan
    return {
        "imu_gyr": rng.normal(0, 0.01, (n, 3)), "imu_acc": acc, "imu_mag": mag, "opt_quat": q_opt,
        "opt_pos": np.zeros((n, 3)), "movement": (np.arange(n) > 100).astype(np.uint8)[:, None],
        "sampling_rate": np.array([[fs]]),
    }, q_nb


def test_broad_synthetic_mat_and_hdf5_are_read_alike(tmp_path):
    import h5py
    import scipy.io

    fields, q_nb = _synthetic_broad_fields(np.random.default_rng(11))
    mat = tmp_path / "99_synthetic.mat"
    scipy.io.savemat(mat, fields)
    h5 = tmp_path / "99_synthetic.hdf5"
    with h5py.File(h5, "w") as f:
        for k, v in fields.items():
            f[k] = v
    a, b = read_log(mat), read_log(h5)
    assert detect_format(mat) == "broad" and detect_format(h5) == "broad"
    for x, y in ((a.imu.acc_b, b.imu.acc_b), (a.imu.gyr_b, b.imu.gyr_b), (a.mag.mag_b, b.mag.mag_b),
                 (a.reference.q_wxyz, b.reference.q_wxyz), (a.reference.valid, b.reference.valid)):
        np.testing.assert_array_equal(x, y)
    ref = a.reference
    ok = np.isfinite(ref.q_wxyz).all(axis=1)
    assert not ok[5] and ok.sum() == len(ok) - 1  # NaN reference sample kept as NaN
    # The converted reference is the body(FRD)→NED attitude the data was made from.
    d = q_multiply(ref.q_wxyz[ok], q_conjugate(q_nb[ok]))
    np.testing.assert_allclose(np.abs(d[:, 0]), 1.0, rtol=0, atol=1e-12)
    # ... and FRD specific force at rest is C_nbᵀ [0, 0, -g]; the NED field is [19, 0, 40].
    C = C_nb_from_q_wxyz(q_nb)
    np.testing.assert_allclose(a.imu.acc_b, np.einsum("nji,j->ni", C, [0, 0, -G]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", C, a.mag.mag_b), np.tile([19.0, 0.0, 40.0], (len(C), 1)),
                               rtol=0, atol=1e-11)
    np.testing.assert_array_equal(ref.valid, np.arange(len(ok)) > 100)


def test_broad_hdf5_missing_field(tmp_path):
    import h5py

    fields, _ = _synthetic_broad_fields(np.random.default_rng(12), n=50)
    h5 = tmp_path / "x.hdf5"
    with h5py.File(h5, "w") as f:
        for k, v in fields.items():
            if k != "movement":
                f[k] = v
    with pytest.raises(LogFormatError, match="missing field 'movement'") as e:
        read_log(h5, format="broad")
    assert e.value.path == str(h5)


def test_broad_truncated_mat(tmp_path):
    src = need("broad", "01_undisturbed_slow_rotation_A.mat")
    data = src.read_bytes()
    for n in (len(data) // 2, 100, 0):
        p = tmp_path / f"cut_{n}.mat"
        p.write_bytes(data[:n])
        with pytest.raises(LogFormatError) as e:
            read_log(p, format="broad")
        assert e.value.path == str(p)


def test_broad_convert_to_native_round_trip(tmp_path):
    src = need("broad", "10_undisturbed_slow_translation_A.mat")
    a = read_log(src)
    out = convert(src, tmp_path / "native")
    b = read_log(out)
    np.testing.assert_array_equal(a.imu.gyr_b, b.imu.gyr_b)
    np.testing.assert_array_equal(a.mag.mag_b, b.mag.mag_b)
    np.testing.assert_array_equal(a.reference.q_wxyz, b.reference.q_wxyz)
    np.testing.assert_array_equal(a.reference.valid, b.reference.valid)
    assert b.meta["heading_reference"] == "magnetic" and b.meta["source"] == "broad"


# ---------------------------------------------------------------------------------------------
# ANSFL quadrotor


README_OFFSET_S = 180.492


def _dot_start_us(path: Path) -> float:
    with open(path) as fh:
        fh.readline()
        return float(fh.readline().split(",")[0])


@pytest.fixture(scope="module")
def ansfl_dot1() -> SensorLog:
    return read_log(need("ansfl"), format="ansfl", dot=1)


def test_ansfl_clock_offset_found_from_the_data(ansfl_dot1):
    """The default offset comes from sensor data only (the DOT accelerometer against the
    differentiated AirData velocity).  The README's 180.492 s and the reference-based
    methods ("rate", "attitude", opt-in) align with the DJI *attitude*, which lags DJI's
    own velocity by about 0.1 s; the difference must be that lag."""
    meta = ansfl_dot1.meta
    assert meta["clock_offset_correlation"] > 0.85
    att = read_log(need("ansfl"), format="ansfl", dot=1, offset_signal="attitude")
    assert abs(att.meta["clock_offset_s"] - README_OFFSET_S) < 0.05
    lag = meta["reference_latency_s"]
    assert 0.05 < lag < 0.15
    assert abs(att.meta["clock_offset_s"] - meta["clock_offset_s"] - lag) < 0.03


def test_estimate_clock_offset_recovers_a_known_shift():
    from mponav.io.ansfl import estimate_clock_offset

    rng = np.random.default_rng(21)
    # A smooth random two-channel signal (sum of sines, 0.05-2 Hz) sampled by two clocks.
    f = rng.uniform(0.05, 2.0, (2, 12))
    ph = rng.uniform(0, 2 * np.pi, (2, 12))
    amp = rng.uniform(0.1, 1.0, (2, 12))

    def sig(t):
        return np.column_stack([(amp[c] * np.sin(2 * np.pi * f[c] * t[:, None] + ph[c])).sum(1) for c in range(2)])

    true_tau = 123.4567
    t_imu = np.arange(0, 60, 1 / 120.0)
    t_ref = np.arange(0, 300, 0.1) + 0.03
    x = sig(t_imu + true_tau) + rng.normal(0, 0.05, (len(t_imu), 2))
    y = sig(t_ref)
    tau, r = estimate_clock_offset(t_imu, x, t_ref, y)
    assert abs(tau - true_tau) < 2e-3 and r > 0.95
    # a restricted search range that excludes the truth finds a worse peak at its edge
    tau2, r2 = estimate_clock_offset(t_imu, x, t_ref, y, search_s=(150.0, 200.0))
    assert 150.0 <= tau2 <= 200.0 and r2 < r


def test_ansfl_device_clock(ansfl_dot1):
    log = read_log(need("ansfl"), format="ansfl", dot=1, clock="device")
    # SampleTimeFine steps 8333 µs, i/120 steps 8333.33 µs: 7.6 ms apart at the end of the session.
    assert abs(log.meta["clock_offset_s"] - ansfl_dot1.meta["clock_offset_s"]) < 0.01
    assert abs((log.imu.t[-1] - log.imu.t[0]) - (ansfl_dot1.imu.t[-1] - ansfl_dot1.imu.t[0]) + 0.0076) < 0.001


def test_ansfl_offsets_of_all_dots_agree_with_their_synchronised_clocks(ansfl_dot1):
    # The four DOTs were synchronised: their SampleTimeFine clocks start at different instants,
    # so each DOT's offset, found independently, must differ from DOT1's by the start difference.
    folder = need("ansfl")
    f1 = next(folder.glob("Xsens DOT1_*.csv"))
    for dot in (2, 4, 7):
        f = next(folder.glob(f"Xsens DOT{dot}_*.csv"), None)
        if f is None:
            pytest.skip(f"real data absent: {folder}/Xsens DOT{dot}_*.csv")
        log = read_log(f, format="ansfl")
        assert log.meta["dot"] == dot
        expect = ansfl_dot1.meta["clock_offset_s"] + (_dot_start_us(f) - _dot_start_us(f1)) * 1e-6
        assert abs(log.meta["clock_offset_s"] - expect) < 0.01, dot


def test_ansfl_frames_against_dji(ansfl_dot1):
    log = ansfl_dot1
    assert log.meta["units"]["mag"] == "a.u." and log.mag.unit == "a.u."
    assert log.meta["heading_reference"] == "true" and log.meta["position_known"] is True
    assert "MSL" in log.meta["gps_altitude_reference"]
    ref = log.reference
    # Accelerometer: FRD, thrust up → z reads about -g on average over the flight.
    assert -10.5 < np.mean(log.imu.acc_b[:, 2]) < -9.0
    # Body rates: FRD gyro (0.1 s means) vs rates from consecutive DJI attitudes, axis by axis.
    q = ref.q_wxyz
    dq = q_multiply(q_conjugate(q[:-1]), q[1:])
    from mponav.rotation import rotvec_from_q

    w_ref = rotvec_from_q(dq) / np.diff(ref.t)[:, None]
    tm = 0.5 * (ref.t[1:] + ref.t[:-1])
    k = (tm > log.imu.t[0] + 1) & (tm < log.imu.t[-1] - 1)
    G_int = np.vstack([np.zeros((1, 3)), np.cumsum(0.5 * (log.imu.gyr_b[1:] + log.imu.gyr_b[:-1])
                                                   * np.diff(log.imu.t)[:, None], axis=0)])
    A = _interp_rows(ref.t, log.imu.t, G_int)
    w_imu = np.diff(A, axis=0) / np.diff(ref.t)[:, None]
    for axis in (0, 1):  # roll and pitch rates (yaw rate is tiny in this straight-line session)
        r = np.corrcoef(w_imu[k, axis], w_ref[k, axis])[0, 1]
        assert r > 0.9, (axis, r)
    # Velocity: xSpeed/ySpeed = north/east, agree with differentiated positions.
    g = read_log(need("ansfl"), format="ansfl", dot=1, gps_rate_hz=None, clock_offset=log.meta["clock_offset_s"]).gps
    assert np.median(np.diff(g.t)) == pytest.approx(0.1, abs=1e-6)
    R = 6378137.0
    vn = np.gradient(g.lat, g.t) * R
    ve = np.gradient(g.lon, g.t) * R * np.cos(g.lat)
    assert np.corrcoef(vn, g.v_n[:, 0])[0, 1] > 0.99 and np.corrcoef(ve, g.v_n[:, 1])[0, 1] > 0.99
    assert np.sqrt(np.mean((vn - g.v_n[:, 0]) ** 2)) < 0.3


def test_ansfl_dot_euler_conversion(ansfl_dot1):
    """DOT1 Euler (ENU) → roll = X, pitch = -Y, NED heading = 90° - Z matches DJI (declination aside)."""
    from mponav.io.ansfl import read_dot_csv

    folder = need("ansfl")
    cols = read_dot_csv(next(folder.glob("Xsens DOT1_*.csv")))
    t = np.arange(len(cols["Euler_X"])) / 120.0 + ansfl_dot1.meta["clock_offset_s"]
    ref = ansfl_dot1.reference
    e_ref = np.degrees(ref.euler())
    roll = np.interp(ref.t, t, cols["Euler_X"])
    pitch = np.interp(ref.t, t, -cols["Euler_Y"])
    heading = np.interp(ref.t, t, 90.0 - cols["Euler_Z"])
    assert np.corrcoef(roll, e_ref[:, 0])[0, 1] > 0.95
    assert np.corrcoef(pitch, e_ref[:, 1])[0, 1] > 0.95
    assert np.sqrt(np.mean((pitch - e_ref[:, 1]) ** 2)) < 2.0
    dh = np.degrees(wrap_pi(np.radians(heading - e_ref[:, 2])))
    dec = ansfl_dot1.meta["magnetic_declination_deg"]
    assert 4.0 < dec < 6.0  # Haifa, July 2022
    # Magnetic − true heading ≈ −declination, up to a mounting offset of about a degree.
    assert abs(np.mean(dh) + dec) < 2.0 and np.std(dh) < 2.0


def test_ansfl_gps_decimated_to_1hz_and_cut_to_imu_span(ansfl_dot1):
    g = ansfl_dot1.gps
    assert np.allclose(np.diff(g.t), 1.0, atol=0.11)
    assert g.t[0] >= ansfl_dot1.imu.t[0] and g.t[-1] <= ansfl_dot1.imu.t[-1]
    assert "1 s" in ansfl_dot1.meta["gps_decimation"]
    np.testing.assert_allclose(np.degrees(np.median(g.lat)), 32.8256, atol=0.01)


def test_ansfl_dot4_has_no_magnetometer():
    log = read_log(need("ansfl"), format="ansfl", dot=4)
    assert log.mag is None and any("no magnetometer" in n for n in log.meta["notes"])


def test_ansfl_truncated_files(tmp_path):
    folder = need("ansfl")
    air = next(folder.glob("*Airdata*.csv"))
    dot1 = next(folder.glob("Xsens DOT1_*.csv"))
    text = air.read_text()
    (tmp_path / air.name).write_text(text[: len(text) // 2])  # cut mid-line
    shutil.copy(dot1, tmp_path / dot1.name)
    with pytest.raises(LogFormatError, match="fields but the header") as e:
        read_log(tmp_path, format="ansfl")
    assert e.value.path == str(tmp_path / air.name)
    (tmp_path / air.name).write_text(text)
    d = dot1.read_text()
    (tmp_path / dot1.name).write_text(d[: len(d) // 2 + 7])
    with pytest.raises(LogFormatError, match="truncated") as e:
        read_log(tmp_path, format="ansfl")
    assert e.value.path == str(tmp_path / dot1.name)
    (tmp_path / dot1.name).unlink()
    with pytest.raises(LogFormatError, match="no DOT1 file"):
        read_log(tmp_path, format="ansfl")


# ---------------------------------------------------------------------------------------------
# comma2k19


def _normal_gravity(lat):
    s2 = np.sin(lat) ** 2
    return 9.7803253359 * (1 + 0.00193185265241 * s2) / np.sqrt(1 - 0.00669437999013 * s2)


def test_comma2k19_reference_predicts_specific_force():
    seg = need("comma2k19")
    log = read_log(seg)
    assert detect_format(seg) == "comma2k19"
    ref = log.reference
    assert ref.has_position and log.meta["heading_reference"] == "true"
    # f_b = C_nbᵀ (a_n − g_n): the reference's attitude, velocity and position together.
    a_n = np.gradient(ref.v_n, ref.t, axis=0)
    g_n = np.column_stack([np.zeros(len(ref.t)), np.zeros(len(ref.t)), _normal_gravity(ref.lat)])
    f_pred = np.einsum("nji,nj->ni", C_nb_from_q_wxyz(ref.q_wxyz), a_n - g_n)
    k = (ref.t > log.imu.t[0]) & (ref.t < log.imu.t[-1])
    f_meas = _interp_rows(ref.t[k], log.imu.t, log.imu.acc_b)
    diff = f_meas.mean(axis=0) - f_pred[k].mean(axis=0)
    assert np.linalg.norm(diff) < 0.3, diff
    # Direction sample by sample (0.2 s smoothing of the measurement): mostly within a few degrees.
    from scipy.ndimage import uniform_filter1d

    fs = uniform_filter1d(f_meas, 4, axis=0)
    c = np.sum(fs * f_pred[k], 1) / np.linalg.norm(fs, axis=1) / np.linalg.norm(f_pred[k], axis=1)
    assert np.median(np.degrees(np.arccos(np.clip(c, -1, 1)))) < 2.0


def test_comma2k19_gps():
    log = read_log(need("comma2k19"))
    g, ref = log.gps, log.reference
    assert np.allclose(np.diff(g.t), 1.0, atol=0.2) and "1 s" in log.meta["gps_decimation"]
    # Driving north: GPS course ≈ reference yaw; velocities agree with the reference.
    yaw = np.interp(g.t, ref.t, np.unwrap(ref.euler()[:, 2]))
    assert np.degrees(np.max(np.abs(wrap_pi(g.extra["course"] - yaw)))) < 5.0
    v_ref = _interp_rows(g.t, ref.t, ref.v_n)
    err = np.sqrt(np.mean((g.v_n - v_ref) ** 2, axis=0))
    assert err[0] < 0.3 and err[1] < 0.3 and err[2] < 0.3, err
    lat_ref = np.interp(g.t, ref.t, ref.lat)
    assert np.max(np.abs(g.lat - lat_ref)) * 6.37e6 < 5.0  # metres
    assert abs(np.median(g.alt - np.interp(g.t, ref.t, ref.alt))) < 3.0  # ellipsoidal height


def test_comma2k19_gyro_options_and_magnetometer():
    seg = need("comma2k19")
    a = read_log(seg)
    b = read_log(seg, gyro="uncalibrated")
    assert a.meta["gyro_source"] == "gyro" and b.meta["gyro_source"] == "gyro_uncalibrated"
    bias = np.load(seg / "processed_log/IMU/gyro_bias/value")
    np.testing.assert_allclose(b.imu.gyr_b - a.imu.gyr_b, bias, rtol=0, atol=1e-6)
    assert 20 < np.median(np.linalg.norm(a.mag.mag_b, axis=1)) < 80 and a.mag.unit == "uT"


def _copy_segment(seg: Path, dst: Path) -> Path:
    for rel in ("processed_log/IMU", "processed_log/GNSS/live_gnss_ublox", "global_pose"):
        shutil.copytree(seg / rel, dst / rel)
    return dst


def test_comma2k19_unsorted_and_duplicate_imu_samples(tmp_path):
    seg = need("comma2k19")
    ref_log = read_log(seg)
    dst = _copy_segment(seg, tmp_path / "seg")
    for name in ("accelerometer", "gyro"):
        d = dst / "processed_log/IMU" / name
        t, v = np.load(d / "t"), np.load(d / "value")
        idx = np.r_[np.arange(100), 101, 100, np.arange(102, len(t)), 200]  # a swap and a repeat
        for f, a in (("t", t[idx]), ("value", v[idx])):
            with open(d / f, "wb") as fh:
                np.save(fh, a)
    log = read_log(dst, format="comma2k19")
    assert log.meta["timestamp_repairs"]["imu"] == {"reordered": 2, "duplicates_dropped": 1}
    assert log.meta["skipped_samples"]["imu"] == 1
    np.testing.assert_array_equal(log.imu.t, ref_log.imu.t)
    np.testing.assert_array_equal(log.imu.acc_b, ref_log.imu.acc_b)
    np.testing.assert_array_equal(log.imu.gyr_b, ref_log.imu.gyr_b)


def test_comma2k19_missing_and_truncated_files(tmp_path):
    seg = need("comma2k19")
    dst = _copy_segment(seg, tmp_path / "seg")
    (dst / "global_pose/frame_orientations").unlink()
    with pytest.raises(LogFormatError, match="missing") as e:
        read_log(dst, format="comma2k19")
    assert e.value.path == str(dst / "global_pose/frame_orientations")
    shutil.copy(seg / "global_pose/frame_orientations", dst / "global_pose/frame_orientations")
    f = dst / "processed_log/IMU/accelerometer/value"
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 2])
    with pytest.raises(LogFormatError, match="cannot read") as e:
        read_log(dst, format="comma2k19")
    assert e.value.path == str(f)
    shutil.rmtree(dst / "processed_log/IMU/accelerometer")
    with pytest.raises(LogFormatError, match="missing") as e:
        read_log(dst, format="comma2k19")
    assert e.value.path == str(dst / "processed_log/IMU/accelerometer")


# ---------------------------------------------------------------------------------------------
# PX4 ULog


def test_ulog_sample():
    p = need("px4-ulog")
    log = read_log(p)
    assert detect_format(p) == "ulog" and log.gps is None and log.meta["position_known"] is False
    assert log.meta["licence"] == DATASETS["px4-ulog"]["licence"]
    assert 240 < log.imu_rate_hz < 255 and 60 < log.duration < 75
    assert 40 < np.median(np.linalg.norm(log.mag.mag_b, axis=1)) < 55  # gauss × 100 = µT
    assert np.all(np.diff(log.mag.t) > 0) and 50 < len(log.mag) / log.duration < 150
    ref = log.reference
    q = _interp_rows(log.imu.t, ref.t, ref.q_wxyz)
    ang = _gravity_angle_deg(log.imu.acc_b, q)
    assert np.median(ang) < 1.0  # PX4 q is FRD→NED [w, x, y, z]: used as is
    e = ref.euler()
    m = _interp_rows(ref.t, log.mag.t, log.mag.mag_b)
    d = np.degrees(wrap_pi(_tilt_mag_heading(m, e) - e[:, 2]))
    assert abs(np.median(d)) < 5.0


def test_ulog_truncated_and_not_ulog(tmp_path):
    src = need("px4-ulog")
    p = tmp_path / "cut.ulg"
    p.write_bytes(src.read_bytes()[:100])
    with pytest.raises(LogFormatError, match="no IMU topic") as e:
        read_log(p, format="ulog")
    assert e.value.path == str(p)
    q = tmp_path / "bad.ulg"
    q.write_bytes(b"not a ulog at all")
    with pytest.raises(LogFormatError, match="not a ULog") as e:
        read_log(q, format="ulog")
    assert e.value.path == str(q)
    # Half a log (logging stopped abruptly) is still a valid, shorter log.
    h = tmp_path / "half.ulg"
    data = src.read_bytes()
    h.write_bytes(data[: len(data) // 2])
    assert 0 < read_log(h).duration < read_log(src).duration


def test_ulog_topics_with_gps_and_separate_sensors():
    from mponav.io.ulog import log_from_topics

    n = 2000
    ts = (10_000_000 + np.arange(n) * 4000).astype(np.uint64)  # 250 Hz, µs
    sg = {"timestamp": ts, "x": np.full(n, 0.01), "y": np.zeros(n), "z": np.zeros(n)}
    sa = {"timestamp": ts + 1000, "x": np.zeros(n), "y": np.zeros(n), "z": np.full(n, -9.8)}
    tg = (10_000_000 + np.arange(0, 8_000_000, 100_000)).astype(np.uint64)  # 10 Hz for 8 s
    m = len(tg)
    gps = {"timestamp": tg, "lat": np.full(m, 473977418), "lon": np.full(m, 85455939),
           "alt": np.full(m, 488000), "alt_ellipsoid": np.full(m, 535000),
           "vel_n_m_s": np.full(m, 1.5), "vel_e_m_s": np.full(m, -0.5), "vel_d_m_s": np.zeros(m),
           "vel_ned_valid": np.ones(m, bool), "fix_type": np.r_[np.zeros(5), np.full(m - 5, 3)]}
    sm = {"timestamp": ts[::10], "x": np.full(n // 10, 0.2), "y": np.zeros(n // 10), "z": np.full(n // 10, 0.4)}
    log = log_from_topics({"sensor_gyro": sg, "sensor_accel": sa, "vehicle_gps_position": gps, "sensor_mag": sm})
    # The first gyro sample precedes every accelerometer sample: no value, dropped and counted.
    assert len(log.imu) == n - 1 and log.meta["skipped_samples"]["imu"] == 1
    np.testing.assert_allclose(log.imu.t, ts[1:] * 1e-6, rtol=1e-15)
    np.testing.assert_allclose(log.imu.acc_b[:, 2], -9.8, rtol=1e-15)
    np.testing.assert_allclose(np.diff(log.gps.t), 1.0, atol=1e-9)  # decimated to 1 Hz
    assert log.gps.t[0] >= 10.5  # samples without a 3-D fix dropped
    np.testing.assert_allclose(np.degrees(log.gps.lat), 47.3977418, rtol=1e-14)
    np.testing.assert_allclose(log.gps.alt, 535.0)  # the ellipsoidal altitude, mm → m
    np.testing.assert_allclose(log.gps.v_n, np.tile([1.5, -0.5, 0.0], (len(log.gps), 1)))
    np.testing.assert_allclose(log.mag.mag_b[0], [20.0, 0.0, 40.0])
    assert log.meta["position_known"] is True and log.meta["gps_altitude_reference"] == "ellipsoid"


# ---------------------------------------------------------------------------------------------
# x-io CSV


def test_xio_csv():
    p = need("xio-fusion")
    log = read_log(p)
    assert detect_format(p) == "xio-csv"
    assert 99 < log.imu_rate_hz < 101
    # At rest and level at the start: FRD specific force [0, 0, -g] (the file reads +1 g on z).
    a0 = log.imu.acc_b[:200].mean(axis=0)
    assert abs(a0[2] + G) < 0.3 and np.hypot(a0[0], a0[1]) < 0.5
    # Magnetic field points down (z > 0 in FRD) with a dip of 60-75° (Bristol, UK, about 66°).
    m0 = log.mag.mag_b[:20].mean(axis=0)
    assert 60 < np.degrees(np.arctan2(m0[2], np.hypot(m0[0], m0[1]))) < 75
    assert 40 < np.linalg.norm(m0) < 50
    # deg/s → rad/s: the file's peak of 365 °/s
    assert abs(np.abs(log.imu.gyr_b).max() - np.radians(365.3081)) < 1e-6
    # magnetometer is sample-and-hold: about 20 Hz of new readings
    assert 15 < len(log.mag) / log.duration < 25 and log.meta["mag_held_rows_dropped"] > 0
    assert len(read_log(p, mag_dedupe=False).mag) == len(log.imu)


def test_xio_csv_truncated(tmp_path):
    src = need("xio-fusion")
    text = src.read_text()
    p = tmp_path / "sensor_data.csv"
    p.write_text(text[: len(text) // 2])
    with pytest.raises(LogFormatError, match="truncated") as e:
        read_log(p)
    assert e.value.path == str(p)
    p.write_text(text.splitlines()[0] + "\n")
    with pytest.raises(LogFormatError, match="header only"):
        read_log(p)
