"""Rotations and kinematics: closed forms and round trips (rtol 1e-12)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mponav import rotation as r
from mponav.kinematics import euler_rates, integrate_gyro, near_gimbal_lock, propagate_q_wxyz

RNG = np.random.default_rng(12)


def random_euler(n, rng=RNG):
    return np.column_stack([rng.uniform(-np.pi, np.pi, n), rng.uniform(-1.5, 1.5, n), rng.uniform(-np.pi, np.pi, n)])


def test_dcm_matches_scipy_intrinsic_zyx():
    e = random_euler(200)
    C = r.C_nb_from_euler(e)
    Cs = Rotation.from_euler("ZYX", e[:, ::-1]).as_matrix()
    np.testing.assert_allclose(C, Cs, rtol=0, atol=1e-14)


def test_closed_form_cases():
    # yaw 90°: body x (forward) points east
    C = r.C_nb_from_euler([0, 0, np.pi / 2])
    np.testing.assert_allclose(C @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    # pitch +30°: nose up, body x has a negative down component
    C = r.C_nb_from_euler([0, np.radians(30), 0])
    np.testing.assert_allclose(C @ [1, 0, 0], [np.cos(np.radians(30)), 0, -0.5], atol=1e-15)
    # roll +90°: right wing points down
    C = r.C_nb_from_euler([np.pi / 2, 0, 0])
    np.testing.assert_allclose(C @ [0, 1, 0], [0, 0, 1], atol=1e-15)


def test_round_trips():
    e = random_euler(500)
    np.testing.assert_allclose(r.euler_from_C_nb(r.C_nb_from_euler(e)), e, rtol=1e-12, atol=1e-12)
    q = r.q_wxyz_from_euler(e)
    np.testing.assert_allclose(r.euler_from_q_wxyz(q), e, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(r.C_nb_from_q_wxyz(q), r.C_nb_from_euler(e), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(r.q_wxyz_from_C_nb(r.C_nb_from_q_wxyz(q)), r.q_canonical(q), atol=1e-13)
    rv = r.rotvec_from_q(q)
    np.testing.assert_allclose(r.C_nb_from_q_wxyz(r.q_from_rotvec(rv)), r.C_nb_from_q_wxyz(q), atol=1e-13)


def test_quaternion_product_composes_dcms():
    p, q = r.q_wxyz_from_euler(random_euler(50)), r.q_wxyz_from_euler(random_euler(50))
    np.testing.assert_allclose(
        r.C_nb_from_q_wxyz(r.q_multiply(p, q)), r.C_nb_from_q_wxyz(p) @ r.C_nb_from_q_wxyz(q), atol=1e-14
    )
    np.testing.assert_allclose(r.q_multiply(q, r.q_conjugate(q)), np.tile([1, 0, 0, 0], (50, 1)), atol=1e-15)


def test_gimbal_lock_is_well_defined():
    for pitch in (np.pi / 2, -np.pi / 2):
        e = np.array([0.3, pitch, -1.1])
        C = r.C_nb_from_euler(e)
        out = r.euler_from_C_nb(C)
        assert np.isfinite(out).all() and out[0] == 0.0
        # compare matrices, not angles, at the singular point
        np.testing.assert_allclose(r.C_nb_from_euler(out), C, atol=1e-12)
        rates = euler_rates(e, [0.1, 0.2, 0.3])
        assert np.isfinite(rates).all() and near_gimbal_lock(e)


def test_wrap_pi_range():
    a = np.array([-np.pi, np.pi, 3 * np.pi, -3 * np.pi + 1e-9, 0.0, 7.0])
    w = r.wrap_pi(a)
    assert np.all(w > -np.pi) and np.all(w <= np.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    assert r.wrap_pi(-np.pi) == pytest.approx(np.pi)


def test_euler_rates_against_numerical_derivative():
    # integrate a constant body rate with quaternions, differentiate the Euler angles
    q0 = r.q_wxyz_from_euler([0.2, -0.4, 1.0])
    w = np.array([0.3, -0.2, 0.5])
    dt = 1e-6
    q1 = propagate_q_wxyz(q0, w, dt)
    qm = propagate_q_wxyz(q0, w, -dt)
    num = r.wrap_pi(r.euler_from_q_wxyz(q1) - r.euler_from_q_wxyz(qm)) / (2 * dt)
    np.testing.assert_allclose(euler_rates(r.euler_from_q_wxyz(q0), w), num, rtol=1e-7)


def test_constant_rate_integration_closed_form():
    # rotation about body z at 0.5 rad/s for 4 s → yaw 2 rad exactly
    t = np.linspace(0, 4, 401)
    q = integrate_gyro([1, 0, 0, 0], t, np.tile([0, 0, 0.5], (len(t), 1)))
    np.testing.assert_allclose(r.euler_from_q_wxyz(q[-1]), [0, 0, 2.0], atol=1e-12)


def test_euler_from_quaternion_is_the_dcm_route_to_the_bit():
    """``euler_from_q_wxyz`` reads the seven DCM entries straight from ``q``: the same
    numbers, bit for bit, as building the DCM first, at gimbal lock too and for quaternions
    that are not unit."""
    rng = np.random.default_rng(11)
    q = rng.normal(size=(20000, 4)) * rng.uniform(0.5, 2.0, size=(20000, 1))
    locked = r.q_wxyz_from_euler(np.array([[0.3, np.pi / 2, -1.0], [-2.0, -np.pi / 2, 0.4],
                                         [0.0, np.pi / 2 - 1e-9, 2.0]]))
    q = np.vstack([q, locked, -locked])
    want = r.euler_from_C_nb(r.C_nb_from_q_wxyz(q))
    got = r.euler_from_q_wxyz(q)
    assert got.shape == want.shape == (len(q), 3)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(r.euler_from_q_wxyz(q[5]), want[5])  # one quaternion
