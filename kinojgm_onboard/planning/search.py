"""The best-first search loop shared by Kino-RS and Kino-JSS (Algorithm 1).

Both planners pop the open set, stop with a one-shot to the goal, close the node's
voxel, and push successors with f = g + lambda_heu * h; they differ only in how they
generate successors (``Expander``). Every search is bounded in expansions and in time:
the clock is passed in, so the numerical core never reads one itself.
"""

from __future__ import annotations

import enum
import heapq
from dataclasses import dataclass, field
from typing import Any, Callable, Optional, Protocol

import numpy as np

from kinojgm_onboard.config import SearchSettings
from kinojgm_onboard.mapping.voxel_map import VoxelMap
from kinojgm_onboard.planning.kinodynamic import obvp_heuristic, try_shot
from kinojgm_onboard.planning.route import KinoRoute, constant_acc_coef


class SearchStatus(enum.Enum):
    REACHED = "reached"          # a route to the goal, ending with a feasible one-shot
    NEAR_GOAL = "near_goal"      # a route ending within goal_tolerance_m, no feasible shot
    NO_PATH = "no_path"          # the open set ran empty
    BUDGET = "budget"            # max_expansions or max_time_s ran out
    INVALID = "invalid"          # bad input: see message


@dataclass
class SearchResult:
    status: SearchStatus
    route: Optional[KinoRoute] = None
    expansions: int = 0
    insertions: int = 0           # nodes pushed into the open set
    jump_steps: int = 0           # Kino-JSS: propagations made inside jumps
    message: str = ""

    @property
    def ok(self) -> bool:
        return self.status is SearchStatus.REACHED


@dataclass
class SearchProblem:
    """Start state, goal and the disturbance estimate E_f (ENU)."""

    start_p: np.ndarray
    start_v: np.ndarray
    goal_p: np.ndarray
    e_f: np.ndarray = field(default_factory=lambda: np.zeros(3))
    start_a: np.ndarray = field(default_factory=lambda: np.zeros(3))
    t0_s: float = 0.0


@dataclass
class Successors:
    """A batch of successor states and the pieces that reach each one from the parent."""

    p: np.ndarray                       # (M, 3)
    v: np.ndarray                       # (M, 3)
    g_inc: np.ndarray                   # (M,) edge cost
    pieces: list[tuple[np.ndarray, np.ndarray]]   # per successor: accelerations (k, 3), taus (k,)
    extra: list[Any]                    # per successor: planner data kept on the node


class Expander(Protocol):
    def __call__(self, search: "BestFirstSearch", node: int) -> Successors: ...


class RoutePlanner(Protocol):
    """What the local planner and the benchmarks need from a global planner."""

    name: str

    def plan(self, vmap: VoxelMap, problem: SearchProblem,
             clock: Callable[[], float]) -> SearchResult: ...


class BestFirstSearch:
    """Node store, open set (a binary heap) and closed set hashed by voxel."""

    def __init__(self, vmap: VoxelMap, problem: SearchProblem, settings: SearchSettings,
                 clearance_m: float, e_f: np.ndarray) -> None:
        self.vmap, self.problem, self.s = vmap, problem, settings
        self.clearance_m = clearance_m
        self.e_f = np.asarray(e_f, float)
        self.goal = np.asarray(problem.goal_p, float)
        self.p: list[np.ndarray] = []
        self.v: list[np.ndarray] = []
        self.g: list[float] = []
        self.parent: list[int] = []
        self.pieces: list[tuple[np.ndarray, np.ndarray]] = []
        self.extra: list[Any] = []
        self.open: list[tuple[float, int, int]] = []
        self.open_index: dict[int, int] = {}
        self.closed: set[int] = set()
        self.expansions = self.insertions = self.jump_steps = 0
        self._seq = 0
        dims = np.maximum(1, np.ceil(vmap.size_m / settings.resolution_m)).astype(np.int64)
        self._dims = dims

    # ------------------------------------------------------------- hashing
    def keys(self, p: np.ndarray) -> np.ndarray:
        """Closed-set keys of positions (M, 3), one per resolution_m voxel."""
        idx = np.floor((np.atleast_2d(p) - self.vmap.origin_m) / self.s.resolution_m).astype(
            np.int64)
        idx = np.clip(idx, 0, self._dims - 1)
        return idx[:, 0] + self._dims[0] * (idx[:, 1] + self._dims[1] * idx[:, 2])

    def heuristic(self, p: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return obvp_heuristic(self.goal - np.atleast_2d(p), np.atleast_2d(v), np.zeros(3),
                              self.s.w_time, self.s.max_vel_mps)

    # ------------------------------------------------------------- open set
    def _add(self, p, v, g, parent, pieces, extra) -> int:
        self.p.append(p)
        self.v.append(v)
        self.g.append(g)
        self.parent.append(parent)
        self.pieces.append(pieces)
        self.extra.append(extra)
        return len(self.p) - 1

    def _push(self, node: int, f: float) -> None:
        self._seq += 1
        heapq.heappush(self.open, (f, self._seq, node))
        self.insertions += 1

    def push_successors(self, parent: int, succ: Successors) -> None:
        if len(succ.p) == 0:
            return
        keys = self.keys(succ.p)
        g = self.g[parent] + succ.g_inc
        h, _ = self.heuristic(succ.p, succ.v)
        f = g + self.s.lambda_heu * h
        for i in np.argsort(f):
            key = int(keys[i])
            if key in self.closed:
                continue
            known = self.open_index.get(key)
            if known is not None and self.g[known] <= g[i]:
                continue   # Alg. 2 lines 12-13: the open node is already as cheap
            node = self._add(succ.p[i], succ.v[i], float(g[i]), parent, succ.pieces[i],
                             succ.extra[i])
            self.open_index[key] = node
            self._push(node, float(f[i]))

    # ------------------------------------------------------------- the loop
    def run(self, expand: Expander, clock: Callable[[], float],
            start_extra: Any = None) -> SearchResult:
        """Algorithm 1: pop, stop on a feasible shot, close, expand; bounded."""
        s, prob = self.s, self.problem
        error = self._validate()
        if error:
            return SearchResult(SearchStatus.INVALID, message=error)
        deadline = clock() + s.max_time_s
        start = self._add(np.asarray(prob.start_p, float), np.asarray(prob.start_v, float), 0.0,
                          -1, (np.zeros((0, 3)), np.zeros(0)), start_extra)
        self._push(start, 0.0)
        near_goal: Optional[int] = None
        while self.open:
            f, _, node = heapq.heappop(self.open)
            key = int(self.keys(self.p[node])[0])
            if key in self.closed:
                continue
            dist = float(np.linalg.norm(self.p[node] - self.goal))
            if dist <= s.shot_radius_m:
                _, t_star = self.heuristic(self.p[node], self.v[node])
                shot = try_shot(self.vmap, self.p[node], self.v[node], self.goal,
                                float(t_star[0]), s, self.clearance_m, self.e_f)
                if shot is not None:
                    return self._result(SearchStatus.REACHED, node, shot)
                if dist <= s.goal_tolerance_m and (near_goal is None or
                                                   self.g[node] < self.g[near_goal]):
                    near_goal = node
            self.closed.add(key)
            self.open_index.pop(key, None)
            self.expansions += 1
            if self.expansions > s.max_expansions or clock() > deadline:
                return self._result(SearchStatus.NEAR_GOAL if near_goal is not None
                                    else SearchStatus.BUDGET, near_goal, None)
            self.push_successors(node, expand(self, node))
        return self._result(SearchStatus.NEAR_GOAL if near_goal is not None
                            else SearchStatus.NO_PATH, near_goal, None)

    def _validate(self) -> str:
        prob = self.problem
        for name in ("start_p", "start_v", "goal_p", "e_f", "start_a"):
            value = np.asarray(getattr(prob, name), float)
            if value.shape != (3,) or not np.all(np.isfinite(value)):
                return f"{name} must be a finite 3-vector, got {getattr(prob, name)!r}"
        if not self.vmap.inside(prob.start_p):
            return "start is outside the map"
        if not self.vmap.inside(prob.goal_p):
            return "goal is outside the map"
        if self.vmap.clearance(prob.start_p) < self.clearance_m:
            return "start is in collision (closer to an obstacle than the clearance)"
        if self.vmap.clearance(prob.goal_p) < self.clearance_m:
            return "goal is inside an obstacle (closer than the clearance)"
        return ""

    def _result(self, status: SearchStatus, node: Optional[int],
                shot: Optional[tuple[np.ndarray, float]]) -> SearchResult:
        route = None
        if node is not None:
            route = self._route(node, shot)
        return SearchResult(status, route, self.expansions, self.insertions, self.jump_steps)

    def _route(self, node: int, shot) -> KinoRoute:
        chain = []
        while node >= 0:
            chain.append(node)
            node = self.parent[node]
        chain.reverse()
        coefs, taus = [], []
        for n in chain[1:]:
            p, v = self.p[self.parent[n]], self.v[self.parent[n]]
            accs, durations = self.pieces[n]
            for a, tau in zip(accs, durations):
                coefs.append(constant_acc_coef(p, v, a))
                taus.append(tau)
                p, v = p + v * tau + 0.5 * a * tau * tau, v + a * tau
        if shot is not None:
            coefs.append(shot[0])
            taus.append(shot[1])
        if not coefs:  # start == goal region: a zero-length hold
            coefs.append(constant_acc_coef(self.p[chain[0]], self.v[chain[0]], np.zeros(3)))
            taus.append(1e-3)
        return KinoRoute(self.problem.t0_s, np.array(coefs), np.array(taus, float),
                         self.e_f.copy())

