"""Model Predictive Observer AHRS (the paper's method).

The same states, process model and measurements as the EKF (:mod:`mponav.models.ahrs`,
:mod:`mponav.estimators.ahrs_core`); only the correction gain differs.  It comes from
:func:`mponav.mpo.observer_gain` (continuous-time MPC of the dual system, Kautz basis with
the dual-LQR poles) applied to the model linearised at the current estimate:
``F = process_jacobian(C_nb)`` and the stacked ``H`` of the gravity, magnetic-heading and
(while moving) GPS-course channels, with ``Q`` the process-noise density and
``R_c = σ_d² Δt`` the continuous-time equivalent of each channel's discrete noise at its
nominal sampling interval.  The observer ``x̂' = f(x̂) + L (y − h(x̂))`` is applied at each
measurement of channel j as ``δx = L_j ν_j Δt_j`` (first-order sampling of the continuous
correction; see :func:`mponav.mpo.discrete_gain`).  There is no covariance: the gain has
no memory of the estimate's uncertainty.

Gain schedule.  ``Q`` and ``R`` are isotropic, so with ``T = diag(I, C_nb)`` (body bias →
NED) and the gravity channel rotated to NED, ``L(C) = T(C)⁻¹ L̃ M(C)`` where ``L̃`` depends
only on ``f_n`` (the specific force in NED), on the heading rows (which depend on pitch
and on the field's dip) and on which channels are active.  The NED design problem is also
invariant under a rotation ``Rz(β)`` about the vertical (the NED process model has no
heading dependence; the gravity and zero-rate residuals, the heading rows and ``f_n``
rotate with it): ``L̃(Rz f_n, Rz rows) = B L̃ Mᵀ`` with ``B = blkdiag(Rz, Rz)`` and ``M``
rotating the gravity and zero-rate columns (``tests/test_mpo_yaw_invariance.py``).  So the
design is keyed in a yaw-aligned frame: at each design the reference horizontal direction
is the horizontal part of ``f_n`` when it is at least :data:`REF_FN_MIN`, else the course
row's tilt terms (at least :data:`REF_ROW_MIN`), else the field row's when the heading row
has them (``mag_heading_only`` off), else none (β = 0); the design is stored with its yaw
``β_used`` and the invariants (``f_n`` and the heading rows rotated by ``−β_used``).
Between designs ``β_now`` is the yaw of the same reference now (held while it is at least
:data:`REF_HOLD` of its threshold, else the rotation applied so far is kept),
``mpo_needs_gain`` compares the invariants rotated by ``−β_now`` with the stored ones, and
each correction applies the stored design rotated by ``Δβ = β_now − β_used`` (the NED
residuals rotated into the design's frame, ``L̃_used``, both 3-blocks of ``δx`` rotated
back): the exact design of the rotated key, the same key compared.  ``L̃`` is recomputed
when an invariant moves by more than a threshold (``recompute_angle_rad`` for directions
and heading-row terms, ``recompute_norm_tol`` for ‖f_n‖) or a channel switches on/off; in a
steady turn the horizontal ``f_n`` turns with the heading and the design is only rotated.

Degree of stability.  The design can be made on ``F + σI`` (every eigenvalue of ``F − LH``
left of ``−σ``).  ``mpo`` schedules ``σ(t) = σ_ss + σ₀ e^{−(t−t₀)/τ}`` from the start
(``startup_margin``, ``startup_tau_s``), and on the gyro bias about the vertical alone a
slower ``σ_v(t) = σ₀ᵥ / (1 + (t−t₀)/τ_v)`` (``vertical_bias_*``; the design is made on
``F + σI + (σ_v − σ)⁺ D``, :func:`vertical_bias_subspace`), restarted when the GPS course
sets the heading outright, and with a smaller σ₀ᵥ when the course returns after a gap
(``reacquire_*``): a fixed gain has no memory of the initial uncertainty and would
converge on the slow time constants of the steady design.
Both schedules end on the paper's gain (σ = 0); ``mpo-paper`` (:class:`MpoPaperAhrs`) never
uses them.  See ``docs/mpo_equations.md``.

Saturated gyro.  The observer has no covariance to widen while a gyro axis is pinned at its
range (:func:`mponav.estimators.common.imu_saturation`): when a saturated run ends the
start-up schedule restarts (σ₀ = ``startup_margin``); from the first saturated sample the
gravity and heading gates stay open and the specific-force low-pass restarts until a gravity
innovation is back inside its gate; then the next accepted magnetometer sample re-aligns
the heading outright when it is more than ``ahrs_core.SAT_REALIGN_RAD`` (30°) off.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, fields

import numpy as np
from numba import njit

from mponav.errors import ConfigError
from mponav.estimators import ahrs_core as core
from mponav.estimators import kalman
from mponav.estimators.ahrs_core import AhrsParams
from mponav.estimators.base import Estimate, SlicedRun
from mponav.estimators.common import prepare_run, progress_chunks
from mponav.models import ahrs as model

__all__ = [
    "MpoAhrs",
    "MpoPaperAhrs",
    "MpoParams",
    "body_gain",
    "current_vbias_margin",
    "current_margin",
    "vertical_bias_subspace",
    "mpo_reference_run",
    "mpo_step",
    "nav_gain",
    "rotated_nav_gain",
]

# gain-schedule state slots
G_VALID = 0
G_FN_USED = 1  # 3, f_n (NED) of the design (the schedule compares G_KEY_USED)
G_COURSE_USED = 4
G_FN_NOW = 5  # 3
G_COURSE_NOW = 8
G_HC_USED = 9  # course row tilt terms (2) of the design, NED
G_HC_NOW = 11  # 2
G_MN_NOW = 13  # 3, field in NED from the last accepted magnetometer sample
G_N_RECOMPUTE = 16
G_MAG_ON = 17  # 1 once a magnetometer update has happened (channel active)
G_MAG_USED = 18
G_REST_NOW = 19  # 1 while the zero-rate channel is active
G_REST_USED = 20
G_MARGIN_USED = 21  # degree of stability the gain was designed for, 1/s
G_T0 = 22  # start of the start-up schedule (initialisation, or a saturated gyro's end)
G_T_COURSE_LAST = 23  # last time a GPS course was used
G_MARGIN_AMP = 24  # σ₀ of the start-up schedule running now, 1/s
# yaw-aligned design key (see the module docstring, "Gain schedule")
G_REF_USED = 25  # reference direction of the design (REF_*)
G_BETA_USED = 26  # its yaw β_used at design time, rad (0 with REF_NONE)
G_REF_CS_USED = 27  # 2: cos β_used, sin β_used
G_ROT = 29  # 2: cos Δβ, sin Δβ (Δβ = β_now − β_used) the corrections apply; set by mpo_needs_gain
G_KEY_USED = 31  # 7: the design's invariants, aligned: f_n (3), course row (2), field row (2)
G_KEY_NOW = 38  # 7: the same now (written by _aligned_key)
G_MN_USED = 45  # 3: the field in NED the design used (0: none known, heading-only row)
G_MAG_ROW = 48  # 1 when the design's heading row has the field's tilt terms (mag_heading_only off)
G_WORK = 49  # 6: work buffer of the corrections; holds the last δx applied
G_VMARGIN_USED = 55  # vertical-bias degree of stability the gain was designed for, 1/s
G_VT0 = 56  # start of the vertical-bias schedule (initialisation, the course setting the
#             heading outright, or the course back after a gap)
G_VMARGIN_AMP = 57  # σ₀ of the vertical-bias schedule running now, 1/s
GAIN_STATE_SIZE = 58
#: the slots that say which design is in use (what :func:`mpo_needs_gain` compares with)
_DESIGN_SLOTS = np.r_[G_FN_USED : G_FN_USED + 3, G_COURSE_USED, G_HC_USED : G_HC_USED + 2,
                      G_MAG_USED, G_REST_USED, G_MARGIN_USED, G_REF_USED, G_BETA_USED,
                      G_REF_CS_USED : G_REF_CS_USED + 2, G_KEY_USED : G_KEY_USED + 7,
                      G_MN_USED : G_MN_USED + 3, G_MAG_ROW, G_VMARGIN_USED]
#: the designs an MPO keeps for reuse, most recently used first
#: (:meth:`MpoAhrs._update_gain`): a vehicle that banks into and out of turns, stops and
#: starts, or gains and loses the course comes back to designs it made before
DESIGN_CACHE_SIZE = 32
#: ... and reuses one only while the linearisation is within this fraction of the recompute
#: thresholds of it: a new design is exact where it is made and holds over the whole
#: threshold, a kept one may already be near the edge of its own
DESIGN_REUSE_FRACTION = 0.25

#: reference direction of the yaw-aligned design key
REF_NONE = 0.0
REF_FN = 1.0  # horizontal part of f_n
REF_COURSE = 2.0  # tilt terms of the GPS course row (the body x axis's horizontal direction)
REF_FIELD = 3.0  # tilt terms of the magnetic heading row (magnetic north)
#: the horizontal f_n defines the reference direction from this magnitude on, m/s².
#: ≈ 3° of f_n tilt, well inside the 10° direction tolerance: below it the horizontal
#: direction hardly matters to the design.  The estimate's horizontal f_n scatters by
#: 0.06-0.09 m/s² over a few seconds in the simulated vehicles (median deviation from a 3 s
#: mean), so at 0.5 its direction is good to ~10°; a noisy β costs no exactness (the aligned
#: f_n is on the reference axis whatever β is), it only turns the small heading-row terms
#: of the key.  0.25 and 1.0 recompute about as often
REF_FN_MIN = 0.5
#: a heading row's tilt terms (≈ tan pitch for the course, tan dip for the field) define it
#: from this magnitude on: computed from the estimate, so noise-free, and below it (< 3°)
#: the terms are small against the row tolerance tan(recompute_angle_rad)
REF_ROW_MIN = 0.05
#: between designs β_now follows the design's reference direction while that is at least
#: this fraction of its threshold; below (the turn is over, the vehicle levels) the rotation
#: the corrections apply is kept.  Any β_now gives the exact design of the rotated key, and
#: the key is compared in the frame of that same β_now, so the reference kind is chosen only
#: at a design and a change of kind is no reason to recompute by itself (as one it cost more
#: recomputations than it saved on the simulated car: a horizontal f_n crossing 0.5 m/s²
#: moves the design far less than the 10° tolerance)
REF_HOLD = 0.5

# schedule / sampling parameter slots
M_ANGLE = 0
M_NORM_TOL = 1
M_DT_ACC = 2
M_DT_MAG = 3
M_DT_GPS = 4
M_DT_CAP = 5
M_MARGIN0 = 6  # start-up degree of stability added at t0, 1/s
M_MARGIN_SS = 7  # steady-state degree of stability, 1/s
M_MARGIN_TAU = 8  # decay time of the start-up part, s
M_MARGIN_TOL = 9  # recompute when the margin moved by this fraction
M_REACQUIRE = 10  # restart the vertical-bias schedule when the GPS course returns after this gap, s
M_REACQ_MARGIN = 11  # σ₀ of that restarted schedule, 1/s
M_GATE_OPEN = 12  # consecutive gated course fixes after which the course gate opens
M_VMARGIN0 = 13  # σ₀ of the vertical-bias schedule at t0, 1/s
M_VTAU = 14  # its time scale τ_v, s
MP_SIZE = 15

#: below this (1/s) a schedule's part of the margin is dropped: the gain is the steady design
MARGIN_FLOOR = 1e-3
#: ... and the vertical-bias schedule's, whose hyperbolic tail would otherwise last for
#: thousands of seconds, every step of it a new design: below the steady design's own
#: vertical-bias rate (−0.004 1/s on the simulated car) it changes the gain little
VBIAS_MARGIN_FLOOR = 5e-3

N_CH = 8  # gain columns: gravity x/y/z (NED), magnetic heading, GPS course, zero rate x/y/z


@dataclass(frozen=True)
class MpoParams:
    """MPO tuning.  ``ahrs`` is the same noise model the EKF uses."""

    ahrs: AhrsParams = field(default_factory=AhrsParams)
    #: prediction horizon Tp, s (the paper: 2 or 4 s)
    horizon_s: float = 2.0
    #: Kautz functions per output channel N (the paper: 5 or 10)
    n_terms: int = 6
    #: exponential data weighting, 1/s, with the LQR-consistent state weight Q + 2αP
    #: (METHOD.md §6).  Without it (0) a 2 s horizon is far shorter than the observer's time
    #: constants (tens of seconds), Ω is numerically singular and the gain collapses.
    alpha: float = 1.0
    #: recompute the gain when f_n or a heading row turns by more than this, rad
    recompute_angle_rad: float = math.radians(10.0)
    #: ... or when ‖f_n‖ changes by more than this fraction
    recompute_norm_tol: float = 0.20
    #: the correction interval of a channel is capped at this many nominal intervals
    dt_cap_factor: float = 3.0
    #: prescribed degree of stability σ, 1/s, in steady state: the gain is designed for
    #: ``F + σI`` (cost weight ``e^{+2στ}``), so the error dynamics ``F − LH`` decay at least
    #: like ``e^{−σt}``.  0 is the paper's design (the dual LQR weights as they are).  0.01
    #: (a 100 s bound) lets the bias about the vertical converge after the start-up schedule
    #: has decayed (a 0.2 °/s error held the simulated flight's heading 6° off the course)
    #: and helps the varied simulated car and flight, but costs the ANSFL quadrotor's heading
    #: (above 1.25× VQF) and the simulated car without GPS; not the default
    stability_margin: float = 0.0
    #: start-up schedule: ``σ(t) = σ_ss + σ₀ e^{−(t − t₀)/τ}`` with σ₀ this value (1/s).
    #: A steady-state gain has no memory of the initial uncertainty, so from a cold start
    #: (gyro bias unknown by 0.3°/s, heading from an uncalibrated magnetometer) it converges
    #: on the slow time constants of the steady problem (a minute or more for the bias).
    #: A decaying margin converges fast first and ends on the paper's gain, like the
    #: initialisation ramp of fixed-gain AHRS filters.  0 switches it off (``mpo-paper``).
    #: This, ``startup_tau_s``, ``stability_margin`` and ``gate_open_after`` were chosen by
    #: ``benchmarks/choose_mpo_schedule.py`` (docs/studies.md §0)
    startup_margin: float = 0.1
    #: τ of the start-up schedule, s
    startup_tau_s: float = 30.0
    #: recompute the gain when σ(t) has moved by this fraction of the σ it was designed for
    margin_tol: float = 0.25
    #: vertical-bias schedule: a degree of stability ``σ_v(t) = σ₀ᵥ / (1 + (t − t₀)/τ_v)``
    #: on the gyro bias about the vertical only, σ₀ᵥ this value (1/s): the design model is
    #: ``F + σ(t) I + (σ_v(t) − σ(t))⁺ D``, ``D`` the projector on that bias direction.  The
    #: vertical bias is the weakest-observed state (a heading aid sees it only through the
    #: heading's drift), and the steady design corrects it on a time constant of minutes
    #: (pole −0.004 1/s on the simulated car): the bias error left by the start, or by a
    #: stretch on an uncalibrated magnetometer, held the heading degrees off for minutes, and
    #: the exponential start-up schedule has decayed by then.  A hyperbolic decay is the shape
    #: of a Kalman–Bucy gain on a random constant, which the EKF's covariance gives it on its
    #: own; this observer has none, so it prescribes one, on that direction only (tilt and
    #: heading are observed at every sample and converge fast on the steady design: a long
    #: margin there only adds noise).  0 switches it off (``mpo-paper``).  Started at t₀,
    #: restarted when the heading is set outright from the course (the first heading of a
    #: log without magnetometer).  σ₀ᵥ and τ_v were chosen from a grid on simulation seeds
    #: that no reported figure uses and on the real datasets (docs/studies.md, issue 11)
    vertical_bias_margin: float = 0.05
    #: τ_v of the vertical-bias schedule, s
    vertical_bias_tau_s: float = 30.0
    #: restart the vertical-bias schedule when the GPS course comes back after a gap longer
    #: than this (s; a stop, a GPS outage): heading and vertical bias drifted on the gyro and
    #: an uncalibrated magnetometer meanwhile, and the steady gain would take the bias back
    #: only slowly (inf: never).  The tilt did not drift (gravity kept it): the restarted
    #: schedule is the vertical-bias one, not the start-up one
    reacquire_after_s: float = 10.0
    #: σ₀ of the restarted vertical-bias schedule, 1/s
    reacquire_margin: float = 0.05
    #: the heading gate opens for the GPS course after this many consecutive course fixes
    #: outside it, until one is inside again (0: never).  The EKF gates on ν²/(HPHᵀ + r), whose
    #: P grows with its error; this observer has no covariance and gates on ν²/r alone, so
    #: a heading a few degrees past the gate stopped listening to the course for good (the
    #: simulated flight: 6° off for minutes).  3 (three outliers in a row at 1 Hz are the
    #: estimate's error) helps the simulated flight but costs the ANSFL quadrotor's heading,
    #: whose course is not quite its heading: 0 is the default
    gate_open_after: int = 0

    def __post_init__(self):
        if not (math.isfinite(self.horizon_s) and self.horizon_s > 0):
            raise ConfigError(f"horizon_s must be > 0, got {self.horizon_s!r}")
        if int(self.n_terms) != self.n_terms or self.n_terms < 1:
            raise ConfigError(f"n_terms must be an integer >= 1, got {self.n_terms!r}")
        if self.alpha < 0:
            raise ConfigError(f"alpha must be >= 0, got {self.alpha!r}")
        if int(self.gate_open_after) != self.gate_open_after or self.gate_open_after < 0:
            raise ConfigError(f"gate_open_after must be an integer >= 0, got {self.gate_open_after!r}")
        for name in ("stability_margin", "startup_margin", "reacquire_margin", "vertical_bias_margin"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"{name} must be a finite number >= 0 [1/s], got {v!r}")
        for name in ("startup_tau_s", "vertical_bias_tau_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"{name} must be > 0, got {v!r}")
        if not (self.reacquire_after_s > 0):
            raise ConfigError(f"reacquire_after_s must be > 0, got {self.reacquire_after_s!r}")
        if not (0 < self.margin_tol < 1):
            raise ConfigError(f"margin_tol must be in (0, 1), got {self.margin_tol!r}")

    @classmethod
    def from_options(cls, **kw) -> MpoParams:
        own = {f.name for f in fields(cls)} - {"ahrs"}
        mine = {k: v for k, v in kw.items() if k in own}
        rest = {k: v for k, v in kw.items() if k not in own}
        return cls(ahrs=AhrsParams().replace(**rest), **mine)

    def replace(self, **kw) -> MpoParams:
        base = {f.name: getattr(self, f.name) for f in fields(self)}
        ahrs_kw = {k: v for k, v in kw.items() if k not in base}
        own = {k: v for k, v in kw.items() if k in base}
        if ahrs_kw:
            own["ahrs"] = self.ahrs.replace(**ahrs_kw)
        return type(self)(**{**base, **own})


# ---- kernels -----------------------------------------------------------------------------
@njit(cache=True)
def _angle_moved(a, b, angle):
    na = math.sqrt(a[0] ** 2 + a[1] ** 2 + a[2] ** 2)
    nb = math.sqrt(b[0] ** 2 + b[1] ** 2 + b[2] ** 2)
    if na == 0.0 or nb == 0.0:
        return True
    return (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]) / (na * nb) < math.cos(angle)


@njit(cache=True)
def current_margin(s, gs, mp):
    """The prescribed degree of stability σ(t) (1/s) at the last sample time."""
    extra = gs[G_MARGIN_AMP] * math.exp(-(s[core.S_T] - gs[G_T0]) / mp[M_MARGIN_TAU])
    if extra < MARGIN_FLOOR:
        extra = 0.0
    return mp[M_MARGIN_SS] + extra


@njit(cache=True)
def current_vbias_margin(s, gs, mp):
    """The vertical-bias schedule's degree of stability σ_v(t) (1/s) at the last sample time."""
    x = gs[G_VMARGIN_AMP] / (1.0 + (s[core.S_T] - gs[G_VT0]) / mp[M_VTAU])
    return x if x >= VBIAS_MARGIN_FLOOR else 0.0


@njit(cache=True)
def _margin_moved(now, used, tol):
    return abs(now - used) > tol * max(used, MARGIN_FLOOR)


@njit(cache=True)
def _row_terms(vx, vy, vz):
    """Tilt terms of a heading row (``models.ahrs._heading_row``) of the direction ``v``."""
    h2 = vx * vx + vy * vy
    if h2 > 0.0:
        return -vz * vx / h2, -vz * vy / h2
    return 0.0, 0.0


@njit(cache=True)
def _ref_vector(gs, kind):
    """The horizontal vector that defines the reference direction ``kind`` now, and the
    magnitude from which it does (zero vector for ``REF_NONE`` or an inactive channel)."""
    if kind == REF_FN:
        return gs[G_FN_NOW], gs[G_FN_NOW + 1], REF_FN_MIN
    if kind == REF_COURSE and gs[G_COURSE_NOW] > 0.0:
        return gs[G_HC_NOW], gs[G_HC_NOW + 1], REF_ROW_MIN
    if kind == REF_FIELD and gs[G_MAG_ROW] > 0.0 and gs[G_MAG_ON] > 0.0:
        x, y = _row_terms(gs[G_MN_NOW], gs[G_MN_NOW + 1], gs[G_MN_NOW + 2])
        return x, y, REF_ROW_MIN
    return 0.0, 0.0, 1.0


@njit(cache=True)
def _choose_reference(gs):
    """At a design: the first of f_n, course row, field row whose horizontal part is at
    least its threshold; ``(kind, cos β, sin β)`` (``REF_NONE``: β = 0)."""
    for kind in (REF_FN, REF_COURSE, REF_FIELD):
        x, y, thr = _ref_vector(gs, kind)
        h = math.sqrt(x * x + y * y)
        if h >= thr:
            return kind, x / h, y / h
    return REF_NONE, 1.0, 0.0


@njit(cache=True)
def _aligned_key(gs, cb, sb):
    """Write the invariants rotated by ``Rz(−β)`` to ``G_KEY_NOW``: f_n (3), the course row's
    tilt terms (2; zero without the course), the field row's (2; zero unless the design has
    them)."""
    f0, f1 = gs[G_FN_NOW], gs[G_FN_NOW + 1]
    c0, c1 = 0.0, 0.0
    if gs[G_COURSE_NOW] > 0.0:
        c0, c1 = gs[G_HC_NOW], gs[G_HC_NOW + 1]
    m0, m1 = 0.0, 0.0
    if gs[G_MAG_ROW] > 0.0 and gs[G_MAG_ON] > 0.0:
        m0, m1 = _row_terms(gs[G_MN_NOW], gs[G_MN_NOW + 1], gs[G_MN_NOW + 2])
    k = G_KEY_NOW
    gs[k] = cb * f0 + sb * f1
    gs[k + 1] = cb * f1 - sb * f0
    gs[k + 2] = gs[G_FN_NOW + 2]
    gs[k + 3] = cb * c0 + sb * c1
    gs[k + 4] = cb * c1 - sb * c0
    gs[k + 5] = cb * m0 + sb * m1
    gs[k + 6] = cb * m1 - sb * m0


@njit(cache=True)
def mpo_needs_gain(s, gs, mp):
    """True when the linearisation moved far enough from the one the gain was made for.

    Compares the invariants in the yaw-aligned frame of the design's reference direction
    (:func:`_aligned_key`).  β_now is that direction now while it is at least ``REF_HOLD``
    of its threshold, else the yaw the corrections are aligned to now (the rotation is
    kept).  When it returns False it has set ``G_ROT`` to the ``Δβ = β_now − β_used`` the
    corrections of the next sample apply."""
    if s[core.S_INIT] == 0.0:
        return False
    if _margin_moved(current_margin(s, gs, mp), gs[G_MARGIN_USED], mp[M_MARGIN_TOL]):
        return True
    if _margin_moved(current_vbias_margin(s, gs, mp), gs[G_VMARGIN_USED], mp[M_MARGIN_TOL]):
        return True
    if (gs[G_VALID] == 0.0 or gs[G_COURSE_NOW] != gs[G_COURSE_USED]
            or gs[G_MAG_ON] != gs[G_MAG_USED] or gs[G_REST_NOW] != gs[G_REST_USED]):
        return True
    cu, su = gs[G_REF_CS_USED], gs[G_REF_CS_USED + 1]
    x, y, thr = _ref_vector(gs, gs[G_REF_USED])
    h = math.sqrt(x * x + y * y)
    follow = gs[G_REF_USED] != REF_NONE and h >= REF_HOLD * thr
    if follow:
        cb, sb = x / h, y / h
        cr, sr = cb * cu + sb * su, sb * cu - cb * su
    else:  # no direction to follow: keep the rotation the corrections apply now
        cr, sr = gs[G_ROT], gs[G_ROT + 1]
        cb, sb = cu * cr - su * sr, su * cr + cu * sr
    _aligned_key(gs, cb, sb)
    fn, fu = gs[G_KEY_NOW : G_KEY_NOW + 3], gs[G_KEY_USED : G_KEY_USED + 3]
    nn = math.sqrt(fn[0] ** 2 + fn[1] ** 2 + fn[2] ** 2)
    nu = math.sqrt(fu[0] ** 2 + fu[1] ** 2 + fu[2] ** 2)
    if abs(nn / nu - 1.0) > mp[M_NORM_TOL] or _angle_moved(fn, fu, mp[M_ANGLE]):
        return True
    tol = math.tan(mp[M_ANGLE])
    for i in range(3, 7):  # course row, field row
        if abs(gs[G_KEY_NOW + i] - gs[G_KEY_USED + i]) > tol:
            return True
    if follow:
        gs[G_ROT] = cr
        gs[G_ROT + 1] = sr
    return False


@njit(cache=True)
def _inject(s, gs, p, C, scale):
    """``G_WORK`` holds ``L̃_used ν`` (ν in the design's frame): rotate both 3-blocks by
    ``Rz(Δβ)`` back to NED, the bias block NED → body, scale, and apply."""
    c, sn = gs[G_ROT], gs[G_ROT + 1]
    w = gs[G_WORK : G_WORK + 6]
    a0 = (c * w[0] - sn * w[1]) * scale
    a1 = (sn * w[0] + c * w[1]) * scale
    a2 = w[2] * scale
    b0 = (c * w[3] - sn * w[4]) * scale
    b1 = (sn * w[3] + c * w[4]) * scale
    b2 = w[5] * scale
    w[0], w[1], w[2] = a0, a1, a2
    for i in range(3):  # bias correction NED → body
        w[3 + i] = C[0, i] * b0 + C[1, i] * b1 + C[2, i] * b2
    return core.apply_correction(s, p, w)


@njit(cache=True)
def _correct(s, gs, p, Lt, c0, nu_b, dt, weight, C):
    """``δx = L_j ν_j Δt`` for a vector channel (gravity ``c0 = 0``, zero rate ``c0 = 5``)
    whose residual ``nu_b`` is in body axes: ν_n = C ν_b, rotated by ``Rz(−Δβ)`` into the
    frame of the stored design ``L̃``, which is then rotated back (:func:`_inject`)."""
    c, sn = gs[G_ROT], gs[G_ROT + 1]
    n0 = C[0, 0] * nu_b[0] + C[0, 1] * nu_b[1] + C[0, 2] * nu_b[2]
    n1 = C[1, 0] * nu_b[0] + C[1, 1] * nu_b[1] + C[1, 2] * nu_b[2]
    n2 = C[2, 0] * nu_b[0] + C[2, 1] * nu_b[1] + C[2, 2] * nu_b[2]
    v0 = c * n0 + sn * n1
    v1 = c * n1 - sn * n0
    for i in range(6):
        gs[G_WORK + i] = Lt[i, c0] * v0 + Lt[i, c0 + 1] * v1 + Lt[i, c0 + 2] * n2
    return _inject(s, gs, p, C, dt * weight)


@njit(cache=True)
def _correct1(s, gs, p, Lt, col, nu, dt, weight, C):
    """``δx = L_j ν_j Δt`` for a scalar channel (heading ``col = 3``, course ``col = 4``)."""
    for i in range(6):
        gs[G_WORK + i] = Lt[i, col] * nu
    return _inject(s, gs, p, C, dt * weight)


@njit(cache=True)
def _cap(dt, nominal, factor):
    if not (dt <= factor * nominal):  # also catches inf / nan (first update)
        return nominal
    return dt


@njit(cache=True)
def mpo_init(s, gs, p, mp, t, gyr, acc, mags, gps, sat):
    core.core_init(s, p, t, gyr, acc, mags, gps, sat)
    gs[G_T0] = t
    gs[G_MARGIN_AMP] = mp[M_MARGIN0]
    gs[G_VT0] = t
    gs[G_VMARGIN_AMP] = mp[M_VMARGIN0]
    gs[G_T_COURSE_LAST] = -np.inf
    gs[G_FN_NOW : G_FN_NOW + 3] = 0.0
    gs[G_FN_NOW + 2] = -p[core.P_G]


@njit(cache=True)
def _restart_schedule(s, gs, mp, t, amp):
    """Restart the convergence schedule at ``t`` with σ₀ ``amp`` (1/s), unless the schedule
    running now is still stronger: a saturated gyro run just ended (``startup_margin``: the
    attitude was propagated with a rate short of the true one by an unknown amount, and
    this observer has no covariance to say so)."""
    if current_margin(s, gs, mp) - mp[M_MARGIN_SS] < amp:
        gs[G_T0] = t
        gs[G_MARGIN_AMP] = amp


@njit(cache=True)
def _restart_vbias_schedule(s, gs, mp, t, amp):
    """Restart the vertical-bias schedule at ``t`` with σ₀ᵥ ``amp`` (1/s) unless the one
    running now is still stronger: the course back after a gap (``reacquire_margin``), the
    heading set outright from the course (``vertical_bias_margin``: the first heading of a
    log without magnetometer, or the course replacing a magnetometer heading)."""
    if current_vbias_margin(s, gs, mp) < amp:
        gs[G_VT0] = t
        gs[G_VMARGIN_AMP] = amp


@njit(cache=True)
def mpo_step(s, gs, Lt, p, mp, t, gyr, acc, mags, gps, sat):
    """One IMU sample; the same order of operations as :func:`ekf_step`."""
    if s[core.S_INIT] == 0.0:
        mpo_init(s, gs, p, mp, t, gyr, acc, mags, gps, sat)
        return
    dt, C = core.core_propagate(s, t, gyr)
    _, sat_ended = core.core_saturation(s, sat)
    if sat_ended:
        _restart_schedule(s, gs, mp, s[core.S_T], mp[M_MARGIN0])
    core.course_accumulate(s, p, C, acc, dt)
    for i in range(gps.shape[0]):
        core.core_gps_fix(s, gps[i, 0], gps[i, 1:4], C)
        active = core.course_ok(s, p, gps[i, 5])
        gs[G_COURSE_NOW] = 1.0 if active else 0.0
        if active:
            if t - gs[G_T_COURSE_LAST] > mp[M_REACQUIRE] and gs[G_T_COURSE_LAST] > -np.inf:
                # the course is back after a gap: the vertical bias converges fast again
                # (unless the schedule running now is still stronger)
                _restart_vbias_schedule(s, gs, mp, t, mp[M_REACQ_MARGIN])
            gs[G_T_COURSE_LAST] = t
            nu, H, r, dtc = core.course_meas(s, p, t, C, gps[i, 4])
            gs[G_HC_NOW] = H[0, 0]
            gs[G_HC_NOW + 1] = H[0, 1]
            if core.course_realign(s, p, nu):
                core.yaw_reset(s, nu, core.YAW_FROM_COURSE)
                C = model.dcm_from_quat(s[core.S_Q : core.S_Q + 4])
                # the first heading, or a better one than the magnetometer's: the vertical
                # bias was seen through no heading, or a wrong one, until now
                _restart_vbias_schedule(s, gs, mp, t, mp[M_VMARGIN0])
                continue
            core.first_course(s, p)  # the heading source is the course from now on
            scale = kalman.gate_scale(nu * nu / r, core.course_gate(s, p, nu * nu / r, mp[M_GATE_OPEN]))
            s[core.S_N_COURSE] += 1.0
            s[core.S_N_COURSE_GATED] += 1.0 if scale > 1.0 else 0.0
            C = _correct1(s, gs, p, Lt, 4, nu, _cap(dtc, mp[M_DT_GPS], mp[M_DT_CAP]), 1.0 / scale, C)
    if core.core_acc_ready(s, p, acc, sat[3]):
        n_block = s[core.S_ACC_N]
        nu, H, r, dta, f_n = core.gravity_innovation(s, p, t, C)
        gs[G_FN_NOW : G_FN_NOW + 3] = f_n
        r_nom = p[core.P_SIG_ACC] ** 2
        scale = kalman.gate_scale(nu @ nu / r, p[core.P_GATE_ACC])
        if s[core.S_SAT_RECOVER] == core.SAT_RECOVER_TILT:
            # after a saturated gyro the tilt may be far off: no gate until it is back
            if scale == 1.0:
                s[core.S_SAT_RECOVER] = core.SAT_RECOVER_HEADING
            scale = 1.0
        s[core.S_N_ACC] += 1.0
        s[core.S_N_ACC_GATED] += 1.0 if scale > 1.0 else 0.0
        # adaptive R and the soft gate enter as a weight r_nom / (r · scale) on the gain
        C = _correct(s, gs, p, Lt, 0, nu, _cap(dta, mp[M_DT_ACC], mp[M_DT_CAP]), r_nom / (r * scale), C)
        rest = core.at_rest(s, p, t)
        gs[G_REST_NOW] = 1.0 if rest else 0.0
        if rest and gs[G_REST_USED] > 0.0:  # the gain has the channel (else: next sample)
            nu, H, r = core.zero_rate_innovation(s, p, dta, n_block)
            s[core.S_N_ZARU] += 1.0
            C = _correct(s, gs, p, Lt, 5, nu, _cap(dta, mp[M_DT_ACC], mp[M_DT_CAP]), 1.0, C)
        core.end_block(s)
    if p[core.P_USE_MAG] > 0.0:
        for i in range(mags.shape[0]):
            ok, nu, H, r, dtm = core.mag_innovation(s, p, t, C, mags[i])
            if not ok:
                continue
            gs[G_MN_NOW : G_MN_NOW + 3] = C @ mags[i]
            if s[core.S_YAW_OK] == 0.0:
                core.yaw_reset(s, nu)
                C = model.dcm_from_quat(s[core.S_Q : core.S_Q + 4])
                continue
            scale = kalman.gate_scale(nu * nu / r, p[core.P_GATE_HEADING])
            if s[core.S_SAT_RECOVER] == core.SAT_RECOVER_TILT:
                scale = 1.0  # after a saturated gyro: no gate until the tilt is back
            elif s[core.S_SAT_RECOVER] == core.SAT_RECOVER_HEADING:
                # the tilt is back: a heading still far off is re-aligned outright
                s[core.S_SAT_RECOVER] = core.SAT_RECOVER_NONE
                if abs(nu) > core.SAT_REALIGN_RAD:
                    core.yaw_reset(s, nu, s[core.S_YAW_OK])
                    s[core.S_N_SAT_REALIGN] += 1.0
                    C = model.dcm_from_quat(s[core.S_Q : core.S_Q + 4])
                    continue
            s[core.S_N_MAG] += 1.0
            s[core.S_N_MAG_GATED] += 1.0 if scale > 1.0 else 0.0
            C = _correct1(s, gs, p, Lt, 3, nu, _cap(dtm, mp[M_DT_MAG], mp[M_DT_CAP]), 1.0 / scale, C)


@njit(cache=True)
def mpo_run_kernel(s, gs, Lt, p, mp, t, gyr, acc, mag, mag_hi, gps, gps_hi, sat, k0, k1, q_out,
                   b_out):
    """Run samples k0..k1-1; stop early (returning k) when sample k needs a new gain."""
    for k in range(k0, k1):
        if mpo_needs_gain(s, gs, mp):
            return k
        m_lo = mag_hi[k - 1] if k > 0 else 0
        g_lo = gps_hi[k - 1] if k > 0 else 0
        mpo_step(s, gs, Lt, p, mp, t[k], gyr[k], acc[k], mag[m_lo : mag_hi[k]], gps[g_lo : gps_hi[k]],
                 sat[k])
        q_out[k] = s[core.S_Q : core.S_Q + 4]
        b_out[k] = s[core.S_B : core.S_B + 3]
    return k1


# ---- gain --------------------------------------------------------------------------------
def linearisation(C_nb, f_n, m_n=None, course_active=False, heading_only=True, rest=False,
                  gravity_heading=True):
    """``F`` and the stacked ``H`` (rows: gravity x/y/z in body axes, magnetic heading,
    GPS course, zero rate x/y/z) of the model at attitude ``C_nb``, from
    :mod:`mponav.models.ahrs` and :mod:`mponav.estimators.ahrs_core`.

    Returns ``(F, H, channels)`` where ``channels`` lists the gain columns used."""
    F = model.process_jacobian(C_nb)
    rows = [model.gravity_measurement(C_nb, np.asarray(f_n, float), not gravity_heading)[1]]
    chans = [0, 1, 2, 3]
    # the heading row: from the field direction when one is known, else heading-only
    m_b = C_nb.T @ (np.asarray(m_n, float) if m_n is not None else np.array([1.0, 0.0, 0.0]))
    rows.append(model.mag_heading_innovation(C_nb, m_b, 0.0, heading_only or m_n is None)[1])
    if course_active:
        rows.append(model.course_innovation(C_nb, 0.0)[1])
        chans.append(4)
    if rest:
        rows.append(np.hstack([np.zeros((3, 3)), np.eye(3)]))  # zero-rate update: H = [0, I]
        chans += [5, 6, 7]
    return F, np.vstack(rows), chans


#: continuous-time variance (rad²·s) of the heading channel when there is no magnetometer:
#: without any heading source the yaw is not detectable and no Riccati solution exists, so
#: the design keeps a negligible heading channel (its column is never applied)
PSEUDO_HEADING_R = 1e6


def vertical_bias_subspace(C_nb) -> np.ndarray:
    """``D`` (6 × 6): the projector on the gyro bias about the vertical,
    ``C_bn e_d e_dᵀ C_nb`` in the body-axis bias block (zero elsewhere).  It is unchanged by
    a rotation about the vertical, so the design stays yaw-covariant."""
    v = np.asarray(C_nb, float)[2, :]  # the NED down axis in body axes
    D = np.zeros((6, 6))
    D[3:6, 3:6] = np.outer(v, v)
    return D


def body_gain(params: MpoParams, C_nb, f_n, m_n, course_active, dt_acc, dt_mag, dt_gps,
              has_mag=True, rest=False, margin=None, vertical_bias_margin=0.0):
    """The observer gain ``L`` (6 × channels) at attitude ``C_nb`` in the model's own
    coordinates (body-axis bias, body-axis gravity residual), straight from
    :func:`mponav.mpo.observer_gain`.

    ``margin`` σ (1/s; default ``params.stability_margin``): the design model is
    ``F + σI``, so ``F − LH`` has every eigenvalue left of ``−σ``; ``F + σI`` is unstable
    (the integrators move to ``+σ``), so the data weighting becomes ``alpha + σ``.

    ``vertical_bias_margin`` σ_v (1/s): the gyro bias about the vertical
    (:func:`vertical_bias_subspace` ``D``) gets ``max(σ, σ_v)``, i.e. ``F + σI + (σ_v − σ)⁺ D``;
    the data weighting is then ``alpha + max(σ, σ_v)``."""
    from mponav.mpo import observer_gain

    a = params.ahrs
    sigma = params.stability_margin if margin is None else float(margin)
    F, H, chans = linearisation(C_nb, f_n, m_n, course_active, a.mag_heading_only, rest,
                                a.gravity_heading)
    sigma_v = max(float(vertical_bias_margin), sigma)  # that direction has at least σ
    F = F + sigma * np.eye(F.shape[0])
    if sigma_v > sigma:
        F = F + (sigma_v - sigma) * vertical_bias_subspace(C_nb)
    Q = model.process_noise_density(a.gyro_arw_rad_sqrt_s, a.gyro_bias_rw_rad_s_sqrt_s)
    r = [a.acc_sigma_m_s2**2 * dt_acc] * 3
    r.append(a.mag_heading_sigma_rad**2 * dt_mag if has_mag else PSEUDO_HEADING_R)
    if 4 in chans:
        r.append(a.course_sigma_rad**2 * dt_gps)
    if 5 in chans:  # zero rate: the gyro white-noise density itself (with the floor)
        r += [max(a.gyro_arw_rad_sqrt_s**2, a.zero_rate_sigma_min_rad_s**2 * dt_acc)] * 3
    L, info = observer_gain(
        F, H, Q, np.diag(r), horizon=params.horizon_s, n_terms=int(params.n_terms),
        alpha=params.alpha + sigma_v, return_info=True,
    )
    info["margin"] = sigma
    info["vertical_bias_margin"] = sigma_v
    return L, chans, info


def nav_gain(params: MpoParams, C_nb, f_n, m_n, course_active, dt_acc, dt_mag, dt_gps,
             has_mag=True, rest=False, margin=None, vertical_bias_margin=0.0):
    """``L̃ = T L M⁻¹`` (6 × 8): the gain in NED coordinates, invariant under attitude
    changes that leave the linearisation's invariants (f_n, heading rows) alone."""
    L, chans, info = body_gain(params, C_nb, f_n, m_n, course_active, dt_acc, dt_mag, dt_gps,
                               has_mag, rest, margin, vertical_bias_margin)
    Lt = np.zeros((6, N_CH))
    # rows: bias body → NED; columns: gravity residual body → NED (ν_n = C ν_b, so L M⁻¹ = L Cᵀ)
    Lb = L.copy()
    Lb[3:6] = C_nb @ L[3:6]
    Lt[:, 0:3] = Lb[:, 0:3] @ C_nb.T
    for j, c in enumerate(chans[3:], start=3):
        Lt[:, c] = Lb[:, j]
    if 5 in chans:  # zero-rate residual is a body vector like the gravity one: rotate it
        j = chans.index(5)
        Lt[:, 5:8] = Lb[:, j : j + 3] @ C_nb.T
    if params.ahrs.mag_heading_only:
        Lt[0:2, 3] = 0.0  # as in the EKF: the magnetometer corrects heading only
    return Lt, info


def rotated_nav_gain(Lt, cos_b, sin_b) -> np.ndarray:
    """``blkdiag(Rz, Rz) · L̃ · blkdiag(Rzᵀ (gravity 0:3), 1 (heading), 1 (course),
    Rzᵀ (zero rate 5:8))`` with ``Rz`` the rotation by β about the NED vertical: the nav
    gain of the design problem rotated by β (``L̃`` as :func:`nav_gain` returns it)."""
    R = np.array([[cos_b, -sin_b, 0.0], [sin_b, cos_b, 0.0], [0.0, 0.0, 1.0]])
    B = np.zeros((6, 6))
    B[:3, :3] = R
    B[3:, 3:] = R
    M = np.eye(N_CH)
    M[0:3, 0:3] = R
    M[5:8, 5:8] = R
    return B @ np.asarray(Lt, float) @ M.T


class MpoAhrs(SlicedRun):
    """MPO AHRS.  Streaming: ``reset(...)`` then ``step(...)``; batch: ``run(log)``."""

    name = "mpo"

    def __init__(self, params: MpoParams | None = None):
        self.params = params if params is not None else MpoParams()
        self.reset()

    @classmethod
    def from_options(cls, **kw) -> MpoAhrs:
        return cls(MpoParams.from_options(**kw))

    def reset(self, *, imu_dt_s: float = 0.01, mag_dt_s: float | None = 0.02,
              gps_dt_s: float = 1.0) -> None:
        """Start again.  The nominal sampling intervals set ``R_c = σ² Δt``; ``run`` takes
        them from the log, streaming users give them here (``mag_dt_s=None``: no
        magnetometer, the heading channel is left out of the design)."""
        self.state = core.new_state()
        self.gain_state = np.zeros(GAIN_STATE_SIZE)
        has_mag = mag_dt_s is not None and self.params.ahrs.use_mag
        self.gain_state[G_MAG_ON] = 1.0 if has_mag else 0.0
        mag_dt_s = 0.02 if mag_dt_s is None else mag_dt_s
        self.Lt = np.zeros((6, N_CH))
        self._p = self.params.ahrs.to_array()
        self.params_used = self.params  # what _p holds; begin() settles it for a log
        self._mp = self._schedule_array(imu_dt_s, mag_dt_s, gps_dt_s)
        self.gain_seconds = 0.0
        self.last_gain_info = None
        self.cond_max = 0.0
        self.designs: list = []  # (design slots, L̃) kept for reuse, most recent first
        self.designs_reused = 0

    def _schedule_array(self, imu_dt, mag_dt, gps_dt):
        mp = np.zeros(MP_SIZE)
        mp[M_ANGLE] = self.params.recompute_angle_rad
        mp[M_NORM_TOL] = self.params.recompute_norm_tol
        mp[M_DT_ACC] = imu_dt * self.params.ahrs.acc_update_every
        mp[M_DT_MAG] = mag_dt
        mp[M_DT_GPS] = gps_dt
        mp[M_DT_CAP] = self.params.dt_cap_factor
        mp[M_MARGIN0] = self.params.startup_margin
        mp[M_MARGIN_SS] = self.params.stability_margin
        mp[M_MARGIN_TAU] = self.params.startup_tau_s
        mp[M_MARGIN_TOL] = self.params.margin_tol
        mp[M_REACQUIRE] = self.params.reacquire_after_s
        mp[M_REACQ_MARGIN] = self.params.reacquire_margin
        mp[M_GATE_OPEN] = self.params.gate_open_after
        mp[M_VMARGIN0] = self.params.vertical_bias_margin
        mp[M_VTAU] = self.params.vertical_bias_tau_s
        return mp

    def _update_gain(self, params_used: MpoParams) -> None:
        """A gain for the linearisation now: a kept design that :func:`mpo_needs_gain`
        accepts for it (the test that decides when a design is made also decides when an
        earlier one still holds: the same thresholds on the same yaw-aligned invariants, the
        same margin, the same channels), else a new design, kept for later."""
        if self._reuse_design():
            return
        s, gs, mp = self.state, self.gain_state, self._mp
        C = model.dcm_from_quat(s[core.S_Q : core.S_Q + 4])
        f_n = gs[G_FN_NOW : G_FN_NOW + 3].copy()
        has_mag = gs[G_MAG_ON] > 0
        m_n = gs[G_MN_NOW : G_MN_NOW + 3].copy() if gs[G_MN_NOW : G_MN_NOW + 3].any() else None
        course = gs[G_COURSE_NOW] > 0
        t0 = time.perf_counter()
        rest = gs[G_REST_NOW] > 0
        margin = current_margin(s, gs, mp)
        v_margin = current_vbias_margin(s, gs, mp)
        self.Lt, info = nav_gain(params_used, C, f_n, m_n, course, mp[M_DT_ACC], mp[M_DT_MAG],
                                 mp[M_DT_GPS], has_mag, rest, margin, v_margin)
        gs[G_MARGIN_USED] = margin
        gs[G_VMARGIN_USED] = v_margin
        self.gain_seconds += time.perf_counter() - t0
        self.last_gain_info = info
        self.cond_max = max(self.cond_max, float(info.get("cond_Omega", 0.0)))
        gs[G_FN_USED : G_FN_USED + 3] = f_n
        gs[G_COURSE_USED] = gs[G_COURSE_NOW]
        gs[G_MAG_USED] = gs[G_MAG_ON]
        gs[G_REST_USED] = gs[G_REST_NOW]
        gs[G_HC_USED : G_HC_USED + 2] = gs[G_HC_NOW : G_HC_NOW + 2]
        gs[G_MN_USED : G_MN_USED + 3] = 0.0 if m_n is None else m_n
        # the yaw-aligned key of this design (the same kernel mpo_needs_gain compares with)
        gs[G_MAG_ROW] = 0.0 if params_used.ahrs.mag_heading_only else 1.0
        kind, cb, sb = _choose_reference(gs)
        _aligned_key(gs, cb, sb)
        gs[G_REF_USED] = kind
        gs[G_REF_CS_USED] = cb
        gs[G_REF_CS_USED + 1] = sb
        gs[G_BETA_USED] = math.atan2(sb, cb)
        gs[G_KEY_USED : G_KEY_USED + 7] = gs[G_KEY_NOW : G_KEY_NOW + 7]
        gs[G_ROT] = 1.0
        gs[G_ROT + 1] = 0.0
        gs[G_VALID] = 1.0
        gs[G_N_RECOMPUTE] += 1.0
        self.designs.insert(0, (gs[_DESIGN_SLOTS].copy(), self.Lt))
        del self.designs[DESIGN_CACHE_SIZE:]

    def _reuse_design(self) -> bool:
        """Put the first kept design that :func:`mpo_needs_gain` accepts now in use (and
        first in the list); False, with the gain state as it was, when none does."""
        gs = self.gain_state
        was, rot = gs[_DESIGN_SLOTS].copy(), gs[G_ROT : G_ROT + 2].copy()
        mp = self._mp.copy()
        f = DESIGN_REUSE_FRACTION
        mp[M_NORM_TOL] *= f
        mp[M_MARGIN_TOL] *= f
        mp[M_ANGLE] = math.atan(f * math.tan(mp[M_ANGLE]))  # the rows compare tan(angle)
        for i, (used, Lt) in enumerate(self.designs):
            gs[_DESIGN_SLOTS] = used
            gs[G_ROT], gs[G_ROT + 1] = 1.0, 0.0  # its own frame, until the test aligns it
            if not mpo_needs_gain(self.state, gs, mp):
                self.Lt = Lt
                self.designs.insert(0, self.designs.pop(i))
                self.designs_reused += 1
                return True
        gs[_DESIGN_SLOTS] = was
        gs[G_ROT : G_ROT + 2] = rot
        return False

    def applied_nav_gain(self) -> np.ndarray:
        """The NED-coordinate gain (6 × 8) the corrections apply now: the stored design
        rotated by Δβ, ``blkdiag(Rz, Rz) L̃_used Mᵀ`` (``M``: ``Rz`` on the gravity and
        zero-rate columns, 1 on heading and course)."""
        return rotated_nav_gain(self.Lt, self.gain_state[G_ROT], self.gain_state[G_ROT + 1])

    def step(self, t: float, gyr_b, acc_b, mag_b=None, gps=None) -> np.ndarray:
        """One IMU sample; arguments as :meth:`mponav.estimators.ekf.EkfAhrs.step`."""
        from mponav.estimators.ekf import _gps_rows, _step_saturation

        params = self.params_used  # the parameters the kernel runs with (self._p)
        if mpo_needs_gain(self.state, self.gain_state, self._mp):
            self._update_gain(params)
        mags = np.zeros((0, 3)) if mag_b is None else np.atleast_2d(np.asarray(mag_b, float))
        gyr_b, acc_b = np.asarray(gyr_b, float), np.asarray(acc_b, float)
        mpo_step(self.state, self.gain_state, self.Lt, self._p, self._mp, float(t), gyr_b, acc_b,
                 np.ascontiguousarray(mags), _gps_rows(gps),
                 _step_saturation(params.ahrs, gyr_b, acc_b))
        return self.state[core.S_Q : core.S_Q + 4].copy()

    # run() is SlicedRun.run: begin, advance, end_notes
    def begin(self, log, mag_cal=None):
        """Settle the parameters for ``log`` (:func:`prepare_run`), the nominal sampling
        intervals of the design from its samples, a fresh state; returns ``(notes, the
        prepared log)``."""
        ahrs, notes, log = prepare_run(self.params.ahrs, log, mag_cal)
        params = self.params.replace(ahrs=ahrs)
        med = lambda x, d: float(np.median(np.diff(x))) if x is not None and len(x) > 1 else d
        self.reset(
            imu_dt_s=med(log.imu.t, 0.01),
            mag_dt_s=med(log.mag.t, 0.02) if log.mag is not None and len(log.mag) else None,
            gps_dt_s=med(log.gps.t if log.gps is not None else None, 1.0),
        )
        self.params_used = params
        self._p = params.ahrs.to_array()
        return notes, log

    def advance(self, log, *, first: int = 0, progress=False) -> Estimate:
        """The kernel over the IMU samples ``first:`` of a prepared log, from the state and
        gain the previous call left (sample ``first - 1`` is the last one already run)."""
        arrays = core.stream_arrays(log)
        t = arrays[0]
        n = len(t)
        q_out, b_out = np.empty((n, 4)), np.empty((n, 3))
        params = self.params_used
        t0 = time.perf_counter()
        for k0, k1 in progress_chunks(n - first, progress, desc=self.name):
            k, k1 = first + k0, first + k1
            while k < k1:
                k = mpo_run_kernel(self.state, self.gain_state, self.Lt, self._p, self._mp,
                                   *arrays, k, k1, q_out, b_out)
                if k < k1:
                    self._update_gain(params)
        runtime = time.perf_counter() - t0
        info = {
            "counts": core.counters(self.state),
            "gain_recomputations": int(self.gain_state[G_N_RECOMPUTE]),
            "gains_reused": self.designs_reused,
            "gain_seconds": self.gain_seconds,
            "cond_Omega_max": self.cond_max,
            "startup_margin": params.startup_margin,
            "vertical_bias_margin": params.vertical_bias_margin,
        }
        return Estimate(self.name, t[first:], q_out[first:], runtime,
                        extra={"gyro_bias_b": b_out[first:]}, info=info)

    def end_notes(self, log) -> list[str]:
        """What the whole run says at its end (``log``: its GPS and duration)."""
        cn = core.course_note(self.state, self._p, log)
        return [cn] if cn else []

    def get_state(self):
        """Everything ``step`` needs to continue (filter state, gain schedule, gain, the
        designs kept)."""
        return (self.state.copy(), self.gain_state.copy(), self.Lt.copy(), self._mp.copy(),
                list(self.designs))

    def set_state(self, saved) -> None:
        s, gs, Lt, mp, designs = saved
        self.state, self.gain_state, self.Lt, self._mp = s.copy(), gs.copy(), Lt.copy(), mp.copy()
        self.designs = list(designs)


class MpoPaperAhrs(MpoAhrs):
    """The MPO exactly as the paper designs it: one fixed design (no prescribed degree of
    stability, no start-up, vertical-bias or re-acquisition schedule: ``stability_margin =
    startup_margin = vertical_bias_margin = reacquire_margin = 0``), the gain still
    following the linearisation."""

    #: what makes it the paper's design
    FIXED = {"stability_margin": 0.0, "startup_margin": 0.0, "vertical_bias_margin": 0.0,
             "reacquire_margin": 0.0}

    name = "mpo-paper"

    def __init__(self, params: MpoParams | None = None):
        super().__init__(params if params is not None else MpoParams(**self.FIXED))

    @classmethod
    def from_options(cls, **kw) -> MpoPaperAhrs:
        return cls(MpoParams.from_options(**{**cls.FIXED, **kw}))


def mpo_reference_run(log, params: MpoParams | None = None) -> np.ndarray:
    """The batch run written as a plain Python loop over the uncompiled step and schedule
    (``.py_func``), re-deciding the gain before every sample; the tests compare the compiled
    chunked kernel against it (same quaternions to rounding).  The functions the step calls
    are still the compiled ones: the run with no compiled code at all is
    ``tests/_nojit_kernels.py`` (``NUMBA_DISABLE_JIT=1``)."""
    est = MpoAhrs(params)
    _, log = est.begin(log)
    used = est.params_used
    t, gyr, acc, mag, mag_hi, gps, gps_hi, sat = core.stream_arrays(log)
    out = np.empty((len(t), 4))
    for k in range(len(t)):
        if mpo_needs_gain.py_func(est.state, est.gain_state, est._mp):
            est._update_gain(used)
        m_lo = mag_hi[k - 1] if k > 0 else 0
        g_lo = gps_hi[k - 1] if k > 0 else 0
        mpo_step.py_func(est.state, est.gain_state, est.Lt, est._p, est._mp, t[k], gyr[k], acc[k],
                         mag[m_lo : mag_hi[k]], gps[g_lo : gps_hi[k]], sat[k])
        out[k] = est.state[core.S_Q : core.S_Q + 4]
    return out
