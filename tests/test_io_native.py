"""Native log format: exact round trip, hand-written files, and every kind of bad input.

Also the generic CSV reader (user column map, units and frame) and the read_log front end.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mponav.errors import ConfigError, LogFormatError
from mponav.io import FORMATS, convert, detect_format, read_log, write_native
from mponav.io.native import read_native
from mponav.log import GpsStream, ImuStream, MagStream, ReferenceStream, SensorLog
from mponav.rotation import q_normalize, q_wxyz_from_euler

IMU_HEADER = "t,gyr_x,gyr_y,gyr_z,acc_x,acc_y,acc_z"


def _synthetic_log(rng) -> SensorLog:
    n, nm, ng, nr = 400, 80, 5, 200
    t = np.cumsum(rng.uniform(0.009, 0.011, n)) + 1234.5
    imu = ImuStream(t, rng.normal(0, 0.3, (n, 3)), rng.normal(0, 1, (n, 3)) + [0, 0, -9.81])
    mag = MagStream(np.sort(rng.uniform(t[0], t[-1], nm)), rng.normal(0, 20, (nm, 3)), "uT")
    tg = t[0] + np.arange(ng) * 1.0 + 0.25
    gps = GpsStream(
        tg, np.radians(52.5 + rng.normal(0, 1e-4, ng)), np.radians(13.4 + rng.normal(0, 1e-4, ng)),
        rng.normal(40, 1, ng), rng.normal(0, 2, (ng, 3)),
        {"speed": rng.uniform(0, 5, ng), "course": rng.uniform(-np.pi, np.pi, ng), "sats": np.full(ng, 12.0)},
    )
    tr = np.linspace(t[0], t[-1], nr)
    q = q_normalize(rng.normal(size=(nr, 4)))
    q[7] = np.nan  # optical tracking lost: kept as NaN in the reference
    valid = rng.uniform(size=nr) > 0.3
    ref = ReferenceStream(
        tr, q, np.radians(52.5 + rng.normal(0, 1e-4, nr)), np.radians(13.4 + rng.normal(0, 1e-4, nr)),
        rng.normal(40, 1, nr), rng.normal(0, 2, (nr, 3)), valid,
    )
    meta = {"name": "synthetic", "sensor": "test IMU", "licence": "CC0", "custom": {"a": [1, 2, 3]}}
    return SensorLog(imu=imu, mag=mag, gps=gps, reference=ref, meta=meta)


def _write(folder: Path, name: str, text: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / name
    p.write_text(text, encoding="utf-8")
    return p


def _imu_text(n=5, t0=0.0, dt=0.01) -> str:
    rows = [f"{t0 + i * dt!r},0.01,0.02,0.03,0.1,0.2,-9.81" for i in range(n)]
    return IMU_HEADER + "\n" + "\n".join(rows) + "\n"


# ---------------------------------------------------------------------------------------------
# Round trip


def test_round_trip_is_exact(tmp_path):
    log = _synthetic_log(np.random.default_rng(1))
    out = write_native(log, tmp_path / "log")
    back = read_native(out)
    for a, b in ((log.imu.t, back.imu.t), (log.imu.gyr_b, back.imu.gyr_b), (log.imu.acc_b, back.imu.acc_b),
                 (log.mag.t, back.mag.t), (log.mag.mag_b, back.mag.mag_b),
                 (log.gps.t, back.gps.t), (log.gps.alt, back.gps.alt), (log.gps.v_n, back.gps.v_n),
                 (log.gps.extra["speed"], back.gps.extra["speed"]), (log.gps.extra["sats"], back.gps.extra["sats"]),
                 (log.reference.t, back.reference.t), (log.reference.alt, back.reference.alt),
                 (log.reference.v_n, back.reference.v_n)):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(log.reference.q_wxyz, back.reference.q_wxyz)  # NaN row included
    np.testing.assert_array_equal(log.reference.valid, back.reference.valid)
    # deg <-> rad conversions: exact to an ulp or two
    for a, b in ((log.gps.lat, back.gps.lat), (log.gps.lon, back.gps.lon),
                 (log.gps.extra["course"], back.gps.extra["course"]),
                 (log.reference.lat, back.reference.lat), (log.reference.lon, back.reference.lon)):
        np.testing.assert_allclose(b, a, rtol=1e-15, atol=0)
    assert back.mag.unit == "uT"
    assert back.meta["name"] == "synthetic"
    assert back.meta["custom"] == {"a": [1, 2, 3]}
    assert back.meta["licence"] == "CC0"
    assert back.meta["format"] == "native"
    assert back.meta["position_known"] is True
    assert back.meta["skipped_samples"] == {}


def test_written_files_are_readable_by_hand(tmp_path):
    log = _synthetic_log(np.random.default_rng(2))
    out = write_native(log, tmp_path / "log")
    assert (out / "imu.csv").read_text().splitlines()[0] == IMU_HEADER
    gps_header = (out / "gps.csv").read_text().splitlines()[0].split(",")
    assert gps_header[:7] == ["t", "lat", "lon", "alt", "vn", "ve", "vd"]
    lat_deg = float((out / "gps.csv").read_text().splitlines()[1].split(",")[1])
    assert abs(lat_deg - 52.5) < 0.01  # degrees in the file
    meta_text = (out / "meta.json").read_text()
    assert meta_text.startswith("{\n  ")  # pretty-printed
    meta = json.loads(meta_text)
    assert meta["units"]["mag"] == "uT" and meta["frames"] == {"body": "FRD", "nav": "NED"}


def test_write_refuses_to_overwrite_and_cleans_stale_files(tmp_path):
    log = _synthetic_log(np.random.default_rng(3))
    out = write_native(log, tmp_path / "log")
    with pytest.raises(LogFormatError, match="overwrite=True"):
        write_native(log, out)
    log.gps = None
    write_native(log, out, overwrite=True)
    assert not (out / "gps.csv").exists()
    assert read_native(out).gps is None


def test_convert_native_to_native(tmp_path):
    log = _synthetic_log(np.random.default_rng(4))
    a = write_native(log, tmp_path / "a")
    b = convert(a, tmp_path / "b")
    la, lb = read_log(a), read_log(b)
    np.testing.assert_array_equal(la.imu.gyr_b, lb.imu.gyr_b)
    np.testing.assert_array_equal(la.reference.q_wxyz, lb.reference.q_wxyz)


# ---------------------------------------------------------------------------------------------
# Hand-written logs


def test_columns_in_any_order_with_extra_columns(tmp_path):
    d = tmp_path / "log"
    _write(d, "imu.csv", "acc_z,temperature,t,gyr_z,gyr_y,gyr_x,acc_y,acc_x\n"
           "-9.8,25,0.0,0.3,0.2,0.1,0.02,0.01\n-9.7,25,0.01,0.6,0.5,0.4,0.05,0.04\n")
    log = read_native(d)
    np.testing.assert_array_equal(log.imu.t, [0.0, 0.01])
    np.testing.assert_array_equal(log.imu.gyr_b, [[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]])
    np.testing.assert_array_equal(log.imu.acc_b, [[0.01, 0.02, -9.8], [0.04, 0.05, -9.7]])
    assert log.mag is None
    assert any("no mag.csv" in n for n in log.meta["notes"])
    assert log.meta["position_known"] is False


def test_reference_from_euler_degrees_and_quaternion(tmp_path):
    d = tmp_path / "log"
    _write(d, "imu.csv", _imu_text())
    e_deg = np.array([[10.0, -20.0, 135.0], [-5.0, 3.0, -170.0]])
    q = q_wxyz_from_euler(np.radians(e_deg))
    rows = "\n".join(f"{i * 0.01},{e[0]},{e[1]},{e[2]},{float(qq[0])!r},{float(qq[1])!r},{float(qq[2])!r},{float(qq[3])!r},{v}"
                     for i, (e, qq, v) in enumerate(zip(e_deg, q, (1, 0))))
    _write(d, "reference.csv", "t,roll,pitch,yaw,qw,qx,qy,qz,valid\n" + rows + "\n")
    log = read_native(d)
    np.testing.assert_array_equal(log.reference.q_wxyz, q)
    np.testing.assert_array_equal(log.reference.valid, [True, False])
    # Euler only: the quaternion is computed from the degrees.
    _write(d, "reference.csv", "t,roll,pitch,yaw\n" + "\n".join(
        f"{i * 0.01},{e[0]},{e[1]},{e[2]}" for i, e in enumerate(e_deg)) + "\n")
    np.testing.assert_allclose(read_native(d).reference.q_wxyz, q, rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.degrees(read_native(d).reference.euler()), e_deg, rtol=0, atol=1e-12)


def test_reference_euler_and_quaternion_that_disagree(tmp_path):
    d = tmp_path / "log"
    _write(d, "imu.csv", _imu_text())
    q = q_wxyz_from_euler(np.radians([10.0, 0.0, 0.0]))
    _write(d, "reference.csv", f"t,roll,pitch,yaw,qw,qx,qy,qz\n0,11,0,0,{q[0]},{q[1]},{q[2]},{q[3]}\n")
    with pytest.raises(LogFormatError, match="disagree") as e:
        read_native(d)
    assert e.value.path.endswith("reference.csv")


def test_handwritten_quaternion_with_few_digits_is_renormalised(tmp_path):
    d = tmp_path / "log"
    _write(d, "imu.csv", _imu_text())
    _write(d, "reference.csv", "t,qw,qx,qy,qz\n0,0.7071,0.7071,0,0\n")
    q = read_native(d).reference.q_wxyz[0]
    assert abs(np.linalg.norm(q) - 1.0) < 1e-15


def test_gps_velocity_optional_and_course_in_degrees(tmp_path):
    d = tmp_path / "log"
    _write(d, "imu.csv", _imu_text())
    _write(d, "gps.csv", "t,lat,lon,alt,course,speed\n0,52.5,13.4,40,90,3\n1,52.5001,13.4,41,180,4\n")
    log = read_native(d)
    assert not log.gps.has_velocity
    np.testing.assert_allclose(log.gps.extra["course"], [np.pi / 2, np.pi], rtol=1e-15)
    np.testing.assert_array_equal(log.gps.extra["speed"], [3.0, 4.0])
    np.testing.assert_allclose(log.gps.lat, np.radians([52.5, 52.5001]), rtol=1e-15)


@pytest.mark.parametrize(
    "unit, canonical, factor",
    [("uT", "uT", 1.0), ("µT", "uT", 1.0), ("μT", "uT", 1.0), ("nT", "uT", 1e-3), ("mT", "uT", 1e3),
     ("G", "uT", 100.0), ("gauss", "uT", 100.0), ("mG", "uT", 0.1), ("a.u.", "a.u.", 1.0),
     ("arbitrary", "a.u.", 1.0)],
)
def test_mag_units(tmp_path, unit, canonical, factor):
    d = tmp_path / "log"
    _write(d, "imu.csv", _imu_text())
    _write(d, "mag.csv", "t,mag_x,mag_y,mag_z\n0,20,-3,40\n0.1,21,-3,41\n")
    _write(d, "meta.json", json.dumps({"units": {"mag": unit}}, ensure_ascii=False))
    log = read_native(d)
    assert log.mag.unit == canonical and log.meta["units"]["mag"] == canonical
    np.testing.assert_allclose(log.mag.mag_b, np.array([[20, -3, 40], [21, -3, 41]]) * factor, rtol=1e-15)
    assert ("mag_unit_converted" in log.meta) == (factor != 1.0)


def test_meta_units_convert_gyro_accel_and_time(tmp_path):
    d = tmp_path / "log"
    _write(d, "imu.csv", IMU_HEADER + "\n0,90,0,0,0,0,-1\n10,0,180,0,0,0,-1\n")
    _write(d, "meta.json", json.dumps({"units": {"t": "ms", "gyr": "deg/s", "acc": "g"}}))
    log = read_native(d)
    np.testing.assert_allclose(log.imu.t, [0.0, 0.01], rtol=1e-15)
    np.testing.assert_allclose(log.imu.gyr_b, [[np.pi / 2, 0, 0], [0, np.pi, 0]], rtol=1e-15)
    np.testing.assert_allclose(log.imu.acc_b[:, 2], -9.80665, rtol=1e-15)


def test_isolated_nan_rows_are_dropped_and_counted(tmp_path):
    d = tmp_path / "log"
    _write(d, "imu.csv", IMU_HEADER + "\n0,0,0,0,0,0,-9.8\n0.01,nan,0,0,0,0,-9.8\n0.02,0,0,0,inf,0,-9.8\n"
           "0.03,0,0,0,0,0,-9.8\n0.04,0,0,0,0,,-9.8\n0.05,0,0,0,0,0,-9.8\n")
    _write(d, "mag.csv", "t,mag_x,mag_y,mag_z\n0,1,2,3\n0.1,NaN,2,3\n0.2,1,2,3\n")
    log = read_native(d)
    assert log.meta["skipped_samples"] == {"imu": 3, "mag": 1}
    np.testing.assert_array_equal(log.imu.t, [0.0, 0.03, 0.05])
    np.testing.assert_array_equal(log.mag.t, [0.0, 0.2])


def test_imu_csv_path_and_detection(tmp_path):
    d = tmp_path / "log"
    p = _write(d, "imu.csv", _imu_text())
    assert detect_format(d) == "native" and detect_format(p) == "native"
    assert len(read_log(p).imu) == 5
    assert len(read_log(d, format="native").imu) == 5


def test_trailing_delimiter_and_comments_are_tolerated(tmp_path):
    d = tmp_path / "log"
    _write(d, "imu.csv", "# exported by hand\n" + IMU_HEADER + ",\n0,1,2,3,4,5,6,\n0.01,1,2,3,4,5,6, \n")
    log = read_native(d)
    np.testing.assert_array_equal(log.imu.gyr_b, [[1, 2, 3], [1, 2, 3]])


# ---------------------------------------------------------------------------------------------
# Bad input: each raises LogFormatError naming the offending file and the problem


def _err(d) -> LogFormatError:
    with pytest.raises(LogFormatError) as e:
        read_native(d)
    return e.value


def test_missing_folder(tmp_path):
    e = _err(tmp_path / "nope")
    assert e.path == str(tmp_path / "nope") and "not found" in e.problem


def test_missing_imu_csv(tmp_path):
    d = tmp_path / "log"
    _write(d, "mag.csv", "t,mag_x,mag_y,mag_z\n0,1,2,3\n")
    e = _err(d)
    assert e.path == str(d / "imu.csv") and "missing" in e.problem and "gyr_x" in e.problem


def test_empty_file(tmp_path):
    d = tmp_path / "log"
    _write(d, "imu.csv", "")
    e = _err(d)
    assert e.path == str(d / "imu.csv") and "empty file" in e.problem


def test_header_only(tmp_path):
    d = tmp_path / "log"
    _write(d, "imu.csv", IMU_HEADER + "\n")
    e = _err(d)
    assert e.path == str(d / "imu.csv") and "header only" in e.problem


def test_malformed_number_names_line_and_column(tmp_path):
    d = tmp_path / "log"
    _write(d, "imu.csv", IMU_HEADER + "\n0,0,0,0,0,0,-9.8\n0.01,0,0.0.1,0,0,0,-9.8\n")
    e = _err(d)
    assert e.path == str(d / "imu.csv")
    assert "line 3" in e.problem and "'gyr_y'" in e.problem and "0.0.1" in e.problem


def test_truncated_last_line(tmp_path):
    d = tmp_path / "log"
    text = _imu_text(10)
    _write(d, "imu.csv", text[: text.rindex("\n", 0, len(text) - 1) + 12])  # cut the last line mid-way
    e = _err(d)
    assert e.path == str(d / "imu.csv") and "line 11" in e.problem and "fields" in e.problem
    assert "truncated" in e.problem


@pytest.mark.parametrize("bad, good", [("gyro_x", "gyr_x"), ("accz", "acc_z"), ("time", "t")])
def test_misnamed_column_suggests_closest(tmp_path, bad, good):
    d = tmp_path / "log"
    header = IMU_HEADER.replace(good, bad) if good != "t" else "time" + IMU_HEADER[1:]
    _write(d, "imu.csv", header + "\n0,0,0,0,0,0,-9.8\n")
    e = _err(d)
    assert e.path == str(d / "imu.csv")
    assert f"missing column '{good}'" in e.problem and "found:" in e.problem and bad in e.problem
    if good != "t":
        assert f"did you mean '{bad}'" in e.problem


def test_missing_column_in_mag_csv(tmp_path):
    d = tmp_path / "log"
    _write(d, "imu.csv", _imu_text())
    _write(d, "mag.csv", "t,mag_x,mag_y\n0,1,2\n")
    e = _err(d)
    assert e.path == str(d / "mag.csv") and "missing column 'mag_z'" in e.problem


def test_non_monotonic_timestamps(tmp_path):
    d = tmp_path / "log"
    _write(d, "imu.csv", IMU_HEADER + "\n0,0,0,0,0,0,-9.8\n0.02,0,0,0,0,0,-9.8\n0.01,0,0,0,0,0,-9.8\n")
    e = _err(d)
    assert e.path == str(d / "imu.csv") and "not increasing" in e.problem


def test_duplicate_timestamps(tmp_path):
    """A duplicated timestamp is a defect real logs have: the later sample is dropped and
    counted, not fatal (a decreasing time still is, above)."""
    d = tmp_path / "log"
    _write(d, "imu.csv", _imu_text())
    _write(d, "gps.csv", "t,lat,lon,alt\n0,52,13,40\n0,52,13,40\n")
    log = read_log(d)
    assert len(log.gps) == 1 and log.meta["duplicate_samples"] == {"gps": 1}


def test_entirely_nan_stream(tmp_path):
    d = tmp_path / "log"
    _write(d, "imu.csv", _imu_text())
    _write(d, "mag.csv", "t,mag_x,mag_y,mag_z\n0,nan,1,2\n0.1,inf,1,2\n")
    e = _err(d)
    assert e.path == str(d / "mag.csv") and "NaN or Inf" in e.problem


def test_meta_json_not_valid(tmp_path):
    d = tmp_path / "log"
    _write(d, "imu.csv", _imu_text())
    _write(d, "meta.json", '{"units": {"mag": "uT"},}')
    e = _err(d)
    assert e.path == str(d / "meta.json") and "not valid JSON" in e.problem and "line 1" in e.problem


def test_meta_json_not_an_object(tmp_path):
    d = tmp_path / "log"
    _write(d, "imu.csv", _imu_text())
    _write(d, "meta.json", "[1, 2]")
    assert "JSON object" in _err(d).problem


def test_unknown_mag_unit(tmp_path):
    d = tmp_path / "log"
    _write(d, "imu.csv", _imu_text())
    _write(d, "mag.csv", "t,mag_x,mag_y,mag_z\n0,1,2,3\n")
    _write(d, "meta.json", '{"units": {"mag": "furlongs"}}')
    e = _err(d)
    assert e.path == str(d / "meta.json") and "unknown magnetometer unit 'furlongs'" in e.problem


def test_frames_other_than_frd_ned_are_refused(tmp_path):
    d = tmp_path / "log"
    _write(d, "imu.csv", _imu_text())
    _write(d, "meta.json", '{"frames": {"body": "FLU", "nav": "NED"}}')
    e = _err(d)
    assert e.path == str(d / "meta.json") and "FRD/NED" in e.problem


def test_partial_velocity_columns(tmp_path):
    d = tmp_path / "log"
    _write(d, "imu.csv", _imu_text())
    _write(d, "gps.csv", "t,lat,lon,alt,vn,ve\n0,52,13,40,1,2\n")
    e = _err(d)
    assert e.path == str(d / "gps.csv") and "vd" in e.problem


def test_reference_without_attitude_columns(tmp_path):
    d = tmp_path / "log"
    _write(d, "imu.csv", _imu_text())
    _write(d, "reference.csv", "t,lat,lon,alt\n0,52,13,40\n")
    e = _err(d)
    assert e.path == str(d / "reference.csv") and "roll,pitch,yaw" in e.problem


def test_reference_quaternion_not_unit(tmp_path):
    d = tmp_path / "log"
    _write(d, "imu.csv", _imu_text())
    _write(d, "reference.csv", "t,qw,qx,qy,qz\n0,2,0,0,0\n")
    e = _err(d)
    assert e.path == str(d / "reference.csv") and "unit length" in e.problem


def test_not_a_folder(tmp_path):
    p = _write(tmp_path, "x.csv", "a\n1\n")
    e = _err(p)
    assert "not a folder" in e.problem


# ---------------------------------------------------------------------------------------------
# read_log front end


def test_read_log_unknown_option_and_format(tmp_path):
    d = tmp_path / "log"
    _write(d, "imu.csv", _imu_text())
    with pytest.raises(ConfigError, match="no option 'dot'"):
        read_log(d, format="native", dot=2)
    with pytest.raises(ConfigError, match="unknown log format 'fancy'"):
        read_log(d, format="fancy")
    with pytest.raises(LogFormatError, match="unknown log format"):
        detect_format(_write(tmp_path, "x.csv", "a,b\n1,2\n"))
    assert set(FORMATS) == {"native", "broad", "ansfl", "comma2k19", "ulog", "xio-csv", "generic-csv",
                            "ardupilot", "rosbag", "neu-csv"}


# ---------------------------------------------------------------------------------------------
# Generic CSV


def _generic_file(tmp_path, rng, n=50):
    t_ms = np.arange(n) * 10.0
    gyr_dps = rng.normal(0, 30, (n, 3))
    acc_g = rng.normal(0, 0.05, (n, 3)) + [0, 0, 1.0]  # z up: +1 g at rest
    mag = rng.normal(0, 20, (n, 3))
    lines = ["time_ms,gx,gy,gz,ax,ay,az,mx,my,mz,unused"] + [
        ",".join(repr(float(v)) for v in (t, *g, *a, *m, 0.0)) for t, g, a, m in zip(t_ms, gyr_dps, acc_g, mag)
    ]
    p = _write(tmp_path, "flight.csv", "\n".join(lines) + "\n")
    return p, t_ms, gyr_dps, acc_g, mag


def test_generic_csv_units_and_frame(tmp_path):
    p, t_ms, gyr, acc, mag = _generic_file(tmp_path, np.random.default_rng(5))
    log = read_log(
        p, format="generic-csv",
        columns={"t": "time_ms", "gyr": ["gx", "gy", "gz"], "acc_x": "ax", "acc_y": "ay", "acc_z": "az",
                 "mag": ["mx", "my", "mz"]},
        units={"t": "ms", "gyr": "deg/s", "acc": "g", "mag": "nT"}, frame="FLU",
    )
    flip = np.array([1.0, -1.0, -1.0])
    np.testing.assert_allclose(log.imu.t, t_ms * 1e-3, rtol=1e-15)
    np.testing.assert_allclose(log.imu.gyr_b, np.radians(gyr) * flip, rtol=1e-15)
    np.testing.assert_allclose(log.imu.acc_b, acc * 9.80665 * flip, rtol=1e-15)
    np.testing.assert_allclose(log.mag.mag_b, mag * 1e-3 * flip, rtol=1e-15)
    assert log.mag.unit == "uT" and "warnings" not in log.meta
    # The same file read as if it were FRD: the accelerometer then reads +g down, which is flagged.
    log2 = read_log(p, format="generic-csv", columns={"t": "time_ms", "gyr": ["gx", "gy", "gz"],
                    "acc": ["ax", "ay", "az"]}, units={"t": "ms", "gyr": "deg/s", "acc": "g"})
    assert log2.mag is None and any("frame" in w for w in log2.meta["warnings"])


def test_generic_csv_rotation_matrix_frame(tmp_path):
    p, _, gyr, _acc, _ = _generic_file(tmp_path, np.random.default_rng(6))
    M = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # RFU → FRD
    kw = {"format": "generic-csv", "columns": {"t": "time_ms", "gyr": ["gx", "gy", "gz"], "acc": ["ax", "ay", "az"]},
          "units": {"t": "ms", "gyr": "deg/s", "acc": "g"}}
    a = read_log(p, frame=M, **kw)
    b = read_log(p, frame="RFU", **kw)
    np.testing.assert_array_equal(a.imu.gyr_b, b.imu.gyr_b)
    np.testing.assert_allclose(a.imu.gyr_b, np.radians(gyr)[:, [1, 0, 2]] * [1, 1, -1], rtol=1e-15)


def test_generic_csv_needs_units_and_columns(tmp_path):
    p, *_ = _generic_file(tmp_path, np.random.default_rng(7))
    cols = {"t": "time_ms", "gyr": ["gx", "gy", "gz"], "acc": ["ax", "ay", "az"], "mag": ["mx", "my", "mz"]}
    with pytest.raises(ConfigError, match="units is missing 'mag'"):
        read_log(p, format="generic-csv", columns=cols, units={"t": "ms", "gyr": "deg/s", "acc": "g"})
    with pytest.raises(ConfigError, match="units is missing 'acc'"):
        read_log(p, format="generic-csv", columns=cols, units={"t": "ms", "gyr": "deg/s"})
    with pytest.raises(ConfigError, match="needs columns"):
        read_log(p, format="generic-csv")
    with pytest.raises(ConfigError, match="missing 'acc_z'"):
        read_log(p, format="generic-csv", columns={"t": "time_ms", "gyr": ["gx", "gy", "gz"], "acc_x": "ax",
                 "acc_y": "ay"}, units={"t": "ms", "gyr": "deg/s", "acc": "g"})
    with pytest.raises(LogFormatError, match="missing column 'gyro_x'.*did you mean 'gx'|missing column 'gyro_x'"):
        read_log(p, format="generic-csv", columns={**cols, "gyr": ["gyro_x", "gy", "gz"]},
                 units={"t": "ms", "gyr": "deg/s", "acc": "g", "mag": "uT"})
    with pytest.raises(LogFormatError, match="unknown gyroscope unit"):
        read_log(p, format="generic-csv", columns=cols, units={"t": "ms", "gyr": "rpm", "acc": "g", "mag": "uT"})
    with pytest.raises(LogFormatError, match="unknown sensor frame"):
        read_log(p, format="generic-csv", columns=cols, units={"t": "ms", "gyr": "deg/s", "acc": "g", "mag": "uT"},
                 frame="XYZ")


def test_generic_csv_rate_instead_of_time(tmp_path):
    p, *_ = _generic_file(tmp_path, np.random.default_rng(8), n=20)
    log = read_log(p, format="generic-csv", columns={"gyr": ["gx", "gy", "gz"], "acc": ["ax", "ay", "az"]},
                   units={"gyr": "rad/s", "acc": "m/s^2"}, frame="NWU", rate_hz=50.0)
    np.testing.assert_allclose(log.imu.t, np.arange(20) / 50.0, rtol=1e-15)


def test_an_empty_field_past_the_last_column_is_read_and_said(tmp_path):
    """One line with a stray trailing delimiter shifts nothing: read, and said in a note
    (a trailing delimiter on every line, header included, is the tolerated layout)."""
    from mponav.io._util import read_numeric_csv

    f = tmp_path / "x.csv"
    f.write_text("t,a\n0,1\n1,2,\n2,3\n")
    notes = []
    names, data = read_numeric_csv(f, notes=notes)
    assert names == ["t", "a"] and data.tolist() == [[0, 1], [1, 2], [2, 3]]
    assert notes == ["x.csv: 1 line with empty fields after the last column (first: line 3), ignored"]
    f.write_text("t,a,\n0,1,\n1,2,\n")
    notes = []
    assert read_numeric_csv(f, notes=notes)[1].tolist() == [[0, 1], [1, 2]] and notes == []
    f.write_text("t,a\n0,1\n1,2,5\n")
    with pytest.raises(Exception, match="line 3 has 3 fields but the header has 2"):
        read_numeric_csv(f, notes=[])
