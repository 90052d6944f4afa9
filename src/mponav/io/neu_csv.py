"""NEU EECE 5554 car logs: one CSV of interleaved VN-100 IMU rows and GPS-puck rows.

Written for (and checked on) ``neu-car-circles/data_going_in_circles.csv`` (a car driving
south, then three tight laps; Northeastern University's NUANCE car).  Detected by the header
columns ``timestamp_sec_imu``, ``timestamp_sec_gps`` and ``magnetic_field_x``.  A row is an
IMU row when ``timestamp_sec_imu`` is filled and a GPS row when ``timestamp_sec_gps`` is;
times are ``sec + nanosec·1e-9`` (ROS time at the serial read, s since 1970 UTC), kept as
they are.  Rows whose time is not after the previous row of their kind are dropped and counted
in a note (none in the shared file).  A last line cut short (a truncated file) is dropped with
a note; a short line elsewhere is an error naming the line.

* IMU (≈ 40 Hz, dt jitters 20..30 ms): ``linear_acceleration_x/y/z`` (m/s², specific force)
  and ``angular_velocity_x/y/z`` (rad/s) in the VN-100 body frame, which is FRD (x forward,
  y right, z down), used as is.  Checked on the shared file: about [0, 0, -10.2] m/s² at rest
  (the accelerometer's magnitude reads about 3.8 % high), and over the laps the lateral
  acceleration equals speed × yaw rate with slope ≈ 1.07 (r ≈ 0.93).
* Magnetometer: ``magnetic_field_x/y/z`` in tesla → µT, same axes.  Raw, inside the car:
  hard- and soft-iron distorted (|B| ≈ 36 µT where ≈ 52 µT is expected); calibrate first.
* GPS (1 Hz): ``latitude``/``longitude`` (deg → rad), ``altitude`` (m; the puck's datum is not
  stated).  There are no velocity columns: ``v_n`` is derived by central differences of the
  positions over ``gps_velocity_window_s`` (:func:`mponav.io.rosbag.velocity_from_fixes`;
  the 2 s default is the difference of the two neighbouring fixes).  North and east come from
  the local NED positions of lat/lon (pymap3d), not from ``utm_easting``/``utm_northing``:
  UTM grid north is 1.4° west of true north here (zone 19, 2.1° west of its central
  meridian), which would bias a course by that much.  Down comes from the altitude differences
  (``vertical_velocity="zero"`` sets 0).
* Reference: ``orientation_x/y/z/w``, the VN-100's own yaw/pitch/roll as a Hamilton
  quaternion body → NED (magnetic).  Its yaw rate follows the gyro, but the car's field
  corrupts its absolute heading (GPS course minus its yaw drifts from 165° to -12°), so only
  roll and pitch can be scored: ``meta["reference_heading_valid"] = False``.
"""

from __future__ import annotations

import datetime as _dt
from pathlib import Path

import numpy as np

from mponav.errors import ConfigError, LogFormatError
from mponav.io import _util
from mponav.log import GpsStream, ImuStream, MagStream, ReferenceStream, SensorLog, sanitize

__all__ = ["looks_neu_csv", "read_neu_csv"]

_DETECT = ("timestamp_sec_imu", "timestamp_sec_gps", "magnetic_field_x")
_IMU_COLS = (
    "timestamp_sec_imu", "timestamp_nanosec_imu",
    "linear_acceleration_x", "linear_acceleration_y", "linear_acceleration_z",
    "angular_velocity_x", "angular_velocity_y", "angular_velocity_z",
    "magnetic_field_x", "magnetic_field_y", "magnetic_field_z",
    "orientation_w", "orientation_x", "orientation_y", "orientation_z",
)
_GPS_COLS = ("timestamp_sec_gps", "timestamp_nanosec_gps", "latitude", "longitude", "altitude")
TESLA_TO_UT = 1e6


def _header(path: Path) -> list[str]:
    with open(path, encoding="utf-8-sig", errors="replace") as fh:
        return [n.strip() for n in fh.readline().rstrip("\r\n").split(",")]


def looks_neu_csv(path) -> bool:
    p = Path(path)
    if not (p.is_file() and p.suffix.lower() == ".csv"):
        return False
    try:
        names = _header(p)
    except OSError:
        return False
    return all(c in names for c in _DETECT)


def _parse(path: Path, names: list[str], meta: dict):
    """(imu rows, gps rows) as float arrays of the _IMU_COLS / _GPS_COLS columns."""
    n = len(names)
    imu_idx = _util.require_columns(path, names, _IMU_COLS, " (an NEU IMU row needs it)")
    gps_idx = _util.require_columns(path, names, _GPS_COLS, " (an NEU GPS row needs it)")
    with open(path, encoding="utf-8-sig", errors="replace") as fh:
        lines = fh.readlines()
    imu_rows, gps_rows, n_empty = [], [], 0
    last = len(lines)

    def values(fields, idx, lineno):
        out = []
        for j in idx:
            f = fields[j].strip()
            if f == "":
                out.append(np.nan)
                continue
            try:
                out.append(float(f))
            except ValueError:
                raise LogFormatError(
                    path, f"line {lineno}, column '{names[j]}': cannot read '{f[:40]}' as a number"
                ) from None
        return out

    for lineno, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        fields = line.rstrip("\r\n").split(",")
        if lineno == last and not line.endswith("\n"):
            # A truncated file: the last line may be cut inside a number even with all fields.
            _util.add_note(meta, f"line {lineno} (the last) has no line end: dropped (truncated file?)")
            continue
        if len(fields) != n:
            raise LogFormatError(path, f"line {lineno} has {len(fields)} fields but the header has {n}")
        is_imu = bool(fields[imu_idx[0]].strip())
        is_gps = bool(fields[gps_idx[0]].strip())
        if is_imu:
            imu_rows.append(values(fields, imu_idx, lineno))
        if is_gps:
            gps_rows.append(values(fields, gps_idx, lineno))
        if not (is_imu or is_gps):
            n_empty += 1
    if n_empty:
        _util.add_note(meta, f"{n_empty} rows with neither an IMU nor a GPS timestamp ignored")
    if not imu_rows:
        raise LogFormatError(path, "no IMU rows (rows with timestamp_sec_imu filled)")
    return np.array(imu_rows, dtype=float), np.array(gps_rows, dtype=float).reshape(-1, len(_GPS_COLS))


def _times(sec, nsec, kind, meta):
    t = sec + nsec * 1e-9
    keep = np.zeros(len(t), dtype=bool)
    latest = -np.inf
    for i, x in enumerate(t):  # keep a row only if it is after every kept one (NaN fails too)
        if x > latest:
            keep[i], latest = True, x
    n_bad = int((~keep).sum())
    if n_bad:
        _util.count_skip(meta, kind, n_bad)
        _util.add_note(meta, f"{n_bad} {kind} rows with a duplicate, missing or non-increasing timestamp dropped")
    return t, keep


def read_neu_csv(
    path,
    *,
    gps_velocity_window_s: float = 2.0,
    vertical_velocity: str = "altitude-difference",
    gps_rate_hz: float | None = None,
) -> SensorLog:
    """Read an NEU car CSV into a sanitized :class:`SensorLog` (see the module doc)."""
    import pymap3d

    from mponav.io.rosbag import velocity_from_fixes

    if vertical_velocity not in ("altitude-difference", "zero"):
        raise ConfigError(f"vertical_velocity must be 'altitude-difference' or 'zero', got {vertical_velocity!r}")
    path = Path(path)
    if not path.is_file():
        raise LogFormatError(path, "file not found")
    if path.stat().st_size == 0:
        raise LogFormatError(path, "empty file (expected a header line naming the columns)")
    names = _header(path)
    meta: dict = {
        "source": "neu-csv",
        "format": "neu-csv",
        "path": str(path),
        "name": path.stem,
        "units": {"t": "s", "gyr": "rad/s", "acc": "m/s^2", "mag": "uT"},
        "units_in_file": {"mag": "T"},
        "frames": {
            "body": "FRD",
            "nav": "NED",
            "sensor_to_body": "VN-100 body frame (x forward, y right, z down) used as FRD as is",
            "reference": "VN-100 orientation quaternion (Hamilton, body -> NED, magnetic)",
        },
        "time_base": "ROS time at the serial read (s since 1970, UTC)",
        "vehicle": "car",
        "sensor": "VectorNav VN-100 (IMU, magnetometer, own AHRS) and a USB GNSS puck",
        "reference_kind": ("the VN-100's own AHRS orientation (magnetic, disturbed by the car): "
                           "roll/pitch only; its heading is not usable"),
        "reference_heading_valid": False,
    }
    imu_d, gps_d = _parse(path, names, meta)
    t, keep = _times(imu_d[:, 0], imu_d[:, 1], "imu", meta)
    imu_d, t = imu_d[keep], t[keep]
    if not len(t):
        raise LogFormatError(path, "no IMU row with a valid timestamp")
    acc, gyr, mag, q = imu_d[:, 2:5], imu_d[:, 5:8], imu_d[:, 8:11] * TESLA_TO_UT, imu_d[:, 11:15]
    imu = ImuStream(t, gyr, acc)
    mag_stream = MagStream(t, mag, "uT")
    _util.add_note(meta, "magnetometer is raw, inside a car (hard- and soft-iron distorted): calibrate it first")
    start = _dt.datetime.fromtimestamp(float(t[0]), tz=_dt.timezone.utc)
    meta["date"], meta["start_time_utc"] = start.date().isoformat(), start.isoformat()

    norm = np.linalg.norm(q, axis=1)
    ok = np.isfinite(norm) & (np.abs(norm - 1.0) < 0.1)
    q_n = np.full_like(q, np.nan)
    q_n[ok] = q[ok] / norm[ok, None]
    ref = ReferenceStream(t, q_n, valid=ok) if ok.any() else None
    if ref is None:
        _util.add_note(meta, "no usable orientation quaternion: no reference")
        meta.pop("reference_kind")
    else:
        _util.add_note(meta, "reference heading (the VN-100's own, magnetic, in a car) is not usable: "
                             "score roll/pitch only")

    gps = None
    if len(gps_d):
        tg, keep = _times(gps_d[:, 0], gps_d[:, 1], "gps", meta)
        gps_d, tg = gps_d[keep], tg[keep]
        lat, lon, alt = gps_d[:, 2], gps_d[:, 3], gps_d[:, 4]
        fin = np.isfinite(lat) & np.isfinite(lon) & np.isfinite(alt)
        if fin.any():
            i0 = int(np.flatnonzero(fin)[0])
            n_, e_, d_ = pymap3d.geodetic2ned(lat[fin], lon[fin], alt[fin], lat[i0], lon[i0], alt[i0])
            v = np.full((len(tg), 3), np.nan)
            v[fin] = velocity_from_fixes(tg[fin], n_, e_, d_, gps_velocity_window_s)
            if vertical_velocity == "zero":
                v[:, 2] = np.where(np.isfinite(v[:, 0]), 0.0, np.nan)
                _util.add_note(meta, "GPS vertical velocity set to 0")
            _util.add_note(meta, f"GPS velocity derived from position differences (central, over "
                                 f"{gps_velocity_window_s:g} s): the file has no velocity columns")
            meta["gps_velocity"] = (f"central differences of the local NED positions (from lat/lon, "
                                    f"not UTM grid) over {gps_velocity_window_s:g} s"
                                    + ("; vertical set to 0" if vertical_velocity == "zero" else ""))
            meta["gps_altitude_reference"] = "GNSS puck altitude (datum not stated)"
            sel = _util.decimate_indices(tg, gps_rate_hz)
            meta["gps_decimation"] = ("all samples (1 Hz)" if gps_rate_hz is None
                                      else f"first sample in each {1 / gps_rate_hz:g} s")
            gps = GpsStream(tg[sel], np.radians(lat[sel]), np.radians(lon[sel]), alt[sel], v[sel])
    meta["position_known"] = gps is not None
    if gps is None:
        _util.add_note(meta, "no GPS rows with a position: no GPS stream")
    return sanitize(SensorLog(imu=imu, mag=mag_stream, gps=gps, reference=ref, meta=meta), path)
