"""How the MPO's vertical-bias schedule (``vertical_bias_margin`` σ₀ᵥ, ``vertical_bias_tau_s``
τ_v) was chosen: a grid, the rule, and the choice (docs/studies.md §0, 2026-12-24).

Each candidate runs the MPO (every other parameter at its default) against the EKF at its
defaults on:

- varied simulated trajectories on **tuning seeds** (default 100-119) of the car, the
  fixed-wing and the multirotor (``simulate(..., vary_trajectory=True)``, 300 s, 1 Hz GPS;
  the sensors only reach the filters).  No reported figure uses these seeds: the reported
  ones are 0-29 (``benchmarks/mpo_vs_ekf.py``, ``mponav report``);
- every real dataset of the data directory with a reference, scored as
  ``benchmarks/realdata_defaults.py`` scores it (``mponav.evaluation.realdata``);
- the two acceptance cases of ``tests/test_mpo.py``: the seed-0 car and fixed-wing with the
  ``sim-vehicle`` noise model, and the seed-0 car with the defaults (MPO ≤ 1.5× the EKF on
  every angle).

Figure per candidate: the MPO/EKF ratio of the mean MAE per simulated vehicle and angle,
the MPO/EKF ratio of every real figure (BROAD: mean total RMSE), and the worst ratio of each
acceptance case.  Rule, in order: both acceptance cases within 1.5×; the lowest mean of the
log ratios over the simulated and real figures together (each figure weighted alike); a tie
(within 0.001) goes to the candidate farther from the acceptance limit.

    python3 benchmarks/choose_vertical_bias.py [--seeds 100-119] [--data DIR]
        [--candidates 0.05:30,0.1:10,...]

About a minute per candidate on one core; progress on stderr, the table on stdout.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import math
import sys
import time
import warnings

import numpy as np

from mponav.estimators import make_estimator
from mponav.evaluation.metrics import euler_errors
from mponav.evaluation.realdata import real_datasets, score
from mponav.io import read_log
from mponav.io.datadir import data_dir
from mponav.profiles import SIM_VEHICLE_PARAMS
from mponav.sim import simulate

#: the grid of 2026-12-24 (σ₀ᵥ 1/s : τ_v s); 0 = no vertical-bias schedule
CANDIDATES = "0:30,0.05:20,0.05:30,0.05:40,0.1:10,0.1:20,0.1:30,0.2:10,0.2:20,0.3:10"
SCENARIOS = ("car", "flight", "multirotor")
LIMIT = 1.5  # the acceptance tests' bound on MPO / EKF


def _mae(est, ref) -> np.ndarray:
    _, e = euler_errors(est, ref)
    return np.nanmean(np.degrees(np.abs(e)), axis=0)


def _sim_logs(seeds):
    for sc in SCENARIOS:
        for s in seeds:
            log = simulate(sc, seed=s, vary_trajectory=True)
            ref = log.reference
            log.reference = None  # the filters get the sensors only
            log.meta.pop("truth", None)
            yield sc, log, ref


def _real_logs(base):
    for dataset, name, path, opts in real_datasets(base):
        opts = dict(opts)
        fmt = opts.pop("format", None)
        try:
            yield dataset, name, read_log(path, format=fmt, **opts)
        except Exception as exc:  # a dataset not there / not readable: said, skipped
            print(f"# {dataset}/{name}: not read ({type(exc).__name__}: {exc})", file=sys.stderr)


def _real_ratios(ekf_rows, mpo_rows) -> dict[str, float]:
    """MPO/EKF per real figure: per log, BROAD as the mean over its trials."""
    out = {}
    for ds in ekf_rows:
        logs = sorted({r["log"] for r in ekf_rows[ds]})
        groups = [None] if ds == "broad" else logs
        for g in groups:
            e = [r for r in ekf_rows[ds] if g is None or r["log"] == g]
            m = [r for r in mpo_rows[ds] if g is None or r["log"] == g]
            for k in ("roll", "pitch", "heading", "total"):
                a = [r[k] for r in e if k in r and np.isfinite(r[k])]
                b = [r[k] for r in m if k in r and np.isfinite(r[k])]
                if a and b:
                    out[f"{ds}/{g or 'mean'}/{k}"] = float(np.mean(b) / np.mean(a))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="100-119", help="tuning seeds, FIRST-LAST")
    ap.add_argument("--data", default=None)
    ap.add_argument("--candidates", default=CANDIDATES, help="σ₀ᵥ:τ_v,... (1/s : s)")
    a = ap.parse_args(argv)
    lo, hi = (int(x) for x in a.seeds.split("-"))
    seeds = range(lo, hi + 1)
    cands = [tuple(float(v) for v in c.split(":")) for c in a.candidates.split(",")]
    kws = [{"vertical_bias_margin": m, "vertical_bias_tau_s": t} for m, t in cands]
    warnings.simplefilter("ignore")
    t_start = time.perf_counter()

    sim = {("ekf", sc): [] for sc in SCENARIOS}
    for sc, log, ref in _sim_logs(seeds):
        sim[("ekf", sc)].append(_mae(make_estimator("ekf").run(log), ref))
        for i, kw in enumerate(kws):
            sim.setdefault((i, sc), []).append(_mae(make_estimator("mpo", **kw).run(log), ref))
        print(f"# sim {sc}: {len(sim[('ekf', sc)])} of {len(seeds)} seeds "
              f"({time.perf_counter() - t_start:.0f} s)", file=sys.stderr)

    ekf_rows: dict = {}
    mpo_rows: list[dict] = [{} for _ in kws]
    for ds, name, log in _real_logs(data_dir(a.data)):
        ekf_rows.setdefault(ds, []).append({"log": name, **score(ds, make_estimator("ekf").run(log), log)})
        for i, kw in enumerate(kws):
            est = make_estimator("mpo", **kw).run(log)
            mpo_rows[i].setdefault(ds, []).append({"log": name, **score(ds, est, log)})
        print(f"# {ds}/{name} done ({time.perf_counter() - t_start:.0f} s)", file=sys.stderr)

    acc_logs = {sc: simulate(sc, seed=0) for sc in ("car", "flight")}
    acc_ekf_sv = {sc: _mae(make_estimator("ekf", **SIM_VEHICLE_PARAMS).run(lg), lg.reference)
                  for sc, lg in acc_logs.items()}
    acc_ekf_d = _mae(make_estimator("ekf").run(acc_logs["car"]), acc_logs["car"].reference)

    rows = []
    for i, (kw, (m, t)) in enumerate(zip(kws, cands)):
        r_sim = np.array([np.mean(sim[(i, sc)], axis=0) / np.mean(sim[("ekf", sc)], axis=0)
                          for sc in SCENARIOS])
        r_real = _real_ratios(ekf_rows, mpo_rows[i])
        sv = max(float(np.max(_mae(make_estimator("mpo", **SIM_VEHICLE_PARAMS, **kw).run(lg),
                                   lg.reference) / acc_ekf_sv[sc]))
                 for sc, lg in acc_logs.items())
        dflt = float(np.max(_mae(make_estimator("mpo", **kw).run(acc_logs["car"]),
                                 acc_logs["car"].reference) / acc_ekf_d))
        logs = np.log(np.r_[r_sim.ravel(), list(r_real.values())])
        rows.append({"m": m, "t": t, "sim": r_sim, "real": r_real, "sv": sv, "dflt": dflt,
                     "meanlog": float(np.mean(logs)),
                     "n_real_bad": sum(v > 1.25 for v in r_real.values())})

    print(f"tuning seeds {lo}-{hi} ({len(seeds)} per vehicle), MPO/EKF ratio of the mean MAE "
          "(roll/pitch/yaw); real: figures above 1.25x the EKF; acceptance: worst ratio "
          f"(limit {LIMIT}); mean log over {rows[0]['sim'].size} simulated + "
          f"{len(rows[0]['real'])} real figures")
    print(f"{'s0v':>5} {'tau_v':>5}  {'car':<17} {'fixed-wing':<17} {'multirotor':<17} "
          f"{'real>1.25':>9} {'sim-veh':>7} {'car dflt':>8} {'mean log':>8}")
    for r in rows:
        fig = ["/".join(f"{v:.2f}" for v in r["sim"][j]) for j in range(3)]
        print(f"{r['m']:5.2f} {r['t']:5.0f}  {fig[0]:<17} {fig[1]:<17} {fig[2]:<17} "
              f"{r['n_real_bad']:9d} {r['sv']:7.3f} {r['dflt']:8.3f} {r['meanlog']:8.4f}")
    ok = [r for r in rows if r["sv"] <= LIMIT and r["dflt"] <= LIMIT]
    if not ok:
        print("no candidate keeps both acceptance cases")
        return 1
    best = min(r["meanlog"] for r in ok)
    ties = [r for r in ok if r["meanlog"] <= best + 1e-3]
    pick = min(ties, key=lambda r: max(r["sv"], r["dflt"]))
    print(f"chosen: vertical_bias_margin={pick['m']:g}, vertical_bias_tau_s={pick['t']:g} "
          f"(mean log {pick['meanlog']:.4f}; {len(ties)} within 0.001 of the best "
          f"{best:.4f}, the one farthest from the limit)")
    print(f"elapsed {time.perf_counter() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
