"""Brake force map and optimal brake-torque allocation (paper eq. 10–18, derivations.md).

A brake torque τ_i on caster wheel i pushes the robot with ``(τ_i/r)·h_i`` through the pivot
(a freely swivelling, massless caster transmits no lateral force). The y-force is taken by
the rigid wheel's lateral constraint, which has no moment about ``w``, so the brakes act on
the robot's apparent dynamics (eq. 8) through ``F_b = A·τ`` with

    A[:, i] = (1/r)·[cos φ_i ,  (c_ix − w_x)·sin φ_i − (c_iy − w_y)·cos φ_i]ᵀ

(eq. 11 for the paper layout; ``F = (f, n)``: force along x in N, moment about the rigid
wheel in N·m). Note ``ω = Aᵀ·(u, α̇)``: the brake power ``τ·ω = F_b·(u, α̇)`` is never positive.

Each brake's feasible torques form an interval (eq. 7, :func:`control.brakes.feasible_box`),
so the feasible (f, n) set is a zonotope ``A·box``. The allocator solves

    τ* = argmin_{τ ∈ box} (Aτ − F_d)ᵀ W (Aτ − F_d) + λ|τ|²            (eq. 15–18)

with ``W = M⁻¹ = diag(1/m, 1/J)`` by default. ``λ > 0`` solves that regularised problem.
``λ = 0`` (the default) solves its limit λ → 0⁺: the W-nearest feasible wrench, and among
the torques that give it, the least braking. That limit keeps ``F_w = F_d`` exactly whenever
``F_d`` is feasible, and stays unique on the singular set where ``A`` loses rank.

For two casters the solution is in closed form (interior point, else the best of the four
clamped edges; on the singular set a rank-one solution). For N casters a primal active-set
method solves the bounded least squares; each of its sub-problems is a 2×2 solve through the
identity ``(G_Fᵀ G_F + λI)⁻¹ G_Fᵀ = G_Fᵀ (G_F G_Fᵀ + λI)⁻¹``. Both run on plain floats in
preallocated lists: a call allocates no numpy arrays.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, MutableSequence, Sequence
from typing import Any

from .brakes import feasible_box
from .errors import ParameterError
from .parameters import RobotParameters
from .zonotope import LeastBrakingSolver, gram

# W as given to BrakeAllocator: a pair (w_f, w_n) for a diagonal, or a 2×2 nested sequence
Weight = Sequence[float] | Sequence[Sequence[float]]

# Result flags (bit mask).
FEASIBLE = 1         # F_w = F_d: the brakes realise the whole desired wrench
CLIPPED = 2          # F_d lies outside the feasible set; F_w is its W-nearest feasible point
SATURATED = 4        # at least one brake is at τ_max
NEAR_SINGULAR = 8    # σ_min/σ_max of W^½A below near_singular_ratio
INVALID_INPUT = 16   # non-finite input: the safe command was returned

FLAG_NAMES = {FEASIBLE: "feasible", CLIPPED: "clipped", SATURATED: "saturated",
              NEAR_SINGULAR: "near_singular", INVALID_INPUT: "invalid_input"}

# σ_min/σ_max below which W^½A is treated as exactly rank one: the rank-one solution then
# differs from the full-rank one by less than this fraction of the zonotope's size.
_RANK_RATIO = 1e-12
# A desired wrench with a component beyond this (N or N·m) is absurd but must not overflow
# the squares: it is shrunk along its direction to this size before solving. Its projection
# onto the feasible set (|F| ~ 100) is the same to ~1e-98.
_FAR_LIMIT = 1e100
# Relative tolerance of the FEASIBLE flag and of bound checks.
_FEASIBLE_TOL = 1e-9


def flag_names(flags: int) -> list[str]:
    """The names of the bits set in a result's ``flags``."""
    return [name for bit, name in FLAG_NAMES.items() if flags & bit]


def force_map(params: RobotParameters, pivot_angles_rad: Sequence[float]) -> list[list[float]]:
    """A(φ) (eq. 11, general layout) as two rows ``[[f per N·m …], [n per N·m …]]``."""
    inv_r = 1.0 / params.wheel_radius_m
    wx, wy = params.rigid_wheel_m
    rows: list[list[float]] = [[], []]
    for (cx, cy), phi in zip(params.caster_pivots_m, pivot_angles_rad, strict=False):
        c, s = math.cos(phi), math.sin(phi)
        rows[0].append(c * inv_r)
        rows[1].append(((cx - wx) * s - (cy - wy) * c) * inv_r)
    return rows


class AllocationResult:
    """What the allocator returns; one instance is reused for every call.

    ``brake_torque_nm``: signed torque each brake is expected to exert on its wheel (N·m);
    ``command_torque_nm``: the magnitude to command (N·m, ≥ 0; equals ``|brake_torque_nm|``
    except in the safe command, where resting wheels are commanded to hold);
    ``force_n``/``moment_nm``: the achieved F_w; ``residual_force_n``/``residual_moment_nm``:
    F_a = F_d − F_w, what the person must supply; ``objective``: the minimised value (for a
    desired wrench beyond 10¹⁰⁰, of F_d shrunk to that size along its direction);
    ``singular_ratio``: σ_min/σ_max of W^½A (two casters; 1 for N ≠ 2 when not computed).
    """

    __slots__ = ("brake_torque_nm", "command_torque_nm", "force_n", "moment_nm",
                 "residual_force_n", "residual_moment_nm", "flags", "objective",
                 "singular_ratio", "iterations")

    def __init__(self, caster_count: int) -> None:
        self.brake_torque_nm = [0.0] * caster_count
        self.command_torque_nm = [0.0] * caster_count
        self.force_n = 0.0
        self.moment_nm = 0.0
        self.residual_force_n = 0.0
        self.residual_moment_nm = 0.0
        self.flags = 0
        self.objective = 0.0
        self.singular_ratio = 1.0
        self.iterations = 0


class BrakeAllocator:
    """Feasible brake torques that best realise a desired wrench F_d (eq. 15–18).

    ``weight``: W, either ``None`` (``M⁻¹``), a pair ``(w_f, w_n)`` for a diagonal, or a
    symmetric positive-definite 2×2 nested sequence. ``regularisation``: λ ≥ 0 in 1/N·m² of
    the weighted objective (0 = the λ → 0⁺ limit, see the module docstring).
    ``method``: ``"auto"`` (closed form for 2 casters, active set otherwise),
    ``"closed_form"`` (2 casters only) or ``"active_set"``. ``safe_torque_nm``: magnitude of
    the safe command returned on non-finite input (default τ_max: hold).
    """

    def __init__(
        self,
        params: RobotParameters,
        weight: Weight | None = None,
        regularisation: float = 0.0,
        near_singular_ratio: float = 1e-2,
        method: str = "auto",
        safe_torque_nm: float | None = None,
    ) -> None:
        n = params.caster_count
        self.params = params
        self.caster_count = n
        if method not in ("auto", "closed_form", "active_set"):
            raise ParameterError("allocation.method", method,
                                 "must be 'auto', 'closed_form' or 'active_set'")
        if method == "closed_form" and n != 2:
            raise ParameterError("allocation.method", method, f"needs 2 casters, robot has {n}")
        self._closed_form = n == 2 and method != "active_set"
        if not (isinstance(regularisation, (int, float)) and math.isfinite(regularisation)
                and regularisation >= 0.0):
            raise ParameterError("allocation.regularisation", regularisation,
                                 "must be a finite number ≥ 0")
        self.regularisation = float(regularisation)
        if not (isinstance(near_singular_ratio, (int, float))
                and 0.0 <= near_singular_ratio < 1.0):
            raise ParameterError("allocation.near_singular_ratio", near_singular_ratio,
                                 "must be in [0, 1)")
        self.near_singular_ratio = float(near_singular_ratio)
        tau_max = params.brake_max_torque_nm
        if safe_torque_nm is None:
            safe_torque_nm = tau_max
        if not (isinstance(safe_torque_nm, (int, float)) and 0.0 <= safe_torque_nm <= tau_max):
            raise ParameterError("allocation.safe_torque_nm", safe_torque_nm,
                                 f"must be in [0, brake_max_torque_nm = {tau_max}]")
        self.safe_torque_nm = float(safe_torque_nm)
        self.weight = _weight_matrix(params, weight)
        # Upper Cholesky factor U of W (W = UᵀU): the objective is |U(Aτ − F_d)|².
        w00, w01, w11 = self.weight[0][0], self.weight[0][1], self.weight[1][1]
        self._u00 = math.sqrt(w00)
        self._u01 = w01 / self._u00
        self._u11 = math.sqrt(w11 - self._u01 * self._u01)
        inv_r = 1.0 / params.wheel_radius_m
        wx, wy = params.rigid_wheel_m
        self._inv_r = inv_r
        self._arm_x = [(cx - wx) * inv_r for cx, _ in params.caster_pivots_m]
        self._arm_y = [(cy - wy) * inv_r for _, cy in params.caster_pivots_m]
        # Preallocated work space.
        self.result = AllocationResult(n)
        self._lo = [0.0] * n
        self._hi = [0.0] * n
        self._g0 = [0.0] * n     # row 0 of G = U·A
        self._g1 = [0.0] * n     # row 1 of G
        self._a0 = [0.0] * n     # row 0 of A (force per N·m)
        self._a1 = [0.0] * n     # row 1 of A (moment per N·m)
        self._cand = [0.0] * n
        self._fixed = [0] * n
        self._least_braking = LeastBrakingSolver(n)
        self._max_iterations = 20 * n + 20

    # ------------------------------------------------------------------ public API
    def allocate(
        self,
        pivot_angles_rad: Sequence[float],
        motion_signs: Sequence[int],
        force_n: float,
        moment_nm: float,
    ) -> AllocationResult:
        """Torques for the desired wrench ``F_d = (force_n, moment_nm)`` in the current motion.

        ``motion_signs`` are the wheels' classified motions (+1, 0, −1,
        :class:`control.brakes.MotionClassifier`); the feasible box follows from them
        (:func:`control.brakes.feasible_box`). Returns the reused :attr:`result`. Non-finite
        input returns the safe command with ``INVALID_INPUT`` set; it never raises and never
        returns NaN.
        """
        tau_max = self.params.brake_max_torque_nm
        tau_res = self.params.brake_residual_torque_nm
        if self._closed_form:
            # Two casters, unrolled: this is the 1 kHz path.
            s0 = motion_signs[0]
            s1 = motion_signs[1]
            if s0 > 0:
                lo0, hi0 = -tau_max, -tau_res
            elif s0 < 0:
                lo0, hi0 = tau_res, tau_max
            else:
                lo0, hi0 = -tau_max, tau_max
            if s1 > 0:
                lo1, hi1 = -tau_max, -tau_res
            elif s1 < 0:
                lo1, hi1 = tau_res, tau_max
            else:
                lo1, hi1 = -tau_max, tau_max
            return self._allocate_two(pivot_angles_rad, lo0, hi0, lo1, hi1, force_n, moment_nm)
        feasible_box(motion_signs, tau_max, tau_res, self._lo, self._hi)
        return self.allocate_in_box(pivot_angles_rad, self._lo, self._hi, force_n, moment_nm)

    def allocate_in_box(
        self,
        pivot_angles_rad: Sequence[float],
        lower_nm: Sequence[float],
        upper_nm: Sequence[float],
        force_n: float,
        moment_nm: float,
    ) -> AllocationResult:
        """As :meth:`allocate`, with the torque box given explicitly (``lower ≤ τ ≤ upper``)."""
        if self._closed_form:
            return self._allocate_two(pivot_angles_rad, lower_nm[0], upper_nm[0], lower_nm[1],
                                      upper_nm[1], force_n, moment_nm)
        n = self.caster_count
        res = self.result
        check = force_n + moment_nm
        for i in range(n):
            check += pivot_angles_rad[i] + lower_nm[i] + upper_nm[i]
        if check - check != 0.0 and not (
                _all_finite((force_n, moment_nm)) and _all_finite(pivot_angles_rad)
                and _all_finite(lower_nm) and _all_finite(upper_nm)):
            return self._safe_command(pivot_angles_rad, lower_nm, upper_nm, force_n, moment_nm)
        inv_r = self._inv_r
        ax, ay = self._arm_x, self._arm_y
        u00, u01, u11 = self._u00, self._u01, self._u11
        a0, a1, g0, g1 = self._a0, self._a1, self._g0, self._g1
        for i in range(n):
            c = math.cos(pivot_angles_rad[i])
            s = math.sin(pivot_angles_rad[i])
            f = c * inv_r
            m = ax[i] * s - ay[i] * c
            a0[i] = f
            a1[i] = m
            g0[i] = u00 * f + u01 * m
            g1[i] = u11 * m
        # An absurdly large desired wrench only sets a direction (see _FAR_LIMIT).
        fd = force_n
        md = moment_nm
        largest = max(-fd if fd < 0.0 else fd, -md if md < 0.0 else md)
        if largest > _FAR_LIMIT:
            shrink = _FAR_LIMIT / largest
            fd *= shrink
            md *= shrink
        t0 = u00 * fd + u01 * md
        t1 = u11 * md
        tau = res.brake_torque_nm
        lam = self.regularisation
        res.singular_ratio = _singular_ratio(n, g0, g1)
        res.iterations = self._active_set_solve(g0, g1, lower_nm, upper_nm, t0, t1, tau)
        # Achieved wrench, residual and flags.
        fw = mw = 0.0
        norm2 = 0.0
        saturated = False
        cmd = res.command_torque_nm
        tau_max = self.params.brake_max_torque_nm
        for i in range(n):
            t = tau[i]
            fw += a0[i] * t
            mw += a1[i] * t
            norm2 += t * t
            mag = -t if t < 0.0 else t
            cmd[i] = mag
            if mag >= tau_max * (1.0 - 1e-12):
                saturated = True
        res.force_n = fw
        res.moment_nm = mw
        res.residual_force_n = force_n - fw
        res.residual_moment_nm = moment_nm - mw
        df = fd - fw
        dm = md - mw
        e0 = u00 * df + u01 * dm
        e1 = u11 * dm
        err2 = e0 * e0 + e1 * e1
        res.objective = err2 + lam * norm2
        target2 = t0 * t0 + t1 * t1
        flags = FEASIBLE if err2 <= _FEASIBLE_TOL * _FEASIBLE_TOL * target2 + 1e-300 else CLIPPED
        if saturated:
            flags |= SATURATED
        if res.singular_ratio < self.near_singular_ratio:
            flags |= NEAR_SINGULAR
        res.flags = flags
        return res

    # --------------------------------------------------------------- internals
    def _allocate_two(
        self,
        pivot_angles_rad: Sequence[float],
        lo0: float,
        hi0: float,
        lo1: float,
        hi1: float,
        force_n: float,
        moment_nm: float,
    ) -> AllocationResult:
        """The two-caster closed form with every loop unrolled (same maths as the N path)."""
        res = self.result
        phi0 = pivot_angles_rad[0]
        phi1 = pivot_angles_rad[1]
        check = force_n + moment_nm + phi0 + phi1 + lo0 + hi0 + lo1 + hi1
        if check - check != 0.0 and not _all_finite(
                (force_n, moment_nm, phi0, phi1, lo0, hi0, lo1, hi1)):
            # (a sum of huge finite values may overflow: only then is each one checked)
            return self._safe_command(pivot_angles_rad, (lo0, lo1), (hi0, hi1), force_n,
                                      moment_nm)
        inv_r = self._inv_r
        ax, ay = self._arm_x, self._arm_y
        u00, u01, u11 = self._u00, self._u01, self._u11
        c = math.cos(phi0)
        s = math.sin(phi0)
        a00 = c * inv_r
        a10 = ax[0] * s - ay[0] * c
        c = math.cos(phi1)
        s = math.sin(phi1)
        a01 = c * inv_r
        a11 = ax[1] * s - ay[1] * c
        fd = force_n
        md = moment_nm
        largest = max(abs(fd), abs(md))
        if largest > _FAR_LIMIT:
            shrink = _FAR_LIMIT / largest
            fd *= shrink
            md *= shrink
        tau = res.brake_torque_nm
        lam = self.regularisation
        ratio = _closed_form_2(
            u00 * a00 + u01 * a10, u00 * a01 + u01 * a11, u11 * a10, u11 * a11,
            u00 * fd + u01 * md, u11 * md, lo0, hi0, lo1, hi1, lam, tau,
        )
        res.singular_ratio = ratio
        res.iterations = 0
        t0 = tau[0]
        t1 = tau[1]
        fw = a00 * t0 + a01 * t1
        mw = a10 * t0 + a11 * t1
        res.force_n = fw
        res.moment_nm = mw
        res.residual_force_n = force_n - fw
        res.residual_moment_nm = moment_nm - mw
        cmd = res.command_torque_nm
        m0 = abs(t0)
        m1 = abs(t1)
        cmd[0] = m0
        cmd[1] = m1
        df = fd - fw
        dm = md - mw
        e0 = u00 * df + u01 * dm
        e1 = u11 * dm
        err2 = e0 * e0 + e1 * e1
        res.objective = err2 + lam * (t0 * t0 + t1 * t1)
        g0 = u00 * fd + u01 * md
        g1 = u11 * md
        flags = (FEASIBLE if err2 <= _FEASIBLE_TOL * _FEASIBLE_TOL * (g0 * g0 + g1 * g1) + 1e-300
                 else CLIPPED)
        if max(m0, m1) >= self.params.brake_max_torque_nm * (1.0 - 1e-12):
            flags |= SATURATED
        if ratio < self.near_singular_ratio:
            flags |= NEAR_SINGULAR
        res.flags = flags
        return res

    def _safe_command(
        self,
        pivot_angles_rad: Sequence[float],
        lower_nm: Sequence[float],
        upper_nm: Sequence[float],
        force_n: float,
        moment_nm: float,
    ) -> AllocationResult:
        """Every brake commanded to the safe magnitude; predicted torque from the box side."""
        res = self.result
        safe = self.safe_torque_nm
        angles_ok = True
        for i in range(self.caster_count):
            lo, hi = lower_nm[i], upper_nm[i]
            res.command_torque_nm[i] = safe
            # A box entirely on one side means the wheel moves: the brake opposes it.
            if lo > 0.0 and lo == lo:
                res.brake_torque_nm[i] = safe
            elif hi < 0.0 and hi == hi:
                res.brake_torque_nm[i] = -safe
            else:
                res.brake_torque_nm[i] = 0.0     # at rest or unknown: reactive, not predicted
            if not math.isfinite(pivot_angles_rad[i]):
                angles_ok = False
        fw = mw = 0.0
        if angles_ok:
            inv_r = self._inv_r
            for i in range(self.caster_count):
                c = math.cos(pivot_angles_rad[i])
                s = math.sin(pivot_angles_rad[i])
                t = res.brake_torque_nm[i]
                fw += c * inv_r * t
                mw += (self._arm_x[i] * s - self._arm_y[i] * c) * t
        res.force_n = fw
        res.moment_nm = mw
        if math.isfinite(force_n) and math.isfinite(moment_nm):
            res.residual_force_n = force_n - fw
            res.residual_moment_nm = moment_nm - mw
        else:
            res.residual_force_n = 0.0
            res.residual_moment_nm = 0.0
        res.objective = 0.0
        res.singular_ratio = 1.0
        res.iterations = 0
        res.flags = INVALID_INPUT
        return res

    def _active_set_solve(
        self,
        g0: list[float],
        g1: list[float],
        lo: Sequence[float],
        hi: Sequence[float],
        t0: float,
        t1: float,
        tau: list[float],
    ) -> int:
        """N casters: λ > 0 by the active-set method, λ = 0 by the exact geometric method
        (:mod:`control.zonotope`). Returns the number of iterations."""
        if self.regularisation > 0.0:
            return _active_set(self.caster_count, g0, g1, lo, hi, t0, t1, self.regularisation,
                               tau, self._fixed, self._cand, self._max_iterations, warm=False)
        return self._least_braking.solve(g0, g1, lo, hi, t0, t1, tau)


def _all_finite(values: Iterable[float]) -> bool:
    for v in values:
        if v - v != 0.0:
            return False
    return True


def _weight_matrix(
    params: RobotParameters, weight: Weight | None
) -> tuple[tuple[float, ...], ...]:
    if weight is None:
        w_f, w_n = params.inverse_inertia_weight
        return ((w_f, 0.0), (0.0, w_n))
    # Checked at run time whatever its declared type (the option may come from a config
    # file): a value that is not a sequence of numbers or of sequences raises a TypeError
    # here, reported as a ParameterError.
    spec: Any = weight
    w: tuple[tuple[float, ...], ...]
    try:
        if len(spec) == 2 and all(isinstance(v, (int, float)) for v in spec):
            w = ((float(spec[0]), 0.0), (0.0, float(spec[1])))
        else:
            w = tuple(tuple(float(v) for v in row) for row in spec)
    except TypeError:
        raise ParameterError("allocation.weight", weight,
                             "must be a pair (w_f, w_n) or a 2×2 matrix") from None
    if len(w) != 2 or any(len(row) != 2 for row in w):
        raise ParameterError("allocation.weight", weight, "must be a pair or a 2×2 matrix")
    if not all(math.isfinite(v) for row in w for v in row):
        raise ParameterError("allocation.weight", weight, "must be finite")
    if w[0][1] != w[1][0]:
        raise ParameterError("allocation.weight", weight, "must be symmetric")
    if not (w[0][0] > 0.0 and w[0][0] * w[1][1] - w[0][1] * w[1][0] > 0.0):
        raise ParameterError("allocation.weight", weight, "must be positive definite")
    return w


def _closed_form_2(
    g00: float, g01: float, g10: float, g11: float, t0: float, t1: float,
    lo0: float, hi0: float, lo1: float, hi1: float, lam: float, tau: MutableSequence[float],
) -> float:
    """Exact minimiser of |Gτ − t|² + λ|τ|² over a 2-D box; writes ``tau``.

    Returns σ_min/σ_max of G. Interior solution if it lies in the box, else the best of the
    four edges (the problem is convex, so the constrained minimiser is on the boundary). With
    λ = 0 and G of numerical rank one, the minimum-norm point of the optimal set.
    """
    det = g00 * g11 - g01 * g10
    fro = g00 * g00 + g01 * g01 + g10 * g10 + g11 * g11
    if fro > 0.0:
        disc = fro * fro - 4.0 * det * det
        disc = math.sqrt(disc) if disc > 0.0 else 0.0
        s1sq = 0.5 * (fro + disc)
        s2sq = 2.0 * det * det / (fro + disc)   # σ_min² without cancellation
        ratio = math.sqrt(s2sq / s1sq)
    else:
        ratio = 0.0
    if lam > 0.0:
        h00 = g00 * g00 + g10 * g10 + lam
        h01 = g00 * g01 + g10 * g11
        h11 = g01 * g01 + g11 * g11 + lam
        q0 = g00 * t0 + g10 * t1
        q1 = g01 * t0 + g11 * t1
        dh = h00 * h11 - h01 * h01
        x0 = (h11 * q0 - h01 * q1) / dh
        x1 = (h00 * q1 - h01 * q0) / dh
    elif ratio > _RANK_RATIO:
        x0 = (g11 * t0 - g01 * t1) / det
        x1 = (g00 * t1 - g10 * t0) / det
        # One step of iterative refinement: Cramer's rule alone is not backward stable when
        # G is ill-conditioned; the refined x reproduces t to rounding (F_w = F_d).
        r0 = t0 - (g00 * x0 + g01 * x1)
        r1 = t1 - (g10 * x0 + g11 * x1)
        x0 += (g11 * r0 - g01 * r1) / det
        x1 += (g00 * r1 - g10 * r0) / det
    else:
        _rank_one_min_norm(g00, g01, g10, g11, t0, t1, lo0, hi0, lo1, hi1, tau)
        return ratio
    if lo0 <= x0 <= hi0 and lo1 <= x1 <= hi1:
        tau[0] = x0
        tau[1] = x1
        return ratio
    # The four edges: fix one brake at a bound, minimise the 1-D quadratic in the other.
    h00 = g00 * g00 + g10 * g10 + lam
    h01 = g00 * g01 + g10 * g11
    h11 = g01 * g01 + g11 * g11 + lam
    q0 = g00 * t0 + g10 * t1
    q1 = g01 * t0 + g11 * t1
    best = math.inf
    b0 = b1 = 0.0
    for k in range(4):
        # 1-D least squares for the free brake against what the held one leaves, formed
        # from the columns themselves (q − h·y loses digits to cancellation)
        if k < 2:
            y0 = lo0 if k == 0 else hi0
            y1 = (g01 * (t0 - g00 * y0) + g11 * (t1 - g10 * y0)) / h11 if h11 > 0.0 else 0.0
            y1 = lo1 if y1 < lo1 else (hi1 if y1 > hi1 else y1)
        else:
            y1 = lo1 if k == 2 else hi1
            y0 = (g00 * (t0 - g01 * y1) + g10 * (t1 - g11 * y1)) / h00 if h00 > 0.0 else 0.0
            y0 = lo0 if y0 < lo0 else (hi0 if y0 > hi0 else y0)
        e0 = g00 * y0 + g01 * y1 - t0
        e1 = g10 * y0 + g11 * y1 - t1
        value = e0 * e0 + e1 * e1 + lam * (y0 * y0 + y1 * y1)
        if value < best or (value == best and y0 * y0 + y1 * y1 < b0 * b0 + b1 * b1):
            best = value
            b0 = y0
            b1 = y1
    tau[0] = b0
    tau[1] = b1
    return ratio


def _rank_one_min_norm(
    g00: float, g01: float, g10: float, g11: float, t0: float, t1: float,
    lo0: float, hi0: float, lo1: float, hi1: float, tau: MutableSequence[float],
) -> None:
    """λ → 0⁺ on the singular set: G = σ·u·vᵀ. The optimal set is ``{τ ∈ box: v·τ = t}``
    with ``t`` the clamp of ``u·target/σ`` to the box's range of ``v·τ``; take its point
    nearest the origin (least braking)."""
    h00 = g00 * g00 + g10 * g10
    h01 = g00 * g01 + g10 * g11
    h11 = g01 * g01 + g11 * g11
    if not h00 + h11 > 1e-300:
        # A = 0: the brakes cannot act at all; brake as little as the box allows.
        tau[0] = lo0 if lo0 > 0.0 else (hi0 if hi0 < 0.0 else 0.0)
        tau[1] = lo1 if lo1 > 0.0 else (hi1 if hi1 < 0.0 else 0.0)
        return
    angle = 0.5 * math.atan2(2.0 * h01, h00 - h11)
    v0 = math.cos(angle)
    v1 = math.sin(angle)
    sigma = math.sqrt(h00 * v0 * v0 + 2.0 * h01 * v0 * v1 + h11 * v1 * v1)
    u0 = (g00 * v0 + g01 * v1) / sigma
    u1 = (g10 * v0 + g11 * v1) / sigma
    target = (u0 * t0 + u1 * t1) / sigma
    t_lo = min(v0 * lo0, v0 * hi0) + min(v1 * lo1, v1 * hi1)
    t_hi = max(v0 * lo0, v0 * hi0) + max(v1 * lo1, v1 * hi1)
    t = t_lo if target < t_lo else (t_hi if target > t_hi else target)
    # Points of the line v·τ = t: τ = t·v + p·(−v1, v0). Range of p inside the box.
    p_lo = -math.inf
    p_hi = math.inf
    for w, base, lo, hi in ((-v1, t * v0, lo0, hi0), (v0, t * v1, lo1, hi1)):
        if abs(w) > 1e-15:
            a = (lo - base) / w
            b = (hi - base) / w
            if a > b:
                a, b = b, a
            if a > p_lo:
                p_lo = a
            if b < p_hi:
                p_hi = b
    if p_lo > p_hi:            # rounding at a corner
        p = 0.5 * (p_lo + p_hi)
    else:
        p = p_lo if 0.0 < p_lo else (p_hi if 0.0 > p_hi else 0.0)
    x0 = t * v0 - p * v1
    x1 = t * v1 + p * v0
    tau[0] = lo0 if x0 < lo0 else (hi0 if x0 > hi0 else x0)
    tau[1] = lo1 if x1 < lo1 else (hi1 if x1 > hi1 else x1)


def _active_set(
    n: int,
    g0: Sequence[float],
    g1: Sequence[float],
    lo: Sequence[float],
    hi: Sequence[float],
    t0: float,
    t1: float,
    lam: float,
    tau: MutableSequence[float],
    fixed: MutableSequence[int],
    cand: MutableSequence[float],
    max_iterations: int,
    warm: bool,
) -> int:
    """Primal active-set method for min |Gτ − t|² + λ|τ|², lo ≤ τ ≤ hi (λ > 0).

    ``fixed[i]`` is −1/+1 for a brake held at its lower/upper bound, 0 for a free one.
    Each iteration solves the free brakes' sub-problem through the 2×2 system
    ``(G_F G_Fᵀ + λI) y = t − G_B τ_B``, ``τ_F = G_Fᵀ y``; steps towards it until a bound
    blocks, or, at the sub-problem's minimiser, releases the bound with the most negative
    multiplier. Strictly convex (λ > 0), so it ends at the unique minimiser.
    """
    if not warm:
        for i in range(n):
            if lo[i] > 0.0:
                tau[i] = lo[i]
                fixed[i] = -1
            elif hi[i] < 0.0:
                tau[i] = hi[i]
                fixed[i] = 1
            else:
                tau[i] = 0.0
                fixed[i] = 0
            if hi[i] <= lo[i]:      # degenerate interval: pinned
                tau[i] = lo[i]
                fixed[i] = -1
    norm2 = 0.0
    widest = 0.0
    for i in range(n):
        norm2 += g0[i] * g0[i] + g1[i] * g1[i]
        widest = max(widest, abs(lo[i]), abs(hi[i]))
    # multipliers below this are rounding noise of the gradient Gᵀ(Gτ − t) + λτ
    grad_tol = 1e-13 * (norm2 * widest + math.sqrt(norm2) * (abs(t0) + abs(t1))) + 1e-300
    iteration = 0
    released = -1
    stuck = 0
    while iteration < max_iterations:
        iteration += 1
        r0, r1, m00, m01, m11 = _free_system(n, g0, g1, fixed, tau, t0, t1)
        # det(G_F G_Fᵀ + λI) = det(G_F G_Fᵀ) + λ·trace + λ², the first term by Cauchy–Binet
        # so that it stays accurate (and the sum > 0) when the free columns are parallel.
        det = _gram_det(n, g0, g1, fixed) + lam * (m00 + m11) + lam * lam
        m00 += lam
        m11 += lam
        y0 = (m11 * r0 - m01 * r1) / det
        y1 = (m00 * r1 - m01 * r0) / det
        # one step of iterative refinement, with the residual r − (G_F G_Fᵀ + λI) y formed
        # from G_F itself: the 2×2 system is badly conditioned when λ is tiny and the free
        # columns nearly parallel, and its multipliers then mislead the active set
        q0 = r0 - lam * y0
        q1 = r1 - lam * y1
        for i in range(n):
            if not fixed[i]:
                x = g0[i] * y0 + g1[i] * y1
                q0 -= g0[i] * x
                q1 -= g1[i] * x
        y0 += (m11 * q0 - m01 * q1) / det
        y1 += (m00 * q1 - m01 * q0) / det
        alpha = 1.0
        block = -1
        block_side = 0
        for i in range(n):
            if fixed[i]:
                continue
            x = g0[i] * y0 + g1[i] * y1
            cand[i] = x
            if x < lo[i]:
                a = (lo[i] - tau[i]) / (x - tau[i])
                if a < alpha:
                    alpha, block, block_side = a, i, -1
            elif x > hi[i]:
                a = (hi[i] - tau[i]) / (x - tau[i])
                if a < alpha:
                    alpha, block, block_side = a, i, 1
        for i in range(n):
            if not fixed[i]:
                tau[i] += alpha * (cand[i] - tau[i])
        if block >= 0:
            tau[block] = lo[block] if block_side < 0 else hi[block]
            fixed[block] = block_side
            # A bound released and at once blocking again without progress means its
            # multiplier and the sub-problem disagree (rounding on a degenerate problem):
            # do not release it again until some step makes progress.
            if block == released and alpha <= 0.0:
                stuck |= 1 << block
            elif alpha > 0.0:
                stuck = 0
            continue
        # At the sub-problem's minimiser: check the multipliers of the held bounds.
        e0 = -t0
        e1 = -t1
        for i in range(n):
            e0 += g0[i] * tau[i]
            e1 += g1[i] * tau[i]
        # Release a held bound whose multiplier has the wrong sign. The most violating one
        # is the usual choice; after 2N iterations switch to the lowest index (Bland's rule),
        # which cannot cycle on degenerate (nearly parallel) problems.
        worst = grad_tol
        release = -1
        bland = iteration > 2 * n
        for i in range(n):
            side = fixed[i]
            if not side or hi[i] <= lo[i] or stuck >> i & 1:
                continue
            grad = g0[i] * e0 + g1[i] * e1 + lam * tau[i]
            violation = -grad if side < 0 else grad
            if violation > worst:
                worst = violation
                release = i
                if bland:
                    break
        if release < 0:
            break
        fixed[release] = 0
        released = release
    return iteration


def _singular_ratio(n: int, g0: Sequence[float], g1: Sequence[float]) -> float:
    """σ_min/σ_max of the 2×N matrix G, from its Gram matrix (determinant by Cauchy–Binet)."""
    m00, _, m11, det = gram(n, g0, g1)
    trace = m00 + m11
    if not trace > 0.0:
        return 0.0
    disc = trace * trace - 4.0 * det
    disc = math.sqrt(disc) if disc > 0.0 else 0.0
    large = 0.5 * (trace + disc)
    small = det / large           # product of the eigenvalues is det
    return math.sqrt(max(small, 0.0) / large)


def _free_system(
    n: int, g0: Sequence[float], g1: Sequence[float], fixed: Sequence[int],
    tau: Sequence[float], t0: float, t1: float,
) -> tuple[float, float, float, float, float]:
    """The free brakes' 2×2 system: ``r = t − G_B τ_B`` and ``G_F G_Fᵀ`` (upper entries)."""
    r0 = t0
    r1 = t1
    m00 = m01 = m11 = 0.0
    for i in range(n):
        if fixed[i]:
            r0 -= g0[i] * tau[i]
            r1 -= g1[i] * tau[i]
        else:
            m00 += g0[i] * g0[i]
            m01 += g0[i] * g1[i]
            m11 += g1[i] * g1[i]
    return r0, r1, m00, m01, m11


def _gram_det(n: int, g0: Sequence[float], g1: Sequence[float], fixed: Sequence[int]) -> float:
    """det(G_F G_Fᵀ) over the free columns, as the sum of squared 2×2 minors (Cauchy–Binet):
    accurate even for nearly parallel columns, where m00·m11 − m01² is lost to cancellation."""
    det = 0.0
    for i in range(n):
        if fixed[i]:
            continue
        for j in range(i + 1, n):
            if not fixed[j]:
                minor = g0[i] * g1[j] - g0[j] * g1[i]
                det += minor * minor
    return det
