"""Orthonormal bases (Laguerre, Kautz, general cascade): paper eq. 37-41."""

import numpy as np
import pytest
import scipy.linalg as sla
from scipy.special import eval_laguerre

from mponav.mpo import (
    OrthonormalBasis,
    balanced_basis,
    kautz_basis,
    laguerre_basis,
    orthonormal_basis,
)

CASES = {
    "laguerre": lambda: laguerre_basis(-1.3, 8),
    "kautz_pair": lambda: kautz_basis(-0.4 + 2.0j, 8),
    "mixed": lambda: orthonormal_basis([-0.7, -0.3 + 1.1j, -0.3 - 1.1j, -2.5], 9),
    "repeated_mixed": lambda: orthonormal_basis(
        [-1.0, -1.0, -0.5 + 0.5j, -0.5 - 0.5j, -0.5 + 0.5j, -0.5 - 0.5j], 10
    ),
    "cut_pair": lambda: orthonormal_basis([-0.2 + 3.0j, -0.2 - 3.0j, -1.0], 6),
}


def _gauss_legendre_gram(basis: OrthonormalBasis, t_end: float, panels: int, order: int = 20):
    """Brute-force ∫₀^t_end l lᵀ dτ, composite Gauss–Legendre with expm at every node."""
    x, w = np.polynomial.legendre.leggauss(order)
    edges = np.linspace(0.0, t_end, panels + 1)
    a, b = edges[:-1, None], edges[1:, None]
    tau = (0.5 * (b - a) * x + 0.5 * (a + b)).ravel()
    wt = (0.5 * (b - a) * w).ravel()
    L = basis.evaluate(tau)
    return (L * wt[:, None]).T @ L


@pytest.mark.parametrize("name", sorted(CASES))
def test_orthonormal_by_lyapunov_and_quadrature(name):
    b = CASES[name]()
    N = b.n_terms
    assert b.A.shape == (N, N) and b.l0.shape == (N,)
    # Exact: the realisation's Gramian (Lyapunov solve) is the identity.
    assert np.linalg.norm(b.gramian() - np.eye(N)) < 1e-9
    # Structural identity of a Gramian-I realisation.
    assert np.max(np.abs(b.A + b.A.T + np.outer(b.l0, b.l0))) < 1e-13
    # Brute force: fine quadrature up to where e^{2 Re(p) t} is negligible.
    slow = np.min(-b.poles.real)
    t_end = 40.0 / slow
    G = _gauss_legendre_gram(
        b, t_end, panels=int(np.ceil(t_end * 4 * np.max(np.abs(b.poles)))) + 20
    )
    assert np.linalg.norm(G - np.eye(N)) < 1e-6


@pytest.mark.parametrize("name", sorted(CASES))
def test_eigenvalues_are_the_term_poles(name):
    b = CASES[name]()
    # Characteristic polynomial (robust for repeated poles, unlike eigvals).
    np.testing.assert_allclose(np.poly(b.A), np.real(np.poly(b.poles)), rtol=1e-10, atol=1e-10)


def test_laguerre_closed_form():
    a, N = 0.8, 7
    b = laguerre_basis(-a, N)
    t = np.linspace(0.0, 12.0, 61)
    L = b.evaluate(t)
    ref = np.stack(
        [np.sqrt(2 * a) * np.exp(-a * t) * eval_laguerre(k, 2 * a * t) for k in range(N)], -1
    )
    np.testing.assert_allclose(L, ref, rtol=1e-10, atol=1e-12)


def test_kautz_first_pair_closed_form():
    sigma, wd = 0.5, 2.0
    b = kautz_basis(-sigma + 1j * wd, 2)
    t = np.linspace(0.0, 10.0, 51)
    L = b.evaluate(t)
    w0 = np.hypot(sigma, wd)
    e = 2 * np.sqrt(sigma) * np.exp(-sigma * t)
    l1 = e * (np.cos(wd * t) - sigma / wd * np.sin(wd * t))  # 2√σ s/(s²+2σs+ω0²)
    l2 = e * w0 * np.sin(wd * t) / wd  # 2√σ ω0/(s²+2σs+ω0²)
    np.testing.assert_allclose(L, np.stack([l1, l2], -1), rtol=1e-10, atol=1e-12)


def test_cyclic_repetition_and_half_pair():
    b = orthonormal_basis([-1.0, -0.5 + 2j, -0.5 - 2j], 7)
    expected = [-1.0, -0.5 + 2j, -0.5 - 2j, -1.0, -0.5 + 2j, -0.5 - 2j, -1.0]
    np.testing.assert_allclose(b.poles, expected, rtol=0, atol=0)
    c = orthonormal_basis([-0.5 + 2j, -0.5 - 2j], 3)
    np.testing.assert_allclose(c.poles, [-0.5 + 2j, -0.5 - 2j, -abs(-0.5 + 2j)], rtol=1e-15)
    # Conjugate given first, or interleaved: same sections, same order of first appearance.
    d = orthonormal_basis([-0.5 - 2j, -1.0, -0.5 + 2j], 3)
    np.testing.assert_allclose(d.poles, [-0.5 + 2j, -0.5 - 2j, -1.0], rtol=0, atol=0)


def test_span_contains_impulse_responses_with_those_poles():
    """Paper eq. 40: a system whose poles are in the basis is represented with zero error."""
    rng = np.random.default_rng(5)
    poles = [-0.6, -0.2 + 1.5j, -0.2 - 1.5j, -1.7]
    b = orthonormal_basis(poles, 4)
    # A random real system with exactly those poles (modal form, random in/out vectors).
    Af = sla.block_diag([[-0.6]], [[-0.2, 1.5], [-1.5, -0.2]], [[-1.7]])
    bf, cf = rng.normal(size=4), rng.normal(size=4)
    # c_k = ∫ l_k f dτ with f = cf e^{Af τ} bf: Sylvester A X + X Afᵀ + l0 bfᵀ = 0.
    X = sla.solve_sylvester(b.A, Af.T, -np.outer(b.l0, bf))
    coef = X @ cf
    Y = sla.solve_continuous_lyapunov(Af, -np.outer(bf, bf))
    f_norm2 = cf @ Y @ cf
    assert abs(f_norm2 - coef @ coef) < 1e-12 * f_norm2
    # With a pole missing from the basis the error is clearly non-zero (the test can fail).
    b3 = orthonormal_basis([-0.6, -0.2 + 1.5j, -0.2 - 1.5j], 3)
    X3 = sla.solve_sylvester(b3.A, Af.T, -np.outer(b3.l0, bf))
    c3 = X3 @ cf
    assert f_norm2 - c3 @ c3 > 1e-4 * f_norm2


def test_balanced_basis_is_an_orthogonal_transform_of_the_cascade():
    poles = [-0.9, -0.3 + 0.8j, -0.3 - 0.8j, -2.0]
    casc = orthonormal_basis(poles, 4)
    # Companion realisation with the same poles, input on the last state.
    coeffs = np.real(np.poly(poles))
    Ac = np.zeros((4, 4))
    Ac[:-1, 1:] = np.eye(3)
    Ac[-1, :] = -coeffs[:0:-1]
    bal = balanced_basis(Ac, np.array([0.0, 0.0, 0.0, 1.0]))
    assert np.linalg.norm(bal.gramian() - np.eye(4)) < 1e-9
    # Same span: l_casc(τ) = T l_bal(τ) with T orthogonal (T from controllability matrices).
    Kc = np.column_stack([np.linalg.matrix_power(casc.A, k) @ casc.l0 for k in range(4)])
    Kb = np.column_stack([np.linalg.matrix_power(bal.A, k) @ bal.l0 for k in range(4)])
    T = Kc @ np.linalg.inv(Kb)
    np.testing.assert_allclose(T @ T.T, np.eye(4), atol=1e-9)
    t = np.linspace(0, 8, 17)
    np.testing.assert_allclose(casc.evaluate(t), bal.evaluate(t) @ T.T, atol=1e-9)


def test_finite_gramian_and_evaluate_shapes():
    b = orthonormal_basis([-1.0, -0.5 + 1j, -0.5 - 1j], 5)
    assert b.evaluate(0.0).shape == (5,)
    np.testing.assert_allclose(b.evaluate(0.0), b.l0, rtol=1e-15)
    assert b.evaluate(np.zeros((2, 3))).shape == (2, 3, 5)
    G2 = b.gramian(2.0)
    Gq = _gauss_legendre_gram(b, 2.0, panels=20)
    np.testing.assert_allclose(G2, Gq, atol=1e-12)


def test_shifted_equals_rebuilt():
    b = orthonormal_basis([-1.0, -0.5 + 1j, -0.5 - 1j], 6)
    s = b.shifted(0.7)
    r = orthonormal_basis([-1.7, -1.2 + 1j, -1.2 - 1j], 6)
    np.testing.assert_allclose(s.A, r.A, rtol=1e-14)
    np.testing.assert_allclose(s.l0, r.l0, rtol=1e-14)
    assert np.linalg.norm(s.gramian() - np.eye(6)) < 1e-9


@pytest.mark.parametrize(
    "call, name",
    [
        (lambda: orthonormal_basis([-1.0, 0.0], 3), "poles"),
        (lambda: orthonormal_basis([0.1 + 1j, 0.1 - 1j], 3), "poles"),
        (lambda: orthonormal_basis([-1.0 + 1j], 3), "poles"),
        (lambda: orthonormal_basis([-1.0 + 1j, -1.0 - 1.1j], 3), "poles"),
        (lambda: orthonormal_basis([], 3), "poles"),
        (lambda: orthonormal_basis([np.nan], 3), "poles"),
        (lambda: orthonormal_basis([-1.0], 0), "n_terms"),
        (lambda: orthonormal_basis([-1.0], 2.5), "n_terms"),
        (lambda: orthonormal_basis([-1.0], True), "n_terms"),
        (lambda: laguerre_basis(-1 + 1j, 3), "pole"),
        (lambda: kautz_basis(-1.0, 3), "pole"),
        (lambda: balanced_basis(np.eye(2), [1.0, 0.0]), "A"),
        (lambda: balanced_basis(-np.eye(2), [1.0, 0.0]), "b"),
    ],
)
def test_bad_inputs_raise_naming_the_argument(call, name):
    with pytest.raises(ValueError, match=rf"^{name}:"):
        call()
