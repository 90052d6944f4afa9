"""The real datasets with a reference, found in the data directory, and how each is scored.

One list for every real-data figure (``mponav report``, ``benchmarks/realdata_defaults.py``,
``benchmarks/mpo_vs_ekf.py``): :func:`real_datasets` gives ``(dataset, log name, path,
reader options)`` for every log with a reference that the data directory holds (the data
README describes them); :func:`score` scores an estimate of one.

Metrics (degrees): the mean absolute error of roll and pitch and of the heading after
removing one constant offset (the circular mean of the heading error over the log: a
mounting or declination offset), and the raw heading MAE; BROAD: the total RMSE of its
protocol.  Logs whose reference heading is not usable (``meta["reference_heading_valid"]
is False``) are scored on roll and pitch only.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from mponav.evaluation.metrics import angle_stats, attitude_metrics, broad_metrics, euler_errors
from mponav.rotation import wrap_pi

__all__ = ["TUNED_PROFILE", "real_datasets", "score"]

#: the named profile a vehicle of each dataset would run with, and the bench dataset it was
#: tuned on (``mponav.profiles.PROFILES[...].datasets``): in-sample there, held-out elsewhere
TUNED_PROFILE = {"broad": "broad", "ansfl": "multirotor", "comma2k19": "car",
                 "px4": "multirotor", "arducopter": "multirotor", "neu-car": "car"}

#: bench dataset names of the datasets here (for ``Profile.in_sample``)
BENCH_NAME = {"broad": "broad", "ansfl": "flight", "comma2k19": "car"}


def real_datasets(base: Path, *, quick: bool = False) -> list[tuple[str, str, Path, dict]]:
    """``(dataset, log name, path, reader options)`` of every log with a reference under
    ``base``; ``quick``: the first two BROAD trials only (a smoke run)."""
    base = Path(base)
    out = []
    broad = base / "broad"
    if broad.is_dir():
        trials = sorted(broad.glob("[0-9][0-9]_*.mat"))
        for p in trials[:2] if quick else trials:
            out.append(("broad", p.stem[:2], p, {}))
    if quick:
        return out
    if (base / "ansfl-quadrotor").is_dir():
        out.append(("ansfl", "dot1", base / "ansfl-quadrotor",
                    {"format": "ansfl", "dot": 1, "gps_rate_hz": 1.0}))
    seg = sorted((base / "comma2k19").glob("Example_1/*/*")) if (base / "comma2k19").is_dir() else []
    for s in seg[:1]:
        out.append(("comma2k19", s.parent.name, s, {"format": "comma2k19", "gps_rate_hz": 1.0}))
    if (base / "px4-ulog" / "sample.ulg").is_file():
        out.append(("px4", "sample", base / "px4-ulog" / "sample.ulg", {}))
    for p in sorted((base / "uob-arducopter").glob("*.bin")):
        out.append(("arducopter", p.stem[-8:], p, {"gps_rate_hz": 1.0}))
    if (base / "husky-ros-bag" / "test1.bag").is_file():
        out.append(("husky", "test1", base / "husky-ros-bag" / "test1.bag", {}))
    if (base / "neu-car-circles" / "data_going_in_circles.csv").is_file():
        out.append(("neu-car", "circles", base / "neu-car-circles" / "data_going_in_circles.csv", {}))
    return out


def score(dataset: str, est, log) -> dict:
    """The figures of one estimate (degrees): ``total`` for BROAD, else ``roll``, ``pitch``
    and, where the reference heading is usable, ``heading`` (offset removed), ``offset``
    and ``heading_raw``."""
    if dataset == "broad":
        r = broad_metrics(est, log.reference)
        return {"total": r["total_rmse_deg"]}
    m = attitude_metrics(est, log.reference)
    out = {"roll": m["roll"]["mae_deg"], "pitch": m["pitch"]["mae_deg"]}
    if log.meta.get("reference_heading_valid", True) is not False:
        _, err = euler_errors(est, log.reference)
        e = err[:, 2][np.isfinite(err[:, 2])]
        off = float(np.arctan2(np.mean(np.sin(e)), np.mean(np.cos(e)))) if e.size else math.nan
        out["heading"] = angle_stats(wrap_pi(e - off))["mae_deg"]
        out["offset"] = math.degrees(off)
        # the raw heading error too: removing an offset rewards a heading that stays wrong
        out["heading_raw"] = angle_stats(e)["mae_deg"]
    return out
