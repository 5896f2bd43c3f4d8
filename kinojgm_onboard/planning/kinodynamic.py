"""Kinodynamic primitives shared by Kino-RS and Kino-JSS: one implementation for both, so
their comparison measures the algorithms and not the code.

State (p, v) in ENU metres and m/s; an edge holds the kinematic acceleration a constant
for tau seconds. Arrays broadcast over a leading batch axis: p, v, a (N, 3), tau (N,).
"""

from __future__ import annotations

import numpy as np

from kinojgm_onboard.config import SearchSettings
from kinojgm_onboard.mapping.voxel_map import VoxelMap

TIE_BREAKER = 1.0 + 1e-4  # Fast-Planner multiplies by (1 + tie_breaker) ~ 2; we use the factor


def propagate(p: np.ndarray, v: np.ndarray, a: np.ndarray, tau) -> tuple[np.ndarray, np.ndarray]:
    """Double-integrator transition (Fast-Planner stateTransit): -> (p1, v1)."""
    tau = np.asarray(tau, float)[..., None] if np.ndim(tau) else float(tau)
    return p + v * tau + 0.5 * a * tau * tau, v + a * tau


def obvp_heuristic(dp: np.ndarray, v0: np.ndarray, v1: np.ndarray, w_time: float,
                   v_max: float) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form minimum of J(T) = int |a|^2 dt + w_time T over free final time T.

    The optimal double-integrator connection from (0, v0) to (dp, v1) in time T costs
    J(T) = 12|dp|^2/T^3 - 12 (v0+v1).dp/T^2 + 4(|v0|^2 + v0.v1 + |v1|^2)/T + w T
    (Fast-Planner estimateHeuristic); its stationary points are the real roots of
    w T^4 - 4(...) T^2 + 24 (v0+v1).dp T - 36 |dp|^2 = 0. T is kept >= |dp|_inf / v_max,
    a true lower bound on the duration under the velocity limit (Fast-Planner uses twice
    that, which can overestimate), so J(T*) never exceeds the cost of a feasible route.
    Shapes: dp, v0 (N, 3), v1 (3,) -> cost (N,), T* (N,).
    """
    dp = np.atleast_2d(dp)
    v0 = np.atleast_2d(v0)
    c1 = -36.0 * np.einsum("ij,ij->i", dp, dp)
    c2 = 24.0 * np.einsum("ij,ij->i", v0 + v1, dp)
    c3 = -4.0 * (np.einsum("ij,ij->i", v0, v0) + v0 @ v1 + v1 @ v1)
    t_bar = np.maximum(np.abs(dp).max(axis=1) / v_max, 1e-3)

    def cost(t):
        return -c1 / (3 * t ** 3) - c2 / (2 * t ** 2) - c3 / t + w_time * t

    best_t = t_bar
    best = cost(t_bar)
    if w_time > 0:
        n = len(dp)
        comp = np.zeros((n, 4, 4))
        comp[:, 1:, :3] = np.eye(3)
        comp[:, :, 3] = -np.stack([c1, c2, c3, np.zeros(n)], axis=1) / w_time
        roots = np.linalg.eigvals(comp)                      # (N, 4)
        real = np.where(np.abs(roots.imag) < 1e-8, roots.real, -1.0)
        for k in range(4):
            t = real[:, k]
            ok = t >= t_bar
            c = np.where(ok, cost(np.where(ok, t, 1.0)), np.inf)
            better = c < best
            best = np.where(better, c, best)
            best_t = np.where(better, t, best_t)
    return TIE_BREAKER * best, best_t


def segments_clear(vmap: VoxelMap, p: np.ndarray, v: np.ndarray, a: np.ndarray, tau,
                   clearance_m: float, step_m: float) -> np.ndarray:
    """Whether each constant-acceleration edge keeps clearance_m everywhere, shape (N,).

    Samples every edge so consecutive samples are at most step_m apart (dense, not the
    five checks of Fast-Planner): p, v broadcast against a (N, 3).
    """
    a = np.atleast_2d(a)
    n = len(a)
    p = np.broadcast_to(p, (n, 3))
    v = np.broadcast_to(v, (n, 3))
    tau = np.broadcast_to(np.asarray(tau, float), (n,))
    speed = np.linalg.norm(v, axis=1) + np.linalg.norm(a, axis=1) * tau
    k = int(np.ceil(max(float(np.max(speed * tau)), 1e-9) / step_m)) + 1
    s = np.linspace(0.0, 1.0, k + 1)[1:]                      # (k,) fractions of tau
    t = tau[:, None] * s[None, :]                             # (N, k)
    pts = p[:, None, :] + v[:, None, :] * t[..., None] + 0.5 * a[:, None, :] * t[..., None] ** 2
    return np.all(vmap.clearance(pts) >= clearance_m, axis=1)


def shot_coef(p0: np.ndarray, v0: np.ndarray, p1: np.ndarray, v1: np.ndarray,
              T: float) -> np.ndarray:
    """Cubic (4, 3) from (p0, v0) to (p1, v1) in T (Fast-Planner computeShotTraj)."""
    dp = p1 - p0 - v0 * T
    dv = v1 - v0
    a3 = (-12.0 / T ** 3 * dp + 6.0 / T ** 2 * dv) / 6.0
    b2 = 0.5 * (6.0 / T ** 2 * dp - 2.0 / T * dv)
    return np.stack([p0, v0, b2, a3])


def shot_feasible(vmap: VoxelMap, coef: np.ndarray, T: float, s: SearchSettings,
                  clearance_m: float, e_f: np.ndarray) -> bool:
    """The one-shot keeps clearance, |v| <= max_vel and |a - e_f| <= max_acc (per axis)."""
    speed = np.abs(coef[1]).max() + 2 * np.abs(coef[2]).max() * T + 3 * np.abs(coef[3]).max() \
        * T * T
    k = int(np.ceil(max(speed * T, 1e-9) / s.check_step_m)) + 2
    t = np.linspace(0.0, T, k)[:, None]
    v = coef[1] + 2 * coef[2] * t + 3 * coef[3] * t ** 2
    a = 2 * coef[2] + 6 * coef[3] * t
    if np.abs(v).max() > s.max_vel_mps + 1e-9 or np.abs(a - e_f).max() > s.max_acc_mps2 + 1e-9:
        return False
    p = coef[0] + coef[1] * t + coef[2] * t ** 2 + coef[3] * t ** 3
    return bool(np.all(vmap.clearance(p) >= clearance_m))


SHOT_STRETCH = (1.0, 1.25, 1.6, 2.0, 2.6)


def try_shot(vmap: VoxelMap, p0: np.ndarray, v0: np.ndarray, goal: np.ndarray,
             t_star: float, s: SearchSettings, clearance_m: float,
             e_f: np.ndarray) -> tuple[np.ndarray, float] | None:
    """The first feasible one-shot to (goal, v = 0) among durations t_star * SHOT_STRETCH."""
    zero = np.zeros(3)
    for stretch in SHOT_STRETCH:
        T = max(t_star * stretch, 1e-2)
        coef = shot_coef(p0, v0, goal, zero, T)
        if shot_feasible(vmap, coef, T, s, clearance_m, e_f):
            return coef, T
    return None
