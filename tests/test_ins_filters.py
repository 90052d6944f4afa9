"""INS/GPS filters (ins-ekf, ins-mpo): accuracy on the simulated car and flight, GPS
outage and recovery, streaming == batch, NEES/NIS consistency, bad GPS input."""

import copy
import functools

import numpy as np
import pytest
from scipy.stats import chi2

from mponav.errors import MissingStreamError
from mponav.estimators import ins_core as core
from mponav.estimators.ekf import EkfAhrs
from mponav.estimators.ins_ekf import InsEkf
from mponav.estimators.ins_mpo import InsMpo
from mponav.evaluation.metrics import attitude_metrics
from mponav.evaluation.nav_metrics import errors_at, nav_metrics, recovery_time
from mponav.log import GpsStream
from mponav.models.ins import nav_error
from mponav.sim import simulate


def _gps_sigma(log):
    return log.meta["gps_model"]["horizontal_sigma_m"]


@pytest.fixture(scope="module")
def car():
    log = simulate("car", seed=0, duration_s=300.0)
    return log, {c.name: c().run(log) for c in (InsEkf, InsMpo, EkfAhrs)}


@pytest.fixture(scope="module")
def flight():
    log = simulate("flight", seed=0, duration_s=300.0)
    return log, {c.name: c().run(log) for c in (InsEkf, InsMpo, EkfAhrs)}


def _mae(est, ref):
    m = attitude_metrics(est, ref)
    return np.array([m[a]["mae_deg"] for a in ("roll", "pitch", "yaw")])


@pytest.mark.parametrize("case", ["car", "flight"])
def test_ins_ekf_beats_gps_noise_and_the_ahrs(case, request):
    log, ests = request.getfixturevalue(case)
    nav = nav_metrics(ests["ins-ekf"], log.reference)
    assert nav["horizontal_m"]["rmse"] < _gps_sigma(log)
    assert nav["vertical_m"]["rmse"] < log.meta["gps_model"]["vertical_sigma_m"]
    assert nav["velocity_m_s"]["rmse"] < 0.3
    assert (_mae(ests["ins-ekf"], log.reference) <= _mae(ests["ekf"], log.reference)).all()


@pytest.mark.parametrize("case", ["car", "flight"])
def test_ins_mpo_position_below_gps_noise(case, request):
    log, ests = request.getfixturevalue(case)
    est = ests["ins-mpo"]
    assert nav_metrics(est, log.reference)["horizontal_m"]["rmse"] < _gps_sigma(log)
    assert est.info["gain_recomputations"] >= 1
    assert "P_diag" not in est.extra  # no covariance in the observer


@pytest.mark.parametrize("cls", [InsEkf, InsMpo])
def test_outage_coast_and_recovery(cls):
    log = simulate("car", seed=0, duration_s=220.0, gps_outages=((150.0, 180.0),))
    est = cls().run(log)
    end = errors_at(est, log.reference, [180.0])[0]
    assert end["horizontal_m"] < 50.0
    assert end["horizontal_m"] > 1.0  # it did coast
    assert recovery_time(est, log.reference, 180.0, threshold_m=2 * _gps_sigma(log)) <= 10.0


def _streaming(filt, log, p_used):
    arrays, _ = core.stream_arrays(log)
    t, gyr, acc, mag, mag_hi, gps, gps_hi = arrays
    filt.params = p_used
    if isinstance(filt, InsMpo):
        filt.reset(gps_dt_s=1.0, has_mag=True)
    else:
        filt.reset()
    out = np.empty((len(t), 10))
    for k in range(len(t)):
        m_lo, g_lo = (mag_hi[k - 1], gps_hi[k - 1]) if k else (0, 0)
        out[k] = filt.step(t[k], gyr[k], acc[k], mag[m_lo : mag_hi[k]], gps[g_lo : gps_hi[k]])
    return out


@pytest.mark.parametrize("cls", [InsEkf, InsMpo])
def test_streaming_equals_batch(cls):
    log = simulate("car", seed=3, duration_s=40.0)
    f = cls()
    est = f.run(log)
    out = _streaming(cls(), log, f.params_used)
    nav = np.column_stack([est.extra["lat"], est.extra["lon"], est.extra["alt"], est.extra["v_n"], est.q_wxyz])
    ok = np.isfinite(nav[:, 0])
    assert ok.sum() > 3000
    np.testing.assert_array_equal(np.isfinite(out[:, 0]), ok)
    np.testing.assert_allclose(out[ok], nav[ok], rtol=1e-12, atol=1e-12)
    assert est.info["counts"]["course_updates"] > 10  # the course channel is exercised


@pytest.mark.parametrize("case", ["car", "flight"])
def test_ins_mpo_attitude_at_least_the_ahrs(case, request):
    """Acceptance (issue 6): with the GPS course channel and the gyro-bias alignment the
    MPO's attitude is no worse than the AHRS EKF's on every angle."""
    log, ests = request.getfixturevalue(case)
    mine, ahrs = _mae(ests["ins-mpo"], log.reference), _mae(ests["ekf"], log.reference)
    assert (mine <= ahrs).all(), (mine, ahrs)


def test_still_start_alignment_takes_the_gyro_bias():
    """At a still start the initial gyro bias is the mean gyro over the alignment minus the
    Earth rate in body axes (closed form), and it is close to the simulator's bias."""
    from mponav.earth import omega_ie_n
    from mponav.rotation import C_nb_from_q_wxyz

    log = simulate("car", seed=4, duration_s=12.0)
    f = InsEkf()
    out = f.run(log)
    k0 = int(np.flatnonzero(np.isfinite(out.extra["lat"]))[0])  # the first aligned sample
    n_al = k0 + 1  # samples averaged into the alignment (0 .. k0)
    C = C_nb_from_q_wxyz(out.q_wxyz[k0])
    expect = log.imu.gyr_b[:n_al].mean(axis=0) - C.T @ omega_ie_n(out.extra["lat"][k0])
    b0 = out.extra["gyro_bias_b"][k0]
    np.testing.assert_allclose(b0, expect, rtol=0, atol=1e-6)
    # the mean of n samples of white rate noise: σ = ARW / √T per axis (4σ on the norm)
    truth = np.asarray(log.meta["truth"]["gyro_bias_rps"])[0]
    sigma = f.params_used.gyro_arw_rad_sqrt_s / np.sqrt(n_al * np.median(np.diff(log.imu.t)))
    assert np.linalg.norm(b0 - truth) < 4 * np.sqrt(3) * sigma
    assert np.linalg.norm(b0 - truth) < 0.5 * np.linalg.norm(truth)  # better than no start value
    off = InsEkf.from_options(align_gyro_bias=False).run(log)
    np.testing.assert_array_equal(off.extra["gyro_bias_b"][k0], 0.0)  # the old start
    # a start that is not still (a hovering multirotor: the gyro swings by degrees per
    # second) must not take its gyro mean for a bias
    import copy

    from mponav.log import ImuStream

    shaky = copy.copy(log)
    t = log.imu.t
    wobble = np.radians(4.0) * np.sin(2 * np.pi * 1.7 * t)[:, None] * np.array([1.0, -0.7, 0.3])
    shaky.imu = ImuStream(t, log.imu.gyr_b + wobble, log.imu.acc_b)
    out = InsEkf().run(shaky)
    np.testing.assert_array_equal(out.extra["gyro_bias_b"][k0], 0.0)


@pytest.mark.parametrize("cls", [InsEkf, InsMpo])
def test_course_aid_improves_the_heading(cls, car):
    """The course heading channel against the same filter without it, on the simulated car
    (velocity along the body x axis); without the course test the first course replaces the
    magnetometer heading, with it (default) a magnetometer heading that agrees with the
    course within ``course_check_crab_rad`` is filtered instead."""
    log, ests = car
    on = ests[cls.name]
    off = cls.from_options(course_aid=False).run(log)
    assert on.info["counts"]["course_updates"] > 200 and off.info["counts"]["course_updates"] == 0
    # changed with the course test (course_check, default True): this pinned the blind
    # replacement of the magnetometer heading by the first course; the simulated
    # magnetometer is within a few degrees of the course, so the course is now filtered in
    # (no reset); the old replacement is still pinned with course_check=False
    assert on.info["counts"]["yaw_resets_from_course"] == 0
    blind = cls.from_options(course_check=False).run(log)
    assert blind.info["counts"]["yaw_resets_from_course"] == 1  # realigned from the magnetometer
    assert off.info["counts"]["yaw_resets_from_course"] == 0
    yaw_on, yaw_off = _mae(on, log.reference)[2], _mae(off, log.reference)[2]
    assert yaw_on < 0.8 * yaw_off, (yaw_on, yaw_off)


def test_course_aid_off_for_the_quadrotor_profile():
    from mponav.evaluation.bench import FLIGHT_PARAMS

    for name in ("ins-ekf", "ins-mpo"):
        assert FLIGHT_PARAMS[name] == {"course_aid": False}


def _matched_imu():
    """The simulator's IMU with only the errors the 15-state model describes (turn-on and
    Gauss-Markov biases, white noise): no scale-factor and no misalignment errors."""
    from mponav.sim.sensors import ImuErrorModel

    return ImuErrorModel(gyro_scale_factor_ppm=0.0, gyro_misalignment_deg=0.0,
                         acc_scale_factor_ppm=0.0, acc_misalignment_deg=0.0)


@functools.cache  # the four statistics of one set of runs share them
def _consistency(seeds, duration, matched=False, rate_noise=True):
    """Position NIS of every GPS update, and position/velocity/attitude NEES every 10 s."""
    nis, nees = [], {"position": [], "velocity": [], "attitude": []}
    for seed in seeds:
        kw = {"imu_errors": _matched_imu()} if matched else {}
        log = simulate("car", seed=seed, duration_s=duration, **kw)
        # the filter told what the IMU has: no scale-factor or misalignment errors when matched
        no_rate = matched or not rate_noise
        f = InsEkf.from_options(gyro_scale_factor_sigma=0.0,
                                gyro_misalignment_sigma_rad=0.0) if no_rate else InsEkf()
        est = f.run(log)
        x = est.extra
        nis.append(x["gps_nis"][np.isfinite(x["gps_nis"][:, 0]), 0])
        r = log.reference
        for g in range(20, len(x["gps_t"]), 10):
            k = x["gps_k"][g]
            ref = np.concatenate([[r.lat[k], r.lon[k], r.alt[k]], r.v_n[k], r.q_wxyz[k]])
            mine = np.concatenate([[x["lat"][k], x["lon"][k], x["alt"][k]], x["v_n"][k], est.q_wxyz[k]])
            e = nav_error(ref, mine)
            P = x["gps_P"][g]
            for name, sl in (("position", slice(0, 3)), ("velocity", slice(3, 6)),
                             ("attitude", slice(6, 9))):
                nees[name].append(e[sl] @ np.linalg.solve(P[sl, sl], e[sl]))
    return np.concatenate(nis), {k: np.array(v) for k, v in nees.items()}


def _chi2_mean_bounds(n, dof, p=0.999):
    """Two-sided bounds of the mean of n independent χ²(dof) values."""
    return chi2.ppf((1 - p) / 2, n * dof) / n, chi2.ppf((1 + p) / 2, n * dof) / n


def _check_consistency(seeds, duration, which, matched=False):
    """The standard (Bar-Shalom) χ² tests of the mean, 99.9 % two-sided, strict bounds."""
    nis, nees = _consistency(seeds, duration, matched)
    if which == "nis":
        lo, hi = _chi2_mean_bounds(len(nis), 3)
        assert lo <= nis.mean() <= hi, (nis.mean(), lo, hi)
        return
    lo, hi = _chi2_mean_bounds(len(nees[which]), 3)
    assert lo <= nees[which].mean() <= hi, (which, nees[which].mean(), lo, hi)


@pytest.mark.parametrize("which", ["nis", "position", "velocity", "attitude"])
def test_nees_nis_consistency_few_seeds(which):
    _check_consistency(seeds=(10, 11, 12), duration=90.0, which=which)


@pytest.mark.slow
@pytest.mark.parametrize("which", ["nis", "position", "velocity", "attitude"])
def test_nees_nis_consistency_many_seeds_model_matched(which):
    """The filter's own consistency: a simulated IMU with exactly the error kinds the
    15-state model has (measured NEES position / velocity / attitude 3.52 / 3.34 / 2.78
    against the bounds 2.48-3.58)."""
    _check_consistency(seeds=tuple(range(20, 32)), duration=200.0, which=which, matched=True)


@pytest.mark.slow
@pytest.mark.parametrize("which", ["nis", "position", "velocity", "attitude"])
def test_nees_nis_consistency_many_seeds(which):
    """The default simulator, with 3000 ppm scale-factor and 0.1° misalignment errors that
    the 15 states do not have: the rate-dependent attitude noise for them keeps the filter
    consistent (measured NEES 3.48 / 3.30 / 3.36; without that noise the attitude NEES was
    5.07)."""
    _check_consistency(seeds=tuple(range(20, 32)), duration=200.0, which=which)


@pytest.mark.slow
def test_attitude_nees_without_the_rate_noise_is_optimistic():
    """The other side of that: switched off, the tilt is optimistic (the test can fail)."""
    _, nees = _consistency(tuple(range(20, 32)), 200.0, rate_noise=False)
    lo, hi = _chi2_mean_bounds(len(nees["attitude"]), 3)
    assert nees["attitude"].mean() > hi, (nees["attitude"].mean(), hi)


def _bad_gps_log():
    log = simulate("car", seed=5, duration_s=80.0)
    g = log.gps
    t, lat, lon, alt, v = g.t.copy(), g.lat.copy(), g.lon.copy(), g.alt.copy(), g.v_n.copy()
    sats = np.full(len(t), 9.0)
    lat[30] = np.nan  # NaN fix
    sats[40] = 0  # no satellites
    lat[50] += 2000.0 / 6.37e6  # a 2 km jump north
    t[60] = t[59]  # a repeated timestamp (out of order)
    extra_t = np.array([200.0, 201.0])  # after the IMU ends: no overlap
    bad = copy.copy(log)
    bad.gps = GpsStream(np.r_[t, extra_t], np.r_[lat, lat[-1], lat[-1]], np.r_[lon, lon[-1], lon[-1]],
                        np.r_[alt, alt[-1], alt[-1]], np.vstack([v, v[-2:]]),
                        {"satellites": np.r_[sats, 9, 9]})
    return log, bad


@pytest.mark.parametrize("cls", [InsEkf, InsMpo])
def test_bad_gps_rejected_and_counted(cls):
    log, bad = _bad_gps_log()
    est = cls().run(bad)
    rej = est.info["rejected"]
    assert rej["nan_fix"] == 1 and rej["no_satellites"] == 1
    assert rej["out_of_order"] == 1 and rej["no_imu_overlap"] == 2
    assert rej["position_gate"] == 1 and rej["gate_resets"] == 0
    assert any("no_satellites" in n for n in est.info["notes"])
    clean = cls().run(log)
    e_bad = errors_at(est, log.reference, [50.5])[0]["horizontal_m"]
    e_clean = errors_at(clean, log.reference, [50.5])[0]["horizontal_m"]
    assert e_bad < e_clean + 1.0  # the jump did not pull the state


def test_no_gps_raises_and_no_overlap_never_aligns():
    log = simulate("car", seed=1, duration_s=20.0)
    no = copy.copy(log)
    no.gps = None
    with pytest.raises(MissingStreamError):
        InsEkf().run(no)
    late = copy.copy(log)
    g = log.gps
    late.gps = GpsStream(g.t + 100.0, g.lat, g.lon, g.alt, g.v_n)
    est = InsEkf().run(late)
    assert est.info["rejected"]["no_imu_overlap"] == len(g)
    assert np.isnan(est.extra["lat"]).all()
    assert any("never aligned" in n for n in est.info["notes"])


@pytest.mark.parametrize("cls", [InsEkf, InsMpo])
def test_heading_from_gps_course_without_magnetometer(cls):
    log = simulate("car", seed=2, duration_s=150.0)
    nomag = copy.copy(log)
    nomag.mag = None
    est = cls().run(nomag)
    assert est.info["counts"]["yaw_resets_from_course"] == 1
    assert nav_metrics(est, log.reference, skip_s=60.0)["horizontal_m"]["rmse"] < _gps_sigma(log)
    m = attitude_metrics(est, log.reference, skip_s=60.0)
    assert m["yaw"]["mae_deg"] < 3.0


def test_cli_run_writes_position_columns_and_compare_reports_them(tmp_path):
    from mponav.cli.main import main
    from mponav.io import write_native

    log = simulate("car", seed=4, duration_s=30.0)
    write_native(log, tmp_path / "log")
    out = tmp_path / "ins.csv"
    assert main(["-q", "run", str(tmp_path / "log"), "-m", "ins-ekf", "-o", str(out)]) == 0
    header = out.read_text().splitlines()[0]
    assert header == ("t_s,roll_deg,pitch_deg,yaw_deg,qw,qx,qy,qz,lat_deg,lon_deg,alt_m,"
                      "vn_mps,ve_mps,vd_mps,heading_true")
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    ok = np.isfinite(data[:, 8])
    np.testing.assert_allclose(data[ok, 8], np.degrees(log.reference.lat[ok]), atol=1e-4)
    rep = tmp_path / "r.json"
    assert main(["-q", "compare", str(tmp_path / "log"), "-m", "ekf,ins-ekf", "--json", str(rep),
                 "--plot", str(tmp_path / "plots")]) == 0
    import json

    nav = json.loads(rep.read_text())["navigation"]
    assert set(nav) == {"ins-ekf"} and nav["ins-ekf"]["horizontal_m"]["rmse"] < 2.5
    assert (tmp_path / "plots" / "trajectory.png").stat().st_size > 1000


@pytest.mark.parametrize("cls", [InsEkf, InsMpo])
def test_moving_start_aligns_on_the_course_and_gps_acceleration(cls):
    """Start while pulling away at 1.9 m/s² (no still alignment): levelling with the GPS
    acceleration removed (else the pitch is off by ~11°); heading from the GPS course
    without the course test, from the magnetometer with it (the test has no data yet)."""
    log = simulate("car", seed=6, duration_s=100.0).slice_time(14.0, 100.0)
    # changed with the course test (course_check, default True): this pinned the yaw
    # taken blindly from the course at a moving start; that is still pinned with
    # course_check=False, and by default the heading comes from the magnetometer (no yaw
    # reset) and the GPS acceleration is resolved with it, with the same bounds
    for kw, resets in (({"course_check": False}, 1), ({}, 0)):
        est = cls.from_options(**kw).run(log)
        assert est.info["counts"]["yaw_resets_from_course"] == resets, kw
        k = int(np.flatnonzero(np.isfinite(est.q_wxyz[:, 0]))[0])
        err0 = np.degrees(np.abs(est.euler()[k] - log.reference.euler()[k]))
        assert err0[1] < 2.0 and err0[2] < 5.0, (kw, err0)  # pitch, yaw at alignment
        assert nav_metrics(est, log.reference)["horizontal_m"]["rmse"] < _gps_sigma(log)


def test_mpo_margin_design_and_schedule():
    """The prescribed degree of stability on δp, δv opens the position gain; on all 15
    states above 1/τ_bias it is undetectable (the documented limit); the schedule decays
    and restarts after a GPS gap."""
    import math

    from mponav.estimators import ins_mpo as m

    p = m.InsMpoParams()
    args = (math.radians(45.0), 100.0, np.array([10.0, 0.0, 0.0]), np.array([0.0, 1.0, -9.8]))
    L0, _ = m.design_gain(p, *args, dt_gps=1.0, margin=0.0)
    L1, info = m.design_gain(p, *args, dt_gps=1.0, margin=0.1)
    assert (np.diag(L1[0:3, 0:3]) > 1.5 * np.diag(L0[0:3, 0:3])).all()
    assert info["alpha"] > 0.1  # the weighting follows the shifted model
    with pytest.raises(ValueError, match="detectable"):
        m.design_gain(p.replace(margin_blocks="pvegb"), *args, dt_gps=1.0, margin=0.1)
    gs, mp = np.zeros(m.GS_SIZE), np.zeros(m.MP_SIZE)
    gs[m.G_MARGIN_AMP], gs[m.G_T0], gs[m.G_MARGIN_TAU] = 0.1, 5.0, 30.0
    assert m.margin_at.py_func(gs, mp, 5.0) == 0.1
    assert m.margin_at.py_func(gs, mp, 35.0) == pytest.approx(0.1 / math.e, rel=1e-12)
    assert m.margin_at.py_func(gs, mp, 5.0 + 30.0 * math.log(0.1 / 0.9e-3)) == 0.0


def test_mpo_reacquire_restarts_the_margin():
    log = simulate("car", seed=0, duration_s=200.0, gps_outages=((150.0, 180.0),))
    on = InsMpo().run(log)
    off = InsMpo(InsMpo().params.replace(reacquire_margin=0.0)).run(log)
    assert on.info["gain_recomputations"] > off.info["gain_recomputations"]
    e_on = nav_metrics(on, log.reference, skip_s=181.0)["horizontal_m"]["rmse"]
    e_off = nav_metrics(off, log.reference, skip_s=181.0)["horizontal_m"]["rmse"]
    assert e_on < e_off


def test_mpo_course_channel_in_the_design():
    """The course column is designed only with ``course_on``, corrects mainly the heading,
    and (σ 1° against the magnetometer's 20°) far more strongly than the magnetic one."""
    import math

    from mponav.estimators import ins_mpo as m

    p = m.InsMpoParams()
    args = (math.radians(45.0), 100.0, np.array([10.0, 0.0, 0.0]), np.array([0.0, 0.0, -9.8]))
    off, _ = m.design_gain(p, *args, dt_gps=1.0)
    on, _ = m.design_gain(p, *args, dt_gps=1.0, course_on=True)
    assert not off[:, m.CH_COURSE].any()
    k = on[:, m.CH_COURSE]
    assert k[8] > 0 and abs(k[8]) == np.abs(k[6:9]).max()
    assert k[8] > 10.0 * on[8, m.CH_HEAD]
    # the heading gain of the course is what the R_c = σ² Δt design asks: a slower course
    # (larger nominal interval) gets a smaller gain per unit time
    slow, _ = m.design_gain(p, *args, dt_gps=1.0, course_on=True, dt_course=4.0)
    assert slow[8, m.CH_COURSE] < k[8]
