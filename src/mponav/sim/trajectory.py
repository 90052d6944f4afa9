"""True trajectories from a piecewise motion program, sampled on the IMU grid, on WGS-84.

A :class:`MotionProgram` is a list of :class:`Segment` s.  Each segment holds piecewise
constant *commands*: longitudinal acceleration, yaw rate (car) or bank angle (aircraft),
and a pitch target.  Every step of a command between two segments is smoothed by a
C²-continuous "smootherstep" ramp ``S(u) = 10u³ − 15u⁴ + 6u⁵`` of width ``ramp_*_s``,
centred on the segment boundary.  A centred ramp is antisymmetric about its middle, so
the integral of a command is preserved exactly: a segment with acceleration ``a`` and
duration ``T`` changes the speed by exactly ``a T`` (a car decelerating to a stop stops),
and a car segment with yaw rate ``r`` turns by exactly ``r T``.  Commands, their
integrals and the resulting attitude are therefore smooth and evaluated in closed form
(sums of ramps), without step-size effects.

Kinematics (velocity along the body x axis, no sideslip, zero angle of attack)

* car: heading ψ = ψ0 + ∫ r dt; pitch θ = road grade (the pitch command); body roll
  φ = φ_camber − k_roll · V r / g (rolls outward in a turn, ``roll_per_g_deg`` per g of
  lateral acceleration).
* aircraft: bank φ from the bank command; pitch θ = flight-path angle (the pitch
  command); coordinated turn without sideslip, ψ' = tan φ (g / V + θ' / cos θ), which is
  tan φ = V ψ' / g in level flight and keeps the lateral specific force at zero (up to the
  Earth-rate terms) while climbing or descending.

Velocity ``v_n = V [cos θ cos ψ, cos θ sin ψ, −sin θ]``, and the geodetic position is the
trapezoidal integral of :func:`mponav.earth.lla_rate` (a fixed-point iteration on the
latitude-dependent radii, converged to round-off).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.integrate import cumulative_trapezoid

from mponav import earth
from mponav.errors import ConfigError
from mponav.rotation import q_canonical, q_wxyz_from_euler, wrap_pi

__all__ = ["MotionProgram", "Segment", "Trajectory", "generate_trajectory", "smooth_command"]

VEHICLES = ("car", "aircraft")
#: Below this speed (m/s) an aircraft cannot bank (ψ' = g tan φ / V is undefined).
MIN_BANK_SPEED_MPS = 5.0


@dataclass(frozen=True)
class Segment:
    """One piece of a motion program; the commands hold for ``duration_s``.

    ``yaw_rate_dps`` is used by cars only and ``bank_deg`` by aircraft only (the other
    must be 0).  ``pitch_deg`` is the road grade (car) or flight-path angle (aircraft).
    """

    duration_s: float
    accel_mps2: float = 0.0
    yaw_rate_dps: float = 0.0
    bank_deg: float = 0.0
    pitch_deg: float = 0.0
    label: str = ""


@dataclass(frozen=True)
class MotionProgram:
    """A vehicle, its initial state and its segments.

    ``ramp_*_s`` are the widths of the smoothing ramps of each command (s);
    ``roll_per_g_deg`` is the car's outward body roll per g of lateral acceleration and
    ``camber_roll_deg`` its constant roll (road camber, uneven load).
    """

    vehicle: str
    segments: tuple[Segment, ...]
    initial_speed_mps: float = 0.0
    initial_yaw_deg: float = 0.0
    ramp_accel_s: float = 1.5
    ramp_yaw_rate_s: float = 2.0
    ramp_bank_s: float = 1.5
    ramp_pitch_s: float = 3.0
    roll_per_g_deg: float = 4.0
    camber_roll_deg: float = 0.0

    def __post_init__(self):
        if self.vehicle not in VEHICLES:
            raise ConfigError(f"vehicle must be one of {VEHICLES}, got {self.vehicle!r}")
        if not self.segments:
            raise ConfigError("motion program: no segments")
        for name in ("ramp_accel_s", "ramp_yaw_rate_s", "ramp_bank_s", "ramp_pitch_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"motion program: {name} must be > 0, got {getattr(self, name)}")
        if self.initial_speed_mps < 0:
            raise ConfigError(f"initial_speed_mps must be >= 0, got {self.initial_speed_mps}")
        for i, s in enumerate(self.segments):
            where = f"segment {i} ({s.label or 'unnamed'})"
            if not s.duration_s > 0:
                raise ConfigError(f"{where}: duration_s must be > 0, got {s.duration_s}")
            if self.vehicle == "car" and s.bank_deg != 0:
                raise ConfigError(f"{where}: a car segment cannot command bank_deg")
            if self.vehicle == "aircraft" and s.yaw_rate_dps != 0:
                raise ConfigError(f"{where}: an aircraft turns by bank_deg, not yaw_rate_dps")
            if abs(s.pitch_deg) >= 80 or abs(s.bank_deg) >= 80:
                raise ConfigError(f"{where}: |pitch_deg| and |bank_deg| must be < 80")

    @property
    def duration_s(self) -> float:
        return float(sum(s.duration_s for s in self.segments))

    @property
    def boundaries_s(self) -> np.ndarray:
        """Start times of the segments and the end time, ``(len(segments) + 1,)``."""
        return np.concatenate([[0.0], np.cumsum([s.duration_s for s in self.segments])])

    def describe(self) -> list[dict]:
        """Segments with their start and end times, JSON-friendly."""
        b = self.boundaries_s
        return [
            {"t_start_s": float(b[i]), "t_end_s": float(b[i + 1]), **asdict(s)}
            for i, s in enumerate(self.segments)
        ]


@dataclass
class Trajectory:
    """True motion sampled at ``t`` (s): attitude, NED velocity, geodetic position.

    ``euler`` is ``(roll, pitch, yaw)`` with yaw wrapped to (-π, π]; ``yaw_unwrapped`` is
    the continuous heading.
    """

    t: np.ndarray
    q_wxyz: np.ndarray
    euler: np.ndarray
    yaw_unwrapped: np.ndarray
    speed: np.ndarray
    v_n: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    alt: np.ndarray
    vehicle: str

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0])

    def __len__(self) -> int:
        return len(self.t)


def _smootherstep(u):
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10.0 + u * (-15.0 + 6.0 * u))


def _smootherstep_integral(u):
    """∫₀ᵘ S(s) ds with S clamped: 0 for u < 0, u − 1/2 for u > 1."""
    c = np.clip(u, 0.0, 1.0)
    inside = c**4 * (2.5 + c * (-3.0 + c))
    return inside + np.maximum(u - 1.0, 0.0)


def smooth_command(t, boundaries_s, values, ramp_s):
    """A piecewise-constant command with C² ramps centred on its steps, its integral and
    its derivative.

    ``values[j]`` holds on ``[boundaries_s[j], boundaries_s[j+1])``; the step at each inner
    boundary is spread over ``ramp_s`` centred on it.  Returns ``(value(t), ∫₀ᵗ value,
    d value/dt)``, all in closed form.  Before the first and after the last boundary the
    first and last values continue.
    """
    t = np.asarray(t, dtype=float)
    values = np.asarray(values, dtype=float)
    b = np.asarray(boundaries_s, dtype=float)
    value = np.full_like(t, values[0])
    integral = values[0] * t
    rate = np.zeros_like(t)
    for j in range(1, len(values)):
        step = values[j] - values[j - 1]
        if step == 0.0:
            continue
        u = (t - b[j]) / ramp_s + 0.5
        u0 = (0.0 - b[j]) / ramp_s + 0.5
        value = value + step * _smootherstep(u)
        integral = integral + step * ramp_s * (_smootherstep_integral(u) - _smootherstep_integral(u0))
        c = np.clip(u, 0.0, 1.0)
        rate = rate + step / ramp_s * 30.0 * c**2 * (1.0 - c) ** 2
    return value, integral, rate


def generate_trajectory(
    program: MotionProgram,
    *,
    lat0: float,
    lon0: float,
    alt0: float,
    rate_hz: float,
    duration_s: float | None = None,
) -> Trajectory:
    """Sample ``program`` at ``rate_hz`` from t = 0 to ``duration_s`` inclusive.

    ``lat0``, ``lon0`` in rad, ``alt0`` in m (ellipsoidal).  ``duration_s`` defaults to the
    program's duration; the program may be shorter (its last commands then continue).
    Returns ``round(duration_s * rate_hz) + 1`` samples.
    """
    if not rate_hz > 0:
        raise ConfigError(f"rate_hz must be > 0, got {rate_hz}")
    T = program.duration_s if duration_s is None else float(duration_s)
    if not T > 0:
        raise ConfigError(f"duration_s must be > 0, got {duration_s}")
    n = round(T * rate_hz) + 1
    t = np.arange(n) / rate_hz
    b = program.boundaries_s
    seg = program.segments
    deg = np.pi / 180.0

    _, dspeed, _ = smooth_command(t, b, [s.accel_mps2 for s in seg], program.ramp_accel_s)
    speed = program.initial_speed_mps + dspeed
    if (speed < -1e-6).any():
        k = int(np.flatnonzero(speed < -1e-6)[0])
        raise ConfigError(f"motion program: speed becomes negative at t = {t[k]:.2f} s")
    # Round-off of a commanded stop leaves ~1e-15 m/s: make rest exactly rest.
    speed = np.where(speed < 1e-9, 0.0, speed)

    pitch, _, pitch_rate = smooth_command(
        t, b, [s.pitch_deg * deg for s in seg], program.ramp_pitch_s
    )
    # Altitude depends on speed and pitch only, so it (and gravity) is known before heading.
    alt = alt0 + cumulative_trapezoid(speed * np.sin(pitch), t, initial=0.0)
    g = earth.gravity(lat0, alt)
    psi0 = program.initial_yaw_deg * deg
    if program.vehicle == "car":
        yaw_rate, dyaw, _ = smooth_command(
            t, b, [s.yaw_rate_dps * deg for s in seg], program.ramp_yaw_rate_s
        )
        yaw = psi0 + dyaw
        roll = program.camber_roll_deg * deg - program.roll_per_g_deg * deg * speed * yaw_rate / g
    else:
        roll, _, _ = smooth_command(t, b, [s.bank_deg * deg for s in seg], program.ramp_bank_s)
        banked = np.abs(roll) > 1e-12
        if (banked & (speed < MIN_BANK_SPEED_MPS)).any():
            k = int(np.flatnonzero(banked & (speed < MIN_BANK_SPEED_MPS))[0])
            raise ConfigError(
                f"motion program: aircraft banks at t = {t[k]:.2f} s with speed "
                f"{speed[k]:.2f} m/s < {MIN_BANK_SPEED_MPS} m/s"
            )
        # Zero sideslip: the body-y specific force V r_b − g sin φ cos θ vanishes, with
        # r_b = cos φ cos θ ψ' − sin φ θ'.  Level flight: the textbook tan φ = V ψ' / g.
        v_safe = np.maximum(speed, MIN_BANK_SPEED_MPS)
        yaw_rate = np.where(
            banked, np.tan(roll) * (g / v_safe + pitch_rate / np.cos(pitch)), 0.0
        )
        yaw = psi0 + cumulative_trapezoid(yaw_rate, t, initial=0.0)

    euler = np.stack([roll, pitch, yaw], -1)
    q = q_canonical(q_wxyz_from_euler(euler))
    cp = np.cos(pitch)
    v_n = speed[:, None] * np.stack([cp * np.cos(yaw), cp * np.sin(yaw), -np.sin(pitch)], -1)

    lat = np.full(n, float(lat0))
    for _ in range(4):  # radii vary by ~1e-6 over km: the iteration contracts fast
        R_N, _ = earth.radii(lat)
        lat = lat0 + cumulative_trapezoid(v_n[:, 0] / (R_N + alt), t, initial=0.0)
    _, R_E = earth.radii(lat)
    lon = lon0 + cumulative_trapezoid(v_n[:, 1] / ((R_E + alt) * np.cos(lat)), t, initial=0.0)
    lon = wrap_pi(lon)

    euler_wrapped = euler.copy()
    euler_wrapped[:, 2] = wrap_pi(yaw)
    return Trajectory(
        t=t, q_wxyz=q, euler=euler_wrapped, yaw_unwrapped=yaw, speed=speed, v_n=v_n,
        lat=lat, lon=lon, alt=alt, vehicle=program.vehicle,
    )
