"""Independent reference solvers for the allocation problem (tests and benchmark only).

Each builds the same problem from scratch with numpy:

    min_{lo ≤ τ ≤ hi} |U(Aτ − F_d)|² + λ|τ|²,   W = UᵀU

None of them shares code with ``control.allocation`` beyond the robot parameters.
"""

from __future__ import annotations

import itertools
import math

import numpy as np


def force_matrix(params, pivot_angles) -> np.ndarray:
    """A(φ) (2×N) computed from the brake force lines: the force (τ/r)·h_i acts at pivot
    c_i; its x component and its moment about the rigid wheel w per unit torque."""
    wx, wy = params.rigid_wheel_m
    cols = []
    for (cx, cy), phi in zip(params.caster_pivots_m, pivot_angles, strict=True):
        h = np.array([math.cos(phi), math.sin(phi)]) / params.wheel_radius_m
        arm = np.array([cx - wx, cy - wy])
        cols.append([h[0], arm[0] * h[1] - arm[1] * h[0]])
    return np.array(cols).T


def weight_factor(weight) -> np.ndarray:
    """Upper-triangular U with W = UᵀU."""
    return np.linalg.cholesky(np.asarray(weight, dtype=float)).T


def objective(params, weight, lam, pivot_angles, tau, force, moment) -> float:
    A = force_matrix(params, pivot_angles)
    U = weight_factor(weight)
    e = U @ (A @ np.asarray(tau, dtype=float) - np.array([force, moment]))
    return float(e @ e + lam * np.dot(tau, tau))


def stacked_problem(params, weight, lam, pivot_angles, force, moment):
    """(M, b) of the equivalent least squares |Mτ − b|²."""
    A = force_matrix(params, pivot_angles)
    U = weight_factor(weight)
    G = U @ A
    g = U @ np.array([force, moment])
    n = A.shape[1]
    if lam > 0:
        G = np.vstack([G, math.sqrt(lam) * np.eye(n)])
        g = np.concatenate([g, np.zeros(n)])
    return G, g


def solve_lsq_linear(params, weight, lam, pivot_angles, lo, hi, force, moment) -> np.ndarray:
    from scipy.optimize import lsq_linear
    G, g = stacked_problem(params, weight, lam, pivot_angles, force, moment)
    res = lsq_linear(G, g, bounds=(np.asarray(lo), np.asarray(hi)), method="bvls",
                     tol=1e-15, lsmr_tol=None, max_iter=1000)
    return np.clip(res.x, lo, hi)


class OsqpSolver:
    """OSQP on the QP form ½τᵀPτ + qᵀτ, l ≤ Iτ ≤ u; warm-started across calls."""

    def __init__(self, n: int, eps: float = 1e-10) -> None:
        self.n = n
        self.eps = eps
        self.prob = None

    def solve(self, params, weight, lam, pivot_angles, lo, hi, force, moment) -> np.ndarray:
        import osqp
        import scipy.sparse as sp
        G, g = stacked_problem(params, weight, lam, pivot_angles, force, moment)
        P = sp.csc_matrix(np.triu(2.0 * G.T @ G + 1e-14 * np.eye(self.n)))
        q = -2.0 * G.T @ g
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        if self.prob is None:
            self.prob = osqp.OSQP()
            self.prob.setup(P=P, q=q, A=sp.eye(self.n, format="csc"), l=lo, u=hi,
                            verbose=False, eps_abs=self.eps, eps_rel=self.eps,
                            polishing=True, warm_starting=True, max_iter=200000)
        else:
            # P's sparsity pattern is fixed (dense upper triangle), so only values change.
            self.prob.update(Px=P.data, q=q, l=lo, u=hi)
        res = self.prob.solve(raise_error=False)
        return np.clip(res.x, lo, hi)


def grid_best(params, weight, lam, pivot_angles, lo, hi, force, moment, points: int) -> float:
    """Smallest objective over a regular grid of ``points`` per axis spanning the box."""
    A = force_matrix(params, pivot_angles)
    U = weight_factor(weight)
    G = U @ A
    g = U @ np.array([force, moment])
    axes = [np.linspace(a, b, points) for a, b in zip(lo, hi, strict=True)]
    mesh = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(lo))
    e = mesh @ G.T - g
    return float(np.min(np.einsum("ij,ij->i", e, e) + lam * np.einsum("ij,ij->i", mesh, mesh)))


def naive_allocate(params, weight, lam, pivot_angles, lo, hi, force, moment) -> np.ndarray:
    """A straightforward numpy version of the 2-caster closed form, building arrays on every
    call (interior solution, else the best clamped edge). The benchmark's baseline."""
    A = np.array([[math.cos(p) for p in pivot_angles],
                  [((cx - params.rigid_wheel_m[0]) * math.sin(p)
                    - (cy - params.rigid_wheel_m[1]) * math.cos(p))
                   for (cx, cy), p in zip(params.caster_pivots_m, pivot_angles, strict=True)]])
    A /= params.wheel_radius_m
    W = np.asarray(weight, dtype=float)
    F = np.array([force, moment])
    H = A.T @ W @ A + lam * np.eye(2)
    q = A.T @ W @ F
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    try:
        tau = np.linalg.solve(H, q)
        if np.all(tau >= lo) and np.all(tau <= hi):
            return tau
    except np.linalg.LinAlgError:
        pass
    best, best_tau = np.inf, None
    for k, bound in itertools.product(range(2), range(2)):
        other = 1 - k
        tau = np.empty(2)
        tau[k] = (lo if bound == 0 else hi)[k]
        tau[other] = np.clip((q[other] - H[other, k] * tau[k]) / H[other, other]
                             if H[other, other] > 0 else 0.0, lo[other], hi[other])
        e = A @ tau - F
        value = e @ W @ e + lam * tau @ tau
        if value < best:
            best, best_tau = value, tau
    return best_tau
