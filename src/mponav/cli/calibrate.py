"""``mponav calibrate``: fit a magnetometer calibration from a log and write it as JSON.

::

    mponav calibrate LOG --method {harmonic,ellipsoid,hard-iron} --out CAL.json
                         [--reference {gps-course,reference,known-headings}] [--headings FILE]
                         [--min-speed 3] [--gps-time-offset {auto,SECONDS}]
                         [--mode {auto,planar,full}] [--hard-iron-first {auto,yes,no}]

``ellipsoid``/``hard-iron`` fit the raw readings (attitude-independent, planar data handled
as :func:`mponav.calibration.fit_ellipsoid` documents, in the plane perpendicular to the
log's low-dynamics mean accelerometer direction, recorded as ``fit.up_b``).  ``harmonic`` fits eq. 8 to pairs of
measured tilt-compensated magnetic headings and reference headings: the GPS course while
moving above ``--min-speed`` (default), the log's reference attitude, or a file of known
swing headings (``--headings``: CSV ``t,heading_deg`` for true headings or
``t,magnetic_heading_deg`` for magnetic ones, s and degrees; every magnetometer sample
within 0.5 s of a ``t`` pairs with that heading).  True bearings have the declination
removed (the estimator adds it back), and the file records which one was used.

With the GPS course the samples in turns are used too
(:func:`mponav.calibration.apply.gps_course_pairs`): the tilt comes from the accelerometer
with the vehicle acceleration from the GPS velocity removed, the course follows the gyro
between fixes, and fixes whose course is not a heading (reversing, skids) are left out with
a note.  ``--gps-time-offset`` (default ``auto``) shifts the GPS times onto the IMU clock:
``auto`` estimates the offset from the turns (course change against gyro heading change)
and applies it when it is determined and at least 0.25 s; a number (s) is applied as
given.  When the headings do not determine the 2ψ terms (coverage or conditioning) but do
determine A, B, C, the 3-term fit is written (D = E = 0, ``quality.n_terms = 3``) with a
note; when even those are not determined the log is refused.

``--hard-iron-first`` (harmonic; default ``auto``): when the measured heading does not go
round with the vehicle (the reference headings cover at least twice its arc and it covers
less than 180°: hard iron larger than the horizontal field, where no function of the
measured heading corrects it), a hard-iron offset is fitted to the log's readings (no
reference; on the readings of the heading pairs, planar unless ``--mode full``) and
removed first, and eq. 8 is fitted to the centred headings; the file carries the offset
(``coefficients.hard_iron_offset``) and ``run --mag-cal`` applies both. ``yes`` always
does this, ``no`` never (the paper's fit on the raw heading alone).

The fit quality goes to stdout; a fit the data do not support is refused with the reason
(exit status 2) and no file is written: the library's guards (too few samples, heading or
orientation coverage, conditioning, zero field, implausible ellipsoid), and here a harmonic
fit whose residual RMS exceeds :data:`MAX_HARMONIC_RESIDUAL_DEG`.  The file gets a ``fit``
block beside the calibration (log, reference, declination used and where it came from).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path

import numpy as np

__all__ = ["add_arguments", "handler", "read_headings"]

METHODS = ("harmonic", "ellipsoid", "hard-iron")
#: A harmonic fit whose residual RMS exceeds this (degrees) is refused: the heading error
#: is then not a function of the heading (a disturbance, a wrong reference, large tilts).
MAX_HARMONIC_RESIDUAL_DEG = 10.0
#: Above this fraction of samples trimmed as outliers a vector fit gets a warning note.
OUTLIER_NOTE_FRACTION = 0.10
REFERENCES = ("gps-course", "reference", "known-headings")


def _speed(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(x) and x >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return x


def _time_offset(text: str):
    if text.strip().lower() == "auto":
        return "auto"
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not 'auto' or a number: {text!r}") from None
    if not math.isfinite(x):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return x


def add_arguments(p) -> None:
    from mponav.cli.main import _add_format

    p.add_argument("log", metavar="LOG", help="log file or folder with a magnetometer")
    p.add_argument("--method", required=True, choices=METHODS,
                   help="harmonic (heading, eq. 8), ellipsoid (hard + soft iron) or hard-iron")
    p.add_argument("--reference", choices=REFERENCES, default=None,
                   help="harmonic only: reference headings (default gps-course)")
    p.add_argument("--headings", metavar="FILE", default=None,
                   help="known swing headings for --reference known-headings: CSV "
                        "t,heading_deg (true) or t,magnetic_heading_deg")
    p.add_argument("--min-speed", type=_speed, default=3.0, metavar="M/S",
                   help="harmonic with gps-course: smallest GPS speed used (default 3 m/s)")
    p.add_argument("--gps-time-offset", type=_time_offset, default=None, metavar="auto|S",
                   help="harmonic with gps-course: seconds added to the GPS times to put them "
                        "on the IMU clock, or 'auto' (default: estimated from the turns)")
    p.add_argument("--mode", choices=("auto", "planar", "full"), default="auto",
                   help="ellipsoid/hard-iron (and harmonic's hard-iron step): planar data "
                        "handling (default auto)")
    p.add_argument("--hard-iron-first", choices=("auto", "yes", "no"), default=None,
                   help="harmonic: remove a hard-iron offset fitted to the readings before "
                        "the heading fit; auto (default) when the measured heading does not "
                        "go round with the vehicle")
    p.add_argument("--out", "-o", required=True, metavar="CAL.json", help="calibration file to write")
    _add_format(p)


def read_headings(path) -> tuple[np.ndarray, np.ndarray, bool]:
    """Known headings file → ``(t [s], ψ [rad], magnetic)``; MponavError naming the file."""
    from mponav.errors import LogFormatError

    p = Path(path)
    if not p.is_file():
        raise LogFormatError(p, "headings file not found")
    lines = [ln.strip() for ln in p.read_text(encoding="utf-8", errors="replace").splitlines()]
    lines = [ln for ln in lines if ln and not ln.startswith("#")]
    if not lines:
        raise LogFormatError(p, "headings file is empty")
    header = [h.strip().lower() for h in lines[0].split(",")]
    if len(header) != 2 or header[0] != "t" or header[1] not in ("heading_deg", "magnetic_heading_deg"):
        raise LogFormatError(
            p, f"header must be 't,heading_deg' or 't,magnetic_heading_deg', got {lines[0]!r}")
    rows = []
    for i, ln in enumerate(lines[1:], start=2):
        try:
            a, b = (float(x) for x in ln.split(","))
        except ValueError:
            raise LogFormatError(p, f"data line {i}: expected two numbers, got {ln!r}") from None
        if not (math.isfinite(a) and math.isfinite(b)):
            raise LogFormatError(p, f"data line {i}: non-finite value in {ln!r}")
        rows.append((a, b))
    if not rows:
        raise LogFormatError(p, "headings file has no data rows")
    arr = np.array(rows)
    return arr[:, 0], np.radians(arr[:, 1]), header[1] == "magnetic_heading_deg"


def _fit_harmonic(args, log, ui):
    from mponav.calibration import (
        CalibrationError,
        HarmonicCalibration,
        fit_hard_iron,
        heading_coverage,
        measured_heading_stalls,
    )
    from mponav.calibration.apply import gps_course_pairs, harmonic_pairs_from_log
    from mponav.errors import ConfigError
    from mponav.estimators.common import calibrated_log, resolve_declination
    from mponav.rotation import wrap_pi

    reference = args.reference or "gps-course"
    headings, magnetic = None, False
    if reference == "known-headings":
        if args.headings is None:
            raise ConfigError("--reference known-headings needs --headings FILE")
        t_k, psi_k, magnetic = read_headings(args.headings)
        headings = (t_k, psi_k)
    elif args.headings is not None:
        raise ConfigError("--headings is only used with --reference known-headings")
    decl, why = resolve_declination(log)
    if not (reference == "known-headings" and magnetic):
        ui.note(why)
    if reference == "gps-course":
        offset_arg = "auto" if args.gps_time_offset is None else args.gps_time_offset
    elif args.gps_time_offset is not None:
        raise ConfigError("--gps-time-offset is only used with --reference gps-course")

    def pairs_of(lg):
        """(t, ψ measured, ψ reference without the declination, tilt, notes, GPS offset)."""
        if reference == "gps-course":
            res = gps_course_pairs(lg, min_speed=args.min_speed, gps_time_offset_s=offset_arg)
            return (res.pairs.t, res.pairs.psi_meas, wrap_pi(res.pairs.psi_ref - decl),
                    res.tilt, res.notes, res.gps_time_offset_s)
        return (*harmonic_pairs_from_log(lg, reference, declination_rad=decl, headings=headings,
                                         headings_magnetic=magnetic, min_speed=args.min_speed),
                [], 0.0)

    t, pm, pr, tilt, pair_notes, offset = pairs_of(log)
    first = args.hard_iron_first or "auto"
    hard_iron, hi_note = None, ""
    if first == "yes" or (first == "auto" and measured_heading_stalls(pm, pr)):
        # on the readings the heading fit pairs (the vehicle moving), not the whole log, and
        # planar unless --mode full: the heading is a horizontal-plane model, and a level
        # drive leaves a full fit's vertical offset undetermined (NEU car: 35 µT)
        hard_iron = fit_hard_iron(log.mag.mag_b[np.isin(log.mag.t, t)],
                                  mode="planar" if args.mode == "auto" else args.mode,
                                  up_b=_up_b(log)[0])
        cov_raw, cov_ref = (math.degrees(heading_coverage(x)) for x in (pm, pr))
        t, pm, pr, tilt, pair_notes, offset = pairs_of(calibrated_log(log, hard_iron))
        hi_note = ("hard-iron offset removed before the heading fit"
                   + (" (--hard-iron-first yes)" if first == "yes" else
                      f": the measured heading covered {cov_raw:.0f}° while the reference "
                      f"covered {cov_ref:.0f}° (hard iron larger than the horizontal field)")
                   + f"; centred headings cover {math.degrees(heading_coverage(pm)):.0f}°")
        ui.note(hi_note)
    for n in (*tilt.notes, *pair_notes):
        ui.note(n)
    cal = HarmonicCalibration.fit(pm, pr, terms="auto")
    if hard_iron is not None:
        cal = dataclasses.replace(cal, hard_iron_offset=hard_iron.offset,
                                  notes=(*cal.notes, hi_note))
    if math.degrees(cal.rms_residual) > MAX_HARMONIC_RESIDUAL_DEG:
        why_not = ("the heading error is not a function of the heading here (magnetic "
                   "disturbance, wrong reference, or large tilts)")
        if hard_iron is None and measured_heading_stalls(pm, pr):
            why_not = (f"the reference headings cover {math.degrees(heading_coverage(pr)):.0f}° "
                       f"but the measured ones only {math.degrees(cal.coverage_rad):.0f}°: the "
                       "measured heading does not go round with the vehicle (hard iron larger "
                       "than the horizontal field?), so no function of it corrects it (leave "
                       "out --hard-iron-first no, or try --method ellipsoid)")
        raise CalibrationError(
            f"the harmonic fit leaves a residual RMS of {math.degrees(cal.rms_residual):.1f}° "
            f"(more than {MAX_HARMONIC_RESIDUAL_DEG:g}°): {why_not}")
    span = (float(t.min()), float(t.max())) if t.size else (None, None)
    fit_info = {"reference": reference, "declination_rad": decl, "declination_source": why,
                "pairs": int(t.size), "n_terms": cal.n_terms,
                "tilt": "accelerometer, low-passed, GPS-compensated"
                if tilt.gps_compensated else "accelerometer, low-passed"}
    if reference == "gps-course":
        fit_info["min_speed_m_s"] = args.min_speed
        fit_info["gps_time_offset_s"] = offset
        fit_info["turns"] = "used"
    if reference == "known-headings":
        fit_info["headings_file"] = str(args.headings)
        fit_info["headings"] = "magnetic" if magnetic else "true"
    if hard_iron is not None:
        fit_info["hard_iron_first"] = {"offset": hard_iron.offset.tolist(),
                                       "radius": float(hard_iron.radius),
                                       "planar": bool(hard_iron.quality.planar)}
    if pair_notes or cal.notes:
        fit_info["notes"] = [*pair_notes, *cal.notes]
    names = "ABCDE"[:cal.n_terms]
    coef = ", ".join(f"{k} = {math.degrees(v):+.3f}" for k, v in zip(names, cal.coefficients))
    largest = math.degrees(np.max(np.abs(cal.correction(np.linspace(-np.pi, np.pi, 361)))))
    model = ("A + B sin ψ + C cos ψ + D sin 2ψ + E cos 2ψ" if cal.n_terms == 5
             else "A + B sin ψ + C cos ψ (3 terms)")
    lines = [
        f"harmonic calibration from {t.size} heading pairs ({reference}):",
        f"  δψ = {model}, degrees: {coef}",
        (f"  fit residual RMS {math.degrees(cal.rms_residual):.3f}°, heading coverage "
         f"{math.degrees(cal.coverage_rad):.1f}°, regressor condition {cal.condition:.2f}"),
        f"  largest correction {largest:.2f}°",
    ]
    if hard_iron is not None:
        lines.insert(1, "  hard-iron offset removed first: [" + ", ".join(
            f"{v:.3f}" for v in hard_iron.offset) + f"] {log.mag.unit}")
    lines += [f"  note: {n}" for n in cal.notes if n != hi_note]
    return cal, span, fit_info, lines


def _up_b(log):
    """``(up_b or None, note or None)``: the low-dynamics accelerometer up direction that a
    planar vector fit is made perpendicular to."""
    from mponav.calibration import CalibrationError
    from mponav.calibration.ellipsoid import up_from_accelerometer

    if log.imu is None or not len(log.imu):
        return None, "no accelerometer: a planar fit uses the samples' own plane"
    try:
        return up_from_accelerometer(log.imu.acc_b, log.imu.gyr_b), None
    except CalibrationError as exc:
        return None, f"{exc}: a planar fit uses the samples' own plane"



def _fit_vector(args, log):
    from mponav.calibration import fit_ellipsoid, fit_hard_iron
    from mponav.errors import ConfigError

    if any(x is not None for x in (args.reference, args.headings, args.gps_time_offset,
                                   args.hard_iron_first)):
        raise ConfigError(f"--reference/--headings/--gps-time-offset/--hard-iron-first apply "
                          f"to --method harmonic, not {args.method}")
    fit = fit_ellipsoid if args.method == "ellipsoid" else fit_hard_iron
    # Planar data: fit in the plane perpendicular to gravity, not the samples' own plane
    # (soft-iron cross terms tilt that one and leak the vertical field into x/y).
    up, up_note = _up_b(log)
    cal = fit(log.mag.mag_b, mode=args.mode, up_b=up)
    q = cal.quality
    unit = log.mag.unit
    size = cal.field_strength if args.method == "ellipsoid" else cal.radius
    offset = ", ".join(f"{v:.3f}" for v in cal.offset)
    size_name = "field strength" if args.method == "ellipsoid" else "radius"
    lines = [
        (f"{args.method} calibration from {q.n_samples} samples "
         f"({q.n_nan_dropped} non-finite dropped, {q.n_outliers} outliers):"),
        f"  offset [{offset}] {unit}, {size_name} {size:.3f} {unit}",
        (f"  norm residual RMS {q.norm_rms:.3f} {unit}; norm spread "
         f"{100 * q.norm_spread_before:.2f}% before, {100 * q.norm_spread_after:.2f}% after"),
        (f"  thickness ratio {q.thickness_ratio:.3f}, sphere coverage "
         f"{100 * q.sphere_coverage:.0f}%, largest offset std {q.offset_std_max:.3g} {unit}"),
    ]
    if args.method == "ellipsoid":
        lines.insert(2, "  W = " + "; ".join("[" + ", ".join(f"{v:.4f}" for v in row) + "]"
                                            for row in cal.W))
    lines += [f"  note: {n}" for n in q.notes]
    if up_note and q.planar:
        lines.append(f"  note: {up_note}")
    if q.n_outliers > OUTLIER_NOTE_FRACTION * q.n_samples:
        lines.append(f"  note: {100 * q.n_outliers / q.n_samples:.0f}% of the samples were trimmed "
                     "as outliers: the field is not one ellipsoid over this log (a disturbance "
                     "in part of it?); check the calibrated heading before using the file")
    span = (float(log.mag.t[0]), float(log.mag.t[-1]))
    fit_info = {"mode": args.mode, "up_b": None if up is None else [float(v) for v in up]}
    return cal, span, fit_info, lines


def handler(args, ui) -> int:
    from mponav.calibration import CalibrationError, save_calibration
    from mponav.cli.main import _describe_log, _print_reader_notes, _read_log
    from mponav.errors import MissingStreamError

    log = _read_log(args.log, args.format, args.opt)
    ui.info(_describe_log(log, args.log))
    _print_reader_notes(log, ui)  # what the reader dropped or repaired, as convert says it
    if log.mag is None or not len(log.mag):
        raise MissingStreamError(f"{args.log}: the log has no magnetometer samples to calibrate")
    try:
        if args.method == "harmonic":
            cal, span, fit_info, lines = _fit_harmonic(args, log, ui)
        else:
            cal, span, fit_info, lines = _fit_vector(args, log)
    except CalibrationError as exc:
        raise CalibrationError(f"{args.log}: calibration refused: {exc}") from None
    for ln in lines:
        ui.result(ln)
    out = Path(args.out)
    if out.parent != Path(""):
        out.parent.mkdir(parents=True, exist_ok=True)
    save_calibration(out, cal, t_start=span[0], t_end=span[1], mag_unit=log.mag.unit)
    # what the fit came from, beside the calibration file's own fields
    doc = json.loads(out.read_text(encoding="utf-8"))
    doc["fit"] = {"log": str(args.log), "method": args.method, **fit_info}
    out.write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    ui.info(f"wrote {out}")
    return 0
