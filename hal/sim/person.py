"""A person pushing or pulling the robot by its handle. Blind to obstacles.

Two behaviours:

* ``follower`` — pushes (or pulls) along the robot's own x axis towards a walking speed,
  force-limited, and applies no moment: the paper's path experiment, where the brakes alone
  steer.
* ``goal`` — the same along x, slowing down near a goal point, and also turns the robot
  towards the goal with a limited, compliant moment (a spring-damper on the heading error,
  saturated), like a person's arms. It stops pushing once within the goal tolerance.

Both start after ``start_delay_s`` and ramp their effort in over ``ramp_s`` (nobody applies
40 N in a millisecond). The force is the person's on the handle, in the robot frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..tables import Table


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

    @classmethod
    def from_table(cls, t: Table) -> "PersonModel":
        d = cls()
        person = cls(
            behaviour=t.string("behaviour", d.behaviour, choices=("follower", "goal")),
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
        )
        t.done()
        return person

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
