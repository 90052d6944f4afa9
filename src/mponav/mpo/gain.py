"""Model Predictive Observer gain: continuous-time MPC of the dual system (paper eq. 16-55).

For ``x' = F x``, ``y = H x`` the observer gain is the transpose of the receding-horizon
controller gain of the dual system ``x' = A x + B u`` with ``A = Fᵀ``, ``B = Hᵀ`` (METHOD §5),
process-noise weight ``Q`` as state weight and measurement-noise weight ``R`` as control
weight.  Each control channel ``j`` is ``u_j(τ) = l_j(τ)ᵀ η_j`` with an orthonormal basis
``l_j(τ) = expm(A_j τ) l0_j`` (:mod:`mponav.mpo.kautz`), so

    J(η) = ∫₀^Tp xᵀQx + uᵀRu dτ = ηᵀ Ω η + 2 ηᵀ Ψ x0 + x0ᵀ W_xx x0,
    η = -Ω⁻¹ Ψ x0,   K = L(0)ᵀ Ω⁻¹ Ψ,   observer gain L = Kᵀ        (eq. 52-55)

Exact Gramian.  With ``ζ_j(τ) = expm(A_jᵀ τ) η_j`` (so ``u = C_u ζ``, ``C_u = blkdiag(l0_jᵀ)``)
the augmented system ``z = [x; ζ]``, ``z' = M z``,

    M = [[A, B C_u], [0, A_ζ]],  A_ζ = blkdiag(A_jᵀ),  Q_a = blkdiag(Q, C_uᵀ R C_u),

has ``J = z0ᵀ W(Tp) z0`` with ``W(T) = ∫₀^T e^{Mᵀτ} Q_a e^{Mτ} dτ``; hence
``Ω = W_ζζ`` (it contains ``R_L = ∫₀^Tp L R Lᵀ``, the finite-horizon integral) and
``Ψ = W_ζx``.  W is computed by Van Loan's block exponential on a short interval
``h = Tp / 2^k`` (one ``scipy.linalg.expm``) and k doublings
``W(2h) = W(h) + e^{Mᵀh} W(h) e^{Mh}``, ``e^{2Mh} = (e^{Mh})²`` — accurate for horizons of
hundreds of time constants, where Van Loan over the whole horizon overflows.

Exponential data weighting (``alpha`` > 0, METHOD §6): cost weight ``e^{-2ατ}`` is the
unweighted problem for ``A - αI`` with state weight ``Q + 2αP`` (P the dual LQR Riccati
solution), which keeps the LQR answer at infinite horizon, and basis poles shifted by
``-α``.  It is what makes long horizons usable for open-loop unstable models.  It is not
neutral at finite horizon: along any trajectory of the weighted problem
``J = x0ᵀPx0 - x(Tp)ᵀP x(Tp) + ∫ ‖u - u_LQR‖²_R`` with ``x(Tp)`` damped by ``e^{-α Tp}``, so
the gain approaches Kalman–Bucy as ``α Tp`` grows, even for short ``Tp``.

Short horizons.  As ``Tp → 0`` the gain vanishes like ``Tp``: ``L ≈ Tp Q Hᵀ R⁻¹`` (½ of it
with one term per channel).  So no horizon-independent stability guarantee exists: for an
unstable F a short enough horizon gives an unstable observer whatever ``alpha`` (a larger
``alpha`` lowers that horizon), and for a non-normal marginally stable F the first-order
shift ``-Tp wᴴQHᵀR⁻¹Hv / wᴴv`` of a zero eigenvalue can be positive.  Stable F, normal
marginal F with isotropic Q, and the attitude/gyro-bias model stay stable (tested).

Solving Ω.  Ω is scaled symmetrically to unit diagonal (Jacobi), factored by Cholesky and its
1-norm condition number estimated (LAPACK ``dpocon``).  If the factorisation fails or the
condition exceeds ``cond_max`` (default 1e12) — typically short horizons with many terms,
where the basis functions are nearly dependent on [0, Tp] — the gain is computed with
Tikhonov regularisation on the relative scale: ``Ω_s + δ I`` with ``δ = ‖Ω_s‖₁ / cond_max``
(``‖Ω_s‖₁ ≥ λ_max``, so the regularised condition is at most about ``cond_max``), and an
:class:`IllConditionedOmegaWarning` is issued; ``ill_conditioned="raise"`` refuses instead (:class:`IllConditionedOmegaError`).
This does not spoil the gain: only ``u(0) = C_u η`` is used, and the directions of η that Ω
cannot resolve are inputs that are tiny on [0, Tp], hence tiny at τ = 0.  Checked against
60-digit arithmetic: with cond(Ω) up to 1e64 the regularised gain is within ~1e-6–1e-5
relative (tests/test_observer_gain.py).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from functools import lru_cache
from numbers import Real

import numpy as np
import scipy.linalg as sla
from scipy.linalg.lapack import dpocon

from mponav.errors import MponavError
from mponav.mpo.kautz import (
    OrthonormalBasis,
    _build_from_terms,
    _check_n_terms,
    _terms_from_sections,
    parse_pole_sections,
)

__all__ = [
    "DEFAULT_COND_MAX",
    "IllConditionedOmegaError",
    "IllConditionedOmegaWarning",
    "discrete_gain",
    "dual_lqr",
    "kalman_bucy_gain",
    "observer_gain",
    "predictive_control_gain",
    "predictive_gramian",
]

#: Condition number of the (Jacobi-scaled) Ω above which it is regularised or refused.
DEFAULT_COND_MAX = 1e12

# Short Van Loan interval: ‖M h‖₁ ≤ this.  expm's cost here is dominated by its linear solve,
# not by the Padé degree, so a moderate interval (fewer doublings) is cheapest; accuracy is
# the same (checked against smaller intervals to ~1e-15 relative).
_THETA = 1.0
# Stop doubling once ‖e^{Mh}‖ is this small: the remaining terms are below rounding
# (‖Φ_{j+1}‖ ≤ ‖Φ_j‖²) and tiny Φ would otherwise reach subnormal numbers (very slow).
_PHI_NEGLIGIBLE = 1e-9


class IllConditionedOmegaWarning(RuntimeWarning):
    """Ω was too ill-conditioned for a plain solve and has been regularised."""


class IllConditionedOmegaError(MponavError, np.linalg.LinAlgError):
    """Ω too ill-conditioned and ``ill_conditioned="raise"`` was requested."""


# --------------------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------------------


def _as_matrix(X, name: str) -> np.ndarray:
    X = np.asarray(X, dtype=float)
    if X.ndim != 2:
        raise ValueError(f"{name}: must be a 2-D matrix, got shape {X.shape}")
    if not np.all(np.isfinite(X)):
        raise ValueError(f"{name}: must be finite")
    return X


def _check_psd(Q: np.ndarray, n: int, name: str, definite: bool) -> np.ndarray:
    if Q.shape != (n, n):
        raise ValueError(f"{name}: must be {n}x{n}, got shape {Q.shape}")
    kind = "positive definite" if definite else "positive semi-definite"
    dg = np.diag(Q)
    if not np.any(Q - np.diag(dg)):  # diagonal: the common case, no decomposition needed
        if (definite and np.all(dg > 0)) or (not definite and np.all(dg >= 0)):
            return Q
        raise ValueError(f"{name}: must be symmetric {kind}, smallest diagonal {dg.min():.3g}")
    scale = np.max(np.abs(Q))
    if np.max(np.abs(Q - Q.T)) > 1e-10 * scale:
        raise ValueError(f"{name}: must be symmetric")
    Q = 0.5 * (Q + Q.T)
    ev = np.linalg.eigvalsh(Q)
    if (definite and ev[0] <= 0.0) or (not definite and ev[0] < -1e-10 * scale):
        raise ValueError(f"{name}: must be symmetric {kind}, smallest eigenvalue {ev[0]:.3g}")
    return Q


def _check_horizon(horizon) -> float:
    if isinstance(horizon, bool) or not isinstance(horizon, (Real, np.floating, np.integer)):
        raise ValueError(f"horizon: must be a finite number > 0, got {horizon!r}")
    h = float(horizon)
    if not (np.isfinite(h) and h > 0.0):
        raise ValueError(f"horizon: must be a finite number > 0, got {horizon!r}")
    return h


def _check_alpha(alpha) -> float:
    if isinstance(alpha, bool) or not isinstance(alpha, (Real, np.floating, np.integer)):
        raise ValueError(f"alpha: must be a finite number >= 0 [1/s], got {alpha!r}")
    a = float(alpha)
    if not (np.isfinite(a) and a >= 0.0):
        raise ValueError(f"alpha: must be a finite number >= 0 [1/s], got {alpha!r}")
    return a


def _validate_system(F, H, Q, R):
    F = _as_matrix(F, "F")
    if F.shape[0] != F.shape[1]:
        raise ValueError(f"F: must be square, got shape {F.shape}")
    n = F.shape[0]
    H = _as_matrix(H, "H")
    if H.shape[1] != n:
        raise ValueError(f"H: must have {n} columns (the states of F), got shape {H.shape}")
    m = H.shape[0]
    Q = _check_psd(_as_matrix(Q, "Q"), n, "Q", definite=False)
    R = _check_psd(_as_matrix(R, "R"), m, "R", definite=True)
    return F, H, Q, R


# --------------------------------------------------------------------------------------
# LQR / Kalman–Bucy
# --------------------------------------------------------------------------------------


def dual_lqr(F, H, Q, R) -> tuple[np.ndarray, np.ndarray]:
    """Dual LQR of ``(Fᵀ, Hᵀ, Q, R)``: ``(P, closed_loop_poles)``.

    ``P`` solves ``F P + P Fᵀ - P Hᵀ R⁻¹ H P + Q = 0`` (the Kalman–Bucy filter Riccati
    equation), the poles are the eigenvalues of ``Fᵀ - Hᵀ R⁻¹ H P`` (those of ``F - P Hᵀ R⁻¹ H``),
    sorted slowest first (largest real part; a pair as ``p, p̄`` with Im p > 0).
    Raises ValueError naming ``H`` when there is no stabilising solution
    ((F, H) not detectable, or modes of F on the imaginary axis not excited by Q).
    """
    F, H, Q, R = _validate_system(F, H, Q, R)
    return _dual_lqr(F, H, Q, R)


def _dual_lqr(F, H, Q, R):
    msg = (
        "H: the dual LQR Riccati equation has no stabilising solution: (F, H) must be "
        "detectable (and modes of F on the imaginary axis excited by Q); pass poles= "
        "explicitly to skip it"
    )
    try:
        P = sla.solve_continuous_are(F.T, H.T, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValueError(f"{msg} ({exc})") from None
    if not np.all(np.isfinite(P)):
        raise ValueError(msg)
    P = 0.5 * (P + P.T)
    K = sla.cho_solve(sla.cho_factor(R), H @ P)  # R⁻¹ H P
    ev = np.linalg.eigvals(F.T - H.T @ K)
    if np.any(ev.real >= -1e-12 * max(1.0, np.max(np.abs(ev)))):
        raise ValueError(f"{msg} (closed-loop eigenvalues {ev})")
    # Slowest first; within a pair the member with Im > 0 first; ties keep a fixed order.
    order = np.lexsort((-ev.imag, -ev.real))
    return P, ev[order]


def kalman_bucy_gain(F, H, Q, R) -> np.ndarray:
    """Steady-state Kalman–Bucy gain ``P Hᵀ R⁻¹`` (n×m), the MPO gain's long-horizon limit."""
    F, H, Q, R = _validate_system(F, H, Q, R)
    P, _ = _dual_lqr(F, H, Q, R)
    return sla.cho_solve(sla.cho_factor(R), H @ P).T


# --------------------------------------------------------------------------------------
# exact finite-horizon Gramian
# --------------------------------------------------------------------------------------


def _finite_gramian(M: np.ndarray, Qa: np.ndarray, T: float) -> tuple[np.ndarray, int]:
    """``∫₀^T e^{Mᵀτ} Qa e^{Mτ} dτ`` by Van Loan on ``T/2^k`` plus k doublings."""
    d = M.shape[0]
    norm_M = np.max(np.sum(np.abs(M), axis=0))  # 1-norm
    k = 0
    if norm_M * T > _THETA:
        k = int(np.ceil(np.log2(norm_M * T / _THETA)))
    h = T / 2.0**k
    # W is linear in Qa: normalise it so that its size does not drive expm's scaling.
    q = np.max(np.abs(Qa))
    q = q if q > 0 else 1.0
    C = np.zeros((2 * d, 2 * d))
    C[:d, :d] = -M.T * h
    C[:d, d:] = Qa * (h / q)
    C[d:, d:] = M * h
    E = sla.expm(C)
    Phi = E[d:, d:]
    W = Phi.T @ E[:d, d:]
    done = 0
    for _ in range(k):
        W = W + Phi.T @ W @ Phi
        Phi = Phi @ Phi
        done += 1
        if d * np.abs(Phi).max() < _PHI_NEGLIGIBLE:  # bounds both ‖Φ‖₁ and ‖Φ‖∞
            break  # W(T) = W(2^done h) to rounding (stable M)
    W = 0.5 * (W + W.T) * q
    return W, done


def _assemble(A, B, Q, R, bases: Sequence[OrthonormalBasis]):
    n = A.shape[0]
    sizes = [b.n_terms for b in bases]
    p = int(sum(sizes))
    m = len(bases)
    Cu = np.zeros((m, p))
    Az = np.zeros((p, p))
    o = 0
    for j, b in enumerate(bases):
        Cu[j, o : o + sizes[j]] = b.l0
        Az[o : o + sizes[j], o : o + sizes[j]] = b.A.T
        o += sizes[j]
    d = n + p
    M = np.zeros((d, d))
    M[:n, :n] = A
    M[:n, n:] = B @ Cu
    M[n:, n:] = Az
    Qa = np.zeros((d, d))
    Qa[:n, :n] = Q
    Qa[n:, n:] = Cu.T @ R @ Cu
    return M, Qa, Cu


def predictive_gramian(A, B, Q, R, bases: Sequence[OrthonormalBasis], horizon: float):
    """Exact ``(Ω, Ψ, R_L)`` of the basis-parameterised MPC of ``x' = A x + B u``.

    ``Ω = ∫₀^T φQφᵀ dτ + R_L`` (p×p), ``Ψ = ∫₀^T φ Q e^{Aτ} dτ`` (p×n),
    ``R_L = ∫₀^T L(τ) R L(τ)ᵀ dτ`` with ``L(τ) = blkdiag(l_j(τ))`` (p×m) and
    ``φ(τ)ᵀ = ∫₀^τ e^{A(τ-γ)} B L(γ)ᵀ dγ`` (eq. 48).  No input validation (fast path).
    """
    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    M, Qa, _Cu = _assemble(
        A, np.asarray(B, float), np.asarray(Q, float), np.asarray(R, float), bases
    )
    W, _ = _finite_gramian(M, Qa, float(horizon))
    Omega = W[n:, n:]
    Psi = W[n:, :n]
    # R_L alone is the Gramian of the basis part (A_ζ, C_uᵀ R C_u): independent of A.
    RL, _ = _finite_gramian(M[n:, n:], Qa[n:, n:], float(horizon))
    return Omega, Psi, RL


def _solve_omega(Omega, rhs, cond_max: float, ill_conditioned: str, stacklevel: int = 3):
    """Solve ``Ω X = rhs`` with Jacobi scaling + Cholesky; regularise or raise if needed."""
    dg = np.diag(Omega)
    if np.any(dg <= 0) or not np.all(np.isfinite(Omega)):
        s = np.ones_like(dg)
    else:
        s = 1.0 / np.sqrt(dg)
    Os = Omega * s[:, None] * s[None, :]
    anorm = float(np.max(np.sum(np.abs(Os), axis=0)))  # 1-norm, for dpocon
    cond = np.inf
    c = None
    try:
        c = sla.cho_factor(Os, lower=False, check_finite=False)
        rcond, info = dpocon(c[0], anorm)  # c is the upper factor
        cond = 1.0 / rcond if (info == 0 and rcond > 0) else np.inf
    except np.linalg.LinAlgError:
        c = None
    delta = 0.0
    if c is None or not cond <= cond_max:
        if ill_conditioned == "raise":
            raise IllConditionedOmegaError(
                f"Omega: condition number {cond:.3g} exceeds cond_max={cond_max:.3g}; "
                "use a longer horizon, fewer n_terms, or ill_conditioned='regularize'"
            )
        warnings.warn(
            f"Omega: condition number {cond:.3g} exceeds cond_max={cond_max:.3g}; "
            "regularised (Tikhonov, delta = ||Omega_s||_1/cond_max after unit-diagonal scaling)"
            " - expected for horizons short against the basis time constants with many terms",
            IllConditionedOmegaWarning,
            stacklevel=stacklevel,
        )
        delta = anorm / cond_max  # ‖Ω_s‖₁ ≥ λ_max(Ω_s) ≥ 1 (unit diagonal)
        c = sla.cho_factor(Os + delta * np.eye(Os.shape[0]), lower=False, check_finite=False)
    X = s[:, None] * sla.cho_solve(c, s[:, None] * rhs, check_finite=False)
    return X, cond, delta


def predictive_control_gain(
    A,
    B,
    Q,
    R,
    bases: Sequence[OrthonormalBasis],
    *,
    horizon: float,
    cond_max: float = DEFAULT_COND_MAX,
    ill_conditioned: str = "regularize",
    return_info: bool = False,
):
    """Receding-horizon gain K (m×n), ``u = -K x``, of the basis-parameterised CT-MPC.

    Low-level fast path: no validation, no Riccati equation, no weighting.  ``bases`` is one
    :class:`OrthonormalBasis` per input channel (len m).  For the observer call it with
    ``A = Fᵀ - αI``, ``B = Hᵀ``, ``Q + 2αP``, ``R`` and bases whose poles are already shifted
    by ``-α``, then transpose (that is what :func:`observer_gain` does).

    ``return_info=True`` gives ``(K, info)`` with ``cond_Omega`` (condition number of the
    unit-diagonal-scaled Ω: LAPACK 1-norm estimate after Cholesky, inf when Ω is not
    positive definite in floating point; the value before any regularisation), ``regularized``,
    ``tikhonov_delta``, ``n_doublings``, ``Omega``, ``Psi``.
    """
    if ill_conditioned not in ("regularize", "raise"):
        raise ValueError(
            f"ill_conditioned: must be 'regularize' or 'raise', got {ill_conditioned!r}"
        )
    return _predictive_gain(
        A, B, Q, R, bases, float(horizon), cond_max, ill_conditioned, return_info, stacklevel=4
    )


def _predictive_gain(A, B, Q, R, bases, T, cond_max, ill_conditioned, return_info, stacklevel):
    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    M, Qa, Cu = _assemble(
        A, np.asarray(B, float), np.asarray(Q, float), np.asarray(R, float), bases
    )
    W, k = _finite_gramian(M, Qa, T)
    Omega = W[n:, n:]
    Psi = W[n:, :n]
    # K = C_u Ω⁻¹ Ψ = (Ω⁻¹ C_uᵀ)ᵀ Ψ: m right-hand sides instead of n.
    Y, cond, delta = _solve_omega(Omega, Cu.T, cond_max, ill_conditioned, stacklevel)
    K = Y.T @ Psi
    if not return_info:
        return K
    info = {
        "cond_Omega": cond,
        "regularized": delta > 0,
        "tikhonov_delta": delta,
        "n_doublings": k,
        "Omega": Omega,
        "Psi": Psi,
    }
    return K, info


# --------------------------------------------------------------------------------------
# the observer gain
# --------------------------------------------------------------------------------------


@lru_cache(maxsize=64)
def _cached_basis(sections: tuple, n_terms: int, alpha: float) -> OrthonormalBasis:
    """Basis for given sections, shifted by -alpha; cached (recomputes reuse the pole set)."""
    b = _build_from_terms(_terms_from_sections(sections, n_terms) - alpha)
    for arr in (b.A, b.l0, b.poles):
        arr.setflags(write=False)  # shared between calls
    return b


def _channel_poles(poles, m: int) -> list | None:
    """``None`` | one 1-D pole list for all channels | a sequence of m 1-D lists."""
    if poles is None:
        return None
    if isinstance(poles, (list, tuple)) and len(poles) > 0 and all(np.ndim(e) == 1 for e in poles):
        if len(poles) != m:
            raise ValueError(
                f"poles: per-channel pole lists must number m={m} (outputs of H), got {len(poles)}"
            )
        return [parse_pole_sections(e, name=f"poles[{j}]") for j, e in enumerate(poles)]
    arr = np.asarray(poles)
    if arr.ndim == 2:
        if arr.shape[0] != m:
            raise ValueError(f"poles: a 2-D pole array needs m={m} rows, got {arr.shape}")
        return [parse_pole_sections(e, name=f"poles[{j}]") for j, e in enumerate(arr)]
    sec = parse_pole_sections(poles, name="poles")
    return [sec] * m


def _channel_terms(n_terms, m: int) -> list[int]:
    if isinstance(n_terms, (list, tuple, np.ndarray)):
        if len(n_terms) != m:
            raise ValueError(f"n_terms: per-channel counts must number m={m}, got {len(n_terms)}")
        return [_check_n_terms(v, name=f"n_terms[{j}]") for j, v in enumerate(n_terms)]
    return [_check_n_terms(n_terms)] * m


def observer_gain(
    F,
    H,
    Q,
    R,
    *,
    horizon: float,
    n_terms: int | Sequence[int],
    alpha: float = 0.0,
    poles=None,
    P_lqr=None,
    cond_max: float = DEFAULT_COND_MAX,
    ill_conditioned: str = "regularize",
    return_info: bool = False,
):
    """Model Predictive Observer gain L (n×m) for ``x' = F x``, ``y = H x`` (eq. 52-55).

    The observer is ``x̂' = F x̂ + L (y - H x̂)`` (or its nonlinear form).  L is the
    transpose of the receding-horizon gain of the dual MPC over ``[0, horizon]`` with
    ``n_terms`` orthonormal functions per output channel (m channels → Σ N_j parameters).

    Parameters
    ----------
    F : (n, n) error-state (or linear) dynamics.
    H : (m, n) measurement matrix.
    Q : (n, n) symmetric PSD process-noise weight (state weight of the dual problem).
    R : (m, m) symmetric PD measurement-noise weight (control weight); for sampled
        measurements with covariance ``R_d`` at interval ``dt`` use ``R_d * dt``.
    horizon : Tp [s], finite > 0.
    n_terms : N per channel (int), or a sequence of m ints.
    alpha : exponential data weighting [1/s], ``>= 0``: cost ``e^{-2ατ}``, implemented as
        ``A = Fᵀ - αI``, ``Q + 2αP`` and basis poles shifted by ``-α`` (needs P, so a
        Riccati solve unless ``P_lqr`` is given).  Use ``alpha > max Re λ(F)`` for unstable F.
    poles : ``None`` (default: the n closed-loop eigenvalues of the dual LQR, slowest first,
        cycled to ``n_terms``), one pole list for every channel, or a sequence of m lists.
        Poles are for the *unweighted* problem (Re < 0, closed under conjugation); they are
        shifted by ``-alpha`` here.
    P_lqr : optional precomputed dual LQR Riccati solution (only used when ``alpha > 0``),
        to skip the Riccati solve when ``poles`` is given too.
    cond_max : threshold on the condition number of the Jacobi-scaled Ω (default 1e12).
    ill_conditioned : ``"regularize"`` (default: Tikhonov ``δ = ‖Ω_s‖₁/cond_max`` on the
        unit-diagonal Ω, with an :class:`IllConditionedOmegaWarning`) or ``"raise"``
        (:class:`IllConditionedOmegaError`).  Expected for horizons short compared with the
        basis time constants when ``n_terms`` is large; the gain stays accurate (module doc).
    return_info : also return a dict with ``cond_Omega``, ``regularized``,
        ``tikhonov_delta``, ``poles`` (per-channel term poles actually used, shifted),
        ``lqr_poles`` (unshifted default poles or None), ``P_lqr`` (or None),
        ``alpha``, ``horizon``, ``n_doublings``, ``Omega``, ``Psi``, ``bases``.

    Raises
    ------
    ValueError naming the argument for bad shapes/values, unstable or non-conjugate poles,
    non-symmetric/indefinite Q or R, and (when the Riccati equation is needed) an
    undetectable (F, H).
    """
    F, H, Q, R = _validate_system(F, H, Q, R)
    n, m = F.shape[0], H.shape[0]
    T = _check_horizon(horizon)
    a = _check_alpha(alpha)
    terms = _channel_terms(n_terms, m)
    sections = _channel_poles(poles, m)
    if ill_conditioned not in ("regularize", "raise"):
        raise ValueError(
            f"ill_conditioned: must be 'regularize' or 'raise', got {ill_conditioned!r}"
        )
    if not (isinstance(cond_max, Real) and cond_max > 1):
        raise ValueError(f"cond_max: must be a number > 1, got {cond_max!r}")

    P = None
    lqr_poles = None
    if P_lqr is not None:
        P = _check_psd(_as_matrix(P_lqr, "P_lqr"), n, "P_lqr", definite=False)
    if sections is None or (a > 0 and P is None):
        P, lqr_poles = _dual_lqr(F, H, Q, R)
        if sections is None:
            sections = [parse_pole_sections(lqr_poles, name="poles")] * m

    bases = [_cached_basis(tuple(sec), N, a) for sec, N in zip(sections, terms)]

    A = F.T - a * np.eye(n) if a > 0 else F.T
    Qw = Q + 2.0 * a * P if a > 0 else Q
    K, info = _predictive_gain(
        A, H.T, Qw, R, bases, T, cond_max, ill_conditioned, True, stacklevel=4
    )
    L = K.T
    if not return_info:
        return L
    info.update(
        poles=[b.poles for b in bases],
        lqr_poles=lqr_poles,
        P_lqr=P,
        alpha=a,
        horizon=T,
        bases=bases,
    )
    return L, info


# --------------------------------------------------------------------------------------
# discrete-time use
# --------------------------------------------------------------------------------------


def discrete_gain(L, dt: float, H=None) -> np.ndarray:
    """Per-sample correction gain from the continuous gain L for a sample interval ``dt``.

    Noise mapping: a sampled measurement with covariance ``R_d`` every ``dt`` corresponds to
    the continuous density ``R_c = R_d · dt``; design L with ``R_c``.

    * ``H is None``: first order, ``K = L · dt`` (good while ``‖L H‖ dt ≪ 1``).
    * ``H`` given: the exact, saturating form ``K = φ₁(-L H dt) L dt`` with
      ``φ₁(X) = X⁻¹(e^X - I)``: the correction ODE ``x̂' = L (y - H x̂)`` integrated over
      ``dt`` with y held, so ``I - K H = e^{-L H dt}`` (never over-corrects: as ``dt`` grows
      ``K H`` tends to a projection instead of growing without bound).  Computed as a block
      of ``expm([[-L H dt, L dt], [0, 0]])``.
    """
    L = _as_matrix(L, "L")
    dt_ = float(dt)
    if not (np.isfinite(dt_) and dt_ > 0):
        raise ValueError(f"dt: must be a finite number > 0, got {dt!r}")
    if H is None:
        return L * dt_
    H = _as_matrix(H, "H")
    n, m = L.shape
    if H.shape != (m, n):
        raise ValueError(f"H: must be {m}x{n} to match L {L.shape}, got {H.shape}")
    Z = np.zeros((n + m, n + m))
    Z[:n, :n] = -(L @ H) * dt_
    Z[:n, n:] = L * dt_
    return sla.expm(Z)[:n, n:]
