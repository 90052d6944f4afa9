"""Trajectories drawn from the seed: the free numbers of a scenario within plausible ranges.

``simulate(scenario, seed=s, vary_trajectory=True)`` builds its motion program with
:func:`varied_program`: the scenario's segments in the same order and of the same kinds
(a car stays a car: rest, pull away, turns, grades, stops; a flight: take-off run,
climb, coordinated turns, descents; a multirotor: take-off, hovers, forward / sideways /
backward / diagonal legs, yaw spins, an orbit, climbs, landing; a rover: slow legs, point
turns, reversing, slopes), with the numbers drawn from the seed.  Deterministic: the
draws depend only on the generator and the scenario.

What is drawn (U(a, b) uniform; "angle" the nominal turn angle of the segment)

* all: initial heading U(0°, 360°); durations of plain legs, hovers, level flight and
  stops in the middle ×U(0.6, 1.6) (car, flight) or ×U(0.6, 1.5) (multirotor, rover),
  never below 3 s (shorter nominal segments, e.g. a wings-level reversal, keep theirs);
  the first segment (at rest, initial alignment) keeps its duration.  Turn angles
  ×U(0.5, 1.5) (car ×U(0.6, 1.4)), turn rates drawn separately (the duration follows).
  A group of turns (turns at most 2.5 s apart nominally: an S-curve, a reversal) is
  mirrored left/right as a whole with probability 1/2, so it keeps its shape.
* car: target speeds ×U(0.6, 1.4) within [5, 33] m/s (stops stay stops; a segment that
  accelerates (brakes) ends at least 2 m/s faster (slower) where the range allows),
  accelerations ×U(0.7, 1.3) up to 3 m/s²; yaw rates ×U(0.7, 1.4), limited to 0.45 g of lateral
  acceleration; each grade (a run of segments sharing a grade) ×U(0.5, 2) (1.5-6 %),
  uphill or downhill at random; camber roll U(0°, 1.5°).
* flight: rotation speed U(30, 40) m/s reached at U(1.4, 2.2) m/s²; later target speeds
  ×U(0.8, 1.35) within [32, 62] m/s (as for the car, at least 2 m/s of
  change); bank angles ×U(0.7, 1.25) within [15°, 55°];
  flight-path angles (per run) ×U(0.6, 1.4); descents are shortened (or flown level) so
  that the aircraft stays at least 60 m above the start.
* multirotor: take-off height U(10, 35) m at U(2, 3) m/s; leg speeds ×U(0.6, 1.5) within
  [2, 12] m/s, leg directions mirrored left/right with probability 1/2 and turned by
  U(−20°, 20°); climbs/descents ×U(0.6, 1.4) in height at ×U(0.7, 1.3) the rate (up to
  4 m/s up, 3 m/s down), never below 8 m above the ground except the landing, which
  descends exactly to the ground; spins in place ×U(0.5, 1.5) in angle at
  ×U(0.6, 1.6) the rate (within [15, 90] °/s), either way round; yaw while translating
  ×U(0.7, 1.4) in rate, either way round (a nose-following leg turns with its mirror,
  so the orbit stays nose-in), with the centripetal acceleration of a nose-following
  curve at most 5 m/s².
* rover: speeds ×U(0.6, 1.3) (sign kept, |v| in [0.1, 1.5] m/s), turn rates
  ×U(0.7, 1.3), point turns either way round, slopes (per run) ×U(0.5, 1.5).

The program is drawn segment by segment, the scenario's body repeated (each repetition
drawn anew) until, with the nominal length of the suffix, it covers ``duration_s``; the
last segment (a rest, or level flight) is then stretched if the drawn program is shorter
than ``duration_s``.  Longer programs are truncated by the simulator.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from mponav.sim.trajectory import MotionProgram, MultirotorSegment, RoverSegment, Segment

__all__ = ["varied_program"]

G = 9.80665
_GROUP_GAP_S = 2.5  # turns at most this far apart (nominal) are one group


def _u(rng, lo, hi) -> float:
    return float(rng.uniform(lo, hi))


def _target(v: float, accel_nom: float, drawn: float, lo: float, hi: float) -> float:
    """A drawn target speed in [lo, hi], at least 2 m/s above (below) the current speed
    ``v`` if the nominal segment accelerates (decelerates), as far as [lo, hi] allows."""
    if accel_nom > 0.0:
        drawn = max(drawn, v + 2.0)
    elif accel_nom < 0.0:
        drawn = min(drawn, v - 2.0)
    t = drawn
    return float(np.clip(t, lo, hi))


class _Varier:
    """State carried along the program while drawing it."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self.since_turn_s = math.inf  # nominal time since the last turn segment ended
        self.group_sign = 1.0
        self.runs: dict[str, tuple[float, float]] = {}  # name -> (nominal, drawn value)
        # speed (car, flight) / altitude (flight, multirotor), nominal and drawn
        self.v_nom = 0.0
        self.v = 0.0
        self.h_nom = 0.0
        self.h = 0.0

    # -- helpers shared by the vehicles --
    def turn_sign(self, turning: bool, duration_nom: float) -> float:
        """+1 / −1 mirror of the current turn group (call once per segment)."""
        if turning:
            if self.since_turn_s > _GROUP_GAP_S:
                self.group_sign = 1.0 if self.rng.uniform() < 0.5 else -1.0
            self.since_turn_s = 0.0
        else:
            self.since_turn_s += duration_nom
        return self.group_sign

    def run_value(self, name: str, nominal: float, draw) -> float:
        """A value shared by consecutive segments with the same nominal (a grade run)."""
        if nominal == 0.0:
            self.runs.pop(name, None)
            return 0.0
        prev = self.runs.get(name)
        if prev is not None and prev[0] == nominal:
            return prev[1]
        value = draw(nominal)
        self.runs[name] = (nominal, value)
        return value

    def leg(self, duration_s: float, lo: float, hi: float) -> float:
        if duration_s < 3.0:
            return duration_s
        return max(3.0, duration_s * _u(self.rng, lo, hi))

    # -- car --------------------------------------------------------------------------
    def car(self, s: Segment, first: bool) -> Segment:
        r = self.rng
        v1_nom = self.v_nom + s.accel_mps2 * s.duration_s
        self.v_nom = v1_nom
        sign = self.turn_sign(s.yaw_rate_dps != 0.0, s.duration_s)
        pitch = self.run_value(
            "pitch", s.pitch_deg,
            lambda p: p * _u(r, 0.5, 2.0) * (1.0 if r.uniform() < 0.5 else -1.0))
        if first:
            return replace(s, pitch_deg=pitch)
        if s.accel_mps2 != 0.0:
            target = 0.0 if v1_nom < 0.5 else _target(
                self.v, s.accel_mps2, v1_nom * _u(r, 0.6, 1.4), 5.0, 33.0)
            a = min(3.0, abs(s.accel_mps2) * _u(r, 0.7, 1.3))
            dur = max(3.0, abs(target - self.v) / a)
            accel = (target - self.v) / dur
            self.v = target
            return replace(s, duration_s=dur, accel_mps2=accel, pitch_deg=pitch)
        if s.yaw_rate_dps != 0.0:
            angle = abs(s.yaw_rate_dps * s.duration_s) * _u(r, 0.6, 1.4)
            rate = abs(s.yaw_rate_dps) * _u(r, 0.7, 1.4)
            rate = min(rate, math.degrees(0.45 * G / max(self.v, 1.0)))
            dur = max(3.0, angle / rate)
            yaw_rate = math.copysign(angle / dur, s.yaw_rate_dps) * sign
            return replace(s, duration_s=dur, yaw_rate_dps=yaw_rate, pitch_deg=pitch)
        return replace(s, duration_s=self.leg(s.duration_s, 0.6, 1.6), pitch_deg=pitch)

    # -- fixed-wing aircraft ----------------------------------------------------------
    def aircraft(self, s: Segment, first: bool) -> Segment:
        r = self.rng
        v0_nom = self.v_nom
        v1_nom = v0_nom + s.accel_mps2 * s.duration_s
        self.v_nom = v1_nom
        sign = self.turn_sign(s.bank_deg != 0.0, s.duration_s)
        pitch = self.run_value("pitch", s.pitch_deg, lambda p: p * _u(r, 0.6, 1.4))
        v0 = self.v
        if first:
            dur, accel, bank = s.duration_s, s.accel_mps2, s.bank_deg
        elif s.accel_mps2 != 0.0:
            if v0_nom == 0.0:  # the take-off run
                target = _u(r, 30.0, 40.0)
                dur = target / _u(r, 1.4, 2.2)
            else:
                target = _target(v0, s.accel_mps2, v1_nom * _u(r, 0.8, 1.35), 32.0, 62.0)
                a = float(np.clip(abs(s.accel_mps2) * _u(r, 0.7, 1.3), 0.3, 2.0))
                dur = max(3.0, abs(target - v0) / a)
            accel = (target - v0) / dur
            bank = 0.0
            self.v = target
        elif s.bank_deg != 0.0:
            bank = float(np.clip(abs(s.bank_deg) * _u(r, 0.7, 1.25), 15.0, 55.0))
            rate_nom = G * math.tan(math.radians(s.bank_deg)) / max(v0_nom, 5.0)
            angle_nom = abs(rate_nom) * s.duration_s
            angle = angle_nom * _u(r, 0.5, 1.5)
            rate = G * math.tan(math.radians(bank)) / max(v0, 5.0)
            dur = max(4.0, angle / rate)
            bank = math.copysign(bank, s.bank_deg) * sign
            accel = 0.0
        else:
            dur, accel, bank = self.leg(s.duration_s, 0.6, 1.6), 0.0, 0.0
        v_mean = v0 + 0.5 * accel * dur
        if pitch < 0.0:  # stay at least 60 m above the start
            sink = v_mean * math.sin(math.radians(-pitch))
            room = self.h - 60.0
            if room < 3.0 * sink:
                pitch = 0.0
                self.runs.pop("pitch", None)
            elif room < sink * dur:
                dur = room / sink
        self.h += v_mean * math.sin(math.radians(pitch)) * dur
        return replace(s, duration_s=dur, accel_mps2=accel, bank_deg=bank, pitch_deg=pitch)

    # -- multirotor -------------------------------------------------------------------
    def multirotor(self, s: MultirotorSegment, first: bool) -> MultirotorSegment:
        r = self.rng
        h_nom0 = self.h_nom
        self.h_nom += s.climb_mps * s.duration_s
        if first:
            return s
        dur = self.leg(s.duration_s, 0.6, 1.5)
        speed, direction, yaw_rate = s.speed_mps, s.direction_deg, s.yaw_rate_dps
        mirror = 1.0
        if s.speed_mps > 0.0:
            speed = float(np.clip(s.speed_mps * _u(r, 0.6, 1.5), 2.0, 12.0))
            mirror = -1.0 if r.uniform() < 0.5 else 1.0
            direction = mirror * s.direction_deg + _u(r, -20.0, 20.0)
        if s.yaw_rate_dps != 0.0:
            way = 1.0 if r.uniform() < 0.5 else -1.0
            if s.follow_yaw:  # mirrored together: a nose-in orbit stays nose-in
                way = mirror
            angle = abs(s.yaw_rate_dps * s.duration_s) * _u(r, 0.5, 1.5)
            if s.speed_mps == 0.0:  # a spin in place
                rate = float(np.clip(abs(s.yaw_rate_dps) * _u(r, 0.6, 1.6), 15.0, 90.0))
            else:
                rate = abs(s.yaw_rate_dps) * _u(r, 0.7, 1.4)
                if s.follow_yaw:  # centripetal acceleration V r <= 5 m/s²
                    rate = min(rate, math.degrees(5.0 / speed))
            dur = max(4.0, angle / rate)
            yaw_rate = way * math.copysign(angle / dur, s.yaw_rate_dps)
        climb = 0.0
        if s.climb_mps != 0.0:
            rate = abs(s.climb_mps) * _u(r, 0.7, 1.3)
            if s.climb_mps > 0.0:
                if h_nom0 == 0.0:  # the take-off
                    dz = _u(r, 10.0, 35.0)
                else:
                    dz = abs(s.climb_mps * s.duration_s) * _u(r, 0.6, 1.4)
                rate = min(rate, 4.0)
            elif abs(self.h_nom) < 1e-6:  # the landing: exactly down to the ground
                dz = self.h
                rate = min(rate, 3.0)
            else:
                dz = min(abs(s.climb_mps * s.duration_s) * _u(r, 0.6, 1.4), self.h - 8.0)
                rate = min(rate, 3.0)
            if dz > 0.5:
                if s.yaw_rate_dps == 0.0:
                    dur = max(3.0, dz / rate)  # the climb sets the duration
                dur = max(dur, dz / rate)
                climb = math.copysign(dz / dur, s.climb_mps)
                self.h += climb * dur
        return replace(s, duration_s=dur, speed_mps=speed, direction_deg=direction,
                       climb_mps=climb, yaw_rate_dps=yaw_rate)

    # -- rover ------------------------------------------------------------------------
    def rover(self, s: RoverSegment, first: bool) -> RoverSegment:
        r = self.rng
        def slope(p):
            return float(np.clip(p * _u(r, 0.5, 1.5), -10.0, 10.0))

        pitch = self.run_value("pitch", s.pitch_deg, slope)
        roll = self.run_value("roll", s.roll_deg, slope)
        if first:
            return s
        dur = self.leg(s.duration_s, 0.6, 1.5)
        speed = s.speed_mps
        if speed != 0.0:
            speed = math.copysign(float(np.clip(abs(speed) * _u(r, 0.6, 1.3), 0.1, 1.5)), speed)
        yaw_rate = s.yaw_rate_dps
        if yaw_rate != 0.0:
            way = (1.0 if r.uniform() < 0.5 else -1.0) if s.speed_mps == 0.0 else 1.0
            angle = abs(s.yaw_rate_dps * s.duration_s) * _u(r, 0.6, 1.4)
            rate = abs(s.yaw_rate_dps) * _u(r, 0.7, 1.3)
            dur = max(3.0, angle / rate)
            yaw_rate = way * math.copysign(angle / dur, s.yaw_rate_dps)
        return replace(s, duration_s=dur, speed_mps=speed, yaw_rate_dps=yaw_rate,
                       pitch_deg=pitch, roll_deg=roll)


def varied_program(spec, duration_s: float, rng: np.random.Generator) -> MotionProgram:
    """The program of ``spec`` (a :class:`~mponav.sim.scenarios.ScenarioSpec`) with its
    free numbers drawn from ``rng``, at least ``duration_s`` long (see the module doc)."""
    v = _Varier(rng)
    yaw0 = _u(rng, 0.0, 360.0)
    extra = {}
    if spec.vehicle == "car":
        extra["camber_roll_deg"] = _u(rng, 0.0, 1.5)
    draw = {"car": v.car, "aircraft": v.aircraft, "multirotor": v.multirotor,
            "rover": v.rover}[spec.vehicle]
    segs = [draw(s, i == 0) for i, s in enumerate(spec.prefix)]
    suffix_nom = sum(s.duration_s for s in spec.suffix)
    while True:
        segs += [draw(s, False) for s in spec.body]
        if sum(s.duration_s for s in segs) + suffix_nom >= duration_s:
            break
    segs += [draw(s, False) for s in spec.suffix]
    total = sum(s.duration_s for s in segs)
    if total < duration_s:
        segs[-1] = replace(segs[-1], duration_s=segs[-1].duration_s + duration_s - total)
    base = spec.program(1)
    return replace(base, segments=tuple(segs), initial_yaw_deg=yaw0, **extra)
