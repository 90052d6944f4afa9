"""The streaming facade (mponav.streaming.Ahrs): a stream equals the batch run, and the
declination is the user's, the model's at a given place and date, or none (magnetic)."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest

from mponav.errors import ConfigError
from mponav.estimators import make_estimator
from mponav.sim import simulate
from mponav.streaming import Ahrs


@pytest.fixture(scope="module")
def car():
    return simulate("car", seed=0, duration_s=40.0)


def _stream(ahrs, log):
    t = log.imu.t
    mag_hi = np.searchsorted(log.mag.t, t, side="right")
    gps_hi = np.searchsorted(log.gps.t, t, side="right")
    out = np.empty((len(t), 4))
    for k in range(len(t)):
        m_lo = mag_hi[k - 1] if k else 0
        g_lo = gps_hi[k - 1] if k else 0
        mags = log.mag.mag_b[m_lo:mag_hi[k]]
        fix = (log.gps.v_n[g_lo], log.gps.t[g_lo]) if gps_hi[k] > g_lo else (None, None)
        out[k] = ahrs.update(log.imu.gyr_b[k], log.imu.acc_b[k], mags if len(mags) else None,
                             fix[0], t=t[k], gps_t=fix[1])
    return out


@pytest.mark.parametrize("method", ["ekf", "mpo"])
def test_a_stream_equals_the_batch_run(car, method):
    decl = car.meta["declination_rad"]
    batch = make_estimator(method).run(car)
    kw = {}
    if method == "mpo":  # the MPO's design uses the nominal rates, as run() takes them from the log
        kw = dict(rate_hz=1.0 / float(np.median(np.diff(car.imu.t))),
                  mag_rate_hz=1.0 / float(np.median(np.diff(car.mag.t))),
                  gps_rate_hz=1.0 / float(np.median(np.diff(car.gps.t))))
    ahrs = Ahrs(method, declination_deg=math.degrees(decl), **kw)
    q = _stream(ahrs, car)
    assert ahrs.heading_reference == "true"
    np.testing.assert_allclose(np.abs(np.sum(q * batch.q_wxyz, axis=1)), 1.0, atol=1e-9)


def test_declination_from_the_model_or_none():
    a = Ahrs("ekf", rate_hz=100.0, location_deg=(52.52, 13.40), date="2026-12-15")
    assert a.heading_reference == "true" and "geomagnetic model" in a.declination_note
    assert 0.0 < math.degrees(a.estimator.params.declination_rad) < 10.0  # Berlin: about +5°
    b = Ahrs("ekf", rate_hz=100.0)
    assert b.heading_reference == "magnetic" and b.estimator.params.declination_rad == 0.0
    q = b.update([0.0, 0.0, 0.0], [0.0, 0.0, -9.81], [20.0, 0.0, 40.0])
    assert np.isfinite(q).all()
    assert abs(b.euler_deg[2]) < 1e-6  # magnetic north ahead: yaw 0 (magnetic)


def test_bad_arguments_are_refused():
    with pytest.raises(ConfigError, match="method"):
        Ahrs("vqf")
    with pytest.raises(ConfigError, match="date"):
        Ahrs("ekf", location_deg=(52.5, 13.4))
    with pytest.raises(ConfigError, match="not a date"):
        Ahrs("ekf", location_deg=(52.5, 13.4), date="soon")
    with pytest.raises(ConfigError, match="declination"):
        Ahrs("ekf", declination_deg=400.0)
    a = Ahrs("ekf")
    with pytest.raises(ConfigError, match="t="):
        a.update([0, 0, 0], [0, 0, -9.81])
    a.update([0, 0, 0], [0, 0, -9.81], t=1.0)
    with pytest.raises(ConfigError, match="increase"):
        a.update([0, 0, 0], [0, 0, -9.81], t=1.0)


@pytest.mark.parametrize("method", ["ekf", "mpo", "ins-mpo"])
def test_a_step_after_run_continues_with_the_parameters_settled_for_the_log(car, method):
    # run() settles parameters for the log (declination, ranges, ...) into params_used; a step
    # after it must design and check saturation with those, the ones its kernel array holds
    est = make_estimator(method)
    assert est.params_used is est.params  # fresh: what was given
    est.run(car)
    settled = est.params_used
    assert settled is not est.params
    if method == "ekf":
        np.testing.assert_array_equal(est._p, settled.to_array())
        return
    seen = []
    real = est._update_gain
    est._update_gain = lambda params: (seen.append(params), real(params))[1]
    mod = sys.modules[type(est).__module__]
    est.gain_state[mod.G_VALID] = 0.0  # no valid design: the next step designs
    if hasattr(mod, "G_NEED"):  # the INS MPO designs when its step asks (at a GPS epoch)
        est.gain_state[mod.G_NEED] = 1.0
    est.step(car.imu.t[-1] + 0.01, car.imu.gyr_b[-1], car.imu.acc_b[-1])
    assert seen and all(p is settled for p in seen)
    est.reset()
    assert est.params_used is est.params
