"""Rotations: z-y-x Euler angles, direction-cosine matrices ``C_nb`` and quaternions ``q_wxyz``.

Every function is vectorised over leading axes.  ``C_nb`` maps body (FRD) vectors into the
navigation frame (NED); ``q_wxyz`` is the same rotation as a Hamilton quaternion, scalar
first.  Euler arrays are ``(..., 3)`` ordered ``(roll, pitch, yaw)`` in radians.

Gimbal lock: at pitch = ±90° roll and yaw are not separable; :func:`euler_from_C_nb`
then returns roll = 0 and puts the whole rotation about the vertical into yaw (the rule
scipy uses too).  The matrix or quaternion is always well defined.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "Q_NED_FROM_ENU",
    "Q_NED_FROM_NWU",
    "C_nb_from_euler",
    "C_nb_from_q_wxyz",
    "euler_from_C_nb",
    "euler_from_q_wxyz",
    "q_canonical",
    "q_conjugate",
    "q_from_rotvec",
    "q_multiply",
    "q_normalize",
    "q_wxyz_from_C_nb",
    "q_wxyz_from_euler",
    "rotvec_from_q",
    "skew",
    "wrap_pi",
]

#: |cos(pitch)| below which the Euler extraction treats the attitude as gimbal-locked.
GIMBAL_LOCK_COS = 1e-9
#: NED ← ENU: x_NED = y_ENU, y_NED = x_ENU, z_NED = −z_ENU (180° about the (1, 1, 0)/√2 axis).
Q_NED_FROM_ENU = np.array([0.0, np.sqrt(0.5), np.sqrt(0.5), 0.0])
#: NED ← NWU: x_NED = x_NWU, y_NED = −y_NWU, z_NED = −z_NWU (180° about x).
Q_NED_FROM_NWU = np.array([0.0, 1.0, 0.0, 0.0])


def wrap_pi(angle):
    """Wrap angles (rad) to (-π, π]."""
    a = np.asarray(angle, dtype=float)
    out = np.pi - np.mod(np.pi - a, 2.0 * np.pi)
    return out if out.ndim else float(out)


def skew(v):
    """Cross-product matrix ``[v×]`` so that ``skew(a) @ b == cross(a, b)``."""
    v = np.asarray(v, dtype=float)
    z = np.zeros(v.shape[:-1])
    return np.stack(
        [
            np.stack([z, -v[..., 2], v[..., 1]], -1),
            np.stack([v[..., 2], z, -v[..., 0]], -1),
            np.stack([-v[..., 1], v[..., 0], z], -1),
        ],
        -2,
    )


def C_nb_from_euler(euler):
    """DCM body→NED from ``(roll, pitch, yaw)`` (paper eq. 1-3: C_b^n = (C3 C2 C1)ᵀ)."""
    e = np.asarray(euler, dtype=float)
    sr, cr = np.sin(e[..., 0]), np.cos(e[..., 0])
    sp, cp = np.sin(e[..., 1]), np.cos(e[..., 1])
    sy, cy = np.sin(e[..., 2]), np.cos(e[..., 2])
    return np.stack(
        [
            np.stack([cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy], -1),
            np.stack([cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy], -1),
            np.stack([-sp, sr * cp, cr * cp], -1),
        ],
        -2,
    )


def euler_from_C_nb(C_nb):
    """``(roll, pitch, yaw)`` from a body→NED DCM; see the module note on gimbal lock."""
    C = np.asarray(C_nb, dtype=float)
    return _euler_from_entries(C[..., 0, 0], C[..., 0, 1], C[..., 1, 0], C[..., 1, 1],
                               C[..., 2, 0], C[..., 2, 1], C[..., 2, 2])


def _euler_from_entries(c00, c01, c10, c11, c20, c21, c22):
    """:func:`euler_from_C_nb` from the seven DCM entries it reads."""
    s_pitch = np.clip(-c20, -1.0, 1.0)
    pitch = np.arcsin(s_pitch)
    cos_p = np.hypot(c21, c22)
    locked = cos_p < GIMBAL_LOCK_COS
    roll = np.where(locked, 0.0, np.arctan2(c21, c22))
    # Locked: C = Rz(yaw) Ry(±90°); the 2x2 block [[C01, C02], [C11, C12]] then holds yaw -/+ roll.
    yaw_locked = np.arctan2(-c01, c11)
    yaw = np.where(locked, yaw_locked, np.arctan2(c10, c00))
    # Where locked, pitch from asin of a rounded value may be slightly off ±π/2; use the sign.
    pitch = np.where(locked, np.copysign(np.pi / 2, s_pitch), pitch)
    return np.stack([roll, pitch, yaw], -1)


def q_wxyz_from_euler(euler):
    """Quaternion body→NED, scalar first, from ``(roll, pitch, yaw)``."""
    e = 0.5 * np.asarray(euler, dtype=float)
    sr, cr = np.sin(e[..., 0]), np.cos(e[..., 0])
    sp, cp = np.sin(e[..., 1]), np.cos(e[..., 1])
    sy, cy = np.sin(e[..., 2]), np.cos(e[..., 2])
    return np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        -1,
    )


def C_nb_from_q_wxyz(q_wxyz):
    """DCM body→NED from a (not necessarily unit) quaternion ``q_wxyz``."""
    q = q_normalize(q_wxyz)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def q_wxyz_from_C_nb(C_nb):
    """Unit quaternion (w >= 0) from a body→NED DCM (scipy's robust Shepperd method)."""
    from scipy.spatial.transform import Rotation

    C = np.asarray(C_nb, dtype=float)
    q_xyzw = Rotation.from_matrix(C.reshape(-1, 3, 3)).as_quat()
    q = np.concatenate([q_xyzw[:, 3:], q_xyzw[:, :3]], axis=1)
    return q_canonical(q).reshape(C.shape[:-2] + (4,))


def euler_from_q_wxyz(q_wxyz):
    """``(roll, pitch, yaw)`` from a quaternion body→NED: ``euler_from_C_nb(C_nb_from_q_wxyz(q))``
    to the bit, from only the seven DCM entries it reads (the same expressions; a long log's
    output no longer builds every 3×3 matrix)."""
    q = q_normalize(q_wxyz)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return _euler_from_entries(
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))


def q_multiply(p, q):
    """Hamilton product ``p ⊗ q`` (scalar first); ``C(p ⊗ q) = C(p) C(q)``."""
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        -1,
    )


def q_conjugate(q_wxyz):
    """Conjugate (the inverse of a unit quaternion)."""
    q = np.array(q_wxyz, dtype=float, copy=True)
    q[..., 1:] *= -1.0
    return q


def q_normalize(q_wxyz):
    """Scale to unit norm."""
    q = np.asarray(q_wxyz, dtype=float)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def q_canonical(q_wxyz):
    """Unit quaternion with w >= 0 (q and -q are the same rotation)."""
    q = q_normalize(q_wxyz)
    return np.where(q[..., :1] < 0.0, -q, q)


def q_from_rotvec(rotvec):
    """Quaternion of a rotation vector (axis × angle, rad); exact for any angle."""
    r = np.asarray(rotvec, dtype=float)
    angle = np.linalg.norm(r, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(half)/angle → 1/2 as angle → 0: use the series below 1e-4 rad.
    small = angle < 1e-4
    safe = np.where(small, 1.0, angle)
    k = np.where(small, 0.5 - angle**2 / 48.0, np.sin(half) / safe)
    return np.concatenate([np.cos(half), k * r], axis=-1)


def rotvec_from_q(q_wxyz):
    """Rotation vector (rad, angle in [0, π]) of a quaternion."""
    q = q_canonical(q_wxyz)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., :1])
    small = s < 1e-12
    k = np.where(small, 2.0, angle / np.where(small, 1.0, s))
    return k * v
