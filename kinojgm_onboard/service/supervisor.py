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
- geofence breach, battery low, take-off timeout: HOLD -> LAND;
- battery critical: LAND;
- no arrival within arrival_timeout_s: HOVER -> HOLD -> LAND;
- link loss: the service holds for ``link_lost_s`` (at once without a state), then stops
  streaming and asks, unheard, for the FC's HOLD, then LAND after ``hold_s``: a link dead
  one way still carries them; dead both ways, the FC's own offboard-loss failsafe acts
  (as when the service dies). Heard again, the vehicle stays in the HOLD failsafe. The
  open-loop hover is never flown longer than ``open_loop_max_s``.

The pilot always wins: once the flight controller is in a mode the service did not ask
for, or disarmed in the air, the service stands by (no stream, no requests) until a new
goal; while someone else flies it, goals are refused (``mission.goal_in_manual``). A mode
or arm request the flight controller refuses is retried with doubling back-off, at most
``mission.request_attempts`` times, then given up.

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
REQUEST_PENDING_S = 5.0            # a mode asked for this recently is ours when it comes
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


_SEVERITY = {Failsafe.NONE: 0, Failsafe.HOVER: 1, Failsafe.HOLD: 2, Failsafe.LAND: 3,
             Failsafe.LINK_LOST: 4}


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
    battery_pct: Optional[float] = None     # remaining, None: unknown
    battery_V: Optional[float] = None
    fc_silent_s: float = 0.0                # since the newest message of any kind from the FC


@dataclass
class NoRouteTimer:
    """How long a goal has gone without a route (Inputs.route_missing_s), which the
    no-route failsafe compares with failsafe.no_route_s. The service and bench flights run
    this one timer, so a benchmark says when the service would have escalated."""

    since_s: Optional[float] = None

    def update(self, t_s: float, missing: bool) -> float:
        """Seconds the route has been missing at t_s (0 while it is not)."""
        if not missing:
            self.since_s = None
            return 0.0
        if self.since_s is None:
            self.since_s = t_s
        return t_s - self.since_s


@dataclass
class Decision:
    control: Control
    hold_W_m: Optional[np.ndarray] = None
    requests: list = field(default_factory=list)     # ("mode", name) or ("arm", bool)
    events: list = field(default_factory=list)       # texts for the log and STATUSTEXT
    # the stream stops now: send a level hover last, which the flight controller flies
    # until its offboard-loss timeout runs out (PX4 holds the last setpoint that long)
    hand_over: bool = False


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
        self._takeoff_from: Optional[np.ndarray] = None     # where the take-off started
        self._since_s = 0.0                 # of the phase / failsafe level
        self._fs_since_s = 0.0
        self._requested: set = set()        # requests made in this phase
        self.goal_changed = False           # read and cleared by the service
        self.land_requested = False
        self._fs_hold: Optional[np.ndarray] = None     # where a failsafe hover holds
        self._next_level = Failsafe.HOLD               # after HOVER, for this cause
        self._seen_offboard = False                    # OFFBOARD since this take-off
        self._resume = False                           # re-entering OFFBOARD after a HOLD
        self._our_modes: dict = {}          # mode -> when asked for (since last OFFBOARD)
        self._refusals: dict = {}           # request -> times refused (since the last goal)
        self._retry_at: dict = {}           # request -> earliest time to ask again
        self._given_up: set = set()
        self._goal_t_s = 0.0
        self._open_loop_since: Optional[float] = None
        self._streaming_stopped = False     # link lost / open loop too long: FC flies
        self._handed_over_s = 0.0           # when the stream stopped
        self.pilot_flying = False           # someone else flies it (for goals, telemetry)
        self._last: Optional[Inputs] = None
        self._t_now = 0.0

    # ------------------------------------------------------------ operator
    def set_goal(self, t_s: float, goal_W_m: np.ndarray) -> str:
        """A new (authenticated) goal; returns what happens to it ('refused: ...' when it is
        not taken)."""
        last = self._last
        if last is not None and self.phase is Phase.IDLE and last.armed and not last.landed \
                and not self.m.goal_in_manual:
            return f"refused: the pilot flies ({last.fc_mode})"
        battery = self._battery_level(last) if last is not None else None
        if battery is not None:
            return f"refused: {battery[0]}"
        self.pilot_flying = False
        self._refusals, self._retry_at, self._given_up = {}, {}, set()
        self._goal_t_s = t_s
        self._streaming_stopped = False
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
            self.hold_W_m = self._takeoff_from = None
            self._seen_offboard = False
            self._our_modes = {}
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
        self._last, self._t_now = inp, t_s
        if self.land_requested:
            self.land_requested = False
            if self.phase is not Phase.IDLE:
                self._enter(t_s, Phase.LANDING)
                d.events.append("landing (operator)")
        if self.phase is Phase.IDLE and self.pilot_flying and (inp.landed or not inp.armed):
            self.pilot_flying = False
        airborne_ours = self.phase in (Phase.TAKEOFF, Phase.FLYING, Phase.ARRIVED,
                                       Phase.LANDING)
        taken = self._taken_over(inp) if airborne_ours else None
        if taken:
            d.events.append(f"standing by: {taken}")       # STATUSTEXT keeps 50 characters
            self._enter(t_s, Phase.IDLE)
            self._clear_failsafe()
            self.pilot_flying = inp.armed
            return d
        airborne_ours = airborne_ours and self.phase is not Phase.LANDING
        if airborne_ours:
            self._check_failsafes(t_s, inp, d)
        getattr(self, f"_{self.phase.value}")(t_s, inp, d)
        if self.failsafe is not Failsafe.NONE and airborne_ours:
            self._failsafe_control(t_s, inp, d)
        self._bound_open_loop(t_s, d)
        return d

    def _taken_over(self, inp: Inputs) -> str:
        """Why someone else has the vehicle ('' when nobody has): it was disarmed in the air,
        or the flight controller is in a mode the service did not ask for (a pilot's
        switch, or its own failsafe). While the link is lost the FC's state is not known."""
        if self.failsafe is Failsafe.LINK_LOST or self._link_lost(inp):
            return ""
        if not inp.armed:
            # on the ground, the disarm that ends a landing (the FC may switch modes after
            # it): the phase's own handler finishes there
            return "disarmed in the air" if not inp.landed and \
                self.phase is not Phase.LANDING else ""
        if inp.fc_mode == "offboard":
            self._seen_offboard, self._resume = True, False
            # a request still on its way keeps counting as ours; older ones do not
            self._our_modes = {m: t for m, t in self._our_modes.items()
                               if self._t_now - t < REQUEST_PENDING_S}
            return ""
        if self._seen_offboard and inp.fc_mode not in self._our_modes:
            return f"FC in {inp.fc_mode}, not asked for"
        return ""

    def _bound_open_loop(self, t_s: float, d: Decision) -> None:
        """The open-loop hover at most open_loop_max_s at a time, and no stream at all once
        the service has handed the vehicle to the FC's failsafe."""
        if self._streaming_stopped:
            d.control = Control.NONE
            return
        if d.control is not Control.LEVEL_HOVER:
            self._open_loop_since = None
            return
        if self._open_loop_since is None:
            self._open_loop_since = t_s
        elif t_s - self._open_loop_since > self.f.open_loop_max_s:
            self._stop_streaming(d, f"open loop for {self.f.open_loop_max_s:g} s")

    def _stop_streaming(self, d: Decision, why: str) -> None:
        self._streaming_stopped, self._handed_over_s = True, self._t_now
        d.control, d.hand_over = Control.NONE, True
        d.events.append(f"failsafe: {why}: setpoints stopped, the flight controller flies")

    def _enter(self, t_s: float, phase: Phase) -> None:
        self.phase, self._since_s = phase, t_s
        self._requested = set()

    def _request(self, d: Decision, request: tuple) -> None:
        if request in self._requested or request in self._given_up or \
                self._t_now < self._retry_at.get(request, -np.inf):
            return
        self._requested.add(request)
        if request[0] == "mode":
            self._our_modes[request[1]] = self._t_now
        d.requests.append(request)

    def retry(self, t_s: float, request: tuple) -> Optional[str]:
        """A request failed (refused, or no ack): allow it again after a doubling back-off;
        returns an event text when it is given up."""
        self._requested.discard(request)
        n = self._refusals.get(request, 0) + 1
        self._refusals[request] = n
        if n >= self.m.request_attempts:
            self._given_up.add(request)
            text = f"{request[0]} {request[1]} refused {n} times: given up"
            if self.phase is Phase.STARTING:
                self._enter(t_s, Phase.IDLE)
                text += "; not taking off"
            return text
        self._retry_at[request] = t_s + self.m.request_backoff_s * 2 ** (n - 1)
        return None

    # --------------------------------------------------------------- phases
    def _idle(self, t_s: float, inp: Inputs, d: Decision) -> None:
        d.control = Control.NONE

    def _starting(self, t_s: float, inp: Inputs, d: Decision) -> None:
        if inp.x is None or inp.odometry_age_s > self.f.odometry_timeout_s:
            d.control = Control.NONE
            return
        if self._takeoff_from is None:
            self._takeoff_from = inp.x[0:3].copy()
        # stream a hold where the vehicle stands: the setpoint at arming is the thrust
        # that keeps it there, not the climb
        self.hold_W_m = self._takeoff_from.copy()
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
        """Climb along a ramp: the hold point rises at takeoff_speed_mps to the take-off
        height, and the take-off is done once the vehicle is near its top."""
        h = self.m.takeoff_height_m
        rise = min(h, self.m.takeoff_speed_mps * (t_s - self._since_s))
        self.hold_W_m = self._takeoff_from + [0.0, 0.0, rise]
        d.control, d.hold_W_m = Control.HOLD_POINT, self.hold_W_m
        top = self._takeoff_from[2] + h
        if inp.x is not None and rise >= h and abs(inp.x[2] - top) < TAKEOFF_TOLERANCE_M:
            self._enter(t_s, Phase.FLYING)
            self._takeoff_from = None
            # the take-off point is no hold once the vehicle flies on: a landing asked for
            # later holds where the vehicle then is (a stale one flew it back, unguarded by
            # any route or corridor, until the FC switched to LAND)
            self.hold_W_m = None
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
        if inp.landed and not inp.armed:
            # first: the FC may leave LAND once disarmed, and the hold asked of it then
            # was streamed to the vehicle on the ground (0.9 thrust, the README flight)
            self._enter(t_s, Phase.IDLE)
            self.hold_W_m = None
            d.events.append("landed and disarmed")
            return
        if inp.fc_mode != "land":
            self._request(d, ("mode", "land"))
            d.control = Control.LEVEL_HOVER if inp.odometry_age_s > \
                self.f.odometry_timeout_s else Control.HOLD_POINT
            if self.hold_W_m is None and inp.x is not None:
                self.hold_W_m = inp.x[0:3].copy()
            d.hold_W_m = self.hold_W_m

    # ------------------------------------------------------------ failsafes
    def _link_lost(self, inp: Inputs) -> bool:
        return inp.heartbeat_age_s > self.heartbeat_timeout_s or \
            inp.fc_silent_s > self.f.link_silence_s

    def _battery_level(self, inp: Inputs) -> Optional[tuple[str, Failsafe]]:
        """('battery ...', level) when the battery is at a threshold; None otherwise."""
        f, pct, volts = self.f, inp.battery_pct, inp.battery_V
        if (pct is not None and pct <= f.battery_land_pct) or \
                (volts is not None and f.battery_land_V is not None and volts <= f.battery_land_V):
            return "battery critical", Failsafe.LAND
        if (pct is not None and pct <= f.battery_hold_pct) or \
                (volts is not None and f.battery_hold_V is not None and volts <= f.battery_hold_V):
            return "battery low", Failsafe.HOLD
        return None

    def _causes(self, t_s: float, inp: Inputs) -> list[tuple[str, Failsafe, Failsafe]]:
        """(cause, first level, level after HOVER) for each active cause."""
        out = []
        if self._link_lost(inp):
            out.append(("link lost", Failsafe.LINK_LOST, Failsafe.LINK_LOST))
        if inp.odometry_age_s > self.f.odometry_timeout_s:
            out.append(("stale odometry", Failsafe.HOVER, Failsafe.LAND))
        battery = self._battery_level(inp)
        if battery is not None:
            out.append((battery[0], battery[1], battery[1]))
        if not inp.in_geofence:
            out.append(("geofence breach", Failsafe.HOLD, Failsafe.HOLD))
        if self.phase is Phase.TAKEOFF and t_s - self._since_s > self.f.takeoff_timeout_s:
            out.append(("take-off timeout", Failsafe.HOLD, Failsafe.HOLD))
        if self.phase is Phase.FLYING and t_s - self._goal_t_s > self.f.arrival_timeout_s:
            out.append(("arrival timeout", Failsafe.HOVER, Failsafe.HOLD))
        if inp.solver_failures >= self.f.solver_failures:
            out.append(("MPC solver failures", Failsafe.HOVER, Failsafe.HOLD))
        if self.phase is Phase.FLYING and not inp.has_route and \
                inp.route_missing_s > self.f.no_route_s:
            out.append(("no route to the goal", Failsafe.HOVER, Failsafe.HOLD))
        return out

    def _check_failsafes(self, t_s: float, inp: Inputs, d: Decision) -> None:
        causes = self._causes(t_s, inp)
        if self.failsafe is Failsafe.LINK_LOST:
            if not any(c[1] is Failsafe.LINK_LOST for c in causes):
                self._link_back(t_s, d)
                return
            if not self._streaming_stopped and (
                    t_s - self._fs_since_s > self.f.link_lost_s or
                    inp.odometry_age_s > self.f.odometry_timeout_s):
                # with no state to hold on, the FC's own failsafe (its own estimator) flies
                # better than an open-loop hover: hand over at once
                self._stop_streaming(d, "link lost")
            if self._streaming_stopped:
                self._ask_unheard(t_s, d)
            return
        if any(c[1] is Failsafe.LINK_LOST for c in causes):
            self._set_failsafe(t_s, Failsafe.LINK_LOST, "link lost", d)
            if inp.odometry_age_s > self.f.odometry_timeout_s:
                self._stop_streaming(d, "link lost")      # nothing to hold on with
                self._ask_unheard(t_s, d)
            return
        if self.failsafe is Failsafe.NONE:
            if causes:
                cause, first, _ = causes[0]
                self._next_level = causes[0][2]
                self._set_failsafe(t_s, first, cause, d)
            return
        worst = max((c for c in causes), key=lambda c: _SEVERITY[c[1]], default=None)
        if worst is not None and _SEVERITY[worst[1]] > _SEVERITY[self.failsafe]:
            self._next_level = worst[2]
            self._set_failsafe(t_s, worst[1], worst[0], d)     # e.g. battery critical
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

    def _ask_unheard(self, t_s: float, d: Decision) -> None:
        """A link dead one way may still carry commands: ask the FC for its HOLD at once,
        then LAND after failsafe.hold_s (the HOLD -> LAND escalation, unacknowledged). Its
        own offboard-loss failsafe acts only COM_OF_LOSS_T later, on the last setpoint
        flown open loop: on a hover thrust estimated 10 % high, that climbed up to 2.9 m in
        loop-back runs (6.7 m in a CI run). A link dead both ways loses nothing by it."""
        mode = "hold" if t_s - self._handed_over_s < self.f.hold_s else "land"
        self._request(d, ("mode", mode))

    def _link_back(self, t_s: float, d: Decision) -> None:
        """Heard again. Before the hand-over, the service flies on. After it, the vehicle
        stays handed over: the HOLD failsafe (LAND once asked for), which a new goal
        resumes from; requests that went unanswered while deaf count for nothing."""
        d.events.append("link back")
        if not self._streaming_stopped:
            self._clear_failsafe()
            return
        asked_land = ("mode", "land") in self._requested or \
            ("mode", "land") in self._refusals
        for request in (("mode", "hold"), ("mode", "land")):
            self._refusals.pop(request, None)
            self._retry_at.pop(request, None)
            self._given_up.discard(request)
        self._set_failsafe(t_s, Failsafe.LAND if asked_land else Failsafe.HOLD, "link lost", d)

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
