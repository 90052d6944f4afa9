"""Every real dataset with a reference, every method at its DEFAULT parameters, beside VQF.

This is the check behind the acceptance of "one default that works on every vehicle":
no profile, no parameter chosen on the data it is scored on (``--param`` only for
experiments, and then the figures are in-sample for the data they were chosen on).

Metrics (degrees): per dataset the mean absolute error of roll and pitch and of the
heading after removing one constant offset (the circular mean of the heading error over
the log: a mounting or declination offset), against the log's reference; BROAD: the mean
over its trials of the total RMSE of its protocol.  Logs whose reference heading is not
usable (the data README says so; ``meta["reference_heading_valid"] is False``) are scored
on roll and pitch only.  The last column, ``raw hdg``, is the heading MAE without removing
the offset: the offset-removed figure rewards a heading that stays wrong by a constant
(VQF on the comma2k19 car follows its disturbed magnetometer 60° off).  The peers get the same sensors as mponav's methods (9-D where the
magnetometer is used, 6-D where it is not), at their documented defaults.

    python3 benchmarks/realdata_defaults.py [--data DIR] [--methods ekf,mpo,vqf]
        [--only broad,ansfl,...] [--profile NAME] [--param KEY=VALUE ...] [--json FILE] [--gps-off]

Prints one table: per dataset and method the three figures, and the ratios that the
acceptance asks for (best of ekf/mpo over VQF, MPO over EKF).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from mponav.estimators import make_estimator
from mponav.evaluation.realdata import real_datasets, score
from mponav.io import read_log
from mponav.io.datadir import data_dir


def _datasets(base: Path) -> list[tuple[str, str, Path, dict]]:
    """(dataset, log name, path, reader options) of every log with a reference."""
    return real_datasets(base)


SIM_SCENARIOS = ("car", "flight", "multirotor", "rover")


def _sim_items(seeds) -> list[tuple[str, str, object, dict]]:
    """Simulated logs (seeded), each with its GPS and without it."""
    return [(f"sim-{sc}{suffix}", f"seed{seed}", (sc, seed, suffix == "-nogps"), {})
            for sc in SIM_SCENARIOS for seed in seeds for suffix in ("", "-nogps")]


def _score(dataset: str, est, log) -> dict:
    return score(dataset, est, log)


def _parse_param(text: str):
    k, _, v = text.partition("=")
    try:
        return k, json.loads(v)
    except json.JSONDecodeError:
        return k, v


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=None)
    ap.add_argument("--methods", default="ekf,mpo,vqf")
    ap.add_argument("--only", default=None, help="comma-separated datasets")
    ap.add_argument("--profile", default=None, help="a named profile for ekf/mpo (experiments)")
    ap.add_argument("--param", action="append", default=[], help="KEY=VALUE for ekf/mpo (experiments)")
    ap.add_argument("--gps-off", action="store_true", help="drop the GPS stream (a check)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--sim-seeds", default="", help="also simulated logs, e.g. 0,1")
    a = ap.parse_args(argv)
    methods = a.methods.split(",")
    over = dict(_parse_param(p) for p in a.param)
    prof = {}
    if a.profile:
        from mponav.profiles import get_profile

        prof = {m: get_profile(a.profile).for_method(m) for m in ("ekf", "mpo")}
    only = set(a.only.split(",")) if a.only else None
    rows: dict[str, dict[str, list[dict]]] = {}
    t_start = time.perf_counter()
    items = _datasets(data_dir(a.data))
    if a.sim_seeds:
        items += _sim_items([int(x) for x in a.sim_seeds.split(",")])
    for dataset, name, path, opts in items:
        if only and dataset not in only and not (dataset.startswith("sim-") and "sim" in only):
            continue
        opts = dict(opts)
        fmt = opts.pop("format", None)
        try:
            if dataset.startswith("sim-"):
                from mponav.sim import simulate

                log = simulate(path[0], seed=path[1])
                if path[2]:
                    log.gps = None
            else:
                log = read_log(path, format=fmt, **opts)
        except Exception as exc:  # a reader not there yet / a broken file: say and go on
            print(f"# {dataset}/{name}: not read ({type(exc).__name__}: {exc})", file=sys.stderr)
            continue
        if a.gps_off:
            log.gps = None
        use_mag = over.get("use_mag", prof.get("ekf", {}).get("use_mag", True))
        uses_mag = log.mag is not None and use_mag not in (False, 0, "false")
        for m in methods:
            kw = {} if m.startswith("vqf") or m in ("fusion", "madgwick") else {**prof.get(m, {}), **over}
            if m.startswith("vqf") and not uses_mag:
                kw = {"use_mag": False}
            try:
                est = make_estimator(m, **kw).run(log)
            except Exception as exc:
                print(f"# {dataset}/{name} {m}: {type(exc).__name__}: {exc}", file=sys.stderr)
                continue
            rows.setdefault(dataset, {}).setdefault(m, []).append({"log": name, **_score(dataset, est, log)})
        print(f"# {dataset}/{name} done ({time.perf_counter() - t_start:.0f} s)", file=sys.stderr)
    _print(rows, methods)
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return 0


def _mean(rs, k):
    v = [r[k] for r in rs if k in r and np.isfinite(r[k])]
    return float(np.mean(v)) if v else math.nan


def _print(rows, methods):
    print(f"{'dataset':<12} {'log':<9} {'method':<8} {'roll':>7} {'pitch':>7} {'heading':>8} {'total':>7}"
          f" {'raw hdg':>8}")
    for ds, by_m in rows.items():
        logs = [r["log"] for r in next(iter(by_m.values()))]
        groups = [("mean", None)] if ds == "broad" else [(lg, lg) for lg in logs]
        for label, lg in groups:
            figs = {}
            for m in methods:
                rs = [r for r in by_m.get(m, []) if lg is None or r["log"] == lg]
                if not rs:
                    continue
                figs[m] = {k: _mean(rs, k) for k in ("roll", "pitch", "heading", "total", "heading_raw")}
                f = figs[m]
                print(f"{ds:<12} {label:<9} {m:<8} " + " ".join(
                    f"{f[k]:{w}.3f}" if np.isfinite(f[k]) else " " * (w - 1) + "-"
                    for k, w in (("roll", 7), ("pitch", 7), ("heading", 8), ("total", 7),
                                 ("heading_raw", 8))))
            if {"ekf", "mpo", "vqf"} <= set(figs):
                parts = []
                for k in ("roll", "pitch", "heading", "total"):
                    best = min(figs["ekf"][k], figs["mpo"][k])
                    if np.isfinite(best) and np.isfinite(figs["vqf"][k]):
                        parts.append(f"{k} best/vqf {best / figs['vqf'][k]:.2f} "
                                     f"mpo/ekf {figs['mpo'][k] / figs['ekf'][k]:.2f}")
                print(f"{'':<12} {'':<9} ratios   " + "; ".join(parts))


if __name__ == "__main__":
    sys.exit(main())
