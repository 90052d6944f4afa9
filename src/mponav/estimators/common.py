"""Run preparation shared by the estimators: declination, notes on missing streams, progress."""

from __future__ import annotations

import math
from datetime import date, datetime

import numpy as np

from mponav.errors import ConfigError, MissingStreamError

__all__ = [
    "apply_mag_cal",
    "calibrated_log",
    "calibrated_mag_sigma",
    "imu_saturation",
    "prepare_run",
    "prepare_segment",
    "progress_chunks",
    "resolve_declination",
    "saturation_mask",
    "saturation_notes",
    "stream_notes",
]


def _log_date(meta):
    for key in ("date", "start_time_utc", "start_date"):
        v = meta.get(key)
        if v:
            try:
                return datetime.fromisoformat(str(v).replace("Z", "+00:00")).date()
            except ValueError:
                try:
                    return date.fromisoformat(str(v)[:10])
                except ValueError:
                    return None
    return None


def _log_position(log):
    """First finite GPS fix ``(lat rad, lon rad, alt m)``, or None.  Only the GPS: the
    reference (truth) never feeds an estimator, not even through the declination."""
    s = log.gps
    if s is not None and getattr(s, "lat", None) is not None and len(s.lat):
        lat, lon = np.asarray(s.lat), np.asarray(s.lon)
        ok = np.isfinite(lat) & np.isfinite(lon)
        if ok.any():
            i = int(np.flatnonzero(ok)[0])
            alt = float(s.alt[i]) if s.alt is not None and np.isfinite(s.alt[i]) else 0.0
            return float(lat[i]), float(lon[i]), alt
    return None


def _meta_location(meta):
    """``meta["location"]`` = ``{"lat_deg", "lon_deg"[, "alt_m"]}`` (the user's ``--location``)
    as ``(lat rad, lon rad, alt m)``, or None when absent."""
    loc = meta.get("location")
    if loc is None:
        return None

    try:
        lat, lon = float(loc["lat_deg"]), float(loc["lon_deg"])
        alt = float(loc.get("alt_m") or 0.0)
    except (TypeError, KeyError, ValueError, AttributeError):
        raise ConfigError(f"location: expected {{'lat_deg', 'lon_deg'[, 'alt_m']}}, got {loc!r}") from None
    if not (math.isfinite(lat) and math.isfinite(lon) and math.isfinite(alt)
            and -90.0 <= lat <= 90.0 and -180.0 <= lon <= 360.0):
        raise ConfigError(f"location: latitude/longitude out of range or not finite: {loc!r}")
    return math.radians(lat), math.radians(lon), alt


def resolve_declination(log) -> tuple[float, str]:
    """Declination (rad) for a log and a sentence saying where it came from.

    Sensor/log data and user input only, never the reference (truth).  Order:
    ``meta["declination_rad"]`` (log metadata, e.g. an autopilot's setting, or the user's
    ``--declination``); the first GPS fix and the log's date → WMM; ``meta["location"]``
    (the user's ``--location``) and the date → WMM; otherwise 0 and the heading stays
    magnetic (never a silent default location)."""
    meta = log.meta
    if meta.get("declination_rad") is not None and math.isfinite(float(meta["declination_rad"])):
        d = float(meta["declination_rad"])
        return d, f"declination {math.degrees(d):+.2f}° from the log metadata"
    day = _log_date(meta)
    pos, where = _log_position(log), "GPS position"
    if pos is None:
        pos, where = _meta_location(meta), "given location"
    if pos is not None and day is not None:
        from mponav.calibration.declination import declination

        d = float(declination(day, pos[0], pos[1], pos[2]))
        return d, (
            f"declination {math.degrees(d):+.2f}° from the geomagnetic model at the {where} "
            f"{math.degrees(pos[0]):.4f}°, {math.degrees(pos[1]):.4f}° on {day.isoformat()}"
        )
    missing = " or ".join(w for w, v in (("position", pos), ("date", day)) if v is None)
    return 0.0, (f"heading is magnetic: no {missing} in the log, so the declination is unknown "
                 "(give it with --declination DEG, or the place with --location LAT,LON "
                 "and, if the log has no date, --date YYYY-MM-DD)")


def stream_notes(log, params) -> list[str]:
    notes = []
    if log.mag is None or not len(log.mag) or not params.use_mag:
        if log.gps is not None and params.use_course and log.gps.has_velocity:
            notes.append("no magnetometer: heading from GPS course only while moving, gyro drift otherwise")
        else:
            notes.append("no magnetometer and no GPS course: heading unobservable (drifts with the gyro)")
    if log.gps is None or not len(log.gps):
        notes.append("no GPS: no acceleration compensation of the gravity reference, no course aid")
    elif not log.gps.has_velocity:
        notes.append("GPS without velocity: no acceleration compensation, no course aid")
    from mponav.log import sample_counts  # only well-formed counts (a hand-made meta may hold anything)

    for k, v in sample_counts(log.meta.get("skipped_samples")).items():
        if v:
            notes.append(f"{v} non-finite {k} samples skipped")
    return notes


def prepare_run(params, log, mag_cal=None):
    """Parameters completed for this log (declination), the notes a user should see, and
    the log to run on (with ``mag_cal`` applied to the magnetometer, :func:`apply_mag_cal`;
    a calibration also lowers a default magnetic-heading σ, :func:`calibrated_mag_sigma`)."""
    if log.imu is None or len(log.imu) < 2:
        raise MissingStreamError("an AHRS needs an IMU stream with at least 2 samples")
    notes = stream_notes(log, params)
    if math.isnan(params.declination_rad):
        d, why = resolve_declination(log)
        params = params.replace(declination_rad=d)
        if log.mag is not None:
            notes.append(why)
    if log.mag is not None and params.use_mag and math.isnan(params.mag_ref_norm):
        notes.append(
            f"magnetic disturbance reference (norm, dip) learned from the first "
            f"{params.mag_learn_samples} magnetometer samples (an undisturbed start is assumed)"
        )
    if mag_cal is not None:
        log, cal_notes = apply_mag_cal(log, mag_cal, declination_rad=params.declination_rad)
        notes += cal_notes
        params, sigma_note = calibrated_mag_sigma(params, log, mag_cal)
        if sigma_note:
            notes.append(sigma_note)
        params, tol_note = heading_cal_tolerances(params, mag_cal)
        if tol_note:
            notes.append(tol_note)
    log, sat_notes = _attach_saturation(params, log)
    return params, notes + sat_notes, log


def prepare_segment(params, log, mag_cal=None):
    """``(log, notes)``: what :func:`prepare_run` does to the samples of a log, for the next
    time slice of a long log read in chunks (:mod:`mponav.io.chunks`), with the parameters
    its first slice settled (``params`` as :func:`prepare_run` returned them): ``mag_cal``
    applied to the magnetometer and the saturated IMU samples found (in this slice, from its
    own extremes when no range is given)."""
    notes: list[str] = []
    if mag_cal is not None:
        if isinstance(mag_cal, str):
            raise ConfigError(f"--mag-cal {mag_cal} fits the calibration over the whole log: "
                              "it cannot run on a log read in chunks")
        log, _ = apply_mag_cal(log, mag_cal, declination_rad=params.declination_rad)
    log, sat_notes = _attach_saturation(params, log)
    return log, notes + sat_notes


def _attach_saturation(params, log):
    """``(log, notes)``: a copy of ``log`` carrying ``imu_saturation`` when any IMU sample is
    saturated (the AHRS parameters only: the INS has no saturation handling)."""
    if getattr(params, "gyro_range_rad_s", None) is None:
        return log, []
    sat = imu_saturation(log, params)
    if not (sat["gyr_mask"].any() or sat["acc_mask"].any()):
        return log, []
    import copy

    log = copy.copy(log)
    log.imu_saturation = saturation_array(log, sat)
    return log, saturation_notes(sat)


# ---- sensor saturation -------------------------------------------------------------------
#: from the data: a run of at least this many samples pinned at one value at an axis's
#: extreme (within :data:`SAT_RTOL` of it) is a saturation
SAT_MIN_RUN = 3
SAT_RTOL = 1e-6
#: ... counted only at an extreme of at least this size: no real gyro or accelerometer
#: clips lower (the smallest ranges are ±75..125 °/s and ±2 g), while the quantised noise
#: of a still IMU, or a flat peak of a slow motion (BROAD quantises at 0.06 °/s and holds
#: 2 equal samples at many peaks), repeats its extremes
SAT_MIN_GYRO_RAD_S = math.radians(60.0)
SAT_MIN_ACC_M_S2 = 1.2 * 9.80665
#: ... and only on a side whose extreme is at least this fraction of the axis's largest
#: |value| (a sensor's range is symmetric; a bias removed after clipping shifts the sides)
SAT_SIDE_FRACTION = 0.8
#: with a range given, every sample at or beyond ``(1 − this) × range`` is saturated
SAT_RANGE_RTOL = 1e-3


def _repeats(*arrays) -> np.ndarray:
    """True where a sample repeats the previous one on every channel (a sample-and-hold
    of a lost packet, not a pinned axis: it neither makes nor breaks a saturated run)."""
    x = np.hstack([np.asarray(a, float) for a in arrays])
    rep = np.zeros(len(x), dtype=bool)
    if len(x) > 1:
        rep[1:] = (x[1:] == x[:-1]).all(axis=1)
    return rep


def saturation_mask(x, range_=float("nan"), *, floor=0.0, repeats=None,
                    min_run=SAT_MIN_RUN, rtol=SAT_RTOL):
    """Saturated samples of a 3-axis sensor ``x`` (N, 3).

    ``range_`` finite and > 0: every sample with ``|x| >= (1 − SAT_RANGE_RTOL) range_``
    (inf: none).  NaN or 0: found from the data, per axis and side: the side's extreme
    (largest ``+x`` or ``−x``) is a clip value when at least ``min_run`` consecutive samples
    sit within ``rtol`` of it (samples flagged in ``repeats`` are skipped over, not counted),
    it is at least ``floor`` and at least :data:`SAT_SIDE_FRACTION` of the axis's largest
    |value|; every sample at that value is then saturated.

    Returns ``(mask (N, 3) bool, clip (3, 2))``: ``clip[i, 0]`` / ``clip[i, 1]`` the
    |value| at which axis i is pinned on its + / − side (0: not saturated there)."""
    x = np.asarray(x, dtype=float)
    n = len(x)
    mask = np.zeros((n, 3), dtype=bool)
    clip = np.zeros((3, 2))
    if n == 0:
        return mask, clip
    range_ = float(range_)
    with np.errstate(invalid="ignore"):
        if range_ > 0:  # given (inf: never saturated)
            lim = (1.0 - SAT_RANGE_RTOL) * range_
            for i in range(3):
                for side, sg in enumerate((1.0, -1.0)):
                    v = sg * x[:, i]
                    at = v >= lim
                    if at.any():
                        mask[:, i] |= at
                        clip[i, side] = float(np.max(v[at]))
            return mask, clip
        rep = np.zeros(n, dtype=bool) if repeats is None else np.asarray(repeats, dtype=bool)
        for i in range(3):
            a = np.abs(x[:, i])
            if not np.isfinite(a).any():
                continue
            amax = float(np.nanmax(a))
            for side, sg in enumerate((1.0, -1.0)):
                v = sg * x[:, i]
                m = float(np.nanmax(v))
                if not (m >= floor and m > 0 and m >= SAT_SIDE_FRACTION * amax):
                    continue
                at = v >= m - rtol * m
                idx = np.flatnonzero(at)
                starts = np.r_[0, np.flatnonzero(np.diff(idx) > 1) + 1]
                counted = np.add.reduceat((~rep[idx]).astype(np.int64), starts)
                if counted.max() >= min_run:
                    mask[:, i] |= at
                    clip[i, side] = m
    return mask, clip


def imu_saturation(log, params) -> dict:
    """Saturated gyro and accelerometer samples of ``log.imu``: :func:`saturation_mask`
    with ``params.gyro_range_rad_s`` / ``params.acc_range_m_s2`` (NaN or 0: from the data).
    Returns ``{"gyr_mask", "gyr_clip", "acc_mask", "acc_clip"}``."""
    imu = log.imu
    rep = _repeats(imu.gyr_b, imu.acc_b)
    gm, gc = saturation_mask(imu.gyr_b, params.gyro_range_rad_s, floor=SAT_MIN_GYRO_RAD_S,
                             repeats=rep)
    am, ac = saturation_mask(imu.acc_b, params.acc_range_m_s2, floor=SAT_MIN_ACC_M_S2,
                             repeats=rep)
    return {"gyr_mask": gm, "gyr_clip": gc, "acc_mask": am, "acc_clip": ac}


def saturation_array(log, sat) -> np.ndarray:
    """The kernels' per-sample saturation (N, 4): columns 0-2 the |gyro| (rad/s) of each
    saturated axis (0 where the axis is not saturated), column 3 1 where any accelerometer
    axis is saturated.  (:func:`mponav.estimators.ahrs_core.stream_arrays` hands it on.)"""
    out = np.zeros((len(log.imu), 4))
    out[:, 0:3] = np.where(sat["gyr_mask"], np.abs(log.imu.gyr_b), 0.0)
    out[:, 3] = sat["acc_mask"].any(axis=1)
    return out


def _clip_text(clip, scale, unit) -> str:
    """``"axis x at ±250 °/s, z at +245 °/s"`` from a (3, 2) clip table."""
    parts = []
    for i, name in enumerate("xyz"):
        hi, lo = clip[i] * scale
        if hi == 0 and lo == 0:
            continue
        fmt = (lambda v: f"{v:.0f}") if max(hi, lo) >= 100 else (lambda v: f"{v:.3g}")
        if hi > 0 and lo > 0 and fmt(hi) == fmt(lo):
            val = f"±{fmt(hi)}"
        else:
            sides = (f"+{fmt(hi)}" if hi else "", f"−{fmt(lo)}" if lo else "")
            val = "/".join(s for s in sides if s)
        parts.append(f"{name} at {val} {unit}")
    return "axis " + ", ".join(parts)


def saturation_notes(sat) -> list[str]:
    """The notes on saturated samples (:func:`imu_saturation`), one per sensor."""
    notes = []
    for key, what, scale, unit, how in (
        ("gyr", "gyro", math.degrees(1.0), "°/s", "the gyro was trusted less there"),
        ("acc", "accelerometer", 1.0, "m/s²",
         "those samples were left out of the gravity reference"),
    ):
        rows = sat[f"{key}_mask"].any(axis=1)
        n = int(rows.sum())
        if n:
            notes.append(f"{what} saturated on {n} samples ({100.0 * n / len(rows):.1f} %; "
                         f"{_clip_text(sat[f'{key}_clip'], scale, unit)}): {how}")
    return notes


#: Disturbance tolerances (norm fraction, dip rad) used with a heading-only calibration.
HEADING_CAL_MAG_TOL = (0.25, math.radians(10.0))


def heading_cal_tolerances(params, mag_cal):
    """A harmonic calibration (fixed or online) corrects the heading, not the vector: the
    field's norm and dip still swing with the heading by the hard and soft iron, so the
    default disturbance checks (5 %, 3°, for a vector that is either calibrated or
    undisturbed) would reject most of the calibrated readings (simulated car, EKF heading
    without course 0.30° with these tolerances against 1.81° with the defaults).  The
    checks are widened to :data:`HEADING_CAL_MAG_TOL` unless the user set them.
    Returns ``(params, note or "")``."""
    from mponav.calibration import HarmonicCalibration

    if not (isinstance(mag_cal, HarmonicCalibration) or mag_cal == ONLINE_HARMONIC):
        return params, ""
    d = type(params)()
    if (params.mag_norm_tol, params.mag_dip_tol_rad) != (d.mag_norm_tol, d.mag_dip_tol_rad):
        return params, ""
    norm, dip = HEADING_CAL_MAG_TOL
    params = params.replace(mag_norm_tol=norm, mag_dip_tol_rad=dip)
    return params, (f"heading-only (harmonic) calibration: the magnetic disturbance checks "
                    f"widened to {norm:.0%} of the norm and {math.degrees(dip):.0f}° of dip "
                    "(the field vector still carries the iron)")


#: The ``mag_cal`` string that asks for the online harmonic calibration from GPS course.
ONLINE_HARMONIC = "online-harmonic"
#: Magnetic-heading σ (rad) used with a calibrated magnetometer (see :func:`calibrated_mag_sigma`).
CALIBRATED_MAG_SIGMA_RAD = math.radians(3.0)


def calibrated_mag_sigma(params, log, mag_cal=None):
    """The σ rule for a calibrated magnetometer.  The default magnetic-heading σ (20°)
    describes an *uncalibrated* one.  When a fixed calibration (a file or object) was
    applied, the σ was left at its default and the heading has no GPS course aid
    (``use_course`` off, or no GPS velocity), σ becomes :data:`CALIBRATED_MAG_SIGMA_RAD`
    (3°).  With course aid the default stays: the calibrated magnetometer's residual
    errors are correlated in time (tilt, residual iron) and at 3° its 50 Hz samples would
    outweigh the 1 Hz course (simulated car, harmonic calibration: EKF heading MAE 0.18°
    at 20° against 0.26° at 3°; without course 0.68° at 20° against 0.30° at 3°).  The
    online calibration keeps the default: its first fit comes only once the headings cover
    half the circle, and the readings before it are uncalibrated.  A σ set by the user is
    always kept.  Returns ``(params, note or "")``."""
    default = type(params)().mag_heading_sigma_rad
    course_aid = params.use_course and log.gps is not None and len(log.gps) and log.gps.has_velocity
    if (log.mag is None or isinstance(mag_cal, str) or course_aid
            or params.mag_heading_sigma_rad != default):
        return params, ""
    params = params.replace(mag_heading_sigma_rad=CALIBRATED_MAG_SIGMA_RAD)
    return params, (f"calibrated magnetometer without course aid: magnetic heading σ lowered "
                    f"from {math.degrees(default):.0f}° to "
                    f"{math.degrees(CALIBRATED_MAG_SIGMA_RAD):.0f}° (choose another with "
                    "--param mag_heading_sigma_deg=... or mag_heading_sigma_rad=...)")


def apply_mag_cal(log, mag_cal, *, declination_rad: float = float("nan")):
    """``(log, notes)``: a shallow copy of ``log`` with ``mag_cal`` applied to the
    magnetometer readings; the log itself is left as it was.

    ``mag_cal``: an ellipsoid or hard-iron calibration (applied to the vectors), a
    :class:`~mponav.calibration.HarmonicCalibration` (applied as a rotation about the
    vertical, :func:`mponav.calibration.apply.apply_harmonic_to_log`), or the string
    ``"online-harmonic"`` (fitted online from GPS course,
    :func:`mponav.calibration.apply.online_harmonic_log`, with ``declination_rad``; NaN =
    resolved from the log as the estimators do)."""
    from mponav.calibration import HarmonicCalibration, apply_to_mag
    from mponav.calibration.apply import apply_harmonic_to_log, online_harmonic_log
    from mponav.log import MagStream

    if log.mag is None:
        return log, []
    if isinstance(mag_cal, str):
        if mag_cal != ONLINE_HARMONIC:
            raise ConfigError(f"mag_cal: unknown calibration {mag_cal!r} "
                              f"(a calibration object or {ONLINE_HARMONIC!r})")
        if math.isnan(declination_rad):
            declination_rad = resolve_declination(log)[0]
        res = online_harmonic_log(log, declination_rad=declination_rad)
        return res.log, res.notes
    if isinstance(mag_cal, HarmonicCalibration):
        return apply_harmonic_to_log(log, mag_cal)
    import copy

    out = copy.copy(log)
    out.mag = MagStream(log.mag.t, apply_to_mag(mag_cal, log.mag.mag_b), log.mag.unit)
    return out, [f"magnetometer calibration applied: {type(mag_cal).__name__}"]


def calibrated_log(log, mag_cal):
    """A shallow copy of ``log`` with ``mag_cal`` applied (see :func:`apply_mag_cal`)."""
    return apply_mag_cal(log, mag_cal)[0]


def progress_chunks(n: int, progress, desc: str = "", chunk: int = 20000):
    """Index ranges for a batch kernel, with a tqdm bar (``progress=True``) or a callback."""
    bounds = list(range(0, n, chunk)) + [n]
    pairs = list(zip(bounds[:-1], bounds[1:]))
    if not progress:
        yield from pairs
        return
    if callable(progress):
        for k0, k1 in pairs:
            yield k0, k1
            progress(k1 / n)
        return
    from tqdm import tqdm

    with tqdm(total=n, desc=desc, unit="sample", unit_scale=True, leave=False) as bar:
        for k0, k1 in pairs:
            yield k0, k1
            bar.update(k1 - k0)
