"""The shared AHRS model: kernels against the NumPy rotation module, Jacobians against
finite differences of the measurement functions."""

import numpy as np
import pytest

from mponav import rotation as r
from mponav.models import ahrs as m

RNG = np.random.default_rng(3)


def random_attitudes(n, max_pitch=1.2):
    e = np.column_stack([RNG.uniform(-np.pi, np.pi, n), RNG.uniform(-max_pitch, max_pitch, n), RNG.uniform(-np.pi, np.pi, n)])
    return r.C_nb_from_euler(e), r.q_wxyz_from_euler(e)


def perturbed(C, eps):
    """C_true = exp([ε×]) C (the model's error convention)."""
    return r.C_nb_from_q_wxyz(r.q_from_rotvec(eps)) @ C


def test_kernels_match_numpy_rotation():
    C, q = random_attitudes(20)
    for k in range(20):
        np.testing.assert_allclose(m.dcm_from_quat(r.q_canonical(q[k])), C[k], atol=1e-14)
        w, dt = RNG.normal(size=3), 0.01
        np.testing.assert_allclose(
            m.propagate_attitude(q[k].copy(), w, dt),
            r.q_canonical(r.q_multiply(q[k], r.q_from_rotvec(w * dt))), atol=1e-15,
        )
        e = r.euler_from_C_nb(C[k])
        np.testing.assert_allclose(m.quat_from_euler(*e), r.q_canonical(q[k]), atol=1e-14)


def test_process_jacobian_matches_error_dynamics():
    # ε' = −C δb: integrate the nominal and a biased truth over a short step
    C, q = random_attitudes(5)
    for k in range(5):
        db = RNG.normal(size=3) * 1e-3
        w = RNG.normal(size=3)
        dt = 1e-5
        q_est = m.propagate_attitude(q[k].copy(), w, dt)
        q_true = m.propagate_attitude(q[k].copy(), w - db, dt)  # true rate = measured − true bias
        eps = r.rotvec_from_q(r.q_multiply(q_true, r.q_conjugate(q_est)))
        F = m.process_jacobian(C[k])
        pred = F[0:3, 3:6] @ db
        # first-order in dt: the attitude turns by |w| dt over the step
        assert np.linalg.norm(eps / dt - pred) < 1e-4 * np.linalg.norm(pred)


@pytest.mark.parametrize("k", range(6))
def test_gravity_jacobian_finite_difference(k):
    C, _ = random_attitudes(6)
    f_n = np.array([0.7, -1.2, -9.81])
    h0, H = m.gravity_measurement(C[k], f_n)
    d = 1e-6
    for i in range(3):
        e = np.zeros(3)
        e[i] = d
        fp = perturbed(C[k], e).T @ f_n
        fm = perturbed(C[k], -e).T @ f_n
        np.testing.assert_allclose((fp - fm) / (2 * d), H[:, i], rtol=1e-6, atol=1e-8)
    assert np.all(H[:, 3:] == 0)
    np.testing.assert_allclose(h0, C[k].T @ f_n, atol=1e-14)


@pytest.mark.parametrize("k", range(6))
def test_mag_heading_jacobian_finite_difference(k):
    C, _ = random_attitudes(6)
    decl = 0.07
    u = np.array([22.0 * np.cos(decl), 22.0 * np.sin(decl), 41.0])  # true NED field
    d = 1e-6

    def innovation(eps):
        m_b = perturbed(C[k], eps).T @ u  # what the sensor measures when the truth is ε away
        return m.mag_heading_innovation(C[k], m_b, decl, False)[0]

    _, H, _ = m.mag_heading_innovation(C[k], C[k].T @ u, decl, False)
    for i in range(3):
        e = np.zeros(3)
        e[i] = d
        np.testing.assert_allclose((innovation(e) - innovation(-e)) / (2 * d), H[0, i], rtol=1e-5, atol=1e-8)
    assert innovation(np.zeros(3)) == pytest.approx(0.0, abs=1e-12)
    H_only = m.mag_heading_innovation(C[k], C[k].T @ u, decl, True)[1]
    np.testing.assert_array_equal(H_only[0], [0, 0, 1, 0, 0, 0])


@pytest.mark.parametrize("k", range(6))
def test_course_jacobian_finite_difference(k):
    C, _ = random_attitudes(6)
    d = 1e-6
    course = np.arctan2(C[k][1, 0], C[k][0, 0])

    def innovation(eps):
        return -m.course_innovation(perturbed(C[k], eps), course)[0]  # ν(truth) − ν(est)

    H = m.course_innovation(C[k], course)[1]
    for i in range(3):
        e = np.zeros(3)
        e[i] = d
        np.testing.assert_allclose((innovation(e) - innovation(-e)) / (2 * d), H[0, i], rtol=1e-5, atol=1e-8)


def test_tilt_compensated_heading_closed_form():
    # level, facing east: the horizontal field appears at −90° in the body → heading +90°
    u = np.array([20.0, 0.0, 45.0])
    for yaw in np.radians([0.0, 90.0, -135.0, 179.0]):
        for roll, pitch in [(0, 0), (0.3, 0), (-0.3, 0), (0, 0.4), (0, -0.4), (0.2, -0.5)]:
            C = r.C_nb_from_euler([roll, pitch, yaw])
            # estimate with the right tilt but zero yaw: the innovation is the full yaw
            C0 = r.C_nb_from_euler([roll, pitch, 0.0])
            nu = m.mag_heading_innovation(C0, C.T @ u, 0.0, True)[0]
            assert nu == pytest.approx(yaw, abs=1e-12)


def test_initial_attitude_from_one_sample():
    e = np.array([0.2, -0.3, 2.0])
    C = r.C_nb_from_euler(e)
    decl = -0.05
    u = np.array([25 * np.cos(decl), 25 * np.sin(decl), -30.0])  # southern-hemisphere dip
    q = m.initial_attitude(C.T @ [0, 0, -9.8], C.T @ u, True, decl)
    np.testing.assert_allclose(r.euler_from_q_wxyz(q), e, atol=1e-12)
    q = m.initial_attitude(C.T @ [0, 0, -9.8], np.zeros(3), False, 0.0)
    np.testing.assert_allclose(r.euler_from_q_wxyz(q)[:2], e[:2], atol=1e-12)


def test_tilt_only_gravity_row_drops_the_heading_column_only():
    """``tilt_only``: with a horizontal acceleration in ``f_n`` the full Jacobian has a
    heading column; the tilt-only one is the same with that column zeroed."""
    C, _ = random_attitudes(3)
    f_n = np.array([0.7, -1.2, -9.81])
    _, H = m.gravity_measurement(C[1], f_n)
    _, Ht = m.gravity_measurement(C[1], f_n, True)
    assert np.abs(H[:, 2]).max() > 0.1
    np.testing.assert_array_equal(Ht[:, 2], 0.0)
    np.testing.assert_array_equal(Ht[:, [0, 1, 3, 4, 5]], H[:, [0, 1, 3, 4, 5]])
