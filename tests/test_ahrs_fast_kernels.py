"""The allocation-free AHRS kernels (``*_into``, ``*_t``, :mod:`mponav.models.small`) against
plain NumPy transcriptions of the formulas they replaced, and the EKF batch kernel's
promise: nothing allocated per sample."""

import json
import math
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from mponav import rotation as rot
from mponav.estimators import ahrs_core as core
from mponav.estimators.ahrs_core import AhrsParams
from mponav.models import ahrs as m
from mponav.models import small

RNG = np.random.default_rng(11)


def _attitudes(n):
    e = np.column_stack([RNG.uniform(-np.pi, np.pi, n), RNG.uniform(-1.4, 1.4, n),
                         RNG.uniform(-np.pi, np.pi, n)])
    return rot.q_wxyz_from_euler(e)


def _skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def test_small_helpers_match_numpy():
    for _ in range(50):
        C, v, w = RNG.normal(size=(3, 3)), RNG.normal(size=3), RNG.normal(size=3)
        np.testing.assert_allclose(small.mat3_vec(C, *v), C @ v, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(small.mat3t_vec(C, *v), C.T @ v, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(small.cross3(*v, *w), np.cross(v, w), rtol=1e-14, atol=1e-14)
        assert small.norm3(*v) == pytest.approx(np.linalg.norm(v), rel=1e-15)


def test_quaternion_tuples_equal_the_array_forms_bitwise():
    for q in _attitudes(30):
        r = RNG.normal(size=3) * 0.3
        w = RNG.normal(size=3)
        p = _attitudes(1)[0]
        assert m.quat_mul_t(*p, *q) == tuple(m.quat_mul(p, q))
        assert m.quat_from_rotvec_t(*r) == tuple(m.quat_from_rotvec(*r))
        assert m.quat_from_rotvec_t(*(r * 1e-6)) == tuple(m.quat_from_rotvec(*(r * 1e-6)))
        C = np.empty((3, 3))
        m.dcm_from_quat_into(C, *q)
        np.testing.assert_array_equal(C, m.dcm_from_quat(q))
        np.testing.assert_allclose(C, rot.C_nb_from_q_wxyz(q), atol=1e-14)
        assert m.x_axis_heading_t(*q) == math.atan2(C[1, 0], C[0, 0])
        np.testing.assert_allclose(m.propagate_attitude(q, w, 0.01),
                                   rot.q_canonical(rot.q_multiply(q, rot.q_from_rotvec(w * 0.01))),
                                   atol=1e-15)
        qn, bn = m.inject_error(q, np.zeros(3), np.r_[r, w])
        np.testing.assert_allclose(qn, rot.q_canonical(rot.q_multiply(rot.q_from_rotvec(r), q)),
                                   atol=1e-15)
        np.testing.assert_array_equal(bn, w)


@pytest.mark.parametrize("tilt_only", [False, True])
def test_gravity_measurement_into_matches_the_dense_form(tilt_only):
    for q in _attitudes(20):
        C = rot.C_nb_from_q_wxyz(q)
        f_n = RNG.normal(size=3) + [0.0, 0.0, -9.8]
        f_b, H = np.empty(3), np.full((3, 6), np.nan)
        m.gravity_measurement_into(C, f_n, tilt_only, f_b, H)
        H_ref = np.zeros((3, 6))
        H_ref[:, 0:3] = C.T @ _skew(f_n)
        if tilt_only:
            H_ref[:, 2] = 0.0
        np.testing.assert_allclose(f_b, C.T @ f_n, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(H, H_ref, rtol=1e-14, atol=1e-14)


@pytest.mark.parametrize("heading_only", [False, True])
def test_heading_rows_match_the_dense_form(heading_only):
    for q in _attitudes(20):
        C = rot.C_nb_from_q_wxyz(q)
        m_b = RNG.normal(size=3) * 30.0
        H = np.full((1, 6), np.nan)
        nu, mx, my, mz = m.mag_heading_innovation_into(C, m_b, 0.1, heading_only, H)
        m_n = C @ m_b
        np.testing.assert_allclose([mx, my, mz], m_n, rtol=1e-13, atol=1e-13)
        assert nu == pytest.approx(m.wrap(0.1 - math.atan2(m_n[1], m_n[0])), abs=1e-13)
        h2 = m_n[0] ** 2 + m_n[1] ** 2
        ref = np.zeros(6)
        ref[2] = 1.0
        if not heading_only:
            ref[0:2] = -m_n[2] * m_n[0:2] / h2
        np.testing.assert_allclose(H[0], ref, rtol=1e-12, atol=1e-13)


def _vehicle_acceleration_reference(s, p, t, C, omega):
    """The formula as it was written before the in-place form (NumPy, allocating)."""
    a_n = np.zeros(3)
    mode = p[core.P_ACC_COMP]
    if mode == 3.0:
        mode = 1.0 if s[core.S_CV + core.CV_VALID] > 0.0 else 2.0
    if mode == 0.0 or t - s[core.S_T_FIX] > p[core.P_GPS_TIMEOUT] or not np.isfinite(s[core.S_VN_FIX]):
        return a_n
    have_prev = s[core.S_T_FIX] - s[core.S_T_FIX_PREV] < p[core.P_GPS_TIMEOUT]
    dtf = s[core.S_T_FIX] - s[core.S_T_FIX_PREV]
    vn = s[core.S_VN_FIX : core.S_VN_FIX + 3]
    vp = s[core.S_VN_PREV : core.S_VN_PREV + 3]
    if mode == 2.0:
        return (vn - vp) / dtf if have_prev and dtf > 0 else a_n
    v_b = s[core.S_VB_FIX : core.S_VB_FIX + 3]
    a_n = C @ np.cross(omega, v_b)
    speed = np.linalg.norm(v_b)
    if have_prev and dtf > 0 and speed > 0.5:
        a_n = a_n + (speed - np.linalg.norm(vp)) / dtf * (C @ v_b) / speed
    return a_n


@pytest.mark.parametrize("mode", [0.0, 1.0, 2.0, 3.0])
def test_vehicle_acceleration_covers_every_branch(mode):
    p = AhrsParams().to_array()
    p[core.P_ACC_COMP] = mode
    C = rot.C_nb_from_q_wxyz(_attitudes(1)[0])
    omega = RNG.normal(size=3) * 0.2
    for valid in (0.0, 1.0):
        for t_fix, t_prev in ((9.5, 8.5), (9.5, 9.5), (9.5, 2.0), (1.0, 0.0), (-np.inf, -np.inf)):
            for speed in (0.2, 12.0):
                s = core.new_state()
                s[core.S_CV + core.CV_VALID] = valid
                s[core.S_T_FIX], s[core.S_T_FIX_PREV] = t_fix, t_prev
                s[core.S_VN_FIX : core.S_VN_FIX + 3] = RNG.normal(size=3) * speed
                s[core.S_VN_PREV : core.S_VN_PREV + 3] = RNG.normal(size=3) * speed
                s[core.S_VB_FIX : core.S_VB_FIX + 3] = RNG.normal(size=3) * speed
                ref = _vehicle_acceleration_reference(s, p, 10.0, C, omega)
                got = core.vehicle_acceleration_n(s, p, 10.0, C, omega)
                np.testing.assert_allclose(got, ref, rtol=1e-13, atol=1e-13)


def test_rotate_lowpass_only_when_the_lowpass_holds_a_value():
    C_old, C_new = (rot.C_nb_from_q_wxyz(q) for q in _attitudes(2))
    for on in (0.0, 1.0):
        s = core.new_state()
        s[core.S_LP_INIT] = on
        f = RNG.normal(size=3)
        s[core.S_FLP : core.S_FLP + 3] = f
        core.rotate_lowpass(s, C_old, C_new)
        want = C_new @ (C_old.T @ f) if on else f
        np.testing.assert_allclose(s[core.S_FLP : core.S_FLP + 3], want, rtol=1e-14, atol=1e-14)


def test_saturation_and_rest_checks():
    s = core.new_state()
    prev = np.empty(3)
    assert not core.core_saturation_into(s, np.array([0.0, 3.0, 0.0, 0.0]), prev)
    assert not core.saturated(prev) and s[core.S_N_GYR_SAT] == 1.0
    assert core.core_saturation_into(s, np.zeros(4), prev)
    assert core.saturated(prev) and prev[1] == 3.0
    assert s[core.S_SAT_RECOVER] == core.SAT_RECOVER_TILT
    p = AhrsParams().to_array()
    s = core.new_state()
    s[core.S_REST_S] = 10.0
    assert core.at_rest(s, p, 5.0)  # no recent GPS: the IMU alone
    s[core.S_T_FIX], s[core.S_T_FIX_PREV] = 4.5, 3.5
    s[core.S_VN_FIX : core.S_VN_FIX + 3] = [0.05, 0.0, 0.0]
    assert core.at_rest(s, p, 5.0)
    s[core.S_VN_PREV : core.S_VN_PREV + 3] = [1.0, 0.0, 0.0]
    assert not core.at_rest(s, p, 5.0)
    s[core.S_REST_S] = 0.1
    assert not core.at_rest(s, p, 5.0)


def test_magnetometer_disturbance_and_learning():
    p = AhrsParams().to_array()
    p[core.P_CV_ON] = 0.0
    C = rot.C_nb_from_q_wxyz(_attitudes(1)[0])
    u = np.array([20.0, 1.0, 40.0])
    s = core.new_state()
    H = np.empty((1, 6))
    for k in range(int(p[core.P_MAG_LEARN_N])):  # learning: every sample accepted
        ok, _, r, _ = core.mag_innovation_into(s, p, float(k), C, C.T @ u, H)
        assert ok and r == p[core.P_SIG_MAG] ** 2 and s[core.S_T_MAG] == float(k)
    assert s[core.S_MAG_NORM] == pytest.approx(np.linalg.norm(u))
    ok, _, r, dt = core.mag_innovation_into(s, p, 100.0, C, 1.5 * (C.T @ u), H)
    assert not ok and r == 0.0 and s[core.S_N_MAG_DISTURBED] == 1.0
    assert s[core.S_T_MAG] == float(int(p[core.P_MAG_LEARN_N]) - 1)  # untouched
    assert dt == 100.0 - s[core.S_T_MAG]


_ALLOC_PROBE = textwrap.dedent('''
    import json, warnings
    warnings.simplefilter("ignore")
    import numpy as np
    from numba.core.runtime import rtsys
    from mponav.estimators import ahrs_core as core
    from mponav.estimators.ekf import EkfAhrs, ekf_run_kernel
    from mponav.sim import simulate
    est = EkfAhrs()
    _, log = est.begin(simulate("car", seed=1, duration_s=60.0))
    arrays = core.stream_arrays(log)
    n = len(arrays[0])
    out = (np.empty((n, 4)), np.empty((n, 3)), np.empty((n, 6)))
    ekf_run_kernel(est.state, est.P, est._p, *arrays, 0, 200, *out)  # initialised, aligned
    counts = []
    for k0, k1 in ((200, 300), (300, 5000)):
        a0 = rtsys.get_allocation_stats().alloc
        ekf_run_kernel(est.state, est.P, est._p, *arrays, k0, k1, *out)
        counts.append(rtsys.get_allocation_stats().alloc - a0)
    print(json.dumps(counts))
''')


@pytest.mark.slow
def test_batch_kernel_allocates_nothing_per_sample():
    """100 and 4700 samples (with magnetometer, GPS fixes, course updates and gravity
    updates) cost the same allocations: the work arrays of one call."""
    env = {**os.environ, "NUMBA_NRT_STATS": "1"}
    res = subprocess.run([sys.executable, "-c", _ALLOC_PROBE], env=env, capture_output=True,
                         text=True, timeout=600, check=False)
    assert res.returncode == 0, res.stderr[-3000:]
    short, long = json.loads(res.stdout.strip().splitlines()[-1])
    assert long == short, (short, long)
