"""Simulator: trajectories varied by the seed (``vary_trajectory=True``)."""

import json
from pathlib import Path

import numpy as np
import pytest

from mponav import earth
from mponav.rotation import C_nb_from_q_wxyz, q_normalize
from mponav.sim import simulate

DEG = np.pi / 180
DT = 0.01
SCENARIOS = ("car", "flight", "multirotor", "rover")


#: the arrays of a log a fingerprint covers
_ARRAYS = ("imu.t", "imu.gyr_b", "imu.acc_b", "mag.t", "mag.mag_b", "gps.t", "gps.lat", "gps.lon",
           "gps.alt", "gps.v_n", "reference.q_wxyz", "reference.lat", "reference.lon",
           "reference.alt", "reference.v_n")
FINGERPRINTS = Path(__file__).parent / "data" / "sim_default_fingerprints.json"


def _summary(x):
    """The metadata with every long numeric list (the truth's series) summarised."""
    if isinstance(x, dict):
        return {k: _summary(v) for k, v in x.items()}
    if isinstance(x, list) and len(x) > 8:
        try:
            a = np.asarray(x, dtype=float)
        except (TypeError, ValueError):  # a list of records, not numbers
            return [_summary(v) for v in x]
        return {"sum": float(a.sum()), "abs_sum": float(np.abs(a).sum()), "shape": list(a.shape)}
    if isinstance(x, list):
        return [_summary(v) for v in x]
    return x


def fingerprint(log) -> dict:
    """Per array: sum, sum of |x|, sum of x², last value and shape; and the metadata."""
    out = {}
    for name in _ARRAYS:
        stream, field = name.split(".")
        a = np.asarray(getattr(getattr(log, stream), field), dtype=float)
        out[name] = [float(a.sum()), float(np.abs(a).sum()), float((a * a).sum()),
                     float(a.ravel()[-1]), list(a.shape)]
    return {"arrays": out, "meta": _summary(json.loads(json.dumps(log.meta)))}


def _assert_close(a, b, path=""):
    if isinstance(b, dict):
        assert isinstance(a, dict) and a.keys() == b.keys(), f"{path}: keys differ"
        for k in b:
            _assert_close(a[k], b[k], f"{path}/{k}")
    elif isinstance(b, list):
        assert isinstance(a, list) and len(a) == len(b), f"{path}: lengths differ"
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_close(x, y, f"{path}[{i}]")
    elif isinstance(b, float) and not isinstance(a, bool):
        assert a == pytest.approx(b, rel=1e-9, abs=1e-9), f"{path}: {a!r} != {b!r}"
    else:
        assert a == b, f"{path}: {a!r} != {b!r}"


# The default logs must not change.  Their bit-exact SHA-256 digests were recorded before
# vary_trajectory existed; on another CPU numpy's SIMD sin/cos/exp differ in the last bit,
# so the check is now on fingerprints (tests/data/sim_default_fingerprints.json, recorded
# from the code that matched those digests) to a relative 1e-9.
DEFAULT_KEYS = [("car", 0, None), ("flight", 0, None), ("multirotor", 0, None),
                ("rover", 0, None), ("car", 1, 120.0), ("flight", 2, 500.0),
                ("multirotor", 3, None)]


@pytest.mark.parametrize("key", DEFAULT_KEYS)
def test_default_logs_are_unchanged(key):
    sc, seed, dur = key
    want = json.loads(FINGERPRINTS.read_text())["logs"][f"{sc}/{seed}/{dur}"]
    _assert_close(fingerprint(simulate(sc, seed=seed, duration_s=dur)), want)
    _assert_close(fingerprint(simulate(sc, seed=seed, duration_s=dur, vary_trajectory=False)), want)


@pytest.fixture(scope="module")
def varied():
    """Varied logs: (scenario, seed, ideal) -> log."""
    return {(sc, seed, ideal): simulate(sc, seed=seed, vary_trajectory=True, ideal=ideal)
            for sc in SCENARIOS for seed in (4, 17) for ideal in (False, True)}


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_same_seed_same_log_different_seeds_different_trajectories(varied, scenario):
    a = varied[scenario, 4, False]
    b = simulate(scenario, seed=4, vary_trajectory=True)
    assert fingerprint(a) == fingerprint(b)
    c = simulate(scenario, rng=np.random.default_rng(4), vary_trajectory=True)
    assert c.reference.q_wxyz.tobytes() == a.reference.q_wxyz.tobytes()
    assert c.imu.acc_b.tobytes() == a.imu.acc_b.tobytes()
    assert a.meta["vary_trajectory"] is True and "varied" in a.name
    other = varied[scenario, 17, False]
    nominal = simulate(scenario, seed=4)
    for x in (other, nominal):
        assert not np.allclose(x.reference.q_wxyz, a.reference.q_wxyz)
        assert not np.allclose(x.reference.v_n, a.reference.v_n)
        durations = [s["duration_s"] for s in x.meta["program"]]
        assert durations != [s["duration_s"] for s in a.meta["program"]]
    assert a.meta["start"]["yaw_deg"] != other.meta["start"]["yaw_deg"]
    # same seed, same sensor error draws with or without the trajectory variation
    ta, tn = a.meta["truth"], nominal.meta["truth"]
    assert ta["gyro_bias_turn_on_rps"] == tn["gyro_bias_turn_on_rps"]
    assert ta["acc_M"] == tn["acc_M"]
    assert "vary_trajectory" not in nominal.meta


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_the_numbers_really_vary_across_seeds(scenario):
    stats = []
    for seed in range(6):
        r = simulate(scenario, seed=seed, vary_trajectory=True, ideal=True).reference
        e = r.euler()
        stats.append((np.abs(e[:, 0]).max(), np.linalg.norm(r.v_n, axis=1).max(),
                      np.ptp(np.unwrap(e[:, 2]))))
    s = np.array(stats)
    rel = s.std(axis=0) / s.mean(axis=0)
    assert (rel > 0.03).all(), rel  # max roll, max speed, heading span


@pytest.mark.parametrize("dur", [60.0, 500.0])
def test_duration(dur):
    log = simulate("flight", seed=5, vary_trajectory=True, duration_s=dur)
    assert len(log.imu) == round(dur * 100) and log.meta["duration_s"] == dur
    assert log.meta["program"][-1]["t_end_s"] >= dur
    assert len(simulate("car", seed=5, vary_trajectory=True).imu) == 30000


# --- kinematics stay consistent --------------------------------------------------------


def _v_from_position(r, k):
    """NED velocity by central differences of the true geodetic position at samples k."""
    R_N, R_E = earth.radii(r.lat[k])
    dlat = (r.lat[k + 1] - r.lat[k - 1]) / (2 * DT)
    dlon = np.angle(np.exp(1j * (r.lon[k + 1] - r.lon[k - 1]))) / (2 * DT)
    dalt = (r.alt[k + 1] - r.alt[k - 1]) / (2 * DT)
    v_e = dlon * (R_E + r.alt[k]) * np.cos(r.lat[k])
    return np.column_stack([dlat * (R_N + r.alt[k]), v_e, -dalt])


@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("seed", [4, 17])
def test_gps_velocity_matches_the_differentiated_true_position(varied, scenario, seed):
    for ideal in (True, False):
        log = varied[scenario, seed, ideal]
        g, r = log.gps, log.reference
        k = np.searchsorted(r.t, g.t)
        k = k[(k > 0) & (k < len(r.t) - 1)]
        keep = np.isin(np.searchsorted(r.t, g.t), k)
        res = g.v_n[keep] - _v_from_position(r, k)
        if ideal:
            assert np.abs(res).max() < 2e-3
        else:  # the GPS velocity noise, 0.1 m/s per axis
            assert res.std() == pytest.approx(0.1, rel=0.12)
            assert np.abs(res.mean(axis=0)).max() < 0.03


def _true_specific_force_b(r):
    """Mean specific force over [t_k, t_k+1] from the true velocity, resolved in the
    mid-interval attitude: Δv/Δt + (2ω_ie + ω_en) × v − g at the mid point."""
    lat_m, alt_m = 0.5 * (r.lat[1:] + r.lat[:-1]), 0.5 * (r.alt[1:] + r.alt[:-1])
    v_m = 0.5 * (r.v_n[1:] + r.v_n[:-1])
    q0, q1 = r.q_wxyz[:-1], r.q_wxyz[1:]
    q1 = np.where((np.sum(q0 * q1, axis=1) < 0)[:, None], -q1, q1)
    C_bn = C_nb_from_q_wxyz(q_normalize(q0 + q1)).swapaxes(-1, -2)
    rate = 2 * earth.omega_ie_n(lat_m) + earth.omega_en_n(lat_m, alt_m, v_m)
    f_n = np.diff(r.v_n, axis=0) / DT + np.cross(rate, v_m) - earth.gravity_n(lat_m, alt_m)
    return np.einsum("nij,nj->ni", C_bn, f_n)


@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("seed", [4, 17])
def test_accelerometer_matches_the_true_specific_force(varied, scenario, seed):
    ideal, noisy = varied[scenario, seed, True], varied[scenario, seed, False]
    f = _true_specific_force_b(ideal.reference)
    n = len(f)
    assert np.abs(ideal.imu.acc_b[:n] - f).max() < 1e-9
    tr = noisy.meta["truth"]
    b1 = np.array(tr["acc_bias_mps2"])
    b = np.stack([np.interp(noisy.imu.t[:n], tr["bias_t_s"], b1[:, i]) for i in range(3)], -1)
    res = noisy.imu.acc_b[:n] - f @ np.array(tr["acc_M"]).T - b
    assert res.std(axis=0) == pytest.approx([tr["acc_noise_sigma_mps2"]] * 3, rel=0.03)
    assert np.abs(res.mean(axis=0)).max() < 5 * tr["acc_noise_sigma_mps2"] / np.sqrt(n)


# --- each scenario keeps its character --------------------------------------------------


def _v_body(r):
    return np.einsum("nji,nj->ni", C_nb_from_q_wxyz(r.q_wxyz), r.v_n)


@pytest.mark.parametrize("seed", [4, 17])
def test_car_stays_a_car(varied, seed):
    log = varied["car", seed, True]
    r = log.reference
    v_b = _v_body(r)
    assert np.abs(v_b[:, 1:]).max() < 1e-9 and v_b[:, 0].min() > -1e-9  # forward only
    assert (r.v_n[r.t <= 10.0] == 0).all()
    assert 15.0 < v_b[:, 0].max() <= 33.0 + 1e-9
    e = r.euler()
    assert 0.5 * DEG < np.abs(e[:, 1]).max() < 3.5 * DEG  # grades of 1.5-6 %
    yr = np.diff(np.unwrap(e[:, 2])) / DT
    assert yr.max() > 5 * DEG and yr.min() < -5 * DEG or np.ptp(np.unwrap(e[:, 2])) > 270 * DEG
    lat_acc = v_b[1:, 0] * np.abs(yr)
    assert lat_acc.max() < 0.5 * 9.81


@pytest.mark.parametrize("seed", [4, 17])
def test_flight_stays_a_coordinated_flight(varied, seed):
    log = varied["flight", seed, True]
    r, f = log.reference, log.imu.acc_b
    assert np.abs(f[:, 1]).max() < 0.01  # coordinated turns: no lateral specific force
    assert (r.v_n[r.t <= 10.0] == 0).all()
    h = r.alt - r.alt[0]
    assert h.max() > 150.0
    airborne = np.flatnonzero(h > 60.0)[0]
    assert h[airborne:].min() > 40.0
    e = r.euler()
    assert 15 * DEG < np.abs(e[:, 0]).max() <= 55 * DEG + 1e-9
    speed = np.linalg.norm(r.v_n, axis=1)
    assert speed[airborne:].min() > 28.0 and speed.max() < 63.0


@pytest.mark.parametrize("seed", [4, 17])
def test_multirotor_stays_a_multirotor(varied, seed):
    log = varied["multirotor", seed, True]
    r, f = log.reference, log.imu.acc_b
    assert np.abs(f[:, :2]).max() < 0.01 and (f[:, 2] < -0.5 * 9.8).all()  # thrust along −z
    assert (r.v_n[r.t <= 10.0] == 0).all()
    assert (r.alt - r.alt[0]).min() > -1e-6
    v_b = _v_body(r)
    assert (v_b[:, 1] > 2.0).any() and (v_b[:, 1] < -2.0).any() and (v_b[:, 0] < -2.0).any()
    assert np.linalg.norm(r.v_n[:, :2], axis=1).max() <= 12.0 + 1e-9
    assert np.abs(r.euler()[:, :2]).max() < 40 * DEG
    still = np.linalg.norm(r.v_n, axis=1) < 0.05  # hovering
    turned = np.abs(np.diff(np.unwrap(r.euler()[:, 2])))
    assert turned[still[1:]].sum() > 170 * DEG  # yaw spins in place (180-540° drawn)


@pytest.mark.parametrize("seed", [4, 17])
def test_rover_stays_a_rover(varied, seed):
    r = varied["rover", seed, True].reference
    v_b = _v_body(r)
    assert np.linalg.norm(r.v_n, axis=1).max() <= 1.5 + 1e-9
    assert (v_b[:, 0] < -0.1).mean() > 0.05  # reversing
    assert np.abs(v_b[:, 1:]).max() < 1e-9
