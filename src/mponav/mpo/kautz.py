"""Orthonormal basis functions on [0, ∞): Laguerre, Kautz and their generalisation.

The basis is a vector of N real functions ``l(τ) = expm(A τ) @ l0`` with
``∫₀^∞ l(τ) l(τ)ᵀ dτ = I`` (paper eq. 37-41: the impulse response of the Kautz network's
state, ``K(t) = C_k F(t)`` with ``C_k = I``).  A realisation has this property exactly when
its controllability Gramian is the identity, i.e. ``A + Aᵀ + l0 l0ᵀ = 0``.

Construction used here (Takenaka–Malmquist cascade, a.k.a. generalised orthonormal basis
functions): a chain of first-order sections for real poles and second-order sections for
complex-conjugate pairs, each an all-pass (inner) function in balanced form.  Every section
``i`` has ``A_i + A_iᵀ + b_i b_iᵀ = 0``, ``D_i = 1``, ``c_i = -b_iᵀ``; in cascade the whole
realisation satisfies ``A + Aᵀ + l0 l0ᵀ = 0`` by construction, so no Lyapunov solve (and no
loss of accuracy for many repeated poles) is needed:

* real pole ``-a`` (a > 0): ``A_i = [-a]``, ``b_i = [√(2a)]`` — with one repeated real pole this
  is the Laguerre network ``√(2a)/(s+a) · ((s-a)/(s+a))^k``;
* pair ``-σ ± jω_d`` (σ > 0): ``A_i = [[-2σ, -ω₀], [ω₀, 0]]``, ``b_i = [2√σ, 0]`` with
  ``ω₀ = |p|``; the two functions are ``2√σ s/(s²+2σs+ω₀²)`` and ``2√σ ω₀/(s²+2σs+ω₀²)``
  times the all-pass of the preceding sections — the Kautz functions (the paper's eq. 37
  is another orthonormal pair spanning the same space);
* coupling: ``A[i, j] = -b_i b_jᵀ`` for section i after section j.

Pole lists and term counts.  Poles are s-plane locations (strictly negative real part),
closed under conjugation (each complex pole appears with its conjugate, same multiplicity).
If the list has fewer terms than ``n_terms`` (a real pole gives one term, a pair two), the
sections are repeated cyclically in the given order — the usual Laguerre/Kautz
generalisation (a repeated pole adds ``τ^k e^{pτ}`` terms to the span).  If the count ends
halfway through a complex pair, the last term uses the real pole ``-|p|`` (same natural
frequency) so that the realisation stays real and N×N.  With fewer terms than poles only the
first sections are used (the observer's default pole order is slowest first).

``balanced_basis(A, b)`` gives the other route for any controllable realisation: solve the
Lyapunov equation for its Gramian and transform it to the identity.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.linalg as sla

__all__ = [
    "OrthonormalBasis",
    "balanced_basis",
    "kautz_basis",
    "laguerre_basis",
    "orthonormal_basis",
    "parse_pole_sections",
]

# Relative tolerance for "this pole is real" and "these two poles are conjugate".
_CONJ_RTOL = 1e-9


@dataclass(frozen=True)
class OrthonormalBasis:
    """``l(τ) = expm(A τ) @ l0``, orthonormal on [0, ∞).

    Attributes
    ----------
    A : (N, N) float array, Hurwitz.
    l0 : (N,) float array, ``l(0)``.
    poles : (N,) complex array, the pole of each term in order (a pair contributes its
        two members), i.e. the eigenvalues of ``A`` with multiplicity.
    """

    A: np.ndarray
    l0: np.ndarray
    poles: np.ndarray

    @property
    def n_terms(self) -> int:
        return int(self.l0.shape[0])

    def evaluate(self, tau) -> np.ndarray:
        """``l(τ)`` on a grid: array of shape ``tau.shape + (N,)`` (τ ≥ 0 expected)."""
        tau = np.asarray(tau, dtype=float)
        E = sla.expm(tau.reshape(-1, 1, 1) * self.A)
        return (E @ self.l0).reshape(tau.shape + (self.n_terms,))

    def gramian(self, horizon: float = np.inf) -> np.ndarray:
        """``∫₀^T l lᵀ dτ`` computed from the realisation (T = ∞ by default).

        The infinite integral solves ``A X + X Aᵀ + l0 l0ᵀ = 0`` (Lyapunov); the finite one is
        ``X - e^{AT} X e^{AᵀT}``.  For an exact construction X is I to rounding.
        """
        X = sla.solve_continuous_lyapunov(self.A, -np.outer(self.l0, self.l0))
        X = 0.5 * (X + X.T)
        if np.isinf(horizon):
            return X
        if not (np.isfinite(horizon) and horizon >= 0):
            raise ValueError(f"horizon: must be >= 0 (or inf), got {horizon!r}")
        E = sla.expm(self.A * horizon)
        G = X - E @ X @ E.T
        return 0.5 * (G + G.T)

    def shifted(self, alpha: float) -> OrthonormalBasis:
        """Basis with every pole moved by ``-alpha`` (``alpha >= 0``), same structure.

        Equals ``orthonormal_basis(poles - alpha, N)``: the real sections' ``b`` and the
        pairs' ``σ``, ``ω₀`` change, so the basis is rebuilt rather than ``A - αI``
        (which would break orthonormality).
        """
        return _build_from_terms(self.poles - alpha)


def parse_pole_sections(poles, name: str = "poles") -> list[complex]:
    """Group a pole list into sections, validated; returns one complex per section.

    A real section is a real number, a pair section the member with positive imaginary
    part.  Order: first appearance of either member.  Raises ValueError (naming ``name``)
    for non-finite values, an empty list, non-negative real parts or a list that is not
    closed under conjugation.
    """
    p = np.atleast_1d(np.asarray(poles, dtype=complex))
    if p.ndim != 1 or p.size == 0:
        raise ValueError(f"{name}: expected a non-empty 1-D list of poles, got shape {p.shape}")
    return list(_parse_sections(p.tobytes(), name))


@lru_cache(maxsize=256)
def _parse_sections(p_bytes: bytes, name: str) -> tuple[complex, ...]:
    """Cached core of :func:`parse_pole_sections` (gain recomputes reuse one pole set)."""
    p = np.frombuffer(p_bytes, dtype=complex)
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name}: poles must be finite, got {p}")
    if np.any(p.real >= 0):
        raise ValueError(
            f"{name}: every pole must have a strictly negative real part (stable), got {p}"
        )
    scale = np.abs(p)
    is_real = np.abs(p.imag) <= _CONJ_RTOL * scale
    used = np.zeros(p.size, dtype=bool)
    sections: list[complex] = []
    for i in range(p.size):
        if used[i]:
            continue
        used[i] = True
        if is_real[i]:
            sections.append(complex(p[i].real, 0.0))
            continue
        # Find the conjugate partner among the unused complex poles.
        cand = np.flatnonzero(~used & ~is_real)
        if cand.size:
            d = np.abs(p[cand] - np.conj(p[i]))
            j = cand[np.argmin(d)]
            if d.min() <= 1e-8 * scale[i]:
                used[j] = True
                q = p[i] if p[i].imag > 0 else p[j]
                sections.append(complex(q.real, abs(q.imag)))
                continue
        raise ValueError(
            f"{name}: not closed under complex conjugation: {p[i]} has no conjugate partner "
            f"(list {p})"
        )
    return tuple(sections)


def _terms_from_sections(sections: Sequence[complex], n_terms: int) -> np.ndarray:
    """Cycle the sections to exactly ``n_terms`` term poles (see module docstring)."""
    out: list[complex] = []
    k = 0
    while len(out) < n_terms:
        s = sections[k % len(sections)]
        k += 1
        if s.imag == 0.0:
            out.append(s)
        elif len(out) + 2 <= n_terms:
            out.extend([s, s.conjugate()])
        else:
            out.append(complex(-abs(s), 0.0))  # half a pair: real pole, same |p|
    return np.asarray(out, dtype=complex)


def _build_from_terms(terms: np.ndarray) -> OrthonormalBasis:
    """Cascade realisation from a term-pole list (pairs appear as consecutive p, p̄)."""
    N = terms.size
    l0 = np.zeros(N)
    S = np.zeros((N, N))  # skew part of the pair blocks
    i = 0
    while i < N:
        p = terms[i]
        if p.imag == 0.0:
            l0[i] = np.sqrt(-2.0 * p.real)
            i += 1
        else:
            sigma = -p.real
            w0 = abs(p)
            l0[i] = 2.0 * np.sqrt(sigma)
            S[i, i + 1] = -w0
            S[i + 1, i] = w0
            i += 2
    G = np.outer(l0, l0)
    # A + Aᵀ = -l0 l0ᵀ: lower triangle of -G, half its diagonal, plus the skew blocks.
    A = -np.tril(G, -1) - 0.5 * np.diag(np.diag(G)) + S
    return OrthonormalBasis(A=A, l0=l0, poles=terms.copy())


def _check_n_terms(n_terms, name: str = "n_terms") -> int:
    if isinstance(n_terms, (bool, np.bool_)) or not isinstance(n_terms, (int, np.integer)):
        raise ValueError(f"{name}: must be an integer >= 1, got {n_terms!r}")
    if n_terms < 1:
        raise ValueError(f"{name}: must be an integer >= 1, got {n_terms!r}")
    return int(n_terms)


def orthonormal_basis(poles, n_terms: int) -> OrthonormalBasis:
    """General orthonormal basis (Takenaka–Malmquist cascade) for a stable pole set.

    Parameters
    ----------
    poles : array-like of complex, s-plane poles with Re < 0, closed under conjugation.
        Repeated cyclically (by section) to reach ``n_terms``.
    n_terms : number of functions N >= 1.
    """
    n = _check_n_terms(n_terms)
    sections = parse_pole_sections(poles)
    return _build_from_terms(_terms_from_sections(sections, n))


def laguerre_basis(pole: float, n_terms: int) -> OrthonormalBasis:
    """Laguerre network: one real pole ``pole`` (< 0, s-plane) repeated ``n_terms`` times.

    ``l_k(s) = √(2a)/(s+a) · ((s-a)/(s+a))^{k-1}`` with ``a = -pole``.
    """
    p = np.asarray(pole)
    if p.ndim != 0 or np.iscomplexobj(p) and p.imag != 0:
        raise ValueError(f"pole: Laguerre needs one real pole, got {pole!r}")
    return orthonormal_basis([float(np.real(p))], n_terms)


def kautz_basis(pole: complex, n_terms: int) -> OrthonormalBasis:
    """Classic two-parameter Kautz network: the pair ``pole``, ``conj(pole)`` repeated.

    ``pole`` (Re < 0, Im ≠ 0) is one member of the pair; an odd ``n_terms`` ends with the
    real pole ``-|pole|`` (see module docstring).  For a mix of real poles and pairs (the
    paper's eq. 37) use :func:`orthonormal_basis`.
    """
    p = complex(pole)
    if p.imag == 0.0:
        raise ValueError(f"pole: Kautz needs a complex pole, got {pole!r} (use laguerre_basis)")
    return orthonormal_basis([p, p.conjugate()], n_terms)


def balanced_basis(A, b) -> OrthonormalBasis:
    """Orthonormal basis from any controllable realisation ``(A, b)`` with A Hurwitz.

    Solves ``A X + X Aᵀ + b bᵀ = 0``, factors ``X = S Sᵀ`` (Cholesky) and returns
    ``(S⁻¹ A S, S⁻¹ b)``, whose Gramian is I.  The span is that of the state impulse
    responses of ``(A, b)``.  Accuracy degrades with cond(X) (e.g. companion forms with many
    repeated poles); :func:`orthonormal_basis` has no such loss.
    """
    A = np.asarray(A, dtype=float)
    b = np.asarray(b, dtype=float).reshape(-1)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"A: must be square, got shape {A.shape}")
    if b.shape[0] != A.shape[0]:
        raise ValueError(f"b: length {b.shape[0]} does not match A ({A.shape[0]})")
    ev = np.linalg.eigvals(A)
    if np.any(ev.real >= 0):
        raise ValueError(f"A: must be Hurwitz (all eigenvalues Re < 0), got {ev}")
    X = sla.solve_continuous_lyapunov(A, -np.outer(b, b))
    X = 0.5 * (X + X.T)
    try:
        S = np.linalg.cholesky(X)
    except np.linalg.LinAlgError:
        raise ValueError("b: (A, b) is not controllable (Gramian not positive definite)") from None
    Ak = sla.solve_triangular(S, A @ S, lower=True)
    l0 = sla.solve_triangular(S, b, lower=True)
    return OrthonormalBasis(A=Ak, l0=l0, poles=np.sort_complex(ev))
