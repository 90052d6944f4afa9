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
(first order, ``tau_s``), with the vehicle acceleration removed using the GPS velocity.
``compensation="speed-gyro"`` (default): the velocity is taken along the body x axis (cars,
fixed-wing aircraft), so ``a_b = [d|v|/dt, ω_z |v|, −ω_y |v|]`` (the speed differenced,
ω from the gyro).  ``compensation="gps-acceleration"``: the GPS velocity differenced
(central differences at the fixes, interpolated), resolved along and across the direction
of travel, ``a_l = [a·v̂, a·(right of v̂), 0]`` in the levelled frame whose x axis is the
course, and rotated into the body with the tilt of the previous pass (two passes; the
vertical acceleration does not tilt gravity's direction and is left out).  Both assume the
vehicle drives forward without sideslip.  Measured: on the simulated city drive the
harmonic fit with "speed-gyro" gives a held-out heading error of 0.70° against 0.87°; on
the NEU car (9 m circles, 1 Hz GPS whose velocity is itself a 2 s position difference) the
roll error in the laps against the VN-100's roll is 1.2° (std) against 1.7°, so the
speed-gyro form is the default.  Without GPS velocity nothing is removed and the notes say
so.

Pairs from GPS course for the offline fit (:func:`gps_course_pairs`, used by
:func:`harmonic_pairs_from_log` and ``mponav calibrate --method harmonic``): the samples in
turns are used, which a city drive needs (its straight legs point four ways, 90° apart,
where the 2ψ terms are not determined).  The measured heading is tilt-compensated with the
GPS-compensated tilt above; the reference is the course of the GPS velocity (no lag, unlike
a course from position differences) at or above a speed threshold (course is noise when
slow); between two fixes it follows the gyro heading (:func:`gyro_heading`), anchored to
the course at both.  Left out, with notes: runs of fixes driven backwards
(:func:`reversing_fixes`, where the course is the heading + 180°: the accelerometer's
centripetal and longitudinal accelerations have the opposite sign to the GPS/gyro
prediction), fix intervals whose course change differs from the gyro's by more than 15°
(skid, crabbing, course noise), and, on request, turns faster than ``max_course_rate``.
A GPS clock offset against the IMU (the course running ahead of or behind the gyro in
turns) is estimated from the turns (:func:`estimate_gps_time_offset`); ``gps_time_offset_s``
shifts the GPS times (``"auto"``: the estimate, when determined and ≥ 0.25 s), otherwise a
note reports a large one.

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
from typing import NamedTuple

import numpy as np
from scipy.signal import filtfilt, lfilter

from mponav.calibration._errors import CalibrationError
from mponav.calibration.harmonic import (
    DEFAULT_MAX_GPS_GAP_S,
    HarmonicCalibration,
    OnlineHarmonicCalibrator,
    ReferencePairs,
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
    "DEFAULT_MAX_GPS_TIME_OFFSET_S",
    "DEFAULT_TILT_TAU_S",
    "MIN_DIRECTION_EXCITATION",
    "MIN_GPS_TIME_OFFSET_S",
    "TILT_COMPENSATIONS",
    "GpsCoursePairs",
    "GpsTimeOffset",
    "OnlineHarmonicResult",
    "TiltEstimate",
    "apply_harmonic_to_log",
    "estimate_gps_time_offset",
    "gps_course_pairs",
    "gyro_heading",
    "harmonic_pairs_from_log",
    "harmonic_rotate",
    "measured_headings",
    "online_harmonic_log",
    "reversing_fixes",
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
#: Vehicle-acceleration models of the tilt estimate (:func:`tilt_from_imu`).
TILT_COMPENSATIONS = ("speed-gyro", "gps-acceleration")
#: GPS speed (m/s) below which the horizontal GPS acceleration is not resolved along/across
#: the direction of travel (no direction: nothing removed there).
MIN_SPEED_DIRECTION = 0.05
#: Smallest RMS predicted acceleration (m/s²) of a run of fixes for
#: :func:`reversing_fixes` to tell forward from backwards.
MIN_DIRECTION_EXCITATION = 0.3
#: Search range (s) of :func:`estimate_gps_time_offset`.
DEFAULT_MAX_GPS_TIME_OFFSET_S = 10.0
#: Smallest GPS time offset (s) that ``gps_time_offset_s="auto"`` applies (and notes).
MIN_GPS_TIME_OFFSET_S = 0.25
#: Gyro heading change (rad, 180°) the GPS time offset estimate needs.
MIN_OFFSET_TURN_RAD = math.pi
#: Fewest moving GPS fixes for the GPS time offset estimate.
MIN_SAMPLES_OFFSET = 10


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
    compensation: str = "speed-gyro",
) -> TiltEstimate:
    """Roll and pitch (rad) from the accelerometer at times ``t_out`` (default: the
    magnetometer's), see the module docstring.

    ``causal=True`` uses only past samples (a forward filter, the last GPS fix held);
    otherwise a zero-phase filter and interpolated GPS speed.  ``compensation``:
    ``"speed-gyro"`` (``a_b = [d|v|/dt, ω_z |v|, −ω_y |v|]``) or ``"gps-acceleration"``
    (the GPS velocity differenced, resolved along and across the course; module docstring).
    """
    if log.imu is None or len(log.imu) < 2:
        raise MissingStreamError("a tilt estimate needs an IMU stream with at least 2 samples")
    if not tau_s > 0:
        raise ValueError(f"tau_s must be > 0, got {tau_s}")
    if compensation not in TILT_COMPENSATIONS:
        raise ValueError(f"compensation must be one of {TILT_COMPENSATIONS}, got {compensation!r}")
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
    dt = float(np.median(np.diff(t)))
    a_l = None
    if gps_compensation and gps is not None and len(gps) and gps.has_velocity:
        if compensation == "speed-gyro":
            speed, rate = _speed_and_rate(gps, t, causal, max_gps_gap_s)
            fresh = np.isfinite(speed)
            a_b[fresh, 0] = rate[fresh]
            a_b[fresh, 1] = gyr[fresh, 2] * speed[fresh]
            a_b[fresh, 2] = -gyr[fresh, 1] * speed[fresh]
        else:
            a_l = _gps_acceleration_along_across(gps, t, causal, max_gps_gap_s)
            fresh = np.isfinite(a_l[:, 0])
            a_l[~fresh] = 0.0
        compensated = bool(fresh.any())
        if fresh.any() and np.count_nonzero(~fresh) > 0.1 * fresh.size:
            notes.append(f"tilt: no fresh GPS velocity for {np.count_nonzero(~fresh)} IMU "
                         "samples, vehicle acceleration not removed there")
    if not compensated:
        notes.append("tilt from the accelerometer without vehicle-acceleration compensation "
                     "(no GPS velocity)")

    def gravity(a_body):
        # specific force minus vehicle acceleration = gravity reaction C_bn [0, 0, −g]
        return _first_order_lowpass(acc - a_body, dt, tau_s, causal)

    g_f = gravity(a_b)
    if a_l is not None and compensated:
        # a_l is in the levelled frame whose x axis is the course: a_b = R_tiltᵀ a_l, with the
        # tilt from the previous pass (two passes: the tilt enters only to second order)
        for _ in range(2):
            g_f = gravity(np.einsum("nji,nj->ni", _levelling(g_f), a_l))
    g_o = np.column_stack([np.interp(t_out, t, g_f[:, i]) for i in range(3)])
    roll = np.arctan2(-g_o[:, 1], -g_o[:, 2])
    pitch = np.arctan2(g_o[:, 0], np.hypot(g_o[:, 1], g_o[:, 2]))
    return TiltEstimate(t_out, roll, pitch, compensated, causal, tuple(notes))


def _levelling(g_b: np.ndarray) -> np.ndarray:
    """R_tilt = C_nb(roll, pitch, 0) (body → levelled) from gravity reactions ``g_b`` (N, 3)."""
    roll = np.arctan2(-g_b[:, 1], -g_b[:, 2])
    pitch = np.arctan2(g_b[:, 0], np.hypot(g_b[:, 1], g_b[:, 2]))
    return C_nb_from_euler(np.column_stack([roll, pitch, np.zeros_like(roll)]))


def _gps_acceleration_along_across(gps, t_imu, causal: bool, max_gap_s: float) -> np.ndarray:
    """Horizontal vehicle acceleration from the GPS velocity differenced, resolved along and
    across (to the right of) the direction of travel: ``[a_along, a_cross, 0]`` (N, 3) at
    ``t_imu``, NaN where no fresh fixes bracket (causal: no recent fix pair)."""
    ok = np.isfinite(gps.t) & np.isfinite(gps.v_n[:, :2]).all(axis=1)
    tg, v = gps.t[ok], gps.v_n[ok][:, :2]
    out = np.full((t_imu.size, 3), np.nan)
    if tg.size < 2:
        return out
    dtg = np.diff(tg)
    a_int = np.diff(v, axis=0) / dtg[:, None]  # acceleration over each fix interval
    int_ok = dtg <= max_gap_s
    k = np.searchsorted(tg, t_imu, side="right")
    if causal:
        # the last fix at or before t and the interval that ends at it (held)
        j = np.clip(k - 1, 1, tg.size - 1)
        good = (k - 1 >= 1) & int_ok[j - 1] & (t_imu - tg[np.clip(k - 1, 0, None)] <= max_gap_s)
        v_t, a_t = v[j], a_int[j - 1]
    else:
        # central differences at the fixes (one-sided next to a gap or an end), then
        # linear interpolation between the two bracketing fixes
        a_fix = np.full((tg.size, 2), np.nan)
        left = np.r_[False, int_ok]   # interval ending at fix i is usable
        right = np.r_[int_ok, False]  # interval starting at fix i is usable
        both = left & right
        idx = np.flatnonzero(both)
        a_fix[idx] = (v[idx + 1] - v[idx - 1]) / (tg[idx + 1] - tg[idx - 1])[:, None]
        only_l = left & ~right
        a_fix[only_l] = a_int[np.flatnonzero(only_l) - 1]
        only_r = right & ~left
        a_fix[only_r] = a_int[np.flatnonzero(only_r)]
        lo = np.clip(k - 1, 0, tg.size - 2)
        hi = lo + 1
        good = (t_imu >= tg[0]) & (t_imu <= tg[-1]) & int_ok[lo]
        w = np.clip((t_imu - tg[lo]) / dtg[lo], 0.0, 1.0)[:, None]
        v_t = v[lo] + w * (v[hi] - v[lo])
        a_t = a_fix[lo] + w * (a_fix[hi] - a_fix[lo])
        good &= np.isfinite(a_t).all(axis=1)
    s = np.hypot(v_t[:, 0], v_t[:, 1])
    moving = s > MIN_SPEED_DIRECTION
    u = np.zeros_like(v_t)
    u[moving] = v_t[moving] / s[moving, None]
    along = a_t[:, 0] * u[:, 0] + a_t[:, 1] * u[:, 1]
    across = -a_t[:, 0] * u[:, 1] + a_t[:, 1] * u[:, 0]  # right of the track: [−u_E, u_N]
    out[good, 0] = along[good]
    out[good, 1] = across[good]
    out[good, 2] = 0.0
    return out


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


def gyro_heading(log, tilt: TiltEstimate | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(t, ψ_gyro)``: the heading integrated from the gyro (rad, starting at 0, continuous)
    at the IMU times, as the Euler yaw rate ``(sin φ ω_y + cos φ ω_z) / cos θ`` with the
    tilt estimate ``tilt`` (at the IMU times; default :func:`tilt_from_imu` there)."""
    if log.imu is None or len(log.imu) < 2:
        raise MissingStreamError("a gyro heading needs an IMU stream with at least 2 samples")
    t, gyr = log.imu.t, log.imu.gyr_b
    if tilt is None:
        tilt = tilt_from_imu(log, t)
    roll = np.interp(t, tilt.t, tilt.roll)
    pitch = np.interp(t, tilt.t, tilt.pitch)
    rate = (np.sin(roll) * gyr[:, 1] + np.cos(roll) * gyr[:, 2]) / np.cos(pitch)
    rate = np.where(np.isfinite(rate), rate, 0.0)
    psi = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(t))])
    return t, psi


def _moving_runs(tg, speed, min_speed, max_gap_s):
    """Index ranges [a, b) of consecutive fixes at or above ``min_speed``, no gap > max."""
    runs, a = [], None
    for i in range(tg.size):
        fast = speed[i] >= min_speed
        joined = a is not None and tg[i] - tg[i - 1] <= max_gap_s
        if fast and not joined:
            if a is not None:
                runs.append((a, i))
            a = i
        elif not fast and a is not None:
            runs.append((a, i))
            a = None
    if a is not None:
        runs.append((a, tg.size))
    return runs


def reversing_fixes(log, tg, v_n, *, min_speed: float, max_gps_gap_s: float = DEFAULT_MAX_GPS_GAP_S,
                    min_excitation: float = MIN_DIRECTION_EXCITATION):
    """Which GPS fixes were taken while the vehicle drove backwards (course = heading + π).

    Within a run of fixes at or above ``min_speed`` the direction of travel cannot change
    (it would pass through zero speed).  Driving forward, the accelerometer sees the
    centripetal acceleration ``f_y ≈ +|v| ψ'`` (FRD, ψ' from the gyro) and the speed changes
    ``f_x − mean ≈ d|v|/dt − mean``; driving backwards both change sign.  The run's slope
    ``Σ f·x / Σ x²`` over the two (x the GPS/gyro prediction) is about +1 forward and −1
    backwards; a run is marked reversing when the slope is negative and the excitation
    ``√(Σ x² / n)`` is at least ``min_excitation`` (m/s²; straight at constant speed cannot
    tell, and is taken as forward).  Returns ``(reversing (bool per fix), [(t0, t1), ...])``.
    """
    tg = np.asarray(tg, dtype=float)
    speed = np.hypot(v_n[:, 0], v_n[:, 1])
    rev = np.zeros(tg.size, dtype=bool)
    spans = []
    if log.imu is None or len(log.imu) < 2 or tg.size < 2:
        return rev, spans
    t, gyr, acc = log.imu.t, log.imu.gyr_b, log.imu.acc_b
    for a, b in _moving_runs(tg, speed, min_speed, max_gps_gap_s):
        if b - a < 2:
            continue
        sel = (t >= tg[a]) & (t <= tg[b - 1])
        if np.count_nonzero(sel) < 10:
            continue
        ts = t[sel]
        s = np.interp(ts, tg[a:b], speed[a:b])
        k = np.clip(np.searchsorted(tg[a:b], ts, side="right") - 1, 0, b - a - 2)
        sdot = np.diff(speed[a:b])[k] / np.diff(tg[a:b])[k]
        x_lat = s * gyr[sel, 2]
        x_lon = sdot - sdot.mean()
        y_lat = acc[sel, 1]
        y_lon = acc[sel, 0] - acc[sel, 0].mean()
        den = float(np.sum(x_lat**2) + np.sum(x_lon**2))
        if not den > 0:
            continue
        slope = float(np.sum(x_lat * y_lat) + np.sum(x_lon * y_lon)) / den
        if np.sqrt(den / ts.size) >= min_excitation and slope < 0:
            rev[a:b] = True
            spans.append((float(tg[a]), float(tg[b - 1])))
    return rev, spans


class GpsTimeOffset(NamedTuple):
    """What :func:`estimate_gps_time_offset` found.

    ``offset_s``: add it to the GPS times to put them on the IMU clock (positive: the GPS
    course runs ahead of the gyro heading); ``rms_rad`` / ``rms_zero_rad``: RMS difference
    between the course change and the gyro heading change over the fix intervals, with /
    without the shift; ``turned_rad``: the gyro heading change over those intervals;
    ``determined``: enough turning (:data:`MIN_OFFSET_TURN_RAD`), a minimum inside the
    search range, and a sharp one (shifting by 1 s more or less raises the RMS by half).
    """

    offset_s: float
    rms_rad: float
    rms_zero_rad: float
    turned_rad: float
    determined: bool


def estimate_gps_time_offset(
    log,
    *,
    min_speed: float = DEFAULT_ONLINE_MIN_SPEED,
    max_offset_s: float = DEFAULT_MAX_GPS_TIME_OFFSET_S,
    step_s: float = 0.05,
    max_gps_gap_s: float = DEFAULT_MAX_GPS_GAP_S,
    heading=None,
) -> GpsTimeOffset:
    """Offset between the GPS clock and the IMU clock, from the turns.

    Over each interval between two consecutive fixes at or above ``min_speed`` the course
    changes as the heading does (a constant sideslip or the gyro's drift add little); with
    the GPS times shifted by τ the gyro heading change (:func:`gyro_heading`, or
    ``heading = (t, ψ)``) over ``[t_k + τ, t_k+1 + τ]`` is compared with the course change,
    and the τ (``|τ| <= max_offset_s``, grid ``step_s``) with the smallest RMS difference is
    returned.  Turns entered and left determine τ; straight driving or one steady circle do
    not (``determined`` False).
    """
    nan = float("nan")
    undetermined = GpsTimeOffset(0.0, nan, nan, 0.0, False)
    if log.gps is None or not len(log.gps) or log.imu is None or len(log.imu) < 2:
        return undetermined
    ok = np.isfinite(log.gps.t) & np.isfinite(log.gps.v_n[:, :2]).all(axis=1)
    tg = log.gps.t[ok]
    course, speed = course_from_v_n(log.gps.v_n[ok])
    if tg.size < 2:
        return undetermined
    use = (speed[:-1] >= min_speed) & (speed[1:] >= min_speed) & (np.diff(tg) <= max_gps_gap_s)
    if np.count_nonzero(use) < MIN_SAMPLES_OFFSET:
        return undetermined
    t0, t1 = tg[:-1][use], tg[1:][use]
    dcourse = wrap_pi(course[1:] - course[:-1])[use]
    if heading is None:
        heading = gyro_heading(log, tilt_from_imu(log, log.imu.t))
    th, psi = heading
    n_steps = int(round(max_offset_s / step_s))
    taus = step_s * np.arange(-n_steps, n_steps + 1)
    rms = np.full(taus.size, np.inf)
    for i, tau in enumerate(taus):
        sel = (t0 + tau >= th[0]) & (t1 + tau <= th[-1])
        if np.count_nonzero(sel) < MIN_SAMPLES_OFFSET:
            continue
        dg = np.interp(t1[sel] + tau, th, psi) - np.interp(t0[sel] + tau, th, psi)
        rms[i] = float(np.sqrt(np.mean(wrap_pi(dcourse[sel] - dg) ** 2)))
    if not np.isfinite(rms).any():
        return undetermined
    j = int(np.argmin(rms))
    i0 = n_steps  # tau = 0
    dg0 = np.interp(t1, th, psi) - np.interp(t0, th, psi)
    inside0 = (t0 >= th[0]) & (t1 <= th[-1])
    turned = float(np.sum(np.abs(dg0[inside0])))
    one_s = int(round(1.0 / step_s))
    sharp = all(rms[k] >= 1.5 * rms[j] for k in (j - one_s, j + one_s) if 0 <= k < taus.size)
    determined = bool(0 < j < taus.size - 1 and turned >= MIN_OFFSET_TURN_RAD and sharp)
    return GpsTimeOffset(float(round(taus[j], 6)), float(rms[j]), float(rms[i0]), turned,
                         determined)


def _shift_gps(log, offset_s: float):
    from mponav.log import GpsStream

    out = copy.copy(log)
    g = log.gps
    out.gps = GpsStream(g.t + offset_s, g.lat, g.lon, g.alt, g.v_n, dict(g.extra))
    return out


class GpsCoursePairs(NamedTuple):
    """What :func:`gps_course_pairs` returns: the pairs (course a true bearing), the tilt at
    the magnetometer times, the GPS time offset applied (s), its estimate and the notes."""

    pairs: ReferencePairs
    tilt: TiltEstimate
    gps_time_offset_s: float
    offset_estimate: GpsTimeOffset
    notes: list


def gps_course_pairs(
    log,
    *,
    min_speed: float = DEFAULT_ONLINE_MIN_SPEED,
    max_course_rate: float | None = None,
    max_gps_gap_s: float = DEFAULT_MAX_GPS_GAP_S,
    tilt: TiltEstimate | None = None,
    tau_s: float = DEFAULT_TILT_TAU_S,
    compensation: str = "speed-gyro",
    gps_time_offset_s: float | str = 0.0,
) -> GpsCoursePairs:
    """Pairs (measured magnetic heading, GPS course) for the offline harmonic fit, with the
    samples in turns (module docstring).

    * GPS times: ``gps_time_offset_s`` (s) is added to them first; ``"auto"`` applies
      :func:`estimate_gps_time_offset` when it is determined and at least
      :data:`MIN_GPS_TIME_OFFSET_S`.  The offset is estimated in any case, and a note says
      when the GPS course seems to run off the gyro clock by more than that.
    * Tilt (at the magnetometer times, unless ``tilt`` is given): the accelerometer with the
      vehicle acceleration from the GPS velocity removed (:func:`tilt_from_imu`,
      ``compensation``), so samples in turns are not tilted by the centripetal acceleration.
    * Reference: the course from the GPS velocity (no lag, unlike a course from position
      differences) at or above ``min_speed`` m/s (the course is noise when slow); between
      two fixes it follows the gyro heading, anchored to the course at both
      (:func:`~mponav.calibration.harmonic.reference_pairs_from_gps`).
    * Left out: runs of fixes driven backwards (:func:`reversing_fixes`: their course is
      the heading + 180°), fix intervals whose course turned more than 15° differently from
      the gyro, and, if ``max_course_rate`` (rad/s) is given, turns faster than that (the
      online calibration's choice; None: turns used).  The notes say what was left out.
    """
    if log.gps is None or not len(log.gps) or not log.gps.has_velocity:
        raise MissingStreamError("reference 'gps-course' needs GPS velocity in the log")
    if log.mag is None or not len(log.mag):
        raise MissingStreamError("the log has no magnetometer samples")
    if log.imu is None or len(log.imu) < 2:
        raise MissingStreamError("reference 'gps-course' needs an IMU stream (tilt, gyro heading)")
    notes = []
    t_start = float(log.imu.t[0])
    heading0 = gyro_heading(log, tilt_from_imu(log, log.imu.t, tau_s=tau_s,
                                               compensation=compensation))
    est = estimate_gps_time_offset(log, min_speed=min_speed, heading=heading0)
    if isinstance(gps_time_offset_s, str):
        if gps_time_offset_s != "auto":
            raise ValueError(
                f"gps_time_offset_s must be a number or 'auto', got {gps_time_offset_s!r}")
        use = est.determined and abs(est.offset_s) >= MIN_GPS_TIME_OFFSET_S
        offset = est.offset_s if use else 0.0
    else:
        offset = float(gps_time_offset_s)
        if not math.isfinite(offset):
            raise ValueError(f"gps_time_offset_s must be finite, got {gps_time_offset_s!r}")
    if offset != 0.0:
        log = _shift_gps(log, offset)
        if tilt is not None:
            notes.append("tilt given by the caller: it was estimated with the unshifted GPS times")
        how = ("estimated from the turns" if gps_time_offset_s == "auto" else "as given")
        notes.append(
            f"GPS times shifted by {offset:+.2f} s onto the IMU clock ({how}; course change minus "
            f"gyro heading change per fix interval: RMS {math.degrees(est.rms_zero_rad):.1f}° "
            f"unshifted, {math.degrees(est.rms_rad):.1f}° at the best shift "
            f"{est.offset_s:+.2f} s, over {math.degrees(est.turned_rad):.0f}° of turning)")
        heading = gyro_heading(log, tilt_from_imu(log, log.imu.t, tau_s=tau_s,
                                                  compensation=compensation))
    else:
        heading = heading0
        if est.determined and abs(est.offset_s) >= MIN_GPS_TIME_OFFSET_S:
            notes.append(
                f"the GPS course runs {est.offset_s:+.2f} s off the gyro heading (course change "
                f"minus gyro change per fix interval: RMS {math.degrees(est.rms_zero_rad):.1f}° "
                f"as stamped, {math.degrees(est.rms_rad):.1f}° shifted, over "
                f"{math.degrees(est.turned_rad):.0f}° of turning): the GPS and IMU clocks "
                "disagree; shift the GPS times (gps_time_offset_s='auto', CLI "
                "--gps-time-offset auto) or the pairs in turns are wrong")
    if tilt is None:
        tilt = tilt_from_imu(log, log.mag.t, tau_s=tau_s, compensation=compensation)
    psi_meas = measured_headings(log, tilt)[0]
    ok = np.isfinite(log.gps.t) & np.isfinite(log.gps.v_n[:, :2]).all(axis=1)
    tg, v = log.gps.t[ok], log.gps.v_n[ok]
    course, speed = course_from_v_n(v)
    rev, spans = reversing_fixes(log, tg, v, min_speed=min_speed, max_gps_gap_s=max_gps_gap_s)
    if spans:
        where = ", ".join(f"{a - t_start:.1f}-{b - t_start:.1f} s" for a, b in spans)
        notes.append(f"GPS course not used as heading at {int(rev.sum())} fixes where the "
                     f"vehicle drove backwards (t = {where} from the log start): the course "
                     "there is the heading + 180°")
    pairs = reference_pairs_from_gps(log.mag.t, psi_meas, tg, course, speed, min_speed=min_speed,
                                     max_gps_gap_s=max_gps_gap_s, max_yaw_rate=max_course_rate,
                                     fix_ok=~rev, gyro_heading=heading)
    if pairs.n_not_heading:
        notes.append(f"{pairs.n_not_heading} magnetometer samples above {min_speed:g} m/s left "
                     "out where the GPS course is not the heading (reversing, or the course "
                     "turning more than 15° differently from the gyro between two fixes)")
    return GpsCoursePairs(pairs, tilt, offset, est, notes)


def harmonic_pairs_from_log(
    log,
    reference: str = "gps-course",
    *,
    declination_rad: float = 0.0,
    headings=None,
    headings_magnetic: bool = False,
    min_speed: float = DEFAULT_ONLINE_MIN_SPEED,
    max_course_rate: float | None = None,
    half_window_s: float = 0.5,
    tilt: TiltEstimate | None = None,
    notes: list | None = None,
    gps_time_offset_s: float | str = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, TiltEstimate]:
    """Pairs ``(t, ψ_meas, ψ_ref)`` of magnetic headings (rad) for a harmonic fit.

    ``reference``: ``"gps-course"`` (course over ground above ``min_speed`` m/s, turns
    included unless ``max_course_rate`` rad/s is given, GPS times shifted by
    ``gps_time_offset_s``, see :func:`gps_course_pairs`; ``t`` is on the IMU clock),
    ``"reference"`` (the log's reference attitude yaw, interpolated onto the magnetometer
    times), or ``"known-headings"`` (``headings`` = ``(t, ψ)`` arrays in s/rad; every
    magnetometer sample within ``half_window_s`` of a ``t`` pairs with that heading).  True
    reference headings have ``declination_rad`` removed; ``headings_magnetic=True`` says
    the known headings are magnetic already.  ``notes``: a list the pairs' notes are
    appended to (GPS time shift, fixes left out while reversing, ...).
    """
    if reference == "gps-course":
        res = gps_course_pairs(log, min_speed=min_speed, max_course_rate=max_course_rate,
                               tilt=tilt, gps_time_offset_s=gps_time_offset_s)
        if notes is not None:
            notes.extend(res.notes)
        p = res.pairs
        return p.t, p.psi_meas, wrap_pi(p.psi_ref - declination_rad), res.tilt
    psi_meas, tilt = measured_headings(log, tilt)
    t_mag = log.mag.t
    if reference == "reference":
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
    notes = []
    if cal.hard_iron_offset is not None:  # centred first: eq. 8 was fitted to those headings
        log = _with_mag(log, cal.centre(log.mag.mag_b))
        offset = ", ".join(f"{v:.3g}" for v in cal.hard_iron_offset)
        notes.append(f"hard-iron offset [{offset}] {log.mag.unit} removed before the harmonic "
                     "heading correction")
    psi, tilt = measured_headings(log, tilt, **tilt_options)
    delta = np.asarray(cal.correction(psi), dtype=float)
    delta = np.where(np.isfinite(delta), delta, 0.0)  # undefined heading: reading unchanged
    out = _with_mag(log, harmonic_rotate(log.mag.mag_b, tilt.roll, tilt.pitch, delta))
    largest = math.degrees(float(np.max(np.abs(delta))))
    notes.insert(0, f"harmonic heading calibration applied to the magnetometer vectors "
                 f"(|δψ| up to {largest:.1f}°)")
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
