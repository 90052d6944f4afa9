"""Figures like the paper's Fig. 6-9: estimated vs reference angles, and errors over time.

matplotlib is imported only when a figure is drawn, and through its object-oriented API
(``Figure`` rendered by the Agg canvas), so no GUI backend is needed and the pyplot state
of a calling program is left alone.  Angles are plotted in degrees, wrapped to
(−180°, 180°]; a line is broken where it wraps (no vertical line across the plot).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mponav.estimators.base import Estimate
from mponav.evaluation.metrics import ANGLES, euler_errors
from mponav.log import ReferenceStream

__all__ = ["break_wraps", "plot_attitude", "plot_comparison", "plot_errors", "plot_trajectory"]

#: At most this many points per line (decimated by a stride: the figure cannot show more).
MAX_POINTS = 20000


def break_wraps(t, y_deg, *, jump_deg: float = 180.0):
    """``(t, y)`` with a NaN inserted between samples whose values jump by more than
    ``jump_deg`` (a wrap from +180° to −180°), so the plotted line is broken there."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y_deg, dtype=float)
    with np.errstate(invalid="ignore"):
        jumps = np.flatnonzero(np.abs(np.diff(y)) > jump_deg) + 1
    return np.insert(t, jumps, np.nan), np.insert(y, jumps, np.nan)


def _decimate(t, y):
    step = max(1, int(np.ceil(len(t) / MAX_POINTS)))
    return t[::step], y[::step]


def _figure(n_rows: int, title: str | None):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 2.6 * n_rows + 0.6), layout="constrained")
    axes = fig.subplots(n_rows, 1, sharex=True, squeeze=False)[:, 0]
    if title:
        fig.suptitle(title)
    return fig, axes


def _line(ax, t, y_deg, **kw):
    t, y = _decimate(np.asarray(t, float), np.asarray(y_deg, float))
    ax.plot(*break_wraps(t, y), **kw)


def _t0(ref: ReferenceStream | None, estimates: Sequence[Estimate]) -> float:
    """The time shown as 0 s: the first sample of any line."""
    starts = [e.t[0] for e in estimates if len(e.t)]
    if ref is not None and len(ref.t):
        starts.append(ref.t[0])
    return float(min(starts)) if starts else 0.0


def plot_attitude(ref: ReferenceStream | None, estimates: Sequence[Estimate], path, *,
                  title: str | None = None) -> Path:
    """Roll, pitch and yaw over time: the reference (black) and one line per method."""
    ref_t0 = _t0(ref, estimates)
    fig, axes = _figure(3, title)
    yaws = []
    if ref is not None:
        e_ref = np.degrees(ref.euler())
        yaws.append(e_ref[:, 2])
        for k, ax in enumerate(axes):
            _line(ax, ref.t - ref_t0, e_ref[:, k], color="k", lw=1.6, label="reference")
    for est in estimates:
        e = np.degrees(est.euler())
        yaws.append(e[:, 2])
        for k, ax in enumerate(axes):
            _line(ax, est.t - ref_t0, e[:, k], lw=1.0, label=est.method)
    y = np.concatenate(yaws) if yaws else np.zeros(1)
    y = y[np.isfinite(y)]
    span_deg = float(y.max() - y.min()) if y.size else 0.0
    for k, ax in enumerate(axes):
        ax.set_ylabel(f"{ANGLES[k]} [deg]")
        ax.grid(True, alpha=0.3)
    if span_deg > 180.0:  # the heading goes round: show the whole circle
        axes[2].set_ylim(-185, 185)
        axes[2].set_yticks([-180, -90, 0, 90, 180])
    axes[-1].set_xlabel("time [s]")
    axes[0].legend(loc="upper right", fontsize="small")
    return _save(fig, path)


def plot_errors(ref: ReferenceStream, estimates: Sequence[Estimate], path, *,
                title: str | None = None, skip_s: float = 0.0) -> Path:
    """Roll, pitch and yaw errors (estimate − reference, wrapped) over time, per method.
    Each panel's scale is robust (:func:`~mponav.evaluation.report_figures.robust_limit`:
    1.2 × the 99th percentile of |error|), so a start-up transient of the heading does not
    flatten the rest; the panel says how many samples lie outside."""
    from mponav.evaluation.report_figures import robust_limit

    t0 = _t0(ref, estimates)
    fig, axes = _figure(3, title)
    errs = []
    for est in estimates:
        t, err = euler_errors(est, ref, skip_s=skip_s)
        errs.append(np.degrees(err))
        for k, ax in enumerate(axes):
            _line(ax, t - t0, np.degrees(err[:, k]), lw=1.0, label=est.method)
    for k, ax in enumerate(axes):
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_ylabel(f"{ANGLES[k]} error [deg]")
        ax.grid(True, alpha=0.3)
        lim = robust_limit([e[:, k] for e in errs])
        ax.set_ylim(-lim, lim)
        with np.errstate(invalid="ignore"):
            outside = sum(int(np.sum(np.abs(e[:, k]) > lim)) for e in errs)
        if outside:
            ax.text(0.99, 0.95, f"{outside} samples outside ±{lim:.2g}°", transform=ax.transAxes,
                    ha="right", va="top", fontsize="x-small", color="0.35")
    axes[-1].set_xlabel("time [s]")
    axes[0].legend(loc="upper right", fontsize="small")
    return _save(fig, path)


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def plot_comparison(ref: ReferenceStream, estimates: Sequence[Estimate], out_dir, *,
                    prefix: str = "", title: str | None = None,
                    skip_s: float = 0.0) -> list[Path]:
    """Both figures into ``out_dir`` (``<prefix>attitude.png``, ``<prefix>errors.png``);
    returns their paths."""
    out_dir = Path(out_dir)
    label = f"{title}: " if title else ""
    return [
        plot_attitude(ref, estimates, out_dir / f"{prefix}attitude.png",
                      title=f"{label}estimated and reference attitude"),
        plot_errors(ref, estimates, out_dir / f"{prefix}errors.png",
                    title=f"{label}attitude errors (estimate − reference)", skip_s=skip_s),
    ]


def plot_trajectory(log, estimates: Sequence[Estimate], path, *, title: str | None = None) -> Path:
    """North-east track (m about the first reference or GPS point) of the reference, the GPS
    fixes and each estimate with a position (``extra["lat"]``, ``["lon"]``)."""
    from matplotlib.figure import Figure

    from mponav import earth

    ref, gps = log.reference, log.gps
    if ref is not None and ref.has_position and len(ref.t):
        lat0, lon0 = float(ref.lat[0]), float(ref.lon[0])
    else:
        lat0, lon0 = float(np.nanmean(gps.lat)), float(np.nanmean(gps.lon))
    R_N, R_E = earth.radii(lat0)

    def ne(lat, lon):
        return (np.asarray(lat) - lat0) * R_N, (np.asarray(lon) - lon0) * R_E * np.cos(lat0)

    fig = Figure(figsize=(8, 8), layout="constrained")
    ax = fig.subplots()
    if ref is not None and ref.has_position:
        n, e = ne(*_decimate(ref.lat, ref.lon))
        ax.plot(e, n, "k-", lw=2, label="reference", alpha=0.6)
    if gps is not None and len(gps):
        n, e = ne(gps.lat, gps.lon)
        ax.plot(e, n, ".", ms=3, color="tab:gray", label="GPS")
    for est in estimates:
        n, e = ne(*_decimate(est.extra["lat"], est.extra["lon"]))
        ax.plot(e, n, "-", lw=1, label=est.method)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend()
    if title:
        ax.set_title(title)
    return _save(fig, path)
