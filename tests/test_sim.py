"""Simulator: determinism, rates, physics of the ideal IMU, sensor error statistics."""

import json
import math
import time

import numpy as np
import pytest

from mponav import earth
from mponav.errors import ConfigError
from mponav.log import sanitize
from mponav.rotation import C_nb_from_q_wxyz, q_conjugate, q_multiply, rotvec_from_q
from mponav.sim import (
    GpsErrorModel,
    ImuErrorModel,
    MagErrorModel,
    MotionProgram,
    Segment,
    generate_trajectory,
    simulate,
)
from mponav.sim.sensors import gauss_markov
from mponav.sim.trajectory import smooth_command

DEG = np.pi / 180


@pytest.fixture(scope="module")
def logs():
    return {
        (sc, kind): simulate(sc, seed=0, ideal=(kind == "ideal"))
        for sc in ("car", "flight")
        for kind in ("ideal", "default")
    }


def _streams(log):
    r = log.reference
    return {
        "gyr": log.imu.gyr_b, "acc": log.imu.acc_b, "mag": log.mag.mag_b,
        "gps_lat": log.gps.lat, "gps_v": log.gps.v_n, "q": r.q_wxyz, "lat": r.lat, "v": r.v_n,
    }


# --- determinism, shapes, rates, metadata ------------------------------------------------


@pytest.mark.parametrize("scenario", ["car", "flight"])
def test_deterministic_for_a_seed_and_different_across_seeds(scenario):
    a, b, c = (simulate(scenario, seed=s, duration_s=60) for s in (7, 7, 8))
    for name, x in _streams(a).items():
        y, z = _streams(b)[name], _streams(c)[name]
        assert x.tobytes() == y.tobytes(), name
        if name not in ("q", "lat", "v"):  # the truth does not depend on the seed
            assert not np.array_equal(x, z), name
    assert json.dumps(a.meta) == json.dumps(b.meta)
    d = simulate(scenario, rng=np.random.default_rng(7), duration_s=60)
    assert d.imu.gyr_b.tobytes() == a.imu.gyr_b.tobytes()
    assert d.meta["seed"] is None and a.meta["seed"] == 7


def test_scenarios_are_distinct(logs):
    car, flight = logs["car", "default"], logs["flight", "default"]
    assert car.meta["scenario"] == "car" and flight.meta["scenario"] == "flight"
    assert car.meta["vehicle"] == "car" and flight.meta["vehicle"] == "aircraft"
    assert car.name != flight.name
    assert not np.array_equal(car.reference.q_wxyz, flight.reference.q_wxyz)


@pytest.mark.parametrize("scenario", ["car", "flight"])
def test_shapes_rates_and_meta(logs, scenario):
    log = logs[scenario, "default"]
    assert len(log.imu) == 30000 and log.imu.gyr_b.shape == (30000, 3)
    np.testing.assert_allclose(np.diff(log.imu.t), 0.01, rtol=1e-9)
    np.testing.assert_allclose(np.diff(log.mag.t), 0.02, rtol=1e-9)
    np.testing.assert_allclose(np.diff(log.gps.t), 1.0, rtol=1e-12)
    assert len(log.mag) == 15000 and len(log.gps) == 300
    assert log.imu_rate_hz == pytest.approx(100.0)
    r = log.reference
    assert len(r) == len(log.imu) and r.has_position and r.v_n.shape == (30000, 3)
    np.testing.assert_array_equal(r.t, log.imu.t)
    np.testing.assert_allclose(np.linalg.norm(r.q_wxyz, axis=1), 1.0, atol=1e-14)
    m = log.meta
    json.dumps(m)  # serialisable
    assert m["source"] == "mponav-sim" and m["seed"] == 0 and m["units"]["mag"] == "uT"
    assert m["frames"]["nav"] == "NED" and m["frames"]["body"] == "FRD"
    assert m["date"] == "2025-06-01" and m["duration_s"] == 300.0
    assert {"lat_deg", "lon_deg", "alt_m"} <= set(m["start"])
    assert r.lat[0] == pytest.approx(math.radians(m["start"]["lat_deg"]), abs=1e-15)
    assert m["imu_model"]["gyro_arw_dps_per_sqrt_h"] == 2.0
    t = m["truth"]
    assert t["mag_hard_iron_uT"] == [8.0, -5.0, 4.0]
    assert t["declination_rad"] == m["declination_rad"]
    sanitize(log)
    assert log.meta["skipped_samples"] == {}


def test_duration_and_rates_are_configurable():
    short = simulate("flight", duration_s=42.5, imu_rate_hz=200.0, mag_rate_hz=100.0)
    assert len(short.imu) == 8500 and len(short.mag) == 4250 and len(short.gps) == 43
    long = simulate("car", duration_s=500.0)
    assert len(long.imu) == 50000
    assert long.meta["program"][-1]["t_end_s"] >= 500.0
    with pytest.raises(ConfigError, match="mag_rate_hz"):
        simulate("car", mag_rate_hz=30.0, duration_s=10)
    with pytest.raises(ConfigError, match="scenario"):
        simulate("boat")
    with pytest.raises(ConfigError, match="gps_outages"):
        simulate("car", gps_outages=[(20.0, 10.0)])


def test_fast():
    t0 = time.perf_counter()
    simulate("flight", seed=3)
    assert time.perf_counter() - t0 < 3.0


# --- trajectory ---------------------------------------------------------------------------


def test_smooth_command_integral_and_rate_match_numerics():
    t = np.linspace(-2.0, 30.0, 64001)
    b = [0.0, 5.0, 6.0, 20.0, 30.0]
    v, integ, rate = smooth_command(t, b, [1.0, -2.0, 3.5, 0.5], 2.5)
    from scipy.integrate import cumulative_trapezoid

    i0 = np.searchsorted(t, 0.0)
    num = cumulative_trapezoid(v, t, initial=0.0)
    np.testing.assert_allclose(integ - integ[i0], num - num[i0], atol=1e-7)
    np.testing.assert_allclose(rate[1:-1], (v[2:] - v[:-2]) / (t[2:] - t[:-2]), atol=1e-5)
    assert v[np.searchsorted(t, 12.0)] == pytest.approx(3.5, abs=1e-15)


def test_program_commands_are_exact_and_validated():
    prog = MotionProgram(
        "car",
        (Segment(5, accel_mps2=2.0), Segment(9, yaw_rate_dps=10.0), Segment(4, accel_mps2=-2.5),
         Segment(5)),
    )
    tr = generate_trajectory(prog, lat0=0.6, lon0=0.9, alt0=100.0, rate_hz=50.0)
    k = lambda ts: round(ts * 50)
    assert tr.speed[k(8)] == pytest.approx(10.0, abs=1e-12)
    assert tr.yaw_unwrapped[k(17)] == pytest.approx(90 * DEG, abs=1e-12)
    assert (tr.speed[k(20):] == 0.0).all()
    assert (tr.speed >= 0).all()
    with pytest.raises(ConfigError, match="negative"):
        generate_trajectory(MotionProgram("car", (Segment(5, accel_mps2=-1.0),)),
                            lat0=0.6, lon0=0.9, alt0=0.0, rate_hz=10.0)
    with pytest.raises(ConfigError, match="bank_deg"):
        MotionProgram("car", (Segment(5, bank_deg=10.0),))
    with pytest.raises(ConfigError, match="yaw_rate_dps"):
        MotionProgram("aircraft", (Segment(5, yaw_rate_dps=10.0),))
    with pytest.raises(ConfigError, match="banks"):
        generate_trajectory(MotionProgram("aircraft", (Segment(5, bank_deg=20.0),)),
                            lat0=0.6, lon0=0.9, alt0=0.0, rate_hz=10.0)
    with pytest.raises(ConfigError, match="duration_s"):
        MotionProgram("car", (Segment(0.0),))


def test_car_covers_full_circle_with_stops(logs):
    r = logs["car", "ideal"].reference
    yaw = r.euler()[:, 2]
    counts, _ = np.histogram(yaw, bins=36, range=(-np.pi, np.pi))
    assert (counts > 0).all()
    assert np.ptp(np.unwrap(yaw)) >= 2 * np.pi
    speed = np.linalg.norm(r.v_n, axis=1)
    assert (speed[r.t < 10.0] == 0).all()
    moving_then_stopped = (speed[(r.t > 150) & (r.t < 170)] == 0).any()
    assert moving_then_stopped and 24.9 < speed.max() <= 25.0 + 1e-9
    roll = r.euler()[:, 0]
    assert np.abs(roll).max() < 3 * DEG


def test_flight_bank_and_roll_rate(logs):
    log = logs["flight", "ideal"]
    e = log.reference.euler()
    assert np.abs(e[:, 0]).max() > 30 * DEG
    roll_rate = np.diff(e[:, 0]) / 0.01
    assert np.abs(roll_rate).max() > 30 * DEG
    assert np.abs(log.imu.gyr_b[:, 0]).max() > 30 * DEG
    assert log.reference.alt.max() - log.reference.alt[0] > 150.0


# --- ideal IMU ----------------------------------------------------------------------------


def _rotate_inv(q, v):
    """C_bn v for a unit quaternion q (body→NED), scalar code for speed in loops."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 (q_vec × v) with q conjugated
    tx, ty, tz = 2 * (-y * vz + z * vy), 2 * (-z * vx + x * vz), 2 * (-x * vy + y * vx)
    return (vx + w * tx + (-y * tz + z * ty), vy + w * ty + (-z * tx + x * tz), vz + w * tz + (-x * ty + y * tx))


def _qmul_exp(q, th):
    w, x, y, z = q
    a = math.sqrt(th[0] ** 2 + th[1] ** 2 + th[2] ** 2)
    k = 0.5 - a * a / 48.0 if a < 1e-4 else math.sin(0.5 * a) / a
    c = math.cos(0.5 * a)
    bx, by, bz = k * th[0], k * th[1], k * th[2]
    out = (w * c - x * bx - y * by - z * bz, w * bx + x * c + y * bz - z * by,
           w * by - x * bz + y * c + z * bx, w * bz + x * by - y * bx + z * c)
    n = math.sqrt(sum(o * o for o in out))
    return tuple(o / n for o in out)


@pytest.mark.parametrize("scenario", ["car", "flight"])
def test_strapdown_of_ideal_gyro_reproduces_attitude(logs, scenario):
    log = logs[scenario, "ideal"]
    r, dt = log.reference, 0.01
    w_in = earth.omega_ie_n(r.lat) + earth.omega_en_n(r.lat, r.alt, r.v_n)
    gyr = log.imu.gyr_b.tolist()
    w_in = w_in.tolist()
    q = tuple(r.q_wxyz[0])
    out = np.empty_like(r.q_wxyz)
    for k in range(len(gyr)):
        out[k] = q
        c = _rotate_inv(q, w_in[k])
        q = _qmul_exp(q, [(gyr[k][i] - c[i]) * dt for i in range(3)])
    err = np.linalg.norm(rotvec_from_q(q_multiply(q_conjugate(r.q_wxyz), out)), axis=1)
    assert err.max() < 1e-6


@pytest.mark.parametrize("scenario", ["car", "flight"])
def test_specific_force_reproduces_velocity_and_position(logs, scenario):
    """Independent first-order mechanisation: C_nb(q_k)(I + ½[θ×]) f plus gravity/Coriolis."""
    log = logs[scenario, "ideal"]
    r, dt = log.reference, 0.01
    n = len(r)
    lat_m, alt_m = 0.5 * (r.lat[1:] + r.lat[:-1]), 0.5 * (r.alt[1:] + r.alt[:-1])
    v = r.v_n
    theta = dt * (log.imu.gyr_b[:-1] - np.einsum(
        "nji,nj->ni", C_nb_from_q_wxyz(r.q_wxyz[:-1]),
        earth.omega_ie_n(r.lat[:-1]) + earth.omega_en_n(r.lat[:-1], r.alt[:-1], v[:-1])))
    f = log.imu.acc_b[:-1]
    f_n = np.einsum("nij,nj->ni", C_nb_from_q_wxyz(r.q_wxyz[:-1]), f + 0.5 * np.cross(theta, f))
    v_mid = 0.5 * (v[1:] + v[:-1])
    cor = np.cross(2 * earth.omega_ie_n(lat_m) + earth.omega_en_n(lat_m, alt_m, v_mid), v_mid)
    dv = dt * (f_n + earth.gravity_n(lat_m, alt_m) - cor)
    v_rec = np.vstack([v[:1], v[0] + np.cumsum(dv, axis=0)])
    assert len(v_rec) == n
    assert np.abs(v_rec - v).max() < 0.005  # flight: 7e-4 m/s (second order in the roll rate)
    # The true position is the integral of the true velocity (curvilinear rates at mid-step).
    dlat, dlon, dalt = earth.lla_rate(lat_m, alt_m, v_mid)
    np.testing.assert_allclose(np.diff(r.lat) / dt, dlat, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.diff(r.lon) / dt, dlon, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.diff(r.alt) / dt, dalt, rtol=0, atol=1e-9)


def test_ideal_imu_at_rest_is_gravity_and_earth_rate(logs):
    for sc in ("car", "flight"):
        log = logs[sc, "ideal"]
        r = log.reference
        rest = np.flatnonzero(r.t < 10.0)
        g = earth.gravity(r.lat[rest], r.alt[rest])
        np.testing.assert_allclose(np.linalg.norm(log.imu.acc_b[rest], axis=1), g, rtol=1e-12)
        C_bn = C_nb_from_q_wxyz(r.q_wxyz[rest]).swapaxes(-1, -2)
        np.testing.assert_allclose(
            log.imu.acc_b[rest], -np.einsum("nij,nj->ni", C_bn, earth.gravity_n(r.lat[rest], r.alt[rest])),
            atol=1e-11)
        w_ie_b = np.einsum("nij,nj->ni", C_bn, earth.omega_ie_n(r.lat[rest]))
        np.testing.assert_allclose(log.imu.gyr_b[rest], w_ie_b, atol=1e-15)


def test_flight_turns_are_coordinated(logs):
    """Zero sideslip: lateral specific force only from Earth-rate terms (2Ω V ≈ 7e-3 m/s²);
    level flight: f_z = −g / cos φ (φ at mid-interval, where f is resolved)."""
    log = logs["flight", "ideal"]
    r, f = log.reference, log.imu.acc_b
    assert np.abs(f[:, 1]).max() < 0.01
    e = r.euler()
    pitch_mid = 0.5 * (e[1:, 1] + e[:-1, 1])
    level = np.flatnonzero((np.abs(e[1:, 1]) < 1e-12) & (np.abs(e[:-1, 1]) < 1e-12)
                           & (np.abs(pitch_mid) < 1e-12))
    roll_mid = 0.5 * (e[level, 0] + e[level + 1, 0])
    g = earth.gravity(r.lat[level], r.alt[level])
    np.testing.assert_allclose(f[level, 2], -g / np.cos(roll_mid), atol=0.01)
    assert np.abs(roll_mid).max() > 40 * DEG


def test_gyro_in_steady_turn_matches_euler_kinematics(logs):
    """Steady level turn: ω_nb = ψ' [−sin θ, sin φ cos θ, cos φ cos θ] with ψ' = g tan φ / V."""
    log = logs["flight", "ideal"]
    seg = next(s for s in log.meta["program"] if s["label"].startswith("left turn 360"))
    r = log.reference
    k = np.flatnonzero((r.t > seg["t_start_s"] + 2) & (r.t < seg["t_end_s"] - 2))
    C_bn = C_nb_from_q_wxyz(r.q_wxyz[k]).swapaxes(-1, -2)
    w_in = earth.omega_ie_n(r.lat[k]) + earth.omega_en_n(r.lat[k], r.alt[k], r.v_n[k])
    w_nb = log.imu.gyr_b[k] - np.einsum("nij,nj->ni", C_bn, w_in)
    phi = r.euler()[k, 0]
    V = np.linalg.norm(r.v_n[k], axis=1)
    psi_dot = earth.gravity(r.lat[0], r.alt[k]) * np.tan(phi) / V
    expected = psi_dot[:, None] * np.stack([0 * phi, np.sin(phi), np.cos(phi)], -1)
    np.testing.assert_allclose(w_nb, expected, atol=1e-9)
    assert phi.mean() == pytest.approx(-45 * DEG, abs=1e-12)


# --- IMU errors ---------------------------------------------------------------------------


def test_gauss_markov_statistics():
    rng = np.random.default_rng(11)
    tau, dt, sigma = 1.0, 0.01, 2.0
    x = gauss_markov(200000, dt, sigma, tau, rng, dim=1)[:, 0]
    assert x.std() == pytest.approx(sigma, rel=0.1)
    lag = 100  # one correlation time: autocorrelation e^-1
    rho = np.corrcoef(x[:-lag], x[lag:])[0, 1]
    assert rho == pytest.approx(np.exp(-1.0), abs=0.05)


def test_error_model_units_and_ideal():
    ideal = ImuErrorModel.ideal()
    assert ideal.gyro_arw_dps_per_sqrt_h == 0 and ideal.gyro_bias_corr_time_s == 100.0
    with pytest.raises(ConfigError, match="gyro_arw"):
        ImuErrorModel(gyro_arw_dps_per_sqrt_h=-1.0)
    with pytest.raises(ConfigError, match="soft_iron"):
        MagErrorModel(soft_iron=((1, 0.2, 0), (0, 1, 0), (0, 0, 1)))


def test_imu_errors_follow_the_recorded_truth(logs):
    """measured − (M ideal + b(t)) is white noise of the stated σ; at rest the gyro is earth
    rate + bias and the accelerometer −g + bias."""
    for sc in ("car", "flight"):
        noisy, ideal = logs[sc, "default"], logs[sc, "ideal"]
        tr = noisy.meta["truth"]
        t = noisy.imu.t
        for name, y, x, sig in (
            ("gyro", noisy.imu.gyr_b, ideal.imu.gyr_b, tr["gyro_noise_sigma_rps"]),
            ("acc", noisy.imu.acc_b, ideal.imu.acc_b, tr["acc_noise_sigma_mps2"]),
        ):
            M = np.array(tr[f"{name}_M"])
            b1 = np.array(tr[f"{name}_bias_rps" if name == "gyro" else "acc_bias_mps2"])
            b = np.stack([np.interp(t, tr["bias_t_s"], b1[:, i]) for i in range(3)], -1)
            res = y - x @ M.T - b
            assert res.std(axis=0) == pytest.approx([sig] * 3, rel=0.03), name
            rest = t < 10.0
            n_rest = rest.sum()
            np.testing.assert_allclose(res[rest].mean(axis=0), 0.0, atol=5 * sig / np.sqrt(n_rest))
        g_deg = np.degrees(np.abs(np.array(tr["gyro_bias_turn_on_rps"])))
        assert (g_deg < 1.0).all() and (g_deg > 0).any()
    # The stated ARW: 2 °/√h at 100 Hz is 0.333 °/s per sample.
    assert math.degrees(logs["car", "default"].meta["truth"]["gyro_noise_sigma_rps"]) == pytest.approx(
        2.0 / 60 * 10, rel=1e-12)


# --- magnetometer -------------------------------------------------------------------------


@pytest.mark.parametrize("scenario", ["car", "flight"])
def test_magnetometer_field(logs, scenario):
    from pygeomag import GeoMag

    log = logs[scenario, "ideal"]
    m = log.meta
    res = GeoMag(base_year=2025).calculate(
        glat=m["start"]["lat_deg"], glon=m["start"]["lon_deg"], alt=m["start"]["alt_m"] / 1000, time=2025.413)
    norm_wmm = res.f / 1000.0
    assert m["truth"]["mag_field_norm_uT"] == pytest.approx(norm_wmm, rel=1e-6)
    np.testing.assert_allclose(np.linalg.norm(log.mag.mag_b, axis=1), norm_wmm, rtol=1e-6)
    # Rotated back to NED the reading is the WMM vector, whose azimuth is the declination.
    k = np.searchsorted(log.reference.t, log.mag.t)
    m_n = np.einsum("nij,nj->ni", C_nb_from_q_wxyz(log.reference.q_wxyz[k]), log.mag.mag_b)
    np.testing.assert_allclose(m_n, np.tile(m["truth"]["mag_field_n_uT"], (len(k), 1)), atol=1e-10)
    assert math.atan2(m_n[0, 1], m_n[0, 0]) == pytest.approx(m["declination_rad"], abs=1e-12)
    assert m["declination_rad"] == pytest.approx(math.radians(res.d), abs=1e-4)

    noisy = logs[scenario, "default"]
    S = np.array(noisy.meta["truth"]["mag_soft_iron"])
    h = np.array(noisy.meta["truth"]["mag_hard_iron_uT"])
    assert np.abs(np.linalg.norm(noisy.mag.mag_b, axis=1) - norm_wmm).max() > 3.0  # distorted
    cal = np.linalg.solve(S, (noisy.mag.mag_b - h).T).T
    res_cal = cal - log.mag.mag_b
    assert res_cal.std(axis=0) == pytest.approx(0.3 * np.abs(np.diag(np.linalg.inv(S))), rel=0.05)


# --- GPS ----------------------------------------------------------------------------------


def test_gps_noise_and_derived_columns(logs):
    gps, r = logs["car", "default"].gps, logs["car", "default"].reference
    k = np.searchsorted(r.t, gps.t)
    R_N, R_E = earth.radii(r.lat[k])
    e_n = (gps.lat - r.lat[k]) * (R_N + r.alt[k])
    e_e = (gps.lon - r.lon[k]) * (R_E + r.alt[k]) * np.cos(r.lat[k])
    e_u = gps.alt - r.alt[k]
    # 300 fixes: the sample σ is within ±15 % of the stated σ with > 99.9 % probability.
    assert e_n.std() == pytest.approx(2.5, rel=0.15) and e_e.std() == pytest.approx(2.5, rel=0.15)
    assert e_u.std() == pytest.approx(5.0, rel=0.15)
    assert (gps.v_n - r.v_n[k]).std() == pytest.approx(0.1, rel=0.1)
    np.testing.assert_allclose(gps.extra["speed"], np.hypot(gps.v_n[:, 0], gps.v_n[:, 1]), rtol=1e-15)
    np.testing.assert_allclose(gps.extra["course"], np.arctan2(gps.v_n[:, 1], gps.v_n[:, 0]), rtol=1e-15)
    ideal = logs["car", "ideal"].gps
    np.testing.assert_array_equal(ideal.lat, r.lat[k])
    moving = np.linalg.norm(r.v_n[k, :2], axis=1) > 1
    d_course = np.angle(np.exp(1j * (ideal.extra["course"][moving] - r.euler()[k[moving], 2])))
    np.testing.assert_allclose(d_course, 0.0, atol=1e-12)  # no sideslip: course = heading


def test_gps_outages_and_gauss_markov():
    outages = [(50.0, 80.5), (200.0, 210.0)]
    a = simulate("car", seed=1, duration_s=240)
    b = simulate("car", seed=1, duration_s=240, gps_outages=outages)
    for t0, t1 in outages:
        assert not ((b.gps.t >= t0) & (b.gps.t <= t1)).any()
    assert len(b.gps) == len(a.gps) - 31 - 11
    keep = np.isin(a.gps.t, b.gps.t)
    np.testing.assert_array_equal(a.gps.lat[keep], b.gps.lat)
    np.testing.assert_array_equal(a.imu.gyr_b, b.imu.gyr_b)
    assert b.meta["gps_outages"] == [[50.0, 80.5], [200.0, 210.0]]
    # A slowly varying error: consecutive errors are strongly correlated.
    c = simulate("car", seed=1, duration_s=240, gps_errors=GpsErrorModel(
        horizontal_sigma_m=0.0, vertical_sigma_m=0.0, gm_horizontal_sigma_m=3.0, gm_corr_time_s=60.0))
    e = (c.gps.lat - c.reference.lat[np.searchsorted(c.reference.t, c.gps.t)]) * earth.A
    assert np.corrcoef(e[:-1], e[1:])[0, 1] > 0.9
