"""The route search shared by Kino-RS and Kino-JSS (Algorithm 1), Python side.

Both planners pop the open set, stop with a one-shot to the goal, close the node's
voxel, and push successors with f = g + lambda_heu * h; they differ only in how they
expand a node. The loop runs compiled (search_kernel.py); this module checks the input,
owns the node store (grown on demand), draws the noise from the planner's Generator,
enforces the wall-clock budget between kernel calls (the clock is passed in: the core
never reads one) and turns the node chain into a KinoRoute.
"""

from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass, field
from typing import Callable, Optional, Protocol

import numpy as np
import numba
from numba import types
from numba.typed import Dict

from kinojgm_onboard.config import SearchSettings
from kinojgm_onboard.mapping.voxel_map import VoxelMap
from kinojgm_onboard.planning import guide
from kinojgm_onboard.planning import search_kernel as K
from kinojgm_onboard.planning.route import KinoRoute, constant_acc_coef

CHUNK = 64            # expansions per kernel call between clock checks
INITIAL_NODES = 4096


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

    def after(self, earlier: "SearchResult") -> "SearchResult":
        """This result with an earlier search's counts added (a plan of two searches)."""
        return dataclasses.replace(self, expansions=earlier.expansions + self.expansions,
                                   insertions=earlier.insertions + self.insertions,
                                   jump_steps=earlier.jump_steps + self.jump_steps)


@dataclass
class SearchProblem:
    """Start state, goal and the disturbance estimate E_f (ENU)."""

    start_p: np.ndarray
    start_v: np.ndarray
    goal_p: np.ndarray
    e_f: np.ndarray = field(default_factory=lambda: np.zeros(3))
    start_a: np.ndarray = field(default_factory=lambda: np.zeros(3))
    t0_s: float = 0.0


class RoutePlanner(Protocol):
    """What the local planner and the benchmarks need from a global planner."""

    name: str

    def plan(self, vmap: VoxelMap, problem: SearchProblem, clock: Callable[[], float],
             clearance_m: Optional[float] = None, budget_scale: float = 1.0) -> SearchResult:
        """A route for the problem; clearance_m overrides the planner's own clearance,
        budget_scale multiplies its time and expansion bounds."""


@dataclass
class Expansion:
    """How a planner expands nodes: which kernel, its inputs and its parameters."""

    kind: int                       # search_kernel.KIND_RS or KIND_JSS
    inputs: np.ndarray              # Kino-RS input grid (n, 3)
    tilts: np.ndarray               # Kino-JSS pyramid tilts (9, 2)
    cuboid: np.ndarray              # Kino-JSS forced-neighbour cuboid (26, 3)
    jss_amax: float = 0.0           # Kino-JSS pyramid magnitude
    fea_amax: float = 0.0           # checkFea limit on |a - E_f|
    around_m: float = 0.0
    around_lookahead: float = 1.0   # checkOccupiedAround looks this many steps ahead
    lambda_heu: Optional[float] = None   # the heuristic's weight (None: the search's)
    thrust_cost: bool = True        # Kino-JSS edge cost: thrust energy (False: |a|^2)
    jump_steps: int = 1
    inner_jump_steps: int = 1       # the inner pyramid layers' jumps, at most
    pyramid_layers: int = 1
    axis_to_goal: bool = False
    cuboid_in_heading: bool = False   # the cuboid in the node's heading frame (else world)
    level: bool = False             # a level pyramid gliding to the goal's height (flat)
    noise_sigma: float = 0.0
    rng: Optional[np.random.Generator] = None
    use_force: bool = True          # Kino-RS plans as if E_f were zero
    force_in_motions: bool = False  # Kino-JSS, disturbance: paper (Alg. 3 line 3, a = u + E)
    thrust_amax: float = np.inf     # disturbance: paper: the bound on u = a - E, per axis
    fast_planner_heuristic: bool = False   # Kino-RS: Fast-Planner's heuristic (kino_rs.py)


def validate(vmap: VoxelMap, problem: SearchProblem, clearance_m: float) -> str:
    """Why a problem cannot be searched ('' when it can)."""
    for name in ("start_p", "start_v", "goal_p", "e_f", "start_a"):
        value = np.asarray(getattr(problem, name), float)
        if value.shape != (3,) or not np.all(np.isfinite(value)):
            return f"{name} must be a finite 3-vector, got {getattr(problem, name)!r}"
    if not vmap.inside(problem.start_p):
        return "start is outside the map"
    if not vmap.inside(problem.goal_p):
        return "goal is outside the map"
    if vmap.clearance(problem.start_p) < clearance_m:
        return "start is in collision (closer to an obstacle than the clearance)"
    if vmap.clearance(problem.goal_p) < clearance_m:
        return "goal is inside an obstacle (closer than the clearance)"
    return ""


def _store(n: int, n_acc: int, n_nb: int):
    return [np.empty((n, 3)), np.empty((n, 3)), np.empty(n), np.empty(n, np.int64),
            np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n, np.int64),
            np.empty(n, np.int64), np.empty((n_acc, 3)), np.empty((n_nb, 3)), np.empty(n),
            np.empty(n, np.int64), np.empty(n, np.int64)]


def _grow(st: list, factor: int = 2) -> list:
    out = []
    for a in st:
        b = np.empty((a.shape[0] * factor,) + a.shape[1:], a.dtype)
        b[:a.shape[0]] = a
        out.append(b)
    return out


GuideFields = dict     # (goal, stride, body_m) -> the guide's state (guide.py), one plan's


def run_search(vmap: VoxelMap, problem: SearchProblem, s: SearchSettings, clearance_m: float,
               exp: Expansion, clock: Callable[[], float],
               budget_scale: float = 1.0,
               guides: Optional[GuideFields] = None) -> SearchResult:
    """Algorithm 1 with the given expansion, bounded by s.max_expansions and s.max_time_s
    (both times budget_scale).

    With s.guide_cell_m the heuristic takes the guide (planning/guide.py), its weight
    scaled by s.guided_lambda_scale; with s.guide_after_expansions too, only once the
    search has expanded that many nodes (times budget_scale) without a route: every open
    node's f is keyed again with the guide then, and the search goes on in the rest of
    its cap. The field is settled only where the search asks (guide.py). ``guides``
    keeps the fields a plan made, so its later searches on the same map (Kino-JSS's full
    search after its flat one, the coarse retry) are guided from the start and reuse
    what is settled."""
    error = validate(vmap, problem, clearance_m)
    if error:
        return SearchResult(SearchStatus.INVALID, message=error)
    deadline = clock() + s.max_time_s * budget_scale
    e_f = np.asarray(problem.e_f, float) if exp.use_force else np.zeros(3)
    goal = np.asarray(problem.goal_p, float)
    esdf = vmap.esdf()
    mp = np.array([*vmap.origin_m, vmap.resolution_m, vmap.error_m])
    dims = np.maximum(1, np.ceil(vmap.size_m / s.resolution_m)).astype(np.int64)
    prm = np.zeros(K.N_PRM)
    prm[K.P_VMAX], prm[K.P_AMAX], prm[K.P_TAU] = s.max_vel_mps, s.max_acc_mps2, s.max_tau_s
    prm[K.P_SPEED] = np.inf if s.max_speed_mps is None else s.max_speed_mps
    prm[K.P_INIT_TAU], prm[K.P_WTIME], prm[K.P_LAMBDA] = s.init_max_tau_s, s.w_time, s.lambda_heu
    prm[K.P_KEYRES], prm[K.P_STEP], prm[K.P_SHOT_R] = s.resolution_m, s.check_step_m, \
        s.shot_radius_m
    prm[K.P_GOAL_TOL], prm[K.P_CLEAR], prm[K.P_AROUND] = s.goal_tolerance_m, clearance_m, \
        exp.around_m
    prm[K.P_JSS_AMAX], prm[K.P_JUMP_STEPS] = exp.jss_amax, exp.jump_steps
    prm[K.P_INNER_STEPS] = exp.inner_jump_steps
    prm[K.P_LOOKAHEAD] = exp.around_lookahead
    if exp.lambda_heu is not None:
        prm[K.P_LAMBDA] = exp.lambda_heu
    prm[K.P_HEU_VMAX] = s.max_vel_mps
    if exp.fast_planner_heuristic:
        # kinodynamic_astar.cpp's estimateHeuristic: its time bound at half the velocity
        # limit, and (1 + tie_breaker) = 2.0001 times the OBVP cost where ours is 1.0001
        prm[K.P_HEU_VMAX] = 0.5 * s.max_vel_mps
        prm[K.P_LAMBDA] *= (1.0 + K.TIE_BREAKER) / K.TIE_BREAKER
    prm[K.P_LAYERS] = exp.pyramid_layers
    prm[K.P_AXIS_GOAL] = 1.0 if exp.axis_to_goal else 0.0
    prm[K.P_CUBOID_HEADING] = 1.0 if exp.cuboid_in_heading else 0.0
    prm[K.P_LEVEL] = 1.0 if exp.level else 0.0
    prm[K.P_MAX_EXP] = int(s.max_expansions * budget_scale)
    prm[K.P_FEA_AMAX] = exp.fea_amax or s.max_acc_mps2
    # the time weight the heuristic sees: holding against E_f costs |E_f|^2 every second
    # of a Kino-JSS edge priced at the thrust's energy (kino_jss.py), so time costs more
    thrust_cost = exp.use_force and exp.thrust_cost
    prm[K.P_COST_EF] = 1.0 if thrust_cost else 0.0
    if exp.use_force and exp.force_in_motions:   # disturbance: paper (Alg. 3 line 3)
        prm[K.P_EF_IN_MOTIONS] = 1.0
    prm[K.P_THRUST_AMAX] = exp.thrust_amax if exp.force_in_motions else np.inf
    prm[K.P_WHEU] = s.w_time + (float(e_f @ e_f) if thrust_cost else 0.0)
    full_cap = prm[K.P_MAX_EXP]
    guides = {} if guides is None else guides
    guide_key = None
    if s.guide_cell_m is not None:       # Hybrid A*'s second heuristic (planning/guide.py)
        stride = max(1, int(round(s.guide_cell_m / vmap.resolution_m)))
        body_m = max(clearance_m - s.margin_m, 0.0)       # the cells' centres clear the body
        guide_key = (tuple(goal), stride, body_m)
    after = s.guide_after_expansions
    stalled_at = int(after * budget_scale) if after is not None else 0
    waiting = guide_key is not None and guide_key not in guides and 0 < stalled_at < full_cap
    if waiting:
        prm[K.P_MAX_EXP] = stalled_at            # without the guide until then
    guide_state = NO_GUIDE
    if guide_key is not None and not waiting:
        guide_state = _guide_on(prm, s, guides, guide_key, esdf, mp, goal, problem.start_p)

    arrays = _store(INITIAL_NODES, INITIAL_NODES * max(2, exp.jump_steps),
                    INITIAL_NODES * 8)
    closed = Dict.empty(key_type=types.int64, value_type=types.int64)
    open_index = Dict.empty(key_type=types.int64, value_type=types.int64)
    cnt = np.zeros(12, np.int64)
    cnt[K.C_BEST] = -1
    cnt[K.C_GOALNODE] = -1
    P, V, G, PAR, A0, AN, B0, BN, ACC, NBP, HF, HN, HS = arrays
    P[0], V[0], G[0], PAR[0], A0[0], AN[0] = problem.start_p, problem.start_v, 0.0, -1, 0, 0
    B0[0], BN[0] = 0, 0
    taus = np.empty(ACC.shape[0])
    if exp.kind == K.KIND_JSS and K.occupied_around(esdf, mp, prm, P[0], V[0]):
        BN[0] = K.jss_neighbor(esdf, mp, prm, exp.cuboid, P[0], V[0], goal, NBP)
        cnt[K.C_NB] = BN[0]
    cnt[K.C_NODES] = 1
    key0 = K.key_of(mp, dims, s.resolution_m, *P[0])
    open_index[key0] = 0
    K.heap_push(HF, HN, HS, cnt, 0.0, 0)
    cnt[K.C_INS] = 1
    moving = bool(np.linalg.norm(problem.start_v) > 0.1 or np.linalg.norm(problem.start_a) > 0.1)
    coef = np.zeros((4, 3))
    tshot = np.zeros(1)
    init_acc = np.asarray(problem.start_a, float)
    while True:
        noise = (exp.rng.normal(0.0, exp.noise_sigma, (CHUNK, 3))
                 if exp.noise_sigma > 0 and exp.rng is not None else np.zeros((CHUNK, 3)))
        st = (*arrays, cnt, closed, open_index, taus)
        status = _run(st, esdf, mp, dims, prm, exp.kind, goal, e_f, exp.inputs, init_acc,
                       moving, exp.tilts, exp.cuboid, noise, guide_state, CHUNK, coef, tshot)
        if status == K.MEMORY:
            arrays = _grow(arrays)
            taus = np.concatenate([taus, np.empty(len(taus))])
            continue
        if status == K.BUDGET and waiting and clock() <= deadline:
            waiting = False                      # stalled: on with the guide
            guide_state = _guide_on(prm, s, guides, guide_key, esdf, mp, goal,
                                    problem.start_p)
            prm[K.P_MAX_EXP] = full_cap
            _rekey(st, prm, goal, guide_state)
            continue
        if status == K.RUNNING:
            if clock() > deadline:
                status = K.BUDGET
            else:
                continue
        break
    P, V, PAR, A0, AN = arrays[0], arrays[1], arrays[3], arrays[4], arrays[5]
    ACC = arrays[8]
    counts = dict(expansions=int(cnt[K.C_EXP]), insertions=int(cnt[K.C_INS]),
                  jump_steps=int(cnt[K.C_JUMP]))
    if status == K.REACHED:
        route = _route(problem, e_f, int(cnt[K.C_GOALNODE]), P, V, PAR, A0, AN, ACC, taus,
                       (coef.copy(), float(tshot[0])))
        return SearchResult(SearchStatus.REACHED, route, **counts)
    best = int(cnt[K.C_BEST])
    if best >= 0:
        route = _route(problem, e_f, best, P, V, PAR, A0, AN, ACC, taus, None)
        return SearchResult(SearchStatus.NEAR_GOAL, route, **counts)
    return SearchResult(SearchStatus.BUDGET if status == K.BUDGET else SearchStatus.NO_PATH,
                        None, **counts)


def retry_coarser(s: SearchSettings, clock: Callable[[], float], budget_scale: float,
                  search: Callable[[SearchSettings, float], SearchResult]) -> SearchResult:
    """A plan: ``search(s, scale)``, and where that ran out of expansions (not of time),
    search.retry_resolution_m: ``search(coarser settings, scale)`` with the coarser closed
    set in what is left of the time budget (and that share of the expansion cap, so the
    second pass expands no more than the first may); its route if it finds one, else the
    first's, with both passes' counts."""
    started_s = clock()
    first = search(s, budget_scale)
    ran_out = first.status is SearchStatus.BUDGET and \
        first.expansions >= int(s.max_expansions * budget_scale)
    if s.retry_resolution_m is None or not ran_out:
        return first
    left = 1.0 - (clock() - started_s) / (s.max_time_s * budget_scale)
    if left <= 0.0:
        return first
    coarse = dataclasses.replace(s, resolution_m=s.retry_resolution_m, retry_resolution_m=None)
    second = search(coarse, budget_scale * left)
    found = second.status in (SearchStatus.REACHED, SearchStatus.NEAR_GOAL)
    return second.after(first) if found else first.after(second)


def _guide_on(prm: np.ndarray, s: SearchSettings, guides: GuideFields, key: tuple,
              esdf: np.ndarray, mp: np.ndarray, goal: np.ndarray,
              start: np.ndarray) -> tuple:
    """The guide turned on in prm (its weight scaled by s.guided_lambda_scale), and its
    state for key = (goal, stride, body_m): made once a plan and settled on demand by its
    searches (its A* aims at the plan's start)."""
    prm[K.P_GUIDE] = 1.0
    prm[K.P_LAMBDA] *= s.guided_lambda_scale
    if key not in guides:
        guides[key] = _guide_state(esdf, mp, key[1], key[2], goal,
                                   np.asarray(start, float))
    return guides[key]


def _route(problem, e_f, node, P, V, PAR, A0, AN, ACC, taus, shot) -> KinoRoute:
    size = 64
    while True:
        coefs, durations = np.empty((size + 1, 4, 3)), np.empty(size + 1)
        # the jump steps into the first ``size`` rows; the last is the one-shot's
        n = _route_pieces(node, P, V, PAR, A0, AN, ACC, taus, coefs[:size], durations[:size])
        if n >= 0:
            break
        size *= 4
    if shot is not None:
        coefs[n], durations[n] = shot
        n += 1
    if n == 0:
        coefs[0] = constant_acc_coef(P[0], V[0], np.zeros(3))
        durations[0], n = 1e-3, 1
    return KinoRoute(problem.t0_s, coefs[:n].copy(), durations[:n].copy(), e_f.copy())


class _EntryPoint:
    """A numba function called straight through its compiled entry point.

    numba's dispatcher types every argument on every call, which for run()'s 17 is as long
    as a small search's kernel (docs/benchmarks/routes.md, for the effect). The first call goes
    through the dispatcher (which compiles or loads the cache); later calls whose
    argument types match it (Python types, array dtypes, dimensions and contiguity) skip
    the typing. A memo only: the results are the dispatcher's.
    """

    def __init__(self, dispatcher) -> None:
        self.dispatcher = dispatcher
        self._key: Optional[tuple] = None
        self._entry = None

    def __call__(self, *args):
        key = _type_key(args)
        if key == self._key:
            return self._entry(*args)
        out = self.dispatcher(*args)
        sig = tuple(numba.typeof(a) for a in args)
        if sig in self.dispatcher.overloads:
            self._key, self._entry = key, self.dispatcher.overloads[sig].entry_point
        return out


def _type_key(a):
    if isinstance(a, np.ndarray):
        return (a.dtype.num, a.ndim, a.flags.c_contiguous)
    if isinstance(a, tuple):
        return tuple(_type_key(x) for x in a)
    return type(a)


_run = _EntryPoint(K.run)
_route_pieces = _EntryPoint(K.route_pieces)
_guide_state = _EntryPoint(guide.guide_state)
_rekey = _EntryPoint(K.rekey)
NO_GUIDE = guide.unread_state()                  # P_GUIDE 0: never read, but typed as a guide


def warm_up_guide() -> None:
    """Load (or compile) the guide and the heap's re-keying, as a planner's warm-up search
    loads the kernel: with search.guide_after_expansions only a stalled search uses them,
    and the first would pay for it."""
    state = _guide_state(np.ones((2, 2, 2), np.float32),       # typed as VoxelMap.esdf()
                         np.array([0.0, 0.0, 0.0, 0.1, 0.0]), 1, 0.2, np.zeros(3), np.zeros(3))
    st = (*_store(4, 4, 4), np.zeros(12, np.int64),
          Dict.empty(key_type=types.int64, value_type=types.int64),
          Dict.empty(key_type=types.int64, value_type=types.int64), np.empty(4))
    _rekey(st, np.zeros(K.N_PRM), np.zeros(3), state)
