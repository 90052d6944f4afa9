"""The native log format: a folder of small CSV files plus ``meta.json``, easy to write by hand.

=================  ==========================================================================
file               columns (any order; unknown extra columns are allowed)
=================  ==========================================================================
``imu.csv``        ``t,gyr_x,gyr_y,gyr_z,acc_x,acc_y,acc_z`` — s, rad/s, m/s² (required)
``mag.csv``        ``t,mag_x,mag_y,mag_z`` — unit from ``meta.json`` (default µT)
``gps.csv``        ``t,lat,lon,alt`` and optionally ``vn,ve,vd`` — deg, deg, m, m/s (NED);
                   other columns (e.g. ``speed``, ``course``) are kept in ``gps.extra``;
                   ``course`` is in degrees in the file and in rad inside
``reference.csv``  ``t`` and ``roll,pitch,yaw`` (deg, z-y-x) and/or ``qw,qx,qy,qz``
                   (body→NED); optionally ``lat,lon,alt`` (deg, deg, m), ``vn,ve,vd`` (m/s)
                   and ``valid`` (1 = the sample counts in an evaluation, 0 = it does not)
``meta.json``      a JSON object kept in ``log.meta``: ``units`` (``{"mag": "uT"}``; a plain
                   string is read as the magnetometer unit), ``name``, ``sensor``, anything else;
                   the keys mponav reads are checked (:data:`META_KEYS`, :func:`check_meta`)
=================  ==========================================================================

Only ``imu.csv`` is required.  Frames are FRD (body) and NED (navigation); a ``meta.json``
that states other ``frames`` is refused rather than silently misread.  Magnetometer units: µT
(``uT``), nT, mT, T, G/gauss and mG are converted to µT; ``a.u.``/``arbitrary`` is kept as
is.  ``meta.json`` may also state ``"gyr": "deg/s"``, ``"acc": "g"`` or ``"t": "ms"`` in
``units``; the values are converted to SI.

Isolated NaN/Inf sensor rows and repeated timestamps are dropped and counted
(:func:`mponav.log.sanitize`: ``log.meta["skipped_samples"]``, ``["duplicate_samples"]``;
the reference also drops the samples where its time goes back); an empty field reads as NaN.
Counts found in ``meta.json`` are not trusted (the reader counts what it drops itself): a
well-formed one is kept as information under ``<key>_in_source``.  Every problem raises
:class:`~mponav.errors.LogFormatError` naming the file (and the line and column where it
applies).
"""

from __future__ import annotations

import json
import math
from datetime import date, datetime
from pathlib import Path

import numpy as np

from mponav.errors import LogFormatError
from mponav.io import _util
from mponav.log import GpsStream, ImuStream, MagStream, ReferenceStream, SensorLog, sanitize
from mponav.rotation import q_conjugate, q_multiply, q_wxyz_from_euler

__all__ = [
    "GPS_COLUMNS",
    "IMU_COLUMNS",
    "MAG_COLUMNS",
    "META_KEYS",
    "check_meta",
    "looks_native",
    "read_native",
    "write_native",
]

IMU_COLUMNS = ("t", "gyr_x", "gyr_y", "gyr_z", "acc_x", "acc_y", "acc_z")
MAG_COLUMNS = ("t", "mag_x", "mag_y", "mag_z")
GPS_COLUMNS = ("t", "lat", "lon", "alt")
VEL_COLUMNS = ("vn", "ve", "vd")
REF_Q_COLUMNS = ("qw", "qx", "qy", "qz")
REF_EULER_COLUMNS = ("roll", "pitch", "yaw")
POS_COLUMNS = ("lat", "lon", "alt")
#: GPS extra columns stored in degrees in the file and in rad inside.
ANGLE_EXTRAS = ("course",)
#: Reference roll/pitch/yaw and quaternion columns must agree to this (deg) when both are given.
EULER_Q_AGREEMENT_DEG = 0.01

_STREAM_FILES = {"imu": "imu.csv", "mag": "mag.csv", "gps": "gps.csv", "reference": "reference.csv"}


def looks_native(path) -> bool:
    p = Path(path)
    return (p.is_dir() and (p / "imu.csv").is_file()) or (p.is_file() and p.name == "imu.csv")


#: How deeply meta.json may nest (objects and lists); deeper is refused, not recursed into.
META_MAX_DEPTH = 32

#: The meta.json keys mponav reads, with what each must be (checked by :func:`check_meta`;
#: other keys are kept as they are).  ``units`` and ``frames`` are checked where they are read.
META_KEYS = {
    "name": "a string",
    "source": "a string",
    "notes": "a string (one note) or a list of strings",
    "warnings": "a string (one warning) or a list of strings",
    "mag_unit": "a string such as \"uT\"",
    "declination_rad": "a number of radians within [-pi, pi], or null",
    "heading_reference": '"magnetic" or "true"',
    "position_known": "true or false",
    "date": "an ISO date such as \"2021-06-30\" (a date and time too)",
    "start_time_utc": "an ISO date and time such as \"2021-06-30T12:00:00Z\"",
    "start_date": "an ISO date such as \"2021-06-30\"",
    "skipped_samples": "recounted by the reader (information only)",
    "duplicate_samples": "recounted by the reader (information only)",
    "out_of_order_samples": "recounted by the reader (information only)",
    "implausible_samples": "recounted by the reader (information only)",
    "location": "an object {\"lat_deg\": ..., \"lon_deg\": ...[, \"alt_m\": ...]} (degrees "
                "within [-90, 90] and [-180, 360), metres), or null",
}
#: Counts the reader makes itself; a meta.json value is moved to ``<key>_in_source``.
_RECOUNTED = ("skipped_samples", "duplicate_samples", "out_of_order_samples", "implausible_samples")


def _type_name(v) -> str:
    return {dict: "an object", list: "a list", str: "a string", bool: "a boolean",
            int: "a number", float: "a number", type(None): "null"}.get(type(v), type(v).__name__)


def _depth(obj) -> int:
    """Nesting depth of JSON data (iterative: a deep document cannot exhaust the stack)."""
    deepest, stack = 0, [(obj, 1)]
    while stack:
        o, d = stack.pop()
        if isinstance(o, (dict, list)):
            deepest = max(deepest, d)
            if d <= META_MAX_DEPTH:
                stack.extend((v, d + 1) for v in (o.values() if isinstance(o, dict) else o))
    return deepest


def _iso_date_ok(v: str) -> bool:
    # the same two forms resolve_declination accepts
    try:
        datetime.fromisoformat(v.replace("Z", "+00:00"))
        return True
    except ValueError:
        try:
            date.fromisoformat(v[:10])
            return True
        except ValueError:
            return False


def check_meta(meta: dict, path=None) -> dict:
    """A checked copy of a meta.json object: every key of :data:`META_KEYS` has its type.

    A wrong one raises :class:`LogFormatError` naming ``path``, the key, what it must be and
    what it is.  Accepted as documented: ``notes``/``warnings`` as one string (a one-element
    list), ``heading_reference`` in any case.  The counts a reader makes itself
    (``skipped_samples``, ``duplicate_samples``, ``out_of_order_samples``) are never taken
    from the file: a ``{stream: count}`` object is kept as information under
    ``<key>_in_source``; anything else is dropped with a note.
    """
    meta = dict(meta)

    def bad(key, why=None):
        v = meta[key]
        is_ = why or f"is {_type_name(v)}"
        raise LogFormatError(path, f"'{key}' must be {META_KEYS[key]}, {is_}")

    if _depth(meta) > META_MAX_DEPTH:
        raise LogFormatError(path, f"nested more than {META_MAX_DEPTH} levels deep (not a log's metadata)")
    for key in ("name", "source", "mag_unit"):
        if key in meta and not isinstance(meta[key], str):
            bad(key)
    for key in ("notes", "warnings"):
        if key not in meta:
            continue
        v = meta[key]
        if isinstance(v, str):
            meta[key] = [v]
        elif not isinstance(v, list) or not all(isinstance(n, str) for n in v):
            if isinstance(v, list):
                first = next(n for n in v if not isinstance(n, str))
                bad(key, f"holds {_type_name(first)}")
            bad(key)
        else:
            meta[key] = list(v)
    if "declination_rad" in meta and meta["declination_rad"] is not None:
        v = meta["declination_rad"]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            bad("declination_rad")
        if not math.isfinite(v) or abs(v) > math.pi:
            bad("declination_rad", f"is {v!r}" + (" (degrees?)" if math.isfinite(v) else ""))
    if "heading_reference" in meta:
        v = meta["heading_reference"]
        if not isinstance(v, str) or v.strip().lower() not in ("magnetic", "true"):
            bad("heading_reference", f"is {v!r}" if isinstance(v, str) else None)
        meta["heading_reference"] = v.strip().lower()
    if "position_known" in meta and not isinstance(meta["position_known"], bool):
        bad("position_known")
    if meta.get("location") is not None:
        _check_location(meta["location"], bad)
    for key in ("date", "start_time_utc", "start_date"):
        if key in meta and meta[key] is not None:
            v = meta[key]
            if not isinstance(v, str):
                bad(key)
            if not _iso_date_ok(v):
                bad(key, f"is {v[:40]!r}")
    for key in _RECOUNTED:
        if key not in meta:
            continue
        v = meta.pop(key)
        ok = isinstance(v, dict) and all(
            isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in v.values())
        if ok:
            if v:
                meta[f"{key}_in_source"] = dict(v)
        else:
            text = json.dumps(v, ensure_ascii=False)
            _util.add_note(
                meta, f"meta.json: '{key}' ignored ({text[:40]} is not an object of sample counts "
                "such as {\"imu\": 3}); the reader counts what it drops itself")
    return meta


def _check_location(v, bad) -> None:
    """``location`` as the estimators read it (:func:`mponav.estimators.common.resolve_declination`)."""
    if not isinstance(v, dict):
        bad("location")
    for k in ("lat_deg", "lon_deg", "alt_m"):
        if k not in v or (k == "alt_m" and v[k] is None):
            if k != "alt_m":
                bad("location", f"has no '{k}'")
            continue
        x = v[k]
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            bad("location", f"has {k} = {json.dumps(x)[:40]}")
    lat, lon = v["lat_deg"], v["lon_deg"]
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon < 360.0):
        bad("location", f"has latitude {lat:g}, longitude {lon:g} (out of range)")


def _read_meta(folder: Path) -> dict:
    p = folder / "meta.json"
    if not p.exists():
        return {}
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise LogFormatError(p, f"cannot read: {e.strerror or e}") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise LogFormatError(
            p, f"not UTF-8 text (byte 0x{raw[e.start]:02x} at offset {e.start}); JSON must be UTF-8"
        ) from None
    if not text.strip():
        raise LogFormatError(p, "empty file (expected a JSON object, e.g. {\"units\": {\"mag\": \"uT\"}})")
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as e:
        raise LogFormatError(p, f"not valid JSON: {e.msg} at line {e.lineno}, column {e.colno}") from None
    except RecursionError:
        raise LogFormatError(p, "not usable JSON: nested too deeply") from None
    except ValueError as e:  # e.g. an integer with more digits than Python converts
        raise LogFormatError(p, f"not usable JSON: {str(e).split(';')[0]}") from None
    if not isinstance(meta, dict):
        raise LogFormatError(p, f"must hold a JSON object {{...}}, holds a {type(meta).__name__}")
    return check_meta(meta, p)


def _units(meta: dict, meta_path: Path) -> dict:
    """Unit declarations of meta.json as a dict (a plain string is the magnetometer unit)."""
    u = meta.get("units", {})
    if isinstance(u, str):
        u = {"mag": u}
    if not isinstance(u, dict):
        raise LogFormatError(meta_path, "'units' must be an object such as {\"mag\": \"uT\"} or a string")
    if "mag_unit" in meta:
        if "mag" not in u:
            u = dict(u, mag=meta["mag_unit"])
        elif _util.mag_unit(meta["mag_unit"], meta_path) != _util.mag_unit(u["mag"], meta_path):
            raise LogFormatError(meta_path, f"'mag_unit' {meta['mag_unit']!r} and units.mag "
                                 f"{u['mag']!r} disagree (give one of them)")
    return dict(u)


def _check_frames(meta: dict, meta_path: Path) -> None:
    fr = meta.get("frames")
    if fr is None:
        return
    if not isinstance(fr, dict):
        raise LogFormatError(meta_path, "'frames' must be an object such as {\"body\": \"FRD\", \"nav\": \"NED\"}")
    body = str(fr.get("body", "FRD")).upper()
    nav = str(fr.get("nav", "NED")).upper()
    if body not in ("FRD",) or nav not in ("NED",):
        raise LogFormatError(
            meta_path,
            f"frames body={fr.get('body')!r}, nav={fr.get('nav')!r}: the native format is FRD/NED; "
            "convert the data, or read it with format='generic-csv' and frame=...",
        )


def _col(names, data, name):
    return data[:, names.index(name)]


def read_native(path) -> SensorLog:
    """Read a native-format folder (or the path of its ``imu.csv``) into a sanitized :class:`SensorLog`."""
    folder = Path(path)
    if folder.is_file() and folder.name == "imu.csv":
        folder = folder.parent
    if not folder.exists():
        raise LogFormatError(folder, "folder not found")
    if not folder.is_dir():
        raise LogFormatError(folder, "not a folder (the native format is a folder holding imu.csv)")
    imu_path = folder / "imu.csv"
    if not imu_path.is_file():
        raise LogFormatError(
            imu_path, f"missing: a native log folder needs imu.csv with columns {','.join(IMU_COLUMNS)}"
        )
    meta_path = folder / "meta.json"
    meta = _read_meta(folder)
    _check_frames(meta, meta_path)
    units = _units(meta, meta_path)
    t_scale = _util.unit_factor(_util.TIME_UNITS, units.get("t", "s"), "time", meta_path)
    gyr_scale = _util.unit_factor(_util.GYR_UNITS, units.get("gyr", "rad/s"), "gyroscope", meta_path)
    acc_scale = _util.unit_factor(_util.ACC_UNITS, units.get("acc", "m/s^2"), "accelerometer", meta_path)

    csv_notes: list[str] = []  # what the CSV reader had to say (a last line cut short)
    names, d = _util.read_numeric_csv(imu_path, notes=csv_notes)
    _util.require_columns(imu_path, names, IMU_COLUMNS)
    imu = ImuStream(
        _col(names, d, "t") * t_scale,
        np.column_stack([_col(names, d, c) for c in IMU_COLUMNS[1:4]]) * gyr_scale,
        np.column_stack([_col(names, d, c) for c in IMU_COLUMNS[4:7]]) * acc_scale,
    )

    mag = None
    mag_path = folder / "mag.csv"
    mag_unit, mag_factor = _util.mag_unit(units.get("mag", "uT"), meta_path)
    if mag_path.exists():
        names, d = _util.read_numeric_csv(mag_path, notes=csv_notes)
        _util.require_columns(mag_path, names, MAG_COLUMNS)
        mag = MagStream(
            _col(names, d, "t") * t_scale,
            np.column_stack([_col(names, d, c) for c in MAG_COLUMNS[1:]]) * mag_factor,
            mag_unit,
        )
        declared = str(units.get("mag", "uT"))
        if mag_factor != 1.0:
            meta["mag_unit_converted"] = f"{declared} -> {mag_unit} (x{mag_factor:g})"

    gps = None
    gps_path = folder / "gps.csv"
    if gps_path.exists():
        names, d = _util.read_numeric_csv(gps_path, notes=csv_notes)
        _util.require_columns(gps_path, names, GPS_COLUMNS)
        if _util.all_or_none(gps_path, names, VEL_COLUMNS):
            v_n = np.column_stack([_col(names, d, c) for c in VEL_COLUMNS])
        else:
            v_n = np.full((len(d), 3), np.nan)
        extra = {}
        for n in names:
            if n in GPS_COLUMNS or n in VEL_COLUMNS:
                continue
            v = _col(names, d, n)
            extra[n] = np.radians(v) if n in ANGLE_EXTRAS else v
        gps = GpsStream(
            _col(names, d, "t") * t_scale, np.radians(_col(names, d, "lat")),
            np.radians(_col(names, d, "lon")), _col(names, d, "alt"), v_n, extra,
        )

    reference = None
    ref_path = folder / "reference.csv"
    if ref_path.exists():
        reference = _read_reference(ref_path, t_scale, csv_notes)

    meta = dict(meta)
    meta.setdefault("source", "native")
    meta["format"] = "native"
    meta["path"] = str(folder)
    meta.setdefault("name", folder.name)
    meta["units"] = {**units, "t": "s", "gyr": "rad/s", "acc": "m/s^2", "mag": mag_unit}
    meta.setdefault("frames", {"body": "FRD", "nav": "NED"})
    has_pos = gps is not None or (reference is not None and reference.has_position)
    meta.setdefault("position_known", bool(has_pos))
    if mag is None:
        _util.add_note(meta, "no mag.csv: no magnetometer stream")
    for n in csv_notes:
        _util.add_note(meta, n)
    log = SensorLog(imu=imu, mag=mag, gps=gps, reference=reference, meta=meta)
    return sanitize_files(log, folder)


def sanitize_files(log: SensorLog, folder: Path) -> SensorLog:
    """:func:`sanitize`, with rows named by their file line and an error re-addressed to the
    CSV file of the stream it concerns."""
    lines: dict[str, list[int]] = {}

    def row_name(stream: str, i: int) -> str:
        if stream not in lines:  # read again only when a message needs it
            lines[stream] = _util.data_line_numbers(folder / _STREAM_FILES[stream])
        return f"line {lines[stream][i]}"

    try:
        return sanitize(log, folder, row_name=row_name)
    except LogFormatError as e:
        for stream, fname in _STREAM_FILES.items():
            if e.problem.startswith(f"{stream} stream"):
                raise LogFormatError(folder / fname, e.problem) from None
        raise


def _read_reference(ref_path: Path, t_scale: float, notes: list | None = None) -> ReferenceStream:
    names, d = _util.read_numeric_csv(ref_path, notes=notes)
    _util.require_columns(ref_path, names, ("t",))
    has_q = _util.all_or_none(ref_path, names, REF_Q_COLUMNS)
    has_e = _util.all_or_none(ref_path, names, REF_EULER_COLUMNS)
    if not (has_q or has_e):
        raise LogFormatError(
            ref_path,
            f"needs roll,pitch,yaw (deg) or qw,qx,qy,qz columns (found: {', '.join(names)})"
            + _util.closest_name("roll", names),
        )
    q_e = None
    if has_e:
        e = np.radians(np.column_stack([_col(names, d, c) for c in REF_EULER_COLUMNS]))
        q_e = q_wxyz_from_euler(e)
    if has_q:
        q = np.column_stack([_col(names, d, c) for c in REF_Q_COLUMNS])
        norm = np.linalg.norm(q, axis=1)
        ok = np.isfinite(norm)
        # Renormalise hand-written quaternions (a few digits); exact ones are left bit-for-bit.
        if ok.any() and (np.abs(norm[ok] - 1.0) < 1e-3).all():
            fix = ok & (np.abs(norm - 1.0) > 1e-12)
            q[fix] /= norm[fix, None]
        if q_e is not None:
            both = ok & np.isfinite(q_e).all(axis=1)
            if both.any():
                dq = q_multiply(q[both], q_conjugate(q_e[both]))
                ang = np.degrees(2.0 * np.arccos(np.clip(np.abs(dq[:, 0]), 0.0, 1.0)))
                if (ang > EULER_Q_AGREEMENT_DEG).any():
                    i = int(np.flatnonzero(both)[np.argmax(ang > EULER_Q_AGREEMENT_DEG)])
                    raise LogFormatError(
                        ref_path,
                        f"line {i + 2}: roll,pitch,yaw and qw,qx,qy,qz disagree by {ang.max():.3g} deg "
                        "(give one of them, or make them agree)",
                    )
    else:
        q = q_e
    lat = lon = alt = v_n = None
    if _util.all_or_none(ref_path, names, POS_COLUMNS):
        lat, lon = np.radians(_col(names, d, "lat")), np.radians(_col(names, d, "lon"))
        alt = _col(names, d, "alt")
    if _util.all_or_none(ref_path, names, VEL_COLUMNS):
        v_n = np.column_stack([_col(names, d, c) for c in VEL_COLUMNS])
    valid = None
    if "valid" in names:
        v = _col(names, d, "valid")
        valid = np.isfinite(v) & (v != 0)
    return ReferenceStream(_col(names, d, "t") * t_scale, q, lat, lon, alt, v_n, valid)


# ---------------------------------------------------------------------------------------------
# Writing


def _write_csv(path: Path, names, columns) -> None:
    """Shortest round-trip text (Python ``repr``) of every float: reading it back is exact."""
    cols = [np.asarray(c).tolist() for c in columns]
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(",".join(names) + "\n")
        fh.writelines(",".join(map(repr, row)) + "\n" for row in zip(*cols))


def write_native(log: SensorLog, dirpath, *, overwrite: bool = False) -> Path:
    """Write ``log`` as a native-format folder; returns the folder.

    Values are written with the shortest text that reads back to the same float (so a round
    trip is exact, except deg↔rad conversions of latitude, longitude and course, exact to
    1 ulp).  ``meta.json`` is pretty-printed.  With ``overwrite=False`` a folder that already
    holds any native file is refused; with ``overwrite=True`` those files are replaced and files
    of streams the log does not have are removed.
    """
    folder = Path(dirpath)
    if folder.exists() and not folder.is_dir():
        raise LogFormatError(folder, "exists and is not a folder")
    ours = [*(_STREAM_FILES.values()), "meta.json"]
    existing = [f for f in ours if (folder / f).exists()]
    if existing and not overwrite:
        raise LogFormatError(
            folder, f"already holds {', '.join(existing)} (pass overwrite=True to replace them)"
        )
    folder.mkdir(parents=True, exist_ok=True)
    for f in existing:
        (folder / f).unlink()

    imu = log.imu
    _write_csv(folder / "imu.csv", IMU_COLUMNS, [imu.t, *imu.gyr_b.T, *imu.acc_b.T])
    mag_unit = "uT"
    if log.mag is not None:
        mag_unit = log.mag.unit
        _write_csv(folder / "mag.csv", MAG_COLUMNS, [log.mag.t, *log.mag.mag_b.T])
    if log.gps is not None:
        g = log.gps
        names = [*GPS_COLUMNS, *VEL_COLUMNS]
        cols = [g.t, np.degrees(g.lat), np.degrees(g.lon), g.alt, *g.v_n.T]
        for k, v in g.extra.items():
            if k in names or not k.replace("_", "").isalnum():
                continue
            names.append(k)
            cols.append(np.degrees(v) if k in ANGLE_EXTRAS else v)
        _write_csv(folder / "gps.csv", names, cols)
    if log.reference is not None:
        r = log.reference
        names, cols = ["t", *REF_Q_COLUMNS], [r.t, *r.q_wxyz.T]
        if r.has_position:
            names += list(POS_COLUMNS)
            cols += [np.degrees(r.lat), np.degrees(r.lon), r.alt]
        if r.v_n is not None:
            names += list(VEL_COLUMNS)
            cols += list(np.asarray(r.v_n).T)
        names.append("valid")
        cols.append(np.asarray(r.valid, dtype=int))
        _write_csv(folder / "reference.csv", names, cols)

    meta = {k: v for k, v in log.meta.items() if k not in ("path", "mag_unit_converted")}
    meta["units"] = {"t": "s", "gyr": "rad/s", "acc": "m/s^2", "mag": mag_unit}
    frames = meta.get("frames")
    meta["frames"] = {**(frames if isinstance(frames, dict) else {}), "body": "FRD", "nav": "NED"}
    meta.setdefault("name", log.name)
    with open(folder / "meta.json", "w", encoding="utf-8", newline="\n") as fh:
        json.dump(_util.json_safe(meta), fh, indent=2, ensure_ascii=False, allow_nan=False)
        fh.write("\n")
    return folder
