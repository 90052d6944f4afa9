"""The allocation-free INS kernels (:mod:`mponav.models.ins_fast`) against dense references.

The per-sample loop of the INS EKF uses :func:`~mponav.models.ins_fast.strapdown_t`,
:func:`~mponav.models.ins_fast.error_jacobian_into` and
:func:`~mponav.models.ins_fast.cov_predict_pattern`; these tests hold them to the dense
formulas they replaced (the error Jacobian from its 3×3 blocks, ``Φ P Φᵀ`` with NumPy, the
WGS-84 twins of :mod:`mponav.models.strapdown`), check that the sparsity pattern covers every
entry the Jacobian can have, and that the batch loop allocates nothing per IMU sample.
"""

import math

import numpy as np
import pytest

from mponav import earth
from mponav.estimators import ins_core as core
from mponav.estimators import kalman
from mponav.estimators.ins_ekf import InsEkf, ins_ekf_kernel
from mponav.models import ins, ins_fast
from mponav.models.ahrs import dcm_from_quat
from mponav.models.strapdown import earth_rates_nb, gravity_nb, radii_nb
from mponav.rotation import skew
from mponav.sim import simulate


def _random_point(rng):
    """A latitude, altitude, NED velocity, attitude and NED specific force."""
    lat = rng.uniform(-1.45, 1.45)
    alt = rng.uniform(-200.0, 12000.0)
    v = rng.normal(0.0, 60.0, 3)
    q = rng.normal(size=4)
    q *= np.sign(q[0]) / np.linalg.norm(q)
    return lat, alt, v, dcm_from_quat(q), rng.normal(0.0, 10.0, 3)


def _gravity_partials(lat, alt):
    """``(∂g/∂lat, ∂g/∂h)`` of :func:`mponav.earth.gravity` (NumPy, the dense formulas)."""
    s, c = math.sin(lat), math.cos(lat)
    s2 = s * s
    d = 1.0 - earth.E2 * s2
    g0 = earth.GAMMA_E * (1.0 + earth.K_SOMIGLIANA * s2) / math.sqrt(d)
    dg0 = earth.GAMMA_E * (2.0 * earth.K_SOMIGLIANA * s * c / math.sqrt(d)
                           + (1.0 + earth.K_SOMIGLIANA * s2) * earth.E2 * s * c / d**1.5)
    a1 = 2.0 / earth.A * (1.0 + earth.F + earth.M_RATIO - 2.0 * earth.F * s2)
    hf = 1.0 - a1 * alt + 3.0 / earth.A**2 * alt * alt
    dhf_dlat = 2.0 / earth.A * 4.0 * earth.F * s * c * alt
    return dg0 * hf + g0 * dhf_dlat, g0 * (-a1 + 6.0 / earth.A**2 * alt)


def _rate_partials(lat, alt, v):
    """Partials of ω_ie_n and ω_en_n w.r.t. δp (NED m) and δv: ``(Wie_p, Wen_p, Wen_v)``."""
    R_N, R_E = radii_nb(lat)
    rn, re = R_N + alt, R_E + alt
    s, c, t = math.sin(lat), math.cos(lat), math.tan(lat)
    om = earth.OMEGA_IE
    Wie_p = np.zeros((3, 3))
    Wie_p[0, 0] = -om * s / rn  # δlat = δp_N / rn
    Wie_p[2, 0] = -om * c / rn
    Wen_p = np.zeros((3, 3))
    Wen_p[2, 0] = -v[1] / (re * c * c) / rn
    # δh = −δp_D
    Wen_p[0, 2] = v[1] / re**2
    Wen_p[1, 2] = -v[0] / rn**2
    Wen_p[2, 2] = -v[1] * t / re**2
    Wen_v = np.zeros((3, 3))
    Wen_v[0, 1] = 1.0 / re
    Wen_v[1, 0] = -1.0 / rn
    Wen_v[2, 1] = -t / re
    return Wie_p, Wen_p, Wen_v


def _dense_error_jacobian(lat, alt, v, C, f_n, tau_g, tau_a):
    """The error Jacobian of the module docstring of :mod:`mponav.models.ins` from its
    3×3 blocks (NumPy; the formulas of the former dense ``error_jacobian``)."""
    F = np.zeros((15, 15))
    R_N, R_E = radii_nb(lat)
    rn, re, t = R_N + alt, R_E + alt, math.tan(lat)
    F[0, 0], F[0, 2] = -v[2] / rn, v[0] / rn
    F[1, 0], F[1, 1], F[1, 2] = v[1] * t / rn, -v[2] / re - v[0] * t / rn, v[1] / re
    F[0:3, 3:6] = np.eye(3)
    w_ie, w_en = earth_rates_nb(lat, alt, v)
    Wie_p, Wen_p, Wen_v = _rate_partials(lat, alt, v)
    Sv = skew(v)
    F[3:6, 0:3] = Sv @ (2.0 * Wie_p + Wen_p)
    dg_dlat, dg_dh = _gravity_partials(lat, alt)
    F[5, 0] += dg_dlat / rn
    F[5, 2] -= dg_dh
    F[3:6, 3:6] = -skew(2.0 * w_ie + w_en) + Sv @ Wen_v
    F[3:6, 6:9] = -skew(f_n)
    F[3:6, 12:15] = -C
    F[6:9, 0:3] = -(Wie_p + Wen_p)
    F[6:9, 3:6] = -Wen_v
    F[6:9, 6:9] = -skew(w_ie + w_en)
    F[6:9, 9:12] = -C
    F[9:12, 9:12] = -np.eye(3) / tau_g
    F[12:15, 12:15] = -np.eye(3) / tau_a
    return F


def _pattern_mask():
    mask = np.zeros((15, 15), bool)
    for i, cols in enumerate(ins_fast.F_PATTERN):
        mask[i, list(cols)] = True
    return mask


@pytest.mark.parametrize("seed", range(5))
def test_error_jacobian_equals_the_dense_blocks(seed):
    rng = np.random.default_rng(seed)
    for _ in range(40):
        point = _random_point(rng)
        ref = _dense_error_jacobian(*point, 100.0, 250.0)
        F = ins.error_jacobian(*point, 100.0, 250.0)
        np.testing.assert_allclose(F, ref, rtol=1e-13, atol=1e-13 * np.abs(ref).max())
        # the work array of the filter: only the pattern is written, the rest stays zero
        G = np.zeros((15, 15))
        ins_fast.error_jacobian_into(G, *point, 100.0, 250.0)
        assert np.array_equal(G, F)


def test_the_pattern_holds_every_entry_the_jacobian_can_have():
    rng = np.random.default_rng(7)
    mask = _pattern_mask()
    seen = np.zeros((15, 15), bool)
    for _ in range(200):
        F = _dense_error_jacobian(*_random_point(rng), 100.0, 250.0)
        assert not F[~mask].any()
        seen |= F != 0.0
    assert mask.sum() == ins_fast.F_NNZ == 66
    # and nothing in it is always zero (a pattern larger than needed costs time)
    assert np.array_equal(seen, mask)


@pytest.mark.parametrize("seed", range(3))
def test_cov_predict_pattern_equals_phi_p_phi_t(seed):
    rng = np.random.default_rng(seed)
    for dt in (0.01, 0.2):
        lat, alt, v, C, f_n = _random_point(rng)
        F = ins.error_jacobian(lat, alt, v, C, f_n, 100.0, 250.0)
        B = rng.normal(size=(15, 15)) * np.logspace(-3, 1, 15)
        P = B @ B.T
        Phi = np.eye(15) + F * dt
        ref = Phi @ P @ Phi.T
        got = P.copy()
        ins_fast.cov_predict_pattern(got, F, dt, np.empty((15, 15)))
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-14 * np.abs(ref).max())
        assert np.array_equal(got, got.T)
        dense = P.copy()
        kalman.cov_predict(dense, F, dt, np.empty((15, 15)))
        np.testing.assert_allclose(got, dense, rtol=1e-14, atol=1e-16 * np.abs(ref).max())


@pytest.mark.parametrize("seed", range(3))
def test_the_uncompiled_run_s_row_form_gives_the_pattern_s_values_bit_for_bit(seed):
    # NUMBA_DISABLE_JIT swaps cov_predict_pattern for _cov_predict_rows (same sums, NumPy rows)
    rng = np.random.default_rng(seed)
    lat, alt, v, C, f_n = _random_point(rng)
    F = ins.error_jacobian(lat, alt, v, C, f_n, 100.0, 250.0)
    B = rng.normal(size=(15, 15)) * np.logspace(-3, 1, 15)
    P = B @ B.T
    got, want = P.copy(), P.copy()
    ins_fast._cov_predict_rows(got, F, 0.01, np.empty((15, 15)))
    ins_fast.cov_predict_pattern(want, F, 0.01, np.empty((15, 15)))
    assert np.array_equal(got, want)


def test_lat_terms_equal_the_wgs84_twins():
    for lat in np.linspace(-1.5, 1.5, 61):
        s, c, t, R_N, R_E, sq = ins_fast.lat_terms(lat)
        np.testing.assert_allclose((R_N, R_E), radii_nb(lat), rtol=4e-16)
        assert ins_fast.radius_n(lat) == R_N
        np.testing.assert_allclose(t, math.tan(lat), rtol=1e-15)
        for alt in (-100.0, 0.0, 9000.0):
            np.testing.assert_allclose(ins_fast.gravity_at(s, sq, alt), gravity_nb(lat, alt),
                                       rtol=4e-16)
            np.testing.assert_allclose(ins_fast.gravity_partials_at(s, c, sq, alt),
                                       _gravity_partials(lat, alt), rtol=1e-14, atol=1e-20)
            # and that reference is the derivative of mponav.earth.gravity (central differences)
            h_lat, h_alt = 1e-6, 1e-2
            fd = ((earth.gravity(lat + h_lat, alt) - earth.gravity(lat - h_lat, alt)) / (2 * h_lat),
                  (earth.gravity(lat, alt + h_alt) - earth.gravity(lat, alt - h_alt)) / (2 * h_alt))
            dg_dlat, dg_dh = _gravity_partials(lat, alt)
            assert dg_dlat == pytest.approx(fd[0], rel=1e-6, abs=1e-7)  # |∂g/∂lat| ≲ 0.05
            assert dg_dh == pytest.approx(fd[1], rel=1e-6, abs=1e-12)  # ∂g/∂h ≈ −3.1e-6


def test_strapdown_t_is_strapdown_step():
    from mponav.models.strapdown import make_nav, strapdown_step

    rng = np.random.default_rng(3)
    for _ in range(50):
        lat, alt, v, _, f = _random_point(rng)
        q = rng.normal(size=4)
        q *= np.sign(q[0]) / np.linalg.norm(q)
        nav = make_nav(lat, 0.4, alt, v, q)
        w = rng.normal(0.0, 1.0, 3)
        a = nav.copy()
        f_n = strapdown_step(a, w, f, 0.01)
        nav_t, f_n_t, c_t = ins_fast.strapdown_t(tuple(nav), tuple(w), tuple(f), 0.01)
        assert np.array_equal(np.array(nav_t), a)
        assert np.array_equal(np.array(f_n_t), f_n)
        assert np.array_equal(np.array(c_t).reshape(3, 3), dcm_from_quat(a[6:10]))


def test_the_batch_loop_allocates_nothing_per_imu_sample():
    """Work arrays are made once per kernel call; a stretch without measurements allocates
    the same for 10 samples as for 1000."""
    import numba

    if numba.config.DISABLE_JIT:
        pytest.skip("allocation counts are those of compiled code")
    from numba.core.runtime import _nrt_python, rtsys

    log = simulate("car", seed=0, duration_s=30.0)
    est = InsEkf()
    _, log = est.begin(log)
    (t, gyr, acc, mag, mag_hi, gps, gps_hi), _ = core.stream_arrays(log)
    n, G = len(t), len(gps)
    outs = (np.full((n, 4), np.nan), np.full((n, 10), np.nan), np.full((n, 3), np.nan),
            np.full((n, 3), np.nan), np.full((n, 15), np.nan), np.full((G, 2), np.nan),
            np.full((G, 15, 15), np.nan), np.full(G, -1, np.int64))
    k0 = int(np.searchsorted(t, t[0] + 10.0))
    ins_ekf_kernel(est.state, est.P, est._p, t, gyr, acc, mag, mag_hi, gps, gps_hi, 0, k0, *outs)
    assert est.state[core.S_INIT] > 0.0
    # no measurement after k0: the measurement indices stay where they are
    mag_hi_q, gps_hi_q = np.full(n, mag_hi[k0 - 1]), np.full(n, gps_hi[k0 - 1])
    was_on = _nrt_python.memsys_stats_enabled()
    _nrt_python.memsys_enable_stats()
    try:
        counts = []
        for m in (10, 1000, 10):
            a = rtsys.get_allocation_stats().alloc
            ins_ekf_kernel(est.state, est.P, est._p, t, gyr, acc, mag, mag_hi_q, gps, gps_hi_q,
                           k0, k0 + m, *outs)
            counts.append(rtsys.get_allocation_stats().alloc - a)
            k0 += m
    finally:
        if not was_on:
            _nrt_python.memsys_disable_stats()
    assert counts[0] == counts[1] == counts[2], counts
    assert np.isfinite(outs[0][k0 - 1]).all()
