"""Any CSV file with an IMU (and optionally a magnetometer), given a column map and units.

Example::

    read_log("flight.csv", format="generic-csv",
             columns={"t": "time_ms", "gyr": ["gx", "gy", "gz"], "acc": ["ax", "ay", "az"],
                      "mag": ["mx", "my", "mz"]},
             units={"t": "ms", "gyr": "deg/s", "acc": "g", "mag": "uT"},
             frame="FLU")

``columns`` maps ``t``, ``gyr_x`` … ``acc_z`` and optionally ``mag_x`` … ``mag_z`` to header
names (``gyr``/``acc``/``mag`` with a list of three names is a shorthand).  Without ``t``,
give ``rate_hz`` (then ``t = k / rate_hz``).  ``units`` is required for every stream read —
there are no silent defaults: ``t`` (s, ms, us, ns), ``gyr`` (rad/s, deg/s), ``acc``
(m/s^2, g, mg), ``mag`` (uT, nT, mT, T, G, mG, a.u.).  ``frame`` names the sensor axes
(FRD, NED, FLU, NWU, RFU, ENU) or is a 3×3 rotation ``M`` with ``v_FRD = M v_sensor``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mponav.errors import ConfigError
from mponav.io import _util
from mponav.log import ImuStream, MagStream, SensorLog, sanitize

__all__ = ["read_generic_csv"]

_IMU_KEYS = ("gyr_x", "gyr_y", "gyr_z", "acc_x", "acc_y", "acc_z")
_MAG_KEYS = ("mag_x", "mag_y", "mag_z")


def _expand_columns(columns) -> dict:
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


def read_generic_csv(
    path,
    *,
    columns: dict | None = None,
    units: dict | None = None,
    frame="FRD",
    rate_hz: float | None = None,
    delimiter: str = ",",
) -> SensorLog:
    """Read a CSV file with a user-given column map, units and sensor frame (see the module doc)."""
    path = Path(path)
    if columns is None:
        raise ConfigError(
            "format 'generic-csv' needs columns={'t': ..., 'gyr_x': ..., ...} and units={'t': 's', "
            "'gyr': 'deg/s', 'acc': 'g', 'mag': 'uT'} (no default column names or units)"
        )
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
    if "t" not in cols and rate_hz is None:
        raise ConfigError("give a time column (columns['t']) or rate_hz")
    M = _util.body_frame_matrix(frame)

    csv_notes: list[str] = []
    names, d = _util.read_numeric_csv(path, delimiter=delimiter, notes=csv_notes)
    wanted = [cols[k] for k in ("t", *_IMU_KEYS, *_MAG_KEYS) if k in cols]
    _util.require_columns(path, names, wanted)

    def col(key):
        return d[:, names.index(cols[key])]

    if "t" in cols:
        t = col("t") * _util.unit_factor(_util.TIME_UNITS, units["t"], "time")
    else:
        if not rate_hz > 0:
            raise ConfigError(f"rate_hz must be positive, got {rate_hz!r}")
        t = np.arange(len(d)) / float(rate_hz)
    gyr = np.column_stack([col(k) for k in _IMU_KEYS[:3]])
    gyr = gyr * _util.unit_factor(_util.GYR_UNITS, units["gyr"], "gyroscope")
    acc = np.column_stack([col(k) for k in _IMU_KEYS[3:]])
    acc = acc * _util.unit_factor(_util.ACC_UNITS, units["acc"], "accelerometer")
    meta = {
        "source": "generic-csv",
        "format": "generic-csv",
        "path": str(path),
        "name": path.stem,
        "columns": cols,
        "units": {"t": "s", "gyr": "rad/s", "acc": "m/s^2"},
        "units_in_file": dict(units),
        "frames": {
            "body": "FRD",
            "nav": "NED",
            "sensor_frame": frame if isinstance(frame, str) else "matrix",
            "sensor_to_body": M.tolist(),
        },
        "position_known": False,
    }
    mag = None
    if has_mag:
        unit, factor = _util.mag_unit(units["mag"])
        m = np.column_stack([col(k) for k in _MAG_KEYS]) * factor
        mag = MagStream(t, m @ M.T, unit)
        meta["units"]["mag"] = unit
    else:
        _util.add_note(meta, "no magnetometer columns given: no magnetometer stream")
    for n in csv_notes:
        _util.add_note(meta, n)
    acc_b = acc @ M.T
    _warn_gravity_sign(acc_b, meta)
    log = SensorLog(imu=ImuStream(t, gyr @ M.T, acc_b), mag=mag, meta=meta)
    return sanitize(log, path)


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
