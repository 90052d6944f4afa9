"""Benchmark harness: every method on every trial of a real dataset, with one protocol.

Datasets (found in the data directory, :func:`mponav.io.datadir.data_dir`):

``broad``
    The BROAD trials (``broad/*.mat``, 14 shared), selectable by number (``--trials``).
    Protocol (Laidig et al. 2021, the data README): error quaternion
    ``q_err = q_est ⊗ q_ref⁻¹`` in the earth frame; total, heading and inclination RMSE
    (:func:`~mponav.evaluation.metrics.broad_metrics`) over the movement samples, NaN
    reference samples skipped, no alignment to the reference, nothing skipped at the start
    (each filter initialises itself from the first samples).  The peers run at their own
    defaults.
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

Parameters: ``mponav bench`` runs every method with the profile chosen with ``--profile``
(:mod:`mponav.profiles`; default ``auto`` = the documented defaults, one set for every
dataset) and ``--param``/``--params``; ``--profile broad`` / ``multirotor`` / ``car`` give
the per-dataset sets (:data:`BROAD_PARAMS`, :data:`FLIGHT_PARAMS`, :data:`CAR_PARAMS`), each
tuned on its own dataset: in-sample there, which the output says.  The library's
:func:`run_bench` keeps its old default, ``profile=DATASET`` (the dataset's own profile).

Timing: ``runtime_s`` is each estimator's own run time (the library call or the kernel
loop, not reading the file); the first EKF/MPO run in a fresh environment also compiles
the numba kernels (cached afterwards).

Results (:func:`run_bench`) are a JSON-ready dict::

    {"dataset", "data_dir", "protocol", "methods", "params": {method: settings},
     "profile": {"name", "reason", "tuned_on", "in_sample", "overrides", "methods"},
     "trials": {trial name: {method: {metrics..., "notes": [that run's notes]}}},
     "mean": {method: {metric: mean}}, "runtime_s": {method: total},
     "samples": total IMU samples, "notes": [...], "method_notes": {method: [...]},
     "provenance": {...}}

``notes`` is the old list (each note once, prefixed with the method); ``method_notes`` each
method's own notes (its estimator notes and the warnings of its runs) over every trial, and
``trials[..][method]["notes"]`` those of one run.  ``provenance``
(:func:`mponav.evaluation.provenance.provenance`): versions, command line, date, every
method's full parameter set (``parameters["methods"]``) and the SHA-256 of the trial files
(relative to the data directory).

Execution: each (trial, method) run is one task (:func:`bench_task`, a pure function of its
arguments).  Serially (the default) they run in order in this process; with an executor on
Dask (:func:`mponav.evaluation.executor.make_executor`, ``mponav bench --scheduler local``)
they are fanned out and gathered in the same order, so the figures are the same (apart from
the run times).
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from mponav.errors import ConfigError, LogFormatError, MponavError
from mponav.evaluation.notes import warning_notes
from mponav.profiles import (
    BROAD_PARAMS,
    BROAD_TUNING,
    CAR_PARAMS,
    DATASET_PROFILES,
    FLIGHT_PARAMS,
)
from mponav.profiles import PROFILES as _NAMED_PROFILES

__all__ = [
    "BENCH_DATASETS",
    "BROAD_PARAMS",
    "BROAD_TUNING",
    "CAR_PARAMS",
    "DATASET",
    "FLIGHT_PARAMS",
    "PROFILES",
    "bench_items",
    "bench_selection",
    "bench_task",
    "broad_trial_number",
    "estimator_parameters",
    "evaluate",
    "format_bench",
    "make_bench_estimators",
    "parameters_block",
    "parse_trials",
    "profile_lines",
    "run_bench",
]

BENCH_DATASETS = ("broad", "flight", "car")
DEFAULT_METHODS = ("ekf", "mpo", "vqf", "vqf-offline", "fusion", "madgwick")

# The profiles live in mponav.profiles (one home for parameters); the old names stay here.
# PROFILES here is {dataset: {method: overrides}}: the profile each dataset was tuned with.
PROFILES: dict[str, dict[str, dict]] = {
    ds: _NAMED_PROFILES[name].overrides for ds, name in DATASET_PROFILES.items()}

#: ``run_bench(profile=DATASET)``: the profile the dataset was tuned with (in-sample)
DATASET = "dataset"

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

def make_bench_estimators(dataset: str, methods: Sequence[str],
                          params: dict[str, dict] | None = None) -> dict:
    """Estimator instances: ``params`` ``{method: keyword arguments}`` (from
    :func:`mponav.profiles.select_params`), or without it the dataset's profile
    (:data:`PROFILES`)."""
    from mponav.estimators import make_estimator

    return {name: make_estimator(name, **kw)
            for name, kw in _bench_kwargs(dataset, methods, params).items()}


def _bench_kwargs(dataset: str, methods: Sequence[str],
                  params: dict[str, dict] | None = None) -> dict[str, dict]:
    """The keyword arguments of each method's estimator (:func:`make_bench_estimators`)."""
    from mponav.estimators import METHODS, PEER_PACKAGES, available_methods

    out = {}
    table = PROFILES[dataset] if params is None else params
    # fair peers: the same sensors as mponav's own methods.  Where every mponav method
    # run here leaves the magnetometer out, the peers run their 6-D variants too
    own = [m for m in methods if m not in PEER_PACKAGES]
    no_mag = bool(own) and all(table.get(m, {}).get("use_mag", True) is False for m in own)
    for name in methods:
        if name not in METHODS:
            raise ConfigError(
                f"unknown method {name!r}; available: {', '.join(available_methods())}")
        kw = dict(table.get(name, {}))
        if name in PEER_PACKAGES and no_mag:
            kw.setdefault("use_mag", False)
        out[name] = kw
    return out


# ---- parameters and notes for the JSON (compare, sweep and bench alike) -------------------

def _jsonable(v):
    """A parameter value as strict JSON, as ``mponav params --json`` writes it: NaN / inf as
    the strings "nan" / "inf" (a NaN setting means "resolved from the log at run time", not
    "none"), tuples as lists, nested parameter sets as objects."""
    from mponav.profiles import _json_value

    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return [_jsonable(x) for x in v.tolist()]
    if isinstance(v, np.generic):
        v = v.item()
    return _json_value(v)


def estimator_parameters(estimator) -> dict:
    """Every parameter an estimator runs with, JSON-ready: its parameter dataclass in full
    (an MPO's ``ahrs`` / ``ins`` part nested), or for a peer its library settings (null: the
    library's own default) and ``use_mag``."""
    p = getattr(estimator, "params", None)
    if p is not None and dataclasses.is_dataclass(p):
        return _jsonable(dataclasses.asdict(p))
    out = dict(getattr(estimator, "settings", None) or {})
    if hasattr(estimator, "use_mag"):
        out["use_mag"] = bool(estimator.use_mag)
    return _jsonable(out)


def parameters_block(estimators: dict, selection: dict | None = None, **extra) -> dict:
    """The ``parameters`` of a provenance block: ``{"methods": {name: every parameter}}``,
    with the profile and overrides (``selection``, :meth:`Selection.as_dict`) and ``extra``."""
    out: dict = {"methods": {name: estimator_parameters(e) for name, e in estimators.items()}}
    if selection is not None:
        out["selection"] = selection
    out.update(extra)
    return out


def bench_selection(dataset: str, methods: Sequence[str], profile: str | None = DATASET,
                    params=(), params_file=None):
    """The :class:`mponav.profiles.Selection` a bench run uses: ``profile`` a name, ``auto``,
    None (the params file's, else auto) or :data:`DATASET` (the dataset's own profile)."""
    from mponav.profiles import select_params

    if dataset not in BENCH_DATASETS:
        raise ConfigError(
            f"unknown benchmark dataset {dataset!r} (known: {', '.join(BENCH_DATASETS)})")
    if profile == DATASET:
        profile = DATASET_PROFILES[dataset]
    return select_params(methods, profile, params, params_file)


def _profile_report(dataset: str, sel) -> dict:
    """Which profile each method ran with and whether it was tuned on this dataset."""
    p = sel.profile
    tuned = [m for m in sel.methods if p.for_method(m)]
    return {"name": p.name, "reason": sel.reason, "tuned_on": p.tuned_on,
            "in_sample": p.in_sample(dataset), "methods": tuned,
            "overrides": {m: dict(v) for m, v in sel.user.items() if v}, "notes": list(sel.notes),
            "summary": sel.summary()}


def profile_lines(res: dict) -> list[str]:
    """The lines saying which parameters each method ran with (for :func:`format_bench`)."""
    from mponav.profiles import format_value, unit_of

    pr = res.get("profile")
    if not pr:
        return []
    methods = res["methods"]
    tuned = [m for m in methods if m in pr["methods"]]
    rest = [m for m in methods if m not in tuned]

    def defaults(ms):
        return f"{', '.join(ms)} at {'its' if len(ms) == 1 else 'their'} own defaults"

    if not tuned:
        why = "nothing tuned on this data" if pr["name"] == "default" else "it sets none of them"
        head = f"profile {pr['name']} ({why}): {defaults(methods)}"
    else:
        how = ("tuned on these trials (in-sample)" if pr["in_sample"]
               else f"not tuned on these trials (out-of-sample; tuned on {pr['tuned_on']})")
        head = f"profile {pr['name']} for {', '.join(tuned)}: {how}"
        if rest:
            head += f"; {defaults(rest)}"
    lines = [head]
    over = {m: v for m, v in pr.get("overrides", {}).items() if v}
    if over:
        lines.append("parameter overrides: " + "; ".join(
            f"{m}: " + ", ".join(f"{k}={format_value(v, unit_of(k))}" for k, v in kv.items())
            for m, kv in over.items()))
    return lines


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


#: the last trial a task read, ``(key, log, reader notes)``: the methods of a trial run one
#: after the other (serially, or on one Dask worker) share one read of its file
_LAST_READ: list = []


def _read_once(path: Path, opts: dict):
    """``(log, reader notes)`` of a trial, read again only when the file or options change."""
    st = os.stat(path)
    key = (str(path), repr(sorted(opts.items())), st.st_mtime_ns, st.st_size)
    if _LAST_READ and _LAST_READ[0] == key:
        return _LAST_READ[1], _LAST_READ[2]
    _LAST_READ.clear()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        log = _read(path, opts)
    notes = [str(n) for n in log.meta.get("notes") or []]
    notes += [f"reading: {n}" for n in warning_notes(caught)]
    _LAST_READ[:] = [key, log, notes]
    return log, notes


def bench_task(dataset: str, trial: str, path, opts: dict, method: str, kwargs: dict) -> dict:
    """One method on one trial (a task of :meth:`Executor.map`): ``{"trial", "method",
    "metrics", "notes" (the estimator's), "warnings" (those of the run, as notes),
    "reader_notes", "imu_samples"}``."""
    from mponav.estimators import make_estimator

    log, reader_notes = _read_once(Path(path), opts)
    estimator = make_estimator(method, **kwargs)
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        est = estimator.run(log)
        if math.isnan(est.runtime_s):
            est.runtime_s = time.perf_counter() - t0
        metrics = evaluate(dataset, est, log)
    return {"trial": trial, "method": method, "metrics": metrics,
            "notes": [str(n) for n in (est.info or {}).get("notes", [])],
            "warnings": warning_notes(caught), "reader_notes": reader_notes,
            "imu_samples": len(log.imu)}


def run_bench(dataset: str, *, data=None, methods: Sequence[str] = DEFAULT_METHODS,
              trials: Sequence[int] | None = None,
              progress: Callable[[int, int, str], None] | None = None,
              on_note: Callable[[str], None] | None = None,
              profile: str | None = DATASET, params=(), params_file=None,
              selection=None, executor=None) -> dict:
    """Run ``methods`` on every trial of ``dataset`` (see the module docstring).

    ``progress(done, total, label)`` is called before and after each run; ``on_note``
    receives each note once (reader notes of the first trial, estimator notes).
    Parameters: ``profile`` (a name, ``auto``, or :data:`DATASET`: the dataset's own
    profile, the default here), ``params`` (``KEY=VALUE`` entries) and ``params_file``
    (TOML), see :func:`bench_selection`; or a ready ``selection``.  ``executor``
    (:func:`~mponav.evaluation.executor.make_executor`): None or a serial one runs the
    tasks here in order (with ``progress``); one on Dask fans them out (its own progress
    bar; ``progress`` is not called, the notes come once every run is back)."""
    from mponav.evaluation.provenance import provenance
    from mponav.io.datadir import data_dir

    sel = selection if selection is not None else bench_selection(
        dataset, methods, profile, params, params_file)
    items = bench_items(dataset, data, trials)
    kwargs = _bench_kwargs(dataset, methods, sel.params)
    estimators = make_bench_estimators(dataset, methods, sel.params)
    tasks = [{"dataset": dataset, "trial": trial, "path": path, "opts": dict(opts),
              "method": name, "kwargs": kwargs[name]}
             for trial, path, opts in items for name in estimators]
    total = len(tasks)
    said: set[str] = set()
    notes: list[str] = []

    def note(text: str) -> None:
        if text not in said:
            said.add(text)
            notes.append(text)
            if on_note is not None:
                on_note(text)

    results: dict[str, dict] = {trial: {} for trial, _, _ in items}
    method_notes: dict[str, list[str]] = {name: [] for name in estimators}
    n_samples = 0
    runtime = {name: 0.0 for name in estimators}

    def take(out: dict) -> None:
        nonlocal n_samples
        trial, name = out["trial"], out["method"]
        if not results[trial]:  # the first method of a trial: the log's own notes
            n_samples += int(out["imu_samples"])
            for n in out["reader_notes"]:
                note(f"{trial}: {n}" if dataset != "broad" else str(n))
        for n in out["notes"]:
            if dataset != "broad" or "learned from the first" in n or "no GPS" in n:
                note(f"{name}: {n}")
        for n in out["warnings"]:
            note(f"{name}: {n}")
        own = list(dict.fromkeys(out["notes"] + out["warnings"]))
        method_notes[name] += [n for n in own if n not in method_notes[name]]
        results[trial][name] = {**out["metrics"], "notes": own}
        runtime[name] += float(out["metrics"]["runtime_s"])

    if executor is None or executor.client is None:  # serial, in order, as before
        try:
            for done, task in enumerate(tasks):
                label = f"{task['trial']} {task['method']}"
                if progress is not None:
                    progress(done, total, label)
                take(bench_task(**task))
                if progress is not None:
                    progress(done + 1, total, label)
        finally:
            _LAST_READ.clear()
    else:
        for out in executor.map(bench_task, tasks, desc=f"bench {dataset}"):
            take(out)
    mean = {}
    for name in estimators:
        rows = [_flat(dataset, results[t][name]) for t in results]
        mean[name] = {k: float(np.nanmean([r[k] for r in rows])) if rows else float("nan")
                      for k in rows[0]} if rows else {}
    from mponav.io.datadir import DATASETS

    key = {"broad": "broad", "flight": "ansfl", "car": "comma2k19"}[dataset]
    base = data_dir(data)
    return {
        "dataset": dataset,
        "data_dir": str(base),
        "protocol": PROTOCOLS[dataset],
        "credit": DATASETS[key]["credit"],
        "methods": list(estimators),
        "params": {name: _settings(name, e, sel.params.get(name, {}))
                   for name, e in estimators.items()},
        "profile": _profile_report(dataset, sel),
        "trials": results,
        "mean": mean,
        "runtime_s": runtime,
        "samples": n_samples,
        "notes": notes,
        "method_notes": method_notes,
        "provenance": provenance(
            parameters=parameters_block(estimators, sel.as_dict()),
            data_files=[path for _, path, _ in items], data_base=base,
            extra={"execution": executor.describe() if executor is not None
                   else "serial (one process)"}),
    }


def _settings(name: str, estimator, applied: dict) -> dict:
    """The settings a method ran with, for the JSON: a peer's settings (None = the
    library's default), or the parameters set by the profile and the user (everything else
    at the documented defaults, ``mponav params --method NAME``)."""
    if hasattr(estimator, "settings"):
        out = {k: v for k, v in estimator.settings.items() if v is not None}
        if hasattr(estimator, "use_mag"):
            out["use_mag"] = estimator.use_mag  # 6-D or 9-D
        return out
    return dict(applied)


# ---- text report -------------------------------------------------------------------------

def _f(x, w=8, p=3) -> str:
    return "-".rjust(w) if x is None or not np.isfinite(x) else f"{x:{w}.{p}f}"


def format_bench(res: dict) -> str:
    """The per-trial tables and the mean table of :func:`run_bench` results."""
    ds = res["dataset"]
    methods = res["methods"]
    lines = [(f"mponav bench {ds}: {len(res['trials'])} trial(s), {res['samples']} IMU samples, "
              f"data {res['data_dir']}"), f"protocol: {res['protocol']}", *profile_lines(res), ""]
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
        lines += [(f"mean over {len(res['trials'])} trial(s) "
                   "(RMSE, degrees; time = sum of run times)"), head, "-" * len(head)]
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
