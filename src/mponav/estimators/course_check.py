"""Is the GPS course a heading right now?  A test from the data, shared by every filter.

The GPS course is the direction of the velocity; it is the heading of the body x axis
only while the vehicle moves along that axis (a car driving forward, a fixed-wing
aircraft).  A multirotor flies sideways and backwards, a rover reverses, a hovering
vehicle has no course at all.  Instead of asking the user for the vehicle type, each
filter asks this test, fix by fix, and uses the course as a heading only while it says so.

Two checks, both independent of the heading estimate (which may itself be wrong):

1. **Turning together** (relative).  Between two consecutive fixes that are both fast
   enough (``min_speed``), the change of the course must equal the change of the
   gyro-integrated heading (the rotation about the vertical, ``(C_nb ω_b)_z``
   integrated), within ``tol`` plus three times the course noise ``√2 σ_v / |v|``.  A yaw
   spin while translating, a reversal, or a change of the crab angle breaks it.
2. **Accelerating along the same axes** (absolute).  Over the interval between two fixes,
   the mean horizontal specific force measured by the accelerometer, resolved in the
   vehicle's heading frame (``x_h`` forward, ``y_h`` right: this needs the tilt only, the
   heading cancels), must point the same way as the GPS acceleration ``Δv_n / Δt``
   resolved in the track frame (along, right of the course).  The angle between the two
   is the crab angle β = course − heading.  Both are differenced between consecutive
   intervals first: a tilt error or an accelerometer bias adds a nearly constant vector
   to the accelerometer side (0.17 m/s² per degree), which the difference removes (on the
   comma2k19 car, whose log starts with a 10° tilt error, the undifferenced angles were
   scattered over ±180°; the differenced ones all lie within 32°).  When both changes
   exceed ``a_min`` and ``|β| < beta_tol`` the fix is one piece of *evidence* that the
   vehicle moves along its x axis; ``|β| > 1.5 beta_tol`` (sideways, backwards: 90°,
   180°) is evidence against and takes the course away.

The course is a heading (``valid``) once ``n_evidence`` pieces of evidence have been
collected since the last break, and it stays one until a check fails, the vehicle slows
below ``min_speed`` (a stop may be followed by a reversal), or the chain of fast fixes is
broken by more than ``max_gap`` seconds.  Straight driving at constant speed gives no new
evidence but keeps what was collected, as long as check 1 holds.  Each decision of
check 2 is one piece of evidence (a single coherent interval, a take-off, is not enough);
:func:`cv_decided` says which of three states the test is in (along x, not along x, no
evidence yet), which the "auto" acceleration compensation of the AHRS filters follows.

The test's memory lives in a slice ``cv`` of the filter's state (``CV_SIZE`` slots) so
that streaming, batch runs and saved states all carry it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mponav.models.ahrs import wrap

__all__ = [
    "CV_SIZE",
    "cv_accumulate",
    "cv_counts",
    "cv_decided",
    "cv_fix",
    "cv_note",
    "cv_reset",
]

#: The test's defaults, shared by the AHRS (``AhrsParams``) and INS (``InsParams``)
#: parameters of the same names (``course_check_tol_rad`` etc.)
TOL_RAD = math.radians(10.0)
ACC_M_S2 = 0.7
CRAB_RAD = math.radians(30.0)
N_EVIDENCE = 3
GAP_S = 3.0

CV_T = 0  # time of the last fast fix
CV_COURSE = 1  # course at that fix, rad
CV_GYAW_FIX = 2  # gyro heading at that fix
CV_GYAW = 3  # gyro heading now (integral of the vertical rotation rate), rad
CV_EVID = 4  # pieces of evidence since the last break
CV_VALID = 5  # 1 while the course is a heading
CV_USED_S = 6  # seconds the course was a heading (sum over consecutive valid fixes)
CV_BREAKS = 7  # times a check took the course away
CV_AGAINST = 8  # fixes whose acceleration said "not along x" (sideways, backwards)
CV_FOR = 9  # fixes whose acceleration said "along x"
CV_AX = 10  # Σ heading-frame horizontal specific force since the last fix, forward
CV_AY = 11  # ... right
CV_AN = 12  # samples in that sum
CV_TURN_FAIL = 13  # fixes where course and gyro did not turn together
CV_PB = 14  # 2, the previous interval's heading-frame specific force (check 2 differences)
CV_PG = 16  # 2, the previous interval's track-frame GPS acceleration
CV_PREV_OK = 18  # 1 when CV_PB/CV_PG hold the interval just before this one
CV_Z = 19  # 2, Σ Δb·conj(Δg) since the last break (complex, as re/im)
CV_WB = 21  # Σ |Δb|²
CV_WG = 22  # Σ |Δg|²
CV_MAG_RUN = 23  # consecutive fast fixes whose course agreed with a magnetometer heading
CV_AGAINST_NOW = 24  # 1 after check 2 found the vehicle not moving along x (until a break)
CV_SIZE = 25


@njit(cache=True)
def cv_reset(cv):
    cv[:] = 0.0
    cv[CV_T] = -np.inf


@njit(cache=True)
def cv_accumulate(cv, C_nb, f_b, omega_b, dt):
    """Per IMU sample: integrate the vertical rotation rate and sum the horizontal specific
    force in the heading frame (rotated by −ψ̂, so only the tilt matters)."""
    w_d = C_nb[2, 0] * omega_b[0] + C_nb[2, 1] * omega_b[1] + C_nb[2, 2] * omega_b[2]
    if math.isfinite(dt) and dt > 0.0:
        cv[CV_GYAW] += w_d * dt
    fn = C_nb[0, 0] * f_b[0] + C_nb[0, 1] * f_b[1] + C_nb[0, 2] * f_b[2]
    fe = C_nb[1, 0] * f_b[0] + C_nb[1, 1] * f_b[1] + C_nb[1, 2] * f_b[2]
    # (cos ψ, sin ψ) of the body x axis's heading, as in models.ahrs.course_innovation
    h = math.hypot(C_nb[0, 0], C_nb[1, 0])
    c, s = (C_nb[0, 0] / h, C_nb[1, 0] / h) if h > 0.0 else (1.0, 0.0)
    cv[CV_AX] += c * fn + s * fe
    cv[CV_AY] += -s * fn + c * fe
    cv[CV_AN] += 1.0


@njit(cache=True)
def _break(cv):
    if cv[CV_VALID] > 0.0:
        cv[CV_BREAKS] += 1.0
    cv[CV_VALID] = 0.0
    cv[CV_EVID] = 0.0
    cv[CV_Z] = 0.0
    cv[CV_Z + 1] = 0.0
    cv[CV_WB] = 0.0
    cv[CV_WG] = 0.0
    cv[CV_MAG_RUN] = 0.0
    cv[CV_AGAINST_NOW] = 0.0


@njit(cache=True)
def cv_decided(cv):
    """1: the vehicle moves along its x axis (the course is a heading); -1: the
    accelerations showed it does not (sideways, backwards); 0: no evidence either way."""
    if cv[CV_VALID] > 0.0:
        return 1.0
    return -1.0 if cv[CV_AGAINST_NOW] > 0.0 else 0.0


@njit(cache=True)
def cv_fix(cv, t, v_n, t_prev, v_prev, min_speed, tol, sigma_v, a_min, beta_tol, n_evidence,
           max_gap, psi_mag_err):
    """One GPS fix (time ``t``, NED velocity ``v_n``; the previous fix ``t_prev``,
    ``v_prev``).  ``psi_mag_err``: course minus the current heading estimate when that
    heading comes from the magnetometer, else NaN.  Returns True when the course of this
    fix may be used as a heading."""
    speed = math.sqrt(v_n[0] ** 2 + v_n[1] ** 2)
    course = math.atan2(v_n[1], v_n[0])
    # the accelerometer's part of check 2 covers the interval since the previous fix
    n = cv[CV_AN]
    bx = cv[CV_AX] / n if n > 0 else 0.0
    by = cv[CV_AY] / n if n > 0 else 0.0
    cv[CV_AX] = 0.0
    cv[CV_AY] = 0.0
    cv[CV_AN] = 0.0
    if not (speed >= min_speed) or not np.isfinite(speed):
        _break(cv)
        cv[CV_T] = -np.inf
        cv[CV_PREV_OK] = 0.0
        return False
    fast_chain = t - cv[CV_T] <= max_gap
    if fast_chain:
        # check 1: course and gyro heading turn together
        d = wrap((course - cv[CV_COURSE]) - (cv[CV_GYAW] - cv[CV_GYAW_FIX]))
        noise = 3.0 * math.sqrt(2.0) * sigma_v / speed
        if abs(d) > tol + noise:
            cv[CV_TURN_FAIL] += 1.0
            _break(cv)
    else:
        _break(cv)
    # check 2: accelerometer and GPS acceleration change along the same axes
    dtf = t - t_prev
    if n > 0 and 0.0 < dtf <= max_gap and np.isfinite(v_prev[0]):
        an = (v_n[0] - v_prev[0]) / dtf
        ae = (v_n[1] - v_prev[1]) / dtf
        c, s = math.cos(course), math.sin(course)
        gx = c * an + s * ae  # along track
        gy = -s * an + c * ae  # right of track
        if cv[CV_PREV_OK] > 0.0:
            dgx, dgy = gx - cv[CV_PG], gy - cv[CV_PG + 1]
            dbx, dby = bx - cv[CV_PB], by - cv[CV_PB + 1]
            # coherent sums: the crab angle is arg Σ Δb·conj(Δg); noise adds with random
            # phase, so small accelerations still add up to a decision
            cv[CV_Z] += dbx * dgx + dby * dgy
            cv[CV_Z + 1] += dby * dgx - dbx * dgy
            cv[CV_WB] += dbx * dbx + dby * dby
            cv[CV_WG] += dgx * dgx + dgy * dgy
            a2 = a_min * a_min
            if cv[CV_WB] >= a2 and cv[CV_WG] >= a2:
                zr, zi = cv[CV_Z], cv[CV_Z + 1]
                coherence = math.hypot(zr, zi) / math.sqrt(cv[CV_WB] * cv[CV_WG])
                if coherence > 0.5:
                    beta = math.atan2(zi, zr)
                    if abs(beta) < beta_tol:
                        # one piece of evidence per decision: a single coherent interval
                        # (a take-off, a gust) must not make the course a heading
                        cv[CV_EVID] += 1.0
                        cv[CV_FOR] += 1.0
                    elif abs(beta) > 1.5 * beta_tol:
                        cv[CV_AGAINST] += 1.0
                        _break(cv)
                        cv[CV_AGAINST_NOW] = 1.0
                # forget slowly, so that the sums follow a change of the crab angle
                cv[CV_Z] *= 0.9
                cv[CV_Z + 1] *= 0.9
                cv[CV_WB] *= 0.9
                cv[CV_WG] *= 0.9
        cv[CV_PG] = gx
        cv[CV_PG + 1] = gy
        cv[CV_PB] = bx
        cv[CV_PB + 1] = by
        cv[CV_PREV_OK] = 1.0
    else:
        cv[CV_PREV_OK] = 0.0
    # a magnetometer heading that agrees with the course (within beta_tol, on n_evidence
    # consecutive fast fixes that also turned together) is evidence too: a vehicle
    # flying sideways or backwards is 90° or 180° off, and it lets a car or an aircraft
    # use the course before its first acceleration
    if math.isfinite(psi_mag_err) and abs(wrap(psi_mag_err)) < beta_tol:
        cv[CV_MAG_RUN] += 1.0
        if cv[CV_MAG_RUN] >= n_evidence and cv[CV_EVID] < n_evidence:
            cv[CV_EVID] = n_evidence
    else:
        cv[CV_MAG_RUN] = 0.0
    was_valid = cv[CV_VALID] > 0.0
    if cv[CV_EVID] >= n_evidence:
        cv[CV_VALID] = 1.0
    if was_valid and cv[CV_VALID] > 0.0 and fast_chain:
        cv[CV_USED_S] += t - cv[CV_T]
    cv[CV_T] = t
    cv[CV_COURSE] = course
    cv[CV_GYAW_FIX] = cv[CV_GYAW]
    return cv[CV_VALID] > 0.0


def cv_note(counts: dict, duration_s: float) -> str:
    """The note of every filter with the test: for how long the course was a heading, and
    why not (``counts`` as from :func:`cv_counts`)."""
    c = counts
    return (f"GPS course used as heading for {c['course_heading_s']:.0f} s of "
            f"{duration_s:.0f} s (the course test found the vehicle moving along its "
            f"body x axis on {c['course_check_along_x']} fixes, not on "
            f"{c['course_check_not_along_x']}; course and gyro turned differently on "
            f"{c['course_check_turn_mismatch']})")


def cv_counts(cv) -> dict:
    """What the test did, for ``Estimate.info``."""
    return {
        "course_heading_s": float(cv[CV_USED_S]),
        "course_check_breaks": int(cv[CV_BREAKS]),
        "course_check_along_x": int(cv[CV_FOR]),
        "course_check_not_along_x": int(cv[CV_AGAINST]),
        "course_check_turn_mismatch": int(cv[CV_TURN_FAIL]),
    }
