"""The simulated test cases, "car", "flight", "multirotor" and "rover", and :func:`simulate`.

Each starts at a stated place and date (no silent geographic defaults); everything used
to generate a log is written into ``log.meta``.  The car and flight trajectories are the
same for every seed (the seed draws the sensor errors); the multirotor and rover ones are
varied by the seed too (see :func:`scenario_program`), since their point is testing
heading aiding on many body-velocity/heading combinations.

car (vehicle "car"), 300 s by default
    Near Tehran, 35.7000°N 51.4000°E, 1200 m above the ellipsoid, 2025-06-01, initial
    heading 30°, 0.8° of road camber roll.  At rest for t <= 10 s (initial alignment), pull
    away to 15 m/s, 90° turns, 25 m/s on a 3 % uphill grade, a full 360° loop at 10 m/s,
    an S-curve (+45°, −90°, +45°), a stop (at rest 152.75-159.25 s), a 90° turn at 20 m/s,
    a 3 % downhill grade, a 180° U-turn, a 60° curve, then it stops (at rest from 290 s).
    Speeds 0-25 m/s, yaw rates up to 12 °/s, lateral accelerations up to 0.36 g, body roll
    up to 1.4° outward (2.2° with the camber); the heading covers 450°.
flight (vehicle "aircraft"), 300 s by default
    Tehran Mehrabad airfield, 35.6892°N 51.3134°E, 1200 m above the ellipsoid, 2025-06-01,
    runway heading 295° (approximate).  At rest on the runway for t <= 10 s, a 20 s take-off
    run to 35 m/s, rotation to 8° and a 30 s climb at 40 m/s, level at 45 m/s, coordinated
    turns banked 30°, 45° (a full 360° turn), 35° (climbing), a 40° left/right reversal,
    a 5° descent at 40 m/s, descending and level turns (30°, 45°), an approach descent;
    up to 266 m above the start.  Bank is entered over 1.5 s: roll rates up to 56 °/s
    (45° bank), 50 °/s in the reversal; yaw rates up to 14 °/s; up to 1.44 g.
multirotor (vehicle "multirotor"), 300 s by default
    A field west of Karaj, 35.8300°N 50.9000°E, 1300 m above the ellipsoid, 2025-06-01.
    On the ground for t <= 10 s, a vertical take-off to 20 m, then hover and legs that
    mostly do NOT follow the nose: forward 10 m/s; sideways right 6 m/s straight into
    backwards 5 m/s; a 360° yaw spin hovering (45 °/s); sideways left 9 m/s; diagonals
    (45°, −135° from the nose) with the nose fixed; a straight 6 m/s line while the nose
    spins 360° (24 °/s); a forward climb / backward descent (±3 m/s, 30 m); a nose-in orbit
    (strafing right 6 m/s, yaw −20 °/s, radius 17 m); a forward curve at 12 m/s (15 °/s);
    a forward 8 m/s leg, a climbing −360° spin (30 °/s) and a back-right diagonal
    descent; then it lands (on the ground from 281 s).  Hovers between legs; thrust along
    body −z only, so the tilt is whatever the acceleration needs (up to 30°, tilt rates
    up to 25 °/s).  Speeds 4-12 m/s; of the GPS fixes above 2 m/s ~55-60 % have a course
    more than 45° off the heading.  Accelerometer white noise 4× the car's (vibration).
rover (vehicle "rover"), 300 s by default
    A gravel yard near Isfahan, 32.6500°N 51.6700°E, 1590 m above the ellipsoid,
    2025-09-15.  At rest for t <= 10.5 s, then 0.15-1.5 m/s with stops, a 90° right turn,
    point turns in place (180°, 90°), a pivot turn (0.15 m/s, 30 °/s), up a 5° slope,
    a stop on it and reversing down it, a reverse through a 96° turn, across a 4° cross
    slope, a 0.4 m/s crawl down a 3° slope, a straight 1.2 m/s reverse, and reversing into
    a parking spot; an S-curve; ~21 % of the time reversing, ~25 % at zero speed
    (point turns included).  Never faster than 1.5 m/s.

Longer ``duration_s`` repeats the middle block of the program (it starts and ends in the
same state); shorter ones truncate the program.

Seed variation (multirotor, rover): the initial heading is uniform in [0°, 360°), every
moving segment's speed is scaled by U(0.8, 1.2) (multirotor within [2, 12] m/s, rover
|v| <= 1.5 m/s), spins in place turn either way, the multirotor's yaw rates while
translating are scaled by U(0.8, 1.2) and the rover's slopes by U(0.7, 1.3).  The
structure (which segments, their durations and directions) does not change.

Varied trajectories (``vary_trajectory=True``, every scenario): the seed also draws the
trajectory's free numbers within plausible ranges (turn rates and angles, speeds, climb
and descent rates and heights, leg lengths, grades, bank angles, the initial heading),
keeping each scenario's sequence of manoeuvres; see :mod:`mponav.sim.vary`.  The sensor
noise streams are those of the same seed without it; the default (False) leaves every
log exactly as before.
"""

from __future__ import annotations

import datetime as _dt
import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from mponav.errors import ConfigError
from mponav.log import ImuStream, MagStream, ReferenceStream, SensorLog
from mponav.sim.sensors import (
    GpsErrorModel,
    ImuErrorModel,
    MagErrorModel,
    check_outages,
    corrupt_imu,
    earth_field,
    gps_fixes,
    ideal_imu,
    magnetometer,
)
from mponav.sim.trajectory import (
    MotionProgram,
    MultirotorSegment,
    RoverSegment,
    Segment,
    generate_trajectory,
)
from mponav.sim.vary import varied_program

__all__ = ["SCENARIOS", "ScenarioSpec", "scenario_program", "simulate"]

S = Segment
GRADE_3PCT_DEG = math.degrees(math.atan(0.03))


@dataclass(frozen=True)
class ScenarioSpec:
    """A named test case: start point, date and a program ``prefix + body × n + suffix``.

    ``program_options`` are extra :class:`MotionProgram` fields (ramp widths);
    ``imu_errors`` the vehicle's default IMU model (None: :class:`ImuErrorModel`'s);
    ``vary(program, rng)`` returns the seed's variant of the program (None: no variation).
    """

    name: str
    vehicle: str
    place: str
    lat_deg: float
    lon_deg: float
    alt_m: float
    date: _dt.date
    initial_yaw_deg: float
    prefix: tuple
    body: tuple
    suffix: tuple
    camber_roll_deg: float = 0.0
    description: str = ""
    program_options: tuple[tuple[str, float], ...] = ()
    imu_errors: ImuErrorModel | None = None
    vary: Callable[[MotionProgram, np.random.Generator], MotionProgram] | None = None

    def program(self, n_body: int = 1) -> MotionProgram:
        return MotionProgram(
            vehicle=self.vehicle,
            segments=self.prefix + self.body * n_body + self.suffix,
            initial_yaw_deg=self.initial_yaw_deg,
            camber_roll_deg=self.camber_roll_deg,
            **dict(self.program_options),
        )


_CAR = ScenarioSpec(
    name="car",
    vehicle="car",
    place="near Tehran, Iran",
    lat_deg=35.7,
    lon_deg=51.4,
    alt_m=1200.0,
    date=_dt.date(2025, 6, 1),
    initial_yaw_deg=30.0,
    camber_roll_deg=0.8,
    description="urban car drive: stops, 0-25 m/s, 90° turns, a 360° loop, S-curve, U-turn",
    prefix=(
        S(10.75, label="stationary (initial alignment)"),
        S(8.0, accel_mps2=1.875, label="pull away to 15 m/s"),
        S(9.25, label="straight 15 m/s"),
    ),
    body=(
        S(10.0, label="straight 15 m/s"),
        S(8.0, yaw_rate_dps=11.25, label="right turn 90°"),
        S(8.0, accel_mps2=1.25, pitch_deg=GRADE_3PCT_DEG, label="accelerate to 25 m/s uphill 3 %"),
        S(12.0, pitch_deg=GRADE_3PCT_DEG, label="straight 25 m/s uphill 3 %"),
        S(7.5, accel_mps2=-2.0, label="decelerate to 10 m/s"),
        S(36.0, yaw_rate_dps=-10.0, label="full loop 360° left at 10 m/s"),
        S(4.0, label="straight 10 m/s"),
        S(5.0, accel_mps2=1.0, label="accelerate to 15 m/s"),
        S(5.0, yaw_rate_dps=9.0, label="S-curve right 45°"),
        S(8.0, yaw_rate_dps=-11.25, label="S-curve left 90°"),
        S(5.0, yaw_rate_dps=9.0, label="S-curve right 45°"),
        S(8.0, label="straight 15 m/s"),
        S(7.5, accel_mps2=-2.0, label="brake to a stop"),
        S(8.0, label="stop (traffic light)"),
        S(10.0, accel_mps2=2.0, label="pull away to 20 m/s"),
        S(9.0, yaw_rate_dps=-10.0, label="left turn 90° at 20 m/s"),
        S(15.0, pitch_deg=-GRADE_3PCT_DEG, label="straight 20 m/s downhill 3 %"),
        S(4.0, accel_mps2=-2.0, label="decelerate to 12 m/s"),
        S(15.0, yaw_rate_dps=12.0, label="U-turn right 180° at 12 m/s"),
        S(3.0, accel_mps2=1.0, label="accelerate to 15 m/s"),
        S(10.0, label="straight 15 m/s"),
    ),
    suffix=(
        S(8.0, yaw_rate_dps=11.25, label="right turn 90°"),
        S(19.25, label="straight 15 m/s"),
        S(12.0, yaw_rate_dps=-5.0, label="gentle left curve 60°"),
        S(14.0, label="straight 15 m/s"),
        S(10.0, accel_mps2=-1.5, label="slow down to a stop"),
        S(10.75, label="parked"),
    ),
)

_FLIGHT = ScenarioSpec(
    name="flight",
    vehicle="aircraft",
    place="Tehran Mehrabad airfield, Iran (runway heading approximate)",
    lat_deg=35.6892,
    lon_deg=51.3134,
    alt_m=1200.0,
    date=_dt.date(2025, 6, 1),
    initial_yaw_deg=295.0,
    description="airfield flight: take-off run, climb, coordinated turns banked 30-45°, descent",
    prefix=(
        S(10.75, label="stationary on the runway (initial alignment)"),
        S(20.0, accel_mps2=1.75, label="take-off run to 35 m/s"),
        S(4.0, accel_mps2=1.25, pitch_deg=8.0, label="rotate, accelerate to 40 m/s"),
        S(30.0, pitch_deg=8.0, label="climb 8° at 40 m/s"),
        S(5.0, accel_mps2=1.0, label="level off, accelerate to 45 m/s"),
    ),
    body=(
        S(6.0, label="straight and level 45 m/s"),
        S(12.5, bank_deg=30.0, label="right turn 90°, bank 30°"),
        S(6.0, label="straight and level"),
        S(29.0, bank_deg=-45.0, label="left turn 360°, bank 45°"),
        S(5.0, label="straight and level"),
        S(20.0, bank_deg=35.0, pitch_deg=5.0, label="climbing right turn, bank 35°"),
        S(6.0, label="straight and level"),
        S(8.0, bank_deg=-40.0, label="reversal: left bank 40°"),
        S(1.5, label="reversal: wings level"),
        S(8.0, bank_deg=40.0, label="reversal: right bank 40°"),
        S(6.0, label="straight and level"),
    ),
    suffix=(
        S(10.0, accel_mps2=-0.5, pitch_deg=-5.0, label="descent 5°, slow to 40 m/s"),
        S(25.0, pitch_deg=-5.0, label="descent 5° at 40 m/s"),
        S(15.0, bank_deg=-30.0, pitch_deg=-4.0, label="descending left turn, bank 30°"),
        S(8.0, label="level off"),
        S(20.0, bank_deg=45.0, label="right turn, bank 45°"),
        S(10.0, label="straight and level"),
        S(18.0, pitch_deg=-3.0, label="approach descent 3°"),
        S(16.25, label="level"),
    ),
)

M = MultirotorSegment


def _vary_multirotor(program: MotionProgram, rng: np.random.Generator) -> MotionProgram:
    yaw0 = rng.uniform(0.0, 360.0)
    u = rng.uniform(size=(len(program.segments), 3))  # one fixed-size draw per segment
    segs = []
    for s, (a, b, c) in zip(program.segments, u):
        if s.speed_mps > 0:
            speed = float(np.clip(s.speed_mps * (0.8 + 0.4 * a), 2.0, 12.0))
            yaw_rate = s.yaw_rate_dps * (0.8 + 0.4 * b)
        else:  # a spin in place keeps its angle, either way round
            speed, yaw_rate = 0.0, s.yaw_rate_dps * (1.0 if c < 0.5 else -1.0)
        segs.append(replace(s, speed_mps=speed, yaw_rate_dps=yaw_rate))
    return replace(program, segments=tuple(segs), initial_yaw_deg=yaw0)


_MULTIROTOR = ScenarioSpec(
    name="multirotor",
    vehicle="multirotor",
    place="open field west of Karaj, Iran",
    lat_deg=35.83,
    lon_deg=50.90,
    alt_m=1300.0,
    date=_dt.date(2025, 6, 1),
    initial_yaw_deg=60.0,
    description="multirotor: take-off, hover, forward/sideways/backwards/diagonal legs, yaw "
                "spins hovering and while translating, an orbit, climbs/descents, landing",
    program_options=(("ramp_velocity_s", 4.0), ("ramp_yaw_rate_s", 2.0)),
    # vibration: accelerometer white noise 4x the car's
    imu_errors=ImuErrorModel(acc_vrw_mps_per_sqrt_h=0.4),
    vary=_vary_multirotor,
    prefix=(
        M(12.0, label="on the ground (initial alignment)"),
        M(8.0, climb_mps=2.5, label="take-off: vertical climb to 20 m"),
        M(6.0, label="hover"),
    ),
    body=(
        M(14.0, 10.0, 0.0, label="forward 10 m/s"),
        M(5.0, label="hover"),
        M(12.0, 6.0, 90.0, label="sideways right 6 m/s"),
        M(10.0, 5.0, 180.0, label="backwards 5 m/s (straight from the sideways leg)"),
        M(5.0, label="hover"),
        M(8.0, yaw_rate_dps=45.0, label="yaw spin 360° at 45 °/s, hovering"),
        M(4.0, label="hover"),
        M(12.0, 9.0, -90.0, label="sideways left 9 m/s"),
        M(5.0, label="hover"),
        M(12.0, 7.0, 45.0, label="diagonal forward-right 7 m/s, nose fixed"),
        M(5.0, label="hover"),
        M(12.0, 7.0, -135.0, label="diagonal back-left 7 m/s, nose fixed"),
        M(5.0, label="hover"),
        M(15.0, 6.0, 0.0, yaw_rate_dps=24.0,
          label="straight line at 6 m/s while the nose spins 360° at 24 °/s"),
        M(5.0, label="hover"),
        M(10.0, 4.0, 0.0, climb_mps=3.0, label="climb 30 m at 3 m/s, forward 4 m/s"),
        M(10.0, 4.0, 180.0, climb_mps=-3.0, label="descend 30 m at 3 m/s, backwards 4 m/s"),
        M(18.0, 6.0, 90.0, yaw_rate_dps=-20.0, follow_yaw=True,
          label="nose-in orbit: strafing right 6 m/s, yaw -20 °/s (360°, radius 17 m)"),
        M(5.0, label="hover"),
        M(14.0, 12.0, 0.0, yaw_rate_dps=15.0, follow_yaw=True,
          label="forward curve at 12 m/s, yaw 15 °/s (210°)"),
        M(25.0, 8.0, 0.0, label="forward 8 m/s (slowing from the curve)"),
        M(5.0, label="hover"),
        M(12.0, climb_mps=1.5, yaw_rate_dps=-30.0,
          label="climbing yaw spin -360° at 30 °/s, 1.5 m/s up"),
        M(12.0, 5.0, 135.0, climb_mps=-1.5, label="descend 18 m, diagonal back-right 5 m/s"),
        M(5.0, label="hover"),
    ),
    suffix=(
        M(8.0, climb_mps=-2.5, label="descend 20 m and land"),
        M(21.0, label="on the ground"),
    ),
)

R = RoverSegment
ROVER_MAX_SPEED_MPS = 1.5


def _vary_rover(program: MotionProgram, rng: np.random.Generator) -> MotionProgram:
    yaw0 = rng.uniform(0.0, 360.0)
    u = rng.uniform(size=(len(program.segments), 3))
    segs = []
    for s, (a, b, c) in zip(program.segments, u):
        speed = float(np.clip(s.speed_mps * (0.8 + 0.4 * a), -ROVER_MAX_SPEED_MPS,
                              ROVER_MAX_SPEED_MPS))
        slope = 0.7 + 0.6 * b
        yaw_rate = s.yaw_rate_dps * (1.0 if (s.speed_mps != 0 or c < 0.5) else -1.0)
        segs.append(replace(s, speed_mps=speed, yaw_rate_dps=yaw_rate,
                            pitch_deg=s.pitch_deg * slope, roll_deg=s.roll_deg * slope))
    return replace(program, segments=tuple(segs), initial_yaw_deg=yaw0)


_ROVER = ScenarioSpec(
    name="rover",
    vehicle="rover",
    place="gravel yard near Isfahan, Iran",
    lat_deg=32.65,
    lon_deg=51.67,
    alt_m=1590.0,
    date=_dt.date(2025, 9, 15),
    initial_yaw_deg=200.0,
    description="slow rover 0.15-1.5 m/s: stops, point and pivot turns, reversing (also "
                "through a turn), slopes of 3-5° pitch and a 4° cross slope",
    program_options=(("ramp_velocity_s", 3.0), ("ramp_yaw_rate_s", 2.0), ("ramp_pitch_s", 4.0)),
    vary=_vary_rover,
    prefix=(
        R(12.0, label="at rest (initial alignment)"),
        R(12.0, 1.0, label="forward 1.0 m/s"),
    ),
    body=(
        R(10.0, 1.0, yaw_rate_dps=9.0, label="right turn 90° at 1.0 m/s"),
        R(6.0, label="stop"),
        R(8.0, yaw_rate_dps=-22.5, label="point turn left 180° in place"),
        R(4.0, label="stop"),
        R(6.0, 1.2, label="forward 1.2 m/s"),
        R(12.0, 1.2, pitch_deg=5.0, label="forward 1.2 m/s up a 5° slope"),
        R(6.0, pitch_deg=5.0, label="stop on the slope"),
        R(14.0, -0.6, pitch_deg=5.0, label="reverse 0.6 m/s down the slope"),
        R(6.0, -0.6, label="reverse 0.6 m/s on level ground"),
        R(5.0, label="stop"),
        R(16.0, -0.8, yaw_rate_dps=6.0, label="reverse 0.8 m/s through a 96° turn"),
        R(5.0, label="stop"),
        R(6.0, 1.5, label="forward 1.5 m/s"),
        R(16.0, 1.5, roll_deg=4.0, label="forward 1.5 m/s across a 4° cross slope"),
        R(6.0, 1.5, label="forward 1.5 m/s"),
        R(4.0, label="stop"),
        R(6.0, 0.15, yaw_rate_dps=30.0, label="pivot turn right 180° (0.15 m/s, 30 °/s)"),
        R(4.0, label="stop"),
        R(5.0, 0.4, label="crawl 0.4 m/s"),
        R(15.0, 0.4, pitch_deg=-3.0, label="crawl 0.4 m/s down a 3° slope"),
        R(5.0, 0.4, label="crawl 0.4 m/s"),
        R(6.0, label="stop"),
        R(12.0, -1.2, label="reverse 1.2 m/s straight"),
        R(5.0, label="stop"),
        R(6.0, yaw_rate_dps=15.0, label="point turn right 90° in place"),
        R(4.0, label="stop"),
        R(6.0, 1.0, label="forward 1.0 m/s"),
        R(10.0, 1.0, yaw_rate_dps=6.0, label="S-curve right 60° at 1.0 m/s"),
        R(10.0, 1.0, yaw_rate_dps=-6.0, label="S-curve left 60° at 1.0 m/s"),
        R(15.0, 1.0, label="forward 1.0 m/s"),
    ),
    suffix=(
        R(8.0, 1.0, label="forward 1.0 m/s"),
        R(5.0, label="stop"),
        R(12.0, -0.5, yaw_rate_dps=-6.0, label="reverse 0.5 m/s into a parking spot, turning 72°"),
        R(12.0, label="parked"),
    ),
)

SCENARIOS: dict[str, ScenarioSpec] = {
    "car": _CAR, "flight": _FLIGHT, "multirotor": _MULTIROTOR, "rover": _ROVER,
}


def _spec(scenario: str) -> ScenarioSpec:
    try:
        return SCENARIOS[scenario]
    except KeyError:
        raise ConfigError(f"scenario must be one of {sorted(SCENARIOS)}, got {scenario!r}") from None


def scenario_program(
    scenario: str, duration_s: float | None = None, rng: np.random.Generator | None = None,
    *, vary_trajectory: bool = False,
) -> MotionProgram:
    """The motion program of a scenario, with the body repeated to last ``duration_s``.

    With ``rng``, scenarios that vary with the seed (multirotor, rover) return the
    variant it draws (each repetition of the body drawn anew); without, the nominal one.
    With ``vary_trajectory`` (needs ``rng``), every scenario's free numbers are drawn
    (:func:`mponav.sim.vary.varied_program`), for at least ``duration_s`` (default: the
    nominal program's duration).
    """
    spec = _spec(scenario)
    if vary_trajectory:
        if rng is None:
            raise ConfigError("vary_trajectory needs an rng")
        T = spec.program(1).duration_s if duration_s is None else float(duration_s)
        return varied_program(spec, T, rng)
    n_body = 1
    if duration_s is not None:
        fixed = sum(s.duration_s for s in spec.prefix + spec.suffix)
        body = sum(s.duration_s for s in spec.body)
        n_body = max(1, math.ceil((float(duration_s) - fixed) / body))
    program = spec.program(n_body)
    if rng is not None and spec.vary is not None:
        program = spec.vary(program, rng)
    return program


def _decimation(imu_rate_hz: float, rate_hz: float, what: str) -> int:
    if not rate_hz > 0:
        raise ConfigError(f"{what} must be > 0, got {rate_hz}")
    r = imu_rate_hz / rate_hz
    k = round(r)
    if k < 1 or abs(r - k) > 1e-9 * max(r, 1.0):
        raise ConfigError(f"{what} = {rate_hz} Hz must divide imu_rate_hz = {imu_rate_hz} Hz")
    return k


def _lists(a) -> list:
    return np.asarray(a, dtype=float).tolist()


def simulate(
    scenario: str,
    *,
    seed: int = 0,
    rng: np.random.Generator | None = None,
    duration_s: float | None = None,
    imu_rate_hz: float = 100.0,
    mag_rate_hz: float = 50.0,
    gps_rate_hz: float = 1.0,
    gps_outages=(),
    imu_errors: ImuErrorModel | None = None,
    mag_errors: MagErrorModel | None = None,
    gps_errors: GpsErrorModel | None = None,
    ideal: bool = False,
    vary_trajectory: bool = False,
) -> SensorLog:
    """A deterministic simulated log of ``scenario`` (a key of :data:`SCENARIOS`).

    Randomness comes from ``rng`` if given, else from ``np.random.default_rng(seed)``; it
    is split into independent streams for the IMU, the magnetometer and the GPS, so e.g.
    GPS outages do not change the IMU noise.  ``duration_s`` defaults to the scenario's
    300 s.  The magnetometer and GPS are sampled on the IMU grid (their rates must divide
    ``imu_rate_hz``); ``gps_outages`` is a sequence of ``(t_start, t_end)`` (s) without
    fixes.  Error models default to the classes' defaults (the multirotor's IMU model has
    more accelerometer noise); ``ideal=True`` turns every error and noise off (the
    explicit models, if also given, take precedence).  For the multirotor and rover the
    trajectory also varies with the seed (a fourth independent stream).
    ``vary_trajectory=True`` draws the trajectory's free numbers from that fourth stream
    for every scenario (see :mod:`mponav.sim.vary`; the sensor streams are unchanged); the
    log then lasts ``duration_s`` or the nominal 300 s, and ``meta["vary_trajectory"]``
    is True.

    The IMU has ``round(duration_s · imu_rate_hz)`` samples, sample k describing
    [t_k, t_k+1) (see :mod:`mponav.sim.sensors`); the reference holds the true attitude,
    position and velocity at the same t_k.  ``meta`` is JSON-serialisable.
    """
    spec = _spec(scenario)
    if not imu_rate_hz > 0:
        raise ConfigError(f"imu_rate_hz must be > 0, got {imu_rate_hz}")
    mag_step = _decimation(imu_rate_hz, mag_rate_hz, "mag_rate_hz")
    outages = check_outages(gps_outages)
    gps_step = _decimation(imu_rate_hz, gps_rate_hz, "gps_rate_hz")
    if imu_errors is None:
        imu_errors = ImuErrorModel.ideal() if ideal else (spec.imu_errors or ImuErrorModel())
    if mag_errors is None:
        mag_errors = MagErrorModel.ideal() if ideal else MagErrorModel()
    if gps_errors is None:
        gps_errors = GpsErrorModel.ideal() if ideal else GpsErrorModel()
    if rng is None:
        rng = np.random.default_rng(seed)
        seed_used = int(seed)
    else:
        seed_used = None
    rng_imu, rng_mag, rng_gps = rng.spawn(3)
    # spawned after the sensor streams, so car and flight draw exactly as before
    rng_traj = rng.spawn(1)[0] if (spec.vary is not None or vary_trajectory) else None

    if vary_trajectory:
        T = spec.program(1).duration_s if duration_s is None else float(duration_s)
        program = scenario_program(scenario, T, rng=rng_traj, vary_trajectory=True)
    else:
        program = scenario_program(scenario, duration_s, rng=rng_traj)
        T = program.duration_s if duration_s is None else float(duration_s)
    lat0, lon0 = math.radians(spec.lat_deg), math.radians(spec.lon_deg)
    traj = generate_trajectory(
        program, lat0=lat0, lon0=lon0, alt0=spec.alt_m, rate_hz=imu_rate_hz, duration_s=T
    )
    gyr0, acc0 = ideal_imu(traj)
    n = len(gyr0)
    t = traj.t[:n]
    gyr, acc, imu_err = corrupt_imu(gyr0, acc0, imu_rate_hz, imu_errors, rng_imu)

    field = earth_field(lat0, lon0, spec.alt_m, spec.date)
    i_mag = np.arange(0, n, mag_step)
    mag_b = magnetometer(traj.q_wxyz[i_mag], field.field_n_uT, mag_errors, rng_mag)

    i_gps = np.arange(0, n, gps_step)
    gps = gps_fixes(
        t[i_gps], traj.lat[i_gps], traj.lon[i_gps], traj.alt[i_gps], traj.v_n[i_gps],
        gps_errors, rng_gps, outages=outages,
    )
    reference = ReferenceStream(
        t, traj.q_wxyz[:n], traj.lat[:n], traj.lon[:n], traj.alt[:n], traj.v_n[:n]
    )

    i_1hz = np.arange(0, n, max(1, round(imu_rate_hz)))
    meta = {
        "source": "mponav-sim",
        "name": (f"sim-{scenario}{'-varied' if vary_trajectory else ''}-seed"
                 f"{seed_used if seed_used is not None else 'rng'}"),
        "scenario": scenario,
        "description": spec.description,
        "seed": seed_used,
        "vehicle": spec.vehicle,
        "units": {
            "gyr": "rad/s", "acc": "m/s^2", "mag": "uT", "lat_lon": "rad",
            "alt": "m above the WGS-84 ellipsoid", "v_n": "m/s", "t": "s",
        },
        "frames": {
            "nav": "NED", "body": "FRD",
            "reference_q_wxyz": "body to NED, Hamilton, scalar first",
        },
        "start": {
            "place": spec.place, "lat_deg": spec.lat_deg, "lon_deg": spec.lon_deg,
            "alt_m": spec.alt_m, "yaw_deg": program.initial_yaw_deg,
        },
        "date": spec.date.isoformat(),
        "duration_s": T,
        "rates_hz": {"imu": imu_rate_hz, "mag": imu_rate_hz / mag_step, "gps": imu_rate_hz / gps_step},
        "gps_outages": [list(w) for w in outages],
        "declination_rad": field.declination_rad,
        "imu_model": imu_errors.as_dict(),
        "mag_model": mag_errors.as_dict(),
        "gps_model": gps_errors.as_dict(),
        "imu_discretisation": (
            "sample k is the interval [t_k, t_k+1): gyro = rotvec(q_k^-1 q_k+1)/dt + "
            "C_bn(q_k) (w_ie_n + w_en_n)(t_k); acc = mean specific force over the interval "
            "resolved in the mid-interval attitude"
        ),
        "program": program.describe(),
        **({"vary_trajectory": True} if vary_trajectory else {}),
        "truth": {
            "mag_soft_iron": mag_errors.as_dict()["soft_iron"],
            "mag_hard_iron_uT": mag_errors.as_dict()["hard_iron_uT"],
            "mag_model_equation": "m = S m_b + h + noise (S soft iron, h hard iron, uT)",
            "mag_field_n_uT": _lists(field.field_n_uT),
            "mag_field_norm_uT": float(np.linalg.norm(field.field_n_uT)),
            "declination_rad": field.declination_rad,
            "inclination_rad": field.inclination_rad,
            "wmm_model": field.model,
            "wmm_decimal_year": field.decimal_year,
            "gyro_bias_turn_on_rps": _lists(imu_err.gyro_bias_turn_on_b),
            "acc_bias_turn_on_mps2": _lists(imu_err.acc_bias_turn_on_b),
            "gyro_M": _lists(imu_err.gyro_M),
            "acc_M": _lists(imu_err.acc_M),
            "imu_model_equation": "y = M x + b(t) + white noise",
            "gyro_noise_sigma_rps": imu_err.gyro_noise_sigma_rps,
            "acc_noise_sigma_mps2": imu_err.acc_noise_sigma_mps2,
            "bias_t_s": _lists(t[i_1hz]),
            "gyro_bias_rps": _lists(imu_err.gyro_bias_b[i_1hz]),
            "acc_bias_mps2": _lists(imu_err.acc_bias_b[i_1hz]),
        },
    }
    return SensorLog(
        imu=ImuStream(t, gyr, acc),
        mag=MagStream(t[i_mag], mag_b, "uT"),
        gps=gps,
        reference=reference,
        meta=meta,
    )
