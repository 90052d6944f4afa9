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

Three-term fallback (``HarmonicCalibration.fit(..., terms="auto")``): when the coverage or
the conditioning is too poor for the 2ψ terms (e.g. a drive whose headings span a quarter
of the circle, or straight legs 90° apart, where sin 2ψ̂ is about zero on every leg) but
the 1ψ terms are determined, ``A + B sin ψ̂ + C cos ψ̂`` is fitted instead (D = E = 0,
``n_terms = 3``, and the calibration's ``notes`` say so).  Its guards: the same
:data:`MIN_SAMPLES`, coverage at least :data:`MIN_COVERAGE_3TERM_RAD` (60°) and the (N, 3)
regressor's condition number at most :data:`MAX_CONDITION_3TERM` (50; a uniform 60° arc
gives 47, 90° gives 20; one heading ± 0.1 rad gives about 300).  Outside the headings seen
a 3-term fit is an extrapolation: the note says which arc was covered.  With neither
determined the fit is refused.

Hard iron larger than the horizontal field: the measured heading then does not go round
with the vehicle (it swings over an arc about the offset's direction), so no function of
it, eq. 8 included, gives the true heading.  :func:`measured_heading_stalls` detects it
(reference headings covering at least twice the measured arc, the measured one under
180°); the fit can then be made on headings from readings with a planar hard-iron offset
removed first (fitted to the readings alone, no reference), which the calibration carries
as ``hard_iron_offset`` and applies before eq. 15 (``mponav calibrate --method harmonic``
does this by default when it detects the case, and says so).

The reference heading can be known swing headings, or the GPS course over ground while the
vehicle moves fast enough (:func:`reference_pairs_from_gps`).  Course equals heading only
without sideslip and while driving forward.  Between two 1 Hz fixes the course is
interpolated linearly (unwrapped), or, given a gyro-integrated heading
(``gyro_heading``), along the gyro's heading change, anchored to the course at both fixes
(exact in turns whose rate changes between fixes); with the gyro, fix intervals where the
course turns differently from the gyro heading (skids, crabbing, course noise) are left
out, and ``fix_ok`` marks fixes whose course is not a heading at all (e.g. reversing, as
:func:`mponav.calibration.apply.harmonic_pairs_from_log` detects).  Samples in turns can be
used (``max_yaw_rate=None``) when the tilt is compensated for the vehicle's acceleration.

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
    "DEFAULT_MAX_COURSE_GYRO_DIFF_RAD",
    "DEFAULT_MIN_SPEED",
    "MAX_CONDITION",
    "MAX_CONDITION_3TERM",
    "MIN_COVERAGE_3TERM_RAD",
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
    "measured_heading_stalls",
    "reference_pairs_from_gps",
]

#: Fewest (measured, reference) pairs for a fit (five unknowns, and room for a residual).
MIN_SAMPLES = 10
#: Smallest heading coverage (2π − largest gap) accepted for a fit: 180°.
MIN_COVERAGE_RAD = np.pi
#: Largest condition number of the regressor accepted for a fit.
MAX_CONDITION = 100.0
#: Smallest heading coverage accepted for the 3-term fallback (A, B, C): 60°.
MIN_COVERAGE_3TERM_RAD = np.pi / 3
#: Largest condition number of the (N, 3) regressor accepted for the 3-term fallback.
MAX_CONDITION_3TERM = 50.0
#: GPS ground speed (m/s) above which course over ground is used as reference heading.
DEFAULT_MIN_SPEED = 5.0
#: Largest time (s) between the two GPS fixes bracketing a magnetometer sample (1 Hz GPS
#: with one dropped fix still passes).
DEFAULT_MAX_GPS_GAP_S = 2.5
#: Largest difference (rad) between the course change and the gyro heading change over one
#: fix interval for the interval's course to count as a heading (15°; 1 Hz course noise at
#: 3 m/s with 0.1 m/s velocity noise is about 3° per interval).
DEFAULT_MAX_COURSE_GYRO_DIFF_RAD = np.radians(15.0)

_NAMES = ("A", "B", "C", "D", "E")


def harmonic_regressor(psi, n_terms: int = 5) -> np.ndarray:
    """Rows ``[1, sin ψ, cos ψ, sin 2ψ, cos 2ψ]``, shape (N, 5) (eq. 10's Φ); with
    ``n_terms=3`` the first three columns only."""
    if n_terms not in (3, 5):
        raise ValueError(f"n_terms must be 3 or 5, got {n_terms!r}")
    p = np.asarray(psi, dtype=float).reshape(-1)
    cols = [np.ones_like(p), np.sin(p), np.cos(p)]
    if n_terms == 5:
        cols += [np.sin(2 * p), np.cos(2 * p)]
    return np.column_stack(cols)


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


def measured_heading_stalls(psi_meas, psi_ref) -> bool:
    """True when the reference headings cover at least twice the arc of the measured ones
    and the measured ones cover less than 180°: the measured heading does not go round
    with the vehicle (hard iron larger than the horizontal field), module docstring."""
    cov_m, cov_r = heading_coverage(psi_meas), heading_coverage(psi_ref)
    return bool(cov_m < np.pi and cov_r >= 2 * cov_m)


def _as_1d(name: str, x) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim > 1:
        raise ValueError(f"{name} must be one-dimensional, got shape {a.shape}")
    return a.reshape(-1)


class _TooFewSamples(CalibrationError):
    """Fewer pairs than the minimum: no fallback helps."""


def _check_fit_data(psi, *, min_samples, min_coverage_rad, max_condition, n_terms=5):
    """Return (H, coverage, condition) or raise CalibrationError naming the failed guard."""
    if psi.size < min_samples:
        raise _TooFewSamples(
            f"harmonic calibration needs at least {min_samples} heading pairs, got {psi.size}"
        )
    coverage = heading_coverage(psi)
    what = "a harmonic fit" if n_terms == 5 else "a 3-term (A, B, C) harmonic fit"
    if coverage < min_coverage_rad:
        raise CalibrationError(
            f"measured headings cover {np.degrees(coverage):.1f}° of the circle, "
            f"less than the {np.degrees(min_coverage_rad):.1f}° needed for {what}"
        )
    H = harmonic_regressor(psi, n_terms)
    cond = float(np.linalg.cond(H))
    if not np.isfinite(cond) or cond > max_condition:
        terms = "1ψ and 2ψ terms" if n_terms == 5 else "constant and 1ψ terms"
        raise CalibrationError(
            f"harmonic regressor{'' if n_terms == 5 else ' (3 terms)'} is ill-conditioned "
            f"(condition number {cond:.3g} > {max_condition:g}): the headings do not "
            f"separate the {terms}"
        )
    return H, coverage, cond


def _covered_arc(psi) -> tuple[float, float]:
    """(start, end) of the smallest arc (rad, start in [0, 2π)) holding all headings."""
    p = np.sort(np.mod(psi, 2 * np.pi))
    gaps = np.diff(np.concatenate([p, [p[0] + 2 * np.pi]]))
    k = int(np.argmax(gaps))
    start = p[(k + 1) % p.size]
    return float(start), float(start + 2 * np.pi - gaps[k])


@dataclass(frozen=True)
class HarmonicCalibration:
    """Coefficients A..E (rad) of δψ(ψ̂) (eq. 8) and the quality of the fit.

    ``rms_residual`` (rad) is the RMS of the wrapped fit residual, ``n_samples`` the pairs
    used, ``coverage_rad`` the heading coverage, ``condition`` the regressor's condition
    number (NaN for coefficients given by hand).  ``n_terms`` is 5, or 3 for the fallback
    fit of A, B, C only (D = E = 0, module docstring); ``notes`` says why.
    ``hard_iron_offset``: None, or the (3,) offset (in the magnetometer's unit) removed
    from the readings before their heading ψ̂ is taken (module docstring).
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
    n_terms: int = 5
    notes: tuple = ()
    hard_iron_offset: tuple | None = None

    def __post_init__(self):
        if self.n_terms not in (3, 5):
            raise ValueError(f"n_terms must be 3 or 5, got {self.n_terms!r}")
        if self.n_terms == 3 and (self.D != 0.0 or self.E != 0.0):
            raise ValueError("a 3-term harmonic calibration has D = E = 0")
        object.__setattr__(self, "notes", tuple(self.notes))
        if self.hard_iron_offset is not None:
            b = np.asarray(self.hard_iron_offset, dtype=float).reshape(-1)
            if b.size != 3 or not np.all(np.isfinite(b)):
                raise ValueError(f"hard_iron_offset must be 3 finite numbers, got {b}")
            object.__setattr__(self, "hard_iron_offset", tuple(map(float, b)))

    def centre(self, mag_b) -> np.ndarray:
        """The readings whose heading eq. 8 takes: ``mag_b − hard_iron_offset`` (or
        ``mag_b`` itself without an offset), shape (..., 3)."""
        m = np.asarray(mag_b, dtype=float)
        return m if self.hard_iron_offset is None else m - np.asarray(self.hard_iron_offset)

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
        terms: int | str = 5,
        min_coverage_3term_rad: float = MIN_COVERAGE_3TERM_RAD,
        max_condition_3term: float = MAX_CONDITION_3TERM,
    ) -> HarmonicCalibration:
        """Least-squares fit of eq. 8 to pairs of measured and reference headings (rad).

        ``terms``: 5 (A..E), 3 (A, B, C; D = E = 0) or ``"auto"`` (5 when the guards allow,
        else the 3-term fallback with a note, module docstring).  Non-finite pairs are
        dropped.  Raises :class:`CalibrationError` when a guard of the module docstring
        refuses (for ``"auto"``: when the 3-term fit is refused too, with both reasons).
        """
        if terms not in (3, 5, "auto"):
            raise ValueError(f"terms must be 3, 5 or 'auto', got {terms!r}")
        pm = _as_1d("psi_meas", psi_meas)
        pr = _as_1d("psi_ref", psi_ref)
        if pm.shape != pr.shape:
            raise ValueError(f"psi_meas {pm.shape} and psi_ref {pr.shape} differ in length")
        ok = np.isfinite(pm) & np.isfinite(pr)
        pm, pr = pm[ok], pr[ok]
        guards5 = dict(min_samples=min_samples, min_coverage_rad=min_coverage_rad,
                       max_condition=max_condition)
        guards3 = dict(min_samples=min_samples, min_coverage_rad=min_coverage_3term_rad,
                       max_condition=max_condition_3term, n_terms=3)
        notes: tuple = ()
        if terms == 5:
            n_terms, (H, coverage, cond) = 5, _check_fit_data(pm, **guards5)
        elif terms == 3:
            n_terms, (H, coverage, cond) = 3, _check_fit_data(pm, **guards3)
        else:
            try:
                n_terms, (H, coverage, cond) = 5, _check_fit_data(pm, **guards5)
            except _TooFewSamples:
                raise
            except CalibrationError as why5:
                try:
                    n_terms, (H, coverage, cond) = 3, _check_fit_data(pm, **guards3)
                except CalibrationError as why3:
                    raise CalibrationError(
                        f"not even the 3-term fallback is determined: {why3} (5 terms: {why5})"
                    ) from None
                a0, a1 = (np.degrees(a) for a in _covered_arc(pm))
                notes = (
                    f"3-term harmonic fit (A, B, C; D = E = 0): the 2ψ terms are not "
                    f"determined ({why5}); measured headings {a0:.0f}° to {a1:.0f}° "
                    f"({np.degrees(coverage):.0f}°), the correction outside them is an "
                    "extrapolation",
                )
        delta = wrap_pi(pr - pm)
        x, *_ = np.linalg.lstsq(H, delta, rcond=None)
        resid = wrap_pi(delta - H @ x)
        coef = np.zeros(5)
        coef[:n_terms] = x
        return cls(
            *map(float, coef),
            rms_residual=float(np.sqrt(np.mean(resid**2))),
            n_samples=int(pm.size),
            coverage_rad=coverage,
            condition=cond,
            n_terms=n_terms,
            notes=notes,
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
        """Coefficients, quality, term count and notes as plain values."""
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
    """Heading pairs for a harmonic fit, at the kept magnetometer/estimator times.

    ``n_rejected`` counts every sample left out; ``n_not_heading`` those left out because a
    bracketing fix is marked not a heading (``fix_ok``) or the course disagreed with the
    gyro over the interval.
    """

    t: np.ndarray
    psi_meas: np.ndarray
    psi_ref: np.ndarray
    n_rejected: int
    n_not_heading: int = 0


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
    fix_ok=None,
    gyro_heading=None,
    max_course_gyro_diff: float = DEFAULT_MAX_COURSE_GYRO_DIFF_RAD,
) -> ReferencePairs:
    """Pair measured headings with GPS course over ground interpolated onto their times.

    ``t_meas``/``psi_meas`` (rad) are the magnetometer (or estimator) headings;
    ``t_gps``, ``course_gps`` (rad) and ``speed_gps`` (m/s) the GPS fixes, on the same clock.
    The course is unwrapped before linear interpolation, so 359° → 1° interpolates through
    0°, and wrapped back to (−π, π].  A sample is kept when both bracketing fixes are at or
    above ``min_speed`` (course is noise when slow), no more than ``max_gps_gap_s`` apart,
    both marked true in ``fix_ok`` (bool per fix, default all: False = this fix's course
    is not the heading, e.g. reversing), and, if ``max_yaw_rate`` (rad/s) is given, the
    turn rate is below it: from ``yaw_rate`` (rad/s at ``t_meas``, e.g. the vertical gyro)
    if given, else from the course change between the bracketing fixes.

    ``gyro_heading = (t, ψ_gyro)``: a heading integrated from the gyro (rad, continuous,
    any offset and slow drift) on its own clock, covering the samples.  The course between
    two fixes then follows the gyro's heading change, and the difference between the
    course change and the gyro change over the interval is spread linearly (so the pair is
    exact at both fixes); the course change takes the 2π branch nearest the gyro's, and an
    interval whose course change differs from the gyro's by more than
    ``max_course_gyro_diff`` (rad) is left out (the course is not following the heading).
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
    if fix_ok is None:
        ok_fix = np.ones(tg.shape, dtype=bool)
    else:
        ok_fix = np.asarray(fix_ok, dtype=bool).reshape(-1)
        if ok_fix.shape != tg.shape:
            raise ValueError(f"fix_ok {ok_fix.shape} and t_gps {tg.shape} differ in length")
    good = np.isfinite(tg) & np.isfinite(cg) & np.isfinite(sg)
    tg, cg, sg, ok_fix = tg[good], cg[good], sg[good], ok_fix[good]
    if tg.size and np.any(np.diff(tg) <= 0):
        raise ValueError("t_gps must be strictly increasing")
    if tg.size < 2:
        empty = np.empty(0)
        return ReferencePairs(empty, empty, empty, int(tm.size))

    k = np.searchsorted(tg, tm, side="right")  # tg[k-1] <= tm < tg[k]
    inside = ((k >= 1) & (k < tg.size)) | (tm == tg[-1])
    k = np.clip(k, 1, tg.size - 1)
    lo, hi = k - 1, k
    dt = tg[hi] - tg[lo]
    w = np.clip((tm - tg[lo]) / dt, 0.0, 1.0)
    not_heading = ~(ok_fix[lo] & ok_fix[hi])
    if gyro_heading is None:
        course_unwrapped = np.unwrap(cg)
        dcourse = course_unwrapped[hi] - course_unwrapped[lo]
        psi_ref = course_unwrapped[lo] + w * dcourse
    else:
        t_h, psi_h = (_as_1d("gyro_heading", x) for x in gyro_heading)
        if t_h.shape != psi_h.shape or t_h.size < 2:
            raise ValueError("gyro_heading must be (t, psi) of equal length, at least 2 samples")
        fin = np.isfinite(t_h) & np.isfinite(psi_h)
        t_h, psi_h = t_h[fin], psi_h[fin]
        g_fix = np.interp(tg, t_h, psi_h, left=np.nan, right=np.nan)
        g_meas = np.interp(tm, t_h, psi_h, left=np.nan, right=np.nan)
        dg = g_fix[hi] - g_fix[lo]
        mismatch = wrap_pi(cg[hi] - cg[lo] - dg)
        dcourse = dg + mismatch
        psi_ref = cg[lo] + (g_meas - g_fix[lo]) + w * mismatch
        with np.errstate(invalid="ignore"):
            not_heading |= ~(np.abs(mismatch) <= max_course_gyro_diff)  # NaN: no gyro there
    keep = (
        inside
        & np.isfinite(tm)
        & np.isfinite(pm)
        & (dt <= max_gps_gap_s)
        & (sg[lo] >= min_speed)
        & (sg[hi] >= min_speed)
    )
    keep &= np.isfinite(psi_ref)
    n_not_heading = int(np.count_nonzero(keep & not_heading))
    keep &= ~not_heading
    if max_yaw_rate is not None:
        if yaw_rate is not None:
            yr = _as_1d("yaw_rate", yaw_rate)
            if yr.shape != tm.shape:
                raise ValueError(f"yaw_rate {yr.shape} and t_meas {tm.shape} differ in length")
        else:
            yr = dcourse / dt
        keep &= np.abs(yr) <= max_yaw_rate
    psi_ref = np.atleast_1d(wrap_pi(psi_ref))
    return ReferencePairs(tm[keep], pm[keep], psi_ref[keep], int(np.count_nonzero(~keep)),
                          n_not_heading)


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
