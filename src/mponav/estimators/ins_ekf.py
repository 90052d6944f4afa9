"""Loosely coupled INS/GPS extended Kalman filter (``ins-ekf``), 15-state error state.

Process and measurement models from :mod:`mponav.models.ins`, mechanisation from
:mod:`mponav.models.strapdown`, everything else shared with the MPO in
:mod:`mponav.estimators.ins_core`.

Kalman algebra: at every IMU sample ``P ← Φ P Φᵀ + Q dt`` with ``Φ = I + F dt`` (F from
the current estimate and the step's specific force; over the 66 entries F can have,
:func:`mponav.models.ins_fast.cov_predict_pattern`, the sums of the dense
:func:`mponav.estimators.kalman.cov_predict_n`); Joseph-form updates
(:func:`mponav.estimators.kalman.kalman_update`, shared with the AHRS EKF) with a hard χ²
gate (a measurement whose normalised innovation squared exceeds the gate is not used, and
counted). While the
heading is still unknown (no magnetometer, the course not yet found to be a heading) the
yaw row of every gain is zeroed, so that GPS velocity does not drag an arbitrary yaw
through a linearisation that does not hold; and while the vehicle moves meanwhile (GPS
speed ≥ ``FREEZE_MOVING_M_S``) the tilt and bias rows too, since the residual then comes
from the acceleration turned by the unknown heading. When the yaw is then set from the
course, position, velocity and the tilt variance start again from that fix.
The GPS course heading (``course_aid``, :mod:`mponav.estimators.ins_core`) is a scalar
update after the velocity of each fix while moving and while the course test
(``course_check``) finds the vehicle moving along its body x axis.

``Estimate.extra``: ``lat``, ``lon`` (rad), ``alt`` (m), ``v_n`` (m/s), ``gyro_bias_b``,
``acc_bias_b``, ``P_diag`` (N, 15) per IMU sample; ``gps_t``, ``gps_nis`` (G, 2: position,
velocity; NaN when not used), ``gps_P`` (G, 15, 15, after the updates) per accepted-for-
screening GPS fix, ``gps_k`` (IMU sample index of each fix).  ``info``: ``notes``,
``counts`` (updates, and the course test's ``course_heading_s`` etc.), ``rejected``
({reason: count}).
"""

from __future__ import annotations

import math
import time

import numpy as np
from numba import njit

from mponav.estimators import ins_core as core
from mponav.estimators import kalman
from mponav.estimators.base import Estimate, KalmanState
from mponav.estimators.common import prepare_run, progress_chunks
from mponav.estimators.course_check import cv_accumulate
from mponav.estimators.ins_core import InsParams
from mponav.models import ins as model
from mponav.models import ins_fast as fast
from mponav.models.ins_fast import dcm_into

#: while the yaw is unknown (no magnetometer, the course not yet found to be a heading) and
#: the GPS horizontal speed is at least this (m/s), the GPS updates correct position and
#: velocity only: with the heading off by up to 180° the velocity residual comes from the
#: rotated acceleration, and taken as tilt and bias evidence it tilted the simulated car
#: by 20° before its first course (then 2.5 km off after a 30 s outage).  At rest the
#: acceleration is nil and the updates level the filter as before.
FREEZE_MOVING_M_S = 0.2

__all__ = ["InsEkf", "ins_ekf_step"]


@njit(cache=True)
def ins_workspace():
    """Work arrays of :func:`ins_ekf_step`: Kalman update work, propagation work (15, 15),
    ``ν`` and ``r`` of a scalar measurement, ``δx`` (15)."""
    return (kalman.update_work(15, 3), np.empty((15, 15)), np.empty(1), np.empty(1),
            np.empty(15))


@njit(cache=True)
def predict_workspace():
    """Work arrays of :func:`predict_into`: ``F`` (15, 15, zeros off its pattern) and
    ``C_nb`` (3, 3)."""
    return np.zeros((15, 15)), np.empty((3, 3))


@njit(cache=True)
def ekf_predict(s, P, p, dt, W):
    """``P ← Φ P Φᵀ + Q dt`` (``W`` (15, 15) work)."""
    F, C = predict_workspace()
    dcm_into(C, s[core.S_NAV + 6 : core.S_NAV + 10])
    predict_into(s, P, p, dt, W, F, C)


@njit(cache=True, error_model="numpy")
def predict_into(s, P, p, dt, W, F, C):
    """:func:`ekf_predict` with the work of :func:`predict_workspace`; ``C`` must hold
    ``C_nb`` of the current attitude (:func:`mponav.estimators.ins_core.propagate_nav`
    leaves it there).  ``Φ P Φᵀ`` visits only the entries ``F`` can have
    (:func:`mponav.models.ins_fast.cov_predict_pattern`)."""
    v = (s[core.S_NAV + 3], s[core.S_NAV + 4], s[core.S_NAV + 5])
    f_n = (s[core.S_FN], s[core.S_FN + 1], s[core.S_FN + 2])
    fast.error_jacobian_into(F, s[core.S_NAV], s[core.S_NAV + 2], v, C, f_n, p[core.P_TAU_G],
                             p[core.P_TAU_A])
    fast.cov_predict_pattern(P, F, dt, W)
    q_rate = 0.0
    for i in range(3):
        w = s[core.S_GYR + i] - s[core.S_BG + i]
        q_rate += w * w
    q_rate *= p[core.P_RATE_ERR]
    q_v, q_a = p[core.P_VRW] ** 2 * dt, (p[core.P_ARW] ** 2 + q_rate) * dt
    q_bg, q_ba = p[core.P_BG_RW] ** 2 * dt, p[core.P_BA_RW] ** 2 * dt
    for i in range(3):
        P[3 + i, 3 + i] += q_v
        P[6 + i, 6 + i] += q_a
        P[9 + i, 9 + i] += q_bg
        P[12 + i, 12 + i] += q_ba


@njit(cache=True)
def _correct(s, P, nu, H, r, gate, freeze, kw, dx):
    """Hard-gated update (:func:`kalman.kalman_update`) injected into the nominal state
    (``kw``, ``dx`` work).  Returns ``(accepted, nis)``; a rejected measurement leaves state
    and P untouched.  ``freeze``: 0 every state corrected, 1 not the yaw (unknown), 2 none
    of the attitude and biases (the yaw unknown while moving: see :data:`FREEZE_MOVING_M_S`)."""
    z0, z1 = (8, 9) if freeze == 1 else ((6, 15) if freeze == 2 else (0, 0))
    ok, nis, _ = kalman.kalman_update(P, nu, H, r, gate, True, z0, z1, dx, kw)
    if ok:
        model.inject_nav_error(s[core.S_NAV : core.S_NAV + 10], s[core.S_BG : core.S_BG + 3],
                               s[core.S_BA : core.S_BA + 3], dx)
    return ok, nis


@njit(cache=True)
def ekf_init(s, P, p, t):
    sig_yaw, sig_v = core.align_init(s, p, t)
    P[:, :] = 0.0
    P[0, 0] = P[1, 1] = p[core.P_SIG_POS_H] ** 2
    P[2, 2] = p[core.P_SIG_POS_V] ** 2
    for i in range(3):
        P[3 + i, 3 + i] = sig_v**2
        P[9 + i, 9 + i] = p[core.P_P0_BG] ** 2
        P[12 + i, 12 + i] = p[core.P_P0_BA] ** 2
    P[6, 6] = P[7, 7] = p[core.P_P0_TILT] ** 2
    P[8, 8] = sig_yaw**2


@njit(cache=True)
def _reinit_pos_vel(P, p, vel_ok):
    for i in range(6):
        P[i, :] = 0.0
        P[:, i] = 0.0
    P[0, 0] = P[1, 1] = p[core.P_SIG_POS_H] ** 2
    P[2, 2] = p[core.P_SIG_POS_V] ** 2
    sv = p[core.P_SIG_VEL] if vel_ok else p[core.P_P0_VEL]
    for i in range(3, 6):
        P[i, i] = sv * sv


@njit(cache=True)
def _reset_yaw_cov(P, p, v_g):
    """After a yaw reset to the GPS course: the heading error is the course's (sideslip
    plus the GPS velocity noise across the track), uncorrelated."""
    P[8, :] = 0.0
    P[:, 8] = 0.0
    P[8, 8] = p[core.P_SIG_COURSE] ** 2 + p[core.P_SIG_VEL] ** 2 / (v_g[0] ** 2 + v_g[1] ** 2)


@njit(cache=True)
def ekf_gps(s, P, p, t, row, nis_row, lag, kw, nu1, r1, dx):
    core.course_test(s, p, row)  # before any use of this fix's course as a heading
    v_g = row[4:7]
    vel_ok = np.isfinite(v_g[0]) and np.isfinite(v_g[1]) and np.isfinite(v_g[2])
    freeze = 0
    if s[core.S_YAW_OK] == 0.0:
        # an unknown yaw turns the mechanised acceleration by an arbitrary angle: while the
        # vehicle moves, the GPS residual that makes is not tilt or bias evidence
        moving = vel_ok and math.hypot(v_g[0], v_g[1]) >= FREEZE_MOVING_M_S
        freeze = 2 if moving else 1
    reset = vel_ok and core.course_yaw_reset(s, p, v_g)
    if reset:
        _reset_yaw_cov(P, p, v_g)
        if freeze == 2:
            # position and velocity were integrated with the wrong heading: start them
            # again from this fix, so their error is not taken for tilt once the yaw is free
            _reinit_pos_vel(P, p, core.reset_to_fix(s, p, row, t, False))
            # and the tilt may have taken some of it before the vehicle was fast enough
            # for the freeze: its variance back to the initial one, uncorrelated
            for i in (6, 7):
                P[i, :] = 0.0
                P[:, i] = 0.0
                P[i, i] = p[core.P_P0_TILT] ** 2
            return
        freeze = 0
    lever = p[core.P_LEVER : core.P_LEVER + 3]
    nu, H = model.gps_position_innovation(s[core.S_NAV : core.S_NAV + 10], row[1], row[2], row[3],
                                          lever, lag)
    ok, nis = _correct(s, P, nu, H, core.pos_noise(p), p[core.P_GATE_POS], freeze, kw, dx)
    nis_row[0] = nis
    if ok:
        s[core.S_N_POS] += 1.0
        s[core.S_N_REJ_RUN] = 0.0
        s[core.S_T_POS] = row[0]
    else:
        s[core.S_N_POS_GATED] += 1.0
        s[core.S_N_REJ_RUN] += 1.0
        if s[core.S_N_REJ_RUN] >= p[core.P_GATE_RESET]:
            _reinit_pos_vel(P, p, core.reset_to_fix(s, p, row, t))
            return
    if vel_ok:
        nu, H = model.gps_velocity_innovation(s[core.S_NAV : core.S_NAV + 10], v_g,
                                              core.omega_corrected(s), lever)
        ok, nis = _correct(s, P, nu, H, core.vel_noise(p), p[core.P_GATE_VEL], freeze, kw, dx)
        nis_row[1] = nis
        if ok:
            s[core.S_N_VEL] += 1.0
        else:
            s[core.S_N_VEL_GATED] += 1.0
        if not reset:
            ok, nu_c, H, r = core.course_measurement(s, p, row[0], v_g)
            if ok and core.course_realign(s, p, row[0], nu_c):
                _reset_yaw_cov(P, p, v_g)
            elif ok:
                nu1[0], r1[0] = nu_c, r
                acc, _ = _correct(s, P, nu1, H, r1, p[core.P_GATE_HEADING], 0, kw, dx)
                if core.course_done(s, p, row[0], acc, nu_c):
                    _reset_yaw_cov(P, p, v_g)


@njit(cache=True)
def ins_ekf_step(s, P, p, t, gyr, acc, mags, gps, nis_out, P_out):
    """One IMU sample with the magnetometer samples and screened GPS rows
    ``(t, lat, lon, alt, vn, ve, vd)`` that arrived since the previous one.  ``nis_out``
    (len(gps), 2) and ``P_out`` (len(gps), 15, 15) receive each fix's NIS and covariance.
    :func:`ins_ekf_kernel` on this one sample."""
    G = gps.shape[0]
    g1, a1 = np.empty((1, 3)), np.empty((1, 3))
    g1[0, :] = gyr
    a1[0, :] = acc
    ins_ekf_kernel(s, P, p, np.full(1, t), g1, a1, mags, np.full(1, mags.shape[0]), gps,
                   np.full(1, G), 0, 1, np.empty((1, 4)), np.empty((1, 10)), np.empty((1, 3)),
                   np.empty((1, 3)), np.empty((1, 15)), nis_out, P_out, np.empty(G, np.int64))


@njit(cache=True)
def _align_step(s, P, p, t, gyr, acc, mag, m0, m1, gps, g0, g1):
    """Before the alignment is done: accumulate it, and start the filter when it is."""
    if core.align_accumulate(s, p, t, gyr, acc, mag[m0:m1], gps[g0:g1]):
        ekf_init(s, P, p, t)


@njit(cache=True)
def _heading_update(s, P, p, mag_b, kw, nu1, r1, dx):
    """The magnetic heading update of an accepted magnetometer sample (:func:`core.mag_ok`)."""
    nu, H, _ = model.heading_innovation(s[core.S_NAV : core.S_NAV + 10], mag_b, p[core.P_DECL])
    nu1[0], r1[0] = nu, p[core.P_SIG_MAG] ** 2
    ok, _ = _correct(s, P, nu1, H, r1, p[core.P_GATE_HEADING], 0, kw, dx)
    if ok:
        s[core.S_N_MAG] += 1.0
    else:
        s[core.S_N_MAG_GATED] += 1.0


@njit(cache=True)
def ins_ekf_kernel(s, P, p, t, gyr, acc, mag, mag_hi, gps, gps_hi, k0, k1,
                   q_out, nav_out, bg_out, ba_out, pd_out, nis_out, gP_out, gk_out):
    """IMU samples ``k0:k1`` (the order of :mod:`mponav.estimators.ins_core`), each with the
    magnetometer rows up to ``mag_hi[k]`` and the GPS rows up to ``gps_hi[k]`` not yet used.

    The per-sample path (strapdown, covariance propagation, magnetometer checks) allocates
    nothing and makes no array views: it passes arrays made once here (the work arrays,
    ``cv``) to functions that cannot raise (:func:`~mponav.estimators.ins_core.propagate_nav`,
    :func:`predict_into`), and IMU and magnetometer rows as tuples.  A view, or an array
    handed to a function that can raise, costs numba an atomic reference count per sample,
    which cost more than the arithmetic.  The rare parts (alignment, GPS fix, heading
    update) are ordinary calls."""
    kw, W, nu1, r1, dx = ins_workspace()
    F, C = predict_workspace()
    cv = s[core.S_CV : core.S_CV + core.CV_SIZE]  # the course test's part of s
    for k in range(k0, k1):
        m_lo = mag_hi[k - 1] if k > 0 else 0
        m_hi = mag_hi[k]
        g_lo = gps_hi[k - 1] if k > 0 else 0
        g_hi = gps_hi[k]
        tk = t[k]
        if s[core.S_INIT] == 0.0:
            _align_step(s, P, p, tk, gyr[k], acc[k], mag, m_lo, m_hi, gps, g_lo, g_hi)
        else:
            # 1. strapdown (as core.propagate, with the work arrays) and covariance
            dt, w, f = core.propagate_nav(s, tk, (gyr[k, 0], gyr[k, 1], gyr[k, 2]),
                                          (acc[k, 0], acc[k, 1], acc[k, 2]), C)
            cv_accumulate(cv, C, f, w, dt)
            predict_into(s, P, p, dt, W, F, C)
            # 2. the GPS fixes of the interval, 3. its magnetometer samples
            for i in range(g_lo, g_hi):
                ekf_gps(s, P, p, tk, gps[i], nis_out[i], tk - gps[i, 0], kw, nu1, r1, dx)
                gP_out[i] = P
            if p[core.P_USE_MAG] > 0.0 and s[core.S_YAW_OK] > 0.0:
                for i in range(m_lo, m_hi):
                    if core.mag_ok(s, p, tk, (mag[i, 0], mag[i, 1], mag[i, 2])):
                        _heading_update(s, P, p, mag[i], kw, nu1, r1, dx)
        for g in range(g_lo, g_hi):
            gk_out[g] = k
        if s[core.S_INIT] > 0.0:
            for i in range(10):
                nav_out[k, i] = s[core.S_NAV + i]
            for i in range(4):
                q_out[k, i] = s[core.S_NAV + 6 + i]
            for i in range(3):
                bg_out[k, i] = s[core.S_BG + i]
                ba_out[k, i] = s[core.S_BA + i]
            for i in range(15):
                pd_out[k, i] = P[i, i]


class InsEkf(core.InsRun, KalmanState):
    """INS/GPS EKF.  Streaming: ``reset()`` then ``step(...)`` per IMU sample; batch:
    ``run(log)`` (the same kernel)."""

    name = "ins-ekf"

    def __init__(self, params: InsParams | None = None):
        self.params = params if params is not None else InsParams()
        self.reset()

    @classmethod
    def from_options(cls, **kw) -> InsEkf:
        return cls(InsParams.from_options(**kw))

    def reset(self) -> None:
        self.state = core.new_state()
        self.P = np.zeros((15, 15))
        self._p = self.params.to_array()

    def step(self, t: float, gyr_b, acc_b, mag_b=None, gps=None) -> np.ndarray:
        """One IMU sample (rad/s, m/s²); ``mag_b`` (3,) or (M, 3) magnetometer samples since
        the previous IMU sample; ``gps`` rows ``(t, lat, lon, alt, vn, ve, vd)`` (rad, m,
        m/s) likewise, already screened (time order, finite position).  Returns ``nav``
        (lat, lon, alt, v_n, q_wxyz), NaN before the alignment is done."""
        mags = np.zeros((0, 3)) if mag_b is None else np.atleast_2d(np.asarray(mag_b, float))
        rows = np.zeros((0, 7)) if gps is None else np.atleast_2d(np.asarray(gps, float))
        if rows.shape[1] != 7:
            raise ValueError(f"gps rows must be (t, lat, lon, alt, vn, ve, vd), got shape {rows.shape}")
        n = rows.shape[0]
        ins_ekf_step(self.state, self.P, self._p, float(t), np.asarray(gyr_b, float),
                     np.asarray(acc_b, float), np.ascontiguousarray(mags), np.ascontiguousarray(rows),
                     np.full((n, 2), np.nan), np.zeros((n, 15, 15)))
        if self.state[core.S_INIT] == 0.0:
            return np.full(10, np.nan)
        return self.state[core.S_NAV : core.S_NAV + 10].copy()

    # run() is SlicedRun.run: begin, advance, end_notes (ins_core.InsRun)
    def begin(self, log, mag_cal=None):
        """Check ``log``, settle the parameters for it (:func:`prepare_run`) and start from a
        fresh state; returns ``(notes, the prepared log)``."""
        core.check_log(log)
        params, notes, log = prepare_run(self.params, log, mag_cal)
        self.params_used = params
        self._p = params.to_array()
        self.state, self.P = core.new_state(), np.zeros((15, 15))
        return notes, log

    def advance(self, log, *, first: int = 0, progress=False) -> Estimate:
        """The kernel over the IMU samples ``first:`` of a prepared log, from the state the
        previous call left (sample ``first - 1`` is the last one already run).  ``info``
        has the GPS screening counts of this log's fixes (``screened``)."""
        arrays, rejected = core.stream_arrays(log)
        t, gps = arrays[0], arrays[5]
        n, G = len(t), len(gps)
        out = core.output_arrays(n)
        pd = np.full((n, 15), np.nan)
        nis = np.full((G, 2), np.nan)
        gP = np.full((G, 15, 15), np.nan)
        gk = np.full(G, -1, dtype=np.int64)
        s, P, p = self.state, self.P, self._p
        t0 = time.perf_counter()
        for k0, k1 in progress_chunks(n - first, progress, desc=self.name):
            ins_ekf_kernel(s, P, p, *arrays, first + k0, first + k1, out["q"], out["nav"],
                           out["bg"], out["ba"], pd, nis, gP, gk)
        runtime = time.perf_counter() - t0
        extra = core.estimate_extra({k: v[first:] for k, v in out.items()})
        extra.update(P_diag=pd[first:], gps_t=gps[:, 0].copy(), gps_nis=nis, gps_P=gP,
                     gps_k=np.where(gk >= 0, gk - first, gk))
        return Estimate(self.name, t[first:], out["q"][first:], runtime, extra=extra,
                        info={"counts": core.counters(s), "screened": rejected})
