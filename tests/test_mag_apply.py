"""A harmonic calibration applied to magnetometer vectors (offline and online), the tilt
estimate it uses, and the estimators' dispatch of ``mag_cal`` (prepare_run)."""

import copy
import math

import numpy as np
import pytest

from mponav.calibration import HarmonicCalibration, magnetic_heading
from mponav.calibration.apply import (
    TiltEstimate,
    apply_harmonic_to_log,
    harmonic_pairs_from_log,
    harmonic_rotate,
    online_harmonic_log,
    tilt_from_imu,
)
from mponav.errors import ConfigError
from mponav.estimators.ahrs_core import AhrsParams
from mponav.estimators.common import (
    CALIBRATED_MAG_SIGMA_RAD,
    apply_mag_cal,
    calibrated_log,
    prepare_run,
)
from mponav.log import GpsStream, ImuStream, MagStream, SensorLog
from mponav.rotation import C_nb_from_euler, wrap_pi

X_CAL = [0.05, 0.24, -0.11, 0.09, 0.035]  # A..E (rad), the size the simulated car needs
G = 9.80665


def _random_case(rng, n=500):
    euler = np.column_stack([rng.uniform(-1.2, 1.2, n), rng.uniform(-1.2, 1.2, n),
                             rng.uniform(-np.pi, np.pi, n)])
    m_n = np.array([21.0, 1.5, 40.0])
    m_b = np.einsum("nji,j->ni", C_nb_from_euler(euler), m_n)  # C_nbᵀ m_n
    return euler, m_b


def test_rotated_reading_has_the_corrected_heading_exactly():
    rng = np.random.default_rng(0)
    euler, m_b = _random_case(rng)
    cal = HarmonicCalibration.from_coefficients(X_CAL)
    roll, pitch = euler[:, 0], euler[:, 1]
    psi = magnetic_heading(m_b, roll, pitch)
    out = harmonic_rotate(m_b, roll, pitch, cal.correction(psi))
    np.testing.assert_allclose(wrap_pi(magnetic_heading(out, roll, pitch) - cal.apply(psi)), 0.0,
                               atol=1e-12)
    # a rotation about the vertical: norm and dip (levelled vertical component) unchanged
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), np.linalg.norm(m_b, axis=1), rtol=1e-12)
    R = C_nb_from_euler(np.column_stack([roll, pitch, 0 * roll]))
    np.testing.assert_allclose(np.einsum("nij,nj->ni", R, out)[:, 2],
                               np.einsum("nij,nj->ni", R, m_b)[:, 2], rtol=1e-12, atol=1e-12)


def test_rotation_sign_closed_form():
    # level, facing magnetic north; +90° turns the reading into the east-facing one
    out = harmonic_rotate(np.array([[20.0, 0.0, 40.0]]), 0.0, 0.0, np.pi / 2)
    np.testing.assert_allclose(out, [[0.0, -20.0, 40.0]], atol=1e-12)
    assert magnetic_heading(out[0]) == pytest.approx(np.pi / 2, abs=1e-12)
    np.testing.assert_array_equal(harmonic_rotate(np.ones((3, 3)), 0.1, 0.2, 0.0), np.ones((3, 3)))
    with pytest.raises(ValueError, match="mag_b"):
        harmonic_rotate(np.ones(3), 0.0, 0.0, 0.0)


def _steady_log(n=2000, fs=100.0, roll=0.0, pitch=0.0, yaw_rate=0.0, speed=0.0):
    """A constant-attitude IMU log (optionally a level steady turn at ``speed``)."""
    t = np.arange(n) / fs
    C = C_nb_from_euler(np.array([roll, pitch, 0.0]))
    f_b = np.tile(C.T @ np.array([0.0, 0.0, -G]), (n, 1))
    gyr = np.zeros((n, 3))
    gyr[:, 2] = yaw_rate
    f_b[:, 1] += yaw_rate * speed  # centripetal, body y (level turn)
    log = SensorLog(ImuStream(t, gyr, f_b))
    tg = np.arange(0.0, t[-1] + 1e-9, 1.0)
    course = yaw_rate * tg
    v_n = speed * np.column_stack([np.cos(course), np.sin(course), 0 * tg])
    z = np.zeros(tg.size)
    log.gps = GpsStream(tg, z, z, z, v_n)
    return log


@pytest.mark.parametrize("causal", [False, True])
def test_tilt_static_closed_form(causal):
    log = _steady_log(roll=math.radians(10.0), pitch=math.radians(-5.0))
    tilt = tilt_from_imu(log, log.imu.t, causal=causal)
    np.testing.assert_allclose(tilt.roll, math.radians(10.0), atol=1e-12)
    np.testing.assert_allclose(tilt.pitch, math.radians(-5.0), atol=1e-12)


@pytest.mark.parametrize("causal", [False, True])
def test_tilt_removes_centripetal_acceleration(causal):
    w, v = math.radians(10.0), 15.0  # 10°/s at 15 m/s: 2.6 m/s² sideways
    log = _steady_log(n=8000, yaw_rate=w, speed=v)
    # away from the ends, where the GPS does not bracket and the 1 s filter remembers that
    t_eval = log.imu.t[(log.imu.t > 25.0) & (log.imu.t < 55.0)]
    tilt = tilt_from_imu(log, t_eval, causal=causal)
    assert tilt.gps_compensated
    np.testing.assert_allclose(tilt.roll, 0.0, atol=1e-9)
    raw = tilt_from_imu(log, t_eval, causal=causal, gps_compensation=False)
    np.testing.assert_allclose(raw.roll, math.atan2(-w * v, G), atol=1e-9)
    assert any("without vehicle-acceleration" in n for n in raw.notes)


def test_apply_harmonic_to_log_with_exact_tilt(sim_logs):
    log = sim_logs["car"]
    ref = log.reference
    eul = ref.euler()
    roll = np.interp(log.mag.t, ref.t, eul[:, 0])
    pitch = np.interp(log.mag.t, ref.t, eul[:, 1])
    tilt = TiltEstimate(log.mag.t, roll, pitch, True, False)
    cal = HarmonicCalibration.from_coefficients(X_CAL)
    raw = log.mag.mag_b.copy()
    out, notes = apply_harmonic_to_log(log, cal, tilt=tilt)
    psi = magnetic_heading(raw, roll, pitch)
    np.testing.assert_allclose(wrap_pi(magnetic_heading(out.mag.mag_b, roll, pitch) - cal.apply(psi)),
                               0.0, atol=1e-12)
    np.testing.assert_array_equal(log.mag.mag_b, raw)  # the input log is untouched
    assert out.imu is log.imu and any("harmonic" in n for n in notes)
    with pytest.raises(TypeError, match="HarmonicCalibration"):
        apply_harmonic_to_log(log, "not a calibration")


def test_undefined_headings_pass_through_unchanged(short_car):
    # NaN and zero-field readings have no heading: they get no correction, bit for bit
    log = copy.copy(short_car)
    m = short_car.mag.mag_b.copy()
    m[5] = np.nan
    m[9] = 0.0
    log.mag = MagStream(short_car.mag.t, m, short_car.mag.unit)
    out, _ = apply_harmonic_to_log(log, HarmonicCalibration.from_coefficients(X_CAL))
    assert np.isnan(out.mag.mag_b[5]).all()
    np.testing.assert_array_equal(out.mag.mag_b[9], 0.0)
    assert np.isfinite(out.mag.mag_b[[0, 1, 2, 3, 4, 6, 7, 8]]).all()
    # a zero field everywhere gives no heading pairs, so a fit is refused, not made up
    zero = copy.copy(short_car)
    zero.mag = MagStream(short_car.mag.t, np.zeros_like(m), short_car.mag.unit)
    _, pm, pr, _ = harmonic_pairs_from_log(zero, "reference")
    with pytest.raises(Exception, match="at least 10"):
        HarmonicCalibration.fit(pm, pr)


def _heading_error(log, mag_b):
    """Tilt-compensated true heading (exact tilt) minus the true yaw, rad."""
    ref = log.reference
    eul = ref.euler()
    roll = np.interp(log.mag.t, ref.t, eul[:, 0])
    pitch = np.interp(log.mag.t, ref.t, eul[:, 1])
    yaw = np.interp(log.mag.t, ref.t, np.unwrap(eul[:, 2]))
    return wrap_pi(magnetic_heading(mag_b, roll, pitch) + log.meta["declination_rad"] - yaw)


@pytest.mark.parametrize("reference", ["gps-course", "reference"])
def test_offline_fit_from_log_corrects_the_simulated_iron(sim_logs, reference):
    # true reference headings with the declination removed, so the fit is magnetic → magnetic
    log = sim_logs["car"]
    decl = log.meta["declination_rad"]
    _, pm, pr, _ = harmonic_pairs_from_log(log, reference, declination_rad=decl)
    cal = HarmonicCalibration.fit(pm, pr)
    assert abs(cal.A) < math.radians(1.0)  # no declination left in the constant term
    out, _ = apply_harmonic_to_log(log, cal)
    before = np.mean(np.abs(_heading_error(log, log.mag.mag_b)))
    after = np.mean(np.abs(_heading_error(log, out.mag.mag_b)))
    assert before > math.radians(8.0)  # hard iron [8, -5, 4] µT and soft iron
    assert after < before / 10, (np.degrees(before), np.degrees(after))


def test_pairs_from_log_bad_input(sim_logs):
    log = sim_logs["car"]
    with pytest.raises(ValueError, match="reference"):
        harmonic_pairs_from_log(log, "compass")
    with pytest.raises(ValueError, match="headings"):
        harmonic_pairs_from_log(log, "known-headings")
    no_gps = copy.copy(log)
    no_gps.gps = None
    with pytest.raises(Exception, match="GPS velocity"):
        harmonic_pairs_from_log(no_gps, "gps-course")


def test_online_is_causal_and_applies_fits_to_later_samples_only(sim_logs):
    log = sim_logs["car"]
    decl = log.meta["declination_rad"]
    full = online_harmonic_log(log, declination_rad=decl)
    assert full.calibration is not None and full.updates_ok > 0 and full.updates_none > 0
    before = log.mag.t <= full.first_fit_t
    np.testing.assert_array_equal(full.log.mag.mag_b[before], log.mag.mag_b[before])
    assert not np.allclose(full.log.mag.mag_b[~before], log.mag.mag_b[~before])
    # the result for the samples before T does not depend on the data after T
    T = 250.0
    part = online_harmonic_log(log.slice_time(0.0, T), declination_rad=decl)
    k = log.mag.t < T
    np.testing.assert_array_equal(part.log.mag.mag_b, full.log.mag.mag_b[k])
    # after the first fit the heading error is a fraction of the raw one
    late = log.mag.t > full.first_fit_t
    raw = np.mean(np.abs(_heading_error(log, log.mag.mag_b)[late]))
    cal = np.mean(np.abs(_heading_error(log, full.log.mag.mag_b)[late]))
    assert cal < raw / 3, (np.degrees(raw), np.degrees(cal))
    assert any("first fit" in n for n in full.notes)


def test_online_guard_refuses_and_leaves_readings_alone(sim_logs):
    # the first 120 s of the drive cover less than half the circle
    log = sim_logs["car"].slice_time(0.0, 120.0)
    res = online_harmonic_log(log)
    assert res.calibration is None and res.updates_ok == 0 and res.updates_none > 0
    assert "cover" in res.last_reason
    np.testing.assert_array_equal(res.log.mag.mag_b, log.mag.mag_b)
    assert any("never fitted" in n for n in res.notes)
    no_gps = copy.copy(log)
    no_gps.gps = None
    res = online_harmonic_log(no_gps)
    assert res.log is no_gps and "no GPS velocity" in res.notes[0]


def test_prepare_run_dispatch_and_sigma_rule(short_car):
    cal = HarmonicCalibration.from_coefficients(X_CAL)
    p = AhrsParams()
    params, notes, used = prepare_run(p, short_car, cal)
    assert any("harmonic heading calibration applied" in n for n in notes)
    assert not np.allclose(used.mag.mag_b, short_car.mag.mag_b)
    assert params.mag_heading_sigma_rad == p.mag_heading_sigma_rad  # course aid: kept
    # no course aid: the default σ of an uncalibrated magnetometer is lowered
    params, notes, _ = prepare_run(p.replace(use_course=False), short_car, cal)
    assert params.mag_heading_sigma_rad == CALIBRATED_MAG_SIGMA_RAD
    assert any("σ lowered" in n for n in notes)
    # a σ the user chose is kept; so is the default for the online calibration
    mine = p.replace(use_course=False, mag_heading_sigma_rad=math.radians(7.0))
    assert prepare_run(mine, short_car, cal)[0].mag_heading_sigma_rad == math.radians(7.0)
    params, notes, _ = prepare_run(p.replace(use_course=False), short_car, "online-harmonic")
    assert params.mag_heading_sigma_rad == p.mag_heading_sigma_rad
    assert any("online harmonic" in n for n in notes)
    with pytest.raises(ConfigError, match="unknown calibration"):
        prepare_run(p, short_car, "offline-magic")
    # calibrated_log keeps its one-value form for the other callers
    out = calibrated_log(short_car, cal)
    np.testing.assert_array_equal(out.mag.mag_b, apply_mag_cal(short_car, cal)[0].mag.mag_b)
    no_mag = copy.copy(short_car)
    no_mag.mag = None
    assert apply_mag_cal(no_mag, cal) == (no_mag, [])


def _yaw_mae(est, log):
    from mponav.evaluation.metrics import attitude_metrics

    return attitude_metrics(est, log.reference)["yaw"]["mae_deg"]


@pytest.mark.parametrize("method", ["ekf", "mpo"])
def test_car_heading_error_three_times_lower_with_harmonic_calibration(sim_logs, method):
    """Issue 4's target on the simulated car (hard and soft iron), offline harmonic fit
    from GPS course, estimator defaults (course aiding on)."""
    from mponav.estimators import make_estimator

    log = sim_logs["car"]
    _, pm, pr, _ = harmonic_pairs_from_log(log, "gps-course",
                                           declination_rad=log.meta["declination_rad"])
    cal = HarmonicCalibration.fit(pm, pr)
    none = _yaw_mae(make_estimator(method).run(log), log)
    with_cal = _yaw_mae(make_estimator(method).run(log, mag_cal=cal), log)
    assert with_cal * 3 <= none, (none, with_cal)


def test_car_magnetometer_only_heading_three_times_lower(sim_logs):
    from mponav.estimators.ekf import EkfAhrs

    log = sim_logs["car"]
    _, pm, pr, _ = harmonic_pairs_from_log(log, "gps-course",
                                           declination_rad=log.meta["declination_rad"])
    cal = HarmonicCalibration.fit(pm, pr)
    p = AhrsParams(use_course=False)
    none = _yaw_mae(EkfAhrs(p).run(log), log)
    with_cal = _yaw_mae(EkfAhrs(p).run(log, mag_cal=cal), log)
    assert with_cal * 3 <= none, (none, with_cal)
