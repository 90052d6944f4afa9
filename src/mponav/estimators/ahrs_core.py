"""What every AHRS estimator does the same way: state layout, propagation, acceleration
compensation from GPS, magnetic-disturbance checks and the measurement innovations.

The EKF and the MPO differ only in how an innovation becomes a correction (a Kalman gain
from a propagated covariance, or a gain from :func:`mponav.mpo.observer_gain`); everything
here is shared, and the model equations themselves live in :mod:`mponav.models.ahrs`.

State and parameters are flat float64 arrays (numba kernels take them as they are); the
index constants below name every slot, and :class:`AhrsParams` builds the parameter array.

The steps the EKF's batch loop runs per sample have in-place forms (``*_into``: results
into arrays the caller owns, no temporary array, no BLAS call on 3×3 matrices) of which
the original functions are thin wrappers with the same results.  They are written so that
numba keeps no reference counts on their arrays either (otherwise two atomic operations
per array and call): parameters read before any branch, no array whose last use is inside
a branch, no early return from an inlined helper, and NumPy's rule for a division by zero
(``error_model="numpy"``, where every divisor is checked nonzero first) so that no
exception path exists.  ``tests/test_ahrs_fast_kernels.py`` holds them to the originals.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np
from numba import njit

from mponav.errors import ConfigError
from mponav.estimators import course_check as cc
from mponav.estimators.course_check import (
    CV_SIZE,
    CV_VALID,
    cv_accumulate,
    cv_counts,
    cv_decided,
    cv_fix,
    cv_note,
    cv_reset,
)
from mponav.models.ahrs import (
    course_innovation_into,
    dcm_from_quat,
    dcm_from_quat_into,
    gravity_measurement_into,
    initial_attitude,
    inject_attitude_t,
    mag_heading_innovation_into,
    propagate_attitude_t,
    rotate_yaw,
    wrap,
    x_axis_heading_t,
)
from mponav.models.small import cross3, mat3_vec, mat3t_vec, norm3

# ---- state slots -------------------------------------------------------------------------
S_Q = 0  # q_wxyz, 4
S_B = 4  # gyro bias, 3 (rad/s)
S_T = 7  # time of the last IMU sample
S_GYR = 8  # last gyro sample, 3 (applies over [t_k, t_k+1))
S_INIT = 11  # 1 once initialised
S_YAW_OK = 12  # heading source so far: 0 none, 1 magnetometer, 2 GPS course (YAW_FROM_*)
S_ACC_SUM = 13  # 3, accelerometer samples summed since the last gravity update
S_ACC_N = 16
S_ACC_T = 17  # time of the last gravity update
S_VB_FIX = 18  # 3, GPS velocity at the last fix in body axes (for the turn term)
S_VN_FIX = 21  # 3, GPS velocity at the last fix (NED)
S_VN_PREV = 24  # 3, GPS velocity at the fix before
S_T_FIX = 27
S_T_FIX_PREV = 28
S_N_FIX = 29
S_MAG_NORM = 30  # reference field norm (learned when not given)
S_MAG_DIP = 31  # reference dip angle (rad)
S_MAG_NREF = 32  # samples that went into the learned reference
S_T_MAG = 33  # time of the last magnetometer update
S_T_COURSE = 34
# counters (reported in Estimate.info)
S_N_ACC = 35
S_N_ACC_GATED = 36
S_N_MAG = 37
S_N_MAG_DISTURBED = 38
S_N_MAG_GATED = 39
S_N_COURSE = 40
S_N_COURSE_GATED = 41
S_N_GPS_STALE = 42
S_GYR_SUM = 43  # 3, gyro samples summed over the gravity-update block (for the ZARU)
S_N_ZARU = 46
S_N_MAG_COURSE = 47  # magnetometer samples refused: far off a heading the course test backs
S_FLP = 48  # 3, low-passed measured specific force in NED (acc_lowpass_s > 0)
S_PLP = 51  # 3, the same low-pass of its prediction (gravity + vehicle acceleration)
S_LP_INIT = 54  # 1 once the low-pass holds a value
S_MAG_OFF = 55  # 1 while the magnetometer heading is known to be off a validated course
S_CV = 56  # CV_SIZE slots: the course-as-heading test (:mod:`.course_check`)
S_RLP_G = S_CV + CV_SIZE  # 3, low-passed gyro (rest detection from the IMU)
S_RLP_A = S_RLP_G + 3  # 3, low-passed accelerometer
S_REST_S = S_RLP_A + 3  # seconds the IMU has looked still
S_RLP_INIT = S_REST_S + 1
S_COURSE_RUN = S_RLP_INIT + 1  # consecutive course fixes outside the heading gate
S_N_COURSE_OPEN = S_COURSE_RUN + 1  # course fixes taken with the gate open (counter)
S_GYR_SAT = S_N_COURSE_OPEN + 1  # 3, |rate| of each saturated axis of S_GYR (0: not saturated)
S_N_GYR_SAT = S_GYR_SAT + 3  # gyro samples saturated on some axis (counter)
S_N_ACC_SAT = S_N_GYR_SAT + 1  # accelerometer samples left out as saturated (counter)
S_N_SAT_REALIGN = S_N_ACC_SAT + 1  # heading re-alignments after a saturation (counter)
S_SAT_RECOVER = S_N_SAT_REALIGN + 1  # recovery after a saturated gyro (SAT_RECOVER_*)
STATE_SIZE = S_SAT_RECOVER + 1

COUNTERS = {
    "gravity_updates": S_N_ACC,
    "gravity_gated": S_N_ACC_GATED,
    "mag_updates": S_N_MAG,
    "mag_rejected_disturbed": S_N_MAG_DISTURBED,
    "mag_gated": S_N_MAG_GATED,
    "mag_rejected_course": S_N_MAG_COURSE,
    "course_updates": S_N_COURSE,
    "course_gated": S_N_COURSE_GATED,
    "course_gate_opened": S_N_COURSE_OPEN,
    "zero_rate_updates": S_N_ZARU,
    "gyro_saturated": S_N_GYR_SAT,
    "acc_saturated": S_N_ACC_SAT,
    "saturation_realigns": S_N_SAT_REALIGN,
}

# ---- parameter slots ---------------------------------------------------------------------
P_ARW = 0
P_BIAS_RW = 1
P_SIG_ACC = 2
P_ACC_ADAPT = 3
P_ACC_EVERY = 4
P_SIG_MAG = 5
P_SIG_COURSE = 6
P_COURSE_MIN_SPEED = 7
P_GATE_ACC = 8
P_GATE_HEADING = 9
P_DECL = 10
P_MAG_NORM_TOL = 11
P_MAG_DIP_TOL = 12
P_MAG_HEADING_ONLY = 13
P_ACC_COMP = 14
P_P0_TILT = 15
P_P0_YAW = 16
P_P0_BIAS = 17
P_G = 18
P_USE_COURSE = 19
P_GPS_TIMEOUT = 20
P_MAG_REF_NORM = 21
P_MAG_REF_DIP = 22
P_MAG_LEARN_N = 23
P_USE_MAG = 24
P_USE_ZARU = 25
P_REST_SPEED = 26
P_ZARU_SIG_MIN = 27
P_COURSE_REALIGN = 28
P_ACC_LP_TAU = 29
P_CV_ON = 30
P_CV_TOL = 31
P_CV_SIGV = 32
P_CV_AMIN = 33
P_CV_BETA = 34
P_CV_NEVID = 35
P_CV_GAP = 36
P_REST_GYR = 37
P_REST_ACC = 38
P_REST_MIN_S = 39
P_CV_MAG = 40
P_GRAV_YAW = 41
P_BIAS_MAX = 42
PARAM_SIZE = 43

YAW_FROM_MAG = 1.0
YAW_FROM_COURSE = 2.0

#: a saturated gyro sample adds an attitude σ of this × the clip rate × dt about its axis
#: (the EKF, ``ekf.saturation_noise``): the true rate exceeds the clip by an unknown amount
SAT_SIGMA_FACTOR = 1.0
#: recovery after a saturated gyro (``S_SAT_RECOVER``): from a saturated sample on (``TILT``)
#: the specific-force low-pass restarts at every gravity update (its past samples were
#: rotated with a wrong attitude) until a gravity innovation is back inside its gate (the
#: EKF: not gated); the MPO, which has no covariance to widen, also keeps its gravity and
#: heading gates open while ``TILT``, and then (``HEADING``) the next accepted magnetometer
#: sample re-aligns the heading outright when it is more than :data:`SAT_REALIGN_RAD` off
SAT_RECOVER_NONE = 0.0
SAT_RECOVER_TILT = 1.0
SAT_RECOVER_HEADING = 2.0
SAT_REALIGN_RAD = math.radians(30.0)

ACC_COMP_MODES = {"off": 0, "body-velocity": 1, "gps-difference": 2, "auto": 3}


@dataclass(frozen=True)
class AhrsParams:
    """Noise model and options shared by the AHRS estimators (SI units; names say so).

    The defaults are one set for every vehicle (hand-held, car, multirotor, fixed-wing,
    rover), chosen on every real log we have and the four simulated vehicles by
    ``benchmarks/choose_default.py`` (a grid of 72 sets, with a leave-one-dataset-out
    check); figures: ``docs/studies.md`` §0.  The course test and the IMU rest detection
    make them safe on vehicles that do not move along their x axis.  The simulated
    vehicles' own noise model (ADIS16407-class IMU) is the profile ``sim-vehicle``.
    """

    #: gyro angle random walk (white rate noise), rad/√s  (2 °/√h)
    gyro_arw_rad_sqrt_s: float = math.radians(2.0) / 60.0
    #: gyro bias random walk, rad/s/√s (a bias wandering ~0.0014 °/s over ~100 s; the grid
    #: of benchmarks/choose_default.py chose it over 10× and 100× this)
    gyro_bias_rw_rad_s_sqrt_s: float = math.radians(0.007) / math.sqrt(100.0) * 2.0 * 0.1
    #: std of one gravity measurement (averaged accelerometer), m/s²: vibration plus the
    #: part of the vehicle acceleration the compensation misses
    acc_sigma_m_s2: float = 0.2
    #: inflation of the gravity measurement std per m/s² of mismatch between ‖f_b‖ and ‖f_n‖
    #: (0: off; 3 lost to 0 in every pairing of the default-choice grid: the low-pass of
    #: ``acc_lowpass_s`` does that job without letting the tilt drift)
    acc_norm_adapt: float = 0.0
    #: accelerometer samples averaged into one gravity update
    acc_update_every: int = 2
    #: std of one magnetic heading measurement, rad (an uncalibrated magnetometer on a
    #: vehicle is off by up to tens of degrees; the tight disturbance checks below and the
    #: course test catch the worst of it; 10° beat 20° in the default-choice grid)
    mag_heading_sigma_rad: float = math.radians(10.0)
    #: std of one GPS course measurement, rad (sideslip and crab included)
    course_sigma_rad: float = math.radians(1.0)
    #: GPS course is used only above this horizontal speed, m/s
    course_min_speed_m_s: float = 5.0
    #: test from the data whether the course is a heading (the vehicle moves along its
    #: body x axis: :mod:`mponav.estimators.course_check`) and use it only while it is;
    #: False trusts every course above ``course_min_speed_m_s``, which is right only for
    #: a car or an aircraft
    course_check: bool = True
    #: the course and the gyro heading must turn together within this between fixes, rad
    course_check_tol_rad: float = cc.TOL_RAD
    #: GPS velocity noise per axis for the course noise ``σ_v/|v|`` in that test, m/s
    gps_vel_sigma_m_s: float = 0.1
    #: horizontal acceleration (accelerometer and GPS) above which a fix says whether the
    #: vehicle moves along its x axis, m/s²
    course_check_acc_m_s2: float = cc.ACC_M_S2
    #: ... it does when the crab angle between the two accelerations is below this, rad
    course_check_crab_rad: float = cc.CRAB_RAD
    #: fixes of such evidence before the course is used as a heading
    course_check_evidence: int = cc.N_EVIDENCE
    #: fast fixes further apart than this break the test's chain, s
    course_check_gap_s: float = cc.GAP_S
    #: a magnetometer heading within ``course_check_crab_rad`` of the course on
    #: ``course_check_evidence`` consecutive fixes counts as evidence too
    course_check_mag_agree: bool = True
    #: normalised-innovation gates (χ²); above it the measurement is down-weighted by gate/NIS
    gate_acc_chi2: float = 16.3  # 3 dof, 99.9 %
    gate_heading_chi2: float = 50.0  # 1 dof, ~7σ: a heading outlier, not a calibration error
    #: magnetic declination, rad (true = magnetic + declination); NaN = not known
    declination_rad: float = float("nan")
    #: a magnetometer sample whose norm departs from the reference by more than this
    #: fraction, or whose dip departs by more than ``mag_dip_tol_rad``, is skipped
    mag_norm_tol: float = 0.05
    mag_dip_tol_rad: float = math.radians(3.0)
    #: reference field norm (log's unit) and dip (rad); NaN = learned from the first samples
    mag_ref_norm: float = float("nan")
    mag_ref_dip_rad: float = float("nan")
    mag_learn_samples: int = 50
    #: True: the magnetometer corrects heading only (its tilt coupling through the dip is
    #: dropped from H and the tilt rows of its gain are zeroed), as VQF and Fusion do;
    #: False: the exact Jacobian and the full gain
    mag_heading_only: bool = True
    #: vehicle-acceleration compensation of the gravity measurement from GPS velocity:
    #: "body-velocity" (velocity fixed in body axes between fixes: cars, aircraft),
    #: "gps-difference" (finite differences of GPS velocity: multirotors), "off", or
    #: "auto" (default): body-velocity while the course test (``course_check``) finds the
    #: vehicle moving along its body x axis, GPS differences while it finds the vehicle
    #: moving sideways or backwards, and while it has no evidence either way (slow, just
    #: started, no acceleration yet) no horizontal compensation but a gravity σ widened by
    #: the GPS horizontal acceleration: with a heading that may be far off (a magnetometer
    #: disturbed by a car body), the acceleration resolved with it would tilt the estimate
    acc_compensation: str = "auto"
    #: initial std of tilt, yaw (rad) and gyro bias (rad/s)
    P0_tilt_rad: float = math.radians(5.0)
    P0_yaw_rad: float = math.radians(20.0)
    P0_gyro_bias_rad_s: float = math.radians(0.5)
    #: gravity magnitude, m/s²
    gravity_m_s2: float = 9.80665
    use_course: bool = True
    use_mag: bool = True
    #: GPS velocity older than this is not used for acceleration compensation, s
    gps_timeout_s: float = 2.5
    #: zero-angular-rate update while GPS says the vehicle stands still (two consecutive
    #: fixes slower than ``rest_speed_m_s``, or no recent GPS) *and* the IMU looks still
    #: (below the three thresholds after: a hovering multirotor is still in GPS, not in its
    #: gyro): the averaged gyro then measures the bias
    use_zero_rate_update: bool = True
    rest_speed_m_s: float = 0.2
    #: IMU rest: the low-passed gyro (0.5 s) and the gyro's departure from it below this, rad/s
    rest_gyro_rad_s: float = math.radians(2.0)
    #: ... the accelerometer's departure from its low-pass below this, m/s²
    rest_acc_m_s2: float = 0.5
    #: ... for at least this long, s (VQF's rest detection uses the same three numbers)
    rest_min_s: float = 1.5
    #: floor on the zero-rate measurement std (engine vibration, wind), rad/s
    zero_rate_sigma_min_rad_s: float = math.radians(0.01)
    #: the first GPS course after a heading that came from the magnetometer alone replaces
    #: that heading (a jump, not a filtered update) when the course is the better source
    #: (``course_sigma_rad < mag_heading_sigma_rad``): an uncalibrated magnetometer starts
    #: the heading tens of degrees off, and an error that large couples into roll and pitch
    #: through the acceleration compensation as soon as the vehicle accelerates
    course_realign: bool = True
    #: time constant (s) of a low-pass of the specific force in the navigation frame
    #: (``C_nb f_b``, and the same low-pass of its prediction) before the gravity update,
    #: as VQF does: short accelerations that average out (a hand-held sensor shaken, a
    #: vehicle without GPS, a multirotor's braking that 1 Hz GPS resolves poorly) stop
    #: tilting the estimate.  0: the block-averaged accelerometer is used directly
    #: (1 s beat 0 and 2 s in the default-choice grid; BROAD alone prefers 2 s)
    acc_lowpass_s: float = 1.0
    #: let the gravity update correct the heading too: with a compensated horizontal
    #: acceleration the specific force depends on the heading (the heading is observable
    #: in turns and accelerations); False (default) drops that column: the acceleration
    #: is known too poorly (1 Hz GPS), and with it on a calibrated magnetometer's heading
    #: on the simulated car is 0.39° instead of 0.18° (issue 4's 3× target breaks)
    gravity_heading: bool = False
    #: the gyro bias estimate is clipped to ± this per axis, rad/s (VQF's ``biasClip``, 2 °/s):
    #: a heading source that disagrees with the gyro for long (a magnetometer tens of degrees
    #: off in a car) must not be explained as a bias of several degrees per second
    gyro_bias_max_rad_s: float = math.radians(2.0)
    #: gyro measurement range, rad/s: a sample at or beyond it (within 0.1 %) is saturated
    #: on that axis (the true rate is at least that); NaN or 0: found from the data
    #: (samples pinned at an axis's extreme, :func:`mponav.estimators.common.imu_saturation`);
    #: inf: never.  While an axis is saturated the EKF widens its attitude uncertainty about
    #: it by the clip rate × dt per sample (gravity and the magnetometer take over), and the
    #: MPO restarts its start-up schedule when the saturation ends
    gyro_range_rad_s: float = float("nan")
    #: accelerometer measurement range, m/s², the same way (NaN or 0: from the data, inf:
    #: never); a saturated sample is left out of the gravity measurement
    acc_range_m_s2: float = float("nan")

    def __post_init__(self):
        if self.acc_compensation not in ACC_COMP_MODES:
            raise ConfigError(
                f"acc_compensation must be one of {sorted(ACC_COMP_MODES)}, got {self.acc_compensation!r}"
            )
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("gyro_range_rad_s", "acc_range_m_s2"):
                if not (math.isnan(float(v)) or float(v) >= 0):
                    raise ConfigError(f"{f.name} must be >= 0 (NaN or 0: found from the data, "
                                      f"inf: never saturated), got {v!r}")
            elif isinstance(v, float) and f.name not in ("declination_rad", "mag_ref_norm",
                                                         "mag_ref_dip_rad"):
                if not math.isfinite(v) or v < 0:
                    raise ConfigError(f"{f.name} must be finite and >= 0, got {v!r}")
        if self.acc_update_every < 1:
            raise ConfigError(f"acc_update_every must be >= 1, got {self.acc_update_every}")
        # a zero gate would reject (scale away) every measurement, a zero reference norm
        # divide by zero in the kernels, which run without division checks
        for name in ("gate_acc_chi2", "gate_heading_chi2"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not (math.isnan(self.mag_ref_norm) or 0 < self.mag_ref_norm < math.inf):
            raise ConfigError(f"mag_ref_norm must be NaN (learned) or finite and > 0, got {self.mag_ref_norm!r}")
        if not (math.isnan(self.mag_ref_dip_rad) or abs(self.mag_ref_dip_rad) <= math.pi / 2):
            raise ConfigError(f"mag_ref_dip_rad must be NaN (learned) or within ±π/2, got {self.mag_ref_dip_rad!r}")


    def replace(self, **kw) -> AhrsParams:
        unknown = set(kw) - {f.name for f in fields(self)}
        if unknown:
            raise ConfigError(f"unknown parameter(s): {', '.join(sorted(unknown))}")
        return type(self)(**{**asdict(self), **kw})

    def to_array(self) -> np.ndarray:
        p = np.zeros(PARAM_SIZE)
        p[P_ARW] = self.gyro_arw_rad_sqrt_s
        p[P_BIAS_RW] = self.gyro_bias_rw_rad_s_sqrt_s
        p[P_SIG_ACC] = self.acc_sigma_m_s2
        p[P_ACC_ADAPT] = self.acc_norm_adapt
        p[P_ACC_EVERY] = self.acc_update_every
        p[P_SIG_MAG] = self.mag_heading_sigma_rad
        p[P_SIG_COURSE] = self.course_sigma_rad
        p[P_COURSE_MIN_SPEED] = self.course_min_speed_m_s
        p[P_GATE_ACC] = self.gate_acc_chi2
        p[P_GATE_HEADING] = self.gate_heading_chi2
        p[P_DECL] = 0.0 if math.isnan(self.declination_rad) else self.declination_rad
        p[P_MAG_NORM_TOL] = self.mag_norm_tol
        p[P_MAG_DIP_TOL] = self.mag_dip_tol_rad
        p[P_MAG_HEADING_ONLY] = float(self.mag_heading_only)
        p[P_ACC_COMP] = ACC_COMP_MODES[self.acc_compensation]
        p[P_P0_TILT] = self.P0_tilt_rad
        p[P_P0_YAW] = self.P0_yaw_rad
        p[P_P0_BIAS] = self.P0_gyro_bias_rad_s
        p[P_G] = self.gravity_m_s2
        p[P_USE_COURSE] = float(self.use_course)
        p[P_GPS_TIMEOUT] = self.gps_timeout_s
        p[P_MAG_REF_NORM] = self.mag_ref_norm
        p[P_MAG_REF_DIP] = self.mag_ref_dip_rad
        p[P_MAG_LEARN_N] = self.mag_learn_samples
        p[P_USE_MAG] = float(self.use_mag)
        p[P_USE_ZARU] = float(self.use_zero_rate_update)
        p[P_REST_SPEED] = self.rest_speed_m_s
        p[P_ZARU_SIG_MIN] = self.zero_rate_sigma_min_rad_s
        p[P_COURSE_REALIGN] = float(self.course_realign)
        p[P_ACC_LP_TAU] = self.acc_lowpass_s
        p[P_CV_ON] = float(self.course_check)
        p[P_CV_TOL] = self.course_check_tol_rad
        p[P_CV_SIGV] = self.gps_vel_sigma_m_s
        p[P_CV_AMIN] = self.course_check_acc_m_s2
        p[P_CV_BETA] = self.course_check_crab_rad
        p[P_CV_NEVID] = self.course_check_evidence
        p[P_CV_GAP] = self.course_check_gap_s
        p[P_REST_GYR] = self.rest_gyro_rad_s
        p[P_REST_ACC] = self.rest_acc_m_s2
        p[P_REST_MIN_S] = self.rest_min_s
        p[P_CV_MAG] = float(self.course_check_mag_agree)
        p[P_GRAV_YAW] = float(self.gravity_heading)
        p[P_BIAS_MAX] = self.gyro_bias_max_rad_s
        return p


def new_state() -> np.ndarray:
    s = np.zeros(STATE_SIZE)
    s[S_Q] = 1.0
    s[S_T_FIX] = -np.inf
    s[S_T_FIX_PREV] = -np.inf
    s[S_T_MAG] = -np.inf
    s[S_T_COURSE] = -np.inf
    cv_reset(s[S_CV : S_CV + CV_SIZE])
    return s


# ---- shared kernels ----------------------------------------------------------------------
@njit(cache=True)
def core_init(s, p, t, gyr_b, acc_b, mags, gps, sat):
    """Initialise from this sample's accelerometer and the first magnetometer sample
    (``sat``: this sample's saturation, :func:`stream_arrays`)."""
    n_mag = mags.shape[0]
    has_mag = n_mag > 0 and p[P_USE_MAG] > 0.0
    m0 = mags[0] if n_mag > 0 else np.zeros(3)
    q = initial_attitude(acc_b, m0, has_mag, p[P_DECL])
    s[S_Q : S_Q + 4] = q
    s[S_B : S_B + 3] = 0.0
    s[S_T] = t
    s[S_INIT] = 1.0
    s[S_YAW_OK] = YAW_FROM_MAG if has_mag else 0.0
    s[S_ACC_T] = t
    s[S_MAG_NORM] = p[P_MAG_REF_NORM]
    s[S_MAG_DIP] = p[P_MAG_REF_DIP]
    s[S_MAG_NREF] = 0.0 if math.isnan(p[P_MAG_REF_NORM]) else 1e9
    s[S_GYR : S_GYR + 3] = gyr_b
    core_saturation(s, sat)
    C = dcm_from_quat(q)
    for i in range(gps.shape[0]):
        core_gps_fix(s, gps[i, 0], gps[i, 1:4], C)


@njit(cache=True)
def core_propagate_into(s, t, gyr_b, C_nb):
    """:func:`core_propagate` with ``C_nb`` (3, 3) written in place: returns ``dt``."""
    dt = t - s[S_T]
    q = propagate_attitude_t(s[S_Q], s[S_Q + 1], s[S_Q + 2], s[S_Q + 3], s[S_GYR] - s[S_B],
                             s[S_GYR + 1] - s[S_B + 1], s[S_GYR + 2] - s[S_B + 2], dt)
    s[S_Q], s[S_Q + 1], s[S_Q + 2], s[S_Q + 3] = q
    s[S_T] = t
    for i in range(3):
        s[S_GYR + i] = gyr_b[i]
    dcm_from_quat_into(C_nb, q[0], q[1], q[2], q[3])
    return dt


@njit(cache=True)
def core_propagate(s, t, gyr_b):
    """Attitude from the previous sample time to ``t`` with the previous gyro sample.

    Returns ``(dt, C_nb)`` after the step."""
    C = np.empty((3, 3))
    dt = core_propagate_into(s, t, gyr_b, C)
    return dt, C


@njit(cache=True, inline="always")
def state_dcm(s, C_nb):
    """``C_nb ← `` the DCM of the state's attitude."""
    dcm_from_quat_into(C_nb, s[S_Q], s[S_Q + 1], s[S_Q + 2], s[S_Q + 3])


@njit(cache=True)
def core_saturation_into(s, sat, prev):
    """:func:`core_saturation` with ``prev`` (3) written in place: returns ``ended``."""
    p0, p1, p2 = s[S_GYR_SAT], s[S_GYR_SAT + 1], s[S_GYR_SAT + 2]
    s0, s1, s2 = sat[0], sat[1], sat[2]
    prev[0], prev[1], prev[2] = p0, p1, p2
    s[S_GYR_SAT], s[S_GYR_SAT + 1], s[S_GYR_SAT + 2] = s0, s1, s2
    was = p0 > 0.0 or p1 > 0.0 or p2 > 0.0
    now = s0 > 0.0 or s1 > 0.0 or s2 > 0.0
    s[S_N_GYR_SAT] += 1.0 if now else 0.0
    s[S_SAT_RECOVER] = SAT_RECOVER_TILT if was else s[S_SAT_RECOVER]
    return was and not now


@njit(cache=True)
def core_saturation(s, sat):
    """After :func:`core_propagate`: the saturation of the gyro sample just stored (``sat``
    (4,), a row of :func:`stream_arrays`' array).  Returns ``(prev, ended)``: the |rate|
    per saturated axis of the sample that was just propagated over (zeros: none) and True
    when that sample was saturated and this one is not (a saturated run ended at ``S_T``)."""
    prev = np.empty(3)
    ended = core_saturation_into(s, sat, prev)
    return prev, ended


@njit(cache=True)
def sat_tilt_back(s, next_state):
    """A gravity innovation inside its gate: the tilt is back after a saturated gyro."""
    if s[S_SAT_RECOVER] == SAT_RECOVER_TILT:
        s[S_SAT_RECOVER] = next_state


@njit(cache=True)
def saturated(prev):
    a, b, c = prev[0], prev[1], prev[2]
    return a > 0.0 or b > 0.0 or c > 0.0


@njit(cache=True)
def core_gps_fix(s, t_fix, v_n, C_nb):
    """Remember a GPS velocity fix for the acceleration compensation."""
    for i in range(3):
        s[S_VN_PREV + i] = s[S_VN_FIX + i]
        s[S_VN_FIX + i] = v_n[i]
    s[S_T_FIX_PREV] = s[S_T_FIX]
    s[S_T_FIX] = t_fix
    s[S_VB_FIX], s[S_VB_FIX + 1], s[S_VB_FIX + 2] = mat3t_vec(C_nb, v_n[0], v_n[1], v_n[2])
    s[S_N_FIX] += 1.0


@njit(cache=True, inline="always")
def vehicle_acceleration_into(s, mode, timeout, t, C_nb, w0, w1, w2, a_n):
    """:func:`vehicle_acceleration_n` with the parameters ``acc_compensation`` (``mode``,
    as in ``P_ACC_COMP``) and ``gps_timeout_s`` given, at the body rate ``(w0, w1, w2)``,
    into ``a_n`` (3).

    Everything is read and both models' rotations computed first, the choice made on
    scalars, then ``a_n`` written: no array dies inside a branch (numba would keep it
    reference-counted)."""
    along_x = moving_along_x(s)
    t_fix, dtf = s[S_T_FIX], s[S_T_FIX] - s[S_T_FIX_PREV]
    fresh = not t - t_fix > timeout and np.isfinite(s[S_VN_FIX])
    vx, vy, vz = s[S_VB_FIX], s[S_VB_FIX + 1], s[S_VB_FIX + 2]
    d0, d1, d2 = (s[S_VN_FIX] - s[S_VN_PREV], s[S_VN_FIX + 1] - s[S_VN_PREV + 1],
                  s[S_VN_FIX + 2] - s[S_VN_PREV + 2])
    speed_prev = norm3(s[S_VN_PREV], s[S_VN_PREV + 1], s[S_VN_PREV + 2])
    c0, c1, c2 = cross3(w0, w1, w2, vx, vy, vz)
    r0, r1, r2 = mat3_vec(C_nb, c0, c1, c2)  # C_nb (ω × v_b)
    u0, u1, u2 = mat3_vec(C_nb, vx, vy, vz)  # C_nb v_b
    a0, a1, a2 = 0.0, 0.0, 0.0
    if mode == 3.0:  # auto: the body-velocity model holds only for motion along body x
        mode = 1.0 if along_x else 2.0
    have_prev = dtf < timeout
    if mode == 0.0 or not fresh:
        pass
    elif mode == 2.0:
        if have_prev and dtf > 0:
            a0, a1, a2 = d0 / dtf, d1 / dtf, d2 / dtf
    else:
        # body-velocity: v_n(t) = C_nb v_b(fix)  ->  a_n = C_nb (ω × v_b) + (d|v|/dt) v̂_n
        a0, a1, a2 = r0, r1, r2
        speed = norm3(vx, vy, vz)
        if have_prev and dtf > 0 and speed > 0.5:
            a_t = (speed - speed_prev) / dtf
            a0 += a_t * u0 / speed
            a1 += a_t * u1 / speed
            a2 += a_t * u2 / speed
    a_n[0], a_n[1], a_n[2] = a0, a1, a2


@njit(cache=True)
def vehicle_acceleration_n(s, p, t, C_nb, omega_b):
    """Vehicle acceleration in NED from the GPS velocity (0 when there is none or it is stale)."""
    a_n = np.empty(3)
    vehicle_acceleration_into(s, p[P_ACC_COMP], p[P_GPS_TIMEOUT], t, C_nb, omega_b[0],
                              omega_b[1], omega_b[2], a_n)
    return a_n


@njit(cache=True)
def core_acc_ready(s, p, acc_b, acc_sat):
    """Accumulate an accelerometer (and the current gyro) sample; True when a gravity
    update is due.  A saturated sample (``acc_sat`` > 0) is left out: its specific force
    is wrong by an unknown amount."""
    if acc_sat > 0.0:
        s[S_N_ACC_SAT] += 1.0
        return False
    for i in range(3):
        s[S_ACC_SUM + i] += acc_b[i]
        s[S_GYR_SUM + i] += s[S_GYR + i]
    s[S_ACC_N] += 1.0
    return s[S_ACC_N] >= p[P_ACC_EVERY]


@njit(cache=True, error_model="numpy")
def gravity_innovation_into(s, p, t, C_nb, nu, H, f_n, f_b):
    """:func:`gravity_innovation` into ``nu`` (3), ``H`` (3, 6) and ``f_n`` (3), with
    ``f_b`` (3) work: returns ``(σ², dt)``."""
    # the parameters first, before any branch or loop, and every other array used to the
    # end: numba then keeps no reference counts (see ``ekf_run_kernel``)
    comp, timeout, sig_v, g = p[P_ACC_COMP], p[P_GPS_TIMEOUT], p[P_CV_SIGV], p[P_G]
    tau, tilt_only = p[P_ACC_LP_TAU], p[P_GRAV_YAW] == 0.0
    sig_acc, adapt = p[P_SIG_ACC], p[P_ACC_ADAPT]
    undecided = cv_decided(s[S_CV : S_CV + CV_SIZE]) == 0.0
    n = s[S_ACC_N]
    for i in range(3):
        f_b[i] = s[S_ACC_SUM + i] / n
        s[S_ACC_SUM + i] = 0.0
    s[S_ACC_N] = 0.0
    dt = t - s[S_ACC_T]
    vehicle_acceleration_into(s, comp, timeout, t, C_nb, s[S_GYR] - s[S_B],
                              s[S_GYR + 1] - s[S_B + 1], s[S_GYR + 2] - s[S_B + 2], f_n)
    sig_extra = 0.0
    if comp == 3.0 and undecided:
        # auto, and the data have not shown yet whether the vehicle moves along its x
        # axis: the heading may be far off (a magnetometer disturbed by a car body), and
        # the GPS acceleration resolved with a wrong heading tilts the estimate.  Leave
        # the horizontal acceleration out and widen the gravity σ by its size instead.
        # (less what the GPS velocity noise alone puts into a difference of two fixes:
        # a slow vehicle's noise is not an acceleration to be afraid of)
        dtf = s[S_T_FIX] - s[S_T_FIX_PREV]
        noise2 = 4.0 * sig_v**2 / dtf**2 if dtf > 0.0 else 0.0
        sig_extra = math.sqrt(max(f_n[0] ** 2 + f_n[1] ** 2 - noise2, 0.0))
        f_n[0] = 0.0
        f_n[1] = 0.0
    f_n[2] -= g
    if tau > 0.0:
        # low-pass both sides in NED; apply_correction keeps the measured side consistent
        # with every attitude correction (it is rotated with the estimate)
        fm_n = mat3_vec(C_nb, f_b[0], f_b[1], f_b[2])
        if s[S_LP_INIT] == 0.0 or s[S_SAT_RECOVER] == SAT_RECOVER_TILT:
            s[S_FLP], s[S_FLP + 1], s[S_FLP + 2] = fm_n
            s[S_PLP], s[S_PLP + 1], s[S_PLP + 2] = f_n[0], f_n[1], f_n[2]
            s[S_LP_INIT] = 1.0
        else:
            a = 1.0 - math.exp(-max(dt, 0.0) / tau)
            s[S_FLP] += a * (fm_n[0] - s[S_FLP])
            s[S_FLP + 1] += a * (fm_n[1] - s[S_FLP + 1])
            s[S_FLP + 2] += a * (fm_n[2] - s[S_FLP + 2])
            for i in range(3):
                s[S_PLP + i] += a * (f_n[i] - s[S_PLP + i])
        f_b[0], f_b[1], f_b[2] = mat3t_vec(C_nb, s[S_FLP], s[S_FLP + 1], s[S_FLP + 2])
        for i in range(3):
            f_n[i] = s[S_PLP + i]
    gravity_measurement_into(C_nb, f_n, tilt_only, nu, H)  # h into nu
    for i in range(3):
        nu[i] = f_b[i] - nu[i]
    mismatch = norm3(f_b[0], f_b[1], f_b[2]) - norm3(f_n[0], f_n[1], f_n[2])
    sig = sig_acc + adapt * abs(mismatch) + sig_extra
    s[S_ACC_T] = t
    return sig * sig, dt


@njit(cache=True)
def gravity_innovation(s, p, t, C_nb):
    """Averaged accelerometer minus its prediction: ``(ν (3), H (3×6), σ² per axis, dt, f_n)``."""
    nu, H, f_n, f_b = np.empty(3), np.empty((3, 6)), np.empty(3), np.empty(3)
    r, dt = gravity_innovation_into(s, p, t, C_nb, nu, H, f_n, f_b)
    return nu, H, r, dt, f_n


@njit(cache=True, error_model="numpy")
def mag_innovation_into(s, p, t, C_nb, mag_b, H):
    """:func:`mag_innovation` with ``H`` (1, 6) written in place: returns
    ``(ok, ν, σ², dt)``."""
    # the parameters first, before any branch (numba then keeps no reference counts)
    learn_n, norm_tol, dip_tol = p[P_MAG_LEARN_N], p[P_MAG_NORM_TOL], p[P_MAG_DIP_TOL]
    cv_on, beta, sig = p[P_CV_ON], p[P_CV_BETA], p[P_SIG_MAG]
    nu, mx, my, mz = mag_heading_innovation_into(C_nb, mag_b, p[P_DECL],
                                                 p[P_MAG_HEADING_ONLY] > 0.0, H)
    norm = norm3(mx, my, mz)
    dip = math.atan2(mz, math.sqrt(mx**2 + my**2))
    t_last = s[S_T_MAG]
    dt = t - t_last
    ok = True  # (one exit, and s used after every branch: no reference counting)
    if s[S_MAG_NREF] < learn_n:
        k = s[S_MAG_NREF]
        s[S_MAG_NORM] = norm if k == 0 else (s[S_MAG_NORM] * k + norm) / (k + 1)
        s[S_MAG_DIP] = dip if k == 0 else (s[S_MAG_DIP] * k + dip) / (k + 1)
        s[S_MAG_NREF] = k + 1
    elif (
        abs(norm / s[S_MAG_NORM] - 1.0) > norm_tol
        or abs(dip - s[S_MAG_DIP]) > dip_tol
    ):
        s[S_N_MAG_DISTURBED] += 1.0
        ok = False
    if ok and mag_off_course_at(s, cv_on, beta, nu):
        s[S_N_MAG_COURSE] += 1.0
        ok = False
    s[S_T_MAG] = t if ok else t_last
    return ok, nu, sig * sig if ok else 0.0, dt


@njit(cache=True)
def mag_innovation(s, p, t, C_nb, mag_b):
    """Magnetic heading innovation, or ``ok = False`` when the field looks disturbed.

    Returns ``(ok, ν, H (1×6), σ², dt)``.  The reference norm and dip are learned from the
    first ``mag_learn_samples`` samples when they were not given (an undisturbed start is
    then assumed, and the estimator says so in its notes)."""
    H = np.empty((1, 6))
    ok, nu, r, dt = mag_innovation_into(s, p, t, C_nb, mag_b, H)
    return ok, nu, H, r, dt


@njit(cache=True)
def mag_off_course(s, p, nu):
    """True when a magnetometer heading (innovation ``nu``) must not correct a heading
    that the GPS course holds.  A car body can turn the field tens of degrees without
    changing its norm or dip (comma2k19: 60°); the soft gate still let such a heading pull
    a course-backed estimate 5° off.  Once the course test backs the course as a heading
    and the magnetometer is further than the test's crab tolerance from it, the
    magnetometer is refused, and stays refused (through stops and turns without a course)
    until its heading comes back within that tolerance."""
    return mag_off_course_at(s, p[P_CV_ON], p[P_CV_BETA], nu)


@njit(cache=True, inline="always")
def mag_off_course_at(s, cv_on, beta, nu):
    """:func:`mag_off_course` with the parameters ``P_CV_ON`` and ``P_CV_BETA`` given."""
    if cv_on == 0.0:
        return False
    far = abs(nu) > beta
    if not far:
        s[S_MAG_OFF] = 0.0
        return False
    if s[S_YAW_OK] == YAW_FROM_COURSE and s[S_CV + CV_VALID] > 0.0:
        s[S_MAG_OFF] = 1.0
    return s[S_MAG_OFF] > 0.0


@njit(cache=True)
def imu_rest_update(s, p, gyr_b, acc_b, dt):
    """Per IMU sample: how long the IMU has looked still (low-passed gyro small, gyro and
    accelerometer close to their low-passes)."""
    # the inputs read first, before any branch (numba then keeps no reference count on them)
    g = (gyr_b[0], gyr_b[1], gyr_b[2])
    f = (acc_b[0], acc_b[1], acc_b[2])
    th, th_acc = p[P_REST_GYR] ** 2, p[P_REST_ACC] ** 2
    if s[S_RLP_INIT] == 0.0 or not (dt > 0.0) or not math.isfinite(dt):
        s[S_RLP_G], s[S_RLP_G + 1], s[S_RLP_G + 2] = g
        s[S_RLP_A], s[S_RLP_A + 1], s[S_RLP_A + 2] = f
        s[S_RLP_INIT] = 1.0
        s[S_REST_S] = 0.0
        return
    a = 1.0 - math.exp(-dt / 0.5)
    still = True
    g2, dg2, da2 = 0.0, 0.0, 0.0
    for i in range(3):
        s[S_RLP_G + i] += a * (g[i] - s[S_RLP_G + i])
        s[S_RLP_A + i] += a * (f[i] - s[S_RLP_A + i])
        g2 += s[S_RLP_G + i] ** 2
        dg2 += (g[i] - s[S_RLP_G + i]) ** 2
        da2 += (f[i] - s[S_RLP_A + i]) ** 2
    if g2 > th or dg2 > th or da2 > th_acc:
        still = False
    s[S_REST_S] = s[S_REST_S] + dt if still else 0.0


@njit(cache=True)
def at_rest(s, p, t):
    """The vehicle stands still: the IMU has looked still for ``rest_min_s``, and a recent
    GPS, if there is one, shows two consecutive fixes below the rest speed."""
    # everything read first, then decided (numba reference-counts an array whose last
    # use is inside a branch)
    still = p[P_USE_ZARU] != 0.0 and not s[S_REST_S] < p[P_REST_MIN_S]
    t_fix, t_prev = s[S_T_FIX], s[S_T_FIX_PREV]
    v, w = s[S_VN_FIX : S_VN_FIX + 3], s[S_VN_PREV : S_VN_PREV + 3]
    v2, w2 = v[0] ** 2 + v[1] ** 2 + v[2] ** 2, w[0] ** 2 + w[1] ** 2 + w[2] ** 2
    lim = p[P_REST_SPEED] ** 2
    if not still:
        return False
    if t - t_fix > 1.5 or t_fix - t_prev > 1.5:
        return True  # no recent GPS: the IMU alone
    return v2 < lim and w2 < lim


@njit(cache=True)
def zero_rate_innovation_into(s, p, dt_block, n_block, nu, H):
    """:func:`zero_rate_innovation` into ``nu`` (3) and ``H`` (3, 6): returns ``σ²``."""
    for i in range(3):
        nu[i] = s[S_GYR_SUM + i] / n_block - s[S_B + i]
        for j in range(6):
            H[i, j] = 1.0 if j == 3 + i else 0.0
    sig = max(p[P_ARW] / math.sqrt(max(dt_block, 1e-9)), p[P_ZARU_SIG_MIN])
    return sig * sig


@njit(cache=True)
def zero_rate_innovation(s, p, dt_block, n_block):
    """Zero-angular-rate update: block-mean gyro minus the bias, ``H = [0, I]``.

    Call after :func:`gravity_innovation` has closed the block (it keeps the gyro sum)."""
    nu, H = np.empty(3), np.empty((3, 6))
    r = zero_rate_innovation_into(s, p, dt_block, n_block, nu, H)
    return nu, H, r


@njit(cache=True)
def end_block(s):
    for i in range(3):
        s[S_GYR_SUM + i] = 0.0


@njit(cache=True)
def course_ok(s, p, speed):
    """After :func:`core_gps_fix`: may this fix's course be used as a heading?  Fast
    enough, and (``course_check``) the vehicle found moving along its body x axis."""
    if p[P_USE_COURSE] == 0.0:
        return False
    if p[P_CV_ON] == 0.0:
        return speed >= p[P_COURSE_MIN_SPEED]
    err = math.nan
    if s[S_YAW_OK] == YAW_FROM_MAG and p[P_CV_MAG] > 0.0:
        course = math.atan2(s[S_VN_FIX + 1], s[S_VN_FIX])
        # course_innovation(dcm_from_quat(q), course)[0], without the two arrays
        err = wrap(course - x_axis_heading_t(s[S_Q], s[S_Q + 1], s[S_Q + 2], s[S_Q + 3]))
    return cv_fix(s[S_CV : S_CV + CV_SIZE], s[S_T_FIX], s[S_VN_FIX : S_VN_FIX + 3],
                  s[S_T_FIX_PREV], s[S_VN_PREV : S_VN_PREV + 3], p[P_COURSE_MIN_SPEED],
                  p[P_CV_TOL], p[P_CV_SIGV], p[P_CV_AMIN], p[P_CV_BETA], p[P_CV_NEVID],
                  p[P_CV_GAP], err)


@njit(cache=True)
def course_accumulate(s, p, C_nb, acc_b, dt):
    """Per IMU sample, for the course test: the vertical rotation and the specific force."""
    omega = s[S_GYR : S_GYR + 3] - s[S_B : S_B + 3]
    cv_accumulate(s[S_CV : S_CV + CV_SIZE], C_nb, acc_b, omega, dt)
    imu_rest_update(s, p, s[S_GYR : S_GYR + 3], acc_b, dt)


@njit(cache=True)
def course_gate(s, p, nis, open_after):
    """The heading gate for this course fix, whose normalised innovation squared is ``nis``:
    ``gate_heading_chi2``, or infinite once ``open_after`` (> 0) consecutive fixes were
    outside it, until one is inside again (used by the MPO, ``MpoParams.gate_open_after``)."""
    gate = p[P_GATE_HEADING]
    if nis > gate:
        s[S_COURSE_RUN] += 1.0
    else:
        s[S_COURSE_RUN] = 0.0
        return gate
    if open_after > 0.0 and s[S_COURSE_RUN] >= open_after:
        s[S_N_COURSE_OPEN] += 1.0
        return np.inf
    return gate


@njit(cache=True, inline="always")
def moving_along_x(s):
    return s[S_CV + CV_VALID] > 0.0


@njit(cache=True)
def course_meas_into(s, p, t, C_nb, course, H):
    """:func:`course_meas` with ``H`` (1, 6) written in place: returns ``(ν, σ², dt)``."""
    nu = course_innovation_into(C_nb, course, H)
    dt = t - s[S_T_COURSE]
    s[S_T_COURSE] = t
    return nu, p[P_SIG_COURSE] ** 2, dt


@njit(cache=True)
def course_meas(s, p, t, C_nb, course):
    H = np.empty((1, 6))
    nu, r, dt = course_meas_into(s, p, t, C_nb, course, H)
    return nu, H, r, dt


@njit(cache=True)
def yaw_reset(s, nu, source=YAW_FROM_MAG):
    """First heading source after a start without one (or the first course after a
    magnetometer-only heading, see :func:`course_realign`): jump the yaw instead of
    filtering.  Returns the body-axis unit vector of the vertical when the gyro bias
    about it was dropped (a course replacing a magnetometer heading), else zeros."""
    C_old = dcm_from_quat(s[S_Q : S_Q + 4])
    d_b = np.zeros(3)
    if s[S_YAW_OK] == YAW_FROM_MAG and source == YAW_FROM_COURSE:
        # the bias about the vertical was learned from the heading that is now found wrong
        # (the filter explained the disagreement of that heading with the gyro and the
        # accelerations as a drift): forget it
        d_b = C_old[2, :].copy()
        s[S_B : S_B + 3] -= (s[S_B : S_B + 3] @ d_b) * d_b
    s[S_Q : S_Q + 4] = rotate_yaw(s[S_Q : S_Q + 4].copy(), nu)
    s[S_YAW_OK] = source
    rotate_lowpass(s, C_old, dcm_from_quat(s[S_Q : S_Q + 4]))
    return d_b


@njit(cache=True)
def first_course(s, p):
    """True for the first course filtered into (not replacing, :func:`course_realign`) a
    heading that came from the magnetometer alone, with the course test on; the heading
    source becomes the course.  The EKF then widens its yaw variance (``ekf._first_course``)."""
    if s[S_YAW_OK] != YAW_FROM_MAG or p[P_CV_ON] == 0.0:
        return False
    s[S_YAW_OK] = YAW_FROM_COURSE
    return True


@njit(cache=True, inline="always")
def rotate_lowpass(s, C_old, C_new):
    """Keep the NED low-pass of the measured specific force on the corrected attitude:
    it was accumulated as ``C_old f_b``, so it becomes ``C_new C_oldᵀ`` times itself."""
    # computed either way and stored unconditionally, the choice made on scalars: numba
    # reference-counts an array whose last use sits inside a branch
    f = (s[S_FLP], s[S_FLP + 1], s[S_FLP + 2])
    x, y, z = mat3t_vec(C_old, f[0], f[1], f[2])
    g = mat3_vec(C_new, x, y, z)
    if s[S_LP_INIT] > 0.0:
        f = g
    s[S_FLP], s[S_FLP + 1], s[S_FLP + 2] = f


@njit(cache=True)
def course_realign(s, p, nu):
    """True when this GPS course (innovation ``nu``, :func:`course_meas`) should set the
    heading outright: no heading yet, or the heading came from the magnetometer only and
    the course is the better source."""
    if s[S_YAW_OK] == 0.0:
        return True
    if not (p[P_COURSE_REALIGN] > 0.0 and s[S_YAW_OK] == YAW_FROM_MAG
            and p[P_SIG_COURSE] < p[P_SIG_MAG]):
        return False
    if p[P_CV_ON] == 0.0:
        return True
    # with the course test on, a magnetometer heading that agrees with the course (within
    # the test's crab tolerance) is filtered, not replaced: a crab of a few degrees
    # (wind, sideslip) must not become the heading outright
    return abs(nu) > p[P_CV_BETA]


@njit(cache=True, error_model="numpy")
def apply_correction_into(s, p, dx, C_nb, C_old):
    """:func:`apply_correction` with the new ``C_nb`` (3, 3) written in place (``C_old``
    (3, 3) work)."""
    state_dcm(s, C_old)
    q = inject_attitude_t(s[S_Q], s[S_Q + 1], s[S_Q + 2], s[S_Q + 3], dx[0], dx[1], dx[2])
    s[S_Q], s[S_Q + 1], s[S_Q + 2], s[S_Q + 3] = q
    bmax = p[P_BIAS_MAX]
    for i in range(3):
        s[S_B + i] = min(max(s[S_B + i] + dx[3 + i], -bmax), bmax)
    dcm_from_quat_into(C_nb, q[0], q[1], q[2], q[3])
    rotate_lowpass(s, C_old, C_nb)


@njit(cache=True)
def apply_correction(s, p, dx):
    """Inject an error-state correction into the nominal state (the bias clipped to
    ``gyro_bias_max_rad_s``); returns the new ``C_nb``."""
    C, C_old = np.empty((3, 3)), np.empty((3, 3))
    apply_correction_into(s, p, dx, C, C_old)
    return C


def stream_arrays(log, sat=None):
    """Flat arrays for the batch kernels, and per-IMU-sample index ranges of the other
    streams (a measurement at time t is used at the first IMU sample at or after t).

    The last array (N, 4) is the per-sample saturation
    (:func:`mponav.estimators.common.saturation_array`): ``sat``, else the one
    :func:`mponav.estimators.common.prepare_run` attached to the log it returns
    (``log.imu_saturation``), else none (zeros)."""
    t = log.imu.t
    if sat is None:
        sat = getattr(log, "imu_saturation", None)
    sat = np.zeros((len(t), 4)) if sat is None else np.ascontiguousarray(sat, dtype=float)
    if sat.shape != (len(t), 4):
        raise ValueError(f"saturation array of shape {sat.shape} for {len(t)} IMU samples")
    gyr = np.ascontiguousarray(log.imu.gyr_b)
    acc = np.ascontiguousarray(log.imu.acc_b)
    if log.mag is not None and len(log.mag):
        mag = np.ascontiguousarray(log.mag.mag_b)
        mag_hi = np.searchsorted(log.mag.t, t, side="right")
    else:
        mag = np.zeros((0, 3))
        mag_hi = np.zeros(len(t), dtype=np.int64)
    g = log.gps
    if g is not None and len(g):
        # the AHRS uses the GPS velocity only: a fix without one carries nothing for it
        g = g.subset(np.isfinite(g.v_n).all(axis=1))
    if g is not None and len(g):
        speed = np.hypot(g.v_n[:, 0], g.v_n[:, 1])
        course = np.arctan2(g.v_n[:, 1], g.v_n[:, 0])
        gps = np.ascontiguousarray(np.column_stack([g.t, g.v_n, course, speed]))
        gps_hi = np.searchsorted(g.t, t, side="right")
    else:
        gps = np.zeros((0, 6))
        gps_hi = np.zeros(len(t), dtype=np.int64)
    return t, gyr, acc, mag, mag_hi.astype(np.int64), gps, gps_hi.astype(np.int64), sat


def counters(s) -> dict:
    return {**{k: int(s[i]) for k, i in COUNTERS.items()}, **cv_counts(s[S_CV : S_CV + CV_SIZE])}


def course_note(s, p, log) -> str | None:
    """The note saying for how long the GPS course was used as a heading, and why not."""
    if p[P_USE_COURSE] == 0.0 or log.gps is None or not len(log.gps) or p[P_CV_ON] == 0.0:
        return None
    c = counters(s)
    note = cv_note(c, log.duration)
    if c["mag_rejected_course"]:
        note += (f"; the magnetometer was refused on {c['mag_rejected_course']} samples: its "
                 f"heading was more than {math.degrees(p[P_CV_BETA]):.0f}° off the course "
                 "the test backed (a vehicle body turning the field)")
    return note
