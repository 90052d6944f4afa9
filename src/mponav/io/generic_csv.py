"""Any CSV file with an IMU (and optionally a magnetometer, GPS and a reference), given a column map.

The column map says which header names hold which quantity, in which unit and in which sensor
axes.  It is a TOML (or JSON) file, given as ``columns="map.toml"`` (the command line's
``--columns map.toml``, or ``--opt columns=map.toml``), or the same structure as a dict.  The
full syntax, with worked examples, is in ``docs/csv_columns.md``; in short::

    t = ["sec", "nanosec"]            # IMU time: one column, or columns that add up
    t_unit = ["s", "ns"]              # s, ms, us, ns (one per time column)
    frame = "FRD"                     # sensor axes: FRD, NED, FLU, NWU, RFU, ENU or a 3x3 matrix
    mounting = [0.0, 0.0, 90.0]       # sensor-to-body roll, pitch, yaw (deg, z-y-x)
    date = "2024-10-21"               # optional: for the magnetic declination
    declination_deg = -14.2           # optional: the declination itself

    [gyr]                             # required
    columns = ["gx", "gy", "gz"]
    unit = "deg/s"                    # rad/s, deg/s
    sign = [1, -1, -1]                # optional per-axis flips (applied first)
    [acc]                             # required
    columns = ["ax", "ay", "az"]
    unit = "g"                        # m/s^2, g, mg
    [mag]                             # optional; t/t_unit optional (default: the IMU time)
    columns = ["mx", "my", "mz"]
    unit = "uT"                       # uT, nT, mT, T, G (gauss), mG, a.u.
    [gps]                             # optional; its own t/t_unit or the IMU time
    lat = "lat"; lon = "lon"; alt = "alt"; latlon_unit = "deg"; alt_unit = "m"
    vn = "vn"; ve = "ve"; vd = "vd"; vel_unit = "m/s"    # or vu (up); or velocity = "from-positions"
    [reference]                       # optional: roll/pitch/yaw (angle_unit) or q = [w, x, y, z]

A row is a GPS fix when its GPS time is set and it holds a latitude, longitude or altitude; a
magnetometer (reference) sample when its time is set and it holds a magnetometer (reference)
value; an IMU row when its IMU time is set and it holds a gyroscope or accelerometer value or
no value of any stream (a sample that is missing).  So one CSV may interleave IMU rows and GPS
rows, each with its own or a shared time column.  Sensor vectors are converted as
``v_body = C_mount · M_frame · (sign ∘ v_file)``.  Units have no silent defaults: every stream
read needs its unit.  Every problem of the map is one error naming the map (its file) and the
key; every problem of the data names the CSV file, its line and the column.

The older flat form is still read: ``columns={"t": "time_ms", "gyr": ["gx", "gy", "gz"],
"acc": [...], "mag": [...]}`` (or ``gyr_x`` … ``mag_z``) with ``units={"t": "ms", "gyr":
"deg/s", "acc": "g", "mag": "uT"}``, ``frame=`` and ``rate_hz=`` (``t = k / rate_hz``
without a time column).

The IMU rows that :func:`mponav.log.sanitize` drops (non-finite, duplicated or implausible
values) are listed in ``meta["imu_dropped_t"]`` (their times, s), so that ``mponav run``
can write one output row per input IMU row (NaN where the input was dropped).
"""

from __future__ import annotations

import difflib
import json
import math
from pathlib import Path

import numpy as np

from mponav.errors import ConfigError, LogFormatError
from mponav.io import _util
from mponav.log import GpsStream, ImuStream, MagStream, ReferenceStream, SensorLog, sanitize

__all__ = ["ColumnMapError", "load_column_map", "read_generic_csv"]

_IMU_KEYS = ("gyr_x", "gyr_y", "gyr_z", "acc_x", "acc_y", "acc_z")
_MAG_KEYS = ("mag_x", "mag_y", "mag_z")


class ColumnMapError(LogFormatError, ConfigError):
    """A column map that cannot be used: the message names the map (its file) and the key."""


# ---- units -----------------------------------------------------------------------------------

ANGLE_UNITS = {"deg": math.pi / 180.0, "degree": math.pi / 180.0, "degrees": math.pi / 180.0,
               "°": math.pi / 180.0, "rad": 1.0, "radian": 1.0, "radians": 1.0}
LENGTH_UNITS = {"m": 1.0, "mm": 1e-3, "cm": 1e-2, "km": 1e3, "ft": 0.3048}
SPEED_UNITS = {"m/s": 1.0, "cm/s": 1e-2, "mm/s": 1e-3, "km/h": 1.0 / 3.6, "kn": 1852.0 / 3600.0,
               "knots": 1852.0 / 3600.0, "mph": 0.44704}

#: The keys of each part of a column map (``""`` is the top level).
KEYS = {
    "": ("t", "t_unit", "rate_hz", "delimiter", "frame", "mounting", "date", "declination_deg",
         "name", "gyr", "acc", "mag", "gps", "reference"),
    "gyr": ("columns", "unit", "sign", "frame"),
    "acc": ("columns", "unit", "sign", "frame"),
    "mag": ("columns", "unit", "sign", "frame", "t", "t_unit"),
    "gps": ("t", "t_unit", "lat", "lon", "alt", "latlon_unit", "alt_unit", "vn", "ve", "vd", "vu",
            "vel_unit", "velocity", "velocity_window_s", "satellites"),
    "reference": ("t", "t_unit", "roll", "pitch", "yaw", "angle_unit", "q", "lat", "lon", "alt",
                  "latlon_unit", "alt_unit", "vn", "ve", "vd", "vu", "vel_unit", "valid", "heading"),
}
_TABLES = ("gyr", "acc", "mag", "gps", "reference")


# ---- the map ---------------------------------------------------------------------------------

def load_column_map(source) -> tuple[dict, str]:
    """``(map, label)``: the column map from a TOML/JSON file path or a dict; ``label`` names it
    in messages (the file path, or ``"column map"``)."""
    if isinstance(source, dict):
        return source, "column map"
    if not isinstance(source, (str, Path)):
        raise ColumnMapError("column map", f"expected a file name or a table, got {type(source).__name__}")
    p = Path(source)
    if not p.is_file():
        raise ColumnMapError(p, "no such column map file" if not p.exists() else "not a file")
    try:
        text = p.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise ColumnMapError(p, f"cannot read the column map: {exc}") from None
    if p.suffix.lower() == ".json" or (p.suffix.lower() != ".toml" and text.lstrip().startswith("{")):
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ColumnMapError(p, f"not valid JSON: line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    else:
        import tomllib

        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ColumnMapError(p, f"not valid TOML: {exc}") from None
    if not isinstance(data, dict):
        raise ColumnMapError(p, "the column map must be a table (TOML) or an object (JSON)")
    return data, str(p)


def _key_name(table: str, key: str) -> str:
    return f"[{table}] {key}" if table else key


def _check_keys(d: dict, table: str, label: str) -> None:
    known = KEYS[table]
    for k in d:
        if k not in known:
            near = difflib.get_close_matches(str(k), known, n=1, cutoff=0.6)
            hint = f"; did you mean '{near[0]}'?" if near else ""
            where = f"[{table}]" if table else "top level"
            raise ColumnMapError(label, f"unknown key '{k}' at the {where} (known: {', '.join(known)}){hint}")


class _Map:
    """The checked column map: columns to read, conversion factors and rotations."""

    def __init__(self, d: dict, label: str, *, frame=None, mounting=None, rate_hz=None, delimiter=None):
        self.label = label
        self.raw = d
        _check_keys(d, "", label)
        self.want: dict[str, str] = {}  # CSV column -> the key naming it (for messages)
        self.delimiter = self._given("delimiter", d.get("delimiter"), delimiter, ",")
        if not isinstance(self.delimiter, str) or len(self.delimiter) != 1:
            self.bad("delimiter", f"must be one character, got {self.delimiter!r}")
        frame = self._given("frame", d.get("frame"), frame, "FRD")
        self.M = self._frame(frame, "frame")
        self.frame_name = frame if isinstance(frame, str) else "matrix"
        mounting = self._given("mounting", d.get("mounting"), mounting, None)
        self.mounting_deg = None
        self.C_mount = np.eye(3)
        if mounting is not None:
            m = self._numbers(mounting, 3, "mounting", "[roll, pitch, yaw] in degrees")
            from mponav.rotation import C_nb_from_euler

            self.mounting_deg = [float(x) for x in m]
            self.C_mount = C_nb_from_euler(np.radians(m))
        rate = self._given("rate_hz", d.get("rate_hz"), rate_hz, None)
        self.t = self._time(d, "", required=False)
        self.rate_hz = None
        if self.t is None:
            if rate is None:
                self.bad("t", "give the IMU time column (t = \"name\" and t_unit) or rate_hz")
            if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not rate > 0 \
                    or not math.isfinite(rate):
                self.bad("rate_hz", f"must be a positive number, got {rate!r}")
            self.rate_hz = float(rate)
        elif rate is not None:
            self.bad("rate_hz", "give either a time column (t) or rate_hz, not both")
        self.date = d.get("date")
        if self.date is not None:
            import datetime

            try:
                self.date = datetime.date.fromisoformat(str(self.date)[:10]).isoformat()
            except ValueError:
                self.bad("date", f"expected an ISO date YYYY-MM-DD, got {d['date']!r}")
        self.declination_rad = None
        if d.get("declination_deg") is not None:
            x = self._numbers([d["declination_deg"]], 1, "declination_deg", "a number of degrees")[0]
            if not -180.0 <= x <= 180.0:
                self.bad("declination_deg", f"must be within [-180, 180] degrees, got {x:g}")
            self.declination_rad = math.radians(x)
        self.name = d.get("name")
        if self.name is not None and not isinstance(self.name, str):
            self.bad("name", "must be a string")
        for tname in _TABLES:
            v = d.get(tname)
            if v is not None and not isinstance(v, dict):
                self.bad(tname, f"must be a table ([{tname}] with its keys), got {type(v).__name__}")
        for tname in ("gyr", "acc"):
            if tname not in d:
                self.bad(tname, f"missing: the IMU needs [{tname}] with columns = [x, y, z] and unit")
        self.gyr = self._sensor(d["gyr"], "gyr", _util.GYR_UNITS, "gyroscope")
        self.acc = self._sensor(d["acc"], "acc", _util.ACC_UNITS, "accelerometer")
        self.mag = self._sensor(d["mag"], "mag", None, "magnetometer") if "mag" in d else None
        self.gps = self._gps(d["gps"]) if "gps" in d else None
        self.ref = self._reference(d["reference"]) if "reference" in d else None

    # -- helpers
    def bad(self, key: str, problem: str, table: str = ""):
        raise ColumnMapError(self.label, f"{_key_name(table, key)}: {problem}")

    def _given(self, key, in_map, in_call, default):
        if in_map is not None and in_call is not None and not _same(in_map, in_call):
            self.bad(key, f"given both in the map ({in_map!r}) and as an option ({in_call!r})")
        if in_map is not None:
            return in_map
        return in_call if in_call is not None else default

    def _numbers(self, v, n, key, what, table=""):
        if isinstance(v, (str, bytes, dict)) or not hasattr(v, "__len__") or len(v) != n:
            self.bad(key, f"expected {what}, got {v!r}", table)
        try:
            out = np.array([float(x) for x in v], dtype=float)
        except (TypeError, ValueError):
            self.bad(key, f"expected {what}, got {v!r}", table)
        if any(isinstance(x, bool) for x in v) or not np.isfinite(out).all():
            self.bad(key, f"expected {what}, got {v!r}", table)
        return out

    def _frame(self, frame, key, table=""):
        try:
            return _util.body_frame_matrix(frame)
        except LogFormatError as exc:
            self.bad(key, exc.problem, table)
        except (TypeError, ValueError):
            self.bad(key, f"a frame name or a 3x3 rotation matrix, got {frame!r}", table)

    def _column(self, v, key, table="") -> str:
        if not isinstance(v, str) or not v.strip():
            self.bad(key, f"expected a column name (a string), got {v!r}", table)
        self.want.setdefault(v.strip(), _key_name(table, key))
        return v.strip()

    def _columns(self, v, n, key, table="") -> list[str]:
        if isinstance(v, str) or not isinstance(v, (list, tuple)) or len(v) != n:
            self.bad(key, f"expected a list of {n} column names, got {v!r}", table)
        return [self._column(x, key, table) for x in v]

    def _unit(self, d, key, units: dict, what: str, table: str) -> float:
        if key not in d:
            self.bad(key, f"missing: give the {what} unit ({', '.join(units)}); there are no "
                     "silent default units", table)
        u = d[key]
        k = str(u).strip().lower()
        for name, f in units.items():
            if k == name.lower():
                return float(f)
        self.bad(key, f"unknown {what} unit '{u}' (accepted: {', '.join(units)})", table)

    def _time(self, d, table, *, required):
        """``[(column, factor), ...]`` (the time is their sum) or None when not given."""
        if "t" not in d:
            if "t_unit" in d:
                self.bad("t_unit", "given without t", table)
            if required:
                self.bad("t", "missing", table)
            return None
        t = d["t"]
        cols = [t] if isinstance(t, str) else t
        if not isinstance(cols, (list, tuple)) or not cols:
            self.bad("t", f"expected a column name or a list of names that add up, got {t!r}", table)
        cols = [self._column(c, "t", table) for c in cols]
        if "t_unit" not in d:
            self.bad("t_unit", f"missing: give the time unit ({', '.join(_util.TIME_UNITS)}) of t; "
                     "there are no silent default units", table)
        u = d["t_unit"]
        units = [u] if isinstance(u, str) else u
        if not isinstance(units, (list, tuple)) or len(units) != len(cols):
            self.bad("t_unit", f"give one unit per time column ({len(cols)}), got {u!r}", table)
        out = []
        for c, unit in zip(cols, units):
            out.append((c, self._unit({"t_unit": unit}, "t_unit", _util.TIME_UNITS, "time", table)))
        return out

    def _sensor(self, d, table, units, what):
        _check_keys(d, table, self.label)
        if "columns" not in d:
            self.bad("columns", "missing: list the x, y, z column names", table)
        s = {"columns": self._columns(d["columns"], 3, "columns", table)}
        if units is None:  # the magnetometer: canonical unit and factor
            if "unit" not in d:
                self.bad("unit", f"missing: give the magnetometer unit ({_util.MAG_UNITS_ACCEPTED}); "
                         "there are no silent default units", table)
            try:
                s["unit"], s["factor"] = _util.mag_unit(d["unit"])
            except LogFormatError as exc:
                self.bad("unit", exc.problem, table)
        else:
            s["factor"] = self._unit(d, "unit", units, what, table)
        s["unit_in_file"] = str(d["unit"])
        sign = np.ones(3)
        if "sign" in d:
            sign = self._numbers(d["sign"], 3, "sign", "three signs, each 1 or -1", table)
            if not np.all(np.abs(sign) == 1.0):
                self.bad("sign", f"each sign must be 1 or -1, got {d['sign']!r}", table)
        s["sign"] = sign
        M = self._frame(d["frame"], "frame", table) if "frame" in d else self.M
        s["frame"] = d.get("frame", self.frame_name if isinstance(self.frame_name, str) else "matrix")
        # v_body = C_mount M (sign * v): one matrix per sensor
        s["R"] = self.C_mount @ M @ np.diag(sign)
        s["factor"] = float(s["factor"])
        if table == "mag":
            s["t"] = self._time(d, table, required=False)
        return s

    def _position(self, d, table, *, required):
        keys = [k for k in ("lat", "lon", "alt") if k in d]
        if not keys:
            if required:
                self.bad("lat", "missing: a GPS fix needs lat, lon and alt columns", table)
            return None
        if len(keys) != 3:
            missing = [k for k in ("lat", "lon", "alt") if k not in d]
            self.bad(missing[0], "missing: give lat, lon and alt together", table)
        return {"cols": [self._column(d[k], k, table) for k in ("lat", "lon", "alt")],
                "f_latlon": self._unit(d, "latlon_unit", ANGLE_UNITS, "latitude/longitude", table),
                "f_alt": self._unit(d, "alt_unit", LENGTH_UNITS, "altitude", table)}

    def _velocity(self, d, table):
        have = [k for k in ("vn", "ve", "vd", "vu") if k in d]
        if not have:
            if "vel_unit" in d:
                self.bad("vel_unit", "given without velocity columns (vn, ve, vd or vu)", table)
            return None
        if "vd" in d and "vu" in d:
            self.bad("vu", "give vd (down) or vu (up), not both", table)
        vert = "vd" if "vd" in d else "vu"
        for k in ("vn", "ve", vert):
            if k not in d:
                self.bad(k if k != "vu" else "vd", "missing: give vn, ve and vd (or vu) together", table)
        return {"cols": [self._column(d[k], k, table) for k in ("vn", "ve", vert)],
                "up": vert == "vu",
                "f": self._unit(d, "vel_unit", SPEED_UNITS, "velocity", table)}

    def _gps(self, d):
        table = "gps"
        _check_keys(d, table, self.label)
        g = {"t": self._time(d, table, required=False)}
        if g["t"] is None and self.t is None:
            self.bad("t", "missing: the IMU time comes from rate_hz, so the GPS needs its own t", table)
        g["pos"] = self._position(d, table, required=True)
        g["vel"] = self._velocity(d, table)
        mode = d.get("velocity", "columns" if g["vel"] is not None else "none")
        if mode not in ("columns", "from-positions", "none"):
            self.bad("velocity", f"must be 'columns', 'from-positions' or 'none', got {mode!r}", table)
        if mode == "columns" and g["vel"] is None:
            self.bad("velocity", "'columns' needs vn, ve and vd (or vu)", table)
        if mode != "columns" and g["vel"] is not None:
            self.bad("velocity", f"'{mode}' but velocity columns are given too", table)
        g["mode"] = mode
        w = d.get("velocity_window_s", 2.0)
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not w > 0 or not math.isfinite(w):
            self.bad("velocity_window_s", f"must be a positive number of seconds, got {w!r}", table)
        if "velocity_window_s" in d and mode != "from-positions":
            self.bad("velocity_window_s", "only with velocity = \"from-positions\"", table)
        g["window_s"] = float(w)
        g["sats"] = self._column(d["satellites"], "satellites", table) if "satellites" in d else None
        return g

    def _reference(self, d):
        table = "reference"
        _check_keys(d, table, self.label)
        r = {"t": self._time(d, table, required=False)}
        if r["t"] is None and self.t is None:
            self.bad("t", "missing: the IMU time comes from rate_hz, so the reference needs its own t", table)
        euler = [k for k in ("roll", "pitch", "yaw") if k in d]
        if euler and "q" in d:
            self.bad("q", "give roll/pitch/yaw or q, not both", table)
        if euler:
            if len(euler) != 3:
                missing = [k for k in ("roll", "pitch", "yaw") if k not in d][0]
                self.bad(missing, "missing: give roll, pitch and yaw together", table)
            r["euler"] = [self._column(d[k], k, table) for k in ("roll", "pitch", "yaw")]
            r["f_angle"] = self._unit(d, "angle_unit", ANGLE_UNITS, "attitude angle", table)
        elif "q" in d:
            r["q"] = self._columns(d["q"], 4, "q", table)
            if "angle_unit" in d:
                self.bad("angle_unit", "only with roll/pitch/yaw (q has no unit)", table)
        else:
            self.bad("q", "missing: give roll, pitch, yaw (and angle_unit) or q = [w, x, y, z]", table)
        r["pos"] = self._position(d, table, required=False)
        r["vel"] = self._velocity(d, table)
        r["valid"] = self._column(d["valid"], "valid", table) if "valid" in d else None
        h = d.get("heading")
        if h is not None and h not in ("true", "magnetic"):
            self.bad("heading", f"must be \"true\" or \"magnetic\", got {h!r}", table)
        r["heading"] = h
        return r


def _same(a, b) -> bool:
    try:
        return bool(np.array_equal(np.asarray(a, dtype=object), np.asarray(b, dtype=object)))
    except Exception:
        return a == b


def _expand_columns(columns) -> dict:
    """The older flat form: ``t``, ``gyr_x`` … ``mag_z`` (or ``gyr``/``acc``/``mag`` lists)."""
    if not isinstance(columns, dict):
        raise ConfigError("generic-csv needs columns={...} mapping t, gyr_x..acc_z (and mag_x..mag_z) to header names")
    out = {}
    for k, v in columns.items():
        if k in ("gyr", "acc", "mag"):
            if isinstance(v, str) or len(v) != 3:
                raise ConfigError(f"columns['{k}'] must list three header names (x, y, z), got {v!r}")
            out.update({f"{k}_{a}": str(n) for a, n in zip("xyz", v)})
        else:
            out[k] = str(v)
    known = {"t", *_IMU_KEYS, *_MAG_KEYS}
    unknown = [k for k in out if k not in known]
    if unknown:
        raise ConfigError(f"unknown key '{unknown[0]}' in columns (known: t, gyr_x..gyr_z, acc_x..acc_z, mag_x..mag_z)")
    missing = [k for k in _IMU_KEYS if k not in out]
    if missing:
        raise ConfigError(f"columns is missing '{missing[0]}' (the IMU needs gyr_x..gyr_z and acc_x..acc_z)")
    mag = [k for k in _MAG_KEYS if k in out]
    if mag and len(mag) != 3:
        raise ConfigError("columns must give all of mag_x, mag_y, mag_z or none")
    return out


def _is_flat(columns: dict) -> bool:
    """The older flat form: only ``t``/``gyr_x``…/``gyr``… keys, and no table among the values."""
    flat_keys = {"t", "gyr", "acc", "mag", *_IMU_KEYS, *_MAG_KEYS}
    return all(k in flat_keys for k in columns) and not any(isinstance(v, dict) for v in columns.values()) \
        and "t_unit" not in columns


def _from_flat(columns: dict, units) -> dict:
    """The flat form and its ``units`` as a column map."""
    cols = _expand_columns(columns)
    has_mag = "mag_x" in cols
    if not isinstance(units, dict):
        raise ConfigError("generic-csv needs units={'t': ..., 'gyr': ..., 'acc': ...[, 'mag': ...]}")
    need = (["t"] if "t" in cols else []) + ["gyr", "acc"] + (["mag"] if has_mag else [])
    missing = [k for k in need if k not in units]
    if missing:
        raise ConfigError(
            f"units is missing '{missing[0]}' (no silent default units: give units for {', '.join(need)})"
        )
    d = {"gyr": {"columns": [cols[f"gyr_{a}"] for a in "xyz"], "unit": units["gyr"]},
         "acc": {"columns": [cols[f"acc_{a}"] for a in "xyz"], "unit": units["acc"]}}
    if "t" in cols:
        d["t"], d["t_unit"] = cols["t"], units["t"]
    if has_mag:
        d["mag"] = {"columns": [cols[f"mag_{a}"] for a in "xyz"], "unit": units["mag"]}
    return d


# ---- the CSV -----------------------------------------------------------------------------------

def _read_table(path: Path, want: dict[str, str], label: str, delimiter: str, notes: list):
    """``(values (n_rows, len(want)), file line of each row)`` of the mapped columns only (the
    others may hold anything, e.g. text).  Blank and ``#`` lines are skipped, an empty field
    reads as NaN, a trailing delimiter is tolerated; a short line, a number that is not one and
    a missing column are errors naming the line and the column; a last line without a line
    end (a cut file) is not used, with a note."""
    if not path.is_file():
        raise LogFormatError(path, "file not found")
    if path.stat().st_size == 0:
        raise LogFormatError(path, "empty file (expected a header line naming the columns)")
    h_index, header = _util._header_line(path)
    names = [n.strip() for n in header.split(delimiter)]
    while names and names[-1] == "":
        names.pop()  # trailing delimiter
    if not names:
        raise LogFormatError(path, f"line {h_index + 1}: header names no columns")
    idx = []
    for col, key in want.items():
        k = names.count(col)
        if k == 0:
            hint = _util.closest_name(col, [n for n in names if n not in want])
            raise LogFormatError(path, f"missing column '{col}' (named by {key} in {label}) "
                                 f"(found: {', '.join(names)}){hint}")
        if k > 1:
            raise LogFormatError(path, f"line {h_index + 1}: column name '{col}' (named by {key} in "
                                 f"{label}) appears twice in the header")
        idx.append(names.index(col))
    n = len(names)
    nan = float("nan")
    rows, lines_of = [], []
    with open(path, encoding="utf-8-sig", errors="replace") as fh:
        lines = fh.readlines()
    last = None
    for lineno in range(len(lines), h_index + 1, -1):  # the last data line (1-based)
        s = lines[lineno - 1].strip()
        if s and not s.startswith("#"):
            last = lineno
            break
    for lineno in range(h_index + 2, len(lines) + 1):
        line = lines[lineno - 1]
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        cut = not line.endswith(("\n", "\r"))
        fields = line.rstrip("\r\n").split(delimiter)
        if len(fields) < n:
            more = " (the last line is cut short: truncated file?)" if cut else ""
            raise LogFormatError(path, f"line {lineno} has {len(fields)} fields but the header has {n}{more}")
        if len(fields) > n and any(f.strip() for f in fields[n:]):
            raise LogFormatError(path, f"line {lineno} has {len(fields)} fields but the header has {n}")
        if cut and lineno == last:
            text = (f"{path.name}: line {lineno} (the last) has no line end: the file may be cut short "
                    "inside it (a cut number reads as a wrong value), so that row is not used")
            notes.append(text)
            continue
        try:
            rows.append([float(f) if f.strip() else nan for f in (fields[j] for j in idx)])
        except ValueError:
            for j, col in zip(idx, want):
                f = fields[j].strip()
                try:
                    float(f) if f else None
                except ValueError:
                    raise LogFormatError(path, f"line {lineno}, column '{col}': cannot read "
                                         f"'{f[:40]}' as a number") from None
            raise
        lines_of.append(lineno)
    if not rows:
        raise LogFormatError(path, "header only, no data rows")
    return np.array(rows, dtype=float).reshape(len(rows), len(want)), np.array(lines_of, dtype=np.int64)


# ---- reading ------------------------------------------------------------------------------------

def read_generic_csv(
    path,
    *,
    columns=None,
    units: dict | None = None,
    frame=None,
    mounting=None,
    rate_hz: float | None = None,
    delimiter: str | None = None,
) -> SensorLog:
    """Read a CSV file with a user-given column map (see the module doc and docs/csv_columns.md).

    ``columns``: the column map (a TOML/JSON file path or a dict; or the older flat form with
    ``units``).  ``frame``, ``mounting``, ``rate_hz`` and ``delimiter`` may be given here
    instead of in the map (both: they must agree).
    """
    path = Path(path)
    if columns is None:
        raise ConfigError(
            "format 'generic-csv' needs columns= (a column map): columns=FILE.toml (the command "
            "line's --columns FILE.toml; see docs/csv_columns.md), or columns={'t': ..., 'gyr_x': ..., ...} "
            "with units={'t': 's', 'gyr': 'deg/s', 'acc': 'g', 'mag': 'uT'} (no default column names or units)"
        )
    raw, label = load_column_map(columns)
    if _is_flat(raw):
        d = _from_flat(raw, units)
    else:
        if units is not None:
            raise ColumnMapError(label, "units= is for the flat column form; in a column map give "
                                 "each stream's unit in its table ([gyr] unit = ...)")
        d = raw
    spec = _Map(d, label, frame=frame, mounting=mounting, rate_hz=rate_hz, delimiter=delimiter)

    notes: list[str] = []
    want = spec.want
    values, lines_of = _read_table(path, want, label, spec.delimiter, notes)
    pos = {c: i for i, c in enumerate(want)}

    def col(name):
        return values[:, pos[name]]

    def vec(names):
        return np.column_stack([col(c) for c in names])

    def time(parts):
        t = np.zeros(len(values))
        for c, f in parts:
            t = t + col(c) * f
        return t

    def some(names):
        return np.isfinite(vec(names)).any(axis=1)

    n_rows = len(values)
    t_imu = time(spec.t) if spec.t is not None else np.arange(n_rows) / spec.rate_hz
    # Which rows hold which stream (a mixed file interleaves IMU rows and GPS rows).
    imu_vals = some(spec.gyr["columns"] + spec.acc["columns"])
    other = np.zeros(n_rows, dtype=bool)
    streams = {}
    if spec.mag is not None:
        tm = time(spec.mag["t"]) if spec.mag["t"] is not None else t_imu
        rows = np.isfinite(tm) & some(spec.mag["columns"])
        streams["mag"] = (tm, rows)
        other |= some(spec.mag["columns"])
    if spec.gps is not None:
        tg = time(spec.gps["t"]) if spec.gps["t"] is not None else t_imu
        rows = np.isfinite(tg) & some(spec.gps["pos"]["cols"])
        streams["gps"] = (tg, rows)
        other |= some(spec.gps["pos"]["cols"])
    if spec.ref is not None:
        r = spec.ref
        ref_cols = (r.get("euler") or r.get("q")) + (r["pos"]["cols"] if r["pos"] else []) \
            + (r["vel"]["cols"] if r["vel"] else [])
        tr = time(r["t"]) if r["t"] is not None else t_imu
        rows = np.isfinite(tr) & some(ref_cols)
        streams["reference"] = (tr, rows)
        other |= some(ref_cols)
    imu_rows = np.isfinite(t_imu) & (imu_vals | ~other)
    if not imu_rows.any():
        raise LogFormatError(path, "no IMU rows (rows with the IMU time set and a gyroscope or "
                             "accelerometer value)")
    used = imu_rows.copy()
    for _, rows in streams.values():
        used |= rows
    if (~used).sum():
        notes.append(f"{int((~used).sum())} rows hold no sample of any stream read (no time or no "
                     "value): ignored")
    row_lines = {"imu": lines_of[imu_rows]}

    meta = {
        "source": "generic-csv",
        "format": "generic-csv",
        "path": str(path),
        "name": spec.name or path.stem,
        "column_map": label,
        "columns": _util.json_safe(raw),
        "units": {"t": "s", "gyr": "rad/s", "acc": "m/s^2"},
        "units_in_file": {"t": [u for _, u in spec.t] if spec.t else f"k / {spec.rate_hz:g} Hz",
                          "gyr": spec.gyr["unit_in_file"], "acc": spec.acc["unit_in_file"]},
        "frames": {
            "body": "FRD",
            "nav": "NED",
            "sensor_frame": spec.frame_name,
            "mounting_deg": spec.mounting_deg,
            "sensor_to_body": spec.gyr["R"].tolist(),
            "conversion": "v_body = C_mount · M_frame · (sign ∘ v_file)",
        },
    }
    if _is_flat(raw):
        meta["columns"] = _expand_columns(raw)
    if spec.date is not None:
        meta["date"] = spec.date
    if spec.declination_rad is not None:
        meta["declination_rad"] = spec.declination_rad

    t = t_imu[imu_rows]
    gyr = vec(spec.gyr["columns"])[imu_rows] * spec.gyr["factor"] @ spec.gyr["R"].T
    acc = vec(spec.acc["columns"])[imu_rows] * spec.acc["factor"] @ spec.acc["R"].T
    imu = ImuStream(t, gyr, acc)
    mag = None
    if spec.mag is not None:
        tm, rows = streams["mag"]
        if rows.any():
            m = vec(spec.mag["columns"])[rows] * spec.mag["factor"] @ spec.mag["R"].T
            mag = MagStream(tm[rows], m, spec.mag["unit"])
            row_lines["mag"] = lines_of[rows]
            meta["units"]["mag"] = spec.mag["unit"]
            meta["units_in_file"]["mag"] = spec.mag["unit_in_file"]
            meta["frames"]["mag_to_body"] = spec.mag["R"].tolist()
        else:
            notes.append("the magnetometer columns hold no value: no magnetometer stream")
    else:
        notes.append("no magnetometer columns given: no magnetometer stream")
    gps = _gps_stream(spec, streams, vec, col, notes, meta, row_lines, lines_of) if spec.gps else None
    ref = _reference_stream(spec, streams, vec, col, notes, meta, row_lines, lines_of) if spec.ref else None
    meta["position_known"] = gps is not None
    for text in notes:
        _util.add_note(meta, text)
    _warn_gravity_sign(acc, meta)
    log = SensorLog(imu=imu, mag=mag, gps=gps, reference=ref, meta=meta)

    def row_name(stream, i):
        return f"line {int(row_lines[stream][i])}"

    log = sanitize(log, path, row_name=row_name)
    dropped = _dropped_times(t, log.imu.t)
    if len(dropped):
        meta["imu_dropped_t"] = dropped.tolist()
    return log


def _gps_stream(spec, streams, vec, col, notes, meta, row_lines, lines_of):
    g = spec.gps
    tg, rows = streams["gps"]
    if not rows.any():
        notes.append("the GPS columns hold no fix: no GPS stream")
        return None
    p = vec(g["pos"]["cols"])[rows]
    lat, lon = p[:, 0] * g["pos"]["f_latlon"], p[:, 1] * g["pos"]["f_latlon"]
    alt = p[:, 2] * g["pos"]["f_alt"]
    tg = tg[rows]
    v = np.full((len(tg), 3), np.nan)
    if g["mode"] == "columns":
        v = vec(g["vel"]["cols"])[rows] * g["vel"]["f"]
        if g["vel"]["up"]:
            v[:, 2] = -v[:, 2]
    elif g["mode"] == "from-positions":
        v = _velocity_from_positions(tg, lat, lon, alt, g["window_s"])
        notes.append(f"GPS velocity derived from position differences (central, over "
                     f"{g['window_s']:g} s): velocity = \"from-positions\" in the column map")
        meta["gps_velocity"] = f"central differences of the local NED positions over {g['window_s']:g} s"
    else:
        notes.append("GPS without velocity columns (vn, ve, vd): no course or acceleration aid; "
                     "velocity = \"from-positions\" in [gps] derives it from the positions")
    extra = {}
    if g["sats"] is not None:
        extra["satellites"] = col(g["sats"])[rows]
    row_lines["gps"] = lines_of[rows]
    meta["units"].update({"lat_lon": "rad", "alt": "m", "v_n": "m/s"})
    return GpsStream(tg, lat, lon, alt, v, extra)


def _velocity_from_positions(t, lat, lon, alt, window_s):
    import pymap3d

    from mponav.io.rosbag import velocity_from_fixes

    v = np.full((len(t), 3), np.nan)
    fin = np.isfinite(lat) & np.isfinite(lon) & np.isfinite(alt) & np.isfinite(t)
    if fin.sum() < 2 or np.any(np.diff(t[fin]) <= 0):
        return v  # too few fixes, or a time that goes back: sanitize names it
    i0 = int(np.flatnonzero(fin)[0])
    n, e, d = pymap3d.geodetic2ned(lat[fin], lon[fin], alt[fin], lat[i0], lon[i0], alt[i0], deg=False)
    v[fin] = velocity_from_fixes(t[fin], n, e, d, window_s)
    return v


def _reference_stream(spec, streams, vec, col, notes, meta, row_lines, lines_of):
    from mponav.rotation import q_wxyz_from_euler

    r = spec.ref
    tr, rows = streams["reference"]
    if not rows.any():
        notes.append("the reference columns hold no value: no reference")
        return None
    tr = tr[rows]
    valid = np.ones(len(tr), dtype=bool)
    if "euler" in r:
        q = q_wxyz_from_euler(vec(r["euler"])[rows] * r["f_angle"])
    else:
        q = vec(r["q"])[rows]
        with np.errstate(invalid="ignore"):
            norm = np.linalg.norm(q, axis=1)
        ok = np.isfinite(norm) & (np.abs(norm - 1.0) <= 0.1)
        off = np.isfinite(norm) & ~ok
        if off.any():
            notes.append(f"{int(off.sum())} reference quaternions far from unit length (norm off by "
                         "more than 10 %) not used")
        if ok.any():
            dev = float(np.max(np.abs(norm[ok] - 1.0)))
            if dev > 1e-3:
                notes.append(f"reference quaternions normalised (norm off by up to {dev:.3g})")
        # rows already unit to 1e-12 are kept bit for bit (a file written from a log reads back as it)
        scale = np.where(ok & (np.abs(norm - 1.0) > 1e-12), norm, 1.0)
        q = np.where(ok[:, None], q / scale[:, None], np.nan)
        valid &= ok
    lat = lon = alt = v = None
    if r["pos"] is not None:
        p = vec(r["pos"]["cols"])[rows]
        lat, lon = p[:, 0] * r["pos"]["f_latlon"], p[:, 1] * r["pos"]["f_latlon"]
        alt = p[:, 2] * r["pos"]["f_alt"]
    if r["vel"] is not None:
        v = vec(r["vel"]["cols"])[rows] * r["vel"]["f"]
        if r["vel"]["up"]:
            v[:, 2] = -v[:, 2]
    if r["valid"] is not None:
        x = col(r["valid"])[rows]
        valid &= np.isfinite(x) & (x != 0)
    if r["heading"] is not None:
        meta["heading_reference"] = r["heading"]
    meta["frames"]["reference"] = "q_wxyz rotates body (FRD) vectors into NED"
    row_lines["reference"] = lines_of[rows]
    return ReferenceStream(tr, q, lat, lon, alt, v, valid=valid)


def _dropped_times(t_in: np.ndarray, t_kept: np.ndarray) -> np.ndarray:
    """The times of the input IMU rows that are not in the log (each kept time matches the
    first input row with that time; the input times do not decrease, sanitize checked)."""
    if len(t_kept) == len(t_in):
        return np.zeros(0)
    used = np.zeros(len(t_in), dtype=bool)
    k = np.searchsorted(t_in, t_kept, side="left")
    used[k[(k < len(t_in))]] = True
    return t_in[~used]


def _warn_gravity_sign(acc_b: np.ndarray, meta: dict) -> None:
    """A level FRD accelerometer at rest reads [0, 0, -g]; +g on z hints at a wrong frame or sign."""
    a = acc_b[: min(len(acc_b), 500)]
    a = a[np.isfinite(a).all(axis=1)]
    if len(a) == 0:
        return
    med = np.median(a, axis=0)
    if med[2] > 0.5 * _util.STANDARD_GRAVITY and abs(med[2]) > np.hypot(med[0], med[1]):
        meta.setdefault("warnings", []).append(
            f"the accelerometer reads {med[2]:+.2f} m/s^2 on body z at the start: in FRD a level sensor "
            "at rest reads -g, so the frame (z up?) or the sign convention may be wrong"
        )
