"""Kino-RS: Fast-Planner's kinodynamic A* (Zhou et al. 2019), the paper's baseline.

Faithful to kinodynamic_astar.cpp: 6-D state (p, v); per-axis acceleration inputs on a
grid of max_acc * acc_resolution (5 x 5 x 5 = 125 by default) held for max_tau; from a
moving start, the first expansion holds the start acceleration for 20 durations up to
init_max_tau; edge cost (|u|^2 + w_time) tau; the closed-form OBVP heuristic weighted by
lambda_heu; per-axis velocity limits; successors in the parent's voxel dropped; the
closed set hashed by voxel; the search ends with a one-shot cubic to the goal.

Where we differ, on purpose and for both planners alike (search.py, kinodynamic.py):
every edge is collision-checked densely (check_step_m) rather than at five points; the
one-shot must respect the velocity and acceleration limits (Fast-Planner does not check
them) and is tried from every node within shot_radius_m rather than only within a 1 m
cube; the heuristic's time bound is |dp|_inf / v_max (admissible). The baseline does not
use the disturbance estimate: it plans as if E_f were zero.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from kinojgm_onboard.config import SearchSettings
from kinojgm_onboard.mapping.voxel_map import VoxelMap
from kinojgm_onboard.planning.kinodynamic import propagate, segments_clear
from kinojgm_onboard.planning.search import (BestFirstSearch, SearchProblem, SearchResult,
                                             Successors)

INIT_DURATIONS = 20  # Fast-Planner time_res_init = 1/20


def input_grid(max_acc: float, resolution: float) -> np.ndarray:
    """Per-axis acceleration grid, shape (n^3, 3) (Fast-Planner: -max..max step max*res)."""
    levels = np.arange(-max_acc, max_acc + 1e-6, max_acc * resolution)
    return np.array(np.meshgrid(levels, levels, levels, indexing="ij")).reshape(3, -1).T


class KinoRS:
    """The baseline route planner."""

    name = "kino_rs"

    def __init__(self, settings: SearchSettings, clearance_m: float) -> None:
        self.s = settings
        self.clearance_m = clearance_m
        self.inputs = input_grid(settings.max_acc_mps2, settings.acc_resolution)

    def plan(self, vmap: VoxelMap, problem: SearchProblem,
             clock: Callable[[], float]) -> SearchResult:
        search = BestFirstSearch(vmap, problem, self.s, self.clearance_m, np.zeros(3))
        moving = (np.linalg.norm(problem.start_v) > 0.1 or np.linalg.norm(problem.start_a) > 0.1)
        first = [moving]

        def expand(srch: BestFirstSearch, node: int) -> Successors:
            if first[0] and node == 0:
                first[0] = False
                taus = self.s.init_max_tau_s * np.arange(1, INIT_DURATIONS + 1) / INIT_DURATIONS
                acc = np.repeat(np.asarray(problem.start_a, float)[None], len(taus), axis=0)
            else:
                acc = self.inputs
                taus = np.full(len(acc), self.s.max_tau_s)
            return self._successors(srch, node, acc, taus)

        return search.run(expand, clock)

    def _successors(self, srch: BestFirstSearch, node: int, acc: np.ndarray,
                    taus: np.ndarray) -> Successors:
        s = self.s
        p0, v0 = srch.p[node], srch.v[node]
        p1, v1 = propagate(p0, v0, acc, taus)
        ok = srch.vmap.inside(p1) & (np.abs(v1).max(axis=1) <= s.max_vel_mps + 1e-9)
        ok &= srch.keys(p1) != srch.keys(p0)[0]           # not in the parent's voxel
        idx = np.flatnonzero(ok)
        if len(idx):
            keys = srch.keys(p1[idx])
            idx = idx[[int(k) not in srch.closed for k in keys]]
        if len(idx):
            idx = idx[segments_clear(srch.vmap, p0, v0, acc[idx], taus[idx], self.clearance_m,
                                     s.check_step_m)]
        u2 = np.einsum("ij,ij->i", acc[idx], acc[idx])
        return Successors(p1[idx], v1[idx], (u2 + s.w_time) * taus[idx],
                          [(acc[i:i + 1], taus[i:i + 1]) for i in idx], [None] * len(idx))
