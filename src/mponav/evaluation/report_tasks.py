"""The independent tasks of ``mponav report``: each a pure function of its arguments.

Every task builds its own log (a seeded simulation, or a file read from the data
directory), runs estimators on the sensors only (the log handed to an estimator has no
reference and no simulator truth), scores against the reference and returns plain
JSON-ready numbers (and, for the runs that are plotted, decimated time series under the key
``series``, which the report draws but does not store).  Tasks share nothing, so a Dask run
(:mod:`mponav.evaluation.executor`) gives the numbers of a serial run.
"""

from __future__ import annotations

import math
import time
import warnings

import numpy as np

from mponav.evaluation.metrics import ANGLES, angle_stats, euler_errors
from mponav.log import SensorLog

__all__ = [
    "PEERS",
    "ins_run",
    "magcal_run",
    "paper_run",
    "real_run",
    "seed_run",
    "sensors_only",
    "speed_run",
    "sweep_cell",
]

#: the open AHRS filters run beside mponav's on real data (optional package ``[peers]``)
PEERS = ("vqf", "vqf-offline", "fusion", "madgwick")

#: points kept per plotted time series
SERIES_POINTS = 3000


def sensors_only(log) -> SensorLog:
    """The log an estimator gets: no reference, no simulator truth in the metadata."""
    meta = {k: v for k, v in log.meta.items() if k != "truth"}
    return SensorLog(imu=log.imu, mag=log.mag, gps=log.gps, reference=None, meta=meta)


def _run(method: str, log, **params):
    from mponav.estimators import make_estimator

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a run's warnings are in its notes
        return make_estimator(method, **params).run(sensors_only(log))


def _angle_table(est, ref) -> tuple[dict, np.ndarray, np.ndarray]:
    t_ref, err = euler_errors(est, ref)
    out = {a: {k: angle_stats(err[:, i])[k] for k in ("mae_deg", "std_deg", "rmse_deg")}
           for i, a in enumerate(ANGLES)}
    return out, t_ref, err


def _decimate(n: int, k: int = SERIES_POINTS) -> np.ndarray:
    return np.unique(np.linspace(0, n - 1, min(n, k)).astype(int)) if n else np.zeros(0, int)


def _notes(est) -> list[str]:
    return [str(n) for n in (est.info or {}).get("notes", [])]


# ---- simulations -------------------------------------------------------------------------

def paper_run(scenario: str, seed: int, duration_s: float, methods: list[str]) -> dict:
    """The paper's Tables 2-3 and Figs 6-9 on one fixed simulated run (the demo's): per
    method the mean / std of the absolute error and the RMSE per angle, the run time, and
    the attitude and error series for the figures."""
    from mponav.rotation import euler_from_q_wxyz
    from mponav.sim import simulate

    log = simulate(scenario, seed=seed, duration_s=duration_s)
    ref = log.reference
    out = {"scenario": scenario, "seed": seed, "duration_s": float(log.duration),
           "samples": len(log.imu), "methods": {}, "series": {}}
    keep = None
    for m in methods:
        est = _run(m, log)
        table, t_ref, err = _angle_table(est, ref)
        out["methods"][m] = {**table, "runtime_s": float(est.runtime_s), "notes": _notes(est)}
        if keep is None:
            keep = _decimate(len(t_ref))
            out["series"]["t_s"] = t_ref[keep] - t_ref[0]
            out["series"]["ref_deg"] = np.degrees(euler_from_q_wxyz(ref.q_wxyz))[keep]
        from mponav.evaluation.metrics import resample_estimate

        out["series"].setdefault("est_deg", {})[m] = np.degrees(
            euler_from_q_wxyz(resample_estimate(est, t_ref)))[keep]
        out["series"].setdefault("err_deg", {})[m] = np.degrees(err[keep])
    return out


def seed_run(scenario: str, seed: int, duration_s: float | None, methods: list[str]) -> dict:
    """One varied trajectory (``simulate(..., vary_trajectory=True)``, 1 Hz GPS): the MAE per
    angle (degrees, raw yaw error) of every method at its defaults."""
    from mponav.sim import simulate

    log = simulate(scenario, seed=seed, duration_s=duration_s, gps_rate_hz=1.0,
                   vary_trajectory=True)
    res = {}
    for m in methods:
        try:
            table, _, _ = _angle_table(_run(m, log), log.reference)
            res[m] = {a: table[a]["mae_deg"] for a in ANGLES}
        except Exception as exc:  # noqa: BLE001 - a failed run is a dropped pair, said
            res[m] = {**dict.fromkeys(ANGLES, math.nan), "error": f"{type(exc).__name__}: {exc}"}
    return {"scenario": scenario, "seed": seed, "methods": res}


def sweep_cell(scenario: str, seed: int, duration_s: float, method: str, horizon_s: float | None,
               n_terms: int | None) -> dict:
    """One cell of the paper's Table 4 (``horizon_s`` / ``n_terms`` None: ``method`` at its
    defaults, the EKF baseline row): :func:`mponav.evaluation.sweep.sweep_task`, the cell of
    ``mponav sweep``, on a simulated log, its row flattened (MAE and std per angle)."""
    from mponav.evaluation.sweep import sweep_task
    from mponav.sim import simulate

    # as `mponav sweep` runs: on the whole log (no estimator reads its reference,
    # tests/test_no_reference.py), scored against that reference
    log = simulate(scenario, seed=seed, duration_s=duration_s)
    r = sweep_task(log, method, {}, horizon_s, n_terms, None, 0.0)["row"]
    row = {"method": method, "horizon_s": horizon_s, "n_terms": n_terms,
           **{a: r[a]["mae_deg"] for a in ANGLES}, **{f"{a}_std": r[a]["std_deg"] for a in ANGLES}}
    row.update({k: r[k] for k in ("runtime_s", "us_per_sample", "gain_recomputations",
                                  "gain_seconds") if k in r})
    return row


def _outage_figures(est, ref, outage, threshold_m: float = 10.0) -> dict:
    from mponav.evaluation.nav_metrics import errors_at, position_errors, recovery_time

    e = position_errors(est, ref)
    inside = (e["t"] >= outage[0]) & (e["t"] <= outage[1]) & e["valid"]
    end = errors_at(est, ref, [outage[1]])[0]
    return {"end_horizontal_m": end["horizontal_m"], "end_velocity_m_s": end["velocity_m_s"],
            "max_horizontal_m": float(np.nanmax(e["horizontal"][inside])) if inside.any() else math.nan,
            "recovery_s": recovery_time(est, ref, outage[1], threshold_m=threshold_m)}


def _consistency(est, log) -> dict:
    """Mean position NIS of the GPS updates and mean NEES (position, velocity, attitude, 3
    dof each) at every 10th GPS epoch after the first 20 (``ins-ekf`` only: it has a P)."""
    from mponav.models.ins import nav_error

    x = est.extra
    if "gps_P" not in x:
        return {}
    nis = x["gps_nis"][:, 0]
    nis = nis[np.isfinite(nis)]
    r = log.reference
    nees = {"position": [], "velocity": [], "attitude": []}
    for g in range(20, len(x["gps_t"]), 10):
        k = int(x["gps_k"][g])
        a = np.concatenate([[r.lat[k], r.lon[k], r.alt[k]], r.v_n[k], r.q_wxyz[k]])
        b = np.concatenate([[x["lat"][k], x["lon"][k], x["alt"][k]], x["v_n"][k], est.q_wxyz[k]])
        e = nav_error(a, b)
        P = x["gps_P"][g]
        if not np.all(np.isfinite(P)):
            continue
        for name, sl in (("position", slice(0, 3)), ("velocity", slice(3, 6)),
                         ("attitude", slice(6, 9))):
            nees[name].append(float(e[sl] @ np.linalg.solve(P[sl, sl], e[sl])))
    return {"nis_position_mean": float(np.mean(nis)) if nis.size else math.nan,
            "nis_n": int(nis.size),
            **{f"nees_{k}_mean": float(np.mean(v)) if v else math.nan for k, v in nees.items()},
            "nees_n": len(nees["position"]), "dof": 3}


def _north_east(lat, lon, lat0, lon0) -> np.ndarray:
    """North / east (m) from the start, on the local tangent plane (a plot's track)."""
    from mponav import earth

    R_N, R_E = earth.radii(lat0)
    return np.column_stack([(lat - lat0) * R_N, (lon - lon0) * R_E * math.cos(lat0)])


def ins_run(scenario: str, seed: int, duration_s: float, outage: tuple[float, float],
            methods: list[str], variant: str = "default", series: bool = False) -> dict:
    """An INS/GPS run with one GPS outage: position / velocity / attitude errors, the outage
    figures, NEES/NIS (``ins-ekf``), and optionally the error series for the plots.
    ``variant``: ``default``, ``no-mag`` (use_mag off) or ``no-course`` (course_aid off)."""
    from mponav.evaluation.nav_metrics import nav_metrics, position_errors
    from mponav.sim import simulate

    log = simulate(scenario, seed=seed, duration_s=duration_s, gps_outages=[tuple(outage)],
                   vary_trajectory=seed != 0)
    kw = {"default": {}, "no-mag": {"use_mag": False}, "no-course": {"course_aid": False}}[variant]
    out = {"scenario": scenario, "seed": seed, "outage": list(outage), "variant": variant,
           "methods": {}}
    if series:
        out["series"] = {"outages": [list(outage)]}
    for m in methods:
        est = _run(m, log, **kw)
        nav = nav_metrics(est, log.reference)
        table, _, _ = _angle_table(est, log.reference)
        out["methods"][m] = {"horizontal_rmse_m": nav["horizontal_m"]["rmse"],
                             "vertical_rmse_m": nav["vertical_m"]["rmse"],
                             "velocity_rmse_m_s": nav["velocity_m_s"]["rmse"],
                             **{f"{a}_mae_deg": table[a]["mae_deg"] for a in ANGLES},
                             "outage": _outage_figures(est, log.reference, outage),
                             **_consistency(est, log), "runtime_s": float(est.runtime_s)}
        if series:
            e = position_errors(est, log.reference)
            keep = _decimate(len(e["t"]))
            s = out["series"]
            s["t_s"] = e["t"][keep]
            s.setdefault("pos_err_m", {})[m] = e["horizontal"][keep]
            s.setdefault("vel_err_m_s", {})[m] = np.linalg.norm(e["velocity"][keep], axis=1)
            r = log.reference
            s["ref_ne_m"] = _north_east(r.lat, r.lon, r.lat[0], r.lon[0])[keep]
            s.setdefault("est_ne_m", {})[m] = _north_east(
                np.interp(e["t"], est.t, est.extra["lat"]), np.interp(e["t"], est.t, est.extra["lon"]),
                r.lat[0], r.lon[0])[keep]
            s["ref_outage_mask"] = (s["t_s"] >= outage[0]) & (s["t_s"] <= outage[1])
    return out


def magcal_run(scenario: str, seed_fit: int, seed_eval: int, duration_s: float | None) -> dict:
    """The paper's harmonic calibration against the GPS course (eq. 8-15), fitted on one
    simulated drive and checked on another drive with the same iron (another seed: other
    noise and, with ``vary_trajectory``, another path): the magnetometer heading error
    against the GPS course before and after, on the evaluation drive only."""
    from mponav.calibration import HarmonicCalibration
    from mponav.calibration.apply import gps_course_pairs
    from mponav.estimators.common import resolve_declination
    from mponav.rotation import wrap_pi
    from mponav.sim import simulate

    def pairs(seed):
        log = simulate(scenario, seed=seed, duration_s=duration_s, vary_trajectory=seed != 0)
        decl, _ = resolve_declination(sensors_only(log))
        res = gps_course_pairs(sensors_only(log), gps_time_offset_s="auto")
        return res.pairs.psi_meas, wrap_pi(res.pairs.psi_ref - decl), res.notes

    from mponav.errors import MponavError

    pm_fit, pr_fit, notes = pairs(seed_fit)
    try:
        cal = HarmonicCalibration.fit(pm_fit, pr_fit, terms="auto")
    except MponavError as exc:  # a drive too short or too straight: the fit refuses, and says why
        return {"scenario": scenario, "seed_fit": seed_fit, "seed_eval": seed_eval,
                "error": " ".join(str(exc).split()), "notes": notes}
    pm, pr, notes_eval = pairs(seed_eval)
    before = np.degrees(wrap_pi(pr - pm))
    after = np.degrees(wrap_pi(pr - cal.apply(pm)))
    keep = _decimate(len(pm), 2000)
    mae_b, mae_a = float(np.mean(np.abs(before))), float(np.mean(np.abs(after)))
    grid = np.linspace(-math.pi, math.pi, 361)
    return {"scenario": scenario, "seed_fit": seed_fit, "seed_eval": seed_eval,
            "coefficients_deg": [math.degrees(c) for c in cal.coefficients],
            "n_terms": cal.n_terms, "fit_pairs": len(pm_fit), "eval_pairs": len(pm),
            "mae_before_deg": mae_b, "mae_after_deg": mae_a,
            "improvement": mae_b / mae_a if mae_a > 0 else math.inf,
            "notes": [*notes, *notes_eval, *cal.notes],
            "series": {"heading_deg": np.degrees(pm[keep]) % 360.0,
                       "before_deg": before[keep], "after_deg": after[keep],
                       "fit_heading_deg": np.degrees(grid) % 360.0,
                       "fit_err_deg": np.degrees(cal.correction(grid))}}


# ---- real data ---------------------------------------------------------------------------

def real_run(dataset: str, name: str, path: str, opts: dict, methods: list[str],
             peers: list[str], profile: str | None, in_sample: bool) -> dict:
    """One real log: every method at its defaults, ``profile`` (tuned; ``in_sample`` says
    whether it was tuned on this dataset) beside them, and the peers, on the same samples."""
    from mponav.errors import MponavError
    from mponav.evaluation.realdata import score
    from mponav.io import read_log
    from mponav.profiles import get_profile

    opts = dict(opts)
    fmt = opts.pop("format", None)
    out = {"dataset": dataset, "log": name, "path": str(path), "rows": [], "notes": []}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            log = read_log(path, format=fmt, **opts)
    except (MponavError, OSError) as exc:
        out["error"] = f"not read: {exc}"
        return out
    out["samples"] = len(log.imu)
    out["notes"] = [str(n) for n in log.meta.get("notes", [])][:20]
    uses_mag = log.mag is not None
    runs = [(m, "default", {}) for m in methods]
    if profile is not None:
        prof = get_profile(profile)
        runs += [(m, f"{profile} profile, {'in-sample' if in_sample else 'held-out'}", prof.for_method(m))
                 for m in methods]
    runs += [(m, "peer default", {} if uses_mag else {"use_mag": False}) for m in peers]
    for m, label, kw in runs:
        row = {"method": m, "params": label}
        try:
            est = _run(m, log, **kw)
            row.update(score(dataset, est, log))
            row["runtime_s"] = float(est.runtime_s)
            row["notes"] = _notes(est)[:10]
        except Exception as exc:  # noqa: BLE001 - a peer missing or failing is a row that says so
            row["error"] = f"{type(exc).__name__}: {exc}"
        out["rows"].append(row)
    return out


# ---- speed -------------------------------------------------------------------------------

def speed_run(n_samples: int, methods: list[str], repeats: int = 3) -> dict:
    """Batch samples per second of every method on the same simulated flight samples, in one
    process, each after a warm-up run (median of ``repeats``; one run for a method that
    would take more than 10 s)."""
    from mponav.estimators import available_methods
    from mponav.sim import simulate

    log = simulate("flight", seed=0, duration_s=n_samples / 100.0)
    n = len(log.imu)
    rates = {}
    for m in methods:
        if m not in available_methods():
            rates[m] = {"error": "not installed"}
            continue
        try:
            warm = _run(m, log.slice_time(0.0, 20.0))
            # a slow method (a pure-Python peer) is timed once: the figure is clear anyway
            slow = warm.runtime_s * n / max(len(warm.t), 1) > 10.0
            times = []
            for _ in range(1 if slow else repeats):
                t0 = time.perf_counter()
                est = _run(m, log)
                rt = est.runtime_s if np.isfinite(est.runtime_s) else time.perf_counter() - t0
                times.append(rt)
            rates[m] = {"samples_per_s": n / float(np.median(times)), "median_s": float(np.median(times)),
                        "runs": len(times)}
        except Exception as exc:  # noqa: BLE001 - one method failing leaves the others measured
            rates[m] = {"error": f"{type(exc).__name__}: {exc}"}
    return {"samples": n, "repeats": repeats, "rates": rates}
