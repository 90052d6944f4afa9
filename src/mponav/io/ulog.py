"""PX4 ULog files (read with pyulog).

IMU: ``sensor_combined`` (``gyro_rad``, ``accelerometer_m_s2``; the accelerometer is
interpolated onto the gyro times when ``accelerometer_timestamp_relative`` is not 0), or
``sensor_gyro`` + ``sensor_accel``.  Magnetometer: ``sensor_combined.magnetometer_ga`` at
``timestamp + magnetometer_timestamp_relative`` (each sample once), else
``vehicle_magnetometer``, else ``sensor_mag``; gauss × 100 = µT.  GPS:
``vehicle_gps_position`` or ``sensor_gps`` with a 3-D fix (lat/lon 1e-7 deg or
``latitude_deg``; the ellipsoidal altitude when logged, else MSL with a note; ``vel_n_m_s``…).
Reference: ``vehicle_attitude.q`` — PX4 stores ``[w, x, y, z]`` rotating FRD body vectors
into NED, the package convention as is; it is PX4's own estimate, not ground truth.
PX4 topics are already in the body FRD frame.  Timestamps are µs since boot → s.
"""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import numpy as np

from mponav.errors import LogFormatError
from mponav.io import _util
from mponav.log import GpsStream, ImuStream, MagStream, ReferenceStream, SensorLog, sanitize
from mponav.rotation import q_normalize

__all__ = ["log_from_topics", "looks_ulog", "read_ulog"]

ULOG_MAGIC = b"ULog\x01\x12\x35"
#: PX4's RELATIVE_TIMESTAMP_INVALID marker in ``*_timestamp_relative`` fields.
RELATIVE_TIMESTAMP_INVALID = 2147483647
GAUSS_TO_UT = 100.0
_TOPICS = [
    "sensor_combined", "sensor_gyro", "sensor_accel", "vehicle_magnetometer", "sensor_mag",
    "vehicle_gps_position", "sensor_gps", "vehicle_attitude",
]


def looks_ulog(path) -> bool:
    p = Path(path)
    if not p.is_file():
        return False
    try:
        with open(p, "rb") as fh:
            return fh.read(len(ULOG_MAGIC)) == ULOG_MAGIC
    except OSError:
        return False


def _f(x) -> np.ndarray:
    """``x`` as float64.  A damaged file can hold signalling NaNs, whose cast raises
    "invalid": they become NaN, which the log's sanitiser drops and counts."""
    with np.errstate(invalid="ignore"):
        return np.asarray(x, dtype=float)


def _vec(d: dict, base: str, names=("[0]", "[1]", "[2]")):
    keys = [base + n for n in names]
    if not all(k in d for k in keys):
        return None
    return np.column_stack([_f(d[k]) for k in keys])


def _time_s(d: dict) -> np.ndarray:
    key = "timestamp_sample" if "timestamp_sample" in d else "timestamp"
    return np.asarray(d[key], dtype=np.int64) * 1e-6


def _ordered(t, *arrays, repairs=None, name=""):
    """Sort by time and drop repeated timestamps, counting both in ``repairs``."""
    idx, n_reordered, n_dup = _util.repair_time_order(t)
    if repairs is not None and (n_reordered or n_dup):
        repairs[name] = {"reordered": n_reordered, "duplicates_dropped": n_dup}
    return (np.asarray(t)[idx], *(np.asarray(a)[idx] for a in arrays))


def log_from_topics(topics: dict, path=None, *, gps_rate_hz: float | None = 1.0, info=None) -> SensorLog:
    """Build the log from ULog topics (name → dict of field arrays, pyulog's field naming)."""
    meta: dict = {
        "source": "ulog",
        "format": "ulog",
        "units": {"t": "s", "gyr": "rad/s", "acc": "m/s^2", "mag": "uT"},
        "frames": {"body": "FRD", "nav": "NED", "sensor_to_body": "PX4 topics are in body FRD already"},
    }
    repairs: dict = {}
    sc = topics.get("sensor_combined")
    imu = None
    mag = None
    if sc is not None and _vec(sc, "gyro_rad") is not None and _vec(sc, "accelerometer_m_s2") is not None:
        ts = np.asarray(sc["timestamp"], dtype=np.int64)
        gyr = _vec(sc, "gyro_rad")
        acc = _vec(sc, "accelerometer_m_s2")
        rel = np.asarray(sc.get("accelerometer_timestamp_relative", np.zeros(len(ts))), dtype=np.int64)
        bad = rel == RELATIVE_TIMESTAMP_INVALID
        t, gyr, acc, rel, bad = _ordered(ts * 1e-6, gyr, acc, rel, bad, repairs=repairs, name="imu")
        if bad.any():
            acc = acc.copy()
            acc[bad] = np.nan
        if (rel[~bad] != 0).any():
            ta = t + rel * 1e-6
            ok = ~bad
            acc = np.column_stack([np.interp(t, ta[ok], acc[ok, i], left=np.nan, right=np.nan) for i in range(3)])
            _util.add_note(meta, "accelerometer interpolated onto the gyro timestamps")
        imu = ImuStream(t, gyr, acc)
        meta["imu_topic"] = "sensor_combined"
        m = _vec(sc, "magnetometer_ga")
        if m is not None:
            mrel = np.asarray(sc.get("magnetometer_timestamp_relative", np.zeros(len(ts))), dtype=np.int64)
            ok = (mrel != RELATIVE_TIMESTAMP_INVALID) & np.isfinite(m).all(axis=1)
            tm = (ts[ok] + mrel[ok]) * 1e-6
            # Each magnetometer sample is repeated in every sensor_combined row until the next one.
            tm, m = _ordered(tm, m[ok], repairs=None)
            mag = MagStream(tm, m * GAUSS_TO_UT, "uT")
            meta["mag_topic"] = "sensor_combined"
    else:
        sg, sa = topics.get("sensor_gyro"), topics.get("sensor_accel")
        if sg is not None and _vec(sg, "", ("x", "y", "z")) is None:
            sg = None
        if sa is not None and _vec(sa, "", ("x", "y", "z")) is None:
            sa = None
        if sg is None or sa is None:
            bad = (info or {}).get("malformed_topics") or {}
            why = "".join(f"; {k} is unusable: {v}" for k, v in bad.items())
            raise LogFormatError(
                path, "no IMU topic: needs sensor_combined, or sensor_gyro and sensor_accel "
                f"(found: {', '.join(sorted(topics)) or 'no data'}){why}"
            )
        tg, gyr = _ordered(_time_s(sg), _vec(sg, "", ("x", "y", "z")), repairs=repairs, name="imu")
        ta, acc = _ordered(_time_s(sa), _vec(sa, "", ("x", "y", "z")), repairs=repairs, name="accel")
        acc = np.column_stack([np.interp(tg, ta, acc[:, i], left=np.nan, right=np.nan) for i in range(3)])
        imu = ImuStream(tg, gyr, acc)
        meta["imu_topic"] = "sensor_gyro + sensor_accel (accelerometer interpolated onto gyro times)"
    if mag is None:
        vm = topics.get("vehicle_magnetometer")
        sm = topics.get("sensor_mag")
        if vm is not None and _vec(vm, "magnetometer_ga") is not None:
            tm, m = _ordered(_time_s(vm), _vec(vm, "magnetometer_ga"), repairs=repairs, name="mag")
            mag, meta["mag_topic"] = MagStream(tm, m * GAUSS_TO_UT, "uT"), "vehicle_magnetometer"
        elif sm is not None and _vec(sm, "", ("x", "y", "z")) is not None:
            tm, m = _ordered(_time_s(sm), _vec(sm, "", ("x", "y", "z")), repairs=repairs, name="mag")
            mag, meta["mag_topic"] = MagStream(tm, m * GAUSS_TO_UT, "uT"), "sensor_mag (uncalibrated)"
        else:
            _util.add_note(meta, "no magnetometer topic: no magnetometer stream")

    gps = _gps(topics, meta, repairs, gps_rate_hz)
    ref = None
    va = topics.get("vehicle_attitude")
    if va is not None and _vec(va, "q", ("[0]", "[1]", "[2]", "[3]")) is not None:
        tq, q = _ordered(_time_s(va), _vec(va, "q", ("[0]", "[1]", "[2]", "[3]")), repairs=repairs, name="reference")
        # float32 in the log: unit only to ~1e-7; a zero or non-finite quaternion (a corrupted
        # record) has no direction: NaN, skipped in scoring like a lost reference sample
        with np.errstate(over="ignore", invalid="ignore"):
            norm = np.linalg.norm(np.asarray(q, dtype=float), axis=1)
        bad = ~(np.isfinite(norm) & (norm > 0.0))
        q = np.asarray(q, dtype=float).copy()
        q[bad] = np.nan
        q[~bad] = q_normalize(q[~bad])
        if bad.any():
            _util.add_note(meta, f"vehicle_attitude: {int(bad.sum())} quaternion(s) of zero or non-finite "
                           "length treated as missing")
        ref = ReferenceStream(tq, q)
        meta["reference_kind"] = "PX4 onboard estimate (vehicle_attitude), not ground truth"
        meta["heading_reference"] = "true" if gps is not None else "magnetic"
        if gps is None:
            meta["heading_reference_why"] = "no GPS: the declination was unknown to PX4"
    meta["position_known"] = gps is not None
    if not meta["position_known"]:
        _util.add_note(meta, "no GPS topic: position unknown")
    if repairs:
        meta["timestamp_repairs"] = repairs
    if info:
        info = dict(info)
        for n in info.pop("notes", None) or []:
            _util.add_note(meta, n)
        meta.update(info)
    log = SensorLog(imu=imu, mag=mag, gps=gps, reference=ref, meta=meta)
    return sanitize(log, path)


def _gps(topics, meta, repairs, gps_rate_hz):
    name = "vehicle_gps_position" if "vehicle_gps_position" in topics else (
        "sensor_gps" if "sensor_gps" in topics else None)
    if name is None:
        return None
    g = topics[name]
    n = len(g["timestamp"])
    if "latitude_deg" in g and "longitude_deg" in g:
        lat, lon = _f(g["latitude_deg"]), _f(g["longitude_deg"])
    elif "lat" in g and "lon" in g:
        lat, lon = _f(g["lat"]) * 1e-7, _f(g["lon"]) * 1e-7
    else:
        return None
    if "altitude_ellipsoid_m" in g:
        alt, alt_ref = _f(g["altitude_ellipsoid_m"]), "ellipsoid"
    elif "alt_ellipsoid" in g and np.any(np.asarray(g["alt_ellipsoid"]) != 0):
        alt, alt_ref = _f(g["alt_ellipsoid"]) * 1e-3, "ellipsoid"
    elif "altitude_msl_m" in g:
        alt, alt_ref = _f(g["altitude_msl_m"]), "MSL"
    else:
        alt, alt_ref = _f(g.get("alt", np.full(n, np.nan))) * 1e-3, "MSL"
    v = _vec(g, "vel_", ("n_m_s", "e_m_s", "d_m_s"))
    if v is None:
        v = np.full((n, 3), np.nan)
    else:
        vvalid = np.asarray(g.get("vel_ned_valid", np.ones(n)), dtype=bool)
        v[~vvalid] = np.nan
    fix = np.asarray(g.get("fix_type", np.full(n, 3)), dtype=int)
    ok = fix >= 3
    if not ok.any():
        _util.add_note(meta, f"{name}: no sample with a 3-D fix; GPS not used")
        return None
    t, lat, lon, alt, v = _ordered(_time_s(g)[ok], lat[ok], lon[ok], alt[ok], v[ok], repairs=repairs, name="gps")
    keep = _util.decimate_indices(t, gps_rate_hz)
    meta["gps_topic"] = name
    meta["gps_altitude_reference"] = alt_ref
    meta["gps_decimation"] = "all samples" if gps_rate_hz is None else f"first sample in each {1 / gps_rate_hz:g} s"
    if alt_ref == "MSL":
        _util.add_note(meta, "GPS altitude is above mean sea level, not the ellipsoid")
    return GpsStream(t[keep], np.radians(lat[keep]), np.radians(lon[keep]), alt[keep], v[keep])


def read_ulog(path, *, gps_rate_hz: float | None = 1.0) -> SensorLog:
    """Read a PX4 ULog file into a sanitized :class:`SensorLog`."""
    path = Path(path)
    if not path.is_file():
        raise LogFormatError(path, "file not found")
    if not looks_ulog(path):
        raise LogFormatError(path, "not a ULog file (the file does not start with the ULog magic bytes)")
    printed = io.StringIO()  # pyulog prints its warnings to stdout: they become notes
    try:
        from pyulog import ULog

        with contextlib.redirect_stdout(printed):
            u = ULog(str(path), _TOPICS)
    except Exception as e:
        raise LogFormatError(path, f"cannot parse ULog ({type(e).__name__}: {' '.join(str(e).split())[:200]})") from None
    topics, malformed = {}, {}
    notes = _pyulog_notes(printed.getvalue())
    for d in sorted(u.data_list, key=lambda d: d.multi_id):
        if d.name in topics:
            continue  # the first instance of each topic
        why = _malformed(d.data)
        if why:
            notes.append(f"topic {d.name} not used: {why} (corrupted format definitions?)")
            malformed[d.name] = why
            continue
        topics[d.name] = d.data
    info = {
        "path": str(path),
        "name": path.stem,
        "sensor": " ".join(str(u.msg_info_dict.get(k, "")) for k in ("sys_name", "ver_hw")).strip() or "PX4",
        "px4_version": str(u.msg_info_dict.get("ver_sw", "")),
    }
    if u.file_corruption:
        info["file_corruption"] = True
        notes.append("the file is corrupted: pyulog skipped the damaged parts (to the next sync "
                     "marker), so samples may be missing")
    end = _end_inside_message(path)
    if end is not None:
        notes.append(f"the file ends inside a message (byte {end[0]} of a {end[1]}-byte message "
                     "that would end past the end of the file): it is cut short (logging stopped "
                     "abruptly, or an incomplete copy); the data up to there are used")
    if notes:
        info["notes"] = notes
    if malformed:
        info["malformed_topics"] = malformed
    return log_from_topics(topics, path, gps_rate_hz=gps_rate_hz, info=info)


def _malformed(data: dict) -> str | None:
    """Why a topic's field arrays cannot be used (no ``timestamp``, fields of unequal length), or None."""
    if not isinstance(data, dict) or "timestamp" not in data:
        return "it has no timestamp field"
    lengths = {len(np.asarray(v).reshape(-1)) for v in data.values()}
    if len(lengths) > 1:
        return "its fields have different lengths"
    return None


#: ULog message types (the one-letter codes of the file format's message headers).
_MESSAGE_TYPES = frozenset(b"BFIMPQALRDCSO")


def _end_inside_message(path: Path):
    """``(offset, size)`` of a last message that runs past the end of the file, or None when
    the messages end exactly at the end (or the walk meets an unknown message: corrupted,
    which pyulog reports itself).  Walks the 3-byte message headers after the 16-byte file
    header."""
    data = path.read_bytes()
    pos, n = 16, len(data)
    while pos + 3 <= n:
        size = data[pos] | (data[pos + 1] << 8)
        if data[pos + 2] not in _MESSAGE_TYPES:
            return None
        end = pos + 3 + size
        if end > n:
            return (pos, size + 3)
        pos = end
    return (pos, 3) if pos < n else None


def _pyulog_notes(text: str) -> list[str]:
    """pyulog's printed lines as notes, each kind once with a count (its messages carry
    offsets and ids, e.g. "no subscription found for message id 85")."""
    kinds: dict[str, list[str]] = {}
    for line in text.splitlines():
        line = " ".join(line.split())
        if line:
            kinds.setdefault(re.sub(r"\d+", "N", line), []).append(line)
    out = []
    for lines in kinds.values():
        more = f" ({len(lines) - 1} more like it)" if len(lines) > 1 else ""
        out.append(f"pyulog: {lines[0][:200]}{more}")
    return out
