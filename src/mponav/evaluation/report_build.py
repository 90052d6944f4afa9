"""``mponav report``: every table and figure the results rest on, from one command.

:func:`build_report` plans the independent tasks (:mod:`mponav.evaluation.report_tasks`),
runs them on an :class:`~mponav.evaluation.executor.Executor` (serial or Dask: the same
numbers), and returns ``results`` (JSON-ready: every per-seed and per-trial number, the
summaries and paired tests, the provenance) and ``series`` (the decimated time series the
figures are drawn from).  :func:`write_report` writes ``results.json``, ``report.md`` (with
its figures in ``figures/``) and ``report.html`` (one file, the same figures embedded as
data URIs, no script, no network request).

Sections and what of the paper each reproduces:

1. The paper's Tables 2-3 (MAE and std of the absolute error per angle, EKF / MPO /
   ``mpo-paper``) on the simulated car and flight of the demo (fixed seed), with the paper's
   own figures beside them for orientation (its data were real, ours simulated), and its
   Figs 6-9 (attitude and error over time, EKF against MPO).
2. Table 4: the MPO's prediction horizon Tp × Kautz terms N with the computation time.
3. Spread over seeds: varied trajectories (``simulate(..., vary_trajectory=True)``), mean,
   std and 95 % interval per method and angle, and the paired MPO − EKF tests with their
   verdict in words (:mod:`mponav.evaluation.paired`).
4. The magnetometer's harmonic calibration against the GPS course (eq. 8-15), fitted on one
   drive and checked on another.
5. Real data: every dataset of the data directory with a reference, the defaults first, the
   tuned profiles beside them labelled in-sample or held-out, the peers on the same samples.
6. INS/GPS: position and velocity error over time with the GPS outage shaded, the outage
   table, NEES/NIS, and ``ins-mpo`` against ``ins-ekf`` over the seeds.
7. Speed: batch samples per second of every method, VQF beside them, in one process.
"""

from __future__ import annotations

import base64
import html
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mponav.evaluation import report_tasks as tasks
from mponav.evaluation.metrics import ANGLES
from mponav.evaluation.paired import ALPHA, paired_stats, verdict
from mponav.evaluation.report import _clean  # the JSON-ready copy of every mponav JSON

__all__ = ["PAPER_TABLES", "ReportSettings", "build_report", "write_report"]

#: the paper's own results (MAE, degrees; real car and flight, METHOD.md §1), for orientation
PAPER_TABLES = {
    "flight": {"MPO (Tp=2 s, N=5)": (2.1206, 1.1052, 0.1101), "EKF": (2.2053, 1.4249, 0.3524),
               "MPO (Tp=2 s, N=10)": (2.0012, 0.8976, 0.0234),
               "MPO (Tp=4 s, N=5)": (2.2117, 0.9943, 0.1075)},
    "car": {"MPO": (0.3883, 0.1326, 2.0152), "EKF": (0.5894, 0.1586, 13.6646)},
}

AHRS_METHODS = ("ekf", "mpo", "mpo-paper")
INS_METHODS = ("ins-ekf", "ins-mpo")
SPEED_METHODS = ("ekf", "mpo", "mpo-paper", "ins-ekf", "ins-mpo", "vqf", "vqf-offline", "fusion",
                 "madgwick")


@dataclass(frozen=True)
class ReportSettings:
    """What a report runs; ``quick()`` is the reduced set (a smoke run, CI)."""

    seeds: int = 30
    paper_duration_s: float = 300.0
    seed_duration_s: float | None = None  # None: the scenario's nominal 300 s
    spread_scenarios: tuple[str, ...] = ("car", "flight", "multirotor")
    sweep_horizons: tuple[float, ...] = (1.0, 2.0, 4.0)
    sweep_terms: tuple[int, ...] = (3, 5, 10)
    sweep_duration_s: float = 300.0
    ins_scenarios: tuple[str, ...] = ("car", "flight")
    ins_duration_s: float = 300.0
    ins_outage: tuple[float, float] = (150.0, 180.0)  # a 30 s GPS outage
    ins_variants: tuple[str, ...] = ("default", "no-mag", "no-course")
    speed_samples: int = 100_000
    real_quick: bool = False
    peers: tuple[str, ...] = tasks.PEERS
    speed_methods: tuple[str, ...] = SPEED_METHODS
    quick: bool = False
    extra: dict = field(default_factory=dict)

    @classmethod
    def quick_set(cls, seeds: int = 3) -> ReportSettings:
        return cls(seeds=seeds, paper_duration_s=60.0, seed_duration_s=60.0,
                   spread_scenarios=("car", "flight"), sweep_horizons=(2.0,), sweep_terms=(3, 5),
                   sweep_duration_s=30.0, ins_scenarios=("car",), ins_duration_s=60.0,
                   ins_outage=(30.0, 40.0), ins_variants=("default",), speed_samples=10_000,
                   real_quick=True, peers=("vqf",),
                   speed_methods=("ekf", "mpo", "ins-ekf", "ins-mpo", "vqf"), quick=True)


def _interval(x) -> dict:
    """Mean, std and the 95 % t-interval of the mean of ``x`` (NaN dropped)."""
    from scipy import stats

    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    n = len(x)
    if n == 0:
        return {"n": 0, "mean": math.nan, "std": math.nan, "ci_lo": math.nan, "ci_hi": math.nan}
    mean = float(x.mean())
    std = float(x.std(ddof=1)) if n > 1 else math.nan
    half = float(stats.t.ppf(0.975, n - 1) * std / math.sqrt(n)) if n > 1 else math.nan
    return {"n": n, "mean": mean, "std": std, "ci_lo": mean - half, "ci_hi": mean + half}


def _strip(d):
    """A copy without the ``series`` entries (drawn, not stored)."""
    if isinstance(d, dict):
        return {k: _strip(v) for k, v in d.items() if k != "series"}
    if isinstance(d, list):
        return [_strip(v) for v in d]
    return d


def _paired_block(per_seed: list[dict], a: str, b: str, keys, label_a: str, label_b: str) -> dict:
    out = {}
    for k in keys:
        xa = [r["methods"][a].get(k, math.nan) for r in per_seed]
        xb = [r["methods"][b].get(k, math.nan) for r in per_seed]
        s = paired_stats(xa, xb)
        s["verdict"] = verdict(s, label_a, label_b)
        out[k] = s
    return out


def build_report(settings: ReportSettings, executor, *, data=None, argv=None,
                 log=print) -> tuple[dict, dict]:
    """Run every section on ``executor``; returns ``(results, series)``."""
    from mponav.estimators import available_methods
    from mponav.evaluation.provenance import file_checksums, provenance
    from mponav.evaluation.realdata import BENCH_NAME, TUNED_PROFILE, real_datasets
    from mponav.io.datadir import data_dir
    from mponav.profiles import get_profile, params_report

    # taken first: the commit and versions of the code that runs (not of a tree edited since)
    prov = provenance(argv=argv, parameters=params_report(sorted(
        m for m in (*AHRS_METHODS, *INS_METHODS) if m in available_methods())))
    # the data directory first: a wrong --data fails before anything runs; none found at
    # all (a fresh checkout, CI) leaves the real-data section saying so
    from mponav.errors import MponavError

    try:
        base, no_data = data_dir(data), None
    except MponavError as exc:
        if data is not None:
            raise
        base, no_data = None, " ".join(str(exc).split())
    have = set(available_methods())
    ahrs = [m for m in AHRS_METHODS if m in have]
    ins = [m for m in INS_METHODS if m in have]
    peers = [m for m in settings.peers if m in have]
    seeds = list(range(settings.seeds))
    timing: dict[str, float] = {}
    t_all = time.perf_counter()

    def section(name, fn, items, desc):
        t0 = time.perf_counter()
        log(f"{desc}: {len(items)} task(s)")
        res = executor.map(fn, items, desc=desc)
        timing[name] = time.perf_counter() - t0
        return res

    # 1. the paper's tables and figures, 3. the spread, 2. table 4, 4. mag calibration:
    # one map per kind so the progress bar says what runs
    paper = section("paper", tasks.paper_run,
                    [{"scenario": sc, "seed": 0, "duration_s": settings.paper_duration_s, "methods": ahrs}
                     for sc in ("car", "flight")], "paper tables (car, flight)")
    spread = section("spread", tasks.seed_run,
                     [{"scenario": sc, "seed": s, "duration_s": settings.seed_duration_s, "methods": ahrs}
                      for sc in settings.spread_scenarios for s in seeds],
                     f"spread ({settings.seeds} seeds)")
    cells = [{"scenario": "flight", "seed": 0, "duration_s": settings.sweep_duration_s,
                  "method": "mpo-paper", "horizon_s": h, "n_terms": n}
             for h in settings.sweep_horizons for n in settings.sweep_terms]
    cells.append({"scenario": "flight", "seed": 0, "duration_s": settings.sweep_duration_s,
                      "method": "ekf", "horizon_s": None, "n_terms": None})
    sweep = section("table4", tasks.sweep_cell, cells, "table 4 (Tp x N)")
    magcal = section("magcal", tasks.magcal_run,
                     [{"scenario": "car", "seed_fit": 0, "seed_eval": 1,
                           "duration_s": settings.paper_duration_s}], "magnetometer calibration")[0]

    # 5. real data
    items = real_datasets(base, quick=settings.real_quick) if base is not None else []
    real_items = []
    for ds, name, path, opts in items:
        prof = TUNED_PROFILE.get(ds)
        in_sample = prof is not None and get_profile(prof).in_sample(BENCH_NAME.get(ds, ds))
        real_items.append({"dataset": ds, "name": name, "path": str(path), "opts": opts,
                               "methods": [m for m in ("ekf", "mpo") if m in have], "peers": peers,
                               "profile": prof, "in_sample": in_sample})
    real = section("real", tasks.real_run, real_items, "real data") if real_items else []

    # 6. INS/GPS
    ins_items = [{"scenario": sc, "seed": s, "duration_s": settings.ins_duration_s,
                      "outage": settings.ins_outage, "methods": ins, "variant": v,
                      "series": (s == 0 and v == "default")}
                 for sc in settings.ins_scenarios for v in settings.ins_variants for s in seeds
                 if v == "default" or sc == "car"]
    ins_res = section("ins", tasks.ins_run, ins_items, "INS/GPS") if ins else []

    # 7. speed: one task, alone, so nothing else runs beside it on its worker's core
    speed = section("speed", tasks.speed_run,
                    [{"n_samples": settings.speed_samples,
                          "methods": list(settings.speed_methods)}],
                    "speed")[0]
    timing["total"] = time.perf_counter() - t_all

    # ---- summaries --------------------------------------------------------------------
    spread_by = {sc: [r for r in spread if r["scenario"] == sc] for sc in settings.spread_scenarios}
    spread_summary = {sc: {m: {a: _interval([r["methods"][m][a] for r in rs]) for a in ANGLES}
                           for m in ahrs} for sc, rs in spread_by.items()}
    spread_paired = {}
    for sc, rs in spread_by.items():
        if "ekf" in ahrs and "mpo" in ahrs:
            spread_paired.setdefault(sc, {})["mpo-ekf"] = _paired_block(rs, "ekf", "mpo", ANGLES, "EKF", "MPO")
        if "ekf" in ahrs and "mpo-paper" in ahrs:
            spread_paired[sc]["mpo-paper-ekf"] = _paired_block(rs, "ekf", "mpo-paper", ANGLES, "EKF",
                                                               "mpo-paper")
    ins_keys = ("horizontal_rmse_m", "velocity_rmse_m_s", "roll_mae_deg", "pitch_mae_deg", "yaw_mae_deg")
    ins_paired = {}
    if len(ins) == 2:
        for sc in settings.ins_scenarios:
            for v in settings.ins_variants:
                rs = [r for r in ins_res if r["scenario"] == sc and r["variant"] == v]
                if rs:
                    flat = [{"methods": {m: {**r["methods"][m],
                                             "outage_end_m": r["methods"][m]["outage"]["end_horizontal_m"]}
                                         for m in ins}} for r in rs]
                    ins_paired[f"{sc}/{v}"] = _paired_block(flat, "ins-ekf", "ins-mpo",
                                                            (*ins_keys, "outage_end_m"),
                                                            "ins-ekf", "ins-mpo")
    # BROAD: the mean over its trials (its protocol); every other log on its own
    real_summary: dict = {}
    for r in real:
        group = r["dataset"] if r["dataset"] == "broad" else f"{r['dataset']} {r['log']}"
        for row in r["rows"]:
            key = f"{row['method']} ({row['params']})"
            for k in ("total", "roll", "pitch", "heading", "heading_raw"):
                if k in row:
                    real_summary.setdefault(group, {}).setdefault(key, {}).setdefault(k, []).append(row[k])
    real_summary = {ds: {key: {k: float(np.nanmean(v)) if np.isfinite(v).any() else math.nan
                               for k, v in figs.items()}
                         for key, figs in by.items()} for ds, by in real_summary.items()}

    series = {"paper": {r["scenario"]: r["series"] for r in paper},
              "magcal": magcal.get("series"),
              "ins": {r["scenario"]: r["series"] for r in ins_res if "series" in r},
              "spread": spread_by, "real": real}
    data_files = sorted({r["path"] for r in real})
    results = {
        "report": "mponav report",
        "settings": {k: (list(v) if isinstance(v, tuple) else v)
                     for k, v in settings.__dict__.items()},
        "executor": executor.describe(),
        "executor_note": executor.note,
        "timing_s": timing,
        "paper": {"tables": {r["scenario"]: _strip(r) for r in paper},
                  "paper_values_mae_deg": PAPER_TABLES},
        "table4": {"scenario": "flight", "seed": 0, "method": "mpo-paper",
                   "rows": [r for r in sweep if r["horizon_s"] is not None],
                   "ekf": next((r for r in sweep if r["horizon_s"] is None), None)},
        "spread": {"scenarios": list(settings.spread_scenarios), "seeds": seeds,
                   "per_seed": {sc: rs for sc, rs in spread_by.items()},
                   "summary": spread_summary, "paired": spread_paired, "alpha": ALPHA},
        "magcal": _strip(magcal),
        "real": {"data_dir": None if base is None else str(base), "no_data": no_data,
                 "logs": real, "summary": real_summary},
        "ins": {"runs": [_strip(r) for r in ins_res], "paired": ins_paired},
        "speed": speed,
        "provenance": {**prov, "data_files": file_checksums(data_files, base) if data_files else []},
    }
    return results, series


# ---- writing -----------------------------------------------------------------------------

def _f(x, p=3) -> str:
    try:
        return f"{x:.{p}f}" if x is not None and math.isfinite(x) else "–"
    except (TypeError, ValueError):
        return str(x)


def _min(a, b):
    vals = [x for x in (a, b) if x is not None and math.isfinite(x)]
    return min(vals) if vals else math.nan


def _ratio(a, b) -> str:
    if a is None or b is None or not (math.isfinite(a) and math.isfinite(b)) or b == 0:
        return "–"
    return f"{a / b:.2f}×"


def _p(x) -> str:
    return f"{x:.2g}" if x is not None and math.isfinite(x) else "–"


def _figures(results: dict, series: dict) -> list[tuple[str, str, str, bytes]]:
    """``(section, file name, caption, png)`` of every figure."""
    from mponav.evaluation import report_figures as F

    figs = []
    for sc, s in series["paper"].items():
        figs.append(("paper", f"{sc}_attitude.png",
                     f"Simulated {sc}: attitude, reference and estimates (the paper's Figs 6-9 style)",
                     F.attitude_figure(s["t_s"], s["ref_deg"], s["est_deg"], title=f"{sc}: attitude")))
        figs.append(("paper", f"{sc}_errors.png",
                     f"Simulated {sc}: error over time per angle (robust scale: the 99th percentile)",
                     F.error_figure(s["t_s"], s["err_deg"], title=f"{sc}: attitude error")))
    t4 = results["table4"]
    figs.append(("table4", "table4.png", "Table 4: MAE and run time over Tp × N (simulated flight)",
                 F.sweep_figure(t4["rows"], ekf=t4["ekf"], title="MPO (paper design): Tp × N")))
    for sc, by in results["spread"]["per_seed"].items():
        vals = {a: {m: [r["methods"][m][a] for r in by] for m in ("ekf", "mpo") if by and m in by[0]["methods"]}
                for a in ANGLES}
        figs.append(("spread", f"spread_{sc}.png",
                     f"{sc}: MAE per seed (varied trajectories), EKF against MPO, seeds paired",
                     F.spread_figure(vals, title=f"{sc}: MAE over {len(by)} seeds", ylabel="MAE (deg)")))
    m = series["magcal"]
    if m is not None:
        figs.append(("magcal", "magcal.png", ("Harmonic calibration against the GPS course: the "
                     "magnetometer heading error on the evaluation drive, before and after"),
                     F.magcal_figure(m["heading_deg"], m["before_deg"], m["after_deg"],
                                     fit_heading_deg=m["fit_heading_deg"], fit_err_deg=m["fit_err_deg"],
                                     title="harmonic calibration (fit on seed 0, shown on seed 1)")))
    broad = [r for r in results["real"]["logs"] if r["dataset"] == "broad" and not r.get("error")]
    if broad:
        shown: dict[str, list[float]] = {}  # the defaults and the peers, per trial
        for i, r in enumerate(broad):
            for row in r["rows"]:
                if row["params"] in ("default", "peer default"):
                    shown.setdefault(row["method"], [math.nan] * len(broad))[i] = row.get("total", math.nan)
        figs.append(("real", "broad_trials.png", "BROAD: total RMSE per trial, defaults and peers",
                     F.trial_bars([r["log"] for r in broad], shown, ylabel="total RMSE (deg)",
                                  title="BROAD trials")))
    for sc, s in series["ins"].items():
        outages = s["outages"]
        figs.append(("ins", f"ins_{sc}_errors.png",
                     f"INS/GPS, simulated {sc}: position and velocity error, GPS outage shaded",
                     F.nav_error_figure(s["t_s"], s["pos_err_m"], s["vel_err_m_s"], outages=outages,
                                        title=f"{sc}: INS/GPS error")))
        figs.append(("ins", f"ins_{sc}_track.png",
                     f"INS/GPS, simulated {sc}: track, reference on top, the outage in red",
                     F.trajectory_figure(s["ref_ne_m"], s["est_ne_m"], title=f"{sc}: track",
                                         outage_masks={"reference": s["ref_outage_mask"]})))
    rates = {k: v["samples_per_s"] for k, v in results["speed"]["rates"].items() if "samples_per_s" in v}
    figs.append(("speed", "speed.png", "Batch samples per second, one process, the same samples",
                 F.speed_figure(rates, title=f"speed ({results['speed']['samples']} samples)")))
    return figs


def _md_table(head: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head),
            *["| " + " | ".join(r) + " |" for r in rows], ""]


def _sections(results: dict) -> dict[str, list[str]]:
    """Markdown text of every section (tables and prose), by section key."""
    out: dict[str, list[str]] = {}
    # 1. paper tables
    lines = [("Per method and angle: mean ± std of the absolute error and the RMSE (degrees) "
             "against the simulator's truth, the demo's fixed runs (seed 0, "
             f"{_f(results['settings']['paper_duration_s'], 0)} s, 100 Hz IMU, 1 Hz GPS). "
             "Estimators see the sensors only."), ""]
    for sc, tab in results["paper"]["tables"].items():
        rows = []
        for m, r in tab["methods"].items():
            rows.append([m] + [f"{_f(r[a]['mae_deg'])} ± {_f(r[a]['std_deg'])} ({_f(r[a]['rmse_deg'])})"
                               for a in ANGLES] + [_f(r["runtime_s"], 2)])
        for name, v in PAPER_TABLES[sc].items():
            rows.append([f"paper: {name}"] + [f"{x:.4f}" for x in v] + ["–"])
        lines += [(f"**Simulated {sc}** ({'Table 3' if sc == 'car' else 'Table 2'} style; the paper's "
                  "rows are its real-data MAE, for orientation only)"), ""]
        lines += _md_table(["method", "roll MAE ± std (RMSE)", "pitch", "yaw", "run s"], rows)
    out["paper"] = lines
    # 2. table 4
    t4 = results["table4"]
    rows = [[_f(r["horizon_s"], 1), str(r["n_terms"]), _f(r["roll"]), _f(r["pitch"]), _f(r["yaw"]),
             _f(r["us_per_sample"], 2), str(r.get("gain_recomputations", "–"))] for r in t4["rows"]]
    if t4["ekf"]:
        e = t4["ekf"]
        rows.append(["EKF", "–", _f(e["roll"]), _f(e["pitch"]), _f(e["yaw"]), _f(e["us_per_sample"], 2), "–"])
    out["table4"] = [("The paper's fixed-design MPO (`mpo-paper`) on the simulated flight (seed 0) for "
                     "every prediction horizon Tp and number of Kautz functions N; MAE in degrees; "
                     "computation time per IMU sample (µs, the whole run including the gain designs; "
                     "measured while other tasks may share the machine: compare within a column)."), "",
                     *_md_table(["Tp s", "N", "roll", "pitch", "yaw", "µs/sample", "gain designs"], rows)]
    # 3. spread
    sp = results["spread"]
    lines = [(f"{len(sp['seeds'])} seeds per scenario, each a varied trajectory (turn rates, speeds, "
             "legs, climbs drawn from the seed), default sensors and 1 Hz GPS, every method at its "
             "defaults; MAE in degrees against the truth (raw yaw error). Mean ± std "
             "[95 % t-interval of the mean]."), ""]
    for sc, by_m in sp["summary"].items():
        rows = [[m] + [f"{_f(s['mean'])} ± {_f(s['std'])} [{_f(s['ci_lo'])}, {_f(s['ci_hi'])}]"
                       for s in (by_m[m][a] for a in ANGLES)] for m in by_m]
        lines += [f"**{sc}**", "", *_md_table(["method", "roll", "pitch", "yaw"], rows)]
    lines += [(f"Paired tests, candidate − EKF over the same seeds (Wilcoxon signed-rank, two-sided, "
              f"α = {sp['alpha']}; ratio of means with a bootstrap 95 % interval):"), ""]
    rows = []
    for sc, blocks in sp["paired"].items():
        for which, block in blocks.items():
            for a, s in block.items():
                rows.append([sc, which.replace("-ekf", " − EKF"), a, _f(s["mean_a"]), _f(s["mean_b"]),
                             f"{_f(s['ratio'])} [{_f(s['ratio_lo'])}, {_f(s['ratio_hi'])}]",
                             f"{_f(s['diff'], 3)} [{_f(s['diff_lo'])}, {_f(s['diff_hi'])}]",
                             _p(s["p_wilcoxon"]), _p(s["p_t"]), f"{s['b_better']}/{s['n']}",
                             f"**{s['verdict']}**"])
    lines += _md_table(["scenario", "pair", "angle", "EKF", "cand.", "ratio [95 %]", "diff [95 %]",
                        "p Wilcoxon", "p t", "cand. better", "verdict"], rows)
    out["spread"] = lines
    # 4. magcal
    m = results["magcal"]
    if m.get("error"):
        out["magcal"] = [(f"The harmonic fit against the GPS course on the simulated car drive "
                         f"(seed {m['seed_fit']}) was refused: {m['error']}."), ""]
    else:
        out["magcal"] = _magcal_text(m)
    return _real_sections(results, out)


def _magcal_text(m: dict) -> list[str]:
    return [
        f"The paper's harmonic model δψ = A + B sin ψ + C cos ψ + D sin 2ψ + E cos 2ψ (eq. 8) fitted "
        f"by least squares (eq. 10-14) against the GPS course on the simulated car drive (seed "
        f"{m['seed_fit']}, {m['fit_pairs']} pairs, {m['n_terms']} terms), then applied (eq. 15) on "
        f"another drive with the same iron (seed {m['seed_eval']}, {m['eval_pairs']} pairs): "
        f"magnetometer heading error against the GPS course, MAE **{_f(m['mae_before_deg'], 2)}° → "
        f"{_f(m['mae_after_deg'], 2)}°** ({_f(m['improvement'], 1)}×). Coefficients (deg): "
        + ", ".join(f"{k} = {_f(v, 3)}" for k, v in zip("ABCDE", m["coefficients_deg"])) + ".", ""]


def _real_sections(results: dict, out: dict[str, list[str]]) -> dict[str, list[str]]:
    """Sections 5 to 7 of :func:`_sections`."""
    # 5. real
    rl = results["real"]
    if rl["data_dir"] is None:
        out["real"] = [f"No real data: {rl.get('no_data') or 'no data directory'}.", ""]
        return _rest_sections(results, out)
    lines = [(f"Data directory: `{rl['data_dir']}`. Figures (degrees): BROAD total RMSE of its "
             "protocol (mean over trials); elsewhere the MAE of roll and pitch and of the heading "
             "after removing one constant offset (and the raw heading MAE). Defaults first; a "
             "tuned profile is **in-sample** where it was tuned on that dataset and **held-out** "
             "where it was not; the peers at their own defaults on the same samples."), ""]
    if not rl["summary"]:
        lines += ["No dataset with a reference was found there.", ""]
    for ds, by in rl["summary"].items():
        keys = [k for k in ("total", "roll", "pitch", "heading", "heading_raw")
                if any(k in figs for figs in by.values())]
        n = sum(1 for r in rl["logs"] if r["dataset"] == ds.split(" ")[0] and not r.get("error")
                and (ds == "broad" or ds == f"{r['dataset']} {r['log']}"))
        rows = [[key] + [_f(figs.get(k)) for k in keys] for key, figs in by.items()]
        e, m, v = (by.get(f"{x} (default)") or by.get(f"{x} (peer default)") for x in ("ekf", "mpo", "vqf"))
        if e and m:
            rows.append(["MPO ÷ EKF (defaults)"] + [_ratio(m.get(k), e.get(k)) for k in keys])
        if e and m and v:
            rows.append(["best of EKF, MPO ÷ VQF"] + [_ratio(_min(e.get(k), m.get(k)), v.get(k))
                                                      for k in keys])
        lines += [f"**{ds}** ({n} log{'s' if n != 1 else ''})", "",
                  *_md_table(["method (parameters)"] + keys, rows)]
    bad = [r for r in rl["logs"] if r.get("error")]
    for r in bad:
        lines.append(f"- {r['dataset']}/{r['log']}: {r['error']}")
    out["real"] = lines
    return _rest_sections(results, out)


def _rest_sections(results: dict, out: dict[str, list[str]]) -> dict[str, list[str]]:
    """Sections 6 and 7 (INS, speed) of :func:`_sections`."""
    # 6. INS
    ins = results["ins"]
    lines = [(f"Loosely coupled INS/GPS on simulated logs with one GPS outage "
             f"{results['settings']['ins_outage']} s; seed 0 is the nominal trajectory, the others "
             "varied. Per variant: the filters' defaults (`default`), without the magnetometer "
             "(`no-mag`), without the GPS-course heading update (`no-course`)."), ""]
    runs0 = [r for r in ins["runs"] if r["seed"] == 0]
    rows = []
    for r in runs0:
        for mth, x in r["methods"].items():
            o = x["outage"]
            rows.append([f"{r['scenario']}/{r['variant']}", mth, _f(x["horizontal_rmse_m"], 2),
                         _f(x["velocity_rmse_m_s"], 3), _f(x["yaw_mae_deg"], 2),
                         _f(o["max_horizontal_m"], 2), _f(o["end_horizontal_m"], 2),
                         _f(o["recovery_s"], 1),
                         _f(x.get("nis_position_mean"), 2),
                         "/".join(_f(x.get(f"nees_{k}_mean"), 2) for k in ("position", "velocity", "attitude"))])
    lines += [("**Seed 0, the outage table** (NIS/NEES: ins-ekf only; the mean of a consistent "
              "filter's 3-dof NEES is 3)"), "",
              *_md_table(["run", "method", "horiz RMSE m", "vel RMSE m/s", "yaw MAE °",
                          "outage max m", "outage end m", "recovery s", "NIS pos", "NEES p/v/att"], rows)]
    rows = []
    for key, block in ins["paired"].items():
        for k, s in block.items():
            rows.append([key, k, _f(s["mean_a"]), _f(s["mean_b"]),
                         f"{_f(s['ratio'])} [{_f(s['ratio_lo'])}, {_f(s['ratio_hi'])}]",
                         _p(s["p_wilcoxon"]), f"{s['b_better']}/{s['n']}", f"**{s['verdict']}**"])
    lines += ["**ins-mpo against ins-ekf over the seeds** (paired)", "",
              *_md_table(["run", "figure", "ins-ekf", "ins-mpo", "ratio [95 %]", "p Wilcoxon",
                          "ins-mpo better", "verdict"], rows)]
    out["ins"] = lines
    # 7. speed
    sp = results["speed"]
    rates = sp["rates"]
    vqf = rates.get("vqf", {}).get("samples_per_s")
    rows = [[m, _f(r.get("samples_per_s"), 0) if "samples_per_s" in r else r.get("error", "–"),
             _f(r["samples_per_s"] / vqf, 3) if vqf and "samples_per_s" in r else "–"]
            for m, r in rates.items()]
    out["speed"] = [(f"Batch throughput on the same {sp['samples']} simulated flight samples, one "
                    f"process, median of {sp['repeats']} runs after a warm-up (one run for a method "
                    "slower than 10 s; the estimators' own run time, not reading files). VQF runs `updateBatch` through mponav's peer "
                    "wrapper."), "", *_md_table(["method", "samples/s", "÷ VQF"], rows)]
    return out


SECTION_TITLES = {
    "paper": "1. The paper's Tables 2-3 and Figs 6-9 (simulated car and flight)",
    "table4": "2. Table 4: prediction horizon × Kautz terms",
    "spread": "3. Spread over seeds and the paired MPO − EKF tests",
    "magcal": "4. Magnetometer harmonic calibration against the GPS course",
    "real": "5. Real data: defaults, tuned profiles, peers",
    "ins": "6. INS/GPS: errors, the outage, NEES/NIS",
    "speed": "7. Speed",
}


def _provenance_lines(results: dict) -> list[str]:
    p = results["provenance"]
    git = p.get("git") or {}
    v = p["versions"]
    lines = [f"- mponav {p['mponav_version']}"
             + (f", git {git['commit'][:12]}{' (uncommitted changes)' if git.get('dirty') else ''}"
                if git else ""),
             "- " + ", ".join(f"{k} {val}" for k, val in v.items() if val),
             f"- command: `{' '.join(p['command_line'])}`",
             f"- date (UTC): {p['date_utc']}; executor: {results['executor']}",
             "- run time: " + ", ".join(f"{k} {val:.0f} s" for k, val in results["timing_s"].items()),
             (f"- data files: {len(p['data_files'])} (SHA-256 in results.json); every method's "
             "parameters: results.json → provenance.parameters")]
    if results.get("executor_note"):
        lines.append(f"- note: {results['executor_note']}")
    return lines


def write_report(results: dict, series: dict, out_dir, *, log=print) -> list[Path]:
    """Write ``results.json``, ``report.md`` (+ ``figures/``) and ``report.html``."""
    out = Path(out_dir)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    figs = _figures(results, series)
    texts = _sections(results)
    by_section: dict[str, list] = {}
    for sec, name, caption, png in figs:
        (out / "figures" / name).write_bytes(png)
        by_section.setdefault(sec, []).append((name, caption, png))
    title = "mponav report" + (" (quick: a reduced set, not the acceptance figures)"
                               if results["settings"].get("quick") else "")
    md = [f"# {title}", "", *_provenance_lines(results), ""]
    for sec, head in SECTION_TITLES.items():
        md += [f"## {head}", "", *texts.get(sec, [])]
        for name, caption, _ in by_section.get(sec, []):
            md += [f"![{caption}](figures/{name})", "", f"*{caption}*", ""]
    (out / "report.md").write_text("\n".join(md), encoding="utf-8")
    (out / "report.html").write_text(_html(title, results, texts, by_section), encoding="utf-8")
    (out / "results.json").write_text(json.dumps(_clean(results), indent=1, allow_nan=False),
                                      encoding="utf-8")
    return [out / "report.html", out / "report.md", out / "results.json"]


_CSS = """body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:.5em 0 1.2em;font-size:.88em}th,td{border:1px solid #ccc;
padding:3px 7px;text-align:right}th{background:#f2f2f2}td:first-child,th:first-child{text-align:left}
figure{margin:1em 0}figure img{max-width:100%;border:1px solid #ddd}figcaption{font-size:.9em;color:#555}
code{background:#f4f4f4;padding:0 3px}h2{border-bottom:1px solid #ddd;padding-bottom:.2em;margin-top:2em}"""


def _inline(text: str) -> str:
    """Markdown inline (**bold**, `code`) → HTML, after escaping."""
    import re

    t = html.escape(text)
    t = re.sub(r"\*\*(.+?)\*\*", r"<b>\1</b>", t)
    return re.sub(r"`(.+?)`", r"<code>\1</code>", t)


def _md_to_html(lines: list[str]) -> str:
    """The few Markdown forms the sections use: tables, bullets, paragraphs."""
    out, i = [], 0
    while i < len(lines):
        ln = lines[i]
        if ln.startswith("| "):
            rows = []
            while i < len(lines) and lines[i].startswith("|"):
                if not lines[i].startswith("|---"):
                    rows.append([c.strip() for c in lines[i].strip().strip("|").split(" | ")])
                i += 1
            head, *body = rows
            out.append("<table><tr>" + "".join(f"<th>{_inline(c)}</th>" for c in head) + "</tr>"
                       + "".join("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>"
                                 for r in body) + "</table>")
            continue
        if ln.startswith("- "):
            items = []
            while i < len(lines) and lines[i].startswith("- "):
                items.append(f"<li>{_inline(lines[i][2:])}</li>")
                i += 1
            out.append("<ul>" + "".join(items) + "</ul>")
            continue
        if ln.strip():
            out.append(f"<p>{_inline(ln)}</p>")
        i += 1
    return "\n".join(out)


def _html(title: str, results: dict, texts: dict, by_section: dict) -> str:
    parts = [(f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{html.escape(title)}"
             f"</title><style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>"),
             _md_to_html(_provenance_lines(results)),
             "<p>Contents: " + " · ".join(f"<a href='#{k}'>{html.escape(v)}</a>"
                                          for k, v in SECTION_TITLES.items()) + "</p>"]
    for sec, head in SECTION_TITLES.items():
        parts.append(f"<h2 id='{sec}'>{html.escape(head)}</h2>")
        parts.append(_md_to_html(texts.get(sec, [])))
        for _, caption, png in by_section.get(sec, []):
            uri = "data:image/png;base64," + base64.b64encode(png).decode("ascii")
            parts.append(f"<figure><img src='{uri}' alt='{html.escape(caption, quote=True)}'>"
                         f"<figcaption>{html.escape(caption)}</figcaption></figure>")
    parts.append("</body></html>")
    return "\n".join(parts)
