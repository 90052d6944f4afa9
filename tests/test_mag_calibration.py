"""Magnetometer calibration: harmonic (paper eq. 8-15, 56), online, GPS reference pairs,
ellipsoid / hard-iron fits, planar data, calibration files."""

import json

import numpy as np
import pytest

from mponav.calibration import (
    PAPER_EQ56,
    CalibrationError,
    CalibrationFileError,
    EllipsoidCalibration,
    HardIronCalibration,
    HarmonicCalibration,
    OnlineHarmonicCalibrator,
    apply_to_mag,
    course_from_v_n,
    fit_ellipsoid,
    fit_hard_iron,
    harmonic_regressor,
    heading_coverage,
    load_calibration,
    magnetic_heading,
    reference_pairs_from_gps,
    save_calibration,
)
from mponav.calibration.ellipsoid import up_from_accelerometer
from mponav.calibration.harmonic import MAX_CONDITION, MIN_COVERAGE_RAD
from mponav.errors import ConfigError
from mponav.rotation import C_nb_from_euler, wrap_pi

# ---------------------------------------------------------------- harmonic calibration

X_TRUE = np.array([0.05, -0.12, 0.08, 0.03, -0.02])  # A..E, rad


def _delta(x, psi):
    return (
        x[0]
        + x[1] * np.sin(psi)
        + x[2] * np.cos(psi)
        + x[3] * np.sin(2 * psi)
        + x[4] * np.cos(2 * psi)
    )


def _pairs(x, psi_meas):
    return psi_meas, wrap_pi(psi_meas + _delta(x, psi_meas))


def test_harmonic_fit_recovers_coefficients_noise_free():
    rng = np.random.default_rng(1)
    for x in (X_TRUE, PAPER_EQ56.coefficients):
        pm, pr = _pairs(x, rng.uniform(-np.pi, np.pi, 400))
        cal = HarmonicCalibration.fit(pm, pr)
        np.testing.assert_allclose(cal.coefficients, x, rtol=0, atol=1e-10)
        assert cal.rms_residual < 1e-12
        assert cal.n_samples == 400
        assert cal.condition < 2.0  # uniform headings: cond ≈ √2
        # Applying the fit reproduces the reference heading (eq. 15).
        assert np.max(np.abs(wrap_pi(cal.apply(pm) - pr))) < 1e-10


def test_harmonic_fit_with_noise_within_standard_errors():
    rng = np.random.default_rng(2)
    sigma = 0.02
    pm = rng.uniform(-np.pi, np.pi, 3000)
    pr = wrap_pi(pm + _delta(X_TRUE, pm) + rng.normal(0, sigma, pm.size))
    cal = HarmonicCalibration.fit(pm, pr)
    H = harmonic_regressor(pm)
    se = sigma * np.sqrt(np.diag(np.linalg.inv(H.T @ H)))  # test-side reference only
    assert np.all(np.abs(cal.coefficients - X_TRUE) < 5 * se)
    assert cal.rms_residual == pytest.approx(sigma, rel=0.05)


def test_paper_eq56_usage():
    psi = np.linspace(-np.pi, np.pi, 13)
    expected = (
        psi
        + 0.215264
        + 0.100084 * np.sin(psi)
        + 0.072486 * np.sin(2 * psi)
        - 0.261612 * np.cos(psi)
    )
    np.testing.assert_allclose(PAPER_EQ56.apply(psi), wrap_pi(expected), atol=1e-15)
    assert PAPER_EQ56.correction(0.0) == pytest.approx(0.215264 - 0.261612, abs=1e-15)


def test_heading_coverage_closed_forms():
    assert heading_coverage([0.3]) == 0.0
    assert heading_coverage(np.radians([0, 90, 180, 270])) == pytest.approx(1.5 * np.pi, abs=1e-12)
    assert heading_coverage(np.linspace(0.2, 1.2, 50)) == pytest.approx(1.0, abs=1e-12)
    # Across the ±π cut: [170°, 190°] is a 20° arc, not 340°.
    assert heading_coverage(np.radians([170, 180, -170])) == pytest.approx(
        np.radians(20), abs=1e-12
    )


def test_guard_refuses_small_arc_and_ill_conditioning():
    arc = np.linspace(0.0, np.radians(150), 200)
    with pytest.raises(CalibrationError, match="cover 150.0°"):
        HarmonicCalibration.fit(*_pairs(X_TRUE, arc))
    wide = np.linspace(0.0, np.radians(200), 200)
    cal = HarmonicCalibration.fit(*_pairs(X_TRUE, wide))
    assert cal.coverage_rad >= MIN_COVERAGE_RAD
    np.testing.assert_allclose(cal.coefficients, X_TRUE, atol=1e-10)
    # Two clusters 180° apart pass the coverage test but not the conditioning bound.
    rng = np.random.default_rng(3)
    two = np.concatenate([rng.normal(0, 0.05, 100), rng.normal(np.pi, 0.05, 100)])
    assert heading_coverage(two) >= MIN_COVERAGE_RAD
    with pytest.raises(CalibrationError, match="ill-conditioned") as exc:
        HarmonicCalibration.fit(*_pairs(X_TRUE, two))
    assert isinstance(exc.value, ConfigError)
    assert np.linalg.cond(harmonic_regressor(two)) > MAX_CONDITION


def test_guard_refuses_too_few_and_one_heading():
    with pytest.raises(CalibrationError, match="at least 10"):
        HarmonicCalibration.fit(*_pairs(X_TRUE, np.linspace(-3, 3, 9)))
    with pytest.raises(CalibrationError, match="cover 0.0°"):
        HarmonicCalibration.fit(*_pairs(X_TRUE, np.full(50, 0.7)))
    # NaN pairs are dropped, then counted against the minimum.
    pm, pr = _pairs(X_TRUE, np.linspace(-3, 3, 20))
    pr[:12] = np.nan
    with pytest.raises(CalibrationError, match="got 8"):
        HarmonicCalibration.fit(pm, pr)


def test_harmonic_corrects_simulated_hard_and_soft_iron_swing():
    # Level swing: horizontal field of 20 µT disturbed by in-plane hard and soft iron.
    rng = np.random.default_rng(4)
    psi_true = rng.uniform(-np.pi, np.pi, 720)
    h_true = 20.0 * np.column_stack([np.cos(psi_true), -np.sin(psi_true)])
    S = np.array([[1.06, 0.04], [0.04, 0.95]])
    h_meas = h_true @ S.T + np.array([1.5, -0.8])
    mag_b = np.column_stack([h_meas, np.full(psi_true.size, 40.0)])
    psi_meas = magnetic_heading(mag_b)
    raw = np.sqrt(np.mean(wrap_pi(psi_meas - psi_true) ** 2))
    cal = HarmonicCalibration.fit(psi_meas, psi_true)
    corrected = np.sqrt(np.mean(wrap_pi(cal.apply(psi_meas) - psi_true) ** 2))
    assert raw > np.radians(3)
    assert corrected < 0.05 * raw
    assert cal.rms_residual == pytest.approx(corrected, rel=1e-9)


def _stalled_swing(n=720, seed=5):
    """A level swing whose horizontal hard iron (32 µT) exceeds the horizontal field (20 µT):
    (raw readings (n, 3), true headings)."""
    rng = np.random.default_rng(seed)
    psi_true = rng.uniform(-np.pi, np.pi, n)
    h_true = 20.0 * np.column_stack([np.cos(psi_true), -np.sin(psi_true)])
    S = np.array([[1.06, 0.04], [0.04, 0.95]])
    h_meas = h_true @ S.T + np.array([30.0, -11.0]) + rng.normal(0, 0.05, (n, 2))
    return np.column_stack([h_meas, np.full(n, 40.0)]), psi_true


def test_harmonic_after_a_hard_iron_step_when_the_measured_heading_stalls():
    import dataclasses

    from mponav.calibration import measured_heading_stalls

    mag_b, psi_true = _stalled_swing()
    psi_meas = magnetic_heading(mag_b)
    # the raw heading swings over an arc about the offset's direction, never round
    assert np.degrees(heading_coverage(psi_meas)) < 120 and measured_heading_stalls(psi_meas, psi_true)
    raw_fit = HarmonicCalibration.fit(psi_meas, psi_true, terms="auto")
    assert raw_fit.n_terms == 3 and np.degrees(raw_fit.rms_residual) > 20  # no function of it
    hi = fit_hard_iron(mag_b, mode="planar", up_b=[0.0, 0.0, -1.0])
    np.testing.assert_allclose(hi.offset[:2], [30.0, -11.0], atol=1.5)  # soft iron shifts it
    psi_c = magnetic_heading(hi.apply(mag_b))
    assert not measured_heading_stalls(psi_c, psi_true)
    cal = dataclasses.replace(HarmonicCalibration.fit(psi_c, psi_true), hard_iron_offset=hi.offset)
    np.testing.assert_array_equal(cal.centre(mag_b), hi.apply(mag_b))
    err = np.abs(wrap_pi(cal.apply(magnetic_heading(cal.centre(mag_b))) - psi_true))
    assert np.degrees(np.mean(np.abs(wrap_pi(psi_meas - psi_true)))) > 30
    assert np.degrees(err.mean()) < 0.3, np.degrees(err.mean())
    # a swing that goes round is left to the paper's fit on the raw heading
    ok_mag, ok_true = _stalled_swing()
    ok_mag[:, :2] -= [24.0, -8.0]  # hard iron now (6, -3) µT, below the 20 µT field
    assert not measured_heading_stalls(magnetic_heading(ok_mag), ok_true)
    with pytest.raises(ValueError, match="hard_iron_offset"):
        HarmonicCalibration(0, 0, 0, 0, 0, hard_iron_offset=(1.0, np.nan, 0.0))


def test_harmonic_with_a_hard_iron_step_on_a_log_and_in_a_file(tmp_path):
    import dataclasses

    from mponav.calibration.apply import apply_harmonic_to_log
    from mponav.log import ImuStream, MagStream, SensorLog

    mag_b, psi_true = _stalled_swing(n=400)
    psi_c = magnetic_heading(fit_hard_iron(mag_b, mode="planar", up_b=[0, 0, -1.0]).apply(mag_b))
    cal = dataclasses.replace(HarmonicCalibration.fit(psi_c, psi_true),
                              hard_iron_offset=fit_hard_iron(mag_b, mode="planar",
                                                             up_b=[0, 0, -1.0]).offset)
    path = tmp_path / "hi_harmonic.json"
    save_calibration(path, cal, mag_unit="uT")
    back = load_calibration(path)
    assert back.hard_iron_offset == cal.hard_iron_offset
    np.testing.assert_array_equal(back.coefficients, cal.coefficients)
    with pytest.raises(CalibrationFileError, match="units.mag"):  # the offset has a unit
        load_calibration(path, mag_unit="G")
    doc = json.loads(path.read_text())
    doc["coefficients"]["hard_iron_offset"] = [1.0, 2.0]
    _write(path, doc)
    with pytest.raises(CalibrationFileError, match="hard_iron_offset"):
        load_calibration(path)
    # on a log: the readings are centred, then rotated by eq. 15's correction (level, still)
    t = np.arange(400) * 0.02
    imu = ImuStream(t, np.zeros((400, 3)), np.tile([0.0, 0.0, -9.80665], (400, 1)))
    log = SensorLog(imu, mag=MagStream(t, mag_b))
    out, notes = apply_harmonic_to_log(log, cal)
    assert any("hard-iron offset" in n for n in notes)
    psi_out = magnetic_heading(out.mag.mag_b)
    expected = cal.apply(magnetic_heading(cal.centre(mag_b)))
    np.testing.assert_allclose(wrap_pi(psi_out - expected), 0.0, atol=1e-6)
    np.testing.assert_array_equal(log.mag.mag_b, mag_b)  # the log itself unchanged


# ------------------------------------------------------------------- GPS reference pairs


def test_course_from_v_n():
    course, speed = course_from_v_n([[1, 0, 0], [0, 2, 5], [-3, 0, 0], [0, -4, 0]])
    np.testing.assert_allclose(course, [0, np.pi / 2, np.pi, -np.pi / 2], atol=1e-15)
    np.testing.assert_allclose(speed, [1, 2, 3, 4])


def test_reference_pairs_from_gps_interpolates_through_wrap():
    omega, c0 = 0.05, 3.0  # course crosses +π → −π at t ≈ 2.8 s and again later
    t_gps = np.arange(0.0, 101.0)
    course = wrap_pi(c0 + omega * t_gps)
    speed = np.full(t_gps.size, 10.0)
    speed[40:51] = 2.0  # slow: course unusable
    drop = np.isin(t_gps, [70.0, 71.0, 72.0])  # 4 s GPS gap
    t_gps, course, speed = t_gps[~drop], course[~drop], speed[~drop]
    t_mag = np.arange(-1.0, 101.05, 0.1)
    psi_meas = np.linspace(-3, 3, t_mag.size)
    pairs = reference_pairs_from_gps(t_mag, psi_meas, t_gps, course, speed)
    t = pairs.t
    assert np.max(np.abs(wrap_pi(pairs.psi_ref - (c0 + omega * t)))) < 1e-12
    assert np.all(np.abs(pairs.psi_ref) <= np.pi)
    assert t.min() >= 0.0 and t.max() <= 100.0
    assert not np.any((t > 39.0) & (t < 51.0))  # bracketed by a slow fix
    assert not np.any((t > 69.0) & (t < 73.0))  # inside the GPS gap
    assert np.any((t > 38.0) & (t < 39.0)) and np.any((t > 2.5) & (t < 3.1))
    np.testing.assert_array_equal(pairs.psi_meas, psi_meas[np.isin(t_mag, t)])
    assert pairs.n_rejected == t_mag.size - t.size
    # Turn-rate exclusion from the course change between fixes.
    assert (
        reference_pairs_from_gps(t_mag, psi_meas, t_gps, course, speed, max_yaw_rate=0.04).t.size
        == 0
    )
    assert (
        reference_pairs_from_gps(t_mag, psi_meas, t_gps, course, speed, max_yaw_rate=0.06).t.size
        == t.size
    )
    # ... or from a measured yaw rate at the magnetometer times.
    yaw_rate = np.where(t_mag < 50, 0.0, 1.0)
    sub = reference_pairs_from_gps(
        t_mag, psi_meas, t_gps, course, speed, max_yaw_rate=0.5, yaw_rate=yaw_rate
    )
    assert sub.t.max() < 50


# ------------------------------------------------------------------------ online version


def test_online_calibrator_refuses_then_fits_then_holds():
    x2 = np.array([-0.1, 0.02, 0.0, 0.05, 0.01])
    online = OnlineHarmonicCalibrator(window_s=100.0)
    assert online.current().status == "none"
    # Phase 1: headings within 90°: refused, no fit yet.
    t1 = np.arange(0.0, 50.0, 0.1)
    online.update(*_pairs(X_TRUE, np.radians(90) * t1 / 50.0), t1)
    st = online.current()
    assert st.status == "none" and st.calibration is None and "cover" in st.reason
    # Phase 2: full turns: fitted, exactly the offline fit of the window.
    t2 = np.arange(50.0, 150.0, 0.1)
    pm2 = wrap_pi(2 * np.pi * t2 / 25.0)
    online.update(*_pairs(X_TRUE, pm2), t2)
    st = online.current()
    assert st.status == "ok"
    np.testing.assert_allclose(st.calibration.coefficients, X_TRUE, atol=1e-10)
    assert st.n_window == np.count_nonzero(np.r_[t1, t2] >= t2[-1] - 100.0)
    # Phase 3: straight driving with another distortion: once the window holds only
    # that, the window is refused and the previous fit is kept.
    t3 = np.arange(150.0, 300.0, 0.1)
    online.update(*_pairs(x2, 0.3 + 0.01 * np.sin(t3)), t3)
    st = online.current()
    assert st.status == "held" and "previous fit" in st.reason
    np.testing.assert_allclose(st.calibration.coefficients, X_TRUE, atol=1e-10)
    np.testing.assert_allclose(online.apply(0.4), st.calibration.apply(0.4))
    with pytest.raises(ValueError, match="non-decreasing"):
        online.update(0.0, 0.0, 10.0)


# --------------------------------------------------------------------- ellipsoid fits


def _spd_sqrt(M):
    lam, V = np.linalg.eigh(M)
    return (V * np.sqrt(lam)) @ V.T


def _unit_vectors(rng, n):
    u = rng.normal(size=(n, 3))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


B_TRUE = np.array([12.0, -7.0, 25.0])
F_TRUE = 48.0


def _full_data(rng, Ainv, n=1500, noise=0.2, n_outliers=15):
    m = (F_TRUE * _unit_vectors(rng, n)) @ Ainv.T + B_TRUE + rng.normal(0, noise, (n, 3))
    idx = rng.choice(n, n_outliers, replace=False)
    m[idx] += rng.normal(0, 30.0, (n_outliers, 3))
    return m


@pytest.mark.parametrize(
    "Ainv",
    [
        np.array([[1.08, 0.05, -0.03], [0.05, 0.93, 0.04], [-0.03, 0.04, 1.01]]),  # symmetric
        np.array([[1.10, 0.08, 0.00], [-0.02, 0.90, 0.05], [0.04, 0.00, 1.05]]),  # general
    ],
)
def test_ellipsoid_recovers_offset_and_soft_iron(Ainv):
    rng = np.random.default_rng(10)
    m = _full_data(rng, Ainv)
    cal = fit_ellipsoid(m)
    A = np.linalg.inv(Ainv)
    W_true = _spd_sqrt(A.T @ A)  # only AᵀA is observable
    W_true /= np.linalg.det(W_true) ** (1 / 3)
    F_expected = F_TRUE / np.linalg.det(_spd_sqrt(A.T @ A)) ** (1 / 3)
    assert np.linalg.norm(cal.offset - B_TRUE) < 0.01 * np.linalg.norm(B_TRUE)
    assert np.linalg.norm(cal.W - W_true) < 0.01 * np.linalg.norm(W_true)
    assert cal.field_strength == pytest.approx(F_expected, rel=2e-3)
    np.testing.assert_allclose(cal.W, cal.W.T, atol=1e-15)
    assert np.linalg.det(cal.W) == pytest.approx(1.0, rel=1e-12)
    q = cal.quality
    assert not q.planar and q.n_outliers >= 15 and q.sphere_coverage > 0.9
    assert q.norm_spread_after < 0.1 * q.norm_spread_before
    assert q.norm_rms < 0.3  # ≈ the 0.2 µT noise
    assert q.offset_std_max < 0.1
    # The corrected norm of the inliers equals the field strength.
    norms = np.linalg.norm(cal.apply(m), axis=1)
    assert np.median(np.abs(norms - cal.field_strength)) < 0.3


def test_ellipsoid_exact_on_noise_free_data():
    rng = np.random.default_rng(11)
    Ainv = np.array([[1.2, 0.1, 0.0], [0.1, 0.85, -0.05], [0.0, -0.05, 1.0]])
    m = (F_TRUE * _unit_vectors(rng, 200)) @ Ainv.T + B_TRUE
    cal = fit_ellipsoid(m)
    W_true = np.linalg.inv(Ainv) / np.linalg.det(np.linalg.inv(Ainv)) ** (1 / 3)
    np.testing.assert_allclose(cal.offset, B_TRUE, rtol=0, atol=1e-8)
    np.testing.assert_allclose(cal.W, W_true, rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.linalg.norm(cal.apply(m), axis=1), cal.field_strength, rtol=1e-10)


def test_hard_iron_sphere_fit():
    rng = np.random.default_rng(12)
    m = _full_data(rng, np.eye(3), n=400, noise=0.2, n_outliers=4)
    cal = fit_hard_iron(m)
    assert np.linalg.norm(cal.offset - B_TRUE) < 0.01 * np.linalg.norm(B_TRUE)
    assert cal.radius == pytest.approx(F_TRUE, rel=0.01)
    np.testing.assert_allclose(cal.apply(m), m - cal.offset)
    assert isinstance(cal, HardIronCalibration) and cal.plane_normal is None


def _level_data(rng, n=600, noise=0.1, S2=None, b=B_TRUE, psi=None):
    """A level vehicle turning: horizontal field 20 µT, vertical 42 µT."""
    psi = rng.uniform(-np.pi, np.pi, n) if psi is None else psi
    m_true = np.column_stack([20.0 * np.cos(psi), -20.0 * np.sin(psi), np.full(psi.size, 42.0)])
    Ainv = np.eye(3)
    if S2 is not None:
        Ainv[:2, :2] = S2
    return m_true @ Ainv.T + b + rng.normal(0, noise, (psi.size, 3))


def test_planar_data_in_plane_terms_recovered_vertical_not_hallucinated():
    rng = np.random.default_rng(13)
    S2 = np.array([[1.10, 0.06], [0.06, 0.92]])
    m = _level_data(rng, S2=S2)
    cal = fit_ellipsoid(m)
    q = cal.quality
    assert q.planar and q.thickness_ratio < 0.05
    assert any("planar data" in note and "fixed at 0" in note for note in q.notes)
    np.testing.assert_allclose(np.abs(cal.plane_normal), [0, 0, 1], atol=1e-3)
    assert np.linalg.norm(cal.offset[:2] - B_TRUE[:2]) < 0.01 * np.linalg.norm(B_TRUE[:2])
    assert abs(cal.offset[2]) < 0.05  # true 30 µT is unobservable: 0, not an invented value
    A2 = np.linalg.inv(S2)
    W2_true = A2 / np.sqrt(np.linalg.det(A2))
    assert np.linalg.norm(cal.W[:2, :2] - W2_true) < 0.01 * np.linalg.norm(W2_true)
    assert cal.W[2, 2] == pytest.approx(1.0, abs=1e-3)
    assert cal.field_strength == pytest.approx(20.0 * np.sqrt(np.linalg.det(S2)), rel=2e-3)
    # Level heading after calibration is right to the noise level (0.1 µT / 20 µT ≈ 0.3°).
    h_true = (m - B_TRUE)[:, :2] @ A2.T  # the undisturbed horizontal field (plus noise)
    psi_ref = magnetic_heading(np.column_stack([h_true, m[:, 2]]))
    err = wrap_pi(magnetic_heading(cal.apply(m)) - psi_ref)
    assert np.sqrt(np.mean(err**2)) < np.radians(0.3)
    # With a prior the vertical offset is the prior's, still not fitted.
    cal_p = fit_ellipsoid(m, prior_offset=[0.0, 0.0, 30.0])
    assert cal_p.offset[2] == pytest.approx(30.0, abs=0.05)
    assert any("prior_offset" in note for note in cal_p.quality.notes)
    # A forced full fit refuses planar data instead of returning a vertical offset.
    with pytest.raises(CalibrationError, match="planar"):
        fit_ellipsoid(m, mode="full")
    # Hard iron on the same planar data: circle in the plane.
    hi = fit_hard_iron(_level_data(rng))
    assert hi.quality.planar
    assert np.linalg.norm(hi.offset[:2] - B_TRUE[:2]) < 0.01 * np.linalg.norm(B_TRUE[:2])
    assert abs(hi.offset[2]) < 0.05
    assert hi.radius == pytest.approx(20.0, rel=0.01)


# Planar fit in the plane perpendicular to gravity (up_b).  A car-like soft iron with
# cross terms to and from the vertical (those tilt the samples' own plane by ~3°).
S_CAR = np.array([[1.08, 0.04, -0.03], [0.04, 0.93, 0.05], [-0.03, 0.05, 1.02]])
B_CAR = np.array([8.0, -5.0, 4.0])
H_N = np.array([28.0, 0.0, 42.0])  # NED field, µT: horizontal 28, vertical 42
MOUNT = (np.radians(4.0), np.radians(-3.0))  # a sensor mounted with roll 4°, pitch −3°


def _turning_vehicle(rng, n=1500, tilt_sigma=0.0, noise=0.0, S=S_CAR, b=B_CAR):
    """(raw mag, accelerometer, roll, pitch, yaw, true body field) of a vehicle turning
    through all headings, tilted by MOUNT plus N(0, tilt_sigma) per sample."""
    yaw = rng.uniform(-np.pi, np.pi, n)
    roll = MOUNT[0] + rng.normal(0, tilt_sigma, n)
    pitch = MOUNT[1] + rng.normal(0, tilt_sigma, n)
    C_nb = C_nb_from_euler(np.column_stack([roll, pitch, yaw]))
    m_true = np.einsum("kji,j->ki", C_nb, H_N)  # C_bn h_n
    acc = np.einsum("kji,j->ki", C_nb, [0.0, 0.0, -9.80665])
    m = m_true @ S.T + b + rng.normal(0, noise, (n, 3))
    return m, acc, roll, pitch, yaw, m_true


def _horizontal_truth(n):
    """Closed form of the planar fit in the plane ⟂ n (unit, down): basis Hᵀ (3, 2), the
    in-plane centre P (b + B_v S n) and the det-1 correction (K Kᵀ)^(-1/2), K = H S Hᵀ."""
    e1 = np.array([1.0, 0.0, 0.0]) - n * n[0]
    e1 /= np.linalg.norm(e1)
    Ht = np.column_stack([e1, np.cross(n, e1)])
    P = np.eye(3) - np.outer(n, n)
    centre = P @ (B_CAR + H_N[2] * S_CAR @ n)
    K = Ht.T @ S_CAR @ Ht
    W2 = np.linalg.inv(_spd_sqrt(K @ K.T))
    return Ht, centre, W2 / np.sqrt(np.linalg.det(W2))


def test_planar_gravity_plane_exact_on_noise_free_data():
    rng = np.random.default_rng(20)
    m, acc, roll, pitch, yaw, _ = _turning_vehicle(rng)
    cal = fit_ellipsoid(m, mode="planar", up_b=acc)
    n = -acc[0] / np.linalg.norm(acc[0])  # every sample has the mount tilt only
    np.testing.assert_allclose(cal.plane_normal, n, rtol=0, atol=1e-12)
    Ht, centre, W2_true = _horizontal_truth(n)
    # Horizontal terms: exact.
    np.testing.assert_allclose(cal.offset - n * (n @ cal.offset), centre, rtol=0, atol=1e-8)
    np.testing.assert_allclose(Ht.T @ cal.W @ Ht, W2_true, rtol=0, atol=1e-9)
    # Vertical terms not determined: offset along n is 0 (no prior), W is 1 along n.
    assert n @ cal.offset == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(cal.W @ n, n, rtol=0, atol=1e-12)
    notes = " ".join(cal.quality.notes)
    assert "perpendicular to gravity" in notes and "vertical offset" in notes
    assert "vertical soft-iron terms are not determined" in notes
    # S symmetric, so K is too and the corrected horizontal field is the true one scaled:
    # the tilt-compensated heading is exact.
    psi = magnetic_heading(cal.apply(m), roll, pitch)
    np.testing.assert_allclose(wrap_pi(psi - yaw), 0.0, rtol=0, atol=1e-9)
    # The samples' own plane (no up_b) leaks the vertical field into x/y: degrees of error.
    psi_old = magnetic_heading(fit_ellipsoid(m, mode="planar").apply(m), roll, pitch)
    assert np.mean(np.abs(wrap_pi(psi_old - yaw))) > np.radians(1.0)
    # Hard iron only (S = I): the circle's centre is the hard iron's horizontal part.
    m_hi, acc_hi, *_ = _turning_vehicle(rng, S=np.eye(3))
    hi = fit_hard_iron(m_hi, mode="planar", up_b=acc_hi[0])
    P = np.eye(3) - np.outer(n, n)
    np.testing.assert_allclose(hi.offset, P @ B_CAR, rtol=0, atol=1e-8)
    assert hi.radius == pytest.approx(H_N[0], rel=1e-10)


def test_planar_gravity_plane_with_small_tilts_and_noise():
    """Stated tolerance: horizontal offset and W within 1 % (of |centre| and |W2|); heading
    within 0.15° RMS of the heading from the true correction (noise 0.3 µT, tilt σ 1°)."""
    rng = np.random.default_rng(21)
    m, acc, roll, pitch, yaw, _ = _turning_vehicle(rng, n=3000, tilt_sigma=np.radians(1.0),
                                                   noise=0.3)
    bad = rng.choice(m.shape[0], 30, replace=False)
    m[bad] += rng.normal(0, 30.0, (30, 3))  # outliers
    cal = fit_ellipsoid(m, up_b=acc, prior_offset=[0.0, 0.0, 7.0])  # auto: planar
    q = cal.quality
    assert q.planar and q.n_outliers >= 30
    n = cal.plane_normal
    u = acc.mean(axis=0)
    np.testing.assert_allclose(n, -u / np.linalg.norm(u), rtol=0, atol=1e-12)
    Ht, centre, W2_true = _horizontal_truth(n)
    assert np.linalg.norm(cal.offset - n * (n @ cal.offset) - centre) < 0.01 * np.linalg.norm(centre)
    assert np.linalg.norm(Ht.T @ cal.W @ Ht - W2_true) < 0.01 * np.linalg.norm(W2_true)
    assert n @ cal.offset == pytest.approx(7.0 * n[2], abs=1e-12)  # the prior's, not fitted
    assert any("taken from prior_offset" in note for note in q.notes)
    ok = np.ones(m.shape[0], dtype=bool)
    ok[bad] = False
    psi = magnetic_heading(cal.apply(m[ok]), roll[ok], pitch[ok])
    psi_truth = magnetic_heading((m[ok] - B_CAR) @ np.linalg.inv(S_CAR).T, roll[ok], pitch[ok])
    # Against the heading from the true correction (itself 0.6° RMS from the noise): only
    # the undetermined vertical terms differ, ~2 µT × sin(1° tilt) / 28 µT ≈ 0.07°.
    assert np.sqrt(np.mean(wrap_pi(psi - psi_truth) ** 2)) < np.radians(0.15)
    rms = np.sqrt(np.mean(wrap_pi(psi - yaw[ok]) ** 2))
    assert rms < np.sqrt(np.mean(wrap_pi(psi_truth - yaw[ok]) ** 2)) + np.radians(0.02)
    # The samples' own plane (no up_b) on the same data: degrees of error.
    psi_old = magnetic_heading(fit_ellipsoid(m).apply(m[ok]), roll[ok], pitch[ok])
    assert np.sqrt(np.mean(wrap_pi(psi_old - yaw[ok]) ** 2)) > rms + np.radians(2.0)


def test_planar_up_b_checks():
    rng = np.random.default_rng(22)
    m, *_ = _turning_vehicle(rng, n=300)
    with pytest.raises(ValueError, match="up_b"):
        fit_ellipsoid(m, up_b=[0.0, 1.0])
    with pytest.raises(ValueError, match="up_b"):
        fit_ellipsoid(m, up_b=[0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="up_b"):
        fit_hard_iron(m, up_b=[np.nan, 0.0, -1.0])
    # A gravity plane 30° from the samples' plane: the sensor did not turn about it.
    up = -np.array([np.sin(np.radians(30.0)), 0.0, np.cos(np.radians(30.0))])
    with pytest.raises(CalibrationError, match="tilted"):
        fit_ellipsoid(m, mode="planar", up_b=up)
    # A full fit does not use up_b (result unchanged by it).
    m3 = (F_TRUE * _unit_vectors(rng, 300)) @ S_CAR.T + B_TRUE
    np.testing.assert_array_equal(fit_ellipsoid(m3, up_b=up).offset, fit_ellipsoid(m3).offset)


def test_up_from_accelerometer_skips_dynamic_samples():
    rng = np.random.default_rng(23)
    u_true = np.array([0.05, -0.03, -1.0]) / np.linalg.norm([0.05, -0.03, -1.0])
    acc = np.tile(9.8 * u_true, (200, 1))
    gyr = np.zeros((200, 3))
    acc[:40] += [0.0, 3.5, 0.0]  # turning: centripetal acceleration, norm up by > 5 %
    acc[40:80] += [0.0, 1.0, 0.0]  # norm up by 0.5 % only, but rotating at 0.2 rad/s
    gyr[40:80, 2] = 0.2
    acc[80] = np.nan
    np.testing.assert_allclose(up_from_accelerometer(acc, gyr), u_true, rtol=0, atol=1e-12)
    assert np.degrees(np.arccos(up_from_accelerometer(acc) @ u_true)) > 1.0  # rate unused
    with pytest.raises(CalibrationError, match="low-dynamics"):
        up_from_accelerometer(acc, np.full((200, 3), 1.0))
    with pytest.raises(ValueError, match="gyr_b"):
        up_from_accelerometer(acc, gyr[:10])
    with pytest.raises(ValueError, match="acc_b"):
        up_from_accelerometer(acc[:, :2])
    del rng


def test_planar_samples_plane_ignores_off_plane_disturbance():
    """Without up_b the plane is the samples' own, refitted without samples far off it: a
    disturbance over one stretch of headings would otherwise tilt it."""
    rng = np.random.default_rng(24)
    psi = np.linspace(-np.pi, np.pi, 800, endpoint=False)
    m = _level_data(rng, psi=psi, noise=0.05)
    m[(psi > 0.0) & (psi < 0.6), 2] += 15.0  # 10 % of the samples, off the plane
    cov_n = np.linalg.eigh(np.cov(m.T))[1][:, 0]
    assert np.degrees(np.arccos(abs(cov_n[2]))) > 2.0  # the plain covariance plane is tilted
    cal = fit_ellipsoid(m, mode="planar")
    assert np.degrees(np.arccos(abs(cal.plane_normal[2]))) < 0.1
    assert any("no up_b" in note for note in cal.quality.notes)


def test_nan_samples_dropped_and_counted():
    rng = np.random.default_rng(14)
    m = _full_data(rng, np.eye(3), n=500, n_outliers=0)
    m[::10, 1] = np.nan
    cal = fit_ellipsoid(m)
    assert cal.quality.n_nan_dropped == 50 and cal.quality.n_samples == 450
    assert np.linalg.norm(cal.offset - B_TRUE) < 0.01 * np.linalg.norm(B_TRUE)
    m[:300] = np.nan
    with pytest.raises(CalibrationError, match="NaN"):
        fit_ellipsoid(m)


def test_bad_inputs_refused():
    rng = np.random.default_rng(15)
    full = _full_data(rng, np.eye(3), n=100, n_outliers=0)
    with pytest.raises(CalibrationError, match="at least 10"):
        fit_hard_iron(full[:9])
    with pytest.raises(CalibrationError, match="at least 30"):
        fit_ellipsoid(full[:29])
    with pytest.raises(CalibrationError, match="zero field"):
        fit_ellipsoid(np.zeros((100, 3)))
    one = np.array([20.0, 1.0, 40.0]) + rng.normal(0, 0.05, (100, 3))
    for fit in (fit_ellipsoid, fit_hard_iron):
        with pytest.raises(CalibrationError, match="one orientation"):
            fit(one)
    line = np.outer(np.linspace(-1, 1, 100), [10.0, 20.0, 5.0]) + [5.0, 0.0, 0.0]
    with pytest.raises(CalibrationError, match="line"):
        fit_ellipsoid(line)
    arc = _level_data(rng, psi=np.linspace(0, np.radians(120), 200))
    with pytest.raises(CalibrationError, match="cover"):
        fit_ellipsoid(arc)
    with pytest.raises(ValueError, match="mode"):
        fit_ellipsoid(full, mode="sphere")
    with pytest.raises(ValueError, match="mag_b"):
        fit_ellipsoid(full[:, :2])


# --------------------------------------------------------------------- calibration files


def _ellipsoid_cal():
    rng = np.random.default_rng(20)
    return fit_ellipsoid(_full_data(rng, np.diag([1.05, 0.95, 1.0]), n=300, n_outliers=0))


def test_calfile_round_trips(tmp_path):
    rng = np.random.default_rng(21)
    harmonic = HarmonicCalibration.fit(*_pairs(X_TRUE, rng.uniform(-np.pi, np.pi, 100)))
    ell = _ellipsoid_cal()
    planar = fit_ellipsoid(_level_data(rng))
    hard = fit_hard_iron(_full_data(rng, np.eye(3), n=100, n_outliers=0))
    for cal in (harmonic, ell, planar, hard, PAPER_EQ56):
        path = tmp_path / "cal.json"
        save_calibration(path, cal, t_start=1.5, t_end=99.0)
        doc = json.loads(path.read_text())
        assert doc["format"] == "mponav-magcal" and doc["version"] == 1
        assert doc["units"] == {"mag": "uT", "angles": "rad"}
        assert doc["created_by"].startswith("mponav ")
        assert doc["data_span"]["t_start"] == 1.5
        back = load_calibration(path)
        assert type(back) is type(cal)
        if isinstance(cal, HarmonicCalibration):
            np.testing.assert_array_equal(back.coefficients, cal.coefficients)
            assert back.n_samples == cal.n_samples
            assert doc["method"] == "harmonic"
        else:
            x = rng.normal(size=(5, 3)) * 40
            np.testing.assert_array_equal(apply_to_mag(back, x), cal.apply(x))
            assert back.quality == cal.quality
            assert (back.plane_normal is None) == (cal.plane_normal is None)
    assert json.loads(path.read_text())["quality"]["condition"] is None  # eq. 56 has no fit


def _write(path, doc):
    path.write_text(json.dumps(doc))
    return path


def test_calfile_refuses_wrong_files(tmp_path):
    good = tmp_path / "good.json"
    save_calibration(good, _ellipsoid_cal())
    doc = json.loads(good.read_text())
    cases = {
        "format": ({**doc, "format": "other"}, "format"),
        "version": ({**doc, "version": 2}, "version 2"),
        "units": ({**doc, "units": {"mag": "nT", "angles": "rad"}}, "units.mag"),
        "angles": ({**doc, "units": {"mag": "uT", "angles": "deg"}}, "units.angles"),
        "missing": (
            {**doc, "coefficients": {k: v for k, v in doc["coefficients"].items() if k != "W"}},
            "coefficients.W",
        ),
        "no_span": ({k: v for k, v in doc.items() if k != "data_span"}, "data_span"),
        "method": ({**doc, "method": "magic"}, "method"),
        "notspd": (
            {
                **doc,
                "coefficients": {**doc["coefficients"], "W": [[1, 0, 0], [0, -1, 0], [0, 0, 1]]},
            },
            "positive definite",
        ),
    }
    for name, (bad, message) in cases.items():
        path = _write(tmp_path / f"{name}.json", bad)
        with pytest.raises(CalibrationFileError, match=message) as exc:
            load_calibration(path)
        assert str(path) in str(exc.value)
        assert isinstance(exc.value, ConfigError)
    (tmp_path / "broken.json").write_text("{not json")
    with pytest.raises(CalibrationFileError, match="broken.json"):
        load_calibration(tmp_path / "broken.json")
    with pytest.raises(CalibrationFileError, match="not found"):
        load_calibration(tmp_path / "absent.json")
    # A file in nT is fine when the data are in nT.
    assert isinstance(
        load_calibration(_write(tmp_path / "nt.json", cases["units"][0]), mag_unit="nT"),
        EllipsoidCalibration,
    )


def test_apply_to_mag_refuses_heading_calibration():
    with pytest.raises(ConfigError, match="headings"):
        apply_to_mag(PAPER_EQ56, np.ones((2, 3)))


# ------------------------------------------- 3-term fallback, turns, reversing, GPS clock


def test_three_term_fallback_when_2psi_terms_are_not_determined():
    x3 = np.array([0.05, -0.12, 0.08, 0.0, 0.0])
    arc = np.linspace(0.2, 0.2 + np.radians(90), 300)  # a quarter of the circle
    pm, pr = _pairs(x3, arc)
    with pytest.raises(CalibrationError, match="cover 90.0°"):
        HarmonicCalibration.fit(pm, pr)  # the 5-term default refuses, as before
    cal = HarmonicCalibration.fit(pm, pr, terms="auto")
    assert cal.n_terms == 3 and cal.D == 0.0 and cal.E == 0.0
    np.testing.assert_allclose(cal.coefficients, x3, atol=1e-10)
    assert len(cal.notes) == 1 and "3-term" in cal.notes[0] and "2ψ terms are not" in cal.notes[0]
    assert "extrapolation" in cal.notes[0]
    assert HarmonicCalibration.fit(pm, pr, terms=3).n_terms == 3
    # straight legs 90° apart, a little heading noise: sin 2ψ ≈ 0 on both, still A, B, C
    rng = np.random.default_rng(30)
    legs = np.concatenate([rng.normal(0.3, 0.02, 300), rng.normal(0.3 + np.pi / 2, 0.02, 300),
                           np.linspace(0.3, 0.3 + np.pi / 2, 40)])  # and the turn between
    cal = HarmonicCalibration.fit(*_pairs(x3, legs), terms="auto")
    assert cal.n_terms == 3
    np.testing.assert_allclose(cal.coefficients, x3, atol=1e-9)
    # full coverage: "auto" is the ordinary 5-term fit
    full = HarmonicCalibration.fit(*_pairs(X_TRUE, np.linspace(-3, 3, 200)), terms="auto")
    assert full.n_terms == 5 and full.notes == ()
    np.testing.assert_allclose(full.coefficients, X_TRUE, atol=1e-10)


def test_three_term_fallback_refused_for_one_heading():
    one = np.random.default_rng(31).normal(0.7, 0.03, 400)
    with pytest.raises(CalibrationError, match="not even the 3-term") as exc:
        HarmonicCalibration.fit(*_pairs(X_TRUE, one), terms="auto")
    assert "\n" not in str(exc.value)
    with pytest.raises(CalibrationError, match="at least 10"):  # no fallback for too few
        HarmonicCalibration.fit(*_pairs(X_TRUE, np.linspace(0, 1, 5)), terms="auto")
    with pytest.raises(ValueError, match="terms"):
        HarmonicCalibration.fit(*_pairs(X_TRUE, np.linspace(0, 6, 50)), terms=4)
    with pytest.raises(ValueError, match="D = E = 0"):
        HarmonicCalibration(0.1, 0.2, 0.3, 0.01, 0.0, n_terms=3)


def test_calfile_round_trips_a_three_term_fit(tmp_path):
    pm, pr = _pairs([0.05, -0.12, 0.08, 0, 0], np.linspace(0.2, 1.8, 200))
    cal = HarmonicCalibration.fit(pm, pr, terms="auto")
    assert cal.n_terms == 3
    path = tmp_path / "h3.json"
    save_calibration(path, cal)
    doc = json.loads(path.read_text())
    assert doc["quality"]["n_terms"] == 3 and doc["coefficients"]["D"] == 0.0
    assert doc["quality"]["notes"] == list(cal.notes)
    back = load_calibration(path)
    assert back == cal  # every field, the term count and the notes included
    np.testing.assert_array_equal(back.apply(pm), cal.apply(pm))
    # a file from before the fallback (no n_terms): a 5-term fit
    quality = {k: v for k, v in doc["quality"].items() if k not in ("n_terms", "notes")}
    old = {**doc, "quality": quality}
    assert load_calibration(_write(tmp_path / "old.json", old)).n_terms == 5
    bad_d = {**doc, "coefficients": {**doc["coefficients"], "D": 0.01}}
    with pytest.raises(CalibrationFileError, match="D = E = 0"):
        load_calibration(_write(tmp_path / "bad_d.json", bad_d))
    bad_n = {**doc, "quality": {**doc["quality"], "n_terms": 4}}
    with pytest.raises(CalibrationFileError, match="n_terms"):
        load_calibration(_write(tmp_path / "bad_n.json", bad_n))


def test_reference_pairs_follow_the_gyro_between_fixes():
    # a turn whose rate changes between 1 Hz fixes: ψ = 0.02 t² (course = heading)
    t_gps = np.arange(0.0, 41.0)
    psi = lambda t: 0.02 * t**2  # noqa: E731
    course = wrap_pi(psi(t_gps))
    speed = np.full(t_gps.size, 10.0)
    t_mag = np.arange(0.0, 40.0, 0.02)
    t_g = np.arange(0.0, 40.0001, 0.01)
    gyro = (t_g, psi(t_g) + 0.3 + 0.001 * t_g)  # any offset, a slow drift
    lin = reference_pairs_from_gps(t_mag, np.zeros(t_mag.size), t_gps, course, speed)
    gyr = reference_pairs_from_gps(t_mag, np.zeros(t_mag.size), t_gps, course, speed,
                                   gyro_heading=gyro)
    err_lin = np.max(np.abs(wrap_pi(lin.psi_ref - psi(lin.t))))
    err_gyr = np.max(np.abs(wrap_pi(gyr.psi_ref - psi(gyr.t))))
    assert err_lin > np.radians(0.2)  # chords of a parabola: ψ''/8 per s²
    assert err_gyr < 1e-9
    assert gyr.t.size == lin.t.size and gyr.n_not_heading == 0
    # a fix marked not a heading (reversing) drops the two intervals it bounds
    fix_ok = np.ones(t_gps.size, bool)
    fix_ok[20] = False
    sub = reference_pairs_from_gps(t_mag, np.zeros(t_mag.size), t_gps, course, speed,
                                   fix_ok=fix_ok, gyro_heading=gyro)
    assert not np.any((sub.t > 19.0) & (sub.t < 21.0)) and sub.n_not_heading == 100
    # a course that turns where the gyro does not (a skid, 30° in one second) is left out
    skid = course.copy()
    skid[30:] = wrap_pi(skid[30:] + np.radians(30))
    sk = reference_pairs_from_gps(t_mag, np.zeros(t_mag.size), t_gps, skid, speed,
                                  gyro_heading=gyro)
    assert not np.any((sk.t >= 29.0) & (sk.t < 30.0)) and sk.n_not_heading == 50


# Simulated drives (a car, or a rover that reverses), with the simulator's sensor models.
CAR_THREE_LEGS = [  # one 360° loop; straight legs heading 20°, 110° and 160°
    (10.0, 0.0, 0.0), (8.0, 1.875, 0.0), (40.0, 0.0, 0.0), (8.0, 0.0, 11.25), (40.0, 0.0, 0.0),
    (2.5, -2.0, 0.0), (36.0, 0.0, -10.0), (40.0, 0.0, 0.0), (5.0, 0.0, 10.0), (95.5, 0.0, 0.0),
    (5.0, -2.0, 0.0), (10.0, 0.0, 0.0),
]
CAR_TWO_DIRECTIONS = [  # straight legs 20° and 110° (and back to 20°), 90° turns between
    (10.0, 0.0, 0.0), (8.0, 1.875, 0.0), (60.0, 0.0, 0.0), (8.0, 0.0, 11.25), (60.0, 0.0, 0.0),
    (8.0, 0.0, -11.25), (60.0, 0.0, 0.0), (8.0, -1.875, 0.0), (5.0, 0.0, 0.0),
]
CAR_ONE_DIRECTION = [(10.0, 0.0, 0.0), (8.0, 1.875, 0.0), (100.0, 0.0, 0.0), (8.0, -1.875, 0.0),
                     (5.0, 0.0, 0.0)]


def sim_drive(segments, *, vehicle="car", yaw0_deg=20.0, seed=0, gps_time_shift_s=0.0):
    """A SensorLog of a car program ``(duration, accel, yaw rate °/s)`` or rover program
    ``(duration, speed, yaw rate °/s)``: 100 Hz IMU, 50 Hz magnetometer with the default
    hard and soft iron, 1 Hz GPS (stamped ``gps_time_shift_s`` off), true reference."""
    import datetime as dt
    import math

    from mponav.log import ImuStream, MagStream, ReferenceStream, SensorLog
    from mponav.sim import (GpsErrorModel, ImuErrorModel, MagErrorModel, MotionProgram,
                            Segment, corrupt_imu, earth_field, generate_trajectory, gps_fixes,
                            ideal_imu, magnetometer)
    from mponav.sim.trajectory import RoverSegment

    if vehicle == "car":
        segs = tuple(Segment(d, accel_mps2=a, yaw_rate_dps=r) for d, a, r in segments)
        prog = MotionProgram("car", segs, initial_yaw_deg=yaw0_deg, camber_roll_deg=0.8)
    else:
        segs = tuple(RoverSegment(d, speed_mps=v, yaw_rate_dps=r) for d, v, r in segments)
        prog = MotionProgram("rover", segs, initial_yaw_deg=yaw0_deg, ramp_velocity_s=3.0)
    lat0, lon0, alt0, date = math.radians(35.7), math.radians(51.4), 1200.0, dt.date(2025, 6, 1)
    tr = generate_trajectory(prog, lat0=lat0, lon0=lon0, alt0=alt0, rate_hz=100.0,
                             duration_s=prog.duration_s)
    r_imu, r_mag, r_gps = np.random.default_rng(seed).spawn(3)
    gyr0, acc0 = ideal_imu(tr)
    n = len(gyr0)
    t = tr.t[:n]
    gyr, acc, _ = corrupt_imu(gyr0, acc0, 100.0, ImuErrorModel(), r_imu)
    field = earth_field(lat0, lon0, alt0, date)
    im, ig = np.arange(0, n, 2), np.arange(0, n, 100)
    mag = magnetometer(tr.q_wxyz[im], field.field_n_uT, MagErrorModel(), r_mag)
    gps = gps_fixes(t[ig] - gps_time_shift_s, tr.lat[ig], tr.lon[ig], tr.alt[ig], tr.v_n[ig],
                    GpsErrorModel(), r_gps)
    ref = ReferenceStream(t, tr.q_wxyz[:n], tr.lat[:n], tr.lon[:n], tr.alt[:n], tr.v_n[:n])
    meta = {"source": "test", "name": "sim-drive", "vehicle": vehicle, "date": date.isoformat(),
            "declination_rad": field.declination_rad}
    return SensorLog(imu=ImuStream(t, gyr, acc), mag=MagStream(t[im], mag, "uT"), gps=gps,
                     reference=ref, meta=meta)


def true_heading_error(log, psi_magnetic):
    """|ψ + declination − true yaw| (rad) at the magnetometer times (test side: truth)."""
    yaw = np.interp(log.mag.t, log.reference.t, np.unwrap(log.reference.euler()[:, 2]))
    return np.abs(wrap_pi(psi_magnetic + log.meta["declination_rad"] - yaw))


def test_gps_course_pairs_use_turns_and_fit_the_city_drive():
    from mponav.calibration.apply import (DEFAULT_MAX_COURSE_RATE, gps_course_pairs,
                                          measured_headings)
    from mponav.sim import simulate

    log = sim_drive(CAR_THREE_LEGS)
    decl = log.meta["declination_rad"]
    straight = gps_course_pairs(log, max_course_rate=DEFAULT_MAX_COURSE_RATE)
    assert np.degrees(heading_coverage(straight.pairs.psi_meas)) < 150.0  # the refusal
    with pytest.raises(CalibrationError, match="cover"):
        HarmonicCalibration.fit(straight.pairs.psi_meas, straight.pairs.psi_ref - decl)
    res = gps_course_pairs(log, gps_time_offset_s="auto")
    p = res.pairs
    assert res.gps_time_offset_s == 0.0 and res.notes == []  # nothing to shift or drop
    assert p.t.size > straight.pairs.t.size + 2000
    assert np.degrees(heading_coverage(p.psi_meas)) > 350.0
    cal = HarmonicCalibration.fit(p.psi_meas, wrap_pi(p.psi_ref - decl), terms="auto")
    assert cal.n_terms == 5 and np.degrees(cal.rms_residual) < 1.5
    # held out: another drive of the same car (same iron, other trajectory and noise)
    other = simulate("car", seed=1)
    psi, _ = measured_headings(other)
    before = np.mean(true_heading_error(other, psi))
    after = np.mean(true_heading_error(other, cal.apply(psi)))
    assert before > np.radians(8.0)
    assert after < before / 5, (np.degrees(before), np.degrees(after))  # 9.5° → 0.7°


def test_gps_clock_offset_estimated_from_the_turns():
    from mponav.calibration.apply import estimate_gps_time_offset, gps_course_pairs

    # GPS stamped 1.5 s early: the course runs 1.5 s ahead of the gyro heading
    log = sim_drive(CAR_THREE_LEGS, gps_time_shift_s=1.5)
    est = estimate_gps_time_offset(log)
    assert est.determined and est.offset_s == pytest.approx(1.5, abs=0.1)
    assert est.rms_rad < est.rms_zero_rad / 2
    as_stamped = gps_course_pairs(log)  # not shifted: a note says so
    assert any("runs +1.5" in n and "clocks disagree" in n for n in as_stamped.notes)
    auto = gps_course_pairs(log, gps_time_offset_s="auto")
    assert auto.gps_time_offset_s == pytest.approx(1.5, abs=0.1)
    assert any(n.startswith("GPS times shifted by +1.5") for n in auto.notes)
    decl = log.meta["declination_rad"]
    rms = {}
    for name, r in (("stamped", as_stamped), ("auto", auto)):
        c = HarmonicCalibration.fit(r.pairs.psi_meas, wrap_pi(r.pairs.psi_ref - decl))
        rms[name] = np.degrees(c.rms_residual)
    assert rms["auto"] < 1.5 < rms["stamped"], rms
    # straight driving does not determine an offset: nothing is shifted
    straight = sim_drive(CAR_ONE_DIRECTION)
    assert not estimate_gps_time_offset(straight).determined
    assert gps_course_pairs(straight, gps_time_offset_s="auto").gps_time_offset_s == 0.0


def test_reversing_runs_are_not_used_as_headings():
    from mponav.calibration.apply import gps_course_pairs, reversing_fixes

    # rover: forward 4 m/s through a 90° turn, stop, back 4 m/s through a 90° turn, stop,
    # forward again
    prog = [(5.0, 0.0, 0.0), (10.0, 4.0, 0.0), (10.0, 4.0, 9.0), (10.0, 4.0, 0.0),
            (6.0, 0.0, 0.0), (10.0, -4.0, 0.0), (10.0, -4.0, -9.0), (10.0, -4.0, 0.0),
            (6.0, 0.0, 0.0), (20.0, 4.0, 6.0), (6.0, 0.0, 0.0)]
    log = sim_drive(prog, vehicle="rover", yaw0_deg=40.0)
    v = log.gps.v_n
    rev, spans = reversing_fixes(log, log.gps.t, v, min_speed=2.0)
    v_true = np.array([np.interp(log.gps.t, log.reference.t, log.reference.v_n[:, i])
                       for i in range(3)]).T
    yaw = np.interp(log.gps.t, log.reference.t, np.unwrap(log.reference.euler()[:, 2]))
    forward_speed = v_true[:, 0] * np.cos(yaw) + v_true[:, 1] * np.sin(yaw)  # test side
    moving = np.hypot(v[:, 0], v[:, 1]) >= 2.0
    assert len(spans) == 1
    np.testing.assert_array_equal(rev[moving], forward_speed[moving] < 0)
    res = gps_course_pairs(log, min_speed=2.0)
    assert any("drove backwards" in n and "heading + 180°" in n for n in res.notes)
    p = res.pairs
    assert p.t.size > 1000 and not np.any((p.t > spans[0][0]) & (p.t < spans[0][1]))
    # the pairs kept are forward driving: the course is the heading there
    yaw_m = np.interp(p.t, log.reference.t, np.unwrap(log.reference.euler()[:, 2]))
    assert np.max(np.abs(wrap_pi(p.psi_ref - yaw_m))) < np.radians(5.0)


# ------------------------------------------------------ real car: NEU circles (laps)


def neu_path():
    """The NEU car-circles CSV, or a skip that says why it is absent."""
    from mponav.errors import LogFormatError
    from mponav.io.datadir import data_dir

    try:
        path = data_dir() / "neu-car-circles" / "data_going_in_circles.csv"
    except LogFormatError as e:
        pytest.skip(f"real data absent: {e}")
    if not path.is_file():
        pytest.skip(f"real data absent: {path} not found")
    return path


def _neu_log():
    from mponav.io import read_log

    return read_log(neu_path())


@pytest.mark.realdata
@pytest.mark.parametrize("held_out", ["last lap", "first lap"])
def test_neu_car_circles_harmonic_and_planar_ellipsoid_on_a_held_out_lap(held_out):
    """Fit on the rest of the drive, test on one full lap (the last or the first 360° of
    turning): heading error against GPS course, declination from the model.  Measured (min
    speed 3 m/s, GPS shifted +4.9 s onto the IMU clock), last lap / first lap: raw 70.1° /
    61.3°; the paper's harmonic on the raw heading (3-term fallback: the raw heading covers
    only ~75°, the hard iron exceeds the horizontal field) 32.0° / 39.0°; harmonic on the
    headings with a planar hard-iron offset removed first (fitted to the fit part's
    readings, no reference; what ``mponav calibrate --method harmonic`` does here) 11.2° /
    17.3°; planar ellipsoid 11.0° / 7.9°."""
    import dataclasses

    from mponav.calibration import measured_heading_stalls
    from mponav.calibration.apply import gps_course_pairs, gyro_heading, tilt_from_imu
    from mponav.estimators.common import resolve_declination

    log = _neu_log()
    decl, _ = resolve_declination(log)
    res = gps_course_pairs(log, min_speed=3.0, gps_time_offset_s="auto")
    # the file's GPS stamps run ~4.9 s ahead of its IMU stamps (course against gyro)
    assert res.gps_time_offset_s == pytest.approx(4.9, abs=0.3)
    p = res.pairs
    t, pm, pr = p.t, p.psi_meas, wrap_pi(p.psi_ref - decl)
    th, g = gyro_heading(log, tilt_from_imu(log, log.imu.t))
    g_pairs = np.interp(t, th, g)
    end = g_pairs[-1] if held_out == "last lap" else g_pairs[0]
    test = np.abs(g_pairs - end) < 2 * np.pi
    fit = ~test
    # the first lap starts below 3 m/s: its pairs cover 305° of the circle, the last 359°
    assert np.degrees(heading_coverage(pr[test])) > 300 and np.count_nonzero(fit) > 500
    k = np.searchsorted(log.mag.t, t)
    assert np.array_equal(log.mag.t[k], t)  # one pair per magnetometer sample
    roll, pitch = res.tilt.roll[k], res.tilt.pitch[k]

    def mae(psi):
        return float(np.degrees(np.mean(np.abs(wrap_pi(psi[test] - pr[test])))))

    raw = mae(pm)
    harmonic = HarmonicCalibration.fit(pm[fit], pr[fit], terms="auto")
    assert harmonic.n_terms == 3  # measured headings do not go round: no 2ψ terms
    assert measured_heading_stalls(pm[fit], pr[fit])
    assert np.degrees(harmonic.coverage_rad) < 90 and np.degrees(harmonic.rms_residual) > 10
    up = up_from_accelerometer(log.imu.acc_b, log.imu.gyr_b)
    hi = fit_hard_iron(log.mag.mag_b[k[fit]], mode="planar", up_b=up)
    psi_c = magnetic_heading(hi.apply(log.mag.mag_b[k]), roll, pitch)
    hi_harmonic = dataclasses.replace(HarmonicCalibration.fit(psi_c[fit], pr[fit], terms="auto"),
                                      hard_iron_offset=hi.offset)
    assert hi_harmonic.n_terms == 5
    ell = fit_ellipsoid(log.mag.mag_b[k[fit]], mode="planar", up_b=up)
    figures = {"raw": raw, "harmonic on raw": mae(harmonic.apply(pm)),
               "hard iron + harmonic": mae(hi_harmonic.apply(psi_c)),
               "ellipsoid": mae(magnetic_heading(ell.apply(log.mag.mag_b[k]), roll, pitch))}
    assert figures["raw"] > 40, figures
    assert figures["ellipsoid"] * 2 <= raw, figures
    assert figures["hard iron + harmonic"] * 2 <= raw, figures
    assert figures["harmonic on raw"] * 1.4 <= raw, figures  # helps, but not 2× on both laps


@pytest.mark.parametrize("causal", [False, True])
def test_tilt_with_the_gps_acceleration_removed_in_a_steady_turn(causal):
    from mponav.calibration.apply import tilt_from_imu
    from mponav.log import GpsStream, ImuStream, SensorLog

    g, w, v, fs = 9.80665, np.radians(10.0), 15.0, 100.0  # 2.6 m/s² to the right
    t = np.arange(8000) / fs
    f_b = np.tile([0.0, w * v, -g], (t.size, 1))
    gyr = np.zeros((t.size, 3))
    gyr[:, 2] = w
    tg = np.arange(0.0, t[-1] + 1e-9, 1.0)
    v_n = v * np.column_stack([np.cos(w * tg), np.sin(w * tg), 0 * tg])
    z = np.zeros(tg.size)
    log = SensorLog(ImuStream(t, gyr, f_b), gps=GpsStream(tg, z, z, z, v_n))
    t_eval = t[(t > 25.0) & (t < 55.0)]
    tilt = tilt_from_imu(log, t_eval, causal=causal, compensation="gps-acceleration")
    assert tilt.gps_compensated
    # differences of a velocity turning 10° per fix: the 2 s chord (sinc 10°) and the linear
    # interpolation between fixes (cos 5°) shorten the centripetal term by up to 0.9 %
    # (0.13°); causal: the held backward difference lags by 0.5-1.5 s, turning it 5-15°,
    # which leaks part of it along the track (pitch 1.3°)
    np.testing.assert_allclose(np.degrees(tilt.roll), 0.0, atol=0.2)
    np.testing.assert_allclose(np.degrees(tilt.pitch), 0.0, atol=2.0 if causal else 0.01)
    raw = tilt_from_imu(log, t_eval, causal=causal, gps_compensation=False)
    assert np.degrees(np.abs(raw.roll)).min() > 14.0
    with pytest.raises(ValueError, match="compensation"):
        tilt_from_imu(log, t_eval, compensation="magic")
