"""MPO against EKF with statistics: many simulated trajectories, and the real datasets.

For each scenario (car, flight, multirotor) and seeds 0..N-1 the simulator draws a
varied trajectory from the seed (``simulate(scenario, seed=s, vary_trajectory=True)``:
turn rates and angles, speeds, climbs, leg lengths, ...; default sensors, 1 Hz GPS) and
both methods run at their DEFAULT parameters on the sensors only (the log handed to them
has no reference and no ``meta["truth"]``).  Score: roll / pitch / yaw mean absolute error
(degrees, :func:`mponav.evaluation.metrics.euler_errors` / ``angle_stats``, the whole log,
the raw yaw error, no offset removed) against the simulator's truth.

Per scenario and angle it prints: the mean MAE of each method; the ratio of the means
(second method over the first, MPO/EKF) with a bootstrap 95 % percentile interval
(resampling seeds, ``--boot`` resamples, seeded by ``--boot-seed``); the paired difference
(MPO − EKF) mean with its 95 % t-interval; the Wilcoxon signed-rank p-value
(``scipy.stats.wilcoxon``, two-sided) and the paired t-test p-value
(``scipy.stats.ttest_rel``); the number of seeds where MPO < EKF.  Negative differences
and ratios below 1 favour MPO.

Real data (unless ``--no-real``): the logs of ``benchmarks/realdata_defaults.py``
(``_datasets``, scored by its ``_score``: roll, pitch, heading with one constant offset
removed, and the raw heading; BROAD: per-trial total RMSE of its protocol), both methods
at defaults, one row per dataset and figure: the paired difference over the dataset's
logs (one value for most; the 14 BROAD trials get a t-interval and the Wilcoxon test too).

    python3 benchmarks/mpo_vs_ekf.py [--seeds 30] [--scenarios car,flight,multirotor]
        [--methods ekf,mpo] [--duration S] [--json FILE] [--no-real] [--data DIR]
        [--boot 10000] [--boot-seed 0]

Single process; progress (one line per scenario-seed and per real log) on stderr; the
table on stdout with the elapsed time.  ~1.5 s per scenario-seed on one core (300 s logs).
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import json
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import realdata_defaults as rd

from mponav.estimators import make_estimator
from mponav.evaluation.metrics import ANGLES
from mponav.evaluation.paired import paired_stats
from mponav.evaluation.report_tasks import sensors_only, seed_run


def _paired(x, y, boot: int, boot_seed: int) -> dict:
    """Statistics of the pairs (x = first method, y = second): :func:`paired_stats`."""
    return paired_stats(x, y, boot=boot, boot_seed=boot_seed)


def _f(v, fmt):
    return format(v, fmt) if np.isfinite(v) else "-"


def _interval(lo, hi, fmt):
    return f"[{_f(lo, fmt)}, {_f(hi, fmt)}]" if np.isfinite(lo) else "-"


def _header(a, b, what="MAE"):
    return (f"{'':<12} {'angle':<11} {'n':>3} {a + ' ' + what:>9} {b + ' ' + what:>9} "
            f"{b + '/' + a:>8} {'95% boot':>16} {b + '-' + a:>9} {'95% t-interval':>19} "
            f"{'p Wilc.':>8} {'p t':>8} {b + '<' + a:>8}")


def _row(name, angle, s):
    return (f"{name:<12} {angle:<11} {s['n']:>3} "
            f"{_f(s['mean_a'], '9.3f')} {_f(s['mean_b'], '9.3f')} "
            f"{_f(s['ratio'], '8.3f')} {_interval(s['ratio_lo'], s['ratio_hi'], '.3f'):>16} "
            f"{_f(s['diff'], '+9.3f')} {_interval(s['diff_lo'], s['diff_hi'], '+.3f'):>19} "
            f"{_f(s['p_wilcoxon'], '8.2g'):>8} {_f(s['p_t'], '8.2g'):>8} "
            f"{str(s['b_better']) + '/' + str(s['n']):>8}")


def run_sim(scenarios, seeds, methods, duration, t0) -> dict:
    """Every scenario-seed through :func:`mponav.evaluation.report_tasks.seed_run` (the
    report's spread section: the same logs, the same scoring)."""
    res = {sc: {m: [] for m in methods} for sc in scenarios}
    for sc in scenarios:
        for seed in seeds:
            t_seed = time.perf_counter()
            out = seed_run(sc, seed, duration, list(methods))["methods"]
            figs = []
            for m in methods:
                r = out[m]
                if "error" in r:  # said, and counted as a dropped pair
                    print(f"# {sc} seed {seed} {m}: {r['error']}", file=sys.stderr)
                res[sc][m].append({"seed": seed, **{a: r[a] for a in ANGLES}})
                figs.append(f"{m} " + "/".join(_f(r[a], ".2f") for a in ANGLES))
            print(f"# {sc} seed {seed}: {'  '.join(figs)} (r/p/y MAE deg; "
                  f"{time.perf_counter() - t_seed:.1f} s, total {time.perf_counter() - t0:.0f} s)",
                  file=sys.stderr)
    return res


def run_real(data, methods, t0) -> dict:
    from mponav.io import read_log
    from mponav.io.datadir import data_dir

    res: dict[str, dict[str, list[dict]]] = {}
    for dataset, name, path, opts in rd._datasets(data_dir(data)):
        opts = dict(opts)
        fmt = opts.pop("format", None)
        try:
            log = read_log(path, format=fmt, **opts)
        except Exception as exc:
            print(f"# {dataset}/{name}: not read ({type(exc).__name__}: {exc})", file=sys.stderr)
            continue
        rows = {}
        for m in methods:
            try:
                est = make_estimator(m).run(sensors_only(log))
                rows[m] = {"log": name, **rd._score(dataset, est, log)}
            except Exception as exc:
                print(f"# {dataset}/{name} {m}: {type(exc).__name__}: {exc}", file=sys.stderr)
        if len(rows) == len(methods):  # keep only complete pairs
            for m in methods:
                res.setdefault(dataset, {}).setdefault(m, []).append(rows[m])
        print(f"# {dataset}/{name} done (total {time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=30, help="seeds 0..N-1 (default 30)")
    ap.add_argument("--scenarios", default="car,flight,multirotor")
    ap.add_argument("--methods", default="ekf,mpo", help="baseline,candidate")
    ap.add_argument("--duration", type=float, default=None, help="log length, s (default 300)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--no-real", action="store_true", help="skip the real datasets")
    ap.add_argument("--data", default=None, help="data directory (default: mponav's)")
    ap.add_argument("--boot", type=int, default=10000, help="bootstrap resamples")
    ap.add_argument("--boot-seed", type=int, default=0)
    a = ap.parse_args(argv)
    methods = a.methods.split(",")
    if len(methods) != 2:
        ap.error("--methods takes exactly two methods: baseline,candidate")
    ma, mb = methods
    scenarios = a.scenarios.split(",")
    seeds = list(range(a.seeds))
    warnings.simplefilter("once")
    t0 = time.perf_counter()
    sim = run_sim(scenarios, seeds, methods, a.duration, t0)
    t_sim = time.perf_counter() - t0
    real = {} if a.no_real else run_real(a.data, methods, t0)
    t_all = time.perf_counter() - t0

    summary = {"sim": {}, "real": {}}
    dur = "300" if a.duration is None else f"{a.duration:g}"
    print(f"Simulated, varied trajectories: seeds 0..{a.seeds - 1}, {dur} s logs, 1 Hz GPS, "
          f"default sensors, {ma}/{mb} at defaults; MAE in degrees against the truth")
    print(f"(ratio = mean {mb} / mean {ma}, bootstrap over seeds; diff = {mb} - {ma}, "
          f"negative favours {mb})")
    print(_header(ma, mb))
    for sc in scenarios:
        for ang in ANGLES:
            s = _paired([r[ang] for r in sim[sc][ma]], [r[ang] for r in sim[sc][mb]],
                        a.boot, a.boot_seed)
            summary["sim"].setdefault(sc, {})[ang] = s
            print(_row(sc, ang, s) + (f"  ({s['dropped']} dropped)" if s["dropped"] else ""))
    if real:
        print()
        print(f"Real data, {ma}/{mb} at defaults (realdata_defaults._score: heading = offset "
              "removed, heading_raw = not; broad: per-trial total RMSE)")
        print(_header(ma, mb, "err"))
        for ds, by_m in real.items():
            keys = ("total",) if ds == "broad" else ("roll", "pitch", "heading", "heading_raw")
            for k in keys:
                xa = [r.get(k, math.nan) for r in by_m[ma]]
                xb = [r.get(k, math.nan) for r in by_m[mb]]
                s = _paired(xa, xb, a.boot, a.boot_seed)
                if s["n"] == 0:
                    continue
                summary["real"].setdefault(ds, {})[k] = s
                print(_row(ds, k, s))
    print()
    print(f"elapsed {t_all:.0f} s (simulated {t_sim:.0f} s for {len(scenarios) * len(seeds)} "
          f"scenario-seeds, real data {t_all - t_sim:.0f} s), single process")
    if a.json:
        Path(a.json).write_text(json.dumps(
            {"args": vars(a), "sim": sim, "real": real, "summary": summary,
             "elapsed_s": t_all}, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
