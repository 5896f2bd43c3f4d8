"""The clock-free core of the service: estimate in, attitude/thrust setpoint out.

``Autonomy.step(t_s, estimate, e_f)`` runs the KinoJGM chain of Fig. 1 once per control
tick: it (re)plans the global route with Kino-JSS when there is none or the local planner
asks for one, slices it into whole / safe / committed routes, builds the MPC reference
from the committed route (position, velocity and the attitude that produces the route's
acceleration under e_f), constrains the MPC to the safe corridor around it, and returns
the MPC's setpoint. Without a goal or a route it holds its position. It knows nothing of
sockets or clocks: the service feeds it the wall clock, the benchmarks a simulated one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from kinojgm_onboard.config import G_MPS2, ServiceConfig
from kinojgm_onboard.control.gp import GPResidual
from kinojgm_onboard.control.mpc import GPMPC, Corridor, MPCOutput
from kinojgm_onboard.mapping.voxel_map import VoxelMap
from kinojgm_onboard.model import NX
from kinojgm_onboard.planning.corridor import safe_corridor
from kinojgm_onboard.planning.kino_jss import KinoJSS
from kinojgm_onboard.planning.kino_rs import KinoRS
from kinojgm_onboard.planning.local import LocalPlanner
from kinojgm_onboard.planning.route import KinoRoute
from kinojgm_onboard.planning.search import RoutePlanner, SearchProblem
from kinojgm_onboard.rotation import thrust_to_attitude


@dataclass(frozen=True)
class Setpoint:
    """What goes to the flight controller (ENU/FLU; thrust normalised 0..1)."""

    t_s: float
    q_WB: np.ndarray
    thrust: float
    w_B_radps: np.ndarray
    mpc_status: str


@dataclass
class AutonomyState:
    """What the core reports each tick (telemetry)."""

    route: Optional[KinoRoute] = None
    committed: Optional[np.ndarray] = None        # (n, 3)
    plans: int = 0
    plan_failures: int = 0
    last_plan_status: str = ""
    replan_reason: str = ""
    mpc: Optional[MPCOutput] = None
    events: list = field(default_factory=list)


class Autonomy:
    """Kino-JSS (or Kino-RS) + local planner + corridor + GP-MPC on one map."""

    def __init__(self, config: ServiceConfig, vmap: VoxelMap, gp: Optional[GPResidual],
                 rng: np.random.Generator, planner: str = "kino_jss",
                 clock: Optional[Callable[[], float]] = None) -> None:
        self.cfg = config
        self.vmap = vmap
        s = config.planning.search
        self.clearance_m = config.vehicle.radius_m + s.margin_m
        self.planner: RoutePlanner = (
            KinoJSS(s, config.planning.kino_jss, self.clearance_m, rng) if planner == "kino_jss"
            else KinoRS(s, self.clearance_m))
        self.local = LocalPlanner(self.clearance_m, s.max_acc_mps2,
                                  horizon_s=config.mpc.horizon * config.mpc.dt_s * 2)
        self.mpc = GPMPC(config.vehicle, config.mpc, gp)
        self.goal: Optional[np.ndarray] = None
        self.state = AutonomyState()
        # planning time is bounded by a clock; the core takes it as an argument
        self._clock = clock or (lambda: 0.0)
        self._corridor: Optional[Corridor] = None
        self._corridor_route_t = -1.0
        self._next_plan_s = -np.inf
        self.plan_retry_s = 0.5   # after a failed plan, hold and try again this much later

    def set_goal(self, goal_W_m: np.ndarray) -> None:
        self.goal = np.asarray(goal_W_m, float)
        self.state.route = None

    # ------------------------------------------------------------------ plan
    def _plan(self, t_s: float, x: np.ndarray, e_f: np.ndarray) -> None:
        problem = SearchProblem(x[0:3].copy(), x[3:6].copy(), self.goal, e_f.copy(), t0_s=t_s)
        result = self.planner.plan(self.vmap, problem, self._clock)
        self.state.plans += 1
        self.state.last_plan_status = result.status.value + (f": {result.message}"
                                                              if result.message else "")
        if result.ok:
            self.state.route = result.route
            self._corridor = None
        else:
            self.state.plan_failures += 1
            self.state.events.append((t_s, f"plan failed: {self.state.last_plan_status}"))

    # ------------------------------------------------------------- reference
    def reference(self, t_s: float, x: np.ndarray, e_f: np.ndarray) -> np.ndarray:
        """MPC reference (N + 1, 13) from the route (time-based), or a hold at x."""
        N, dt = self.mpc.N, self.mpc.s.dt_s
        ref = np.zeros((N + 1, NX))
        route = self.state.route
        if route is None:
            ref[:, 0:3] = x[0:3]
            ref[:, 6] = 1.0
            return ref
        t_rel = t_s - route.t0_s + dt * np.arange(N + 1)
        p, v, a = route.state_at(t_rel)
        ref[:, 0:3], ref[:, 3:6] = p, v
        for k in range(N + 1):
            ref[k, 6:10], _ = thrust_to_attitude(a[k] - e_f + [0.0, 0.0, G_MPS2], 0.0)
        return ref

    def _corridor_for(self, route: KinoRoute, t_s: float, ref: np.ndarray) -> Corridor:
        """Polyhedra around the reference polyline, rebuilt every 0.5 s of route time."""
        if self._corridor is None or abs(t_s - self._corridor_route_t) > 0.5:
            pts = ref[::5, 0:3]
            if np.linalg.norm(pts[-1] - ref[-1, 0:3]) > 1e-6:
                pts = np.vstack([pts, ref[-1, 0:3]])
            if len(pts) < 2 or np.linalg.norm(pts[-1] - pts[0]) < 1e-3:
                return Corridor.unconstrained(self.mpc.N + 1, self.mpc.K)
            polys = safe_corridor(self.vmap, pts)
            per_stage = [polys[min(k // 5, len(polys) - 1)] for k in range(self.mpc.N + 1)]
            self._corridor = Corridor.from_polyhedra(
                [p.shrunk(self.cfg.vehicle.radius_m) for p in per_stage], self.mpc.N + 1,
                self.mpc.K)
            self._corridor_route_t = t_s
        return self._corridor

    # ------------------------------------------------------------------ tick
    def step(self, t_s: float, x: np.ndarray, e_f: np.ndarray,
             state_age_s: float = 0.0) -> Setpoint:
        """One control tick: x (13,) the estimate, e_f (3,) the force estimate."""
        x = np.asarray(x, float)
        e_f = np.asarray(e_f, float)
        if self.goal is not None and np.all(np.isfinite(x)):
            if self.state.route is None:
                if t_s >= self._next_plan_s:
                    self._plan(t_s, x, e_f)
                    if self.state.route is None:
                        self._next_plan_s = t_s + self.plan_retry_s
            elif t_s - self.state.route.t0_s < self.state.route.duration_s:
                local = self.local.step(self.state.route, x[0:3], self.vmap)
                self.state.committed = local.committed_route.p_W_m
                if local.replan_reason:
                    self.state.replan_reason = local.replan_reason
                    self._plan(t_s, x, e_f)
        ref = self.reference(t_s, x, e_f)
        corridor = self._corridor_for(self.state.route, t_s, ref) if self.state.route \
            is not None else None
        out = self.mpc.step(x, ref, e_f, corridor, state_age_s)
        self.state.mpc = out
        return Setpoint(t_s, out.q_WB, out.thrust, out.w_B_radps, out.status.value)
