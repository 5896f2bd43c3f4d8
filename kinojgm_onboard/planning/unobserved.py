"""What the core does about space its camera has not observed: stop, look, back off.

A sans-IO, clock-free state machine (the times are arguments), in the supervisor's style.
It decides *when*; the core (autonomy.py) decides *where*, from the map.

GO (routes fly as found)
 -> STOPPING: the route runs into unobserved space too close to stop before it (FASTER's
    rule, the local planner's ``unobserved space ahead``): brake along the route, the
    camera turned to where the unobserved part begins;
 -> LOOKING: a route found from the held vehicle starts into unobserved space: it is not
    flown (it would stop again within a tick, a little farther on each time); the vehicle
    holds and looks along it;
 -> BACKING_OFF: after ``UNSEEN_LOOKS`` such refusals in a row (what the camera cannot see
    from here: below its vertical view, beside it), or too close to an obstacle to start
    a search, the vehicle holds a point away from it for ``ESCAPE_S`` first, then searches;
 -> TURNING: no way back is both seen and clear (a vehicle that took off facing the
    forest never saw behind it): it turns its camera along the first clear way for
    ``TURN_S``, then searches, and the next back-off finds that way seen;
 -> GO again when a route is taken.

Once per goal, at its first search, the ball of ``NEAR_FIELD_M`` around the vehicle
counts as seen: the frustum misses it and no earlier frame saw it from farther back.
Only once, since marking the space around the vehicle as it moves would let it creep on
into space nobody saw.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Optional

import numpy as np

UNSEEN_LOOKS = 2              # refused routes in a row before backing off to look
ESCAPE_S = 1.0                # time given to a back-off before the next search
NEAR_FIELD_M = 0.6            # see the module's docstring
TURN_S = 2.0                  # time to turn the camera along a way back before searching


class Look(enum.Enum):
    GO = "go"
    STOPPING = "stopping"
    LOOKING = "looking"
    BACKING_OFF = "backing_off"
    TURNING = "turning"


@dataclass
class LookBeforeGoing:
    """The state machine; one per core. ``look_at_W`` (3,) is where the camera turns while
    stopped or held, ``since_s`` since when searches have found routes only to hold them
    back (the service counts that as progress, not as a failure)."""

    mode: Look = Look.GO
    look_at_W: Optional[np.ndarray] = None
    stop_route: Optional[object] = None       # the KinoRoute of the current stop
    refusals: int = 0
    since_s: Optional[float] = None
    hold_until_s: float = -np.inf             # backing off or turning: no search before
    near_field_pending: bool = False

    # ----------------------------------------------------------------- events
    def new_goal(self) -> None:
        """A new goal: start afresh, with the near field still to be marked."""
        self.mode, self.look_at_W, self.stop_route = Look.GO, None, None
        self.refusals, self.since_s, self.hold_until_s = 0, None, -np.inf
        self.near_field_pending = True

    def held(self) -> None:
        """The goal was dropped for a hold: nothing to look at any more."""
        self.mode, self.look_at_W = Look.GO, None

    def take_near_field(self) -> bool:
        """Whether this (first) search marks the near field as seen; True once per goal."""
        pending, self.near_field_pending = self.near_field_pending, False
        return pending

    def unobserved_ahead(self, route: object, look_at_W: np.ndarray) -> bool:
        """The flown route runs into unobserved space beginning at look_at_W (3,): whether
        to start a stop now (False while already stopping on it)."""
        self.look_at_W = np.asarray(look_at_W, float)
        if route is self.stop_route and route is not None:
            return False
        self.mode = Look.STOPPING
        return True

    def stopping_on(self, stop_route: Optional[object]) -> None:
        """The stop the core installed (None: it holds where it is instead)."""
        self.stop_route = stop_route

    def refused(self, t_s: float, look_at_W: np.ndarray) -> bool:
        """A route found from the held vehicle starts into unobserved space at look_at_W
        (3,): hold and look. True when it is time to back off instead (UNSEEN_LOOKS in a
        row); the count starts again then."""
        self.mode, self.look_at_W = Look.LOOKING, np.asarray(look_at_W, float)
        self.refusals += 1
        if self.since_s is None:
            self.since_s = t_s
        if self.refusals >= UNSEEN_LOOKS:
            self.refusals = 0
            return True
        return False

    def back_off(self, t_s: float) -> float:
        """The core holds a point away first (to look from farther, or off an obstacle):
        no search before the time returned."""
        self.mode = Look.BACKING_OFF
        self.hold_until_s = t_s + ESCAPE_S
        return self.hold_until_s

    def turn_to_look(self, t_s: float, look_at_W: np.ndarray) -> float:
        """No way back is seen and clear: turn the camera to look_at_W (3,) along a clear
        one; no search before the time returned."""
        self.mode, self.look_at_W = Look.TURNING, np.asarray(look_at_W, float)
        self.hold_until_s = t_s + TURN_S
        return self.hold_until_s

    def searched(self, found: bool) -> None:
        """A search that was not refused for unobserved space ended, with a route or not.
        Only a route ends the looking: a failed search is no progress either. (Reset by
        one, the look window started again at each refusal, the service's no-route timer
        at each failure, and a vehicle held in a pocket its camera never saw hovered until
        its battery ran low: held-out case 900009.)"""
        if found:
            self.refusals, self.since_s = 0, None

    def route_taken(self) -> None:
        """A route is flown: nothing is held back or looked at any more."""
        self.mode, self.look_at_W = Look.GO, None

    def back_off_ended_without_route(self, t_s: float) -> bool:
        """A search from the vehicle found nothing: whether a back-off still holds its
        point (then the old route and its stop are dropped, and the hold point flies)."""
        if self.backing_off(t_s):
            self.stop_route = None
            return True
        return False

    # ---------------------------------------------------------------- queries
    def backing_off(self, t_s: float) -> bool:
        return self.hold_until_s > t_s

    def look_target(self, route: Optional[object]) -> Optional[np.ndarray]:
        """Where the reference's yaw turns: at the unobserved space while held (route
        None) or stopping on the stop route; None while a route flies."""
        if route is None or route is self.stop_route:
            return self.look_at_W
        return None
