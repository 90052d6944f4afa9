"""The shared Kalman algebra (:mod:`mponav.estimators.kalman`) against dense NumPy formulas
(``numpy.linalg.solve``, the explicit Joseph form), compiled and as plain Python
(``.py_func``), which must give the same numbers."""

from contextlib import contextmanager

import numpy as np
import pytest

from mponav.estimators import kalman


@contextmanager
def _plain_python():
    """Every kernel of the module replaced by its ``.py_func`` (the functions look each other
    up as module globals, so the whole call tree runs as Python)."""
    saved = {k: v for k, v in vars(kalman).items() if hasattr(v, "py_func")}
    try:
        for k, v in saved.items():
            setattr(kalman, k, v.py_func)
        yield
    finally:
        for k, v in saved.items():
            setattr(kalman, k, v)


def _both(name, *args):
    """Call ``kalman.<name>`` compiled and as plain Python on copies of ``args``; assert the
    same results (return value and every array argument after the call).  Returns the
    compiled call's ``(result, args)``."""
    a1 = [a.copy() if isinstance(a, np.ndarray) else a for a in args]
    a2 = [a.copy() if isinstance(a, np.ndarray) else a for a in args]
    r1 = getattr(kalman, name)(*a1)
    with _plain_python():
        assert not hasattr(getattr(kalman, name), "py_func")
        r2 = getattr(kalman, name)(*a2)
    np.testing.assert_allclose(np.asarray(r1, float), np.asarray(r2, float), rtol=1e-13, atol=0)
    for x, y in zip(a1, a2):
        if isinstance(x, np.ndarray) and x.dtype.kind == "f":
            np.testing.assert_allclose(x, y, rtol=1e-13, atol=1e-300)
    return r1, a1


def _spd(rng, n):
    A = rng.normal(size=(n, n))
    return A @ A.T + 0.1 * np.eye(n)


def _problem(rng, n, m, sparse=True):
    P = _spd(rng, n)
    H = rng.normal(size=(m, n))
    if sparse:  # as the filters' H: mostly zeros
        H *= rng.random((m, n)) < 0.4
        H[:, 0] += 1.0  # no all-zero row
    r = rng.random(m) + 0.05
    return P, H, r


def _update(P, nu, H, r, gate, hard, z0=0, z1=0):
    n, m = P.shape[0], len(nu)
    W = np.zeros_like(kalman.update_work(n, m))
    return _both("kalman_update", P, nu, H, r, gate, hard, z0, z1, np.zeros(n), W)


def _dense_joseph(P, H, R, nu, z0=0, z1=0):
    S = H @ P @ H.T + R
    K = np.linalg.solve(S, H @ P).T
    K[z0:z1] = 0.0
    IKH = np.eye(len(P)) - K @ H
    return IKH @ P @ IKH.T + K @ R @ K.T, K @ nu, K


@pytest.mark.parametrize("n,m", [(1, 1), (3, 2), (6, 1), (6, 3), (15, 1), (15, 3)])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_update_matches_dense_joseph_and_standard_form(n, m, seed):
    rng = np.random.default_rng(100 * n + 10 * m + seed)
    P, H, r = _problem(rng, n, m, sparse=seed != 2)
    nu = 0.1 * rng.normal(size=m)
    (used, nis, scale), (P1, *_, dx, _) = _update(P, nu, H, r, 1e300, False)
    assert used and scale == 1.0
    S = H @ P @ H.T + np.diag(r)
    assert nis == pytest.approx(nu @ np.linalg.solve(S, nu), rel=1e-12)
    Pj, dxj, K = _dense_joseph(P, H, np.diag(r), nu)
    np.testing.assert_allclose(P1, Pj, rtol=0, atol=1e-12 * np.abs(P).max())
    np.testing.assert_allclose(dx, dxj, rtol=0, atol=1e-12 * np.abs(dxj).max())
    assert np.array_equal(P1, P1.T)
    # the optimal gain: Joseph = the standard form (I − K H) P
    np.testing.assert_allclose(P1, (np.eye(n) - K @ H) @ P, rtol=0, atol=1e-11 * np.abs(P).max())


@pytest.mark.parametrize("m", [1, 3])
def test_soft_gate_scales_r_by_nis_over_gate(m):
    rng = np.random.default_rng(7 + m)
    n = 6
    P, H, r = _problem(rng, n, m)
    nu = 50.0 * rng.normal(size=m)
    S = H @ P @ H.T + np.diag(r)
    nis_d = nu @ np.linalg.solve(S, nu)
    gate = nis_d / 7.0
    (used, nis, scale), (P1, *_, dx, _) = _update(P, nu, H, r, gate, False)
    assert used and nis == pytest.approx(nis_d, rel=1e-12)
    assert scale == pytest.approx(7.0, rel=1e-12)
    Pj, dxj, _ = _dense_joseph(P, H, np.diag(r * scale), nu)
    np.testing.assert_allclose(P1, Pj, rtol=0, atol=1e-12 * np.abs(P).max())
    np.testing.assert_allclose(dx, dxj, rtol=1e-11)
    # inside the gate nothing is scaled
    (_, _, scale_in), _ = _update(P, nu, H, r, 2.0 * nis_d, False)
    assert scale_in == 1.0


@pytest.mark.parametrize("m", [1, 3])
def test_hard_gate_rejects_and_leaves_p_untouched(m):
    rng = np.random.default_rng(20 + m)
    P, H, r = _problem(rng, 15, m)
    nu = 100.0 * rng.normal(size=m)
    (used, nis, _), (P1, *_, dx, _) = _update(P, nu, H, r, 16.0, True)
    assert not used and nis > 16.0
    assert np.array_equal(P1, P) and not dx.any()
    nan_nu = np.full(m, np.nan)
    (used, _, _), (P2, *_) = _update(P, nan_nu, H, r, 16.0, True)
    assert not used and np.array_equal(P2, P)
    # the same measurement inside a wider gate is used
    (used, _, _), _ = _update(P, nu, H, r, 10.0 * nis, True)
    assert used


@pytest.mark.parametrize("z0,z1", [(0, 2), (8, 9), (6, 15)])
def test_zeroed_gain_rows(z0, z1):
    """heading_only (rows 0:2 of 6) and the INS freeze 1 / 2 (row 8, rows 6:15 of 15)."""
    n = 6 if z1 <= 2 else 15
    rng = np.random.default_rng(z0 * 31 + z1)
    P, H, r = _problem(rng, n, 3, sparse=False)
    nu = 0.3 * rng.normal(size=3)
    (used, _, _), (P1, *_, dx, _) = _update(P, nu, H, r, 1e300, True, z0, z1)
    assert used and not dx[z0:z1].any()
    Pj, dxj, K = _dense_joseph(P, H, np.diag(r), nu, z0, z1)
    np.testing.assert_allclose(P1, Pj, rtol=0, atol=1e-12 * np.abs(P).max())
    np.testing.assert_allclose(dx, dxj, rtol=1e-11, atol=1e-14)
    assert np.array_equal(P1, P1.T)
    assert np.linalg.eigvalsh(P1).min() > -1e-12 * np.abs(P).max()
    # for this sub-optimal gain the standard form is wrong, which is why Joseph is used
    assert np.abs((np.eye(n) - K @ H) @ P - P1).max() > 1e-6


def test_scalar_closed_form():
    for p0, r0, nu0 in [(2.0, 0.5, 0.3), (1e-6, 4.0, -1.0), (3.0, 3.0, 10.0)]:
        (used, nis, _), (P1, *_, dx, _) = _update(np.array([[p0]]), np.array([nu0]),
                                                  np.array([[1.0]]), np.array([r0]), 1e300, False)
        assert used and nis == pytest.approx(nu0**2 / (p0 + r0), rel=1e-14)
        assert P1[0, 0] == pytest.approx(p0 * r0 / (p0 + r0), rel=1e-13)
        assert dx[0] == pytest.approx(p0 / (p0 + r0) * nu0, rel=1e-14)


def test_not_positive_definite_is_not_used():
    P = np.zeros((6, 6))
    H = np.zeros((1, 6))
    H[0, 2] = 1.0
    (used, nis, scale), (P1, *_, dx, _) = _update(P, np.array([0.1]), H, np.array([0.0]),
                                                  1e300, False)
    assert not used and np.isnan(nis) and scale == np.inf
    assert np.array_equal(P1, P) and not dx.any()


def test_sized_form_equals_generic():
    rng = np.random.default_rng(5)
    P, H, r = _problem(rng, 6, 3)
    nu = 0.2 * rng.normal(size=3)
    W = kalman.update_work(6, 3)
    P1, P2, d1, d2 = P.copy(), P.copy(), np.zeros(6), np.zeros(6)
    a = kalman.kalman_update(P1, nu, H, r, 5.0, False, 0, 2, d1, W)
    b = kalman.kalman_update_n(P2, nu, H, r, 5.0, False, 0, 2, d2, W, 6, 3)
    assert a == b and np.array_equal(P1, P2) and np.array_equal(d1, d2)


@pytest.mark.parametrize("n", [6, 15])
def test_cov_predict_matches_dense(n):
    rng = np.random.default_rng(n)
    P = _spd(rng, n)
    F = rng.normal(size=(n, n)) * (rng.random((n, n)) < 0.3)
    dt = 0.01
    _, (P1, *_) = _both("cov_predict", P, F, dt, np.empty((n, n)))
    Phi = np.eye(n) + F * dt
    np.testing.assert_allclose(P1, Phi @ P @ Phi.T, rtol=0, atol=1e-13 * np.abs(P).max())
    assert np.array_equal(P1, P1.T)
    P2 = P.copy()
    kalman.cov_predict_n(P2, F, dt, np.empty((n, n)), n)
    assert np.array_equal(P1, P2)


def test_cov_predict_shear_matches_dense():
    """The AHRS: Φ = [[I, −C dt], [0, I]]."""
    rng = np.random.default_rng(3)
    P = _spd(rng, 6)
    M = -0.01 * np.linalg.qr(rng.normal(size=(3, 3)))[0]
    _, (P1, *_) = _both("cov_predict_shear", P, M, 3)
    Phi = np.eye(6)
    Phi[0:3, 3:6] = M
    np.testing.assert_allclose(P1, Phi @ P @ Phi.T, rtol=0, atol=1e-13 * np.abs(P).max())
    assert np.array_equal(P1, P1.T)


def test_gate_scale():
    assert kalman.gate_scale(3.0, 4.0) == 1.0 == kalman.gate_scale.py_func(3.0, 4.0)
    assert kalman.gate_scale(8.0, 4.0) == 2.0 == kalman.gate_scale.py_func(8.0, 4.0)
