"""A person pushing or pulling the robot by its handle. Blind to obstacles.

Three behaviours:

* ``follower`` — walks where the robot goes and pushes (or pulls) it towards a walking
  speed: the paper's path experiment, where the brakes alone steer. ``grip = "pull"``
  (from a handle ahead): the force points from the handle towards the person, along their
  walking direction, which follows the robot's heading as the person saw it
  ``reaction_delay_s`` ago, plus steering noise, so its lateral part turns the robot
  towards the person like a trailer. ``grip = "push"`` (from behind): the arms are braced
  on the handle and push along the robot's axis, which they turn with, off by the steering
  noise.
* ``goal`` — walks towards a goal point, slowing down near it, and also turns the robot
  towards the goal with a limited, compliant moment (a spring-damper on the heading error,
  saturated), like a person's arms. It stops pushing once within the goal tolerance.

* ``script`` — a commissioning person following ``phases`` one after the other, each until
  its ``until_s``: ``off`` (hands off the handle), ``touch`` (a hand resting on the handle,
  fidgeting: a few newtons, varying), ``walk`` (push at ``speed_m_s`` — negative pulls —
  keeping the robot on ``heading_deg``, with a person's PI on speed and heading, stopping
  after ``distance_m`` if given, as at a tape mark) and ``hold`` (stop the robot and keep it
  still). Used by the calibration procedures.

The first two (:class:`WalkingPerson`) start after ``start_delay_s`` and ramp their effort
in over ``ramp_s`` (nobody applies 40 N in a millisecond). Their speed is a person's PI
(``speed_gain_n_per_m_s``, ``speed_integral_gain_n_per_m``: without the integral a person
settles short of the speed asked, by the drag over the gain) on the speed they saw
``reaction_delay_s`` ago, force-limited. They may push off the handle's centre
(``hand_offset_m``: a moment about the handle), hesitate (``pauses``: windows in which they
stop the robot and stand), and let go for good at ``let_go_s``. Their hands rest on the
handle with ``grip_force_n`` downwards (what a hands-on test sees) until they let go.
The force is the person's on the handle, in the robot frame.
"""

from __future__ import annotations

import math
import random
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
    # follower / goal: "push" from behind (arms braced on the handle, the force along the
    # robot's x axis, which the arms turn with) or "pull" from ahead (the force points from
    # the handle towards the person, along their walking direction)
    grip: str = field(default="push", metadata=spec(choices=("push", "pull")))
    # follower / goal: the person's PI on speed (the integral makes them reach the speed)
    speed_integral_gain_n_per_m: float = field(default=150.0, metadata=spec(low=0.0,
                                                                            unit="N/m"))
    # what the person acts on is what they saw this long ago
    reaction_delay_s: float = field(default=0.0, metadata=spec(low=0.0, high=1.0, unit="s"))
    # standard deviation of the walking direction's wander (a first-order random process
    # with correlation time steering_noise_time_s)
    steering_noise_deg: float = field(default=0.0, metadata=spec(low=0.0, high=45.0,
                                                                 unit="deg"))
    steering_noise_time_s: float = field(default=1.0, metadata=spec(positive=True, high=60.0,
                                                                    unit="s"))
    # the push acts this far left (+) of the handle's centre: a moment −offset·F_x about it
    hand_offset_m: float = field(default=0.0, metadata=spec(low=-0.5, high=0.5, unit="m"))
    # the hands' weight on the handle (downwards), while they hold it
    grip_force_n: float = field(default=5.0, metadata=spec(low=0.0, high=200.0, unit="N"))
    # [start_s, end_s] windows in which the person hesitates: stops the robot and stands
    pauses: tuple[tuple[float, float], ...] = field(default=(), metadata=spec(
        elsewhere="sim.person.pauses, a list of [start_s, end_s]"))
    # [press_s, release_s] windows in which the person holds the I/O node's reset button
    # down (a reset is taken at a release, issue #23)
    reset_presses: tuple[tuple[float, float], ...] = field(default=(), metadata=spec(
        elsewhere="sim.person.reset_presses, a list of [press_s, release_s]"))
    # the person lets go of the handle for good at this time (absent: never)
    let_go_s: float | None = field(default=None, metadata=spec(low=0.0, unit="s"))

    @classmethod
    def from_table(cls, t: Table) -> PersonModel:
        """The person of ``[sim.person]``; errors name ``sim.person.<key>``."""
        person = from_table(cls, t, phases=tuple(from_table(PersonPhase, p)
                                                 for p in t.tables("phases")),
                            pauses=t.windows("pauses"),
                            reset_presses=t.windows("reset_presses"))
        for k in range(1, len(person.phases)):
            if not person.phases[k].until_s > person.phases[k - 1].until_s:
                raise t.error(f"phases[{k}].until_s", person.phases[k].until_s,
                              "must be later than the phase before")
        if person.behaviour == "script" and not person.phases:
            raise t.error("phases", [], "behaviour 'script' needs at least one phase")
        assert isinstance(person, PersonModel)
        return person

    def actor(self, seed: int = 0) -> WalkingPerson | ScriptedPerson:
        """A fresh stateful person for one run (integrators, the delay line, the steering
        noise, drawn from ``seed``)."""
        return ScriptedPerson(self) if self.behaviour == "script" else WalkingPerson(self, seed)


class WalkingPerson:
    """The ``follower`` and ``goal`` behaviours' state (see the module docstring)."""

    def __init__(self, model: PersonModel, seed: int = 0) -> None:
        self.model = model
        # its own stream, so the sensors' noise draws do not change the person
        self.rng = random.Random(f"person-{seed}")
        self.vertical_force_n = 0.0
        # a hand on the handle (the grip switch closed): from the start until they let go
        self.holding = True
        self.speed_integral = 0.0
        self.noise_rad = (self.rng.gauss(0.0, math.radians(model.steering_noise_deg))
                          if model.steering_noise_deg > 0.0 else 0.0)
        self._last_t: float | None = None
        # the delay line: (t, speed, turn rate, x, y, heading) samples, oldest first
        self._seen: list[tuple[float, float, float, float, float, float]] = []
        self._seen_head = 0

    def _perceived(self, t_s: float, sample: tuple[float, float, float, float, float, float]
                   ) -> tuple[float, float, float, float, float, float]:
        delay = self.model.reaction_delay_s
        if delay <= 0.0:
            return sample
        seen = self._seen
        seen.append(sample)
        # drop what is older than the delay (keep the newest sample at least that old)
        head = self._seen_head
        while head + 1 < len(seen) and seen[head + 1][0] <= t_s - delay:
            head += 1
        if head > 4096:
            del seen[:head]
            head = 0
        self._seen_head = head
        return seen[head]

    def wrench(self, t_s: float, speed_m_s: float, turn_rate_rad_s: float,
               robot_point_world: tuple[float, float], heading_rad: float
               ) -> tuple[float, float, float, bool]:
        """(force_x_n, force_y_n, moment_nm, at_goal) the person applies now (robot frame).

        ``robot_point_world`` is where the person judges the robot to be (the rigid wheel).
        """
        m = self.model
        dt = 0.0 if self._last_t is None else max(t_s - self._last_t, 0.0)
        self._last_t = t_s
        if m.let_go_s is not None and t_s >= m.let_go_s:
            self.vertical_force_n = 0.0                       # hands off, for good
            self.holding = False
            return (0.0, 0.0, 0.0, False)
        self.vertical_force_n = m.grip_force_n
        if m.steering_noise_deg > 0.0 and dt > 0.0:
            # first-order (Ornstein-Uhlenbeck) wander of the walking direction
            tau = m.steering_noise_time_s
            sigma = math.radians(m.steering_noise_deg)
            self.noise_rad += (-self.noise_rad * dt / tau
                               + sigma * math.sqrt(2.0 * dt / tau) * self.rng.gauss(0.0, 1.0))
        seen_t, seen_speed, seen_turn, seen_x, seen_y, seen_heading = self._perceived(
            t_s, (t_s, speed_m_s, turn_rate_rad_s, robot_point_world[0], robot_point_world[1],
                  heading_rad))
        if t_s < m.start_delay_s:
            return (0.0, 0.0, 0.0, False)
        effort = 1.0 if m.ramp_s <= 0.0 else min(1.0, (t_s - m.start_delay_s) / m.ramp_s)
        target = m.walking_speed_m_s
        for start, end in m.pauses:
            if start <= t_s < end:
                target = 0.0                                  # hesitating: stop and stand
        moment = 0.0
        at_goal = False
        direction = seen_heading
        if m.behaviour == "goal":
            dx = m.goal_m[0] - robot_point_world[0]
            dy = m.goal_m[1] - robot_point_world[1]
            distance = math.hypot(dx, dy)
            if distance < m.goal_tolerance_m:
                at_goal = True
                target = 0.0
                self.speed_integral = 0.0          # there: no effort held any more
            else:
                target *= min(1.0, distance / m.slow_down_radius_m)
                # the person walks towards the goal as they saw it
                direction = math.atan2(m.goal_m[1] - seen_y, m.goal_m[0] - seen_x)
                error = direction - seen_heading
                error = math.atan2(math.sin(error), math.cos(error))
                moment = (m.heading_gain_nm_per_rad * error
                          - m.heading_damping_nm_s_per_rad * seen_turn)
                moment = max(-m.max_moment_nm, min(m.max_moment_nm, moment))
        # the person's PI on the speed they saw, force-limited, the integral clamped there
        error_v = target - seen_speed
        force = m.speed_gain_n_per_m_s * error_v + m.speed_integral_gain_n_per_m * \
            self.speed_integral
        if -m.max_force_n < force < m.max_force_n or force * error_v < 0.0:
            self.speed_integral += error_v * dt
        force = max(-m.max_force_n, min(m.max_force_n, force)) * effort
        # pulling: from the handle towards the person, along their walking direction;
        # pushing: along the robot's axis (plus the wander), steered by the moment alone
        relative = self.noise_rad + (direction - heading_rad if m.grip == "pull" else 0.0)
        fx = force * math.cos(relative)
        fy = force * math.sin(relative)
        # pushed off the handle's centre: the moment of that force about the centre
        moment = effort * moment - m.hand_offset_m * fx
        return (fx, fy, moment, at_goal)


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

    vertical_force_n = 0.0      # a commissioning person's hands carry no weight here
    holding = False             # a hand on the handle: in every phase but "off"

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
            self.holding = False
            return (0.0, 0.0, 0.0, True)                    # script done: hands off
        phase = phases[self.index]
        self.holding = phase.action != "off"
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
