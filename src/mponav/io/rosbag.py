"""ROS 1 bags (``.bag``) with ``sensor_msgs/Imu`` and ``sensor_msgs/NavSatFix`` topics.

Written for (and checked on) the Clearpath Husky bag of robot_localization's tests
(``husky-ros-bag/test1.bag``: a slow ground rover, no magnetometer); read with the pure-Python
`rosbags <https://gitlab.com/ternaris/rosbags>`_ package (``pip install -e ".[ros]"``), which
is imported only when a bag is read.  Times are the message header stamps (ROS time, s since
1970 UTC), kept as they are.

* IMU (``imu_topic``, ``sensor_msgs/Imu``): ``angular_velocity`` (rad/s) and
  ``linear_acceleration`` (m/s², specific force), rotated from the IMU axes to body FRD by
  ``mounting`` (default :data:`FRD_FROM_IMU_LINK`, the Husky's: imu_link +y up, -z forward,
  +x right, so forward = -z, right = +x, down = -y).  Checked on the Husky bag: the FRD
  accelerometer averages about [0, 0, -9.8] m/s² over the drive, and the FRD gyro z (yaw
  rate, positive clockwise seen from above) against the wheel odometry's ``twist.angular.z``
  (z up, positive counter-clockwise) has r ≈ -0.86 and gain ≈ -1 (see
  :func:`read_rosbag_odometry`; ``odom_topic=`` stores that check in ``meta``).
  The static TF robot_localization's own test uses for this bag contradicts the gravity
  direction, so it is not used.
* GPS (``fix_topic``, ``sensor_msgs/NavSatFix``): latitude/longitude (deg → rad), altitude,
  ``status`` and the position covariance diagonal (``extra``: ``status``, ``var_n``,
  ``var_e``, ``var_d`` in m²; NavSatFix stores it in ENU order).  Fixes with status
  NO_FIX (-1) are dropped.  NavSatFix has no velocity: ``v_n`` is derived from the positions
  (local NED about the first fix, pymap3d) by central differences over
  ``gps_velocity_window_s`` (positions interpolated at t ± window/2, clamped at the ends;
  :func:`velocity_from_fixes`).  On the Husky bag (2.5 Hz, SBAS) fix-to-fix position noise is
  tens of cm while the rover moves 0.4 m per fix, so the derived speed is noisy: with the 2 s
  default its RMS difference to the wheel-odometry speed is about 0.22 m/s (0.33 m/s over
  neighbouring fixes).  The altitude wanders over 40 m on flat ground;
  ``vertical_velocity="zero"`` sets the down velocity to 0 instead of differencing it.
* Reference: the IMU's own ``orientation`` (its AHRS), which rotates imu_link vectors into a
  z-up world frame: ``C_nb = C_ned←enu · C_world←imu · FRD_FROM_IMU_LINKᵀ``.  Its roll and
  pitch are usable (the gravity it predicts matches the accelerometer to about 0.8 m/s² on
  average), its heading is not a true heading (an offset of 92°..144° to the GPS course that
  varies with the heading), so ``meta["reference_heading_valid"] = False``.  There is no
  magnetometer topic in the Husky bag, so no magnetometer stream.
"""

from __future__ import annotations

import datetime as _dt
from pathlib import Path

import numpy as np

from mponav.errors import ConfigError, LogFormatError
from mponav.io import _util
from mponav.log import GpsStream, ImuStream, ReferenceStream, SensorLog, sanitize
from mponav.rotation import C_nb_from_q_wxyz, q_canonical, q_wxyz_from_C_nb

__all__ = [
    "FRD_FROM_IMU_LINK",
    "looks_rosbag",
    "read_rosbag",
    "read_rosbag_odometry",
    "velocity_from_fixes",
]

#: Husky imu_link → body FRD, ``v_frd = FRD_FROM_IMU_LINK @ v_imu``: imu_link has +y up, -z
#: forward and +x right (checked against gravity and the wheel odometry, data README), so
#: forward = -z_imu, right = +x_imu, down = -y_imu.  A proper rotation (det +1).
FRD_FROM_IMU_LINK = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

#: NED ← ENU as a matrix (swap x and y, negate z).
_C_NED_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])

_INSTALL = 'reading ROS bags needs the rosbags package: pip install -e ".[ros]"'
_BAG_MAGIC = b"#ROSBAG V2.0"


def looks_rosbag(path) -> bool:
    """A ROS 1 bag: a ``.bag`` file starting with ``#ROSBAG V2.0``."""
    p = Path(path)
    if not p.is_file():
        return False
    try:
        with open(p, "rb") as fh:
            return fh.read(len(_BAG_MAGIC)) == _BAG_MAGIC
    except OSError:
        return False


def _rosbags():
    try:
        from rosbags.rosbag1 import Reader, ReaderError
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise ConfigError(_INSTALL) from None
    return Reader, ReaderError, get_typestore(Stores.ROS1_NOETIC)


def _stamp(header) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def _read_topics(path: Path, wanted: dict[str, str | None]) -> tuple[dict[str, list], list[str]]:
    """Deserialised messages of each wanted topic (``topic → expected type``) and the bag's topics."""
    Reader, ReaderError, typestore = _rosbags()
    out: dict[str, list] = {t: [] for t in wanted}
    try:
        with Reader(path) as reader:
            have = {c.topic: c.msgtype for c in reader.connections}
            for topic, msgtype in wanted.items():
                if topic in have and msgtype is not None and have[topic] != msgtype:
                    raise LogFormatError(path, f"topic {topic} is {have[topic]}, expected {msgtype}")
            conns = [c for c in reader.connections if c.topic in wanted]
            for conn, _t, raw in reader.messages(connections=conns):
                out[conn.topic].append(typestore.deserialize_ros1(raw, conn.msgtype))
    except LogFormatError:
        raise
    except (ReaderError, OSError, EOFError, KeyError, ValueError, IndexError) as e:
        raise LogFormatError(path, f"cannot read ROS bag ({type(e).__name__}: {e}); truncated?") from None
    return out, sorted(f"{t} ({m})" for t, m in have.items())


def _increasing(t: np.ndarray) -> tuple[np.ndarray, int]:
    """Indices keeping only samples later than every earlier kept one, and how many were dropped."""
    if len(t) == 0:
        return np.arange(0), 0
    keep = np.r_[True, t[1:] > np.maximum.accumulate(t)[:-1]]
    return np.flatnonzero(keep), int((~keep).sum())


def velocity_from_fixes(t, n, e, d, window_s: float) -> np.ndarray:
    """NED velocity (m/s) at each fix from local positions by central differences.

    The positions are interpolated at ``t ± window_s/2`` (clamped to the first and last fix),
    so at 1 Hz with a 2 s window this is the difference of the two neighbouring fixes.  A
    difference across a gap between fixes longer than ``1.5 * window_s`` is NaN.
    """
    t = np.asarray(t, dtype=float)
    if not window_s > 0:
        raise ConfigError(f"gps_velocity_window_s must be positive, got {window_s!r}")
    out = np.full((len(t), 3), np.nan)
    if len(t) < 2:
        return out
    h = 0.5 * window_s
    t1, t0 = np.minimum(t + h, t[-1]), np.maximum(t - h, t[0])
    span = t1 - t0
    # The fixes the two interpolations use: lo (last at or before t0) .. hi (first at or after t1).
    lo = np.clip(np.searchsorted(t, t0, side="right") - 1, 0, len(t) - 1)
    hi = np.clip(np.searchsorted(t, t1, side="left"), 0, len(t) - 1)
    gaps = np.diff(t)
    widest = np.array([gaps[a:b].max() if b > a else 0.0 for a, b in zip(lo, hi)])
    ok = (span > 0) & (widest <= 1.5 * window_s)
    for j, x in enumerate((n, e, d)):
        x = np.asarray(x, dtype=float)
        with np.errstate(invalid="ignore", divide="ignore"):
            v = (np.interp(t1, t, x) - np.interp(t0, t, x)) / span
        out[ok, j] = v[ok]
    return out


def _gps(msgs, path, meta, window_s, vertical_velocity, gps_rate_hz):
    import pymap3d

    t = np.array([_stamp(m.header) for m in msgs])
    idx, n_bad_t = _increasing(t)
    _util.count_skip(meta, "gps", n_bad_t)
    if n_bad_t:
        _util.add_note(meta, f"{n_bad_t} GPS fixes with duplicate or non-increasing stamps dropped")
    msgs = [msgs[i] for i in idx]
    status = np.array([m.status.status for m in msgs], dtype=float)
    fixed = status >= 0
    if not fixed.any():
        raise LogFormatError(path, "every NavSatFix has status NO_FIX")
    if (~fixed).any():
        _util.count_skip(meta, "gps", int((~fixed).sum()))
        _util.add_note(meta, f"{int((~fixed).sum())} NavSatFix messages with status NO_FIX dropped")
    msgs = [m for m, f in zip(msgs, fixed) if f]
    t, status = t[idx][fixed], status[fixed]
    lat = np.array([m.latitude for m in msgs], dtype=float)
    lon = np.array([m.longitude for m in msgs], dtype=float)
    alt = np.array([m.altitude for m in msgs], dtype=float)
    cov = np.array([np.asarray(m.position_covariance, dtype=float)[[0, 4, 8]] for m in msgs])
    ok = np.isfinite(lat) & np.isfinite(lon) & np.isfinite(alt)
    if not ok.any():
        raise LogFormatError(path, "every NavSatFix position is NaN")
    i0 = int(np.flatnonzero(ok)[0])
    n, e, d = pymap3d.geodetic2ned(lat, lon, alt, lat[i0], lon[i0], alt[i0])
    v_n = velocity_from_fixes(t[ok], n[ok], e[ok], d[ok], window_s)
    v_full = np.full((len(t), 3), np.nan)
    v_full[ok] = v_n
    if vertical_velocity == "zero":
        v_full[:, 2] = np.where(np.isfinite(v_full[:, 0]), 0.0, np.nan)
        _util.add_note(meta, "GPS vertical velocity set to 0")
    _util.add_note(meta, f"GPS velocity derived from position differences (central, over {window_s:g} s): "
                         "NavSatFix has no velocity")
    meta["gps_velocity"] = (f"central differences of the local NED positions over {window_s:g} s"
                            + ("; vertical set to 0" if vertical_velocity == "zero" else ""))
    meta["gps_altitude_reference"] = "NavSatFix altitude (ellipsoidal by the message definition; not checked)"
    keep = _util.decimate_indices(t, gps_rate_hz)
    rate = 1.0 / np.median(np.diff(t)) if len(t) > 1 else float("nan")
    every = "all samples" if gps_rate_hz is None else f"first sample in each {1 / gps_rate_hz:g} s"
    meta["gps_decimation"] = f"{every} (from {rate:.2g} Hz)"
    extra = {"status": status, "var_e": cov[:, 0], "var_n": cov[:, 1], "var_d": cov[:, 2]}
    return GpsStream(t[keep], np.radians(lat[keep]), np.radians(lon[keep]), alt[keep], v_full[keep],
                     {k: v[keep] for k, v in extra.items()})


def read_rosbag_odometry(path, topic: str = "/husky_velocity_controller/odom"):
    """Wheel odometry of a bag (``nav_msgs/Odometry``): ``(t, v_forward m/s, yaw_rate rad/s)``.

    ``yaw_rate`` is ``twist.angular.z`` as ROS gives it: about z up, positive counter-clockwise
    (the opposite sign of an FRD gyro's z).  For checks only; no estimator reads it.
    """
    path = Path(path)
    msgs, topics = _read_topics(path, {topic: "nav_msgs/msg/Odometry"})
    if not msgs[topic]:
        raise LogFormatError(path, f"no messages on topic {topic} (topics: {', '.join(topics)})")
    m = msgs[topic]
    t = np.array([_stamp(x.header) for x in m])
    v = np.array([x.twist.twist.linear.x for x in m], dtype=float)
    w = np.array([x.twist.twist.angular.z for x in m], dtype=float)
    idx, _ = _increasing(t)
    return t[idx], v[idx], w[idx]


def _odometry_check(t_imu, gyr_b, t_od, w_od) -> dict:
    """Correlation and gain of the FRD gyro z against the odometry yaw rate (z up): expect ≈ -1."""
    inside = (t_od >= t_imu[0]) & (t_od <= t_imu[-1])
    if inside.sum() < 10:
        return {"samples": int(inside.sum())}
    g = np.interp(t_od[inside], t_imu, gyr_b[:, 2])
    w = w_od[inside]
    r = float(np.corrcoef(g, w)[0, 1])
    gain = float(np.dot(g - g.mean(), w - w.mean()) / np.dot(w - w.mean(), w - w.mean()))
    return {"samples": int(inside.sum()), "r_gyro_z_frd_vs_odom_yaw_rate": r, "gain": gain}


def read_rosbag(
    path,
    *,
    imu_topic: str = "/imu/data",
    fix_topic: str | None = "/fix",
    odom_topic: str | None = None,
    mounting=None,
    gps_velocity_window_s: float = 2.0,
    vertical_velocity: str = "altitude-difference",
    gps_rate_hz: float | None = None,
) -> SensorLog:
    """Read a ROS 1 bag into a sanitized :class:`SensorLog` (see the module doc).

    ``mounting``: the IMU → FRD rotation (a frame name of :data:`mponav.io._util.BODY_FRAMES`
    or a 3×3 matrix with ``v_frd = M @ v_imu``); default :data:`FRD_FROM_IMU_LINK`.
    ``fix_topic=None`` reads no GPS.  ``odom_topic`` (e.g.
    ``"/husky_velocity_controller/odom"``) adds a check of the mounting against the wheel
    odometry to ``meta["odometry_check"]`` (nothing else reads it).  ``gps_rate_hz`` decimates
    the fixes (None keeps them all).
    """
    if vertical_velocity not in ("altitude-difference", "zero"):
        raise ConfigError(f"vertical_velocity must be 'altitude-difference' or 'zero', got {vertical_velocity!r}")
    path = Path(path)
    if not path.is_file():
        raise LogFormatError(path, "file not found")
    M = FRD_FROM_IMU_LINK.copy() if mounting is None else _util.body_frame_matrix(mounting, path)
    wanted: dict[str, str | None] = {imu_topic: "sensor_msgs/msg/Imu"}
    if fix_topic is not None:
        wanted[fix_topic] = "sensor_msgs/msg/NavSatFix"
    if odom_topic is not None:
        wanted[odom_topic] = "nav_msgs/msg/Odometry"
    msgs, topics = _read_topics(path, wanted)
    for topic in wanted:
        if not msgs[topic]:
            raise LogFormatError(path, f"no messages on topic {topic} (topics: {', '.join(topics)})")

    meta: dict = {
        "source": "rosbag",
        "format": "rosbag",
        "path": str(path),
        "name": path.stem,
        "units": {"t": "s", "gyr": "rad/s", "acc": "m/s^2"},
        "frames": {
            "body": "FRD",
            "nav": "NED",
            "sensor_to_body": ("imu_link → FRD: forward = -z, right = +x, down = -y (Husky)"
                               if mounting is None else f"v_frd = M @ v_imu, M = {M.tolist()}"),
            "reference": "IMU orientation (imu_link → z-up world) → C_nb = C_ned<-enu C_world<-imu M^T",
        },
        "time_base": "ROS header stamps (s since 1970, UTC)",
        "imu_topic": imu_topic,
        "vehicle": "rover",
        "sensor": "IMU of unknown model with its own AHRS orientation; NavSatFix GPS",
        "reference_kind": ("the IMU's own AHRS orientation: roll/pitch only; its heading is not "
                           "a true heading (not usable)"),
        "reference_heading_valid": False,
        "position_known": fix_topic is not None,
    }

    im = msgs[imu_topic]
    t = np.array([_stamp(m.header) for m in im])
    idx, n_bad_t = _increasing(t)
    if n_bad_t:
        _util.count_skip(meta, "imu", n_bad_t)
        _util.add_note(meta, f"{n_bad_t} IMU messages with duplicate or non-increasing stamps dropped")
    im = [im[i] for i in idx]
    t = t[idx]
    gyr = np.array([[m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z] for m in im], float)
    acc = np.array([[m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z] for m in im], float)
    q_xyzw = np.array([[m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w] for m in im], float)
    imu = ImuStream(t, gyr @ M.T, acc @ M.T)
    meta["date"] = _dt.datetime.fromtimestamp(float(t[0]), tz=_dt.timezone.utc).date().isoformat()
    meta["start_time_utc"] = _dt.datetime.fromtimestamp(float(t[0]), tz=_dt.timezone.utc).isoformat()
    meta["frame_id"] = im[0].header.frame_id

    ref = _reference(t, q_xyzw, M, meta)
    _util.add_note(meta, "no magnetometer topic: no magnetometer stream")
    _util.add_note(meta, "reference heading (the IMU's own AHRS) is not a true heading: score roll/pitch only")

    gps = None
    if fix_topic is not None:
        meta["gps_topic"] = fix_topic
        gps = _gps(msgs[fix_topic], path, meta, gps_velocity_window_s, vertical_velocity, gps_rate_hz)
    else:
        _util.add_note(meta, "no GPS read (fix_topic=None): position unknown")

    if odom_topic is not None:
        od = msgs[odom_topic]
        to = np.array([_stamp(m.header) for m in od])
        k, _ = _increasing(to)
        w = np.array([m.twist.twist.angular.z for m in od], dtype=float)[k]
        chk = _odometry_check(t, imu.gyr_b, to[k], w)
        chk["topic"] = odom_topic
        meta["odometry_check"] = chk
        r = chk.get("r_gyro_z_frd_vs_odom_yaw_rate")
        if r is not None and not r < -0.5:
            _util.add_note(meta, f"FRD gyro z vs odometry yaw rate (z up): r = {r:+.2f}, expected strongly "
                                 "negative; the IMU mounting may be wrong for this bag (mounting=...)")
    return sanitize(SensorLog(imu=imu, gps=gps, reference=ref, meta=meta), path)


def _reference(t, q_xyzw, M, meta) -> ReferenceStream | None:
    norm = np.linalg.norm(q_xyzw, axis=1)
    ok = np.isfinite(norm) & (norm > 0.5)  # an all-zero quaternion means "no orientation" in ROS
    if not ok.any():
        _util.add_note(meta, "the IMU messages carry no orientation: no reference")
        meta.pop("reference_kind", None)
        return None
    q = np.full((len(t), 4), np.nan)
    qw = q_xyzw[ok][:, [3, 0, 1, 2]] / norm[ok, None]
    C_wi = C_nb_from_q_wxyz(qw)
    C_nb = _C_NED_ENU @ C_wi @ M.T
    q[ok] = q_canonical(q_wxyz_from_C_nb(C_nb))
    return ReferenceStream(t, q, valid=ok)
