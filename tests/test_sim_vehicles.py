"""Simulated multirotor and rover: vehicles whose velocity is not along their body x axis."""

import json

import numpy as np
import pytest

from mponav import earth
from mponav.errors import ConfigError
from mponav.rotation import C_nb_from_q_wxyz
from mponav.sim import MotionProgram, simulate
from mponav.sim.trajectory import MultirotorSegment, RoverSegment, generate_trajectory

DEG = np.pi / 180
DT = 0.01


@pytest.fixture(scope="module")
def logs():
    return {
        (sc, kind): simulate(sc, seed=0, ideal=(kind == "ideal"))
        for sc in ("multirotor", "rover")
        for kind in ("ideal", "default")
    }


def _v_body(r):
    return np.einsum("nji,nj->ni", C_nb_from_q_wxyz(r.q_wxyz), r.v_n)


def _course_off_heading(log):
    """|GPS course − true heading| (rad) and the GPS horizontal speed, per fix."""
    g, r = log.gps, log.reference
    k = np.searchsorted(r.t, g.t)
    d = np.abs(np.angle(np.exp(1j * (g.extra["course"] - r.euler()[k, 2]))))
    return d, g.extra["speed"]


# --- determinism, metadata, sensor pipeline ---------------------------------------------


@pytest.mark.parametrize("scenario", ["multirotor", "rover"])
def test_deterministic_per_seed_and_seed_varies_truth_and_sensors(scenario):
    a, b, c = (simulate(scenario, seed=s, duration_s=60) for s in (7, 7, 8))
    for x, y, z in (
        (a.imu.gyr_b, b.imu.gyr_b, c.imu.gyr_b), (a.mag.mag_b, b.mag.mag_b, c.mag.mag_b),
        (a.gps.lat, b.gps.lat, c.gps.lat), (a.reference.q_wxyz, b.reference.q_wxyz, c.reference.q_wxyz),
    ):
        assert x.tobytes() == y.tobytes()
        assert not np.array_equal(x, z)
    assert json.dumps(a.meta) == json.dumps(b.meta)
    assert a.meta["start"]["yaw_deg"] != c.meta["start"]["yaw_deg"]
    d = simulate(scenario, rng=np.random.default_rng(7), duration_s=60)
    assert d.reference.q_wxyz.tobytes() == a.reference.q_wxyz.tobytes()
    assert d.imu.acc_b.tobytes() == a.imu.acc_b.tobytes()


@pytest.mark.parametrize("scenario", ["multirotor", "rover"])
def test_meta_rates_and_sensors(logs, scenario):
    log, ideal = logs[scenario, "default"], logs[scenario, "ideal"]
    m = log.meta
    assert m["vehicle"] == scenario and m["scenario"] == scenario and m["duration_s"] == 300.0
    assert {"lat_deg", "lon_deg", "alt_m", "yaw_deg"} <= set(m["start"]) and m["date"]
    assert len(log.imu) == 30000 and len(log.mag) == 15000 and len(log.gps) == 300
    np.testing.assert_allclose(np.diff(log.gps.t), 1.0, rtol=1e-12)
    json.dumps(m)
    r = log.reference
    assert r.lat[0] == pytest.approx(np.radians(m["start"]["lat_deg"]), abs=1e-15)
    assert r.euler()[0, 2] == pytest.approx(np.radians(m["start"]["yaw_deg"]) - 2 * np.pi
                                            * (m["start"]["yaw_deg"] > 180), abs=1e-12)
    # the same truth as the ideal run, with errors on every sensor
    np.testing.assert_array_equal(r.q_wxyz, ideal.reference.q_wxyz)
    assert np.abs(log.imu.acc_b - ideal.imu.acc_b).std() > 0.01
    assert np.abs(np.linalg.norm(log.mag.mag_b, axis=1) - m["truth"]["mag_field_norm_uT"]).max() > 3
    k = np.searchsorted(r.t, log.gps.t)
    e_n = (log.gps.lat - r.lat[k]) * earth.A
    assert 1.5 < e_n.std() < 4.0
    assert (log.gps.v_n - r.v_n[k]).std() == pytest.approx(0.1, rel=0.15)


def test_multirotor_accelerometer_noise_is_higher(logs):
    acc_sigma = logs["multirotor", "default"].meta["truth"]["acc_noise_sigma_mps2"]
    car = simulate("car", seed=0, duration_s=5).meta["truth"]["acc_noise_sigma_mps2"]
    assert 2 * car < acc_sigma < 0.2


# --- truth consistency -------------------------------------------------------------------


@pytest.mark.parametrize("scenario", ["multirotor", "rover"])
def test_ideal_specific_force_reproduces_velocity_and_position(logs, scenario):
    """Independent first-order mechanisation: C_nb(q_k)(I + ½[θ×]) f plus gravity/Coriolis."""
    log = logs[scenario, "ideal"]
    r = log.reference
    lat_m, alt_m = 0.5 * (r.lat[1:] + r.lat[:-1]), 0.5 * (r.alt[1:] + r.alt[:-1])
    v = r.v_n
    C = C_nb_from_q_wxyz(r.q_wxyz[:-1])
    w_in = earth.omega_ie_n(r.lat[:-1]) + earth.omega_en_n(r.lat[:-1], r.alt[:-1], v[:-1])
    theta = DT * (log.imu.gyr_b[:-1] - np.einsum("nji,nj->ni", C, w_in))
    f = log.imu.acc_b[:-1]
    f_n = np.einsum("nij,nj->ni", C, f + 0.5 * np.cross(theta, f))
    v_mid = 0.5 * (v[1:] + v[:-1])
    cor = np.cross(2 * earth.omega_ie_n(lat_m) + earth.omega_en_n(lat_m, alt_m, v_mid), v_mid)
    dv = DT * (f_n + earth.gravity_n(lat_m, alt_m) - cor)
    v_rec = np.vstack([v[:1], v[0] + np.cumsum(dv, axis=0)])
    assert np.abs(v_rec - v).max() < 0.005
    dlat, dlon, dalt = earth.lla_rate(lat_m, alt_m, v_mid)
    np.testing.assert_allclose(np.diff(r.lat) / DT, dlat, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.diff(r.lon) / DT, dlon, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.diff(r.alt) / DT, dalt, rtol=0, atol=1e-9)


@pytest.mark.parametrize("scenario", ["multirotor", "rover"])
def test_noisy_accelerometer_minus_its_errors_is_the_truth(logs, scenario):
    noisy, ideal = logs[scenario, "default"], logs[scenario, "ideal"]
    tr = noisy.meta["truth"]
    b1 = np.array(tr["acc_bias_mps2"])
    b = np.stack([np.interp(noisy.imu.t, tr["bias_t_s"], b1[:, i]) for i in range(3)], -1)
    res = noisy.imu.acc_b - ideal.imu.acc_b @ np.array(tr["acc_M"]).T - b
    assert res.std(axis=0) == pytest.approx([tr["acc_noise_sigma_mps2"]] * 3, rel=0.03)
    assert np.abs(res.mean(axis=0)).max() < 5 * tr["acc_noise_sigma_mps2"] / np.sqrt(len(res))


def test_multirotor_thrust_is_along_body_minus_z(logs):
    log = logs["multirotor", "ideal"]
    f = log.imu.acc_b
    assert np.abs(f[:, :2]).max() < 0.01  # no drag modelled: only thrust, along −z
    assert (f[:, 2] < -0.5 * 9.8).all()
    # a tilted vehicle: the horizontal acceleration comes from tilting the thrust
    assert np.abs(log.reference.euler()[:, :2]).max() > 15 * DEG
    # on the ground for t <= 10 s, and back on it at the end
    r = log.reference
    assert (r.v_n[r.t <= 10.0] == 0).all() and (r.v_n[r.t >= 282.0] == 0).all()
    assert r.alt[-1] == pytest.approx(r.alt[0], abs=1e-3) and r.alt.max() - r.alt[0] > 40


# --- the multirotor flies sideways, backwards, spins ---------------------------------------


@pytest.mark.parametrize("seed", [0, 1])
def test_multirotor_course_is_often_not_the_heading(seed):
    log = simulate("multirotor", seed=seed)
    d, speed = _course_off_heading(log)
    fast = speed > 2.0
    assert fast.sum() > 100
    assert (d[fast] > 45 * DEG).mean() > 0.2  # sideways, backwards, diagonal
    assert (d[fast] > 135 * DEG).sum() >= 10  # backwards
    assert (d[fast] < 20 * DEG).sum() >= 30  # and forward flight too
    hs = np.linalg.norm(log.reference.v_n[:, :2], axis=1)
    assert hs.max() <= 12.0 + 1e-9
    v_b = _v_body(log.reference)
    assert (v_b[:, 1] > 4.0).any() and (v_b[:, 1] < -4.0).any()  # right and left
    assert (v_b[:, 0] < -3.0).any()


def test_multirotor_spins_while_hovering_and_translating(logs):
    log = logs["multirotor", "ideal"]
    r = log.reference
    yaw = r.euler()[:, 2]
    yaw_u = np.unwrap(yaw)
    speed = np.linalg.norm(r.v_n, axis=1)
    win = 800  # 8 s: a 360° spin at 45 °/s
    turned = np.abs(yaw_u[win:] - yaw_u[:-win])
    hovering = np.array([speed[i:i + win + 1].max() for i in range(0, len(speed) - win, 50)])
    assert (turned[::50][hovering < 0.5] > 340 * DEG).any()
    # yaw while translating: moving at > 4 m/s with a yaw rate over 20 °/s
    w_z = log.imu.gyr_b[:, 2]
    assert ((np.abs(w_z) > 20 * DEG) & (speed > 4.0)).sum() * DT > 10.0
    assert np.abs(w_z).max() > 30 * DEG


@pytest.mark.parametrize("scenario", ["multirotor", "rover"])
def test_tilt_rates_are_bounded(logs, scenario):
    log = logs[scenario, "ideal"]
    e = log.reference.euler()
    tilt_rate = np.abs(np.diff(e[:, :2], axis=0)) / DT
    limit = 100 * DEG if scenario == "multirotor" else 10 * DEG
    assert tilt_rate.max() < limit
    assert np.abs(log.imu.gyr_b[:, :2]).max() < limit
    assert np.abs(e[:, :2]).max() < (45 * DEG if scenario == "multirotor" else 10 * DEG)
    # smooth: the angular acceleration stays finite (no steps in the body rate)
    assert np.abs(np.diff(log.imu.gyr_b, axis=0)).max() / DT < 5.0


# --- the rover reverses, stops, turns in place, stays slow --------------------------------


def test_rover_reverses_stops_and_turns_in_place(logs):
    log = logs["rover", "ideal"]
    r = log.reference
    v_b = _v_body(r)
    assert (v_b[:, 0] < -0.2).mean() > 0.10
    # the velocity is along ±body x only: no sideslip
    assert np.abs(v_b[:, 1:]).max() < 1e-9
    hs = np.linalg.norm(r.v_n[:, :2], axis=1)
    assert (hs < 0.05).sum() * DT >= 10.0 and (hs[r.t <= 10.0] == 0).all()
    assert hs.max() <= 2.0 and hs.max() > 1.0
    w_z = log.imu.gyr_b[:, 2]
    assert ((np.abs(w_z) > 10 * DEG) & (hs == 0)).sum() * DT > 5.0  # point turns
    assert ((np.abs(w_z) > 3 * DEG) & (v_b[:, 0] < -0.2)).sum() * DT > 5.0  # reverse + turn
    e = r.euler()
    assert 2 * DEG < np.abs(e[:, 1]).max() < 10 * DEG and 2 * DEG < np.abs(e[:, 0]).max() < 10 * DEG
    d, speed = _course_off_heading(log)
    moving = speed > 0.3
    assert (d[moving] > 135 * DEG).sum() >= 10  # GPS course opposite to the heading


@pytest.mark.parametrize("seed", [1, 2])
def test_rover_properties_hold_for_other_seeds(seed):
    r = simulate("rover", seed=seed, ideal=True).reference
    v_b = _v_body(r)
    hs = np.linalg.norm(r.v_n[:, :2], axis=1)
    assert (v_b[:, 0] < -0.2).mean() > 0.10 and (hs < 0.05).sum() * DT >= 10.0
    assert hs.max() <= 1.5 + 1e-9


def test_options_duration_and_outages():
    long = simulate("rover", seed=3, duration_s=500.0, gps_outages=[(100.0, 130.0)])
    assert len(long.imu) == 50000 and long.meta["program"][-1]["t_end_s"] >= 500.0
    assert not ((long.gps.t >= 100.0) & (long.gps.t <= 130.0)).any()
    short = simulate("multirotor", seed=3, duration_s=40.0)
    assert len(short.imu) == 4000 and len(short.gps) == 40


def test_program_validation():
    with pytest.raises(ConfigError, match="MultirotorSegment"):
        MotionProgram("multirotor", (RoverSegment(5.0),))
    with pytest.raises(ConfigError, match="speed_mps"):
        MotionProgram("multirotor", (MultirotorSegment(5.0, speed_mps=-1.0),))
    with pytest.raises(ConfigError, match="pitch_deg"):
        MotionProgram("rover", (RoverSegment(5.0, pitch_deg=40.0),))
    drop = MotionProgram("multirotor", (MultirotorSegment(5.0), MultirotorSegment(1.0, climb_mps=-10.0)),
                         ramp_velocity_s=0.5)
    with pytest.raises(ConfigError, match="thrust"):
        generate_trajectory(drop, lat0=0.6, lon0=0.9, alt0=100.0, rate_hz=50.0)


# --- command line -------------------------------------------------------------------------


@pytest.mark.parametrize("scenario", ["multirotor", "rover"])
def test_cli_simulate_writes_a_native_log_that_reads_back(tmp_path, capsys, scenario):
    from mponav.cli.main import main
    from mponav.io import read_log

    out = tmp_path / scenario
    assert main(["-q", "simulate", scenario, "--out", str(out), "--duration", "30", "--seed", "2"]) == 0
    log = read_log(out)
    ref = simulate(scenario, seed=2, duration_s=30)
    assert log.meta["vehicle"] == scenario and len(log.imu) == 3000 and len(log.gps) == 30
    np.testing.assert_allclose(log.imu.acc_b, ref.imu.acc_b, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(log.reference.v_n, ref.reference.v_n, rtol=1e-9, atol=1e-9)
