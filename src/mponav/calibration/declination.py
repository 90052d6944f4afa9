"""Declination, inclination and the NED geomagnetic field from the World Magnetic Model.

Uses the coefficient files shipped with ``pygeomag`` (1.1: WMM2010, WMM2015v2, WMM2020,
WMM2025).  With ``model="auto"`` the model whose 5-year life span contains the date is used:

=========  ===============
model      valid (decimal years)
=========  ===============
WMM2025    2025.0 – 2030.0
WMM2020    2020.0 – 2025.0
WMM2015v2  2015.0 – 2020.0
WMM2010    2010.0 – 2015.0
=========  ===============

(a boundary date goes to the newer model).  Outside every life span the nearest model is
extrapolated with its secular variation and a :class:`GeomagModelWarning` is issued; more
than :data:`MAX_EXTRAPOLATION_YEARS` outside is refused.  A warning is also issued outside
the model's altitude range (−1 km to 850 km) and where the horizontal field is below
2000 nT (the WMM "blackout zone" near the magnetic poles, where declination is unreliable).

There is no default place or date: every call needs both.  Latitude/longitude are geodetic
(rad), altitude in m above the WGS-84 ellipsoid.  Declination is east-positive
(true = magnetic + declination); inclination is positive downward.
"""

from __future__ import annotations

import datetime as _dt
import functools
import os
import warnings
from dataclasses import dataclass

import numpy as np

__all__ = [
    "MAX_EXTRAPOLATION_YEARS",
    "MODELS",
    "GeomagModelWarning",
    "MagneticField",
    "decimal_year",
    "declination",
    "magnetic_field",
    "select_model",
]

#: Model name → (coefficient file inside the pygeomag package, first year, last year).
MODELS: dict[str, tuple[str, float, float]] = {
    "WMM2025": ("wmm/WMM_2025.COF", 2025.0, 2030.0),
    "WMM2020": ("wmm/WMM_2020.COF", 2020.0, 2025.0),
    "WMM2015v2": ("wmm/WMM_2015v2.COF", 2015.0, 2020.0),
    "WMM2010": ("wmm/WMM_2010.COF", 2010.0, 2015.0),
}
#: Years outside every model's life span beyond which a date is refused.
MAX_EXTRAPOLATION_YEARS = 5.0
_ALT_RANGE_M = (-1_000.0, 850_000.0)
_BLACKOUT_NT = 2000.0


class GeomagModelWarning(UserWarning):
    """The geomagnetic model is used outside its validity (date, altitude) or near a pole."""


@dataclass(frozen=True, eq=False)
class MagneticField:
    """Geomagnetic field at one place and date.

    ``declination`` and ``inclination`` in rad; ``B_n_nT`` = (north, east, down) in nT;
    ``model`` the WMM version used; ``within_validity`` False if extrapolated in time;
    ``blackout`` True where the horizontal field is below 2000 nT.
    """

    declination: float
    inclination: float
    B_n_nT: np.ndarray
    total_nT: float
    horizontal_nT: float
    model: str
    decimal_year: float
    within_validity: bool
    blackout: bool

    @property
    def B_n_uT(self) -> np.ndarray:
        """NED field in µT (the package's default magnetometer unit)."""
        return self.B_n_nT / 1000.0


def decimal_year(date) -> float:
    """Decimal year of a ``datetime`` (naive = UTC), ``date``, ``numpy.datetime64`` or number.

    ``year + (t − 1 Jan) / (length of that year)``, so 2020-07-02 00:00 is 2020.5.
    """
    if isinstance(date, np.datetime64):
        date = date.astype("datetime64[us]").astype(_dt.datetime)
    if isinstance(date, _dt.datetime):
        if date.tzinfo is not None:
            date = date.astimezone(_dt.timezone.utc).replace(tzinfo=None)
        start = _dt.datetime(date.year, 1, 1)
        end = _dt.datetime(date.year + 1, 1, 1)
        return date.year + (date - start) / (end - start)
    if isinstance(date, _dt.date):
        return decimal_year(_dt.datetime(date.year, date.month, date.day))
    if isinstance(date, (int, float, np.integer, np.floating)) and not isinstance(date, bool):
        y = float(date)
        if not np.isfinite(y):
            raise ValueError(f"date must be finite, got {date!r}")
        return y
    raise TypeError(
        f"date must be a datetime, date, numpy.datetime64 or decimal year, got {type(date).__name__}"
    )


@functools.cache
def _available_models() -> tuple[str, ...]:
    import pygeomag

    root = os.path.dirname(pygeomag.__file__)
    return tuple(
        name for name, (f, _, _) in MODELS.items() if os.path.exists(os.path.join(root, f))
    )


@functools.cache
def _geomag(name: str):
    from pygeomag import GeoMag

    return GeoMag(coefficients_file=MODELS[name][0])


def select_model(year: float) -> tuple[str, bool]:
    """(model name, within its life span) for a decimal year; see the module docstring."""
    avail = _available_models()
    if not avail:
        raise RuntimeError("pygeomag ships none of the WMM coefficient files mponav knows")
    for name in avail:  # newest first
        _, lo, hi = MODELS[name]
        if lo <= year <= hi:
            return name, True
    # Nearest life span, extrapolated.
    dist = {n: (MODELS[n][1] - year if year < MODELS[n][1] else year - MODELS[n][2]) for n in avail}
    name = min(dist, key=dist.get)
    if dist[name] > MAX_EXTRAPOLATION_YEARS:
        from mponav.errors import ConfigError

        raise ConfigError(
            f"date {year:.3f} is {dist[name]:.1f} years outside every available geomagnetic "
            f"model ({', '.join(f'{n} {MODELS[n][1]:g}-{MODELS[n][2]:g}' for n in avail)})"
        )
    return name, False


def magnetic_field(
    date, lat: float, lon: float, alt: float, *, model: str = "auto"
) -> MagneticField:
    """The WMM field at geodetic ``lat``, ``lon`` (rad), ``alt`` (m) on ``date``.

    ``model``: ``"auto"`` or one of :data:`MODELS`.  Scalars only.
    """
    year = decimal_year(date)
    for name, v in (("lat", lat), ("lon", lon), ("alt", alt)):
        if np.ndim(v) != 0 or not np.isfinite(float(v)):
            raise ValueError(f"{name} must be a finite scalar, got {v!r}")
    lat_deg = float(np.degrees(lat))
    if abs(lat_deg) > 90.0 + 1e-9:
        raise ValueError(f"lat must lie in [-π/2, π/2] rad, got {lat!r} (did you pass degrees?)")
    lat_deg = float(np.clip(lat_deg, -90.0, 90.0))
    lon_deg = float((np.degrees(lon) + 180.0) % 360.0 - 180.0)
    alt = float(alt)
    if model == "auto":
        name, within = select_model(year)
    else:
        if model not in MODELS or model not in _available_models():
            raise ValueError(f"model must be 'auto' or one of {_available_models()}, got {model!r}")
        name = model
        _, lo, hi = MODELS[name]
        within = lo <= year <= hi
    if not within:
        lo, hi = MODELS[name][1:]
        warnings.warn(
            f"date {year:.3f} is outside the {name} life span {lo:g}-{hi:g}: the field is "
            "extrapolated and less accurate",
            GeomagModelWarning,
            stacklevel=2,
        )
    if not (_ALT_RANGE_M[0] <= alt <= _ALT_RANGE_M[1]):
        warnings.warn(
            f"altitude {alt:.0f} m is outside the WMM range -1 km to 850 km",
            GeomagModelWarning,
            stacklevel=2,
        )
    r = _geomag(name).calculate(
        glat=lat_deg, glon=lon_deg, alt=alt / 1000.0, time=year, allow_date_outside_lifespan=True
    )
    blackout = bool(r.h < _BLACKOUT_NT)
    if blackout:
        warnings.warn(
            f"horizontal field {r.h:.0f} nT < {_BLACKOUT_NT:g} nT (WMM blackout zone): "
            "declination and compass heading are unreliable here",
            GeomagModelWarning,
            stacklevel=2,
        )
    B = np.array([r.x, r.y, r.z], dtype=float)
    B.setflags(write=False)
    return MagneticField(
        declination=float(np.radians(r.d)),
        inclination=float(np.radians(r.i)),
        B_n_nT=B,
        total_nT=float(r.f),
        horizontal_nT=float(r.h),
        model=name,
        decimal_year=year,
        within_validity=within,
        blackout=blackout,
    )


def declination(date, lat: float, lon: float, alt: float, *, model: str = "auto") -> float:
    """Magnetic declination (rad, east positive) at ``lat``, ``lon`` (rad), ``alt`` (m) on ``date``."""
    return magnetic_field(date, lat, lon, alt, model=model).declination
