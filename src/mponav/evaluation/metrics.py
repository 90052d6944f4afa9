"""Attitude error metrics: an estimate against a reference, at the reference times.

Alignment
    The estimate (at the IMU times) is resampled onto the reference times by quaternion
    slerp between the two neighbouring estimate samples.  A reference sample counts only if
    it lies inside the estimate's time span, both neighbouring estimate samples are finite,
    the reference quaternion is finite, ``reference.valid`` is True, and it is not in the
    first ``skip_s`` seconds (counted from the first estimate sample; default 0: nothing is
    skipped, as in the BROAD protocol, which evaluates from the start).
Euler errors (the paper's Tables 2-3)
    ``wrap(estimate − reference)`` per angle (roll, pitch, yaw), each wrapped to (−π, π], so
    a heading jump of 360° is not an error.  Per angle: mean and standard deviation
    (population, ddof = 0) of the absolute error, RMSE and maximum absolute error, in
    degrees.  Near pitch = ±90° roll and yaw are not separable and their errors mean little;
    the quaternion errors below are well defined everywhere.
Quaternion errors (the BROAD benchmark's protocol, Laidig et al. 2021)
    ``q_err = q_est ⊗ q_ref⁻¹`` (an error rotation in the navigation frame);
    total error ``2·acos|w|``, heading error ``2·atan(|z / w|)`` (about the vertical) and
    inclination error ``2·acos(√(w² + z²))`` (tilt of the vertical); RMSE over the counted
    samples.
"""

from __future__ import annotations

import numpy as np

from mponav.errors import MponavError
from mponav.estimators.base import Estimate
from mponav.log import ReferenceStream
from mponav.rotation import (
    euler_from_q_wxyz,
    q_conjugate,
    q_from_rotvec,
    q_multiply,
    q_normalize,
    rotvec_from_q,
    wrap_pi,
)

__all__ = [
    "ANGLES",
    "angle_stats",
    "attitude_metrics",
    "broad_errors",
    "broad_metrics",
    "euler_errors",
    "evaluation_mask",
    "resample_estimate",
]

#: Order of the Euler angles in every array and in the metric dictionaries.
ANGLES = ("roll", "pitch", "yaw")


def resample_estimate(est: Estimate, t_ref) -> np.ndarray:
    """The estimate's attitude at the times ``t_ref`` by slerp, shape (len(t_ref), 4).

    Rows are NaN where ``t_ref`` is outside ``[est.t[0], est.t[-1]]`` or a neighbouring
    estimate sample is not finite.  A time that equals an estimate sample returns that
    sample (normalised) exactly.
    """
    t_est = np.asarray(est.t, dtype=float)
    q_est = np.asarray(est.q_wxyz, dtype=float)
    t_ref = np.asarray(t_ref, dtype=float)
    if t_ref.ndim != 1:
        raise ValueError(f"t_ref must be 1-D, has shape {t_ref.shape}")
    if t_est.ndim != 1 or q_est.shape != (len(t_est), 4):
        raise ValueError(
            f"estimate {est.method!r}: t must be (N,) and q_wxyz (N, 4); "
            f"got {t_est.shape} and {q_est.shape}"
        )
    out = np.full((len(t_ref), 4), np.nan)
    if len(t_est) == 0:
        return out
    if len(t_est) > 1 and not (np.diff(t_est) > 0).all():
        raise ValueError(f"estimate {est.method!r}: t must be strictly increasing")
    with np.errstate(invalid="ignore", divide="ignore"):
        q_est = q_normalize(q_est)
    inside = np.isfinite(t_ref) & (t_ref >= t_est[0]) & (t_ref <= t_est[-1])
    if len(t_est) == 1:
        out[inside] = q_est[0]
        return out
    t = t_ref[inside]
    i = np.clip(np.searchsorted(t_est, t, side="right") - 1, 0, len(t_est) - 2)
    u = (t - t_est[i]) / (t_est[i + 1] - t_est[i])
    q0, q1 = q_est[i], q_est[i + 1]
    with np.errstate(invalid="ignore"):
        # Shortest arc: rotvec_from_q canonicalises dq, so q1 and -q1 give the same path.
        rv = rotvec_from_q(q_multiply(q_conjugate(q0), q1))
        q = q_multiply(q0, q_from_rotvec(u[:, None] * rv))
    # On a sample, take it as it is (exact, and valid even if its neighbour is NaN).
    q = np.where((u == 0.0)[:, None], q0, q)
    out[inside] = np.where((u == 1.0)[:, None], q1, q)
    return out


def evaluation_mask(est: Estimate, ref: ReferenceStream, q_est_at_ref=None, *,
                    skip_s: float = 0.0) -> np.ndarray:
    """Boolean mask over the reference samples that count (see the module docstring)."""
    if not np.isfinite(skip_s) or skip_s < 0:
        raise ValueError(f"skip_s must be a finite number >= 0, got {skip_s!r}")
    if q_est_at_ref is None:
        q_est_at_ref = resample_estimate(est, ref.t)
    mask = np.isfinite(q_est_at_ref).all(axis=1)
    mask &= np.isfinite(ref.q_wxyz).all(axis=1)
    mask &= np.asarray(ref.valid, dtype=bool)
    if skip_s > 0 and len(est.t):
        mask &= ref.t >= est.t[0] + skip_s
    return mask


def _aligned(est: Estimate, ref: ReferenceStream, skip_s: float):
    """(q_est at the reference times, reference q normalised, mask of the counted samples)."""
    if len(ref.t) == 0:
        raise MponavError("the reference has no samples")
    q_est = resample_estimate(est, ref.t)
    mask = evaluation_mask(est, ref, q_est, skip_s=skip_s)
    with np.errstate(invalid="ignore", divide="ignore"):
        q_ref = q_normalize(np.asarray(ref.q_wxyz, dtype=float))
    return q_est, q_ref, mask


def euler_errors(est: Estimate, ref: ReferenceStream, *, skip_s: float = 0.0):
    """Per-angle errors ``wrap(estimate − reference)`` in rad at every reference time.

    Returns ``(t, err)`` with ``t = ref.t`` and ``err`` of shape (len(t), 3) ordered
    (roll, pitch, yaw), each in (−π, π]; rows that do not count are NaN.
    """
    q_est, q_ref, mask = _aligned(est, ref, skip_s)
    err = np.full((len(ref.t), 3), np.nan)
    if mask.any():
        err[mask] = wrap_pi(euler_from_q_wxyz(q_est[mask]) - euler_from_q_wxyz(q_ref[mask]))
    return np.asarray(ref.t, dtype=float), err


def angle_stats(err_rad) -> dict:
    """Statistics of one angle's error (1-D, rad; NaN ignored), in degrees.

    ``mae_deg`` mean absolute error, ``std_deg`` standard deviation of the absolute error
    (ddof = 0), ``rmse_deg``, ``max_deg`` maximum absolute error, ``n`` counted samples.
    NaN statistics when there is no finite sample.
    """
    e = np.asarray(err_rad, dtype=float)
    if e.ndim != 1:
        raise ValueError(f"err_rad must be 1-D (one angle), has shape {e.shape}")
    a = np.abs(e[np.isfinite(e)])
    if a.size == 0:
        nan = float("nan")
        return {"mae_deg": nan, "std_deg": nan, "rmse_deg": nan, "max_deg": nan, "n": 0}
    a = np.degrees(a)
    return {
        "mae_deg": float(a.mean()),
        "std_deg": float(a.std()),
        "rmse_deg": float(np.sqrt(np.mean(a * a))),
        "max_deg": float(a.max()),
        "n": int(a.size),
    }


def _throughput(est: Estimate) -> tuple[float, float]:
    rt = float(est.runtime_s)
    sps = len(est.t) / rt if np.isfinite(rt) and rt > 0 else float("nan")
    return rt, float(sps)


def attitude_metrics(est: Estimate, ref: ReferenceStream, *, skip_s: float = 0.0) -> dict:
    """Every metric of one estimate, shaped for the JSON report.

    ``{"roll": angle_stats, "pitch": ..., "yaw": ..., "quaternion": broad metrics,
    "runtime_s", "samples_per_s" (IMU samples per second of run time), "evaluated_samples",
    "excluded_samples", "skip_s"}``.  Raises :class:`~mponav.errors.MponavError` when no
    reference sample counts (no overlap in time, or every one invalid/NaN).
    """
    q_est, q_ref, mask = _aligned(est, ref, skip_s)
    n = int(mask.sum())
    if n == 0:
        span = (f"{est.t[0]:.3f}..{est.t[-1]:.3f} s" if len(est.t) else "empty")
        raise MponavError(
            f"no reference sample to compare {est.method!r} with: the reference "
            f"({ref.t[0]:.3f}..{ref.t[-1]:.3f} s) and the estimate ({span}) do not overlap "
            f"in time after skip_s={skip_s:g} s, or every overlapping reference sample is "
            "NaN or marked invalid"
        )
    err = wrap_pi(euler_from_q_wxyz(q_est[mask]) - euler_from_q_wxyz(q_ref[mask]))
    out: dict = {name: angle_stats(err[:, k]) for k, name in enumerate(ANGLES)}
    out["quaternion"] = _broad_summary(broad_errors(q_est[mask], q_ref[mask]))
    out["runtime_s"], out["samples_per_s"] = _throughput(est)
    out["evaluated_samples"] = n
    out["excluded_samples"] = int(len(ref.t) - n)
    out["skip_s"] = float(skip_s)
    return out


def broad_errors(q_est, q_ref) -> dict[str, np.ndarray]:
    """BROAD error angles (rad) of ``q_err = q_est ⊗ q_ref⁻¹``: ``total``, ``heading``,
    ``inclination``, each of shape ``q_est.shape[:-1]``; NaN where an input is NaN.

    Computed with ``atan2`` forms of the protocol's ``acos`` formulas (identical angles for
    a unit quaternion, accurate near zero error).
    """
    q_est = np.asarray(q_est, dtype=float)
    q_ref = np.asarray(q_ref, dtype=float)
    if q_est.shape != q_ref.shape or q_est.shape[-1:] != (4,):
        raise ValueError(
            f"q_est and q_ref must both have shape (..., 4); got {q_est.shape} and {q_ref.shape}"
        )
    with np.errstate(invalid="ignore", divide="ignore"):
        q = q_multiply(q_normalize(q_est), q_conjugate(q_normalize(q_ref)))
        w, z = np.abs(q[..., 0]), np.abs(q[..., 3])
        xy = np.hypot(q[..., 1], q[..., 2])
        # The BROAD formulas written with atan2, the same angles for a unit quaternion:
        # acos(c) loses half the digits near c = 1 (an error of 1e-8 rad reads as 1e-6°).
        total = 2.0 * np.arctan2(np.hypot(xy, z), w)  # 2·acos|w|
        heading = 2.0 * np.arctan2(z, w)  # 2·atan(|z/w|), defined at w = 0 too
        inclination = 2.0 * np.arctan2(xy, np.hypot(w, z))  # 2·acos(√(w² + z²))
    return {"total": total, "heading": heading, "inclination": inclination}


def _broad_summary(errs: dict[str, np.ndarray]) -> dict:
    out = {}
    for name, e in errs.items():
        e = e[np.isfinite(e)]
        out[f"{name}_rmse_deg"] = float(np.degrees(np.sqrt(np.mean(e * e)))) if e.size else float("nan")
    out["n"] = int(np.isfinite(errs["total"]).sum())
    return out


def broad_metrics(est: Estimate, ref: ReferenceStream, *, skip_s: float = 0.0) -> dict:
    """BROAD RMSEs in degrees over the counted samples:
    ``{"total_rmse_deg", "heading_rmse_deg", "inclination_rmse_deg", "n"}``."""
    q_est, q_ref, mask = _aligned(est, ref, skip_s)
    return _broad_summary(broad_errors(q_est[mask], q_ref[mask]))
