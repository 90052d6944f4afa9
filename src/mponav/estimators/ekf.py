"""Extended Kalman filter AHRS (the paper's baseline), multiplicative error state.

Nominal state ``q_wxyz`` and gyro bias; error state and models from
:mod:`mponav.models.ahrs`; everything that is not Kalman algebra (propagation, GPS
acceleration compensation, magnetic disturbance checks, innovations) from
:mod:`mponav.estimators.ahrs_core`, shared with the MPO.

Kalman algebra (:mod:`mponav.estimators.kalman`, shared with the INS EKF): discrete
propagation ``P ← Φ P Φᵀ + Q_d`` with ``Φ = I + F dt`` (exact, F² = 0) by blocks and ``Q_d``
the exact integral for constant ``C_nb`` over the step; Joseph-form updates; a soft χ² gate
scales R by NIS/gate when the normalised innovation is too large.  The batch kernel
(:func:`ekf_run_kernel`) runs one sample per loop iteration on work arrays allocated once
(:func:`ekf_workspace`, :func:`ekf_buffers`) and the in-place steps of ``ahrs_core``:
nothing is allocated per sample, and next to nothing reference-counted.  Streaming
(:func:`ekf_step`) is the same kernel on a one-sample log.

A saturated gyro (found by :func:`mponav.estimators.common.imu_saturation`, handed in as the
last array of :func:`ahrs_core.stream_arrays`) is still integrated at its clipped rate, but
every such sample adds ``(SAT_SIGMA_FACTOR · clip · dt)²`` to the attitude variance about its
axis (:func:`saturation_noise`), so gravity and the magnetometer take over; the specific-force
low-pass restarts after it.  Saturated accelerometer samples are left out of gravity.
"""

from __future__ import annotations

import math
import time

import numpy as np
from numba import njit

from mponav.estimators import ahrs_core as core
from mponav.estimators import kalman
from mponav.estimators.ahrs_core import AhrsParams
from mponav.estimators.base import Estimate, KalmanState, SlicedRun
from mponav.estimators.common import prepare_run, progress_chunks
from mponav.estimators.course_check import cv_accumulate

__all__ = ["EkfAhrs", "ekf_reference_run", "ekf_step"]


@njit(cache=True)
def ekf_workspace():
    """Work arrays of :func:`ekf_step`: Kalman update work, ``M`` (3, 3), ``ν`` and ``r``
    of a scalar measurement, ``r`` of a 3-vector one, ``δx`` (6)."""
    return (kalman.update_work(6, 3), np.empty((3, 3)), np.empty(1), np.empty(1), np.empty(3),
            np.empty(6))


@njit(cache=True)
def ekf_predict(P, C_nb, dt, p, M):
    """``P ← Φ P Φᵀ + Q_d`` using the block structure of Φ = [[I, −C dt], [0, I]]
    (``M`` (3, 3) work)."""
    qa = p[core.P_ARW] ** 2
    qb = p[core.P_BIAS_RW] ** 2
    for i in range(3):
        for j in range(3):
            M[i, j] = -C_nb[i, j] * dt
    kalman.cov_predict_shear_n(P, M, 3, 6)
    qab = qb * dt * dt / 2.0
    for i in range(3):
        P[i, i] += qa * dt + qb * dt**3 / 3.0
        P[3 + i, 3 + i] += qb * dt
        for j in range(3):
            v = -C_nb[i, j] * qab
            P[i, 3 + j] += v
            P[3 + j, i] += v


@njit(cache=True)
def saturation_noise(P, C_nb, rate_sat, dt):
    """A saturated gyro sample: the true rate about body axis i is at least the clip value
    ``rate_sat[i]`` (> 0 on a saturated axis) by an unknown excess.  The attitude error then
    gains the variance ``(SAT_SIGMA_FACTOR · rate_sat[i] · dt)²`` about that axis (in NED:
    ``C e_i``), so gravity and the magnetometer take over while it lasts."""
    for i in range(3):
        if rate_sat[i] > 0.0:
            v = (core.SAT_SIGMA_FACTOR * rate_sat[i] * dt) ** 2
            for a in range(3):
                for b in range(3):
                    P[a, b] += v * C_nb[a, i] * C_nb[b, i]


# The soft-gated update with isotropic variance ``r`` (kalman.kalman_update_n), the
# correction into ``dx``, ``rv`` (m,) and ``kw`` work; True when gated.  For the two sizes
# the filter uses, with literal sizes (the compiler unrolls the loops, kalman module
# docstring).  NumPy's division rule (error_model): no exception path, so that numba
# keeps no reference counts on the arrays; every divisor is checked nonzero first, and a
# gate of zero is refused by AhrsParams.
@njit(cache=True, error_model="numpy")
def _update1(P, nu, H, r, gate, heading_only, kw, rv, dx):
    """A scalar measurement.  ``heading_only`` zeroes the gain rows of the tilt errors
    (ε_n,x, ε_n,y): a heading measurement then cannot pull roll and pitch through the
    covariance's cross terms (the Joseph form keeps P right for such a sub-optimal gain)."""
    rv[0] = r
    z1 = 2 if heading_only else 0
    used, _, scale = kalman.kalman_update_n(P, nu, H, rv, gate, False, 0, z1, dx, kw, 6, 1)
    return scale > 1.0 or not used


@njit(cache=True, error_model="numpy")
def _update3(P, nu, H, r, gate, kw, rv, dx):
    """A 3-vector measurement (no zeroed gain rows)."""
    for i in range(3):
        rv[i] = r
    used, _, scale = kalman.kalman_update_n(P, nu, H, rv, gate, False, 0, 0, dx, kw, 6, 3)
    return scale > 1.0 or not used


@njit(cache=True)
def _first_course(s, P, p):
    """The first course filtered into a heading that came from the magnetometer alone
    (:func:`ahrs_core.first_course`): that heading's uncertainty is the magnetometer's σ,
    not the covariance its many samples collapsed to (their errors, iron and a vehicle
    body, do not average out), and the bias learned against it is not to be corrected by
    the course: the yaw variance becomes at least ``mag_heading_sigma_rad²`` with no
    cross terms."""
    if core.first_course(s, p):
        _widen_yaw(P, p)


@njit(cache=True)
def _widen_yaw(P, p):
    v = max(P[2, 2], p[core.P_SIG_MAG] ** 2)
    P[2, :] = 0.0
    P[:, 2] = 0.0
    P[2, 2] = v


@njit(cache=True)
def _heading_reset(s, P, p, nu, r, source=core.YAW_FROM_MAG):
    d_b = core.yaw_reset(s, nu, source)
    P[2, :] = 0.0
    P[:, 2] = 0.0
    P[2, 2] = r
    # the bias about the vertical was dropped: its uncertainty is the initial one again
    P[3:6, 3:6] += p[core.P_P0_BIAS] ** 2 * np.outer(d_b, d_b)


@njit(cache=True)
def ekf_init(s, P, p, t, gyr, acc, mags, gps, sat):
    core.core_init(s, p, t, gyr, acc, mags, gps, sat)
    P[:, :] = 0.0
    yaw_sig = p[core.P_P0_YAW] if s[core.S_YAW_OK] > 0 else math.pi
    for i in range(2):
        P[i, i] = p[core.P_P0_TILT] ** 2
    P[2, 2] = yaw_sig**2
    for i in range(3, 6):
        P[i, i] = p[core.P_P0_BIAS] ** 2


@njit(cache=True)
def ekf_step(s, P, p, t, gyr, acc, mags, gps, sat):
    """One IMU sample with the magnetometer and GPS rows that arrived since the last one.

    ``mags`` (M, 3); ``gps`` (G, 6) rows ``t, vn, ve, vd, course, speed``; ``sat`` (4,)
    this sample's saturation (:func:`ahrs_core.stream_arrays`).  The batch kernel on a
    one-sample log."""
    tk, g1, a1, s1 = np.empty(1), np.empty((1, 3)), np.empty((1, 3)), np.empty((1, 4))
    tk[0] = t
    for i in range(3):
        g1[0, i] = gyr[i]
        a1[0, i] = acc[i]
    for i in range(4):
        s1[0, i] = sat[i]
    m_hi, g_hi = np.empty(1, dtype=np.int64), np.empty(1, dtype=np.int64)
    m_hi[0] = mags.shape[0]
    g_hi[0] = gps.shape[0]
    ekf_run_kernel(s, P, p, tk, g1, a1, mags, m_hi, gps, g_hi, s1, 0, 1, np.empty((1, 4)),
                   np.empty((1, 3)), np.empty((1, 6)))


@njit(cache=True)
def ekf_buffers():
    """More work arrays of the batch kernel: ``C_nb`` and the ``C_nb`` before a correction
    (3, 3); ``H`` of a 3-vector and of a scalar measurement (3, 6), (1, 6); ``ν``, ``f_n``
    and ``f_b`` of the gravity measurement (3); the gyro saturation and ``ω`` (3); this
    sample's gyro, accelerometer (3) and saturation (4), a magnetometer row and a GPS
    velocity (3)."""
    return (np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 6)), np.empty((1, 6)), np.empty(3),
            np.empty(3), np.empty(3), np.empty(3), np.empty(3), np.empty(3), np.empty(3),
            np.empty(4), np.empty(3), np.empty(3))


@njit(cache=True)
def ekf_run_kernel(s, P, p, t, gyr, acc, mag, mag_hi, gps, gps_hi, sat, k0, k1, q_out, b_out,
                   pd_out):
    """The filter over IMU samples ``k0:k1`` (with the magnetometer rows
    ``mag_hi[k-1]:mag_hi[k]`` and GPS rows ``gps_hi[k-1]:gps_hi[k]`` at sample ``k``); the
    attitude, bias and covariance diagonal after each sample into the outputs.

    One sample is written out in the loop, on work arrays allocated once, and this
    sample's rows are copied into work vectors: every array the loop hands to a function
    then lives for the whole loop, so numba neither allocates nor reference-counts
    anything per sample (a view such as ``gyr[k]`` passed to a function would be
    reference-counted around each call)."""
    kw, M, nu1, r1, r3, dx = ekf_workspace()
    C, C_old, H3, H1, nu3, f_n, f_b, rate_sat, omega, g_k, a_k, sat_k, m_k, v_k = ekf_buffers()
    cv = s[core.S_CV : core.S_CV + core.CV_SIZE]
    for k in range(k0, k1):
        tk = t[k]
        m0 = mag_hi[k - 1] if k > 0 else 0
        g0 = gps_hi[k - 1] if k > 0 else 0
        m1, g1 = mag_hi[k], gps_hi[k]
        if s[core.S_INIT] == 0.0:
            ekf_init(s, P, p, tk, gyr[k], acc[k], mag[m0:m1], gps[g0:g1], sat[k])
        else:
            for i in range(3):
                g_k[i] = gyr[k, i]
                a_k[i] = acc[k, i]
            for i in range(4):
                sat_k[i] = sat[k, i]
            dt = core.core_propagate_into(s, tk, g_k, C)
            core.core_saturation_into(s, sat_k, rate_sat)
            # core.course_accumulate, with the view of the course test's slots made once
            for i in range(3):
                omega[i] = s[core.S_GYR + i] - s[core.S_B + i]
            cv_accumulate(cv, C, a_k, omega, dt)
            core.imu_rest_update(s, p, g_k, a_k, dt)
            ekf_predict(P, C, dt, p, M)
            if core.saturated(rate_sat):
                saturation_noise(P, C, rate_sat, dt)
            for i in range(g0, g1):
                for j in range(3):
                    v_k[j] = gps[i, 1 + j]
                core.core_gps_fix(s, gps[i, 0], v_k, C)
                if not core.course_ok(s, p, gps[i, 5]):
                    continue
                nu, r, _ = core.course_meas_into(s, p, tk, C, gps[i, 4], H1)
                if core.course_realign(s, p, nu):
                    _heading_reset(s, P, p, nu, r, core.YAW_FROM_COURSE)
                    core.state_dcm(s, C)
                    continue
                _first_course(s, P, p)
                nu1[0] = nu
                gated = _update1(P, nu1, H1, r, p[core.P_GATE_HEADING], False, kw, r1, dx)
                s[core.S_N_COURSE] += 1.0
                s[core.S_N_COURSE_GATED] += 1.0 if gated else 0.0
                core.apply_correction_into(s, p, dx, C, C_old)
            if core.core_acc_ready(s, p, a_k, sat_k[3]):
                n_block = s[core.S_ACC_N]
                r, dta = core.gravity_innovation_into(s, p, tk, C, nu3, H3, f_n, f_b)
                gated = _update3(P, nu3, H3, r, p[core.P_GATE_ACC], kw, r3, dx)
                if not gated:
                    core.sat_tilt_back(s, core.SAT_RECOVER_NONE)
                s[core.S_N_ACC] += 1.0
                s[core.S_N_ACC_GATED] += 1.0 if gated else 0.0
                core.apply_correction_into(s, p, dx, C, C_old)
                if core.at_rest(s, p, tk):
                    r = core.zero_rate_innovation_into(s, p, dta, n_block, nu3, H3)
                    _update3(P, nu3, H3, r, 1e300, kw, r3, dx)
                    s[core.S_N_ZARU] += 1.0
                    core.apply_correction_into(s, p, dx, C, C_old)
                core.end_block(s)
            if p[core.P_USE_MAG] > 0.0:
                for i in range(m0, m1):
                    for j in range(3):
                        m_k[j] = mag[i, j]
                    ok, nu, r, _ = core.mag_innovation_into(s, p, tk, C, m_k, H1)
                    if not ok:
                        continue
                    if s[core.S_YAW_OK] == 0.0:
                        _heading_reset(s, P, p, nu, r)
                        core.state_dcm(s, C)
                        continue
                    nu1[0] = nu
                    gated = _update1(P, nu1, H1, r, p[core.P_GATE_HEADING],
                                     p[core.P_MAG_HEADING_ONLY] > 0.0, kw, r1, dx)
                    s[core.S_N_MAG] += 1.0
                    s[core.S_N_MAG_GATED] += 1.0 if gated else 0.0
                    core.apply_correction_into(s, p, dx, C, C_old)
        for i in range(4):
            q_out[k, i] = s[core.S_Q + i]
        for i in range(3):
            b_out[k, i] = s[core.S_B + i]
        for i in range(6):
            pd_out[k, i] = P[i, i]


class EkfAhrs(SlicedRun, KalmanState):
    """EKF AHRS.  Streaming: ``reset()`` then ``step(...)`` per IMU sample; batch: ``run(log)``."""

    name = "ekf"

    def __init__(self, params: AhrsParams | None = None):
        self.params = params if params is not None else AhrsParams()
        self.reset()

    @classmethod
    def from_options(cls, **kw) -> EkfAhrs:
        return cls(AhrsParams().replace(**kw))

    def reset(self) -> None:
        self.state = core.new_state()
        self.P = np.zeros((6, 6))
        self._p = self.params.to_array()
        self.params_used = self.params  # what _p holds; begin() settles it for a log

    def step(self, t: float, gyr_b, acc_b, mag_b=None, gps=None) -> np.ndarray:
        """One IMU sample (rad/s, m/s²); ``mag_b`` (3,) or (M, 3) samples that arrived since
        the previous IMU sample; ``gps`` rows ``(t, vn, ve, vd)`` likewise.  Returns ``q_wxyz``."""
        mags = np.zeros((0, 3)) if mag_b is None else np.atleast_2d(np.asarray(mag_b, float))
        gyr_b, acc_b = np.asarray(gyr_b, float), np.asarray(acc_b, float)
        ekf_step(self.state, self.P, self._p, float(t), gyr_b, acc_b, np.ascontiguousarray(mags),
                 _gps_rows(gps), _step_saturation(self.params_used, gyr_b, acc_b))
        return self.state[core.S_Q : core.S_Q + 4].copy()

    # run() is SlicedRun.run: begin, advance, end_notes
    def begin(self, log, mag_cal=None):
        """Settle the parameters for ``log`` (:func:`prepare_run`) and start from a fresh
        state; returns ``(notes, the prepared log)``."""
        params, notes, log = prepare_run(self.params, log, mag_cal)
        self.params_used = params
        self._p = params.to_array()
        self.state, self.P = core.new_state(), np.zeros((6, 6))
        return notes, log

    def advance(self, log, *, first: int = 0, progress=False) -> Estimate:
        """The kernel over the IMU samples ``first:`` of a prepared log, from the state the
        previous call left (sample ``first - 1`` is the last one already run: its
        measurement indices say where the new ones start)."""
        arrays = core.stream_arrays(log)
        t = arrays[0]
        n = len(t)
        q_out, b_out, pd_out = np.empty((n, 4)), np.empty((n, 3)), np.empty((n, 6))
        s, P, p = self.state, self.P, self._p
        t0 = time.perf_counter()
        for k0, k1 in progress_chunks(n - first, progress, desc="ekf"):
            ekf_run_kernel(s, P, p, *arrays, first + k0, first + k1, q_out, b_out, pd_out)
        runtime = time.perf_counter() - t0
        return Estimate(
            "ekf", t[first:], q_out[first:], runtime,
            extra={"gyro_bias_b": b_out[first:], "P_diag": pd_out[first:]},
            info={"counts": core.counters(s)},
        )

    def end_notes(self, log) -> list[str]:
        """What the whole run says at its end (``log``: its GPS and duration)."""
        cn = core.course_note(self.state, self._p, log)
        return [cn] if cn else []


def _step_saturation(params, gyr_b, acc_b) -> np.ndarray:
    """A streamed sample's saturation row: only from a given ``gyro_range_rad_s`` /
    ``acc_range_m_s2`` (finding it from the data needs the whole log)."""
    from mponav.estimators.common import saturation_mask

    row = np.zeros(4)
    g, a = params.gyro_range_rad_s, params.acc_range_m_s2
    if g > 0:
        m, _ = saturation_mask(gyr_b.reshape(1, 3), g)
        row[0:3] = np.where(m[0], np.abs(gyr_b), 0.0)
    if a > 0:
        row[3] = float(saturation_mask(acc_b.reshape(1, 3), a)[0].any())
    return row


def _gps_rows(gps) -> np.ndarray:
    """Streaming GPS input ``(t, vn, ve, vd)`` rows → kernel rows with course and speed."""
    if gps is None:
        return np.zeros((0, 6))
    g = np.atleast_2d(np.asarray(gps, dtype=float))
    if g.shape[1] != 4:
        raise ValueError(f"gps rows must be (t, vn, ve, vd), got shape {g.shape}")
    return np.ascontiguousarray(
        np.column_stack([g, np.arctan2(g[:, 2], g[:, 1]), np.hypot(g[:, 1], g[:, 2])])
    )


# ---- plain NumPy reference ---------------------------------------------------------------
def ekf_reference_run(log, params: AhrsParams | None = None) -> np.ndarray:
    """The same filter written with dense NumPy algebra (``Φ P Φᵀ + Q_d`` with explicit
    matrices, ``K = P Hᵀ S⁻¹`` by ``numpy.linalg.solve``), independent of
    :mod:`mponav.estimators.kalman`, and the shared core's steps as plain Python
    (``.py_func``; the model functions they call are still the compiled ones: the run with no
    compiled code at all is ``tests/_nojit_kernels.py``).  Slow; the tests compare the
    compiled kernel against it."""
    from mponav.estimators.common import imu_saturation, saturation_array
    from mponav.models import ahrs as m

    params = params or AhrsParams()
    p = params.to_array()
    sat = saturation_array(log, imu_saturation(log, params))
    t, gyr, acc, mag, mag_hi, gps, gps_hi, sat = core.stream_arrays(log, sat)
    s = core.new_state()
    P = np.zeros((6, 6))
    out = np.empty((len(t), 4))
    qa, qb = p[core.P_ARW] ** 2, p[core.P_BIAS_RW] ** 2

    def update(nu, H, r, gate, heading_only=False):
        S = H @ P @ H.T + r * np.eye(len(nu))
        nis = float(nu @ np.linalg.solve(S, nu))
        scale = 1.0 if nis <= gate else nis / gate
        S = H @ P @ H.T + r * scale * np.eye(len(nu))
        K = np.linalg.solve(S, H @ P).T
        if heading_only:
            K[0:2] = 0.0
        IKH = np.eye(6) - K @ H
        P2 = IKH @ P @ IKH.T + r * scale * K @ K.T
        P[:] = 0.5 * (P2 + P2.T)
        C_old = m.dcm_from_quat.py_func(s[0:4])
        q, b = m.inject_error.py_func(s[0:4].copy(), s[4:7].copy(), K @ nu)
        s[0:4], s[4:7] = q, np.clip(b, -p[core.P_BIAS_MAX], p[core.P_BIAS_MAX])
        C_new = m.dcm_from_quat.py_func(q)
        core.rotate_lowpass.py_func(s, C_old, C_new)
        return C_new, scale > 1.0

    for k in range(len(t)):
        mags = mag[(mag_hi[k - 1] if k else 0) : mag_hi[k]]
        rows = gps[(gps_hi[k - 1] if k else 0) : gps_hi[k]]
        if s[core.S_INIT] == 0.0:
            ekf_init.py_func(s, P, p, t[k], gyr[k], acc[k], mags, rows, sat[k])
            out[k] = s[0:4]
            continue
        dt, C = core.core_propagate.py_func(s, t[k], gyr[k])
        rate_sat, _ = core.core_saturation.py_func(s, sat[k])
        core.course_accumulate.py_func(s, p, C, acc[k], dt)
        Phi = np.eye(6)
        Phi[0:3, 3:6] = -C * dt
        Qd = np.zeros((6, 6))
        Qd[0:3, 0:3] = (qa * dt + qb * dt**3 / 3) * np.eye(3)
        Qd[0:3, 3:6] = -C * qb * dt**2 / 2
        Qd[3:6, 0:3] = Qd[0:3, 3:6].T
        Qd[3:6, 3:6] = qb * dt * np.eye(3)
        P[:] = Phi @ P @ Phi.T + Qd
        P[:] = 0.5 * (P + P.T)
        if (rate_sat > 0).any():  # a saturated gyro: the unknown excess rate, about its axes
            P[0:3, 0:3] += C @ np.diag((core.SAT_SIGMA_FACTOR * rate_sat * dt) ** 2) @ C.T
        for row in rows:
            core.core_gps_fix.py_func(s, row[0], row[1:4], C)
            if core.course_ok.py_func(s, p, row[5]):
                nu, H, r, _ = core.course_meas.py_func(s, p, t[k], C, row[4])
                if core.course_realign.py_func(s, p, nu):
                    _heading_reset.py_func(s, P, p, nu, r, core.YAW_FROM_COURSE)
                    C = m.dcm_from_quat.py_func(s[0:4])
                    continue
                if core.first_course.py_func(s, p):
                    _widen_yaw.py_func(P, p)
                C, _ = update(np.array([nu]), H, r, p[core.P_GATE_HEADING])
        if core.core_acc_ready.py_func(s, p, acc[k], sat[k, 3]):
            n_block = s[core.S_ACC_N]
            nu, H, r, dta, _ = core.gravity_innovation.py_func(s, p, t[k], C)
            C, gated = update(nu, H, r, p[core.P_GATE_ACC])
            if not gated:
                core.sat_tilt_back.py_func(s, core.SAT_RECOVER_NONE)
            if core.at_rest.py_func(s, p, t[k]):
                nu, H, r = core.zero_rate_innovation.py_func(s, p, dta, n_block)
                C, _ = update(nu, H, r, 1e300)
            core.end_block.py_func(s)
        if p[core.P_USE_MAG] > 0.0:
            for mb in mags:
                ok, nu, H, r, _ = core.mag_innovation.py_func(s, p, t[k], C, mb)
                if not ok:
                    continue
                if s[core.S_YAW_OK] == 0.0:
                    _heading_reset.py_func(s, P, p, nu, r)
                    C = m.dcm_from_quat.py_func(s[0:4])
                    continue
                C, _ = update(np.array([nu]), H, r, p[core.P_GATE_HEADING], p[core.P_MAG_HEADING_ONLY] > 0.0)
        out[k] = s[0:4]
    return out
