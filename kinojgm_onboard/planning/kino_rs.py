"""Kino-RS: Fast-Planner's kinodynamic A* (Zhou et al. 2019), the paper's baseline.

Faithful to kinodynamic_astar.cpp: 6-D state (p, v); per-axis acceleration inputs on a
grid of max_acc * acc_resolution (5 x 5 x 5 = 125 by default) held for max_tau; from a
moving start, the first expansion holds the start acceleration for 20 durations up to
init_max_tau; edge cost (|u|^2 + w_time) tau; the closed-form OBVP heuristic weighted by
lambda_heu; per-axis velocity limits; successors in the parent's voxel dropped; the
closed set hashed by voxel; the search ends with a one-shot cubic to the goal.

The expansion is search_kernel.expand_rs. Where we differ, on purpose and for both
planners alike (search.py, search_kernel.py):
every edge is collision-checked along its whole length (sphere tracing on the ESDF,
samples at most check_step_m apart) rather than at five points; the
one-shot must respect the velocity and acceleration limits (Fast-Planner does not check
them) and is tried from every node within shot_radius_m rather than only within a 1 m
cube; the heuristic's time bound is |dp|_inf / v_max and its cost the OBVP's, where
Fast-Planner takes |dp|_inf / (0.5 v_max) and twice the cost (its ``(1 + tie_breaker_)``
factor, tie_breaker_ being 1.0001), so its lambda_heu 5 weighs the heuristic about 10:
``search.kino_rs_heuristic: fast_planner`` does as it does; stale open-set
entries (a voxel re-opened at a lower cost) are skipped when popped. The baseline does not
use the disturbance estimate: it plans as if E_f were zero.
"""

from __future__ import annotations

from typing import Callable, Optional

import numpy as np

from kinojgm_onboard.config import SearchSettings
from kinojgm_onboard.mapping.voxel_map import VoxelMap
from kinojgm_onboard.planning import search_kernel as K
from kinojgm_onboard.planning.search import (Expansion, GuideFields, SearchProblem,
                                             SearchResult, retry_coarser, run_search)


def input_grid(max_acc: float, resolution: float) -> np.ndarray:
    """Per-axis acceleration grid, shape (n^3, 3) (Fast-Planner: -max..max step max*res)."""
    levels = np.arange(-max_acc, max_acc + 1e-6, max_acc * resolution)
    return np.array(np.meshgrid(levels, levels, levels, indexing="ij")).reshape(3, -1).T.copy()


class KinoRS:
    """The baseline route planner."""

    name = "kino_rs"

    def __init__(self, settings: SearchSettings, clearance_m: float) -> None:
        self.s = settings
        self.clearance_m = clearance_m
        self.expansion = Expansion(kind=K.KIND_RS,
                                   inputs=input_grid(settings.max_acc_mps2,
                                                     settings.acc_resolution),
                                   tilts=np.zeros((0, 2)), cuboid=np.zeros((0, 3)),
                                   use_force=False,
                                   fast_planner_heuristic=settings.kino_rs_heuristic ==
                                   "fast_planner")

    def plan(self, vmap: VoxelMap, problem: SearchProblem, clock: Callable[[], float],
             clearance_m: Optional[float] = None, budget_scale: float = 1.0) -> SearchResult:
        guides: GuideFields = {}

        def search(s: SearchSettings, scale: float) -> SearchResult:
            return run_search(vmap, problem, s, clearance_m or self.clearance_m,
                              self.expansion, clock, scale, guides)

        return retry_coarser(self.s, clock, budget_scale, search)
