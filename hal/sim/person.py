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
from dataclasses import dataclass

from control.config import Table


PHASE_ACTIONS = ("off", "touch", "walk", "hold")


@dataclass(frozen=True)
class PersonPhase:
    until_s: float
    action: str
    speed_m_s: float = 0.0
    heading_deg: float = 0.0
    distance_m: float = 0.0          # walk: stop after this far (0: walk on until until_s)
    turn_rate_deg_s: float = 30.0    # how fast the person swings the robot to heading_deg


@dataclass(frozen=True)
class PersonModel:
    behaviour: str = "follower"
    walking_speed_m_s: float = 0.6
    speed_gain_n_per_m_s: float = 80.0
    max_force_n: float = 40.0
    start_delay_s: float = 0.2
    ramp_s: float = 0.8
    goal_m: tuple[float, float] = (6.0, 0.0)
    goal_tolerance_m: float = 0.3
    slow_down_radius_m: float = 1.0
    heading_gain_nm_per_rad: float = 6.0
    heading_damping_nm_s_per_rad: float = 3.0
    max_moment_nm: float = 3.0
    phases: tuple[PersonPhase, ...] = ()
    touch_force_n: float = 3.0

    @classmethod
    def from_table(cls, t: Table) -> "PersonModel":
        d = cls()
        person = cls(
            behaviour=t.string("behaviour", d.behaviour, choices=("follower", "goal", "script")),
            walking_speed_m_s=t.number("walking_speed_m_s", d.walking_speed_m_s, low=0.0),
            speed_gain_n_per_m_s=t.number("speed_gain_n_per_m_s", d.speed_gain_n_per_m_s, low=0.0),
            max_force_n=t.number("max_force_n", d.max_force_n, low=0.0),
            start_delay_s=t.number("start_delay_s", d.start_delay_s, low=0.0),
            ramp_s=t.number("ramp_s", d.ramp_s, low=0.0),
            goal_m=t.vector("goal_m", 2, d.goal_m),
            goal_tolerance_m=t.number("goal_tolerance_m", d.goal_tolerance_m, positive=True),
            slow_down_radius_m=t.number("slow_down_radius_m", d.slow_down_radius_m, positive=True),
            heading_gain_nm_per_rad=t.number("heading_gain_nm_per_rad", d.heading_gain_nm_per_rad,
                                             low=0.0),
            heading_damping_nm_s_per_rad=t.number("heading_damping_nm_s_per_rad",
                                                  d.heading_damping_nm_s_per_rad, low=0.0),
            max_moment_nm=t.number("max_moment_nm", d.max_moment_nm, low=0.0),
            phases=tuple(_phase(p) for p in t.tables("phases")),
            touch_force_n=t.number("touch_force_n", d.touch_force_n, low=0.0),
        )
        t.done()
        for k in range(1, len(person.phases)):
            if not person.phases[k].until_s > person.phases[k - 1].until_s:
                raise t.error(f"phases[{k}].until_s", person.phases[k].until_s,
                              "must be later than the phase before")
        if person.behaviour == "script" and not person.phases:
            raise t.error("phases", [], "behaviour 'script' needs at least one phase")
        return person

    def actor(self) -> "PersonModel | ScriptedPerson":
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


def _phase(t: Table) -> PersonPhase:
    phase = PersonPhase(
        until_s=t.number("until_s", positive=True),
        action=t.string("action", choices=PHASE_ACTIONS),
        speed_m_s=t.number("speed_m_s", 0.0, low=-3.0, high=3.0),
        heading_deg=t.number("heading_deg", 0.0, low=-360.0, high=360.0),
        distance_m=t.number("distance_m", 0.0, low=0.0),
        turn_rate_deg_s=t.number("turn_rate_deg_s", 30.0, positive=True),
    )
    t.done()
    return phase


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
