"""Horizon / basis-size sweep of the MPO (the paper's Table 4) beside the EKF on one log.

For every prediction horizon Tp and number of Kautz functions N the MPO runs on the same
log with everything else at its defaults (or at ``params``: a profile and the user's
overrides, :func:`mponav.profiles.select_params`; the sweep's own Tp and N win); each row
gives the mean and standard deviation of the absolute roll, pitch and yaw error (degrees),
the computation time per IMU sample (µs, whole run including the gain recomputations) and
how often the gain was recomputed.

Each cell (Tp, N), and the baseline, is one task (:func:`sweep_task`, a pure function of its
arguments): serially (the default) they run in order here; with an executor on Dask
(:func:`mponav.evaluation.executor.make_executor`, ``mponav sweep --scheduler local``) they
are fanned out and gathered in the same order, so the figures are the same (the run times
are each worker's own).  The report carries a ``provenance`` block
(:func:`mponav.evaluation.provenance.provenance`) with every parameter of each method.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence

import numpy as np

from mponav.errors import ConfigError, MissingStreamError
from mponav.evaluation.metrics import ANGLES, attitude_metrics

__all__ = ["run_sweep", "sweep_table", "sweep_task"]

#: methods whose compiled kernels this process has loaded (the warm-up run, once per process)
_WARMED: set[str] = set()


def _warm_up(log, name: str, kw: dict, mag_cal) -> None:
    """A run on the first seconds: loads the compiled kernels, so no row pays for it."""
    from mponav.estimators import make_estimator

    warm = log.slice_time(log.imu.t[0], log.imu.t[0] + 2.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        make_estimator(name, **kw).run(warm, mag_cal=mag_cal)
    _WARMED.add(name)


def sweep_task(log, name: str, kw: dict, horizon_s: float | None, n_terms: int | None,
               mag_cal, skip_s: float) -> dict:
    """One cell of the sweep (``name`` with ``horizon_s`` and ``n_terms``), or the baseline
    (both None): ``{"row", "warnings": [(category, first part of the message), ...]}``."""
    from mponav.estimators import make_estimator

    if name not in _WARMED:  # a fresh (Dask worker) process
        _warm_up(log, name, kw, mag_cal)
    cell = horizon_s is not None
    est = (make_estimator(name, **kw, horizon_s=horizon_s, n_terms=n_terms) if cell
           else make_estimator(name, **kw))
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = est.run(log, mag_cal=mag_cal)
    if cell:
        if not np.isfinite(out.runtime_s):
            out.runtime_s = time.perf_counter() - t0
        row = {"horizon_s": horizon_s, "n_terms": n_terms, **_row(out, log.reference, skip_s)}
        # e.g. Ω regularised at short horizons with many terms: counted, said once
        row["warnings"] = len(caught)
    else:
        row = _row(out, log.reference, skip_s)
    return {"row": row, "warnings": [(w.category, str(w.message)) for w in caught]}


def _row(est, ref, skip_s: float) -> dict:
    m = attitude_metrics(est, ref, skip_s=skip_s)
    row = {a: {"mae_deg": m[a]["mae_deg"], "std_deg": m[a]["std_deg"],
               "rmse_deg": m[a]["rmse_deg"]} for a in ANGLES}
    row["runtime_s"] = float(est.runtime_s)
    row["us_per_sample"] = 1e6 * float(est.runtime_s) / max(len(est.t), 1)
    info = est.info or {}
    for key in ("gain_recomputations", "gain_seconds", "cond_Omega_max"):
        if key in info:
            row[key] = info[key]
    return row


def run_sweep(log, horizons: Sequence[float], terms: Sequence[int], *, method: str = "mpo",
              baseline: str | None = "ekf", mag_cal=None, skip_s: float = 0.0,
              on_run: Callable[[str], None] | None = None,
              params: dict[str, dict] | None = None, executor=None, data_files=()) -> dict:
    """Run ``method`` for every (Tp, N) and ``baseline`` once; returns the report dict
    ``{"log", "method", "baseline", "rows": [{"horizon_s", "n_terms", <angle stats>, ...}],
    "baseline_row", "provenance"}``.  ``on_run(label)`` is called after each run (for a
    progress bar; serially only).  ``params``: ``{method: keyword arguments}`` for
    ``method`` and ``baseline``.  ``executor``
    (:func:`~mponav.evaluation.executor.make_executor`): None or a serial one runs the
    cells here in order; one on Dask fans them out.  ``data_files``: the log's file(s),
    whose SHA-256 the provenance block gives."""
    from mponav.estimators import make_estimator
    from mponav.evaluation.bench import parameters_block
    from mponav.evaluation.provenance import provenance

    params = params or {}
    names = [method] + ([baseline] if baseline else [])
    kw = {name: {k: v for k, v in params.get(name, {}).items()
                 if not (name == method and k in ("horizon_s", "n_terms"))}
          for name in names}
    if log.reference is None:
        raise MissingStreamError("the log has no reference attitude: nothing to sweep against")
    horizons = [float(h) for h in horizons]
    terms = [int(n) for n in terms]
    if not horizons or not terms:
        raise ConfigError("give at least one horizon and one number of terms")
    if any(not (h > 0 and np.isfinite(h)) for h in horizons):
        raise ConfigError(f"--horizons: every horizon must be a number > 0 s, got {horizons}")
    if any(n < 1 for n in terms):
        raise ConfigError(f"--terms: every number of terms must be >= 1, got {terms}")
    serial = executor is None or executor.client is None
    data = log
    if serial:
        # warm-up on the first seconds: loads the compiled kernels, so no row pays for it
        for name in names:
            _warm_up(log, name, kw[name], mag_cal)
    else:  # one copy of the log on every worker, not one per task
        data = executor.client.scatter(log, broadcast=True)
    tasks = [{"log": data, "name": method, "kw": kw[method], "horizon_s": h, "n_terms": n,
              "mag_cal": mag_cal, "skip_s": skip_s} for h in horizons for n in terms]
    labels = [f"{method} Tp={h:g} N={n}" for h in horizons for n in terms]
    if baseline:
        tasks.append({"log": data, "name": baseline, "kw": kw[baseline], "horizon_s": None,
                      "n_terms": None, "mag_cal": mag_cal, "skip_s": skip_s})
        labels.append(baseline)
    if serial:
        outs = []
        for task, label in zip(tasks, labels):
            outs.append(sweep_task(**task))
            if on_run:
                on_run(label)
    else:
        outs = executor.map(sweep_task, tasks, desc="sweep")
    rows, warned = [], {}
    for out in outs[:len(horizons) * len(terms)]:
        for category, message in out["warnings"]:
            warned.setdefault(category.__name__, message.split(";")[0])
        rows.append(out["row"])
    report = {"log": log.name, "samples": len(log.imu), "method": method, "rows": rows,
              "skip_s": skip_s, "baseline": baseline, "baseline_row": None,
              "warnings": warned, "params": kw}
    if baseline:
        out = outs[-1]
        report["baseline_row"] = out["row"]
        for category, message in out["warnings"]:  # as if it had run here, unwatched
            try:
                warnings.warn(message, category, stacklevel=2)
            except TypeError:  # a category that does not take one message
                warnings.warn(f"{category.__name__}: {message}", RuntimeWarning, stacklevel=2)
    ests = {name: make_estimator(name, **kw[name]) for name in names}
    report["provenance"] = provenance(
        parameters=parameters_block(ests, swept={"method": method, "horizon_s": horizons,
                                                 "n_terms": terms}),
        data_files=data_files,
        extra={"execution": executor.describe() if executor is not None
               else "serial (one process)"})
    return report


def _fmt(x, width=7, prec=3):
    return "-".rjust(width) if x is None or not np.isfinite(x) else f"{x:{width}.{prec}f}"


def sweep_table(report: dict) -> str:
    """The sweep as text: one row per (Tp, N), the baseline last."""
    head = (f"{'Tp [s]':>7} {'N':>3}  " + "  ".join(f"{a:^15}" for a in ANGLES)
            + f"  {'µs/sample':>9} {'gains':>6}")
    sub = " " * 13 + "  ".join(f"{'mean':>7} {'std':>7}" for _ in ANGLES)
    lines = [(f"{report['method']} sweep on {report['log']} ({report['samples']} IMU samples; "
              "|error| in degrees)"), head, sub, "-" * len(head)]

    def cells(r):
        return "  ".join(f"{_fmt(r[a]['mae_deg'])} {_fmt(r[a]['std_deg'])}" for a in ANGLES)

    for r in report["rows"]:
        gains = r.get("gain_recomputations")
        lines.append(f"{r['horizon_s']:7g} {r['n_terms']:3d}  {cells(r)}  "
                     f"{r['us_per_sample']:9.2f} {'-' if gains is None else gains:>6}")
    b = report.get("baseline_row")
    if b is not None:
        lines.append(f"{report['baseline']:>11}  {cells(b)}  {b['us_per_sample']:9.2f} {'-':>6}")
    return "\n".join(lines)
