"""The ``mponav`` command line: parse → read → run → evaluate → report; no algorithm here.

Subcommands (``mponav <command> --help`` for each)::

    mponav demo [--out DIR] [--seed N]
    mponav simulate {car,flight,multirotor,rover} --out DIR [--seed N] [--duration S]
                    [--gps-outage T0:T1 ...]
    mponav run LOG --method ekf --out FILE.csv [--format F] [--mag-cal CAL.json|online-harmonic]
               [--out-format csv|tum|kml|gpx] [--extra bias,std] [--columns MAP.toml]
    mponav compare LOG --methods ekf,mpo [--json FILE] [--plot DIR] [--skip S] [--format F]
    mponav convert IN OUT [--format F]
    mponav sweep LOG [--horizons 2,4] [--terms 5,10] [--json FILE]
    mponav calibrate LOG --method {harmonic,ellipsoid,hard-iron} --out CAL.json
    mponav bench {broad,flight,car} [--data DIR] [--methods M1,M2] [--json FILE]
    mponav params [--method M] [--profile P] [--json]
    mponav report [--out DIR] [--seeds N] [--data DIR] [--scheduler local|none|ADDRESS] [--quick]

Parameters (run, compare, sweep, bench): ``--profile NAME`` (default ``auto``: the
documented defaults), ``--param KEY=VALUE`` (repeatable), ``--params FILE.toml``; run and
compare also take ``--declination DEG``, ``--location LAT,LON[,ALT]``, ``--date YYYY-MM-DD``
(:mod:`mponav.profiles`).

Output: results (tables) go to stdout; notes, progress bars and "wrote ..." lines go to
stderr, and ``-q`` silences them.  Errors: every :class:`~mponav.errors.MponavError` and
OSError becomes one line ``mponav: error: <message>`` and exit status 2 (argparse usage
errors too); an error about the log that names no file (an estimator's "needs a GPS stream")
is prefixed with the log's path; Ctrl-C exits 130; an unexpected exception prints one line
and exit status 1 (``--debug`` shows the traceback instead).  A Python warning (numpy, a
library) is never printed raw: a reader's becomes a note of the log, an estimator's a note
of its run, any other one note line per kind at the end.

Adding a subcommand: write ``_add_<name>(parser)`` (its arguments) and
``_cmd_<name>(args, ui) -> int`` (the work), and add one :class:`Command` to ``COMMANDS``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import types
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from mponav._version import __version__
from mponav.errors import ConfigError, MissingStreamError, MponavError
from mponav.evaluation.notes import warning_notes as _warning_notes

__all__ = ["COMMANDS", "Command", "Ui", "build_parser", "main"]

PROG = "mponav"

#: Seeds and lengths of the demo's two simulated runs (fixed so the demo is reproducible).
# the full-length scenarios with the fixed seeds the acceptance figures are quoted on
DEMO_SCENARIOS = {"car": {"seed": 0, "duration_s": 300.0}, "flight": {"seed": 0, "duration_s": 300.0}}
#: The demo's methods (those importable here): the paper's two AHRS, the MPO's fixed
#: design, and the INS/GPS filters (the peers need real data: see ``mponav bench``).
DEMO_METHODS = ("ekf", "mpo", "mpo-paper", "ins-ekf", "ins-mpo")


# ---- console -----------------------------------------------------------------------------

class Ui:
    """Where the command's messages go: results to stdout, the rest to stderr."""

    def __init__(self, *, quiet: bool = False, stdout=None, stderr=None):
        self.quiet = quiet
        self.out = stdout or sys.stdout
        self.err = stderr or sys.stderr

    def result(self, text: str = "") -> None:
        print(text, file=self.out, flush=True)

    def info(self, text: str) -> None:
        if not self.quiet:
            print(text, file=self.err, flush=True)

    def note(self, text: str) -> None:
        self.info(f"note: {text}")

    def progress(self, desc: str, total: int):
        """A callable(done_fraction) that drives a tqdm bar on stderr, or None (quiet or
        stderr not a terminal); close it with ``.close()`` when given."""
        if self.quiet or not getattr(self.err, "isatty", lambda: False)():
            return None
        from tqdm import tqdm

        bar = tqdm(total=total, desc=desc, unit="sample", unit_scale=True, file=self.err,
                   leave=False, dynamic_ncols=True)

        def update(fraction: float) -> None:
            n = round(min(max(float(fraction), 0.0), 1.0) * total)
            if n > bar.n:
                bar.update(n - bar.n)

        update.close = bar.close  # type: ignore[attr-defined]
        return update


# ---- shared steps ------------------------------------------------------------------------

def _method_names() -> list[str]:
    """Every method name (the optional peers too: an absent one says how to install it)."""
    from mponav.estimators import METHODS

    return list(METHODS)


def _methods_list(text: str) -> list[str]:
    names = [m.strip() for m in text.split(",") if m.strip()]
    if not names:  # an argparse type error: its message is shown as it is
        raise argparse.ArgumentTypeError(
            "give at least one method name, e.g. --methods ekf,mpo")
    return list(dict.fromkeys(names))  # keep order, drop repeats


def _make_estimators(names: Sequence[str], params: dict[str, dict] | None = None) -> dict:
    """Estimator instances by name, with ``params`` ``{name: keyword arguments}`` (a
    profile and the user's overrides, :func:`_select_params`); an unknown or unavailable
    name is a ConfigError that lists the available ones (raised before any log is read)."""
    from mponav.estimators import METHODS, available_methods, make_estimator

    for name in names:
        if name not in METHODS:
            avail = available_methods()
            listed = (", ".join(avail) if avail
                      else f"none can be imported here (known: {', '.join(METHODS)})")
            raise ConfigError(f"unknown method {name!r}; available: {listed}")
    return {name: make_estimator(name, **(params or {}).get(name, {})) for name in names}


#: The log the running command reads (set by :func:`_read_log`): an error about it that names
#: no file is prefixed with it (an estimator's "needs a GPS stream" does not know the path).
_current_log: list[str] = []


def _read_log(path: str, fmt: str | None, opts=(), *, reference: bool = True):
    p = Path(path)
    if not p.exists():
        raise MponavError(f"{path}: no such file or folder")
    from mponav.io import read_log

    opts = list(opts)
    maps = [v for k, v in opts if k == "columns"]
    if len(maps) > 1:
        raise ConfigError("give the column map once (--columns FILE or --opt columns=...)")
    if maps and fmt is None:  # a column map is for the generic CSV reader
        fmt = "generic-csv"
    _current_log[:] = [str(path)]
    # A reader's stray Python warning (numpy, h5py, ...) becomes one note of the log.
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        kw = dict(opts)
        kw.setdefault("reference", reference)  # (a user's --opt reference=...: refused there)
        log = read_log(p, format=fmt, **kw)
    _reader_warnings(log, caught)
    return log


def _reader_warnings(log, caught) -> None:
    """The warnings caught while reading, as notes of the log (``"reading: RuntimeWarning: ..."``)."""
    from mponav.io._util import add_note

    for n in _warning_notes(caught):
        add_note(log.meta, f"reading: {n}")


def _load_mag_cal(path: str | None, log, ui: Ui):
    """The ``--mag-cal`` file (:func:`mponav.calibration.load_calibration`), checked against
    the log's magnetometer unit; None without the option."""
    if path is None:
        return None
    if path == "online-harmonic":  # fitted online from GPS course by the estimator's run
        return path
    from mponav.calibration import load_calibration

    if log.mag is None:
        ui.note(f"--mag-cal {path} has no effect: the log has no magnetometer")
    return load_calibration(path, mag_unit=log.mag.unit if log.mag is not None else "uT")


def _describe_log(log, path) -> str:
    rate = log.imu_rate_hz
    rate_txt = f" at {rate:.1f} Hz" if math.isfinite(rate) else ""
    return (f"log {path}: {len(log.imu)} IMU samples{rate_txt}, {log.duration:.1f} s; "
            f"streams: {', '.join(log.streams())}")


def _print_log_notes(log, ui: Ui) -> list[str]:
    """Before running: what the missing streams cost, how many samples the reader skipped,
    and the reader's notes and warnings (:func:`mponav.log.log_notes`), each once."""
    from mponav.evaluation.report import skipped_notes, stream_notes
    from mponav.log import log_notes

    notes = stream_notes(log) + skipped_notes(log)
    notes += _new_notes(log_notes(log), notes)
    for n in notes:
        ui.note(n)
    return notes


def _print_reader_notes(log, ui: Ui) -> list[str]:
    """What the reader dropped, repaired or noticed (skipped samples, then the log's notes and
    warnings, :func:`mponav.log.log_notes`), each once, for a command that runs no
    estimator (convert, calibrate): without the stream costs of :func:`_print_log_notes`."""
    from mponav.evaluation.report import skipped_notes
    from mponav.log import log_notes

    notes = skipped_notes(log)
    notes += _new_notes(log_notes(log), notes)
    for n in notes:
        ui.note(n)
    return notes


def _mark_compiled(name: str) -> None:
    """After a compiled run of a method, record that its kernels are in the cache (the next
    short log of it then runs compiled, see :mod:`mponav.cli.compile`)."""
    from mponav.cli.compile import COMPILED_METHODS

    numba = sys.modules.get("numba")
    if name in COMPILED_METHODS and numba is not None and not numba.config.DISABLE_JIT:
        from mponav import _jit_cache

        _jit_cache.mark_ready(name)


def _run_one(name: str, estimator, log, ui: Ui, mag_cal, printed: list[str],
             own_notes: list[str] | None = None, *, label: str = ""):
    """Run one estimator with a progress bar; print its own notes not already said.  With
    ``own_notes``: every note of this run goes there too (its estimator notes and the
    warnings caught while it ran, each once, also those already said for the log or
    another method).  A run without a single finite attitude (an INS that never aligned)
    is an error naming ``label`` (the log) and why, not a file or table of NaN."""
    bar = ui.progress(name, len(log.imu))
    t0 = time.perf_counter()
    try:
        # Warnings become one note line per kind (not a multi-line Python warning each).
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            est = estimator.run(log, progress=bar or False, mag_cal=mag_cal)
    finally:
        if bar is not None:
            bar.close()
    if math.isnan(est.runtime_s):  # the estimator did not time itself
        est.runtime_s = time.perf_counter() - t0
    _mark_compiled(name)
    mine = [str(n) for n in (est.info or {}).get("notes", [])]
    caught_notes = _warning_notes(caught)
    own = _new_notes(mine, printed) + caught_notes
    for n in own:
        ui.note(f"{name}: {n}")
    printed.extend(own)
    if own_notes is not None:
        own_notes.extend(n for n in dict.fromkeys(mine + caught_notes) if n not in own_notes)
    import numpy as np

    if not np.isfinite(est.q_wxyz).any():
        why = next((n for n in mine if "never aligned" in n), "every estimate is NaN")
        raise MissingStreamError(f"{label}: {name} gave no estimate ({why})")
    return est


#: Warnings a user never needs to see (Python hides them by default too).
def _topic(note: str) -> str:
    """What a note is about: a missing stream ("no gps", "no magnetometer"), skipped samples
    ("non-finite"), else the note itself."""
    text = note.lower()
    if "non-finite" in text:
        return "non-finite"
    head = text.split(":", 1)[0]
    if head.startswith("no mag"):  # "no magnetometer", "no mag.csv"
        return "no magnetometer"
    for t in ("no gps", "gps without velocity"):
        if head.startswith(t):
            return t
    return text


def _new_notes(own: list[str], printed: list[str]) -> list[str]:
    """The estimator's notes on topics not printed yet (the log's missing streams and skipped
    samples are said once, before running; two methods' identical notes once)."""
    seen = {_topic(n) for n in printed}
    out = []
    for n in own:
        if _topic(n) not in seen:
            seen.add(_topic(n))
            out.append(n)
    return out


#: ``--extra`` values: the optional columns of the output CSV.
CSV_EXTRAS = ("bias", "std")
#: Names of the standard deviation columns by the size of ``extra["P_diag"]`` (the error
#: states of :mod:`mponav.models.ahrs` and :mod:`mponav.models.ins`), with their scale.
_STD_COLUMNS = {
    6: [("att_n_std_deg", "deg"), ("att_e_std_deg", "deg"), ("att_d_std_deg", "deg"),
        ("bg_x_std_dps", "deg"), ("bg_y_std_dps", "deg"), ("bg_z_std_dps", "deg")],
    15: [("pn_std_m", 1), ("pe_std_m", 1), ("pd_std_m", 1),
         ("vn_std_mps", 1), ("ve_std_mps", 1), ("vd_std_mps", 1),
         ("att_n_std_deg", "deg"), ("att_e_std_deg", "deg"), ("att_d_std_deg", "deg"),
         ("bg_x_std_dps", "deg"), ("bg_y_std_dps", "deg"), ("bg_z_std_dps", "deg"),
         ("ba_x_std_mps2", 1), ("ba_y_std_mps2", 1), ("ba_z_std_mps2", 1)],
}


def _extras_list(text: str) -> list[str]:
    names = [x.strip() for x in text.split(",") if x.strip()]
    bad = [x for x in names if x not in CSV_EXTRAS]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"expected a comma-separated subset of {','.join(CSV_EXTRAS)}, "
                                         f"got {text!r}")
    return list(dict.fromkeys(names))


def _setting(params, name: str, default):
    """``params.name``, or that of its ``ahrs``/``ins`` part (an MPO's parameters)."""
    for obj in (params, getattr(params, "ahrs", None), getattr(params, "ins", None)):
        if obj is not None and hasattr(obj, name):
            return getattr(obj, name)
    return default


def _heading_north(est, estimator=None, log=None) -> tuple[float, str]:
    """``(flag, words)``: 1 when the yaw is from true north (a declination was applied to the
    magnetometer heading, or the heading came from GPS course alone), 0 when from magnetic
    north (the estimate's notes say "heading is magnetic": no declination known), -1 when
    there is no absolute heading (no magnetometer and no GPS course: the gyro only; a number,
    not NaN, so that a row with an estimate stays all finite)."""
    params = getattr(estimator, "params_used", None) or getattr(estimator, "params", None)
    notes = " ".join(str(n) for n in (est.info or {}).get("notes", []))
    use_mag = bool(getattr(estimator, "use_mag", _setting(params, "use_mag", True)))
    if log is None or (log.mag is not None and len(log.mag) and use_mag):
        if "heading is magnetic" in notes:
            return 0.0, "magnetic north (no declination known)"
        return 1.0, "true north (declination applied)"
    gps = log.gps
    if gps is not None and len(gps) and gps.has_velocity and _setting(params, "use_course", True):
        return 1.0, "true north (GPS course)"
    return -1.0, "no absolute reference: it is relative to the start (no magnetometer, no GPS course)"


def _estimate_rows(est, *, log=None, estimator=None, extras=(), north=None):
    """``(names, data, formats, notes)`` of the output CSV of ``mponav run`` (see
    :func:`_write_estimate_csv`); ``north``: the ``(flag, words)`` of
    :func:`_heading_north`, when already known (a log run slice by slice)."""
    import numpy as np

    from mponav.rotation import q_canonical

    notes: list[str] = []
    t = np.asarray(est.t, dtype=float)
    cols = [("t_s", t, "%.6f")]
    e = np.degrees(est.euler())
    q = q_canonical(est.q_wxyz)
    cols += [(n, e[:, i], "%.6f") for i, n in enumerate(("roll_deg", "pitch_deg", "yaw_deg"))]
    cols += [(n, q[:, i], "%.9f") for i, n in enumerate(("qw", "qx", "qy", "qz"))]
    x = est.extra or {}
    if all(k in x for k in ("lat", "lon", "alt", "v_n")):  # an INS: position and velocity too
        v = np.asarray(x["v_n"], dtype=float)
        cols += [("lat_deg", np.degrees(x["lat"]), "%.9f"), ("lon_deg", np.degrees(x["lon"]), "%.9f"),
                 ("alt_m", np.asarray(x["alt"], dtype=float), "%.3f")]
        cols += [(n, v[:, i], "%.4f") for i, n in enumerate(("vn_mps", "ve_mps", "vd_mps"))]
    flag, words = north if north is not None else _heading_north(est, estimator, log)
    cols.append(("heading_true", np.full(len(t), flag), "%.0f"))
    notes.append(f"heading_true = {flag:.0f}: the yaw is {'' if flag < 0 else 'from '}{words}")
    if "bias" in extras:
        if "gyro_bias_b" in x:
            b = np.degrees(np.asarray(x["gyro_bias_b"], dtype=float))
            cols += [(f"bg_{a}_dps", b[:, i], "%.6f") for i, a in enumerate("xyz")]
        if "acc_bias_b" in x:
            b = np.asarray(x["acc_bias_b"], dtype=float)
            cols += [(f"ba_{a}_mps2", b[:, i], "%.6f") for i, a in enumerate("xyz")]
        if "gyro_bias_b" not in x and "acc_bias_b" not in x:
            notes.append(f"--extra bias: {est.method} has no bias estimate (no bias columns)")
    if "std" in extras:
        P = x.get("P_diag")
        names = _STD_COLUMNS.get(np.shape(P)[1] if P is not None and np.ndim(P) == 2 else -1)
        if names is None:
            notes.append(f"--extra std: {est.method} has no covariance (no std columns)")
        else:
            with np.errstate(invalid="ignore"):
                sd = np.sqrt(np.clip(np.asarray(P, dtype=float), 0.0, None))
            cols += [(n, np.degrees(sd[:, i]) if u == "deg" else sd[:, i], "%.6g")
                     for i, (n, u) in enumerate(names)]
    data = np.column_stack([c for _, c, _ in cols])
    dropped = np.asarray((log.meta.get("imu_dropped_t") if log is not None else None) or [], dtype=float)
    if len(dropped):  # one row per input IMU row: NaN where the reader dropped the input
        gap = np.full((len(dropped), data.shape[1]), np.nan)
        gap[:, 0] = dropped
        gap[:, [n for n, _, _ in cols].index("heading_true")] = flag
        order = np.argsort(np.r_[t, dropped], kind="stable")
        data = np.vstack([data, gap])[order]
        notes.append(f"{len(dropped)} {'rows are' if len(dropped) != 1 else 'row is'} NaN: the "
                     "reader dropped their IMU input (non-finite, "
                     "duplicated or implausible values); one row per input IMU row")
    return [n for n, _, _ in cols], data, [f for _, _, f in cols], notes


def _write_estimate_csv(est, path, *, log=None, estimator=None, extras=()) -> tuple[Path, list[str], int]:
    """The output CSV of ``mponav run``; returns ``(path, notes, data rows written)``.

    Columns, units in the names: ``t_s,roll_deg,pitch_deg,yaw_deg,qw,qx,qy,qz`` (z-y-x Euler
    angles and the quaternion body→NED, ``qw >= 0``), for an INS then
    ``lat_deg,lon_deg,alt_m,vn_mps,ve_mps,vd_mps`` (the old columns, in the old order), then
    ``heading_true`` (1: the yaw is from true north, 0: from magnetic north, -1: no absolute
    heading; :func:`_heading_north`), then with ``extras`` ``bias``: ``bg_x_dps..`` (gyro
    bias, deg/s) and for an INS ``ba_x_mps2..`` (accelerometer bias), ``std``: the square
    roots of ``extra["P_diag"]`` (:data:`_STD_COLUMNS`: ``att_n/e/d_std_deg`` is the attitude
    error about north/east/down, the yaw's is about ``att_d``).  One row per input IMU row:
    the rows the reader dropped (``log.meta["imu_dropped_t"]``) are NaN rows at their times.
    """
    names, data, fmts, notes = _estimate_rows(est, log=log, estimator=estimator, extras=extras)
    path = Path(path)
    if path.parent != Path(""):
        path.parent.mkdir(parents=True, exist_ok=True)
    from mponav.io.fastcsv import write_fixed

    with open(path, "w", encoding="utf-8") as fh:  # as np.savetxt(path, ..., header=...) writes
        fh.write(",".join(names) + "\n")
        write_fixed(fh, data, fmts)
    return path, notes, len(data)


def _compare(log, log_label: str, estimators: dict, ui: Ui, *, mag_cal=None, skip_s=0.0,
             json_path=None, plot_dir=None, title=None, broad_errors=False, parameters=None):
    """Run every estimator on ``log``, print the table, write JSON/plots; returns the report.

    The report's ``notes`` are every note said (the log's, then the methods'), each once;
    ``methods[name]["notes"]`` the notes of that method's run; ``provenance``
    (:func:`mponav.evaluation.provenance.provenance`) the versions, command line, date,
    every parameter of each method and the SHA-256 of the log's file(s) (``log_label``)."""
    from mponav.evaluation.metrics import attitude_metrics
    from mponav.evaluation.report import (
        comparison_table,
        quaternion_table,
        report_dict,
        write_json,
    )

    if log.reference is None:
        raise MissingStreamError(
            f"{log_label}: the log has no reference attitude, so there is nothing to compare "
            "with (use 'mponav run' to only estimate)"
        )
    notes = _print_log_notes(log, ui)
    results, estimates = {}, []
    method_notes: dict[str, list[str]] = {name: [] for name in estimators}
    for name, estimator in estimators.items():
        est = _run_one(name, estimator, log, ui, mag_cal, notes, method_notes[name],
                       label=log_label)
        estimates.append(est)
        results[name] = attitude_metrics(est, log.reference, skip_s=skip_s)
    ui.result(comparison_table(results, title=title or f"{log_label} ({len(log.imu)} IMU samples)"))
    if broad_errors:
        ui.result(quaternion_table(results))
    from mponav.evaluation.nav_metrics import has_position, nav_metrics, nav_table

    nav_results = {}
    if log.reference.has_position:
        nav_results = {e.method: nav_metrics(e, log.reference, skip_s=skip_s)
                       for e in estimates if has_position(e)}
    if nav_results:
        ui.result(nav_table(nav_results))
    extra = {"skip_s": skip_s}
    if parameters is not None:  # the profile and overrides the methods ran with
        extra["parameters"] = parameters
    if "reference_kind" in log.meta:  # e.g. an autopilot's own estimate, not ground truth
        extra["reference_kind"] = log.meta["reference_kind"]
    report = report_dict(results, log=log_label, samples=len(log.imu), notes=notes, **extra)
    for name, own in method_notes.items():
        report["methods"][name]["notes"] = list(own)
    if nav_results:
        report["navigation"] = nav_results
    from mponav.evaluation.bench import parameters_block
    from mponav.evaluation.provenance import provenance

    report["provenance"] = provenance(
        parameters=parameters_block(estimators, parameters),
        data_files=[log_label] if Path(log_label).exists() else [])
    written = []
    if json_path is not None:
        written.append(write_json(report, json_path))
    if plot_dir is not None:
        from mponav.plots import plot_comparison

        written += plot_comparison(log.reference, estimates, plot_dir, title=title or log.name,
                                   skip_s=skip_s)
        if nav_results:
            from mponav.plots import plot_trajectory

            written.append(plot_trajectory(log, [e for e in estimates if has_position(e)],
                                           Path(plot_dir) / "trajectory.png", title=title or log.name))
    for p in written:
        ui.info(f"wrote {p}")
    return report, written


# ---- subcommands -------------------------------------------------------------------------

def _outage(text: str) -> tuple[float, float]:
    try:
        t0, t1 = (float(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected T0:T1 in seconds, got {text!r}") from None
    if not (0 <= t0 < t1):
        raise argparse.ArgumentTypeError(f"need 0 <= T0 < T1, got {text!r}")
    return (t0, t1)


def _nonneg_float(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (x >= 0 and x != float("inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return x


def _nonneg_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {text!r}")
    return v


def _pos_float(text: str) -> float:
    x = _nonneg_float(text)
    if x == 0:
        raise argparse.ArgumentTypeError("must be > 0")
    return x


def _reader_option(text: str) -> tuple[str, object]:
    key, sep, value = text.partition("=")
    if not sep or not key.strip().isidentifier():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        parsed = json.loads(value)  # numbers, true/false, lists, objects
    except json.JSONDecodeError:
        parsed = value  # a plain string
    return key.strip(), parsed


class _ColumnMapAction(argparse.Action):
    """``--columns FILE`` is ``--opt columns=FILE``: the generic CSV reader's column map."""

    def __call__(self, parser, namespace, values, option_string=None):
        opts = list(getattr(namespace, "opt", None) or [])
        opts.append(("columns", values))
        namespace.opt = opts


def _add_format(p):
    from mponav.io import FORMATS

    p.add_argument("--format", "-f", dest="format", default=None, metavar="F",
                   help="input format, one of " + ", ".join(FORMATS)
                   + " (default: detected from the file or folder)")
    p.add_argument("--opt", type=_reader_option, action="append", default=[],
                   metavar="KEY=VALUE",
                   help="reader option, repeatable (e.g. --opt dot=1, --opt gps_rate_hz=1); "
                        "VALUE is read as JSON when it parses, else as text")
    p.add_argument("--columns", action=_ColumnMapAction, dest="columns_map", default=None,
                   metavar="FILE.toml",
                   help="column map of your own CSV (TOML or JSON: which columns hold the IMU, "
                        "magnetometer, GPS and reference, their units and axes; "
                        "docs/csv_columns.md); implies --format generic-csv")


def _add_mag_cal(p):
    p.add_argument("--mag-cal", metavar="CAL.json", default=None,
                   help="magnetometer calibration file to apply (mponav calibrate), or "
                        "'online-harmonic' to fit one online from GPS course")


def _add_params(p):
    """``--profile``, ``--param`` and ``--params``: the parameters of every method
    (:mod:`mponav.profiles`; ``mponav params`` lists them)."""
    p.add_argument("--profile", default=None, metavar="NAME",
                   help="parameter profile: auto (default: the documented defaults, one set "
                        "for all vehicles), default, broad, multirotor, car "
                        "(see 'mponav params')")
    p.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                   help="set one parameter, repeatable (e.g. --param acc_lowpass_s=2); a "
                        "KEY_rad parameter also as KEY_deg in degrees (mag_heading_sigma_deg=10); "
                        "applied to every selected method that has it")
    p.add_argument("--params", dest="params_file", default=None, metavar="FILE.toml",
                   help="parameters from a TOML file: top-level keys for every method, a "
                        "[method] table for one, optional profile = \"NAME\"; --param wins")


def _declination_deg(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of degrees: {text!r}") from None
    if not (-180.0 <= x <= 180.0):
        raise argparse.ArgumentTypeError(f"must be within [-180, 180] degrees, got {text!r}")
    return x


def _location(text: str) -> dict:
    parts = [x.strip() for x in text.split(",")]
    try:
        vals = [float(x) for x in parts]
    except ValueError:
        vals = []
    if len(vals) not in (2, 3) or not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"expected LAT,LON[,ALT] in degrees (and metres), "
                                         f"got {text!r}")
    lat, lon = vals[0], vals[1]
    if not -90.0 <= lat <= 90.0:
        raise argparse.ArgumentTypeError(f"latitude {lat:g} is outside [-90, 90] degrees")
    if not -180.0 <= lon < 360.0:
        raise argparse.ArgumentTypeError(f"longitude {lon:g} is outside [-180, 360) degrees")
    return {"lat_deg": lat, "lon_deg": lon, "alt_m": vals[2] if len(vals) == 3 else 0.0}


def _iso_date(text: str) -> str:
    import datetime

    try:
        return datetime.date.fromisoformat(text.strip()).isoformat()
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a date YYYY-MM-DD, got {text!r}") from None


def _add_where(p):
    """Where and when the log was recorded (for the magnetic declination)."""
    p.add_argument("--declination", type=_declination_deg, default=None, metavar="DEG",
                   help="magnetic declination in degrees (east positive): sets declination_rad "
                        "of every method that has it, and the log's own for the peers")
    p.add_argument("--location", type=_location, default=None, metavar="LAT,LON[,ALT]",
                   help="where the log was recorded (degrees, metres) when it does not say: "
                        "with its date, the geomagnetic model gives the declination")
    p.add_argument("--date", type=_iso_date, default=None, metavar="YYYY-MM-DD",
                   help="the day the log was recorded, when it does not say")


def _select_params(args, names: Sequence[str], ui: Ui | None = None, log=None):
    """The profile and parameters of ``names`` (:func:`mponav.profiles.select_params`);
    with ``ui`` the one note saying which profile and overrides were used (and where a key
    applied to only some methods).  Method names are checked first."""
    from mponav.profiles import select_params

    _make_estimators(names)  # an unknown method: that error, before the parameters'
    optional = []
    if getattr(args, "declination", None) is not None:
        optional.append(("declination_rad", math.radians(args.declination), "--declination"))
    sel = select_params(names, args.profile, args.param, args.params_file, log=log,
                        optional=optional)
    if ui is not None:
        ui.note(sel.summary())
        for n in sel.notes:
            ui.note(n)
    return sel


def _apply_where(args, log) -> None:
    """``--location``, ``--date`` and ``--declination`` onto the log's metadata."""
    if getattr(args, "location", None) is not None:
        log.meta["location"] = dict(args.location)
    if getattr(args, "date", None) is not None:
        log.meta["date"] = args.date
    if getattr(args, "declination", None) is not None:  # the peers read it from the log
        log.meta["declination_rad"] = math.radians(args.declination)


def _add_simulate(p):
    p.add_argument("scenario", choices=["car", "flight", "multirotor", "rover"],
                   help="which trajectory to simulate")
    p.add_argument("--out", "-o", required=True, metavar="DIR", help="output folder (native log)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--duration", type=_pos_float, default=None, metavar="S",
                   help="length in seconds (default: the scenario's)")
    p.add_argument("--gps-outage", type=_outage, action="append", default=[], metavar="T0:T1",
                   help="no GPS between T0 and T1 seconds (repeatable)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the log files already in DIR")


def _cmd_simulate(args, ui: Ui) -> int:
    from mponav.io import write_native
    from mponav.sim import simulate

    log = simulate(args.scenario, seed=args.seed, duration_s=args.duration,
                   gps_outages=tuple(args.gps_outage))
    out = write_native(log, args.out, overwrite=args.overwrite)
    ui.info(_describe_log(log, f"{args.scenario} (seed {args.seed})"))
    ui.info(f"wrote {out or args.out}")
    return 0


#: ``run --out-format`` values; a file name ending in one of them chooses it too.
OUT_FORMATS = ("csv", "tum", "kml", "gpx")


def _add_run(p):
    p.add_argument("log", metavar="LOG", help="log file or folder")
    p.add_argument("--method", "-m", required=True,
                   help="estimator name, one of " + ", ".join(_method_names()))
    p.add_argument("--out", "-o", required=True, metavar="FILE",
                   help="output file: CSV t_s,roll_deg,pitch_deg,yaw_deg,qw,qx,qy,qz (body→NED; an "
                        "INS adds lat_deg,lon_deg,alt_m,vn_mps,ve_mps,vd_mps), then heading_true "
                        "(1 true north, 0 magnetic), one row per input IMU row")
    p.add_argument("--out-format", choices=OUT_FORMATS, default=None,
                   help="csv (default), tum (timestamp tx ty tz qx qy qz qw for evo: position "
                        "in local NED metres; 0 for an AHRS, which has none), kml or gpx (the "
                        "INS track); default: from the --out file's extension, else csv")
    p.add_argument("--extra", type=_extras_list, default=[], metavar="bias,std",
                   help="optional CSV columns: bias (gyro, and for an INS accelerometer, bias) "
                        "and std (standard deviations from the filter covariance)")
    p.add_argument("--chunk-rows", type=_nonneg_int, default=CHUNK_ROWS, metavar="N",
                   help=f"a native log of more IMU rows than N is read, estimated and written N "
                        f"rows at a time, in memory that does not grow with the log (default "
                        f"{CHUNK_ROWS}; 0: always whole); the settings are those of the first "
                        "slice")
    _add_format(p)
    _add_mag_cal(p)
    _add_params(p)
    _add_where(p)


#: ``mponav run``: a native log of more IMU rows than this is read, estimated and written
#: this many rows at a time (``--chunk-rows``): about 28 MB of float64 IMU data per slice, 1.4 h at
#: 100 Hz; a slice's peak memory, not the log's length, sets the run's
CHUNK_ROWS = 500_000
#: the fewest bytes an imu.csv row can take ("t,g,g,g,a,a,a\n"): a file smaller than this
#: many bytes per row of ``--chunk-rows`` is not counted through
_MIN_ROW_BYTES = 14


def _csv_rows(path: Path, limit: int) -> int:
    """The lines of ``path`` when it may have more than ``limit`` rows, else 0."""
    size = path.stat().st_size
    if size <= limit * _MIN_ROW_BYTES:
        return 0
    n = 0
    with open(path, "rb") as fh:
        while block := fh.read(1 << 22):
            n += block.count(b"\n")
    return n


def _chunked_rows(args, fmt: str) -> int:
    """The IMU rows (about: the lines of imu.csv) when ``mponav run`` reads this log slice by
    slice, else 0: a native log of more rows than ``--chunk-rows``, written as CSV, by a
    method that runs slice by slice."""
    from mponav.estimators.chunked import CHUNKED_METHODS
    from mponav.io.native import looks_native

    if (args.chunk_rows <= 0 or fmt != "csv" or args.opt or args.format not in (None, "native")
            or args.method not in CHUNKED_METHODS or not looks_native(args.log)):
        return 0
    p = Path(args.log)
    rows = _csv_rows(p if p.is_file() else p / "imu.csv", args.chunk_rows)
    return rows if rows > args.chunk_rows else 0


def _return_freed_memory() -> None:
    """Have glibc give every large block back to the system when it is freed.  By default
    it raises its mmap threshold to the largest block freed so far, after which a slice's
    arrays come from the heap, whose fragments keep the resident memory growing with the
    number of slices (24 h car log: 935 MiB against 610 MiB with a fixed 1 MiB threshold).
    Elsewhere than glibc this does nothing."""
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.mallopt(-3, 1 << 20)  # M_MMAP_THRESHOLD (malloc.h): fixed, 1 MiB
    except (OSError, AttributeError):
        pass


def _run_chunked(args, ui: Ui, total_rows: int) -> int:
    """``mponav run`` on a long native log, slice by slice (:mod:`mponav.estimators.chunked`):
    the output written as each slice is estimated."""
    import itertools

    import numpy as np

    from mponav.estimators.chunked import ChunkedRun
    from mponav.io.fastcsv import write_fixed
    from mponav.io.native import NativeSlices

    _current_log[:] = [str(args.log)]
    if args.mag_cal == "online-harmonic":
        raise ConfigError("--mag-cal online-harmonic fits over the whole log: give --chunk-rows 0 "
                          "to read it whole (memory grows with the log)")
    _return_freed_memory()
    slices = NativeSlices(args.log, args.chunk_rows)
    _apply_where(args, slices)
    it = iter(slices)
    first = next(it)
    mag_cal = _load_mag_cal(args.mag_cal, first, ui)
    ui.info(f"log {args.log}: about {total_rows - 1} IMU rows, read, estimated and written "
            f"{args.chunk_rows} rows at a time (--chunk-rows); settings from the first slice "
            f"(t={first.imu.t[0]:.3f}..{first.imu.t[-1]:.3f} s)")
    sel = _select_params(args, [args.method], ui, first)
    estimator = _make_estimators([args.method], sel.params)[args.method]
    printed = _print_log_notes(first, ui)
    bar = ui.progress(args.method, total_rows - 1)
    run = ChunkedRun(estimator, itertools.chain([first], it), mag_cal=mag_cal, progress=bar,
                     total_rows=total_rows - 1,
                     tail_gps=lambda: (slices.leftover.get("gps") or (None,))[0])
    path = Path(args.out)
    if path.parent != Path(""):
        path.parent.mkdir(parents=True, exist_ok=True)
    rows, finite, out_notes, north = 0, False, [], None
    try:
        with warnings.catch_warnings(record=True) as caught, open(path, "w", encoding="utf-8") as fh:
            warnings.simplefilter("always")
            for est, log in run:
                if north is None:  # settled by the first slice: one flag for the whole file
                    est.info["notes"] = list(run.notes)
                    north = _heading_north(est, estimator, log)
                names, data, fmts, notes = _estimate_rows(est, log=log, estimator=estimator,
                                                          extras=args.extra, north=north)
                if rows == 0:
                    fh.write(",".join(names) + "\n")
                write_fixed(fh, data, fmts)
                rows += len(data)
                finite = finite or bool(np.isfinite(est.q_wxyz).any())
                out_notes += [n for n in notes if n not in out_notes]
    except BaseException:
        path.unlink(missing_ok=True)  # no half-written output left behind
        raise
    finally:
        if bar is not None:
            bar.close()
    from mponav.evaluation.report import skipped_notes

    # what the slices said that the first did not: the samples skipped in all, then notes
    skipped = skipped_notes(types.SimpleNamespace(meta={"skipped_samples": slices.counts.get(
        "skipped_samples", {})}))
    later = [n for n in slices.notes if n not in first.meta.get("notes", [])]
    for n in [n for n in skipped if n not in printed] + _new_notes(later, printed + skipped):
        ui.note(n)
        printed.append(n)
    own = _new_notes(run.notes, printed) + _warning_notes(caught)
    for n in own:
        ui.note(f"{args.method}: {n}")
    if not finite:
        path.unlink(missing_ok=True)
        why = next((n for n in run.notes if "never aligned" in n), "every estimate is NaN")
        raise MissingStreamError(f"{args.log}: {args.method} gave no estimate ({why})")
    for n in out_notes:
        if "NaN: the reader dropped" not in n:
            ui.note(n)
    if slices.nan_rows:
        k = slices.nan_rows
        ui.note(f"{k} {'rows are' if k != 1 else 'row is'} NaN: the reader dropped their IMU "
                "input (non-finite, duplicated or implausible values); one row per input IMU row")
    ui.info(f"wrote {path}: {rows} rows in {run.n_slices} slices, {args.method} ran in "
            f"{run.runtime_s:.2f} s")
    return 0


def _cmd_run(args, ui: Ui) -> int:
    from mponav.cli import compile as jit

    uncompiled = jit.begin_uncompiled(args.method, args.log)  # before numba is imported
    code = _run_log(args, ui)
    if uncompiled:
        jit.end_uncompiled(args.method, ui)
    return code


def _run_log(args, ui: Ui) -> int:
    _select_params(args, [args.method])  # the method and its parameters checked before reading
    fmt = args.out_format or _out_format(args.out)
    if fmt != "csv" and args.extra:
        raise ConfigError(f"--extra is for the CSV output, not --out-format {fmt}")
    total = _chunked_rows(args, fmt)
    if total:
        return _run_chunked(args, ui, total)
    log = _read_log(args.log, args.format, args.opt, reference=False)  # only estimated
    _apply_where(args, log)
    mag_cal = _load_mag_cal(args.mag_cal, log, ui)
    ui.info(_describe_log(log, args.log))
    sel = _select_params(args, [args.method], ui, log)
    estimators = _make_estimators([args.method], sel.params)
    notes = _print_log_notes(log, ui)
    est = _run_one(args.method, estimators[args.method], log, ui, mag_cal, notes,
                   label=str(args.log))
    if fmt == "csv":
        path, out_notes, rows = _write_estimate_csv(est, args.out, log=log,
                                                    estimator=estimators[args.method],
                                                    extras=args.extra)
    else:
        from mponav.io.export import write

        path, out_notes = write(est, args.out, fmt, name=f"{log.name} ({args.method})")
        rows = None
    for n in out_notes:
        ui.note(n)
    what = f"{rows} rows" if rows is not None else f"{fmt.upper()} file"
    ui.info(f"wrote {path}: {what}, {args.method} ran in {est.runtime_s:.2f} s")
    return 0


def _out_format(path) -> str:
    """The output format a file name implies (``.tum``, ``.kml``, ``.gpx``), else csv."""
    ext = Path(str(path)).suffix.lower().lstrip(".")
    return ext if ext in OUT_FORMATS else "csv"


def _add_compare(p):
    p.add_argument("log", metavar="LOG", help="log file or folder with a reference attitude")
    p.add_argument("--methods", "-m", required=True, type=_methods_list, metavar="M1[,M2,...]",
                   help="comma-separated estimator names, of " + ", ".join(_method_names()))
    p.add_argument("--json", metavar="FILE", default=None, help="write the metrics as JSON")
    p.add_argument("--plot", metavar="DIR", default=None, help="write PNG figures into DIR")
    p.add_argument("--skip", type=_nonneg_float, default=0.0, metavar="S",
                   help="leave the first S seconds out of the metrics (default 0)")
    p.add_argument("--broad-errors", action="store_true",
                   help="also print the quaternion errors of the BROAD protocol (total, "
                        "heading, inclination RMSE)")
    _add_format(p)
    _add_mag_cal(p)
    _add_params(p)
    _add_where(p)


def _cmd_compare(args, ui: Ui) -> int:
    _select_params(args, args.methods)  # methods and parameters checked before reading
    log = _read_log(args.log, args.format, args.opt)
    _apply_where(args, log)
    mag_cal = _load_mag_cal(args.mag_cal, log, ui)
    ui.info(_describe_log(log, args.log))
    sel = _select_params(args, args.methods, ui, log)
    estimators = _make_estimators(args.methods, sel.params)
    _compare(log, str(args.log), estimators, ui, mag_cal=mag_cal, skip_s=args.skip,
             json_path=args.json, plot_dir=args.plot, broad_errors=args.broad_errors,
             parameters=sel.as_dict())
    return 0


def _add_demo(p):
    p.add_argument("--out", "-o", default="mponav-demo", metavar="DIR",
                   help="output folder (default ./mponav-demo)")
    p.add_argument("--seed", type=int, default=None,
                   help="random seed for both runs (default: fixed per scenario)")


def _cmd_demo(args, ui: Ui) -> int:
    from mponav.estimators import available_methods
    from mponav.io import write_native
    from mponav.sim import simulate

    names = [m for m in DEMO_METHODS if m in available_methods()]
    if not names:
        raise ConfigError("no estimator can be imported here (see 'mponav compare --help')")
    out = Path(args.out)
    written = []
    for scenario, cfg in DEMO_SCENARIOS.items():
        seed = cfg["seed"] if args.seed is None else args.seed
        ui.info(f"simulating the {scenario} scenario ({cfg['duration_s']:g} s, seed {seed})"
                + (" (the first run on a machine also compiles the numba kernels: one to two"
                   " minutes)" if scenario == next(iter(DEMO_SCENARIOS)) else ""))
        log = simulate(scenario, seed=seed, duration_s=cfg["duration_s"])
        folder = out / scenario
        write_native(log, folder / "log", overwrite=True)  # re-running the demo replaces it
        written.append(folder / "log")
        title = f"{scenario} (simulated, seed {seed}, {log.duration:.0f} s)"
        _, w = _compare(log, str(folder / "log"), _make_estimators(names), ui,
                        json_path=folder / "report.json", plot_dir=folder / "plots", title=title)
        written += w
        ui.result("")
    ui.result(f"demo output in {out}/:")
    for scenario in DEMO_SCENARIOS:
        files = [p for p in written if Path(p).is_relative_to(out / scenario)]
        ui.result(f"  {scenario}: " + ", ".join(str(Path(p).relative_to(out)) for p in files))
    return 0


def _add_convert(p):
    p.add_argument("input", metavar="IN", help="log file or folder to read")
    p.add_argument("output", metavar="OUT", help="output folder (native log)")
    p.add_argument("--overwrite", action="store_true", help="replace the log files already in OUT")
    _add_format(p)


def _cmd_convert(args, ui: Ui) -> int:
    from mponav.io import write_native

    log = _read_log(args.input, args.format, args.opt)
    ui.info(_describe_log(log, args.input))  # what was read: samples, rate, streams
    _print_reader_notes(log, ui)  # said here too, not only in the written meta.json
    out = write_native(log, args.output, overwrite=args.overwrite)
    ui.info(f"wrote {out or args.output}")
    return 0


def _add_params_cmd(p):
    p.add_argument("--method", "-m", default=None, metavar="M",
                   help="only this method's parameters (default: every method)")
    p.add_argument("--profile", default=None, metavar="NAME",
                   help="show the values this profile sets (auto, default, broad, multirotor, car)")
    p.add_argument("--json", action="store_true", help="print JSON instead of the tables")


def _cmd_params(args, ui: Ui) -> int:
    from mponav.profiles import format_params, params_report

    methods = None
    if args.method is not None:
        from mponav.profiles import parameter_table

        parameter_table(args.method)  # an unknown method: one line with the closest names
        methods = [args.method]
    if args.json:
        ui.result(json.dumps(params_report(methods, args.profile), indent=2, ensure_ascii=False))
    else:
        ui.result(format_params(methods, args.profile))
    return 0


@dataclass(frozen=True)
class Command:
    """One subcommand: its help line, its arguments and its handler."""

    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    handler: Callable[[argparse.Namespace, Ui], int]


def _lazy(module: str) -> tuple[Callable, Callable]:
    """``add_arguments`` and ``handler`` of a subcommand module, imported when used."""
    import importlib

    def add(p):
        return importlib.import_module(module).add_arguments(p)

    def handle(args, ui):
        return importlib.import_module(module).handler(args, ui)

    return add, handle


COMMANDS: dict[str, Command] = {
    "demo": Command("simulate a car and a flight, compare every method (quick start)",
                    _add_demo, _cmd_demo),
    "simulate": Command("simulate a sensor log (native format)", _add_simulate, _cmd_simulate),
    "run": Command("run one estimator on a log, write the attitude as CSV", _add_run, _cmd_run),
    "compare": Command("compare estimators against the log's reference attitude",
                       _add_compare, _cmd_compare),
    "convert": Command("convert a log to the native format", _add_convert, _cmd_convert),
    "sweep": Command("MPO horizon / Kautz-terms sweep beside the EKF (the paper's Table 4)",
                     *_lazy("mponav.cli.sweep")),
    "calibrate": Command("fit a magnetometer calibration (harmonic, ellipsoid, hard-iron)",
                         *_lazy("mponav.cli.calibrate")),
    "bench": Command("benchmark the methods on real data (BROAD, flight, car)",
                     *_lazy("mponav.cli.bench")),
    "report": Command("reproduce every table and figure (simulations, real data, INS, speed) "
                      "as report.html / report.md / results.json", *_lazy("mponav.cli.report")),
    "compile": Command("compile the estimators' kernels now (else a short log's first run "
                       "runs them uncompiled and compiles them in the background)",
                       *_lazy("mponav.cli.compile")),
    "params": Command("list the parameter profiles and every method's parameters "
                      "(default, unit, meaning)", _add_params_cmd, _cmd_params),
}


# ---- parser and entry point --------------------------------------------------------------

class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors in the same form as every other mponav error."""

    def error(self, message: str):
        self.exit(2, f"{PROG}: error: {self.prog}: {message} (see --help)\n")


def _common(p, *, suppress: bool):
    # Subparsers use SUPPRESS so that an option given before the subcommand is kept.
    d = argparse.SUPPRESS if suppress else False
    p.add_argument("-q", "--quiet", action="store_true", default=d,
                   help="no progress bars, notes or 'wrote ...' lines (results and errors stay)")
    p.add_argument("--debug", action="store_true", default=d,
                   help="show the traceback of an unexpected error")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="Attitude and heading from MEMS IMU, magnetometer "
                     "and GPS: Model Predictive Observer beside an EKF.")
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    _common(parser, suppress=False)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, cmd in COMMANDS.items():
        p = sub.add_parser(name, help=cmd.help, description=cmd.help)
        _common(p, suppress=True)
        cmd.add_arguments(p)
        p.set_defaults(_handler=cmd.handler)
    return parser


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _os_message(exc: OSError) -> str:
    if exc.filename is not None and exc.strerror:
        return f"{exc.filename}: {exc.strerror}"
    return str(exc)


def _path_args(args) -> list[str]:
    """The file and folder arguments of a command (as given and as :class:`Path` spells them)."""
    out = []
    for key in ("log", "input", "output", "out", "json", "plot", "mag_cal", "params_file", "headings"):
        v = getattr(args, key, None)
        if isinstance(v, (str, Path)) and str(v):
            out += [str(v), str(Path(v))]
    for k, v in getattr(args, "opt", None) or []:  # a column map file (--columns)
        if k == "columns" and isinstance(v, str) and v:
            out += [v, str(Path(v))]
    return out


#: library wording → the command line's (the library's messages name keyword arguments)
_CLI_WORDS = (
    ("(pass overwrite=True to replace them)", "(pass --overwrite to replace them)"),
    ("pass format= one of", "pass --format F, one of"),
    ("(for a CSV with your own columns: format='generic-csv', columns=..., units=...)",
     "(for a CSV with your own columns: --columns MAP.toml, docs/csv_columns.md)"),
)


def _error_text(exc: Exception, args) -> str:
    """One line; an error raised once the log was being read that names no file is prefixed
    with the log ("LOG: the log has no GPS stream"); keyword-argument wording of the library
    becomes the option to pass."""
    text = _one_line(exc)
    for lib, cli_words in _CLI_WORDS:
        text = text.replace(lib, cli_words)
    if _current_log and not any(p in text for p in _path_args(args)):
        text = f"{_current_log[0]}: {text}"
    return text


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status (0 ok, 2 bad input, 130 interrupted)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, usage errors
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    if getattr(args, "_handler", None) is None:
        parser.print_help(sys.stderr)
        return 2
    # the command line as typed, for the provenance of a report
    args._argv = [PROG, *(sys.argv[1:] if argv is None else argv)]
    from mponav.evaluation.provenance import set_command_line

    set_command_line(args._argv)
    ui = Ui(quiet=args.quiet)
    err = sys.stderr
    _current_log.clear()
    message = None
    # A warning no step turned into a note (numpy, a library) is printed as one note line
    # per kind at the end, never as a raw multi-line Python warning.
    with warnings.catch_warnings(record=True) as caught:
        try:
            code = int(args._handler(args, ui) or 0)
        except KeyboardInterrupt:
            code, message = 130, f"{PROG}: interrupted"
        except MponavError as exc:
            if args.debug:
                raise
            code, message = 2, f"{PROG}: error: {_error_text(exc, args)}"
        except OSError as exc:
            if args.debug:
                raise
            code, message = 2, f"{PROG}: error: {_one_line(_os_message(exc))}"
        except Exception as exc:  # a bug: say so in one line, the traceback with --debug
            if args.debug:
                raise
            code, message = 1, (f"{PROG}: error: unexpected {type(exc).__name__}: {_one_line(exc)} "
                                "(run with --debug for the traceback)")
    for n in _warning_notes(caught):
        ui.note(n)
    if message is not None:
        print(message, file=err)
    return code


if __name__ == "__main__":
    sys.exit(main())
