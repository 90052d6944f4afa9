"""The MPO design is covariant under a rotation about the NED vertical, and the estimator's
yaw-aligned gain schedule uses that exactly.

For ``Rz(β)``: ``L̃(Rz C, Rz f_n, Rz m_n) = blkdiag(Rz, Rz) · L̃ · Mᵀ`` with ``M`` = ``Rz`` on
the gravity columns 0:3 and the zero-rate columns 5:8, 1 on the heading (3) and course (4)
columns (``mponav.estimators.mpo.rotated_nav_gain``).  Between two designs the estimator
applies the stored design rotated by ``Δβ``; that must be the fresh design at the rotated
key, and the kernels (batch, streaming, plain-Python reference) must agree on it.
"""

import itertools
import math
import warnings

import numpy as np
import pytest
from test_ekf import stream

import mponav.estimators.mpo as mpo
from mponav.estimators import ahrs_core as core
from mponav.estimators.mpo import (
    MpoAhrs,
    MpoPaperAhrs,
    MpoParams,
    mpo_needs_gain,
    mpo_reference_run,
    nav_gain,
    rotated_nav_gain,
)
from mponav.models import ahrs as model
from mponav.rotation import C_nb_from_euler, q_wxyz_from_C_nb

DTS = (0.01, 0.02, 1.0)  # nominal accelerometer-update, magnetometer and GPS intervals, s
OPTIONS = {
    "defaults": {},
    "mag_heading_only=False": {"mag_heading_only": False},
    "gravity_heading=True": {"gravity_heading": True},
    "both": {"mag_heading_only": False, "gravity_heading": True},
}


def Rz(b):
    c, s = math.cos(b), math.sin(b)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _columns(course, rest):
    return [0, 1, 2, 3] + ([4] if course else []) + ([5, 6, 7] if rest else [])


def _rel_error(got, want, cols):
    """Largest error of a used column relative to that column's largest entry."""
    return max(np.abs(got[:, c] - want[:, c]).max() / np.abs(want[:, c]).max() for c in cols)


def _random_case(rng):
    C = C_nb_from_euler(np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6),
                                  rng.uniform(-np.pi, np.pi)]))
    f_n = np.array([*rng.normal(0.0, 2.0, 2), -9.81 + rng.normal(0.0, 1.0)])
    m_n = Rz(rng.uniform(-0.3, 0.3)) @ np.array([20.0, 1.0, 45.0])
    return C, f_n, m_n


@pytest.mark.parametrize("name", list(OPTIONS))
def test_nav_gain_is_covariant_under_a_yaw_rotation(name):
    """Every channel set with a heading source (magnetometer or course), with and without
    the course and zero-rate channels, σ = 0 and 0.1, with and without the vertical-bias
    margin (its projector is unchanged by the rotation): to 1e-9 (measured ≤ 2e-11)."""
    params = MpoParams().replace(**OPTIONS[name]) if OPTIONS[name] else MpoParams()
    rng = np.random.default_rng(7)
    worst = 0.0
    for trial in range(3):
        C, f_n, m_n = _random_case(rng)
        for course, rest, has_mag in itertools.product([False, True], repeat=3):
            if not (course or has_mag):
                continue  # no heading source: see the next test
            margin = 0.1 if trial % 2 else 0.0
            v_margin = (0.0, 0.2, 0.05)[trial]  # (0.2 > σ = 0.1: it acts)
            b = rng.uniform(-np.pi, np.pi)
            R = Rz(b)
            mn0 = m_n if has_mag else None
            mn1 = R @ m_n if has_mag else None
            L0, _ = nav_gain(params, C, f_n, mn0, course, *DTS, has_mag, rest, margin, v_margin)
            L1, _ = nav_gain(params, R @ C, R @ f_n, mn1, course, *DTS, has_mag, rest, margin,
                             v_margin)
            want = rotated_nav_gain(L0, math.cos(b), math.sin(b))
            worst = max(worst, _rel_error(L1, want, _columns(course, rest)))
    assert worst < 1e-9, worst


def test_without_a_heading_source_the_design_is_only_reproducible_to_1e_3():
    """No magnetometer and no course: the heading channel is a pseudo one (r = 1e6, its
    column never applied) and the yaw is nearly undetectable; the Riccati solution has a
    condition number ~5e12 and the design changes by up to ~1e-3 (relative) for a rotation
    of 1e-12 rad already.  The rotated design is as close as that: the covariance holds to
    the precision the design can be computed at."""
    params = MpoParams()
    rng = np.random.default_rng(3)
    rot, tiny = 0.0, 0.0
    for trial in range(4):
        C, f_n, _ = _random_case(rng)
        margin = 0.1 if trial % 2 else 0.0
        L0, _ = nav_gain(params, C, f_n, None, False, *DTS, False, False, margin)
        for b, which in ((rng.uniform(-np.pi, np.pi), "rot"), (1e-12, "tiny")):
            R = Rz(b)
            L1, _ = nav_gain(params, R @ C, R @ f_n, None, False, *DTS, False, False, margin)
            e = _rel_error(L1, rotated_nav_gain(L0, math.cos(b), math.sin(b)), [0, 1, 2, 3])
            if which == "rot":
                rot = max(rot, e)
            else:
                tiny = max(tiny, e)
    assert rot < 2e-2 and tiny < 2e-2, (rot, tiny)


# ---- the estimator's yaw-aligned schedule -------------------------------------------------


def _estimator_at(params, C, f_n, *, course=False, m_n=None, rest=False):
    """An initialised MPO whose gain schedule sees attitude C, f_n, (course), m_n; a design
    made there."""
    est = MpoAhrs(params)
    est.reset(imu_dt_s=DTS[0], mag_dt_s=DTS[1], gps_dt_s=DTS[2])
    _set_now(est, C, f_n, course=course, m_n=m_n, rest=rest)
    est.gain_state[mpo.G_MARGIN_AMP] = 0.0  # σ = σ_ss = 0: no schedule
    est.state[core.S_INIT] = 1.0
    assert mpo_needs_gain(est.state, est.gain_state, est._mp)
    est._update_gain(params)
    assert not mpo_needs_gain(est.state, est.gain_state, est._mp)
    return est


def _set_now(est, C, f_n, *, course=False, m_n=None, rest=False):
    s, gs = est.state, est.gain_state
    s[core.S_Q : core.S_Q + 4] = q_wxyz_from_C_nb(C)
    gs[mpo.G_FN_NOW : mpo.G_FN_NOW + 3] = f_n
    gs[mpo.G_COURSE_NOW] = 1.0 if course else 0.0
    gs[mpo.G_HC_NOW : mpo.G_HC_NOW + 2] = model.course_innovation(C, 0.0)[1][0, 0:2]
    gs[mpo.G_MN_NOW : mpo.G_MN_NOW + 3] = 0.0 if m_n is None else m_n
    gs[mpo.G_REST_NOW] = 1.0 if rest else 0.0


CASES = {
    # reference direction used: horizontal f_n (a turn)
    "turn": (MpoParams(), np.radians([25.0, 4.0, 40.0]), np.array([3.0, -4.0, -9.0]), True,
             mpo.REF_FN),
    # a small horizontal f_n, pitched, with the course: the course row
    "climb": (MpoParams(), np.radians([1.0, 12.0, -70.0]), np.array([0.2, 0.1, -9.8]), True,
              mpo.REF_COURSE),
    # no course, the field row (mag_heading_only off) defines the direction
    "field": (MpoParams().replace(mag_heading_only=False), np.radians([2.0, -3.0, 120.0]),
              np.array([0.1, -0.2, -9.8]), False, mpo.REF_FIELD),
}


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("rest", [False, True])
def test_rotated_design_is_the_fresh_design_at_the_rotated_key(case, rest):
    params, euler, f_n, course, kind = CASES[case]
    C = C_nb_from_euler(euler)
    m_n = np.array([21.0, 1.5, 42.0])
    est = _estimator_at(params, C, f_n, course=course, m_n=m_n, rest=rest)
    gs = est.gain_state
    assert gs[mpo.G_REF_USED] == kind
    for b in (0.7, -2.4, math.pi):
        R = Rz(b)
        # the field is fixed in NED; only the rotation of every part of the key is exact
        _set_now(est, R @ C, R @ f_n, course=course, m_n=R @ m_n, rest=rest)
        assert not mpo_needs_gain(est.state, gs, est._mp)
        assert gs[mpo.G_ROT] == pytest.approx(math.cos(b), abs=1e-12)
        assert gs[mpo.G_ROT + 1] == pytest.approx(math.sin(b), abs=1e-12)
        mp = est._mp
        fresh, _ = nav_gain(params, R @ C, R @ f_n, R @ m_n, course, mp[mpo.M_DT_ACC],
                            mp[mpo.M_DT_MAG], mp[mpo.M_DT_GPS], True, rest, 0.0)
        assert _rel_error(est.applied_nav_gain(), fresh, _columns(course, rest)) < 1e-9
    # the same rotation with f_n tilted 15° more in its vertical plane is a new design
    u = np.array([-f_n[1], f_n[0], 0.0]) / math.hypot(f_n[0], f_n[1])
    a = math.radians(15.0)  # Rodrigues: f·cos a + (u × f) sin a (u ⟂ f)
    f_tilted = Rz(0.7) @ (f_n * math.cos(a) + np.cross(u, f_n) * math.sin(a))
    _set_now(est, Rz(0.7) @ C, f_tilted, course=course, m_n=Rz(0.7) @ m_n, rest=rest)
    assert mpo_needs_gain(est.state, gs, est._mp)


def test_corrections_apply_the_rotated_design():
    """What a correction injects (``G_WORK`` holds the δx applied) is the rotated design
    times the residual: gravity (body residual, 3 columns) and heading (scalar)."""
    params = MpoParams()
    C0 = C_nb_from_euler(np.radians([20.0, 5.0, 10.0]))
    f0 = np.array([4.0, 1.0, -9.5])
    est = _estimator_at(params, C0, f0, course=True, m_n=np.array([21.0, 1.5, 42.0]))
    R = Rz(-1.9)
    _set_now(est, R @ C0, R @ f0, course=True, m_n=np.array([21.0, 1.5, 42.0]))
    assert not mpo_needs_gain(est.state, est.gain_state, est._mp)
    L = est.applied_nav_gain()
    p = est._p
    nu_b, dt, w = np.array([0.03, -0.02, 0.05]), 0.01, 0.7
    for col, nu in ((0, nu_b), (3, 0.01)):
        s = est.state.copy()
        C = model.dcm_from_quat(s[core.S_Q : core.S_Q + 4])
        if col == 0:
            mpo._correct(s, est.gain_state, p, est.Lt, 0, nu_b, dt, w, C)
            dx_n = L[:, 0:3] @ (C @ nu_b) * dt * w
        else:
            mpo._correct1(s, est.gain_state, p, est.Lt, 3, nu, dt, w, C)
            dx_n = L[:, 3] * nu * dt * w
        want = np.concatenate([dx_n[0:3], C.T @ dx_n[3:6]])  # bias: NED → body
        got = est.gain_state[mpo.G_WORK : mpo.G_WORK + 6]
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-14 * np.abs(want).max())


@pytest.fixture(scope="module")
def turning_flight():
    from mponav.sim import simulate

    return simulate("flight", seed=1, duration_s=90.0)


def test_turns_rotate_the_design_and_every_path_agrees(turning_flight):
    """On a flight with banked turns: the design is rotated through large angles between
    recomputations; batch, streaming (with a state saved and restored mid-turn) and the
    plain-Python reference give the same attitude."""
    log = turning_flight
    batch = MpoAhrs().run(log)
    np.testing.assert_allclose(batch.q_wxyz, mpo_reference_run(log), rtol=0, atol=1e-10)
    params = MpoParams().replace(declination_rad=log.meta["declination_rad"])
    f = MpoAhrs(params)
    f.reset(imu_dt_s=float(np.median(np.diff(log.imu.t))),
            mag_dt_s=float(np.median(np.diff(log.mag.t))),
            gps_dt_s=float(np.median(np.diff(log.gps.t))))
    n = len(log.imu)
    rot, out, saved, half = [], [], None, n // 2
    for k in range(n):
        out.append(stream(f, log, k, k + 1)[0])
        rot.append(math.atan2(f.gain_state[mpo.G_ROT + 1], f.gain_state[mpo.G_ROT]))
        if k == half - 1:
            saved = f.get_state()
    np.testing.assert_allclose(np.array(out), batch.q_wxyz, rtol=0, atol=1e-12)
    assert np.degrees(np.abs(rot)).max() > 90.0  # the stored design turned with the vehicle
    g = MpoAhrs(params)
    g.set_state(saved)
    np.testing.assert_array_equal(stream(g, log, half, n), np.array(out[half:]))


@pytest.mark.parametrize("name", ["mag_heading_only=False", "gravity_heading=True"])
def test_non_default_options_kernel_matches_the_reference(turning_flight, name):
    log = turning_flight.slice_time(0, 40.0)
    params = MpoParams().replace(**OPTIONS[name])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        batch = MpoAhrs(params).run(log)
        ref = mpo_reference_run(log, params)
    np.testing.assert_allclose(batch.q_wxyz, ref, rtol=0, atol=1e-10)
    assert np.isfinite(batch.q_wxyz).all()


def test_fewer_recomputations_on_the_simulated_flight():
    """Measured on simulate('flight', seed=1): 129 designs with the NED key, 69 with the
    yaw-aligned one (the rest are bank changes, ‖f_n‖, the σ schedule, rest)."""
    from mponav.sim import simulate

    est = MpoAhrs().run(simulate("flight", seed=1))
    assert est.info["gain_recomputations"] < 95, est.info["gain_recomputations"]


def test_the_paper_design_still_runs(turning_flight):
    log = turning_flight.slice_time(0, 30.0)
    est = MpoPaperAhrs()
    out = est.run(log)
    assert np.isfinite(out.q_wxyz).all() and out.info["gain_recomputations"] >= 1
    assert est.last_gain_info["margin"] == 0.0
    np.testing.assert_allclose(out.q_wxyz, mpo_reference_run(log, est.params), rtol=0,
                               atol=1e-10)
