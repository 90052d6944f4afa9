"""Peer AHRS adapters (vqf, vqf-offline, fusion, madgwick): frames, units, settings.

Each library's earth frame is checked against a known attitude (static and moving
synthetic logs with exact truth) and the conversions round-trip exactly; the BROAD checks
(a real trial) are in tests/test_bench.py.
"""

from __future__ import annotations

import importlib.util
import math

import numpy as np
import pytest

from mponav.errors import ConfigError
from mponav.estimators import make_estimator, peers
from mponav.evaluation.metrics import broad_metrics
from mponav.log import ImuStream, MagStream, ReferenceStream, SensorLog
from mponav.rotation import (
    C_nb_from_q_wxyz,
    euler_from_q_wxyz,
    q_from_rotvec,
    q_multiply,
    q_normalize,
    q_wxyz_from_euler,
    rotvec_from_q,
    wrap_pi,
)

PEERS = {"vqf": "vqf", "vqf-offline": "vqf", "fusion": "imufusion", "madgwick": "ahrs"}
G = 9.81
M_N = np.array([19.0, 0.0, 42.0])  # µT, NED, magnetic north (|B| ≈ 46 µT, dip ≈ 66°)


def _need(method):
    pkg = PEERS[method]
    if importlib.util.find_spec(pkg) is None:
        pytest.skip(f"peer package '{pkg}' (method {method}) is not installed")


def _angle_deg(q1, q2):
    """Angle of the rotation between two attitudes, degrees."""
    dq = q_multiply(q1, q_normalize(q2) * [1, -1, -1, -1])
    return np.degrees(np.linalg.norm(rotvec_from_q(dq), axis=-1))


# ---- conversions -------------------------------------------------------------------------

def test_earth_frame_quaternions_map_the_axes():
    C = C_nb_from_q_wxyz(peers.Q_NED_FROM_ENU)  # v_NED = C v_ENU
    np.testing.assert_allclose(C @ [1, 0, 0], [0, 1, 0], atol=1e-15)  # east
    np.testing.assert_allclose(C @ [0, 1, 0], [1, 0, 0], atol=1e-15)  # north
    np.testing.assert_allclose(C @ [0, 0, 1], [0, 0, -1], atol=1e-15)  # up
    C = C_nb_from_q_wxyz(peers.Q_NED_FROM_NWU)
    np.testing.assert_allclose(C @ [1, 0, 0], [1, 0, 0], atol=1e-15)  # north
    np.testing.assert_allclose(C @ [0, 1, 0], [0, -1, 0], atol=1e-15)  # west
    np.testing.assert_allclose(C @ [0, 0, 1], [0, 0, -1], atol=1e-15)  # up


@pytest.mark.parametrize("frame", ["ENU", "NWU", "NED"])
@pytest.mark.parametrize("decl_deg", [0.0, 7.5, -12.0])
def test_conversion_round_trip(frame, decl_deg):
    rng = np.random.default_rng(3)
    q = q_normalize(rng.normal(size=(50, 4)))
    d = math.radians(decl_deg)
    back = peers.q_nb_from_peer(peers.q_peer_from_nb(q, frame, d), frame, d)
    np.testing.assert_allclose(_angle_deg(back, q), 0.0, atol=1e-10)


def test_declination_adds_to_heading_only():
    e = np.radians([10.0, -5.0, 40.0])
    q = q_wxyz_from_euler(e)
    q_lib = peers.q_peer_from_nb(q, "NED")
    out = euler_from_q_wxyz(peers.q_nb_from_peer(q_lib, "NED", math.radians(6.0)))
    np.testing.assert_allclose(out, e + [0, 0, math.radians(6.0)], rtol=0, atol=1e-12)


def test_unknown_frame_and_setting_are_errors():
    with pytest.raises(ValueError, match="frame"):
        peers.q_nb_from_peer(np.array([1.0, 0, 0, 0]), "XYZ")
    _need("madgwick")
    with pytest.raises(ConfigError, match="unknown setting"):
        make_estimator("madgwick", beta=0.1)


def test_hold_onto_is_a_zero_order_hold():
    t_src = np.array([0.0, 0.1, 0.2])
    x = np.array([[1.0], [2.0], [3.0]])
    out = peers.hold_onto(t_src, x, np.array([-0.05, 0.0, 0.05, 0.1, 0.19, 0.3]))
    np.testing.assert_array_equal(out[:, 0], [1, 1, 1, 2, 2, 3])


def test_initial_attitude_from_one_sample():
    e = np.radians([25.0, -15.0, 130.0])
    C = C_nb_from_q_wxyz(q_wxyz_from_euler(e))
    q0 = peers.initial_q_nb(C.T @ [0, 0, -G], C.T @ M_N)
    np.testing.assert_allclose(_angle_deg(q0, q_wxyz_from_euler(e)), 0.0, atol=1e-10)


# ---- synthetic logs with exact truth -----------------------------------------------------

def _log_from_truth(q_nb, dt, rng, *, gyro_bias=(0.0, 0.0, 0.0), declination=None, noise=True):
    """IMU, magnetometer and reference from a known attitude sequence: the gyro is the
    exact rotation between consecutive samples (sample k holds the rate over [k, k+1))."""
    n = len(q_nb)
    t = np.arange(n) * dt
    C = C_nb_from_q_wxyz(q_nb)
    dq = q_multiply(q_nb[:-1] * [1, -1, -1, -1], q_nb[1:])
    omega = np.vstack([rotvec_from_q(dq) / dt, np.zeros((1, 3))])
    omega[-1] = omega[-2]
    acc = np.einsum("nji,j->ni", C, np.array([0.0, 0.0, -G]))
    mag = np.einsum("nji,j->ni", C, M_N)
    if noise:
        omega = omega + rng.normal(0, math.radians(0.1), omega.shape)
        acc = acc + rng.normal(0, 0.02, acc.shape)
        mag = mag + rng.normal(0, 0.2, mag.shape)
    meta = {"heading_reference": "magnetic"}
    q_ref = q_nb
    if declination is not None:
        meta = {"declination_rad": declination}
        q_ref = q_multiply(q_from_rotvec(np.array([0, 0, declination])), q_nb)
    return SensorLog(imu=ImuStream(t, omega + np.asarray(gyro_bias), acc),
                     mag=MagStream(t, mag, "uT"),
                     reference=ReferenceStream(t, q_ref, valid=np.ones(n, bool)), meta=meta)


@pytest.mark.parametrize("method", list(PEERS))
def test_static_tilted_yawed_attitude(method):
    """A static attitude with roll, pitch and yaw all non-zero: wrong axes or a wrong earth
    frame give errors of tens of degrees."""
    _need(method)
    e = np.radians([-20.0, 10.0, 30.0])
    q = np.tile(q_wxyz_from_euler(e), (3000, 1))
    log = _log_from_truth(q, 0.01, np.random.default_rng(0))
    est = make_estimator(method).run(log)
    assert est.q_wxyz.shape == (3000, 4) and est.method == method
    assert _angle_deg(est.q_wxyz[-1], q[-1]) < 0.5


def _moving_truth(n=6000, dt=0.01):
    t = np.arange(n) * dt
    e = np.column_stack([
        np.radians(25.0) * np.sin(2 * np.pi * 0.21 * t),
        np.radians(15.0) * np.sin(2 * np.pi * 0.13 * t + 1.0),
        np.radians(70.0) * np.sin(2 * np.pi * 0.05 * t),
    ])
    return q_wxyz_from_euler(e)


@pytest.mark.parametrize("method", list(PEERS))
def test_moving_log_with_known_truth(method):
    """60 s of rotation (rates up to ~40°/s), noisy sensors, a small gyro bias: sane errors."""
    _need(method)
    q = _moving_truth()
    log = _log_from_truth(q, 0.01, np.random.default_rng(1),
                          gyro_bias=np.radians([0.05, -0.05, 0.03]))
    est = make_estimator(method).run(log)
    r = broad_metrics(est, log.reference, skip_s=5.0)  # Fusion ramps its gain over 3 s
    assert r["inclination_rmse_deg"] < 2.0, r
    assert r["heading_rmse_deg"] < 3.0, r


@pytest.mark.parametrize("method", list(PEERS))
def test_declination_from_the_log_turns_magnetic_into_true_heading(method):
    _need(method)
    q = np.tile(q_wxyz_from_euler(np.radians([5.0, -8.0, 100.0])), (2000, 1))
    log = _log_from_truth(q, 0.01, np.random.default_rng(2), declination=math.radians(12.0))
    est = make_estimator(method).run(log)
    yaw = math.degrees(euler_from_q_wxyz(est.q_wxyz[-1])[2])
    assert abs(wrap_pi(math.radians(yaw - 112.0))) < math.radians(0.5)
    assert any("declination" in n for n in est.info["notes"])


@pytest.mark.parametrize("method", list(PEERS))
def test_without_magnetometer_runs_the_6d_variant(method):
    _need(method)
    q = np.tile(q_wxyz_from_euler(np.radians([12.0, -7.0, 0.0])), (1500, 1))
    log = _log_from_truth(q, 0.01, np.random.default_rng(4))
    log.mag = None
    est = make_estimator(method).run(log)
    r = euler_from_q_wxyz(est.q_wxyz[-1])
    np.testing.assert_allclose(np.degrees(r[:2]), [12.0, -7.0], atol=0.5)
    assert any("no magnetometer" in n for n in est.info["notes"])


def test_magnetometer_at_a_lower_rate_is_held_onto_the_imu_times():
    _need("vqf")
    q = np.tile(q_wxyz_from_euler(np.radians([3.0, 4.0, -60.0])), (3000, 1))
    log = _log_from_truth(q, 0.01, np.random.default_rng(5))
    log.mag = MagStream(log.mag.t[::10], log.mag.mag_b[::10], "uT")  # 10 Hz
    x = peers.peer_inputs(log)
    assert x.mag_b.shape == (3000, 3)
    np.testing.assert_array_equal(x.mag_b[10:20], np.repeat(log.mag.mag_b[1:2], 10, axis=0))
    est = make_estimator("vqf").run(log)
    assert _angle_deg(est.q_wxyz[-1], q[-1]) < 0.5


def test_fusion_settings_are_set_as_attributes_in_ned():
    _need("fusion")
    import imufusion

    s = make_estimator("fusion").ahrs_settings(200.0)
    assert s.convention == imufusion.CONVENTION_NED
    assert (s.sample_rate, s.gain, s.acceleration_rejection, s.magnetic_rejection,
            s.rejection_timeout) == (200.0, 0.5, 10.0, 10.0, 5.0)


def test_fusion_gets_deg_per_s_and_g():
    """Wrong units (rad/s or m/s²) would make Fusion's rejection and integration wrong:
    a 30°/s yaw turn must come out as 30°/s."""
    _need("fusion")
    n, dt = 1000, 0.01
    yaw = np.radians(30.0) * np.arange(n) * dt
    q = q_wxyz_from_euler(np.column_stack([np.zeros(n), np.zeros(n), yaw]))
    log = _log_from_truth(q, dt, np.random.default_rng(6), noise=False)
    est = make_estimator("fusion", gyro_bias=False).run(log)
    got = np.unwrap(euler_from_q_wxyz(est.q_wxyz)[:, 2])
    rate = np.degrees(np.polyfit(log.imu.t[400:], got[400:], 1)[0])
    assert abs(rate - 30.0) < 0.3
