"""No estimator reads the log's reference (truth): not for the declination, a clock or an
initial state.  The same sensors give the identical estimate whether the reference is there,
absent or wrong; the ANSFL reader's DOT timing does not depend on the DJI attitude columns."""

from __future__ import annotations

import copy
import csv
import math
import shutil

import numpy as np
import pytest

from mponav.estimators import make_estimator
from mponav.estimators.common import resolve_declination
from mponav.log import ReferenceStream
from mponav.rotation import q_from_rotvec, q_multiply

AHRS_METHODS = ["ekf", "mpo", "mpo-paper"]
INS_METHODS = ["ins-ekf", "ins-mpo"]
FAR_RAD = 1000e3 / 6371e3  # 1000 km of latitude


@pytest.fixture(scope="module")
def dated_log():
    """30 s simulated car with a date and a GPS, but no declination in its metadata: the
    declination has to come from a position and the date."""
    from mponav.sim import simulate

    log = simulate("car", seed=0, duration_s=30)
    log.meta.pop("declination_rad")
    assert log.meta["date"] and log.reference.has_position
    return log


def _without_gps(log):
    out = copy.copy(log)
    out.meta = dict(log.meta)
    out.gps = None
    return out


def _variants(log):
    """The log as it is, without its reference, and with a wrong one (rotated 30° about the
    vertical, its positions 1000 km away)."""
    r = log.reference
    dq = q_from_rotvec(np.array([0.0, 0.0, math.radians(30.0)]))
    wrong = ReferenceStream(r.t, q_multiply(dq, r.q_wxyz), r.lat + FAR_RAD, r.lon + FAR_RAD,
                            r.alt + 500.0, r.v_n[:, ::-1].copy(), valid=r.valid)
    none, bad = copy.copy(log), copy.copy(log)
    none.meta, bad.meta = dict(log.meta), dict(log.meta)
    none.reference, bad.reference = None, wrong
    return {"original": log, "no reference": none, "wrong reference": bad}


def _assert_same_estimates(method, logs):
    ests = {k: make_estimator(method).run(v) for k, v in logs.items()}
    base = ests["original"]
    assert np.isfinite(base.q_wxyz).any()
    for k, e in ests.items():
        assert np.array_equal(e.t, base.t), (method, k)
        assert np.array_equal(e.q_wxyz, base.q_wxyz, equal_nan=True), (method, k)
        for key in ("lat", "lon", "alt", "v_n"):
            if key in (base.extra or {}):
                assert np.array_equal(e.extra[key], base.extra[key], equal_nan=True), (method, k, key)
        assert e.info.get("notes") == base.info.get("notes"), (method, k)


def test_declination_never_from_the_reference(dated_log):
    logs = _variants(_without_gps(dated_log))
    d = {k: resolve_declination(v) for k, v in logs.items()}
    assert d["original"] == d["no reference"] == d["wrong reference"]
    assert d["original"][0] == 0.0
    assert "--declination" in d["original"][1] and "--location" in d["original"][1]


def test_declination_sources_in_order(dated_log):
    ref = dated_log.meta["start"]
    log = _without_gps(dated_log)
    log.meta["location"] = {"lat_deg": ref["lat_deg"], "lon_deg": ref["lon_deg"], "alt_m": ref["alt_m"]}
    d_loc, why = resolve_declination(log)
    assert "given location" in why
    # the simulator's truth: the same place and date
    assert d_loc == pytest.approx(dated_log.meta["truth"]["declination_rad"], abs=1e-6)
    # a GPS fix wins over the given location, the log's declination over both
    with_gps = copy.copy(dated_log)
    with_gps.meta = dict(log.meta, location={"lat_deg": 0.0, "lon_deg": 0.0})
    assert "GPS position" in resolve_declination(with_gps)[1]
    assert resolve_declination(with_gps)[0] == pytest.approx(d_loc, abs=1e-3)
    with_gps.meta["declination_rad"] = 0.1
    assert resolve_declination(with_gps)[0] == 0.1
    # a magnetic reference no longer forces 0: the reference's metadata is not the sensors'
    log.meta["heading_reference"] = "magnetic"
    assert resolve_declination(log)[0] == d_loc
    # without a date the location is not enough
    log.meta.pop("date")
    assert resolve_declination(log)[0] == 0.0 and "date" in resolve_declination(log)[1]


@pytest.mark.parametrize("method", AHRS_METHODS)
def test_ahrs_identical_without_gps_and_any_reference(dated_log, method):
    # On the old code the reference position fed the declination here (about 5°).
    _assert_same_estimates(method, _variants(_without_gps(dated_log)))


@pytest.mark.parametrize("method", AHRS_METHODS + INS_METHODS)
def test_identical_with_gps_and_any_reference(dated_log, method):
    _assert_same_estimates(method, _variants(dated_log))


def test_cli_run_byte_identical_without_reference_csv(dated_log, tmp_path):
    from mponav.cli import main as cli
    from mponav.io import write_native

    a = write_native(_without_gps(dated_log), tmp_path / "with_ref")
    b = tmp_path / "without_ref"
    shutil.copytree(a, b)
    (b / "reference.csv").unlink()
    assert (a / "reference.csv").exists()
    outs = []
    for folder in (a, b):
        out = tmp_path / f"{folder.name}.csv"
        assert cli.main(["run", str(folder), "--method", "ekf", "--out", str(out), "-q"]) == 0
        outs.append(out.read_bytes())
    assert len(outs[0]) > 1000 and outs[0] == outs[1]


# ---------------------------------------------------------------------------------------------
# ANSFL: the DOT clock offset from sensor data only


def _ansfl_folder():
    from mponav.errors import LogFormatError
    from mponav.io.datadir import dataset_path

    try:
        folder = dataset_path("ansfl")
    except LogFormatError as e:
        pytest.skip(f"real data absent: {e}")
    dot1 = sorted(folder.glob("Xsens DOT1_*.csv"))
    air = sorted(q for q in folder.glob("*.csv") if "airdata" in q.name.lower())
    if not dot1 or not air:
        pytest.skip(f"real data absent: {folder}/Xsens DOT1_*.csv or the AirData CSV")
    return folder, dot1[0], air[0]


def _airdata_copy(src, dst, *, drop: bool):
    """The AirData CSV with roll/pitch/compass_heading replaced by noise (or dropped)."""
    rng = np.random.default_rng(3)
    with open(src, newline="", encoding="utf-8-sig") as fh:
        rows = list(csv.reader(fh))
    names = ("roll", "pitch", "compass_heading")
    att = [j for j, h in enumerate(rows[0]) if h.strip().split("(")[0] in names]
    assert len(att) == 3
    for r in rows[1:]:
        for j in att:
            if j < len(r):
                r[j] = f"{rng.uniform(-180.0, 180.0):.1f}"
    if drop:
        rows = [[c for j, c in enumerate(r) if j not in att] for r in rows]
    with open(dst, "w", newline="", encoding="utf-8") as fh:
        csv.writer(fh).writerows(rows)


@pytest.mark.realdata
@pytest.mark.parametrize("drop", [False, True], ids=["scrambled", "dropped"])
def test_ansfl_dot_timing_independent_of_dji_attitude(tmp_path, drop):
    from mponav.io import read_log

    folder, dot1, air = _ansfl_folder()
    (tmp_path / dot1.name).symlink_to(dot1)
    _airdata_copy(air, tmp_path / air.name, drop=drop)
    a = read_log(folder, format="ansfl", dot=1)
    b = read_log(tmp_path, format="ansfl", dot=1)
    assert a.meta["clock_offset_s"] == b.meta["clock_offset_s"]
    assert "sensor data only" in a.meta["clock_offset_method"]
    np.testing.assert_array_equal(a.imu.t, b.imu.t)
    np.testing.assert_array_equal(a.mag.t, b.mag.t)
    for k in ("t", "lat", "lon", "alt", "v_n"):
        np.testing.assert_array_equal(getattr(a.gps, k), getattr(b.gps, k))
    assert a.meta["declination_rad"] == b.meta["declination_rad"]
    if drop:
        assert b.reference is None and "heading_reference" not in b.meta
    else:
        assert not np.allclose(a.reference.q_wxyz, b.reference.q_wxyz, equal_nan=True)
        assert b.meta["reference_latency_s"] == 0.0  # noise: no latency found, none applied


@pytest.mark.realdata
def test_ansfl_sensor_offset_and_the_airdata_attitude_lag():
    """The sensor-only offset differs from the DJI-attitude one by the lag of the AirData
    attitude columns behind its own velocity columns, found from the AirData alone."""
    from mponav.io import read_log

    folder, _, _ = _ansfl_folder()
    sensor = read_log(folder, format="ansfl", dot=1)
    by_ref = read_log(folder, format="ansfl", dot=1, offset_signal="rate")
    assert sensor.meta["clock_offset_correlation"] > 0.85
    lag = sensor.meta["reference_latency_s"]
    assert 0.05 < lag < 0.2 and sensor.meta["reference_latency_correlation"] > 0.7
    assert abs((by_ref.meta["clock_offset_s"] - sensor.meta["clock_offset_s"]) - lag) < 0.02
