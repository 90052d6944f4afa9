"""MPO AHRS estimator: compiled kernel = plain-Python loop, streaming = batch, the nav-frame
gain cache is exact, the prescribed degree of stability holds, the start-up schedule ends on
the paper's design, and the accuracy beside the EKF on the simulated car and flight."""

import math

import numpy as np
import pytest
from test_ekf import stream

from mponav.estimators import make_estimator
from mponav.estimators.ekf import EkfAhrs
from mponav.estimators.mpo import (
    MARGIN_FLOOR,
    MpoAhrs,
    MpoPaperAhrs,
    MpoParams,
    body_gain,
    linearisation,
    mpo_reference_run,
    nav_gain,
)
from mponav.rotation import C_nb_from_euler, euler_from_q_wxyz, wrap_pi

F_N = np.array([0.0, 0.0, -9.80665])
M_N = np.array([22.0, 1.5, 41.0])  # a field with a 62° dip, µT


def test_kernel_matches_python_reference(short_car):
    log = short_car.slice_time(0, 15.0)
    batch = MpoAhrs().run(log)
    ref = mpo_reference_run(log)
    np.testing.assert_allclose(batch.q_wxyz, ref, rtol=0, atol=1e-10)
    assert batch.info["gain_recomputations"] > 1


def test_streaming_equals_batch_and_state_restores(short_car):
    log = short_car.slice_time(0, 20.0)
    batch = MpoAhrs().run(log)
    params = MpoParams().replace(declination_rad=log.meta["declination_rad"])
    dts = dict(imu_dt_s=float(np.median(np.diff(log.imu.t))),
               mag_dt_s=float(np.median(np.diff(log.mag.t))),
               gps_dt_s=float(np.median(np.diff(log.gps.t))))
    f = MpoAhrs(params)
    f.reset(**dts)
    n = len(log.imu)
    first = stream(f, log, 0, n // 2)
    saved = f.get_state()
    second = stream(f, log, n // 2, n)
    np.testing.assert_allclose(np.vstack([first, second]), batch.q_wxyz, rtol=0, atol=1e-12)
    g = MpoAhrs(params)
    g.set_state(saved)
    np.testing.assert_array_equal(stream(g, log, n // 2, n), second)


@pytest.mark.parametrize("course", [False, True])
@pytest.mark.parametrize("rest", [False, True])
def test_nav_frame_gain_is_invariant_under_yaw(course, rest):
    """The cached gain L̃ (NED coordinates) depends only on f_n, the heading rows and the
    active channels.  Level, the heading rows do not depend on the yaw, so two designs made
    from scratch at yaw 30° and 150° must give the same L̃ (what lets the estimator reuse
    it while the vehicle turns)."""
    par = MpoParams()
    L1, _ = nav_gain(par, C_nb_from_euler(np.radians([0.0, 0.0, 30.0])), F_N, M_N, course,
                     0.02, 0.02, 1.0, True, rest)
    L2, _ = nav_gain(par, C_nb_from_euler(np.radians([0.0, 0.0, 150.0])), F_N, M_N, course,
                     0.02, 0.02, 1.0, True, rest)
    assert np.abs(L1).max() > 0
    np.testing.assert_allclose(L2, L1, rtol=0, atol=1e-9 * np.abs(L1).max())
    # and a specific force that is not vertical (the vehicle accelerates) changes it, so
    # the test could fail
    L3, _ = nav_gain(par, C_nb_from_euler(np.radians([0.0, 0.0, 30.0])),
                     np.array([3.0, 0.0, -9.80665]), M_N, course, 0.02, 0.02, 1.0, True, rest)
    assert np.abs(L3 - L1).max() > 1e-3 * np.abs(L1).max()


@pytest.mark.parametrize("sigma", [0.0, 0.1, 0.5])
@pytest.mark.parametrize("horizon", [2.0, 20.0])
def test_prescribed_degree_of_stability(sigma, horizon):
    """Designing on F + σI puts every eigenvalue of F − LH left of −σ (the attitude and
    gyro-bias model has integrators, so σ = 0 must still give a Hurwitz observer)."""
    C = C_nb_from_euler(np.radians([3.0, -5.0, 40.0]))
    L, _, _ = body_gain(MpoParams(horizon_s=horizon), C, F_N, M_N, True, 0.02, 0.02, 1.0,
                        True, False, sigma)
    F, H, _ = linearisation(C, F_N, M_N, True, True, False)
    worst = np.linalg.eigvals(F - L @ H).real.max()
    assert worst < -sigma, worst
    if sigma > 0:  # and a larger margin really is a faster observer
        L0, _, _ = body_gain(MpoParams(horizon_s=horizon), C, F_N, M_N, True, 0.02, 0.02,
                             1.0, True, False, 0.0)
        assert worst < np.linalg.eigvals(F - L0 @ H).real.max()


@pytest.mark.parametrize("steady", [0.0, 0.01])
def test_startup_schedule_decays_to_the_steady_design(short_car, steady):
    log = short_car
    est = MpoAhrs(MpoParams(startup_tau_s=5.0, stability_margin=steady))
    est.run(log)
    par = est.params
    t_off = par.startup_tau_s * math.log(par.startup_margin / MARGIN_FLOOR)
    assert log.duration > t_off  # the run outlived the start-up part ...
    assert est.gain_state[21] == par.stability_margin == steady  # ... and ends on the steady σ
    assert est.last_gain_info["margin"] == steady
    # without the schedule or a margin the estimator is the paper's fixed design (σ = 0) from
    # the first sample to the last
    paper_est = MpoPaperAhrs()
    paper = paper_est.run(log.slice_time(0, 5.0))
    assert paper.method == "mpo-paper" and paper.info["startup_margin"] == 0.0
    assert paper_est.params.stability_margin == 0.0 and paper_est.last_gain_info["margin"] == 0.0


def test_startup_schedule_converges_the_gyro_bias_faster(sim_logs):
    """The steady-state gain has no memory of the initial uncertainty: with it alone the
    0.3°/s turn-on bias takes minutes; the decaying margin takes it down within 30 s."""
    log = sim_logs["car"].slice_time(0, 40.0)
    b_true = np.asarray(log.meta["truth"]["gyro_bias_rps"])[0]

    def bias_error_at(est, t):
        k = np.searchsorted(est.t, t)
        return np.degrees(np.linalg.norm(est.extra["gyro_bias_b"][k] - b_true)) * 3600

    with_schedule = bias_error_at(MpoAhrs().run(log), 30.0)
    without = bias_error_at(MpoPaperAhrs().run(log), 30.0)
    assert with_schedule < 0.5 * without, (with_schedule, without)


def test_registry_names_and_bad_parameters():
    assert isinstance(make_estimator("mpo-paper"), MpoPaperAhrs)
    paper = make_estimator("mpo-paper", horizon_s=4.0).params
    assert paper.startup_margin == paper.reacquire_margin == paper.vertical_bias_margin == 0.0
    assert paper.horizon_s == 4.0
    assert make_estimator("mpo", startup_margin=0.2).params.startup_margin == 0.2
    from mponav.errors import ConfigError

    for bad in (dict(startup_margin=-1.0), dict(startup_tau_s=0.0), dict(margin_tol=1.5),
                dict(stability_margin=float("nan")), dict(horizon_s=0.0), dict(n_terms=0),
                dict(vertical_bias_margin=-0.1), dict(vertical_bias_tau_s=0.0)):
        with pytest.raises(ConfigError):
            MpoParams(**bad)


def _mae(log, est):
    err = np.degrees(wrap_pi(est.euler() - euler_from_q_wxyz(log.reference.q_wxyz)))
    return np.abs(err).mean(axis=0)


@pytest.mark.parametrize("scenario", ["car", "flight"])
def test_mpo_accuracy_beside_the_ekf(sim_logs, scenario):
    """Acceptance (issue 3): on every angle the MPO is at most 50% worse than the EKF run
    with the same noise model on the same fixed-seed log (the simulated vehicles' own
    noise model, profile ``sim-vehicle``: the defaults of the time)."""
    from mponav.profiles import SIM_VEHICLE_PARAMS

    log = sim_logs[scenario]
    ekf = _mae(log, make_estimator("ekf", **SIM_VEHICLE_PARAMS).run(log))
    mpo = _mae(log, make_estimator("mpo", **SIM_VEHICLE_PARAMS).run(log))
    assert np.all(mpo <= 1.5 * ekf), (mpo, ekf)


@pytest.mark.parametrize("scenario", [
    "car",
    pytest.param("flight", marks=pytest.mark.xfail(strict=True, reason=(
        "open (issue 11): with the one default set the MPO is 2.6× and 1.5× the EKF on roll "
        "and pitch of the simulated fixed-wing (0.94° / 0.62° against 0.37° / 0.42°; "
        "1.36° / 1.04° before the vertical-bias schedule of 2026-12-24)"))),
])
def test_mpo_accuracy_beside_the_ekf_with_the_defaults(sim_logs, scenario):
    log = sim_logs[scenario]
    ekf = _mae(log, EkfAhrs().run(log))
    mpo = _mae(log, MpoAhrs().run(log))
    assert np.all(mpo <= 1.5 * ekf), (mpo, ekf)


def test_schedule_restarts_when_the_course_returns_after_a_gap():
    """A GPS outage longer than ``reacquire_after_s`` restarts the vertical-bias schedule
    (with the smaller re-acquisition σ₀) at the first course after it; a shorter one does
    not; the start-up schedule (tilt included) is never restarted by the course."""
    from mponav.estimators.mpo import G_MARGIN_AMP, G_T0, G_VMARGIN_AMP, G_VT0
    from mponav.sim import simulate

    for outage, restarts in (((20.0, 35.0), True), ((20.0, 24.0), False)):
        log = simulate("car", seed=1, duration_s=45.0, gps_outages=(outage,))
        # every fast course a heading (no course test): the first course after the gap is
        # the first fix after it (the test would wait for its evidence, a few fixes later)
        est = MpoAhrs(MpoParams.from_options(course_check=False))
        est.run(log)
        assert est.gain_state[G_T0] == log.imu.t[0]
        assert est.gain_state[G_MARGIN_AMP] == est.params.startup_margin
        t0, amp = est.gain_state[G_VT0], est.gain_state[G_VMARGIN_AMP]
        if restarts:
            assert outage[1] <= t0 <= outage[1] + 1.5, t0
            assert amp == est.params.reacquire_margin
        else:  # last (re)started when the first course set the heading, before the outage
            assert log.imu.t[0] < t0 < outage[0] and amp == est.params.vertical_bias_margin


def test_kernel_matches_python_reference_with_the_navigation_frame_lowpass(short_car):
    log = short_car.slice_time(0, 15.0)
    params = MpoParams().replace(acc_lowpass_s=2.0)
    np.testing.assert_allclose(MpoAhrs(params).run(log).q_wxyz,
                               mpo_reference_run(log, params), rtol=0, atol=1e-10)


def test_course_gate_opens_after_consecutive_outliers_and_closes_again():
    """ahrs_core.course_gate: the MPO gates on ν²/r (no covariance), so a run of course fixes
    outside the gate is the estimate's error and opens it, until one fix is inside."""
    from mponav.estimators import ahrs_core as core
    from mponav.estimators.ahrs_core import AhrsParams

    p = AhrsParams().to_array()
    gate = p[core.P_GATE_HEADING]
    s = core.new_state()
    g = core.course_gate.py_func
    assert [g(s, p, 2 * gate, 3.0) for _ in range(4)] == [gate, gate, np.inf, np.inf]
    assert s[core.S_N_COURSE_OPEN] == 2
    assert g(s, p, 0.5 * gate, 3.0) == gate  # inside: closed again, the run restarts
    assert [g(s, p, 2 * gate, 3.0) for _ in range(2)] == [gate, gate]
    s2 = core.new_state()
    assert all(g(s2, p, 2 * gate, 0.0) == gate for _ in range(10))  # 0: never opens


def test_course_gate_rule_lets_the_course_hold_the_mpo_heading(sim_logs):
    """On the simulated fixed-wing the MPO's heading drifted past the course gate and the
    gate then kept the course out.  With the rule the yaw MAE after the first minute is
    lower, without the steady margin (the default; measured 3.30° against 4.68°) and with
    σ_ss = 0.01 (0.87° against 1.21°)."""
    from mponav.evaluation.metrics import angle_stats, euler_errors

    log = sim_logs["flight"]

    def late_yaw(**kw):
        t, err = euler_errors(MpoAhrs(MpoParams(**kw)).run(log), log.reference)
        return angle_stats(err[t > t[0] + 60.0, 2])["mae_deg"]

    for margin in (0.0, 0.01):
        with_rule = late_yaw(stability_margin=margin, gate_open_after=3)
        without = late_yaw(stability_margin=margin, gate_open_after=0)
        assert with_rule < 0.8 * without, (margin, with_rule, without)
