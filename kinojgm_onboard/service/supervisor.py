"""The mission and failsafe state machine, sans-IO and clock-free.

Mission: IDLE -> STARTING (stream setpoints, then OFFBOARD, then arm: PX4's rule) ->
TAKEOFF (climb to the take-off point) -> FLYING (Kino-JSS + local planner + GP-MPC) ->
ARRIVED (holding at the goal) -> LANDING (the flight controller's LAND) -> IDLE.

Failsafes escalate like the MRS UAV System's: HOVER (the service holds the vehicle
itself: the MPC at a fixed point, or, open loop, the attitude and thrust that cancel
gravity and e_f when the state is stale) -> HOLD (the flight controller's own hold mode) -> LAND. A cause that clears while
hovering returns to nominal flight; HOLD and LAND are not left without a new goal.
- stale odometry: HOVER (level, open loop) -> LAND; a hold needs the very estimate that
  failed, so it is skipped;
- no route / unreachable goal, solver failures: HOVER -> HOLD -> LAND;
- geofence breach: HOLD -> LAND (hovering outside the fence does not help);
- link loss: nothing can be commanded; the service keeps streaming and the flight
  controller's own offboard-loss failsafe acts (as when the service dies).

``update(t_s, inputs)`` returns a :class:`Decision`: where setpoints come from and which
flight-controller requests (mode, arm) to make now.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from kinojgm_onboard.config import FailsafeSettings, MissionSettings

STREAM_BEFORE_OFFBOARD_S = 0.5     # PX4 wants a setpoint stream before OFFBOARD
TAKEOFF_TOLERANCE_M = 0.2
ARRIVAL_SPEED_MPS = 0.3
MAV_LANDED_STATE_ON_GROUND = 1


class Phase(enum.Enum):
    IDLE = "idle"
    STARTING = "starting"
    TAKEOFF = "takeoff"
    FLYING = "flying"
    ARRIVED = "arrived"
    LANDING = "landing"


class Failsafe(enum.Enum):
    NONE = "none"
    HOVER = "hover"
    HOLD = "hold"
    LAND = "land"
    LINK_LOST = "link_lost"


class Control(enum.Enum):
    """Where the setpoints come from."""

    NONE = "none"                  # no stream (on the ground, or the FC flies itself)
    AUTONOMY = "autonomy"          # route + MPC to the goal
    HOLD_POINT = "hold_point"      # the MPC holding a point
    LEVEL_HOVER = "level_hover"    # open loop: cancel gravity and e_f (no state needed)


@dataclass(frozen=True)
class Inputs:
    """What the supervisor looks at each tick."""

    x: Optional[np.ndarray]          # (13,) latest state, ENU/FLU
    odometry_age_s: float
    heartbeat_age_s: float
    armed: bool
    fc_mode: str                     # "offboard", "hold", "land" or "other"
    landed: bool
    has_route: bool
    route_missing_s: float           # how long a goal has had no route
    solver_failures: int             # consecutive
    in_geofence: bool


@dataclass
class Decision:
    control: Control
    hold_W_m: Optional[np.ndarray] = None
    requests: list = field(default_factory=list)     # ("mode", name) or ("arm", bool)
    events: list = field(default_factory=list)       # texts for the log and STATUSTEXT


class Supervisor:
    def __init__(self, mission: MissionSettings, failsafe: FailsafeSettings,
                 heartbeat_timeout_s: float) -> None:
        self.m, self.f = mission, failsafe
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.phase = Phase.IDLE
        self.failsafe = Failsafe.NONE
        self.cause = ""
        self.goal_W_m: Optional[np.ndarray] = None
        self.hold_W_m: Optional[np.ndarray] = None
        self._since_s = 0.0                 # of the phase / failsafe level
        self._fs_since_s = 0.0
        self._requested: set = set()        # requests made in this phase
        self.goal_changed = False           # read and cleared by the service
        self.land_requested = False
        self._fs_hold: Optional[np.ndarray] = None     # where a failsafe hover holds
        self._next_level = Failsafe.HOLD               # after HOVER, for this cause
        self._seen_offboard = False                    # OFFBOARD since this take-off
        self._resume = False                           # re-entering OFFBOARD after a HOLD

    # ------------------------------------------------------------ operator
    def set_goal(self, t_s: float, goal_W_m: np.ndarray) -> str:
        """A new goal; returns what happens to it."""
        self.goal_W_m = np.asarray(goal_W_m, float)
        self.goal_changed = True
        self.land_requested = False
        if self.failsafe is Failsafe.LAND:
            return "refused: landing in failsafe"
        resume = self.failsafe is Failsafe.HOLD
        if self.failsafe in (Failsafe.HOLD, Failsafe.HOVER):
            self._clear_failsafe()
        if self.phase in (Phase.FLYING, Phase.ARRIVED):
            self._enter(t_s, Phase.FLYING)
            self._resume = resume           # the FC holds: ask for OFFBOARD again
            return "flying to the new goal"
        if self.phase in (Phase.IDLE, Phase.LANDING) and self.m.auto_takeoff:
            self._enter(t_s, Phase.STARTING)
            self.hold_W_m = None
            self._seen_offboard = False
            return "taking off"
        return f"goal stored ({self.phase.value})"

    def land(self, t_s: float) -> str:
        """The operator asks for a landing (handed to the flight controller)."""
        if self.phase is Phase.IDLE:
            return "nothing to land: on the ground"
        self.land_requested = True
        return "landing"

    # ---------------------------------------------------------------- tick
    def update(self, t_s: float, inp: Inputs) -> Decision:
        d = Decision(Control.NONE)
        if self.land_requested:
            self.land_requested = False
            if self.phase is not Phase.IDLE:
                self._enter(t_s, Phase.LANDING)
                d.events.append("landing (operator)")
        airborne_ours = self.phase in (Phase.TAKEOFF, Phase.FLYING, Phase.ARRIVED)
        if airborne_ours and self._left_offboard(inp):
            d.events.append("the flight controller left OFFBOARD (pilot or its failsafe): "
                            "standing by")
            self._enter(t_s, Phase.IDLE)
            self._clear_failsafe()
            return d
        if airborne_ours:
            self._check_failsafes(t_s, inp, d)
        getattr(self, f"_{self.phase.value}")(t_s, inp, d)
        if self.failsafe is not Failsafe.NONE and airborne_ours:
            self._failsafe_control(t_s, inp, d)
        return d

    def _left_offboard(self, inp: Inputs) -> bool:
        """Someone else took the vehicle: OFFBOARD was on, is off, and we did not ask."""
        if inp.fc_mode == "offboard":
            self._seen_offboard, self._resume = True, False
            return False
        ours = self._resume or self.failsafe in (Failsafe.HOLD, Failsafe.LAND,
                                                 Failsafe.LINK_LOST)
        return self._seen_offboard and not ours

    def _enter(self, t_s: float, phase: Phase) -> None:
        self.phase, self._since_s = phase, t_s
        self._requested = set()

    def _request(self, d: Decision, request: tuple) -> None:
        if request not in self._requested:
            self._requested.add(request)
            d.requests.append(request)

    def retry(self, request: tuple) -> None:
        """A request failed (denied, or no ack): allow it again."""
        self._requested.discard(request)

    # --------------------------------------------------------------- phases
    def _idle(self, t_s: float, inp: Inputs, d: Decision) -> None:
        d.control = Control.NONE

    def _starting(self, t_s: float, inp: Inputs, d: Decision) -> None:
        if inp.x is None or inp.odometry_age_s > self.f.odometry_timeout_s:
            d.control = Control.NONE
            return
        if self.hold_W_m is None:
            self.hold_W_m = inp.x[0:3] + [0.0, 0.0, self.m.takeoff_height_m]
        d.control, d.hold_W_m = Control.HOLD_POINT, self.hold_W_m
        if t_s - self._since_s < STREAM_BEFORE_OFFBOARD_S:
            return
        if inp.fc_mode != "offboard":
            self._request(d, ("mode", "offboard"))
        elif not inp.armed:
            self._request(d, ("arm", True))
        else:
            self._enter(t_s, Phase.TAKEOFF)
            d.events.append("armed in offboard: taking off")

    def _takeoff(self, t_s: float, inp: Inputs, d: Decision) -> None:
        d.control, d.hold_W_m = Control.HOLD_POINT, self.hold_W_m
        if inp.x is not None and abs(inp.x[2] - self.hold_W_m[2]) < TAKEOFF_TOLERANCE_M:
            self._enter(t_s, Phase.FLYING)
            self.goal_changed = True
            d.events.append("take-off done: flying to the goal")

    def _flying(self, t_s: float, inp: Inputs, d: Decision) -> None:
        d.control = Control.AUTONOMY
        if self._resume:
            self._request(d, ("mode", "offboard"))
        if inp.x is not None and self.goal_W_m is not None and \
                np.linalg.norm(inp.x[0:3] - self.goal_W_m) < self.m.arrival_radius_m and \
                np.linalg.norm(inp.x[3:6]) < ARRIVAL_SPEED_MPS:
            self._enter(t_s, Phase.ARRIVED)
            d.events.append("arrived at the goal")

    def _arrived(self, t_s: float, inp: Inputs, d: Decision) -> None:
        d.control = Control.AUTONOMY

    def _landing(self, t_s: float, inp: Inputs, d: Decision) -> None:
        if inp.fc_mode != "land":
            self._request(d, ("mode", "land"))
            d.control = Control.LEVEL_HOVER if inp.odometry_age_s > \
                self.f.odometry_timeout_s else Control.HOLD_POINT
            if self.hold_W_m is None and inp.x is not None:
                self.hold_W_m = inp.x[0:3].copy()
            d.hold_W_m = self.hold_W_m
        if inp.landed and not inp.armed:
            self._enter(t_s, Phase.IDLE)
            self.hold_W_m = None
            d.events.append("landed and disarmed")

    # ------------------------------------------------------------ failsafes
    def _causes(self, inp: Inputs) -> list[tuple[str, Failsafe, Failsafe]]:
        """(cause, first level, level after HOVER) for each active cause."""
        out = []
        if inp.heartbeat_age_s > self.heartbeat_timeout_s:
            out.append(("link lost", Failsafe.LINK_LOST, Failsafe.LINK_LOST))
        if inp.odometry_age_s > self.f.odometry_timeout_s:
            out.append(("stale odometry", Failsafe.HOVER, Failsafe.LAND))
        if not inp.in_geofence:
            out.append(("geofence breach", Failsafe.HOLD, Failsafe.HOLD))
        if inp.solver_failures >= self.f.solver_failures:
            out.append(("MPC solver failures", Failsafe.HOVER, Failsafe.HOLD))
        if self.phase is Phase.FLYING and not inp.has_route and \
                inp.route_missing_s > self.f.no_route_s:
            out.append(("no route to the goal", Failsafe.HOVER, Failsafe.HOLD))
        return out

    def _check_failsafes(self, t_s: float, inp: Inputs, d: Decision) -> None:
        causes = self._causes(inp)
        if self.failsafe is Failsafe.LINK_LOST:
            if not any(c[1] is Failsafe.LINK_LOST for c in causes):
                self._clear_failsafe()
                d.events.append("link back")
            return
        if any(c[1] is Failsafe.LINK_LOST for c in causes):
            self._set_failsafe(t_s, Failsafe.LINK_LOST, "link lost", d)
            return
        if self.failsafe is Failsafe.NONE:
            if causes:
                cause, first, _ = causes[0]
                self._next_level = causes[0][2]
                self._set_failsafe(t_s, first, cause, d)
            return
        if self.failsafe is Failsafe.HOVER:
            if not causes:
                d.events.append(f"failsafe cleared ({self.cause})")
                self._clear_failsafe()
                return
            if t_s - self._fs_since_s >= self.f.hover_s:
                self._set_failsafe(t_s, self._next_level, self.cause, d)
        elif self.failsafe is Failsafe.HOLD and t_s - self._fs_since_s >= self.f.hold_s:
            self._set_failsafe(t_s, Failsafe.LAND, self.cause, d)

    def _set_failsafe(self, t_s: float, level: Failsafe, cause: str, d: Decision) -> None:
        self.failsafe, self.cause, self._fs_since_s = level, cause, t_s
        self._requested = set()
        d.events.append(f"failsafe {level.value}: {cause}")

    def _clear_failsafe(self) -> None:
        self.failsafe, self.cause, self._fs_hold = Failsafe.NONE, "", None

    def _failsafe_control(self, t_s: float, inp: Inputs, d: Decision) -> None:
        stale = inp.odometry_age_s > self.f.odometry_timeout_s
        if inp.x is not None and not stale and self._fs_hold is None:
            self._fs_hold = inp.x[0:3].copy()
        if self.failsafe in (Failsafe.HOVER, Failsafe.LINK_LOST):
            d.control = Control.LEVEL_HOVER if stale or self._fs_hold is None \
                else Control.HOLD_POINT
            d.hold_W_m = self._fs_hold
            return
        mode = "hold" if self.failsafe is Failsafe.HOLD else "land"
        if inp.fc_mode != mode:
            self._request(d, ("mode", mode))
            d.control = Control.LEVEL_HOVER if stale or self._fs_hold is None \
                else Control.HOLD_POINT           # keep streaming until the FC has it
            d.hold_W_m = self._fs_hold
        else:
            d.control = Control.NONE
        if mode == "land" and inp.landed and not inp.armed:
            self._enter(t_s, Phase.IDLE)
            d.events.append(f"landed in failsafe ({self.cause})")
            self._clear_failsafe()
