"""The AHRS process and measurement models, shared by every AHRS estimator (EKF, MPO).

Nominal state: attitude ``q_wxyz`` (body→NED) and gyro bias ``b_g_b`` (rad/s, body axes).
Error state (6): ``δx = [ε_n, δb_g]`` where ``ε_n`` is a small rotation resolved in the
navigation frame, ``C_nb_true = exp([ε_n×]) C_nb_est``, and ``δb_g = b_true − b_est``.

Process (paper eq. 4 in quaternion form, which stays defined at pitch ±90°)::

    q' = ½ q ⊗ [0, ω_ib_b − b_g],   b_g' = w_b        (Earth rate is left in the bias)
    ε_n' = −C_nb δb_g − C_nb n_g,   δb_g' = w_b       →  F = [[0, −C_nb], [0, 0]]

Measurements, each as an innovation ``ν ≈ H δx`` with the Jacobian in closed form:

* gravity (accelerometer): ``f_b = C_nbᵀ f_n`` with ``f_n = a_n − g_n`` (``a_n`` the vehicle
  acceleration, e.g. from GPS velocity, else 0) → ``H = [C_nbᵀ [f_n×], 0]``;
* magnetic heading (paper eq. 6-7): the tilt-compensated heading minus the estimated yaw is
  ``decl − atan2(m_n,y, m_n,x)`` with ``m_n = C_nb m_b`` — computed from ``C_nb`` directly,
  so it is defined at any pitch → ``H = [−m_z m_x/h², −m_z m_y/h², 1, 0, 0, 0]``
  (``h² = m_x² + m_y²``); the first two terms couple tilt errors through the dip angle, and
  ``heading_only`` drops them so that the magnetometer corrects heading alone;
* GPS course over ground: the heading of the body x axis, ``atan2(C21, C11)`` →
  ``H = [−c_z c_x/h², −c_z c_y/h², 1, 0, 0, 0]`` with ``c`` the first column of ``C_nb``.

Every function is a numba kernel callable from Python; the tests check them against the
NumPy rotation module and against finite differences.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

N_ERR = 6  #: error-state dimension
I_ATT = slice(0, 3)  #: attitude error ε_n
I_BG = slice(3, 6)  #: gyro bias error


@njit(cache=True)
def wrap(a):
    """Wrap an angle (rad) to (-π, π]."""
    return math.pi - ((math.pi - a) % (2.0 * math.pi))


@njit(cache=True)
def quat_mul(p, q):
    out = np.empty(4)
    out[0] = p[0] * q[0] - p[1] * q[1] - p[2] * q[2] - p[3] * q[3]
    out[1] = p[0] * q[1] + p[1] * q[0] + p[2] * q[3] - p[3] * q[2]
    out[2] = p[0] * q[2] - p[1] * q[3] + p[2] * q[0] + p[3] * q[1]
    out[3] = p[0] * q[3] + p[1] * q[2] - p[2] * q[1] + p[3] * q[0]
    return out


@njit(cache=True)
def quat_from_rotvec(r0, r1, r2):
    angle = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    out = np.empty(4)
    out[0] = math.cos(0.5 * angle)
    k = 0.5 - angle * angle / 48.0 if angle < 1e-4 else math.sin(0.5 * angle) / angle
    out[1] = k * r0
    out[2] = k * r1
    out[3] = k * r2
    return out


@njit(cache=True)
def quat_normalize(q):
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    s = -1.0 / n if q[0] < 0.0 else 1.0 / n  # keep w >= 0 (q and -q are one rotation)
    for i in range(4):
        q[i] *= s
    return q


@njit(cache=True)
def dcm_from_quat(q):
    """``C_nb`` from a unit ``q_wxyz``."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    C = np.empty((3, 3))
    C[0, 0] = 1 - 2 * (y * y + z * z)
    C[0, 1] = 2 * (x * y - w * z)
    C[0, 2] = 2 * (x * z + w * y)
    C[1, 0] = 2 * (x * y + w * z)
    C[1, 1] = 1 - 2 * (x * x + z * z)
    C[1, 2] = 2 * (y * z - w * x)
    C[2, 0] = 2 * (x * z - w * y)
    C[2, 1] = 2 * (y * z + w * x)
    C[2, 2] = 1 - 2 * (x * x + y * y)
    return C


@njit(cache=True)
def propagate_attitude(q, omega_b, dt):
    """``q ⊗ exp(½ ω dt)``: exact for a rate constant over the step (body-frame increment)."""
    dq = quat_from_rotvec(omega_b[0] * dt, omega_b[1] * dt, omega_b[2] * dt)
    return quat_normalize(quat_mul(q, dq))


@njit(cache=True)
def inject_error(q, b_g, dx):
    """Apply an error-state correction: ``q ← exp(ε_n) ⊗ q``, ``b_g ← b_g + δb_g``."""
    dq = quat_from_rotvec(dx[0], dx[1], dx[2])
    q_new = quat_normalize(quat_mul(dq, q))
    b_new = b_g + dx[3:6]
    return q_new, b_new


@njit(cache=True)
def process_jacobian(C_nb):
    """Continuous-time error dynamics ``F`` (6×6)."""
    F = np.zeros((6, 6))
    for i in range(3):
        for j in range(3):
            F[i, 3 + j] = -C_nb[i, j]
    return F


@njit(cache=True)
def process_noise_density(arw, bias_rw):
    """Continuous process-noise density ``Q`` (6×6): gyro white noise (rad/√s, the angle
    random walk) on the attitude error, bias random walk (rad/s/√s) on the bias.  Both are
    isotropic, so ``C Q Cᵀ = Q`` and the attitude block needs no rotation."""
    Q = np.zeros((6, 6))
    for i in range(3):
        Q[i, i] = arw * arw
        Q[3 + i, 3 + i] = bias_rw * bias_rw
    return Q


@njit(cache=True)
def skew3(v):
    S = np.zeros((3, 3))
    S[0, 1] = -v[2]
    S[0, 2] = v[1]
    S[1, 0] = v[2]
    S[1, 2] = -v[0]
    S[2, 0] = -v[1]
    S[2, 1] = v[0]
    return S


@njit(cache=True)
def gravity_measurement(C_nb, f_n, tilt_only=False):
    """Predicted specific force ``f_b = C_nbᵀ f_n`` and its Jacobian ``H`` (3×6).

    ``tilt_only``: drop the heading column.  With a horizontal vehicle acceleration in
    ``f_n`` the specific force depends on the heading too, which makes the heading
    observable from the accelerometer only as well as that acceleration is known (1 Hz
    GPS differences are not): the heading is then left to the magnetometer and course."""
    f_b = C_nb.T @ f_n
    H = np.zeros((3, 6))
    H[:, 0:3] = C_nb.T @ skew3(f_n)
    if tilt_only:
        H[:, 2] = 0.0
    return f_b, H


@njit(cache=True)
def _heading_row(vx, vy, vz, heading_only):
    H = np.zeros((1, 6))
    h2 = vx * vx + vy * vy
    H[0, 2] = 1.0
    if not heading_only and h2 > 0.0:
        H[0, 0] = -vz * vx / h2
        H[0, 1] = -vz * vy / h2
    return H


@njit(cache=True)
def mag_heading_innovation(C_nb, mag_b, declination, heading_only):
    """Heading innovation from the magnetometer (tilt-compensated, paper eq. 6-7).

    Returns ``(ν, H, m_n)``: ``ν = wrap(decl − atan2(m_n,y, m_n,x))`` equals the
    tilt-compensated true heading minus the estimated yaw; ``m_n = C_nb m_b``."""
    m_n = C_nb @ mag_b
    nu = wrap(declination - math.atan2(m_n[1], m_n[0]))
    return nu, _heading_row(m_n[0], m_n[1], m_n[2], heading_only), m_n


@njit(cache=True)
def course_innovation(C_nb, course):
    """GPS course over ground minus the heading of the body x axis, and ``H`` (1×6)."""
    psi_x = math.atan2(C_nb[1, 0], C_nb[0, 0])
    return wrap(course - psi_x), _heading_row(C_nb[0, 0], C_nb[1, 0], C_nb[2, 0], False)


@njit(cache=True)
def level_attitude(f_b):
    """Roll and pitch from a specific force at rest (``f_b = C_nbᵀ [0, 0, −g]``)."""
    roll = math.atan2(-f_b[1], -f_b[2])
    pitch = math.atan2(f_b[0], math.sqrt(f_b[1] * f_b[1] + f_b[2] * f_b[2]))
    return roll, pitch


@njit(cache=True)
def quat_from_euler(roll, pitch, yaw):
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    q = np.empty(4)
    q[0] = cr * cp * cy + sr * sp * sy
    q[1] = sr * cp * cy - cr * sp * sy
    q[2] = cr * sp * cy + sr * cp * sy
    q[3] = cr * cp * sy - sr * sp * cy
    return quat_normalize(q)


@njit(cache=True)
def magnetic_yaw(roll, pitch, mag_b, declination):
    """True heading (rad) of one magnetometer sample at the given roll and pitch: the field
    levelled into NED at yaw 0, its direction, and the declination added."""
    m_n = dcm_from_quat(quat_from_euler(roll, pitch, 0.0)) @ mag_b
    return wrap(declination - math.atan2(m_n[1], m_n[0]))


@njit(cache=True)
def initial_attitude(f_b, mag_b, has_mag, declination):
    """Attitude from one accelerometer and (optionally) one magnetometer sample.

    Without a magnetometer the yaw is set to 0 (the caller marks it uninitialised)."""
    roll, pitch = level_attitude(f_b)
    yaw = magnetic_yaw(roll, pitch, mag_b, declination) if has_mag else 0.0
    return quat_from_euler(roll, pitch, yaw)


@njit(cache=True)
def rotate_yaw(q, dpsi):
    """Rotate an attitude about the NED vertical by ``dpsi`` (a heading reset)."""
    return quat_normalize(quat_mul(quat_from_rotvec(0.0, 0.0, dpsi), q))
