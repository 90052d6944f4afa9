"""Harmonic ("swinging") heading calibration, paper eq. 8-15, offline and online.

The heading error of a magnetometer disturbed by hard and soft iron is, to second order, a
truncated Fourier series in the measured heading ψ̂ (eq. 8)::

    δψ(ψ̂) = A + B sin ψ̂ + C cos ψ̂ + D sin 2ψ̂ + E cos 2ψ̂,   δψ = wrap(ψ_ref − ψ̂)   (eq. 9)

fitted by linear least squares (eq. 10-14; here with ``numpy.linalg.lstsq``, never the
normal-equation inverse) and applied as ψ_c = ψ̂ + δψ(ψ̂) (eq. 15).  All angles in rad.

Guards (a fit is refused with :class:`CalibrationError`, the online calibrator keeps its
last good fit):

* fewer than :data:`MIN_SAMPLES` pairs;
* heading coverage below :data:`MIN_COVERAGE_RAD` (180°).  Coverage is 2π minus the
  largest empty gap between measured headings on the circle, so one sample covers 0 and
  uniformly spread headings cover almost 2π;
* condition number of the (N, 5) regressor above :data:`MAX_CONDITION` (100).  A uniform
  arc of 180° gives 22, 135° gives 83, two heading clusters 180° apart give about 360
  (coverage alone would let those pass; their 2ψ terms are not separable).

The reference heading can be known swing headings, or the GPS course over ground while the
vehicle moves fast enough (:func:`reference_pairs_from_gps`).  Course equals heading only
without sideslip and while driving forward: use straight segments (``max_yaw_rate``).

The paper's car fit (eq. 56), as a usage example::

    ψ_c = ψ + 0.215264 + 0.100084 sin ψ + 0.072486 sin 2ψ − 0.261612 cos ψ

is :data:`PAPER_EQ56` (A = 0.215264, B = 0.100084, C = −0.261612, D = 0.072486, E = 0).
"""

from __future__ import annotations

from collections import deque
from dataclasses import asdict, dataclass
from typing import NamedTuple

import numpy as np

from mponav.calibration._errors import CalibrationError
from mponav.rotation import wrap_pi

__all__ = [
    "DEFAULT_MIN_SPEED",
    "MAX_CONDITION",
    "MIN_COVERAGE_RAD",
    "MIN_SAMPLES",
    "PAPER_EQ56",
    "HarmonicCalibration",
    "OnlineHarmonicCalibrator",
    "OnlineStatus",
    "ReferencePairs",
    "course_from_v_n",
    "harmonic_regressor",
    "heading_coverage",
    "reference_pairs_from_gps",
]

#: Fewest (measured, reference) pairs for a fit (five unknowns, and room for a residual).
MIN_SAMPLES = 10
#: Smallest heading coverage (2π − largest gap) accepted for a fit: 180°.
MIN_COVERAGE_RAD = np.pi
#: Largest condition number of the regressor accepted for a fit.
MAX_CONDITION = 100.0
#: GPS ground speed (m/s) above which course over ground is used as reference heading.
DEFAULT_MIN_SPEED = 5.0
#: Largest time (s) between the two GPS fixes bracketing a magnetometer sample (1 Hz GPS
#: with one dropped fix still passes).
DEFAULT_MAX_GPS_GAP_S = 2.5

_NAMES = ("A", "B", "C", "D", "E")


def harmonic_regressor(psi) -> np.ndarray:
    """Rows ``[1, sin ψ, cos ψ, sin 2ψ, cos 2ψ]``, shape (N, 5) (eq. 10's Φ)."""
    p = np.asarray(psi, dtype=float).reshape(-1)
    return np.column_stack([np.ones_like(p), np.sin(p), np.cos(p), np.sin(2 * p), np.cos(2 * p)])


def heading_coverage(psi) -> float:
    """Arc of the circle covered by headings (rad): 2π minus the largest empty gap.

    0 for fewer than two distinct headings; approaches 2π for headings all around.
    """
    p = np.sort(np.mod(np.asarray(psi, dtype=float).reshape(-1), 2 * np.pi))
    p = p[np.isfinite(p)]
    if p.size < 2:
        return 0.0
    gaps = np.diff(np.concatenate([p, [p[0] + 2 * np.pi]]))
    return float(2 * np.pi - gaps.max())


def _as_1d(name: str, x) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim > 1:
        raise ValueError(f"{name} must be one-dimensional, got shape {a.shape}")
    return a.reshape(-1)


def _check_fit_data(psi, *, min_samples, min_coverage_rad, max_condition):
    """Return (H, coverage, condition) or raise CalibrationError naming the failed guard."""
    if psi.size < min_samples:
        raise CalibrationError(
            f"harmonic calibration needs at least {min_samples} heading pairs, got {psi.size}"
        )
    coverage = heading_coverage(psi)
    if coverage < min_coverage_rad:
        raise CalibrationError(
            f"measured headings cover {np.degrees(coverage):.1f}° of the circle, "
            f"less than the {np.degrees(min_coverage_rad):.1f}° needed for a harmonic fit"
        )
    H = harmonic_regressor(psi)
    cond = float(np.linalg.cond(H))
    if not np.isfinite(cond) or cond > max_condition:
        raise CalibrationError(
            f"harmonic regressor is ill-conditioned (condition number {cond:.3g} > "
            f"{max_condition:g}): the headings do not separate the 1ψ and 2ψ terms"
        )
    return H, coverage, cond


@dataclass(frozen=True)
class HarmonicCalibration:
    """Coefficients A..E (rad) of δψ(ψ̂) (eq. 8) and the quality of the fit.

    ``rms_residual`` (rad) is the RMS of the wrapped fit residual, ``n_samples`` the pairs
    used, ``coverage_rad`` the heading coverage, ``condition`` the regressor's condition
    number (NaN for coefficients given by hand).
    """

    A: float
    B: float
    C: float
    D: float
    E: float
    rms_residual: float = float("nan")
    n_samples: int = 0
    coverage_rad: float = float("nan")
    condition: float = float("nan")

    @property
    def coefficients(self) -> np.ndarray:
        """``[A, B, C, D, E]`` (rad)."""
        return np.array([self.A, self.B, self.C, self.D, self.E])

    @classmethod
    def from_coefficients(cls, coefficients) -> HarmonicCalibration:
        """A calibration from given ``[A, B, C, D, E]`` (rad), without fit quality."""
        c = np.asarray(coefficients, dtype=float).reshape(-1)
        if c.size != 5 or not np.all(np.isfinite(c)):
            raise ValueError(f"coefficients must be 5 finite numbers [A..E], got {c}")
        return cls(*map(float, c))

    @classmethod
    def fit(
        cls,
        psi_meas,
        psi_ref,
        *,
        min_samples: int = MIN_SAMPLES,
        min_coverage_rad: float = MIN_COVERAGE_RAD,
        max_condition: float = MAX_CONDITION,
    ) -> HarmonicCalibration:
        """Least-squares fit of eq. 8 to pairs of measured and reference headings (rad).

        Non-finite pairs are dropped.  Raises :class:`CalibrationError` when a guard of the
        module docstring refuses.
        """
        pm = _as_1d("psi_meas", psi_meas)
        pr = _as_1d("psi_ref", psi_ref)
        if pm.shape != pr.shape:
            raise ValueError(f"psi_meas {pm.shape} and psi_ref {pr.shape} differ in length")
        ok = np.isfinite(pm) & np.isfinite(pr)
        pm, pr = pm[ok], pr[ok]
        H, coverage, cond = _check_fit_data(
            pm,
            min_samples=min_samples,
            min_coverage_rad=min_coverage_rad,
            max_condition=max_condition,
        )
        delta = wrap_pi(pr - pm)
        x, *_ = np.linalg.lstsq(H, delta, rcond=None)
        resid = wrap_pi(delta - H @ x)
        return cls(
            *map(float, x),
            rms_residual=float(np.sqrt(np.mean(resid**2))),
            n_samples=int(pm.size),
            coverage_rad=coverage,
            condition=cond,
        )

    def correction(self, psi) -> np.ndarray | float:
        """δψ(ψ) (rad), eq. 8."""
        p = np.asarray(psi, dtype=float)
        out = (
            self.A
            + self.B * np.sin(p)
            + self.C * np.cos(p)
            + self.D * np.sin(2 * p)
            + self.E * np.cos(2 * p)
        )
        return out if out.ndim else float(out)

    def apply(self, psi) -> np.ndarray | float:
        """Corrected heading ψ_c = ψ + δψ(ψ) (eq. 15), wrapped to (−π, π]."""
        return wrap_pi(np.asarray(psi, dtype=float) + self.correction(psi))

    def to_dict(self) -> dict:
        """Coefficients and quality as plain floats (for :mod:`mponav.calibration.calfile`)."""
        return asdict(self)


#: The paper's fitted car calibration, eq. 56 (rad).
PAPER_EQ56 = HarmonicCalibration.from_coefficients([0.215264, 0.100084, -0.261612, 0.072486, 0.0])


def course_from_v_n(v_n) -> tuple[np.ndarray, np.ndarray]:
    """Course over ground (rad, (−π, π], clockwise from north) and horizontal speed (m/s)
    from NED velocities ``v_n`` (N, 3) or (N, 2)."""
    v = np.asarray(v_n, dtype=float)
    if v.ndim != 2 or v.shape[1] not in (2, 3):
        raise ValueError(f"v_n must have shape (N, 3) or (N, 2), got {v.shape}")
    course = np.arctan2(v[:, 1], v[:, 0])
    course = np.where(course == -np.pi, np.pi, course)
    return course, np.hypot(v[:, 0], v[:, 1])


class ReferencePairs(NamedTuple):
    """Heading pairs for a harmonic fit, at the kept magnetometer/estimator times."""

    t: np.ndarray
    psi_meas: np.ndarray
    psi_ref: np.ndarray
    n_rejected: int


def reference_pairs_from_gps(
    t_meas,
    psi_meas,
    t_gps,
    course_gps,
    speed_gps,
    *,
    min_speed: float = DEFAULT_MIN_SPEED,
    max_gps_gap_s: float = DEFAULT_MAX_GPS_GAP_S,
    max_yaw_rate: float | None = None,
    yaw_rate=None,
) -> ReferencePairs:
    """Pair measured headings with GPS course over ground interpolated onto their times.

    ``t_meas``/``psi_meas`` (rad) are the magnetometer (or estimator) headings;
    ``t_gps``, ``course_gps`` (rad) and ``speed_gps`` (m/s) the GPS fixes, on the same clock.
    The course is unwrapped before linear interpolation, so 359° → 1° interpolates through
    0°, and wrapped back to (−π, π].  A sample is kept when both bracketing fixes are at or
    above ``min_speed`` (course is noise when slow), no more than ``max_gps_gap_s`` apart,
    and, if ``max_yaw_rate`` (rad/s) is given, the turn rate is below it: from ``yaw_rate``
    (rad/s at ``t_meas``, e.g. the vertical gyro) if given, else from the course change
    between the bracketing fixes (course lags heading in turns).
    """
    tm = _as_1d("t_meas", t_meas)
    pm = _as_1d("psi_meas", psi_meas)
    tg = _as_1d("t_gps", t_gps)
    cg = _as_1d("course_gps", course_gps)
    sg = _as_1d("speed_gps", speed_gps)
    if tm.shape != pm.shape:
        raise ValueError(f"t_meas {tm.shape} and psi_meas {pm.shape} differ in length")
    if not (tg.shape == cg.shape == sg.shape):
        raise ValueError(
            f"t_gps {tg.shape}, course_gps {cg.shape} and speed_gps {sg.shape} differ in length"
        )
    if min_speed < 0 or max_gps_gap_s <= 0:
        raise ValueError("min_speed must be >= 0 and max_gps_gap_s > 0")
    good = np.isfinite(tg) & np.isfinite(cg) & np.isfinite(sg)
    tg, cg, sg = tg[good], cg[good], sg[good]
    if tg.size and np.any(np.diff(tg) <= 0):
        raise ValueError("t_gps must be strictly increasing")
    if tg.size < 2:
        empty = np.empty(0)
        return ReferencePairs(empty, empty, empty, int(tm.size))

    course_unwrapped = np.unwrap(cg)
    k = np.searchsorted(tg, tm, side="right")  # tg[k-1] <= tm < tg[k]
    inside = ((k >= 1) & (k < tg.size)) | (tm == tg[-1])
    k = np.clip(k, 1, tg.size - 1)
    lo, hi = k - 1, k
    dt = tg[hi] - tg[lo]
    keep = (
        inside
        & np.isfinite(tm)
        & np.isfinite(pm)
        & (dt <= max_gps_gap_s)
        & (sg[lo] >= min_speed)
        & (sg[hi] >= min_speed)
    )
    if max_yaw_rate is not None:
        if yaw_rate is not None:
            yr = _as_1d("yaw_rate", yaw_rate)
            if yr.shape != tm.shape:
                raise ValueError(f"yaw_rate {yr.shape} and t_meas {tm.shape} differ in length")
        else:
            yr = (course_unwrapped[hi] - course_unwrapped[lo]) / dt
        keep &= np.abs(yr) <= max_yaw_rate
    w = np.clip((tm - tg[lo]) / dt, 0.0, 1.0)
    psi_ref = wrap_pi(course_unwrapped[lo] + w * (course_unwrapped[hi] - course_unwrapped[lo]))
    psi_ref = np.atleast_1d(psi_ref)
    return ReferencePairs(tm[keep], pm[keep], psi_ref[keep], int(np.count_nonzero(~keep)))


class OnlineStatus(NamedTuple):
    """What :meth:`OnlineHarmonicCalibrator.current` returns.

    ``calibration`` is the last good fit (None before the first); ``status`` is ``"ok"``
    (fitted from the current window), ``"held"`` (the window was refused; the previous fit is
    kept) or ``"none"`` (refused and no fit yet); ``reason`` says why.
    """

    calibration: HarmonicCalibration | None
    status: str
    reason: str
    n_window: int
    coverage_rad: float


class OnlineHarmonicCalibrator:
    """Sliding-window harmonic calibration, refitted from the last ``window_s`` seconds.

    Each refit is an ordinary least-squares fit of the pairs in the window (cheap: five
    unknowns), done lazily by :meth:`current`.  While the window's headings fail a guard
    (too few samples, coverage below ``min_coverage_rad``, condition above
    ``max_condition``) the last good fit is kept and the reason reported.
    ``max_samples`` bounds memory (oldest pairs dropped first).
    """

    def __init__(
        self,
        window_s: float = 300.0,
        *,
        min_samples: int = MIN_SAMPLES,
        min_coverage_rad: float = MIN_COVERAGE_RAD,
        max_condition: float = MAX_CONDITION,
        max_samples: int = 100_000,
    ):
        if not window_s > 0:
            raise ValueError(f"window_s must be > 0, got {window_s}")
        if max_samples < min_samples:
            raise ValueError("max_samples must be at least min_samples")
        self.window_s = float(window_s)
        self.min_samples = int(min_samples)
        self.min_coverage_rad = float(min_coverage_rad)
        self.max_condition = float(max_condition)
        self.max_samples = int(max_samples)
        self.reset()

    def reset(self) -> None:
        """Forget every pair and the last fit."""
        self._t: deque = deque(maxlen=self.max_samples)
        self._pm: deque = deque(maxlen=self.max_samples)
        self._pr: deque = deque(maxlen=self.max_samples)
        self._good: HarmonicCalibration | None = None
        self._last: OnlineStatus = OnlineStatus(None, "none", "no data yet", 0, 0.0)
        self._dirty = False

    def update(self, psi_meas, psi_ref, t) -> None:
        """Add one pair or arrays of pairs (rad) taken at times ``t`` (s, non-decreasing)."""
        pm = np.atleast_1d(np.asarray(psi_meas, dtype=float)).reshape(-1)
        pr = np.atleast_1d(np.asarray(psi_ref, dtype=float)).reshape(-1)
        tt = np.atleast_1d(np.asarray(t, dtype=float)).reshape(-1)
        if not (pm.shape == pr.shape == tt.shape):
            raise ValueError(f"psi_meas {pm.shape}, psi_ref {pr.shape}, t {tt.shape} differ")
        ok = np.isfinite(pm) & np.isfinite(pr) & np.isfinite(tt)
        if np.any(np.diff(tt[ok]) < 0) or (self._t and ok.any() and tt[ok][0] < self._t[-1]):
            raise ValueError("t must be non-decreasing across updates")
        self._t.extend(tt[ok])
        self._pm.extend(pm[ok])
        self._pr.extend(pr[ok])
        if self._t:
            t_min = self._t[-1] - self.window_s
            while self._t and self._t[0] < t_min:
                self._t.popleft()
                self._pm.popleft()
                self._pr.popleft()
        self._dirty = True

    def current(self) -> OnlineStatus:
        """Fit the current window (if it changed) and return the last good fit and status."""
        if not self._dirty:
            return self._last
        self._dirty = False
        pm = np.fromiter(self._pm, float, len(self._pm))
        pr = np.fromiter(self._pr, float, len(self._pr))
        coverage = heading_coverage(pm)
        try:
            fit = HarmonicCalibration.fit(
                pm,
                pr,
                min_samples=self.min_samples,
                min_coverage_rad=self.min_coverage_rad,
                max_condition=self.max_condition,
            )
        except CalibrationError as exc:
            status = "held" if self._good is not None else "none"
            reason = (
                f"window refused, {'keeping the previous fit' if self._good else 'no fit'}: {exc}"
            )
            self._last = OnlineStatus(self._good, status, reason, int(pm.size), coverage)
            return self._last
        self._good = fit
        self._last = OnlineStatus(
            fit, "ok", "fitted from the current window", int(pm.size), coverage
        )
        return self._last

    def apply(self, psi) -> np.ndarray | float:
        """Correct headings with the last good fit (unchanged if there is none yet)."""
        cal = self.current().calibration
        if cal is None:
            return wrap_pi(np.asarray(psi, dtype=float))
        return cal.apply(psi)
