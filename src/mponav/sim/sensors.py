"""Sensor models: the ideal IMU of a trajectory, MEMS IMU errors, magnetometer, GPS.

Discretisation of the ideal IMU (sample k describes the interval [t_k, t_{k+1}))
----------------------------------------------------------------------------------
gyro
    ``ω_ib_b[k] = θ_k / dt + C_bn(q_k) ω_in_n(t_k)`` where ``θ_k = rotvec(q_k⁻¹ ⊗ q_{k+1})``
    is the exact constant body rate carrying the true attitude from q_k to q_{k+1} and
    ``ω_in_n = ω_ie_n + ω_en_n`` is evaluated at t_k.  Hence the strapdown recursion
    ``q_{k+1} = q_k ⊗ exp((ω_ib_b[k] − C_bn(q_k) ω_in_n(t_k)) dt)`` reproduces the truth to
    round-off.  (Integrators that rotate the navigation frame separately differ by the
    commutator ½|ω_in||ω_nb| dt², ~1e-9 rad per step, far below the sensor noise.)
accelerometer
    ``f_b[k] = C_bn(q_mid) [(v_{k+1} − v_k)/dt + (2ω_ie_n + ω_en_n) × v_mid − g_n]``, the
    mean specific force over the interval resolved in the mid-interval attitude
    ``q_mid = q_k ⊗ exp(θ_k / 2)``, with the Coriolis/transport terms and gravity
    (:func:`mponav.earth.gravity_n`) at the mid-interval velocity and position.  A strapdown
    that resolves ``f_b`` with ``C_nb(q_k)(I + ½[θ_k×])`` (first-order rotation
    compensation) reproduces the velocity to second order in θ_k.

Every stochastic draw comes from the ``rng`` passed in, always in the same order and with
the same shapes whatever the magnitudes (a magnitude of 0 multiplies its draw by 0), so
turning one error off leaves the realisation of every other one unchanged.
"""

from __future__ import annotations

import datetime as _dt
import functools
from dataclasses import asdict, dataclass

import numpy as np
from scipy.signal import lfilter

from mponav import earth
from mponav.errors import ConfigError
from mponav.log import GpsStream
from mponav.rotation import C_nb_from_q_wxyz, q_conjugate, q_from_rotvec, q_multiply, rotvec_from_q

__all__ = [
    "MG",
    "EarthField",
    "GpsErrorModel",
    "ImuErrorModel",
    "ImuErrors",
    "MagErrorModel",
    "check_outages",
    "corrupt_imu",
    "draw_imu_errors",
    "earth_field",
    "gauss_markov",
    "gps_fixes",
    "ideal_imu",
    "magnetometer",
]

#: One milli-g in m/s² (standard gravity 9.80665 m/s²).
MG = 9.80665e-3
_DEG = np.pi / 180.0


def _rotate(C, v):
    return np.einsum("...ij,...j->...i", C, v)


def ideal_imu(traj) -> tuple[np.ndarray, np.ndarray]:
    """Error-free ``(gyr_b (rad/s), acc_b (m/s²))`` of a trajectory, ``len(traj) − 1`` samples.

    See the module docstring for the exact discretisation.
    """
    q, lat, alt, v = traj.q_wxyz, traj.lat, traj.alt, traj.v_n
    if len(q) < 2:
        raise ValueError("traj: needs at least 2 samples")
    dt = traj.dt
    theta = rotvec_from_q(q_multiply(q_conjugate(q[:-1]), q[1:]))
    C_bn = C_nb_from_q_wxyz(q[:-1]).swapaxes(-1, -2)
    w_in_n = earth.omega_ie_n(lat[:-1]) + earth.omega_en_n(lat[:-1], alt[:-1], v[:-1])
    gyr = theta / dt + _rotate(C_bn, w_in_n)

    q_mid = q_multiply(q[:-1], q_from_rotvec(0.5 * theta))
    v_mid = 0.5 * (v[:-1] + v[1:])
    lat_mid, alt_mid = 0.5 * (lat[:-1] + lat[1:]), 0.5 * (alt[:-1] + alt[1:])
    rate = 2.0 * earth.omega_ie_n(lat_mid) + earth.omega_en_n(lat_mid, alt_mid, v_mid)
    f_n = np.diff(v, axis=0) / dt + np.cross(rate, v_mid) - earth.gravity_n(lat_mid, alt_mid)
    acc = _rotate(C_nb_from_q_wxyz(q_mid).swapaxes(-1, -2), f_n)
    return gyr, acc


@dataclass(frozen=True)
class ImuErrorModel:
    """MEMS IMU errors, ADIS16407 class.  Every value is a 1σ per axis.

    Turn-on biases are constant over a run; the in-run bias is a first-order Gauss-Markov
    process with the given steady-state σ ("bias instability") and correlation time,
    started in its stationary distribution.  White noise per sample is
    ``ARW / √dt`` (samples are interval means).  The sensor reads
    ``M x + b(t) + noise`` with ``M = I + diag(scale factor errors) + misalignment``
    (independent off-diagonal terms, a non-orthogonal axis set).

    The ADIS16407 datasheet gives an in-run gyro bias stability of 0.007 °/s and an angle
    random walk of 2 °/√h; the other numbers are typical of that class.
    """

    gyro_bias_turn_on_dps: float = 0.2
    gyro_bias_instability_dps: float = 0.007
    gyro_bias_corr_time_s: float = 100.0
    gyro_arw_dps_per_sqrt_h: float = 2.0
    gyro_scale_factor_ppm: float = 3000.0
    gyro_misalignment_deg: float = 0.1
    acc_bias_turn_on_mg: float = 3.0
    acc_bias_instability_mg: float = 0.2
    acc_bias_corr_time_s: float = 100.0
    acc_vrw_mps_per_sqrt_h: float = 0.1
    acc_scale_factor_ppm: float = 3000.0
    acc_misalignment_deg: float = 0.1

    def __post_init__(self):
        for name, value in asdict(self).items():
            if not np.isfinite(value) or value < 0:
                raise ConfigError(f"ImuErrorModel.{name} must be finite and >= 0, got {value}")
        for name in ("gyro_bias_corr_time_s", "acc_bias_corr_time_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"ImuErrorModel.{name} must be > 0")

    @classmethod
    def ideal(cls) -> ImuErrorModel:
        """No errors at all."""
        return cls(**{k: 0.0 for k in asdict(cls()) if not k.endswith("corr_time_s")})

    def as_dict(self) -> dict:
        return {"description": "ADIS16407-class MEMS IMU, 1-sigma per axis", **asdict(self)}


@dataclass
class ImuErrors:
    """One realisation of :class:`ImuErrorModel` (SI units).

    ``gyro_bias_b``/``acc_bias_b`` are the total biases (turn-on + in-run) per sample.
    """

    gyro_bias_b: np.ndarray
    acc_bias_b: np.ndarray
    gyro_bias_turn_on_b: np.ndarray
    acc_bias_turn_on_b: np.ndarray
    gyro_M: np.ndarray
    acc_M: np.ndarray
    gyro_noise_sigma_rps: float
    acc_noise_sigma_mps2: float


def gauss_markov(n: int, dt: float, sigma: float, tau_s: float, rng, dim: int = 3) -> np.ndarray:
    """First-order Gauss-Markov process ``(n, dim)``, exact discretisation, stationary start:
    ``b_{k+1} = φ b_k + σ √(1 − φ²) w_k`` with ``φ = exp(−dt/τ)``, ``b_0 ~ N(0, σ²)``."""
    w = rng.standard_normal((n, dim))
    phi = np.exp(-dt / tau_s)
    drive = sigma * np.sqrt(1.0 - phi * phi) * w
    drive[0] = sigma * w[0]
    return lfilter([1.0], [1.0, -phi], drive, axis=0)


def _error_matrix(scale_ppm: float, misalign_deg: float, rng) -> np.ndarray:
    sf = rng.standard_normal(3) * scale_ppm * 1e-6
    off = rng.standard_normal(6) * misalign_deg * _DEG
    M = np.eye(3) + np.diag(sf)
    M[[0, 0, 1, 1, 2, 2], [1, 2, 0, 2, 0, 1]] = off
    return M


def draw_imu_errors(n: int, rate_hz: float, model: ImuErrorModel, rng) -> ImuErrors:
    """Draw biases, scale factors and misalignments for ``n`` samples at ``rate_hz``."""
    dt = 1.0 / rate_hz
    m = model
    g_on = rng.standard_normal(3) * m.gyro_bias_turn_on_dps * _DEG
    a_on = rng.standard_normal(3) * m.acc_bias_turn_on_mg * MG
    gyro_M = _error_matrix(m.gyro_scale_factor_ppm, m.gyro_misalignment_deg, rng)
    acc_M = _error_matrix(m.acc_scale_factor_ppm, m.acc_misalignment_deg, rng)
    g_gm = gauss_markov(n, dt, m.gyro_bias_instability_dps * _DEG, m.gyro_bias_corr_time_s, rng)
    a_gm = gauss_markov(n, dt, m.acc_bias_instability_mg * MG, m.acc_bias_corr_time_s, rng)
    return ImuErrors(
        gyro_bias_b=g_on + g_gm,
        acc_bias_b=a_on + a_gm,
        gyro_bias_turn_on_b=g_on,
        acc_bias_turn_on_b=a_on,
        gyro_M=gyro_M,
        acc_M=acc_M,
        # ARW in °/√h → rad/√s, then per-sample σ of an interval mean.
        gyro_noise_sigma_rps=m.gyro_arw_dps_per_sqrt_h * _DEG / 60.0 * np.sqrt(rate_hz),
        acc_noise_sigma_mps2=m.acc_vrw_mps_per_sqrt_h / 60.0 * np.sqrt(rate_hz),
    )


def corrupt_imu(gyr_b, acc_b, rate_hz: float, model: ImuErrorModel, rng):
    """Measured ``(gyr_b, acc_b, errors)`` from ideal signals: ``M x + b(t) + white noise``."""
    gyr_b, acc_b = np.asarray(gyr_b, float), np.asarray(acc_b, float)
    n = len(gyr_b)
    if gyr_b.shape != (n, 3) or acc_b.shape != (n, 3):
        raise ValueError(f"gyr_b and acc_b must both be (n, 3), got {gyr_b.shape} and {acc_b.shape}")
    err = draw_imu_errors(n, rate_hz, model, rng)
    gyr = gyr_b @ err.gyro_M.T + err.gyro_bias_b + err.gyro_noise_sigma_rps * rng.standard_normal((n, 3))
    acc = acc_b @ err.acc_M.T + err.acc_bias_b + err.acc_noise_sigma_mps2 * rng.standard_normal((n, 3))
    return gyr, acc, err


@dataclass(frozen=True)
class MagErrorModel:
    """Magnetometer distortion and noise: ``m = S @ m_b + h + noise`` (µT).

    ``soft_iron`` S is symmetric positive definite near the identity (±10 %);
    ``hard_iron_uT`` h is a constant body-frame offset; ``noise_uT`` the white noise σ per
    axis.  A calibration recovers ``m_b = S⁻¹ (m − h)``.
    """

    soft_iron: tuple[tuple[float, float, float], ...] = (
        (1.08, 0.04, -0.03),
        (0.04, 0.93, 0.05),
        (-0.03, 0.05, 1.02),
    )
    hard_iron_uT: tuple[float, float, float] = (8.0, -5.0, 4.0)
    noise_uT: float = 0.3

    def __post_init__(self):
        S = np.asarray(self.soft_iron, dtype=float)
        if S.shape != (3, 3) or not np.allclose(S, S.T, rtol=0, atol=1e-12):
            raise ConfigError("MagErrorModel.soft_iron must be a symmetric 3x3 matrix")
        if not (np.linalg.eigvalsh(S) > 0).all():
            raise ConfigError("MagErrorModel.soft_iron must be positive definite")
        if np.asarray(self.hard_iron_uT, dtype=float).shape != (3,):
            raise ConfigError("MagErrorModel.hard_iron_uT must have 3 components")
        if not self.noise_uT >= 0:
            raise ConfigError(f"MagErrorModel.noise_uT must be >= 0, got {self.noise_uT}")

    @classmethod
    def ideal(cls) -> MagErrorModel:
        return cls(soft_iron=tuple(map(tuple, np.eye(3))), hard_iron_uT=(0.0, 0.0, 0.0), noise_uT=0.0)

    def as_dict(self) -> dict:
        return {
            "soft_iron": [list(map(float, r)) for r in self.soft_iron],
            "hard_iron_uT": list(map(float, self.hard_iron_uT)),
            "noise_uT": float(self.noise_uT),
        }


@dataclass(frozen=True)
class EarthField:
    """The WMM geomagnetic field at one place and date."""

    field_n_uT: np.ndarray  # NED components
    declination_rad: float
    inclination_rad: float
    model: str
    decimal_year: float


@functools.lru_cache(maxsize=8)
def _geomag(year: int):
    from pygeomag import GeoMag

    return GeoMag(base_year=year)


def earth_field(lat: float, lon: float, alt: float, date: _dt.date) -> EarthField:
    """WMM field (via pygeomag) at ``lat``, ``lon`` (rad), ``alt`` (m) on ``date``."""
    from pygeomag import decimal_year_from_date

    year = decimal_year_from_date(date)
    try:
        gm = _geomag(int(date.year))
        r = gm.calculate(
            glat=float(np.degrees(lat)), glon=float(np.degrees(lon)), alt=float(alt) / 1000.0, time=year
        )
    except ValueError as exc:
        raise ConfigError(f"date {date}: no World Magnetic Model coefficients ({exc})") from None
    field = np.array([r.x, r.y, r.z]) * 1e-3  # nT → µT
    return EarthField(field, float(np.radians(r.d)), float(np.radians(r.i)), gm.model, float(year))


def magnetometer(q_wxyz, field_n_uT, model: MagErrorModel, rng) -> np.ndarray:
    """Distorted, noisy magnetometer readings (µT) at attitudes ``q_wxyz`` ``(n, 4)``."""
    q = np.asarray(q_wxyz, dtype=float)
    m_b = _rotate(C_nb_from_q_wxyz(q).swapaxes(-1, -2), np.asarray(field_n_uT, dtype=float))
    S = np.asarray(model.soft_iron, dtype=float)
    noise = rng.standard_normal(m_b.shape) * model.noise_uT
    return m_b @ S.T + np.asarray(model.hard_iron_uT, dtype=float) + noise


@dataclass(frozen=True)
class GpsErrorModel:
    """Civil GPS receiver errors, 1σ per axis.

    White position noise (north and east each ``horizontal_sigma_m``, vertical
    ``vertical_sigma_m``) plus an optional slowly varying first-order Gauss-Markov error
    (``gm_*_sigma_m``, correlation time ``gm_corr_time_s``; off by default), and white
    NED velocity noise ``velocity_sigma_mps``.
    """

    horizontal_sigma_m: float = 2.5
    vertical_sigma_m: float = 5.0
    velocity_sigma_mps: float = 0.1
    gm_horizontal_sigma_m: float = 0.0
    gm_vertical_sigma_m: float = 0.0
    gm_corr_time_s: float = 60.0

    def __post_init__(self):
        for name, value in asdict(self).items():
            if not np.isfinite(value) or value < 0:
                raise ConfigError(f"GpsErrorModel.{name} must be finite and >= 0, got {value}")
        if not self.gm_corr_time_s > 0:
            raise ConfigError("GpsErrorModel.gm_corr_time_s must be > 0")

    @classmethod
    def ideal(cls) -> GpsErrorModel:
        return cls(0.0, 0.0, 0.0, 0.0, 0.0)

    def as_dict(self) -> dict:
        return asdict(self)


def check_outages(outages) -> list[tuple[float, float]]:
    """Validated GPS outage windows ``[(t_start, t_end), ...]`` (s)."""
    out = []
    for i, w in enumerate(outages):
        try:
            t0, t1 = (float(x) for x in w)
        except (TypeError, ValueError):
            raise ConfigError(f"gps_outages[{i}] must be a pair (t_start, t_end), got {w!r}") from None
        if not (np.isfinite(t0) and np.isfinite(t1) and t0 < t1):
            raise ConfigError(f"gps_outages[{i}] must have finite t_start < t_end, got {w!r}")
        out.append((t0, t1))
    return out


def gps_fixes(t, lat, lon, alt, v_n, model: GpsErrorModel, rng, outages=()) -> GpsStream:
    """GPS fixes at the true states given (one fix per row), minus those inside outages.

    Noise is drawn for every epoch before the outages are removed, so an outage does not
    change the fixes outside it.  Fixes with ``t_start <= t <= t_end`` are dropped.
    ``extra`` holds ``speed`` (horizontal, m/s) and ``course`` (rad, atan2(v_E, v_N)) of
    the measured velocity (meaningless at rest, as from a real receiver).
    """
    t, lat, lon, alt = (np.asarray(x, dtype=float) for x in (t, lat, lon, alt))
    v_n = np.asarray(v_n, dtype=float)
    windows = check_outages(outages)
    n = len(t)
    sig = np.array([model.horizontal_sigma_m, model.horizontal_sigma_m, model.vertical_sigma_m])
    white = rng.standard_normal((n, 3)) * sig
    v_noise = rng.standard_normal((n, 3)) * model.velocity_sigma_mps
    dt = float(np.median(np.diff(t))) if n > 1 else 1.0
    gm = gauss_markov(n, dt, 1.0, model.gm_corr_time_s, rng)
    gm *= np.array([model.gm_horizontal_sigma_m, model.gm_horizontal_sigma_m, model.gm_vertical_sigma_m])
    e_n = white + gm
    R_N, R_E = earth.radii(lat)
    lat_m = lat + e_n[:, 0] / (R_N + alt)
    lon_m = lon + e_n[:, 1] / ((R_E + alt) * np.cos(lat))
    alt_m = alt - e_n[:, 2]
    v_m = v_n + v_noise
    keep = np.ones(n, dtype=bool)
    for t0, t1 in windows:
        keep &= ~((t >= t0) & (t <= t1))
    extra = {"speed": np.hypot(v_m[:, 0], v_m[:, 1]), "course": np.arctan2(v_m[:, 1], v_m[:, 0])}
    return GpsStream(t, lat_m, lon_m, alt_m, v_m, extra).subset(keep)
