"""Attitude-independent magnetometer calibration: hard iron (sphere) and hard + soft iron
(ellipsoid), with a planar (ground-vehicle) mode.

Model: a raw reading is ``m_raw = A⁻¹ m_true + b`` with a constant-norm true field, so the
raw samples lie on an ellipsoid centred at the hard-iron offset ``b``.  The correction is
``m_cal = W (m_raw − b)`` with ``W`` symmetric positive definite; only ``WᵀW`` is observable
(a rotation of the sensor frame changes no norm), so ``W`` is the symmetric square root.
``W`` is normalised to ``det W = 1`` and the corrected norm then equals the fitted
``field_strength`` (the radius of the sphere with the ellipsoid's volume).

Fit (both ellipsoid and sphere): data centred and scaled to a unit radius; a linear algebraic
fit (ellipsoid: Li & Griffiths 2004 ellipsoid-specific constrained fit, k = 4; ellipse:
Halír & Flusser's stable direct fit; sphere: linear least squares); then, if ``robust``,
samples off by more than :data:`OUTLIER_SIGMA` robust standard deviations are trimmed and
the algebraic fit is repeated; last, a Gauss-Newton-type refinement
(``scipy.optimize.least_squares``, Huber loss) of the norm residual ``|L (m − b)| − 1``,
repeated once on the inliers.  The result is checked to be an ellipsoid with axis ratio
at most ``max_axis_ratio``; anything else is refused, never returned.

Planar data: a ground vehicle barely tilts, so its samples lie near one plane and the
offset along the plane's normal (and the scale along it) are not determined.  Detected when
the thickness ratio sqrt(λ_min/λ_max) of the raw samples' covariance is below
``planar_thickness`` (:data:`PLANAR_THICKNESS`, 0.2); then only the in-plane (2-D ellipse or
circle) terms are fitted, the offset along the normal is taken from ``prior_offset`` (0
without one), ``W`` is the identity along the normal, and ``quality.notes`` says so.

Which plane: give ``up_b``, the direction of gravity in body axes (the mean accelerometer
direction at low dynamics, :func:`up_from_accelerometer`), and the fit works in the plane
perpendicular to it, the horizontal plane the vehicle turns in.  That is the right plane:
with ``m_raw = A⁻¹ m_true + b`` and ``m_true = h(ψ) + B_v u`` (``h`` horizontal), the
horizontal projection of the raw samples is an ellipse with shape ``H A⁻¹ Hᵀ`` centred at
``H (b + B_v A⁻¹ u)``, so the horizontal corrected components are exact up to one constant
rotation.  The fitted in-plane offset therefore includes the soft-iron coupling of the
vertical field ``B_v H A⁻¹ u`` (it is not the bare hard iron ``H b``), and the vertical
corrected component keeps a heading-dependent part ``uᵀA⁻¹Hᵀ h(ψ)`` (cross terms times
``B_h``, ~1-2 µT for a few percent), which matters only under tilt.  Without ``up_b`` the
plane is the samples' own (after trimming samples far off it): its normal is ``Aᵀu``
(normalised), which soft-iron cross terms tilt from the vertical; the vertical field then
leaks a constant ``B_v n_h`` into the horizontal components (simulated car, cross terms
3-5 %: 3.5° tilt, [1.3, −1.7] µT, heading MAE 3.3° against 0.5° with ``up_b``).  Give
``up_b`` for a ground vehicle.  A gravity plane more than :data:`MAX_PLANE_TILT_RAD` (20°) from the
samples' plane is refused (the sensor did not turn about the vertical, or ``up_b`` is
wrong).  Either way the planar model assumes small tilts: under tilt compensation an
unknown out-of-plane offset ``δ`` still biases the heading by about ``δ sin(tilt) / B_h``,
so give ``prior_offset`` when the out-of-plane offset is known.  ``mode="full"`` refuses
planar data rather than invent the out-of-plane offset; there is no silent fallback from a
refused full fit to planar; ``up_b`` is not used by a full fit.

Refusals (:class:`~mponav.calibration.CalibrationError`): fewer finite samples than
:data:`MIN_SAMPLES_SPHERE` (10) or :data:`MIN_SAMPLES_ELLIPSOID` (30); more than
``max_nan_fraction`` (0.5) of the rows non-finite (fewer are dropped and counted); a zero
field; all samples at (nearly) one orientation (sample spread below
:data:`MIN_SPREAD_REL` of the median norm); samples along a line; planar data whose in-plane
directions cover less than ``min_planar_coverage_rad`` (180°); a full fit whose directions
about the fitted centre span only a small cap; a fit that is not an ellipsoid or whose axis
ratio exceeds ``max_axis_ratio`` (:data:`MAX_AXIS_RATIO`, 4); an offset whose standard
deviation (from the fit's Jacobian) exceeds ``max_offset_std_rel`` (:data:`MAX_OFFSET_STD_REL`,
5 %) of the field strength.  Readings may be in any unit; results are in the same unit.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from mponav.calibration._errors import CalibrationError
from mponav.calibration.harmonic import heading_coverage

__all__ = [
    "MAX_AXIS_RATIO",
    "MAX_OFFSET_STD_REL",
    "MAX_PLANE_TILT_RAD",
    "MIN_SAMPLES_ELLIPSOID",
    "MIN_SAMPLES_SPHERE",
    "MIN_SPREAD_REL",
    "OUTLIER_SIGMA",
    "PLANAR_THICKNESS",
    "EllipsoidCalibration",
    "HardIronCalibration",
    "MagCalQuality",
    "direction_quality",
    "fit_ellipsoid",
    "fit_hard_iron",
    "up_from_accelerometer",
]

#: Fewest finite samples for a sphere (hard-iron) fit.
MIN_SAMPLES_SPHERE = 10
#: Fewest finite samples for an ellipsoid (hard + soft iron) fit.
MIN_SAMPLES_ELLIPSOID = 30
#: Thickness ratio sqrt(λ_min/λ_max) of the raw samples below which the data are planar.
PLANAR_THICKNESS = 0.2
#: Sample spread sqrt(λ_max), relative to the median norm, below which all samples count
#: as one orientation.
MIN_SPREAD_REL = 0.02
#: Largest accepted ratio of the fitted ellipsoid's longest to shortest axis.
MAX_AXIS_RATIO = 4.0
#: Samples whose norm residual exceeds this many robust standard deviations are outliers.
OUTLIER_SIGMA = 3.0
#: Largest standard deviation of an estimated offset component, relative to the field
#: strength, accepted from a fit (a larger one means the data do not determine the offset).
MAX_OFFSET_STD_REL = 0.05
#: Largest angle between the gravity plane (``up_b``) and the samples' own plane accepted
#: by a planar fit; soft-iron cross terms of a few percent tilt the latter by a few degrees.
MAX_PLANE_TILT_RAD = float(np.radians(20.0))
#: Accelerometer samples whose norm is within this fraction of g count as low-dynamics.
UP_NORM_TOL = 0.05
#: ... and, when gyro readings are given, whose rate is below this (rad/s, ≈ 3°/s).
UP_RATE_MAX = 0.05
#: Default largest fraction of non-finite rows that are dropped rather than refused.
MAX_NAN_FRACTION = 0.5
#: A reading whose norm is at most this (in any unit) is zero.
_ZERO_FIELD = 1e-9
#: Floor of the robust residual scale, relative to the unit radius (noise-free data).
_SIGMA_FLOOR = 1e-7
#: Number of cells of the Fibonacci sphere used for the direction-coverage figure.
_COVERAGE_CELLS = 100


@dataclass(frozen=True)
class MagCalQuality:
    """Quality figures of a vector calibration.

    ``norm_rms``: RMS of (corrected norm − field strength) over the inliers, in field units
    (planar: of the in-plane radius).  ``norm_spread_before``/``after``: standard deviation
    over mean of the raw / corrected norms of the inliers.  ``thickness_ratio``:
    sqrt(λ_min/λ_max) of the raw samples' covariance.  ``direction_eigenvalues``: ascending
    eigenvalues of the mean outer product of the unit vectors (m − b)/|m − b| (sum 1; 1/3
    each for all directions, smallest ≈ 0 for planar data).  ``sphere_coverage``: fraction of
    100 equal-area cells of the sphere holding at least one such direction.
    ``offset_std_max``: largest standard deviation of an estimated offset component, from
    the fit's Jacobian and residual (field units; in-plane components only when planar).
    """

    n_samples: int
    n_nan_dropped: int
    n_outliers: int
    norm_rms: float
    norm_spread_before: float
    norm_spread_after: float
    thickness_ratio: float
    direction_eigenvalues: tuple
    sphere_coverage: float
    planar: bool
    offset_std_max: float = float("nan")
    notes: tuple = ()

    _FLOATS = (
        "norm_rms",
        "norm_spread_before",
        "norm_spread_after",
        "thickness_ratio",
        "sphere_coverage",
        "offset_std_max",
    )

    def to_dict(self) -> dict:
        """Plain JSON types; non-finite figures become None."""
        d = {
            "n_samples": int(self.n_samples),
            "n_nan_dropped": int(self.n_nan_dropped),
            "n_outliers": int(self.n_outliers),
            "direction_eigenvalues": [float(v) for v in self.direction_eigenvalues],
            "planar": bool(self.planar),
            "notes": [str(s) for s in self.notes],
        }
        for k in self._FLOATS:
            v = float(getattr(self, k))
            d[k] = v if np.isfinite(v) else None
        return d

    @classmethod
    def from_dict(cls, d: dict) -> MagCalQuality:
        """Inverse of :meth:`to_dict` (None → NaN); KeyError/TypeError/ValueError if malformed."""
        floats = {k: float("nan") if d[k] is None else float(d[k]) for k in cls._FLOATS}
        eig = tuple(float(v) for v in d["direction_eigenvalues"])
        if len(eig) != 3:
            raise ValueError("direction_eigenvalues must hold 3 numbers")
        return cls(
            n_samples=int(d["n_samples"]),
            n_nan_dropped=int(d["n_nan_dropped"]),
            n_outliers=int(d["n_outliers"]),
            direction_eigenvalues=eig,
            planar=bool(d["planar"]),
            notes=tuple(str(s) for s in d.get("notes", ())),
            **floats,
        )


def _frozen_array(a, shape) -> np.ndarray:
    out = np.array(a, dtype=float).reshape(shape)
    out.setflags(write=False)
    return out


def _apply(mag_b, offset, W=None) -> np.ndarray:
    m = np.asarray(mag_b, dtype=float)
    if m.ndim == 0 or m.shape[-1] != 3:
        raise ValueError(f"mag_b must have shape (..., 3), got {m.shape}")
    d = m - offset
    return d if W is None else d @ W.T


@dataclass(frozen=True, eq=False)
class HardIronCalibration:
    """Hard-iron offset ``offset`` (3,) and field radius ``radius``: ``m_cal = m_raw − offset``.

    ``plane_normal`` is the unit normal of planar data (None for a full sphere fit).
    """

    offset: np.ndarray
    radius: float
    quality: MagCalQuality
    plane_normal: np.ndarray | None = None
    method: str = field(default="hard-iron", init=False)

    def __post_init__(self):
        object.__setattr__(self, "offset", _frozen_array(self.offset, (3,)))
        if self.plane_normal is not None:
            object.__setattr__(self, "plane_normal", _frozen_array(self.plane_normal, (3,)))

    def apply(self, mag_b) -> np.ndarray:
        """Corrected readings ``mag_b − offset``, shape of ``mag_b`` (..., 3)."""
        return _apply(mag_b, self.offset)


@dataclass(frozen=True, eq=False)
class EllipsoidCalibration:
    """Hard-iron offset ``offset`` (3,) and soft-iron matrix ``W`` (3, 3), symmetric positive
    definite with det 1: ``m_cal = W (m_raw − offset)``.

    ``field_strength``: the corrected field norm (full fit) or the corrected in-plane radius
    (planar fit, where ``plane_normal`` is the plane's unit normal; otherwise None).
    """

    offset: np.ndarray
    W: np.ndarray
    field_strength: float
    quality: MagCalQuality
    plane_normal: np.ndarray | None = None
    method: str = field(default="ellipsoid", init=False)

    def __post_init__(self):
        object.__setattr__(self, "offset", _frozen_array(self.offset, (3,)))
        object.__setattr__(self, "W", _frozen_array(self.W, (3, 3)))
        if self.plane_normal is not None:
            object.__setattr__(self, "plane_normal", _frozen_array(self.plane_normal, (3,)))

    def apply(self, mag_b) -> np.ndarray:
        """Corrected readings ``W (mag_b − offset)``, shape of ``mag_b`` (..., 3)."""
        return _apply(mag_b, self.offset, self.W)


# ----------------------------------------------------------------------------------------
# Data checks
# ----------------------------------------------------------------------------------------


def _prepare(mag_b, min_samples: int, max_nan_fraction: float):
    m = np.asarray(mag_b, dtype=float)
    if m.ndim != 2 or m.shape[1] != 3:
        raise ValueError(f"mag_b must have shape (N, 3), got {m.shape}")
    finite = np.all(np.isfinite(m), axis=1)
    n_bad = int(m.shape[0] - np.count_nonzero(finite))
    if m.shape[0] and n_bad > max_nan_fraction * m.shape[0]:
        raise CalibrationError(
            f"{n_bad} of {m.shape[0]} magnetometer samples are NaN/inf "
            f"(more than the {max_nan_fraction:.0%} allowed)"
        )
    m = m[finite]
    if m.shape[0] < min_samples:
        raise CalibrationError(
            f"calibration needs at least {min_samples} finite magnetometer samples, "
            f"got {m.shape[0]}" + (f" ({n_bad} NaN/inf dropped)" if n_bad else "")
        )
    norms = np.linalg.norm(m, axis=1)
    if np.max(norms) <= _ZERO_FIELD:
        raise CalibrationError("magnetometer reads a zero field in every sample")
    centroid = m.mean(axis=0)
    cov = (m - centroid).T @ (m - centroid) / m.shape[0]
    lam, vec = np.linalg.eigh(cov)
    lam = np.clip(lam, 0.0, None)
    spread = float(np.sqrt(lam[2]))
    if spread <= MIN_SPREAD_REL * float(np.median(norms)):
        raise CalibrationError(
            f"all magnetometer samples are at (nearly) one orientation: spread {spread:.3g} "
            f"is below {MIN_SPREAD_REL:g} of the median norm {np.median(norms):.3g}"
        )
    thickness = float(np.sqrt(lam[0] / lam[2]))
    flatness = float(np.sqrt(lam[1] / lam[2]))
    return m, n_bad, centroid, lam, vec, thickness, flatness


def _robust_sigma(r) -> float:
    return float(1.4826 * np.median(np.abs(r - np.median(r))))


# ----------------------------------------------------------------------------------------
# Algebraic fits in normalised coordinates (unit radius); each returns (centre, L) with
# |L (x − centre)| = 1 on the fitted surface, L symmetric positive definite.
# ----------------------------------------------------------------------------------------


def _sqrtm_spd(M) -> np.ndarray:
    lam, V = np.linalg.eigh(0.5 * (M + M.T))
    return (V * np.sqrt(lam)) @ V.T


def _centre_and_shape(Q, u, const, what: str):
    """Quadric xᵀQx + 2uᵀx + const = 0 → centre c and M with (x − c)ᵀ M (x − c) = 1."""
    c = -np.linalg.solve(Q, u)
    kappa = c @ Q @ c - const
    M = Q / kappa
    lam = np.linalg.eigvalsh(0.5 * (M + M.T))
    if not np.all(lam > 0) or not np.all(np.isfinite(lam)):
        raise CalibrationError(
            f"the algebraic fit is not an {what} (shape eigenvalues {lam}): the data do not "
            "determine a soft-iron calibration"
        )
    return c, M


def _alg_sphere(x):
    d = x.shape[1]
    H = np.column_stack([2 * x, np.ones(x.shape[0])])
    theta, *_ = np.linalg.lstsq(H, np.sum(x * x, axis=1), rcond=None)
    c = theta[:d]
    r2 = theta[d] + c @ c
    if not r2 > 0:
        raise CalibrationError("the sphere fit has no real radius: the data are not on a sphere")
    return c, np.eye(d) / np.sqrt(r2)


def _alg_ellipsoid(x):
    """Li & Griffiths (2004) ellipsoid-specific least squares, k = 4."""
    X, Y, Z = x[:, 0], x[:, 1], x[:, 2]
    D = np.column_stack(
        [X * X, Y * Y, Z * Z, 2 * Y * Z, 2 * X * Z, 2 * X * Y, 2 * X, 2 * Y, 2 * Z, np.ones_like(X)]
    )
    S = D.T @ D
    S11, S12, S22 = S[:6, :6], S[:6, 6:], S[6:, 6:]
    T = np.linalg.solve(S22, S12.T)  # (4, 6)
    Sr = S11 - S12 @ T
    # Constraint kJ − I² = 1 with k = 4 as v1ᵀ C1 v1 (C1 and its inverse written out).
    C1 = np.zeros((6, 6))
    C1[:3, :3] = np.ones((3, 3)) - 2 * np.eye(3)
    C1[3:, 3:] = -4.0 * np.eye(3)
    C1_inv = np.zeros((6, 6))
    C1_inv[:3, :3] = 0.5 * (np.ones((3, 3)) - np.eye(3))
    C1_inv[3:, 3:] = -0.25 * np.eye(3)
    w, V = np.linalg.eig(C1_inv @ Sr)
    real = np.abs(np.imag(w)) <= 1e-9 * np.max(np.abs(w))
    V = np.real(V[:, real])
    # The solution is the eigenvector satisfying the ellipsoid constraint (v1ᵀ C1 v1 > 0);
    # its eigenvalue is ≥ 0 (zero on noise-free data), so select by the constraint.
    q = np.einsum("ij,ik,kj->j", V, C1, V)
    if not np.any(q > 0):
        raise CalibrationError("the ellipsoid-specific fit found no ellipsoid for these data")
    v1 = V[:, int(np.argmax(q))]
    v2 = -T @ v1
    a, b, c, f, g, h = v1
    Q = np.array([[a, h, g], [h, b, f], [g, f, c]])
    centre, M = _centre_and_shape(Q, v2[:3], v2[3], "ellipsoid")
    return centre, _sqrtm_spd(M)


def _alg_ellipse(x):
    """Halír & Flusser (1998) numerically stable direct least-squares ellipse fit."""
    X, Y = x[:, 0], x[:, 1]
    D1 = np.column_stack([X * X, X * Y, Y * Y])
    D2 = np.column_stack([X, Y, np.ones_like(X)])
    S1, S2, S3 = D1.T @ D1, D1.T @ D2, D2.T @ D2
    T = -np.linalg.solve(S3, S2.T)
    M = S1 + S2 @ T
    M = np.array([M[2] / 2.0, -M[1], M[0] / 2.0])
    _, V = np.linalg.eig(M)
    V = np.real(V)
    cond = 4 * V[0] * V[2] - V[1] ** 2
    if not np.any(cond > 0):
        raise CalibrationError("the direct ellipse fit found no ellipse for these data")
    a1 = V[:, int(np.argmax(cond))]
    A, B, C = a1
    Dc, Ec, F = T @ a1
    Q = np.array([[A, B / 2], [B / 2, C]])
    centre, M2 = _centre_and_shape(Q, np.array([Dc / 2, Ec / 2]), F, "ellipse")
    return centre, _sqrtm_spd(M2)


# ----------------------------------------------------------------------------------------
# Robust refinement of the norm residual r = |L (x − c)| − 1
# ----------------------------------------------------------------------------------------


def _triu_index(d):
    return np.triu_indices(d)


def _pack(c, L, sphere: bool):
    if sphere:
        return np.concatenate([c, [1.0 / L[0, 0]]])
    iu = _triu_index(len(c))
    return np.concatenate([c, L[iu]])


def _unpack(p, d, sphere: bool):
    c = p[:d]
    if sphere:
        return c, np.eye(d) / p[d]
    L = np.zeros((d, d))
    iu = _triu_index(d)
    L[iu] = p[d:]
    L = L + np.triu(L, 1).T
    return c, L


def _residual(p, x, sphere):
    d = x.shape[1]
    c, L = _unpack(p, d, sphere)
    if sphere:
        return np.linalg.norm(x - c, axis=1) * L[0, 0] - 1.0
    return np.linalg.norm((x - c) @ L, axis=1) - 1.0


def _jacobian(p, x, sphere):
    d = x.shape[1]
    c, L = _unpack(p, d, sphere)
    diff = x - c
    if sphere:
        R = p[d]
        rho = np.linalg.norm(diff, axis=1)
        rho = np.where(rho > 0, rho, 1.0)
        J = np.empty((x.shape[0], d + 1))
        J[:, :d] = -diff / (rho[:, None] * R)
        J[:, d] = -rho / R**2
        return J
    y = diff @ L
    ny = np.linalg.norm(y, axis=1)
    n = y / np.where(ny > 0, ny, 1.0)[:, None]
    iu, ju = _triu_index(d)
    J = np.empty((x.shape[0], d + iu.size))
    J[:, :d] = -n @ L
    J[:, d:] = np.where(
        iu == ju, n[:, iu] * diff[:, ju], n[:, iu] * diff[:, ju] + n[:, ju] * diff[:, iu]
    )
    return J


def _refine(p0, x, sphere, f_scale):
    res = least_squares(
        _residual,
        p0,
        jac=_jacobian,
        args=(x, sphere),
        loss="huber",
        f_scale=f_scale,
        method="trf",
        x_scale="jac",
        xtol=1e-12,
        ftol=1e-12,
        gtol=1e-12,
        max_nfev=200,
    )
    return res.x


def _robust_fit(x, alg, sphere: bool, robust: bool, min_samples: int):
    """Algebraic fit, trimming, Huber refinement; returns (centre, L, inlier mask)."""
    d = x.shape[1]
    c, L = alg(x)
    p = _pack(c, L, sphere)
    inl = np.ones(x.shape[0], dtype=bool)
    if robust:
        r = _residual(p, x, sphere)
        sig = max(_robust_sigma(r), _SIGMA_FLOOR)
        trial = np.abs(r - np.median(r)) <= OUTLIER_SIGMA * sig
        if trial.sum() >= min_samples and not trial.all():
            inl = trial
            c, L = alg(x[inl])
            p = _pack(c, L, sphere)
        sig = max(_robust_sigma(_residual(p, x[inl], sphere)), _SIGMA_FLOOR)
        p = _refine(p, x, sphere, f_scale=1.5 * sig)
        r = _residual(p, x, sphere)
        sig = max(_robust_sigma(r), _SIGMA_FLOOR)
        trial = np.abs(r) <= OUTLIER_SIGMA * sig
        if trial.sum() >= min_samples:
            inl = trial
        p = _refine(p, x[inl], sphere, f_scale=1.5 * sig)
    else:
        p = least_squares(
            _residual,
            p,
            jac=_jacobian,
            args=(x, sphere),
            method="lm",
            xtol=1e-12,
            ftol=1e-12,
            gtol=1e-12,
        ).x
    c_std = _centre_std(p, x[inl], sphere)
    c, L = _unpack(p, d, sphere)
    if sphere:
        L = np.abs(L)
    else:
        # |L y| = |(−L) y| etc.: restore the positive-definite root with the same norms.
        L = _sqrtm_spd(L.T @ L)
    return c, L, inl, c_std


def _centre_std(p, x, sphere) -> float:
    """Largest standard deviation of a centre component, σ² (JᵀJ)⁻¹ by SVD (no inverse)."""
    d = x.shape[1]
    J = _jacobian(p, x, sphere)
    r = _residual(p, x, sphere)
    dof = max(x.shape[0] - p.size, 1)
    sigma2 = max(float(r @ r) / dof, _SIGMA_FLOOR**2)
    _, sv, Vt = np.linalg.svd(J, full_matrices=False)
    if sv[-1] <= sv[0] * 1e-12:
        return float("inf")
    var = sigma2 * np.sum((Vt[:, :d] / sv[:, None]) ** 2, axis=0)
    return float(np.sqrt(var.max()))


# ----------------------------------------------------------------------------------------
# Quality
# ----------------------------------------------------------------------------------------


def _fibonacci_sphere(n):
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    rho = np.sqrt(1 - z * z)
    phi = np.pi * (3 - np.sqrt(5)) * k
    return np.column_stack([rho * np.cos(phi), rho * np.sin(phi), z])


_CELLS = _fibonacci_sphere(_COVERAGE_CELLS)


def direction_quality(mag_b, offset) -> tuple[tuple, float]:
    """(ascending eigenvalues of the unit-direction scatter, sphere-cell coverage fraction)
    of ``mag_b − offset``; see :class:`MagCalQuality`."""
    d = np.asarray(mag_b, dtype=float) - np.asarray(offset, dtype=float)
    n = np.linalg.norm(d, axis=1)
    u = d[n > 0] / n[n > 0, None]
    if u.shape[0] == 0:
        return (0.0, 0.0, 0.0), 0.0
    lam = np.linalg.eigvalsh(u.T @ u / u.shape[0])
    cells = np.argmax(u @ _CELLS.T, axis=1)
    return tuple(float(v) for v in lam), float(np.unique(cells).size / _COVERAGE_CELLS)


def _spread(v) -> float:
    n = np.linalg.norm(v, axis=1)
    return float(np.std(n) / np.mean(n))


def _quality(m, m_cal, offset, inl, n_bad, thickness, planar, norm_rms, notes, offset_std):
    eig, cov = direction_quality(m[inl], offset)
    return MagCalQuality(
        n_samples=int(m.shape[0]),
        n_nan_dropped=int(n_bad),
        n_outliers=int(np.count_nonzero(~inl)),
        norm_rms=float(norm_rms),
        norm_spread_before=_spread(m[inl]),
        norm_spread_after=_spread(m_cal[inl]),
        thickness_ratio=float(thickness),
        direction_eigenvalues=eig,
        sphere_coverage=cov,
        planar=bool(planar),
        offset_std_max=float(offset_std),
        notes=tuple(notes),
    )


# Planar and full fits
# ----------------------------------------------------------------------------------------


def _plane_frame(vec):
    """Right-handed [e1, e2, n] from covariance eigenvectors (ascending eigenvalues)."""
    n = vec[:, 0]
    e1 = vec[:, 2]
    e2 = np.cross(n, e1)
    return np.column_stack([e1, e2, n])


def _gravity_frame(n):
    """Right-handed [e1, e2, n] with e1 the body x axis projected on the plane ⟂ n."""
    axis = np.eye(3)[int(np.argmin(np.abs(n)))] if abs(n[0]) > 0.9 else np.eye(3)[0]
    e1 = axis - n * (n @ axis)
    e1 /= np.linalg.norm(e1)
    return np.column_stack([e1, np.cross(n, e1), n])


def _robust_plane(m, centroid, vec, min_samples):
    """The samples' plane (centroid, covariance eigenvectors), refitted without the samples
    farther from it than :data:`OUTLIER_SIGMA` robust σ (a disturbance would tilt it)."""
    scale = float(np.sqrt(np.mean(np.sum((m - centroid) ** 2, axis=1))))
    keep = np.ones(m.shape[0], dtype=bool)
    for _ in range(3):
        d = (m - centroid) @ vec[:, 0]
        sig = max(_robust_sigma(d), _SIGMA_FLOOR * scale)
        trial = np.abs(d - np.median(d)) <= OUTLIER_SIGMA * sig
        if trial.sum() < min_samples or np.array_equal(trial, keep):
            break
        keep = trial
        centroid = m[keep].mean(axis=0)
        dm = m[keep] - centroid
        vec = np.linalg.eigh(dm.T @ dm / dm.shape[0])[1]
    return centroid, vec


def _check_up(up_b):
    """``up_b`` (3,) or samples (M, 3) → the unit downward normal (None without one)."""
    if up_b is None:
        return None
    u = np.asarray(up_b, dtype=float)
    if u.ndim == 2 and u.shape[1] == 3:
        u = u[np.all(np.isfinite(u), axis=1)]
        u = u.mean(axis=0) if u.shape[0] else np.full(3, np.nan)
    if u.shape != (3,):
        raise ValueError(f"up_b must have shape (3,) or (M, 3), got {np.shape(up_b)}")
    norm = float(np.linalg.norm(u))
    if not (np.isfinite(norm) and norm > 0):
        raise ValueError(f"up_b must be a finite nonzero direction, got {u!r}")
    return -u / norm


def up_from_accelerometer(acc_b, gyr_b=None, *, norm_tol: float = UP_NORM_TOL,
                          rate_max: float = UP_RATE_MAX) -> np.ndarray:
    """Mean direction (unit, body axes) of the specific force ``acc_b`` (N, 3) over the
    low-dynamics samples: norm within ``norm_tol`` of the median norm (any unit) and, with
    ``gyr_b`` (N, 3, rad/s), rate below ``rate_max``.  Specific force at rest points up, so
    this is ``up_b`` for :func:`fit_ellipsoid` / :func:`fit_hard_iron`.  Turns bias a plain
    mean by their centripetal acceleration (simulated car: 1.2° against 0.65° of tilt), hence
    the selection.  CalibrationError when no sample qualifies."""
    a = np.asarray(acc_b, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"acc_b must have shape (N, 3), got {a.shape}")
    ok = np.all(np.isfinite(a), axis=1)
    n = np.linalg.norm(a, axis=1)
    if not ok.any() or not np.median(n[ok]) > 0:
        raise CalibrationError(
            "the accelerometer has no finite nonzero sample for the up direction"
        )
    ok &= np.abs(n - np.median(n[ok])) <= norm_tol * np.median(n[ok])
    if gyr_b is not None:
        w = np.asarray(gyr_b, dtype=float)
        if w.shape != a.shape:
            raise ValueError(f"gyr_b must have the shape of acc_b {a.shape}, got {w.shape}")
        with np.errstate(invalid="ignore"):
            ok &= np.linalg.norm(w, axis=1) < rate_max
    if not ok.any():
        rate = f", rate below {rate_max:g} rad/s" if gyr_b is not None else ""
        raise CalibrationError(
            f"no low-dynamics accelerometer sample (norm within {norm_tol:.0%} of the "
            f"median{rate}) for the up direction"
        )
    u = a[ok].mean(axis=0)
    return u / np.linalg.norm(u)


def _check_prior(prior_offset):
    if prior_offset is None:
        return np.zeros(3), False
    p = np.asarray(prior_offset, dtype=float).reshape(-1)
    if p.size != 3 or not np.all(np.isfinite(p)):
        raise ValueError(f"prior_offset must be 3 finite numbers, got {prior_offset!r}")
    return p, True


def _check_mode(mode):
    if mode not in ("auto", "full", "planar"):
        raise ValueError(f"mode must be 'auto', 'full' or 'planar', got {mode!r}")


def _check_offset_std(offset_std, scale, max_offset_std_rel, what):
    if not offset_std <= max_offset_std_rel * scale:
        raise CalibrationError(
            f"the {what} fit does not determine the offset: its standard deviation "
            f"{offset_std:.3g} exceeds {max_offset_std_rel:g} of the field strength {scale:.3g}"
        )


def _check_axis_ratio(L, max_axis_ratio):
    lam = np.linalg.eigvalsh(L)
    if not lam[0] > 0:
        raise CalibrationError(f"the fitted surface is not an ellipsoid (eigenvalues {lam})")
    ratio = float(lam[-1] / lam[0])
    if ratio > max_axis_ratio:
        raise CalibrationError(
            f"the fitted ellipsoid's axis ratio {ratio:.3g} exceeds {max_axis_ratio:g}: "
            "not a plausible soft-iron distortion (too little orientation coverage?)"
        )


def _check_full_coverage(q: MagCalQuality):
    # A full fit from a small cap of directions is unreliable however well it fits.
    if q.direction_eigenvalues[1] + q.direction_eigenvalues[0] < 0.01:
        raise CalibrationError(
            "magnetometer directions about the fitted centre span too small a cap of the "
            f"sphere (scatter eigenvalues {q.direction_eigenvalues}) for a full fit"
        )


def _fit_planar(
    data,
    soft_iron,
    robust,
    min_samples,
    prior_offset,
    min_planar_coverage_rad,
    planar_thickness,
    max_axis_ratio,
    max_offset_std_rel,
    notes,
    down,
):
    m, n_bad, centroid, _, vec, thickness, flatness = data
    if flatness < planar_thickness:
        raise CalibrationError(
            f"magnetometer samples lie along a line (in-plane ratio {flatness:.3g}): "
            "the data determine no calibration"
        )
    prior, has_prior = _check_prior(prior_offset)
    c_data, vec = _robust_plane(m, centroid, vec, min_samples)
    if down is None:
        centroid = c_data
        E = _plane_frame(vec)
    else:
        tilt = float(np.arccos(min(abs(float(vec[:, 0] @ down)), 1.0)))
        if tilt > MAX_PLANE_TILT_RAD:
            raise CalibrationError(
                f"the magnetometer samples' plane is tilted {np.degrees(tilt):.1f}° from the "
                f"plane perpendicular to up_b (more than {np.degrees(MAX_PLANE_TILT_RAD):.0f}°): "
                "the sensor did not turn about the vertical, or up_b is wrong"
            )
        E = _gravity_frame(down)
    n = E[:, 2]
    p2 = (m - centroid) @ E[:, :2]
    s = float(np.sqrt(np.mean(np.sum(p2 * p2, axis=1))))
    x = p2 / s
    alg = _alg_ellipse if soft_iron else _alg_sphere
    c2, L2, inl, c_std = _robust_fit(x, alg, not soft_iron, robust, min_samples)
    cov = heading_coverage(np.arctan2(x[inl, 1] - c2[1], x[inl, 0] - c2[0]))
    if cov < min_planar_coverage_rad:
        raise CalibrationError(
            f"planar magnetometer data cover {np.degrees(cov):.1f}° of directions in their "
            f"plane, less than the {np.degrees(min_planar_coverage_rad):.1f}° needed"
        )
    # In-plane centre from the fit; along the normal only the prior (or 0).
    offset = centroid - n * (n @ centroid) + E[:, :2] @ (s * c2) + n * (n @ prior)
    L2_raw = L2 / s
    if soft_iron:
        _check_axis_ratio(L2_raw, max_axis_ratio)
    radius = float(np.linalg.det(L2_raw) ** -0.5)  # circle of the ellipse's area
    offset_std = s * c_std
    _check_offset_std(offset_std, radius, max_offset_std_rel, "planar")
    W2 = radius * L2_raw
    W = E @ np.block([[W2, np.zeros((2, 1))], [np.zeros((1, 2)), np.ones((1, 1))]]) @ E.T
    W = 0.5 * (W + W.T)
    m_cal = (m - offset) @ W.T
    r_in_plane = np.linalg.norm(m_cal @ E[:, :2], axis=1)
    norm_rms = float(np.sqrt(np.mean((r_in_plane[inl] - radius) ** 2)))
    what = "hard- and soft-iron" if soft_iron else "hard-iron"
    src = "taken from prior_offset" if has_prior else "fixed at 0"
    nv = f"[{n[0]:.3f}, {n[1]:.3f}, {n[2]:.3f}]"
    if down is None:
        notes = [
            *notes,
            (
                f"planar data (thickness ratio {thickness:.3g}): only the in-plane {what} "
                f"terms are estimated, in the samples' own plane; the offset along its normal "
                f"n = {nv} is {src}, not estimated"
            ),
            (
                "plane from the samples, no up_b: soft-iron cross terms tilt it from the "
                "horizontal and the vertical field then leaks into the horizontal components "
                "(give up_b, the accelerometer's up direction, for a ground vehicle)"
            ),
        ]
    else:
        notes = [
            *notes,
            (
                f"planar data (thickness ratio {thickness:.3g}): only the horizontal {what} "
                f"terms are estimated, in the plane perpendicular to gravity (up_b; normal "
                f"n = {nv}, the samples' plane is tilted {np.degrees(tilt):.2f}° from it); the "
                f"vertical offset (along n) is {src}, not estimated"
            ),
        ]
    if soft_iron:
        notes.append(
            "W is the identity along the plane normal: the vertical soft-iron terms are not "
            "determined by planar data; field_strength is the in-plane radius"
        )
    if down is not None:
        notes.append(
            "the in-plane offset includes the soft-iron coupling of the vertical field "
            "(it is not the bare hard iron)"
        )
    q = _quality(m, m_cal, offset, inl, n_bad, thickness, True, norm_rms, notes, offset_std)
    return offset, W, radius, q, n


def _fit_full(
    data,
    soft_iron,
    robust,
    min_samples,
    planar_thickness,
    max_axis_ratio,
    max_offset_std_rel,
    notes,
):
    m, n_bad, centroid, _, _, thickness, _ = data
    if thickness < planar_thickness:
        raise CalibrationError(
            f"magnetometer samples are planar (thickness ratio {thickness:.3g} < "
            f"{planar_thickness:g}): a full fit would invent the out-of-plane offset; "
            "use mode='planar' (or 'auto')"
        )
    s = float(np.sqrt(np.mean(np.sum((m - centroid) ** 2, axis=1))))
    x = (m - centroid) / s
    alg = _alg_ellipsoid if soft_iron else _alg_sphere
    c, L, inl, c_std = _robust_fit(x, alg, not soft_iron, robust, min_samples)
    L_raw = L / s
    if soft_iron:
        _check_axis_ratio(L_raw, max_axis_ratio)
    offset = centroid + s * c
    F = float(np.linalg.det(L_raw) ** (-1.0 / 3.0))
    W = F * L_raw
    W = 0.5 * (W + W.T)
    m_cal = (m - offset) @ W.T
    norm_rms = float(np.sqrt(np.mean((np.linalg.norm(m_cal[inl], axis=1) - F) ** 2)))
    q = _quality(m, m_cal, offset, inl, n_bad, thickness, False, norm_rms, notes, s * c_std)
    _check_full_coverage(q)
    _check_offset_std(s * c_std, F, max_offset_std_rel, "ellipsoid" if soft_iron else "sphere")
    return offset, W, F, q


def _fit(
    mag_b,
    soft_iron,
    mode,
    prior_offset,
    robust,
    min_samples,
    max_nan_fraction,
    planar_thickness,
    max_axis_ratio,
    min_planar_coverage_rad,
    max_offset_std_rel,
    up_b,
):
    _check_mode(mode)
    down = _check_up(up_b)
    data = _prepare(mag_b, min_samples, max_nan_fraction)
    n_bad, thickness = data[1], data[5]
    notes = [f"{n_bad} NaN/inf samples dropped"] if n_bad else []
    planar_args = (
        soft_iron,
        robust,
        min_samples,
        prior_offset,
        min_planar_coverage_rad,
        planar_thickness,
        max_axis_ratio,
        max_offset_std_rel,
    )
    if mode == "planar" or (mode == "auto" and thickness < planar_thickness):
        return _fit_planar(data, *planar_args, notes, down)
    try:
        return (
            *_fit_full(
                data,
                soft_iron,
                robust,
                min_samples,
                planar_thickness,
                max_axis_ratio,
                max_offset_std_rel,
                notes,
            ),
            None,
        )
    except CalibrationError as exc:
        # No silent planar fallback: on tilted data a planar fit with an unknown
        # out-of-plane offset gives large heading errors under tilt compensation.
        if mode == "auto" and thickness < 2 * planar_thickness:
            raise CalibrationError(
                f"{exc}. The data are thin (thickness ratio {thickness:.3g}): rotate the "
                "sensor through more orientations, or use mode='planar' with a "
                "prior_offset for the out-of-plane offset"
            ) from None
        raise


def fit_hard_iron(
    mag_b,
    *,
    mode: str = "auto",
    prior_offset=None,
    robust: bool = True,
    min_samples: int = MIN_SAMPLES_SPHERE,
    max_nan_fraction: float = MAX_NAN_FRACTION,
    planar_thickness: float = PLANAR_THICKNESS,
    min_planar_coverage_rad: float = np.pi,
    max_offset_std_rel: float = MAX_OFFSET_STD_REL,
    up_b=None,
) -> HardIronCalibration:
    """Hard-iron offset and field radius by a (robust) sphere fit of ``mag_b`` (N, 3).

    ``mode``: ``"auto"`` (planar when the thickness ratio is below ``planar_thickness``),
    ``"full"`` (refuses planar data) or ``"planar"`` (circle fit in the plane perpendicular
    to ``up_b`` when given, else in the samples' plane; offset along the normal from
    ``prior_offset`` or 0).  ``up_b``: gravity's up direction in body axes, (3,) or
    accelerometer samples (M, 3) whose mean is used (:func:`up_from_accelerometer` selects
    low-dynamics ones); planar fits only.  See the module docstring for refusals.
    """
    offset, _, radius, q, normal = _fit(
        mag_b,
        False,
        mode,
        prior_offset,
        robust,
        max(int(min_samples), MIN_SAMPLES_SPHERE),
        max_nan_fraction,
        planar_thickness,
        np.inf,
        min_planar_coverage_rad,
        max_offset_std_rel,
        up_b,
    )
    return HardIronCalibration(offset, radius, q, plane_normal=normal)


def fit_ellipsoid(
    mag_b,
    *,
    mode: str = "auto",
    prior_offset=None,
    robust: bool = True,
    min_samples: int = MIN_SAMPLES_ELLIPSOID,
    max_nan_fraction: float = MAX_NAN_FRACTION,
    planar_thickness: float = PLANAR_THICKNESS,
    max_axis_ratio: float = MAX_AXIS_RATIO,
    min_planar_coverage_rad: float = np.pi,
    max_offset_std_rel: float = MAX_OFFSET_STD_REL,
    up_b=None,
) -> EllipsoidCalibration:
    """Hard-iron offset and soft-iron matrix by a (robust) ellipsoid fit of ``mag_b`` (N, 3).

    ``mode``: ``"auto"`` (planar when the thickness ratio is below ``planar_thickness``),
    ``"full"`` (refuses planar data) or ``"planar"`` (2-D ellipse in the plane
    perpendicular to ``up_b`` when given, else in the samples' plane; offset along the
    normal from ``prior_offset`` or 0; ``W`` identity along the normal).  ``up_b``:
    gravity's up direction in body axes, (3,) or accelerometer samples (M, 3) whose mean is
    used (:func:`up_from_accelerometer` selects low-dynamics ones); planar fits only.  See
    the module docstring for the choice of plane and for refusals.
    """
    offset, W, F, q, normal = _fit(
        mag_b,
        True,
        mode,
        prior_offset,
        robust,
        max(int(min_samples), MIN_SAMPLES_ELLIPSOID),
        max_nan_fraction,
        planar_thickness,
        max_axis_ratio,
        min_planar_coverage_rad,
        max_offset_std_rel,
        up_b,
    )
    return EllipsoidCalibration(offset, W, F, q, plane_normal=normal)
