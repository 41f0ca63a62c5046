"""A person pushing or pulling the robot by its handle. Blind to obstacles.

Two behaviours:

* ``follower`` — pushes (or pulls) along the robot's own x axis towards a walking speed,
  force-limited, and applies no moment: the paper's path experiment, where the brakes alone
  steer.
* ``goal`` — the same along x, slowing down near a goal point, and also turns the robot
  towards the goal with a limited, compliant moment (a spring-damper on the heading error,
  saturated), like a person's arms. It stops pushing once within the goal tolerance.

* ``script`` — a commissioning person following ``phases`` one after the other, each until
  its ``until_s``: ``off`` (hands off the handle), ``touch`` (a hand resting on the handle,
  fidgeting: a few newtons, varying), ``walk`` (push at ``speed_m_s`` — negative pulls —
  keeping the robot on ``heading_deg``, with a person's PI on speed and heading, stopping
  after ``distance_m`` if given, as at a tape mark) and ``hold`` (stop the robot and keep it
  still). Used by the calibration procedures.

The first two start after ``start_delay_s`` and ramp their effort in over ``ramp_s`` (nobody applies
40 N in a millisecond). The force is the person's on the handle, in the robot frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from control.config import Table, from_table, spec

PHASE_ACTIONS = ("off", "touch", "walk", "hold")


@dataclass(frozen=True)
class PersonPhase:
    """One ``[[sim.person.phases]]`` entry."""

    until_s: float = field(metadata=spec(positive=True, unit="s"))
    action: str = field(metadata=spec(choices=PHASE_ACTIONS))
    speed_m_s: float = field(default=0.0, metadata=spec(low=-3.0, high=3.0, unit="m/s"))
    heading_deg: float = field(default=0.0, metadata=spec(low=-360.0, high=360.0, unit="deg"))
    # walk: stop after this far (0: walk on until until_s)
    distance_m: float = field(default=0.0, metadata=spec(low=0.0, unit="m"))
    # how fast the person swings the robot to heading_deg
    turn_rate_deg_s: float = field(default=30.0, metadata=spec(positive=True, unit="deg/s"))


@dataclass(frozen=True)
class PersonModel:
    """``[sim.person]``."""

    behaviour: str = field(default="follower", metadata=spec(choices=("follower", "goal",
                                                                      "script")))
    walking_speed_m_s: float = field(default=0.6, metadata=spec(low=0.0, unit="m/s"))
    speed_gain_n_per_m_s: float = field(default=80.0, metadata=spec(low=0.0, unit="N·s/m"))
    max_force_n: float = field(default=40.0, metadata=spec(low=0.0, high=2000.0, unit="N"))
    start_delay_s: float = field(default=0.2, metadata=spec(low=0.0, unit="s"))
    ramp_s: float = field(default=0.8, metadata=spec(low=0.0, unit="s"))
    goal_m: tuple[float, float] = (6.0, 0.0)
    goal_tolerance_m: float = field(default=0.3, metadata=spec(positive=True, unit="m"))
    slow_down_radius_m: float = field(default=1.0, metadata=spec(positive=True, unit="m"))
    heading_gain_nm_per_rad: float = field(default=6.0, metadata=spec(low=0.0, unit="N·m/rad"))
    heading_damping_nm_s_per_rad: float = field(default=3.0, metadata=spec(
        low=0.0, unit="N·m·s/rad"))
    max_moment_nm: float = field(default=3.0, metadata=spec(low=0.0, unit="N·m"))
    phases: tuple[PersonPhase, ...] = field(default=(), metadata=spec(
        elsewhere="sim.person.phases, an array of tables"))
    touch_force_n: float = field(default=3.0, metadata=spec(low=0.0, unit="N"))

    @classmethod
    def from_table(cls, t: Table) -> PersonModel:
        """The person of ``[sim.person]``; errors name ``sim.person.<key>``."""
        person = from_table(cls, t, phases=tuple(from_table(PersonPhase, p)
                                                 for p in t.tables("phases")))
        for k in range(1, len(person.phases)):
            if not person.phases[k].until_s > person.phases[k - 1].until_s:
                raise t.error(f"phases[{k}].until_s", person.phases[k].until_s,
                              "must be later than the phase before")
        if person.behaviour == "script" and not person.phases:
            raise t.error("phases", [], "behaviour 'script' needs at least one phase")
        assert isinstance(person, PersonModel)
        return person

    def actor(self) -> PersonModel | ScriptedPerson:
        """What the world asks for a wrench each step: the model itself, or for ``script``
        a fresh stateful person (integrators, where each walk started)."""
        return ScriptedPerson(self) if self.behaviour == "script" else self

    def wrench(self, t_s: float, speed_m_s: float, turn_rate_rad_s: float,
               robot_point_world: tuple[float, float], heading_rad: float
               ) -> tuple[float, float, float, bool]:
        """(force_x_n, force_y_n, moment_nm, at_goal) the person applies now (robot frame).

        ``robot_point_world`` is where the person judges the robot to be (the rigid wheel).
        """
        if t_s < self.start_delay_s:
            return (0.0, 0.0, 0.0, False)
        effort = 1.0 if self.ramp_s <= 0.0 else min(1.0, (t_s - self.start_delay_s) / self.ramp_s)
        target = self.walking_speed_m_s
        moment = 0.0
        at_goal = False
        if self.behaviour == "goal":
            dx = self.goal_m[0] - robot_point_world[0]
            dy = self.goal_m[1] - robot_point_world[1]
            distance = math.hypot(dx, dy)
            if distance < self.goal_tolerance_m:
                at_goal = True
                target = 0.0
            else:
                target *= min(1.0, distance / self.slow_down_radius_m)
                error = math.atan2(dy, dx) - heading_rad
                error = math.atan2(math.sin(error), math.cos(error))
                moment = (self.heading_gain_nm_per_rad * error
                          - self.heading_damping_nm_s_per_rad * turn_rate_rad_s)
                moment = max(-self.max_moment_nm, min(self.max_moment_nm, moment))
        force = self.speed_gain_n_per_m_s * (target - speed_m_s)
        force = max(-self.max_force_n, min(self.max_force_n, force))
        return (effort * force, 0.0, effort * moment, at_goal)


class ScriptedPerson:
    """The ``script`` behaviour's state. A person's arms as two PI loops (speed along the
    robot's x, heading), force- and moment-limited, with the integrators clamped at the
    limits (a person does not wind up)."""

    SPEED_KI = 150.0            # N per (m/s·s)
    HEADING_KP = 80.0           # N·m/rad
    HEADING_KD = 25.0           # N·m·s/rad
    HEADING_KI = 100.0          # N·m/(rad·s)
    DECEL_M_S2 = 0.5            # how hard the person slows towards a stop mark
    RAMP_S = 0.3                # effort ramp at the start of a phase

    def __init__(self, model: PersonModel) -> None:
        self.model = model
        self.index = 0
        self.phase_start_s = 0.0
        self.walked_m: float | None = None          # along the robot's x since the phase began
        self.speed_integral = 0.0
        self.heading_integral = 0.0
        self.heading_target: float | None = None
        self._last_t = 0.0

    def wrench(self, t_s: float, speed_m_s: float, turn_rate_rad_s: float,
               robot_point_world: tuple[float, float], heading_rad: float
               ) -> tuple[float, float, float, bool]:
        m = self.model
        dt = max(t_s - self._last_t, 0.0)
        self._last_t = t_s
        phases = m.phases
        while self.index < len(phases) and t_s >= phases[self.index].until_s:
            self.phase_start_s = phases[self.index].until_s
            self.index += 1
            self.walked_m = None
            self.heading_target = None
        if self.index >= len(phases):
            return (0.0, 0.0, 0.0, True)                    # script done: hands off
        phase = phases[self.index]
        if phase.action == "off":
            self.speed_integral = self.heading_integral = 0.0
            return (0.0, 0.0, 0.0, False)
        if phase.action == "touch":
            # a hand on the handle: slow, irregular few-newton pushes and a little twist
            tt = t_s - self.phase_start_s
            f = m.touch_force_n * (0.6 * math.sin(7.3 * tt) + 0.4 * math.sin(2.9 * tt + 1.0))
            return (f, 0.5 * f, 0.05 * f, False)
        self.walked_m = (self.walked_m or 0.0) + speed_m_s * dt     # signed
        if self.heading_target is None:
            self.heading_target = heading_rad
        # the heading the person steers for swings towards the phase's at a limited rate
        goal = math.radians(phase.heading_deg)
        gap = math.atan2(math.sin(goal - self.heading_target), math.cos(goal - self.heading_target))
        swing = math.radians(phase.turn_rate_deg_s) * dt
        self.heading_target += max(-swing, min(swing, gap))
        target = phase.speed_m_s if phase.action == "walk" else 0.0
        approaching = False
        if phase.action == "walk" and phase.distance_m > 0.0:
            # walking to a mark: slowing down on the way, and back if past it
            remaining = phase.distance_m - math.copysign(self.walked_m, target)
            limit = math.sqrt(2.0 * self.DECEL_M_S2 * abs(remaining))
            # the last centimetres at a creep, not ever slower (the brakes' residual drag
            # would stall a person who slowed to nothing), then a stop within 3 mm
            limit = max(limit, 0.05) if abs(remaining) > 0.003 else 0.0
            if limit < abs(target):
                # slowing for the mark: a person lets go of the effort they were holding
                # rather than winding it up (an integrator here overshoots and hunts)
                self.speed_integral *= max(0.0, 1.0 - dt / 0.2)
                approaching = True
            target = math.copysign(min(abs(target), limit), target * remaining)
        effort = min(1.0, (t_s - self.phase_start_s) / self.RAMP_S)
        error = target - speed_m_s
        force = m.speed_gain_n_per_m_s * error + self.SPEED_KI * self.speed_integral
        if abs(force) < m.max_force_n and not approaching:
            self.speed_integral += error * dt
        force = max(-m.max_force_n, min(m.max_force_n, force))
        h_err = self.heading_target - heading_rad
        h_err = math.atan2(math.sin(h_err), math.cos(h_err))
        moment = (self.HEADING_KP * h_err - self.HEADING_KD * turn_rate_rad_s
                  + self.HEADING_KI * self.heading_integral)
        if abs(moment) < m.max_moment_nm:
            self.heading_integral += h_err * dt
        moment = max(-m.max_moment_nm, min(m.max_moment_nm, moment))
        return (effort * force, 0.0, effort * moment, False)
