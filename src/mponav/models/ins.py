"""The INS error-state model shared by the INS estimators (EKF and MPO): 15 states.

Nominal state: ``nav`` (:mod:`mponav.models.strapdown`: lat, lon, alt, v_n, q_wxyz), gyro bias
``b_g`` (rad/s) and accelerometer bias ``b_a`` (m/s²), both in body axes; the IMU is
corrected as ``ω = ω̃ − b_g``, ``f = f̃ − b_a``.

Error state ``δx`` (15, every component *true − estimate*)::

    δx = [δp_n (0:3), δv_n (3:6), ε_n (6:9), δb_g (9:12), δb_a (12:15)]

``δp_n = [(R_N + h) δlat, (R_E + h) cos(lat) δlon, −δh]`` (m, NED; better scaled than
angles), ``δv_n`` (m/s), ``ε_n`` the attitude error as in :mod:`mponav.models.ahrs`
(``C_true = exp([ε×]) C_est``, resolved in NED).

Continuous error dynamics ``δx' = F δx + G w`` (Groves 2nd ed. §14.2 in the local-navigation
frame, re-derived for these error definitions; checked by finite differences of the
nonlinear mechanisation :func:`mponav.models.strapdown.nav_rates` in the tests)::

    δp'  = F_pp δp + δv                                   (curvilinear terms of v)
    δv'  = −[f_n×] ε − C δb_a − [(2ω_ie + ω_en)×] δv + [v×](2 δω_ie + δω_en) + δg
    ε'   = −[ω_in×] ε − C δb_g − δω_in
    δb'  = −δb / τ + w_b

``δω_ie``, ``δω_en`` and ``δg`` are the changes of Earth rate, transport rate and normal
gravity with position and velocity (the variation of the radii of curvature with latitude
is neglected: relative 1e-3 of terms that are themselves ~1e-10 per metre).  The bias
correlation time ``τ`` (e.g. 100 s, the in-run bias correlation time) keeps the unobservable bias/tilt combinations of
a vehicle at constant attitude *stable* rather than marginal: the MPO's dual Riccati
equation needs a detectable pair (F, H), and the EKF uses the same model.

Process noise ``Q`` (density): accelerometer white noise (velocity random walk, m/s/√s)
on δv, gyro white noise (rad/√s) on ε, bias random walks on δb.  All isotropic, so
``C Q Cᵀ = Q``.

Measurements, each an innovation ``ν ≈ H δx``:

* GPS position of an antenna at lever arm ``l_b`` (body, m):
  ``ν = p_gps ⊖ p̂ − C l_b`` in NED metres → ``H = [I, 0, −[(C l_b)×], 0, 0]``;
* GPS velocity: ``v_ant = v + C (ω × l_b) − ω_in × (C l_b)`` →
  ``H = [0, I, −[(C (ω × l_b))×] + [ω_in×][(C l_b)×], C [l_b×], 0]`` (the change of ω_in
  with velocity, ~|l|/R, is left out);
* magnetic heading: :func:`mponav.models.ahrs.mag_heading_innovation` (heading only) with
  its ε columns placed at 6:9;
* GPS course (the velocity is along the body x axis: a car, a fixed-wing aircraft without
  much crab): ``ν = wrap(atan2(v_E, v_N) − atan2(C₂₁, C₁₁))`` (course minus the heading of
  the body x axis, :func:`mponav.models.ahrs.course_innovation`) →
  ``H = [0, 0, [−c_z c_x/h², −c_z c_y/h², 1], 0, 0]`` (``c`` the first column of C,
  ``h² = c_x² + c_y²``); its variance ``σ_c² + σ_v²/|v_h|²`` (sideslip/crab plus the GPS
  velocity noise across the track), used only above a minimum horizontal speed.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mponav import earth
from mponav.models.ahrs import (
    course_innovation,
    dcm_from_quat,
    mag_heading_innovation,
    quat_from_rotvec,
    quat_mul,
    quat_normalize,
    skew3,
)
from mponav.models.ins_fast import error_jacobian_into
from mponav.models.strapdown import earth_rates_nb, radii_nb

__all__ = [
    "I_ATT",
    "I_BA",
    "I_BG",
    "I_POS",
    "I_VEL",
    "N_ERR",
    "STATE_NAMES",
    "course_heading_innovation",
    "error_jacobian",
    "gps_position_innovation",
    "gps_velocity_innovation",
    "heading_innovation",
    "inject_nav_error",
    "nav_error",
    "process_noise_density",
    "to_nav_frame_biases",
]

N_ERR = 15
I_POS, I_VEL, I_ATT, I_BG, I_BA = (slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12),
                                   slice(12, 15))
STATE_NAMES = ("pN", "pE", "pD", "vN", "vE", "vD", "epsN", "epsE", "epsD",
               "bgx", "bgy", "bgz", "bax", "bay", "baz")



@njit(cache=True)
def error_jacobian(lat, alt, v, C_nb, f_n, tau_g, tau_a):
    """Continuous error dynamics ``F`` (15×15) at the estimate (``f_n`` = C_nb f_b, the
    bias-corrected specific force in NED).  ``tau_g``, ``tau_a`` (s): bias correlation
    times (``inf`` = random walk).  The entries are written by
    :func:`mponav.models.ins_fast.error_jacobian_into` (the blocks of the module docstring;
    at most 66 nonzero, :data:`mponav.models.ins_fast.F_PATTERN`);
    ``tests/test_ins_fast_kernels.py`` builds the same matrix from its 3×3 blocks with NumPy."""
    F = np.zeros((15, 15))
    error_jacobian_into(F, lat, alt, v, C_nb, f_n, tau_g, tau_a)
    return F


@njit(cache=True)
def process_noise_density(arw, vrw, bg_rw, ba_rw):
    """``Q`` (15×15): gyro ARW (rad/√s) on ε, accelerometer VRW (m/s/√s) on δv, bias random
    walks (rad/s/√s, m/s²/√s) on δb_g, δb_a."""
    Q = np.zeros((15, 15))
    for i in range(3):
        Q[3 + i, 3 + i] = vrw * vrw
        Q[6 + i, 6 + i] = arw * arw
        Q[9 + i, 9 + i] = bg_rw * bg_rw
        Q[12 + i, 12 + i] = ba_rw * ba_rw
    return Q


@njit(cache=True)
def ned_difference(lat, lon, alt, lat0, lon0, alt0):
    """Curvilinear difference ``(lat, lon, alt) ⊖ (lat0, lon0, alt0)`` in NED metres with
    the radii at ``lat0`` (the error-state position metric)."""
    R_N, R_E = radii_nb(lat0)
    out = np.empty(3)
    out[0] = (lat - lat0) * (R_N + alt0)
    out[1] = (lon - lon0) * (R_E + alt0) * math.cos(lat0)
    out[2] = -(alt - alt0)
    return out


@njit(cache=True)
def gps_position_innovation(nav, lat_g, lon_g, alt_g, lever_b, lag_s):
    """``(ν (3), H (3×15))`` of a GPS position fix taken ``lag_s`` seconds before the time
    of ``nav`` (the estimate is moved back along its velocity)."""
    C = dcm_from_quat(nav[6:10])
    Cl = C @ lever_b
    nu = ned_difference(lat_g, lon_g, alt_g, nav[0], nav[1], nav[2]) - Cl
    for i in range(3):
        nu[i] += nav[3 + i] * lag_s
    H = np.zeros((3, 15))
    for i in range(3):
        H[i, i] = 1.0
    H[:, 6:9] = -skew3(Cl)
    return nu, H


@njit(cache=True)
def gps_velocity_innovation(nav, v_g, omega_b, lever_b):
    """``(ν (3), H (3×15))`` of a GPS velocity (m/s, NED) with the bias-corrected angular
    rate ``omega_b`` (rad/s)."""
    C = dcm_from_quat(nav[6:10])
    v = nav[3:6]
    w_ie, w_en = earth_rates_nb(nav[0], nav[2], v)
    wxl = np.array([omega_b[1] * lever_b[2] - omega_b[2] * lever_b[1],
                    omega_b[2] * lever_b[0] - omega_b[0] * lever_b[2],
                    omega_b[0] * lever_b[1] - omega_b[1] * lever_b[0]])
    Cwl = C @ wxl
    Cl = C @ lever_b
    w_in = w_ie + w_en
    h = v + Cwl - np.array([w_in[1] * Cl[2] - w_in[2] * Cl[1], w_in[2] * Cl[0] - w_in[0] * Cl[2],
                            w_in[0] * Cl[1] - w_in[1] * Cl[0]])
    nu = v_g - h
    H = np.zeros((3, 15))
    for i in range(3):
        H[i, 3 + i] = 1.0
    H[:, 6:9] = -skew3(Cwl) + skew3(w_in) @ skew3(Cl)
    H[:, 9:12] = C @ skew3(lever_b)
    return nu, H


@njit(cache=True)
def heading_innovation(nav, mag_b, declination):
    """Magnetic heading innovation (heading only, as the AHRS): ``(ν, H (1×15), m_n)``."""
    C = dcm_from_quat(nav[6:10])
    nu, H6, m_n = mag_heading_innovation(C, mag_b, declination, True)
    H = np.zeros((1, 15))
    H[0, 6:9] = H6[0, 0:3]
    return nu, H, m_n


@njit(cache=True)
def course_heading_innovation(nav, v_g, min_speed, sigma_course, sigma_vel):
    """GPS course heading: ``(ok, ν, H (1×15), r)`` from a GPS velocity ``v_g`` (NED m/s).

    ``ok`` is False (ν = 0, H = 0) when the horizontal speed is below ``min_speed`` (m/s)
    or not finite: the course of a slow or still vehicle is noise.  ``r = σ_c² + σ_v²/|v_h|²``
    (rad²): ``sigma_course`` covers sideslip/crab, ``sigma_vel`` (m/s, per horizontal axis)
    the GPS velocity noise across the track."""
    H = np.zeros((1, 15))
    sp2 = v_g[0] * v_g[0] + v_g[1] * v_g[1]
    if not (sp2 >= min_speed * min_speed and sp2 > 0.0):
        return False, 0.0, H, 0.0
    C = dcm_from_quat(nav[6:10])
    nu, H6 = course_innovation(C, math.atan2(v_g[1], v_g[0]))
    H[0, 6:9] = H6[0, 0:3]
    return True, nu, H, sigma_course * sigma_course + sigma_vel * sigma_vel / sp2


@njit(cache=True)
def inject_nav_error(nav, b_g, b_a, dx):
    """Apply a correction in place: position along the NED metric, ``v += δv``,
    ``q ← exp(ε) ⊗ q``, biases added."""
    R_N, R_E = radii_nb(nav[0])
    lat0, alt0 = nav[0], nav[2]
    nav[0] = lat0 + dx[0] / (R_N + alt0)
    nav[1] = nav[1] + dx[1] / ((R_E + alt0) * math.cos(lat0))
    nav[2] = alt0 - dx[2]
    for i in range(3):
        nav[3 + i] += dx[3 + i]
        b_g[i] += dx[9 + i]
        b_a[i] += dx[12 + i]
    dq = quat_from_rotvec(dx[6], dx[7], dx[8])
    nav[6:10] = quat_normalize(quat_mul(dq, nav[6:10].copy()))


def nav_error(nav_true, nav_est) -> np.ndarray:
    """The first 9 error states ``[δp_n, δv_n, ε_n]`` between two ``nav`` arrays (…, 10)
    (true ⊖ estimate; the exact inverse of :func:`inject_nav_error` up to the position
    metric's second order)."""
    from mponav.rotation import q_conjugate, q_multiply, rotvec_from_q

    a, b = np.asarray(nav_true, float), np.asarray(nav_est, float)
    R_N, R_E = earth.radii(b[..., 0])
    dp = np.stack([(a[..., 0] - b[..., 0]) * (R_N + b[..., 2]),
                   (a[..., 1] - b[..., 1]) * (R_E + b[..., 2]) * np.cos(b[..., 0]),
                   -(a[..., 2] - b[..., 2])], -1)
    eps = rotvec_from_q(q_multiply(a[..., 6:10], q_conjugate(b[..., 6:10])))
    return np.concatenate([dp, a[..., 3:6] - b[..., 3:6], eps], -1)


def to_nav_frame_biases(C_nb) -> np.ndarray:
    """``T = blkdiag(I₉, C, C)``: error coordinates with the biases resolved in NED
    (``x̃ = T δx``); with them ``F̃ = T F T⁻¹`` no longer depends on the attitude (the MPO's
    gain schedule uses this)."""
    T = np.eye(15)
    C = np.asarray(C_nb, float)
    T[9:12, 9:12] = C
    T[12:15, 12:15] = C
    return T
