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

Readers return a :class:`SensorLog`; :func:`sanitize` checks it (shapes, time order, finite
values) and repairs what can be repaired without guessing, counting every dropped sample in
``log.meta`` and saying it in ``log.meta["notes"]``:

* isolated non-finite sensor samples are dropped (``meta["skipped_samples"]``);
* a sample with the same timestamp as the one before it, in any stream, is dropped (the
  first is kept; ``meta["duplicate_samples"]``);
* a sensor time that goes back is an error naming the file and the row: the samples cannot
  be trusted;
* the reference is only used for scoring, so a defect of its time never stops a run: samples
  with a non-finite time are dropped (``meta["skipped_samples"]["reference"]``), and where the
  time goes back the fewest samples that leave it increasing are dropped
  (``meta["out_of_order_samples"]["reference"]``).

Values no sensor measures are not used either (:data:`PLAUSIBLE`): a sensor timestamp beyond
±1e10 s is an error naming the row (a wrong time unit or a corrupted value); an IMU sample
with a gyroscope axis above 1000 rad/s or an accelerometer axis above 1e5 m/s², a
magnetometer axis above 0.1 T, a GPS fix outside latitude ±90°, longitude [-180°, 360°) or
altitude [-1 km, 100 km] are dropped and counted (``meta["implausible_samples"]``); a GPS or
reference velocity above 1e4 m/s and a reference position out of range are treated as
missing; a magnetometer or GPS stream that does not overlap the IMU in time is dropped.
Each is said in a note, and so are IMU and magnetometer time gaps (:func:`time_gap_note`;
an IMU gap over an hour is an error) and a median accelerometer norm far from 1 g (a wrong
unit?).

Non-finite reference *attitudes* are kept (they are skipped when metrics are computed).
Reader warnings (``meta["warnings"]``) and the timestamp repairs a reader made itself
(``meta["timestamp_repairs"]``) are copied into the notes too, so that :func:`log_notes`
gives everything a user must be told before a run.
"""

from __future__ import annotations

from bisect import bisect_left
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mponav.errors import LogFormatError

__all__ = [
    "PLAUSIBLE",
    "GpsStream",
    "ImuStream",
    "MagStream",
    "ReferenceStream",
    "SensorLog",
    "log_notes",
    "sample_counts",
    "sanitize",
]


#: Limits beyond which a value is not a measurement (a corrupted value or a wrong unit).
PLAUSIBLE = {
    "time_s": 1e10,  # |t|: about 317 years in seconds (Unix time in s is 1.7e9)
    "gyr_rad_s": 1e3,  # per axis: 57 000 deg/s; MEMS gyroscopes saturate below 100 rad/s
    "acc_mps2": 1e5,  # per axis: about 10 000 g
    "mag_uT": 1e5,  # per axis: 0.1 T (MEMS magnetometers saturate below 5 mT)
    "mag_au": 1e12,  # per axis, arbitrary units (raw counts)
    "alt_m": (-1e3, 1e5),  # above the ellipsoid (or sea level)
    "speed_mps": 1e4,  # per NED axis
}
#: A median accelerometer norm outside this range (in g) gets a note: a wrong unit (g read
#: as m/s², mg, ...) or not a specific force; any vehicle's median is about 1 g.
ACC_NORM_RANGE_G = (0.5, 2.0)
STANDARD_GRAVITY = 9.80665
#: An IMU time step longer than max(GAP_MIN_S, GAP_FACTOR x the median step) is a gap (a note).
GAP_MIN_S = 1.0
GAP_FACTOR = 50.0
#: An IMU time gap longer than this (s) is refused: no attitude survives an hour without a
#: sample, and it is two logs joined or a corrupted timestamp.
MAX_IMU_GAP_S = 3600.0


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

    def subset(self, keep):
        return ReferenceStream(
            self.t[keep], self.q_wxyz[keep],
            *(None if getattr(self, n) is None else getattr(self, n)[keep]
              for n in ("lat", "lon", "alt", "v_n")),
            valid=self.valid[keep],
        )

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
            self_ref = self.reference
            out.reference = self_ref.subset((self_ref.t >= t0) & (self_ref.t < t1))
        return out


def _row_text(row_name, stream: str, i: int) -> str:
    """Where sample ``i`` (0-based) of ``stream`` is: the reader's words ("line 12") or "row i+1"."""
    if row_name is not None:
        try:
            return str(row_name(stream, i))
        except Exception:  # a locating helper must never hide the real problem
            pass
    return f"row {i + 1}"


def _longest_increasing(t: np.ndarray) -> np.ndarray:
    """Mask of a longest strictly increasing subsequence of ``t``: the fewest samples to drop.

    A reference clock that jumps forward once and comes back then drops the few samples of
    the jump, not everything after it (O(n log n), run only when the time goes back).
    """
    tails: list[float] = []  # smallest last value of an increasing run of each length
    tails_at: list[int] = []
    prev = np.full(len(t), -1, dtype=np.int64)
    for i, x in enumerate(t.tolist()):
        k = bisect_left(tails, x)
        if k == len(tails):
            tails.append(x)
            tails_at.append(i)
        else:
            tails[k], tails_at[k] = x, i
        prev[i] = tails_at[k - 1] if k else -1
    keep = np.zeros(len(t), dtype=bool)
    i = tails_at[-1] if tails_at else -1
    while i >= 0:
        keep[i] = True
        i = int(prev[i])
    return keep


def _time_keep(t, stream: str, path, row_name, *, reference: bool) -> tuple[np.ndarray, dict]:
    """Which samples of a time column to keep, and what was dropped.

    Returns ``(keep mask, {"duplicate": n, "nonfinite": n, "out_of_order": n, "first": text})``.
    A sample with the same time as the one before it is a duplicate (dropped).  A sensor time
    that is non-finite or goes back raises naming the row; a reference one is dropped
    (the fewest samples that leave the time increasing, :func:`_longest_increasing`).
    """
    where = f"{stream} stream"
    if t.ndim != 1:
        raise LogFormatError(path, f"{where}: time must be a 1-D column")
    if len(t) == 0:
        raise LogFormatError(path, f"{where}: no samples")
    info = {"duplicate": 0, "nonfinite": 0, "out_of_order": 0, "first": "", "implausible": 0}
    keep = np.isfinite(t)
    if not keep.all():
        bad = int(np.flatnonzero(~keep)[0])
        if not reference:
            raise LogFormatError(path, f"{where}: non-finite timestamp at {_row_text(row_name, stream, bad)}")
        info["nonfinite"] = int((~keep).sum())
        if not keep.any():
            return keep, info
    huge = keep & (np.abs(np.where(keep, t, 0.0)) > PLAUSIBLE["time_s"])
    if huge.any():
        bad = int(np.flatnonzero(huge)[0])
        if not reference:
            raise LogFormatError(
                path, f"{where}: implausible timestamp {t[bad]:.6g} s at {_row_text(row_name, stream, bad)} "
                f"(beyond ±{PLAUSIBLE['time_s']:g} s: a wrong time unit or a corrupted value)")
        info["implausible"] = int(huge.sum())
        info["implausible_first"] = f"first at {_row_text(row_name, stream, bad)}, t={t[bad]:.6g}"
        keep &= ~huge
        if not keep.any():
            return keep, info
    idx = np.flatnonzero(keep)
    tk = t[idx]
    same = np.r_[False, tk[1:] == tk[:-1]]
    if same.any():
        i = int(idx[np.flatnonzero(same)[0]])
        info["duplicate"] = int(same.sum())
        info["first"] = f"first at {_row_text(row_name, stream, i)}, t={t[i]:.6f}"
        keep[idx[same]] = False
        idx, tk = idx[~same], tk[~same]
    back = np.diff(tk) < 0
    if back.any():
        j = int(np.flatnonzero(back)[0])
        i, n = int(idx[j]), int(idx[j + 1])
        if not reference:
            raise LogFormatError(
                path, f"{where}: timestamps not increasing (t={t[i]:.6f} then {t[n]:.6f} at "
                f"{_row_text(row_name, stream, n)})"
            )
        inc = _longest_increasing(tk)
        first = int(idx[np.flatnonzero(~inc)[0]])
        info["out_of_order"] = int((~inc).sum())
        info["out_of_order_first"] = f"first at {_row_text(row_name, stream, first)}, t={t[first]:.6f}"
        keep[idx[~inc]] = False
    return keep, info


def _finite_rows(path, where, *arrays, what="samples"):
    """Rows where every array is finite; error when there are none."""
    ok = np.ones(len(arrays[0]), dtype=bool)
    for a in arrays:
        ok &= np.isfinite(a).reshape(len(a), -1).all(axis=1)
    if not ok.any():
        raise LogFormatError(path, f"{where}: every {what[:-1]} is NaN or Inf")
    return ok


def _as_note_list(notes) -> list[str]:
    """``meta["notes"]`` as a list of strings (a single string is one note)."""
    if notes is None:
        return []
    if isinstance(notes, str):
        return [notes]
    if isinstance(notes, (list, tuple)):
        return [str(n) for n in notes]
    return [str(notes)]


def sample_counts(value) -> dict[str, int]:
    """The well-formed entries of a ``{stream: count}`` dict such as ``meta["skipped_samples"]``
    (non-negative integers; anything else, e.g. ``"many"``, is not a count and is left out)."""
    if not isinstance(value, dict):
        return {}
    return {str(k): int(v) for k, v in value.items()
            if isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)) and v >= 0}


def _plural(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


def log_notes(log_or_meta) -> list[str]:
    """Every note of a log (``meta["notes"]``, then the reader warnings not yet among them,
    as ``"warning: ..."``), each once, in order: what a user must be told before a run."""
    meta = log_or_meta if isinstance(log_or_meta, dict) else log_or_meta.meta
    out: list[str] = []
    for n in _as_note_list(meta.get("notes")) + [f"warning: {w}" for w in _as_note_list(meta.get("warnings"))]:
        if n not in out:
            out.append(n)
    return out


def _repair_notes(repairs) -> list[str]:
    """Notes for the reader's own ``meta["timestamp_repairs"]`` ({stream: {"reordered", "duplicates_dropped"}})."""
    out = []
    if not isinstance(repairs, dict):
        return out
    for name, r in repairs.items():
        if not isinstance(r, dict):
            continue
        parts = []
        c = sample_counts(r)
        n_re, n_dup = c.get("reordered", 0), c.get("duplicates_dropped", 0)
        if n_re:
            parts.append(f"{_plural(n_re, 'step')} back in time sorted")
        if n_dup:
            parts.append(f"{_plural(n_dup, 'duplicated timestamp')} dropped")
        if parts:
            out.append(f"{name}: {' and '.join(parts)} by the reader")
    return out


def _implausible(name: str, s) -> tuple[np.ndarray, str]:
    """Mask of the samples of sensor stream ``name`` holding a value no sensor measures
    (:data:`PLAUSIBLE`), and the limits in words."""
    P = PLAUSIBLE
    with np.errstate(invalid="ignore"):
        if name == "imu":
            bad = (np.abs(s.gyr_b) > P["gyr_rad_s"]).any(axis=1) | (np.abs(s.acc_b) > P["acc_mps2"]).any(axis=1)
            return bad, f"a gyroscope axis above {P['gyr_rad_s']:g} rad/s or an accelerometer axis above {P['acc_mps2']:g} m/s^2"
        if name == "mag":
            lim, unit = (P["mag_uT"], "uT") if s.unit == "uT" else (P["mag_au"], s.unit)
            return (np.abs(s.mag_b) > lim).any(axis=1), f"an axis above {lim:g} {unit}"
        lo, hi = P["alt_m"]
        bad = (np.abs(s.lat) > np.pi / 2) | (s.lon < -np.pi) | (s.lon >= 2 * np.pi) | (s.alt < lo) | (s.alt > hi)
        return bad, (f"latitude outside ±90 deg, longitude outside [-180, 360) deg or altitude outside "
                     f"[{lo:g}, {hi:g}] m")


def _first_value(name: str, s, i: int) -> str:
    """The most extreme value of sample ``i`` of a sensor stream, as ``column = value``."""
    if name in ("imu", "mag"):
        cols = (("gyr", s.gyr_b), ("acc", s.acc_b)) if name == "imu" else (("mag", s.mag_b),)
        return max((abs(float(a[i, j])), f"{c}_{'xyz'[j]} = {float(a[i, j]):.6g}")
                   for c, a in cols for j in range(3))[1]
    return (f"lat = {np.degrees(s.lat[i]):.6g} deg, lon = {np.degrees(s.lon[i]):.6g} deg, "
            f"alt = {s.alt[i]:.6g} m")


def time_gap_note(t, row_name=None, stream: str = "imu", orig=None) -> str | None:
    """A note on the gaps of a time column: steps longer than ``max(GAP_MIN_S, GAP_FACTOR x
    the median step)``, how many, the longest and where; None without one."""
    t = np.asarray(t, dtype=float)
    if len(t) < 3:
        return None
    dt = np.diff(t)
    thr = max(GAP_MIN_S, GAP_FACTOR * float(np.median(dt)))
    gaps = np.flatnonzero(dt > thr)
    if not len(gaps):
        return None
    j = int(gaps[np.argmax(dt[gaps])])
    row = int(orig[j + 1]) if orig is not None else j + 1
    return (f"{_plural(len(gaps), f'{stream} time gap')} longer than {thr:.3g} s (the longest "
            f"{dt[j]:.6g} s, from t={t[j]:.6f} to the sample at {_row_text(row_name, stream, row)}); "
            "the samples on both sides are used")


def sanitize(log: SensorLog, path=None, *, row_name=None) -> SensorLog:
    """Check a log and repair what needs no guess (see the module docstring); returns ``log``.

    Raises :class:`LogFormatError` naming ``path`` (or the stream) for shape mismatches,
    non-finite, implausible or decreasing sensor timestamps and streams that are entirely
    NaN/Inf or implausible.
    ``row_name(stream, i)`` says where sample ``i`` (0-based, as given) of a stream is in
    the file (e.g. ``"line 12"``); without it messages say ``"row i+1"``.  Counts of what
    was dropped go to ``meta["skipped_samples"]`` (non-finite), ``meta["duplicate_samples"]``,
    ``meta["out_of_order_samples"]`` and ``meta["implausible_samples"]`` (only when not
    empty) and into ``meta["notes"]``.  Calling it again on its own result changes nothing.
    """
    meta = log.meta
    skipped = sample_counts(meta.get("skipped_samples"))
    duplicates = sample_counts(meta.get("duplicate_samples"))
    out_of_order = sample_counts(meta.get("out_of_order_samples"))
    implausible = sample_counts(meta.get("implausible_samples"))
    notes = _as_note_list(meta.get("notes"))
    # times of the IMU rows dropped for their values (non-finite, implausible), so that an
    # output can keep one row per input IMU row (``mponav run`` writes NaN rows there)
    imu_dropped = [float(x) for x in (meta.get("imu_dropped_t") or [])]

    def note(text: str) -> None:
        if text not in notes:
            notes.append(text)

    def dropped_duplicates(name: str, info: dict) -> None:
        if info["duplicate"]:
            duplicates[name] = duplicates.get(name, 0) + info["duplicate"]
            note(f"{_plural(info['duplicate'], f'duplicated {name} timestamp')} dropped "
                 f"({info['first']}; the first sample of each kept)")

    streams = {"imu": log.imu, "mag": log.mag, "gps": log.gps}
    for name, s in streams.items():
        if s is None:
            continue
        where = f"{name} stream"
        cols = {"imu": ("gyr_b", "acc_b"), "mag": ("mag_b",), "gps": ("lat", "lon", "alt", "v_n")}[name]
        n_t = len(s.t) if s.t.ndim == 1 else -1
        for c in cols:
            a = getattr(s, c)
            if n_t >= 0 and len(a) != n_t:
                raise LogFormatError(path, f"{where}: {c} has {len(a)} rows but t has {n_t}")
            if a.ndim == 2 and a.shape[1] != 3:
                raise LogFormatError(path, f"{where}: {c} must have 3 columns, has {a.shape[1]}")
        if name == "gps":
            for k, v in s.extra.items():
                if n_t >= 0 and len(v) != n_t:
                    raise LogFormatError(path, f"{where}: extra column {k} has {len(v)} rows but t has {n_t}")
        keep, info = _time_keep(s.t, name, path, row_name, reference=False)
        orig = np.flatnonzero(keep)  # each kept sample's index as given (to name its row)
        if not keep.all():
            s = s.subset(keep)
            setattr(log, name, s)
        dropped_duplicates(name, info)
        finite_cols = cols if name != "gps" else ("lat", "lon", "alt")  # GPS velocity may be NaN
        ok = _finite_rows(path, where, *(getattr(s, c) for c in finite_cols))
        n_bad = int((~ok).sum())
        if n_bad:
            skipped[name] = skipped.get(name, 0) + n_bad
            if name == "imu":
                imu_dropped += s.t[~ok].tolist()
            s = s.subset(ok)
            orig = orig[ok]
            setattr(log, name, s)
        bad, limits = _implausible(name, s)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            first = f"{_row_text(row_name, name, int(orig[i]))}: {_first_value(name, s, i)}"
            if bad.all():
                raise LogFormatError(path, f"{where}: every sample holds an implausible value "
                                     f"({limits}; first at {first})")
            implausible[name] = implausible.get(name, 0) + int(bad.sum())
            note(f"{_plural(int(bad.sum()), f'{name} sample')} with an implausible value dropped "
                 f"({limits}; first at {first})")
            if name == "imu":
                imu_dropped += s.t[bad].tolist()
            s = s.subset(~bad)
            orig = orig[~bad]
            setattr(log, name, s)
        if name == "imu" and len(s.t) > 1:
            dt = np.diff(s.t)
            j = int(np.argmax(dt))
            if dt[j] > MAX_IMU_GAP_S:
                raise LogFormatError(
                    path, f"{where}: time gap of {dt[j]:.6g} s (t={s.t[j]:.6f} then {s.t[j + 1]:.6f} at "
                    f"{_row_text(row_name, name, int(orig[j + 1]))}): more than {MAX_IMU_GAP_S:g} s without "
                    "a sample is two logs joined or a corrupted timestamp; split the log there")
        if name in ("imu", "mag"):
            gap = time_gap_note(s.t, row_name, name, orig)
            if gap:
                note(gap)
        if name == "imu":
            g_norm = float(np.median(np.linalg.norm(s.acc_b, axis=1)))
            lo, hi = ACC_NORM_RANGE_G
            if not lo * STANDARD_GRAVITY <= g_norm <= hi * STANDARD_GRAVITY:
                note(f"the accelerometer's median norm is {g_norm:.4g} m/s^2 where gravity gives "
                     f"{STANDARD_GRAVITY:.2f}: is its unit right (m/s^2, or g) and is it the specific force?")
        if name == "mag":
            # a field of exactly zero on every axis is no measurement (a dead or
            # disconnected sensor): it has no direction and no norm to check against
            zero = ~(np.abs(s.mag_b) > 0.0).any(axis=1)
            if zero.all():
                log.mag = None
                note("magnetometer dropped: every sample reads a zero field (a dead or "
                     "disconnected sensor)")
            elif zero.any():
                log.mag = s.subset(~zero)
                note(f"{_plural(int(zero.sum()), 'magnetometer sample')} reading a zero field "
                     "dropped (a dead or disconnected sensor)")
        if name == "gps":
            # a velocity with one component missing is missing: the filters use all three
            fin = np.isfinite(s.v_n)
            part = fin.any(axis=1) & ~fin.all(axis=1)
            if part.any():
                s.v_n = s.v_n.copy()
                s.v_n[part] = np.nan
                note(f"{_plural(int(part.sum()), 'GPS velocity')} with a non-finite component "
                     "treated as missing (the position of those fixes is kept)")
            with np.errstate(invalid="ignore"):
                fast = (np.abs(s.v_n) > PLAUSIBLE["speed_mps"]).any(axis=1)
            if fast.any():
                i = int(np.flatnonzero(fast)[0])
                s.v_n = s.v_n.copy()
                s.v_n[fast] = np.nan
                note(f"{_plural(int(fast.sum()), 'GPS velocity')} above {PLAUSIBLE['speed_mps']:g} m/s "
                     f"treated as missing (first at {_row_text(row_name, 'gps', int(orig[i]))}; the "
                     "position of those fixes is kept)")
    for name in ("mag", "gps"):
        _drop_if_apart(log, name, note)
    if log.reference is not None:
        r = log.reference
        n_t = len(r.t) if r.t.ndim == 1 else -1
        if n_t >= 0 and r.q_wxyz.shape != (n_t, 4):
            raise LogFormatError(path, f"reference stream: q_wxyz must be ({n_t}, 4), is {r.q_wxyz.shape}")
        for c in ("lat", "lon", "alt", "v_n", "valid"):
            a = getattr(r, c)
            if a is not None and n_t >= 0 and len(a) != n_t:
                raise LogFormatError(path, f"reference stream: {c} has {len(a)} rows but t has {n_t}")
        keep, info = _time_keep(r.t, "reference", path, row_name, reference=True)
        r_orig = np.flatnonzero(keep)
        if not keep.any():
            r = log.reference = None
            note("reference dropped: every timestamp is NaN, Inf or implausible (nothing to score against)")
        elif not keep.all():
            r = r.subset(keep)
            log.reference = r
        if info["nonfinite"]:
            skipped["reference"] = skipped.get("reference", 0) + info["nonfinite"]
        if info["implausible"]:
            implausible["reference"] = implausible.get("reference", 0) + info["implausible"]
            note(f"{_plural(info['implausible'], 'reference sample')} with an implausible timestamp "
                 f"(beyond ±{PLAUSIBLE['time_s']:g} s) dropped ({info['implausible_first']})")
        dropped_duplicates("reference", info)
        if info["out_of_order"]:
            out_of_order["reference"] = out_of_order.get("reference", 0) + info["out_of_order"]
            note(f"{_plural(info['out_of_order'], 'reference sample')} dropped where the reference time "
                 f"goes back ({info['out_of_order_first']}; the fewest that leave it increasing; "
                 "the reference only scores the estimate)")
    if log.reference is not None:
        r = log.reference
        if not np.isfinite(r.q_wxyz).all(axis=1).any():
            raise LogFormatError(path, "reference stream: every attitude sample is NaN or Inf")
        with np.errstate(over="ignore", invalid="ignore"):
            norm = np.linalg.norm(r.q_wxyz, axis=1)
        ok = ~np.isnan(norm)  # NaN: tracking lost (kept, not scored); Inf: not a quaternion
        off = ok & ~(np.abs(norm - 1.0) <= 1e-3)
        if off.any():
            i = int(np.flatnonzero(off)[0])
            raise LogFormatError(path, "reference stream: quaternions are not unit length (expected "
                                 f"qw,qx,qy,qz; norm {norm[i]:.6g} at "
                                 f"{_row_text(row_name, 'reference', int(r_orig[i]))})")
        _plausible_reference_nav(r, note, row_name, r_orig)
    for n in _repair_notes(meta.get("timestamp_repairs")):
        note(n)
    for w in _as_note_list(meta.get("warnings")):
        note(f"warning: {w}")
    meta["skipped_samples"] = skipped
    fin_dropped = sorted({t for t in imu_dropped if np.isfinite(t)})
    if fin_dropped:
        meta["imu_dropped_t"] = fin_dropped
    for key, counts in (("duplicate_samples", duplicates), ("out_of_order_samples", out_of_order),
                        ("implausible_samples", implausible)):
        if counts:
            meta[key] = counts
        else:
            meta.pop(key, None)
    if notes or "notes" in meta:
        meta["notes"] = notes
    return log


def _drop_if_apart(log: SensorLog, name: str, note) -> None:
    """A magnetometer or GPS stream whose time span does not overlap the IMU's cannot be used
    with it (a wrong clock or time unit): dropped, with a note."""
    s = getattr(log, name)
    if s is None or not len(s) or not len(log.imu):
        return
    t0, t1 = float(log.imu.t[0]), float(log.imu.t[-1])
    if s.t[-1] < t0 or s.t[0] > t1:
        setattr(log, name, None)
        note(f"{name} stream dropped: its time (t={s.t[0]:.6g}..{s.t[-1]:.6g} s) does not overlap "
             f"the IMU's (t={t0:.6g}..{t1:.6g} s): a different clock or time unit?")


def _plausible_reference_nav(r: ReferenceStream, note, row_name, orig) -> None:
    """A reference position or velocity out of range is treated as missing (NaN), with a note:
    the reference only scores the estimate, so it never stops a run."""
    lo, hi = PLAUSIBLE["alt_m"]
    with np.errstate(invalid="ignore"):
        if r.has_position:
            bad = ((np.abs(r.lat) > np.pi / 2) | (r.lon < -np.pi) | (r.lon >= 2 * np.pi)
                   | (r.alt < lo) | (r.alt > hi))
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                r.lat, r.lon, r.alt = (np.where(bad, np.nan, a) for a in (r.lat, r.lon, r.alt))
                note(f"{_plural(int(bad.sum()), 'reference position')} out of range (latitude ±90 deg, "
                     f"longitude [-180, 360) deg, altitude [{lo:g}, {hi:g}] m) treated as missing "
                     f"(first at {_row_text(row_name, 'reference', int(orig[i]))})")
        if r.v_n is not None and r.v_n.ndim == 2:
            fast = (np.abs(r.v_n) > PLAUSIBLE["speed_mps"]).any(axis=1)
            if fast.any():
                i = int(np.flatnonzero(fast)[0])
                r.v_n = np.where(fast[:, None], np.nan, r.v_n)
                note(f"{_plural(int(fast.sum()), 'reference velocity')} above "
                     f"{PLAUSIBLE['speed_mps']:g} m/s treated as missing (first at "
                     f"{_row_text(row_name, 'reference', int(orig[i]))})")
