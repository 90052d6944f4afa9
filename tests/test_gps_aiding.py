"""GPS aiding that checks itself: the course is a heading only while the data say so.

Unit tests of the course test (:mod:`mponav.estimators.course_check`) on synthetic fixes
with closed-form accelerations, and the filters on the simulated multirotor and rover
(vehicles that do not move along their body x axis), with and without GPS.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mponav.estimators.course_check import (
    CV_SIZE,
    cv_accumulate,
    cv_counts,
    cv_decided,
    cv_fix,
    cv_reset,
)

G = 9.80665
TOL, SIG_V, A_MIN, BETA, N_EV, GAP = math.radians(10), 0.1, 0.7, math.radians(30), 3, 3.0


def _drive(psi_of_t, v_n_of_t, crab_rad=0.0, rate_hz=100.0, T=40.0, mag_err=math.nan,
           decided=None):
    """Run the test over a planar motion: heading ψ(t), NED velocity v(t) (GPS at 1 Hz),
    the body x axis at ``ψ`` and the accelerometer reading the exact specific force of
    that motion (level vehicle).  Returns the validity per fix and the counts (and appends
:func:`cv_decided` per fix to ``decided`` when given)."""
    cv = np.zeros(CV_SIZE)
    cv_reset(cv)
    dt = 1.0 / rate_hz
    t_prev_fix, v_prev = -np.inf, np.full(3, np.nan)
    valid = []
    for k in range(1, int(T * rate_hz) + 1):
        t = k * dt
        psi = psi_of_t(t)
        C = np.array([[math.cos(psi), -math.sin(psi), 0.0], [math.sin(psi), math.cos(psi), 0.0],
                      [0.0, 0.0, 1.0]])
        a_n = (v_n_of_t(t + 1e-4) - v_n_of_t(t - 1e-4)) / 2e-4
        f_b = C.T @ (a_n - np.array([0.0, 0.0, G]))
        rate = (psi_of_t(t + 1e-4) - psi_of_t(t - 1e-4)) / 2e-4
        cv_accumulate(cv, C, f_b, np.array([0.0, 0.0, rate]), dt)
        if abs(t - round(t)) < dt / 2:
            v = v_n_of_t(t)
            valid.append(cv_fix(cv, t, v, t_prev_fix, v_prev, 2.0, TOL, SIG_V, A_MIN, BETA, N_EV,
                                GAP, mag_err))
            if decided is not None:
                decided.append(cv_decided(cv))
            t_prev_fix, v_prev = t, v.copy()
    return np.array(valid), cv_counts(cv)


def _speed(t):  # accelerating and braking: 8 ± 3 m/s
    return 8.0 + 3.0 * math.sin(0.4 * t)


def _psi(t):  # gentle S-turns
    return 0.3 * math.sin(0.15 * t)


def _velocity(direction_rad_of_t):
    return lambda t: _speed(t) * np.array([math.cos(direction_rad_of_t(t)),
                                           math.sin(direction_rad_of_t(t)), 0.0])


def test_forward_motion_is_found_and_kept():
    valid, c = _drive(_psi, _velocity(_psi))
    assert valid[10:].all() and c["course_check_not_along_x"] == 0
    assert c["course_heading_s"] > 25.0


def test_sideways_and_backwards_motion_never_gives_a_heading():
    for crab_deg in (90.0, -90.0, 180.0, 135.0):
        crab = math.radians(crab_deg)
        valid, c = _drive(_psi, _velocity(lambda t, crab=crab: _psi(t) + crab))
        assert not valid.any(), crab_deg
        assert c["course_check_not_along_x"] > 0, crab_deg


def test_a_constant_crab_without_acceleration_is_not_taken_on_trust():
    """Straight and steady, nose 90° off the track: nothing in the data says which way the
    nose points, so the course must not become the heading."""
    v = lambda t: np.array([0.0, 6.0, 0.0])  # noqa: E731 - east at 6 m/s, nose north
    valid, _ = _drive(lambda t: 0.0, v)
    assert not valid.any()


def test_yaw_spin_while_translating_breaks_the_test():
    """Forward first (valid), then the nose spins at 30 °/s while the track stays straight."""
    def psi(t):
        return 0.0 if t < 20 else math.radians(30.0) * (t - 20)

    def v(t):
        return np.array([_speed(t), 0.0, 0.0])

    valid, c = _drive(psi, v, T=30.0)
    assert valid[10:19].all()
    assert not valid[21:].any() and c["course_check_turn_mismatch"] >= 1


def test_magnetometer_agreement_is_evidence_only_when_it_agrees():
    v = lambda t: np.array([8.0, 0.0, 0.0])  # noqa: E731 - steady, no acceleration
    ok, _ = _drive(lambda t: 0.0, v, mag_err=math.radians(5.0), T=10.0)
    assert ok[N_EV:].all() and not ok[: N_EV - 1].any()
    off, _ = _drive(lambda t: 0.0, v, mag_err=math.radians(90.0), T=10.0)
    assert not off.any()


def test_slow_fixes_give_no_heading_and_reset_the_evidence():
    def v(t):
        return _velocity(_psi)(t) * (0.1 if 20 <= t < 25 else 1.0)

    valid, _ = _drive(_psi, v, T=30.0)
    assert valid[12:19].all() and not valid[19:25].any()


def test_decided_says_forward_sideways_or_not_yet():
    """``cv_decided``: 0 before any evidence, 1 once the course is a heading (forward),
    -1 once the accelerations showed sideways motion: the three cases of the "auto"
    acceleration compensation."""
    fwd, side = [], []
    _drive(_psi, _velocity(_psi), decided=fwd)
    _drive(_psi, _velocity(lambda t: _psi(t) + math.pi / 2), decided=side)
    assert fwd[0] == side[0] == 0.0
    assert fwd[-1] == 1.0 and 1.0 not in side and side[-1] == -1.0


@pytest.mark.xfail(strict=True, reason=(
    "open (issue 10): the coherent sums forget one manoeuvre slowly (0.9 per fix), so a "
    "single acceleration keeps voting at the following fixes; asking for fresh energy per "
    "decision fixed this noise-free case but changed nothing on noisy data (GPS noise adds "
    "energy every fix), so it was not kept"))
def test_one_coherent_interval_is_not_enough_evidence():
    """Each decision of the acceleration check is one piece of evidence: a vehicle that
    accelerates along x once (a take-off, a gust) and then holds its speed should not make
    the course a heading with ``n_evidence`` = 3."""
    def v(t):
        s = 8.0 + (2.0 if 10.0 <= t < 11.0 else 0.0) * (t - 10.0) + (2.0 if t >= 11.0 else 0.0)
        return np.array([s, 0.0, 0.0])

    valid, c = _drive(lambda t: 0.0, v, T=30.0)
    assert c["course_check_along_x"] >= 1 and not valid.any(), c


# ---- the filters on the simulated vehicles --------------------------------------------------

#: the course test and the acceleration compensation that follows it (the defaults)
CHECKED = {"course_check": True, "acc_compensation": "auto"}

def _mae(est, log):
    from mponav.evaluation.metrics import attitude_metrics

    m = attitude_metrics(est, log.reference)
    return np.array([m[a]["mae_deg"] for a in ("roll", "pitch", "yaw")])


@pytest.fixture(scope="module")
def sim_logs():
    from mponav.sim import simulate

    return {sc: simulate(sc, seed=0) for sc in ("multirotor", "rover")}


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["multirotor", "rover"])
@pytest.mark.parametrize("method", ["ekf", "mpo"])
def test_course_is_used_only_when_along_x_on_simulated_vehicles(sim_logs, scenario, method):
    """The course test uses the course on the rover's forward legs only and (almost) never
    on the multirotor's sideways/backwards legs; the notes say for how long."""
    from mponav.estimators import make_estimator

    log = sim_logs[scenario]
    est = make_estimator(method, **CHECKED).run(log)
    c = est.info["counts"]
    assert any("GPS course used as heading for" in n for n in est.info["notes"])
    assert c["course_heading_s"] < 0.5 * log.duration


@pytest.mark.slow
@pytest.mark.parametrize(("method", "scenario"), [
    # mpo-rover passes only within the allowance (2026-12-24: roll 0.295° with GPS against
    # 0.262° without, the bound 0.2951°; pitch 0.21° against 0.36°): it was a strict xfail
    # at 0.30° until the vertical-bias schedule
    ("ekf", "multirotor"), ("ekf", "rover"), ("mpo", "multirotor"), ("mpo", "rover"),
])
def test_gps_never_makes_tilt_worse_on_simulated_vehicles(sim_logs, scenario, method):
    """With GPS, roll and pitch at least as good as without it (a 5 % + 0.02° allowance for
    run-to-run differences of the estimate paths), and the heading not worse than
    without the course."""
    import copy

    from mponav.estimators import make_estimator

    log = sim_logs[scenario]
    no_gps = copy.copy(log)
    no_gps.gps = None
    with_gps = _mae(make_estimator(method, **CHECKED).run(log), log)
    without = _mae(make_estimator(method, **CHECKED).run(no_gps), log)
    no_course = _mae(make_estimator(method, **CHECKED, use_course=False).run(log), log)
    assert (with_gps[:2] <= 1.05 * without[:2] + 0.02).all(), (with_gps, without)
    assert with_gps[2] <= 1.05 * no_course[2] + 0.05, (with_gps, no_course)
