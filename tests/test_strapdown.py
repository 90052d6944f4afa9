"""Strapdown mechanisation: numba twins of the Earth model, kernel vs NumPy reference,
closed-form cases (stationary on the rotating Earth, constant velocity along a meridian,
Schuler oscillation of an accelerometer bias) and the simulator's ideal IMU."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from mponav import earth
from mponav.models.strapdown import (
    gravity_nb,
    make_nav,
    radii_nb,
    strapdown_reference,
    strapdown_run,
)
from mponav.rotation import q_conjugate, q_multiply, rotvec_from_q
from mponav.sim import simulate


def test_numba_earth_twins_match_earth_module():
    rng = np.random.default_rng(0)
    for lat, alt in zip(rng.uniform(-1.5, 1.5, 20), rng.uniform(-100, 5000, 20)):
        R_N, R_E = earth.radii(lat)
        np.testing.assert_allclose(radii_nb(lat), (R_N, R_E), rtol=1e-14)
        np.testing.assert_allclose(gravity_nb(lat, alt), earth.gravity(lat, alt), rtol=1e-14)


@pytest.fixture(scope="module")
def ideal_car():
    return simulate("car", seed=0, duration_s=120.0, ideal=True)


def _nav0(ref):
    return make_nav(ref.lat[0], ref.lon[0], ref.alt[0], ref.v_n[0], ref.q_wxyz[0])


def test_kernel_equals_numpy_reference(ideal_car):
    log = ideal_car
    rng = np.random.default_rng(1)
    n = 400
    gyr = log.imu.gyr_b[:n] + rng.normal(0, 1e-3, (n, 3))
    acc = log.imu.acc_b[:n] + rng.normal(0, 1e-2, (n, 3))
    a = strapdown_run(_nav0(log.reference), log.imu.t[:n], gyr, acc)
    b = strapdown_reference(_nav0(log.reference), log.imu.t[:n], gyr, acc)
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


def test_reproduces_simulator_truth_with_ideal_sensors(ideal_car):
    log, ref = ideal_car, ideal_car.reference
    out = strapdown_run(_nav0(ref), log.imu.t, log.imu.gyr_b, log.imu.acc_b)
    R_N, R_E = earth.radii(ref.lat)
    dn = (out[:, 0] - ref.lat) * R_N
    de = (out[:, 1] - ref.lon) * R_E * np.cos(ref.lat)
    assert np.abs(dn).max() < 1e-4 and np.abs(de).max() < 1e-4  # m, over 120 s of driving
    assert np.abs(out[:, 2] - ref.alt).max() < 1e-4
    assert np.abs(out[:, 3:6] - ref.v_n).max() < 1e-6
    att = np.linalg.norm(rotvec_from_q(q_multiply(out[:, 6:10], q_conjugate(ref.q_wxyz))), axis=1)
    assert att.max() < 1e-10


def _stationary_imu(lat, alt, n):
    """Level, north-aligned and still: the gyro reads the Earth rate, the accelerometer
    the negative of normal gravity."""
    w = earth.omega_ie_n(lat)
    f = -earth.gravity_n(lat, alt)
    return np.tile(w, (n, 1)), np.tile(f, (n, 1))


def test_stationary_level_aligned_stays_put():
    lat, lon, alt = math.radians(35.7), math.radians(51.4), 1200.0
    n, dt = 60001, 0.01  # 600 s
    gyr, acc = _stationary_imu(lat, alt, n)
    t = np.arange(n) * dt
    out = strapdown_run(make_nav(lat, lon, alt, [0, 0, 0], [1, 0, 0, 0]), t, gyr, acc)
    R_N, _ = earth.radii(lat)
    assert np.abs(out[:, 0] - lat).max() * R_N < 1e-8
    assert np.abs(out[:, 2] - alt).max() < 1e-8
    assert np.abs(out[:, 3:6]).max() < 1e-10
    assert np.abs(rotvec_from_q(out[-1, 6:10])).max() < 1e-12


def test_accelerometer_bias_gives_schuler_oscillation():
    """At the equator (no Foucault coupling) a north accelerometer bias b on a level
    platform gives δp_N(t) = b/ω_s² (1 − cos ω_s t), ω_s = √(g/(R_N+h)); the vertical
    channel is held by giving it no error."""
    lat, lon, alt = 0.0, 0.3, 0.0
    n, dt = 120001, 0.01  # 1200 s, a quarter of a Schuler period
    gyr, acc = _stationary_imu(lat, alt, n)
    b = 1e-3
    acc[:, 0] += b
    t = np.arange(n) * dt
    out = strapdown_run(make_nav(lat, lon, alt, [0, 0, 0], [1, 0, 0, 0]), t, gyr, acc)
    R_N, _ = earth.radii(lat)
    ws = math.sqrt(earth.gravity(lat, alt) / R_N)
    expected = b / ws**2 * (1 - np.cos(ws * t))
    dn = (out[:, 0] - lat) * R_N
    # second-order terms: (δp/R) relative, and the vertical coupling, both < 1e-4
    np.testing.assert_allclose(dn[::1000], expected[::1000], rtol=1e-3, atol=1e-4)
    assert expected[-1] > 100  # a real test: hundreds of metres


def test_constant_velocity_along_meridian():
    lat0, lon0, alt, vN = math.radians(35.0), math.radians(51.0), 500.0, 30.0
    n, dt = 30001, 0.01
    t = np.arange(n) * dt
    sol = solve_ivp(lambda _, y: [vN / (earth.radii(y[0])[0] + alt)], (0, t[-1]), [lat0],
                    t_eval=t, rtol=1e-13, atol=1e-15, method="DOP853")
    lat = sol.y[0]
    v = np.array([vN, 0.0, 0.0])
    # body = NED throughout: the gyro sees the Earth and transport rates, the accelerometer
    # the Coriolis/transport acceleration minus gravity (mid-interval, as the simulator)
    gyr = earth.omega_ie_n(lat[:-1]) + earth.omega_en_n(lat[:-1], alt, v)
    lm = 0.5 * (lat[:-1] + lat[1:])
    rate = 2 * earth.omega_ie_n(lm) + earth.omega_en_n(lm, alt, v)
    acc = np.cross(rate, v) - earth.gravity_n(lm, alt)
    out = strapdown_run(make_nav(lat0, lon0, alt, v, [1, 0, 0, 0]), t, gyr, acc)
    R_N, _ = earth.radii(lat)
    assert np.abs((out[:, 0] - lat) * R_N).max() < 1e-4  # m over 9 km
    assert np.abs(out[:, 1] - lon0).max() < 1e-12
    assert np.abs(out[:, 2] - alt).max() < 1e-6
    assert np.abs(out[:, 3:6] - v).max() < 1e-7
    assert np.abs(rotvec_from_q(out[:, 6:10])).max() < 1e-9
