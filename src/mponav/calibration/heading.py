"""Tilt-compensated magnetic heading (paper eq. 5-7) and its Jacobians.

Conventions (see :mod:`mponav`): FRD body frame, NED navigation frame, z-y-x Euler angles.
A level sensor facing magnetic north reads ``mag_b ≈ [B_h, 0, B_z]`` (``B_z > 0`` in the
northern hemisphere) and has heading 0; facing east it reads ``[0, -B_h, B_z]`` and has
heading +π/2.

The tilt compensation of eq. 6 rotates the body-frame field by roll and pitch into the
"levelled" frame (x forward-horizontal, y right-horizontal)::

    Mx_h = Mx cos θ + My sin θ sin φ + Mz cos φ sin θ
    My_h = My cos φ − Mz sin φ

i.e. the first two rows of ``C_nb`` with yaw = 0, and the heading is
``ψ = atan2(−My_h, Mx_h)`` (eq. 5/7 without the quadrant table).  Where the horizontal
component vanishes (field vertical in the levelled frame, or a zero reading) the heading is
undefined and NaN is returned.
"""

from __future__ import annotations

import numpy as np

from mponav.rotation import wrap_pi

__all__ = [
    "apply_declination",
    "heading_jacobian",
    "heading_jacobian_mag",
    "magnetic_heading",
    "magnetic_heading_2pi",
    "remove_declination",
    "tilt_compensate",
    "wrap_2pi",
]

#: Horizontal field magnitude, relative to |mag_b|, below which the heading is undefined (NaN).
UNDEFINED_HORIZONTAL_REL = 1e-12


def wrap_2pi(angle) -> np.ndarray | float:
    """Wrap angles (rad) to [0, 2π)."""
    a = np.mod(np.asarray(angle, dtype=float), 2.0 * np.pi)
    # np.mod can round -tiny up to exactly 2π.
    a = np.where(a >= 2.0 * np.pi, 0.0, a)
    return a if a.ndim else float(a)


def _inputs(mag_b, roll, pitch):
    m = np.asarray(mag_b, dtype=float)
    if m.ndim == 0 or m.shape[-1] != 3:
        raise ValueError(f"mag_b must have shape (..., 3), got {m.shape}")
    r = np.asarray(roll, dtype=float)
    p = np.asarray(pitch, dtype=float)
    try:
        shape = np.broadcast_shapes(m.shape[:-1], r.shape, p.shape)
    except ValueError as exc:
        raise ValueError(
            f"roll {r.shape} and pitch {p.shape} do not broadcast with mag_b {m.shape}"
        ) from exc
    return m, np.broadcast_to(r, shape), np.broadcast_to(p, shape)


def tilt_compensate(mag_b, roll=0.0, pitch=0.0) -> np.ndarray:
    """Horizontal field components ``(..., 2) = [Mx_h, My_h]`` (paper eq. 6).

    ``mag_b`` (..., 3) in any unit, ``roll``/``pitch`` (rad) broadcast with ``mag_b[..., 0]``.
    """
    m, r, p = _inputs(mag_b, roll, pitch)
    sr, cr = np.sin(r), np.cos(r)
    sp, cp = np.sin(p), np.cos(p)
    mx, my, mz = m[..., 0], m[..., 1], m[..., 2]
    x_h = mx * cp + my * sp * sr + mz * cr * sp
    y_h = my * cr - mz * sr
    return np.stack([x_h, y_h], -1)


def _heading_from_horizontal(m, h):
    x_h, y_h = h[..., 0], h[..., 1]
    psi = np.arctan2(-y_h, x_h)
    undefined = np.hypot(x_h, y_h) <= UNDEFINED_HORIZONTAL_REL * np.linalg.norm(m, axis=-1)
    return np.where(undefined, np.nan, psi)


def magnetic_heading(mag_b, roll=0.0, pitch=0.0) -> np.ndarray | float:
    """Magnetic heading ψ in (−π, π] from a body-frame field and roll/pitch (rad).

    NaN where the horizontal field vanishes.  Vectorised over leading axes.
    """
    m, r, p = _inputs(mag_b, roll, pitch)
    psi = _heading_from_horizontal(m, tilt_compensate(m, r, p))
    # atan2 returns -π for (−0, negative); the package range is (−π, π].
    psi = np.where(psi == -np.pi, np.pi, psi)
    return psi if psi.ndim else float(psi)


def magnetic_heading_2pi(mag_b, roll=0.0, pitch=0.0) -> np.ndarray | float:
    """Magnetic heading in [0, 2π) (paper eq. 7's range); NaN where undefined."""
    return wrap_2pi(magnetic_heading(mag_b, roll, pitch))


def heading_jacobian(mag_b, roll, pitch) -> np.ndarray:
    """∂ψ/∂(roll, pitch), shape (..., 2), of :func:`magnetic_heading` at fixed ``mag_b``.

    With X = Mx_h, Y = My_h, Z = My sin φ + Mz cos φ (so ∂Y/∂φ = −Z, ∂X/∂φ = Y sin θ)::

        ∂ψ/∂φ = (X Z + Y² sin θ) / (X² + Y²)
        ∂ψ/∂θ = Y (Z cos θ − Mx sin θ) / (X² + Y²)
    """
    m, r, p = _inputs(mag_b, roll, pitch)
    sr, cr = np.sin(r), np.cos(r)
    sp, cp = np.sin(p), np.cos(p)
    mx, my, mz = m[..., 0], m[..., 1], m[..., 2]
    z = my * sr + mz * cr
    x_h = mx * cp + z * sp
    y_h = my * cr - mz * sr
    h2 = x_h * x_h + y_h * y_h
    d_roll = (x_h * z + y_h * y_h * sp) / h2
    d_pitch = y_h * (z * cp - mx * sp) / h2
    return np.stack([d_roll, d_pitch], -1)


def heading_jacobian_mag(mag_b, roll, pitch) -> np.ndarray:
    """∂ψ/∂mag_b, shape (..., 3), at fixed roll/pitch (for propagating magnetometer noise)."""
    m, r, p = _inputs(mag_b, roll, pitch)
    sr, cr = np.sin(r), np.cos(r)
    sp, cp = np.sin(p), np.cos(p)
    h = tilt_compensate(m, r, p)
    x_h, y_h = h[..., 0], h[..., 1]
    h2 = x_h * x_h + y_h * y_h
    dx = np.stack([cp, sp * sr, cr * sp], -1)
    dy = np.stack([np.zeros_like(cr), cr, -sr], -1)
    # ψ = atan2(−Y, X): dψ = (Y dX − X dY) / (X² + Y²)
    return (y_h[..., None] * dx - x_h[..., None] * dy) / h2[..., None]


def apply_declination(psi_magnetic, declination) -> np.ndarray | float:
    """True heading = magnetic heading + declination (east positive), wrapped to (−π, π]."""
    return wrap_pi(np.asarray(psi_magnetic, dtype=float) + np.asarray(declination, dtype=float))


def remove_declination(psi_true, declination) -> np.ndarray | float:
    """Magnetic heading = true heading − declination, wrapped to (−π, π]."""
    return wrap_pi(np.asarray(psi_true, dtype=float) - np.asarray(declination, dtype=float))
