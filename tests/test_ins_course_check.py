"""The GPS course test in the INS filters (ins-ekf, ins-mpo): the course is used as a
heading only while :mod:`mponav.estimators.course_check` finds the vehicle moving along its
body x axis (``course_check``, default True), on the vehicles that do (car, flight) and
not on those that do not (multirotor flying sideways/backwards, reversing rover)."""

import copy
import functools
import math

import numpy as np
import pytest

from mponav.estimators import ins_core as core
from mponav.estimators import make_estimator
from mponav.estimators.course_check import CV_SIZE
from mponav.evaluation.metrics import attitude_metrics
from mponav.evaluation.nav_metrics import nav_metrics
from mponav.sim import simulate

FILTERS = ("ins-ekf", "ins-mpo")


@functools.cache
def _log(scenario, nomag=False):
    log = simulate(scenario, seed=0)
    if nomag:
        log = copy.copy(log)
        log.mag = None
    return log


@functools.cache
def _run(scenario, name, nomag=False, **kw):
    return make_estimator(name, **kw).run(_log(scenario, nomag))


def _mae(est, log, skip_s=0.0):
    m = attitude_metrics(est, log.reference, skip_s=skip_s)
    return np.array([m[a]["mae_deg"] for a in ("roll", "pitch", "yaw")])


def test_params_mirror_the_ahrs_and_default_on():
    from mponav.estimators.ahrs_core import AhrsParams

    ins, ahrs = core.InsParams(), AhrsParams()
    assert ins.course_check is True and ins.course_aid is True
    for name in ("course_check_tol_rad", "gps_vel_sigma_m_s", "course_check_acc_m_s2",
                 "course_check_crab_rad", "course_check_evidence", "course_check_gap_s",
                 "course_check_mag_agree", "course_min_speed_m_s"):
        assert getattr(ins, name) == getattr(ahrs, name), name
    p = ins.to_array()
    assert p[core.P_CV_ON] == 1.0 and p[core.P_CV_BETA] == ins.course_check_crab_rad
    assert core.InsParams(course_check=False).to_array()[core.P_CV_ON] == 0.0
    s = core.new_state()
    assert s.shape == (core.STATE_SIZE,) and core.STATE_SIZE >= core.S_CV + CV_SIZE


def _state_with_heading(yaw_deg=0.0):
    from mponav.models.ahrs import quat_from_euler

    s = core.new_state()
    s[core.S_INIT] = 1.0
    s[core.S_YAW_OK] = 1.0
    s[core.S_NAV] = math.radians(45.0)
    s[core.S_NAV + 6 : core.S_NAV + 10] = quat_from_euler(0.0, 0.0, math.radians(yaw_deg))
    return s


def test_course_uses_wait_for_the_test():
    """Course measurement and the yaw reset without a heading happen only while the test
    says "heading"; without the test (course_check=False) at every fast fix."""
    p_on = core.InsParams().to_array()
    p_off = core.InsParams(course_check=False).to_array()
    row = np.array([10.0, 0.8, 0.1, 100.0, 10.0, 0.0, 0.0])  # a fast fix heading north
    for p, usable in ((p_on, False), (p_off, True)):
        s = _state_with_heading(40.0)
        s[core.S_N_COURSE_REJ_RUN] = 3.0
        core.course_test.py_func(s, p, row)  # the first fast fix: no evidence yet
        assert core.course_usable.py_func(s, p) == usable
        ok, nu, _, _ = core.course_measurement.py_func(s, p, row[0], row[4:7])
        assert ok == usable
        if usable:
            assert nu == pytest.approx(math.radians(-40.0))
        # the run of consecutive gated courses is broken by a fix the test rejects
        assert s[core.S_N_COURSE_REJ_RUN] == (3.0 if usable else 0.0)
        s[core.S_YAW_OK] = 0.0  # no heading yet: the one-time reset to the course
        assert core.course_yaw_reset.py_func(s, p, row[4:7]) == usable
    # once valid it is usable
    s = _state_with_heading()
    s[core.S_CV_NOW] = 1.0
    assert core.course_usable.py_func(s, p_on)


def test_magnetometer_heading_near_the_course_is_filtered_not_replaced():
    p_on = core.InsParams().to_array()
    p_off = core.InsParams(course_check=False).to_array()
    tol = core.InsParams().course_check_crab_rad
    for nu, p, replaced in ((0.5 * tol, p_on, False), (1.5 * tol, p_on, True),
                            (0.5 * tol, p_off, True)):
        s = _state_with_heading()
        assert core.course_realign.py_func(s, p, 10.0, nu) == replaced
        assert s[core.S_N_YAW_RESET] == (1.0 if replaced else 0.0)


@pytest.mark.slow
@pytest.mark.parametrize("name", FILTERS)
@pytest.mark.parametrize("scenario", ["multirotor", "rover"])
def test_no_worse_than_without_the_course(scenario, name):
    """On vehicles that do not move along x (sideways/backwards legs, reversing), the
    default filter is at least as good as the same filter without the course: roll and
    pitch within 5 % + 0.02°, yaw within 5 % + 0.05°."""
    log = _log(scenario)
    on, off = _mae(_run(scenario, name), log), _mae(_run(scenario, name, course_aid=False), log)
    assert (on[:2] <= 1.05 * off[:2] + 0.02).all(), (on, off)
    assert on[2] <= 1.05 * off[2] + 0.05, (on, off)
    c = _run(scenario, name).info["counts"]
    assert c["course_heading_s"] < 0.5 * log.duration


@pytest.mark.slow
@pytest.mark.parametrize("name", FILTERS)
def test_blind_course_is_wrong_on_the_multirotor(name):
    """The other side (the tests above can fail): trusting every fast course takes a wrong
    heading on the multirotor; the test takes the course apart (evidence against) and
    keeps the yaw within a few degrees."""
    log = _log("multirotor")
    on, blind = _run("multirotor", name), _run("multirotor", name, course_check=False)
    assert _mae(blind, log)[2] > 10.0 * max(_mae(on, log)[2], 1.0)
    assert on.info["counts"]["course_check_not_along_x"] > 0
    assert on.info["counts"]["course_check_breaks"] > 0


@pytest.mark.slow
@pytest.mark.parametrize("name", FILTERS)
def test_multirotor_without_magnetometer_waits_for_the_test(name):
    """Without a magnetometer the yaw is reset to the course only once the test finds a
    forward leg: the heading is then right (the blind reset at the first fast fix was
    tens of degrees off and reset again and again)."""
    log = _log("multirotor", nomag=True)
    on, blind = _run("multirotor", name, True), _run("multirotor", name, True, course_check=False)
    assert on.info["counts"]["yaw_resets_from_course"] == 1
    yaw_on, yaw_blind = _mae(on, log, 60.0)[2], _mae(blind, log, 60.0)[2]
    assert yaw_on < 3.0 and yaw_blind > 10.0 * yaw_on, (yaw_on, yaw_blind)


@pytest.mark.slow
@pytest.mark.parametrize("name", FILTERS)
@pytest.mark.parametrize("scenario", ["car", "flight"])
def test_course_still_used_on_car_and_aircraft(scenario, name):
    """Vehicles that move along x keep the course for most of the run, with the accuracy
    of the existing INS tests (position below the GPS noise) and a better heading than
    without the course."""
    log = _log(scenario)
    est = _run(scenario, name)
    c = est.info["counts"]
    assert c["course_heading_s"] > 0.5 * log.duration, c
    assert c["course_updates"] > 200
    assert any(n.startswith("GPS course used as heading for ") for n in est.info["notes"])
    nav = nav_metrics(est, log.reference)
    assert nav["horizontal_m"]["rmse"] < log.meta["gps_model"]["horizontal_sigma_m"]
    assert nav["vertical_m"]["rmse"] < log.meta["gps_model"]["vertical_sigma_m"]
    assert nav["velocity_m_s"]["rmse"] < 0.3
    yaw_on, yaw_off = _mae(est, log)[2], _mae(_run(scenario, name, course_aid=False), log)[2]
    assert yaw_on < 0.8 * yaw_off, (yaw_on, yaw_off)


@pytest.mark.parametrize("name", FILTERS)
def test_counts_and_note(name):
    log = simulate("car", seed=3, duration_s=60.0)
    est = make_estimator(name).run(log)
    c = est.info["counts"]
    for k in ("course_heading_s", "course_check_breaks", "course_check_along_x",
              "course_check_not_along_x", "course_check_turn_mismatch"):
        assert k in c
    note = [n for n in est.info["notes"] if n.startswith("GPS course used as heading for ")]
    assert len(note) == 1 and f"of {log.duration:.0f} s" in note[0]
    blind = make_estimator(name, course_check=False).run(log)
    assert not any("GPS course used as heading" in n for n in blind.info["notes"])
    assert blind.info["counts"]["course_heading_s"] == 0
    # the course not used as a heading at all (course_aid off, a magnetometer heading):
    # the test does not run, nothing to report
    off = make_estimator(name, course_aid=False).run(log)
    assert off.info["counts"]["course_heading_s"] == 0 and off.info["counts"]["course_updates"] == 0
    assert not any("GPS course used as heading" in n for n in off.info["notes"])
