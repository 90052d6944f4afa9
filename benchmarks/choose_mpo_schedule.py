"""How the MPO's own schedule parameters were chosen: a small grid against the EKF at its
defaults, on every dataset, with a leave-one-dataset-out check.

The noise model (``AhrsParams``) is shared by the EKF and the MPO and was chosen by
``choose_default.py``.  What is the MPO's alone is its convergence schedule: the prescribed
degree of stability in steady state (``stability_margin`` σ_ss, 1/s), the start-up
schedule σ(t) = σ_ss + σ₀ e^{−t/τ} (``startup_margin`` σ₀, ``startup_tau_s`` τ) and the
course gate that opens after consecutive outliers (``gate_open_after``).  A steady-state
gain has no covariance memory: with σ_ss = 0 the gyro bias about the vertical is learned
only through the course channel's tiny steady gain, so once the start-up margin has
decayed a bias error of 0.2 °/s stays and holds the heading 6° off the course on the
simulated flight, where the course gate (ν²/r, no covariance) then stops the course from
correcting it; the tilt errs in the turns that follow.

Each candidate runs the MPO on every real dataset with a reference and on the simulated
car, fixed-wing flight, multirotor and rover (seed 0, 1 Hz GPS), beside the EKF at its
defaults.  Per dataset the figure is the worst angle of MPO / EKF (roll, pitch,
offset-removed heading; BROAD: mean total RMSE).  The objective, in order: keep issue 3's
acceptance (with the simulated vehicles' own noise model, profile ``sim-vehicle``, the MPO
is at most 1.5× the EKF on every angle of the seed-0 car and flight; pinned by
``tests/test_mpo.py``); the fewest real datasets where the better of ekf/mpo is above
1.25× VQF (issue 10); the fewest datasets where the MPO is above 1.25× the EKF (issues 10
and 11); then the mean log ratio.  The simulations count with and without their GPS.

The **held-out check** that matters most: the ``--validate K`` best candidates and the
shipped defaults run on ``--seeds`` (30) seeds of *varied* simulated car, flight and
multirotor trajectories (``simulate(..., vary_trajectory=True)``: turn rates, speeds,
climbs, leg lengths drawn from the seed), which the choice never saw; printed: the MPO/EKF
ratio of the mean MAE per scenario and angle (``benchmarks/mpo_vs_ekf.py`` gives the
paired tests for the defaults).

    python3 benchmarks/choose_mpo_schedule.py [--data DIR] [--cache FILE.json]
        [--validate 5] [--seeds 30]

About 4 min for the grid and 1.5 min per validated candidate on one core; results are
cached in ``--cache`` (default ``.benchmarks/choose_mpo_schedule.json``).
"""

from __future__ import annotations

import argparse
import copy
import itertools
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import choose_default as cd  # noqa: E402

#: the grid: every combination is a candidate
AXES = [
    ("gate_open_after", (0, 3)),
    ("stability_margin", (0.0, 0.005, 0.01, 0.02)),
    ("startup_margin", (0.1, 0.2)),
    ("startup_tau_s", (30.0, 60.0)),
]


def candidates() -> dict[str, dict]:
    out = {}
    for combo in itertools.product(*[v for _, v in AXES]):
        kw = {name: v for (name, _), v in zip(AXES, combo)}
        out["/".join(f"{v:g}" for v in combo)] = kw
    return out


def _run(label, kw, method):
    from mponav.estimators import make_estimator

    rows: dict[str, list] = {}
    for (dataset, name), log in cd._LOGS.items():
        try:
            est = make_estimator(method, **kw).run(log)
            sc = cd.rd._score(dataset, est, log)
        except Exception as exc:  # a candidate that fails scores infinitely badly
            sc = {"error": f"{type(exc).__name__}: {exc}"}
        rows.setdefault(dataset, []).append({"log": name, "method": method, **sc})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=None)
    ap.add_argument("--cache", default=str(Path(__file__).resolve().parents[1] / ".benchmarks"
                                           / "choose_mpo_schedule.json"))
    ap.add_argument("--validate", type=int, default=5, help="best candidates to check on varied sims")
    ap.add_argument("--seeds", type=int, default=30, help="varied-trajectory seeds of the check")
    a = ap.parse_args(argv)
    from mponav.io.datadir import data_dir

    cache_path = Path(a.cache)
    cache = json.loads(cache_path.read_text()) if cache_path.is_file() else {}
    cands = candidates()
    t0 = time.perf_counter()
    todo = [lbl for lbl in ["ekf", "vqf", *cands] if lbl not in cache]
    if todo:
        for dataset, name, load in cd._logs(data_dir(a.data)):
            cd._LOGS[(dataset, name)] = load()
            if dataset.startswith("sim-"):  # the same vehicle without its GPS too
                bare = copy.copy(cd._LOGS[(dataset, name)])
                bare.gps = None
                cd._LOGS[(f"{dataset}-nogps", name)] = bare
    for i, lbl in enumerate(todo):
        cache[lbl] = _run(lbl, {}, lbl) if lbl in ("ekf", "vqf") else _run(lbl, cands[lbl], "mpo")
        cache_path.parent.mkdir(parents=True, exist_ok=True)
        cache_path.write_text(json.dumps(cache))
        print(f"# {i + 1}/{len(todo)} {lbl} ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    issue3 = cache.setdefault("issue3", {})
    for lbl in ["ekf", *cands]:
        if lbl not in issue3:
            issue3[lbl] = _issue3(lbl, {} if lbl == "ekf" else cands[lbl])
            cache_path.write_text(json.dumps(cache))
    ekf = cd._figures(cache["ekf"])
    vqf = cd._figures(cache["vqf"])
    figs = {lbl: cd._figures(cache[lbl]) for lbl in cands}
    datasets = sorted(ekf)

    def worst_ratio(lbl, ds):
        m, e = figs[lbl][ds]["mpo"], ekf[ds]["ekf"]
        r = [m[k] / e[k] for k in cd.ANGLES if np.isfinite(e[k]) and e[k] > 0]
        return max(r) if r else math.nan

    def issue3_ratio(lbl):
        return max(m / e for sc in ("car", "flight")
                   for m, e in zip(issue3[lbl][sc], issue3["ekf"][sc]))

    def vqf_fails(lbl, keep):
        """Real datasets where the better of ekf/mpo is above 1.25× VQF (issue 10)."""
        n = 0
        for ds in keep:
            if ds.startswith("sim-") or ds not in vqf:
                continue
            v, e, m = vqf[ds]["vqf"], ekf[ds]["ekf"], figs[lbl][ds]["mpo"]
            n += any(min(e[k], m[k]) > 1.25 * v[k] for k in cd.ANGLES
                     if np.isfinite(v[k]) and v[k] > 0)
        return n

    def objective(lbl, keep):
        return (0 if issue3_ratio(lbl) <= 1.5 else 1, vqf_fails(lbl, keep),
                sum(worst_ratio(lbl, ds) > 1.25 for ds in keep),
                float(np.mean([math.log(worst_ratio(lbl, ds)) for ds in keep])))

    ranking = sorted(cands, key=lambda lbl: objective(lbl, datasets))
    chosen = ranking[0]
    print("candidates (" + " / ".join(n for n, _ in AXES) + "), best first by (issue 3's "
          "sim-vehicle ratio above 1.5, real datasets where the better of ekf/mpo is above "
          "1.25× VQF, datasets with an angle of MPO above 1.25× EKF, mean log worst MPO/EKF)")
    for lbl in ranking:
        c, nv, f, o = objective(lbl, datasets)
        print(f"  {lbl:<16} i3 {issue3_ratio(lbl):.2f} vqf {nv} {f:2d} {o:+.3f}  " + " ".join(
            f"{ds}:{worst_ratio(lbl, ds):.2f}" for ds in datasets))
    print(f"chosen on all datasets (in-sample): {chosen}  {json.dumps(cands[chosen])}")

    def fmt(f):
        return " / ".join(f"{f[k]:.3f}" for k in cd.ANGLES if np.isfinite(f[k]))

    print("\nleave one dataset out: the candidate chosen on the others, MPO on the one left out")
    print(f"{'dataset':<22} {'chosen-without':<16} {'MPO held out':<28} {'MPO chosen':<28} EKF")
    for ds in datasets:
        pick = min(cands, key=lambda lbl: objective(lbl, [d for d in datasets if d != ds]))
        print(f"{ds:<22} {pick:<16} {fmt(figs[pick][ds]['mpo']):<28} "
              f"{fmt(figs[chosen][ds]['mpo']):<28} {fmt(ekf[ds]['ekf'])}")
    if a.validate > 0:
        shipped = _shipped_label(cands)
        check = list(dict.fromkeys(ranking[: a.validate] + ([shipped] if shipped else [])))
        _validate(check, cands, a.seeds, cache, cache_path, t0, shipped)
    return 0


def _issue3(label, kw) -> dict:
    """Issue 3's check: MAE (roll, pitch, yaw) on the seed-0 car and flight with the
    simulated vehicles' noise model, for the EKF (``label`` "ekf") or an MPO candidate."""
    from mponav.estimators import make_estimator
    from mponav.evaluation.metrics import attitude_metrics
    from mponav.profiles import SIM_VEHICLE_PARAMS
    from mponav.sim import simulate

    out = {}
    for sc in ("car", "flight"):
        log = simulate(sc, seed=0)
        est = make_estimator("ekf" if label == "ekf" else "mpo", **SIM_VEHICLE_PARAMS, **kw).run(log)
        m = attitude_metrics(est, log.reference)
        out[sc] = [m[a]["mae_deg"] for a in ("roll", "pitch", "yaw")]
    return out


def _shipped_label(cands) -> str | None:
    """The candidate equal to the shipped MpoParams defaults (None if off the grid)."""
    from mponav.estimators.mpo import MpoParams

    d = MpoParams()
    for lbl, kw in cands.items():
        if all(getattr(d, k) == v for k, v in kw.items()):
            return lbl
    return None


SCENARIOS = ("car", "flight", "multirotor")


def _validate(labels, cands, n_seeds, cache, cache_path, t0, shipped) -> None:
    from mponav.estimators import make_estimator
    from mponav.evaluation.metrics import ANGLES, angle_stats, euler_errors
    from mponav.log import SensorLog
    from mponav.sim import simulate

    logs = {}

    def log_of(sc, seed):
        if (sc, seed) not in logs:
            logs[(sc, seed)] = simulate(sc, seed=seed, gps_rate_hz=1.0, vary_trajectory=True)
        return logs[(sc, seed)]

    def maes(method, kw):
        out = {}
        for sc in SCENARIOS:
            rows = []
            for seed in range(n_seeds):
                log = log_of(sc, seed)
                bare = SensorLog(imu=log.imu, mag=log.mag, gps=log.gps, reference=None,
                                 meta={k: v for k, v in log.meta.items() if k != "truth"})
                _, err = euler_errors(make_estimator(method, **kw).run(bare), log.reference)
                rows.append([angle_stats(err[:, k])["mae_deg"] for k in range(3)])
            out[sc] = np.mean(rows, axis=0).tolist()
        return out

    key = f"varied/{n_seeds}"
    val = cache.setdefault(key, {})
    for lbl in ["ekf", *labels]:
        if lbl not in val:
            val[lbl] = maes("ekf", {}) if lbl == "ekf" else maes("mpo", cands[lbl])
            cache_path.write_text(json.dumps(cache))
            print(f"# varied check {lbl} ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    print(f"\nheld out: {n_seeds} seeds of varied car / flight / multirotor trajectories, MPO/EKF "
          "ratio of the mean MAE (roll / pitch / yaw); EKF mean MAE in the last row")
    for lbl in labels:
        tag = " (shipped)" if lbl == shipped else ""
        print(f"  {lbl + tag:<26} " + "  ".join(
            f"{sc} " + "/".join(f"{m / e:.2f}" for m, e in zip(val[lbl][sc], val["ekf"][sc]))
            for sc in SCENARIOS))
    print(f"  {'ekf (deg)':<26} " + "  ".join(
        f"{sc} " + "/".join(f"{e:.2f}" for e in val["ekf"][sc]) for sc in SCENARIOS))
    _ = ANGLES


if __name__ == "__main__":
    sys.exit(main())
