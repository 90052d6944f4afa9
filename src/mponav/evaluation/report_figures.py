"""Figures of the self-contained ``mponav report`` (HTML/Markdown), each returned as PNG bytes.

Every function takes plain numpy arrays, dicts and lists (no mponav objects), draws on a
``matplotlib.figure.Figure`` rendered by the Agg canvas (pyplot is never touched, so no figure
is left open and a caller's pyplot state is unchanged) and returns the PNG bytes, ready for
:func:`png_data_uri`.  The images are kept small (90 dpi, 8-10 in wide, at most
:data:`MAX_POINTS` points per line, min/max-preserving) so that a report of some forty
figures stays under about 10 MB.  A method has the same colour in every figure
(:func:`method_colours`); NaNs are not drawn, and an empty input gives a "no data" panel
instead of an exception.
"""

from __future__ import annotations

import base64
import io
import math
from collections.abc import Iterable, Mapping, Sequence

import numpy as np

__all__ = [
    "MAX_POINTS",
    "METHOD_COLOURS",
    "attitude_figure",
    "break_wraps",
    "decimate",
    "error_figure",
    "magcal_figure",
    "method_colours",
    "nav_error_figure",
    "png_data_uri",
    "robust_limit",
    "speed_figure",
    "spread_figure",
    "sweep_figure",
    "trajectory_figure",
    "trial_bars",
]

#: At most about this many points per drawn line (more cannot be seen at 90 dpi).
MAX_POINTS = 4000
DPI = 90
ANGLES = ("roll", "pitch", "yaw")

#: Fixed colours, so that a method looks the same in every figure of a report.
METHOD_COLOURS = {
    "ekf": "tab:blue",
    "mpo": "tab:orange",
    "mpo-paper": "tab:green",
    "ins-ekf": "tab:purple",
    "ins-mpo": "tab:brown",
    "vqf": "tab:gray",
    "vqf-offline": "#4a4a4a",
    "fusion": "tab:olive",
    "madgwick": "tab:pink",
    "reference": "black",
}
_TAB10 = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple",
          "tab:brown", "tab:pink", "tab:gray", "tab:olive", "tab:cyan")
_OUTAGE_COLOUR = "tab:red"
_OUTAGE_LABEL = "GPS outage"


# ---------------------------------------------------------------------------------- helpers

def method_colours(names: Iterable[str]) -> dict[str, str]:
    """Colour per method: the fixed :data:`METHOD_COLOURS`, then, for the other names in
    sorted order, the tab10 colours no fixed method uses (then tab10 again), so the same set
    of names always gets the same colours whatever order they come in."""
    names = list(dict.fromkeys(names))
    out = {n: METHOD_COLOURS[n.lower()] for n in names if n.lower() in METHOD_COLOURS}
    used = set(METHOD_COLOURS.values())
    # cyan before red: light red is the GPS-outage shading
    cycle = sorted((c for c in _TAB10 if c not in used), key=lambda c: c != "tab:cyan")
    cycle += list(_TAB10)
    for i, n in enumerate(sorted(n for n in names if n not in out)):
        out[n] = cycle[i % len(cycle)]
    return out


def robust_limit(arrays: Iterable, q: float = 99.0, factor: float = 1.2,
                 floor: float = 0.5) -> float:
    """``factor`` × the ``q``-th percentile of ``|x|`` over the finite values of all
    ``arrays``, at least ``floor`` (also when there is no finite value).

    A symmetric axis limit that a few outliers (a ±180° heading transient at start-up)
    cannot blow up, unlike the maximum."""
    parts = [np.abs(np.asarray(a, dtype=float)).ravel() for a in arrays]
    x = np.concatenate(parts) if parts else np.empty(0)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return float(floor)
    return float(max(np.percentile(x, q) * factor, floor))


def break_wraps(t, y, *, jump: float = 180.0):
    """``(t, y)`` with a NaN inserted between samples whose values jump by more than
    ``jump`` (an angle wrapping from +180° to −180°), so no line crosses the panel."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    with np.errstate(invalid="ignore"):
        jumps = np.flatnonzero(np.abs(np.diff(y)) > jump) + 1
    return np.insert(t, jumps, np.nan), np.insert(y, jumps, np.nan)


def decimate(t, y, max_points: int = MAX_POINTS):
    """At most ``max_points`` samples of the line ``(t, y)``: per bin its minimum and its
    maximum in time order, so spikes and the envelope survive (a stride would drop them).
    A bin with no finite value gives one NaN, so gaps stay gaps."""
    t = np.asarray(t, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    n = min(len(t), len(y))
    t, y = t[:n], y[:n]
    if n <= max_points:
        return t, y
    size = math.ceil(n / max(1, max_points // 2))
    n_bins = math.ceil(n / size)
    pad = n_bins * size - n
    yb = np.concatenate([y, np.full(pad, np.nan)]).reshape(n_bins, size)
    finite = np.isfinite(yb)
    lo = np.argmin(np.where(finite, yb, np.inf), axis=1)
    hi = np.argmax(np.where(finite, yb, -np.inf), axis=1)
    first, second = np.minimum(lo, hi), np.maximum(lo, hi)
    base = np.arange(n_bins) * size
    idx = np.stack([base + first, base + second], axis=1)
    empty = ~finite.any(axis=1)
    keep = np.ones_like(idx, dtype=bool)  # an empty bin keeps its first sample: one NaN
    keep[:, 1] = (second != first) & ~empty
    idx = idx[keep]  # row-major: time order within and across bins
    return t[idx], y[idx]


def _stride(n: int, max_points: int = MAX_POINTS) -> int:
    return max(1, math.ceil(n / max_points))


def _figure(figsize, nrows=1, ncols=1, **kw):
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False, **kw)
    return fig, axes


def _png(fig) -> bytes:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    # no metadata: smaller and byte-for-byte reproducible
    fig.savefig(buf, format="png", dpi=DPI, metadata={"Software": None})
    fig.clear()
    return buf.getvalue()


def _no_data(ax, text: str = "no data") -> None:
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center",
            fontsize=12, color="0.4")


def _finish(ax, xlabel: str | None, ylabel: str | None) -> None:
    if xlabel:
        ax.set_xlabel(xlabel)
    if ylabel:
        ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)


def _legend(fig, axes) -> None:
    """One legend for all the panels, between the title and the first panel, so it hides
    no data (constrained layout makes room for it)."""
    handles, labels = [], []
    for ax in np.ravel(axes):
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in labels and not lab.startswith("_"):
                handles.append(h)
                labels.append(lab)
    if _OUTAGE_LABEL in labels:  # the shading after the methods
        i = labels.index(_OUTAGE_LABEL)
        handles.append(handles.pop(i))
        labels.append(labels.pop(i))
    if handles:
        np.ravel(axes)[0].legend(handles, labels, loc="lower center",
                                 bbox_to_anchor=(0.5, 1.0), ncol=min(len(labels), 6),
                                 fontsize="small", frameon=False)


def _shade_outages(axes, outages) -> None:
    first = True
    for t0, t1 in outages or ():
        for ax in np.ravel(axes):
            ax.axvspan(float(t0), float(t1), color=_OUTAGE_COLOUR, alpha=0.12, lw=0,
                       label=_OUTAGE_LABEL if first else "_nolegend_", zorder=0)
            first = False


def _col(a, k: int, n: int):
    """Column ``k`` of an (N, 3) array, as floats, cut to ``n`` samples."""
    a = np.asarray(a, dtype=float)
    a = a.reshape(-1, 1) if a.ndim == 1 else a
    if a.ndim != 2 or a.shape[1] <= k:
        return np.full(min(n, len(a)), np.nan)
    return a[:n, k]


def _line(ax, t, y, *, wraps: bool = False, **kw):
    n = min(len(t), len(y))
    t, y = decimate(np.asarray(t, float)[:n], np.asarray(y, float)[:n])
    if wraps:
        t, y = break_wraps(t, y)
    return ax.plot(t, y, **kw)


def _nanmean(x) -> float:
    x = np.asarray(x, dtype=float).ravel()
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else float("nan")


def _has_finite(x) -> bool:
    return bool(np.isfinite(np.asarray(x, dtype=float)).any())


# ---------------------------------------------------------------------------------- figures

def attitude_figure(t_s, ref_deg, est_deg: Mapping[str, np.ndarray], *, title: str) -> bytes:
    """Roll, pitch and yaw (deg) over time in three stacked panels: one line per method, the
    reference (may be ``None``) in black on top.  Lines break where an angle wraps at ±180°."""
    t = np.asarray(t_s, dtype=float).ravel()
    n = len(t)
    fig, axes = _figure((9, 7.2), 3, 1, sharex=True)
    axes = axes[:, 0]
    colours = method_colours(est_deg)
    drawn = False
    for k, ax in enumerate(axes):
        for name, e in est_deg.items():
            _line(ax, t, _col(e, k, n), wraps=True, lw=1.1, color=colours[name], label=name)
            drawn = True
        if ref_deg is not None:
            # the reference last, thin and on top, so the estimates cannot hide it
            _line(ax, t, _col(ref_deg, k, n), wraps=True, lw=0.7, color="black",
                  label="reference", zorder=10)
            drawn = True
        _finish(ax, None, f"{ANGLES[k]} [deg]")
        if not drawn:
            _no_data(ax)
    yaws = [_col(e, 2, n) for e in est_deg.values()]
    if ref_deg is not None:
        yaws.append(_col(ref_deg, 2, n))
    finite = np.concatenate(yaws)[np.isfinite(np.concatenate(yaws))] if yaws else np.empty(0)
    if finite.size and np.ptp(finite) > 180.0:  # the heading goes round: whole circle
        axes[2].set_ylim(-185, 185)
        axes[2].set_yticks([-180, -90, 0, 90, 180])
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(title)
    _legend(fig, axes)
    return _png(fig)


def error_figure(t_s, err_deg: Mapping[str, np.ndarray], *, title: str, outages=()) -> bytes:
    """Roll, pitch and yaw error (deg) over time per method, three stacked panels with
    symmetric limits at :func:`robust_limit` (a start-up transient does not squash the
    rest); the number of samples beyond the limits is written in the panel.  ``outages``:
    ``(t0, t1)`` spans shaded in light red."""
    t = np.asarray(t_s, dtype=float).ravel()
    n = len(t)
    fig, axes = _figure((9, 7.2), 3, 1, sharex=True)
    axes = axes[:, 0]
    colours = method_colours(err_deg)
    _shade_outages(axes, outages)
    for k, ax in enumerate(axes):
        cols = {name: _col(e, k, n) for name, e in err_deg.items()}
        for name, y in cols.items():
            _line(ax, t, y, wraps=True, lw=0.9, color=colours[name], label=name)
        ax.axhline(0.0, color="black", lw=0.6, zorder=1)
        lim = robust_limit(cols.values())
        ax.set_ylim(-lim, lim)
        with np.errstate(invalid="ignore"):
            outside = int(sum(np.sum(np.abs(y) > lim) for y in cols.values()))
        if outside:
            ax.text(0.995, 0.97, f"{outside} samples outside ±{lim:.3g}°",
                    transform=ax.transAxes, ha="right", va="top", fontsize=7, color="0.3",
                    bbox={"facecolor": "white", "alpha": 0.7, "lw": 0, "pad": 1.5})
        _finish(ax, None, f"{ANGLES[k]} error [deg]")
        if not any(_has_finite(y) for y in cols.values()):
            _no_data(ax)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(title)
    _legend(fig, axes)
    return _png(fig)


def _norm(a, horizontal: bool):
    a = np.asarray(a, dtype=float)
    if a.ndim == 1:
        return a
    return np.linalg.norm(a[:, :2] if horizontal else a, axis=1)


def nav_error_figure(t_s, pos_err_m: Mapping[str, np.ndarray],
                     vel_err_m_s: Mapping[str, np.ndarray], *, title: str,
                     outages=()) -> bytes:
    """Horizontal position error (m) and velocity error norm (m/s) per method over time, two
    stacked linear panels from 0; ``outages`` shaded.  An (N,) array is drawn as it is, an
    (N, k) array as its norm (of the north and east columns for the position)."""
    t = np.asarray(t_s, dtype=float).ravel()
    n = len(t)
    fig, axes = _figure((9, 5.8), 2, 1, sharex=True)
    axes = axes[:, 0]
    colours = method_colours(list(pos_err_m) + list(vel_err_m_s))
    _shade_outages(axes, outages)
    panels = ((pos_err_m, True, "horizontal position error [m]"),
              (vel_err_m_s, False, "velocity error [m/s]"))
    for ax, (data, horizontal, ylabel) in zip(axes, panels):
        ys = {name: _norm(a, horizontal)[:n] for name, a in data.items()}
        for name, y in ys.items():
            _line(ax, t, y, lw=1.0, color=colours[name], label=name)
        # the maximum, not a percentile: the drift peak at the end of an outage is the point
        top = robust_limit(ys.values(), q=100.0, factor=1.05, floor=1e-3)
        ax.set_ylim(0.0, top)
        _finish(ax, None, ylabel)
        if not any(_has_finite(y) for y in ys.values()):
            _no_data(ax)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(title)
    _legend(fig, axes)
    return _png(fig)


def trajectory_figure(ref_ne_m, est_ne_m: Mapping[str, np.ndarray], *, title: str,
                      outage_masks: Mapping[str, np.ndarray] | None = None) -> bytes:
    """North-east track (east on x, north on y, m, equal aspect): the estimates, then the
    reference (may be ``None``) in black dashed on top.  ``outage_masks``: name (a method or
    ``"reference"``) → boolean (N,) of the samples inside a GPS outage, drawn thick red over
    that track."""
    fig, axes = _figure((8, 7.5))
    ax = axes[0, 0]
    colours = method_colours(est_ne_m)
    tracks = [(name, e, {"color": colours[name], "lw": 1.2, "zorder": 2})
              for name, e in est_ne_m.items()]
    if ref_ne_m is not None:
        tracks.append(("reference", ref_ne_m,
                       {"color": "black", "lw": 1.0, "ls": "--", "zorder": 4}))
    masks = dict(outage_masks or {})
    first_outage = True
    drawn = False
    for name, ne, style in tracks:
        ne = np.asarray(ne, dtype=float).reshape(-1, 2)
        step = _stride(len(ne))
        north, east = ne[::step, 0], ne[::step, 1]
        ax.plot(east, north, label=name, **style)
        drawn = drawn or _has_finite(ne)
        if name in masks:
            m = np.zeros(len(ne), dtype=bool)
            mk = np.asarray(masks[name], dtype=bool).ravel()[:len(ne)]
            m[:len(mk)] = mk
            m = m[::step]
            if m.any():
                ax.plot(np.where(m, east, np.nan), np.where(m, north, np.nan),
                        color=_OUTAGE_COLOUR, lw=3.5, alpha=0.6, solid_capstyle="round",
                        label=_OUTAGE_LABEL if first_outage else "_nolegend_", zorder=3)
                first_outage = False
    ax.set_aspect("equal", adjustable="datalim")
    _finish(ax, "east [m]", "north [m]")
    if not drawn:
        _no_data(ax)
    ax.set_title(title)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize="small", loc="best")
    return _png(fig)


def trial_bars(trials: Sequence[str], values: Mapping[str, Sequence[float]], *, ylabel: str,
               title: str) -> bytes:
    """Grouped bars: one group per trial, one bar per method (NaN leaves a gap), and a
    dashed line per method at its mean over the trials."""
    trials = [str(s) for s in trials]
    width_in = min(10.0, max(8.0, 0.45 * len(trials) * max(1, len(values))))
    fig, axes = _figure((width_in, 4.8))
    ax = axes[0, 0]
    colours = method_colours(values)
    n_m = max(1, len(values))
    w = 0.8 / n_m
    x = np.arange(len(trials), dtype=float)
    for i, (name, v) in enumerate(values.items()):
        y = np.full(len(trials), np.nan)
        vv = np.asarray(list(v), dtype=float)[:len(trials)]
        y[:len(vv)] = vv
        ok = np.isfinite(y)
        mean = _nanmean(y)
        label = f"{name} (mean {mean:.3g})" if math.isfinite(mean) else name
        ax.bar(x[ok] + (i - (n_m - 1) / 2) * w, y[ok], width=w, color=colours[name],
               label=label, zorder=2)
        if math.isfinite(mean):
            ax.axhline(mean, color=colours[name], ls="--", lw=1.0, zorder=3)
    ax.set_xticks(x)
    ax.set_xticklabels(trials, rotation=30 if len(trials) > 4 else 0,
                       ha="right" if len(trials) > 4 else "center", fontsize="small")
    ax.set_xlim(-0.6, max(len(trials), 1) - 0.4)
    _finish(ax, "trial", ylabel)
    ax.grid(True, axis="y", alpha=0.3)
    ax.grid(False, axis="x")
    if not values or not trials:
        _no_data(ax)
    ax.set_title(title)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize="small")
    return _png(fig)


def spread_figure(values: Mapping[str, Mapping[str, Sequence[float]]], *, title: str,
                  ylabel: str) -> bytes:
    """Per panel (outer key, e.g. an angle) a box per method over its seeds, with each seed
    as a jittered point; with exactly two methods of equal length thin grey lines join the
    paired seeds (the same seed under both methods)."""
    panels = list(values) or [""]
    width_in = min(10.0, max(8.0, 3.0 * len(panels)))
    fig, axes = _figure((width_in, 4.6), 1, len(panels))
    axes = axes[0]
    names = list(dict.fromkeys(m for inner in values.values() for m in inner))
    colours = method_colours(names)
    rng = np.random.default_rng(0)  # deterministic jitter: the same figure every run
    for ax, panel in zip(axes, panels):
        inner = values.get(panel, {}) if values else {}
        methods = list(inner)
        arrays = [np.asarray(list(inner[m]), dtype=float).ravel() for m in methods]
        pos = np.arange(1, len(methods) + 1, dtype=float)
        xs = []
        for p, name, y in zip(pos, methods, arrays):
            jx = p + rng.uniform(-0.12, 0.12, size=len(y))
            xs.append(jx)
            ok = np.isfinite(y)
            if ok.any():
                bp = ax.boxplot([y[ok]], positions=[p], widths=0.5, patch_artist=True,
                                showfliers=False, manage_ticks=False)
                for box in bp["boxes"]:
                    box.set(facecolor=colours[name], alpha=0.35, edgecolor=colours[name])
                for part in ("medians", "whiskers", "caps"):
                    for line in bp[part]:
                        line.set(color=colours[name])
            ax.plot(jx, y, "o", ms=4, color=colours[name], alpha=0.85, zorder=3,
                    label=name)
        if len(methods) == 2 and len(arrays[0]) == len(arrays[1]) and len(arrays[0]):
            for i in range(len(arrays[0])):
                ax.plot([xs[0][i], xs[1][i]], [arrays[0][i], arrays[1][i]], color="0.6",
                        lw=0.6, zorder=2)
        ax.set_xticks(pos)
        ax.set_xticklabels(methods, rotation=20 if len(methods) > 3 else 0, fontsize="small")
        ax.set_xlim(0.4, max(len(methods), 1) + 0.6)
        ax.set_title(panel)
        _finish(ax, None, ylabel if ax is axes[0] else None)
        ax.grid(False, axis="x")
        if not any(_has_finite(a) for a in arrays):
            _no_data(ax)
    fig.suptitle(title)
    return _png(fig)


def sweep_figure(rows: Sequence[Mapping], *, title: str, ekf: Mapping | None = None) -> bytes:
    """A Kautz-design sweep: left the mean of the roll, pitch and yaw MAE (deg), right the
    runtime (s), both against the number of terms, one line per horizon; ``ekf`` (keys
    roll, pitch, yaw, runtime_s) as dashed horizontal reference lines."""
    fig, axes = _figure((10, 4.6), 1, 2)
    ax_mae, ax_rt = axes[0]

    def get(r, key):
        try:
            return float(r.get(key, np.nan))
        except (TypeError, ValueError):
            return float("nan")

    def horizon(r):
        h = get(r, "horizon_s")
        return h if math.isfinite(h) else None

    horizons = sorted({horizon(r) for r in rows}, key=lambda h: (h is None, h or 0.0))
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    for i, h in enumerate(horizons):
        sel = [r for r in rows if horizon(r) == h]
        sel.sort(key=lambda r: get(r, "n_terms"))
        nt = np.array([get(r, "n_terms") for r in sel])
        mae = np.array([_nanmean([get(r, a) for a in ANGLES]) for r in sel])
        rt = np.array([get(r, "runtime_s") for r in sel])
        c = cmap(0.85 * i / max(1, len(horizons) - 1))
        label = f"horizon {h:g} s" if h is not None else "horizon ?"
        ax_mae.plot(nt, mae, "o-", color=c, lw=1.3, ms=4, label=label)
        ax_rt.plot(nt, rt, "o-", color=c, lw=1.3, ms=4, label=label)
    if ekf:
        c = METHOD_COLOURS["ekf"]
        m = _nanmean([get(ekf, a) for a in ANGLES])
        if math.isfinite(m):
            ax_mae.axhline(m, color=c, ls="--", lw=1.2, label=f"EKF ({m:.3g}°)")
        rt = get(ekf, "runtime_s")
        if math.isfinite(rt):
            ax_rt.axhline(rt, color=c, ls="--", lw=1.2, label=f"EKF ({rt:.3g} s)")
    _finish(ax_mae, "Kautz terms", "mean MAE of roll, pitch, yaw [deg]")
    _finish(ax_rt, "Kautz terms", "runtime [s]")
    ax_mae.set_title("attitude error")
    ax_rt.set_title("runtime")
    ax_rt.set_ylim(bottom=0.0)
    for ax in (ax_mae, ax_rt):
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize="small")
        if not rows:
            _no_data(ax)
    fig.suptitle(title)
    return _png(fig)


def magcal_figure(heading_deg, err_before_deg, err_after_deg, *, title: str,
                  fit_heading_deg=None, fit_err_deg=None) -> bytes:
    """Heading error (deg) against heading (0-360°) before (grey) and after (blue)
    magnetometer calibration, the optional fitted curve, and the MAE before and after."""
    h = np.mod(np.asarray(heading_deg, dtype=float).ravel(), 360.0)
    before = np.asarray(err_before_deg, dtype=float).ravel()
    after = np.asarray(err_after_deg, dtype=float).ravel()
    fig, axes = _figure((9, 4.8))
    ax = axes[0, 0]
    drawn = False
    for y, colour, label, ms in ((before, "0.6", "before calibration", 3.0),
                                 (after, "tab:blue", "after calibration", 3.0)):
        n = min(len(h), len(y))
        step = _stride(n)
        ax.plot(h[:n:step], y[:n:step], ".", ms=ms, color=colour, alpha=0.6, label=label)
        drawn = drawn or _has_finite(y[:n])
    if fit_heading_deg is not None and fit_err_deg is not None:
        fh = np.mod(np.asarray(fit_heading_deg, dtype=float).ravel(), 360.0)
        fe = np.asarray(fit_err_deg, dtype=float).ravel()
        n = min(len(fh), len(fe))
        order = np.argsort(fh[:n], kind="stable")
        ax.plot(fh[:n][order], fe[:n][order], "-", color="tab:red", lw=1.6, label="fit")
    mae_b, mae_a = _nanmean(np.abs(before)), _nanmean(np.abs(after))
    def fmt(v):
        return f"{v:5.2f}°" if math.isfinite(v) else "  n/a"

    ax.text(0.01, 0.97, f"MAE before: {fmt(mae_b)}\nMAE after:  {fmt(mae_a)}",
            transform=ax.transAxes, ha="left", va="top", fontsize=9, family="monospace",
            bbox={"facecolor": "white", "alpha": 0.85, "edgecolor": "0.7"})
    ax.axhline(0.0, color="black", lw=0.6)
    ax.set_xlim(0.0, 360.0)
    ax.set_xticks(np.arange(0, 361, 45))
    _finish(ax, "heading [deg]", "heading error [deg]")
    if not drawn:
        _no_data(ax)
    ax.set_title(title)
    ax.legend(fontsize="small", loc="upper right")
    return _png(fig)


def _rate_text(r: float) -> str:
    if not math.isfinite(r) or r <= 0:
        return "n/a"
    for div, unit in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if r >= div:
            v = r / div
            return f"{v:.3g} {unit}/s" if v < 100 else f"{v:.0f} {unit}/s"
    return f"{r:.3g} /s"


def speed_figure(rates: Mapping[str, float], *, title: str) -> bytes:
    """Throughput per method (IMU samples/s) as horizontal bars on a log axis, with the value
    written at each bar's end; a missing or non-positive rate shows as "n/a"."""
    names = list(rates)
    fig, axes = _figure((8, 1.2 + 0.42 * max(len(names), 3)))
    ax = axes[0, 0]
    colours = method_colours(names)
    vals = np.array([float(rates[n]) if rates[n] is not None else np.nan for n in names],
                    dtype=float)
    ok = np.isfinite(vals) & (vals > 0)
    y = np.arange(len(names), dtype=float)
    if ok.any():
        ax.barh(y[ok], vals[ok], color=[colours[n] for n, g in zip(names, ok) if g],
                height=0.6, zorder=2)
        lo, hi = vals[ok].min(), vals[ok].max()
        ax.set_xscale("log")
        # bars start at the left edge; room on the right for the labels
        ax.set_xlim(10 ** math.floor(math.log10(lo) - 0.3), hi * 6.0)
        left = ax.get_xlim()[0]
    else:
        left = 1.0
        ax.set_xscale("log")
        ax.set_xlim(1.0, 1e6)
        if not names:
            _no_data(ax)
    for yi, v, good in zip(y, vals, ok):
        ax.text(v * 1.1 if good else left * 1.1, yi, _rate_text(v), va="center",
                ha="left", fontsize=9)
    ax.set_yticks(y)
    ax.set_yticklabels(names)
    ax.set_ylim(len(names) - 0.5 if names else 0.5, -0.5)  # first method on top
    _finish(ax, "IMU samples per second (log scale)", None)
    ax.grid(True, axis="x", which="both", alpha=0.3)
    ax.grid(False, axis="y")
    ax.set_title(title)
    return _png(fig)


def png_data_uri(png: bytes) -> str:
    """``data:image/png;base64,...`` for an ``<img src=...>`` in a self-contained page."""
    return "data:image/png;base64," + base64.b64encode(bytes(png)).decode("ascii")
