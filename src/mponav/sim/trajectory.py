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

Vehicles that do not move along their body x axis

* multirotor (:class:`MultirotorSegment`): the velocity is commanded, not the attitude.
  Each segment holds a horizontal velocity (speed and direction relative to the nose:
  0° forward, 90° right, 180° backwards), a climb rate and a yaw rate.  The velocity is
  either fixed in NED during the segment (its direction taken from the *nominal* heading
  at the segment start, ψ0 + Σ r_i T_i of the segments before, so the nose can yaw under
  a straight path) or, with ``follow_yaw``, fixed relative to the nose (a curve; strafing
  with the nose turning the other way is an orbit around a point ahead).  Segments are
  blended by the same C² ramps (weights ``w_j(t)`` summing to one, width
  ``ramp_velocity_s``), so velocity, acceleration and hence tilt are smooth.  Thrust is
  along body −z only: the body z axis is along −f_n with ``f_n = a_n + (2ω_ie + ω_en) × v
  − g_n``, and roll/pitch are the tilt that puts it there for the commanded yaw
  (``z' = R_z(−ψ) z_b = [cos φ sin θ, −sin φ, cos φ cos θ]``).
* rover (:class:`RoverSegment`): a ground vehicle on terrain; signed speed along body x
  (negative = reversing), yaw rate (point turns at zero speed), and the terrain's pitch
  and roll, each a smoothed piecewise-constant command.  ``v_n = V x_b`` as for the car.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.integrate import cumulative_trapezoid

from mponav import earth
from mponav.errors import ConfigError
from mponav.rotation import q_canonical, q_wxyz_from_euler, wrap_pi

__all__ = [
    "MotionProgram",
    "MultirotorSegment",
    "RoverSegment",
    "Segment",
    "Trajectory",
    "generate_trajectory",
    "smooth_command",
]

VEHICLES = ("car", "aircraft", "multirotor", "rover")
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
class MultirotorSegment:
    """One piece of a multirotor program (see the module docstring).

    ``speed_mps`` horizontal speed, ``direction_deg`` its direction relative to the nose
    (0 forward, 90 right, 180 backwards, −90 left), ``climb_mps`` vertical speed (up +),
    ``yaw_rate_dps`` yaw rate; ``follow_yaw``: the velocity turns with the nose.
    """

    duration_s: float
    speed_mps: float = 0.0
    direction_deg: float = 0.0
    climb_mps: float = 0.0
    yaw_rate_dps: float = 0.0
    follow_yaw: bool = False
    label: str = ""


@dataclass(frozen=True)
class RoverSegment:
    """One piece of a rover program: signed speed along body x (negative reverses), yaw
    rate, and the terrain's pitch (nose up +) and roll (right side down +)."""

    duration_s: float
    speed_mps: float = 0.0
    yaw_rate_dps: float = 0.0
    pitch_deg: float = 0.0
    roll_deg: float = 0.0
    label: str = ""


_SEGMENT_TYPES = {
    "car": Segment, "aircraft": Segment, "multirotor": MultirotorSegment, "rover": RoverSegment,
}


@dataclass(frozen=True)
class MotionProgram:
    """A vehicle, its initial state and its segments.

    ``ramp_*_s`` are the widths of the smoothing ramps of each command (s);
    ``roll_per_g_deg`` is the car's outward body roll per g of lateral acceleration and
    ``camber_roll_deg`` its constant roll (road camber, uneven load).  ``ramp_velocity_s``
    smooths the velocity (multirotor) or speed (rover) commands; the rover's terrain pitch
    and roll use ``ramp_pitch_s``.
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
    ramp_velocity_s: float = 4.0

    def __post_init__(self):
        if self.vehicle not in VEHICLES:
            raise ConfigError(f"vehicle must be one of {VEHICLES}, got {self.vehicle!r}")
        if not self.segments:
            raise ConfigError("motion program: no segments")
        for name in ("ramp_accel_s", "ramp_yaw_rate_s", "ramp_bank_s", "ramp_pitch_s",
                     "ramp_velocity_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"motion program: {name} must be > 0, got {getattr(self, name)}")
        if self.initial_speed_mps < 0:
            raise ConfigError(f"initial_speed_mps must be >= 0, got {self.initial_speed_mps}")
        kind = _SEGMENT_TYPES[self.vehicle]
        for i, s in enumerate(self.segments):
            where = f"segment {i} ({getattr(s, 'label', '') or 'unnamed'})"
            if not isinstance(s, kind):
                raise ConfigError(f"{where}: a {self.vehicle} program takes {kind.__name__}s")
            if not s.duration_s > 0:
                raise ConfigError(f"{where}: duration_s must be > 0, got {s.duration_s}")
            if kind is MultirotorSegment:
                if not (0 <= s.speed_mps <= 30 and abs(s.climb_mps) <= 10):
                    raise ConfigError(
                        f"{where}: speed_mps must be in [0, 30] and |climb_mps| <= 10")
                continue
            if kind is RoverSegment:
                if abs(s.speed_mps) > 10 or abs(s.pitch_deg) >= 30 or abs(s.roll_deg) >= 30:
                    raise ConfigError(f"{where}: |speed_mps| must be <= 10 and |pitch_deg|, "
                                      "|roll_deg| < 30")
                continue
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
    the continuous heading; ``speed`` is ``|v_n|`` (the car's and aircraft's V).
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
    if program.vehicle in ("multirotor", "rover"):
        return _generate_holonomic(program, t, float(lat0), float(lon0), float(alt0))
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


def _positions(t, v_n, lat0, lon0, alt0):
    """Geodetic position, the trapezoidal integral of the NED velocity (as above)."""
    alt = alt0 - cumulative_trapezoid(v_n[:, 2], t, initial=0.0)
    lat = np.full(len(t), lat0)
    for _ in range(4):
        R_N, _ = earth.radii(lat)
        lat = lat0 + cumulative_trapezoid(v_n[:, 0] / (R_N + alt), t, initial=0.0)
    _, R_E = earth.radii(lat)
    lon = lon0 + cumulative_trapezoid(v_n[:, 1] / ((R_E + alt) * np.cos(lat)), t, initial=0.0)
    return lat, wrap_pi(lon), alt


def _blend_weights(t, boundaries_s, ramp_s):
    """Weights ``w_j(t)`` of the segments (sum 1) and their time derivatives, ``(m, n)``:
    segment j fades in over the ramp centred on its start and out over the one centred on
    its end (the first is on from the start, the last continues after the end)."""
    b = np.asarray(boundaries_s, dtype=float)
    m = len(b) - 1
    on = np.ones((m + 1, len(t)))  # on[j]: S of the ramp at boundary j (1 for j = 0)
    on_rate = np.zeros_like(on)
    on[m] = 0.0
    for j in range(1, m):
        c = np.clip((t - b[j]) / ramp_s + 0.5, 0.0, 1.0)
        on[j] = _smootherstep(c)
        on_rate[j] = 30.0 * c**2 * (1.0 - c) ** 2 / ramp_s
    return on[:-1] - on[1:], on_rate[:-1] - on_rate[1:]


def _generate_holonomic(program: MotionProgram, t, lat0, lon0, alt0) -> Trajectory:
    b = program.boundaries_s
    seg = program.segments
    deg = np.pi / 180.0
    psi0 = program.initial_yaw_deg * deg
    yaw_rate, dyaw, _ = smooth_command(
        t, b, [s.yaw_rate_dps * deg for s in seg], program.ramp_yaw_rate_s
    )
    yaw = psi0 + dyaw

    if program.vehicle == "rover":
        speed, _, _ = smooth_command(t, b, [s.speed_mps for s in seg], program.ramp_velocity_s)
        speed = np.where(np.abs(speed) < 1e-9, 0.0, speed)  # a commanded stop is a stop
        pitch, _, _ = smooth_command(t, b, [s.pitch_deg * deg for s in seg], program.ramp_pitch_s)
        roll, _, _ = smooth_command(t, b, [s.roll_deg * deg for s in seg], program.ramp_pitch_s)
        cp = np.cos(pitch)
        v_n = speed[:, None] * np.stack([cp * np.cos(yaw), cp * np.sin(yaw), -np.sin(pitch)], -1)
        lat, lon, alt = _positions(t, v_n, lat0, lon0, alt0)
    else:
        # Horizontal velocity: the segments' velocities V_j(t) blended by C² weights.
        w, w_rate = _blend_weights(t, b, program.ramp_velocity_s)
        nominal = psi0 + np.concatenate([[0.0], np.cumsum([s.yaw_rate_dps * deg * s.duration_s
                                                           for s in seg])])
        v_h = np.zeros((len(t), 2))
        a_h = np.zeros((len(t), 2))
        for j, s in enumerate(seg):
            if s.speed_mps == 0.0:
                continue
            if s.follow_yaw:
                ang = yaw + s.direction_deg * deg
                V = s.speed_mps * np.stack([np.cos(ang), np.sin(ang)], -1)
                dV = (s.speed_mps * yaw_rate)[:, None] * np.stack([-np.sin(ang), np.cos(ang)], -1)
            else:
                ang = nominal[j] + s.direction_deg * deg
                V = np.broadcast_to(s.speed_mps * np.array([np.cos(ang), np.sin(ang)]), v_h.shape)
                dV = 0.0
            v_h += w[j][:, None] * V
            a_h += w_rate[j][:, None] * V + w[j][:, None] * dV
        climb, _, climb_rate = smooth_command(
            t, b, [s.climb_mps for s in seg], program.ramp_velocity_s
        )
        v_n = np.column_stack([v_h, -climb])
        a_n = np.column_stack([a_h, -climb_rate])
        lat, lon, alt = _positions(t, v_n, lat0, lon0, alt0)
        # Thrust only: the specific force is along body −z.
        rate = 2.0 * earth.omega_ie_n(lat) + earth.omega_en_n(lat, alt, v_n)
        f_n = a_n + np.cross(rate, v_n) - earth.gravity_n(lat, alt)
        g = earth.gravity(lat, alt)
        if (-f_n[:, 2] < 0.3 * g).any():
            k = int(np.flatnonzero(-f_n[:, 2] < 0.3 * g)[0])
            raise ConfigError(f"motion program: the multirotor would need less than 0.3 g of "
                              f"vertical thrust at t = {t[k]:.2f} s (descending too hard)")
        z_b = -f_n / np.linalg.norm(f_n, axis=1, keepdims=True)
        cy, sy = np.cos(yaw), np.sin(yaw)
        # z_b in the heading frame: [cφ sθ, −sφ, cφ cθ]
        z_x = cy * z_b[:, 0] + sy * z_b[:, 1]
        z_y = -sy * z_b[:, 0] + cy * z_b[:, 1]
        roll = np.arcsin(np.clip(-z_y, -1.0, 1.0))
        pitch = np.arctan2(z_x, z_b[:, 2])

    euler = np.stack([roll, pitch, yaw], -1)
    q = q_canonical(q_wxyz_from_euler(euler))
    euler_wrapped = euler.copy()
    euler_wrapped[:, 2] = wrap_pi(yaw)
    return Trajectory(
        t=t, q_wxyz=q, euler=euler_wrapped, yaw_unwrapped=yaw, speed=np.linalg.norm(v_n, axis=1),
        v_n=v_n, lat=lat, lon=lon, alt=alt, vehicle=program.vehicle,
    )
