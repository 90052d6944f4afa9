"""The sensor log model: multi-rate streams, each with its own time vector, plus metadata.

Units inside are SI and frames follow the package conventions (NED / FRD):

=============  ========================================================================
stream         arrays
=============  ========================================================================
``imu``        ``t`` (s), ``gyr_b`` (rad/s), ``acc_b`` (m/s², specific force)
``mag``        ``t`` (s), ``mag_b`` (any unit, named in ``unit``; µT by default)
``gps``        ``t`` (s), ``lat``/``lon`` (rad), ``alt`` (m, above the ellipsoid),
               ``v_n`` (m/s, NED), ``extra`` (other columns, e.g. ``speed``, ``course``)
``reference``  ``t`` (s), ``q_wxyz`` (body→NED) and optionally ``lat``/``lon``/``alt``/
               ``v_n``; ``valid`` marks the samples that count in an evaluation
=============  ========================================================================

Readers return a :class:`SensorLog`; :func:`sanitize` checks it (monotonic time, shapes,
finite values) and removes isolated non-finite samples from the sensor streams, counting
them in ``log.meta["skipped_samples"]``.  Non-finite reference samples are kept (they are
skipped when metrics are computed).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mponav.errors import LogFormatError

__all__ = ["GpsStream", "ImuStream", "MagStream", "ReferenceStream", "SensorLog", "sanitize"]


def _arr(x, ncol=None):
    a = np.ascontiguousarray(np.asarray(x, dtype=float))
    if ncol is not None and a.ndim == 1 and ncol == 3 and a.size == 0:
        a = a.reshape(0, 3)
    return a


@dataclass
class ImuStream:
    t: np.ndarray
    gyr_b: np.ndarray
    acc_b: np.ndarray

    def __post_init__(self):
        self.t, self.gyr_b, self.acc_b = _arr(self.t), _arr(self.gyr_b, 3), _arr(self.acc_b, 3)

    def __len__(self):
        return len(self.t)

    def subset(self, keep):
        return ImuStream(self.t[keep], self.gyr_b[keep], self.acc_b[keep])


@dataclass
class MagStream:
    t: np.ndarray
    mag_b: np.ndarray
    unit: str = "uT"

    def __post_init__(self):
        self.t, self.mag_b = _arr(self.t), _arr(self.mag_b, 3)

    def __len__(self):
        return len(self.t)

    def subset(self, keep):
        return MagStream(self.t[keep], self.mag_b[keep], self.unit)


@dataclass
class GpsStream:
    t: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    alt: np.ndarray
    v_n: np.ndarray
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        self.t, self.lat, self.lon, self.alt = map(_arr, (self.t, self.lat, self.lon, self.alt))
        self.v_n = _arr(self.v_n, 3)
        self.extra = {k: _arr(v) for k, v in self.extra.items()}

    def __len__(self):
        return len(self.t)

    def subset(self, keep):
        return GpsStream(
            self.t[keep], self.lat[keep], self.lon[keep], self.alt[keep], self.v_n[keep],
            {k: v[keep] for k, v in self.extra.items()},
        )

    @property
    def has_velocity(self) -> bool:
        return bool(np.isfinite(self.v_n).any())


@dataclass
class ReferenceStream:
    t: np.ndarray
    q_wxyz: np.ndarray
    lat: np.ndarray | None = None
    lon: np.ndarray | None = None
    alt: np.ndarray | None = None
    v_n: np.ndarray | None = None
    valid: np.ndarray | None = None

    def __post_init__(self):
        self.t, self.q_wxyz = _arr(self.t), _arr(self.q_wxyz)
        for name in ("lat", "lon", "alt", "v_n"):
            v = getattr(self, name)
            if v is not None:
                setattr(self, name, _arr(v))
        if self.valid is None:
            self.valid = np.ones(len(self.t), dtype=bool)
        else:
            self.valid = np.asarray(self.valid, dtype=bool)

    def __len__(self):
        return len(self.t)

    @property
    def has_position(self) -> bool:
        return self.lat is not None and self.lon is not None and self.alt is not None

    def euler(self):
        """Reference ``(roll, pitch, yaw)`` in rad, NaN where the quaternion is NaN."""
        from mponav.rotation import euler_from_q_wxyz

        out = np.full((len(self.t), 3), np.nan)
        ok = np.isfinite(self.q_wxyz).all(axis=1)
        if ok.any():
            out[ok] = euler_from_q_wxyz(self.q_wxyz[ok])
        return out


@dataclass
class SensorLog:
    """Multi-rate sensor log.  ``imu`` is required; every other stream is optional."""

    imu: ImuStream
    mag: MagStream | None = None
    gps: GpsStream | None = None
    reference: ReferenceStream | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def duration(self) -> float:
        return float(self.imu.t[-1] - self.imu.t[0]) if len(self.imu) > 1 else 0.0

    @property
    def imu_rate_hz(self) -> float:
        return (len(self.imu) - 1) / self.duration if self.duration > 0 else float("nan")

    @property
    def name(self) -> str:
        return str(self.meta.get("name", self.meta.get("source", "log")))

    def streams(self) -> list[str]:
        return [s for s in ("imu", "mag", "gps", "reference") if getattr(self, s) is not None]

    def slice_time(self, t0: float, t1: float) -> SensorLog:
        """The part of every stream with t0 <= t < t1."""
        import copy

        out = copy.copy(self)
        out.meta = dict(self.meta)
        out.imu = self.imu.subset((self.imu.t >= t0) & (self.imu.t < t1))
        if self.mag is not None:
            out.mag = self.mag.subset((self.mag.t >= t0) & (self.mag.t < t1))
        if self.gps is not None:
            out.gps = self.gps.subset((self.gps.t >= t0) & (self.gps.t < t1))
        if self.reference is not None:
            r, k = self.reference, (self.reference.t >= t0) & (self.reference.t < t1)
            out.reference = ReferenceStream(
                r.t[k], r.q_wxyz[k],
                *(None if getattr(r, n) is None else getattr(r, n)[k]
                  for n in ("lat", "lon", "alt", "v_n")),
                valid=r.valid[k],
            )
        return out


def _check_time(t, where, path):
    if t.ndim != 1:
        raise LogFormatError(path, f"{where}: time must be a 1-D column")
    if len(t) == 0:
        raise LogFormatError(path, f"{where}: no samples")
    if not np.isfinite(t).all():
        bad = int(np.flatnonzero(~np.isfinite(t))[0])
        raise LogFormatError(path, f"{where}: non-finite timestamp at row {bad + 1}")
    d = np.diff(t)
    if (d == 0).any():
        i = int(np.flatnonzero(d == 0)[0])
        raise LogFormatError(path, f"{where}: duplicate timestamp t={t[i]:.6f} at rows {i + 1} and {i + 2}")
    if (d < 0).any():
        i = int(np.flatnonzero(d < 0)[0])
        raise LogFormatError(
            path, f"{where}: timestamps not increasing (t={t[i]:.6f} then {t[i + 1]:.6f} at row {i + 2})"
        )


def _finite_rows(path, where, *arrays, what="samples"):
    """Rows where every array is finite; error when there are none."""
    ok = np.ones(len(arrays[0]), dtype=bool)
    for a in arrays:
        ok &= np.isfinite(a).reshape(len(a), -1).all(axis=1)
    if not ok.any():
        raise LogFormatError(path, f"{where}: every {what[:-1]} is NaN or Inf")
    return ok


def sanitize(log: SensorLog, path=None) -> SensorLog:
    """Check a log and drop isolated non-finite sensor samples (counted in the metadata).

    Raises :class:`LogFormatError` naming ``path`` (or the stream) for shape mismatches,
    duplicate or decreasing timestamps and streams that are entirely NaN/Inf.
    """
    skipped = dict(log.meta.get("skipped_samples", {}))
    streams = {"imu": log.imu, "mag": log.mag, "gps": log.gps}
    for name, s in streams.items():
        if s is None:
            continue
        where = f"{name} stream"
        _check_time(s.t, where, path)
        cols = {"imu": ("gyr_b", "acc_b"), "mag": ("mag_b",), "gps": ("lat", "lon", "alt")}[name]
        for c in cols:
            a = getattr(s, c)
            if len(a) != len(s.t):
                raise LogFormatError(path, f"{where}: {c} has {len(a)} rows but t has {len(s.t)}")
            if a.ndim == 2 and a.shape[1] != 3:
                raise LogFormatError(path, f"{where}: {c} must have 3 columns, has {a.shape[1]}")
        ok = _finite_rows(path, where, *(getattr(s, c) for c in cols))
        n_bad = int((~ok).sum())
        if n_bad:
            skipped[name] = skipped.get(name, 0) + n_bad
            setattr(log, name, s.subset(ok))
    if log.gps is not None and len(log.gps.v_n) != len(log.gps.t):
        raise LogFormatError(path, f"gps stream: v_n has {len(log.gps.v_n)} rows but t has {len(log.gps.t)}")
    if log.reference is not None:
        r = log.reference
        _check_time(r.t, "reference stream", path)
        if r.q_wxyz.shape != (len(r.t), 4):
            raise LogFormatError(path, f"reference stream: q_wxyz must be ({len(r.t)}, 4), is {r.q_wxyz.shape}")
        if not np.isfinite(r.q_wxyz).all(axis=1).any():
            raise LogFormatError(path, "reference stream: every attitude sample is NaN or Inf")
        norm = np.linalg.norm(r.q_wxyz, axis=1)
        ok = np.isfinite(norm)
        if ok.any() and (np.abs(norm[ok] - 1.0) > 1e-3).any():
            raise LogFormatError(path, "reference stream: quaternions are not unit length (expected qw,qx,qy,qz)")
    log.meta["skipped_samples"] = skipped
    return log
