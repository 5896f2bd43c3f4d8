"""The clock-free core of the service: estimate in, attitude/thrust setpoint out.

``Autonomy.step(t_s, estimate, e_f)`` runs the KinoJGM chain of Fig. 1 once per control
tick: it (re)plans the global route with Kino-JSS when there is none or the local planner
asks for one, slices it into whole / safe / committed routes, builds the MPC reference
from the route (position, velocity and the attitude that produces the route's
acceleration under e_f), constrains the MPC to the safe corridor around it, and returns
the MPC's setpoint. Where the route runs into space the camera has not observed too
close to stop, it stops along the route and turns to look. Without a goal or a route it
holds its position. It knows nothing of sockets or clocks: the service feeds it the wall
clock, the benchmarks a simulated one.
"""

from __future__ import annotations

import dataclasses
import threading
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from kinojgm_onboard.config import G_MPS2, ServiceConfig
from kinojgm_onboard.control.gp import GPResidual
from kinojgm_onboard.control.gp_online import OnlineGP
from kinojgm_onboard.control.in_flight import InFlightModel
from kinojgm_onboard.control.mpc import GPMPC, Corridor, MPCOutput, MPCStatus, hard_brake_mps2
from kinojgm_onboard.mapping.observed_space import DepthCamera, ObservedSpace
from kinojgm_onboard.mapping.voxel_map import VoxelMap
from kinojgm_onboard.model import NX
from kinojgm_onboard.planning.corridor import Polyhedron, safe_corridor
from kinojgm_onboard.planning.kino_jss import KinoJSS
from kinojgm_onboard.planning.kino_rs import KinoRS
from kinojgm_onboard.planning.local import LocalPlan, LocalPlanner, SafeEnd
from kinojgm_onboard.planning.route import KinoRoute, constant_acc_coef, stop_along
from kinojgm_onboard.planning.search import RoutePlanner, SearchProblem, warm_up_guide
from kinojgm_onboard.planning.stop import clearest_stop
from kinojgm_onboard.planning.unobserved import NEAR_FIELD_M, LookBeforeGoing
from kinojgm_onboard.recording.journal import RecordingPlanner
from kinojgm_onboard.rotation import euler_zyx_from_quat, quat_from_euler_zyx, thrust_to_attitudes

CORRIDOR_DT_S = 0.25          # one corridor polyhedron per this much route time
ROUTE_END_TOLERANCE_M = 0.3   # a route ending farther from the goal is followed by another
HEADING_MIN_SPEED_MPS = 0.5   # below this the reference keeps its last yaw
MAX_BUDGET_SCALE = 16.0       # the longest search: 16 x planning.search.max_time_s
HELD_SPEED_MPS = 0.2          # a restart from a vehicle slower than this is from rest
GROUND_CARRIES = np.array([0.0, 0.0, 1.0])   # the share of e_f an MPC on the ground flies
PREPARED_MAX_SHIFT_S = 0.005  # a QP prepared for a tick this close to the real one is used,
PREPARED_MAX_MISS_M = 0.1     # and for a state this close to the measured one (else the
PREPARED_MAX_MISS_MPS = 0.5   # tick linearises at the measured state itself)
MAX_LATE_S = 0.3              # a successor from H found this long after H is not used
# Backing off to look (planning/unobserved.py's BACKING_OFF) goes SEE_FROM_M (the first
# of them that is seen and clear) from where the unobserved space begins, to look from
# farther: below the camera's vertical view or close beside it, a turn of the yaw cannot
# see it; a step back can. Where no step straight back is seen and clear, a step to a
# side (SEE_FROM_TURNS_DEG).
SEE_FROM_M = (0.6, 0.4)
SEE_FROM_TURNS_DEG = (0.0, 45.0, -45.0, 90.0, -90.0)   # the ways tried, from straight back
TURN_LOOK_M = 2.0             # turning to look along a way back: at a point this far along it


def _stops_short(route: KinoRoute, goal_W_m: np.ndarray) -> bool:
    """Whether route ends farther than ROUTE_END_TOLERANCE_M from the goal (3,): another
    route must follow it from its end."""
    end = route.state_at(np.array([route.duration_s]))[0][0]
    return float(np.linalg.norm(end - goal_W_m)) > ROUTE_END_TOLERANCE_M


def mission_map(cfg: ServiceConfig, prior_boxes: Optional[np.ndarray]) -> VoxelMap:
    """The service's map: the mission area, seeded with a prior map's boxes (n, 6), its
    distance field computed and then updated in place (the service, and its replay)."""
    m = cfg.mapping
    vmap = VoxelMap.empty(m.origin_m, m.size_m, cfg.planning.map_resolution_m,
                          ceiling_m=m.ceiling_m)
    vmap.esdf_cap_m = m.esdf_max_m
    if prior_boxes is not None:
        vmap.add_boxes(prior_boxes)
    vmap.esdf()
    return vmap


def observed_space_for(cfg: ServiceConfig) -> Optional[ObservedSpace]:
    """What the camera has seen, where the service tracks it (with a prior map the whole
    mission area counts as seen: None)."""
    m = cfg.mapping
    return ObservedSpace(m.origin_m, m.size_m, m.observed_cell_m) \
        if m.track_observed and not m.prior_file else None


@dataclass(frozen=True)
class Setpoint:
    """What goes to the flight controller (ENU/FLU; thrust normalised 0..1)."""

    t_s: float
    q_WB: np.ndarray
    thrust: float
    w_B_radps: np.ndarray
    mpc_status: str


@dataclass(frozen=True)
class PlanRequest:
    """A search to run: from (p, v, a) at t_s towards goal; base is the route it replaces."""

    kind: str                         # "start", "restart" or "from_committed"
    t_s: float
    p: np.ndarray
    v: np.ndarray
    a: Optional[np.ndarray]
    e_f: np.ndarray
    goal: np.ndarray
    base: Optional[KinoRoute]
    blocked: bool = False             # the base route runs into an obstacle
    seq: int = -1                     # its plan_request's entry in the journal (recording/)


@dataclass
class AutonomyState:
    """What the core reports each tick (telemetry)."""

    route: Optional[KinoRoute] = None
    next_route: Optional[KinoRoute] = None        # takes over at its t0_s (from point H)
    committed: Optional[np.ndarray] = None        # (n, 3)
    local: Optional[LocalPlan] = None             # whole / safe / committed routes
    # (route, S) where that route's safe route ends short of its whole route: the
    # corridor's stages past S stay behind it (_corridor); one tuple, swapped whole
    safe_end: Optional[tuple[KinoRoute, SafeEnd]] = None
    plans: int = 0
    plan_failures: int = 0
    ticks_behind_safe_end: int = 0                # control ticks whose horizon reached S
    prepared_ticks: int = 0                       # control ticks that solved a prepared QP
    last_plan_status: str = ""
    # stop, look, back off before unobserved space (planning/unobserved.py); its since_s:
    # since when searches have found routes only to hold them back
    look: LookBeforeGoing = field(default_factory=LookBeforeGoing)
    replan_reason: str = ""
    mpc: Optional[MPCOutput] = None
    reference: Optional[np.ndarray] = None        # (13,) the last tick's reference at its t
    events: deque = field(default_factory=lambda: deque(maxlen=64))   # (t_s, text)


class Autonomy:
    """Kino-JSS (or Kino-RS) + local planner + corridor + GP-MPC on one map."""

    def __init__(self, config: ServiceConfig, vmap: VoxelMap, gp: Optional[GPResidual],
                 rng: np.random.Generator, planner: str = "kino_jss",
                 clock: Optional[Callable[[], float]] = None,
                 observed: Optional[ObservedSpace] = None) -> None:
        self.cfg = config
        self.vmap = vmap
        self.observed = observed       # the space the camera has seen (None: all of it)
        s = config.planning.search
        self.clearance_m = config.vehicle.radius_m + s.margin_m
        self.a_hard_mps2 = hard_brake_mps2(config.mpc.max_tilt_deg)   # the hardest stop
        self.local = LocalPlanner(self.clearance_m, s.max_acc_mps2,
                                  horizon_s=config.mpc.horizon * config.mpc.dt_s * 2,
                                  seen_half_height_m=config.vehicle.radius_m)
        if observed is not None:
            # faster than this, a route into new ground always finds unobserved space too
            # close to stop before it, at the edge of what the camera sees: stop and go.
            # The clearance ball must be in seen cells: the range less its radius and a cell
            m = config.mapping
            seen_m = m.camera_range_m - self.local.seen_radius_m - m.observed_cell_m
            sensing = self.local.stoppable_speed_mps(seen_m, 1.0 / m.camera_rate_hz)
            s = dataclasses.replace(s, max_speed_mps=min(s.max_speed_mps or np.inf, sensing))
        self.max_speed_mps = s.max_speed_mps     # the routes' speed bound (None: per axis only)
        self.planner: RoutePlanner = (
            KinoJSS(s, config.planning.kino_jss, self.clearance_m, rng) if planner == "kino_jss"
            else KinoRS(s, self.clearance_m))
        # when Kino-JSS finds nothing from a standstill, Kino-RS's dense input grid may
        self.recovery: Optional[RoutePlanner] = (
            KinoRS(s, self.clearance_m) if planner == "kino_jss" and
            config.planning.recovery_planner == "kino_rs" else None)
        self.mpc = GPMPC(config.vehicle, config.mpc, gp)
        self._new_learners()
        self.goal: Optional[np.ndarray] = None
        self.hold_W_m: Optional[np.ndarray] = None    # with no goal: hold here (None: at x)
        self._stop_from_vehicle_due = False           # the next tick stops from x
        self._yaw_W: Optional[float] = None           # the reference's last heading
        self._budget_failures = 0                     # consecutive held searches out of budget
        self.state = AutonomyState()
        self._t_last_tick: Optional[float] = None     # the last control() tick's time
        self._t_last_state: Optional[float] = None    # when the state it flew on was measured
        self._airborne = True                         # as the last control() was told
        self._prepared_for: Optional[tuple] = None    # (t_s, inputs key, x_pred) of prepare()
        # planning time is bounded by a clock; the core takes it as an argument
        self._clock = clock or (lambda: 0.0)
        # id(route) -> (route, its polyhedra); the route is kept so an id is never reused
        self._corridor_cache: dict[int, tuple[KinoRoute, list]] = {}
        self._next_plan_s = -np.inf
        # the core's inputs in the order of effect (recording/journal.py), or None
        self.journal: Optional[Callable[..., int]] = None
        # route swaps and everything a tick and a plan request read and change: held
        # through each (not through the search or the MPC's solve), so that the live
        # order of their effects is the journal's and a replay is exact. Re-entrant: a
        # plan request's helpers take it too.
        self._lock = threading.RLock()
        self._corridor_lock = threading.Lock()   # the cache: planning and control threads
        self.plan_retry_s = 0.5   # after a failed plan, hold and try again this much later

    @property
    def look(self) -> LookBeforeGoing:
        """Stop, look, back off before unobserved space (its state lives in self.state)."""
        return self.state.look

    def attach_journal(self, journal: Callable[..., int]) -> None:
        """From now on, hand every input to journal(call, **args) where it takes effect,
        the searches' results among them (after warm_up: its probe is not an input)."""
        self.journal = journal
        self.planner = RecordingPlanner(self.planner, journal)
        if self.recovery is not None:
            self.recovery = RecordingPlanner(self.recovery, journal)

    def _note(self, call: str, **args) -> int:
        return self.journal(call, **args) if self.journal is not None else -1

    def observe_imu(self, t_s: float, f_B_mps2: np.ndarray, q_WB: np.ndarray,
                    thrust_cmd: float, e_f_W_mps2: np.ndarray) -> None:
        """An IMU sample while flying (control/in_flight.py): f_B (3,) FLU specific force,
        q_WB (4,), the thrust being commanded, e_f (3,) ENU. On the control thread."""
        self._note("imu", t_s=t_s, f_B_mps2=f_B_mps2, q_WB=q_WB, thrust_cmd=thrust_cmd,
                   e_f_W_mps2=e_f_W_mps2)
        self.learned.observe_imu(t_s, f_B_mps2, q_WB, thrust_cmd, e_f_W_mps2)

    def hover_thrust_first_guess(self, hover_thrust: float) -> bool:
        """The flight controller's own hover-thrust estimate (its parameter) as the first
        guess, before anything is learned in flight; True if taken. On the control
        thread."""
        self._note("hover_thrust_first_guess", hover_thrust=hover_thrust)
        return self.learned.first_guess(hover_thrust)

    def gp_snapshot(self, t_s: float, rng: np.random.Generator):
        """The online GP's training data now (control thread; rng only splits it)."""
        self._note("gp_snapshot", t_s=t_s)
        return self.online_gp.snapshot(t_s, rng)

    def gp_offer(self, candidate: GPResidual, snapshot) -> bool:
        """A refit of the online GP (control thread): True when it is swapped in."""
        self._note("gp_offer", candidate=candidate)
        return self.online_gp.offer(candidate, snapshot)

    def _new_learners(self) -> None:
        """What the core learns in flight, from nothing: the hover thrust and rate lag
        (control/in_flight.py) and, with a GP, its online refits (control/gp_online.py)."""
        cfg = self.cfg
        self.learned = InFlightModel(self.mpc, cfg.vehicle, cfg.mpc, cfg.estimation)
        self.online_gp: Optional[OnlineGP] = OnlineGP(cfg.gp, self.mpc.gp, cfg.mpc.dt_s) \
            if self.mpc.gp is not None and cfg.gp.online else None

    def warm_up(self, x_W_m: np.ndarray) -> None:
        """Load the compiled search and solver (cached on disk) with one search on a small
        empty map and one tick holding x_W_m (3,), then forget both, so the first real plan
        and tick do not pay for it."""
        vmap = VoxelMap.empty(np.zeros(3), (6.0, 6.0, 3.0), self.vmap.resolution_m)
        probe = SearchProblem(np.array([1.0, 1.0, 1.5]), np.zeros(3), np.array([5.0, 5.0, 1.5]),
                              np.zeros(3))
        self.planner.plan(vmap, probe, self._clock)
        if self.cfg.planning.search.guide_cell_m is not None:   # only a stalled search uses it
            warm_up_guide()
        x = np.zeros(NX)
        x[0:3], x[6] = x_W_m, 1.0
        self.hold(x[0:3])
        self.control(0.0, x, np.zeros(3))
        self.mpc.reset()
        self._t_last_tick = self._t_last_state = self._prepared_for = None
        self._new_learners()                  # the probe tick taught nothing about the vehicle
        self.hold(None)

    def set_goal(self, goal_W_m: np.ndarray) -> None:
        with self._lock:
            self._note("set_goal", goal_W_m=np.asarray(goal_W_m, float))
            self.goal = np.asarray(goal_W_m, float)
            self.look.new_goal()
            self.hold_W_m, self._stop_from_vehicle_due = None, False
            self.state.route = self.state.next_route = None
            self._next_plan_s = -np.inf

    def add_depth_frame(self, camera: DepthCamera, p_W_m: np.ndarray, q_WB: np.ndarray,
                        points_W_m: np.ndarray) -> None:
        """Fuse one depth frame, its returns (K, 3) seen from the pose (p_W_m (3,), q_WB
        (4,)): the obstacles into the map, what the camera saw into the observed space.
        The service fuses on its planning thread, beside the tick: journaled once fused,
        with where it began."""
        began = self.journal.position() if self.journal is not None else -1
        self.vmap.add_points(points_W_m)
        if self.observed is not None:
            self.observed.observe(camera, p_W_m, q_WB, points_W_m)
        self._note("depth_frame", p_W_m=p_W_m, q_WB=q_WB, points_W_m=points_W_m, began=began)

    def hold(self, p_W_m: Optional[np.ndarray]) -> None:
        """Drop the goal and its route; hold the point p (3,), or wherever the vehicle is."""
        with self._lock:
            self._note("hold", p_W_m=None if p_W_m is None else np.asarray(p_W_m, float))
            self.goal = None
            self.hold_W_m = None if p_W_m is None else np.asarray(p_W_m, float).copy()
            self._stop_from_vehicle_due = False
            self.look.held()
            self.state.route = self.state.next_route = None
            self.state.local = self.state.safe_end = None
            self.state.committed = None

    # ------------------------------------------------------------------ plan
    def plan_request(self, t_s: float, x: np.ndarray, e_f: np.ndarray) -> Optional[PlanRequest]:
        """Whether a (re)plan is due now (the local planner's triggers), and from where.

        Cheap; the search itself is :meth:`solve`, which may run on another thread."""
        x = np.asarray(x, float)
        with self._lock:
            seq = self._note("plan_request", t_s=t_s, x=x, e_f=np.asarray(e_f, float))
            self._take_over(t_s)
            route, nxt = self.state.route, self.state.next_route
            req = self._plan_request(t_s, x, e_f, route, nxt)
        return None if req is None else dataclasses.replace(req, seq=seq)

    def _plan_request(self, t_s: float, x: np.ndarray, e_f: np.ndarray,
                      route: Optional[KinoRoute], nxt: Optional[KinoRoute]
                      ) -> Optional[PlanRequest]:
        st = self.state
        if self.goal is None or not np.all(np.isfinite(x)) or t_s < self._next_plan_s:
            return None
        goal = self.goal
        if route is None:
            if self._escape(t_s, x):
                return None
            if self.observed is not None and self.look.take_near_field():
                self.observed.mark_sphere(x[0:3], NEAR_FIELD_M)
            return PlanRequest("start", t_s, x[0:3].copy(), x[3:6].copy(), None, e_f, goal,
                               None)
        if nxt is not None:
            return None
        if t_s - route.t0_s >= route.duration_s:
            if _stops_short(route, goal):
                return self._restart(t_s, x, e_f, route)
            return None
        local = self.local.step(route, x[0:3], self.vmap, self.observed)
        st.local = local
        st.safe_end = self._safe_end_of(t_s, route, local.safe_end)
        st.committed = local.committed_route.p_W_m
        if self._held_at_safe_end(t_s, route):
            # the vehicle stops at S (Fig. 2) and plans on from where it is, as where the
            # route ends short of the goal; S stays put meanwhile (_safe_end_of)
            st.events.append((t_s, "at the safe route's end S: searching from the vehicle"))
            return self._restart(t_s, x, e_f, route)
        if not local.replan_reason:
            return None
        st.replan_reason = local.replan_reason
        if local.replan_reason == "unobserved space ahead":
            self._stop_before_unobserved(t_s, route, local)
            return None
        st.events.append((t_s, f"replan: {local.replan_reason}"))
        if "off the route" in local.replan_reason:          # start again from here
            return self._restart(t_s, x, e_f, route)
        # FASTER's rule: keep flying the committed route and plan on from its end H (or,
        # planning.replan_start: lead, from replan_lead_s ahead)
        t_h = t_s + self.cfg.planning.replan_lead_s
        committed = local.committed_route
        if self.cfg.planning.replan_start == "committed_end" and not committed.empty:
            t_h = max(t_h, route.t0_s + float(committed.t_s[-1]))
        t_h = min(t_h, route.t0_s + route.duration_s)
        if st.safe_end is not None and st.safe_end[0] is route:
            # never past S: the route is known clear only that far (Fig. 2), and a
            # successor from beyond it began where the map had just closed the route (the
            # reference jumped from S at rest to the successor at speed, and held-out
            # case 4900014 cut a pillar's corner to reach it)
            t_h = min(t_h, route.t0_s + st.safe_end[1].t_s)
        p, v, a = (arr[0] for arr in route.state_at(np.array([t_h - route.t0_s])))
        return PlanRequest("from_committed", t_h, p, v, a, e_f, goal, route,
                           blocked="map changed" in local.replan_reason)

    def _stop_before_unobserved(self, t_s: float, route: KinoRoute, local: LocalPlan) -> None:
        """FASTER's fallback: the route runs on into space the camera has not seen, too
        close to stop before it: brake along the route's own path (cleared by the search)
        from where the reference is now, looking at where the unseen part begins. When
        the stop ends, a new search starts from the vehicle, which has seen more by then."""
        if not self.look.unobserved_ahead(route, local.unobserved_W_m):
            return                                         # already stopping
        # the deceleration the local planner's rule assumed
        stop = stop_along(route, t_s - route.t0_s, self.local.brake_mps2, t_s)
        with self._lock:
            if self.state.route is not route:
                return
            self.state.route, self.state.next_route = stop, None
            self.look.stopping_on(stop)
            if stop is None:
                self._stop_from_vehicle_due = True
        self.state.events.append((t_s, "unobserved space ahead: stopping along the route"))

    def _starts_unobserved(self, route: KinoRoute) -> Optional[np.ndarray]:
        """Whether a route from the vehicle runs into unobserved space too soon to stop
        before it (the local planner's rule, at the route's start): where it begins (3,),
        else None."""
        if self.observed is None:
            return None
        local = self.local.step(route, route.knots[0], self.vmap, self.observed)
        if local.replan_reason != "unobserved space ahead":
            return None
        return local.unobserved_W_m

    def _see_from_farther(self, t_s: float, p_W_m: np.ndarray) -> None:
        """Looking from where the vehicle holds did not see the space its route starts
        into: hold a point SEE_FROM_M away from it instead, along a seen and clear line,
        still looking at it, and search again from there. Straight back first, then
        SEE_FROM_TURNS_DEG off it (sideways, to look past a pillar's edge). Space that
        begins at the vehicle itself (the camera's blind near field) has no back: away
        from the goal then."""
        away = p_W_m - self.look.look_at_W
        away[2] = 0.0
        if np.linalg.norm(away) < 0.05 and self.goal is not None:
            away = p_W_m - self.goal
            away[2] = 0.0
        if np.linalg.norm(away) < 0.05:
            away = np.array([1.0, 0.0, 0.0])
        away /= np.linalg.norm(away)
        radius = self.cfg.vehicle.radius_m
        ways = []
        for turn in np.radians(SEE_FROM_TURNS_DEG):
            c, s = np.cos(turn), np.sin(turn)
            ways.append(np.array([c * away[0] - s * away[1], s * away[0] + c * away[1], 0.0]))
        # the ball the body fills now is free, seen or not: a vehicle that braked into a
        # cell no frame saw found every line unseen at its first point, and held there
        # for the rest of the flight. A line whose margin was seen, as the safe route's
        # must be, comes first; one whose body's ball alone was, after
        for seen in (self._margin_seen(p_W_m), self._seen_test(p_W_m, radius)):
            for way in ways:
                for dist in SEE_FROM_M:
                    line = p_W_m + np.linspace(0.0, dist, 9)[:, None] * way
                    if np.all(seen(line)) and \
                            np.all(self.vmap.clearance(line) >= self.clearance_m):
                        self._hold_first(t_s, line[-1], f"unobserved space not seen from "
                                                        f"here: backing off {dist:.1f} m "
                                                        f"to look from farther")
                        return
        # no way back is seen (it held there until the failsafe landed it, a loop-back
        # flight that took off facing the forest): look along the first clear one
        for turn_deg, way in zip(SEE_FROM_TURNS_DEG, ways):
            line = p_W_m + np.linspace(0.0, SEE_FROM_M[0], 9)[:, None] * way
            if np.all(self.vmap.clearance(line) >= self.clearance_m):
                until = self.look.turn_to_look(t_s, p_W_m + TURN_LOOK_M * way)
                self._next_plan_s = max(self._next_plan_s, until)
                self.state.events.append((t_s, f"no seen way to back off: turning to look "
                                               f"{turn_deg:+.0f} deg from straight back"))
                return
        # nor is any clear: it holds and refuses routes, and the service counts looking
        # as progress, so it holds until the battery's failsafe (held-out sensed case
        # 900009). Taking the near field as seen here was tried and not shown safe
        # (docs/notes.md)
        self.state.events.append((t_s, "no seen way to back off and none clear to turn "
                                       "along: holding"))

    def _seen_test(self, p_W_m: np.ndarray, radius_m: float,
                   half_height_m: Optional[float] = None) -> Callable[[np.ndarray], np.ndarray]:
        """Whether points (n, 3) near the vehicle at p_W_m (3,) have their ball (spheroid)
        in seen cells, or in the one about the vehicle now (n,)."""
        return lambda pts: self.observed.seen(pts, radius_m, free_ball=(p_W_m, radius_m),
                                              half_height_m=half_height_m)

    def _margin_seen(self, p_W_m: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
        """The safe route's test of seen space (planning/local.py): each point's clearance
        spheroid."""
        return self._seen_test(p_W_m, self.local.seen_radius_m, self.local.seen_half_height_m)

    def _restart(self, t_s: float, x: np.ndarray, e_f: np.ndarray,
                 route: KinoRoute) -> Optional[PlanRequest]:
        """A search from the vehicle itself (it left the route, or the route stopped short),
        after backing off an obstacle it is too close to."""
        if self._escape(t_s, x):
            with self._lock:
                self.state.route = self.state.next_route = None
            return None
        return PlanRequest("restart", t_s, x[0:3].copy(), x[3:6].copy(), None, e_f, self.goal,
                           route)

    def _escape(self, t_s: float, x: np.ndarray) -> bool:
        """A vehicle closer to an obstacle than the vehicle's radius allows cannot start a
        search: hold a point pushed away from the obstacle (along the distance field's
        gradient) first, and search from there."""
        p = x[0:3]
        clear = float(self.vmap.clearance(p))
        if clear >= self.cfg.vehicle.radius_m or not np.isfinite(clear):
            return False
        h = self.vmap.resolution_m
        grad = np.array([(self.vmap.clearance(p + h * e) - self.vmap.clearance(p - h * e))
                         / (2 * h) for e in np.eye(3)], float)
        grad = np.where(np.isfinite(grad), grad, 0.0)
        if np.linalg.norm(grad) < 1e-6:
            return False
        push = self.clearance_m - clear + 0.1
        self._hold_first(t_s, p + push * grad / np.linalg.norm(grad),
                         f"{clear:.2f} m from an obstacle: backing off {push:.2f} m before "
                         "planning")
        return True

    def _hold_first(self, t_s: float, p_W_m: np.ndarray, why: str) -> None:
        """Hold the point p (3,) for a while before the next search (backing off)."""
        self.hold_W_m = p_W_m
        self._next_plan_s = max(self._next_plan_s, self.look.back_off(t_s))
        self.state.events.append((t_s, why))

    def solve(self, req: PlanRequest) -> Optional[KinoRoute]:
        """Run the search for a request: a route starting at req.t_s, or None. Journaled
        where its result takes effect, under the lock after the search: a refusal (or
        the look's reset by a route) is what the next tick's reference reads, and the
        ticks flown during the search did not see it."""
        problem = SearchProblem(req.p.copy(), req.v.copy(), req.goal, np.array(req.e_f, float),
                                start_a=np.zeros(3) if req.a is None else req.a.copy(),
                                t0_s=req.t_s)
        # a vehicle pushed inside the margin (wind, a newly seen obstacle) may still leave:
        # search with the clearance its start has, never below the vehicle's radius
        start_clear = float(self.vmap.clearance(req.p))
        radius = self.cfg.vehicle.radius_m
        clearance = None
        if radius <= start_clear < self.clearance_m:
            clearance = start_clear - 1e-3
        # a search from a vehicle that holds meanwhile (a start, or a restart from rest:
        # its route stopped short) that keeps failing for want of budget gets a doubled
        # budget each time, up to MAX_BUDGET_SCALE. (With restarts left at 1x, held-out
        # sensed case 2500029 hovered 5.6 m from the goal for 30 s, 20 searches running
        # out of budget one after another.)
        held = req.kind == "start" or (
            req.kind == "restart" and float(np.linalg.norm(req.v)) < HELD_SPEED_MPS)
        scale = min(2.0 ** self._budget_failures, MAX_BUDGET_SCALE) if held else 1.0
        if scale > 1.0:                 # counted by bench flights ("held search")
            self.state.events.append((req.t_s, f"held search: {scale:.0f}x the budget"))
        result = self.planner.plan(self.vmap, problem, self._clock, clearance, scale)
        if not result.ok and self.recovery is not None and req.kind != "from_committed" \
                and result.status.value in ("no_path", "budget"):
            self.state.events.append((req.t_s, f"{self.planner.name}: {result.status.value}; "
                                               f"recovery search with {self.recovery.name}"))
            result = self.recovery.plan(self.vmap, problem, self._clock, clearance, scale)
        if held:
            self._budget_failures = self._budget_failures + 1 \
                if result.status.value == "budget" else 0
        st = self.state
        st.plans += 1
        st.last_plan_status = result.status.value + (f": {result.message}"
                                                     if result.message else "")
        with self._lock:
            self._note("solve", request=req.seq)
            if result.ok and req.kind != "from_committed":
                if self._unless_unobserved(req, result.route) is None:
                    return None               # refused: the vehicle holds and looks
            else:
                self.look.searched(result.ok)
        if result.ok:
            self._polys_for(result.route)     # here, not in the next control tick
            return result.route
        st.plan_failures += 1
        st.events.append((req.t_s, f"plan failed: {st.last_plan_status}"))
        return None

    def accept(self, t_s: float, req: PlanRequest, route: Optional[KinoRoute]) -> None:
        """Install a search's result (requests for an old goal or route are dropped)."""
        with self._lock:
            self._note("accept", t_s=t_s, request=req.seq, found=route is not None)
            self._accept(t_s, req, route)
            self._prune_corridors()

    def _unless_unobserved(self, req: PlanRequest, route: KinoRoute) -> Optional[KinoRoute]:
        """The route found from the vehicle, or None where it starts into unobserved
        space: flying it would stop again within a tick or two, a little farther on each
        time, so the vehicle holds and looks instead. Called under the lock: the hold and
        the look are what the next tick's reference reads. It judges the route with the
        observed space as it stands when the search ends; with it judged later, at
        accept() (after the search's time in flight, more of the space seen), held-out
        sensed case 900009 crashed with both Kino-RS methods (docs/notes.md)."""
        unseen_at = self._starts_unobserved(route)
        if unseen_at is None:
            self.look.searched(True)
            return route
        self.state.events.append((req.t_s, "the route starts into unobserved space: "
                                           "holding, looking along it"))
        if self.look.refused(req.t_s, unseen_at):
            self._see_from_farther(req.t_s, req.p)
        return None

    def _accept(self, t_s: float, req: PlanRequest, route: Optional[KinoRoute]) -> None:
        st = self.state
        if self.goal is not req.goal or st.route is not req.base:
            return
        late_s = t_s - req.t_s
        if route is not None and req.kind != "from_committed" and late_s > 0.0:
            # the search ran while the vehicle held (or drifted from) its start, maybe for
            # long (a doubled budget, the recovery search): the route starts now, or the
            # reference would run ahead of the vehicle by the search's time
            retimed = dataclasses.replace(route, t0_s=t_s)
            self._carry_corridor(route, retimed)
            route = retimed
        elif route is not None and late_s > MAX_LATE_S:
            # a successor from H found after the vehicle passed H: treat it as not found
            st.events.append((t_s, f"route dropped: found {late_s:.2f} s after the point "
                                   "it starts from"))
            route = None
        if route is not None:            # a route to fly: no hold point is left behind
            self.hold_W_m, self._stop_from_vehicle_due = None, False
            self.look.route_taken()
        if req.kind == "start":
            st.route = route
            if route is None:
                self._next_plan_s = max(t_s + self.plan_retry_s, self.look.hold_until_s)
            return
        if route is not None:
            if req.kind == "restart":
                st.route = route
            else:
                st.next_route = route
        elif req.kind == "restart":
            if self.look.back_off_ended_without_route(t_s):   # its hold point flies
                st.route, st.next_route, st.local = None, None, None
            self._next_plan_s = max(t_s + self.plan_retry_s, self.look.hold_until_s)
        elif req.kind == "from_committed" and req.blocked:
            # FASTER's safety: no new route and the old one is blocked ahead: brake now,
            # from where the reference is (the committed route is clear that far), and
            # search again from where the vehicle stops. (Holding the committed route's
            # end instead put a still point up to 2 s of flight ahead into the reference,
            # and the MPC lunged for it: speeds of 6 m/s were seen.)
            p, v, _ = (arr[0] for arr in req.base.state_at(np.array([t_s - req.base.t0_s])))
            st.route, decel = self._braking_route(t_s, req.base)
            st.next_route = None
            st.local = None
            if st.route is None:
                # braking straight would hit something: stop from where the vehicle is at
                # the next tick, along the clearest stop (_stop_from_vehicle). (Holding
                # the reference's point p instead pulled a vehicle that lagged its route
                # towards the obstacle ahead: a loop-back flight sped up to 4-5 m/s and
                # touched a pillar.)
                self._stop_from_vehicle_due = True
            how = (f"braking at {decel:.1f} m/s^2 from {np.round(p, 2).tolist()} at "
                   f"{np.round(v, 2).tolist()} m/s" if st.route is not None
                   else "braking blocked: stopping from the vehicle")
            st.events.append((t_s, f"route blocked and no new one: stopping ({how})"))
            self._next_plan_s = t_s + self.plan_retry_s
            return
        if st.next_route is None and st.route is not None and st.plan_failures and \
                st.last_plan_status != "reached":
            self._next_plan_s = t_s + self.plan_retry_s

    def _braking_route(self, t_s: float,
                       route: KinoRoute) -> tuple[Optional[KinoRoute], float]:
        """A stop from where route's reference is at t_s, to rest, and its deceleration
        (m/s^2): along the route's path (searched, and seen) where that stop is clear,
        else straight (the constant deceleration that keeps every axis within the bound),
        at max_acc first, then at the hard deceleration the MPC's tilt bound leaves
        (control/mpc.py hard_brake_mps2); (None, 0) where none is clear. Without the hard
        stop, an obstacle seen inside the max_acc stop (1 m from 2 m/s) left only a hold
        where the vehicle was, with no corridor: held-out case 900009 overshot into a
        pillar from 1.95 m/s so."""
        p, v, _ = (arr[0] for arr in route.state_at(np.array([t_s - route.t0_s])))
        v_inf = float(np.max(np.abs(v)))
        if v_inf < 1e-3:
            return None, 0.0
        a_max = self.cfg.planning.search.max_acc_mps2
        a_hard = self.a_hard_mps2
        for a in dict.fromkeys((a_max, max(a_hard, a_max))):     # the hard one if harder
            straight = KinoRoute(t_s, constant_acc_coef(p, v, -v * a / v_inf)[None],
                                 np.array([v_inf / a]), route.e_f_W_mps2)
            for brake in (stop_along(route, t_s - route.t0_s, a, t_s), straight):
                if brake is not None and np.all(self.vmap.clearance(brake.sample(0.02)[1])
                                                >= self.cfg.vehicle.radius_m):
                    return brake, a
        return None, 0.0

    def _routes_at(self, t_s: float) -> tuple[Optional[KinoRoute], Optional[KinoRoute]]:
        """(route, next route) as they stand at t_s: the next one takes over at its start."""
        st = self.state
        if st.next_route is not None and t_s >= st.next_route.t0_s:
            return st.next_route, None
        return st.route, st.next_route

    def _take_over(self, t_s: float) -> None:
        st = self.state
        route, nxt = self._routes_at(t_s)
        if route is not st.route:
            st.route, st.next_route = route, nxt
            self._prune_corridors()

    # ------------------------------------------------------------- reference
    def reference(self, t_s: float, x: np.ndarray, e_f: np.ndarray,
                  route: Optional[KinoRoute], nxt: Optional[KinoRoute],
                  safe_end: Optional[tuple[KinoRoute, SafeEnd]] = None) -> np.ndarray:
        """MPC reference (N + 1, 13) from the route and its successor (time-based), or a
        hold (at hold_W_m, else at x). Past the safe route's end S on its route, the
        reference is S at rest, as the corridor there (_corridor) allows no further."""
        N = self.mpc.N
        ref = np.zeros((N + 1, NX))
        look_at = self.look.look_target(route)
        looking = look_at is not None and self.cfg.planning.heading == "velocity" and \
            np.hypot(*(look_at - x[0:3])[:2]) > HEADING_MIN_SPEED_MPS
        if looking:            # stopped before unobserved space: turn the camera to it
            self._yaw_W = float(np.arctan2(look_at[1] - x[1], look_at[0] - x[0]))
        if route is None:
            ref[:, 0:3] = x[0:3] if self.hold_W_m is None else self.hold_W_m
            yaw = 0.0 if self.cfg.planning.heading == "fixed" else (
                self._yaw_W if self._yaw_W is not None else euler_zyx_from_quat(x[6:10])[2])
            q = quat_from_euler_zyx(0.0, 0.0, yaw)
            ref[:, 6:10] = q if np.dot(q, x[6:10]) >= 0.0 else -q
            return ref
        t_abs = self._stage_times(t_s)

        def at(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            p, v, a = route.state_at(t - route.t0_s)
            if nxt is not None:                   # the new route takes over at its start
                later = t >= nxt.t0_s
                if np.any(later):
                    p[later], v[later], a[later] = nxt.state_at(t[later] - nxt.t0_s)
            past = self._past_safe_end(t, route, nxt, safe_end)
            if np.any(past):
                p[past], v[past], a[past] = safe_end[1].p_W_m, 0.0, 0.0
            return p, v, a

        p, v, a = at(t_abs)
        ref[:, 0:3], ref[:, 3:6] = p, v
        if looking:
            yaw = np.full(N + 1, self._yaw_W)
        elif self.cfg.planning.heading == "velocity":
            # towards where the route will be heading_lookahead_s later (along the
            # velocity at 0), so the forward camera sees a turn before the vehicle takes
            # it; where the route moves too little, the last heading holds
            look = self.cfg.planning.heading_lookahead_s
            d = at(t_abs + look)[0] - p if look > 0 else v
            last = self._yaw_W if self._yaw_W is not None else euler_zyx_from_quat(x[6:10])[2]
            moving = np.hypot(d[:, 0], d[:, 1]) > HEADING_MIN_SPEED_MPS * (look or 1.0)
            idx = np.maximum.accumulate(np.where(moving, np.arange(N + 1), -1))
            yaw = np.where(idx >= 0, np.arctan2(d[np.maximum(idx, 0), 1],
                                                d[np.maximum(idx, 0), 0]), last)
            self._yaw_W = float(yaw[1])
        else:
            yaw = np.zeros(N + 1)
        q = thrust_to_attitudes(a - e_f + [0.0, 0.0, G_MPS2], yaw)
        ref[:, 6:10] = np.where((q @ x[6:10] >= 0.0)[:, None], q, -q)   # x's hemisphere
        return ref

    def _safe_end_of(self, t_s: float, route: KinoRoute, safe_end: Optional[SafeEnd]
                     ) -> Optional[tuple[KinoRoute, SafeEnd]]:
        """(route, S) for AutonomyState.safe_end at t_s; the same object while S has not
        moved, so a prepared QP (compared by identity, _same_inputs) stays usable.

        Once the reference is held at S (the route's time at t_s is past it), S moves
        only back (the map closed more of the route), never on: the route's clock ran on
        while the vehicle waited, so moving S on jumped the reference to where the route
        was by then. On held-out case 2500015 it went from rest to 0.59 m/s on a tick
        whose corridor had the vehicle outside a face, and the vehicle touched a pillar."""
        old = self.state.safe_end
        if self._held_at_safe_end(t_s, route) and (
                safe_end is None or safe_end.t_s > old[1].t_s):
            return old
        if safe_end is None:
            return None
        if old is not None and old[0] is route and old[1].t_s == safe_end.t_s:
            return old
        return route, safe_end

    def _stage_times(self, t_s: float) -> np.ndarray:
        """The MPC stages' times (N + 1,) for a tick at t_s."""
        return t_s + self.mpc.s.dt_s * np.arange(self.mpc.N + 1)

    def _held_at_safe_end(self, t_s: float, route: KinoRoute) -> bool:
        """Whether the reference at t_s is S at rest on route, which has no successor yet
        (stage 0 past S)."""
        return bool(self._past_safe_end(np.array([t_s]), route, None, self.state.safe_end)[0])

    @staticmethod
    def _past_safe_end(t: np.ndarray, route: Optional[KinoRoute], nxt: Optional[KinoRoute],
                       safe_end: Optional[tuple[KinoRoute, SafeEnd]]) -> np.ndarray:
        """Which of the times t (n,) lie past S on the route S belongs to, before the next
        route takes over (n,) bool: where the reference is S at rest and the corridor
        ends at S's plane."""
        if route is None or safe_end is None or safe_end[0] is not route:
            return np.zeros(len(t), bool)
        past = t - route.t0_s > safe_end[1].t_s
        return past & (t < nxt.t0_s) if nxt is not None else past

    def _corridor(self, t_s: float, route: KinoRoute, nxt: Optional[KinoRoute],
                  safe_end: Optional[tuple[KinoRoute, SafeEnd]]) -> Corridor:
        """Each MPC stage gets the polyhedron of its own route time (old or next route);
        on a route whose safe route ends at S (the local planner's, Fig. 2), a stage past
        S gets S's polyhedron and the plane at S: the MPC is constrained to the safe
        route (Sec. II-A 3), not to where the global route runs on."""
        t_abs = self._stage_times(t_s)
        past = self._past_safe_end(t_abs, route, nxt, safe_end)
        behind_s = None
        if np.any(past):
            polys = self._polys_for(route)
            poly = polys[int(np.clip(safe_end[1].t_s // CORRIDOR_DT_S, 0, len(polys) - 1))]
            a, b = safe_end[1].halfspace()
            # first: from_polyhedra keeps the first corridor_faces rows
            behind_s = Polyhedron(np.vstack([a, poly.A]), np.concatenate([[b], poly.b]),
                                  poly.p1, poly.p2)
        stages = []
        for t, past_k in zip(t_abs, past):
            if past_k:
                stages.append(behind_s)
                continue
            stage_route = nxt if nxt is not None and t >= nxt.t0_s else route
            polys = self._polys_for(stage_route)
            j = int(np.clip((t - stage_route.t0_s) // CORRIDOR_DT_S, 0, len(polys) - 1))
            stages.append(polys[j])
        return Corridor.from_polyhedra(stages, len(t_abs), self.mpc.K)

    def _polys_for(self, route: KinoRoute) -> list:
        """The route's corridor polyhedra (built by the search's thread when it can)."""
        with self._corridor_lock:
            entry = self._corridor_cache.get(id(route))
        if entry is not None and entry[0] is route:
            return entry[1]
        t = np.append(np.arange(0.0, route.duration_s, CORRIDOR_DT_S), route.duration_s)
        pts = route.state_at(t)[0]
        step = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        pts = np.vstack([pts[0], pts[1:][step > 1e-3]]) if np.any(step > 1e-3) else \
            np.vstack([pts[0], pts[0] + [1e-3, 0, 0]])
        polys = [p.shrunk(self.cfg.vehicle.radius_m) for p in safe_corridor(self.vmap, pts)]
        with self._corridor_lock:
            self._corridor_cache[id(route)] = (route, polys)
        return polys

    def _carry_corridor(self, route: KinoRoute, retimed: KinoRoute) -> None:
        """The polyhedra built for route serve retimed, the same path started later (they
        are laid out in route time), rather than being built again in a tick."""
        with self._corridor_lock:
            entry = self._corridor_cache.get(id(route))
            if entry is not None and entry[0] is route:
                self._corridor_cache[id(retimed)] = (retimed, entry[1])

    def corridor_of(self, route: KinoRoute) -> Optional[list]:
        """The route's polyhedra if built (telemetry), else None."""
        with self._corridor_lock:
            entry = self._corridor_cache.get(id(route))
        return entry[1] if entry is not None and entry[0] is route else None

    def _prune_corridors(self) -> None:
        """Drop the polyhedra of routes no longer flown, all but the newest entry: a route
        just searched has its polyhedra built on the search's thread, from the map it was
        searched on, and may await accept(). Pruned by a take-over in between, they were
        built again in a tick from whatever the map was then (a tick's cost, and a
        corridor the journal's replay need not rebuild the same)."""
        live = {id(r) for r in (self.state.route, self.state.next_route) if r is not None}
        with self._corridor_lock:
            newest = next(reversed(self._corridor_cache), None)
            for key in [k for k in self._corridor_cache if k not in live and k != newest]:
                del self._corridor_cache[key]

    def routed(self, t_s: float, look_s: float) -> bool:
        """Whether the goal counts as routed at t_s for the supervisor's no-route
        failsafe: a route is flown that still runs or ends at the goal, or the searches'
        routes have been held back to look at unobserved space for at most look_s
        (failsafe.look_s). A route that has ended short of the goal (a braking stop, a
        search's partial route) is none: the vehicle holds its end while the searches
        from there fail. (It counted, and a vehicle whose restarts kept failing there
        would have hovered until its battery's failsafe.)"""
        since = self.state.look.since_s
        return self._route_ahead(t_s) or (since is not None and t_s - since <= look_s)

    def _route_ahead(self, t_s: float) -> bool:
        st = self.state
        route = st.next_route if st.next_route is not None else st.route
        if route is None:
            return False
        if t_s - route.t0_s < route.duration_s:
            return True
        return self.goal is not None and not _stops_short(route, self.goal)

    # ------------------------------------------------------------------ tick
    def prepare(self, t_s: float, e_f: np.ndarray) -> bool:
        """The MPC's preparation phase for a tick expected at t_s, run between ticks: the
        reference and corridor at t_s and the QP linearised at the state the last solution
        predicts for t_s, so that control() at t_s only solves the QP. False when there
        is nothing to predict from (no successful tick before)."""
        e_f = np.asarray(e_f, float)
        with self._lock:
            self._note("prepare", t_s=t_s, e_f=e_f)
            e_f = self._e_f_flown(e_f)                   # as control() will fly it
            last, t_last = self.state.mpc, self._t_last_tick
            dt = self.mpc.s.dt_s
            if last is None or last.status is not MPCStatus.OK or t_last is None:
                return False
            t_met = t_s + self.learned.dead_time_s      # as control() will solve (its guess)
            k = int(round((t_met - t_last) / dt))
            if not 1 <= k <= self.mpc.N:
                return False
            x_pred = last.predicted_x[k]
            route, nxt = self._routes_at(t_met)         # the take-over control() will do
            key = self._inputs_key(route, nxt)
            ref = self.reference(t_met, x_pred, e_f, route, nxt, key[2])
        corridor = self._corridor(t_met, route, nxt, key[2]) if route is not None else None
        if self.mpc.prepare(ref, e_f, corridor, x_pred):
            return False
        self._prepared_for = (t_met, key, x_pred.copy(), ref[0].copy())
        return True

    def _e_f_flown(self, e_f: np.ndarray) -> np.ndarray:
        """The e_f (3,) the MPC flies: all of it airborne, its vertical part on the ground
        (as the last control() was told), where the ground carries the horizontal push."""
        return e_f if self._airborne else e_f * GROUND_CARRIES

    def _inputs_key(self, route: Optional[KinoRoute], nxt: Optional[KinoRoute]) -> tuple:
        """What a prepared QP was built for besides the time (under the lock): the route
        objects and the safe route's end S (compared by identity), the hold point and
        goal."""
        hold = None if self.hold_W_m is None else tuple(self.hold_W_m)
        goal = None if self.goal is None else tuple(self.goal)
        return route, nxt, self.state.safe_end, hold, goal

    @staticmethod
    def _same_inputs(a: tuple, b: tuple) -> bool:
        return a[0] is b[0] and a[1] is b[1] and a[2] is b[2] and a[3:] == b[3:]

    def control(self, t_s: float, x: np.ndarray, e_f: np.ndarray,
                state_age_s: float = 0.0, airborne: bool = True) -> Setpoint:
        """The MPC tick: the prepared QP solved with x when prepare() ran for this tick's
        time and inputs, else one whole RTI with the reference and corridor from the
        current routes. Either solves from the state the tick's command will meet, after
        the rate loop's dead time (control/dead_time.py), at that time t_met. airborne:
        the flight controller does not report the vehicle landed. On the ground its rates
        tell nothing of its rate loop, and the ground carries the horizontal push: the MPC
        flies e_f's vertical part only. (Flown with the wind's 2 m/s^2 on the ground, it
        asked a roll of 2 rad/s, the bound, for the skids to answer; at lift-off RotorPy's
        PX4 SIH airframe tipped to 42 degrees and fell back, tuning seed 3.)"""
        x_measured = np.asarray(x, float)
        e_f = np.asarray(e_f, float)
        if self.online_gp is not None and self.online_gp.swap_into(self.mpc):
            self._prepared_for = None    # a prepared QP was built on the old GP
        with self._lock:
            self._note("control", t_s=t_s, x=x_measured, e_f=e_f, state_age_s=state_age_s,
                       airborne=airborne)
            self._airborne = airborne
            e_f = self._e_f_flown(e_f)
            x, t_met, measured = self._state_now(t_s, x_measured, state_age_s, e_f)
            self._take_over(t_met)
            if self._stop_from_vehicle_due and self.state.route is None:
                self._stop_from_vehicle(t_met, x, e_f)
            route, nxt = self.state.route, self.state.next_route
            key = self._inputs_key(route, nxt)
            if np.any(self._past_safe_end(self._stage_times(t_met), route, nxt, key[2])):
                self.state.ticks_behind_safe_end += 1
            prepared, self._prepared_for = self._prepared_for, None
            use_prepared = prepared is not None and self._same_inputs(prepared[1], key) and \
                self.mpc.is_prepared and \
                abs(t_met - prepared[0]) <= PREPARED_MAX_SHIFT_S and \
                np.linalg.norm(x[0:3] - prepared[2][0:3]) <= PREPARED_MAX_MISS_M and \
                np.linalg.norm(x[3:6] - prepared[2][3:6]) <= PREPARED_MAX_MISS_MPS
            # the reference reads the hold and the look-before-going state, which a plan
            # request changes: here, under the lock, in the journal's order
            ref = None if use_prepared else self.reference(t_met, x, e_f, route, nxt, key[2])
        if use_prepared:
            self.state.prepared_ticks += 1
            out = self.mpc.feedback(x, state_age_s)
            self.state.reference = prepared[3]
        else:
            corridor = self._corridor(t_met, route, nxt, key[2]) if route is not None else None
            out = self.mpc.step(x, ref, e_f, corridor, state_age_s)
            self.state.reference = ref[0]
        self.state.mpc = out
        self._t_last_tick = t_met
        # the lag the MPC predicts, and the GP's residuals, learnt from measurements only
        self.learned.after_tick(t_s, x_measured[10:13] if measured else np.full(3, np.nan),
                                out, airborne, state_age_s)
        if self.online_gp is not None and measured and airborne:   # not the ground's push
            t_x = t_s - state_age_s
            self.online_gp.observe(t_x, x_measured, out, t_met - t_x)
        return Setpoint(t_s, out.q_WB, out.thrust, out.w_B_radps, out.status.value)

    def _stop_from_vehicle(self, t_s: float, x: np.ndarray, e_f: np.ndarray) -> None:
        """No route and no clear brake: stop from the vehicle's state x (13,) along the
        clearest stop within the hard deceleration (planning/stop.py), a route with its
        own corridor, or hold where the vehicle is when it is about at rest. (Holding
        where a moving vehicle was left the MPC no corridor to stop in: held-out case
        2500015 held so at 0.57 m/s and touched a pillar 0.2 s later.) The choice and
        the stop's corridor are made here, in the tick, once per blocked stop."""
        self._stop_from_vehicle_due = False
        radius = self.cfg.vehicle.radius_m
        seen, margin_seen = None, None
        if self.observed is not None:
            seen = self._seen_test(x[0:3], radius)
            margin_seen = (self._margin_seen(x[0:3]), radius)
        stop = clearest_stop(x[0:3], x[3:6], self.a_hard_mps2,
                             self.vmap.clearance, self.clearance_m, t_s, e_f, seen,
                             margin_seen)
        speed = float(np.linalg.norm(x[3:6]))
        if stop is None:
            self.hold_W_m = x[0:3].copy()
            self.state.events.append((t_s, f"holding at {np.round(x[0:3], 2).tolist()}, "
                                           f"{speed:.2f} m/s"))
            return
        self.state.route = stop
        end = stop.knots[-1]
        least = float(self.vmap.clearance(stop.sample(0.02)[1]).min())
        self.state.events.append((t_s, f"stopping from the vehicle at {speed:.2f} m/s to "
                                       f"{np.round(end, 2).tolist()} in "
                                       f"{stop.duration_s:.2f} s, least clearance "
                                       f"{least:.2f} m"))

    def _state_now(self, t_s: float, x: np.ndarray, state_age_s: float,
                   e_f: np.ndarray) -> tuple[np.ndarray, float, bool]:
        """The state (13,) to solve from for a tick at t_s, the time t_met it is at, and
        whether x was measured since the last tick. A measured x, state_age_s old, is
        flown on through its age and the rate loop's dead time by the commands in flight
        (t_met = t_s + d). A state the last tick already flew on is not the vehicle now:
        the MPC would correct the same error again each tick, as if its commands had done
        nothing (a loop-back test's frozen odometry drove the thrust from 0.56 to 0.89 in
        0.14 s). So it is carried on by the last solution's prediction to t_met, up to the
        MPC's max_state_age_s, past which the MPC refuses the tick."""
        t_state = t_s - state_age_s
        last, t_last = self.state.mpc, self._t_last_tick
        repeated = self._t_last_state is not None and abs(t_state - self._t_last_state) < 1e-9
        self._t_last_state = t_state
        if not repeated or last is None or last.status is not MPCStatus.OK or t_last is None:
            return (*self.learned.state_met(t_s, x, e_f, state_age_s), True)
        t_met = t_s + self.learned.dead_time_s
        tau = (t_met - t_last) / self.mpc.s.dt_s
        if not 0.0 <= tau <= self.mpc.N:
            return (*self.learned.state_met(t_s, x, e_f, state_age_s), True)
        k = min(int(tau), self.mpc.N - 1)
        X = last.predicted_x
        x_now = X[k] + (tau - k) * (X[k + 1] - X[k])
        x_now[6:10] /= np.linalg.norm(x_now[6:10])
        return x_now, t_met, False

    def step(self, t_s: float, x: np.ndarray, e_f: np.ndarray,
             state_age_s: float = 0.0) -> Setpoint:
        """One synchronous tick: plan if due, with its route installed at once, then
        control; x (13,), e_f (3,).

        The service runs the same three parts, the search on its own thread (and the
        Table II benchmark as the service does: bench/flights.py's PlanningThread)."""
        req = self.plan_request(t_s, x, e_f)
        if req is not None:
            self.accept(t_s, req, self.solve(req))
        return self.control(t_s, x, e_f, state_age_s)
