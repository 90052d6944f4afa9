"""Deterministic simulator: true trajectories, ideal and corrupted sensors, test scenarios.

``simulate("car" | "flight", seed=...)`` returns a :class:`mponav.log.SensorLog` with IMU,
magnetometer, GPS and a true reference; every parameter used is recorded in its ``meta``.
Layers: :mod:`.trajectory` (motion program → true motion on WGS-84), :mod:`.sensors`
(ideal IMU from the truth, MEMS IMU / magnetometer / GPS error models, all drawing from an
``rng`` passed in), :mod:`.scenarios` (the named test cases).
"""

from mponav.sim.scenarios import SCENARIOS, ScenarioSpec, scenario_program, simulate
from mponav.sim.sensors import (
    GpsErrorModel,
    ImuErrorModel,
    ImuErrors,
    MagErrorModel,
    corrupt_imu,
    earth_field,
    gps_fixes,
    ideal_imu,
    magnetometer,
)
from mponav.sim.trajectory import MotionProgram, Segment, Trajectory, generate_trajectory

__all__ = [
    "SCENARIOS",
    "GpsErrorModel",
    "ImuErrorModel",
    "ImuErrors",
    "MagErrorModel",
    "MotionProgram",
    "ScenarioSpec",
    "Segment",
    "Trajectory",
    "corrupt_imu",
    "earth_field",
    "generate_trajectory",
    "gps_fixes",
    "ideal_imu",
    "magnetometer",
    "scenario_program",
    "simulate",
]
