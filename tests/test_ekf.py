"""EKF AHRS: compiled kernel = NumPy reference, streaming = batch, state save/restore,
missing streams, accuracy on the simulated car and flight."""

import copy

import numpy as np
import pytest

from mponav.estimators.ekf import EkfAhrs, ekf_reference_run
from mponav.rotation import euler_from_q_wxyz, wrap_pi


def stream(est, log, k0=0, k1=None):
    """Feed a log sample by sample through ``step`` (what a streaming user does)."""
    t = log.imu.t
    k1 = len(t) if k1 is None else k1
    mag_t = log.mag.t if log.mag is not None else np.zeros(0)
    gps_t = log.gps.t if log.gps is not None else np.zeros(0)
    out = []
    for k in range(k0, k1):
        lo = np.searchsorted(mag_t, t[k - 1], side="right") if k else 0
        hi = np.searchsorted(mag_t, t[k], side="right")
        glo = np.searchsorted(gps_t, t[k - 1], side="right") if k else 0
        ghi = np.searchsorted(gps_t, t[k], side="right")
        mags = log.mag.mag_b[lo:hi] if hi > lo else None
        gps = np.column_stack([log.gps.t, log.gps.v_n])[glo:ghi] if ghi > glo else None
        out.append(est.step(t[k], log.imu.gyr_b[k], log.imu.acc_b[k], mags, gps))
    return np.array(out)


def test_kernel_matches_numpy_reference(short_car):
    log = short_car.slice_time(0, 15.0)
    est = EkfAhrs()
    batch = est.run(log)
    ref = ekf_reference_run(log, est.params_used)
    np.testing.assert_allclose(batch.q_wxyz, ref, rtol=0, atol=1e-10)


def test_streaming_equals_batch_and_state_restores(short_car):
    log = short_car.slice_time(0, 20.0)
    batch = EkfAhrs().run(log)
    params = EkfAhrs().params.replace(declination_rad=log.meta["declination_rad"])
    f = EkfAhrs(params)
    n = len(log.imu)
    first = stream(f, log, 0, n // 2)
    saved = f.get_state()
    second = stream(f, log, n // 2, n)
    np.testing.assert_array_equal(np.vstack([first, second]), batch.q_wxyz)
    g = EkfAhrs(params)
    g.set_state(saved)
    np.testing.assert_array_equal(stream(g, log, n // 2, n), second)


def test_runs_without_mag_or_gps_and_says_what_it_costs(short_car):
    log = copy.copy(short_car)
    log.mag = None
    log.gps = None
    est = EkfAhrs().run(log)
    notes = " ".join(est.info["notes"])
    assert "heading unobservable" in notes and "no GPS" in notes
    assert np.isfinite(est.q_wxyz).all()
    # tilt still good without any aiding but gravity
    err = np.degrees(wrap_pi(est.euler() - euler_from_q_wxyz(log.reference.q_wxyz)))
    assert np.abs(err[:, :2]).mean() < 2.0


def test_isolated_nan_samples_are_skipped_not_propagated(short_car):
    from mponav.log import sanitize

    log = copy.deepcopy(short_car)
    log.imu.gyr_b[100] = np.nan
    log.imu.acc_b[2000, 1] = np.inf
    log.mag.mag_b[50] = np.nan
    log.meta.pop("skipped_samples", None)
    log = sanitize(log)
    assert log.meta["skipped_samples"] == {"imu": 2, "mag": 1}
    est = EkfAhrs().run(log)
    assert np.isfinite(est.q_wxyz).all()
    assert any("2 non-finite imu samples skipped" in n for n in est.info["notes"])


def _mae(log, est):
    err = np.degrees(wrap_pi(est.euler() - euler_from_q_wxyz(log.reference.q_wxyz)))
    return np.abs(err).mean(axis=0)


@pytest.mark.parametrize("scenario", ["car", "flight"])
def test_ekf_accuracy_on_simulated_scenarios(sim_logs, scenario):
    """Acceptance (issue 2): roll/pitch MAE < 0.5°, yaw MAE < 2° on the fixed-seed logs,
    with the simulated vehicles' own noise model (profile ``sim-vehicle``, the defaults
    of the time).  The one default set chosen on every real log (issue 10) misses it on
    the fixed-wing's yaw (3.05°; docs/studies.md §0): see the next test."""
    from mponav.profiles import SIM_VEHICLE_PARAMS

    log = sim_logs[scenario]
    mae = _mae(log, EkfAhrs(EkfAhrs().params.replace(**SIM_VEHICLE_PARAMS)).run(log))
    assert mae[0] < 0.5 and mae[1] < 0.5, mae
    assert mae[2] < 2.0, mae


@pytest.mark.parametrize("scenario", [
    "car",
    pytest.param("flight", marks=pytest.mark.xfail(strict=True, reason=(
        "open (issue 10/11): with the one default set the simulated fixed-wing's yaw MAE "
        "is 3.05° (1.95° with its own noise model, profile sim-vehicle); roll and pitch "
        "0.37° / 0.42° pass"))),
])
def test_ekf_accuracy_on_simulated_scenarios_with_the_defaults(sim_logs, scenario):
    """Issue 2's acceptance with the one default parameter set."""
    log = sim_logs[scenario]
    mae = _mae(log, EkfAhrs().run(log))
    assert mae[0] < 0.5 and mae[1] < 0.5, mae
    assert mae[2] < 2.0, mae


def test_vector_mag_calibration_is_applied_once_in_the_shared_preparation(sim_logs, short_car):
    """``run(log, mag_cal=...)`` feeds calibrated readings; the log itself is untouched."""
    from mponav.calibration import fit_hard_iron
    from mponav.estimators.common import prepare_run
    from mponav.estimators.mpo import MpoAhrs

    cal = fit_hard_iron(sim_logs["car"].mag.mag_b)  # the full drive covers the circle
    raw = short_car.mag.mag_b.copy()
    _, notes, used = prepare_run(EkfAhrs().params, short_car, cal)
    np.testing.assert_allclose(used.mag.mag_b, raw - cal.offset, atol=1e-12)
    np.testing.assert_array_equal(short_car.mag.mag_b, raw)
    assert any("calibration applied" in n for n in notes)
    for est in (EkfAhrs(), MpoAhrs()):
        out = est.run(short_car.slice_time(0, 15.0), mag_cal=cal)
        assert np.isfinite(out.q_wxyz).all()


def test_kernel_matches_numpy_reference_with_the_navigation_frame_lowpass(short_car):
    """The low-passed specific force is rotated with every correction; the dense reference
    does it separately (its own update), so this checks the bookkeeping, not just a copy."""
    log = short_car.slice_time(0, 15.0)
    est = EkfAhrs(EkfAhrs().params.replace(acc_lowpass_s=2.0))
    batch = est.run(log)
    ref = ekf_reference_run(log, est.params_used)
    np.testing.assert_allclose(batch.q_wxyz, ref, rtol=0, atol=1e-10)
    assert np.abs(batch.q_wxyz - EkfAhrs().run(log).q_wxyz).max() > 1e-4  # it does something


def _shaken_log(seconds=60.0, rate=100.0, amp=3.0, freq=1.3, seed=3):
    """A level sensor (yaw 0) moved back and forth along x and y (zero-mean acceleration,
    as a hand-held IMU), noise-free gyro at zero, magnetometer on north; no GPS."""
    from mponav.log import ImuStream, MagStream, ReferenceStream, SensorLog

    rng = np.random.default_rng(seed)
    t = np.arange(0.0, seconds, 1.0 / rate)
    a = amp * np.column_stack([np.sin(2 * np.pi * freq * t), np.cos(2 * np.pi * 0.7 * freq * t),
                               np.zeros_like(t)])
    f_b = a - np.array([0.0, 0.0, 9.80665]) + 0.02 * rng.standard_normal((len(t), 3))
    gyr = 1e-4 * rng.standard_normal((len(t), 3))
    m_b = np.tile([20.0, 0.0, 40.0], (len(t), 1))
    q = np.tile([1.0, 0.0, 0.0, 0.0], (len(t), 1))
    return SensorLog(imu=ImuStream(t, gyr, f_b), mag=MagStream(t, m_b, "uT"),
                     reference=ReferenceStream(t, q), meta={"declination_rad": 0.0})


def test_navigation_frame_lowpass_rejects_zero_mean_acceleration():
    """Without GPS nothing compensates a shaken sensor: the block-averaged accelerometer
    tilts the estimate by the acceleration, the 2 s low-pass in NED averages it out."""
    log = _shaken_log()
    base = EkfAhrs().params.replace(acc_norm_adapt=0.0, acc_lowpass_s=0.0)

    def tilt_error(params):
        est = EkfAhrs(params).run(log)
        e = np.degrees(np.abs(est.euler()[len(est.t) // 2 :, :2]))
        return e.mean()

    plain, lowpassed = tilt_error(base), tilt_error(base.replace(acc_lowpass_s=2.0))
    assert lowpassed < 0.25 * plain, (lowpassed, plain)
