"""Gyro and accelerometer saturation (issue 13, point 3): detection from the data or from a
given range (``common.saturation_mask`` / ``imu_saturation``, in ``prepare_run``), the note,
and the handling in the AHRS EKF (attitude variance widened about a saturated axis) and MPO
(start-up schedule restarted, gates open until the tilt is back, heading re-aligned from the
magnetometer); compiled kernels = plain references; streaming = batch with a given range;
recovery on a synthetic yaw spin, the simulated multirotor and a BROAD fast-rotation trial."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from mponav.errors import ConfigError
from mponav.estimators import ahrs_core as core
from mponav.estimators import make_estimator
from mponav.estimators.ahrs_core import AhrsParams
from mponav.estimators.common import (
    SAT_MIN_GYRO_RAD_S,
    imu_saturation,
    prepare_run,
    saturation_mask,
    saturation_notes,
)
from mponav.estimators.ekf import EkfAhrs, ekf_reference_run
from mponav.estimators.mpo import MpoAhrs, mpo_reference_run
from mponav.evaluation.metrics import broad_errors, euler_errors, resample_estimate
from mponav.log import ImuStream, MagStream, ReferenceStream, SensorLog
from mponav.rotation import C_nb_from_euler, q_wxyz_from_euler

G = 9.80665


def clipped(log, gyr_clip=None, acc_clip=None):
    """A copy of ``log`` with the gyro (rad/s) and/or accelerometer (m/s²) clipped."""
    out = copy.copy(log)
    g, a = log.imu.gyr_b, log.imu.acc_b
    if gyr_clip is not None:
        g = np.clip(g, -gyr_clip, gyr_clip)
    if acc_clip is not None:
        a = np.clip(a, -acc_clip, acc_clip)
    out.imu = ImuStream(log.imu.t, g, a)
    return out


def spin_log(spins=(15.0, 25.0, 35.0), peak_dps=400.0, seconds=60.0, rate=100.0, seed=0):
    """A level sensor at rest that spins about its vertical (2 s smooth bumps of the yaw rate
    up to ``peak_dps``, alternating direction), an undisturbed field (dip 66°), reference."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, seconds, 1.0 / rate)
    w = np.zeros_like(t)
    for k, t0 in enumerate(spins):
        u = (t - t0) / 2.0
        inside = (u > 0) & (u < 1)
        w[inside] += (-1) ** k * math.radians(peak_dps) * np.sin(np.pi * u[inside]) ** 2
    yaw = np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) / rate)]) + math.radians(30.0)
    eul = np.column_stack([np.zeros_like(t), np.zeros_like(t), yaw])
    C = C_nb_from_euler(eul)
    f_b = np.einsum("nji,j->ni", C, [0.0, 0.0, -G]) + 0.03 * rng.standard_normal((len(t), 3))
    m_b = np.einsum("nji,j->ni", C, [20.0, 0.0, 45.0]) + 0.2 * rng.standard_normal((len(t), 3))
    gyr = np.column_stack([np.zeros_like(t), np.zeros_like(t), w])
    gyr = gyr + 1e-3 * rng.standard_normal((len(t), 3))
    return SensorLog(imu=ImuStream(t, gyr, f_b), mag=MagStream(t, m_b, "uT"),
                     reference=ReferenceStream(t, q_wxyz_from_euler(eul)),
                     meta={"declination_rad": 0.0})


# ---- detection ---------------------------------------------------------------------------

def test_detection_from_the_data_counts_exactly_the_pinned_samples():
    t = np.arange(0.0, 20.0, 0.01)
    x = 5.0 * np.sin(2 * np.pi * 0.5 * t)  # peaks of ±5 rad/s, clipped at ±3
    y = 2.0 * np.sin(2 * np.pi * 0.31 * t + 0.4)  # unclipped: a natural peak is no clip
    z = np.round(0.01 * np.random.default_rng(1).standard_normal(len(t)), 3)  # quantised noise
    raw = np.column_stack([x, y, z])
    gyr = np.clip(raw, -3.0, 3.0)
    want = int((np.abs(x) >= 3.0).sum())
    mask, clip = saturation_mask(gyr, floor=SAT_MIN_GYRO_RAD_S)
    assert int(mask[:, 0].sum()) == want and want > 100
    assert not mask[:, 1:].any()  # y's peak is not pinned; z's repeated extremes are tiny
    np.testing.assert_array_equal(clip[0], [3.0, 3.0])
    np.testing.assert_array_equal(mask[:, 0], np.abs(x) >= 3.0)
    # 0 means "from the data" as NaN does; a given range flags what is at or beyond it
    np.testing.assert_array_equal(saturation_mask(gyr, 0.0, floor=SAT_MIN_GYRO_RAD_S)[0], mask)
    by_range, _ = saturation_mask(raw, 2.5)
    assert int(by_range[:, 0].sum()) == int((np.abs(x) >= 2.5 * (1 - 1e-3)).sum())
    assert int(by_range[:, 1].sum()) == 0
    assert not saturation_mask(gyr, math.inf)[0].any()  # inf: never saturated
    # the run must be 3 samples: two pinned samples at the extreme are a flat peak
    two = gyr.copy()
    two[:, 0] = np.where(np.abs(x) >= 3.0, 0.0, x)
    two[500:502, 0] = 4.0
    assert not saturation_mask(two, floor=SAT_MIN_GYRO_RAD_S)[0].any()
    two[502, 0] = 4.0
    assert int(saturation_mask(two, floor=SAT_MIN_GYRO_RAD_S)[0].sum()) == 3


def test_detection_ignores_held_samples_small_extremes_and_says_what_it_found():
    rng = np.random.default_rng(2)
    n = 3000
    gyr = 4.0 * rng.standard_normal((n, 3))
    acc = np.tile([0.0, 0.0, -G], (n, 1)) + rng.standard_normal((n, 3))
    # a packet lost at the peak: the whole sample held 4 times is not a pinned axis
    k = int(np.argmax(gyr[:, 0]))
    gyr[k + 1 : k + 4] = gyr[k]
    acc[k + 1 : k + 4] = acc[k]
    log = SensorLog(imu=ImuStream(np.arange(n) * 0.01, gyr, acc))
    sat = imu_saturation(log, AhrsParams())
    assert not sat["gyr_mask"].any() and not sat["acc_mask"].any()
    # a still IMU's quantised noise repeats its extremes: below the floor, not a clip
    still = SensorLog(imu=ImuStream(np.arange(n) * 0.01, np.round(1e-3 * rng.standard_normal((n, 3)), 3),
                                    np.round(acc * 0 + [0.0, 0.0, -G], 2)))
    s = imu_saturation(still, AhrsParams())
    assert not s["gyr_mask"].any() and not s["acc_mask"].any()
    # clipped: the gyro at ±5 rad/s on every axis, the accelerometer at 2 g (only z gets there)
    t = np.arange(n) * 0.01
    ph = np.array([0.0, 1.0, 2.0])
    gyr = np.clip(6.0 * np.sin(2 * np.pi * 0.4 * t[:, None] + ph) + 0.01 * rng.standard_normal((n, 3)),
                  -5.0, 5.0)
    acc = np.tile([0.0, 0.0, -G], (n, 1)) + 0.05 * rng.standard_normal((n, 3))
    acc[:, 2] += 15.0 * np.sin(2 * np.pi * 0.3 * t)
    acc = np.clip(acc, -2 * G, 2 * G)
    log = SensorLog(imu=ImuStream(t, gyr, acc))
    sat = imu_saturation(log, AhrsParams())
    n_g = int((np.abs(gyr) >= 5.0).any(axis=1).sum())
    n_a = int((np.abs(acc) >= 2 * G).any(axis=1).sum())
    assert int(sat["gyr_mask"].any(axis=1).sum()) == n_g and int(sat["acc_mask"].any(axis=1).sum()) == n_a
    notes = saturation_notes(sat)
    assert notes[0] == (f"gyro saturated on {n_g} samples ({100 * n_g / n:.1f} %; axis x at ±286 °/s, "
                        "y at ±286 °/s, z at ±286 °/s): the gyro was trusted less there")
    assert notes[1].startswith(f"accelerometer saturated on {n_a} samples")
    assert "%; axis z at −19.6 m/s²):" in notes[1] and "left out of the gravity reference" in notes[1]
    # the estimators say it and count it
    est = EkfAhrs().run(log)
    assert notes[0] in est.info["notes"] and notes[1] in est.info["notes"]
    c = est.info["counts"]
    assert c["gyro_saturated"] == n_g and c["acc_saturated"] == n_a


def test_range_parameters_are_checked():
    for v in (math.nan, 0.0, math.inf, math.radians(250.0)):
        AhrsParams(gyro_range_rad_s=v, acc_range_m_s2=v)
    with pytest.raises(ConfigError, match="gyro_range_rad_s"):
        AhrsParams(gyro_range_rad_s=-1.0)
    with pytest.raises(ConfigError, match="acc_range_m_s2"):
        AhrsParams(acc_range_m_s2=-1.0)


def test_prepare_run_passes_the_saturation_to_the_kernels_only_when_there_is_one():
    log = spin_log(seconds=20.0, spins=(10.0,))
    params, notes, used = prepare_run(AhrsParams(), log)
    assert used is log and not any("saturated" in n for n in notes)
    assert not core.stream_arrays(used)[-1].any()
    cl = clipped(log, math.radians(200.0))
    params, notes, used = prepare_run(AhrsParams(), cl)
    sat = core.stream_arrays(used)[-1]
    n = int((np.abs(log.imu.gyr_b[:, 2]) >= math.radians(200.0)).sum())
    assert sat.shape == (len(log.imu), 4) and int((sat[:, 2] > 0).sum()) == n > 10
    assert not sat[:, [0, 1, 3]].any()
    assert f"gyro saturated on {n} samples" in " ".join(notes) and "axis z at +200 °/s)" in " ".join(notes)
    assert not hasattr(cl, "imu_saturation")  # the caller's log is left as it was


# ---- kernels = references, streaming = batch ---------------------------------------------

def _saturated_short_log():
    """20 s with a yaw spin clipped at 200 °/s and a jolt clipped at 2 g."""
    log = spin_log(seconds=20.0, spins=(8.0,))
    acc = log.imu.acc_b.copy()
    acc[1200:1210, 0] += 40.0
    log.imu = ImuStream(log.imu.t, log.imu.gyr_b, acc)
    return clipped(log, math.radians(200.0), 2 * G)


def test_kernels_match_their_references_on_saturated_samples():
    log = _saturated_short_log()
    est = EkfAhrs()
    batch = est.run(log)
    assert batch.info["counts"]["gyro_saturated"] > 10 and batch.info["counts"]["acc_saturated"] > 0
    with np.errstate(invalid="ignore"):  # the plain core on a log without GPS: -inf - -inf
        ref = ekf_reference_run(log, est.params_used)
    np.testing.assert_allclose(batch.q_wxyz, ref, rtol=0, atol=1e-10)
    mb = MpoAhrs().run(log)
    assert mb.info["counts"]["saturation_realigns"] >= 1
    with np.errstate(invalid="ignore"):
        ref = mpo_reference_run(log)
    np.testing.assert_allclose(mb.q_wxyz, ref, rtol=0, atol=1e-10)


def _stream(est, log):
    t = log.imu.t
    out = []
    for k in range(len(t)):
        lo = np.searchsorted(log.mag.t, t[k - 1], side="right") if k else 0
        hi = np.searchsorted(log.mag.t, t[k], side="right")
        out.append(est.step(t[k], log.imu.gyr_b[k], log.imu.acc_b[k],
                            log.mag.mag_b[lo:hi] if hi > lo else None, None))
    return np.array(out)


@pytest.mark.parametrize("cls", [EkfAhrs, MpoAhrs])
def test_streaming_with_a_given_range_equals_batch(cls):
    """From the data, saturation needs the whole log; with the range given a streaming user
    gets the same handling sample by sample."""
    log = _saturated_short_log()
    kw = dict(gyro_range_rad_s=math.radians(200.0), acc_range_m_s2=2 * G, declination_rad=0.0)
    batch = cls.from_options(**kw).run(log)
    assert batch.info["counts"]["gyro_saturated"] > 10
    est = cls.from_options(**kw)
    if cls is MpoAhrs:
        est.reset(imu_dt_s=0.01, mag_dt_s=0.01, gps_dt_s=1.0)
    np.testing.assert_allclose(_stream(est, log), batch.q_wxyz, rtol=0, atol=1e-12)
    assert est.state[core.S_N_GYR_SAT] == batch.info["counts"]["gyro_saturated"]


# ---- recovery ----------------------------------------------------------------------------

@pytest.mark.parametrize("method", ["ekf", "mpo"])
def test_a_clipped_yaw_spin_is_found_in_the_data_and_the_heading_recovers(method):
    """Three spins at up to 400 °/s, the gyro clipped at ±200 °/s (5 % of the samples): without
    the handling (range inf) each spin loses ~100° of heading that the magnetometer pulls
    back only over tens of seconds; with it the heading is back within seconds."""
    log = spin_log()
    cl = clipped(log, math.radians(200.0))

    def heading_err(est):
        t, e = euler_errors(est, log.reference)
        return t, np.degrees(np.abs(e[:, 2]))

    est = make_estimator(method).run(cl)
    assert any(n.startswith("gyro saturated on 299 samples (5.0 %; axis z at ±200 °/s)")
               for n in est.info["notes"]), est.info["notes"]
    t, e = heading_err(est)
    t_off, e_off = heading_err(make_estimator(method, gyro_range_rad_s=math.inf).run(cl))
    for t_end in (17.0, 27.0, 37.0):  # 3 s after each spin: recovered
        w = (t >= t_end + 3.0) & (t < t_end + 8.0)
        assert e[w].max() < 5.0, (t_end, e[w].max())
        assert e_off[w].max() > 20.0, (t_end, e_off[w].max())
    last = t >= t[-1] - 10.0
    assert e[last].max() < 1.0 and e_off[last].max() > 10.0, (e[last].max(), e_off[last].max())


@pytest.fixture(scope="module")
def multirotor_calibrated_mag():
    from mponav.sim import simulate
    from mponav.sim.sensors import MagErrorModel

    eye = tuple(map(tuple, np.eye(3)))
    return simulate("multirotor", seed=0, mag_errors=MagErrorModel(soft_iron=eye, hard_iron_uT=(0.0, 0.0, 0.0)))


@pytest.mark.parametrize("method", ["ekf", "mpo"])
def test_simulated_multirotor_clipped_below_its_peak_rate_recovers(method, multirotor_calibrated_mag):
    """The simulated multirotor (calibrated magnetometer) spins at up to 45.7 °/s; its gyro
    clipped at ±30 °/s (4 % of the samples, the last at 253 s).  A clip that low is below the
    data detection's floor (no real gyro clips there), so the range is given.  20 s after the
    last saturated sample the heading error is back near the unclipped figure (EKF 0.27°,
    MPO 0.38° mean): EKF 0.08°, MPO 0.17°; without the range 69.7° and 4.7°."""
    log = multirotor_calibrated_mag
    clip = math.radians(30.0)
    assert np.abs(log.imu.gyr_b).max() > 1.5 * clip
    cl = clipped(log, clip)
    t_last = log.imu.t[(np.abs(log.imu.gyr_b) > clip).any(axis=1)][-1]
    assert t_last > 250.0

    def after(est):
        t, e = euler_errors(est, log.reference)
        return float(np.nanmean(np.degrees(np.abs(e[t > t_last + 20.0, 2]))))

    est = make_estimator(method, gyro_range_rad_s=clip).run(cl)
    assert any(n.startswith("gyro saturated on ") and "axis z at −30 °/s" in n for n in est.info["notes"])
    blind = make_estimator(method).run(cl)
    assert not any("saturated" in n for n in blind.info["notes"])
    assert after(est) < 1.0, after(est)
    assert after(blind) > 2.0, after(blind)


BROAD_TRIAL = "06_undisturbed_fast_rotation_A.mat"  # trials.json: fast rotation (peak 925 °/s)


@pytest.fixture(scope="module")
def broad_fast_rotation():
    from mponav.errors import LogFormatError
    from mponav.io import read_log
    from mponav.io.datadir import data_dir

    try:
        path = data_dir() / "broad" / BROAD_TRIAL
    except LogFormatError as exc:
        pytest.skip(f"BROAD data not available: {exc}")
    if not path.is_file():
        pytest.skip(f"BROAD trial {BROAD_TRIAL} not in the data directory ({path})")
    return read_log(path)


def _broad_figures(est, log, during):
    ref = log.reference
    e = np.degrees(broad_errors(resample_estimate(est, ref.t), ref.q_wxyz)["total"])
    ok = np.isfinite(e)
    at_ref = np.interp(ref.t, log.imu.t, during.astype(float)) > 0.5
    rms = lambda m: float(np.sqrt(np.mean(e[ok & m] ** 2)))  # noqa: E731
    return rms(at_ref), rms(ref.t >= ref.t[ok][-1] - 10.0)


@pytest.mark.parametrize("method", ["ekf", "mpo"])
def test_broad_fast_rotation_clipped_at_250_dps_recovers(method, broad_fast_rotation):
    """Issue 13's target: the BROAD fast-rotation trial with the gyro clipped at ±250 °/s
    (22.4 % of the samples) ends within 10° (total error, RMSE over the last 10 s of the
    log, the rest after the motion).  Measured, RMSE during the clipped samples / last 10 s:
    without the handling (range inf: the code before it) EKF 131.5° / 101.9°, MPO 129.9° /
    104.9°; with it EKF 32.5° / 1.6°, MPO 31.7° / 0.7° (unclipped: EKF 4.2° / 1.6°, MPO
    3.1° / 1.6°).  The last 10 s of the motion itself stay off: EKF 26.9°, MPO 26.2°."""
    log = broad_fast_rotation
    clip = math.radians(250.0)
    during = (np.abs(log.imu.gyr_b) > clip).any(axis=1)
    assert 0.2 < during.mean() < 0.25
    cl = clipped(log, clip)
    est = make_estimator(method).run(cl)
    assert any(n.startswith(f"gyro saturated on {int(during.sum())} samples (22.4 %")
               and "x at ±250 °/s, y at ±250 °/s, z at ±250 °/s" in n for n in est.info["notes"])
    d_on, last_on = _broad_figures(est, log, during)
    d_off, last_off = _broad_figures(make_estimator(method, gyro_range_rad_s=math.inf).run(cl), log, during)
    print(f"\n{method}: during clipping {d_off:.1f}° -> {d_on:.1f}°, last 10 s {last_off:.1f}° -> {last_on:.1f}°")
    assert last_on < 10.0, last_on
    assert last_off > 30.0 and d_on < 0.5 * d_off, (last_off, d_on, d_off)
