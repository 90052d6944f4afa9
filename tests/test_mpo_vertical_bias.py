"""The MPO's vertical-bias schedule (issue 11): a prescribed degree of stability on the gyro
bias about the vertical alone, decaying like ``1/(1 + t/τ)``.

What it must do, checked here: its projector is the right one and commutes with a rotation
about the vertical (the design stays yaw-covariant); it moves the vertical-bias pole of the
designed error dynamics and leaves the two horizontal-bias poles where the steady design has
them; the schedule has the stated shape, ends, and is off in ``mpo-paper``; and on a
simulated flight without magnetometer, whose first heading comes from the GPS course well
after the start, the vertical bias converges where the steady design leaves it off.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mponav.estimators import mpo as mpo_mod
from mponav.estimators.mpo import (
    MpoAhrs,
    MpoParams,
    MpoPaperAhrs,
    body_gain,
    current_vbias_margin,
    linearisation,
    vertical_bias_subspace,
)
from mponav.rotation import C_nb_from_euler
from mponav.sim import simulate

DTS = (0.02, 0.02, 1.0)  # nominal intervals: gravity, magnetometer, GPS (s)


def Rz(b):
    return np.array([[math.cos(b), -math.sin(b), 0.0], [math.sin(b), math.cos(b), 0.0],
                     [0.0, 0.0, 1.0]])


@pytest.mark.parametrize("euler_deg", [(0, 0, 0), (25, -10, 140), (-40, 30, -70)])
def test_projector_on_the_vertical_bias(euler_deg):
    C = C_nb_from_euler(np.radians(euler_deg))
    D = vertical_bias_subspace(C)
    np.testing.assert_allclose(D, D.T, atol=0)
    np.testing.assert_allclose(D @ D, D, atol=1e-15)
    assert np.trace(D) == pytest.approx(1.0, abs=1e-15)
    assert not D[:3].any() and not D[:, :3].any()  # attitude untouched
    # the body-axis bias whose NED image is vertical is kept, a horizontal one is removed
    b_vert = C.T @ np.array([0.0, 0.0, 1.0])
    b_hor = C.T @ np.array([0.6, -0.8, 0.0])
    np.testing.assert_allclose(D[3:, 3:] @ b_vert, b_vert, atol=1e-15)
    np.testing.assert_allclose(D[3:, 3:] @ b_hor, 0.0, atol=1e-15)
    for b in (0.3, -2.0, math.pi):  # a rotation of the nav frame about the vertical
        np.testing.assert_allclose(vertical_bias_subspace(Rz(b) @ C), D, atol=1e-15)


@pytest.mark.parametrize("course", [False, True])
@pytest.mark.parametrize("euler_deg", [(0, 0, 0), (20, 5, 40)])
def test_it_moves_the_vertical_bias_pole_only(course, euler_deg):
    """Eigenvalues of ``F − L H``: the steady design has three bias poles near −0.004 1/s;
    with σ_v the vertical one leaves them for left of −σ_v (measured: −0.061 at σ_v = 0.05),
    the two horizontal ones stay (to 5e-3 relative; measured 1.1e-3: the data weighting
    moves with σ_v), and every other mode is left of −σ_v."""
    p = MpoParams()
    C = C_nb_from_euler(np.radians(euler_deg))
    f_n, m_n = np.array([0.5, 0.2, -9.8]), np.array([20.0, 2.0, 45.0])
    F, H, _ = linearisation(C, f_n, m_n, course, p.ahrs.mag_heading_only, False,
                            p.ahrs.gravity_heading)

    def poles(sv):
        L, _, info = body_gain(p, C, f_n, m_n, course, *DTS, True, False, 0.0, sv)
        assert info["vertical_bias_margin"] == sv
        return np.sort(np.linalg.eigvals(F - L @ H).real)[::-1]  # slowest first

    steady = poles(0.0)
    assert np.all(steady[:3] > -0.01)  # the three slow bias modes of the steady design
    for sv in (0.02, 0.05, 0.1):
        ev = poles(sv)
        np.testing.assert_allclose(ev[:2], steady[:2], rtol=5e-3)
        assert ev[2] < -sv, (sv, ev[:4])


def test_schedule_shape_end_and_paper_design():
    p = MpoParams(vertical_bias_margin=0.1, vertical_bias_tau_s=10.0)
    est = MpoAhrs(p)
    log = simulate("car", seed=3, duration_s=12.0)
    est.run(log)
    s, gs, mp = est.state.copy(), est.gain_state.copy(), est._mp
    t0 = gs[mpo_mod.G_VT0]
    for dt in (0.0, 5.0, 90.0, 500.0):
        s[mpo_mod.core.S_T] = t0 + dt
        want = 0.1 / (1.0 + dt / 10.0)
        want = want if want >= mpo_mod.VBIAS_MARGIN_FLOOR else 0.0
        assert current_vbias_margin(s, gs, mp) == pytest.approx(want, rel=1e-12)
    paper = MpoPaperAhrs()
    paper.run(log)
    assert paper.params.vertical_bias_margin == 0.0
    assert paper.last_gain_info["vertical_bias_margin"] == 0.0


def test_vertical_bias_converges_after_a_late_first_heading():
    """A flight without magnetometer: nothing sees the vertical bias until the course test
    backs the GPS course, long after the start-up schedule has decayed.  With the schedule
    (restarted when that first course sets the heading) the vertical gyro bias error over
    the last 100 s is less than half the steady design's (measured 2026-12-24: 28 °/h
    against 309 °/h)."""
    log = simulate("flight", seed=0, vary_trajectory=True)
    truth = log.meta["truth"]
    log.meta.pop("truth")
    b_true = np.asarray(truth["gyro_bias_rps"])
    t_true = np.asarray(truth["bias_t_s"])

    def vertical_bias_error(params):
        est = MpoAhrs(params).run(log)
        k = est.t > est.t[-1] - 100.0
        bz = np.interp(est.t[k], t_true, b_true[:, 2])
        return float(np.degrees(np.mean(np.abs(est.extra["gyro_bias_b"][k, 2] - bz))) * 3600)

    off = MpoParams.from_options(use_mag=False, vertical_bias_margin=0.0)
    on = MpoParams.from_options(use_mag=False)
    e_on, e_off = vertical_bias_error(on), vertical_bias_error(off)
    assert e_on < 0.5 * e_off, (e_on, e_off)
