"""Comparison reports: the paper's Tables 2-3 as text, and the same numbers as JSON.

``results`` everywhere is ``{method name: attitude_metrics(...) dict}``.  The JSON report is

.. code-block:: text

    {"log": <name or path>, "samples": <IMU samples>,
     "methods": {"ekf": {"roll": {"mae_deg", "std_deg", "rmse_deg", "max_deg", "n"},
                         "pitch": {...}, "yaw": {...},
                         "quaternion": {"total_rmse_deg", "heading_rmse_deg",
                                        "inclination_rmse_deg", "n"},
                         "runtime_s", "samples_per_s", "evaluated_samples", ...}, ...},
     "notes": [what the missing streams cost, skipped samples, estimator notes]}

NaN (a statistic with no sample) is written as ``null``, so the file is strict JSON.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from mponav.evaluation.metrics import ANGLES

__all__ = [
    "MISSING_STREAM_COST",
    "comparison_table",
    "quaternion_table",
    "report_dict",
    "skipped_notes",
    "stream_notes",
    "write_json",
]

#: What a missing stream costs, when the estimator does not say it itself.
MISSING_STREAM_COST = {
    "mag": "heading unobservable (drifts with the gyro)",
    "gps": "no acceleration compensation; no course aid",
}


def stream_notes(log) -> list[str]:
    """One line per missing sensor stream saying what it costs (derived from the log)."""
    notes = []
    if log.mag is None:
        cost = MISSING_STREAM_COST["mag"]
        if log.gps is not None:
            cost += ", except through the GPS course when the vehicle moves"
        notes.append(f"no magnetometer: {cost}")
    if log.gps is None:
        notes.append(f"no GPS: {MISSING_STREAM_COST['gps']}")
    return notes


def skipped_notes(log) -> list[str]:
    """One line per stream that had non-finite samples removed by the reader (a value that
    is not a count, e.g. from a hand-made ``meta``, is not reported as one)."""
    from mponav.log import sample_counts

    skipped = sample_counts(log.meta.get("skipped_samples"))
    out = []
    for name, n in skipped.items():
        if n:
            s = getattr(log, name, None)
            kept = f" (kept {len(s)})" if s is not None else ""
            out.append(f"skipped {int(n)} non-finite {name} sample{'s' if n != 1 else ''}{kept}")
    return out


def _fmt(x: float, width: int, prec: int) -> str:
    if x is None or not np.isfinite(x):
        return "-".rjust(width)
    return f"{x:{width}.{prec}f}"


def comparison_table(results: dict[str, dict], *, title: str | None = None) -> str:
    """Text table like the paper's Tables 2-3.

    Rows: methods.  Columns: mean and standard deviation of the absolute roll, pitch and
    yaw error, RMSE of each, all in degrees; run time in seconds.
    """
    w, p = 8, 4
    name_w = max([len("method")] + [len(m) for m in results])
    groups = ["|error| roll", "|error| pitch", "|error| yaw", "RMSE"]
    head1 = " " * name_w + " " + " ".join(g.center(2 * w + 1) for g in groups[:3])
    head1 += " " + groups[3].center(3 * w + 2) + " " + "runtime".rjust(9)
    sub = ["mean", "std"] * 3 + list(ANGLES)
    head2 = "method".ljust(name_w) + " " + " ".join(s.rjust(w) for s in sub) + " " + "[s]".rjust(9)
    lines = []
    if title:
        lines.append(title)
    lines += [head1, head2, "-" * len(head2)]
    for method, r in results.items():
        cells = []
        for a in ANGLES:
            cells += [_fmt(r[a]["mae_deg"], w, p), _fmt(r[a]["std_deg"], w, p)]
        cells += [_fmt(r[a]["rmse_deg"], w, p) for a in ANGLES]
        lines.append(
            method.ljust(name_w) + " " + " ".join(cells) + " " + _fmt(r.get("runtime_s"), 9, 3)
        )
    lines.append("(degrees; mean and std of the absolute error; heading wrapped to ±180°)")
    return "\n".join(lines)


def quaternion_table(results: dict[str, dict], *, title: str | None = None) -> str:
    """Text table of the quaternion errors (BROAD protocol): RMSE of the total, heading and
    inclination error per method, in degrees."""
    w = 12
    name_w = max([len("method")] + [len(m) for m in results])
    cols = ("total", "heading", "inclination")
    head = "method".ljust(name_w) + " " + " ".join(c.rjust(w) for c in cols)
    lines = ([title] if title else []) + [head, "-" * len(head)]
    for method, r in results.items():
        q = r.get("quaternion", {})
        lines.append(method.ljust(name_w) + " "
                     + " ".join(_fmt(q.get(f"{c}_rmse_deg"), w, 4) for c in cols))
    lines.append("(degrees RMSE of q_err = q_est ⊗ q_ref⁻¹, BROAD protocol)")
    return "\n".join(lines)


def _clean(x: Any) -> Any:
    """JSON-ready copy: numpy scalars → Python, NaN/Inf → None, tuples → lists."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return [_clean(v) for v in x.tolist()]
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if math.isfinite(x) else None
    if isinstance(x, Path):
        return str(x)
    return x


def report_dict(results: dict[str, dict], *, log: str, samples: int,
                notes: list[str] | None = None, **extra) -> dict:
    """The JSON report (see the module docstring); ``extra`` keys are added at top level."""
    out = {"methods": results, "log": str(log), "samples": int(samples),
           "notes": list(notes or [])}
    out.update(extra)
    return _clean(out)


def write_json(report: dict, path) -> Path:
    """Write a report as strict JSON (NaN → null); creates missing parent folders."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_clean(report), indent=2, allow_nan=False) + "\n")
    return path
