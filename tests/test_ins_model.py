"""INS error model: F, H by finite differences of the nonlinear mechanisation and
measurement functions; injection round trips; the nav-frame bias transform."""


import numpy as np
import pytest

from mponav import earth
from mponav.models import ins as m
from mponav.models.strapdown import nav_rates
from mponav.rotation import C_nb_from_q_wxyz, q_from_rotvec

STEPS = np.array([1.0] * 3 + [1e-2] * 3 + [1e-5] * 3 + [1e-6] * 3 + [1e-4] * 3)


def _random_state(rng):
    q = q_from_rotvec(rng.normal(size=3))
    nav = np.concatenate([[rng.uniform(-1.2, 1.2), rng.uniform(-3, 3), rng.uniform(0, 3000)],
                          rng.normal(0, 30, 3), q])
    return nav, rng.normal(0, 1e-3, 3), rng.normal(0, 0.05, 3)


def _error_rate(nav_e, bg_e, ba_e, dx, w_meas, f_meas):
    """d/dt of the error (true ⊖ estimate) for the true state = estimate ⊕ dx, from the
    nonlinear continuous mechanisation and the exact derivative of the error map."""
    nav_t, bg_t, ba_t = nav_e.copy(), bg_e.copy(), ba_e.copy()
    m.inject_nav_error(nav_t, bg_t, ba_t, dx)
    Ce, Ct = C_nb_from_q_wxyz(nav_e[6:10]), C_nb_from_q_wxyz(nav_t[6:10])
    re = nav_rates(nav_e[0], nav_e[2], nav_e[3:6], Ce, w_meas - bg_e, f_meas - ba_e)
    rt = nav_rates(nav_t[0], nav_t[2], nav_t[3:6], Ct, w_meas - bg_t, f_meas - ba_t)
    lat, h = nav_e[0], nav_e[2]
    R_N, R_E = earth.radii(lat)
    d = 1e-6
    dRN, dRE = (np.array(earth.radii(lat + d)) - np.array(earth.radii(lat - d))) / (2 * d)
    dlat, dlon = nav_t[0] - nav_e[0], nav_t[1] - nav_e[1]
    out = np.zeros(15)
    out[0] = (rt[0] - re[0]) * (R_N + h) + dlat * (dRN * re[0] + re[2])
    out[1] = ((rt[1] - re[1]) * (R_E + h) * np.cos(lat)
              + dlon * ((dRE * re[0] + re[2]) * np.cos(lat) - (R_E + h) * np.sin(lat) * re[0]))
    out[2] = -(rt[2] - re[2])
    out[3:6] = rt[3] - re[3]
    M = rt[4] @ Ce.T + Ct @ re[4].T  # d/dt (C_t C_eᵀ); its skew part is [ε'×] to O(ε²)
    A = 0.5 * (M - M.T)
    out[6:9] = [A[2, 1], A[0, 2], A[1, 0]]
    return out  # the nominal biases are random walks: δb' = 0 without noise


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_error_jacobian_matches_finite_differences(seed):
    rng = np.random.default_rng(seed)
    nav, bg, ba = _random_state(rng)
    w, f = rng.normal(0, 0.3, 3), np.array([1.0, -2.0, -9.5]) + rng.normal(0, 1, 3)
    J = np.zeros((15, 15))
    for j in range(15):
        e = np.zeros(15)
        e[j] = STEPS[j]
        J[:, j] = (_error_rate(nav, bg, ba, e, w, f) - _error_rate(nav, bg, ba, -e, w, f)) / (2 * STEPS[j])
    C = C_nb_from_q_wxyz(nav[6:10])
    F = m.error_jacobian(nav[0], nav[2], nav[3:6], C, C @ (f - ba), np.inf, np.inf)
    # 1e-9: round-off of the difference quotients (eps · |rate| / step)
    tol = 1e-6 * np.abs(J) + 1e-9
    # F_pp and the gravity-latitude term neglect ∂R/∂lat: relative e² ~ 1e-2 of entries
    # ~v tan(lat)/R (1e-5 /s at 30 m/s), so those get an absolute 1e-7 (see models.ins)
    tol[0:3, 0:3] += 1e-7
    tol[3:6, 0] += 1e-9
    assert (np.abs(F - J) <= tol).all(), np.argwhere(np.abs(F - J) > tol)
    assert np.abs(F[3:6, 6:9]).max() > 1.0  # the test sees the large terms too


def test_bias_correlation_time_enters_the_diagonal():
    C = np.eye(3)
    F = m.error_jacobian(0.5, 100.0, np.zeros(3), C, np.array([0, 0, -9.8]), 200.0, 400.0)
    np.testing.assert_allclose(np.diag(F)[9:12], -1 / 200.0, rtol=1e-15)
    np.testing.assert_allclose(np.diag(F)[12:15], -1 / 400.0, rtol=1e-15)


def _fd_H(fun, nav, bg, ba):
    H = np.zeros((len(np.atleast_1d(fun(nav))), 15))
    for j in range(15):
        out = []
        for sgn in (1, -1):
            nt, bgt, bat = nav.copy(), bg.copy(), ba.copy()
            e = np.zeros(15)
            e[j] = sgn * STEPS[j]
            m.inject_nav_error(nt, bgt, bat, e)
            out.append(np.atleast_1d(fun(nt, bgt)))
        H[:, j] = -(out[0] - out[1]) / (2 * STEPS[j])  # ν = z − h(x): ∂ν/∂δx = −H
    return H


@pytest.mark.parametrize("seed", [3, 4])
def test_gps_and_heading_jacobians(seed):
    rng = np.random.default_rng(seed)
    nav, bg, ba = _random_state(rng)
    lever = rng.normal(0, 1.0, 3)
    w = rng.normal(0, 0.5, 3)
    lat_g, lon_g, alt_g = nav[0] + 1e-7, nav[1] - 1e-7, nav[2] + 2.0
    nu, H = m.gps_position_innovation(nav, lat_g, lon_g, alt_g, lever, 0.0)
    Hfd = _fd_H(lambda x, b=None: m.gps_position_innovation(x, lat_g, lon_g, alt_g, lever, 0.0)[0], nav, bg, ba)
    np.testing.assert_allclose(H, Hfd, atol=1e-6)
    v_g = nav[3:6] + 0.1
    _, H = m.gps_velocity_innovation(nav, v_g, w - bg, lever)
    Hfd = _fd_H(lambda x, b=bg: m.gps_velocity_innovation(x, v_g, w - b, lever)[0], nav, bg, ba)
    np.testing.assert_allclose(H, Hfd, atol=1e-6)  # ∂ω_en/∂v · C l (~|l|/R) is left out of H
    mag = rng.normal(0, 30, 3)
    _, H, _ = m.heading_innovation(nav, mag, 0.1)
    Hfd = _fd_H(lambda x, b=None: m.heading_innovation(x, mag, 0.1)[0], nav, bg, ba)
    assert H[0, 8] == 1.0 and np.count_nonzero(H) == 1  # heading only, like the AHRS
    assert abs(Hfd[0, 8] - 1.0) < 1e-6


def test_inject_and_nav_error_round_trip():
    rng = np.random.default_rng(5)
    nav, bg, ba = _random_state(rng)
    dx = np.concatenate([rng.normal(0, 3, 3), rng.normal(0, 0.1, 3), rng.normal(0, 1e-3, 3),
                         rng.normal(0, 1e-4, 3), rng.normal(0, 1e-2, 3)])
    nt, bgt, bat = nav.copy(), bg.copy(), ba.copy()
    m.inject_nav_error(nt, bgt, bat, dx)
    back = m.nav_error(nt, nav)
    np.testing.assert_allclose(back[:6], dx[:6], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(back[6:9], dx[6:9], rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(bgt - bg, dx[9:12], rtol=1e-12)
    np.testing.assert_allclose(bat - ba, dx[12:15], rtol=1e-12)


def test_nav_frame_bias_transform_removes_the_attitude():
    rng = np.random.default_rng(6)
    C = C_nb_from_q_wxyz(q_from_rotvec(rng.normal(size=3)))
    f_n, v = np.array([0.5, -1.0, -9.7]), np.array([10.0, 5.0, 0.0])
    F = m.error_jacobian(0.6, 800.0, v, C, f_n, 600.0, 600.0)
    T = m.to_nav_frame_biases(C)
    Ft = T @ F @ np.linalg.inv(T)
    F_I = m.error_jacobian(0.6, 800.0, v, np.eye(3), f_n, 600.0, 600.0)
    np.testing.assert_allclose(Ft, F_I, atol=1e-14)
    Q = m.process_noise_density(1e-3, 2e-3, 3e-5, 4e-4)
    np.testing.assert_allclose(T @ Q @ T.T, Q, atol=1e-20)


@pytest.mark.parametrize("seed", [7, 8, 9])
def test_course_heading_jacobian_and_variance(seed):
    """ν = course − heading of the body x axis; H (on ε only, with the tilt coupling of a
    pitched x axis) by finite differences; r = σ_c² + σ_v²/|v_h|²; skipped when slow."""
    from mponav.rotation import euler_from_C_nb, wrap_pi

    rng = np.random.default_rng(seed)
    nav, bg, ba = _random_state(rng)
    v_g = np.array([rng.normal(0, 10), rng.normal(0, 10), rng.normal(0, 1)])
    sc, sv = np.radians(1.5), 0.2
    ok, nu, H, r = m.course_heading_innovation(nav, v_g, 1.0, sc, sv)
    assert ok
    C = C_nb_from_q_wxyz(nav[6:10])
    psi_x = np.arctan2(C[1, 0], C[0, 0])  # heading of the x axis (= yaw of the z-y-x Euler)
    assert psi_x == pytest.approx(euler_from_C_nb(C)[2], abs=1e-12)
    assert nu == pytest.approx(wrap_pi(np.arctan2(v_g[1], v_g[0]) - psi_x), abs=1e-12)
    assert r == pytest.approx(sc**2 + sv**2 / (v_g[0] ** 2 + v_g[1] ** 2), rel=1e-12)
    Hfd = _fd_H(lambda x, b=None: m.course_heading_innovation(x, v_g, 1.0, sc, sv)[1], nav, bg, ba)
    np.testing.assert_allclose(H, Hfd, atol=1e-6)
    assert H[0, 8] == 1.0 and np.count_nonzero(H[0, :6]) == 0 and np.count_nonzero(H[0, 9:]) == 0
    assert np.count_nonzero(H[0, 6:8]) == 2  # a pitched x axis couples the tilt errors
    speed = float(np.hypot(v_g[0], v_g[1]))
    ok, nu, H, r = m.course_heading_innovation(nav, v_g, speed * 1.001, sc, sv)
    assert not ok and nu == 0.0 and not H.any()
    assert not m.course_heading_innovation(nav, np.zeros(3), 0.0, sc, sv)[0]  # no course at rest
