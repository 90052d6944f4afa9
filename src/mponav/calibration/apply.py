"""A harmonic heading calibration (paper eq. 8-15) applied to magnetometer *vectors*.

The estimators consume magnetometer vectors, while the harmonic calibration corrects a
heading: ψ_c = ψ̂ + δψ(ψ̂).  Here each reading is turned into the vector whose
tilt-compensated heading is ψ_c: with a tilt estimate ``R_tilt = C_nb(roll, pitch, 0)``
(body → levelled frame), the levelled field is rotated about the vertical and rotated back::

    m_b' = R_tiltᵀ C_z(δψ)ᵀ R_tilt m_b,     C_z(a) = [[cos a, −sin a, 0], [sin a, cos a, 0], [0, 0, 1]]

A level reading of heading ψ is ``m_l = C_z(ψ)ᵀ m_n``, so ``C_z(δψ)ᵀ m_l = C_z(ψ + δψ)ᵀ m_n``:
the heading of ``m_b'`` under the same tilt is exactly ψ̂ + δψ(ψ̂) (tested).  The norm and
the dip of the reading are kept, so the estimators' disturbance checks see what they saw.
An error in the tilt estimate only tilts the axis of this small rotation.

Tilt estimate (:func:`tilt_from_imu`): roll and pitch from the accelerometer, low-passed
(first order, ``tau_s``), with the vehicle acceleration removed using the GPS speed: the
velocity is taken along the body x axis (cars, fixed-wing aircraft), so
``a_b = [d|v|/dt, ω_z |v|, −ω_y |v|]`` (ω from the gyro).  Without GPS velocity nothing is
removed and the notes say so.

Declination: the harmonic calibration maps *magnetic* headings to *magnetic* headings.
GPS course and reference headings are true bearings, so their reference pairs are built
with ``ψ_ref = course − declination`` (:func:`harmonic_pairs_from_log`), using the same
declination the estimator then adds back.  With an unknown declination (0) the constant
term A absorbs it and the estimator's true heading stays right.

The online version (:func:`online_harmonic_log`) is causal: a pair (measured heading,
course interpolated between two GPS fixes) becomes available at the later fix; the
sliding-window fit (:class:`~mponav.calibration.harmonic.OnlineHarmonicCalibrator`, with its
coverage and conditioning guards) is refreshed at every GPS fix and corrects only the
magnetometer samples after that fix.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.signal import filtfilt, lfilter

from mponav.calibration._errors import CalibrationError
from mponav.calibration.harmonic import (
    DEFAULT_MAX_GPS_GAP_S,
    HarmonicCalibration,
    OnlineHarmonicCalibrator,
    course_from_v_n,
    reference_pairs_from_gps,
)
from mponav.calibration.heading import magnetic_heading
from mponav.errors import MissingStreamError
from mponav.rotation import C_nb_from_euler, wrap_pi

__all__ = [
    "DEFAULT_MAX_ACCEL",
    "DEFAULT_MAX_COURSE_RATE",
    "DEFAULT_ONLINE_MIN_SPEED",
    "DEFAULT_ONLINE_WINDOW_S",
    "DEFAULT_TILT_TAU_S",
    "OnlineHarmonicResult",
    "TiltEstimate",
    "apply_harmonic_to_log",
    "harmonic_pairs_from_log",
    "harmonic_rotate",
    "measured_headings",
    "online_harmonic_log",
    "tilt_from_imu",
]

#: Time constant (s) of the accelerometer low-pass in the tilt estimate.
DEFAULT_TILT_TAU_S = 1.0
#: Sliding window (s) of the online calibration.
DEFAULT_ONLINE_WINDOW_S = 300.0
#: GPS speed (m/s) above which the course is used as the reference heading.
DEFAULT_ONLINE_MIN_SPEED = 3.0
#: Course change rate (rad/s, 5 °/s) above which a pair is left out: in turns the course
#: lags the heading, and sideslip grows.
DEFAULT_MAX_COURSE_RATE = math.radians(5.0)

#: Speed change rate (m/s²) above which the online fit leaves a pair out.
DEFAULT_MAX_ACCEL = 0.5


@dataclass(frozen=True)
class TiltEstimate:
    """Roll and pitch (rad) at times ``t`` and what the estimate used."""

    t: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    gps_compensated: bool
    causal: bool
    notes: tuple = ()


def _first_order_lowpass(x: np.ndarray, dt: float, tau_s: float, causal: bool) -> np.ndarray:
    a = dt / (tau_s + dt)
    b, den = np.array([a]), np.array([1.0, a - 1.0])
    if causal or len(x) < 10:
        zi = (1.0 - a) * x[0]  # start at the first sample, not at zero
        return lfilter(b, den, x, axis=0, zi=zi[None, :])[0]
    return filtfilt(b, den, x, axis=0, method="gust")


def _speed_and_rate(gps, t_imu, causal: bool, max_gap_s: float):
    """GPS speed and its time derivative at ``t_imu``; NaN where no fresh fix brackets."""
    v = gps.v_n
    ok = np.isfinite(gps.t) & np.isfinite(v).all(axis=1)
    tg, sg = gps.t[ok], np.linalg.norm(v[ok], axis=1)
    speed = np.full(t_imu.shape, np.nan)
    rate = np.full(t_imu.shape, np.nan)
    if tg.size < 2:
        return speed, rate
    k = np.searchsorted(tg, t_imu, side="right")
    if causal:
        # last fix at or before t (hold), rate from it and the fix before
        j = k - 1
        good = (j >= 1) & (t_imu - tg[np.clip(j, 0, None)] <= max_gap_s)
        j = np.clip(j, 1, tg.size - 1)
        dtf = tg[j] - tg[j - 1]
        good &= dtf <= max_gap_s
        speed[good] = sg[j][good]
        rate[good] = ((sg[j] - sg[j - 1]) / dtf)[good]
        return speed, rate
    lo = np.clip(k - 1, 0, tg.size - 2)
    hi = lo + 1
    dtf = tg[hi] - tg[lo]
    inside = (t_imu >= tg[0]) & (t_imu <= tg[-1]) & (dtf <= max_gap_s)
    w = np.clip((t_imu - tg[lo]) / dtf, 0.0, 1.0)
    speed[inside] = (sg[lo] + w * (sg[hi] - sg[lo]))[inside]
    rate[inside] = ((sg[hi] - sg[lo]) / dtf)[inside]
    return speed, rate


def tilt_from_imu(
    log,
    t_out=None,
    *,
    tau_s: float = DEFAULT_TILT_TAU_S,
    causal: bool = False,
    gps_compensation: bool = True,
    max_gps_gap_s: float = DEFAULT_MAX_GPS_GAP_S,
) -> TiltEstimate:
    """Roll and pitch (rad) from the accelerometer at times ``t_out`` (default: the
    magnetometer's), see the module docstring.

    ``causal=True`` uses only past samples (a forward filter, the last GPS fix held);
    otherwise a zero-phase filter and interpolated GPS speed.
    """
    if log.imu is None or len(log.imu) < 2:
        raise MissingStreamError("a tilt estimate needs an IMU stream with at least 2 samples")
    if not tau_s > 0:
        raise ValueError(f"tau_s must be > 0, got {tau_s}")
    if t_out is None:
        if log.mag is None:
            raise MissingStreamError("no magnetometer stream: give t_out")
        t_out = log.mag.t
    t_out = np.asarray(t_out, dtype=float).reshape(-1)
    t, gyr, acc = log.imu.t, log.imu.gyr_b, log.imu.acc_b
    notes = []
    a_b = np.zeros_like(acc)
    compensated = False
    gps = log.gps
    if gps_compensation and gps is not None and len(gps) and gps.has_velocity:
        speed, rate = _speed_and_rate(gps, t, causal, max_gps_gap_s)
        fresh = np.isfinite(speed)
        a_b[fresh, 0] = rate[fresh]
        a_b[fresh, 1] = gyr[fresh, 2] * speed[fresh]
        a_b[fresh, 2] = -gyr[fresh, 1] * speed[fresh]
        compensated = bool(fresh.any())
        if fresh.any() and np.count_nonzero(~fresh) > 0.1 * fresh.size:
            notes.append(f"tilt: no fresh GPS velocity for {np.count_nonzero(~fresh)} IMU "
                         "samples, vehicle acceleration not removed there")
    if not compensated:
        notes.append("tilt from the accelerometer without vehicle-acceleration compensation "
                     "(no GPS velocity)")
    # specific force minus vehicle acceleration = gravity reaction C_bn [0, 0, −g]
    g_b = acc - a_b
    dt = float(np.median(np.diff(t)))
    g_f = _first_order_lowpass(g_b, dt, tau_s, causal)
    g_o = np.column_stack([np.interp(t_out, t, g_f[:, i]) for i in range(3)])
    roll = np.arctan2(-g_o[:, 1], -g_o[:, 2])
    pitch = np.arctan2(g_o[:, 0], np.hypot(g_o[:, 1], g_o[:, 2]))
    return TiltEstimate(t_out, roll, pitch, compensated, causal, tuple(notes))


def harmonic_rotate(mag_b, roll, pitch, delta_psi) -> np.ndarray:
    """``m_b' = R_tiltᵀ C_z(δψ)ᵀ R_tilt m_b`` (module docstring): the reading whose
    tilt-compensated heading is the old one plus ``delta_psi`` (rad).  Shapes (N, 3), (N,)."""
    m = np.asarray(mag_b, dtype=float)
    if m.ndim != 2 or m.shape[1] != 3:
        raise ValueError(f"mag_b must have shape (N, 3), got {m.shape}")
    n = m.shape[0]
    r, p, d = (np.broadcast_to(np.asarray(x, dtype=float), (n,)) for x in (roll, pitch, delta_psi))
    out = m.copy()
    k = d != 0.0  # readings without a correction stay bit for bit what they were
    R_tilt = C_nb_from_euler(np.column_stack([r[k], p[k], np.zeros(np.count_nonzero(k))]))
    m_l = np.einsum("nij,nj->ni", R_tilt, m[k])  # body → levelled
    c, s = np.cos(d[k]), np.sin(d[k])
    m_l2 = np.column_stack([c * m_l[:, 0] + s * m_l[:, 1], -s * m_l[:, 0] + c * m_l[:, 1], m_l[:, 2]])
    out[k] = np.einsum("nji,nj->ni", R_tilt, m_l2)
    return out


def measured_headings(log, tilt: TiltEstimate | None = None, **tilt_options) -> tuple[np.ndarray, TiltEstimate]:
    """Tilt-compensated magnetic headings (rad) of the log's magnetometer samples."""
    if log.mag is None or not len(log.mag):
        raise MissingStreamError("the log has no magnetometer samples")
    if tilt is None:
        tilt = tilt_from_imu(log, log.mag.t, **tilt_options)
    return np.asarray(magnetic_heading(log.mag.mag_b, tilt.roll, tilt.pitch), float), tilt


def _known_heading_pairs(t_mag, psi_meas, headings, half_window_s):
    t_k, psi_k = headings
    t_k, psi_k = np.asarray(t_k, float), np.asarray(psi_k, float)
    pm, pr, tt = [], [], []
    for tk, pk in zip(t_k, psi_k):
        sel = np.abs(t_mag - tk) <= half_window_s
        pm.append(psi_meas[sel])
        pr.append(np.full(np.count_nonzero(sel), pk))
        tt.append(t_mag[sel])
    if not pm:
        return np.empty(0), np.empty(0), np.empty(0)
    return np.concatenate(tt), np.concatenate(pm), np.concatenate(pr)


def harmonic_pairs_from_log(
    log,
    reference: str = "gps-course",
    *,
    declination_rad: float = 0.0,
    headings=None,
    headings_magnetic: bool = False,
    min_speed: float = DEFAULT_ONLINE_MIN_SPEED,
    max_course_rate: float | None = DEFAULT_MAX_COURSE_RATE,
    half_window_s: float = 0.5,
    tilt: TiltEstimate | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, TiltEstimate]:
    """Pairs ``(t, ψ_meas, ψ_ref)`` of magnetic headings (rad) for a harmonic fit.

    ``reference``: ``"gps-course"`` (course over ground above ``min_speed`` m/s, turns faster
    than ``max_course_rate`` rad/s left out), ``"reference"`` (the log's reference attitude
    yaw, interpolated onto the magnetometer times), or ``"known-headings"`` (``headings`` =
    ``(t, ψ)`` arrays in s/rad; every magnetometer sample within ``half_window_s`` of a
    ``t`` pairs with that heading).  True reference headings have ``declination_rad``
    removed; ``headings_magnetic=True`` says the known headings are magnetic already.
    """
    psi_meas, tilt = measured_headings(log, tilt)
    t_mag = log.mag.t
    if reference == "gps-course":
        if log.gps is None or not len(log.gps) or not log.gps.has_velocity:
            raise MissingStreamError("reference 'gps-course' needs GPS velocity in the log")
        course, speed = course_from_v_n(log.gps.v_n)
        pairs = reference_pairs_from_gps(t_mag, psi_meas, log.gps.t, course, speed,
                                         min_speed=min_speed, max_yaw_rate=max_course_rate)
        t, pm, pr = pairs.t, pairs.psi_meas, pairs.psi_ref
        pr = wrap_pi(pr - declination_rad)
    elif reference == "reference":
        ref = log.reference
        if ref is None or not len(ref):
            raise MissingStreamError("reference 'reference' needs a reference attitude in the log")
        yaw = ref.euler()[:, 2]
        ok = np.isfinite(yaw) & ref.valid
        if np.count_nonzero(ok) < 2:
            raise CalibrationError("the reference attitude has fewer than 2 valid samples")
        yu = np.unwrap(yaw[ok])
        inside = (t_mag >= ref.t[ok][0]) & (t_mag <= ref.t[ok][-1])
        t, pm = t_mag[inside], psi_meas[inside]
        pr = wrap_pi(np.interp(t, ref.t[ok], yu) - declination_rad)
    elif reference == "known-headings":
        if headings is None:
            raise ValueError("reference 'known-headings' needs headings=(t, psi)")
        t, pm, pr = _known_heading_pairs(t_mag, psi_meas, headings, half_window_s)
        if not headings_magnetic:
            pr = wrap_pi(pr - declination_rad)
    else:
        raise ValueError(f"reference must be 'gps-course', 'reference' or 'known-headings', got {reference!r}")
    return t, pm, pr, tilt


def _with_mag(log, mag_b):
    from mponav.log import MagStream

    out = copy.copy(log)
    out.mag = MagStream(log.mag.t, mag_b, log.mag.unit)
    return out


def apply_harmonic_to_log(log, cal: HarmonicCalibration, *, tilt: TiltEstimate | None = None,
                          **tilt_options):
    """A shallow copy of ``log`` whose magnetometer readings carry the harmonic correction
    (module docstring); the log itself is left as it was.  Returns ``(log, notes)``."""
    if not isinstance(cal, HarmonicCalibration):
        raise TypeError(f"cal must be a HarmonicCalibration, got {type(cal).__name__}")
    if log.mag is None or not len(log.mag):
        return log, ["harmonic calibration has no effect: the log has no magnetometer"]
    psi, tilt = measured_headings(log, tilt, **tilt_options)
    delta = np.asarray(cal.correction(psi), dtype=float)
    delta = np.where(np.isfinite(delta), delta, 0.0)  # undefined heading: reading unchanged
    out = _with_mag(log, harmonic_rotate(log.mag.mag_b, tilt.roll, tilt.pitch, delta))
    largest = math.degrees(float(np.max(np.abs(delta))))
    note = f"harmonic heading calibration applied to the magnetometer vectors (|δψ| up to {largest:.1f}°)"
    notes = [note]
    return out, notes + list(tilt.notes)


@dataclass
class OnlineHarmonicResult:
    """What :func:`online_harmonic_log` did.

    ``updates_ok``/``updates_held``/``updates_none``: refits at GPS fixes that were
    accepted / refused with a previous fit kept / refused with no fit yet;
    ``first_fit_t``: time (s) of the first accepted fit (NaN: never); ``n_corrected``:
    magnetometer samples corrected; ``calibration``: the last good fit; ``last_reason``:
    the last refusal's reason ("" if none).
    """

    log: object
    calibration: HarmonicCalibration | None
    updates_ok: int = 0
    updates_held: int = 0
    updates_none: int = 0
    first_fit_t: float = float("nan")
    n_pairs: int = 0
    n_corrected: int = 0
    n_mag: int = 0
    last_reason: str = ""
    notes: list = field(default_factory=list)


def online_harmonic_log(
    log,
    *,
    window_s: float = DEFAULT_ONLINE_WINDOW_S,
    min_speed: float = DEFAULT_ONLINE_MIN_SPEED,
    max_course_rate: float | None = DEFAULT_MAX_COURSE_RATE,
    max_accel: float | None = DEFAULT_MAX_ACCEL,
    declination_rad: float = 0.0,
    tau_s: float = DEFAULT_TILT_TAU_S,
    calibrator: OnlineHarmonicCalibrator | None = None,
) -> OnlineHarmonicResult:
    """Causal online harmonic calibration from GPS course (module docstring).

    Pairs are taken above ``min_speed`` (m/s), with the course turning slower than
    ``max_course_rate`` (rad/s) and the speed changing slower than ``max_accel`` (m/s²)
    between the two bracketing fixes (None: no limit).  The sliding window holds the pairs
    of the last ``window_s`` seconds; ``calibrator`` replaces the default
    :class:`OnlineHarmonicCalibrator` (its guards, e.g. a different ``min_coverage_rad``).
    Samples before the first accepted fit are left unchanged, bit for bit.
    """
    if log.mag is None or not len(log.mag):
        why = "online harmonic calibration has no effect: the log has no magnetometer"
        return OnlineHarmonicResult(log, None, notes=[why])
    if log.gps is None or not len(log.gps) or not log.gps.has_velocity:
        why = ("online harmonic calibration impossible: no GPS velocity (course) in the log; "
               "magnetometer left uncalibrated")
        return OnlineHarmonicResult(log, None, n_mag=len(log.mag), notes=[why])
    cal_online = calibrator or OnlineHarmonicCalibrator(window_s)
    tilt = tilt_from_imu(log, log.mag.t, tau_s=tau_s, causal=True)
    psi, _ = measured_headings(log, tilt)
    t_mag = log.mag.t
    gps_ok = np.isfinite(log.gps.t) & np.isfinite(log.gps.v_n).all(axis=1)
    tg = log.gps.t[gps_ok]
    course, speed = course_from_v_n(log.gps.v_n[gps_ok])
    pairs = reference_pairs_from_gps(t_mag, psi, tg, course, speed, min_speed=min_speed,
                                     max_yaw_rate=max_course_rate)
    # a pair exists once the later of its two bracketing fixes has arrived
    hi = np.searchsorted(tg, pairs.t, side="right")
    keep = hi < tg.size  # a pair at the last fix itself waits for a fix that never comes
    hi = np.clip(hi, 1, tg.size - 1)
    avail = tg[hi]
    if max_accel is not None:
        # the causal tilt lags speed changes (last fix held), which tilts the measured
        # heading: leave pairs taken while the speed changes out of the fit
        keep &= np.abs(speed[hi] - speed[hi - 1]) / (tg[hi] - tg[hi - 1]) <= max_accel
    p_t, p_meas, avail = pairs.t[keep], pairs.psi_meas[keep], avail[keep]
    pr_mag = wrap_pi(pairs.psi_ref[keep] - declination_rad)
    # magnetometer samples in (tg[k], tg[k+1]] get the fit made at fix k
    first_after = np.searchsorted(t_mag, tg, side="right")
    last_until = np.append(first_after[1:], t_mag.size)
    res = OnlineHarmonicResult(log, None, n_pairs=int(p_t.size), n_mag=len(t_mag))
    delta = np.zeros(t_mag.size)
    i_pair = 0
    current: HarmonicCalibration | None = None
    for k, t_fix in enumerate(tg):
        j = i_pair + int(np.searchsorted(avail[i_pair:], t_fix, side="right"))
        if j > i_pair:
            cal_online.update(p_meas[i_pair:j], pr_mag[i_pair:j], p_t[i_pair:j])
            i_pair = j
            st = cal_online.current()
            if st.status == "ok":
                res.updates_ok += 1
                if current is None:
                    res.first_fit_t = float(t_fix)
            elif st.status == "held":
                res.updates_held += 1
                res.last_reason = st.reason
            else:
                res.updates_none += 1
                res.last_reason = st.reason
            current = st.calibration
        if current is not None:
            sel = slice(first_after[k], last_until[k])
            delta[sel] = current.correction(psi[sel])
    delta = np.where(np.isfinite(delta), delta, 0.0)
    res.calibration = current
    res.n_corrected = int(np.count_nonzero(delta))
    res.log = _with_mag(log, harmonic_rotate(log.mag.mag_b, tilt.roll, tilt.pitch, delta))
    if current is None:
        res.notes.append(
            f"online harmonic calibration never fitted ({res.updates_none} refits refused, "
            f"{res.n_pairs} GPS-course pairs above {min_speed:g} m/s); magnetometer left "
            f"uncalibrated. Last reason: {res.last_reason}")
    else:
        res.notes.append(
            f"online harmonic calibration from GPS course: first fit at t = "
            f"{res.first_fit_t:.1f} s, {res.updates_ok} refits accepted, {res.updates_held} "
            f"held (previous fit kept), {res.updates_none} refused before the first fit; "
            f"{res.n_corrected} of {res.n_mag} magnetometer samples corrected")
        if res.last_reason:
            res.notes.append(f"online harmonic calibration, last refusal: {res.last_reason}")
    res.notes.extend(tilt.notes)
    return res
