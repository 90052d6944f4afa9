"""ANSFL quadrotor session: Xsens DOT IMU CSV files + the DJI AirData flight log.

Path: the session folder (``dot=1`` picks ``Xsens DOT1_*.csv``; default 1) or one DOT file.

DOT frame.  The DOT axes have z up at rest (the accelerometer reads +9.7 m/s² on z in the
hover) and DOT1 sits aligned with the airframe, x forward.  Body FRD = ``(x, -y, -z)`` of
the DOT axes, for the gyroscope, accelerometer and magnetometer.  Checked on the shared
session: the DOT's own Euler angles then give roll = ``Euler_X`` (correlation with DJI roll
0.976), pitch = ``-Euler_Y`` (0.989) and NED heading = 90° - ``Euler_Z`` (its ENU yaw),
5.8° ± 0.9° below DJI's true heading (the 5.1° east declination plus ~0.8° of mounting);
the FRD gyro agrees in sign with DJI body rates on all three axes.  The other DOTs are
mounted with undocumented yaw offsets (their heading differs by a constant).  DOT4 has no
magnetometer; the DOT magnetometer is in arbitrary units, uncalibrated.  Gyro deg/s → rad/s.
The first DOT record is all zeros (uninitialised) and is dropped, as are non-finite records.

Clock.  DOT row ``i`` lies at AirData time ``t = i / 120 + offset`` (``clock="index"``;
``clock="device"`` uses ``SampleTimeFine`` instead).  ``clock_offset=None`` finds the offset
from sensor data only (``offset_signal="velocity"``, the default; never from the DJI attitude,
which is the reference): the DOT accelerometer, rotated into the local level frame by the
DOT's *own* fused orientation (``Euler_X/Y/Z``, the DOT's data), gives the horizontal
specific force, which for any vehicle equals the horizontal acceleration (gravity is
vertical); its 0.1 s means are cross-correlated (coarse-to-fine,
:func:`estimate_clock_offset`) with the finite differences of the AirData north/east
velocity (``xSpeed``/``ySpeed``, 10 Hz; differentiated positions without them).  A constant
heading rotation between the two (declination, a DOT without magnetometer) is estimated at
the first peak and removed before a second search.  Only AirData time, position, altitude
and speed columns are read for it.  Measured on the shared session: DOT1 180.346 s
(correlation 0.90; thirds of the session alone 180.338/180.346/180.346 s; heading rotation
+5.0°, the declination); DOT2, DOT4, DOT7, each less its ``SampleTimeFine`` start difference
from DOT1 (−66.7, −41.7, −50.0 ms), give 180.346, 180.346, 180.346 s (correlation
0.89-0.90).  The former estimate from the DJI attitude (DOT gyro against DJI body rates)
gave 180.454 s (data README 180.492 s): 0.108 s later.  The difference lies inside the
AirData log: the DJI roll/pitch/heading columns lag its own velocity columns by 0.104 s
(DJI tilt-implied acceleration against the differentiated DJI velocity, correlation 0.78),
while positions and velocities agree (0.003 s).  So the sensor-only offset puts the IMU on
the clock of the GNSS data the estimators fuse (the INS-EKF velocity error against the
10 Hz GPS is smallest near it: 0.12 m/s at 180.35-180.38 s, 0.16 m/s at 180.454 s), and
the reference attitude is moved onto that clock for scoring only (``reference_latency_s``,
below).  ``offset_signal="rate"``
(DOT gyro against DJI body rates) and ``"attitude"`` (DOT fused roll/pitch against DJI
roll/pitch) read the reference: a user's explicit choice, never the default.
``clock_offset=`` gives the offset explicitly.  Every stream is on the AirData clock, and
GPS/reference are cut to the IMU span.

Reference latency (scoring side only; no estimator sees it).  ``reference_latency_s=None``
estimates the lag of the DJI attitude columns behind the AirData velocity from the AirData
alone (the horizontal acceleration a multirotor's tilt implies, ``g·tan(tilt)`` along the
tilt direction, against the differentiated velocity; search ±1 s) and samples the reference
attitude that much later, on the unchanged AirData times (reference positions/velocities are
GPS and keep their times).  Below :data:`MIN_OFFSET_CORRELATION` no correction is made (a
note says so); ``reference_latency_s=0`` switches it off, a number fixes it.

AirData (10 Hz): GPS = latitude/longitude (deg → rad), ``altitude_above_seaLevel`` (MSL,
*not* ellipsoidal: noted in meta), velocity NED from ``xSpeed/ySpeed/zSpeed`` (north, east,
down; m/s in this export, mph/km/h converted by the unit in the header; checked against
differentiated positions: correlation 0.999/0.999/0.93), decimated to ``gps_rate_hz``
(1 Hz by default).  Reference = DJI ``roll``, ``pitch``, ``compass_heading`` (z-y-x, true
heading): the DJI autopilot's own estimate, not ground truth; without those columns the log
has no reference.  Nothing the estimators read (IMU, magnetometer, GPS, clock, declination,
meta) comes from those columns.
"""

from __future__ import annotations

import csv
import math
import re
from pathlib import Path

import numpy as np

from mponav.errors import LogFormatError
from mponav.io import _util
from mponav.log import GpsStream, ImuStream, MagStream, ReferenceStream, SensorLog, sanitize
from mponav.rotation import C_nb_from_euler, q_conjugate, q_multiply, q_wxyz_from_euler, rotvec_from_q

__all__ = [
    "dot_level_specific_force",
    "estimate_clock_offset",
    "estimate_reference_latency",
    "looks_ansfl",
    "read_airdata",
    "read_ansfl",
    "read_dot_csv",
]

DOT_RATE_HZ = 120.0
LICENCE = "CC BY 4.0"
CREDIT = (
    "ANSFL quadrotor dataset: D. Hurwitz, I. Klein, 'Quadrotor Dead Reckoning with Multiple "
    "Inertial Sensors', 2023"
)
#: Below this peak correlation the clock offset search is not trusted.
MIN_OFFSET_CORRELATION = 0.5

_LENGTH = {"meters": 1.0, "meter": 1.0, "m": 1.0, "feet": 0.3048, "ft": 0.3048}
_SPEED = {"m/s": 1.0, "mph": 0.44704, "km/h": 1 / 3.6, "kmh": 1 / 3.6, "kph": 1 / 3.6, "ft/s": 0.3048}
_ANGLE = {"degrees": 1.0, "deg": 1.0}
_TIME = {"millisecond": 1e-3, "milliseconds": 1e-3, "ms": 1e-3, "second": 1.0, "seconds": 1.0, "s": 1.0}


# ---------------------------------------------------------------------------------------------
# Files


def _session_files(path, dot: int) -> tuple[Path, Path]:
    p = Path(path)
    if not p.exists():
        raise LogFormatError(p, "not found")
    if p.is_file():
        folder = p.parent
        if "airdata" in p.name.lower():
            dot_file = None
        else:
            dot_file = p
    else:
        folder, dot_file = p, None
    if dot_file is None:
        cands = sorted(folder.glob(f"Xsens DOT{dot}_*.csv")) or sorted(folder.glob(f"*DOT{dot}_*.csv"))
        if not cands:
            have = sorted(q.name for q in folder.glob("*DOT*.csv"))
            raise LogFormatError(folder / f"Xsens DOT{dot}_*.csv", f"no DOT{dot} file (found: {', '.join(have) or 'none'})")
        dot_file = cands[0]
    air = sorted(q for q in folder.glob("*.csv") if "airdata" in q.name.lower())
    if not air:
        raise LogFormatError(folder / "*Airdata*.csv", "missing: the DJI AirData flight log (GPS and reference)")
    if len(air) > 1:
        raise LogFormatError(folder, f"{len(air)} AirData files; keep one per session folder")
    return dot_file, air[0]


def looks_ansfl(path) -> bool:
    p = Path(path)
    folder = p.parent if p.is_file() else p
    if p.is_file() and p.suffix.lower() != ".csv":
        return False
    if not folder.is_dir():
        return False
    has_dot = any(folder.glob("*DOT*_*.csv"))
    has_air = any("airdata" in q.name.lower() for q in folder.glob("*.csv"))
    return has_dot and has_air


def read_dot_csv(path, notes: list | None = None) -> dict:
    """Columns of an Xsens DOT CSV export (name → array); tolerates the trailing comma.
    ``notes`` collects what the CSV reader says (a last line cut short, not used)."""
    names, d = _util.read_numeric_csv(path, notes=notes)
    need = ["SampleTimeFine", "Acc_X", "Acc_Y", "Acc_Z", "Gyr_X", "Gyr_Y", "Gyr_Z"]
    _util.require_columns(path, names, need)
    return {n: d[:, i] for i, n in enumerate(names)}


def _split_unit(name: str) -> tuple[str, str]:
    m = re.match(r"^\s*([^()]+?)\s*\(([^()]*)\)\s*$", name)
    return (m.group(1), m.group(2).strip().lower()) if m else (name.strip(), "")


def read_airdata(path) -> dict:
    """Numeric columns of a DJI AirData CSV in SI (s, m, m/s, deg), keyed by base name.

    Keys: ``time``, ``latitude``, ``longitude``, ``altitude_above_seaLevel``, ``xSpeed``,
    ``ySpeed``, ``zSpeed``, ``speed``, ``compass_heading``, ``pitch``, ``roll``, ``satellites``
    (those present; ``time``, ``latitude``, ``longitude`` are required), plus
    ``datetime_utc`` (the first row's text) when present.
    """
    path = Path(path)
    if not path.is_file():
        raise LogFormatError(path, "file not found")
    if path.stat().st_size == 0:
        raise LogFormatError(path, "empty file")
    with open(path, newline="", encoding="utf-8-sig", errors="replace") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise LogFormatError(path, "empty file")
    header = [h.strip() for h in rows[0]]
    body = [r for r in rows[1:] if any(c.strip() for c in r)]
    if not body:
        raise LogFormatError(path, "header only, no data rows")
    for i, r in enumerate(body):
        if len(r) != len(header):
            raise LogFormatError(
                path, f"line {i + 2} has {len(r)} fields but the header has {len(header)} (truncated line?)"
            )
    tables = {"time": _TIME, "latitude": None, "longitude": None, "altitude_above_seaLevel": _LENGTH,
              "xSpeed": _SPEED, "ySpeed": _SPEED, "zSpeed": _SPEED, "speed": _SPEED,
              "compass_heading": _ANGLE, "pitch": _ANGLE, "roll": _ANGLE, "satellites": None}
    out: dict = {}
    for j, h in enumerate(header):
        base, unit = _split_unit(h)
        if base not in tables or base in out:
            continue
        table = tables[base]
        factor = 1.0
        if table is not None:
            if unit not in table:
                raise LogFormatError(path, f"column '{h}': unknown unit '{unit}' (accepted: {', '.join(table)})")
            factor = table[unit]
        vals = np.empty(len(body))
        for i, r in enumerate(body):
            s = r[j].strip()
            try:
                vals[i] = float(s) if s else np.nan
            except ValueError:
                raise LogFormatError(path, f"line {i + 2}, column '{h}': cannot read '{s[:40]}' as a number") from None
        out[base] = vals * factor
    # roll/pitch/compass_heading are the reference only: without them the log has none.
    for need in ("time", "latitude", "longitude"):
        if need not in out:
            raise LogFormatError(
                path, f"missing column '{need}' (found: {', '.join(header)})" + _util.closest_name(need, header)
            )
    if "datetime(utc)" in header:
        out["datetime_utc"] = body[0][header.index("datetime(utc)")].strip()
    return out


# ---------------------------------------------------------------------------------------------
# Clock offset


def _pearson(x: np.ndarray, y: np.ndarray) -> float:
    """Correlation of all channels together, each with its mean removed."""
    x = x - x.mean(axis=0)
    y = y - y.mean(axis=0)
    den = np.sqrt(np.einsum("ij,ij->", x, x) * np.einsum("ij,ij->", y, y))
    return float(np.einsum("ij,ij->", x, y) / den) if den > 0 else -np.inf


def _corr_at(tau, t_imu, x_imu, t_ref, x_ref, min_n) -> float:
    """Correlation of the IMU signals with the reference signals interpolated at ``t_imu + tau``."""
    tt = t_imu + tau
    m = (tt >= t_ref[0]) & (tt <= t_ref[-1])
    if m.sum() < min_n:
        return -np.inf
    y = np.column_stack([np.interp(tt[m], t_ref, x_ref[:, k]) for k in range(x_ref.shape[1])])
    return _pearson(x_imu[m], y)


def _block_means_uniform(t, x, h):
    """Means of ``x`` over consecutive ``h``-long blocks, on the uniform grid of block centres."""
    k = np.floor((t - t[0]) / h).astype(np.int64)
    counts = np.bincount(k)
    grid = t[0] + (np.arange(len(counts)) + 0.5) * h
    nz = counts > 0
    out = np.empty((len(counts), x.shape[1]))
    for c in range(x.shape[1]):
        means = np.bincount(k, weights=x[:, c])[nz] / counts[nz]
        out[:, c] = np.interp(grid, grid[nz], means)  # fill empty blocks
    return grid, out


def _lagged_correlation(xu, yu):
    """Pearson correlation (channels pooled) of ``xu[i]`` with ``yu[i + m]`` for every lag m.

    Returns (lags m, correlation, overlap count); sums over each overlap come from cumulative
    sums and one FFT cross-correlation per channel.
    """
    from scipy.signal import fftconvolve

    nx, ny = len(xu), len(yu)
    m = np.arange(-(nx - 1), ny)
    i0, i1 = np.maximum(0, -m), np.minimum(nx, ny - m)
    n = (i1 - i0).astype(float)
    num = np.zeros(len(m))
    sxx = np.zeros(len(m))
    syy = np.zeros(len(m))
    for c in range(xu.shape[1]):
        x, y = xu[:, c], yu[:, c]
        cx, cx2 = np.r_[0.0, np.cumsum(x)], np.r_[0.0, np.cumsum(x * x)]
        cy, cy2 = np.r_[0.0, np.cumsum(y)], np.r_[0.0, np.cumsum(y * y)]
        sx, sx2 = cx[i1] - cx[i0], cx2[i1] - cx2[i0]
        sy, sy2 = cy[i1 + m] - cy[i0 + m], cy2[i1 + m] - cy2[i0 + m]
        sxy = fftconvolve(y, x[::-1], mode="full")  # index k ↔ lag m = k - (nx - 1)
        num += sxy - sx * sy / n
        sxx += sx2 - sx * sx / n
        syy += sy2 - sy * sy / n
    with np.errstate(invalid="ignore", divide="ignore"):
        r = num / np.sqrt(sxx * syy)
    return m, np.where(np.isfinite(r), r, -np.inf), n


def estimate_clock_offset(
    t_imu,
    sig_imu,
    t_ref,
    sig_ref,
    *,
    search_s: tuple[float, float] | None = None,
    coarse_step_s: float = 0.1,
    fine_step_s: float = 0.001,
    min_overlap: float = 0.5,
) -> tuple[float, float]:
    """Offset ``τ`` (s) with ``t_ref ≈ t_imu + τ`` that best aligns two recordings of the same signals.

    ``sig_imu`` ``(N, k)`` and ``sig_ref`` ``(M, k)`` hold the same quantities (e.g. roll and
    pitch, or roll and pitch rates) on their own clocks.  The Pearson correlation of all k
    channels together (each with its mean over the overlap removed) is maximised: first for
    every lag on a ``coarse_step_s`` grid (both signals block-averaged to that step) within
    ``search_s`` (default: every offset where the recordings overlap by at least
    ``min_overlap`` of the IMU recording), then at full rate around the coarse peak, on a
    10·``fine_step_s`` and then a ``fine_step_s`` grid, refined by a parabola through the peak.
    Returns ``(τ, peak correlation)``.
    """
    t_imu = np.asarray(t_imu, dtype=float)
    t_ref = np.asarray(t_ref, dtype=float)
    x = np.asarray(sig_imu, dtype=float).reshape(len(t_imu), -1)
    y = np.asarray(sig_ref, dtype=float).reshape(len(t_ref), -1)
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"sig_imu has {x.shape[1]} channels but sig_ref has {y.shape[1]}")
    if not (coarse_step_s > 0 and fine_step_s > 0 and 0 < min_overlap <= 1):
        raise ValueError("coarse_step_s and fine_step_s must be > 0 and min_overlap in (0, 1]")
    ok = np.isfinite(t_imu) & np.isfinite(x).all(axis=1)
    t_imu, x = t_imu[ok], x[ok]
    ok = np.isfinite(t_ref) & np.isfinite(y).all(axis=1)
    t_ref, y = t_ref[ok], y[ok]
    if len(t_imu) < 10 or len(t_ref) < 10:
        raise ValueError("estimate_clock_offset needs at least 10 finite samples of each signal")
    o = np.argsort(t_imu, kind="stable")
    t_imu, x = t_imu[o], x[o]
    o = np.argsort(t_ref, kind="stable")
    t_ref, y = t_ref[o], y[o]
    dur = t_imu[-1] - t_imu[0]
    if search_s is None:
        lo = t_ref[0] - t_imu[-1] + min_overlap * dur
        hi = t_ref[-1] - t_imu[0] - min_overlap * dur
    else:
        lo, hi = map(float, search_s)
    if not hi >= lo:
        raise ValueError(f"empty clock offset search range [{lo}, {hi}] s")

    h = coarse_step_s
    gx, xu = _block_means_uniform(t_imu, x, h)
    gy, yu = _block_means_uniform(t_ref, y, h)
    lags, r, n = _lagged_correlation(xu, yu)
    taus = gy[0] - gx[0] + lags * h
    allowed = (taus >= lo - h) & (taus <= hi + h) & (n >= max(10.0, min_overlap * len(xu) - 1))
    if not allowed.any():
        raise ValueError("no clock offset in the search range gives enough overlap")
    r = np.where(allowed, r, -np.inf)
    best = float(np.clip(taus[int(np.argmax(r))], lo, hi))

    min_n = max(10, int(min_overlap * len(t_imu)) - 1)

    def refine(center, half, step):
        grid = np.arange(center - half, center + half + 0.5 * step, step)
        rr = np.array([_corr_at(tau, t_imu, x, t_ref, y, min_n) for tau in grid])
        i = int(np.argmax(rr))
        return grid, rr, i

    grid, rr, i = refine(best, 1.5 * h, 10 * fine_step_s)
    grid, rr, i = refine(float(grid[i]), 10 * fine_step_s, fine_step_s)
    tau, peak = float(grid[i]), float(rr[i])
    if 0 < i < len(grid) - 1 and np.isfinite(rr[i - 1 : i + 2]).all():
        a, b, c = rr[i - 1], rr[i], rr[i + 1]
        den = a - 2 * b + c
        if den < 0:
            tau += 0.5 * fine_step_s * (a - c) / den
    return tau, peak


def _centred_mean(t, x, h):
    """Mean of ``x`` over [t - h/2, t + h/2] at every sample (trapezoid integral, clamped at the ends)."""
    X = np.vstack([np.zeros((1, x.shape[1])), np.cumsum(0.5 * (x[1:] + x[:-1]) * np.diff(t)[:, None], axis=0)])
    t1, t0 = np.minimum(t + h / 2, t[-1]), np.maximum(t - h / 2, t[0])
    dt = np.where(t1 > t0, t1 - t0, np.nan)
    return np.column_stack([(np.interp(t1, t, X[:, c]) - np.interp(t0, t, X[:, c])) / dt for c in range(x.shape[1])])


def dji_body_rates(t, roll, pitch, heading):
    """Mean FRD body rates (rad/s) over each interval of an attitude log, at the interval midpoints."""
    q = q_wxyz_from_euler(np.column_stack([roll, pitch, heading]))
    dq = q_multiply(q_conjugate(q[:-1]), q[1:])
    dt = np.diff(t)
    with np.errstate(invalid="ignore", divide="ignore"):
        w = rotvec_from_q(dq) / dt[:, None]
    return 0.5 * (t[1:] + t[:-1]), w


# ---------------------------------------------------------------------------------------------
# Reader


def _declination_deg(lat_deg: float, lon_deg: float, date_text: str) -> float | None:
    """WMM declination (deg, east positive) at the flight, or None if it cannot be computed."""
    try:
        import datetime as _dt

        import pygeomag
        from pygeomag import GeoMag

        d = _dt.datetime.strptime(date_text[:10], "%Y-%m-%d")
        year = d.year + (d.timetuple().tm_yday - 1) / 365.25
        epoch = {2010: "WMM_2010", 2015: "WMM_2015v2", 2020: "WMM_2020", 2025: "WMM_2025"}.get(
            5 * (d.year // 5))
        if epoch is None:
            return None
        cof = Path(pygeomag.__file__).parent / "wmm" / f"{epoch}.COF"
        return float(GeoMag(coefficients_file=str(cof)).calculate(glat=lat_deg, glon=lon_deg, alt=0, time=year).d)
    except (ImportError, ValueError, OSError, KeyError):  # informational only
        return None


def _airdata_velocity(air) -> tuple[np.ndarray, str]:
    """North/east/down velocity (m/s) of every AirData row and where it came from (no attitude)."""
    if all(k in air for k in ("xSpeed", "ySpeed", "zSpeed")):
        return (np.column_stack([air["xSpeed"], air["ySpeed"], air["zSpeed"]]),
                "AirData xSpeed, ySpeed, zSpeed = north, east, down")
    ta = air["time"]
    lat, lon = air["latitude"], air["longitude"]
    nofix = (lat == 0) & (lon == 0)
    la = np.radians(np.where(nofix, np.nan, lat))
    lo = np.radians(np.where(nofix, np.nan, lon))
    alt = air.get("altitude_above_seaLevel", np.full(len(ta), np.nan))
    R = 6378137.0
    v_n = np.column_stack([np.gradient(la, ta) * R, np.gradient(lo, ta) * R * np.cos(la), -np.gradient(alt, ta)])
    return v_n, "differentiated AirData positions (no xSpeed/ySpeed/zSpeed columns)"


def _differentiated(t, v):
    """Mean acceleration over each interval of a velocity log, at the interval midpoints."""
    dt = np.diff(t)
    with np.errstate(invalid="ignore", divide="ignore"):
        a = np.diff(v, axis=0) / dt[:, None]
    a[~(dt > 0)] = np.nan
    return 0.5 * (t[1:] + t[:-1]), a


def dot_level_specific_force(cols, acc_frd) -> np.ndarray:
    """North/east specific force (m/s²) of a DOT: its FRD accelerometer rotated by the DOT's own
    fused orientation (``Euler_X/Y/Z``, ENU; roll = X, pitch = −Y, heading = 90° − Z)."""
    euler = np.radians(np.column_stack([cols["Euler_X"], -cols["Euler_Y"], 90.0 - cols["Euler_Z"]]))
    return np.einsum("nij,nj->ni", C_nb_from_euler(euler)[:, :2, :], acc_frd)


def _rotate_2d(x, angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.column_stack([c * x[:, 0] - s * x[:, 1], s * x[:, 0] + c * x[:, 1]])


def _heading_rotation(t, x, t_ref, y, tau) -> float:
    """Angle (rad) of the constant rotation about the vertical that best maps ``x`` onto ``y`` at offset τ."""
    tt = t + tau
    m = (tt >= t_ref[0]) & (tt <= t_ref[-1])
    ok = np.isfinite(y).all(axis=1)
    yy = np.column_stack([np.interp(tt[m], t_ref[ok], y[ok, k]) for k in range(2)])
    xx = x[m]
    return math.atan2(float(np.sum(xx[:, 0] * yy[:, 1] - xx[:, 1] * yy[:, 0])), float(np.sum(xx * yy)))


def _find_offset_velocity(cols, t_dot, acc, keep, air, search_s, dot_file):
    """(offset, correlation, description) from sensor data only: the DOT's levelled horizontal
    specific force against the differentiated AirData north/east velocity."""
    if not all(f"Euler_{a}" in cols for a in "XYZ"):
        raise LogFormatError(dot_file, "no Euler_X/Euler_Y/Euler_Z columns to level the accelerometer "
                             "for the clock offset; pass clock_offset= (s, AirData time of DOT row 0)")
    ok = keep & np.isfinite(np.column_stack([cols[f"Euler_{a}"] for a in "XYZ"])).all(axis=1)
    t_sig = t_dot[ok]
    # 0.1 s means: a finite difference of the 10 Hz velocity is the mean acceleration over 0.1 s.
    f_h = _centred_mean(t_sig, dot_level_specific_force(cols, acc)[ok], 0.1)
    v_n, _ = _airdata_velocity(air)
    t_a, a_h = _differentiated(air["time"], v_n[:, :2])
    offset, corr = estimate_clock_offset(t_sig, f_h, t_a, a_h, search_s=search_s)
    # A constant heading difference (declination, a DOT without magnetometer) only lowers the
    # correlation; removed, the peak is searched again near the first one.
    psi = _heading_rotation(t_sig, f_h, t_a, a_h, offset)
    offset, corr = estimate_clock_offset(t_sig, _rotate_2d(f_h, psi), t_a, a_h,
                                         search_s=(offset - 1.0, offset + 1.0))
    how = ("sensor data only: DOT accelerometer levelled by the DOT's own orientation (0.1 s means) "
           f"vs differentiated AirData north/east velocity (heading rotation {math.degrees(psi):+.1f} deg removed)")
    return float(offset), float(corr), how


def _find_offset_reference(cols, t_dot, gyr, keep, air, signal, search_s, dot_file):
    """(offset, correlation, description) from the DOT data and the DJI attitude (the reference:
    only on the user's explicit request, ``offset_signal="rate"`` or ``"attitude"``)."""
    if not all(k in air for k in ("roll", "pitch", "compass_heading")):
        raise LogFormatError(dot_file, f"offset_signal={signal!r} needs the AirData roll/pitch/compass_heading columns")
    if signal == "attitude":
        if not all(f"Euler_{a}" in cols for a in "XY"):
            raise LogFormatError(dot_file, "no Euler_X/Euler_Y columns for offset_signal='attitude'; use 'rate'")
        ok = keep & np.isfinite(cols["Euler_X"]) & np.isfinite(cols["Euler_Y"])
        sig_dot = np.unwrap(np.radians(np.column_stack([cols["Euler_X"], -cols["Euler_Y"]])[ok]), axis=0)
        sig_air = np.unwrap(np.radians(np.column_stack([air["roll"], air["pitch"]])), axis=0)
        t_sig, t_air = t_dot[ok], air["time"]
        how = "from the reference (user's choice): DOT fused roll/pitch vs DJI roll/pitch"
    else:
        # The FRD gyro averaged over 0.1 s against DJI's mean roll/pitch body rates per interval.
        t_sig = t_dot[keep]
        sig_dot = _centred_mean(t_sig, gyr[keep][:, :2], 0.1)
        t_air, w = dji_body_rates(air["time"], *np.radians([air["roll"], air["pitch"], air["compass_heading"]]))
        sig_air = w[:, :2]
        how = "from the reference (user's choice): DOT gyro (0.1 s means) vs DJI body rates"
    offset, corr = estimate_clock_offset(t_sig, sig_dot, t_air, sig_air, search_s=search_s)
    return float(offset), float(corr), how


def _find_offset(cols, t_dot, gyr, acc, keep, air, signal, search_s, dot_file):
    if signal == "velocity":
        offset, corr, how = _find_offset_velocity(cols, t_dot, acc, keep, air, search_s, dot_file)
    else:
        offset, corr, how = _find_offset_reference(cols, t_dot, gyr, keep, air, signal, search_s, dot_file)
    if not corr >= MIN_OFFSET_CORRELATION:
        raise LogFormatError(
            dot_file, f"cannot find the DOT/AirData clock offset (best correlation {corr:.2f}); "
            "pass clock_offset= (s, AirData time of DOT row 0)"
        )
    return offset, corr, f"estimated by cross-correlation, {how}"


def estimate_reference_latency(air, *, search_s: float = 1.0) -> tuple[float, float]:
    """Lag (s) of the AirData attitude columns behind its velocity columns, and the correlation.

    A multirotor's thrust is along body −z, so its horizontal acceleration is about
    ``g·tan(tilt)`` along the tilt direction; that, from DJI roll/pitch/heading, is
    cross-correlated with the differentiated AirData north/east velocity within ±``search_s``.
    Reads the reference: for the reference's own timing (scoring), never for an estimator."""
    euler = np.radians(np.column_stack([air["roll"], air["pitch"], air["compass_heading"]]))
    C = C_nb_from_euler(euler)
    with np.errstate(invalid="ignore", divide="ignore"):
        a_tilt = -9.81 * C[:, :2, 2] / C[:, 2, 2][:, None]
    v_n, _ = _airdata_velocity(air)
    t_a, a_h = _differentiated(air["time"], v_n[:, :2])
    tau, corr = estimate_clock_offset(air["time"], a_tilt, t_a, a_h, search_s=(-search_s, search_s))
    return -float(tau), float(corr)


def _reference_attitude(air, latency_s: float) -> np.ndarray:
    """DJI attitude quaternions at the AirData times, each taken ``latency_s`` later (NaN past the end)."""
    ta = air["time"]
    euler = np.radians(np.column_stack([air["roll"], air["pitch"], air["compass_heading"]]))
    if latency_s:
        euler = np.unwrap(euler, axis=0)
        tt = ta + latency_s
        euler = np.column_stack([np.interp(tt, ta, euler[:, k], left=np.nan, right=np.nan) for k in range(3)])
    return q_wxyz_from_euler(euler)


def read_ansfl(
    path,
    *,
    dot: int = 1,
    gps_rate_hz: float | None = 1.0,
    clock_offset: float | None = None,
    clock: str = "index",
    offset_signal: str = "velocity",
    offset_search_s: tuple[float, float] | None = None,
    crop: bool = True,
    reference_latency_s: float | None = None,
) -> SensorLog:
    """Read an ANSFL quadrotor session (see the module doc) into a sanitized :class:`SensorLog`.

    ``clock_offset``: AirData time (s) of DOT row 0, or None to find it from sensor data
    (``offset_signal="velocity"``; ``"rate"``/``"attitude"`` use the DJI reference attitude,
    on request only).  ``reference_latency_s``: lag of the DJI attitude behind the AirData
    velocity, None = estimated from the AirData (scoring side only), 0 = no correction."""
    if clock not in ("index", "device"):
        raise ValueError(f"clock must be 'index' or 'device', got {clock!r}")
    if offset_signal not in ("velocity", "rate", "attitude"):
        raise ValueError(f"offset_signal must be 'velocity', 'rate' or 'attitude', got {offset_signal!r}")
    dot_file, air_file = _session_files(path, int(dot))
    m = re.search(r"DOT(\d+)_", dot_file.name)
    dot = int(m.group(1)) if m else int(dot)  # a DOT file given by path names its unit
    csv_notes: list[str] = []
    cols = read_dot_csv(dot_file, csv_notes)
    air = read_airdata(air_file)
    idx, n_reordered, n_dup = _util.repair_time_order(air["time"])
    air = {k: (v[idx] if isinstance(v, np.ndarray) else v) for k, v in air.items()}
    n = len(cols["SampleTimeFine"])
    if clock == "index":
        t_dot = np.arange(n) / DOT_RATE_HZ
    else:
        st = np.unwrap(cols["SampleTimeFine"], period=2.0**32)  # uint32 µs counter wraps
        t_dot = (st - st[0]) * 1e-6
    flip = _util.FRD_FROM_ZUP
    gyr = np.radians(np.column_stack([cols[f"Gyr_{a}"] for a in "XYZ"])) * flip
    acc = np.column_stack([cols[f"Acc_{a}"] for a in "XYZ"]) * flip
    has_mag = all(f"Mag_{a}" in cols for a in "XYZ")
    mag = np.column_stack([cols[f"Mag_{a}"] for a in "XYZ"]) * flip if has_mag else None
    meta: dict = {
        "source": "ansfl",
        "format": "ansfl",
        "path": str(dot_file.parent),
        "name": f"ansfl-{dot_file.stem.split('_')[0].replace('Xsens ', '').lower()}",
        "dataset": "ANSFL quadrotor (StraightLine)",
        "files": {"imu": dot_file.name, "gps_reference": air_file.name},
        "dot": int(dot),
        "units": {"t": "s", "gyr": "rad/s", "acc": "m/s^2", "mag": "a.u."},
        "frames": {
            "body": "FRD",
            "nav": "NED",
            "sensor_to_body": "FRD = (x, -y, -z) of the DOT axes (z up at rest; DOT1 x forward)",
            "dot_euler": "roll = Euler_X, pitch = -Euler_Y, heading = 90 deg - Euler_Z (magnetic)",
            "mounting": "DOT1 aligned with the airframe; other DOTs have undocumented yaw offsets",
        },
        "sensor": f"Xsens DOT{dot} (120 Hz); DJI Phantom 4 flight controller (AirData, 10 Hz)",
        "heading_reference": "true",
        "reference_kind": "DJI autopilot's own attitude estimate (roll, pitch, compass_heading), not ground truth",
        "time_base": "AirData time(millisecond) clock (s)",
        "position_known": True,
        "licence": LICENCE,
        "credit": CREDIT,
    }
    for n in csv_notes:
        _util.add_note(meta, n)
    if n_reordered or n_dup:
        meta["timestamp_repairs"] = {"airdata": {"reordered": n_reordered, "duplicates_dropped": n_dup}}

    # Uninitialised (all-zero) and non-finite DOT records are dropped before timing checks.
    bad = _util.zero_rows(gyr, acc)
    meta["dot_zero_records_dropped"] = int(bad.sum())
    fin = np.isfinite(gyr).all(axis=1) & np.isfinite(acc).all(axis=1) & np.isfinite(t_dot)
    _util.count_skip(meta, "imu", int((~fin & ~bad).sum()))
    keep = ~bad & fin

    if clock_offset is None:
        offset, corr, how = _find_offset(cols, t_dot, gyr, acc, keep, air, offset_signal, offset_search_s, dot_file)
        meta["clock_offset_s"] = offset
        meta["clock_offset_correlation"] = corr
        meta["clock_offset_method"] = how
    else:
        offset = float(clock_offset)
        meta["clock_offset_s"] = offset
        meta["clock_offset_method"] = "given"
    t = t_dot + offset
    imu = ImuStream(t[keep], gyr[keep], acc[keep])
    mag_stream = None
    if has_mag:
        mag_stream = MagStream(t[keep], mag[keep], "a.u.")
        _util.add_note(meta, "DOT magnetometer in arbitrary units, uncalibrated (needs at least a hard-iron calibration)")
    else:
        _util.add_note(meta, f"DOT{dot} has no magnetometer: no magnetometer stream")

    ta = air["time"]
    span = (ta >= t[keep][0]) & (ta <= t[keep][-1]) if crop else np.ones(len(ta), bool)
    if not span.any():
        raise LogFormatError(air_file, "no AirData sample inside the DOT recording (wrong clock_offset?)")
    lat, lon = air["latitude"], air["longitude"]
    nofix = (lat == 0) & (lon == 0)
    lat, lon = np.where(nofix, np.nan, lat), np.where(nofix, np.nan, lon)
    alt = air.get("altitude_above_seaLevel", np.full(len(ta), np.nan))
    v_n, meta["gps_velocity"] = _airdata_velocity(air)
    sel = np.flatnonzero(span)
    dec = sel[_util.decimate_indices(ta[sel], gps_rate_hz)]
    extra = {k: air[k][dec] for k in ("speed", "satellites") if k in air}
    gps = GpsStream(ta[dec], np.radians(lat[dec]), np.radians(lon[dec]), alt[dec], v_n[dec], extra)
    meta["gps_decimation"] = "all samples (10 Hz)" if gps_rate_hz is None else f"first sample in each {1 / gps_rate_hz:g} s (from 10 Hz)"
    meta["gps_altitude_reference"] = "MSL (altitude_above_seaLevel), not ellipsoidal"
    _util.add_note(meta, "GPS altitude is above mean sea level, not the ellipsoid")

    ref = None
    if all(k in air for k in ("roll", "pitch", "compass_heading")):
        # Scoring side only: the reference is built last and nothing above reads it.
        latency, lat_corr = reference_latency_s, None
        if latency is None:
            try:
                latency, lat_corr = estimate_reference_latency(air)
            except ValueError:
                latency, lat_corr = 0.0, float("nan")
            if not lat_corr >= MIN_OFFSET_CORRELATION:
                _util.add_note(meta, f"reference latency not found (correlation {lat_corr:.2f}): DJI attitude times kept")
                latency = 0.0
        latency = float(latency)
        meta["reference_latency_s"] = latency
        meta["reference_latency_method"] = (
            "given" if reference_latency_s is not None else
            "DJI tilt-implied acceleration vs differentiated AirData velocity (AirData only)")
        if lat_corr is not None:
            meta["reference_latency_correlation"] = lat_corr
        if latency:
            _util.add_note(meta, f"DJI attitude lags the AirData velocity by {latency * 1e3:.0f} ms: "
                                 "the reference attitude is taken that much later (scoring only)")
        ref = ReferenceStream(ta[span], _reference_attitude(air, latency)[span], np.radians(lat[span]),
                              np.radians(lon[span]), alt[span], v_n[span])
        _util.add_note(meta, "reference position and velocity are the DJI GPS at 10 Hz (the receiver of the GPS stream)")
    else:
        meta.pop("heading_reference", None)
        meta.pop("reference_kind", None)
        _util.add_note(meta, "AirData without roll/pitch/compass_heading: no reference")
    fix = np.isfinite(lat) & np.isfinite(lon)
    if "datetime_utc" in air and len(air["datetime_utc"]):
        meta.setdefault("date", str(air["datetime_utc"])[:10])
    if fix.any() and "datetime_utc" in air:
        dd = _declination_deg(float(lat[fix][0]), float(lon[fix][0]), air["datetime_utc"])
        if dd is not None:
            meta["magnetic_declination_deg"] = dd
            meta["declination_rad"] = math.radians(dd)  # what the estimators read
            _util.add_note(meta, f"DOT heading is magnetic, the reference is true: declination {dd:+.2f} deg (WMM) at the take-off point")
    log = SensorLog(imu=imu, mag=mag_stream, gps=gps, reference=ref, meta=meta)
    return sanitize(log, dot_file)
