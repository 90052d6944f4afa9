"""x-io Technologies CSV logs (the Fusion example ``sensor_data.csv``, NGIMU-style ``sensors.csv``).

Header: ``Time (s)``, ``Gyroscope X (deg/s)`` …, ``Accelerometer X (g)`` …, and optionally
``Magnetometer X (uT)`` …; the unit in parentheses is read and converted to SI.  Other
columns (barometer, ...) are ignored.

Frame.  The x-io sensor axes have z pointing up at rest: the shared log reads +0.99 g on z
while level, and the magnetometer's z component is negative (the field points down in the
northern hemisphere).  So, as for BROAD, ``FRD = (x, -y, -z)`` of the sensor axes.

The magnetometer in these files is sampled-and-held at the IMU rate (about 20 Hz of new
values at 100 Hz in the Fusion example); by default only the rows where the reading changes
are kept (``mag_dedupe=True``), so a filter does not reuse one measurement five times.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from mponav.errors import LogFormatError
from mponav.io import _util
from mponav.log import ImuStream, MagStream, SensorLog, sanitize

__all__ = ["looks_xio_csv", "read_xio_csv"]

_COL = re.compile(r"^(Gyroscope|Accelerometer|Magnetometer) ([XYZ]) \((.+)\)$")
_TIME = re.compile(r"^Time \((.+)\)$")


def looks_xio_csv(path) -> bool:
    p = Path(path)
    if not (p.is_file() and p.suffix.lower() == ".csv"):
        return False
    try:
        with open(p, encoding="utf-8-sig", errors="replace") as fh:
            head = fh.readline()
    except OSError:
        return False
    names = [n.strip() for n in head.split(",")]
    return bool(names) and bool(_TIME.match(names[0])) and any(_COL.match(n) for n in names)


def read_xio_csv(path, *, mag_dedupe: bool = True) -> SensorLog:
    """Read an x-io CSV log into a sanitized :class:`SensorLog` (FRD, SI)."""
    path = Path(path)
    csv_notes: list[str] = []
    names, d = _util.read_numeric_csv(path, notes=csv_notes)
    t_col = [i for i, n in enumerate(names) if _TIME.match(n)]
    if not t_col:
        raise LogFormatError(path, f"missing column 'Time (s)' (found: {', '.join(names)})"
                             + _util.closest_name("Time (s)", names))
    t = d[:, t_col[0]] * _util.unit_factor(_util.TIME_UNITS, _TIME.match(names[t_col[0]]).group(1), "time", path)
    groups: dict[str, dict[str, tuple[int, str]]] = {}
    for i, n in enumerate(names):
        m = _COL.match(n)
        if m:
            groups.setdefault(m.group(1), {})[m.group(2)] = (i, m.group(3))

    def vec(kind):
        g = groups.get(kind, {})
        if set(g) != {"X", "Y", "Z"}:
            missing = [a for a in "XYZ" if a not in g]
            raise LogFormatError(path, f"missing column '{kind} {missing[0]} (unit)' (found: {', '.join(names)})")
        units = {u for _, u in g.values()}
        if len(units) != 1:
            raise LogFormatError(path, f"{kind} columns have different units: {', '.join(sorted(units))}")
        return np.column_stack([d[:, g[a][0]] for a in "XYZ"]), units.pop()

    gyr, gu = vec("Gyroscope")
    acc, au = vec("Accelerometer")
    flip = _util.FRD_FROM_ZUP
    gyr = gyr * _util.unit_factor(_util.GYR_UNITS, gu, "gyroscope", path) * flip
    acc = acc * _util.unit_factor(_util.ACC_UNITS, au, "accelerometer", path) * flip
    meta = {
        "source": "xio-csv",
        "format": "xio-csv",
        "path": str(path),
        "name": path.stem,
        "units": {"t": "s", "gyr": "rad/s", "acc": "m/s^2"},
        "units_in_file": {"gyr": gu, "acc": au},
        "frames": {
            "body": "FRD",
            "nav": "NED",
            "sensor_to_body": "FRD = (x, -y, -z) of the x-io sensor axes (z up at rest)",
        },
        "sensor": "x-io Technologies IMU",
        "position_known": False,
    }
    for n in csv_notes:
        _util.add_note(meta, n)
    mag = None
    if "Magnetometer" in groups:
        m, mu = vec("Magnetometer")
        unit, factor = _util.mag_unit(mu, path)
        m = m * factor * flip
        tm = t
        if mag_dedupe:
            fin = np.isfinite(m).all(axis=1)
            new = np.r_[True, (np.diff(m, axis=0) != 0).any(axis=1)] | ~fin
            meta["mag_held_rows_dropped"] = int((~new).sum())
            m, tm = m[new], t[new]
            _util.add_note(meta, "magnetometer is sampled-and-held in the file; repeated readings dropped")
        mag = MagStream(tm, m, unit)
        meta["units"]["mag"] = unit
        meta["units_in_file"]["mag"] = mu
    else:
        _util.add_note(meta, "no magnetometer columns: no magnetometer stream")
    log = SensorLog(imu=ImuStream(t, gyr, acc), mag=mag, meta=meta)
    return sanitize(log, path)
