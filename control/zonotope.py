"""Exact least-braking allocation for N casters (the λ → 0⁺ limit), by the geometry of the
feasible set.

In weighted coordinates (``G = U·A``, ``t = U·F_d``, ``W = UᵀU``) the brakes can produce the
zonotope ``Z = {Gτ : lo ≤ τ ≤ hi} = c + Σ_i [−1, 1]·v_i`` with centre ``c = Σ g_i·mid_i`` and
generators ``v_i = g_i·(hi_i − lo_i)/2``. The λ → 0⁺ solution is found in two exact stages:

1. ``F_w``: the Euclidean projection of ``t`` onto ``Z``. ``t`` is inside iff
   ``|ν_i·(t − c)| ≤ Σ_j |ν_i·v_j|`` for every generator normal ``ν_i``; otherwise the nearest
   point lies on one of the 2N edges (each an edge of generators parallel to ``v_i``, at the
   corner chosen by the edge's outward normal). O(N²).
2. ``τ``: the least-norm torques that give it, ``min |τ|²`` s.t. ``Gτ = g*``, ``τ`` in the box.
   On an edge every brake not parallel to it sits at a bound and the parallel ones solve a
   one-dimensional least-norm problem exactly (breakpoints of ``τ_j(μ) = clip(μ·a_j)``).
   Inside, the dual ``τ(y) = clip(Gᵀy)``, ``y ∈ R²``, is solved by a semismooth Newton method
   with a line search; its result is checked (``|Gτ − g*|``), and if the check fails every
   active set is enumerated (3^N candidates), which is exact and still fast for N ≤ 6.

Everything runs on preallocated lists of floats.
"""

from __future__ import annotations

import math
from collections.abc import MutableSequence, Sequence

# Generators whose directions differ by less than this (sine of the angle) are parallel.
_PARALLEL = 1e-12
# Relative tolerance on |Gτ − g*| for accepting the Newton solution.
_ACCEPT = 1e-12


def gram(n: int, g0: Sequence[float], g1: Sequence[float]) -> tuple[float, float, float, float]:
    """Entries (m00, m01, m11) of G Gᵀ for the 2×N matrix with rows g0, g1, and its
    determinant as the sum of squared 2×2 minors (Cauchy–Binet): accurate even when the
    columns are nearly parallel, where m00·m11 − m01² is lost to cancellation."""
    m00 = m01 = m11 = det = 0.0
    for i in range(n):
        m00 += g0[i] * g0[i]
        m01 += g0[i] * g1[i]
        m11 += g1[i] * g1[i]
        for j in range(i + 1, n):
            minor = g0[i] * g1[j] - g0[j] * g1[i]
            det += minor * minor
    return m00, m01, m11, det


class LeastBrakingSolver:
    """Work space and method for one caster count ``n``."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.mid = [0.0] * n
        self.half = [0.0] * n
        self.v0 = [0.0] * n
        self.v1 = [0.0] * n
        self.vnorm = [0.0] * n
        self.coef = [0.0] * n
        self.member = [False] * n
        self.breaks = [0.0] * (2 * n)
        self.trial = [0.0] * n
        self.best = [0.0] * n
        self.state = [0] * n
        self.free = [False] * n
        self.dual_known = False
        self.dual_y0 = 0.0
        self.dual_y1 = 0.0
        self.q1 = [0.0] * n
        self.q2 = [0.0] * n
        self.used_fallback = False

    # ------------------------------------------------------------------ entry point
    def solve(
        self,
        g0: Sequence[float],
        g1: Sequence[float],
        lo: Sequence[float],
        hi: Sequence[float],
        t0: float,
        t1: float,
        tau: MutableSequence[float],
    ) -> int:
        """Write the least-braking optimal torques into ``tau``; returns iterations used."""
        n = self.n
        mid, half, v0, v1, vn = self.mid, self.half, self.v0, self.v1, self.vnorm
        c0 = c1 = 0.0
        scale = abs(t0) + abs(t1)
        longest = 0.0
        longest_i = -1
        for i in range(n):
            m = 0.5 * (lo[i] + hi[i])
            h = 0.5 * (hi[i] - lo[i])
            if h < 0.0:
                h = 0.0
            mid[i] = m
            half[i] = h
            c0 += g0[i] * m
            c1 += g1[i] * m
            a = g0[i] * h
            b = g1[i] * h
            v0[i] = a
            v1[i] = b
            norm = math.hypot(a, b)
            vn[i] = norm
            if norm > longest:
                longest = norm
                longest_i = i
            scale += math.hypot(g0[i], g1[i]) * max(abs(lo[i]), abs(hi[i]))
        self.used_fallback = False
        tol = 1e-13 * scale + 1e-300
        d0 = t0 - c0
        d1 = t1 - c1
        if longest_i < 0:
            # every interval is a point: nothing to choose
            for i in range(n):
                tau[i] = mid[i]
            return 0
        # Rank of Z: is any generator not parallel to the longest one?
        u0 = v0[longest_i] / longest
        u1 = v1[longest_i] / longest
        full_rank = False
        for i in range(n):
            if vn[i] > 0.0 and abs(u0 * v1[i] - u1 * v0[i]) > _PARALLEL * vn[i]:
                full_rank = True
                break
        if not full_rank:
            # Z is a segment along u: project, then share the length least-norm.
            total = 0.0
            for i in range(n):
                total += vn[i]
            along = u0 * d0 + u1 * d1
            along = -total if along < -total else (total if along > total else along)
            target = u0 * (c0 + along * u0) + u1 * (c1 + along * u1)
            for i in range(n):
                self.member[i] = True
                self.coef[i] = u0 * g0[i] + u1 * g1[i]
            self._min_norm_1d(lo, hi, target, tau)
            return 0
        # Inside test against every generator's normal.
        inside = True
        for i in range(n):
            if vn[i] == 0.0:
                continue
            nu0 = -v1[i] / vn[i]
            nu1 = v0[i] / vn[i]
            support = 0.0
            for j in range(n):
                p = nu0 * v0[j] + nu1 * v1[j]
                support += p if p > 0.0 else -p
            if abs(nu0 * d0 + nu1 * d1) > support + tol:
                inside = False
                break
        if inside:
            return self._interior(g0, g1, lo, hi, t0, t1, tau, scale)
        self._nearest_edge(g0, g1, lo, hi, t0, t1, c0, c1, tau)
        return 0

    # ----------------------------------------------------------------- boundary
    def _nearest_edge(
        self,
        g0: Sequence[float],
        g1: Sequence[float],
        lo: Sequence[float],
        hi: Sequence[float],
        t0: float,
        t1: float,
        c0: float,
        c1: float,
        tau: MutableSequence[float],
    ) -> None:
        n = self.n
        v0, v1, vn = self.v0, self.v1, self.vnorm
        best = math.inf
        best_i = -1
        best_sign = 0.0
        for i in range(n):
            if vn[i] == 0.0:
                continue
            u0 = v0[i] / vn[i]
            u1 = v1[i] / vn[i]
            for sign in (1.0, -1.0):
                nu0 = -sign * u1
                nu1 = sign * u0
                if nu0 * (t0 - c0) + nu1 * (t1 - c1) <= 0.0:
                    continue                      # this edge faces away from the point
                e0 = c0
                e1 = c1
                length = 0.0
                for j in range(n):
                    p = nu0 * v0[j] + nu1 * v1[j]
                    if abs(p) > _PARALLEL * vn[j]:
                        if p > 0.0:
                            e0 += v0[j]
                            e1 += v1[j]
                        else:
                            e0 -= v0[j]
                            e1 -= v1[j]
                    else:
                        length += vn[j]
                along = u0 * (t0 - e0) + u1 * (t1 - e1)
                along = -length if along < -length else (length if along > length else along)
                q0 = t0 - (e0 + along * u0)
                q1 = t1 - (e1 + along * u1)
                dist = q0 * q0 + q1 * q1
                if dist < best:
                    best, best_i, best_sign = dist, i, sign
        # Torques of the best edge: non-parallel brakes at the corner, parallel ones share.
        u0 = v0[best_i] / vn[best_i]
        u1 = v1[best_i] / vn[best_i]
        nu0 = -best_sign * u1
        nu1 = best_sign * u0
        rest0 = t0
        rest1 = t1
        for j in range(n):
            p = nu0 * v0[j] + nu1 * v1[j]
            if abs(p) > _PARALLEL * vn[j]:
                self.member[j] = False
                tau[j] = hi[j] if p > 0.0 else lo[j]        # the corner this edge sits at
                rest0 -= g0[j] * tau[j]
                rest1 -= g1[j] * tau[j]
            else:
                self.member[j] = True
                self.coef[j] = u0 * g0[j] + u1 * g1[j]
        # The parallel brakes produce the component along u of what the corner leaves; the
        # perpendicular miss is the distance to the edge, which no torque can make up.
        # _min_norm_1d clamps the target to their range: the point stays on the edge.
        self._min_norm_1d(lo, hi, u0 * rest0 + u1 * rest1, tau)

    def _min_norm_1d(
        self,
        lo: Sequence[float],
        hi: Sequence[float],
        target: float,
        tau: MutableSequence[float],
    ) -> None:
        """Least-norm ``τ_j`` (members only) with ``Σ a_j τ_j = target``, ``lo ≤ τ ≤ hi``;
        the target is clamped to what the members can reach. ``τ_j(μ) = clip(μ·a_j)``:
        ``S(μ) = Σ a_j τ_j(μ)`` is non-decreasing and piecewise linear; find its crossing."""
        n = self.n
        member, coef, breaks = self.member, self.coef, self.breaks
        low = high = 0.0
        count = 0
        for j in range(n):
            if not member[j]:
                continue
            a = coef[j]
            if a > 0.0:
                low += a * lo[j]
                high += a * hi[j]
                breaks[count] = lo[j] / a
                breaks[count + 1] = hi[j] / a
                count += 2
            elif a < 0.0:
                low += a * hi[j]
                high += a * lo[j]
                breaks[count] = hi[j] / a
                breaks[count + 1] = lo[j] / a
                count += 2
        target = low if target < low else (high if target > high else target)
        # insertion sort of the breakpoints (few)
        for k in range(1, count):
            x = breaks[k]
            m = k - 1
            while m >= 0 and breaks[m] > x:
                breaks[m + 1] = breaks[m]
                m -= 1
            breaks[m + 1] = x
        # S at μ = 0 decides the side; then walk breakpoints to bracket the target
        mu = 0.0
        s_mu = self._s(mu, lo, hi)
        if s_mu != target and count:
            if s_mu < target:
                prev_mu, prev_s = mu, s_mu
                found = False
                for k in range(count):
                    b = breaks[k]
                    if b <= prev_mu:
                        continue
                    s_b = self._s(b, lo, hi)
                    if s_b >= target:
                        mu = prev_mu + (b - prev_mu) * ((target - prev_s) / (s_b - prev_s)
                                                        if s_b > prev_s else 0.0)
                        found = True
                        break
                    prev_mu, prev_s = b, s_b
                if not found:
                    mu = prev_mu
            else:
                prev_mu, prev_s = mu, s_mu
                found = False
                for k in range(count - 1, -1, -1):
                    b = breaks[k]
                    if b >= prev_mu:
                        continue
                    s_b = self._s(b, lo, hi)
                    if s_b <= target:
                        mu = prev_mu - (prev_mu - b) * ((prev_s - target) / (prev_s - s_b)
                                                        if prev_s > s_b else 0.0)
                        found = True
                        break
                    prev_mu, prev_s = b, s_b
                if not found:
                    mu = prev_mu
        for j in range(n):
            if member[j]:
                x = mu * coef[j]
                tau[j] = lo[j] if x < lo[j] else (hi[j] if x > hi[j] else x)

    def _s(self, mu: float, lo: Sequence[float], hi: Sequence[float]) -> float:
        total = 0.0
        for j in range(self.n):
            if self.member[j]:
                a = self.coef[j]
                x = mu * a
                x = lo[j] if x < lo[j] else (hi[j] if x > hi[j] else x)
                total += a * x
        return total

    # ----------------------------------------------------------------- interior
    def _interior(
        self,
        g0: Sequence[float],
        g1: Sequence[float],
        lo: Sequence[float],
        hi: Sequence[float],
        t0: float,
        t1: float,
        tau: MutableSequence[float],
        scale: float,
    ) -> int:
        """t inside Z: least-norm τ with Gτ = t.

        The dual ``τ(y) = clip(Gᵀy)`` finds which brakes sit at which bound (a semismooth
        Newton method with a line search: a few iterations). Its precision is limited to
        about ``eps·|G||y|``, poor near the singular set where |y| is large, so the free
        brakes are then solved exactly on that active set (least-norm, by an orthogonal
        factorisation of their two rows), and the exact solution's dual is checked against
        every held brake (KKT: a brake held at its lower bound must have ``g_i·y ≤ lo_i``,
        at its upper ``≥ hi_i``). A failed check restarts Newton from that dual; after three
        rounds every active set is enumerated.
        """
        n = self.n
        m00, m01, m11, det = gram(n, g0, g1)
        trace = m00 + m11
        if det > 1e-30 * trace * trace:
            y0 = (m11 * t0 - m01 * t1) / det
            y1 = (m00 * t1 - m01 * t0) / det
        else:
            y0 = y1 = 0.0
        tol = _ACCEPT * scale
        reg = 1e-24 * trace + 1e-300
        free = self.free
        iterations = 0
        for _round in range(3):
            dual = self._dual(g0, g1, lo, hi, t0, t1, y0, y1, tau)
            last_pattern = -1
            full_step = False
            for _ in range(40):
                iterations += 1
                e0 = -t0
                e1 = -t1
                h00 = h01 = h11 = 0.0
                hdet = 0.0
                pattern = 0
                for i in range(n):
                    x = tau[i]
                    e0 += g0[i] * x
                    e1 += g1[i] * x
                    s = g0[i] * y0 + g1[i] * y1
                    # two bits per brake: free, or held low, or held high
                    free[i] = lo[i] < s < hi[i]
                    if free[i]:
                        pattern |= 1 << (2 * i)
                        h00 += g0[i] * g0[i]
                        h01 += g0[i] * g1[i]
                        h11 += g1[i] * g1[i]
                        for j in range(i + 1, n):
                            sj = g0[j] * y0 + g1[j] * y1
                            if lo[j] < sj < hi[j]:
                                minor = g0[i] * g1[j] - g0[j] * g1[i]
                                hdet += minor * minor
                    elif s >= hi[i]:
                        pattern |= 2 << (2 * i)
                if abs(e0) + abs(e1) <= tol and self._kkt_holds(g0, g1, lo, hi, y0, y1, tau):
                    return iterations
                if pattern == last_pattern and full_step:
                    break          # a full Newton step kept the active set: it is found
                last_pattern = pattern
                # Fewer than two independent free brakes: the Hessian is singular and the
                # pure Newton step unbounded along its null direction; a Levenberg term of
                # the problem's own scale keeps it finite for the line search.
                damp = reg if hdet > 1e-10 * (h00 + h11) * (h00 + h11) else 1e-6 * trace
                hdet += damp * (h00 + h11) + damp * damp
                h00 += damp
                h11 += damp
                p0 = -(h11 * e0 - h01 * e1) / hdet
                p1 = -(h00 * e1 - h01 * e0) / hdet
                slope = e0 * p0 + e1 * p1
                step = 1.0
                moved = False
                while step >= 1e-12:
                    z0 = y0 + step * p0
                    z1 = y1 + step * p1
                    trial = self._dual(g0, g1, lo, hi, t0, t1, z0, z1, self.trial)
                    if trial <= dual + 1e-4 * step * slope:
                        moved = True
                        break
                    step *= 0.5
                if not moved:
                    break          # rounding noise: the active set is as good as it gets
                y0, y1, dual = z0, z1, trial
                full_step = step == 1.0
                for i in range(n):
                    tau[i] = self.trial[i]
            # exact solve of the free brakes on the dual's active set
            r0 = t0
            r1 = t1
            for i in range(n):
                s = g0[i] * y0 + g1[i] * y1
                free[i] = lo[i] < s < hi[i]
                if not free[i]:
                    tau[i] = lo[i] if s <= lo[i] else hi[i]
                    r0 -= g0[i] * tau[i]
                    r1 -= g1[i] * tau[i]
            if not self._solve_free(g0, g1, lo, hi, r0, r1, t0, t1, tau, self.trial, tol):
                break
            if not self.dual_known:
                break
            if self._kkt_holds(g0, g1, lo, hi, self.dual_y0, self.dual_y1, tau):
                for i in range(n):
                    if free[i]:
                        tau[i] = self.trial[i]
                return iterations
            y0, y1 = self.dual_y0, self.dual_y1     # a better start: the exact dual
        self._enumerate(g0, g1, lo, hi, t0, t1, tau, scale)
        return iterations

    def _kkt_holds(
        self,
        g0: Sequence[float],
        g1: Sequence[float],
        lo: Sequence[float],
        hi: Sequence[float],
        y0: float,
        y1: float,
        tau: Sequence[float],
    ) -> bool:
        """Every brake not free at ``y`` is held on the side its multiplier allows."""
        free = self.free
        for i in range(self.n):
            if free[i] or not hi[i] > lo[i]:
                continue
            s = g0[i] * y0 + g1[i] * y1
            slack = 1e-9 * (hi[i] - lo[i])
            if tau[i] <= lo[i] and s > lo[i] + slack:
                return False
            if tau[i] >= hi[i] and s < hi[i] - slack:
                return False
        return True

    def _solve_free(
        self,
        g0: Sequence[float],
        g1: Sequence[float],
        lo: Sequence[float],
        hi: Sequence[float],
        r0: float,
        r1: float,
        t0: float,
        t1: float,
        fixed_tau: Sequence[float],
        out: MutableSequence[float],
        tol: float,
        slack_factor: float = 1e-12,
    ) -> bool:
        """Least-norm ``τ_F`` with ``G_F τ_F = r`` over the brakes marked in :attr:`free`
        (into ``out``); True if it lies in the box (to rounding) and the whole τ (``out`` on
        the free brakes, ``fixed_tau`` elsewhere) reproduces ``t`` within ``tol``."""
        n = self.n
        free, q1, q2 = self.free, self.q1, self.q2
        # rows a = G_F[0], b = G_F[1]; orthonormalise the longer first (pivoting)
        na = nb = 0.0
        for i in range(n):
            if free[i]:
                na += g0[i] * g0[i]
                nb += g1[i] * g1[i]
        swap = nb > na
        first, second = (g1, g0) if swap else (g0, g1)
        ra, rb = (r1, r0) if swap else (r0, r1)
        norm_a = math.sqrt(nb if swap else na)
        self.dual_known = False
        if norm_a == 0.0:
            for i in range(n):
                if free[i]:
                    out[i] = lo[i] if lo[i] > 0.0 else (hi[i] if hi[i] < 0.0 else 0.0)
        else:
            r01 = 0.0
            for i in range(n):
                if free[i]:
                    q1[i] = first[i] / norm_a
                    r01 += q1[i] * second[i]
            c = 0.0
            for i in range(n):
                if free[i]:
                    q2[i] = second[i] - r01 * q1[i]
                    c += q1[i] * q2[i]
            r01 += c                     # Gram–Schmidt a second time, for orthogonality
            r11 = 0.0
            for i in range(n):
                if free[i]:
                    q2[i] -= c * q1[i]
                    r11 += q2[i] * q2[i]
            r11 = math.sqrt(r11)
            if r11 > 1e-14 * norm_a:
                # G_F = Rᵀ Qᵀ with R = [[|a|, r01], [0, r11]]: τ_F = Q R⁻ᵀ r
                z0 = ra / norm_a
                z1 = (rb - r01 * z0) / r11
                for i in range(n):
                    if free[i]:
                        out[i] = q1[i] * z0 + (q2[i] / r11) * z1
                # the dual y with τ_F = G_Fᵀ y: z = R y (rows in the pivoted order)
                w1 = z1 / r11
                w0 = (z0 - r01 * w1) / norm_a
                self.dual_y0, self.dual_y1 = (w1, w0) if swap else (w0, w1)
                self.dual_known = True
            else:
                # rank one: G_F ≈ (|a|, r01)ᵀ q1ᵀ; least-norm least squares
                k = (norm_a * ra + r01 * rb) / (norm_a * norm_a + r01 * r01)
                for i in range(n):
                    if free[i]:
                        out[i] = q1[i] * k
        e0 = -t0
        e1 = -t1
        for i in range(n):
            if free[i]:
                x = out[i]
                slack = slack_factor * (hi[i] - lo[i]) + 1e-300
                if x < lo[i] - slack or x > hi[i] + slack:
                    return False
                x = lo[i] if x < lo[i] else (hi[i] if x > hi[i] else x)
                out[i] = x
            else:
                x = fixed_tau[i]
            e0 += g0[i] * x
            e1 += g1[i] * x
        return abs(e0) + abs(e1) <= tol

    def _dual(
        self,
        g0: Sequence[float],
        g1: Sequence[float],
        lo: Sequence[float],
        hi: Sequence[float],
        t0: float,
        t1: float,
        y0: float,
        y1: float,
        out: MutableSequence[float],
    ) -> float:
        """D(y) = Σ ψ_i(g_i·y) − y·t (convex), writing τ(y) = clip(Gᵀy) into ``out``."""
        total = -(y0 * t0 + y1 * t1)
        for i in range(self.n):
            s = g0[i] * y0 + g1[i] * y1
            if s < lo[i]:
                x = lo[i]
                total += s * x - 0.5 * x * x
            elif s > hi[i]:
                x = hi[i]
                total += s * x - 0.5 * x * x
            else:
                x = s
                total += 0.5 * s * s
            out[i] = x
        return total

    def _enumerate(
        self,
        g0: Sequence[float],
        g1: Sequence[float],
        lo: Sequence[float],
        hi: Sequence[float],
        t0: float,
        t1: float,
        tau: MutableSequence[float],
        scale: float,
    ) -> None:
        """Every assignment of each brake to {lower bound, upper bound, free}: the free ones
        take the least-norm least-squares solution of G_F τ_F = t − G_B τ_B. Among the
        candidates inside the box, the smallest residual wins, and among those equal to it
        (to rounding), the least norm. Exact; 3^N candidates."""
        n = self.n
        self.used_fallback = True
        state, trial, best, free = self.state, self.trial, self.best, self.free
        best_residual = math.inf
        best_norm = math.inf
        equal = 1e-14 * scale
        for code in range(3 ** n):
            k = code
            r0 = t0
            r1 = t1
            for i in range(n):
                state[i] = k % 3
                k //= 3
                free[i] = state[i] == 2
                if not free[i]:
                    trial[i] = lo[i] if state[i] == 0 else hi[i]
                    r0 -= g0[i] * trial[i]
                    r1 -= g1[i] * trial[i]
            # Nearly parallel free columns can put the float solution just outside the box
            # although the exact one is inside: accept a little, clip, and let the residual
            # of the clipped torques decide below.
            if not self._solve_free(g0, g1, lo, hi, r0, r1, t0, t1, trial, trial, math.inf,
                                    slack_factor=1e-3):
                continue
            e0 = -t0
            e1 = -t1
            norm = 0.0
            for i in range(n):
                e0 += g0[i] * trial[i]
                e1 += g1[i] * trial[i]
                norm += trial[i] * trial[i]
            residual = math.hypot(e0, e1)
            if residual < best_residual - equal or (residual <= best_residual + equal
                                                    and norm < best_norm):
                best_residual = min(residual, best_residual)
                best_norm = norm
                for i in range(n):
                    best[i] = trial[i]
        if best_norm < math.inf:
            for i in range(n):
                tau[i] = best[i]
