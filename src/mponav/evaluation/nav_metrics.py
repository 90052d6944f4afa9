"""Position and velocity error metrics of an INS estimate against a reference trajectory.

The estimate (``extra["lat"]``, ``["lon"]`` (rad), ``["alt"]`` (m), ``["v_n"]`` (m/s) at
``est.t``) is linearly interpolated onto the reference times; a reference sample counts
when it lies inside the estimate's span, both neighbouring estimate samples are finite and
``reference.valid`` is True.  Errors are estimate − reference in local NED metres
(curvilinear differences with the radii of curvature at the reference latitude):
horizontal ``√(δN² + δE²)``, vertical ``|δD|``, velocity ``‖δv‖``.
"""

from __future__ import annotations

import numpy as np

from mponav import earth
from mponav.errors import MissingStreamError

__all__ = ["errors_at", "has_position", "nav_metrics", "nav_table", "position_errors", "recovery_time"]


def has_position(est) -> bool:
    """True when the estimate carries a position (an INS)."""
    return all(k in (est.extra or {}) for k in ("lat", "lon", "alt"))


def _interp(t_est, y, t_ref):
    y = np.asarray(y, float)
    if y.ndim == 1:
        return np.interp(t_ref, t_est, y, left=np.nan, right=np.nan)
    return np.column_stack([np.interp(t_ref, t_est, y[:, i], left=np.nan, right=np.nan)
                            for i in range(y.shape[1])])


def position_errors(est, ref) -> dict:
    """Per reference sample: ``t``, ``ned`` (N, 3) position error (m), ``horizontal``,
    ``vertical`` (m), ``velocity`` (N, 3) error (m/s, NaN without a velocity) and
    ``valid`` (bool)."""
    if not has_position(est):
        raise MissingStreamError(f"estimate {est.method!r} has no position")
    if ref is None or not ref.has_position:
        raise MissingStreamError("the reference has no position")
    t_ref = np.asarray(ref.t, float)
    t = np.asarray(est.t, float)
    lat = _interp(t, est.extra["lat"], t_ref)
    lon = _interp(t, est.extra["lon"], t_ref)
    alt = _interp(t, est.extra["alt"], t_ref)
    R_N, R_E = earth.radii(ref.lat)
    dlon = (lon - ref.lon + np.pi) % (2 * np.pi) - np.pi
    ned = np.column_stack([(lat - ref.lat) * (R_N + ref.alt),
                           dlon * (R_E + ref.alt) * np.cos(ref.lat), -(alt - ref.alt)])
    vel = np.full((len(t_ref), 3), np.nan)
    if "v_n" in est.extra and ref.v_n is not None:
        vel = _interp(t, est.extra["v_n"], t_ref) - ref.v_n
    valid = np.isfinite(ned).all(axis=1) & np.asarray(ref.valid, bool)
    return {"t": t_ref, "ned": ned, "horizontal": np.hypot(ned[:, 0], ned[:, 1]),
            "vertical": np.abs(ned[:, 2]), "velocity": vel, "valid": valid}


def _stats(x) -> dict:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if not len(x):
        return {"rmse": float("nan"), "mean": float("nan"), "max": float("nan"), "n": 0}
    return {"rmse": float(np.sqrt(np.mean(x * x))), "mean": float(np.mean(x)),
            "max": float(np.max(x)), "n": len(x)}


def nav_metrics(est, ref, *, skip_s: float = 0.0) -> dict:
    """``{"horizontal_m": stats, "vertical_m": stats, "velocity_m_s": stats}`` with stats
    ``rmse``, ``mean``, ``max``, ``n`` of the error norms, over the valid reference samples
    after the first ``skip_s`` seconds of the estimate."""
    e = position_errors(est, ref)
    ok = e["valid"] & (e["t"] >= float(est.t[0]) + skip_s)
    vn = np.linalg.norm(e["velocity"], axis=1)
    return {"horizontal_m": _stats(e["horizontal"][ok]), "vertical_m": _stats(e["vertical"][ok]),
            "velocity_m_s": _stats(vn[ok])}


def errors_at(est, ref, times) -> list[dict]:
    """Horizontal, vertical (m) and velocity (m/s) error at the reference samples nearest
    to each of ``times`` (e.g. the end of a GPS outage)."""
    e = position_errors(est, ref)
    out = []
    for tt in np.atleast_1d(np.asarray(times, float)):
        k = int(np.clip(np.searchsorted(e["t"], tt), 0, len(e["t"]) - 1))
        out.append({"t": float(e["t"][k]), "horizontal_m": float(e["horizontal"][k]),
                    "vertical_m": float(e["vertical"][k]),
                    "velocity_m_s": float(np.linalg.norm(e["velocity"][k]))})
    return out


def recovery_time(est, ref, t_end: float, *, threshold_m: float, hold_s: float = 5.0) -> float:
    """Seconds after ``t_end`` (end of an outage) until the horizontal error falls below
    ``threshold_m`` and stays below it for ``hold_s`` seconds; inf if it never does."""
    e = position_errors(est, ref)
    t, h = e["t"], e["horizontal"]
    after = t >= t_end
    tt, hh = t[after], h[after]
    below = hh < threshold_m
    for i in np.flatnonzero(below):
        window = (tt >= tt[i]) & (tt <= tt[i] + hold_s)
        if tt[i] + hold_s <= tt[-1] and below[window].all():
            return float(tt[i] - t_end)
    return float("inf")


def nav_table(results: dict[str, dict]) -> str:
    """A text table of :func:`nav_metrics` results by method."""
    head = (f"{'method':<12} {'horiz RMSE m':>12} {'horiz max m':>11} {'vert RMSE m':>11} "
            f"{'vel RMSE m/s':>12}")
    lines = ["position / velocity errors", head, "-" * len(head)]
    for name, r in results.items():
        lines.append(f"{name:<12} {r['horizontal_m']['rmse']:>12.2f} {r['horizontal_m']['max']:>11.2f} "
                     f"{r['vertical_m']['rmse']:>11.2f} {r['velocity_m_s']['rmse']:>12.3f}")
    return "\n".join(lines)
