"""The one default parameter set (issue 10) and the kernels it switched on.

* the shipped defaults are the set ``benchmarks/choose_default.py`` chose (so the
  figures in docs/studies.md §0 describe what users run);
* the "auto" acceleration compensation leaves the horizontal GPS acceleration out while
  the course test has no evidence either way, widening the gravity σ by it (less the GPS
  velocity noise), in closed form;
* the gyro bias clip, and the vertical bias dropped when a course replaces a
  magnetometer heading;
* a harmonic (heading-only) calibration widens the magnetic disturbance checks.
"""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from mponav.estimators import ahrs_core as core
from mponav.estimators.ahrs_core import AhrsParams
from mponav.estimators.course_check import CV_AGAINST_NOW, CV_VALID

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def _choose_default():
    import sys

    sys.path.insert(0, str(BENCH))
    spec = importlib.util.spec_from_file_location("choose_default", BENCH / "choose_default.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_shipped_defaults_are_the_chosen_candidate():
    cd = _choose_default()
    cands = cd.candidates()
    assert len(cands) == 72 and len({tuple(sorted(c.items())) for c in cands.values()}) == 72
    chosen = cands["lp1/tight/m10/rw0.1/tilt"]
    d = AhrsParams()
    for k, v in chosen.items():
        assert getattr(d, k) == (pytest.approx(v, rel=1e-12) if isinstance(v, float) else v), k


def _state_with_fixes(v_prev, v_now, dt=1.0, decided=0.0):
    """An initialised AHRS state, level, heading north, with two GPS fixes ``dt`` apart."""
    s = core.new_state()
    s[core.S_Q] = 1.0
    s[core.S_INIT] = 1.0
    s[core.S_T_FIX_PREV], s[core.S_T_FIX] = 9.0 - dt, 9.0
    s[core.S_VN_PREV : core.S_VN_PREV + 3] = v_prev
    s[core.S_VN_FIX : core.S_VN_FIX + 3] = v_now
    s[core.S_ACC_SUM : core.S_ACC_SUM + 3] = [0.0, 0.0, -9.80665]
    s[core.S_ACC_N] = 1.0
    s[core.S_ACC_T] = 9.0
    if decided > 0:
        s[core.S_CV + CV_VALID] = 1.0
    elif decided < 0:
        s[core.S_CV + CV_AGAINST_NOW] = 1.0
    return s


@pytest.mark.parametrize("decided", [0.0, -1.0])
def test_auto_compensation_before_the_course_test_decides(decided):
    """Undecided: no horizontal compensation, σ = σ_acc + √(|a_h|² − 4σ_v²/Δt²).  Sideways
    (decided −1): the GPS-difference acceleration, σ unchanged."""
    p = AhrsParams(acc_lowpass_s=0.0).to_array()
    a = np.array([1.5, -2.0, 0.0])  # m/s² over 1 s
    s = _state_with_fixes(np.array([5.0, 0.0, 0.0]), np.array([5.0, 0.0, 0.0]) + a,
                          decided=decided)
    _, _, r, _, f_n = core.gravity_innovation(s, p, 9.5, np.eye(3))
    sig_v = AhrsParams().gps_vel_sigma_m_s
    if decided == 0.0:
        np.testing.assert_allclose(f_n, [0.0, 0.0, -9.80665])
        extra = math.sqrt(2.5**2 - 4 * sig_v**2)
        assert math.sqrt(r) == pytest.approx(AhrsParams().acc_sigma_m_s2 + extra, rel=1e-12)
    else:
        np.testing.assert_allclose(f_n, [1.5, -2.0, -9.80665])
        assert math.sqrt(r) == pytest.approx(AhrsParams().acc_sigma_m_s2, rel=1e-12)


def test_gps_noise_alone_does_not_widen_the_gravity_sigma():
    p = AhrsParams(acc_lowpass_s=0.0).to_array()
    s = _state_with_fixes(np.array([0.5, 0.0, 0.0]), np.array([0.6, 0.1, 0.0]))  # 0.14 < 0.2
    _, _, r, _, _ = core.gravity_innovation(s, p, 9.5, np.eye(3))
    assert math.sqrt(r) == pytest.approx(AhrsParams().acc_sigma_m_s2, rel=1e-12)


def test_gyro_bias_is_clipped():
    p = AhrsParams(gyro_bias_max_rad_s=math.radians(1.0)).to_array()
    s = core.new_state()
    s[core.S_Q] = 1.0
    core.apply_correction(s, p, np.array([0.0, 0.0, 0.0, 0.1, -0.1, 0.001]))
    np.testing.assert_allclose(s[core.S_B : core.S_B + 3], [math.radians(1.0), -math.radians(1.0), 0.001])


def test_course_replacing_a_magnetometer_heading_drops_the_vertical_bias():
    s = core.new_state()
    s[core.S_Q : core.S_Q + 4] = [math.cos(0.1), math.sin(0.1), 0.0, 0.0]  # rolled 11.5°
    s[core.S_B : core.S_B + 3] = [0.01, 0.02, 0.03]
    s[core.S_YAW_OK] = core.YAW_FROM_MAG
    C = core.dcm_from_quat(s[core.S_Q : core.S_Q + 4])
    d_b = core.yaw_reset(s, 0.8, core.YAW_FROM_COURSE)
    np.testing.assert_allclose(d_b, C[2, :])
    b = s[core.S_B : core.S_B + 3]
    assert abs(b @ d_b) < 1e-15  # no bias about the vertical left
    np.testing.assert_allclose(b - np.array([0.01, 0.02, 0.03]), -(np.array([0.01, 0.02, 0.03]) @ d_b) * d_b)
    # a first heading (no magnetometer before) keeps the bias
    s2 = core.new_state()
    s2[core.S_Q] = 1.0
    s2[core.S_B : core.S_B + 3] = [0.01, 0.02, 0.03]
    assert not core.yaw_reset(s2, 0.8, core.YAW_FROM_COURSE).any()
    np.testing.assert_array_equal(s2[core.S_B : core.S_B + 3], [0.01, 0.02, 0.03])


def test_harmonic_calibration_widens_the_disturbance_checks():
    from mponav.calibration import HarmonicCalibration
    from mponav.estimators.common import HEADING_CAL_MAG_TOL, heading_cal_tolerances

    cal = HarmonicCalibration(0.0, 0.0, 0.0, 0.0, 0.0)
    p, note = heading_cal_tolerances(AhrsParams(), cal)
    assert (p.mag_norm_tol, p.mag_dip_tol_rad) == HEADING_CAL_MAG_TOL and "widened" in note
    user = AhrsParams(mag_norm_tol=0.1)
    assert heading_cal_tolerances(user, cal) == (user, "")
    assert heading_cal_tolerances(AhrsParams(), "online-harmonic")[0].mag_norm_tol == 0.25
    assert heading_cal_tolerances(AhrsParams(), object())[1] == ""


def test_first_course_after_a_magnetometer_heading_resets_the_yaw_variance():
    """EKF: the magnetometer's many samples collapse the yaw variance although their
    errors do not average out; the first course filtered in meets a yaw variance of at
    least ``mag_heading_sigma_rad²`` with no cross terms (the bias learned against the
    magnetometer is not corrected by it), once."""
    from mponav.estimators.ekf import _first_course

    p = AhrsParams().to_array()
    s = core.new_state()
    s[core.S_YAW_OK] = core.YAW_FROM_MAG
    rng = np.random.default_rng(0)
    A = rng.standard_normal((6, 6)) * 1e-3
    P = A @ A.T + 1e-8 * np.eye(6)
    P0 = P.copy()
    _first_course(s, P, p)
    assert P[2, 2] == pytest.approx(AhrsParams().mag_heading_sigma_rad ** 2)
    assert not np.delete(P[2], 2).any() and not np.delete(P[:, 2], 2).any()
    keep = [0, 1, 3, 4, 5]
    np.testing.assert_array_equal(P[np.ix_(keep, keep)], P0[np.ix_(keep, keep)])
    assert s[core.S_YAW_OK] == core.YAW_FROM_COURSE
    P1 = P.copy()
    _first_course(s, P, p)  # only the first course
    np.testing.assert_array_equal(P, P1)
    # without the course test (every course a heading) nothing changes
    s2 = core.new_state()
    s2[core.S_YAW_OK] = core.YAW_FROM_MAG
    P2 = P0.copy()
    _first_course(s2, P2, AhrsParams(course_check=False).to_array())
    np.testing.assert_array_equal(P2, P0)
