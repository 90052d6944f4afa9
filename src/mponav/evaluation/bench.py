"""Benchmark harness: every method on every trial of a real dataset, with one protocol.

Datasets (found in the data directory, :func:`mponav.io.datadir.data_dir`):

``broad``
    The BROAD trials (``broad/*.mat``, 14 shared), selectable by number (``--trials``).
    Protocol (Laidig et al. 2021, the data README): error quaternion
    ``q_err = q_est ⊗ q_ref⁻¹`` in the earth frame; total, heading and inclination RMSE
    (:func:`~mponav.evaluation.metrics.broad_metrics`) over the movement samples, NaN
    reference samples skipped, no alignment to the reference, nothing skipped at the start
    (each filter initialises itself from the first samples).  The EKF and the MPO run with
    :data:`BROAD_PARAMS` (one set for all trials); the peers at their own defaults.
``flight``
    The ANSFL quadrotor session (Xsens DOT1 + DJI AirData, GNSS decimated to 1 Hz),
    against the DJI autopilot's attitude (a reference estimator, not ground truth).
``car``
    The comma2k19 example segment, against its INS/GNSS/vision reference pose.

For the flight and the car: per angle (roll, pitch, yaw) the mean and std of the absolute
error and the RMSE (:func:`~mponav.evaluation.metrics.attitude_metrics`, all reference
samples inside the estimate's span); for the flight also the yaw error after removing one
constant offset (the circular mean of the yaw error over the whole session: the DOT's
undocumented mounting offset), and the offset itself.

Timing: ``runtime_s`` is each estimator's own run time (the library call or the kernel
loop, not reading the file); the first EKF/MPO run in a fresh environment also compiles
the numba kernels (cached afterwards).

Results (:func:`run_bench`) are a JSON-ready dict::

    {"dataset", "data_dir", "protocol", "methods", "params": {method: settings},
     "trials": {trial name: {method: metrics}}, "mean": {method: {metric: mean}},
     "runtime_s": {method: total}, "samples": total IMU samples, "notes": [...]}
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from mponav.errors import ConfigError, LogFormatError, MponavError

__all__ = [
    "BENCH_DATASETS",
    "BROAD_PARAMS",
    "BROAD_TUNING",
    "CAR_PARAMS",
    "FLIGHT_PARAMS",
    "PROFILES",
    "bench_items",
    "broad_trial_number",
    "evaluate",
    "format_bench",
    "make_bench_estimators",
    "parse_trials",
    "run_bench",
]

BENCH_DATASETS = ("broad", "flight", "car")
DEFAULT_METHODS = ("ekf", "mpo", "vqf", "vqf-offline", "fusion", "madgwick")

#: EKF/MPO parameters for every BROAD trial (no per-trial tuning); see :data:`BROAD_TUNING`.
#: BROAD is a hand-held IMU indoors with no GPS and a calibrated magnetometer: what matters
#: are the gravity and magnetometer noise and the magnetic disturbance checks.  The same
#: set for both methods (one noise model); the global defaults (car/flight) are untouched.
_BROAD_AHRS = {
    # no inflation of the gravity σ by the ‖f‖ mismatch: hand-held translation back and forth
    # averages out, and the inflation let the tilt drift for seconds at a time
    "acc_norm_adapt": 0.0,
    # the specific force low-passed in NED over 2 s before the gravity update (VQF's
    # approach): the hand's accelerations average out (step 6 of BROAD_TUNING)
    "acc_lowpass_s": 2.0,
    "acc_sigma_m_s2": 0.2,
    # a calibrated magnetometer indoors: a tighter heading σ than the uncalibrated vehicle's 20°
    "mag_heading_sigma_rad": math.radians(10.0),
    # disturbance checks tight enough to catch a magnet near the IMU (trials 28-35)
    "mag_norm_tol": 0.05,
    "mag_dip_tol_rad": math.radians(3.0),
    # a steadier gyro bias (a tenth of the vehicle default, 0.0014 °/s/√s)
    "gyro_bias_rw_rad_s_sqrt_s": math.radians(0.007) / math.sqrt(100.0) * 2.0 * 0.1,
}
BROAD_PARAMS: dict[str, dict] = {"ekf": dict(_BROAD_AHRS), "mpo": dict(_BROAD_AHRS)}

#: How :data:`BROAD_PARAMS` was chosen (mean over the 14 shared trials of the total /
#: heading / inclination RMSE, degrees; the EKF unless marked MPO).
BROAD_TUNING = """
Search on the 14 shared BROAD trials (all of them: there is no held-out set, so these
figures are in-sample), mean total RMSE, BROAD protocol:
1. one parameter at a time from the defaults (EKF defaults: 7.35 / 6.51 / 3.35; MPO 7.76):
   mag σ 1/2/5/10° → 8.73/8.06/7.66/7.48; acc σ 0.1/1/3 m/s² → 7.34/7.57/7.83;
   acc_norm_adapt 0/10 → 5.52/7.39; bias RW ×0.1/×10 → 6.90/10.04;
   mag tolerances (norm, dip) 0.10/5°, 0.05/3°, 0.5/30° → 6.55/5.71/9.49.
2. grid over acc_norm_adapt {0, 1} × acc σ {0.3, 1, 3} × tolerances {0.05/3°, 0.03/2°}
   × bias RW {×1, ×0.1} (24 sets): best 4.43 / 3.33 / 2.61 at adapt 0, σ 0.3,
   0.05/3°, ×0.1 (next 4.60, 4.61).
3. around it: mag σ 5/7/10/14/40° → 4.31/4.19/4.17/4.24/5.48; bias RW ×0.01 4.42;
   acc σ 0.5 4.42; tolerances 0.07/4° 4.68; every accelerometer sample 4.45;
   gravity gate χ² 4/100 → 4.93/4.46.  Chosen: mag σ 10° → EKF 4.17 / 3.05 / 2.61.
4. no gain left in the other knobs (EKF, from the chosen set): gyro ARW ×0.1/×0.3/×3/×10
   → 6.13/5.44/5.33/10.48; tolerances 0.05/6°, 0.05/10°, 0.03/10°, 0.10/3° →
   4.37/4.68/4.22/4.66; heading gate χ² 9/off → 4.19/4.17; 500 samples to learn the field
   reference 4.165; g = 9.81 4.173.  The EKF loses to VQF on fast motion (trials 08, 15,
   21: half the gravity updates gated, the field often flagged disturbed) and on 28.
5. the MPO on the same sets: defaults 7.76, step-2 best 5.34, mag σ 5/10° → 5.29/5.18,
   gravity gate χ² 100 → 5.07 (not taken: one noise model for both methods).
6. after the navigation-frame low-pass of the specific force was added to the shared core
   (``acc_lowpass_s``), from the step-3 set (EKF 4.17 / 3.05 / 2.61, MPO 5.18 / 4.01 / 3.00):
   EKF τ 0.5/1/2/3 s → 3.02/2.58/2.53/2.62; at τ 1 s acc σ 0.1/1.0 → 2.78/3.09;
   τ 2 s acc σ 0.2 → 2.49 / 2.09 / 1.27, τ 3 s σ 0.2 → 2.53; τ 2 s acc_norm_adapt 1 → 2.72.
   MPO τ 1/2/3 s → 2.91/2.76/2.82; τ 2 s σ 0.2 → 2.71 / 2.29 / 1.29, τ 3 s σ 0.2 → 2.73.
   Chosen for both: τ 2 s, acc σ 0.2 m/s².
7. a held-out check of step 6 (2-fold: choose τ ∈ {1, 2, 3} s × σ ∈ {0.2, 0.3} on the odd
   trials, score the even ones, and the other way round): EKF held-out 2.55 / 2.56 (mean
   2.55; in-sample 2.49), MPO 2.50 / 3.02 (mean 2.76; in-sample 2.71).  The earlier steps
   (the magnetometer σ and disturbance tolerances) were chosen on all 14 trials.
"""

#: ANSFL quadrotor: a multirotor's accelerometer sees thrust, so the vehicle acceleration
#: comes from differences of the GPS velocity (the body-velocity model suits cars/aircraft).
#: The 2 s navigation-frame low-pass of the specific force (as for BROAD) takes the
#: quadrotor's braking and accelerating, which 1 Hz GPS differences resolve poorly, out of
#: the tilt: EKF pitch MAE 7.81° → 3.53° (roll 0.72° → 0.76°), MPO 5.77° → 3.66°.
FLIGHT_PARAMS: dict[str, dict] = {
    "ekf": {"acc_compensation": "gps-difference", "acc_lowpass_s": 2.0},
    "mpo": {"acc_compensation": "gps-difference", "acc_lowpass_s": 2.0},
    # a multirotor's velocity is not along its body x axis: no GPS course heading
    "ins-ekf": {"course_aid": False}, "ins-mpo": {"course_aid": False},
}

#: comma2k19: the simulated-car defaults plus
#: * the 2 s low-pass of the specific force (a phone on a windshield vibrates more than the
#:   simulated IMU): EKF roll MAE 0.38° → 0.24°, MPO roll 0.72° → 0.54°; on the simulated
#:   car it costs pitch (0.27° → 0.35°), so it is not a global default;
#: * no magnetometer: the car body disturbs it (a magnetometer-only heading is 60° off
#:   true heading here, see the peers), so the heading comes from the GPS course and the
#:   gyro, as the dataset's README says: EKF yaw MAE 2.52° → 1.05°, MPO 2.06° → 0.97°.
_CAR_AHRS = {"acc_lowpass_s": 2.0, "use_mag": False}
CAR_PARAMS: dict[str, dict] = {"ekf": dict(_CAR_AHRS), "mpo": dict(_CAR_AHRS),
                               # the INS filters: the same reason for leaving out the magnetometer
                               "ins-ekf": {"use_mag": False}, "ins-mpo": {"use_mag": False}}

PROFILES = {"broad": BROAD_PARAMS, "flight": FLIGHT_PARAMS, "car": CAR_PARAMS}
for _profile in PROFILES.values():  # the paper's fixed-design MPO runs on the MPO's noise model
    if "mpo" in _profile:
        _profile["mpo-paper"] = dict(_profile["mpo"])

PROTOCOLS = {
    "broad": "BROAD: q_err = q_est * q_ref^-1 (earth frame); total/heading/inclination RMSE over "
             "movement samples, NaN reference samples skipped, no alignment, no start skipped",
    "flight": "ANSFL DOT1 vs DJI attitude (a reference estimator): per-angle mean/std of "
              "|error| and RMSE over all reference samples; yaw also after removing one constant offset "
              "(circular mean of the yaw error, the DOT mounting offset)",
    "car": "comma2k19 vs its INS/GNSS/vision pose: per-angle mean/std of |error| and RMSE over "
           "all reference samples",
}


# ---- trials ------------------------------------------------------------------------------

def parse_trials(text: str | None) -> list[int] | None:
    """``"1,2,32"`` or ranges ``"1-10,32"`` → sorted trial numbers; None/"" → None (all)."""
    if text is None or not str(text).strip():
        return None
    out: set[int] = set()
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        m = re.fullmatch(r"(\d+)\s*(?:-\s*(\d+))?", part)
        if m is None:
            raise ConfigError(f"--trials: {part!r} is not a number or a range like 1-10")
        a = int(m.group(1))
        b = int(m.group(2)) if m.group(2) else a
        if b < a:
            raise ConfigError(f"--trials: range {part!r} runs backwards")
        out.update(range(a, b + 1))
    if not out:
        raise ConfigError("--trials: no trial number given")
    return sorted(out)


def broad_trial_number(path) -> int | None:
    m = re.match(r"(\d+)_", Path(path).name)
    return int(m.group(1)) if m else None


def _dataset_folder(dataset: str, data) -> Path:
    from mponav.io.datadir import DATASETS, data_dir

    key = {"broad": "broad", "flight": "ansfl", "car": "comma2k19"}[dataset]
    base = data_dir(data)
    folder = base / DATASETS[key]["folder"]
    if not folder.is_dir():
        raise LogFormatError(
            folder, f"the data directory {base} has no {DATASETS[key]['folder']}/ folder "
            f"(dataset '{dataset}'); pass --data DIR with the folder holding it"
        )
    return folder


def bench_items(dataset: str, data=None,
                trials: Sequence[int] | None = None) -> list[tuple[str, Path, dict]]:
    """The trials of a dataset: ``(name, path, reader options)``, in order.

    Raises :class:`LogFormatError` when the data directory lacks the dataset, and
    :class:`ConfigError` when a requested BROAD trial number is not there."""
    if dataset not in BENCH_DATASETS:
        raise ConfigError(
            f"unknown benchmark dataset {dataset!r} (known: {', '.join(BENCH_DATASETS)})")
    folder = _dataset_folder(dataset, data)
    if dataset == "broad":
        files = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".mat", ".hdf5", ".h5")
                       and broad_trial_number(p) is not None)
        # one file per trial: the .mat when both variants are there
        by_num: dict[int, Path] = {}
        for p in files:
            by_num.setdefault(broad_trial_number(p), p)
        if not by_num:
            raise LogFormatError(folder, "no BROAD trial files (NN_name.mat) in this folder")
        if trials is not None:
            missing = [n for n in trials if n not in by_num]
            if missing:
                raise ConfigError(
                    f"--trials: trial(s) {', '.join(map(str, missing))} not in {folder} "
                    f"(there: {', '.join(str(n) for n in sorted(by_num))})"
                )
            by_num = {n: by_num[n] for n in trials}
        return [(p.stem, p, {}) for _, p in sorted(by_num.items())]
    if trials is not None:
        raise ConfigError(f"--trials applies to broad only; {dataset!r} has one session")
    if dataset == "flight":
        from mponav.io.ansfl import looks_ansfl

        if not looks_ansfl(folder):
            raise LogFormatError(folder, "no ANSFL session here (Xsens DOT CSV + DJI AirData CSV)")
        return [("ansfl-dot1", folder, {"format": "ansfl", "dot": 1, "gps_rate_hz": 1.0})]
    from mponav.io.datadir import dataset_path

    seg = dataset_path("comma2k19", base=folder.parent)
    name = f"comma2k19/{seg.parent.name}/{seg.name}"
    return [(name, seg, {"format": "comma2k19", "gps_rate_hz": 1.0})]


def _read(path: Path, opts: dict):
    from mponav.io import read_log

    opts = dict(opts)
    fmt = opts.pop("format", None)
    # the readers give the declination (ANSFL) or the date and position (comma2k19) that
    # every method, EKF/MPO and peers alike, resolves it from
    return read_log(path, format=fmt, **opts)


# ---- methods -----------------------------------------------------------------------------

def make_bench_estimators(dataset: str, methods: Sequence[str]) -> dict:
    """Estimator instances with the dataset's profile (:data:`PROFILES`) applied."""
    from mponav.estimators import METHODS, available_methods, make_estimator

    out = {}
    for name in methods:
        if name not in METHODS:
            raise ConfigError(
                f"unknown method {name!r}; available: {', '.join(available_methods())}")
        out[name] = make_estimator(name, **PROFILES[dataset].get(name, {}))
    return out


def _yaw_offset_removed(est, ref) -> dict:
    from mponav.evaluation.metrics import angle_stats, euler_errors
    from mponav.rotation import wrap_pi

    _, err = euler_errors(est, ref)
    e = err[:, 2]
    e = e[np.isfinite(e)]
    if e.size == 0:
        return {"offset_deg": float("nan"), **angle_stats(e)}
    off = float(np.arctan2(np.mean(np.sin(e)), np.mean(np.cos(e))))
    return {"offset_deg": math.degrees(off), **angle_stats(wrap_pi(e - off))}


def evaluate(dataset: str, est, log) -> dict:
    """The protocol's metrics of one estimate (see the module docstring)."""
    from mponav.evaluation.metrics import attitude_metrics, broad_metrics

    if log.reference is None:
        raise MponavError(f"{log.name}: no reference attitude to compare with")
    if dataset == "broad":
        r = broad_metrics(est, log.reference)
    else:
        r = attitude_metrics(est, log.reference)
        if dataset == "flight":
            r["yaw_offset_removed"] = _yaw_offset_removed(est, log.reference)
        from mponav.evaluation.nav_metrics import has_position, nav_metrics

        if has_position(est) and log.reference.has_position:  # an INS: where it was, too
            r["navigation"] = nav_metrics(est, log.reference)
    r["runtime_s"] = float(est.runtime_s)
    r["samples"] = len(est.t)
    return r


_MEAN_KEYS = {
    "broad": ("total_rmse_deg", "heading_rmse_deg", "inclination_rmse_deg"),
    "flight": (),
    "car": (),
}


def _flat(dataset: str, r: dict) -> dict:
    """The numbers averaged over trials."""
    if dataset == "broad":
        return {k: r[k] for k in _MEAN_KEYS["broad"]}
    out = {}
    for a in ("roll", "pitch", "yaw"):
        for s in ("mae_deg", "std_deg", "rmse_deg"):
            out[f"{a}_{s}"] = r[a][s]
    q = r.get("quaternion", {})
    for k in ("total_rmse_deg", "heading_rmse_deg", "inclination_rmse_deg"):
        if k in q:
            out[k] = q[k]
    if "yaw_offset_removed" in r:
        y = r["yaw_offset_removed"]
        out["yaw_offset_deg"] = y["offset_deg"]
        out["yaw_offset_removed_mae_deg"] = y["mae_deg"]
        out["yaw_offset_removed_std_deg"] = y["std_deg"]
        out["yaw_offset_removed_rmse_deg"] = y["rmse_deg"]
    return out


def run_bench(dataset: str, *, data=None, methods: Sequence[str] = DEFAULT_METHODS,
              trials: Sequence[int] | None = None,
              progress: Callable[[int, int, str], None] | None = None,
              on_note: Callable[[str], None] | None = None) -> dict:
    """Run ``methods`` on every trial of ``dataset`` (see the module docstring).

    ``progress(done, total, label)`` is called before and after each run; ``on_note``
    receives each note once (reader notes of the first trial, estimator notes)."""
    from mponav.io.datadir import data_dir

    items = bench_items(dataset, data, trials)
    estimators = make_bench_estimators(dataset, methods)
    total = len(items) * len(estimators)
    done = 0
    said: set[str] = set()
    notes: list[str] = []

    def note(text: str) -> None:
        if text not in said:
            said.add(text)
            notes.append(text)
            if on_note is not None:
                on_note(text)

    results: dict[str, dict] = {}
    n_samples = 0
    runtime = {name: 0.0 for name in estimators}
    for trial, path, opts in items:
        log = _read(path, opts)
        n_samples += len(log.imu)
        for n in log.meta.get("notes") or []:
            note(f"{trial}: {n}" if dataset != "broad" else str(n))
        results[trial] = {}
        for name, estimator in estimators.items():
            if progress is not None:
                progress(done, total, f"{trial} {name}")
            t0 = time.perf_counter()
            est = estimator.run(log)
            if math.isnan(est.runtime_s):
                est.runtime_s = time.perf_counter() - t0
            for n in (est.info or {}).get("notes", []):
                if dataset != "broad" or "learned from the first" in n or "no GPS" in n:
                    note(f"{name}: {n}")
            results[trial][name] = evaluate(dataset, est, log)
            runtime[name] += float(est.runtime_s)
            done += 1
            if progress is not None:
                progress(done, total, f"{trial} {name}")
    mean = {}
    for name in estimators:
        rows = [_flat(dataset, results[t][name]) for t in results]
        mean[name] = {k: float(np.nanmean([r[k] for r in rows])) if rows else float("nan")
                      for k in rows[0]} if rows else {}
    from mponav.io.datadir import DATASETS

    key = {"broad": "broad", "flight": "ansfl", "car": "comma2k19"}[dataset]
    return {
        "dataset": dataset,
        "data_dir": str(data_dir(data)),
        "protocol": PROTOCOLS[dataset],
        "credit": DATASETS[key]["credit"],
        "methods": list(estimators),
        "params": {name: _settings(dataset, name, e) for name, e in estimators.items()},
        "trials": results,
        "mean": mean,
        "runtime_s": runtime,
        "samples": n_samples,
        "notes": notes,
    }


def _settings(dataset: str, name: str, estimator) -> dict:
    """The settings a method ran with, for the JSON: a peer's settings (None = the
    library's default), or the EKF/MPO profile of the dataset (everything else at the
    documented defaults of :class:`~mponav.estimators.ahrs_core.AhrsParams`)."""
    if hasattr(estimator, "settings"):
        return {k: v for k, v in estimator.settings.items() if v is not None}
    return dict(PROFILES[dataset].get(name, {}))


# ---- text report -------------------------------------------------------------------------

def _f(x, w=8, p=3) -> str:
    return "-".rjust(w) if x is None or not np.isfinite(x) else f"{x:{w}.{p}f}"


def format_bench(res: dict) -> str:
    """The per-trial tables and the mean table of :func:`run_bench` results."""
    ds = res["dataset"]
    methods = res["methods"]
    lines = [(f"mponav bench {ds}: {len(res['trials'])} trial(s), {res['samples']} IMU samples, "
              f"data {res['data_dir']}"), f"protocol: {res['protocol']}", ""]
    nw = max([6] + [len(m) for m in methods])
    if ds == "broad":
        cols = ("total", "heading", "inclination")
        head = ("method".ljust(nw) + "  " + "  ".join(c.rjust(11) for c in cols) + "  "
                + "time [s]".rjust(9))
        for trial, r in res["trials"].items():
            lines += [f"{trial}  (RMSE, degrees)", head, "-" * len(head)]
            for m in methods:
                q = r[m]
                lines.append(m.ljust(nw) + "  " + "  ".join(
                    _f(q[k], 11) for k in _MEAN_KEYS["broad"]) + "  " + _f(q["runtime_s"], 9, 2))
            lines.append("")
        tw = max(len(t) for t in res["trials"])
        lines.append("total RMSE per trial (degrees)")
        h = "trial".ljust(tw) + "  " + "  ".join(m.rjust(max(8, len(m))) for m in methods)
        lines += [h, "-" * len(h)]
        for trial, r in res["trials"].items():
            lines.append(trial.ljust(tw) + "  " + "  ".join(
                _f(r[m]["total_rmse_deg"], max(8, len(m)), 2) for m in methods))
        lines.append("")
        lines += [f"mean over {len(res['trials'])} trial(s) "
                  "(RMSE, degrees; time = sum of run times)", head, "-" * len(head)]
        for m in methods:
            q = res["mean"][m]
            lines.append(m.ljust(nw) + "  " + "  ".join(_f(q[k], 11) for k in _MEAN_KEYS["broad"])
                         + "  " + _f(res["runtime_s"][m], 9, 2))
        return "\n".join(lines)
    from mponav.evaluation.report import comparison_table, quaternion_table

    for trial, r in res["trials"].items():
        lines.append(comparison_table(r, title=f"{trial}"))
        lines.append(quaternion_table(r))
        if ds == "flight":
            lines.append("")
            lines.append("yaw error after removing one constant offset "
                         "(circular mean over the session)")
            cols = ("offset", "mean", "std", "RMSE")
            h = "method".ljust(nw) + "  " + "  ".join(c.rjust(9) for c in cols)
            lines += [h, "-" * len(h)]
            for m in methods:
                y = r[m]["yaw_offset_removed"]
                lines.append(m.ljust(nw) + "  " + "  ".join(
                    _f(y[k], 9) for k in ("offset_deg", "mae_deg", "std_deg", "rmse_deg")))
        nav = {m: r[m]["navigation"] for m in methods if "navigation" in r[m]}
        if nav:
            from mponav.evaluation.nav_metrics import nav_table

            lines += ["", nav_table(nav)]
        lines.append("")
    return "\n".join(lines).rstrip()
