"""Attitude kinematics (paper eq. 4) and propagation.

``euler_rates`` is the paper's eq. 4; it is singular at pitch = ±90° (gimbal lock).  Rule:
where ``|cos θ| < GIMBAL_COS_MIN`` the rates are computed with ``cos θ`` clamped to
``±GIMBAL_COS_MIN`` (finite, flagged through :func:`near_gimbal_lock`), and every estimator
propagates the attitude as a quaternion (:func:`propagate_q_wxyz`), which has no
singularity — Euler angles are only read out.
"""

from __future__ import annotations

import numpy as np

from mponav.rotation import q_from_rotvec, q_multiply, q_normalize

__all__ = ["GIMBAL_COS_MIN", "euler_rates", "integrate_gyro", "near_gimbal_lock", "propagate_q_wxyz"]

#: |cos(pitch)| below which eq. 4 is evaluated with a clamped cos(pitch)
GIMBAL_COS_MIN = 1e-6


def near_gimbal_lock(euler, cos_min: float = GIMBAL_COS_MIN):
    """True where the pitch is within the clamped band around ±90°."""
    return np.abs(np.cos(np.asarray(euler, float)[..., 1])) < cos_min


def euler_rates(euler, omega_nb_b):
    """``(φ', θ', ψ')`` from ``(roll, pitch, yaw)`` and body rates (paper eq. 4)."""
    e = np.asarray(euler, dtype=float)
    w = np.asarray(omega_nb_b, dtype=float)
    sr, cr = np.sin(e[..., 0]), np.cos(e[..., 0])
    cp = np.cos(e[..., 1])
    cp = np.where(np.abs(cp) < GIMBAL_COS_MIN, np.copysign(GIMBAL_COS_MIN, cp), cp)
    sp = np.sin(e[..., 1])
    a = w[..., 1] * sr + w[..., 2] * cr
    return np.stack([w[..., 0] + a * sp / cp, w[..., 1] * cr - w[..., 2] * sr, a / cp], -1)


def propagate_q_wxyz(q_wxyz, omega_nb_b, dt):
    """One step ``q ⊗ exp(½ ω dt)`` for a body rate constant over the step (exact then)."""
    return q_normalize(q_multiply(q_wxyz, q_from_rotvec(np.asarray(omega_nb_b, float) * dt)))


def integrate_gyro(q0_wxyz, t, omega_nb_b):
    """Attitude at every time of ``t`` from ``q0`` and rates ``omega[k]`` held over
    ``[t_k, t_k+1)``."""
    t = np.asarray(t, float)
    w = np.asarray(omega_nb_b, float)
    out = np.empty((len(t), 4))
    out[0] = q_normalize(q0_wxyz)
    dq = q_from_rotvec(w[:-1] * np.diff(t)[:, None])
    for k in range(1, len(t)):
        out[k] = q_multiply(out[k - 1], dq[k - 1])
    return q_normalize(out)
