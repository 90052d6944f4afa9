"""What both INS/GPS estimators (``ins-ekf``, ``ins-mpo``) do the same way.

State layout, parameters, initial alignment, strapdown propagation, the GPS and
magnetometer innovations, and the screening of bad GPS input.  The two filters differ only
in how an innovation becomes a correction: a Kalman gain from a propagated covariance
(:mod:`mponav.estimators.ins_ekf`) or an observer gain from :func:`mponav.mpo.observer_gain`
(:mod:`mponav.estimators.ins_mpo`).  The model is :mod:`mponav.models.ins`; the
mechanisation :mod:`mponav.models.strapdown`.

Order of operations at IMU sample k (time t_k)
    1. strapdown from t_{k−1} to t_k with the previous IMU sample (it applies over
       [t_{k−1}, t_k)), bias-corrected; 2. the GPS fixes with t_{k−1} < t ≤ t_k: position
       then velocity, each χ²-gated (the estimate is moved back by the fix's lag behind
       t_k); 3. the magnetometer samples of that interval (at most one heading update per
       ``mag_interval_s``).  The course test (:func:`course_test`) runs first at each
       fix; the GPS course heading (``course_aid``) comes after the velocity of each fix.
Initial alignment
    Accelerometer and gyro averaged over the first ``align_s`` seconds (the vehicle is
    assumed still; a note says so), roll and pitch from the mean specific force, heading
    from the first magnetometer sample (tilt-compensated, with the declination), or, without
    one, left unknown until the GPS horizontal speed exceeds ``course_min_speed_m_s``: then
    the yaw is reset to the GPS course (vehicle x axis along the track; with
    ``course_check`` only once the course test finds the course to be a heading).  A log
    that starts moving (GPS speed above ``course_min_speed_m_s`` at alignment) levels with
    the GPS acceleration (the difference of the last two GPS velocities) removed from the
    mean specific force; without ``course_check`` it takes its initial yaw from the GPS
    course, not the magnetometer (and resolves that acceleration with it); with
    ``course_check`` (default) the test has no data yet, so the yaw and that resolution
    come from the magnetometer (without one: the course for the levelling only, the yaw
    unknown until the test finds the course to be a heading).  Position and
    velocity come from the first accepted GPS fix after the averaging time.  Before that the
    outputs are NaN.
GPS course heading (``course_aid``, on by default; ``course_check``, on by default)
    The course is the heading of the body x axis only while the vehicle moves along that
    axis (cars, fixed-wing aircraft without much crab; not a multirotor flying sideways or
    backwards, a reversing rover, a boat in a current).  With ``course_check`` every use of
    the course as a heading (this measurement, the yaw reset without a magnetometer or at a
    moving start, the replacement of a magnetometer heading, the reset after repeatedly
    gated courses) waits for the data-driven test of :mod:`mponav.estimators.course_check`
    (the same test, parameters and counts as the AHRS filters: ``info["counts"]``
    ``course_heading_s`` etc., and a note); without it every fast course is a heading.  At
    each GPS fix with a horizontal speed of at least ``course_min_speed_m_s`` (and at most
    one per ``course_interval_s``), the course ``atan2(v_E, v_N)`` is a measurement of
    the heading of the body x axis (:func:`mponav.models.ins.course_heading_innovation`,
    variance ``course_sigma_rad² + σ_v²/|v_h|²``), χ²-gated with ``gate_heading_chi2``.
    It needs a heading first (magnetometer, or the one-time yaw reset of
    ``use_course``).  The first course after a magnetometer-only heading replaces it
    (:func:`course_realign`, when ``course_sigma_rad < mag_heading_sigma_rad``; with
    ``course_check`` only when they differ by more than ``course_check_crab_rad``, else it
    is filtered).  After ``gate_reset_after`` consecutive gated courses the yaw is
    reset to the course (counted in ``yaw_resets_from_course``): a heading that far off
    (a magnetometer tens of degrees wrong) is not to be filtered but replaced.
Bad GPS input (screened before the run, counted in ``info["rejected"]``)
    ``nan_fix`` (non-finite time, latitude, longitude or altitude), ``no_satellites``
    (``gps.extra["satellites"]`` or ``"sats"`` is 0), ``out_of_order`` (a time not after
    the latest earlier fix: duplicates and steps back), ``no_imu_overlap`` (outside the IMU
    time span).  During the run: ``position_gate`` / ``velocity_gate`` (normalised
    innovation above the χ² gate, e.g. a jump of kilometres).  After
    ``gate_reset_after`` consecutive position rejections the filter trusts the GPS again
    (position and velocity reset to the fix, their uncertainty re-initialised), counted as
    ``gate_resets``, so that a filter that has really drifted can recover.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np
from numba import njit

from mponav.earth import OMEGA_IE as _OMEGA_IE
from mponav.errors import ConfigError, MissingStreamError
from mponav.estimators import course_check as cc
from mponav.estimators.base import SlicedRun
from mponav.estimators.course_check import (
    CV_SIZE,
    cv_accumulate,
    cv_counts,
    cv_fix,
    cv_note,
    cv_reset,
)
from mponav.models.ahrs import (
    course_innovation,
    dcm_from_quat,
    level_attitude,
    magnetic_yaw,
    quat_from_euler,
    rotate_yaw,
    wrap,
)
from mponav.models.ins import course_heading_innovation, heading_innovation, ned_difference
from mponav.models.ins_fast import strapdown_t
from mponav.models.strapdown import radii_nb

# ---- state slots -------------------------------------------------------------------------
S_NAV = 0  # 10: lat, lon, alt, v_n, q_wxyz
S_BG = 10  # 3
S_BA = 13  # 3
S_T = 16
S_GYR = 17  # 3, last IMU sample (applies over [t_k, t_k+1))
S_ACC = 20  # 3
S_INIT = 23
S_YAW_OK = 24
S_AL_ACC = 25  # 3, alignment sums
S_AL_GYR = 28  # 3
S_AL_N = 31
S_AL_T0 = 32
S_MAG0 = 33  # 3, first magnetometer sample
S_HAVE_MAG0 = 36
S_FIX = 37  # 7: t, lat, lon, alt, vn, ve, vd of the latest fix during alignment
S_HAVE_FIX = 44
S_FN = 45  # 3, specific force in NED over the last step
S_T_MAG = 48
S_MAG_NORM = 49
S_MAG_NREF = 50
S_N_REJ_RUN = 51  # consecutive position rejections
S_T_POS = 52  # time of the last accepted position fix
# counters
S_N_POS = 53
S_N_VEL = 54
S_N_MAG = 55
S_N_POS_GATED = 56
S_N_VEL_GATED = 57
S_N_MAG_GATED = 58
S_N_MAG_DIST = 59
S_N_GATE_RESET = 60
S_N_YAW_RESET = 61
S_FIX_PREV = 62  # 7, the fix before S_FIX (GPS acceleration for a moving alignment)
S_HAVE_FIX_PREV = 69
S_T_COURSE = 72  # time of the last course update
S_N_COURSE = 73
S_N_COURSE_GATED = 74
S_N_COURSE_REJ_RUN = 75  # consecutive gated courses
S_COURSE_SEEN = 76  # the heading has met the GPS course (reset or update)
S_AL_GYR2 = 77  # Σ‖ω‖² over the alignment (stillness check)
S_AL_ACC2 = 78  # Σ‖f‖² over the alignment
S_CV = 79  # CV_SIZE slots: the course-as-heading test (:mod:`.course_check`)
S_GPREV_T = S_CV + CV_SIZE  # time of the previous GPS fix (for the course test)
S_GPREV_V = S_GPREV_T + 1  # 3, its NED velocity
S_CV_NOW = S_GPREV_V + 3  # 1 when the course test said "heading" at the latest fix
S_MAG_LAST = S_CV_NOW + 1  # 3, the latest accepted magnetometer sample (at S_T_MAG)
STATE_SIZE = S_MAG_LAST + 3

COUNTERS = {
    "position_updates": S_N_POS,
    "velocity_updates": S_N_VEL,
    "heading_updates": S_N_MAG,
    "heading_gated": S_N_MAG_GATED,
    "mag_rejected_disturbed": S_N_MAG_DIST,
    "yaw_resets_from_course": S_N_YAW_RESET,
    "course_updates": S_N_COURSE,
    "course_gated": S_N_COURSE_GATED,
}
KERNEL_REJECTIONS = {"position_gate": S_N_POS_GATED, "velocity_gate": S_N_VEL_GATED,
                     "gate_resets": S_N_GATE_RESET}

# ---- parameter slots ---------------------------------------------------------------------
P_ARW = 0
P_VRW = 1
P_BG_RW = 2
P_BA_RW = 3
P_TAU_G = 4
P_TAU_A = 5
P_SIG_POS_H = 6
P_SIG_POS_V = 7
P_SIG_VEL = 8
P_SIG_MAG = 9
P_MAG_INTERVAL = 10
P_GATE_POS = 11
P_GATE_VEL = 12
P_GATE_HEADING = 13
P_GATE_RESET = 14
P_DECL = 15
P_USE_MAG = 16
P_USE_COURSE = 17
P_COURSE_MIN_SPEED = 18
P_ALIGN_S = 19
P_LEVER = 20  # 3
P_P0_TILT = 23
P_P0_YAW = 24
P_P0_BG = 25
P_P0_BA = 26
P_P0_VEL = 27
P_MAG_NORM_TOL = 28
P_MAG_REF_NORM = 29
P_MAG_LEARN_N = 30
P_SIG_COURSE = 31
P_SIG_VEL_V = 32
P_COURSE_AID = 33
P_COURSE_INTERVAL = 34
P_ALIGN_GYRO = 35
P_RATE_ERR = 36  # attitude noise density per (rad/s)² of body rate (scale factor, misalignment)
P_CV_ON = 37  # the course test (as ahrs_core P_CV_*); its σ_v is P_SIG_VEL
P_CV_TOL = 38
P_CV_AMIN = 39
P_CV_BETA = 40
P_CV_NEVID = 41
P_CV_GAP = 42
P_CV_MAG = 43
PARAM_SIZE = 44


@dataclass(frozen=True)
class InsParams:
    """Noise model and options of the INS/GPS estimators (SI units; names say so).

    Defaults: an ADIS16407-class IMU (the simulator's model) and a civil 1 Hz GPS of a few
    metres.  Both filters (EKF and MPO) use the same values.
    """

    #: gyro angle random walk, rad/√s (2 °/√h)
    gyro_arw_rad_sqrt_s: float = math.radians(2.0) / 60.0
    #: accelerometer velocity random walk, m/s/√s (0.1 m/s/√h)
    acc_vrw_m_s_sqrt_s: float = 0.1 / 60.0
    #: gyro bias random walk, rad/s/√s (in-run instability 0.007 °/s over ~100 s, doubled
    #: to cover the unmodelled scale-factor and misalignment errors in turns)
    gyro_bias_rw_rad_s_sqrt_s: float = math.radians(0.007) * math.sqrt(2.0 / 100.0) * 2.0
    #: accelerometer bias random walk, m/s²/√s (0.2 mg over ~100 s, doubled likewise)
    acc_bias_rw_m_s2_sqrt_s: float = 0.2e-3 * 9.80665 * math.sqrt(2.0 / 100.0) * 2.0
    #: gyro scale-factor and axis-misalignment errors (1σ; ADIS16407 class: 3000 ppm, 0.1°),
    #: which the 15 states do not estimate: in the EKF they enter as attitude process noise
    #: growing with the body rate, ``(σ_sf² + 2 σ_mis²) ‖ω‖² T_c`` (a constant error turns
    #: into an angle error coherently over a manoeuvre; ``T_c`` stands for that).  Without
    #: it the attitude NEES on the simulator is 5.1 (tilt optimistic by 1.4× per axis); with
    #: T_c = 3 s it is 3.36, inside the 99.9 % bound 3.58 (10 s: 2.74; tests/test_ins_filters).
    #: Set the σ to 0 for an IMU without these errors.  The MPO's design weights do not use it
    gyro_scale_factor_sigma: float = 3000e-6
    gyro_misalignment_sigma_rad: float = math.radians(0.1)
    rate_error_corr_s: float = 3.0
    #: correlation time of the bias *errors* in the error model, s (see models.ins): the
    #: in-run bias correlation time of the IMU model (100 s in the simulator's ADIS16407
    #: class).  Needed by the MPO (detectability); the EKF is insensitive to it (100 s
    #: and 600 s give the same errors to ±0.05° on the simulated runs), the MPO is not
    #: (600 s: heading errors of 7° without a magnetometer, 39 m after a 30 s outage)
    bias_tau_s: float = 100.0
    #: GPS position noise std, horizontal (per axis) and vertical, m; velocity, horizontal
    #: (per axis) and vertical, m/s (some receivers/readers derive the vertical velocity
    #: from differenced altitude, much noisier)
    gps_pos_sigma_h_m: float = 2.5
    gps_pos_sigma_v_m: float = 5.0
    gps_vel_sigma_m_s: float = 0.1
    gps_vel_sigma_v_m_s: float = 0.1
    #: magnetic heading std, rad (large: an uncalibrated magnetometer is off by up to tens
    #: of degrees; lower it with a calibration), and the minimum interval between updates, s
    mag_heading_sigma_rad: float = math.radians(20.0)
    mag_interval_s: float = 1.0
    #: χ² gates (99.9 %: 3 dof 16.27, 1 dof 10.83)
    gate_pos_chi2: float = 16.27
    gate_vel_chi2: float = 16.27
    gate_heading_chi2: float = 10.83
    #: consecutive rejected position fixes after which the GPS is trusted again
    gate_reset_after: int = 5
    #: magnetic declination, rad; NaN = resolved from the log (position and date → WMM)
    declination_rad: float = float("nan")
    use_mag: bool = True
    #: without a magnetometer: the yaw is reset once to the GPS course when the vehicle
    #: first moves faster than ``course_min_speed_m_s`` (also a moving start's heading)
    use_course: bool = True
    #: GPS course as a heading measurement at every fix while moving (see the module
    #: docstring), while the course test (``course_check``) finds the vehicle moving along
    #: its body x axis; the master switch of the course as a heading measurement
    course_aid: bool = True
    course_min_speed_m_s: float = 5.0
    #: test from the data whether the course is a heading (the vehicle moves along its
    #: body x axis: :mod:`mponav.estimators.course_check`, the same test and parameters as
    #: the AHRS filters) and use the course as a heading (measurement, yaw reset without a
    #: magnetometer or at a moving start, replacement of a magnetometer heading, reset
    #: after repeatedly gated courses) only while it is.  False: every course above
    #: ``course_min_speed_m_s`` is a heading (right only for a car or an aircraft)
    course_check: bool = True
    #: the course and the gyro heading must turn together within this between fixes, rad
    #: (the course noise in that test is ``gps_vel_sigma_m_s / |v|``)
    course_check_tol_rad: float = cc.TOL_RAD
    #: horizontal acceleration (accelerometer and GPS) above which a fix says whether the
    #: vehicle moves along its x axis, m/s²
    course_check_acc_m_s2: float = cc.ACC_M_S2
    #: ... it does when the crab angle between the two accelerations is below this, rad;
    #: also: a magnetometer heading within this of the course is filtered, not replaced
    course_check_crab_rad: float = cc.CRAB_RAD
    #: fixes of such evidence before the course is used as a heading
    course_check_evidence: int = cc.N_EVIDENCE
    #: fast fixes further apart than this break the test's chain, s
    course_check_gap_s: float = cc.GAP_S
    #: a magnetometer heading (the latest accepted sample, tilt-compensated with the
    #: current attitude) within ``course_check_crab_rad`` of the course on
    #: ``course_check_evidence`` consecutive fixes counts as evidence too
    course_check_mag_agree: bool = True
    #: std of the course as a heading of the body x axis, rad: sideslip and crab (the GPS
    #: velocity noise across the track is added as σ_v/|v_h|); also the yaw std after a
    #: reset to the course.  1°, as the AHRS filters: a car's sideslip in normal driving.
    #: Raise it for more sideslip or crab (a fixed-wing in wind: several degrees).
    #: Measured on the simulator (no sideslip, seed 0, 300 s), yaw MAE at 1°/2°/3°:
    #: car ins-ekf 0.20/0.25/0.32°, ins-mpo 0.48/0.79/1.03°; flight ins-ekf 0.90/0.95/1.03°,
    #: ins-mpo 1.25/1.43/1.49° (without the course 0.57, 2.85, 1.84, 2.67°)
    course_sigma_rad: float = math.radians(1.0)
    #: minimum interval between course updates, s (GPS rate: every 1 Hz fix)
    course_interval_s: float = 1.0
    #: initial alignment (levelling) time, s: the vehicle must be still during it
    align_s: float = 1.0
    #: at a still start (GPS slower than ``rest_speed_m_s``), the initial gyro bias is the
    #: mean gyro over the alignment minus the Earth rate (coarse alignment): the 0.2 °/s
    #: turn-on bias of this class otherwise tilts a steady-gain observer by degrees before
    #: its bias estimate converges
    align_gyro_bias: bool = True
    rest_speed_m_s: float = 0.5
    #: GPS antenna position in body axes (FRD) relative to the IMU, m.  Default zero: the
    #: antenna is taken to be at the IMU (enter it when known; at 1 m the error is 1 m of
    #: position and up to ω·1 m of velocity in turns)
    lever_arm_b_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: initial stds: tilt, yaw (with a magnetometer), gyro bias, accelerometer bias, velocity
    P0_tilt_rad: float = math.radians(2.0)
    P0_yaw_rad: float = math.radians(20.0)
    P0_gyro_bias_rad_s: float = math.radians(0.3)
    P0_acc_bias_m_s2: float = 0.05
    P0_vel_m_s: float = 0.5
    #: magnetometer samples whose norm departs from the reference by more than this
    #: fraction are skipped; reference norm (log unit; NaN = learned from the first samples)
    mag_norm_tol: float = 0.25
    mag_ref_norm: float = float("nan")
    mag_learn_samples: int = 50

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "lever_arm_b_m":
                if len(v) != 3 or not all(math.isfinite(float(x)) for x in v):
                    raise ConfigError(f"lever_arm_b_m must be 3 finite numbers, got {v!r}")
            elif isinstance(v, float) and f.name not in ("declination_rad", "mag_ref_norm"):
                if not math.isfinite(v) or v < 0:
                    raise ConfigError(f"{f.name} must be finite and >= 0, got {v!r}")
        for name in ("gps_pos_sigma_h_m", "gps_pos_sigma_v_m", "gps_vel_sigma_m_s", "gps_vel_sigma_v_m_s",
                     "mag_heading_sigma_rad", "bias_tau_s",
                     "gate_pos_chi2", "gate_vel_chi2", "gate_heading_chi2"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be > 0")
        if not (math.isnan(self.mag_ref_norm) or 0 < self.mag_ref_norm < math.inf):
            raise ConfigError(f"mag_ref_norm must be NaN (learned) or finite and > 0, got {self.mag_ref_norm!r}")
        if self.gate_reset_after < 1:
            raise ConfigError(f"gate_reset_after must be >= 1, got {self.gate_reset_after}")
        if self.course_check_evidence < 0:
            raise ConfigError(f"course_check_evidence must be >= 0, got {self.course_check_evidence}")

    @classmethod
    def from_options(cls, **kw) -> InsParams:
        return cls().replace(**kw)

    def replace(self, **kw) -> InsParams:
        unknown = set(kw) - {f.name for f in fields(self)}
        if unknown:
            raise ConfigError(f"unknown parameter(s): {', '.join(sorted(unknown))}")
        d = {**asdict(self), **kw}
        d["lever_arm_b_m"] = tuple(float(x) for x in d["lever_arm_b_m"])
        return type(self)(**d)

    def to_array(self) -> np.ndarray:
        p = np.zeros(PARAM_SIZE)
        p[P_ARW] = self.gyro_arw_rad_sqrt_s
        p[P_VRW] = self.acc_vrw_m_s_sqrt_s
        p[P_BG_RW] = self.gyro_bias_rw_rad_s_sqrt_s
        p[P_BA_RW] = self.acc_bias_rw_m_s2_sqrt_s
        p[P_TAU_G] = self.bias_tau_s
        p[P_TAU_A] = self.bias_tau_s
        p[P_SIG_POS_H] = self.gps_pos_sigma_h_m
        p[P_SIG_POS_V] = self.gps_pos_sigma_v_m
        p[P_SIG_VEL] = self.gps_vel_sigma_m_s
        p[P_SIG_MAG] = self.mag_heading_sigma_rad
        p[P_MAG_INTERVAL] = self.mag_interval_s
        p[P_GATE_POS] = self.gate_pos_chi2
        p[P_GATE_VEL] = self.gate_vel_chi2
        p[P_GATE_HEADING] = self.gate_heading_chi2
        p[P_GATE_RESET] = self.gate_reset_after
        p[P_DECL] = 0.0 if math.isnan(self.declination_rad) else self.declination_rad
        p[P_USE_MAG] = float(self.use_mag)
        p[P_USE_COURSE] = float(self.use_course)
        p[P_COURSE_MIN_SPEED] = self.course_min_speed_m_s
        p[P_ALIGN_S] = self.align_s
        p[P_LEVER : P_LEVER + 3] = self.lever_arm_b_m
        p[P_P0_TILT] = self.P0_tilt_rad
        p[P_P0_YAW] = self.P0_yaw_rad
        p[P_P0_BG] = self.P0_gyro_bias_rad_s
        p[P_P0_BA] = self.P0_acc_bias_m_s2
        p[P_P0_VEL] = self.P0_vel_m_s
        p[P_MAG_NORM_TOL] = self.mag_norm_tol
        p[P_MAG_REF_NORM] = self.mag_ref_norm
        p[P_MAG_LEARN_N] = self.mag_learn_samples
        p[P_SIG_COURSE] = self.course_sigma_rad
        p[P_SIG_VEL_V] = self.gps_vel_sigma_v_m_s
        p[P_COURSE_AID] = float(self.course_aid)
        p[P_COURSE_INTERVAL] = self.course_interval_s
        p[P_ALIGN_GYRO] = self.rest_speed_m_s if self.align_gyro_bias else -1.0
        p[P_RATE_ERR] = ((self.gyro_scale_factor_sigma ** 2
                          + 2.0 * self.gyro_misalignment_sigma_rad ** 2) * self.rate_error_corr_s)
        p[P_CV_ON] = float(self.course_check)
        p[P_CV_TOL] = self.course_check_tol_rad
        p[P_CV_AMIN] = self.course_check_acc_m_s2
        p[P_CV_BETA] = self.course_check_crab_rad
        p[P_CV_NEVID] = self.course_check_evidence
        p[P_CV_GAP] = self.course_check_gap_s
        p[P_CV_MAG] = float(self.course_check_mag_agree)
        return p


def new_state() -> np.ndarray:
    s = np.zeros(STATE_SIZE)
    s[S_NAV + 6] = 1.0
    s[S_T] = np.nan
    s[S_T_MAG] = -np.inf
    s[S_T_POS] = -np.inf
    s[S_T_COURSE] = -np.inf
    cv_reset(s[S_CV : S_CV + CV_SIZE])
    s[S_GPREV_T] = -np.inf
    s[S_GPREV_V : S_GPREV_V + 3] = np.nan
    return s


# ---- kernels -----------------------------------------------------------------------------
@njit(cache=True)
def align_accumulate(s, p, t, gyr, acc, mags, gps):
    """Collect alignment data; True when the filter can initialise at this sample."""
    if s[S_AL_N] == 0.0:
        s[S_AL_T0] = t
    s[S_AL_ACC : S_AL_ACC + 3] += acc
    s[S_AL_GYR : S_AL_GYR + 3] += gyr
    s[S_AL_GYR2] += gyr[0] ** 2 + gyr[1] ** 2 + gyr[2] ** 2
    s[S_AL_ACC2] += acc[0] ** 2 + acc[1] ** 2 + acc[2] ** 2
    s[S_AL_N] += 1.0
    s[S_T] = t
    s[S_GYR : S_GYR + 3] = gyr
    s[S_ACC : S_ACC + 3] = acc
    if mags.shape[0] > 0 and s[S_HAVE_MAG0] == 0.0 and p[P_USE_MAG] > 0.0:
        s[S_MAG0 : S_MAG0 + 3] = mags[0]
        s[S_HAVE_MAG0] = 1.0
    for i in range(gps.shape[0]):
        if s[S_HAVE_FIX] > 0.0:
            s[S_FIX_PREV : S_FIX_PREV + 7] = s[S_FIX : S_FIX + 7]
            s[S_HAVE_FIX_PREV] = 1.0
        s[S_FIX : S_FIX + 7] = gps[i, 0:7]
        s[S_HAVE_FIX] = 1.0
    if s[S_HAVE_FIX] == 0.0 or t - s[S_AL_T0] < p[P_ALIGN_S]:
        return False
    speed = math.sqrt(s[S_FIX + 4] ** 2 + s[S_FIX + 5] ** 2)
    moving = p[P_USE_COURSE] > 0.0 and speed >= p[P_COURSE_MIN_SPEED]
    return not moving or s[S_HAVE_FIX_PREV] > 0.0  # moving: wait for a GPS acceleration


@njit(cache=True)
def align_init(s, p, t):
    """Level, heading, position and velocity at ``t`` from the alignment data.

    Returns the initial standard deviations of yaw (π when unknown) and velocity."""
    f = s[S_AL_ACC : S_AL_ACC + 3] / s[S_AL_N]
    fix = s[S_FIX : S_FIX + 7]
    speed = math.sqrt(fix[4] ** 2 + fix[5] ** 2)
    moving = p[P_USE_COURSE] > 0.0 and speed >= p[P_COURSE_MIN_SPEED]
    # a moving start takes its yaw from the course only without the course test: the test
    # has no data yet, so with it the yaw comes from the magnetometer (or stays unknown
    # until the test finds the course to be a heading, :func:`course_yaw_reset`)
    course_yaw = moving and p[P_CV_ON] == 0.0
    has_mag = s[S_HAVE_MAG0] > 0.0
    if moving and s[S_HAVE_FIX_PREV] > 0.0:
        # levelling while accelerating: f_b = C_bn (a_n − g_n), with a_n from the last two
        # GPS velocities, resolved in body axes with the course as heading (small tilt),
        # or (course test on) with the magnetometer heading when there is one
        prev = s[S_FIX_PREV : S_FIX_PREV + 7]
        dtf = fix[0] - prev[0]
        if dtf > 0.0 and np.isfinite(prev[4]) and np.isfinite(prev[5]):
            an, ae = (fix[4] - prev[4]) / dtf, (fix[5] - prev[5]) / dtf
            c = math.atan2(fix[5], fix[4])
            if not course_yaw and has_mag:
                r0, p0 = level_attitude(f)
                c = magnetic_yaw(r0, p0, s[S_MAG0 : S_MAG0 + 3], p[P_DECL])
            f = f.copy()
            f[0] -= math.cos(c) * an + math.sin(c) * ae
            f[1] -= -math.sin(c) * an + math.cos(c) * ae
    roll, pitch = level_attitude(f)
    yaw = magnetic_yaw(roll, pitch, s[S_MAG0 : S_MAG0 + 3], p[P_DECL]) if has_mag else 0.0
    sig_yaw = p[P_P0_YAW] if has_mag else math.pi
    if course_yaw:
        # already moving (no still start): the GPS course beats a magnetometer heading
        yaw = math.atan2(fix[5], fix[4])
        sig_yaw = p[P_SIG_COURSE]
        has_mag = True
        s[S_N_YAW_RESET] += 1.0
        s[S_COURSE_SEEN] = 1.0
    q = quat_from_euler(roll, pitch, yaw)
    s[S_NAV + 6 : S_NAV + 10] = q
    lag = t - fix[0]
    v = fix[4:7].copy()
    sig_v = p[P_SIG_VEL]
    if not np.isfinite(v[0]) or not np.isfinite(v[1]) or not np.isfinite(v[2]):
        v[:] = 0.0
        sig_v = p[P_P0_VEL]
    s[S_NAV + 3 : S_NAV + 6] = v
    # position of the antenna at the fix, moved to the IMU and to time t
    C = dcm_from_quat(q)
    l_n = C @ p[P_LEVER : P_LEVER + 3]
    from_fix = v * lag - l_n
    s[S_NAV + 0] = fix[1]
    s[S_NAV + 1] = fix[2]
    s[S_NAV + 2] = fix[3]
    _shift(s, from_fix)
    s[S_BG : S_BG + 6] = 0.0
    if p[P_ALIGN_GYRO] >= 0.0 and np.isfinite(fix[4]) and speed < p[P_ALIGN_GYRO] \
            and _still(s, p):
        lat = s[S_NAV]
        w_ie_n = np.array([_OMEGA_IE * math.cos(lat), 0.0, -_OMEGA_IE * math.sin(lat)])
        s[S_BG : S_BG + 3] = s[S_AL_GYR : S_AL_GYR + 3] / s[S_AL_N] - C.T @ w_ie_n
    s[S_YAW_OK] = 1.0 if has_mag else 0.0
    s[S_INIT] = 1.0
    s[S_T_POS] = fix[0]
    s[S_MAG_NORM] = p[P_MAG_REF_NORM]
    s[S_MAG_NREF] = 0.0 if math.isnan(p[P_MAG_REF_NORM]) else 1e9
    # the course test's chain starts at this fix
    s[S_GPREV_T] = fix[0]
    s[S_GPREV_V : S_GPREV_V + 3] = fix[4:7]
    return sig_yaw, max(sig_v, 0.0)


@njit(cache=True)
def _still(s, p):
    """The alignment samples look still: their spread (total over the axes) is within a few
    times white sensor noise (gyro ``ARW/√dt``, 0.05 m/s² floor on the accelerometer).  A
    hovering multirotor or an idling engine fails it, and its gyro mean is not a bias."""
    n = s[S_AL_N]
    if n < 2.0:
        return False
    g = s[S_AL_GYR : S_AL_GYR + 3] / n
    f = s[S_AL_ACC : S_AL_ACC + 3] / n
    var_g = max(s[S_AL_GYR2] / n - (g[0] ** 2 + g[1] ** 2 + g[2] ** 2), 0.0)
    var_f = max(s[S_AL_ACC2] / n - (f[0] ** 2 + f[1] ** 2 + f[2] ** 2), 0.0)
    dt = (s[S_T] - s[S_AL_T0]) / max(n - 1.0, 1.0)
    sg = p[P_ARW] / math.sqrt(max(dt, 1e-6))
    sf = max(p[P_VRW] / math.sqrt(max(dt, 1e-6)), 0.05)
    return var_g < 3.0 * (3.0 * sg) ** 2 and var_f < 3.0 * (3.0 * sf) ** 2


@njit(cache=True)
def _shift(s, d_n):
    """Move the position by ``d_n`` (NED m)."""
    R_N, R_E = radii_nb(s[S_NAV])
    lat, alt = s[S_NAV], s[S_NAV + 2]
    s[S_NAV] = lat + d_n[0] / (R_N + alt)
    s[S_NAV + 1] += d_n[1] / ((R_E + alt) * math.cos(lat))
    s[S_NAV + 2] = alt - d_n[2]


@njit(cache=True)
def propagate(s, t, gyr, acc):
    """Strapdown from the previous sample to ``t``; stores this sample.  Returns ``dt``."""
    C = np.empty((3, 3))
    dt, w, f = propagate_nav(s, t, gyr, acc, C)
    # the course test: the vertical rotation and the heading-frame specific force of the
    # step (bias-corrected), with the attitude at its end
    cv_accumulate(s[S_CV : S_CV + CV_SIZE], C, f, w, dt)
    return dt


@njit(cache=True, error_model="numpy")
def propagate_nav(s, t, gyr, acc, C):
    """:func:`propagate` but for the course test: the strapdown from the previous sample
    to ``t`` and this sample stored (``gyr``, ``acc``: indexables of 3), ``C`` (3, 3) ←
    ``C_nb`` of the new attitude.  Returns ``(dt, ω, f)``, the step and its bias-corrected
    rate and specific force (tuples), for the caller's ``cv_accumulate(cv, C, f, ω, dt)``.

    Allocates nothing, makes no view and cannot raise, so that numba needs no reference
    counting of its arrays: per IMU sample that cost more than the arithmetic here."""
    dt = t - s[S_T]
    w = (s[S_GYR] - s[S_BG], s[S_GYR + 1] - s[S_BG + 1], s[S_GYR + 2] - s[S_BG + 2])
    f = (s[S_ACC] - s[S_BA], s[S_ACC + 1] - s[S_BA + 1], s[S_ACC + 2] - s[S_BA + 2])
    nav, f_n, c = strapdown_t(nav_tuple(s), w, f, dt)
    for i in range(10):
        s[S_NAV + i] = nav[i]
    for i in range(3):
        s[S_FN + i] = f_n[i]
        for j in range(3):
            C[i, j] = c[3 * i + j]
    s[S_T] = t
    for i in range(3):
        s[S_GYR + i] = gyr[i]
        s[S_ACC + i] = acc[i]
    return dt, w, f


@njit(cache=True, inline="always")
def nav_tuple(s):
    """The navigation state ``s[S_NAV : S_NAV + 10]`` as a tuple (no array view)."""
    o = S_NAV
    return (s[o], s[o + 1], s[o + 2], s[o + 3], s[o + 4], s[o + 5], s[o + 6], s[o + 7],
            s[o + 8], s[o + 9])


@njit(cache=True)
def omega_corrected(s):
    return s[S_GYR : S_GYR + 3] - s[S_BG : S_BG + 3]


@njit(cache=True)
def pos_noise(p):
    r = np.empty(3)
    r[0] = p[P_SIG_POS_H] ** 2
    r[1] = r[0]
    r[2] = p[P_SIG_POS_V] ** 2
    return r


@njit(cache=True)
def vel_noise(p):
    r = np.empty(3)
    r[0] = p[P_SIG_VEL] ** 2
    r[1] = r[0]
    r[2] = p[P_SIG_VEL_V] ** 2
    return r


@njit(cache=True)
def course_test(s, p, row):
    """At every GPS fix (row ``(t, lat, lon, alt, vn, ve, vd)``), before any use of its
    course: run the course test (:func:`mponav.estimators.course_check.cv_fix`) with this
    fix's velocity and the previous fix's, and remember its answer for
    :func:`course_usable`.  Returns that answer (always True without ``course_check``)."""
    v = row[4:7]
    ok = False
    # the test runs while the course may be used: as a measurement (course_aid), or for
    # the one-time yaw reset while there is no heading yet (use_course)
    if p[P_CV_ON] > 0.0 and (p[P_COURSE_AID] > 0.0
                             or (p[P_USE_COURSE] > 0.0 and s[S_YAW_OK] == 0.0)):
        err = math.nan
        if (p[P_CV_MAG] > 0.0 and p[P_USE_MAG] > 0.0 and s[S_YAW_OK] > 0.0
                and row[0] - s[S_T_MAG] <= p[P_CV_GAP] and np.isfinite(v[0]) and np.isfinite(v[1])):
            # course minus the magnetometer's own heading (the latest accepted sample,
            # tilt-compensated with the current attitude): both innovations are taken
            # against the same estimated yaw, which cancels
            nav = s[S_NAV : S_NAV + 10]
            nu_c, _ = course_innovation(dcm_from_quat(nav[6:10]), math.atan2(v[1], v[0]))
            nu_m, _, _ = heading_innovation(nav, s[S_MAG_LAST : S_MAG_LAST + 3], p[P_DECL])
            err = wrap(nu_c - nu_m)
        ok = cv_fix(s[S_CV : S_CV + CV_SIZE], row[0], v, s[S_GPREV_T],
                    s[S_GPREV_V : S_GPREV_V + 3], p[P_COURSE_MIN_SPEED], p[P_CV_TOL],
                    p[P_SIG_VEL], p[P_CV_AMIN], p[P_CV_BETA], p[P_CV_NEVID], p[P_CV_GAP], err)
        if not ok:
            # "consecutive gated courses" (course_done) count only while the test holds
            s[S_N_COURSE_REJ_RUN] = 0.0
    s[S_CV_NOW] = 1.0 if ok else 0.0
    s[S_GPREV_T] = row[0]
    s[S_GPREV_V : S_GPREV_V + 3] = v
    return ok or p[P_CV_ON] == 0.0


@njit(cache=True)
def course_usable(s, p):
    """May the course of the latest fix be used as a heading?  Without ``course_check``
    always (above the minimum speed, checked by the callers), else while the test says so."""
    return p[P_CV_ON] == 0.0 or s[S_CV_NOW] > 0.0


@njit(cache=True)
def course_yaw_reset(s, p, v_g):
    """Without a heading source: yaw := GPS course once fast enough (and, with
    ``course_check``, found to be a heading).  True if reset."""
    if s[S_YAW_OK] > 0.0 or p[P_USE_COURSE] == 0.0 or not course_usable(s, p):
        return False
    speed = math.sqrt(v_g[0] ** 2 + v_g[1] ** 2)
    if not speed >= p[P_COURSE_MIN_SPEED]:
        return False
    C = dcm_from_quat(s[S_NAV + 6 : S_NAV + 10])
    nu, _ = course_innovation(C, math.atan2(v_g[1], v_g[0]))
    s[S_NAV + 6 : S_NAV + 10] = rotate_yaw(s[S_NAV + 6 : S_NAV + 10].copy(), nu)
    s[S_YAW_OK] = 1.0
    s[S_N_YAW_RESET] += 1.0
    s[S_COURSE_SEEN] = 1.0
    return True


@njit(cache=True)
def course_measurement(s, p, t, v_g):
    """The GPS course heading of a fix, if it is to be used now: ``(ok, ν, H (1×15), r)``
    (not ok without ``course_aid``, before a heading exists, below the minimum speed or
    within 0.9 ``course_interval_s`` of the last update, or while the course test says
    it is not a heading; ``t`` the fix time)."""
    if (p[P_COURSE_AID] == 0.0 or s[S_YAW_OK] == 0.0 or not course_usable(s, p)
            or t - s[S_T_COURSE] < 0.9 * p[P_COURSE_INTERVAL]):  # GPS time jitter
        return False, 0.0, np.zeros((1, 15)), 0.0
    return course_heading_innovation(s[S_NAV : S_NAV + 10], v_g, p[P_COURSE_MIN_SPEED],
                                     p[P_SIG_COURSE], p[P_SIG_VEL])


@njit(cache=True)
def course_realign(s, p, t, nu):
    """The first course after a heading from the magnetometer alone replaces that heading
    (a jump, as the AHRS ``course_realign``) when the course is the better source
    (``course_sigma_rad < mag_heading_sigma_rad``): an uncalibrated magnetometer starts
    the heading 10-20° off, which a filter would take tens of seconds to remove.  True if
    it did (the caller resets its heading uncertainty).  With ``course_check`` a heading
    within ``course_check_crab_rad`` of the course is filtered, not replaced (as the AHRS
    ``course_realign``): a crab of a few degrees must not become the heading outright."""
    if s[S_COURSE_SEEN] > 0.0 or not p[P_SIG_COURSE] < p[P_SIG_MAG]:
        return False
    if p[P_CV_ON] > 0.0 and not abs(nu) > p[P_CV_BETA]:
        return False
    s[S_NAV + 6 : S_NAV + 10] = rotate_yaw(s[S_NAV + 6 : S_NAV + 10].copy(), nu)
    s[S_N_YAW_RESET] += 1.0
    s[S_COURSE_SEEN] = 1.0
    s[S_T_COURSE] = t
    return True


@njit(cache=True)
def course_done(s, p, t, accepted, nu):
    """Count a course measurement; after ``gate_reset_after`` consecutive rejections reset
    the yaw by ``nu`` (returns True then: the caller resets its heading uncertainty)."""
    s[S_T_COURSE] = t
    s[S_COURSE_SEEN] = 1.0
    if accepted:
        s[S_N_COURSE] += 1.0
        s[S_N_COURSE_REJ_RUN] = 0.0
        return False
    s[S_N_COURSE_GATED] += 1.0
    s[S_N_COURSE_REJ_RUN] += 1.0
    if s[S_N_COURSE_REJ_RUN] < p[P_GATE_RESET]:
        return False
    s[S_NAV + 6 : S_NAV + 10] = rotate_yaw(s[S_NAV + 6 : S_NAV + 10].copy(), nu)
    s[S_N_YAW_RESET] += 1.0
    s[S_N_COURSE_REJ_RUN] = 0.0
    return True


@njit(cache=True)
def mag_ok(s, p, t, mag_b):
    """Rate limit and disturbance check of a magnetometer sample (learns the reference
    norm from the first ``mag_learn_samples`` samples)."""
    n = math.sqrt(mag_b[0] ** 2 + mag_b[1] ** 2 + mag_b[2] ** 2)
    if s[S_MAG_NREF] < p[P_MAG_LEARN_N]:
        k = s[S_MAG_NREF]
        s[S_MAG_NORM] = n if k == 0 else (s[S_MAG_NORM] * k + n) / (k + 1)
        s[S_MAG_NREF] = k + 1
    elif abs(n / s[S_MAG_NORM] - 1.0) > p[P_MAG_NORM_TOL]:
        s[S_N_MAG_DIST] += 1.0
        return False
    if t - s[S_T_MAG] < p[P_MAG_INTERVAL]:
        return False
    s[S_T_MAG] = t
    s[S_MAG_LAST : S_MAG_LAST + 3] = mag_b
    return True


@njit(cache=True)
def reset_to_fix(s, p, row, t, count=True):
    """Position and velocity := the GPS fix (after repeated rejections: ``count`` adds one
    to the gate resets; or after the yaw was found, see ``ins_ekf.ekf_gps``)."""
    d = ned_difference(row[1], row[2], row[3], s[S_NAV], s[S_NAV + 1], s[S_NAV + 2])
    v = row[4:7]
    vel_ok = np.isfinite(v[0]) and np.isfinite(v[1]) and np.isfinite(v[2])
    lag = t - row[0]
    C = dcm_from_quat(s[S_NAV + 6 : S_NAV + 10])
    d -= C @ p[P_LEVER : P_LEVER + 3]
    if vel_ok:
        s[S_NAV + 3 : S_NAV + 6] = v
    d += s[S_NAV + 3 : S_NAV + 6] * lag
    _shift(s, d)
    s[S_N_REJ_RUN] = 0.0
    if count:
        s[S_N_GATE_RESET] += 1.0
    s[S_T_POS] = row[0]
    return vel_ok


# ---- input preparation (Python) ---------------------------------------------------------
REJECTION_REASONS = ("nan_fix", "no_satellites", "out_of_order", "no_imu_overlap")


def screen_gps(gps, t_imu) -> tuple[np.ndarray, dict]:
    """Kernel rows ``(t, lat, lon, alt, vn, ve, vd)`` of the usable fixes, sorted, and the
    count of rejected fixes per reason (:data:`REJECTION_REASONS`)."""
    counts = dict.fromkeys(REJECTION_REASONS, 0)
    if gps is None or not len(gps):
        return np.zeros((0, 7)), counts
    t = np.asarray(gps.t, float)
    keep = np.ones(len(t), bool)
    bad = ~(np.isfinite(t) & np.isfinite(gps.lat) & np.isfinite(gps.lon) & np.isfinite(gps.alt))
    counts["nan_fix"] = int(bad.sum())
    keep &= ~bad
    sats = gps.extra.get("satellites", gps.extra.get("sats"))
    if sats is not None:
        zero = keep & (np.asarray(sats, float) <= 0)
        counts["no_satellites"] = int(zero.sum())
        keep &= ~zero
    latest = -np.inf
    for i in np.flatnonzero(keep):  # a fix must be later than every earlier fix
        if not t[i] > latest:
            keep[i] = False
            counts["out_of_order"] += 1
        else:
            latest = t[i]
    outside = keep & ((t < t_imu[0]) | (t > t_imu[-1]))
    counts["no_imu_overlap"] = int(outside.sum())
    keep &= ~outside
    v = gps.v_n[keep] if gps.v_n is not None and len(gps.v_n) == len(t) else np.full((keep.sum(), 3), np.nan)
    rows = np.column_stack([t[keep], gps.lat[keep], gps.lon[keep], gps.alt[keep], v])
    return np.ascontiguousarray(rows, dtype=float), counts


def stream_arrays(log):
    """Flat arrays for the batch kernels (a measurement at time t is used at the first IMU
    sample at or after t) and the GPS screening counts."""
    t = np.ascontiguousarray(log.imu.t, dtype=float)
    gyr = np.ascontiguousarray(log.imu.gyr_b, dtype=float)
    acc = np.ascontiguousarray(log.imu.acc_b, dtype=float)
    if log.mag is not None and len(log.mag):
        mag = np.ascontiguousarray(log.mag.mag_b, dtype=float)
        mag_hi = np.searchsorted(log.mag.t, t, side="right")
    else:
        mag = np.zeros((0, 3))
        mag_hi = np.zeros(len(t), dtype=np.int64)
    gps, rejected = screen_gps(log.gps, t)
    gps_hi = np.searchsorted(gps[:, 0], t, side="right") if len(gps) else np.zeros(len(t), np.int64)
    return (t, gyr, acc, mag, mag_hi.astype(np.int64), gps, gps_hi.astype(np.int64)), rejected


def check_log(log) -> None:
    if log.imu is None or len(log.imu) < 2:
        raise MissingStreamError("an INS needs an IMU stream with at least 2 samples")
    if log.gps is None or not len(log.gps):
        raise MissingStreamError("an INS/GPS filter needs a GPS stream (position fixes)")


def rejection_notes(rejected: dict) -> list[str]:
    text = {
        "nan_fix": "GPS fixes with a non-finite time or position",
        "no_satellites": "GPS fixes with zero satellites",
        "out_of_order": "GPS fixes out of time order (or repeated)",
        "no_imu_overlap": "GPS fixes outside the IMU time span",
        "position_gate": "GPS positions rejected by the innovation gate",
        "velocity_gate": "GPS velocities rejected by the innovation gate",
        "gate_resets": "resets to the GPS after repeated position rejections",
    }
    return [f"{v} {text.get(k, k)} ({k})" for k, v in rejected.items() if v]


def unaligned_lead(t, q_out) -> tuple[int, float]:
    """``(k, seconds)``: the leading samples without an estimate (NaN) and the time from the
    first sample to the first estimate; ``(0, 0.0)`` when the first sample has one or none
    has (that is "never aligned")."""
    ok = np.isfinite(q_out[:, 0])
    if not ok.any() or ok[0]:
        return 0, 0.0
    k = int(np.argmax(ok))
    return k, float(t[k] - t[0])


def alignment_text(k: int, seconds: float) -> list[str]:
    """Say how many leading samples have no estimate (NaN) because the filter was still
    aligning (levelling, waiting for a GPS fix)."""
    if k <= 0:
        return []
    return [f"the first {k} samples ({seconds:.2f} s) have no estimate (NaN): "
            "alignment (levelling and the first GPS fix)"]


def alignment_note(t, q_out) -> list[str]:
    """:func:`alignment_text` of a whole run's output."""
    return alignment_text(*unaligned_lead(t, q_out))

def all_rejections(s, screened: dict) -> dict:
    """The GPS fixes refused: the screening counts (:func:`screen_gps`) and the kernel's
    own (counted in the state ``s``)."""
    return {**screened, **kernel_rejections(s)}


def end_notes(s, p, log, rejected: dict, n_unaligned: int = 0, unaligned_s: float = 0.0
              ) -> list[str]:
    """What a whole INS run says at its end: the leading samples without an estimate
    (``n_unaligned`` over ``unaligned_s`` seconds), the GPS fixes refused (``rejected``,
    :func:`all_rejections`), no alignment at all, the course aid.  ``log``: its GPS and
    duration."""
    notes = alignment_text(n_unaligned, unaligned_s) + rejection_notes(rejected)
    if s[S_INIT] == 0.0:
        notes.append("never aligned: no usable GPS fix after the alignment time")
    cn = course_note(s, p, log)
    if cn:
        notes.append(cn)
    return notes


def counters(s) -> dict:
    return {**{k: int(s[i]) for k, i in COUNTERS.items()}, **cv_counts(s[S_CV : S_CV + CV_SIZE])}


def course_note(s, p, log) -> str | None:
    """The note saying for how long the GPS course was used as a heading, and why not
    (:func:`mponav.estimators.course_check.cv_note`, as the AHRS filters)."""
    if p[P_COURSE_AID] == 0.0 or p[P_CV_ON] == 0.0 or log.gps is None or not len(log.gps):
        return None
    return cv_note(counters(s), log.duration)


def kernel_rejections(s) -> dict:
    return {k: int(s[i]) for k, i in KERNEL_REJECTIONS.items()}


def output_arrays(n: int) -> dict:
    return {
        "q": np.full((n, 4), np.nan), "nav": np.full((n, 10), np.nan),
        "bg": np.full((n, 3), np.nan), "ba": np.full((n, 3), np.nan),
    }


def estimate_extra(out: dict) -> dict:
    nav = out["nav"]
    return {"lat": nav[:, 0].copy(), "lon": nav[:, 1].copy(), "alt": nav[:, 2].copy(),
            "v_n": nav[:, 3:6].copy(), "gyro_bias_b": out["bg"], "acc_bias_b": out["ba"]}


class InsRun(SlicedRun):
    """:class:`SlicedRun` of an INS filter: its end of run also counts the GPS fixes
    refused (screened in ``advance``'s ``info["screened"]``, and the kernel's own) and the
    leading samples without an estimate."""

    def rejected(self, screened: dict) -> dict:
        """:func:`all_rejections` of this run."""
        return all_rejections(self.state, screened)

    def end_notes(self, log, rejected: dict, n_unaligned: int = 0, unaligned_s: float = 0.0
                  ) -> list[str]:
        """:func:`end_notes` of this run."""
        return end_notes(self.state, self._p, log, rejected, n_unaligned, unaligned_s)

    def _final_notes(self, est, log) -> list[str]:
        est.info["rejected"] = self.rejected(est.info.pop("screened"))
        return self.end_notes(log, est.info["rejected"], *unaligned_lead(est.t, est.q_wxyz))
