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

from mponav.models.small import cross3, mat3_vec, mat3t_vec

N_ERR = 6  #: error-state dimension
I_ATT = slice(0, 3)  #: attitude error ε_n
I_BG = slice(3, 6)  #: gyro bias error


@njit(cache=True, inline="always")
def wrap(a):
    """Wrap an angle (rad) to (-π, π]."""
    return math.pi - ((math.pi - a) % (2.0 * math.pi))


@njit(cache=True, inline="always")
def quat_mul_t(pw, px, py, pz, qw, qx, qy, qz):
    """``p ⊗ q`` of quaternions given as scalars, as a tuple ``(w, x, y, z)``."""
    return (pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw)


@njit(cache=True, inline="always")
def quat_from_rotvec_t(r0, r1, r2):
    """The unit quaternion of the rotation vector ``(r0, r1, r2)``, as a tuple."""
    angle = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    k = 0.5 - angle * angle / 48.0 if angle < 1e-4 else math.sin(0.5 * angle) / angle
    return math.cos(0.5 * angle), k * r0, k * r1, k * r2


@njit(cache=True, inline="always")
def quat_normalize_t(w, x, y, z):
    """``(w, x, y, z)`` scaled to unit norm with ``w >= 0``, as a tuple."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    s = -1.0 / n if w < 0.0 else 1.0 / n  # keep w >= 0 (q and -q are one rotation)
    return w * s, x * s, y * s, z * s


@njit(cache=True)
def quat_mul(p, q):
    out = np.empty(4)
    out[0], out[1], out[2], out[3] = quat_mul_t(p[0], p[1], p[2], p[3], q[0], q[1], q[2], q[3])
    return out


@njit(cache=True)
def quat_from_rotvec(r0, r1, r2):
    out = np.empty(4)
    out[0], out[1], out[2], out[3] = quat_from_rotvec_t(r0, r1, r2)
    return out


@njit(cache=True)
def quat_normalize(q):
    q[0], q[1], q[2], q[3] = quat_normalize_t(q[0], q[1], q[2], q[3])
    return q


@njit(cache=True, inline="always")
def dcm_t(w, x, y, z):
    """``C_nb`` of the unit quaternion ``(w, x, y, z)`` as a row-major 9-tuple."""
    return (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))


@njit(cache=True, inline="always")
def dcm_from_quat_into(C, w, x, y, z):
    """``C ← C_nb`` of the unit quaternion ``(w, x, y, z)``."""
    c = dcm_t(w, x, y, z)
    C[0, 0], C[0, 1], C[0, 2] = c[0], c[1], c[2]
    C[1, 0], C[1, 1], C[1, 2] = c[3], c[4], c[5]
    C[2, 0], C[2, 1], C[2, 2] = c[6], c[7], c[8]


@njit(cache=True)
def dcm_from_quat(q):
    """``C_nb`` from a unit ``q_wxyz``."""
    C = np.empty((3, 3))
    dcm_from_quat_into(C, q[0], q[1], q[2], q[3])
    return C


@njit(cache=True, inline="always")
def propagate_attitude_t(w, x, y, z, w0, w1, w2, dt):
    """:func:`propagate_attitude` of ``(w, x, y, z)`` at the rate ``(w0, w1, w2)``, as a tuple."""
    dw, dx, dy, dz = quat_from_rotvec_t(w0 * dt, w1 * dt, w2 * dt)
    qw, qx, qy, qz = quat_mul_t(w, x, y, z, dw, dx, dy, dz)
    return quat_normalize_t(qw, qx, qy, qz)


@njit(cache=True)
def propagate_attitude(q, omega_b, dt):
    """``q ⊗ exp(½ ω dt)``: exact for a rate constant over the step (body-frame increment)."""
    out = np.empty(4)
    out[0], out[1], out[2], out[3] = propagate_attitude_t(q[0], q[1], q[2], q[3], omega_b[0],
                                                          omega_b[1], omega_b[2], dt)
    return out


@njit(cache=True, inline="always")
def inject_attitude_t(w, x, y, z, e0, e1, e2):
    """The attitude part of :func:`inject_error`, ``exp(ε_n) ⊗ q``, as a tuple."""
    dw, dx, dy, dz = quat_from_rotvec_t(e0, e1, e2)
    qw, qx, qy, qz = quat_mul_t(dw, dx, dy, dz, w, x, y, z)
    return quat_normalize_t(qw, qx, qy, qz)


@njit(cache=True)
def inject_error(q, b_g, dx):
    """Apply an error-state correction: ``q ← exp(ε_n) ⊗ q``, ``b_g ← b_g + δb_g``."""
    q_new = np.empty(4)
    q_new[0], q_new[1], q_new[2], q_new[3] = inject_attitude_t(q[0], q[1], q[2], q[3], dx[0],
                                                               dx[1], dx[2])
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


@njit(cache=True, inline="always")
def gravity_measurement_into(C_nb, f_n, tilt_only, f_b, H):
    """:func:`gravity_measurement` into ``f_b`` (3) and ``H`` (3, 6)."""
    f0, f1, f2 = f_n[0], f_n[1], f_n[2]
    f_b[0], f_b[1], f_b[2] = mat3t_vec(C_nb, f0, f1, f2)
    for i in range(3):  # row i of Cᵀ [f×] is c_i × f, c_i the column i of C
        H[i, 0], H[i, 1], H[i, 2] = cross3(C_nb[0, i], C_nb[1, i], C_nb[2, i], f0, f1, f2)
        if tilt_only:
            H[i, 2] = 0.0
        for j in range(3, 6):
            H[i, j] = 0.0


@njit(cache=True)
def gravity_measurement(C_nb, f_n, tilt_only=False):
    """Predicted specific force ``f_b = C_nbᵀ f_n`` and its Jacobian ``H`` (3×6).

    ``tilt_only``: drop the heading column.  With a horizontal vehicle acceleration in
    ``f_n`` the specific force depends on the heading too, which makes the heading
    observable from the accelerometer only as well as that acceleration is known (1 Hz
    GPS differences are not): the heading is then left to the magnetometer and course."""
    f_b = np.empty(3)
    H = np.empty((3, 6))
    gravity_measurement_into(C_nb, f_n, tilt_only, f_b, H)
    return f_b, H


@njit(cache=True, inline="always")
def heading_row_into(vx, vy, vz, heading_only, H):
    """The Jacobian row (1×6) of the heading of the NED direction ``v`` into ``H``."""
    h2 = vx * vx + vy * vy
    tilt_x, tilt_y = 0.0, 0.0
    if not heading_only and h2 > 0.0:
        tilt_x, tilt_y = -vz * vx / h2, -vz * vy / h2
    H[0, 0], H[0, 1], H[0, 2] = tilt_x, tilt_y, 1.0
    H[0, 3], H[0, 4], H[0, 5] = 0.0, 0.0, 0.0


@njit(cache=True)
def _heading_row(vx, vy, vz, heading_only):
    H = np.empty((1, 6))
    heading_row_into(vx, vy, vz, heading_only, H)
    return H


@njit(cache=True, inline="always")
def mag_heading_innovation_into(C_nb, mag_b, declination, heading_only, H):
    """:func:`mag_heading_innovation` with ``H`` (1, 6) written in place: returns
    ``(ν, m_n,x, m_n,y, m_n,z)``."""
    mx, my, mz = mat3_vec(C_nb, mag_b[0], mag_b[1], mag_b[2])
    heading_row_into(mx, my, mz, heading_only, H)
    return wrap(declination - math.atan2(my, mx)), mx, my, mz


@njit(cache=True)
def mag_heading_innovation(C_nb, mag_b, declination, heading_only):
    """Heading innovation from the magnetometer (tilt-compensated, paper eq. 6-7).

    Returns ``(ν, H, m_n)``: ``ν = wrap(decl − atan2(m_n,y, m_n,x))`` equals the
    tilt-compensated true heading minus the estimated yaw; ``m_n = C_nb m_b``."""
    H = np.empty((1, 6))
    m_n = np.empty(3)
    nu, m_n[0], m_n[1], m_n[2] = mag_heading_innovation_into(C_nb, mag_b, declination,
                                                             heading_only, H)
    return nu, H, m_n


@njit(cache=True, inline="always")
def x_axis_heading_t(w, x, y, z):
    """Heading of the body x axis of the unit quaternion ``(w, x, y, z)``: ``atan2(C21, C11)``
    of its :func:`dcm_from_quat`, as :func:`course_innovation` takes it."""
    return math.atan2(2 * (x * y + w * z), 1 - 2 * (y * y + z * z))


@njit(cache=True, inline="always")
def course_innovation_into(C_nb, course, H):
    """:func:`course_innovation` with ``H`` (1, 6) written in place: returns ``ν``."""
    heading_row_into(C_nb[0, 0], C_nb[1, 0], C_nb[2, 0], False, H)
    return wrap(course - math.atan2(C_nb[1, 0], C_nb[0, 0]))


@njit(cache=True)
def course_innovation(C_nb, course):
    """GPS course over ground minus the heading of the body x axis, and ``H`` (1×6)."""
    H = np.empty((1, 6))
    nu = course_innovation_into(C_nb, course, H)
    return nu, H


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
