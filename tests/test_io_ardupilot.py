"""ArduPilot DataFlash reader: small synthetic logs written here, and the two UoB ArduCopter
flights (skipped with the missing path when the shared data is absent).

The real-data checks are physics and independent sensors: gravity on -z at rest (FRD), |B|,
GPS vertical velocity against the GPS altitude rate (the sign of VZ), and the ATT yaw against
the tilt-compensated magnetometer heading plus the log's declination (frames and units).
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from mponav.calibration.heading import apply_declination, magnetic_heading
from mponav.errors import ConfigError, LogFormatError
from mponav.io import convert, detect_format, read_log
from mponav.io.ardupilot import gps_time_to_utc, read_ardupilot
from mponav.io.datadir import DATASETS, dataset_path
from mponav.rotation import wrap_pi

LOG_A = "2023-07-06 10-12-18.bin"
LOG_B = "2023-07-06 10-18-44.bin"


# ---------------------------------------------------------------------------------------------
# A minimal DataFlash writer (FMT, IMU, MAG, GPS, ATT, MSG, PARM), enough for pymavlink.

_FMTS = {
    # name: (type id, struct format letters, columns)
    "IMU": (200, "QBffffff", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ"),
    "MAG": (201, "QBhhh", "TimeUS,I,MagX,MagY,MagZ"),
    "GPS": (202, "QBBIHBfLLffff", "TimeUS,I,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ"),
    "ATT": (203, "Qfff", "TimeUS,Roll,Pitch,Yaw"),
    "MSG": (204, "QZ", "TimeUS,Message"),
    "PARM": (205, "QNf", "TimeUS,Name,Value"),
}
_STRUCT = {"Q": "Q", "B": "B", "f": "f", "h": "h", "I": "I", "H": "H", "L": "i", "Z": "64s", "N": "16s"}


def _pack(name: str, *values) -> bytes:
    tid, letters, _ = _FMTS[name]
    vals = [v.encode() if isinstance(v, str) else v for v in values]
    return bytes([0xA3, 0x95, tid]) + struct.pack("<" + "".join(_STRUCT[c] for c in letters), *vals)


def _fmt_header() -> bytes:
    out = bytes([0xA3, 0x95, 0x80]) + struct.pack(
        "<BB4s16s64s", 0x80, 89, b"FMT", b"BBnNZ", b"Type,Length,Name,Format,Columns")
    for name, (tid, letters, cols) in _FMTS.items():
        length = 3 + struct.calcsize("<" + "".join(_STRUCT[c] for c in letters))
        out += bytes([0xA3, 0x95, 0x80]) + struct.pack(
            "<BB4s16s64s", tid, length, name.encode(), letters.encode(), cols.encode())
    return out


def _synthetic(path: Path, *, imu_us=None, firmware="ArduCopter V4.3.6 (0c5e999c)", params=None,
               gps=True) -> Path:
    imu_us = np.arange(1_000_000, 11_000_000, 40_000) if imu_us is None else imu_us  # 25 Hz, 10 s
    data = _fmt_header() + _pack("MSG", 999_000, firmware)
    for k, v in ({"COMPASS_DEC": 0.05, "COMPASS_AUTODEC": 0.0} if params is None else params).items():
        data += _pack("PARM", 999_500, k, v)
    for i, t in enumerate(imu_us):
        data += _pack("IMU", int(t), 0, 0.01, 0.0, 0.0, 0.0, 0.0, -9.81)
        data += _pack("IMU", int(t), 1, 0.02, 0.0, 0.0, 0.0, 0.0, -9.80)
        if i % 2 == 0:
            data += _pack("MAG", int(t) + 100, 0, 200, -100, 450)
        if i % 5 == 0:
            data += _pack("ATT", int(t) + 200, 1.0, -2.0, 90.0)
            if gps:
                gms = 378_756_400 + (int(t) - 1_000_000) // 1000  # 5 Hz, GPS time tied to TimeUS
                status = 1 if t < 2_000_000 else 3
                data += _pack("GPS", int(t) + 300, 0, status, gms, 2269, 12, 0.8, 528069414,
                              -41224426, 14.5, 2.0, 90.0, 0.5)
    path.write_bytes(data)
    return path


def test_synthetic_log_units_frames_and_metadata(tmp_path):
    p = _synthetic(tmp_path / "a.bin")
    assert detect_format(p) == "ardupilot"
    log = read_log(p)
    assert len(log.imu) == 250 and np.isclose(log.imu_rate_hz, 25.0)
    assert log.imu.t[0] == pytest.approx(1.0)  # TimeUS in s since boot, not shifted
    np.testing.assert_allclose(log.imu.acc_b[:, 2], -9.81, rtol=1e-6)
    np.testing.assert_allclose(log.mag.mag_b[0], [20.0, -10.0, 45.0])  # mG → µT
    g = log.gps
    assert g.t[0] >= 2.0  # Status < 3 dropped
    np.testing.assert_allclose(np.degrees(g.lat), 52.8069414, rtol=1e-12)
    np.testing.assert_allclose(g.alt, 14.5)  # no GPA.Und: MSL kept, with a note
    assert log.meta["gps_altitude_reference"] == "MSL"
    np.testing.assert_allclose(g.v_n, np.tile([0.0, 2.0, 0.5], (len(g), 1)), atol=1e-6)  # course 90° = east
    e = np.degrees(log.reference.euler()[0])
    np.testing.assert_allclose(e, [1.0, -2.0, 90.0], atol=1e-5)
    assert log.meta["vehicle"] == "multirotor" and log.meta["firmware"].startswith("ArduCopter V4.3.6")
    assert log.meta["declination_rad"] == pytest.approx(0.05)
    assert "COMPASS_AUTODEC = 0" in log.meta["declination_source"]
    assert log.meta["date"] == "2023-07-06"
    assert log.meta.get("unparsed_bytes") == 0
    assert "not ground truth" in log.meta["reference_kind"]
    # another IMU instance, and one that is not there
    assert read_ardupilot(p, imu_instance=1).imu.acc_b[0, 2] == pytest.approx(-9.80)
    with pytest.raises(ConfigError, match="instance 2"):
        read_ardupilot(p, imu_instance=2)


def test_synthetic_gps_decimation_to_whole_seconds(tmp_path):
    p = _synthetic(tmp_path / "a.bin")
    full = read_ardupilot(p)
    one = read_ardupilot(p, gps_rate_hz=1.0)
    assert np.median(np.diff(full.gps.t)) == pytest.approx(0.2, abs=1e-6)
    np.testing.assert_allclose(np.diff(one.gps.t), 1.0, atol=1e-6)
    # GPS time GMS = 378756400 + (TimeUS - 1 s)/1000: whole GPS seconds fall at TimeUS ≡ 0.6 s.
    np.testing.assert_allclose(np.mod(one.gps.t - 0.0003, 1.0), 0.6, atol=1e-6)
    with pytest.raises(ConfigError):
        read_ardupilot(p, gps_rate_hz=0.0)


def test_synthetic_repeated_timestamps_dropped_and_counted(tmp_path):
    t = np.arange(1_000_000, 5_000_000, 40_000)
    t = np.r_[t[:10], t[9], t[10:20], t[5], t[20:]]  # one repeat, one step back
    log = read_ardupilot(_synthetic(tmp_path / "d.bin", imu_us=t))
    assert len(log.imu) == len(t) - 2 and np.all(np.diff(log.imu.t) > 0)
    assert log.meta["timestamp_repairs"]["imu"] == {"non_increasing_dropped": 2}
    assert any("2 imu sample(s) with a repeated or decreasing TimeUS dropped" in n for n in log.meta["notes"])


@pytest.mark.parametrize(("firmware", "params", "vehicle"), [
    ("ArduPlane V4.4.0 (abcdef12)", {}, "fixed-wing"),
    ("ArduRover V4.2.3 (abcdef12)", {}, "rover"),
    ("ArduCopter V4.3.6 (abcdef12)", {"FRAME_CLASS": 6.0}, "helicopter"),
    ("Blimp V1.0.0 (abcdef12)", {}, "unknown"),
])
def test_synthetic_vehicle_type(tmp_path, firmware, params, vehicle):
    log = read_ardupilot(_synthetic(tmp_path / "v.bin", firmware=firmware, params=params, gps=False))
    assert log.meta["vehicle"] == vehicle
    assert "declination_rad" not in log.meta and log.gps is None and log.meta["position_known"] is False


def test_synthetic_truncated_inside_a_message(tmp_path):
    src = _synthetic(tmp_path / "a.bin")
    data = src.read_bytes()
    imu_len = 3 + struct.calcsize("<Qbffffff")
    cut = tmp_path / "cut.bin"
    cut.write_bytes(data[:-imu_len // 2])  # the file ends inside the last message
    log = read_ardupilot(cut)
    full = read_ardupilot(src)
    assert len(log.imu) <= len(full.imu) and len(log.gps) <= len(full.gps)
    np.testing.assert_array_equal(log.imu.t, full.imu.t[: len(log.imu)])
    assert any("file ends early" in n for n in log.meta["notes"]) and log.meta["unparsed_bytes"] > 0


def test_synthetic_corrupt_bytes_inside(tmp_path):
    src = _synthetic(tmp_path / "a.bin")
    data = bytearray(src.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 500] = bytes(500)  # a block of zeros, as a bad download leaves
    bad = tmp_path / "zeros.bin"
    bad.write_bytes(bytes(data))
    log = read_ardupilot(bad)
    full = read_ardupilot(src)
    assert len(full.imu) - 30 < len(log.imu) < len(full.imu)
    assert log.meta["corrupt_bytes_skipped"] > 400
    assert any("corrupt byte(s)" in n for n in log.meta["notes"])


def test_not_dataflash_and_no_imu(tmp_path):
    bad = tmp_path / "garbage.bin"
    bad.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    assert detect_format(bad) == "ardupilot"  # by the extension, so the error is precise
    with pytest.raises(LogFormatError, match="not an ArduPilot DataFlash log") as e:
        read_log(bad)
    assert e.value.path == str(bad)
    other = tmp_path / "garbage.dat"
    other.write_bytes(bad.read_bytes())
    with pytest.raises(LogFormatError, match="unknown log format"):
        detect_format(other)
    renamed = tmp_path / "log.dat"  # detected by its header bytes
    renamed.write_bytes(_synthetic(tmp_path / "x.bin").read_bytes())
    assert detect_format(renamed) == "ardupilot"
    empty = tmp_path / "empty.bin"
    empty.write_bytes(b"")
    with pytest.raises(LogFormatError, match="empty"):
        read_log(empty)
    only_fmt = tmp_path / "fmt.bin"
    only_fmt.write_bytes(_fmt_header())
    with pytest.raises(LogFormatError, match="no IMU messages") as e:
        read_log(only_fmt)
    assert e.value.path == str(only_fmt)


def test_gps_time_to_utc():
    # GPS week 2269, 378756.4 s into the week = 2023-07-06 09:12:18.4 UTC (18 leap seconds)
    assert gps_time_to_utc(2269, 378_756_400).isoformat() == "2023-07-06T09:12:18.400000+00:00"
    assert gps_time_to_utc(0, 0).isoformat() == "1980-01-06T00:00:00+00:00"


# ---------------------------------------------------------------------------------------------
# The UoB ArduCopter flights


def _need(name: str) -> Path:
    try:
        return dataset_path("uob-arducopter", name)
    except LogFormatError as e:
        pytest.skip(f"real data absent: {e}")


@pytest.fixture(scope="module")
def real():
    """Both logs read once (detected format), plus the first at 1 Hz GPS."""
    a, b = _need(LOG_A), _need(LOG_B)
    return {"a": read_log(a), "b": read_log(b), "a1": read_log(a, gps_rate_hz=1.0), "path_a": a}


@pytest.mark.realdata
def test_real_logs_streams_and_metadata(real):
    for key in ("a", "b"):
        log = real[key]
        assert log.meta["format"] == "ardupilot" and log.streams() == ["imu", "mag", "gps", "reference"]
        assert log.meta["vehicle"] == "multirotor" and log.meta["firmware"].startswith("ArduCopter V4.3.")
        assert log.meta["date"] == "2023-07-06"
        assert log.meta["licence"] == DATASETS["uob-arducopter"]["licence"] == "MIT"
        assert log.meta["declination_rad"] == pytest.approx(-0.0321, abs=5e-4)
        assert "COMPASS_AUTODEC = 1" in log.meta["declination_source"]
        assert 24.9 < log.imu_rate_hz < 25.1 and 95 < log.duration < 106
        assert 1000 < log.imu.t[0] < 1500  # boot time kept
        assert log.meta["gps_altitude_reference"] == "ellipsoid"


@pytest.mark.realdata
def test_real_imu_at_rest_is_frd(real):
    log = real["a"]
    rest = log.imu.t < log.imu.t[0] + 5.0  # on the ground before the take-off at ~1056 s
    acc = log.imu.acc_b[rest]
    assert abs(np.median(np.linalg.norm(acc, axis=1)) - 9.81) < 0.2
    assert np.median(acc[:, 2]) < -9.5  # specific force points up: -z in FRD
    assert np.abs(np.median(log.imu.gyr_b[rest], axis=0)).max() < 0.02


@pytest.mark.realdata
def test_real_mag_magnitude(real):
    b = np.median(np.linalg.norm(real["a"].mag.mag_b, axis=1))
    assert real["a"].mag.unit == "uT" and abs(b - 48.7) < 1.5
    assert 9.9 < (len(real["a"].mag) - 1) / np.ptp(real["a"].mag.t) < 10.1


@pytest.mark.realdata
def test_real_gps_rate_decimation_and_vertical_velocity(real):
    for key in ("a", "b"):
        g = real[key].gps
        assert 4.95 < (len(g) - 1) / np.ptp(g.t) < 5.05 and (g.extra["satellites"] >= 20).all()
        assert abs(np.degrees(np.median(g.lat)) - 52.807) < 0.01
        # VZ is positive down: vd against the rate of the GPS altitude
        rate = np.gradient(g.alt, g.t)
        assert np.corrcoef(g.v_n[:, 2], -rate)[0, 1] > 0.95
    g1 = real["a1"].gps
    d = np.diff(g1.t)
    assert np.all(np.abs(d - 1.0) < 0.05) and abs(len(g1) - np.ptp(real["a"].gps.t)) <= 2
    assert set(np.round(g1.t, 6)) <= set(np.round(real["a"].gps.t, 6))


@pytest.mark.realdata
def test_real_att_yaw_matches_mag_heading(real):
    log = real["a"]
    e = log.reference.euler()
    t = log.mag.t
    roll, pitch = (np.interp(t, log.reference.t, e[:, i]) for i in (0, 1))
    yaw = np.interp(t, log.reference.t, np.unwrap(e[:, 2]))
    psi = apply_declination(magnetic_heading(log.mag.mag_b, roll, pitch), log.meta["declination_rad"])
    d = np.degrees(wrap_pi(yaw - psi))
    assert abs(np.mean(d)) < 3.0 and np.std(d) < 5.0


@pytest.mark.realdata
def test_real_truncated_copy(real, tmp_path):
    data = real["path_a"].read_bytes()
    for n in (len(data) // 2, len(data) // 2 + 7):
        p = tmp_path / f"cut{n}.bin"
        p.write_bytes(data[:n])
        log = read_log(p)
        full = real["a"]
        assert 0.3 * len(full.imu) < len(log.imu) < 0.7 * len(full.imu)
        np.testing.assert_array_equal(log.imu.acc_b, full.imu.acc_b[: len(log.imu)])
        assert any("file ends early" in s or "not parsed" in s for s in log.meta["notes"])


@pytest.mark.realdata
def test_real_convert_round_trip(real, tmp_path):
    out = convert(real["path_a"], tmp_path / "native")
    back = read_log(out)
    assert detect_format(out) == "native"
    np.testing.assert_array_equal(back.imu.t, real["a"].imu.t)
    np.testing.assert_array_equal(back.imu.gyr_b, real["a"].imu.gyr_b)
    np.testing.assert_array_equal(back.imu.acc_b, real["a"].imu.acc_b)
    assert back.meta["vehicle"] == "multirotor" and len(back.gps) == len(real["a"].gps)
