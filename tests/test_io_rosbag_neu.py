"""The Husky ROS 1 bag and NEU car-circles CSV readers on the real files.

Frames are checked against physics and independent signals: gravity in FRD, the FRD gyro z
against the Husky's wheel odometry (z up, so the sign flips), the NEU lateral acceleration
against GPS speed × yaw rate, and the gravity each reference predicts against the
accelerometer.  Skipped with the reason when a file or the rosbags package is absent.
"""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest

from mponav.cli import main as cli
from mponav.errors import LogFormatError
from mponav.io import detect_format, read_log
from mponav.io.datadir import dataset_path
from mponav.rotation import C_nb_from_q_wxyz

pytestmark = pytest.mark.realdata  # all but the last test need the real files

G = 9.80665
ODOM = "/husky_velocity_controller/odom"


def need(name: str):
    try:
        return dataset_path(name)
    except LogFormatError as e:
        pytest.skip(f"real data absent: {e}")


def need_rosbags():
    if importlib.util.find_spec("rosbags") is None:
        pytest.skip('the rosbags package is not installed (pip install -e ".[ros]")')


@pytest.fixture(scope="module")
def husky_path():
    need_rosbags()
    return need("husky-ros-bag")


@pytest.fixture(scope="module")
def husky(husky_path):
    return read_log(husky_path, odom_topic=ODOM)


@pytest.fixture(scope="module")
def neu_path():
    return need("neu-car-circles")


@pytest.fixture(scope="module")
def neu(neu_path):
    return read_log(neu_path)


def _rate(t):
    return (len(t) - 1) / (t[-1] - t[0])


def _predicted_gravity(q_wxyz):
    """Specific force at rest predicted by a body→NED attitude: C_nbᵀ [0, 0, -g]."""
    return np.einsum("nji,j->ni", C_nb_from_q_wxyz(q_wxyz), [0.0, 0.0, -G])


def _angle_deg(a, b):
    c = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def _smooth(x, n):
    return np.convolve(x, np.ones(n) / n, mode="same")


# ---------------------------------------------------------------------------------- Husky


def test_husky_reads_streams_rates_and_meta(husky):
    assert husky.meta["format"] == "rosbag"
    assert husky.mag is None and husky.gps is not None and husky.reference is not None
    assert abs(husky.imu_rate_hz - 30.0) < 0.3
    assert abs(_rate(husky.gps.t) - 2.5) < 0.05
    assert 390 < husky.duration < 400
    m = husky.meta
    assert m["vehicle"] == "rover" and m["date"] == "2015-05-21"
    assert m["reference_heading_valid"] is False and "heading" in m["reference_kind"]
    assert any("GPS velocity derived from position differences" in n for n in m["notes"])
    assert m["licence"] == "BSD-3-Clause" and "robot_localization" in m["credit"]
    # lat/lon in rad, at Cambridge MA
    assert np.degrees(husky.gps.lat).mean() == pytest.approx(42.376, abs=0.01)
    assert np.degrees(husky.gps.lon).mean() == pytest.approx(-71.147, abs=0.01)
    assert set(np.unique(husky.gps.extra["status"])) == {1.0}


def test_husky_gravity_in_frd(husky):
    mean = husky.imu.acc_b.mean(axis=0)
    assert abs(mean[0]) < 0.5 and abs(mean[1]) < 0.5
    assert mean[2] == pytest.approx(-9.8, abs=0.3)


def test_husky_gyro_z_against_odometry_is_negative(husky, husky_path):
    # Odometry twist.angular.z is about z up (counter-clockwise positive); FRD z points down,
    # so the FRD yaw rate is the negative of it: r ≈ -0.86, gain ≈ -1 (README: +y_imu, r 0.86).
    from mponav.io.rosbag import read_rosbag_odometry

    t_od, v_od, w_od = read_rosbag_odometry(husky_path, ODOM)
    inside = (t_od > husky.imu.t[0]) & (t_od < husky.imu.t[-1])
    g = np.interp(t_od[inside], husky.imu.t, husky.imu.gyr_b[:, 2])
    w = w_od[inside]
    r = np.corrcoef(g, w)[0, 1]
    gain = np.polyfit(w, g, 1)[0]
    assert r < -0.75, r
    assert -1.2 < gain < -0.8, gain
    # the reader's own check, stored in meta, agrees
    chk = husky.meta["odometry_check"]
    assert chk["r_gyro_z_frd_vs_odom_yaw_rate"] == pytest.approx(r, abs=0.02)
    # roll/pitch rates do not follow the yaw rate (the axes are not swapped)
    for k in (0, 1):
        gk = np.interp(t_od[inside], husky.imu.t, husky.imu.gyr_b[:, k])
        assert abs(np.corrcoef(gk, w)[0, 1]) < 0.3


def test_husky_forward_axis_against_odometry_acceleration(husky, husky_path):
    # Longitudinal acceleration (odometry speed derivative) appears on FRD +x.
    from mponav.io.rosbag import read_rosbag_odometry

    t_od, v_od, _ = read_rosbag_odometry(husky_path, ODOM)
    dv = np.gradient(_smooth(v_od, 10), t_od)
    ax = np.interp(t_od, husky.imu.t, _smooth(husky.imu.acc_b[:, 0], 30))
    k = slice(20, -20)
    assert np.corrcoef(ax[k], dv[k])[0, 1] > 0.3


def test_husky_derived_gps_speed(husky, husky_path):
    from mponav.io.rosbag import read_rosbag_odometry

    sp = np.hypot(husky.gps.v_n[:, 0], husky.gps.v_n[:, 1])
    assert np.isfinite(sp).all()
    assert np.median(sp) <= 1.2 and np.percentile(sp, 90) <= 1.4  # a ≤ 1 m/s rover, noisy fixes
    t_od, v_od, _ = read_rosbag_odometry(husky_path, ODOM)
    v = np.interp(husky.gps.t, t_od, v_od)
    assert np.sqrt(np.mean((sp - v) ** 2)) < 0.3
    assert np.corrcoef(sp, v)[0, 1] > 0.4


def test_husky_reference_predicts_gravity(husky):
    ref = husky.reference
    assert np.allclose(ref.t, husky.imu.t)
    pred = _predicted_gravity(ref.q_wxyz)
    err = np.linalg.norm(pred - husky.imu.acc_b, axis=1)
    assert np.mean(err) < 1.0
    assert _angle_deg(pred.mean(axis=0), husky.imu.acc_b.mean(axis=0)) < 2.0
    assert np.degrees(np.abs(ref.euler()[:, :2])).max() < 10.0  # flat ground


def test_husky_mounting_option_changes_frame(husky_path):
    log = read_log(husky_path, mounting="FRD", fix_topic=None)  # the raw imu_link axes
    assert log.gps is None
    assert log.imu.acc_b.mean(axis=0)[1] == pytest.approx(9.8, abs=0.3)  # +y up at rest


# ------------------------------------------------------------------------------------ NEU


def test_neu_reads_streams_rates_and_meta(neu):
    assert neu.meta["format"] == "neu-csv"
    assert neu.mag is not None and neu.gps is not None and neu.reference is not None
    assert len(neu.imu) == 3987 and len(neu.gps) == 98
    assert abs(neu.imu_rate_hz - 40.0) < 0.5
    assert abs(_rate(neu.gps.t) - 1.0) < 0.02
    m = neu.meta
    assert m["vehicle"] == "car" and m["date"] == "2024-10-21"
    assert m["reference_heading_valid"] is False
    assert any("magnetometer is raw" in n for n in m["notes"])
    assert any("GPS velocity derived from position differences" in n for n in m["notes"])
    assert m["licence"] == "MIT" and "Shardul" in m["credit"]
    # tesla → µT: a (disturbed) Earth field of tens of µT
    assert 20 < np.median(np.linalg.norm(neu.mag.mag_b, axis=1)) < 70
    assert np.degrees(neu.gps.lat).mean() == pytest.approx(42.337, abs=0.01)


def test_neu_gravity_at_rest_in_frd(neu):
    rest = neu.imu.t < neu.imu.t[0] + 5.0  # parked for the first ~7 s
    mean = neu.imu.acc_b[rest].mean(axis=0)
    assert abs(mean[0]) < 0.5 and abs(mean[1]) < 0.5
    assert mean[2] == pytest.approx(-10.2, abs=0.4)  # VN-100 reads ~3.8 % high
    assert np.abs(neu.imu.gyr_b[rest]).mean() < 0.01


def test_neu_lateral_acceleration_is_speed_times_yaw_rate(neu):
    # FRD: a turn to the right (r > 0 about z down) pulls to the right (+y): f_y = v·r.
    t = neu.imu.t
    sp = np.hypot(neu.gps.v_n[:, 0], neu.gps.v_n[:, 1])
    v = np.interp(t, neu.gps.t, sp)
    ay, r = _smooth(neu.imu.acc_b[:, 1], 40), _smooth(neu.imu.gyr_b[:, 2], 40)
    m = (v > 1.0) & (t > t[0] + 2) & (t < t[-1] - 2)
    x, y = v[m] * r[m], ay[m]
    slope = np.dot(x, y) / np.dot(x, x)
    assert 0.85 < slope < 1.2, slope
    assert np.corrcoef(x, y)[0, 1] > 0.85


def test_neu_derived_gps_speed_and_utm_agree(neu, neu_path):
    sp = np.hypot(neu.gps.v_n[:, 0], neu.gps.v_n[:, 1])
    assert np.isfinite(neu.gps.v_n).all()
    assert sp.max() <= 6.0 and sp[:5].max() < 0.2  # parked at the start
    # Cross-check against the UTM columns (grid north is ~1.4° off true north here).
    import csv

    with open(neu_path) as fh:
        rows = [r for r in csv.DictReader(fh) if r["timestamp_sec_gps"]]
    E = np.array([float(r["utm_easting"]) for r in rows])
    N = np.array([float(r["utm_northing"]) for r in rows])
    vE, vN = np.gradient(E, neu.gps.t), np.gradient(N, neu.gps.t)
    moving = sp > 2.0
    assert np.allclose(np.hypot(vE, vN)[moving], sp[moving], rtol=0.01)
    dcourse = np.degrees(np.angle(np.exp(1j * (np.arctan2(vE, vN) - np.arctan2(neu.gps.v_n[:, 1], neu.gps.v_n[:, 0])))))
    # Grid convergence γ = Δλ·sin φ (Δλ from zone 19's central meridian, -69°) is -1.41°:
    # grid north lies west of true north, so a UTM course is the true course - γ.
    lat, lon = np.degrees(neu.gps.lat.mean()), np.degrees(neu.gps.lon.mean())
    gamma = np.degrees(np.arctan(np.tan(np.radians(lon + 69.0)) * np.sin(np.radians(lat))))
    assert abs(np.median(dcourse[moving]) - (-gamma)) < 0.1


def test_neu_reference_predicts_gravity(neu):
    pred = _predicted_gravity(neu.reference.q_wxyz)
    rest = neu.imu.t < neu.imu.t[0] + 5.0
    assert _angle_deg(pred[rest].mean(axis=0), neu.imu.acc_b[rest].mean(axis=0)) < 2.0
    # Over the drive, once the kinematic (centripetal) acceleration v·r on y is removed.
    t = neu.imu.t
    v = np.interp(t, neu.gps.t, np.hypot(neu.gps.v_n[:, 0], neu.gps.v_n[:, 1]))
    f = neu.imu.acc_b.copy()
    f[:, 1] -= v * neu.imu.gyr_b[:, 2]
    assert _angle_deg(pred.mean(axis=0), f.mean(axis=0)) < 2.0


def test_neu_truncated_copy(neu_path, tmp_path):
    data = neu_path.read_bytes()
    # Cut in the middle of a line: the cut line is dropped with a note.
    cut = tmp_path / "cut.csv"
    cut.write_bytes(data[: len(data) // 2 + 7])
    log = read_log(cut)
    assert detect_format(cut) == "neu-csv"
    assert any("truncated" in n for n in log.meta["notes"])
    assert 1000 < len(log.imu) < 3987
    # Only the header (plus part of a line): no IMU rows, a clear error.
    head = tmp_path / "head.csv"
    head.write_bytes(data[: data.index(b"\n") + 30])
    with pytest.raises(LogFormatError, match="no IMU rows"):
        read_log(head)
    # A short line inside the file: the error names it.
    lines = data.split(b"\n")
    lines[10] = lines[10][:40]
    bad = tmp_path / "bad.csv"
    bad.write_bytes(b"\n".join(lines))
    with pytest.raises(LogFormatError, match="line 11 has"):
        read_log(bad)


# --------------------------------------------------------------------------- both / CLI


def test_detection(husky_path, neu_path, tmp_path):
    assert detect_format(husky_path) == "rosbag"
    assert detect_format(neu_path) == "neu-csv"
    fake = tmp_path / "fake.bag"
    fake.write_bytes(b"not a bag")
    with pytest.raises(LogFormatError):
        detect_format(fake)
    broken = tmp_path / "broken.bag"
    broken.write_bytes(husky_path.read_bytes()[:5000])
    with pytest.raises(LogFormatError):
        read_log(broken)


def test_cli_convert_both(husky_path, neu_path, tmp_path, capsys):
    for src in (husky_path, neu_path):
        out = tmp_path / src.stem
        assert cli.main(["convert", "-q", str(src), str(out)]) == 0
        log = read_log(out)
        assert len(log.imu) > 1000 and log.reference is not None and log.gps.has_velocity
        meta = json.loads((out / "meta.json").read_text())
        assert meta["reference_heading_valid"] is False
    capsys.readouterr()
    broken = tmp_path / "broken.bag"
    broken.write_bytes(husky_path.read_bytes()[:5000])
    assert cli.main(["convert", str(broken), str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "broken.bag" in err


def test_rosbag_without_rosbags_package_is_a_config_error(tmp_path, monkeypatch):
    import sys

    from mponav.errors import ConfigError

    bag = tmp_path / "x.bag"
    bag.write_bytes(b"#ROSBAG V2.0\n")
    for name in ("rosbags", "rosbags.rosbag1", "rosbags.typesys"):
        monkeypatch.setitem(sys.modules, name, None)  # import now raises ImportError
    with pytest.raises(ConfigError, match=r'pip install -e "\.\[ros\]"'):
        read_log(bag)
