"""Kalman algebra shared by the AHRS EKF (:mod:`.ekf`) and the INS EKF (:mod:`.ins_ekf`).

Numba kernels on float64 arrays, in place, with explicit loops over the small matrices and
no heap allocation per call (the caller hands in the work arrays of :func:`update_work`):
they run once or more per IMU sample, where a BLAS call or an allocation costs more than
the arithmetic.  The ``*_n`` forms take the sizes as arguments and are inlined: called with
literal sizes (the AHRS 6 states, 1 or 3 rows; the INS 15) the compiler unrolls the short
loops, 1.5-2× faster than with sizes only known at run time.

Measurement update of an error state ``δx`` (n) with covariance ``P`` for an innovation
``ν = z − h(x̂) ≈ H δx + v`` (m), ``v ~ N(0, R)``, ``R = diag(r)`` (:func:`kalman_update`)::

    S   = H P Hᵀ + R                        innovation covariance
    NIS = νᵀ S⁻¹ ν                          normalised innovation squared
    gate (χ² threshold ``gate``):
        soft: NIS > gate → R ← R · NIS/gate (S with it): down-weighted, still used
        hard: NIS > gate (or NaN) → not used, P untouched
    K   = P Hᵀ S⁻¹                          S by Cholesky (closed form for m = 1)
          rows z0 ≤ i < z1 of K zeroed: those states are not corrected
    δx  = K ν                               x⁺ = x ⊕ δx (the caller injects it)
    P⁺  = (I − K H) P (I − K H)ᵀ + K R Kᵀ    Joseph form: right for any gain, so also
                                            with zeroed rows

Propagation with ``Φ = I + F dt`` (the caller adds ``Q_d``)::

    P ← Φ P Φᵀ                              cov_predict(_n) (zeros of F skipped)
    Φ = [[I, M], [0, I]], P = [[A, B], [Bᵀ, D]]:
    A ← A + M Bᵀ + B Mᵀ + M D Mᵀ, B ← B + M D    cov_predict_shear (the AHRS: M = −C_nb dt)

Every function returns an exactly symmetric P (one triangle computed, then mirrored, or
the two averaged).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["cov_predict", "cov_predict_n", "cov_predict_shear", "cov_predict_shear_n",
           "gate_scale", "kalman_update", "kalman_update_n", "update_work"]


@njit(cache=True, inline="always")
def gate_scale(nis, gate):
    """Soft gate: the measurement variance is multiplied by this (1 inside the gate)."""
    return 1.0 if nis <= gate else nis / gate


@njit(cache=True)
def update_work(n, m_max):
    """Work array for :func:`kalman_update` of an n-state filter, up to ``m_max`` rows
    (layout in :func:`kalman_update_n`)."""
    return np.empty((3 * n + 2 * m_max + 2, max(n, m_max)))


@njit(cache=True, inline="always")
def _form_s(r, scale, W, n, m):
    """``S = H P Hᵀ + R·scale`` (rows 3n… of W) from ``H P Hᵀ`` (rows 3n + m…)."""
    o = 3 * n
    for a in range(m):
        for b in range(m):
            W[o + a, b] = W[o + m + a, b]
        W[o + a, a] += r[a]
        if scale > 1.0:  # as (HPHᵀ + R) + R (scale − 1), the order of the dense version
            W[o + a, a] += r[a] * (scale - 1.0)


@njit(cache=True, inline="always")
def _cholesky(W, o, m):
    """Lower Cholesky factor L of the m×m block at rows o… of W, in place, with 1/L_jj on
    the diagonal (multiplications instead of divisions in the solves); False unless it is
    positive definite (then the measurement cannot be used, and the factor is left
    unfinished: NaN from the first pivot that is not positive).  No early exit, as in
    :func:`kalman_update_n`."""
    ok = True
    for j in range(m):
        d = W[o + j, j]
        for k in range(j):
            d -= W[o + j, k] * W[o + j, k]
        ok = ok and d > 0.0
        d = 1.0 / math.sqrt(d) if d > 0.0 else math.nan
        W[o + j, j] = d
        for i in range(j + 1, m):
            v = W[o + i, j]
            for k in range(j):
                v -= W[o + i, k] * W[o + j, k]
            W[o + i, j] = v * d
    return ok


@njit(cache=True, inline="always")
def _nis(nu, W, o, m, y):
    """``νᵀ S⁻¹ ν = |L⁻¹ ν|²`` with L at rows o… of W (L⁻¹ν left in row y)."""
    nis = 0.0
    for i in range(m):
        v = nu[i]
        for k in range(i):
            v -= W[o + i, k] * W[y, k]
        v *= W[o + i, i]
        W[y, i] = v
        nis += v * v
    return nis


@njit(cache=True)
def kalman_update(P, nu, H, r, gate, hard, z0, z1, dx, W):
    """Gated Joseph-form update (module docstring), in place: :func:`kalman_update_n` with
    the sizes of ``P`` and ``nu``."""
    return kalman_update_n(P, nu, H, r, gate, hard, z0, z1, dx, W, P.shape[0], nu.shape[0])


@njit(cache=True, inline="always")
def kalman_update_n(P, nu, H, r, gate, hard, z0, z1, dx, W, n, m):
    """Gated Joseph-form update (module docstring), in place, for n states and m rows.

    ``P`` (n, n) symmetric; ``nu`` (m,); ``H`` (m, n); ``r`` (m,) measurement variances;
    ``gate`` χ² threshold, ``hard`` reject above it (else soft: R scaled by NIS/gate);
    gain rows ``z0 ≤ i < z1`` zeroed (``z0 = z1``: none); ``dx`` (n,) receives ``K ν``
    (zeros when not used); ``W`` from :func:`update_work`.

    Returns ``(used, nis, scale)``: ``used`` False when the hard gate rejected it or S was
    not positive definite (``nis`` NaN, ``scale`` inf); P is then untouched."""
    # rows of W: U = P Hᵀ [0, n), K [n, 2n), V = (I − K H) P Hᵀ [2n, 3n), S then its
    # Cholesky factor [o, o + m), H P Hᵀ [o + m, o + 2m), L⁻¹ν (y), H's nonzero columns (z)
    o = 3 * n
    y = o + 2 * m
    z = y + 1
    nc = 0
    for j in range(n):  # H is mostly zeros (one column for a heading)
        nonzero = False
        for b in range(m):
            if H[b, j] != 0.0:
                nonzero = True
        if nonzero:
            W[z, nc] = j
            nc += 1
    for i in range(n):
        dx[i] = 0.0
        for b in range(m):
            acc = 0.0
            for c in range(nc):
                j = int(W[z, c])
                acc += P[i, j] * H[b, j]
            W[i, b] = acc
    for a in range(m):
        for b in range(m):
            acc = 0.0
            for c in range(nc):
                j = int(W[z, c])
                acc += H[a, j] * W[j, b]
            W[o + m + a, b] = acc
    # S = H P Hᵀ + R, its factor, the NIS and the gate; a second pass re-forms and
    # re-factors S when the soft gate scales R.  One exit, and ``used`` tested inside the
    # loops below rather than returning early: inlined, an early return or a second call
    # of a helper would leave the arrays dying at several places, and numba would then
    # keep them reference-counted (two atomic operations per array and call).
    used, nis, scale = True, math.nan, 1.0
    for rescale in range(2):
        _form_s(r, scale, W, n, m)
        ok = W[o, 0] > 0.0 if m == 1 else _cholesky(W, o, m)
        if rescale == 1:
            if m > 1 and not ok:
                used, nis, scale = False, math.nan, math.inf
            break
        used = ok
        if m == 1:
            nis = nu[0] * nu[0] / W[o, 0] if used else math.nan
        else:
            nis = _nis(nu, W, o, m, y) if used else math.nan
        scale = 1.0 if used else math.inf
        if used and hard:
            used = nis <= gate
        elif used:
            scale = gate_scale(nis, gate)
        if not (used and scale > 1.0):
            break
    # K = U S⁻¹ row by row (L Lᵀ kᵢ = uᵢ), zeroed rows; δx = K ν
    for i in range(n):
        if not used:
            continue
        if z0 <= i < z1:
            for b in range(m):
                W[n + i, b] = 0.0
            continue
        if m == 1:
            W[n + i, 0] = W[i, 0] / W[o, 0]
        else:
            for a in range(m):
                v = W[i, a]
                for k in range(a):
                    v -= W[o + a, k] * W[n + i, k]
                W[n + i, a] = v * W[o + a, a]
            for a in range(m - 1, -1, -1):
                v = W[n + i, a]
                for k in range(a + 1, m):
                    v -= W[o + k, a] * W[n + i, k]
                W[n + i, a] = v * W[o + a, a]
        acc = 0.0
        for b in range(m):
            acc += W[n + i, b] * nu[b]
        dx[i] = acc
    # Joseph form without forming I − K H (P symmetric, so H P = Uᵀ):
    # T = (I − K H) P = P − K Uᵀ,  V = T Hᵀ = U − K (H P Hᵀ),
    # P⁺ = T (I − K H)ᵀ + K R Kᵀ = P − K Uᵀ − V Kᵀ + K R Kᵀ  (upper triangle, mirrored)
    for i in range(n):
        if not used:
            continue
        for b in range(m):
            acc = W[i, b]
            for a in range(m):
                acc -= W[n + i, a] * W[o + m + a, b]
            W[2 * n + i, b] = acc
    for i in range(n):
        if not used:
            continue
        for j in range(i, n):
            acc = 0.0
            for b in range(m):
                acc += W[n + i, b] * (r[b] * scale * W[n + j, b] - W[j, b]) \
                    - W[2 * n + i, b] * W[n + j, b]
            P[i, j] += acc
            P[j, i] = P[i, j]
    return used, nis, scale


@njit(cache=True)
def cov_predict(P, F, dt, W):
    """``P ← Φ P Φᵀ``, ``Φ = I + F dt``, in place (exactly symmetric); ``W`` (n, n) work."""
    cov_predict_n(P, F, dt, W, P.shape[0])


@njit(cache=True, inline="always")
def cov_predict_n(P, F, dt, W, n):
    """:func:`cov_predict` for n states.  Zeros of F are skipped (two thirds of the INS
    error Jacobian)."""
    for i in range(n):  # W = Φ P = P + (F dt) P
        for j in range(n):
            W[i, j] = P[i, j]
        for k in range(n):
            f = F[i, k]
            if f != 0.0:
                f *= dt
                for j in range(n):
                    W[i, j] += f * P[k, j]
    for i in range(n):  # P = W Φᵀ = W + W (F dt)ᵀ, upper triangle, then mirrored
        for j in range(i, n):
            P[i, j] = W[i, j]
    for j in range(n):
        for k in range(n):
            f = F[j, k]
            if f != 0.0:
                f *= dt
                for i in range(j + 1):
                    P[i, j] += W[i, k] * f
    for i in range(n):
        for j in range(i + 1, n):
            P[j, i] = P[i, j]


@njit(cache=True, inline="always")
def cov_predict_shear(P, M, n1):
    """``P ← Φ P Φᵀ`` for ``Φ = [[I, M], [0, I]]`` (blocks n1 and n − n1), in place and
    exactly symmetric; reads the upper blocks of P only.  No work array: with
    ``B' = B + M D`` the new ``A`` is ``A + M Bᵀ + B' Mᵀ``."""
    cov_predict_shear_n(P, M, n1, P.shape[0])


@njit(cache=True, inline="always")
def cov_predict_shear_n(P, M, n1, n):
    """:func:`cov_predict_shear` for n states (literal sizes: unrolled loops)."""
    n2 = n - n1
    for i in range(n1):  # A += M Bᵀ (before B changes)
        for j in range(n1):
            acc = 0.0
            for k in range(n2):
                acc += M[i, k] * P[j, n1 + k]
            P[i, j] += acc
    for i in range(n1):  # B ← B + M D
        for j in range(n2):
            acc = 0.0
            for k in range(n2):
                acc += M[i, k] * P[n1 + k, n1 + j]
            P[i, n1 + j] += acc
    for i in range(n1):  # A += B' Mᵀ
        for j in range(n1):
            acc = 0.0
            for k in range(n2):
                acc += P[i, n1 + k] * M[j, k]
            P[i, j] += acc
    for i in range(n1):
        for j in range(i + 1, n1):
            a = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = a
            P[j, i] = a
        for j in range(n1, n):
            P[j, i] = P[i, j]
