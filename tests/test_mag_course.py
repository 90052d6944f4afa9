"""A magnetometer far off a course that the course test backs is refused (ahrs_core.mag_off_course).

A car body can turn the measured field by tens of degrees without changing its norm or dip
(the comma2k19 car: about 60°), so the disturbance checks pass it.  Before this rule the
soft gate let such a heading pull a course-backed estimate several degrees off (comma2k19:
5°; the simulated car below: 13° for the EKF, 75° for the MPO).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mponav.estimators import ahrs_core as core
from mponav.estimators import make_estimator
from mponav.estimators.ahrs_core import AhrsParams
from mponav.estimators.course_check import CV_VALID
from mponav.evaluation.metrics import angle_stats, euler_errors
from mponav.log import MagStream
from mponav.sim import simulate

BETA = AhrsParams().course_check_crab_rad


def _state(yaw_source, course_valid):
    s = core.new_state()
    s[core.S_YAW_OK] = yaw_source
    s[core.S_CV + CV_VALID] = 1.0 if course_valid else 0.0
    return s


def test_refused_only_against_a_backed_course_and_until_it_agrees_again():
    p = AhrsParams().to_array()
    off = core.mag_off_course.py_func
    far, near = 2.0 * BETA, 0.5 * BETA
    # the heading came from the magnetometer: a far magnetometer is not refused (nothing backs
    # the other side)
    assert not off(_state(core.YAW_FROM_MAG, True), p, far)
    # a course heading the test does not back (yet): not refused
    assert not off(_state(core.YAW_FROM_COURSE, False), p, far)
    # backed course, magnetometer far off: refused, and stays refused without the course
    s = _state(core.YAW_FROM_COURSE, True)
    assert off(s, p, far)
    s[core.S_CV + CV_VALID] = 0.0
    assert off(s, p, -far)
    # back within the tolerance: used again, and the memory is gone
    assert not off(s, p, near)
    assert not off(s, p, far)
    # with the course test off the rule is off
    p_off = AhrsParams(course_check=False).to_array()
    assert not off(_state(core.YAW_FROM_COURSE, True), p_off, far)


@pytest.fixture(scope="module")
def car_turned_mag():
    """The simulated car with its magnetometer turned 60° about the body z axis: the norm and
    the dip are unchanged, the magnetic heading is 60° off."""
    log = simulate("car", seed=0)
    a = math.radians(60.0)
    R_z = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
    log.mag = MagStream(log.mag.t, log.mag.mag_b @ R_z.T, log.mag.unit)
    return log


@pytest.mark.parametrize("method", ["ekf", "mpo"])
def test_a_turned_magnetometer_does_not_pull_a_course_heading(car_turned_mag, method):
    log = car_turned_mag
    est = make_estimator(method).run(log)
    t, err = euler_errors(est, log.reference)
    late = t > t[0] + 0.5 * (t[-1] - t[0])
    yaw = angle_stats(err[late, 2])["mae_deg"]
    roll = angle_stats(err[:, 0])["mae_deg"]
    # measured: ekf 0.09° / mpo 0.42° (before the rule: 13.3° / 75°; roll 1.0° / 3.7°)
    assert yaw < 1.0, f"{method}: yaw MAE over the second half {yaw:.2f}°"
    assert roll < 0.5, f"{method}: roll MAE {roll:.2f}°"
    assert est.info["counts"]["mag_rejected_course"] > 0
    assert any("magnetometer was refused" in n for n in est.info["notes"])


@pytest.mark.parametrize("scenario", ["car", "multirotor"])
def test_an_honest_magnetometer_is_never_refused(scenario):
    log = simulate(scenario, seed=0)
    for method in ("ekf", "mpo"):
        est = make_estimator(method).run(log)
        assert est.info["counts"]["mag_rejected_course"] == 0, (scenario, method)
