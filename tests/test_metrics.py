"""Evaluation metrics, report and plots: closed forms and round trips."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from mponav.errors import MponavError
from mponav.estimators.base import Estimate
from mponav.evaluation.metrics import (
    angle_stats,
    attitude_metrics,
    broad_errors,
    broad_metrics,
    euler_errors,
    resample_estimate,
)
from mponav.evaluation.report import (
    comparison_table,
    quaternion_table,
    report_dict,
    skipped_notes,
    stream_notes,
    write_json,
)
from mponav.log import ImuStream, MagStream, ReferenceStream, SensorLog
from mponav.rotation import (
    q_canonical,
    q_from_rotvec,
    q_multiply,
    q_normalize,
    q_wxyz_from_euler,
)

D = np.pi / 180.0


def q_axis(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return q_from_rotvec(np.asarray(angle, float)[..., None] * axis)


def same_rotation(q1, q2, atol=1e-12):
    np.testing.assert_allclose(q_canonical(q1), q_canonical(q2), rtol=0, atol=atol)


def trajectory(n, rng, *, yaw_rate=0.9):
    """A smooth attitude history whose yaw passes through ±180°; roll, pitch within ±40°."""
    t = np.arange(n) / 50.0
    euler = np.column_stack([
        0.6 * np.sin(0.7 * t + rng.uniform(0, 6)),
        0.5 * np.sin(0.4 * t + rng.uniform(0, 6)),
        np.pi - 0.3 + yaw_rate * t,
    ])
    return t, euler


def ref_stream(t, q, valid=None):
    return ReferenceStream(t=t, q_wxyz=q, valid=valid)


# ---- resampling ---------------------------------------------------------------------------

def test_slerp_midpoint_about_one_axis():
    theta = 1.3
    est = Estimate("x", np.array([0.0, 1.0]), np.stack([[1.0, 0, 0, 0], q_axis([0, 0, 1], theta)]))
    q = resample_estimate(est, np.array([0.5, 0.25]))
    same_rotation(q[0], q_axis([0, 0, 1], theta / 2))
    same_rotation(q[1], q_axis([0, 0, 1], theta / 4))


def test_slerp_matches_scipy_on_random_rotations():
    rng = np.random.default_rng(3)
    n = 40
    t = np.cumsum(rng.uniform(0.01, 0.1, n))
    q = q_canonical(rng.normal(size=(n, 4)))
    # Consecutive samples less than 180° apart, as slerp needs (shortest arc is unique).
    for k in range(1, n):
        q[k] = q_multiply(q[k - 1], q_from_rotvec(rng.normal(size=3) * 0.5))
    t_ref = rng.uniform(t[0], t[-1], 200)
    got = resample_estimate(Estimate("x", t, q), t_ref)
    rot = Slerp(t, Rotation.from_quat(q[:, [1, 2, 3, 0]]))(t_ref).as_quat()
    same_rotation(got, rot[:, [3, 0, 1, 2]], atol=1e-12)


def test_slerp_exact_at_samples_and_sign_invariant():
    rng = np.random.default_rng(4)
    t, euler = trajectory(30, rng)
    q = q_wxyz_from_euler(euler)
    est = Estimate("x", t, q)
    np.testing.assert_array_equal(resample_estimate(est, t), q_normalize(q))
    flipped = q.copy()
    flipped[1::2] *= -1.0  # q and -q are the same attitude: interpolation must not care
    mid = 0.5 * (t[:-1] + t[1:])
    same_rotation(resample_estimate(Estimate("x", t, flipped), mid),
                  resample_estimate(est, mid))


def test_resample_excludes_outside_span_and_nan_neighbours():
    q = np.tile([1.0, 0, 0, 0], (4, 1))
    q[2] = np.nan
    est = Estimate("x", np.array([0.0, 1.0, 2.0, 3.0]), q)
    got = resample_estimate(est, np.array([-0.1, 0.5, 1.0, 1.5, 2.5, 3.0, 3.1]))
    finite = np.isfinite(got).all(axis=1)
    # 1.0 is a sample itself (its NaN neighbour does not matter); 1.5 and 2.5 touch the NaN.
    np.testing.assert_array_equal(finite, [False, True, True, False, False, True, False])


def test_resample_rejects_non_increasing_time():
    est = Estimate("x", np.array([0.0, 1.0, 1.0]), np.tile([1.0, 0, 0, 0], (3, 1)))
    with pytest.raises(ValueError, match="strictly increasing"):
        resample_estimate(est, np.array([0.5]))


# ---- Euler errors -------------------------------------------------------------------------

def test_constant_heading_error_about_vertical():
    rng = np.random.default_rng(5)
    t, euler = trajectory(400, rng)
    q_ref = q_wxyz_from_euler(euler)
    delta = 7.5 * D
    q_est = q_multiply(q_axis([0, 0, 1], delta), q_ref)  # C_est = Rz(δ) C_ref: yaw + δ
    est, ref = Estimate("x", t, q_est, runtime_s=0.5), ref_stream(t, q_ref)
    _, err = euler_errors(est, ref)
    np.testing.assert_allclose(err[:, 2], delta, rtol=0, atol=1e-12)
    np.testing.assert_allclose(err[:, :2], 0.0, rtol=0, atol=1e-12)
    m = attitude_metrics(est, ref)
    for key in ("mae_deg", "rmse_deg", "max_deg"):
        assert m["yaw"][key] == pytest.approx(7.5, abs=1e-10)
        assert m["roll"][key] == pytest.approx(0.0, abs=1e-10)
    assert m["yaw"]["std_deg"] == pytest.approx(0.0, abs=1e-10)
    assert m["evaluated_samples"] == 400 and m["excluded_samples"] == 0
    assert m["samples_per_s"] == pytest.approx(400 / 0.5, rel=1e-12)
    b = m["quaternion"]
    assert b["heading_rmse_deg"] == pytest.approx(7.5, abs=1e-10)
    assert b["total_rmse_deg"] == pytest.approx(7.5, abs=1e-10)
    assert b["inclination_rmse_deg"] == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("k, axis", [(0, [1, 0, 0]), (1, [0, 1, 0])])
def test_constant_roll_and_pitch_errors(k, axis):
    rng = np.random.default_rng(6 + k)
    t, euler = trajectory(300, rng)
    if k == 1:
        euler[:, 0] = 0.0  # Rz Ry(θ) Ry(δ) = Rz Ry(θ+δ) only without roll
    q_ref = q_wxyz_from_euler(euler)
    delta = -3.25 * D
    q_est = q_multiply(q_ref, q_axis(axis, delta))  # body-frame error: that angle + δ
    _, err = euler_errors(Estimate("x", t, q_est), ref_stream(t, q_ref))
    expected = np.zeros(3)
    expected[k] = delta
    np.testing.assert_allclose(err, np.tile(expected, (len(t), 1)), rtol=0, atol=1e-12)


@pytest.mark.parametrize("k", [0, 2])
@pytest.mark.parametrize("est_deg, ref_deg, want_deg", [(179, -179, -2), (-179, 179, 2),
                                                         (180, -180, 0), (-170, 175, 15)])
def test_wrap_around_is_not_an_error(k, est_deg, ref_deg, want_deg):
    e_est, e_ref = np.zeros((2, 3)), np.zeros((2, 3))
    e_est[:, k], e_ref[:, k] = est_deg * D, ref_deg * D
    t = np.array([0.0, 1.0])
    _, err = euler_errors(Estimate("x", t, q_wxyz_from_euler(e_est)),
                          ref_stream(t, q_wxyz_from_euler(e_ref)))
    np.testing.assert_allclose(np.degrees(err[:, k]), want_deg, rtol=0, atol=1e-9)
    assert (np.abs(err) <= np.pi).all()


def test_invalid_nan_skipped_and_outside_samples_do_not_count():
    t = np.arange(0, 10, 0.1)
    q_ref = np.tile([1.0, 0, 0, 0], (len(t), 1))
    valid = np.ones(len(t), bool)
    valid[10:20] = False  # t in [1.0, 2.0)
    q_ref[30] = np.nan
    # Estimate covers [0.5, 9.0]; 10° yaw error before t = 2.5 s and 4° after.
    t_est = np.arange(0.5, 9.0 + 1e-9, 0.05)
    yaw = np.where(t_est < 2.5, 10.0, 4.0) * D
    q_est = q_axis([0, 0, 1], yaw)
    est, ref = Estimate("x", t_est, q_est), ref_stream(t, q_ref, valid)
    _, err = euler_errors(est, ref, skip_s=2.0)
    counted = np.isfinite(err[:, 2])
    expected = (t >= 2.5 - 1e-9) & (t <= 9.0 + 1e-9)
    expected[30] = False
    np.testing.assert_array_equal(counted, expected)
    m = attitude_metrics(est, ref, skip_s=2.0)
    assert m["yaw"]["max_deg"] == pytest.approx(4.0, abs=1e-9)
    assert m["evaluated_samples"] == expected.sum()
    assert m["excluded_samples"] == len(t) - expected.sum()
    assert broad_metrics(est, ref, skip_s=2.0)["n"] == expected.sum()
    with pytest.raises(ValueError, match="skip_s"):
        attitude_metrics(est, ref, skip_s=-1.0)


def test_no_overlap_raises_a_typed_error():
    est = Estimate("ekf", np.array([0.0, 1.0]), np.tile([1.0, 0, 0, 0], (2, 1)))
    ref = ref_stream(np.array([5.0, 6.0]), np.tile([1.0, 0, 0, 0], (2, 1)))
    with pytest.raises(MponavError, match="no reference sample.*'ekf'"):
        attitude_metrics(est, ref)


def test_angle_stats_closed_form():
    s = angle_stats(np.array([1.0, -2.0, 3.0, np.nan]) * D)
    assert s["n"] == 3
    assert s["mae_deg"] == pytest.approx(2.0, rel=1e-12)
    assert s["std_deg"] == pytest.approx(np.sqrt(2.0 / 3.0), rel=1e-12)
    assert s["rmse_deg"] == pytest.approx(np.sqrt(14.0 / 3.0), rel=1e-12)
    assert s["max_deg"] == pytest.approx(3.0, rel=1e-12)
    empty = angle_stats(np.array([np.nan]))
    assert empty["n"] == 0 and np.isnan(empty["mae_deg"])
    with pytest.raises(ValueError, match="1-D"):
        angle_stats(np.zeros((3, 3)))


# ---- BROAD quaternion errors --------------------------------------------------------------

def test_broad_errors_split_heading_and_inclination():
    rng = np.random.default_rng(11)
    n = 500
    a = rng.uniform(-np.pi, np.pi, n)  # heading part
    b = rng.uniform(-np.pi, np.pi, n)  # inclination part, about a random horizontal axis
    phi = rng.uniform(0, 2 * np.pi, n)
    h = np.column_stack([np.cos(phi), np.sin(phi), np.zeros(n)])
    q_err = q_multiply(q_from_rotvec(a[:, None] * [0, 0, 1]), q_from_rotvec(b[:, None] * h))
    q_ref = q_canonical(rng.normal(size=(n, 4)))
    q_est = q_multiply(q_err, q_ref)
    q_est[::2] *= -1.0  # the sign of a quaternion must not matter
    e = broad_errors(q_est, q_ref)
    np.testing.assert_allclose(e["heading"], np.abs(a), rtol=0, atol=1e-7)
    np.testing.assert_allclose(e["inclination"], np.abs(b), rtol=0, atol=1e-7)
    total = 2 * np.arccos(np.abs(np.cos(a / 2) * np.cos(b / 2)))
    np.testing.assert_allclose(e["total"], total, rtol=0, atol=1e-7)


def test_broad_metrics_about_x_is_inclination_only():
    rng = np.random.default_rng(12)
    t, euler = trajectory(200, rng)
    q_ref = q_wxyz_from_euler(euler)
    q_est = q_multiply(q_axis([1, 0, 0], 4.0 * D), q_ref)  # earth-frame tilt error
    m = broad_metrics(Estimate("x", t, q_est), ref_stream(t, q_ref))
    assert m["inclination_rmse_deg"] == pytest.approx(4.0, abs=1e-9)
    assert m["total_rmse_deg"] == pytest.approx(4.0, abs=1e-9)
    assert m["heading_rmse_deg"] == pytest.approx(0.0, abs=1e-9)
    assert m["n"] == 200


def test_broad_errors_shape_check():
    with pytest.raises(ValueError, match="q_est and q_ref"):
        broad_errors(np.zeros((3, 4)), np.zeros((2, 4)))


# ---- report -------------------------------------------------------------------------------

def _results():
    t = np.arange(0, 5, 0.02)
    q_ref = np.tile([1.0, 0, 0, 0], (len(t), 1))
    ref = ref_stream(t, q_ref)
    out = {}
    for name, deg in (("ekf", 2.0), ("mpo", 0.5)):
        est = Estimate(name, t, q_axis([0, 0, 1], np.full(len(t), deg * D)), runtime_s=0.1)
        out[name] = attitude_metrics(est, ref)
    return out


def test_report_json_shape_and_round_trip(tmp_path):
    res = _results()
    res["mpo"]["runtime_s"] = float("nan")  # must become null, not an invalid NaN token
    rep = report_dict(res, log="car.log", samples=250, notes=["no GPS: x"])
    path = write_json(rep, tmp_path / "sub" / "r.json")
    back = json.loads(path.read_text())
    assert set(back) >= {"methods", "log", "samples", "notes"}
    assert back["log"] == "car.log" and back["samples"] == 250
    assert list(back["methods"]) == ["ekf", "mpo"]
    for m in back["methods"].values():
        for a in ("roll", "pitch", "yaw"):
            assert set(m[a]) >= {"mae_deg", "std_deg", "rmse_deg", "max_deg"}
        assert "runtime_s" in m and "samples_per_s" in m
    assert back["methods"]["ekf"]["yaw"]["mae_deg"] == pytest.approx(2.0, abs=1e-9)
    assert back["methods"]["mpo"]["runtime_s"] is None
    assert "NaN" not in path.read_text()


def test_comparison_table_has_a_row_per_method_with_the_numbers():
    res = _results()
    text = comparison_table(res, title="T")
    lines = text.splitlines()
    assert lines[0] == "T"
    row = next(l for l in lines if l.startswith("ekf"))
    cells = row.split()
    # mean, std for roll, pitch, yaw; RMSE roll, pitch, yaw; runtime
    assert [float(c) for c in cells[1:]] == pytest.approx([0, 0, 0, 0, 2, 0, 0, 0, 2, 0.1], abs=1e-4)
    assert any(l.startswith("mpo") for l in lines)
    header = next(l for l in lines if l.startswith("method"))
    assert len(header) == len(row)


def test_quaternion_table_rows():
    lines = quaternion_table(_results()).splitlines()
    cells = next(l for l in lines if l.startswith("ekf")).split()
    # total, heading, inclination RMSE of a pure 2° heading error
    assert [float(c) for c in cells[1:]] == pytest.approx([2.0, 2.0, 0.0], abs=1e-4)


def test_stream_and_skipped_notes():
    imu = ImuStream(np.arange(3.0), np.zeros((3, 3)), np.zeros((3, 3)))
    log = SensorLog(imu=imu, meta={"skipped_samples": {"imu": 2, "mag": 0}})
    notes = stream_notes(log)
    assert any("no magnetometer" in n and "heading unobservable" in n for n in notes)
    assert any("no GPS" in n and "acceleration compensation" in n for n in notes)
    assert skipped_notes(log) == ["skipped 2 non-finite imu samples (kept 3)"]
    log.mag = MagStream(np.arange(3.0), np.ones((3, 3)))
    assert not any("magnetometer" in n for n in stream_notes(log))


# ---- plots --------------------------------------------------------------------------------

def test_break_wraps_inserts_gaps_only_at_jumps():
    from mponav.plots import break_wraps

    t, y = break_wraps(np.arange(5.0), np.array([170.0, 179.0, -179.0, -170.0, -160.0]))
    assert np.isnan(y[2]) and np.isnan(t[2]) and np.isfinite(np.delete(y, 2)).all()
    assert len(y) == 6


def test_plot_comparison_writes_pngs(tmp_path):
    from mponav.plots import plot_comparison

    rng = np.random.default_rng(2)
    t, euler = trajectory(500, rng, yaw_rate=2.0)
    q_ref = q_wxyz_from_euler(euler)
    ests = [Estimate("ekf", t, q_multiply(q_axis([0, 0, 1], 3 * D), q_ref)),
            Estimate("mpo", t, q_multiply(q_ref, q_axis([1, 0, 0], -2 * D)))]
    paths = plot_comparison(ref_stream(t, q_ref), ests, tmp_path / "plots", title="test")
    assert [p.name for p in paths] == ["attitude.png", "errors.png"]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
