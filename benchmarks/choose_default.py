"""How the one default parameter set was chosen: a small grid, scored on every dataset, with
a leave-one-dataset-out check of the choice.

Each candidate is a full parameter set for ``ekf`` and ``mpo`` (the same values for both:
one noise model).  Every candidate runs on every real dataset with a reference (as in
``realdata_defaults.py``) and on the simulated car, fixed-wing flight, multirotor and rover
(seed 0, with their 1 Hz GPS).  Per dataset the figure is the worst angle (roll, pitch,
offset-removed heading; BROAD: mean total RMSE) of the better of ``ekf``/``mpo``, divided
by VQF's on the same sensors (real data: the acceptance asks for at most 1.25) or, on the
simulations, where VQF has no GPS and is no yardstick, by the best that any candidate
reaches there.  The objective, in order: a set must keep issue 4's calibration target
(on the simulated car an offline harmonic calibration lowers the heading MAE at least 3×
for ``ekf`` and ``mpo``, :func:`_calibration_check`, pinned by tests/test_mag_apply.py);
then the fewest real datasets above 1.25 (the acceptance); then the mean over datasets of
the log of the ratio.

* the **choice**: the candidate with the lowest objective over all datasets (in-sample:
  it looked at all of them);
* the **held-out check**: for each dataset, the candidate chosen on the *other* datasets,
  scored on the one left out, beside the chosen one and VQF.  Where the two candidates
  differ, the held-out figure is what a log unlike any of ours can expect.

    python3 benchmarks/choose_default.py [--data DIR] [--cache FILE.json] [--jobs N]

Results are cached per candidate in ``--cache`` (default ``.benchmarks/choose_default.json``)
so that a rerun only computes what is new.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import realdata_defaults as rd  # noqa: E402

#: the gyro bias random walk the grid scales (0.0014 °/s/√s: the default before issue 10)
_RW = math.radians(0.007) / math.sqrt(100.0) * 2.0

#: the grid: each axis is (name, {label: overrides}); every combination is a candidate
AXES = [
    ("lowpass", {"lp0": {"acc_lowpass_s": 0.0, "acc_sigma_m_s2": 0.3},
                 "lp1": {"acc_lowpass_s": 1.0, "acc_sigma_m_s2": 0.2},
                 "lp2": {"acc_lowpass_s": 2.0, "acc_sigma_m_s2": 0.2}}),
    ("magtol", {"tight": {"mag_norm_tol": 0.05, "mag_dip_tol_rad": math.radians(3.0)},
                "loose": {"mag_norm_tol": 0.25, "mag_dip_tol_rad": math.radians(10.0)}}),
    ("magsig", {"m10": {"mag_heading_sigma_rad": math.radians(10.0)},
                "m20": {"mag_heading_sigma_rad": math.radians(20.0)}}),
    ("biasrw", {f"rw{k:g}": {"gyro_bias_rw_rad_s_sqrt_s": _RW * k} for k in (0.1, 1.0, 10.0)}),
    ("gravity-heading", {"heading": {"gravity_heading": True}, "tilt": {"gravity_heading": False}}),
]
#: every candidate: the course test and the acceleration compensation that follows it; no
#: inflation of the gravity σ by the ‖f‖ mismatch (``acc_norm_adapt`` 3 lost to 0 in every
#: pairing of a first 32-candidate grid, so the axis was dropped)
COMMON = {"course_check": True, "acc_compensation": "auto", "acc_norm_adapt": 0.0}
SIMS = ("car", "flight", "multirotor", "rover")


def candidates() -> dict[str, dict]:
    out = {}
    for combo in itertools.product(*[list(v.items()) for _, v in AXES]):
        name = "/".join(lbl for lbl, _ in combo)
        kw = dict(COMMON)
        for _, over in combo:
            kw.update(over)
        out[name] = kw
    return out


def _logs(base):
    from mponav.io import read_log
    from mponav.sim import simulate

    items = []
    for dataset, name, path, opts in rd._datasets(base):
        opts = dict(opts)
        fmt = opts.pop("format", None)
        items.append((dataset, name, lambda p=path, f=fmt, o=opts: read_log(p, format=f, **o)))
    for sc in SIMS:
        items.append((f"sim-{sc}", "seed0", lambda sc=sc: simulate(sc, seed=0)))
    return items


_LOGS: dict = {}


def _run_candidate(args):
    """Figures of one candidate (or of VQF when ``kw`` is None) on every dataset."""
    label, kw, base = args
    from mponav.estimators import make_estimator

    if not _LOGS:
        for dataset, name, load in _logs(base):
            _LOGS[(dataset, name)] = load()
    rows: dict[str, list] = {}
    methods = ["vqf"] if kw is None else ["ekf", "mpo"]
    for (dataset, name), log in _LOGS.items():
        for m in methods:
            k = {} if kw is None else dict(kw)
            if m == "vqf" and log.mag is None:
                k = {"use_mag": False}
            try:
                est = make_estimator(m, **k).run(log)
                sc = rd._score(dataset, est, log)
            except Exception as exc:  # a candidate that fails scores infinitely badly
                sc = {"error": f"{type(exc).__name__}: {exc}"}
            rows.setdefault(dataset, []).append({"log": name, "method": m, **sc})
    return label, rows


def _calibration_check(args):
    """Issue 4's target for one candidate: on the simulated car (seed 0, course aiding on)
    an offline harmonic calibration from GPS course makes the heading MAE at least 3×
    lower, for ``ekf`` and ``mpo``.  Returns ``(label, {method: none / calibrated})``."""
    label, kw = args
    from mponav.calibration import HarmonicCalibration
    from mponav.calibration.apply import harmonic_pairs_from_log
    from mponav.estimators import make_estimator
    from mponav.evaluation.metrics import attitude_metrics
    from mponav.sim import simulate

    log = simulate("car", seed=0)
    _, pm, pr, _ = harmonic_pairs_from_log(log, "gps-course",
                                           declination_rad=log.meta["declination_rad"])
    cal = HarmonicCalibration.fit(pm, pr)

    def yaw(est):
        return attitude_metrics(est, log.reference)["yaw"]["mae_deg"]

    return label, {m: yaw(make_estimator(m, **kw).run(log))
                   / yaw(make_estimator(m, **kw).run(log, mag_cal=cal)) for m in ("ekf", "mpo")}


def _figures(rows) -> dict[str, dict[str, dict[str, float]]]:
    """{dataset: {method: {angle: figure}}}: BROAD the mean over its trials (its protocol),
    every other log on its own (``arducopter/10-12-18``), as the acceptance counts them."""
    out = {}
    groups = {}
    for ds, rs in rows.items():
        logs = sorted({r["log"] for r in rs})
        if ds == "broad" or len(logs) == 1:
            groups[ds] = rs
        else:
            for lg in logs:
                groups[f"{ds}/{lg}"] = [r for r in rs if r["log"] == lg]
    for ds, rs in groups.items():
        for m in {r["method"] for r in rs}:
            mine = [r for r in rs if r["method"] == m]
            out.setdefault(ds, {})[m] = {
                k: (float(np.mean([r.get(k, math.inf) for r in mine]))
                    if any(k in r or "error" in r for r in mine) else math.nan)
                for k in ("roll", "pitch", "heading", "total")}
    return out


ANGLES = ("roll", "pitch", "heading", "total")


def _best(fig) -> dict[str, float]:
    """Per angle the better of ekf/mpo."""
    return {k: min(fig["ekf"][k], fig["mpo"][k]) for k in ANGLES}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=None)
    ap.add_argument("--cache", default=str(Path(__file__).resolve().parents[1] / ".benchmarks" / "choose_default.json"))
    ap.add_argument("--jobs", type=int, default=1)
    a = ap.parse_args(argv)
    from mponav.io.datadir import data_dir

    base = data_dir(a.data)
    cache_path = Path(a.cache)
    cache = json.loads(cache_path.read_text()) if cache_path.is_file() else {}
    cands = candidates()
    todo = [(lbl, kw, base) for lbl, kw in cands.items() if lbl not in cache]
    if "vqf" not in cache:
        todo.insert(0, ("vqf", None, base))
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=a.jobs) as ex:
        for i, (label, rows) in enumerate(ex.map(_run_candidate, todo)):
            cache[label] = rows
            cache_path.parent.mkdir(parents=True, exist_ok=True)
            cache_path.write_text(json.dumps(cache))
            print(f"# {i + 1}/{len(todo)} {label} ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    cal_cache = cache.setdefault("calibration", {})
    todo = [(lbl, kw) for lbl, kw in cands.items() if lbl not in cal_cache]
    with ProcessPoolExecutor(max_workers=a.jobs) as ex:
        for label, gain in ex.map(_calibration_check, todo):
            cal_cache[label] = gain
            cache_path.write_text(json.dumps(cache))
    if todo:
        print(f"# calibration check of {len(todo)} sets ({time.perf_counter() - t0:.0f} s)",
              file=sys.stderr)
    figs = {lbl: _figures(cache[lbl]) for lbl in cands}
    vqf = _figures(cache["vqf"])
    datasets = sorted(next(iter(figs.values())))
    best = {lbl: {ds: _best(f[ds]) for ds in datasets} for lbl, f in figs.items()}
    floor = {ds: {k: min(best[lbl][ds][k] for lbl in cands) for k in ANGLES} for ds in datasets}

    def ref(ds):
        """What a dataset's figures are divided by: VQF on the same sensors for real data
        (the acceptance: within 1.25× VQF), the best of the grid for the simulations
        (VQF does not use GPS, so it is no yardstick there)."""
        v = vqf.get(ds, {}).get("vqf")
        return floor[ds] if ds.startswith("sim-") or v is None else v

    def worst_ratio(lbl, ds):
        r = [best[lbl][ds][k] / ref(ds)[k] for k in ANGLES
             if np.isfinite(ref(ds)[k]) and ref(ds)[k] > 0]
        return max(r) if r else math.nan

    def fails(lbl, keep):
        """Real datasets where the acceptance (within 1.25× VQF) fails."""
        return sum(worst_ratio(lbl, ds) > 1.25 for ds in keep if not ds.startswith("sim-"))

    def cal_ok(lbl):
        """Issue 4's target holds (tests/test_mag_apply.py pins it for the defaults)."""
        return min(cal_cache[lbl].values()) >= 3.0

    def objective(lbl, keep):
        """(issue 4's calibration target broken, acceptance failures on real data, mean log
        ratio): a set that breaks the calibration target comes last, then fewest failures."""
        return (0 if cal_ok(lbl) else 1, fails(lbl, keep),
                float(np.mean([math.log(worst_ratio(lbl, ds)) for ds in keep])))

    chosen = min(cands, key=lambda lbl: objective(lbl, datasets))
    ranking = sorted(cands, key=lambda lbl: objective(lbl, datasets))
    print("candidates (axes: " + ", ".join(n for n, _ in AXES) + "), best first by "
          "(real datasets failing 1.25× VQF, mean log(worst angle / VQF; simulations: "
          "/ grid best))")
    for lbl in ranking[:8]:
        c, f, o = objective(lbl, datasets)
        gain = "/".join(f"{g:.1f}" for g in cal_cache[lbl].values())
        print(f"  {lbl:<28} cal×{gain:<9} {f} {o:.3f}  " + " ".join(
            f"{ds}:{worst_ratio(lbl, ds):.2f}" for ds in datasets))
    for rule, key in (("the mean log ratio alone", lambda lbl: objective(lbl, datasets)[2]),
                      ("failures, then the mean log ratio", lambda lbl: objective(lbl, datasets)[1:])):
        other = min(cands, key=key)
        if other != chosen:
            c, f, o = objective(other, datasets)
            print(f"(by {rule}: {other}, {o:.3f}, {f} failing, calibration gain "
                  + "/".join(f"{g:.1f}" for g in cal_cache[other].values()) + ")")
    print(f"chosen on all datasets (in-sample): {chosen}")
    print("\nleave one dataset out: the candidate chosen on the others, scored on the one left out")
    print(f"{'dataset':<16} {'chosen-without':<28} {'figure (held out)':<30} {'chosen (in-sample)':<30} VQF")

    def fmt(f):
        return " / ".join(f"{f[k]:.3f}" for k in ANGLES if np.isfinite(f[k]))

    for ds in datasets:
        others = [d for d in datasets if d != ds]
        pick = min(cands, key=lambda lbl: objective(lbl, others))
        v = vqf.get(ds, {}).get("vqf")
        print(f"{ds:<16} {pick:<28} {fmt(best[pick][ds]):<30} {fmt(best[chosen][ds]):<30} "
              f"{fmt(v) if v else '-'}")
    print("\nchosen set, every dataset: ekf | mpo | VQF (roll / pitch / heading, or BROAD total)")
    for ds in datasets:
        f = figs[chosen][ds]
        v = vqf.get(ds, {}).get("vqf")
        print(f"{ds:<16} {fmt(f['ekf']):<26} | {fmt(f['mpo']):<26} | {fmt(v) if v else '-'}")
    print("\nchosen parameters: " + json.dumps(cands[chosen]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
