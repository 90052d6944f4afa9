"""Loosely coupled INS/GPS Model Predictive Observer (``ins-mpo``).

The same nominal state, mechanisation, error model (:mod:`mponav.models.ins`) and
measurements as :mod:`mponav.estimators.ins_ekf`; only the correction gain differs.  It
comes from :func:`mponav.mpo.observer_gain` (continuous-time MPC of the dual system, Kautz
basis with the dual-LQR poles, exponential data weighting) for the linearised error model,
and there is no covariance at all: no Riccati propagation, nothing borrowed from the EKF.

Design model.  With the biases resolved in NED (``x̃ = T δx``,
:func:`mponav.models.ins.to_nav_frame_biases`) the error dynamics ``F̃`` depend on position,
velocity, the specific force ``f_n`` and the body rate in NED ``ω_nb_n`` (a body-fixed bias
turns in NED: ``d/dt (C δb) = [ω_nb_n×] C δb``, which makes ``F̃`` time-invariant in a
steady turn) but not on the attitude itself, and ``Q`` is isotropic, so
the gain ``L̃`` (15 × 8: GPS position N/E/D, velocity N/E/D, magnetic heading, GPS course
heading) designed for ``(F̃, H̃, Q, R_c)`` holds for any attitude; the body-axis bias
corrections are ``Cᵀ δb̃``.  ``R_c = σ² Δt`` per channel (σ of one measurement, Δt its
nominal interval: the GPS interval, ``mag_interval_s``; for the course
``σ² = course_sigma_rad² + σ_v²/|v_h|²`` at the design speed, at least
``course_min_speed_m_s``, and Δt the larger of the GPS interval and ``course_interval_s``).
The course channel (``course_aid``) is in the design once a heading exists, GPS
velocity is present and (``course_check``) the course test finds the course to be a
heading at the latest fix; it is applied at the fixes with enough speed (below it the
channel is silent, as the magnetometer's with disturbed samples).  Both heading channels have the
heading-only row ``ε_D`` in the design (the innovations carry the exact rows).  Without a magnetometer the heading channel keeps a
negligible weight (``PSEUDO_HEADING_R``; its column is never applied) so that the design
problem stays detectable.  The lever arm is left out of the design ``H̃`` (it is in the
innovations).  ``alpha = max Re λ(F̃) + alpha_margin`` (METHOD.md §6: above the largest real
part, here the unstable vertical channel ≈ √(2g/R) ≈ 1.2e-3 /s).

Correction.  At each measurement of channel group j (GPS position+velocity; magnetic heading; course),
``δx̃ = K_j ν_j`` with ``K_j = φ₁(−L_j H_j Δt_j) L_j Δt_j`` (:func:`mponav.mpo.discrete_gain`:
the correction ODE ``x̂' = L (y − h(x̂))`` integrated over the nominal interval Δt_j with y
held), injected as in the EKF.

Gain schedule (documented, counted in ``info["gain_recomputations"]``).  The gain is
designed at the first GPS epoch after alignment and re-designed at a GPS epoch when, since
the last design, the mean specific force over the last GPS interval has turned by more
than ``recompute_angle_rad`` or changed norm by more than ``recompute_norm_tol``, the speed
changed by more than ``recompute_speed_m_s``, the mean body rate by ``recompute_rate_rad_s``,
the set of channels changed (GPS velocity present or not, heading source or not, course
channel or not), or one
of the two start-up schedules moved by ``margin_tol`` (relative).

Start-up and re-acquisition (a steady gain has no memory of the initial uncertainty):

* prescribed degree of stability σ(t) = ``stability_margin`` + σ₀ e^{−(t−t₀)/τ} on the
  position and velocity blocks (design on ``F̃ + σ D``, D = I on δp, δv; the data weighting
  follows as max Re λ + ``alpha_margin``): σ₀ = ``startup_margin`` (0.1 /s, τ 30 s) from
  the alignment, restarted with σ₀ = ``reacquire_margin`` (0.1 /s, τ 30 s) when a GPS
  position is accepted after a gap of more than ``reacquire_after_s`` (an outage): the
  steady position gain (~0.04 /s) would take half a minute to remove the outage drift.
  A margin on all 15 states, as in the AHRS ``mpo``, is impossible here: at a frozen
  ``f_n`` the rotation about ``f_n`` (mostly heading) and the horizontal accelerometer-bias
  / tilt combinations are unobservable and decay only at −1/τ_bias = −0.01 /s, so
  ``F̃ + σI`` with σ > 0.01 is not detectable (no Riccati solution).
* design heading noise ×(1 + a e^{−(t−t₀)/τ}) (``startup_q_amplitude``): a frozen
  linearisation sees no heading information in the GPS velocity (only a *change* of the
  acceleration direction carries it, which the EKF accumulates in its covariance), so a
  start with a magnetometer heading 15-20° off keeps it for minutes unless the design
  believes the heading uncertain while the vehicle first accelerates.  Restarted (at the
  width of a course-aligned start, a·(σ_course/P0_yaw)²) when the yaw is reset to the GPS
  course with the course channel on.

What limits the heading: the EKF's heading comes from the GPS velocity through the
changes of the acceleration direction (turns, accelerating out of a straight line), and its
covariance keeps that information through straight legs; every MPO design is for one
frozen ``f_n`` and has (apart from a steady turn, ``rotating_frame``) no heading
information from the GPS velocity, so without the course channel its heading rests on the
uncalibrated magnetometer through the small steady gain (~0.007 /s) and drifts in straight
legs (simulated car yaw MAE 2.85°, EKF 0.57°).  The GPS course channel (``course_aid``,
vehicles moving along their body x axis) observes the heading directly while moving:
car 0.48°, flight 1.25° (of which ~0.95° is the 14 s standstill before the take-off roll,
on the magnetometer), seed 0.

Gating without a covariance.  A GPS position is rejected when
``‖ν‖²_S > gate_pos_chi2`` with ``S = R + (σ_p + ½ a τ²)² I``, τ the time since the last
accepted fix, ``σ_p = gate_pos_allowance_m`` and ``a = gate_drift_m_s2`` (a coasting INS
drifts like ½ a τ²); velocity likewise with ``σ_v + a τ``; heading with
``gate_heading_allowance_rad``.  These few numbers replace the EKF's P in the gate only.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, fields

import numpy as np
from numba import njit

from mponav.errors import ConfigError
from mponav.estimators import ins_core as core
from mponav.estimators.base import Estimate
from mponav.estimators.common import prepare_run, progress_chunks
from mponav.estimators.ins_core import InsParams
from mponav.models import ins as model
from mponav.models.ahrs import dcm_from_quat, skew3
from mponav.models.strapdown import earth_rates_nb

__all__ = ["PSEUDO_HEADING_R", "InsMpo", "InsMpoParams", "design_gain"]

PSEUDO_HEADING_R = 1e6
N_CH = 8
CH_HEAD = 6  #: magnetic heading column of the gain
CH_COURSE = 7  #: GPS course heading column

# gain-schedule slots
G_VALID = 0
G_FN_SUM = 1  # 3, ∫ f_n dt since the last GPS epoch
G_FN_T = 4
G_FN_MEAN = 5  # 3, mean f_n over the last GPS interval
G_FN_USED = 8  # 3
G_SPEED_USED = 11
G_VEL_ON = 12
G_VEL_USED = 13
G_HEAD_ON = 14
G_HEAD_USED = 15
G_N_RECOMPUTE = 16
G_NEED = 17
G_T0 = 18  # start of the running start-up (or re-acquisition) schedule
G_MARGIN_USED = 19  # degree of stability σ the current gain was designed for, 1/s
G_MARGIN_AMP = 20  # σ₀ of the running schedule, 1/s
G_WN_SUM = 22  # 3, ∫ ω_nb_n dt since the last GPS epoch
G_WN_MEAN = 25  # 3
G_WN_USED = 28  # 3
G_MARGIN_TAU = 31  # τ of the running schedule, s
G_QF_AMP = 32  # heading-noise factor − 1 of the start-up design at its start
G_QF_T0 = 33
G_QF_USED = 34
G_COURSE_ON = 36
G_COURSE_USED = 37
GS_SIZE = 38

# schedule parameter slots
M_ANGLE = 0
M_NORM_TOL = 1
M_SPEED = 2
M_DT_GPS = 3
M_DT_MAG = 4
M_GATE_POS = 5
M_GATE_VEL = 6
M_GATE_HEAD = 7
M_DRIFT = 8
M_MARGIN_TAU = 9
M_MARGIN_TOL = 10
M_REACQ_S = 11
M_REACQ_MARGIN = 12
M_MARGIN0 = 13
M_RATE = 14
M_REACQ_TAU = 15
M_QF_AMP0 = 18
M_MARGIN_SS = 16
M_QF_TAU = 17
M_DT_COURSE = 19
MP_SIZE = 20
#: below this the start-up heading-noise factor is dropped
QF_NEGLIGIBLE = 0.05
#: below this (1/s) the schedule's margin is dropped: the gain is the steady design
MARGIN_FLOOR = 1e-3


@dataclass(frozen=True)
class InsMpoParams:
    """MPO tuning; ``ins`` is the same noise model the EKF uses."""

    ins: InsParams = field(default_factory=InsParams)
    #: prediction horizon Tp, s
    horizon_s: float = 4.0
    #: Kautz functions per output channel
    n_terms: int = 4
    #: exponential weighting α = max Re λ(F̃) + alpha_margin, 1/s
    alpha_margin: float = 0.5
    recompute_angle_rad: float = math.radians(5.0)
    recompute_norm_tol: float = 0.05
    recompute_speed_m_s: float = 5.0
    #: ... or when the mean body rate in NED changed by more than this, rad/s
    recompute_rate_rad_s: float = math.radians(2.0)
    #: covariance-free gates (see the module docstring)
    gate_pos_allowance_m: float = 3.0
    gate_vel_allowance_m_s: float = 1.0
    gate_heading_allowance_rad: float = math.radians(5.0)
    gate_drift_m_s2: float = 0.05
    #: prescribed degree of stability σ, 1/s, of the steady design (0: the paper's gain):
    #: the gain is designed for ``F̃ + σI`` with data weighting ``alpha + σ``, so every
    #: eigenvalue of ``F̃ − L̃H̃`` lies left of ``−σ``
    stability_margin: float = 0.0
    #: start-up schedule ``σ(t) = σ_ss + σ₀ e^{−(t − t₀)/τ}``, σ₀ this value (1/s), τ
    #: ``startup_tau_s``.  A steady gain has no memory of the initial uncertainty (heading
    #: from an uncalibrated magnetometer, gyro bias unknown by 0.3°/s), so from a cold start
    #: it converges on the slow time constants of the steady problem; a decaying margin
    #: converges fast first and ends on the steady gain (as the AHRS ``mpo``).  0: off
    startup_margin: float = 0.1
    startup_tau_s: float = 30.0
    #: start-up heading noise: the heading (ε_D) process noise of the *design* Q is
    #: multiplied by ``1 + a e^{−(t − t0)/τ}`` (a this value × (σ_yaw0 / P0_yaw_rad)²,
    #: capped at 1; τ ``startup_q_tau_s``): a frozen-linearisation design cannot see the
    #: heading information of a *change* of acceleration (see the module docstring), so
    #: a cold start with a magnetometer heading 15° off needs a design that still
    #: believes the heading uncertain when the vehicle first accelerates.  0: off
    startup_q_amplitude: float = 1000.0
    startup_q_tau_s: float = 30.0
    #: re-design when σ(t) moved by this fraction of the σ the gain was designed for
    margin_tol: float = 0.25
    #: re-acquisition: when a GPS position is accepted after a gap longer than
    #: ``reacquire_after_s`` (an outage), the schedule restarts with σ₀ =
    #: ``reacquire_margin`` and τ = ``reacquire_tau_s`` (if that is more than the running
    #: one): the steady position gain with GPS velocity is ~0.04 /s and would take half a
    #: minute to remove the drift of the outage, which the EKF removes at once because its
    #: covariance grew meanwhile.  0.3 /s: recovery to 5 m within 3-7 s after a 30 s
    #: outage on the simulated car (seeds 0-2; 0.1 /s took up to 14 s)
    reacquire_after_s: float = 10.0
    reacquire_margin: float = 0.3
    reacquire_tau_s: float = 30.0
    #: True: design in the frame turning with the body's yaw rate (position, velocity and
    #: attitude errors get ``−[ω×]``, f and the body-fixed biases are constant there), where
    #: a steady turn is time-invariant and its heading observability enters the design.
    #: Measured (seed 0): car yaw 2.8° → 2.3°, flight 2.7° → 3.2°, so off by default;
    #: False: NED with only the biases turning (``+[ω_nb_n×]``)
    rotating_frame: bool = False
    #: error blocks the margin shifts (p position, v velocity, e attitude, g gyro bias,
    #: b accelerometer bias).  Only "pv" by default: at a frozen f_n the horizontal
    #: accelerometer-bias/tilt and heading directions are unobservable (decaying at −1/τ_bias
    #: = −0.01 /s only), so a margin above 0.01 on all states has no stabilising solution;
    #: a margin on attitude forces the heading onto the uncalibrated magnetometer (flight
    #: yaw 26° with "pveg"), on the gyro bias it costs the heading too (car outage 98 m)
    margin_blocks: str = "pv"

    def __post_init__(self):
        if not (math.isfinite(self.horizon_s) and self.horizon_s > 0):
            raise ConfigError(f"horizon_s must be > 0, got {self.horizon_s!r}")
        if int(self.n_terms) != self.n_terms or self.n_terms < 1:
            raise ConfigError(f"n_terms must be an integer >= 1, got {self.n_terms!r}")
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) and not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"{f.name} must be finite and >= 0, got {v!r}")
        for name in ("startup_tau_s", "reacquire_tau_s", "startup_q_tau_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not 0 < self.margin_tol < 1:
            raise ConfigError(f"margin_tol must be in (0, 1), got {self.margin_tol!r}")

    @classmethod
    def from_options(cls, **kw) -> InsMpoParams:
        own = {f.name for f in fields(cls)} - {"ins"}
        mine = {k: v for k, v in kw.items() if k in own}
        rest = {k: v for k, v in kw.items() if k not in own}
        return cls(ins=InsParams().replace(**rest), **mine)

    def replace(self, **kw) -> InsMpoParams:
        base = {f.name: getattr(self, f.name) for f in fields(self)}
        ins_kw = {k: v for k, v in kw.items() if k not in base}
        own = {k: v for k, v in kw.items() if k in base}
        if ins_kw:
            own["ins"] = self.ins.replace(**ins_kw)
        return type(self)(**{**base, **own})


def design_gain(params: InsMpoParams, lat: float, alt: float, v_n, f_n, *, dt_gps: float,
                vel_on: bool = True, head_on: bool = True, margin: float = 0.0,
                omega_nb_n=(0.0, 0.0, 0.0), q_factor: float = 1.0, course_on: bool = False,
                dt_course: float | None = None):
    """The NED-bias gain ``L̃`` (15 × 8) and the observer_gain info for the linearisation
    at ``(lat, alt, v_n, f_n)``; ``margin`` σ (1/s) is the prescribed degree of stability
    (design on ``F̃ + σI``); ``omega_nb_n`` (rad/s) is the body rate resolved in NED;
    ``course_on`` adds the GPS course heading channel (nominal interval ``dt_course``,
    default ``max(dt_gps, course_interval_s)``)."""
    from mponav.mpo import observer_gain

    a = params.ins
    F = model.error_jacobian(lat, alt, np.asarray(v_n, float), np.eye(3), np.asarray(f_n, float),
                             a.bias_tau_s, a.bias_tau_s)
    W = skew3(np.asarray(omega_nb_n, float))
    if params.rotating_frame:
        # only the turn about the vertical: it leaves gravity and the vertical channel alone
        W = skew3(np.array([0.0, 0.0, float(omega_nb_n[2])]))
        # x_r = Rᵀ x with R' = [ω×] R: f and the body-fixed biases are constant, the
        # position, velocity and attitude errors turn the other way
        for i in range(3):
            F[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] -= W
    else:
        # x̃_b = C δb: d/dt (C δb) = [ω_nb_n×] C δb + C δb' (a body-fixed bias turns in NED)
        F[9:12, 9:12] += W
        F[12:15, 12:15] += W
    for blk, i in zip("pvegb", range(0, 15, 3)):
        if blk in params.margin_blocks:
            F[i : i + 3, i : i + 3] += margin * np.eye(3)
    H = np.zeros((N_CH, 15))
    rows = [0, 1, 2] + ([3, 4, 5] if vel_on else []) + [CH_HEAD] + ([CH_COURSE] if course_on else [])
    for i in range(6):
        H[i, i] = 1.0
    H[CH_HEAD, 8] = 1.0
    H[CH_COURSE, 8] = 1.0
    Q = model.process_noise_density(a.gyro_arw_rad_sqrt_s, a.acc_vrw_m_s_sqrt_s,
                                    a.gyro_bias_rw_rad_s_sqrt_s, a.acc_bias_rw_m_s2_sqrt_s)
    Q[8, 8] *= q_factor
    r = np.array([a.gps_pos_sigma_h_m**2, a.gps_pos_sigma_h_m**2, a.gps_pos_sigma_v_m**2]
                 + [a.gps_vel_sigma_m_s**2] * 2 + [a.gps_vel_sigma_v_m_s**2]) * dt_gps
    r = np.append(r, a.mag_heading_sigma_rad**2 * a.mag_interval_s if head_on else PSEUDO_HEADING_R)
    if dt_course is None:
        dt_course = max(dt_gps, a.course_interval_s)
    v_h2 = max(float(v_n[0]) ** 2 + float(v_n[1]) ** 2, a.course_min_speed_m_s**2, 1e-6)
    r = np.append(r, (a.course_sigma_rad**2 + a.gps_vel_sigma_m_s**2 / v_h2) * dt_course)
    alpha = max(0.0, float(np.linalg.eigvals(F).real.max())) + params.alpha_margin
    L, info = observer_gain(F, H[rows], Q, np.diag(r[rows]), horizon=params.horizon_s,
                            n_terms=int(params.n_terms), alpha=alpha, return_info=True)
    from mponav.mpo import discrete_gain

    # sampled correction in the exact, saturating form K = φ₁(−L H Δt) L Δt (never
    # over-corrects when ‖L H‖ Δt is not small, e.g. tilt from velocity in steep turns);
    # stored divided by Δt, the kernel multiplies by Δt again
    Lt = np.zeros((15, N_CH))
    g = [i for i in rows if i < CH_HEAD]
    Lt[:, g] = discrete_gain(L[:, : len(g)], dt_gps, H[g]) / dt_gps
    if head_on:
        dt_m = a.mag_interval_s
        j = rows.index(CH_HEAD)
        Lt[:, CH_HEAD : CH_HEAD + 1] = discrete_gain(L[:, j : j + 1], dt_m, H[CH_HEAD : CH_HEAD + 1]) / dt_m
    if course_on:
        j = rows.index(CH_COURSE)
        Lt[:, CH_COURSE : CH_COURSE + 1] = (
            discrete_gain(L[:, j : j + 1], dt_course, H[CH_COURSE : CH_COURSE + 1]) / dt_course)
    info["alpha"] = alpha
    return Lt, info


# ---- kernels -----------------------------------------------------------------------------
@njit(cache=True)
def _apply(s, Lt, c0, m, nu, dt, freeze_yaw):
    dxt = np.zeros(15)
    for i in range(15):
        for j in range(m):
            dxt[i] += Lt[i, c0 + j] * nu[j]
    dxt *= dt
    if freeze_yaw:
        dxt[8] = 0.0
    C = dcm_from_quat(s[core.S_NAV + 6 : core.S_NAV + 10])
    dx = dxt.copy()
    dx[9:12] = C.T @ dxt[9:12]
    dx[12:15] = C.T @ dxt[12:15]
    nav = s[core.S_NAV : core.S_NAV + 10].copy()
    bg = s[core.S_BG : core.S_BG + 3].copy()
    ba = s[core.S_BA : core.S_BA + 3].copy()
    model.inject_nav_error(nav, bg, ba, dx)
    s[core.S_NAV : core.S_NAV + 10] = nav
    s[core.S_BG : core.S_BG + 3] = bg
    s[core.S_BA : core.S_BA + 3] = ba


@njit(cache=True)
def _gate(nu, r, allowance):
    nis = 0.0
    for i in range(nu.shape[0]):
        nis += nu[i] * nu[i] / (r[i] + allowance * allowance)
    return nis


@njit(cache=True)
def mpo_needs_gain(s, gs, mp):
    """Checked at GPS epochs (``gs[G_NEED]`` set by the step)."""
    return s[core.S_INIT] > 0.0 and gs[G_NEED] > 0.0


@njit(cache=True)
def margin_at(gs, mp, t):
    """The prescribed degree of stability σ(t) (1/s) of the running schedule."""
    x = gs[G_MARGIN_AMP] * math.exp(-(t - gs[G_T0]) / gs[G_MARGIN_TAU])
    return mp[M_MARGIN_SS] + (0.0 if x < MARGIN_FLOOR else x)


@njit(cache=True)
def q_factor_at(gs, mp, t):
    """The design heading-noise factor of the start-up schedule at ``t``."""
    x = gs[G_QF_AMP] * math.exp(-(t - gs[G_QF_T0]) / mp[M_QF_TAU])
    return 1.0 if x < QF_NEGLIGIBLE else 1.0 + x


@njit(cache=True)
def _schedule(s, gs, mp, vel_on):
    """At a GPS epoch: update the mean specific force and decide whether to re-design."""
    if gs[G_FN_T] > 0.0:
        gs[G_FN_MEAN : G_FN_MEAN + 3] = gs[G_FN_SUM : G_FN_SUM + 3] / gs[G_FN_T]
        gs[G_WN_MEAN : G_WN_MEAN + 3] = gs[G_WN_SUM : G_WN_SUM + 3] / gs[G_FN_T]
    gs[G_FN_SUM : G_FN_SUM + 3] = 0.0
    gs[G_WN_SUM : G_WN_SUM + 3] = 0.0
    gs[G_FN_T] = 0.0
    gs[G_VEL_ON] = 1.0 if vel_on else 0.0
    gs[G_HEAD_ON] = s[core.S_YAW_OK] * gs[G_HEAD_ON]  # unchanged unless set by the caller
    if gs[G_VALID] == 0.0 or gs[G_VEL_ON] != gs[G_VEL_USED] or gs[G_COURSE_ON] != gs[G_COURSE_USED]:
        gs[G_NEED] = 1.0
        return
    used = gs[G_MARGIN_USED]
    if abs(margin_at(gs, mp, s[core.S_T]) - used) > mp[M_MARGIN_TOL] * max(used, MARGIN_FLOOR):
        gs[G_NEED] = 1.0
        return
    qf = q_factor_at(gs, mp, s[core.S_T])
    if abs(qf / gs[G_QF_USED] - 1.0) > mp[M_MARGIN_TOL] or (qf == 1.0 and gs[G_QF_USED] != 1.0):
        gs[G_NEED] = 1.0
        return
    a, b = gs[G_FN_MEAN : G_FN_MEAN + 3], gs[G_FN_USED : G_FN_USED + 3]
    na = math.sqrt(a[0] ** 2 + a[1] ** 2 + a[2] ** 2)
    nb = math.sqrt(b[0] ** 2 + b[1] ** 2 + b[2] ** 2)
    v = s[core.S_NAV + 3 : core.S_NAV + 6]
    speed = math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
    dw = gs[G_WN_MEAN : G_WN_MEAN + 3] - gs[G_WN_USED : G_WN_USED + 3]
    if math.sqrt(dw[0] ** 2 + dw[1] ** 2 + dw[2] ** 2) > mp[M_RATE]:
        gs[G_NEED] = 1.0
        return
    if (na == 0.0 or nb == 0.0 or (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]) / (na * nb) < math.cos(mp[M_ANGLE])
            or abs(na / nb - 1.0) > mp[M_NORM_TOL] or abs(speed - gs[G_SPEED_USED]) > mp[M_SPEED]):
        gs[G_NEED] = 1.0


@njit(cache=True)
def mpo_gps(s, gs, Lt, p, mp, t, row):
    core.course_test(s, p, row)  # before any use of this fix's course as a heading
    freeze = s[core.S_YAW_OK] == 0.0
    v_g = row[4:7]
    vel_ok = np.isfinite(v_g[0]) and np.isfinite(v_g[1]) and np.isfinite(v_g[2])
    reset = vel_ok and core.course_yaw_reset(s, p, v_g)
    if reset:
        freeze = False
    lever = p[core.P_LEVER : core.P_LEVER + 3]
    tau = t - s[core.S_T_POS]
    nu, _ = model.gps_position_innovation(s[core.S_NAV : core.S_NAV + 10], row[1], row[2], row[3],
                                          lever, t - row[0])
    allow = mp[M_GATE_POS] + 0.5 * mp[M_DRIFT] * tau * tau
    if _gate(nu, core.pos_noise(p), allow) <= p[core.P_GATE_POS] and gs[G_VALID] > 0.0:
        if tau > mp[M_REACQ_S] and mp[M_REACQ_MARGIN] > margin_at(gs, mp, t) - mp[M_MARGIN_SS]:
            # back after a gap: restart the schedule (from the next epoch on)
            gs[G_T0] = t
            gs[G_MARGIN_AMP] = mp[M_REACQ_MARGIN]
            gs[G_MARGIN_TAU] = mp[M_REACQ_TAU]
            gs[G_NEED] = 1.0
        _apply(s, Lt, 0, 3, nu, mp[M_DT_GPS], freeze)
        s[core.S_N_POS] += 1.0
        s[core.S_N_REJ_RUN] = 0.0
        s[core.S_T_POS] = row[0]
    elif gs[G_VALID] > 0.0:
        s[core.S_N_POS_GATED] += 1.0
        s[core.S_N_REJ_RUN] += 1.0
        if s[core.S_N_REJ_RUN] >= p[core.P_GATE_RESET]:
            core.reset_to_fix(s, p, row, t)
            return vel_ok
    if vel_ok and gs[G_VALID] > 0.0 and gs[G_VEL_USED] > 0.0:
        nu, _ = model.gps_velocity_innovation(s[core.S_NAV : core.S_NAV + 10], v_g,
                                              core.omega_corrected(s), lever)
        if _gate(nu, core.vel_noise(p), mp[M_GATE_VEL] + mp[M_DRIFT] * tau) <= p[core.P_GATE_VEL]:
            _apply(s, Lt, 3, 3, nu, mp[M_DT_GPS], freeze)
            s[core.S_N_VEL] += 1.0
        else:
            s[core.S_N_VEL_GATED] += 1.0
    if vel_ok and not reset and gs[G_VALID] > 0.0 and gs[G_COURSE_USED] > 0.0:
        ok, nu_c, _, r = core.course_measurement(s, p, row[0], v_g)
        if ok and core.course_realign(s, p, row[0], nu_c):
            reset = True
        elif ok:
            acc = nu_c * nu_c / (r + mp[M_GATE_HEAD] ** 2) <= p[core.P_GATE_HEADING]
            if acc:
                _apply(s, Lt, CH_COURSE, 1, np.array([nu_c]), mp[M_DT_COURSE], False)
            reset = core.course_done(s, p, row[0], acc, nu_c)
    if reset and p[core.P_COURSE_AID] > 0.0:
        # the heading is now the course's: restart the start-up heading-noise schedule at
        # the width of a course-aligned start (see ins_mpo_step)
        gs[G_QF_T0] = t
        gs[G_QF_AMP] = mp[M_QF_AMP0] * min(1.0, (p[core.P_SIG_COURSE] / p[core.P_P0_YAW]) ** 2)
    return vel_ok


@njit(cache=True)
def ins_mpo_step(s, gs, Lt, p, mp, t, gyr, acc, mags, gps):
    """One IMU sample; the same order of operations as the EKF's step."""
    if s[core.S_INIT] == 0.0:
        if core.align_accumulate(s, p, t, gyr, acc, mags, gps):
            sig_yaw, _ = core.align_init(s, p, t)
            gs[G_NEED] = 1.0
            gs[G_T0] = t
            # the start-up width follows the initial heading uncertainty (a course-aligned
            # moving start knows the heading to a few degrees, a magnetometer to ~20°)
            gs[G_MARGIN_AMP] = mp[M_MARGIN0]
            gs[G_MARGIN_TAU] = mp[M_MARGIN_TAU]
            gs[G_QF_T0] = t
            gs[G_QF_AMP] = mp[M_QF_AMP0] * min(1.0, (sig_yaw / p[core.P_P0_YAW]) ** 2)
            gs[G_FN_MEAN : G_FN_MEAN + 3] = s[core.S_FN : core.S_FN + 3]
            gs[G_FN_MEAN + 2] = -9.8
            v = s[core.S_FIX + 4 : core.S_FIX + 7]
            gs[G_VEL_ON] = 1.0 if (np.isfinite(v[0]) and np.isfinite(v[1]) and np.isfinite(v[2])) else 0.0
        return
    dt = core.propagate(s, t, gyr, acc)
    gs[G_FN_SUM : G_FN_SUM + 3] += s[core.S_FN : core.S_FN + 3] * dt
    nav = s[core.S_NAV : core.S_NAV + 10]
    w_ie, w_en = earth_rates_nb(nav[0], nav[2], nav[3:6])
    w_nb = dcm_from_quat(nav[6:10]) @ core.omega_corrected(s) - w_ie - w_en
    gs[G_WN_SUM : G_WN_SUM + 3] += w_nb * dt
    gs[G_FN_T] += dt
    for i in range(gps.shape[0]):
        vel_ok = mpo_gps(s, gs, Lt, p, mp, t, gps[i])
        # the course channel is in the design only while the course is a heading (course
        # test): a silent course channel in the design would starve the other heading gains
        gs[G_COURSE_ON] = 1.0 if (p[core.P_COURSE_AID] > 0.0 and s[core.S_YAW_OK] > 0.0 and vel_ok
                                  and core.course_usable(s, p)) else 0.0
        _schedule(s, gs, mp, vel_ok)
    if p[core.P_USE_MAG] > 0.0 and s[core.S_YAW_OK] > 0.0 and gs[G_HEAD_USED] > 0.0:
        for i in range(mags.shape[0]):
            if not core.mag_ok(s, p, t, mags[i]):
                continue
            nu, _, _ = model.heading_innovation(s[core.S_NAV : core.S_NAV + 10], mags[i], p[core.P_DECL])
            if nu * nu / (p[core.P_SIG_MAG] ** 2 + mp[M_GATE_HEAD] ** 2) <= p[core.P_GATE_HEADING]:
                _apply(s, Lt, CH_HEAD, 1, np.array([nu]), mp[M_DT_MAG], False)
                s[core.S_N_MAG] += 1.0
            else:
                s[core.S_N_MAG_GATED] += 1.0


@njit(cache=True)
def ins_mpo_kernel(s, gs, Lt, p, mp, t, gyr, acc, mag, mag_hi, gps, gps_hi, k0, k1,
                   q_out, nav_out, bg_out, ba_out):
    """Run samples k0..k1-1; return early (k) when sample k needs a new gain first."""
    for k in range(k0, k1):
        if mpo_needs_gain(s, gs, mp):
            return k
        m_lo = mag_hi[k - 1] if k > 0 else 0
        g_lo = gps_hi[k - 1] if k > 0 else 0
        ins_mpo_step(s, gs, Lt, p, mp, t[k], gyr[k], acc[k], mag[m_lo : mag_hi[k]], gps[g_lo : gps_hi[k]])
        if s[core.S_INIT] > 0.0:
            nav_out[k] = s[core.S_NAV : core.S_NAV + 10]
            q_out[k] = s[core.S_NAV + 6 : core.S_NAV + 10]
            bg_out[k] = s[core.S_BG : core.S_BG + 3]
            ba_out[k] = s[core.S_BA : core.S_BA + 3]
    return k1


class InsMpo(core.InsRun):
    """INS/GPS MPO.  Streaming: ``reset(...)`` then ``step(...)``; batch: ``run(log)``."""

    name = "ins-mpo"

    def __init__(self, params: InsMpoParams | None = None):
        self.params = params if params is not None else InsMpoParams()
        self.reset()

    @classmethod
    def from_options(cls, **kw) -> InsMpo:
        return cls(InsMpoParams.from_options(**kw))

    def reset(self, *, gps_dt_s: float = 1.0, has_mag: bool = True) -> None:
        """Start again; ``gps_dt_s`` is the nominal GPS interval (``R_c = σ² Δt``),
        ``has_mag`` whether a magnetometer heading channel exists."""
        self.state = core.new_state()
        self.gain_state = np.zeros(GS_SIZE)
        self.gain_state[G_HEAD_ON] = 1.0 if (has_mag and self.params.ins.use_mag) else 0.0
        self.gain_state[G_MARGIN_TAU] = 1.0
        self.Lt = np.zeros((15, N_CH))
        self._p = self.params.ins.to_array()
        self.params_used = self.params  # what _p holds; begin() settles it for a log
        pr = self.params
        mp = np.zeros(MP_SIZE)
        mp[M_ANGLE], mp[M_NORM_TOL], mp[M_SPEED] = pr.recompute_angle_rad, pr.recompute_norm_tol, pr.recompute_speed_m_s
        mp[M_DT_GPS], mp[M_DT_MAG] = gps_dt_s, pr.ins.mag_interval_s
        mp[M_GATE_POS], mp[M_GATE_VEL] = pr.gate_pos_allowance_m, pr.gate_vel_allowance_m_s
        mp[M_GATE_HEAD], mp[M_DRIFT] = pr.gate_heading_allowance_rad, pr.gate_drift_m_s2
        mp[M_MARGIN_TAU], mp[M_MARGIN_TOL] = pr.startup_tau_s, pr.margin_tol
        mp[M_REACQ_S], mp[M_REACQ_MARGIN] = pr.reacquire_after_s, pr.reacquire_margin
        mp[M_MARGIN0], mp[M_MARGIN_SS] = pr.startup_margin, pr.stability_margin
        mp[M_RATE] = pr.recompute_rate_rad_s
        mp[M_REACQ_TAU] = pr.reacquire_tau_s
        mp[M_QF_AMP0], mp[M_QF_TAU] = pr.startup_q_amplitude, pr.startup_q_tau_s
        mp[M_DT_COURSE] = max(gps_dt_s, pr.ins.course_interval_s)
        self._mp = mp
        self.gain_seconds = 0.0
        self.cond_max = 0.0
        self.alpha_used = float("nan")

    def _update_gain(self, params: InsMpoParams) -> None:
        s, gs = self.state, self.gain_state
        nav = s[core.S_NAV : core.S_NAV + 10]
        t0 = time.perf_counter()
        head_on = gs[G_HEAD_ON] > 0
        sigma = margin_at(gs, self._mp, s[core.S_T])
        qf = q_factor_at(gs, self._mp, s[core.S_T])
        self.Lt, info = design_gain(params, nav[0], nav[2], nav[3:6], gs[G_FN_MEAN : G_FN_MEAN + 3],
                                    dt_gps=self._mp[M_DT_GPS], vel_on=gs[G_VEL_ON] > 0, head_on=head_on,
                                    margin=sigma, omega_nb_n=gs[G_WN_MEAN : G_WN_MEAN + 3].copy(),
                                    q_factor=qf, course_on=gs[G_COURSE_ON] > 0,
                                    dt_course=self._mp[M_DT_COURSE])
        gs[G_MARGIN_USED] = sigma
        gs[G_QF_USED] = qf
        gs[G_WN_USED : G_WN_USED + 3] = gs[G_WN_MEAN : G_WN_MEAN + 3]
        self.gain_seconds += time.perf_counter() - t0
        self.cond_max = max(self.cond_max, float(info.get("cond_Omega", 0.0)))
        self.alpha_used = info["alpha"]
        gs[G_FN_USED : G_FN_USED + 3] = gs[G_FN_MEAN : G_FN_MEAN + 3]
        gs[G_SPEED_USED] = float(np.linalg.norm(nav[3:6]))
        gs[G_VEL_USED] = gs[G_VEL_ON]
        gs[G_HEAD_USED] = 1.0 if head_on else 0.0
        gs[G_COURSE_USED] = gs[G_COURSE_ON]
        gs[G_VALID] = 1.0
        gs[G_NEED] = 0.0
        gs[G_N_RECOMPUTE] += 1.0

    def step(self, t: float, gyr_b, acc_b, mag_b=None, gps=None) -> np.ndarray:
        """One IMU sample; arguments and result as :meth:`InsEkf.step`."""
        if mpo_needs_gain(self.state, self.gain_state, self._mp):
            self._update_gain(self.params_used)  # the parameters the kernel runs with
        mags = np.zeros((0, 3)) if mag_b is None else np.atleast_2d(np.asarray(mag_b, float))
        rows = np.zeros((0, 7)) if gps is None else np.atleast_2d(np.asarray(gps, float))
        if rows.shape[1] != 7:
            raise ValueError(f"gps rows must be (t, lat, lon, alt, vn, ve, vd), got shape {rows.shape}")
        ins_mpo_step(self.state, self.gain_state, self.Lt, self._p, self._mp, float(t),
                     np.asarray(gyr_b, float), np.asarray(acc_b, float), np.ascontiguousarray(mags),
                     np.ascontiguousarray(rows))
        if self.state[core.S_INIT] == 0.0:
            return np.full(10, np.nan)
        return self.state[core.S_NAV : core.S_NAV + 10].copy()

    # run() is SlicedRun.run: begin, advance, end_notes (ins_core.InsRun)
    def begin(self, log, mag_cal=None):
        """Check ``log``, settle the parameters for it (:func:`prepare_run`; the nominal GPS
        interval from its screened fixes) and start from a fresh state; returns ``(notes,
        the prepared log)``."""
        core.check_log(log)
        ins, notes, log = prepare_run(self.params.ins, log, mag_cal)
        params = self.params.replace(ins=ins)
        self.params_used = params
        gps = core.stream_arrays(log)[0][5]
        gps_dt = float(np.median(np.diff(gps[:, 0]))) if len(gps) > 1 else 1.0
        saved = self.params
        self.params = params
        self.reset(gps_dt_s=gps_dt, has_mag=log.mag is not None and len(log.mag) > 0)
        self.params = saved
        return notes, log

    def advance(self, log, *, first: int = 0, progress=False) -> Estimate:
        """The kernel over the IMU samples ``first:`` of a prepared log, from the state and
        gain the previous call left (sample ``first - 1`` is the last one already run).
        ``info`` has the GPS screening counts of this log's fixes (``screened``)."""
        arrays, rejected = core.stream_arrays(log)
        t = arrays[0]
        n = len(t)
        out = core.output_arrays(n)
        t0 = time.perf_counter()
        for k0, k1 in progress_chunks(n - first, progress, desc=self.name):
            k, k1 = first + k0, first + k1
            while k < k1:
                k = ins_mpo_kernel(self.state, self.gain_state, self.Lt, self._p, self._mp,
                                   *arrays, k, k1, out["q"], out["nav"], out["bg"], out["ba"])
                if k < k1:
                    self._update_gain(self.params_used)
        runtime = time.perf_counter() - t0
        info = {
            "counts": core.counters(self.state), "screened": rejected,
            "gain_recomputations": int(self.gain_state[G_N_RECOMPUTE]),
            "gain_seconds": self.gain_seconds, "cond_Omega_max": self.cond_max,
            "alpha": self.alpha_used,
        }
        extra = core.estimate_extra({k: v[first:] for k, v in out.items()})
        return Estimate(self.name, t[first:], out["q"][first:], runtime, extra=extra, info=info)
