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
    "NativeSlices",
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


class _Folder:
    """A native log folder opened: its ``meta.json`` checked, units and scale factors."""

    def __init__(self, path):
        folder = Path(path)
        if folder.is_file() and folder.name == "imu.csv":
            folder = folder.parent
        if not folder.exists():
            raise LogFormatError(folder, "folder not found")
        if not folder.is_dir():
            raise LogFormatError(folder, "not a folder (the native format is a folder holding imu.csv)")
        self.folder = folder
        self.imu_path = folder / "imu.csv"
        if not self.imu_path.is_file():
            raise LogFormatError(
                self.imu_path,
                f"missing: a native log folder needs imu.csv with columns {','.join(IMU_COLUMNS)}",
            )
        self.meta_path = folder / "meta.json"
        self.meta = _read_meta(folder)
        _check_frames(self.meta, self.meta_path)
        units = self.units = _units(self.meta, self.meta_path)
        mp = self.meta_path
        self.t_scale = _util.unit_factor(_util.TIME_UNITS, units.get("t", "s"), "time", mp)
        self.gyr_scale = _util.unit_factor(_util.GYR_UNITS, units.get("gyr", "rad/s"), "gyroscope", mp)
        self.acc_scale = _util.unit_factor(_util.ACC_UNITS, units.get("acc", "m/s^2"), "accelerometer", mp)
        self.mag_unit, self.mag_factor = _util.mag_unit(units.get("mag", "uT"), mp)
        self.mag_path, self.gps_path = folder / "mag.csv", folder / "gps.csv"
        self.ref_path = folder / "reference.csv"

    def imu(self, names, d) -> ImuStream:
        _util.require_columns(self.imu_path, names, IMU_COLUMNS)
        return ImuStream(
            _col(names, d, "t") * self.t_scale,
            np.column_stack([_col(names, d, c) for c in IMU_COLUMNS[1:4]]) * self.gyr_scale,
            np.column_stack([_col(names, d, c) for c in IMU_COLUMNS[4:7]]) * self.acc_scale,
        )

    def mag(self, names, d) -> MagStream:
        _util.require_columns(self.mag_path, names, MAG_COLUMNS)
        return MagStream(
            _col(names, d, "t") * self.t_scale,
            np.column_stack([_col(names, d, c) for c in MAG_COLUMNS[1:]]) * self.mag_factor,
            self.mag_unit,
        )

    def gps(self, names, d) -> GpsStream:
        _util.require_columns(self.gps_path, names, GPS_COLUMNS)
        if _util.all_or_none(self.gps_path, names, VEL_COLUMNS):
            v_n = np.column_stack([_col(names, d, c) for c in VEL_COLUMNS])
        else:
            v_n = np.full((len(d), 3), np.nan)
        extra = {}
        for n in names:
            if n in GPS_COLUMNS or n in VEL_COLUMNS:
                continue
            v = _col(names, d, n)
            extra[n] = np.radians(v) if n in ANGLE_EXTRAS else v
        return GpsStream(
            _col(names, d, "t") * self.t_scale, np.radians(_col(names, d, "lat")),
            np.radians(_col(names, d, "lon")), _col(names, d, "alt"), v_n, extra,
        )

    def log_meta(self, *, has_mag: bool, has_pos: bool, csv_notes) -> dict:
        """``log.meta``: meta.json's keys, then what the reader states (format, units in SI,
        frames, ``position_known``) and its notes."""
        meta = dict(self.meta)
        if has_mag and self.mag_factor != 1.0:
            declared = str(self.units.get("mag", "uT"))
            meta["mag_unit_converted"] = f"{declared} -> {self.mag_unit} (x{self.mag_factor:g})"
        meta.setdefault("source", "native")
        meta["format"] = "native"
        meta["path"] = str(self.folder)
        meta.setdefault("name", self.folder.name)
        meta["units"] = {**self.units, "t": "s", "gyr": "rad/s", "acc": "m/s^2", "mag": self.mag_unit}
        meta.setdefault("frames", {"body": "FRD", "nav": "NED"})
        meta.setdefault("position_known", bool(has_pos))
        if not has_mag:
            _util.add_note(meta, "no mag.csv: no magnetometer stream")
        for n in csv_notes:
            _util.add_note(meta, n)
        return meta


def read_native(path, *, reference: bool = True) -> SensorLog:
    """Read a native-format folder (or the path of its ``imu.csv``) into a sanitized :class:`SensorLog`.

    ``reference=False``: ``reference.csv`` is not read at all (the log has no reference),
    for a run that only estimates (``mponav run``)."""
    f = _Folder(path)
    csv_notes: list[str] = []  # what the CSV reader had to say (a last line cut short)
    imu = f.imu(*_util.read_numeric_csv(f.imu_path, notes=csv_notes))
    mag = f.mag(*_util.read_numeric_csv(f.mag_path, notes=csv_notes)) if f.mag_path.exists() else None
    gps = f.gps(*_util.read_numeric_csv(f.gps_path, notes=csv_notes)) if f.gps_path.exists() else None
    reference = (_read_reference(f.ref_path, f.t_scale, csv_notes)
                 if reference and f.ref_path.exists() else None)
    has_pos = gps is not None or (reference is not None and reference.has_position)
    meta = f.log_meta(has_mag=mag is not None, has_pos=has_pos, csv_notes=csv_notes)
    log = SensorLog(imu=imu, mag=mag, gps=gps, reference=reference, meta=meta)
    return sanitize_files(log, f.folder)


class NativeSlices:
    """A native log read one time slice at a time, for logs too long to hold in memory
    (``mponav run`` on hours of 100 Hz data): iterate to get sanitized :class:`SensorLog`
    slices of at most ``rows`` IMU rows each, with the magnetometer and GPS rows up to the
    slice's last IMU time.  ``reference.csv`` is not read (running an estimator never needs
    it).

    Each slice after the first starts with the previous slice's last IMU sample (its row 0,
    already estimated: it tells the kernels where the new measurements start, and lets
    :func:`mponav.log.sanitize` check the timestamps across the join).  The checks, errors
    and notes are :func:`mponav.log.sanitize`'s on each slice; whole-log statistics (the
    accelerometer's median norm, the median time step that defines a gap) are then of the
    slice.  ``notes`` collects every note once (the CSV reader's at the end); ``counts`` the
    samples dropped per kind and stream, summed over the slices; ``rows_read`` the IMU rows
    so far; ``nan_rows`` the IMU rows dropped for their values (``mponav run`` writes a NaN
    row for each); once read through, ``leftover`` the magnetometer and GPS rows after the
    IMU's last sample (``(stream, line numbers)`` or None)."""

    def __init__(self, path, rows: int):
        if rows < 2:
            raise ValueError(f"rows: a slice needs at least 2 IMU rows, got {rows}")
        self.f = _Folder(path)
        self.rows = int(rows)
        self.notes: list[str] = []
        self.counts: dict[str, dict[str, int]] = {}
        self.rows_read = 0
        self.nan_rows = 0
        self.leftover: dict = {}  # stream -> (rows after the IMU's end, their lines) or None
        self._csv_notes: list[str] = []
        gps = None
        if self.f.gps_path.exists():  # 1 Hz: small enough to read whole
            names, d = _util.read_numeric_csv(self.f.gps_path, notes=self._csv_notes)
            gps = self.f.gps(names, d)
            self._gps_lines = np.asarray(_util.data_line_numbers(self.f.gps_path)[: len(d)])
        self._gps = gps
        has_mag = self.f.mag_path.exists()
        self.meta = self.f.log_meta(has_mag=has_mag, has_pos=gps is not None, csv_notes=[])

    @property
    def folder(self) -> Path:
        return self.f.folder

    def __iter__(self):
        f = self.f
        imu_blocks = _util.iter_numeric_csv(f.imu_path, self.rows, notes=self._csv_notes)
        companions = {}
        if f.mag_path.exists():
            companions["mag"] = _Companion(
                (f.mag(names, d), lines)
                for names, d, lines in _util.iter_numeric_csv(f.mag_path, self.rows,
                                                              notes=self._csv_notes))
        if self._gps is not None:
            companions["gps"] = _Companion(iter([(self._gps, self._gps_lines)]))
        carry: dict = {}  # stream -> its last sanitized row (a one-row stream)
        for names, d, lines in imu_blocks:
            imu = f.imu(names, d)
            if "imu" in carry:  # led by the last row already used
                imu, lines = _join(carry["imu"], imu), np.r_[-1, lines]
            # the IMU first: the other streams' rows go to the slice up to its last sample
            parts = {"imu": (imu, lines)}
            log = self._sanitized(parts, {k: v for k, v in carry.items() if k == "imu"},
                                  first=not carry)
            self.nan_rows += len(log.meta.get("imu_dropped_t") or [])
            t_last = float(log.imu.t[-1])
            # the kept rows' lines (sanitize left the times increasing, the first of equal ones)
            parts["imu"] = (log.imu, lines[np.searchsorted(imu.t, log.imu.t, side="left")])
            for name, comp in companions.items():
                got = comp.take(t_last)
                if got is not None:
                    parts[name] = got
            led = {name: row for name, row in carry.items() if name in parts and name != "imu"}
            for name, row in led.items():
                s, ln = parts[name]
                parts[name] = (_join(row, s), np.r_[-1, ln])
            if len(parts) > 1:  # (the IMU again: sanitize changes nothing it made)
                log = self._sanitized(parts, led, first=False, meta=log.meta)
            self.rows_read += len(d)
            new_carry = {"imu": _last_row(log.imu)}
            for name in companions:
                s = getattr(log, name)
                if s is not None and len(s):
                    new_carry[name] = _last_row(s)
                elif name in carry:
                    new_carry[name] = carry[name]
                if s is not None and len(s) and name in led:  # the previous slice used it
                    setattr(log, name, s.subset(np.arange(1, len(s))) if len(s) > 1 else None)
            carry = new_carry
            yield log
        # rows after the IMU's last sample: no slice uses them (nor does a whole-log run)
        self.leftover = {name: comp.take(np.inf) for name, comp in companions.items()}
        for note in self._csv_notes:
            self._note(note)

    def _sanitized(self, parts: dict, led: dict, first: bool, meta=None) -> SensorLog:
        """One slice through :func:`mponav.log.sanitize`, its rows named by their file line;
        what it dropped added to :attr:`counts` and :attr:`notes` (``meta``: of the slice's
        IMU part, already sanitized and counted)."""
        if meta is None:
            meta = {k: v for k, v in self.meta.items() if k != "notes"}
            before = {}
        else:
            meta = dict(meta)
            before = {key: dict(meta.get(key) or {}) for key in _COUNT_KEYS}
        streams = {k: v[0] for k, v in parts.items()}
        lines = {k: v[1] for k, v in parts.items()}

        def row_name(stream: str, i: int) -> str:
            no = int(lines[stream][i])
            return f"line {no}" if no > 0 else "the previous slice's last row"

        log = SensorLog(imu=streams["imu"], mag=streams.get("mag"), gps=streams.get("gps"),
                        reference=None, meta=meta)
        try:
            log = sanitize(log, self.folder, row_name=row_name)
        except LogFormatError as e:
            for stream, fname in _STREAM_FILES.items():
                if e.problem.startswith(f"{stream} stream"):
                    raise LogFormatError(self.folder / fname, e.problem) from None
            raise
        for name, row in led.items():  # sanitize keeps the first of equal timestamps
            s = getattr(log, name)
            if s is None or not len(s) or s.t[0] != row.t[0]:
                raise LogFormatError(self.folder / _STREAM_FILES[name],
                                     "the row that joins two slices was dropped")
        for key in _COUNT_KEYS:
            for stream, k in (log.meta.get(key) or {}).items():
                k = int(k) - int(before.get(key, {}).get(stream, 0))
                if k:
                    c = self.counts.setdefault(key, {})
                    c[stream] = c.get(stream, 0) + k
        if first:
            for note in self.meta.get("notes") or []:
                self._note(note)
        for note in log.meta.get("notes") or []:
            self._note(note)
        return log

    def _note(self, note: str) -> None:
        if note not in self.notes:
            self.notes.append(note)


_COUNT_KEYS = ("skipped_samples", "duplicate_samples", "out_of_order_samples", "implausible_samples")


def _last_row(s):
    return s.subset(np.arange(len(s.t) - 1, len(s.t)))


def _join(a, b):
    """Stream ``a`` followed by stream ``b`` (the same kind)."""
    import dataclasses

    out = {}
    for fld in dataclasses.fields(a):
        x, y = getattr(a, fld.name), getattr(b, fld.name)
        if isinstance(x, np.ndarray):
            out[fld.name] = np.concatenate([x, y])
        elif isinstance(x, dict):
            out[fld.name] = {k: np.concatenate([x[k], y[k]]) for k in x}
        else:
            out[fld.name] = x
    return type(a)(**out)


class _Companion:
    """The magnetometer or GPS rows of a native log handed out slice by slice:
    :meth:`take` gives ``(stream, line numbers)`` of the rows up to a slice's last IMU time
    (in file order, up to the first later row), or None."""

    def __init__(self, blocks):
        self._blocks = blocks
        self._buf = None  # (stream, line numbers) not handed out yet
        self._done = False

    def _more(self) -> bool:
        if self._done:
            return False
        try:
            s, lines = next(self._blocks)
        except StopIteration:
            self._done = True
            return False
        self._buf = (s, lines) if self._buf is None else (
            _join(self._buf[0], s), np.r_[self._buf[1], lines])
        return True

    def take(self, t_last: float):
        while self._buf is None or not (self._buf[0].t[-1] > t_last):
            if not self._more():
                break
        if self._buf is None:
            return None
        s, lines = self._buf
        later = np.flatnonzero(~(s.t <= t_last))
        k = int(later[0]) if len(later) else len(s.t)
        if k == 0:
            return None
        self._buf = (s.subset(np.arange(k, len(s.t))), lines[k:]) if k < len(s.t) else None
        return s.subset(np.arange(k)), lines[:k]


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
