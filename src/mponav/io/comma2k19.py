"""comma2k19 segments (a folder holding ``processed_log/`` and ``global_pose/``).

Files are numpy arrays without extension (``np.load``), each log a ``t`` (device boot time,
s) and a ``value``.  The device frame is [forward, right, down] = FRD, used as the body frame
as is.

* IMU: ``processed_log/IMU/accelerometer`` (m/s²) and ``gyro`` (Android's bias-corrected
  rate; ``gyro="uncalibrated"`` reads ``gyro_uncalibrated``).  If the gyro has its own
  timestamps it is interpolated onto the accelerometer's.
* Magnetometer: ``magnetometer`` (µT; ``mag="uncalibrated"`` for the raw one).  The car body
  disturbs it badly (a magnetometer heading is off by tens of degrees).
* GPS: ``processed_log/GNSS/live_gnss_ublox`` rows ``[lat deg, lon deg, speed m/s, UTC ms,
  altitude m, bearing deg]`` at 10 Hz, decimated to ``gps_rate_hz`` (1 Hz by default).  The
  horizontal velocity is speed × (cos, sin)(bearing); the vertical velocity is the central
  difference of the full-rate altitude over ±0.5 s (``vertical_velocity="zero"`` sets 0).
  ``extra`` holds ``speed`` and ``course`` (rad).  The ublox altitude matches the
  reference's ellipsoidal height to about 1 m, so it is taken as ellipsoidal.
* Reference: ``global_pose`` (20 Hz, from comma's INS/GNSS/vision optimiser): ECEF
  positions → lat/lon/alt, ECEF velocities → NED, and ``frame_orientations`` (camera
  [forward, right, down] → ECEF) → ``q_nb = q_n←e ⊗ q_e←b``.

Each stream's timestamps are checked: out-of-order samples are sorted and repeated timestamps
dropped (first kept), counted in ``meta["timestamp_repairs"]`` and ``skipped_samples``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mponav.earth import C_en, ecef_to_geodetic
from mponav.errors import LogFormatError
from mponav.io import _util
from mponav.log import GpsStream, ImuStream, MagStream, ReferenceStream, SensorLog, sanitize
from mponav.rotation import q_canonical, q_multiply, q_wxyz_from_C_nb

__all__ = ["find_segment", "looks_comma2k19", "read_comma2k19"]

LICENCE = "MIT"
CREDIT = "comma2k19 (comma.ai): Schafer et al., 'A Commute in Data: The comma2k19 Dataset', 2018"
_GNSS_COLUMNS = ("lat_deg", "lon_deg", "speed_m_s", "utc_ms", "altitude_m", "bearing_deg")


def _is_segment(p: Path) -> bool:
    return (p / "processed_log").is_dir() and (p / "global_pose").is_dir()


def find_segment(path) -> Path:
    """The segment folder at ``path`` or the single one up to two levels below it."""
    p = Path(path)
    if not p.is_dir():
        raise LogFormatError(p, "folder not found" if not p.exists() else "not a folder (a comma2k19 segment is a folder)")
    if _is_segment(p):
        return p
    found = [q for pattern in ("*", "*/*") for q in sorted(p.glob(pattern)) if q.is_dir() and _is_segment(q)]
    if len(found) == 1:
        return found[0]
    if not found:
        raise LogFormatError(p, "no comma2k19 segment (a folder holding processed_log/ and global_pose/) here")
    raise LogFormatError(p, f"{len(found)} segments here; name one: {', '.join(str(f) for f in found[:5])}")


def looks_comma2k19(path) -> bool:
    try:
        find_segment(path)
        return True
    except LogFormatError:
        return False


def _load(seg: Path, rel: str, required: bool = True):
    """(t, value) of ``rel`` (a folder holding t and value), or None when optional and absent."""
    folder = seg / rel
    if not folder.is_dir():
        if required:
            raise LogFormatError(folder, "missing (a comma2k19 segment needs it)")
        return None
    out = []
    for name in ("t", "value"):
        f = folder / name
        if not f.is_file():
            raise LogFormatError(f, "missing file")
        try:
            out.append(np.load(f, allow_pickle=False))
        except (ValueError, EOFError, OSError) as e:  # damaged .npy data
            raise LogFormatError(f, f"cannot read numpy array ({type(e).__name__}: {e}); truncated?") from None
    t, v = np.asarray(out[0], dtype=float).ravel(), np.asarray(out[1], dtype=float)
    if v.ndim == 1:
        v = v[:, None]
    if len(v) != len(t):
        raise LogFormatError(folder, f"t has {len(t)} samples but value has {len(v)}")
    return t, v


def _load_array(f: Path) -> np.ndarray:
    if not f.is_file():
        raise LogFormatError(f, "missing file (a comma2k19 segment needs it)")
    try:
        return np.asarray(np.load(f, allow_pickle=False), dtype=float)
    except (ValueError, EOFError, OSError) as e:
        raise LogFormatError(f, f"cannot read numpy array ({type(e).__name__}: {e}); truncated?") from None


def _repair(t, v, name, meta, count: bool = True):
    """Sort by time and drop repeated timestamps; counted in meta (and in skipped_samples)."""
    idx, n_reordered, n_dup = _util.repair_time_order(t)
    if n_reordered or n_dup:
        meta.setdefault("timestamp_repairs", {})[name] = {"reordered": n_reordered, "duplicates_dropped": n_dup}
        if count:
            _util.count_skip(meta, name, n_dup)
    return t[idx], v[idx]


def _check_cols(v, n, folder):
    if v.shape[1] < n:
        raise LogFormatError(folder, f"value must have {n} columns, has {v.shape[1]}")


def read_comma2k19(
    path,
    *,
    gyro: str = "calibrated",
    mag: str = "calibrated",
    gps_rate_hz: float | None = 1.0,
    vertical_velocity: str = "altitude-difference",
) -> SensorLog:
    """Read a comma2k19 segment folder into a sanitized :class:`SensorLog` (see the module doc)."""
    if gyro not in ("calibrated", "uncalibrated"):
        raise ValueError(f"gyro must be 'calibrated' or 'uncalibrated', got {gyro!r}")
    if mag not in ("calibrated", "uncalibrated", "none"):
        raise ValueError(f"mag must be 'calibrated', 'uncalibrated' or 'none', got {mag!r}")
    if vertical_velocity not in ("altitude-difference", "zero"):
        raise ValueError(f"vertical_velocity must be 'altitude-difference' or 'zero', got {vertical_velocity!r}")
    seg = find_segment(path)
    meta: dict = {
        "source": "comma2k19",
        "format": "comma2k19",
        "path": str(seg),
        "name": f"{seg.parent.name}/{seg.name}",
        "dataset": "comma2k19",
        "units": {"t": "s", "gyr": "rad/s", "acc": "m/s^2", "mag": "uT"},
        "frames": {
            "body": "FRD",
            "nav": "NED",
            "sensor_to_body": "device frame [forward, right, down] used as FRD as is",
            "reference": "q_nb = q_n<-e(lat, lon) * frame_orientation (camera FRD -> ECEF)",
        },
        "time_base": "device boot time (s)",
        "heading_reference": "true",
        "position_known": True,
        "sensor": "comma EON phone-grade IMU on a car windshield; ublox GNSS",
        "reference_kind": "comma global_pose (tightly coupled INS/GNSS/vision optimiser)",
        "licence": LICENCE,
        "credit": CREDIT,
    }
    ta, acc = _load(seg, "processed_log/IMU/accelerometer")
    gname = "gyro" if gyro == "calibrated" else "gyro_uncalibrated"
    tg, gyr = _load(seg, f"processed_log/IMU/{gname}")
    _check_cols(acc, 3, seg / "processed_log/IMU/accelerometer")
    _check_cols(gyr, 3, seg / f"processed_log/IMU/{gname}")
    ta, acc = _repair(ta, acc[:, :3], "imu", meta)
    tg, gyr = _repair(tg, gyr[:, :3], "gyro", meta, count=False)
    if len(ta) != len(tg) or not np.array_equal(ta, tg):
        gyr = np.column_stack([np.interp(ta, tg, gyr[:, i], left=np.nan, right=np.nan) for i in range(3)])
        _util.add_note(meta, f"{gname} interpolated onto the accelerometer timestamps")
    meta["gyro_source"] = gname
    imu = ImuStream(ta, gyr, acc)

    mag_stream = None
    if mag != "none":
        mname = "magnetometer" if mag == "calibrated" else "magnetometer_uncalibrated"
        m = _load(seg, f"processed_log/IMU/{mname}", required=False)
        if m is not None:
            _check_cols(m[1], 3, seg / f"processed_log/IMU/{mname}")
            tm, mv = _repair(m[0], m[1][:, :3], "mag", meta)
            mag_stream = MagStream(tm, mv, "uT")
            meta["mag_source"] = mname
            _util.add_note(meta, "the car body disturbs the magnetometer: a magnetometer heading is off by tens of degrees")
        else:
            _util.add_note(meta, f"no processed_log/IMU/{mname}: no magnetometer stream")

    gps = None
    gn = _load(seg, "processed_log/GNSS/live_gnss_ublox", required=False)
    if gn is not None:
        _check_cols(gn[1], 6, seg / "processed_log/GNSS/live_gnss_ublox")
        tgn, g = _repair(gn[0], gn[1], "gps", meta)
        gps = _gps_from_ublox(tgn, g, gps_rate_hz, vertical_velocity, meta)
    else:
        meta["position_known"] = False
        _util.add_note(meta, "no processed_log/GNSS/live_gnss_ublox: no GPS stream")

    ref = _reference(seg, meta)
    log = SensorLog(imu=imu, mag=mag_stream, gps=gps, reference=ref, meta=meta)
    return sanitize(log, seg)


def _gps_from_ublox(t, g, rate_hz, vertical_velocity, meta) -> GpsStream:
    lat, lon, speed, utc_ms, alt, bearing = (g[:, i] for i in range(6))
    ok = np.isfinite(utc_ms) & (utc_ms > 0)
    if ok.any():  # the date of the drive, for the geomagnetic model (declination)
        import datetime as _dt

        day = _dt.datetime.fromtimestamp(float(utc_ms[ok][0]) / 1000.0, tz=_dt.timezone.utc)
        meta.setdefault("date", day.date().isoformat())
    course = np.radians(bearing)
    if vertical_velocity == "zero":
        vd = np.zeros(len(t))
        _util.add_note(meta, "GPS vertical velocity set to 0")
    else:
        # Central difference over ±0.5 s of the full-rate altitude (clamped at the ends).
        t1 = np.minimum(t + 0.5, t[-1])
        t0 = np.maximum(t - 0.5, t[0])
        dt = t1 - t0
        with np.errstate(invalid="ignore", divide="ignore"):
            vd = -(np.interp(t1, t, alt) - np.interp(t0, t, alt)) / dt
        vd[~(dt > 0)] = np.nan
        meta["gps_vd_source"] = "central difference of the ublox altitude over 1 s"
    v_n = np.column_stack([speed * np.cos(course), speed * np.sin(course), vd])
    keep = _util.decimate_indices(t, rate_hz)
    meta["gps_source"] = "live_gnss_ublox"
    meta["gps_decimation"] = "all samples (10 Hz)" if rate_hz is None else f"first sample in each {1 / rate_hz:g} s (from 10 Hz)"
    meta["gps_altitude_reference"] = "ellipsoid (matches global_pose to ~1 m)"
    meta["gps_velocity"] = "horizontal from speed and bearing; vertical from altitude differences"
    return GpsStream(
        t[keep], np.radians(lat[keep]), np.radians(lon[keep]), alt[keep], v_n[keep],
        {"speed": speed[keep], "course": course[keep]},
    )


def _reference(seg: Path, meta: dict) -> ReferenceStream:
    gp = seg / "global_pose"
    t = _load_array(gp / "frame_times").ravel()
    p_e = _load_array(gp / "frame_positions")
    v_e = _load_array(gp / "frame_velocities")
    q_eb = _load_array(gp / "frame_orientations")
    for name, a, nc in (("frame_positions", p_e, 3), ("frame_velocities", v_e, 3), ("frame_orientations", q_eb, 4)):
        if a.ndim != 2 or a.shape != (len(t), nc):
            raise LogFormatError(gp / name, f"must be ({len(t)}, {nc}) to match frame_times, is {a.shape}")
    idx, n_reordered, n_dup = _util.repair_time_order(t)
    if n_reordered or n_dup:
        meta.setdefault("timestamp_repairs", {})["reference"] = {"reordered": n_reordered, "duplicates_dropped": n_dup}
    t, p_e, v_e, q_eb = t[idx], p_e[idx], v_e[idx], q_eb[idx]
    lat, lon, alt = ecef_to_geodetic(p_e)
    C_ne = np.swapaxes(C_en(lat, lon), -1, -2)
    v_n = np.einsum("nij,nj->ni", C_ne, v_e)
    q_ne = q_wxyz_from_C_nb(C_ne)
    q_nb = q_canonical(q_multiply(q_ne, q_eb))
    return ReferenceStream(t, q_nb, lat, lon, alt, v_n)
