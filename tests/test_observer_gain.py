"""Model Predictive Observer gain (paper eq. 16-55, METHOD §5-6)."""

import itertools
import warnings

import numpy as np
import pytest
import scipy.linalg as sla
from scipy.spatial.transform import Rotation

from mponav.mpo import (
    IllConditionedOmegaError,
    IllConditionedOmegaWarning,
    discrete_gain,
    dual_lqr,
    kalman_bucy_gain,
    observer_gain,
    orthonormal_basis,
    predictive_gramian,
)
from mponav.mpo.gain import _finite_gramian
from mponav.rotation import skew

# --------------------------------------------------------------------------------------
# systems
# --------------------------------------------------------------------------------------


def _weights(rng, n, m):
    G = rng.normal(size=(n, n))
    Gr = rng.normal(size=(m, m))
    return G @ G.T / n, Gr @ Gr.T / m + 0.1 * np.eye(m)


def stable_system(seed):
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(3, 6)), int(rng.integers(1, 3))
    F = rng.normal(size=(n, n))
    F -= (np.max(np.linalg.eigvals(F).real) + rng.uniform(0.2, 1.0)) * np.eye(n)
    H = rng.normal(size=(m, n))
    return (F, H) + _weights(rng, n, m)


def marginal_system(seed, normal=False):
    """An integrator and an undamped oscillator plus stable modes.

    ``normal=True``: orthogonal similarity and Q = q I, the case where short horizons are
    provably stabilising to first order (see test_short_horizon_first_order_limit).
    """
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(4, 6)), int(rng.integers(1, 3))
    w = rng.uniform(0.5, 2.0)
    Fr = rng.normal(size=(n - 3, n - 3))
    Fr -= (np.max(np.linalg.eigvals(Fr).real) + 0.5) * np.eye(n - 3)
    if normal:
        Fr = -np.diag(rng.uniform(0.3, 2.0, n - 3))
    D = sla.block_diag([[0.0]], [[0.0, w], [-w, 0.0]], Fr)
    S = np.linalg.qr(rng.normal(size=(n, n)))[0] if normal else rng.normal(size=(n, n))
    F = S @ D @ np.linalg.inv(S)
    H = rng.normal(size=(m, n))
    Q, R = _weights(rng, n, m)
    if normal:
        Q = rng.uniform(0.5, 2.0) * np.eye(n)
    return F, H, Q, R


def unstable_system(seed):
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(3, 6)), int(rng.integers(1, 3))
    F = rng.normal(size=(n, n))
    F += (rng.uniform(0.2, 1.0) - np.max(np.linalg.eigvals(F).real)) * np.eye(n)
    H = rng.normal(size=(m, n))
    return (F, H) + _weights(rng, n, m)


def attitude_system(seed):
    """Attitude error + gyro bias (n = 6), 3-axis accelerometer + heading (m = 4)."""
    rng = np.random.default_rng(seed)
    C = Rotation.random(random_state=rng).as_matrix()
    F = np.zeros((6, 6))
    F[:3, 3:] = -C
    f_n = np.array([0.0, 0.0, -9.81])
    H = np.zeros((4, 6))
    H[:3, :3] = C.T @ skew(f_n)
    H[3, :3] = [0.0, 0.0, 1.0] + 0.05 * rng.normal(size=3)
    arw = np.deg2rad(2.0) / 60.0  # 2 °/√h in rad/√s
    bias_rw = 1e-4  # rad/s/√s
    Q = np.diag([arw**2] * 3 + [bias_rw**2] * 3)
    R = np.diag([0.05**2] * 3 + [np.deg2rad(1.0) ** 2])
    return F, H, Q, R


def _rel(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


def _max_re(F, L, H):
    return np.max(np.linalg.eigvals(F - L @ H).real)


def _long_horizon(F, H, Q, R, alpha=0.0):
    _, ev = dual_lqr(F, H, Q, R)
    return 30.0 / (np.min(-ev.real) + alpha)


# --------------------------------------------------------------------------------------
# convergence to Kalman–Bucy
# --------------------------------------------------------------------------------------


def test_kalman_bucy_gain_solves_the_filter_riccati_equation():
    F, H, Q, R = stable_system(0)
    P, ev = dual_lqr(F, H, Q, R)
    res = F @ P + P @ F.T - P @ H.T @ np.linalg.solve(R, H @ P) + Q
    assert np.max(np.abs(res)) < 1e-10 * np.max(np.abs(Q))
    L = kalman_bucy_gain(F, H, Q, R)
    np.testing.assert_allclose(L, P @ H.T @ np.linalg.inv(R), rtol=1e-12)
    np.testing.assert_allclose(
        np.sort_complex(ev), np.sort_complex(np.linalg.eigvals(F - L @ H)), rtol=1e-9
    )


@pytest.mark.parametrize(
    "make, seed",
    [(stable_system, s) for s in range(4)]
    + [(marginal_system, s) for s in range(4)]
    + [(attitude_system, s) for s in range(2)],
)
def test_converges_to_kalman_bucy_at_long_horizon(make, seed):
    F, H, Q, R = make(seed)
    n = F.shape[0]
    Lkb = kalman_bucy_gain(F, H, Q, R)
    T = _long_horizon(F, H, Q, R)
    for N in (n, n + 3):
        L, info = observer_gain(F, H, Q, R, horizon=T, n_terms=N, return_info=True)
        assert L.shape == (n, H.shape[0])
        assert not info["regularized"]
        assert _rel(L, Lkb) < 1e-6
    # A pole set that misses the LQR poles does not converge to 1e-6 (the test can fail).
    Lbad = observer_gain(F, H, Q, R, horizon=T, n_terms=2, poles=[-7.0])
    assert _rel(Lbad, Lkb) > 1e-4


@pytest.mark.parametrize("seed", range(6))
def test_unstable_with_exponential_weighting(seed):
    F, H, Q, R = unstable_system(seed)
    n = F.shape[0]
    Lkb = kalman_bucy_gain(F, H, Q, R)
    alpha = np.max(np.linalg.eigvals(F).real) + 1.0
    L20 = observer_gain(F, H, Q, R, horizon=20.0, n_terms=n, alpha=alpha)
    assert _rel(L20, Lkb) < 1e-6
    for T in (0.5, 1.0, 2.0, 5.0, 20.0):
        L = observer_gain(F, H, Q, R, horizon=T, n_terms=n, alpha=alpha)
        assert _max_re(F, L, H) < 0.0, T
    # Larger alpha: stable down to Tp = 0.1 and closer to Kalman–Bucy at short horizons.
    L01 = observer_gain(F, H, Q, R, horizon=0.1, n_terms=n, alpha=alpha + 4.0)
    assert _max_re(F, L01, H) < 0.0


def test_without_weighting_short_horizons_fail_on_unstable_plants():
    """METHOD §6: without alpha, Tp = 0.5 gives unstable observers (most seeds)."""
    unstable = 0
    for seed in range(6):
        F, H, Q, R = unstable_system(seed)
        L = observer_gain(F, H, Q, R, horizon=0.5, n_terms=F.shape[0])
        unstable += _max_re(F, L, H) > 0
    assert unstable >= 3


def test_weighting_keeps_the_lqr_limit_on_a_stable_plant():
    F, H, Q, R = stable_system(1)
    Lkb = kalman_bucy_gain(F, H, Q, R)
    n = F.shape[0]
    for alpha in (0.5, 3.0):
        L = observer_gain(
            F, H, Q, R, horizon=_long_horizon(F, H, Q, R, alpha), n_terms=n, alpha=alpha
        )
        assert _rel(L, Lkb) < 1e-6
    # Dropping the 2αP term breaks that consistency (the test can fail).
    P, ev = dual_lqr(F, H, Q, R)
    Lnoconsistent = observer_gain(
        F, H, Q, R, horizon=40.0, n_terms=n, alpha=1.0, poles=ev, P_lqr=np.zeros_like(P)
    )
    assert _rel(Lnoconsistent, Lkb) > 1e-3


def test_precomputed_poles_and_riccati_give_the_same_gain():
    F, H, Q, R = attitude_system(3)
    P, ev = dual_lqr(F, H, Q, R)
    for alpha in (0.0, 0.2):
        L0, i0 = observer_gain(F, H, Q, R, horizon=30.0, n_terms=7, alpha=alpha, return_info=True)
        L1, i1 = observer_gain(
            F, H, Q, R, horizon=30.0, n_terms=7, alpha=alpha, poles=ev, P_lqr=P, return_info=True
        )
        np.testing.assert_allclose(L1, L0, rtol=1e-12, atol=1e-15 * np.max(np.abs(L0)))
        np.testing.assert_allclose(i0["poles"][0][:6], np.r_[ev] - alpha, rtol=1e-14)
        assert i1["lqr_poles"] is None and i0["lqr_poles"] is not None


def test_gain_depends_on_the_span_only_and_channels_can_differ():
    F, H, Q, R = stable_system(4)
    _, ev = dual_lqr(F, H, Q, R)
    m = H.shape[0]
    assert m == 2
    L_same = observer_gain(F, H, Q, R, horizon=3.0, n_terms=5, poles=ev)
    # Same pole multiset per channel in another order: another basis, same span.
    L_perm = observer_gain(F, H, Q, R, horizon=3.0, n_terms=5, poles=[ev, ev[::-1]])
    assert _rel(L_perm, L_same) < 1e-9
    # Really different channel bases give a different finite-horizon gain, same limit.
    per = [ev, np.r_[ev, -4.0]]
    L_diff = observer_gain(F, H, Q, R, horizon=3.0, n_terms=[5, 7], poles=per)
    assert _rel(L_diff, L_same) > 1e-6
    Lkb = kalman_bucy_gain(F, H, Q, R)
    L_long = observer_gain(F, H, Q, R, horizon=60.0, n_terms=[5, 7], poles=per)
    assert _rel(L_long, Lkb) < 1e-6


# --------------------------------------------------------------------------------------
# exact Gramian against brute force
# --------------------------------------------------------------------------------------


def _quadrature_blocks(A, B, Q, R, bases, T, panels=40, order=16):
    """Ω, Ψ, R_L by composite Gauss–Legendre with the closed form φ of eq. 49-50."""
    Az = sla.block_diag(*[b.A.T for b in bases])
    Cu = sla.block_diag(*[b.l0[None, :] for b in bases])
    # A S - S A_ζ = -B C_u  ⇒  φ(τ)ᵀ = S e^{A_ζ τ} - e^{A τ} S.
    S = sla.solve_sylvester(A, -Az, -B @ Cu)
    x, w = np.polynomial.legendre.leggauss(order)
    edges = np.linspace(0.0, T, panels + 1)
    p, n = Az.shape[0], A.shape[0]
    Om = np.zeros((p, p))
    Psi = np.zeros((p, n))
    RL = np.zeros((p, p))
    for a, b in itertools.pairwise(edges):
        for xi, wi in zip(x, w):
            tau = 0.5 * (b - a) * xi + 0.5 * (a + b)
            wt = 0.5 * (b - a) * wi
            eA = sla.expm(A * tau)
            phiT = S @ sla.expm(Az * tau) - eA @ S
            Lt = sla.block_diag(*[bb.evaluate(tau)[:, None] for bb in bases])  # p×m
            Om += wt * (phiT.T @ Q @ phiT)
            RL += wt * (Lt @ R @ Lt.T)
            Psi += wt * (phiT.T @ Q @ eA)
    return Om + RL, Psi, RL


@pytest.mark.parametrize("make, seed", [(stable_system, 2), (attitude_system, 0)])
def test_exact_omega_psi_match_quadrature(make, seed):
    F, H, Q, R = make(seed)
    _, ev = dual_lqr(F, H, Q, R)
    bases = [orthonormal_basis(ev, 4)] * H.shape[0]
    Om, Psi, RL = predictive_gramian(F.T, H.T, Q, R, bases, 2.0)
    Om_q, Psi_q, RL_q = _quadrature_blocks(F.T, H.T, Q, R, bases, 2.0)
    assert _rel(Om, Om_q) < 1e-4 and _rel(Psi, Psi_q) < 1e-4 and _rel(RL, RL_q) < 1e-4
    # R_L is the finite-horizon integral, not the identity ⊗ R of the infinite one.
    assert _rel(RL, np.kron(R, np.eye(4))) > 1e-2


def test_doubling_matches_van_loan_and_stays_accurate_at_long_horizons():
    F, H, Q, R = stable_system(3)
    _, ev = dual_lqr(F, H, Q, R)
    b = orthonormal_basis(ev, 3)
    from mponav.mpo.gain import _assemble

    M, Qa, _ = _assemble(F.T, H.T, Q, R, [b] * H.shape[0])
    d = M.shape[0]
    W2, k = _finite_gramian(M, Qa, 2.0)
    assert k > 0
    C = np.block([[-M.T, Qa], [np.zeros((d, d)), M]]) * 2.0
    E = sla.expm(C)
    assert _rel(W2, E[d:, d:].T @ E[:d, d:]) < 1e-10  # normwise: both carry rounding
    # Long horizon, stable M: reference W∞ - e^{MᵀT} W∞ e^{MT} (Lyapunov).
    T = 300.0 / np.min(-np.linalg.eigvals(M).real)
    Winf = sla.solve_continuous_lyapunov(M.T, -Qa)
    WT, _ = _finite_gramian(M, Qa, T)
    assert _rel(WT, Winf) < 1e-12
    # Van Loan over the whole horizon cannot do this (overflow or no digits left).
    with np.errstate(all="ignore"):
        E = sla.expm(np.block([[-M.T, Qa], [np.zeros((d, d)), M]]) * T)
        W_vl = E[d:, d:].T @ E[:d, d:]
    assert not (np.all(np.isfinite(W_vl)) and _rel(W_vl, Winf) < 1e-6)


# --------------------------------------------------------------------------------------
# short horizons
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "make, seed",
    [(stable_system, s) for s in range(3)]
    + [(lambda s: marginal_system(s, normal=True), s) for s in range(3)]
    + [(attitude_system, s) for s in range(2)],
)
def test_short_horizons_differ_from_kalman_bucy_and_stay_stable(make, seed):
    F, H, Q, R = make(seed)
    n = F.shape[0]
    Lkb = kalman_bucy_gain(F, H, Q, R)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IllConditionedOmegaWarning)
        for T in (0.1, 0.5, 1.0, 2.0):
            L = observer_gain(F, H, Q, R, horizon=T, n_terms=n)
            assert np.all(np.isfinite(L))
            assert _rel(L, Lkb) > 1e-3
            assert _max_re(F, L, H) < 0.0


@pytest.mark.parametrize("N, factor", [(1, 0.5), (2, 1.0), (4, 1.0)])
def test_short_horizon_first_order_limit(N, factor):
    """Tp → 0: L ≈ c Tp Q Hᵀ R⁻¹, c = 1/2 for a constant input, 1 once it can vary."""
    F, H, Q, R = stable_system(0)
    L0 = Q @ H.T @ np.linalg.inv(R)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IllConditionedOmegaWarning)
        e3 = _rel(observer_gain(F, H, Q, R, horizon=1e-3, n_terms=N) / 1e-3, factor * L0)
        e4 = _rel(observer_gain(F, H, Q, R, horizon=1e-4, n_terms=N) / 1e-4, factor * L0)
    assert e4 < 2e-3
    assert e4 < 0.2 * e3  # error O(Tp)


def test_short_horizons_can_destabilise_a_non_normal_marginal_plant():
    """A limitation, not a bug: by the first-order limit the zero eigenvalue of F moves by
    -Tp wᴴ Q Hᵀ R⁻¹ H v / (wᴴ v), which can be positive for non-normal F."""
    F, H, Q, R = marginal_system(5)
    ev, Vl, Vr = sla.eig(F, left=True)
    i = np.argmin(np.abs(ev))
    w, v = Vl[:, i], Vr[:, i]
    T = 1e-4  # the O(Tp) correction has a large constant here (cond of eigvecs ~ 70)
    pred = -T * (w.conj() @ Q @ H.T @ np.linalg.solve(R, H @ v)) / (w.conj() @ v)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IllConditionedOmegaWarning)
        L = observer_gain(F, H, Q, R, horizon=T, n_terms=F.shape[0])
    ev_cl = np.linalg.eigvals(F - L @ H)
    moved = ev_cl[np.argmin(np.abs(ev_cl))]
    assert pred.real > 0
    assert abs(moved - pred) < 0.02 * abs(pred)


# --------------------------------------------------------------------------------------
# ill-conditioned Ω
# --------------------------------------------------------------------------------------


def _mp_gain(F, H, Q, R, basis, T, dps=60):
    """Reference gain with the same formulas in 60-digit arithmetic (mpmath)."""
    mp = pytest.importorskip("mpmath")
    from mponav.mpo.gain import _assemble

    M, Qa, Cu = _assemble(F.T, H.T, Q, R, [basis] * H.shape[0])
    d, n = M.shape[0], F.shape[0]
    with mp.workdps(dps):
        C = mp.zeros(2 * d, 2 * d)
        for i in range(d):
            for j in range(d):
                C[i, j] = -M[j, i] * T
                C[i, d + j] = Qa[i, j] * T
                C[d + i, d + j] = M[i, j] * T
        E = mp.expm(C)
        W = E[d:, d:].T * E[:d, d:]
        Om, Psi = W[n:, n:], W[n:, :n]
        K = mp.lu_solve(Om, mp.matrix(Cu.T.tolist())).T * Psi
        return np.array(K.tolist(), dtype=float).T


def test_ill_conditioned_omega_is_regularised_with_a_warning_and_stays_accurate():
    F = np.array([[0.0, -1.0], [0.0, 0.0]])  # one attitude axis + its gyro bias
    H = np.array([[1.0, 0.0]])
    Q = np.diag([1e-2, 1e-4])
    R = np.array([[1.0]])
    T, N = 0.2, 8
    with pytest.warns(IllConditionedOmegaWarning, match="Omega"):
        L, info = observer_gain(F, H, Q, R, horizon=T, n_terms=N, return_info=True)
    assert info["regularized"] and info["tikhonov_delta"] > 0
    assert info["cond_Omega"] > 1e12
    ref = _mp_gain(F, H, Q, R, info["bases"][0], T)
    assert _rel(L, ref) < 1e-4
    assert _max_re(F, L, H) < 0
    with pytest.raises(IllConditionedOmegaError, match="Omega"):
        observer_gain(F, H, Q, R, horizon=T, n_terms=N, ill_conditioned="raise")
    # Well conditioned: no warning, plain Cholesky.
    with warnings.catch_warnings():
        warnings.simplefilter("error", IllConditionedOmegaWarning)
        _, info = observer_gain(F, H, Q, R, horizon=20.0, n_terms=2, return_info=True)
    assert not info["regularized"] and info["cond_Omega"] < 1e12


# --------------------------------------------------------------------------------------
# discrete use
# --------------------------------------------------------------------------------------


def test_discrete_gain():
    F, H, Q, R = attitude_system(1)
    L = kalman_bucy_gain(F, H, Q, R)
    dt = 0.01
    np.testing.assert_array_equal(discrete_gain(L, dt), L * dt)
    K = discrete_gain(L, dt, H)
    np.testing.assert_allclose(np.eye(6) - K @ H, sla.expm(-L @ H * dt), atol=1e-13)
    np.testing.assert_allclose(discrete_gain(L, 1e-7, H) / 1e-7, L, rtol=1e-5)
    # Saturates: a huge step corrects the observed part fully, never more.
    Kbig = discrete_gain(L, 1e4, H)
    assert np.max(np.linalg.svd(H @ Kbig, compute_uv=False)) < 1 + 1e-6
    with pytest.raises(ValueError, match="^dt:"):
        discrete_gain(L, 0.0)
    with pytest.raises(ValueError, match="^H:"):
        discrete_gain(L, dt, H.T)


# --------------------------------------------------------------------------------------
# input validation
# --------------------------------------------------------------------------------------

_F, _H, _Q, _R = stable_system(0)  # n = 5, m = 2 for this seed
_n, _m = _F.shape[0], _H.shape[0]


def _call(**kw):
    args = {"F": _F, "H": _H, "Q": _Q, "R": _R, "horizon": 2.0, "n_terms": 3}
    args.update(kw)
    F, H, Q, R = args.pop("F"), args.pop("H"), args.pop("Q"), args.pop("R")
    return observer_gain(F, H, Q, R, **args)


_Qns = _Q.copy()
_Qns[0, 1] += 1.0


@pytest.mark.parametrize(
    "kw, name",
    [
        ({"horizon": 0.0}, "horizon"),
        ({"horizon": -1.0}, "horizon"),
        ({"horizon": np.inf}, "horizon"),
        ({"horizon": np.nan}, "horizon"),
        ({"horizon": "2"}, "horizon"),
        ({"n_terms": 0}, "n_terms"),
        ({"n_terms": 2.5}, "n_terms"),
        ({"n_terms": True}, "n_terms"),
        ({"n_terms": [3]}, "n_terms"),
        ({"poles": [-1.0, 0.5]}, "poles"),
        ({"poles": [-1.0, 0.0]}, "poles"),
        ({"poles": [-1.0 + 2j]}, "poles"),
        ({"poles": [[-1.0], [-2.0], [-3.0]]}, "poles"),
        ({"alpha": -0.1}, "alpha"),
        ({"alpha": np.nan}, "alpha"),
        ({"Q": _Qns}, "Q"),
        ({"Q": -np.eye(_n)}, "Q"),
        ({"Q": np.eye(_n + 1)}, "Q"),
        ({"R": np.array([[1.0, 0.5], [0.0, 1.0]])}, "R"),
        ({"R": np.diag([1.0, 0.0])}, "R"),
        ({"R": np.eye(_m + 1)}, "R"),
        ({"F": np.ones((_n, _n + 1))}, "F"),
        ({"F": np.full((_n, _n), np.nan)}, "F"),
        ({"H": np.ones((_m, _n + 1))}, "H"),
        ({"P_lqr": np.eye(_n + 1), "alpha": 1.0}, "P_lqr"),
        ({"ill_conditioned": "ignore"}, "ill_conditioned"),
    ],
)
def test_bad_inputs_raise_naming_the_argument(kw, name):
    with pytest.raises(ValueError, match=rf"^{name}"):
        _call(**kw)


@pytest.mark.parametrize(
    "F, H",
    [
        (np.diag([1.0, -1.0]), np.array([[0.0, 1.0]])),  # unstable mode unobserved
        (np.diag([0.0, -1.0]), np.array([[0.0, 1.0]])),  # integrator unobserved
    ],
)
def test_undetectable_pair_with_default_poles(F, H):
    with pytest.raises(ValueError, match=r"^H:.*detectable"):
        observer_gain(F, H, np.eye(2), np.eye(1), horizon=1.0, n_terms=2)
    # Poles given (alpha = 0): no Riccati equation, a gain is still computed.
    L = observer_gain(F, H, np.eye(2), np.eye(1), horizon=1.0, n_terms=2, poles=[-1.0])
    assert L.shape == (2, 1)
