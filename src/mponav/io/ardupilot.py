"""ArduPilot DataFlash logs (``.bin``), read with pymavlink's ``DFReader``.

Messages used (the sensor instance is field ``I``; logs older than ArduPilot 4.0 use
``IMU2``/``MAG2``/``GPS2`` instead and are read the same way):

- ``IMU``: ``GyrX/Y/Z`` rad/s and ``AccX/Y/Z`` m/s² (specific force), body FRD (the board
  and sensor orientations are already applied).  These are the low-pass-filtered samples at
  the logging rate (25 Hz in the UoB logs), not integrated deltas.  Rows flagged unhealthy
  (``GH``/``AH`` = 0) become NaN and are dropped by :func:`~mponav.log.sanitize`.
- ``MAG``: ``MagX/Y/Z`` milligauss, body FRD, already calibrated by the autopilot (offsets
  ``OfsX/Y/Z``, soft-iron ``COMPASS_DIA/ODI`` and motor compensation ``MOX/Y/Z`` applied);
  mG × 0.1 = µT.  Rows with ``Health`` = 0 are dropped.
- ``GPS``: fixes with ``Status`` ≥ 3 (3-D).  ``Lat``/``Lng`` deg → rad; ``Alt`` is above mean
  sea level, turned into the ellipsoidal height with ``GPA.Und`` (ArduPilot's undulation is
  MSL − ellipsoid) when logged; velocity NED from ``Spd``, ``GCrs`` and ``VZ``:
  ``vn = Spd cos GCrs``, ``ve = Spd sin GCrs``, ``vd = VZ``.  ``VZ`` is positive down
  (ArduPilot logs ``velocity.z`` of its NED GPS velocity; checked on the UoB logs: VZ
  against the rate of the GPS altitude has slope -1.01 / -1.00, r = -0.997).
  ``extra``: ``speed`` (m/s), ``course`` (rad), ``satellites``, ``hdop`` and, from ``GPA``,
  ``h_acc``/``v_acc``/``s_acc``.  ``gps_rate_hz`` keeps, for every whole period of GPS time
  (``GWk``/``GMS``), the fix nearest to it if it is within half a logged interval (1.0
  emulates a 1 Hz receiver; a missing whole-second fix leaves a gap).
- ``ATT``: ``Roll``/``Pitch``/``Yaw`` deg (z-y-x, yaw true) → the reference quaternion.  It is
  ArduPilot's own estimate (EKF3, primary core), not ground truth.

Time is ``TimeUS`` (µs since boot) in s, not shifted (as the ULog reader).  Samples whose
``TimeUS`` does not increase within a stream are dropped and counted in a note.  Metadata:
``vehicle`` (multirotor / helicopter / fixed-wing / rover / unknown, from the firmware string
and ``FRAME_CLASS``), ``firmware``, ``board``, ``frame``, ``date`` and ``start_time_utc`` (from
GPS time), ``declination_rad`` from ``PARM COMPASS_DEC`` (with ``COMPASS_AUTODEC`` said in
``declination_source``).  A file that ends inside a message (a log cut short, or a download
that stopped) is read up to its last complete message, with a note.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import io
import math
import os
import re
import sys
import tempfile
from pathlib import Path

import numpy as np

from mponav.errors import ConfigError, LogFormatError
from mponav.io import _util
from mponav.log import GpsStream, ImuStream, MagStream, ReferenceStream, SensorLog, sanitize
from mponav.rotation import q_wxyz_from_euler

__all__ = ["DATAFLASH_MAGIC", "gps_time_to_utc", "looks_ardupilot", "read_ardupilot"]

#: A DataFlash log starts with an FMT message: head bytes 0xA3 0x95, then type 0x80 (FMT).
DATAFLASH_MAGIC = b"\xa3\x95\x80"
MILLIGAUSS_TO_UT = 0.1
GPS_EPOCH = _dt.datetime(1980, 1, 6, tzinfo=_dt.timezone.utc)
#: (first UTC day with this offset, GPS − UTC in s); the offset is 0 before 1981-07-01.
_GPS_LEAP = [
    ("1981-07-01", 1), ("1982-07-01", 2), ("1983-07-01", 3), ("1985-07-01", 4),
    ("1988-01-01", 5), ("1990-01-01", 6), ("1991-01-01", 7), ("1992-07-01", 8),
    ("1993-07-01", 9), ("1994-07-01", 10), ("1996-01-01", 11), ("1997-07-01", 12),
    ("1999-01-01", 13), ("2006-01-01", 14), ("2009-01-01", 15), ("2012-07-01", 16),
    ("2015-07-01", 17), ("2017-01-01", 18),
]
#: ArduCopter FRAME_CLASS values of traditional helicopters (HELI, HELI_DUAL, HELI_QUAD).
_HELI_FRAME_CLASSES = {6, 11, 13}
_FIRMWARE_RE = re.compile(r"^(Ardu\w+|APM:\w+|APMrover2|Rover|Blimp|AntennaTracker)\b.*V?\d+\.\d+")

# Message names read (old logs number the instances in the name: IMU2 is instance 1).
_IMU, _MAG, _GPS, _GPA = ("IMU", "IMU2", "IMU3"), ("MAG", "MAG2", "MAG3"), ("GPS", "GPS2"), ("GPA", "GPA2")
_TYPES = [*_IMU, *_MAG, *_GPS, *_GPA, "ATT", "MSG", "PARM", "VER"]
_FIELDS = {
    "IMU": ("GyrX", "GyrY", "GyrZ", "AccX", "AccY", "AccZ", "GH", "AH"),
    "MAG": ("MagX", "MagY", "MagZ", "Health"),
    "GPS": ("Status", "GWk", "GMS", "NSats", "HDop", "Lat", "Lng", "Alt", "Spd", "GCrs", "VZ"),
    "GPA": ("HAcc", "VAcc", "SAcc", "VV", "Und"),
    "ATT": ("Roll", "Pitch", "Yaw", "AEKF"),
}


def looks_ardupilot(path) -> bool:
    """A file that starts with the DataFlash FMT header, or any ``.bin`` file (so that a
    ``.bin`` that is not a DataFlash log gets this reader's precise error)."""
    p = Path(path)
    if not p.is_file():
        return False
    if p.suffix.lower() == ".bin":
        return True
    try:
        with open(p, "rb") as fh:
            return fh.read(len(DATAFLASH_MAGIC)) == DATAFLASH_MAGIC
    except OSError:
        return False


def gps_time_to_utc(week: int, ms: float) -> _dt.datetime:
    """UTC of a GPS time (week number since 1980-01-06, ms of the week), leap seconds removed."""
    gps = GPS_EPOCH + _dt.timedelta(weeks=int(week), milliseconds=float(ms))
    leap = 0
    for day, n in _GPS_LEAP:
        if gps - _dt.timedelta(seconds=n) >= _dt.datetime.fromisoformat(day + "T00:00:00+00:00"):
            leap = n
    return gps - _dt.timedelta(seconds=leap)


def _instance(msg, name: str) -> int:
    i = getattr(msg, "I", None)
    if i is not None:
        return int(i)
    return int(name[-1]) - 1 if name[-1].isdigit() else 0


def _time_us(msg) -> int | None:
    t = getattr(msg, "TimeUS", None)
    if t is None:
        t = getattr(msg, "TimeMS", None)  # logs from before 2015
        return None if t is None else int(t) * 1000
    return int(t)


@contextlib.contextmanager
def _c_stderr_to(sink: io.StringIO):
    """Capture file descriptor 2 too: pymavlink's C indexer prints one "bad header" line per
    corrupt byte straight to it."""
    fd = 2  # the C code writes to descriptor 2 whatever sys.stderr is
    try:
        saved = os.dup(fd)
    except OSError:  # no descriptor 2 at all
        yield
        return
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        with contextlib.suppress(Exception):
            sys.stderr.flush()
        os.dup2(tmp.fileno(), fd)
        try:
            yield
        finally:
            os.dup2(saved, fd)
            os.close(saved)
            tmp.seek(0)
            sink.write(tmp.read().decode("utf-8", "replace"))


def _read_messages(path: Path):
    """(rows per (base type, instance), params, texts, firmware, reader facts); pymavlink's
    warnings on stderr are captured (they are summarised in a note)."""
    try:
        from pymavlink import DFReader
    except ImportError:  # pragma: no cover - pymavlink is a dependency
        raise LogFormatError(path, "reading ArduPilot logs needs pymavlink (pip install pymavlink)") from None
    rows: dict = {}
    params: dict = {}
    texts: list[str] = []
    firmware = None
    err = io.StringIO()
    with _c_stderr_to(err), contextlib.redirect_stderr(err), contextlib.redirect_stdout(err):
        try:
            r = DFReader.DFReader_binary(str(path), zero_time_base=False)
        except Exception as e:
            raise LogFormatError(path, f"cannot parse the DataFlash log ({type(e).__name__}: {e})") from None
        try:
            while True:
                m = r.recv_match(type=_TYPES, strict=True)
                if m is None:
                    break
                name = m.get_type()
                if name == "PARM":
                    params[str(m.Name)] = float(m.Value)
                    continue
                if name == "MSG":
                    texts.append(str(m.Message))
                    continue
                if name == "VER":
                    firmware = firmware or (str(getattr(m, "FWS", "")) or None)
                    continue
                t = _time_us(m)
                if t is None:
                    continue
                base = name.rstrip("23")
                fields = _FIELDS[base]
                rows.setdefault((base, _instance(m, name)), []).append(
                    (t, *(_num(getattr(m, f, np.nan)) for f in fields))
                )
        except Exception as e:
            raise LogFormatError(path, f"cannot parse the DataFlash log ({type(e).__name__}: {e})") from None
        facts = _file_end(r)
        with contextlib.suppress(Exception):
            r.data_map.close()
            r.filehandle.close()
    warnings = [ln for ln in err.getvalue().splitlines() if ln.strip()]
    facts["reader_warnings"] = warnings
    return rows, params, texts, firmware, facts


def _num(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def _file_end(r) -> dict:
    """Where the last message starts and whether it is complete (from pymavlink's index)."""
    out = {"size": int(r.data_len), "last_start": None, "last_end": None, "last_type": None}
    offsets = getattr(r, "offsets", None)
    if offsets is None:
        return out
    best = -1
    for mtype, offs in enumerate(offsets):
        if len(offs) and mtype in r.formats and int(offs[-1]) > best:
            best = int(offs[-1])
            out.update(last_start=best, last_end=best + int(r.formats[mtype].len),
                       last_type=r.formats[mtype].name)
    return out


def _increasing(t, name: str, meta: dict) -> np.ndarray:
    """Mask keeping samples whose time is later than every earlier one (counted in a note)."""
    t = np.asarray(t, dtype=np.int64)
    keep = np.ones(len(t), dtype=bool)
    if len(t) > 1:
        keep[1:] = t[1:] > np.maximum.accumulate(t)[:-1]
    n = int((~keep).sum())
    if n:
        meta.setdefault("timestamp_repairs", {})[name] = {"non_increasing_dropped": n}
        _util.add_note(meta, f"{n} {name} sample(s) with a repeated or decreasing TimeUS dropped")
    return keep


def _pick(rows: dict, base: str, instance: int, path, what: str, required: bool):
    have = sorted(i for b, i in rows if b == base)
    if not have:
        if required:
            raise LogFormatError(path, f"no {base} messages: no {what} data in this log")
        return None
    if instance not in have:
        raise ConfigError(
            f"{path}: no {base} instance {instance} ({what}); the log has instance(s) "
            + ", ".join(map(str, have))
        )
    return np.array(rows[(base, instance)], dtype=float)


def _vehicle(firmware: str | None, params: dict) -> str:
    fw = (firmware or "").lower()
    if "copter" in fw or "heli" in fw:
        fc = params.get("FRAME_CLASS")
        return "helicopter" if ("heli" in fw or (fc is not None and int(fc) in _HELI_FRAME_CLASSES)) else "multirotor"
    if "plane" in fw:
        return "fixed-wing"
    if "rover" in fw:
        return "rover"
    return "unknown"


def _gps_stream(g: np.ndarray, gpa: np.ndarray | None, meta: dict, gps_rate_hz, instance: int):
    cols = {f: i + 1 for i, f in enumerate(_FIELDS["GPS"])}
    ok = g[:, cols["Status"]] >= 3
    if not ok.any():
        _util.add_note(meta, f"GPS{instance}: no fix with Status >= 3 (3-D); GPS not used")
        return None
    n_bad = int((~ok).sum())
    if n_bad:
        _util.add_note(meta, f"{n_bad} GPS message(s) without a 3-D fix (Status < 3) dropped")
    g = g[ok]
    g = g[_increasing(g[:, 0], "gps", meta)]
    t_us = g[:, 0]
    spd, crs = g[:, cols["Spd"]], np.radians(g[:, cols["GCrs"]])
    v_n = np.column_stack([spd * np.cos(crs), spd * np.sin(crs), g[:, cols["VZ"]]])
    alt = g[:, cols["Alt"]].copy()
    extra = {"speed": spd, "course": crs, "satellites": g[:, cols["NSats"]], "hdop": g[:, cols["HDop"]]}
    alt_ref = "MSL"
    if gpa is not None and len(gpa):
        # GPA is logged with the same TimeUS as its GPS message.
        idx = np.searchsorted(gpa[:, 0], t_us)
        idx = np.clip(idx, 0, len(gpa) - 1)
        hit = gpa[idx, 0] == t_us
        a = np.where(hit[:, None], gpa[idx, 1:], np.nan)
        acols = {f: i for i, f in enumerate(_FIELDS["GPA"])}
        for key, f in (("h_acc", "HAcc"), ("v_acc", "VAcc"), ("s_acc", "SAcc")):
            extra[key] = a[:, acols[f]]
        und = a[:, acols["Und"]]
        if hit.all() and np.isfinite(und).all() and (und != 0).any():
            alt = alt - und  # ArduPilot's undulation is MSL − ellipsoid
            alt_ref = "ellipsoid"
            _util.add_note(meta, f"GPS altitude converted from MSL to the ellipsoid with GPA.Und "
                                 f"(MSL − ellipsoid, median {np.median(und):+.2f} m)")
        vv = a[:, acols["VV"]]
        no_vz = hit & (vv == 0)
        if no_vz.any():
            v_n[no_vz, 2] = np.nan
            _util.add_note(meta, f"{int(no_vz.sum())} GPS fix(es) without a vertical velocity (GPA.VV = 0): vd is NaN")
    if alt_ref == "MSL":
        _util.add_note(meta, "GPS altitude is above mean sea level, not the ellipsoid (no GPA.Und in the log)")
    keep = _decimate_gps_time(g[:, cols["GWk"]], g[:, cols["GMS"]], t_us * 1e-6, gps_rate_hz)
    if gps_rate_hz is None:
        meta["gps_decimation"] = f"all samples (as logged, {_rate(t_us):.3g} Hz)"
    else:
        meta["gps_decimation"] = (f"the fix nearest to each whole {1 / gps_rate_hz:g} s of GPS time "
                                  f"(from {_rate(t_us):.3g} Hz)")
    meta["gps_altitude_reference"] = alt_ref
    meta["gps_message"] = f"GPS instance {instance}"
    return GpsStream(
        t_us[keep] * 1e-6, np.radians(g[keep, cols["Lat"]]), np.radians(g[keep, cols["Lng"]]),
        alt[keep], v_n[keep], {k: v[keep] for k, v in extra.items()},
    )


def _rate(t_us) -> float:
    return (len(t_us) - 1) / ((t_us[-1] - t_us[0]) * 1e-6) if len(t_us) > 1 and t_us[-1] > t_us[0] else float("nan")


def _decimate_gps_time(week, ms, t_s, rate_hz) -> np.ndarray:
    """Indices of the fixes nearest to each whole ``1/rate_hz`` of GPS time (TimeUS if no GPS time)."""
    n = len(t_s)
    if rate_hz is None or n == 0:
        return np.arange(n)
    if not rate_hz > 0:
        raise ConfigError(f"gps_rate_hz must be positive or None, got {rate_hz!r}")
    gt = np.asarray(week, float) * 604800.0 + np.asarray(ms, float) * 1e-3
    if not (np.isfinite(gt).all() and (gt > 0).all() and (np.diff(gt) > 0).all()):
        gt = np.asarray(t_s, float)
    x = gt * rate_hz
    k = np.round(x)
    dist = np.abs(x - k) / rate_hz  # s from the whole period
    # Per whole period k, the fix with the smallest distance (the first on a tie), and only if
    # it is within half a logged interval: a missing whole-second fix leaves a gap, as a 1 Hz
    # receiver's dropout would, instead of a fix 0.4 s off.
    tol = 0.5 * float(np.median(np.diff(gt))) + 1e-3 if n > 1 else np.inf
    order = np.lexsort((dist, k))
    first = np.r_[True, k[order][1:] != k[order][:-1]]
    pick = order[first]
    return np.sort(pick[dist[pick] <= tol])


def _declination(params: dict, meta: dict) -> None:
    if "COMPASS_DEC" not in params:
        return
    d = float(params["COMPASS_DEC"])
    auto = params.get("COMPASS_AUTODEC")
    meta["declination_rad"] = d
    if auto is not None and int(auto) == 0:
        src = "PARM COMPASS_DEC set by the user (COMPASS_AUTODEC = 0)"
    elif auto is not None:
        src = ("PARM COMPASS_DEC, computed by the autopilot from its own world magnetic model table "
               "at its GPS position (COMPASS_AUTODEC = 1)")
    else:
        src = "PARM COMPASS_DEC (COMPASS_AUTODEC not logged)"
    meta["declination_source"] = src
    _util.add_note(meta, f"declination {math.degrees(d):+.2f}° from {src}")


def _end_notes(facts: dict, meta: dict) -> None:
    size, start, end = facts["size"], facts["last_start"], facts["last_end"]
    if start is not None and end is not None:
        if end > size:
            _util.add_note(
                meta, f"the file ends early, inside its last message ({facts['last_type']}): the last "
                f"{size - start} of {size} bytes were not parsed (file cut short)")
            meta["unparsed_bytes"] = size - start
        elif end < size:
            _util.add_note(meta, f"{size - end} bytes after the last complete message were not parsed")
            meta["unparsed_bytes"] = size - end
        else:
            meta["unparsed_bytes"] = 0
    bad = [w for w in facts.get("reader_warnings", []) if "bad header" in w]
    if bad:
        # one line per skipped byte, from the indexer: "bad header 0x0000 at 1000048"
        _util.add_note(meta, f"{len(bad)} corrupt byte(s) inside the file skipped by the reader "
                             f"(the first: {bad[0].strip()[:60]}); the messages there are lost")
        meta["corrupt_bytes_skipped"] = len(bad)


def read_ardupilot(
    path,
    *,
    imu_instance: int = 0,
    mag_instance: int = 0,
    gps_instance: int = 0,
    gps_rate_hz: float | None = None,
) -> SensorLog:
    """Read an ArduPilot DataFlash ``.bin`` log into a sanitized :class:`SensorLog`.

    ``imu_instance``/``mag_instance``/``gps_instance`` pick the sensor (field ``I``);
    ``gps_rate_hz`` decimates the GPS to the fix nearest each whole period of GPS time
    (None: every fix as logged).
    """
    path = Path(path)
    if not path.is_file():
        raise LogFormatError(path, "file not found")
    with open(path, "rb") as fh:
        head = fh.read(len(DATAFLASH_MAGIC))
    if not head:
        raise LogFormatError(path, "empty file")
    if head != DATAFLASH_MAGIC:
        raise LogFormatError(
            path, f"not an ArduPilot DataFlash log (expected it to start with the FMT header "
            f"bytes a3 95 80, found {head.hex(' ')})")
    rows, params, texts, firmware, facts = _read_messages(path)
    meta: dict = {
        "source": "ardupilot",
        "format": "ardupilot",
        "path": str(path),
        "name": path.stem,
        "units": {"t": "s", "gyr": "rad/s", "acc": "m/s^2", "mag": "uT"},
        "frames": {"body": "FRD", "nav": "NED",
                   "sensor_to_body": "ArduPilot logs IMU and MAG in body FRD already "
                                     "(AHRS_ORIENTATION and COMPASS_ORIENT applied)"},
    }
    _end_notes(facts, meta)

    imu_rows = _pick(rows, "IMU", imu_instance, path, "IMU", required=True)
    imu_rows = imu_rows[_increasing(imu_rows[:, 0], "imu", meta)]
    gyr, acc = imu_rows[:, 1:4].copy(), imu_rows[:, 4:7].copy()
    unhealthy = (imu_rows[:, 7] == 0) | (imu_rows[:, 8] == 0)
    if unhealthy.any():
        gyr[unhealthy] = np.nan
        acc[unhealthy] = np.nan
        _util.add_note(meta, f"{int(unhealthy.sum())} IMU sample(s) flagged unhealthy (GH/AH = 0) dropped")
    imu = ImuStream(imu_rows[:, 0] * 1e-6, gyr, acc)
    meta["imu_message"] = f"IMU instance {imu_instance}"
    filt = [f"{k} {params[k]:g} Hz" for k in ("INS_GYRO_FILTER", "INS_ACCEL_FILTER") if k in params]
    _util.add_note(
        meta, f"IMU: the low-pass-filtered gyro/accelerometer sampled at the logging rate "
        f"({_rate(imu_rows[:, 0]):.3g} Hz){' (' + ', '.join(filt) + ')' if filt else ''}, "
        "not integrated delta angles/velocities")

    mag = None
    mag_rows = _pick(rows, "MAG", mag_instance, path, "magnetometer", required=False)
    if mag_rows is None:
        _util.add_note(meta, "no MAG messages: no magnetometer stream")
    else:
        mag_rows = mag_rows[_increasing(mag_rows[:, 0], "mag", meta)]
        m = mag_rows[:, 1:4] * MILLIGAUSS_TO_UT
        bad = mag_rows[:, 4] == 0
        if bad.any():
            m = m.copy()
            m[bad] = np.nan
            _util.add_note(meta, f"{int(bad.sum())} MAG sample(s) flagged unhealthy dropped")
        mag = MagStream(mag_rows[:, 0] * 1e-6, m, "uT")
        meta["mag_message"] = f"MAG instance {mag_instance}"
        _util.add_note(meta, "MAG is already calibrated by the autopilot (offsets OfsX/Y/Z, COMPASS_DIA/ODI "
                             "soft-iron and motor compensation MOX/Y/Z applied); milligauss × 0.1 = µT")

    gps = None
    g_rows = _pick(rows, "GPS", gps_instance, path, "GPS", required=False)
    if g_rows is not None:
        gpa = rows.get(("GPA", gps_instance))
        gpa = None if gpa is None else np.array(gpa, dtype=float)
        gps = _gps_stream(g_rows, gpa, meta, gps_rate_hz, gps_instance)
        fix = g_rows[g_rows[:, 1] >= 3]
        if len(fix) and fix[0, 2] > 0:
            utc0 = gps_time_to_utc(int(fix[0, 2]), fix[0, 3])
            boot = utc0 - _dt.timedelta(microseconds=int(fix[0, 0]))  # UTC at TimeUS = 0
            start = boot + _dt.timedelta(seconds=float(imu.t[0]))
            meta["date"] = start.date().isoformat()
            meta["start_time_utc"] = start.isoformat(timespec="seconds").replace("+00:00", "Z")
    meta["position_known"] = gps is not None
    if gps is None:
        _util.add_note(meta, "no GPS fix in the log: position unknown")

    ref = None
    att = rows.get(("ATT", 0))
    if att:
        a = np.array(att, dtype=float)
        a = a[_increasing(a[:, 0], "reference", meta)]
        q = q_wxyz_from_euler(np.radians(a[:, 1:4]))
        ref = ReferenceStream(a[:, 0] * 1e-6, q)
        kinds = {int(k) for k in a[:, 4] if np.isfinite(k)}
        ekf = {3: "EKF3", 2: "EKF2", 0: "DCM", 11: "external AHRS"}
        src = "/".join(ekf.get(k, f"AHRS type {k}") for k in sorted(kinds)) or "EKF"
        meta["reference_kind"] = f"ArduPilot onboard estimate (ATT, {src} primary core), not ground truth"
        meta["heading_reference"] = "true"
        if 0 in kinds and len(kinds) > 1:
            _util.add_note(meta, "the ATT reference falls back to DCM (AEKF = 0) in part of the log")
    else:
        _util.add_note(meta, "no ATT messages: no reference attitude")

    fw_text = firmware or next((s for s in texts if _FIRMWARE_RE.match(s)), None)
    meta["firmware"] = fw_text or "unknown"
    meta["vehicle"] = _vehicle(fw_text, params)
    frame = next((s.split(":", 1)[1].strip() for s in texts if s.startswith("Frame:")), None)
    if frame:
        meta["frame"] = frame
    board = next((s.split()[0] for s in texts if re.match(r"^\w+ [0-9A-F]{8} [0-9A-F]{8}", s)), None)
    if board:
        meta["board"] = board
    meta["sensor"] = " ".join(x for x in (board, fw_text) if x) or "ArduPilot"
    _declination(params, meta)
    log = SensorLog(imu=imu, mag=mag, gps=gps, reference=ref, meta=meta)
    return sanitize(log, path)
