"""Allocation-free kernels of the INS mechanisation and error model, for the per-sample loop.

The formulas of :func:`mponav.models.strapdown.strapdown_step` and
:func:`mponav.models.ins.error_jacobian` (now thin wrappers of :func:`strapdown_into` and
:func:`error_jacobian_into`), written on scalars and tuples, because per IMU sample the
arithmetic is small and everything around it was not:

* no heap allocation (every small ``np.array``, ``.copy()`` or temporary of ``@`` is one)
  and no BLAS (numba's ``@`` on 3×3 matrices is a BLAS call, dearer than its 27
  multiplications);
* no division check: ``error_model="numpy"`` (IEEE results instead of a
  ``ZeroDivisionError``; the divisors here are radii, ``cos(lat)``, a quaternion norm).
  A numba function that can raise keeps an atomic reference count on each of its array
  arguments and views, which cost more than the sums; without the check these functions
  have none;
* shared work at each latitude the mechanisation needs (:func:`lat_terms`: ``sin``,
  ``cos``, ``√d`` with ``d = 1 − e² sin²``) for the radii, the Earth and transport rates and
  normal gravity alike.  ``tan = sin/cos`` and ``d^1.5 = d √d`` equal ``math.tan`` and
  ``pow`` to rounding (a few ulp) at a third of their time; nothing is approximated or
  carried over from one step to the next.

Covariance propagation with the structure of ``F`` (:func:`cov_predict_pattern`): of its
225 entries at most :data:`F_NNZ` (66) can be nonzero (:data:`F_PATTERN`); ``Φ P Φᵀ`` with
``Φ = I + F dt`` visits only those, in the order of the sums of the dense
:func:`mponav.estimators.kalman.cov_predict_n` (so with the same values).
"""

from __future__ import annotations

import math

from numba import njit

from mponav import earth
from mponav.models.ahrs import (
    dcm_from_quat_into,
    dcm_t,
    quat_from_rotvec_t,
    quat_mul_t,
    quat_normalize_t,
)

__all__ = [
    "F_NNZ",
    "F_PATTERN",
    "cov_predict_pattern",
    "dcm_into",
    "error_jacobian_into",
    "lat_terms",
    "strapdown_into",
    "strapdown_t",
]

_A, _E2, _OMEGA = earth.A, earth.E2, earth.OMEGA_IE
_GE, _K, _F, _M = earth.GAMMA_E, earth.K_SOMIGLIANA, earth.F, earth.M_RATIO

#: the columns of each row of the error Jacobian that can be nonzero
#: (:func:`mponav.models.ins.error_jacobian`; block rows δp, δv, ε, δb_g, δb_a)
F_PATTERN = (
    (0, 2, 3),  # δp_N: curvature terms, δv_N
    (0, 1, 2, 4),  # δp_E
    (5,),  # δp_D
    (0, 2, 3, 4, 5, 7, 8, 12, 13, 14),  # δv_N: position (rates, gravity), velocity, [f×], C
    (0, 2, 3, 4, 5, 6, 8, 12, 13, 14),  # δv_E
    (0, 2, 3, 4, 6, 7, 12, 13, 14),  # δv_D
    (0, 2, 4, 7, 8, 9, 10, 11),  # ε_N: position, velocity (transport rate), [ω_in×], C
    (2, 3, 6, 8, 9, 10, 11),  # ε_E
    (0, 2, 4, 6, 7, 9, 10, 11),  # ε_D
    (9,), (10,), (11,), (12,), (13,), (14,),  # biases: −1/τ
)
F_NNZ = sum(len(r) for r in F_PATTERN)


# ---- the attitude algebra is models.ahrs's (scalar forms); its slots here --------------
@njit(cache=True, error_model="numpy")
def dcm_into(C, q):
    """``C`` (3, 3) ← ``C_nb`` of the quaternion slots ``q`` (an indexable of 4)."""
    dcm_from_quat_into(C, q[0], q[1], q[2], q[3])


# ---- WGS-84 terms at one latitude ------------------------------------------------------
@njit(cache=True, error_model="numpy")
def lat_terms(lat):
    """``(sin, cos, tan, R_N, R_E, √d)`` of a latitude, ``d = 1 − e² sin²`` (the radii of
    :func:`~mponav.models.strapdown.radii_nb`, with ``tan = sin/cos``, ``d^1.5 = d √d``)."""
    s, c = math.sin(lat), math.cos(lat)
    d = 1.0 - _E2 * (s * s)
    sq = math.sqrt(d)
    return s, c, s / c, _A * (1.0 - _E2) / (d * sq), _A / sq, sq


@njit(cache=True, error_model="numpy")
def radius_n(lat):
    """``R_N`` of :func:`lat_terms` alone."""
    s = math.sin(lat)
    d = 1.0 - _E2 * (s * s)
    return _A * (1.0 - _E2) / (d * math.sqrt(d))


@njit(cache=True, error_model="numpy")
def gravity_at(s, sq, alt):
    """:func:`~mponav.models.strapdown.gravity_nb` from ``sin(lat)`` and ``√d``."""
    s2 = s * s
    g0 = _GE * (1.0 + _K * s2) / sq
    return g0 * (1.0 - 2.0 / _A * (1.0 + _F + _M - 2.0 * _F * s2) * alt + 3.0 / _A**2 * alt * alt)


@njit(cache=True, error_model="numpy")
def gravity_partials_at(s, c, sq, alt):
    """``(∂g/∂lat, ∂g/∂h)`` of :func:`mponav.earth.gravity` from ``sin``,
    ``cos`` and ``√d`` of the latitude."""
    s2 = s * s
    d = 1.0 - _E2 * s2
    g0 = _GE * (1.0 + _K * s2) / sq
    dg0 = _GE * (2.0 * _K * s * c / sq + (1.0 + _K * s2) * _E2 * s * c / (d * sq))
    a1 = 2.0 / _A * (1.0 + _F + _M - 2.0 * _F * s2)
    hf = 1.0 - a1 * alt + 3.0 / _A**2 * alt * alt
    dhf_dlat = 2.0 / _A * 4.0 * _F * s * c * alt
    return dg0 * hf + g0 * dhf_dlat, g0 * (-a1 + 6.0 / _A**2 * alt)


@njit(cache=True, error_model="numpy")
def transport_rate(t, rn, re, v0, v1):
    """``ω_en_n`` (:func:`~mponav.models.strapdown.earth_rates_nb`) with ``rn = R_N + h``,
    ``re = R_E + h``."""
    return v1 / re, -v0 / rn, -v1 * t / re


# ---- mechanisation ----------------------------------------------------------------------
@njit(cache=True, error_model="numpy", inline="always")
def strapdown_t(nav, w, f, dt):
    """:func:`mponav.models.strapdown.strapdown_step` on values: ``nav`` (any indexable of
    10), the rate ``w`` and specific force ``f`` (indexables of 3).  Returns the new ``nav``
    (10-tuple), ``f_n`` (3-tuple, the specific force in NED over the step) and ``C_nb`` of
    the new attitude (row-major 9-tuple)."""
    lat, lon, alt = nav[0], nav[1], nav[2]
    v0, v1, v2 = nav[3], nav[4], nav[5]
    qw, qx, qy, qz = nav[6], nav[7], nav[8], nav[9]
    # attitude: body rate relative to the navigation frame, ω_in at the start of the step
    c0 = dcm_t(qw, qx, qy, qz)
    s, c, t, R_N, R_E, _ = lat_terms(lat)
    rn, re = R_N + alt, R_E + alt
    e0, e1, e2 = transport_rate(t, rn, re, v0, v1)
    i0, i1, i2 = _OMEGA * c + e0, 0.0 + e1, -_OMEGA * s + e2
    th0 = (w[0] - (c0[0] * i0 + c0[3] * i1 + c0[6] * i2)) * dt
    th1 = (w[1] - (c0[1] * i0 + c0[4] * i1 + c0[7] * i2)) * dt
    th2 = (w[2] - (c0[2] * i0 + c0[5] * i1 + c0[8] * i2)) * dt
    h0, h1, h2, h3 = quat_from_rotvec_t(0.5 * th0, 0.5 * th1, 0.5 * th2)
    mw, mx, my, mz = quat_mul_t(qw, qx, qy, qz, h0, h1, h2, h3)
    cm = dcm_t(mw, mx, my, mz)
    fn0 = cm[0] * f[0] + cm[1] * f[1] + cm[2] * f[2]
    fn1 = cm[3] * f[0] + cm[4] * f[1] + cm[5] * f[2]
    fn2 = cm[6] * f[0] + cm[7] * f[1] + cm[8] * f[2]
    d0, d1, d2, d3 = quat_from_rotvec_t(th0, th1, th2)
    pw, px, py, pz = quat_mul_t(qw, qx, qy, qz, d0, d1, d2, d3)
    q_new = quat_normalize_t(pw, px, py, pz)
    # velocity: Coriolis, transport and gravity at the mid-step point (fixed point, 2 passes)
    u0, u1, u2 = v0, v1, v2
    lat_dot, alt_dot = v0 / rn, -v2
    for _ in range(2):
        m0, m1, m2 = 0.5 * (v0 + u0), 0.5 * (v1 + u1), 0.5 * (v2 + u2)
        lat_m = lat + 0.5 * dt * lat_dot
        alt_m = alt + 0.5 * dt * alt_dot
        sm, cmm, tm, RNm, REm, sqm = lat_terms(lat_m)
        rnm, rem = RNm + alt_m, REm + alt_m
        n0, n1, n2 = transport_rate(tm, rnm, rem, m0, m1)
        a0, a1, a2 = 2.0 * (_OMEGA * cmm) + n0, 2.0 * 0.0 + n1, 2.0 * (-_OMEGA * sm) + n2
        u0 = v0 + dt * (fn0 - (a1 * m2 - a2 * m1))
        u1 = v1 + dt * (fn1 - (a2 * m0 - a0 * m2))
        u2 = v2 + dt * (fn2 - (a0 * m1 - a1 * m0) + gravity_at(sm, sqm, alt_m))
        lat_dot, alt_dot = m0 / rnm, -m2
    # position: trapezoid of the curvilinear rates, end point by one fixed-point pass
    r0_lat, r0_lon = v0 / rn, v1 / (re * c)
    lat1 = lat + dt * lat_dot
    alt1 = alt - dt * 0.5 * (v2 + u2)
    lat1 = lat + 0.5 * dt * (r0_lat + u0 / (radius_n(lat1) + alt1))
    _, c1, _, RN1, RE1, _ = lat_terms(lat1)
    lat_new = lat + 0.5 * dt * (r0_lat + u0 / (RN1 + alt1))
    lon_new = lon + 0.5 * dt * (r0_lon + u1 / ((RE1 + alt1) * c1))
    return ((lat_new, lon_new, alt1, u0, u1, u2, q_new[0], q_new[1], q_new[2], q_new[3]),
            (fn0, fn1, fn2), dcm_t(q_new[0], q_new[1], q_new[2], q_new[3]))


@njit(cache=True, error_model="numpy")
def strapdown_into(nav, w, f, dt, f_n, C):
    """:func:`strapdown_t` into arrays: ``nav`` (10) in place, ``f_n`` (3) ← the specific
    force in NED over the step, ``C`` (3, 3) ← ``C_nb`` of the new attitude."""
    nav_new, fn, c = strapdown_t(nav, w, f, dt)
    for i in range(10):
        nav[i] = nav_new[i]
    for i in range(3):
        f_n[i] = fn[i]
        for j in range(3):
            C[i, j] = c[3 * i + j]


# ---- error model ------------------------------------------------------------------------
@njit(cache=True, error_model="numpy", inline="always")
def error_jacobian_into(F, lat, alt, v, C_nb, f_n, tau_g, tau_a):
    """:func:`mponav.models.ins.error_jacobian` written into ``F`` (15, 15): only the
    entries of :data:`F_PATTERN` (the others must be, and stay, zero)."""
    s, c, t, R_N, R_E, sq = lat_terms(lat)
    rn, re = R_N + alt, R_E + alt
    v0, v1, v2 = v[0], v[1], v[2]
    om = _OMEGA
    # position
    F[0, 0] = -v2 / rn
    F[0, 2] = v0 / rn
    F[1, 0] = v1 * t / rn
    F[1, 1] = -v2 / re - v0 * t / rn
    F[1, 2] = v1 / re
    for i in range(3):
        F[i, 3 + i] = 1.0
    # Earth rate ω_ie, transport rate ω_en and their partials by δp and δv:
    # ∂ω_ie/∂δp: p00 (N), p20 (D); ∂ω_en/∂δp: n20, n02, n12, n22; ∂ω_en/∂δv: 1/re, −1/rn, −t/re
    e0, e1, e2 = transport_rate(t, rn, re, v0, v1)
    w_ie0, w_ie2 = om * c, -om * s
    p00, p20 = -om * s / rn, -om * c / rn
    n20 = -v1 / (re * c * c) / rn
    n02, n12, n22 = v1 / re**2, -v0 / rn**2, -v1 * t / re**2
    wv01, wv10, wv21 = 1.0 / re, -1.0 / rn, -t / re
    # velocity: [v×](2 ∂ω_ie/∂δp + ∂ω_en/∂δp) + δg, with M = 2 Wie_p + Wen_p
    m00, m20, m02, m12, m22 = 2.0 * p00, 2.0 * p20 + n20, n02, n12, n22
    dg_dlat, dg_dh = gravity_partials_at(s, c, sq, alt)
    F[3, 0] = v1 * m20
    F[3, 2] = -v2 * m12 + v1 * m22
    F[4, 0] = v2 * m00 - v0 * m20
    F[4, 2] = v2 * m02 - v0 * m22
    F[5, 0] = -v1 * m00 + dg_dlat / rn
    F[5, 2] = -v1 * m02 + v0 * m12 + -dg_dh
    # −[(2ω_ie + ω_en)×] + [v×] Wen_v
    a0, a1, a2 = 2.0 * w_ie0 + e0, e1, 2.0 * w_ie2 + e2
    F[3, 3] = -v2 * wv10
    F[3, 4] = a2 + v1 * wv21
    F[3, 5] = -a1
    F[4, 3] = -a2
    F[4, 4] = v2 * wv01 + -v0 * wv21
    F[4, 5] = a0
    F[5, 3] = a1 + v0 * wv10
    F[5, 4] = -a0 + -v1 * wv01
    # −[f_n×], −C (accelerometer bias)
    F[3, 7], F[3, 8] = f_n[2], -f_n[1]
    F[4, 6], F[4, 8] = -f_n[2], f_n[0]
    F[5, 6], F[5, 7] = f_n[1], -f_n[0]
    # attitude: −(Wie_p + Wen_p), −Wen_v, −[ω_in×], −C (gyro bias)
    F[6, 0], F[8, 0] = -p00, -(p20 + n20)
    F[6, 2], F[7, 2], F[8, 2] = -n02, -n12, -n22
    F[6, 4], F[7, 3], F[8, 4] = -wv01, -wv10, -wv21
    b0, b1, b2 = w_ie0 + e0, e1, w_ie2 + e2
    F[6, 7], F[6, 8] = b2, -b1
    F[7, 6], F[7, 8] = -b2, b0
    F[8, 6], F[8, 7] = b1, -b0
    for i in range(3):
        for j in range(3):
            F[3 + i, 12 + j] = -C_nb[i, j]
            F[6 + i, 9 + j] = -C_nb[i, j]
        F[9 + i, 9 + i] = -1.0 / tau_g
        F[12 + i, 12 + i] = -1.0 / tau_a


@njit(cache=True, inline="always")
def _phi_row(W, P, F, dt, i, cols):
    """Row i of ``W = Φ P``: ``P[i, :] + Σ_k (F[i, k] dt) P[k, :]`` over the columns ``cols``
    of row i of F, k ascending.  The row length is read from ``P`` (not a literal 15) so
    that LLVM vectorises the loop instead of unrolling it."""
    for j in range(P.shape[1]):
        acc = P[i, j]
        for k in cols:
            acc += F[i, k] * dt * P[k, j]
        W[i, j] = acc


@njit(cache=True, inline="always")
def _phi_col(P, W, F, dt, j, cols):
    """Column j of ``P = W Φᵀ`` on and above the diagonal, mirrored:
    ``W[i, j] + Σ_k W[i, k] (F[j, k] dt)`` over the columns ``cols`` of row j of F."""
    for i in range(j + 1):
        acc = W[i, j]
        for k in cols:
            acc += W[i, k] * (F[j, k] * dt)
        P[i, j] = acc
        P[j, i] = acc


@njit(cache=True, error_model="numpy", inline="always")
def cov_predict_pattern(P, F, dt, W):
    """``P ← Φ P Φᵀ``, ``Φ = I + F dt``, visiting only the entries of :data:`F_PATTERN`
    (990 multiply-adds for ``W = Φ P``, 417 for the upper triangle of ``W Φᵀ``; no test of
    the other 159 entries of F), in the order of the sums of the dense
    :func:`mponav.estimators.kalman.cov_predict_n` (so the same values); exactly symmetric.
    ``W`` (15, 15) work."""
    _phi_row(W, P, F, dt, 0, F_PATTERN[0])  # W = Φ P
    _phi_row(W, P, F, dt, 1, F_PATTERN[1])
    _phi_row(W, P, F, dt, 2, F_PATTERN[2])
    _phi_row(W, P, F, dt, 3, F_PATTERN[3])
    _phi_row(W, P, F, dt, 4, F_PATTERN[4])
    _phi_row(W, P, F, dt, 5, F_PATTERN[5])
    _phi_row(W, P, F, dt, 6, F_PATTERN[6])
    _phi_row(W, P, F, dt, 7, F_PATTERN[7])
    _phi_row(W, P, F, dt, 8, F_PATTERN[8])
    for i in range(9, 15):  # the biases: F diagonal
        _phi_row(W, P, F, dt, i, (i,))
    _phi_col(P, W, F, dt, 0, F_PATTERN[0])  # P = W Φᵀ
    _phi_col(P, W, F, dt, 1, F_PATTERN[1])
    _phi_col(P, W, F, dt, 2, F_PATTERN[2])
    _phi_col(P, W, F, dt, 3, F_PATTERN[3])
    _phi_col(P, W, F, dt, 4, F_PATTERN[4])
    _phi_col(P, W, F, dt, 5, F_PATTERN[5])
    _phi_col(P, W, F, dt, 6, F_PATTERN[6])
    _phi_col(P, W, F, dt, 7, F_PATTERN[7])
    _phi_col(P, W, F, dt, 8, F_PATTERN[8])
    for j in range(9, 15):
        _phi_col(P, W, F, dt, j, (j,))


def _cov_predict_rows(P, F, dt, W):
    """:func:`cov_predict_pattern` a row (column) of P at a time with NumPy: the same sums
    in the same order, element for element, so the same values.  Used only when the JIT is
    off (``NUMBA_DISABLE_JIT``, the uncompiled first run of :mod:`mponav.cli.compile`),
    where the scalar loops above cost 2 ms a sample in Python; compiled code never sees it."""
    rows = (*F_PATTERN[:9], *((i,) for i in range(9, 15)))
    for i, cols in enumerate(rows):  # W = Φ P
        acc = P[i].copy()
        for k in cols:
            acc += F[i, k] * dt * P[k]
        W[i] = acc
    for j, cols in enumerate(rows):  # P = W Φᵀ, upper triangle mirrored
        acc = W[: j + 1, j].copy()
        for k in cols:
            acc += W[: j + 1, k] * (F[j, k] * dt)
        P[: j + 1, j] = acc
        P[j, : j + 1] = acc


from numba import config as _numba_config

if _numba_config.DISABLE_JIT:  # pragma: no cover - the uncompiled run (tests/_nojit_kernels.py)
    cov_predict_pattern = _cov_predict_rows
