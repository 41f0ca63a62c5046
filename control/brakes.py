"""Powder-brake model: the constraint of eq. (7), motion types, feasible torques, current map.

A powder brake only resists. Its torque on the wheel opposes the wheel's rotation,
``τ_b·ω_w ≤ 0`` (eq. 7), with ``|τ_b| ≤ τ_max`` (2.0 N·m for the ZKG-20YN) and, while the
wheel turns, ``|τ_b| ≥ τ_res`` (residual drag with no current). The amplifier commands a
magnitude (a current); the sign is set by the wheel's motion. A wheel at rest holds in either
direction up to the commanded magnitude, so its torque is reactive and may take either sign.

Each wheel's motion is classified as +1, 0 or −1 with a rest band that has hysteresis (so
measurement noise near zero does not make the feasible set flicker); N wheels give 3^N
motion types, 9 for the paper's two casters (Table I lists the 4 with both wheels moving).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import MutableSequence, Sequence

from .errors import ParameterError

MOVING_FORWARD = 1
AT_REST = 0
MOVING_BACKWARD = -1

# Paper Table I numbers the four types with both wheels turning (caster 1 = left,
# caster 2 = right). Types 5–9, with a wheel at rest, are our numbering of the remaining
# five of the 9 the paper mentions.
_MOTION_TYPE_NUMBER = {
    (1, 1): 1, (1, -1): 2, (-1, 1): 3, (-1, -1): 4,
    (1, 0): 5, (-1, 0): 6, (0, 1): 7, (0, -1): 8, (0, 0): 9,
}


def motion_type(left_sign: int, right_sign: int) -> int:
    """The motion type number 1–9 of a two-caster robot (1–4 as in paper Table I)."""
    return _MOTION_TYPE_NUMBER[(left_sign, right_sign)]


def brake_constraint_holds(
    torque_nm: float, wheel_rate_rad_s: float, motion_sign: int, max_torque_nm: float
) -> bool:
    """True if a (signed) brake torque is one the brake can produce (eq. 7).

    For a wheel classified as moving (``motion_sign`` ±1), ``τ·ω ≤ 0`` on the raw rate and
    ``|τ| ≤ τ_max``; the classifier only reports a moving wheel whose rate has that sign, so
    the check is on the measured rate itself. For a wheel at rest the torque is the
    brake's reactive holding torque, of either sign, ``|τ| ≤ τ_max``.
    Non-finite values never satisfy the constraint.
    """
    if not (math.isfinite(torque_nm) and math.isfinite(wheel_rate_rad_s)):
        return False
    if abs(torque_nm) > max_torque_nm:
        return False
    if motion_sign == AT_REST:
        return True
    return torque_nm * wheel_rate_rad_s <= 0.0 and torque_nm * motion_sign <= 0.0


class MotionClassifier:
    """Classifies each wheel as moving forward (+1), at rest (0) or backward (−1).

    A wheel at rest starts moving when ``|ω| > start_threshold_rad_s``; a moving wheel comes
    to rest when ``|ω| < stop_threshold_rad_s``, a lower threshold (hysteresis). A moving
    wheel whose rate changes sign beyond the start threshold is reclassified at once. A
    non-finite rate leaves that wheel's state unchanged (the caller's watchdog deals with the
    bad sample).

    With the two thresholds the sign reported for a moving wheel always equals the sign of
    its current rate (since ``stop_threshold_rad_s > 0``).
    """

    __slots__ = ("start_threshold_rad_s", "stop_threshold_rad_s", "signs")

    def __init__(
        self, wheel_count: int, start_threshold_rad_s: float = 0.2,
        stop_threshold_rad_s: float = 0.1,
    ) -> None:
        if not (isinstance(wheel_count, int) and wheel_count >= 1):
            raise ParameterError("wheel_count", wheel_count, "must be a positive integer")
        if not (math.isfinite(stop_threshold_rad_s) and stop_threshold_rad_s > 0.0):
            raise ParameterError("stop_threshold_rad_s", stop_threshold_rad_s, "must be > 0")
        if not (math.isfinite(start_threshold_rad_s)
                and start_threshold_rad_s >= stop_threshold_rad_s):
            raise ParameterError(
                "start_threshold_rad_s", start_threshold_rad_s,
                f"must be finite and ≥ stop_threshold_rad_s = {stop_threshold_rad_s}",
            )
        self.start_threshold_rad_s = float(start_threshold_rad_s)
        self.stop_threshold_rad_s = float(stop_threshold_rad_s)
        self.signs = [AT_REST] * wheel_count

    def reset(self) -> None:
        """All wheels at rest."""
        for i in range(len(self.signs)):
            self.signs[i] = AT_REST

    def update(self, wheel_rates_rad_s: Sequence[float]) -> list[int]:
        """Classify the current rates; returns (and keeps) the list of signs."""
        start = self.start_threshold_rad_s
        stop = self.stop_threshold_rad_s
        signs = self.signs
        for i in range(len(signs)):
            w = wheel_rates_rad_s[i]
            if w != w or w in (math.inf, -math.inf):
                continue
            if w > start:
                signs[i] = MOVING_FORWARD
            elif w < -start:
                signs[i] = MOVING_BACKWARD
            elif signs[i] == MOVING_FORWARD:
                if w < stop:
                    signs[i] = AT_REST
            elif signs[i] == MOVING_BACKWARD:
                if w > -stop:
                    signs[i] = AT_REST
        return signs


def feasible_box(
    motion_signs: Sequence[int],
    max_torque_nm: float,
    residual_torque_nm: float,
    lower_out: MutableSequence[float],
    upper_out: MutableSequence[float],
) -> None:
    """The interval of torques each brake can produce in the current motion (eq. 7).

    Moving forward: ``[−τ_max, −τ_res]``; moving backward: ``[τ_res, τ_max]``; at rest:
    ``[−τ_max, τ_max]`` (holding, either sign). Writes into ``lower_out`` / ``upper_out``.
    """
    for i, sign in enumerate(motion_signs):
        if sign > 0:
            lower_out[i] = -max_torque_nm
            upper_out[i] = -residual_torque_nm
        elif sign < 0:
            lower_out[i] = residual_torque_nm
            upper_out[i] = max_torque_nm
        else:
            lower_out[i] = -max_torque_nm
            upper_out[i] = max_torque_nm


class BrakeCurve:
    """Monotone map between coil current (A) and brake torque magnitude (N·m).

    Built from a calibration table of ``(current_a, torque_nm)`` points with strictly
    increasing current and torque, starting at zero current (the torque there is the residual
    torque). Between points the map is linear; beyond the table it is clamped. The inverse
    returns 0 A for torques at or below the residual torque and the table's top current for
    torques at or above its top torque.
    """

    __slots__ = ("current_a", "torque_nm")

    def __init__(self, current_a: Sequence[float], torque_nm: Sequence[float]) -> None:
        if len(current_a) != len(torque_nm):
            raise ParameterError(
                "brake_curve.torque_nm", list(torque_nm),
                f"has {len(torque_nm)} points but current_a has {len(current_a)}",
            )
        if len(current_a) < 2:
            raise ParameterError("brake_curve.current_a", list(current_a), "needs ≥ 2 points")
        for name, values in (("current_a", current_a), ("torque_nm", torque_nm)):
            for k, v in enumerate(values):
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise ParameterError(f"brake_curve.{name}[{k}]", v, "must be a finite number")
                if v < 0.0:
                    raise ParameterError(f"brake_curve.{name}[{k}]", v, "must be ≥ 0")
                if k and not v > values[k - 1]:
                    raise ParameterError(
                        f"brake_curve.{name}[{k}]", v,
                        f"must be greater than the previous point {values[k - 1]} (monotone map)",
                    )
        if current_a[0] != 0.0:
            raise ParameterError("brake_curve.current_a[0]", current_a[0], "must be 0 A")
        self.current_a = tuple(float(c) for c in current_a)
        self.torque_nm = tuple(float(t) for t in torque_nm)

    @classmethod
    def linear(cls, residual_torque_nm: float, max_torque_nm: float,
               rated_current_a: float) -> BrakeCurve:
        """The default: residual torque at 0 A rising linearly to τ_max at the rated current."""
        return cls((0.0, rated_current_a), (residual_torque_nm, max_torque_nm))

    @property
    def residual_torque_nm(self) -> float:
        return self.torque_nm[0]

    @property
    def max_torque_nm(self) -> float:
        return self.torque_nm[-1]

    @property
    def max_current_a(self) -> float:
        return self.current_a[-1]

    def torque_from_current(self, current_a: float) -> float:
        """Torque magnitude produced by a coil current; clamped to the table's range."""
        return _interpolate(self.current_a, self.torque_nm, current_a)

    def current_from_torque(self, torque_nm: float) -> float:
        """Coil current for a torque magnitude (|τ| is used); clamped to the table's range.

        A non-finite torque returns the top current: the brake's safe side is holding.
        """
        magnitude = abs(torque_nm)
        if magnitude != magnitude:
            return self.current_a[-1]
        return _interpolate(self.torque_nm, self.current_a, magnitude)


def _interpolate(xs: tuple[float, ...], ys: tuple[float, ...], x: float) -> float:
    if not x > xs[0]:
        return ys[0]
    if x >= xs[-1]:
        return ys[-1]
    k = bisect.bisect_right(xs, x)
    x0, x1 = xs[k - 1], xs[k]
    return ys[k - 1] + (ys[k] - ys[k - 1]) * (x - x0) / (x1 - x0)
