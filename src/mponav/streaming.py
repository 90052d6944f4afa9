"""Sample-by-sample attitude with the run-time handling done for you (issue 13).

As simple as VQF's ``update(gyr, acc, mag)``::

    from mponav.streaming import Ahrs

    ahrs = Ahrs("ekf", rate_hz=100.0, location_deg=(52.52, 13.40), date="2026-12-15")
    for gyr, acc, mag in samples:                   # rad/s, m/s², any unit (FRD body axes)
        q_wxyz = ahrs.update(gyr, acc, mag)          # body → NED
    ahrs.euler_deg, ahrs.heading_reference           # (roll, pitch, yaw) in degrees, "true"

What ``run(log)`` does from the log, this does from the arguments:

* the **declination**: ``declination_deg`` as given, else the geomagnetic model at
  ``location_deg`` on ``date`` (the same model as the batch runs), else none and the
  heading stays **magnetic** — ``heading_reference`` says which, never a silent default;
* the **clock**: ``rate_hz`` (a fixed rate) or an explicit ``t`` per call;
* the **GPS**: ``gps_v_n`` (NED velocity, m/s) when a fix arrived with this sample;
* the **parameters**: a profile and overrides, exactly as the CLI's ``--profile`` /
  ``--param`` (:func:`mponav.profiles.params_for`).

Each call is one IMU sample through the estimator's own ``step`` (the code ``run`` uses), so
a stream equals the batch run on the same samples.
"""

from __future__ import annotations

import datetime as _dt
import math

import numpy as np

from mponav.errors import ConfigError

__all__ = ["Ahrs"]

#: methods with a streaming ``step`` (the AHRS filters)
STREAMING_METHODS = ("ekf", "mpo", "mpo-paper")


class Ahrs:
    """One AHRS estimator fed one sample at a time (see the module docstring)."""

    def __init__(self, method: str = "ekf", *, rate_hz: float | None = None,
                 declination_deg: float | None = None, location_deg=None, date=None,
                 profile: str = "default", mag_rate_hz: float | None = None,
                 gps_rate_hz: float = 1.0, **params):
        from mponav.estimators import make_estimator
        from mponav.profiles import params_for

        if method not in STREAMING_METHODS:
            raise ConfigError(f"streaming: method must be one of {', '.join(STREAMING_METHODS)}, "
                              f"got {method!r}")
        if rate_hz is not None and not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ConfigError(f"streaming: rate_hz must be a positive number, got {rate_hz!r}")
        self.rate_hz = rate_hz
        decl, self.heading_reference, self.declination_note = _declination(
            declination_deg, location_deg, date)
        kw = {**params_for(method, profile), **params}
        kw["declination_rad"] = 0.0 if decl is None else decl  # None: the heading stays magnetic
        self.method = method
        self.estimator = make_estimator(method, **kw)
        if hasattr(self.estimator, "gain_state"):  # the MPO: its design needs the rates
            imu_dt = 1.0 / rate_hz if rate_hz else 0.01
            mag_dt = 1.0 / mag_rate_hz if mag_rate_hz else imu_dt
            self.estimator.reset(imu_dt_s=imu_dt, mag_dt_s=mag_dt, gps_dt_s=1.0 / gps_rate_hz)
        self._k = 0
        self._t = None
        self.q_wxyz = np.array([1.0, 0.0, 0.0, 0.0])

    def update(self, gyr_b, acc_b, mag_b=None, gps_v_n=None, t: float | None = None,
               gps_t: float | None = None) -> np.ndarray:
        """One IMU sample (rad/s, m/s²; ``mag_b`` any consistent unit, (3,) or (M, 3) samples
        since the last call, or None; ``gps_v_n`` the NED velocity of a fix that arrived with
        this sample, m/s, or None, taken at ``gps_t`` (default: this sample's time)).  ``t``
        (s) is required without ``rate_hz``.  Returns ``q_wxyz`` (body → NED)."""
        if t is None:
            if self.rate_hz is None:
                raise ConfigError("streaming: give t= with every sample, or rate_hz= once")
            t = self._k / self.rate_hz
        t = float(t)
        if self._t is not None and not t > self._t:
            raise ConfigError(f"streaming: time must increase (got {t} after {self._t})")
        gps = None
        if gps_v_n is not None:
            v = np.asarray(gps_v_n, dtype=float).reshape(3)
            gps = np.array([[t if gps_t is None else float(gps_t), v[0], v[1], v[2]]])
        self.q_wxyz = self.estimator.step(t, gyr_b, acc_b, mag_b, gps)
        self._t = t
        self._k += 1
        return self.q_wxyz

    @property
    def euler_deg(self) -> np.ndarray:
        """(roll, pitch, yaw) of the last update, degrees (yaw from true north when
        ``heading_reference == "true"``)."""
        from mponav.rotation import euler_from_q_wxyz

        return np.degrees(euler_from_q_wxyz(self.q_wxyz))


def _declination(declination_deg, location_deg, date):
    """``(declination rad or None, "true"/"magnetic", how)`` from the user's arguments, through
    the resolver the batch runs use (:func:`mponav.estimators.common.resolve_declination`:
    the metadata's declination, else the geomagnetic model at the given place and date)."""
    from types import SimpleNamespace

    from mponav.estimators.common import resolve_declination

    meta = {}
    if declination_deg is not None:
        d = float(declination_deg)
        if not (math.isfinite(d) and abs(d) <= 180.0):
            raise ConfigError(f"streaming: declination_deg must be within ±180, got {declination_deg!r}")
        meta["declination_rad"] = math.radians(d)
    elif location_deg is not None:
        if date is None:
            raise ConfigError("streaming: location_deg needs date= (the geomagnetic model changes "
                              "with the year)")
        lat, lon, *rest = [float(x) for x in location_deg]
        if not (abs(lat) <= 90.0 and abs(lon) <= 360.0):
            raise ConfigError(f"streaming: location_deg {location_deg!r} is not a (lat, lon) in degrees")
        meta["location"] = {"lat_deg": lat, "lon_deg": lon, "alt_m": rest[0] if rest else 0.0}
        meta["date"] = date.isoformat() if isinstance(date, _dt.date) else str(date)
    else:
        return None, "magnetic", "heading is magnetic: no declination_deg and no location_deg given"
    d, how = resolve_declination(SimpleNamespace(meta=meta, gps=None))
    if how.startswith("heading is magnetic"):  # a date it could not read
        raise ConfigError(f"streaming: date {date!r} is not a date (YYYY-MM-DD)")
    return d, "true", how
