"""The local planner of Fig. 2 (after FASTER): whole, safe and committed routes.

From the global route and the vehicle's progress along it (point A):
- the whole route A -> G' runs to where the global route leaves the sliding window (or
  to the goal G when it is inside);
- the safe route A -> S is its prefix that keeps its clearance in the map and whose
  every point has its clearance (the body and the margin across, the body up and down:
  the camera's vertical view cannot see the margin below the route near the vehicle) in
  space the camera has observed, or in the ball the vehicle is in now (ObservedSpace;
  the route search itself counts unobserved space as free). A pillar face nobody saw is
  not in the map, so the margin holds against it only where the margin, too, was seen:
  with the body's ball alone, a sensed Table II flight's safe route passed 0.09 m from a
  pillar whose two faces towards it the camera never saw, and the vehicle 0.06 m
  (docs/notes.md, 2026-12-25);
- the committed route A -> H is the prefix of the safe route from whose end the vehicle
  can still stop inside the safe route (braking distance v^2 / (2 a_max)), capped at
  twice the MPC horizon. Replans start from H where planning.replan_start is
  committed_end, else replan_lead_s ahead of the vehicle (autonomy.py).
Replanning is asked for when the map changes under the whole route, when the vehicle
deviates from the route by more than ``max_deviation_m``, or when the committed route
has shrunk to nothing while the goal is not reached. Where S is where unobserved space
begins and the route at A could no longer stop ``stop_margin_m`` before S (braking at
``brake_fraction`` of max_acc after ``reaction_s``), the reason is "unobserved space
ahead": the caller stops along the route at ``brake_mps2`` (FASTER's fallback to its
safe trajectory), since a search in a map that counts unobserved space as free would
find the same route again.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from kinojgm_onboard.mapping.observed_space import ObservedSpace
from kinojgm_onboard.mapping.voxel_map import VoxelMap
from kinojgm_onboard.planning.route import KinoRoute


@dataclass(frozen=True)
class RouteSlice:
    """A piece of the global route: route-relative times (n,) and states (n, 3)."""

    t_s: np.ndarray
    p_W_m: np.ndarray
    v_W_mps: np.ndarray

    @property
    def empty(self) -> bool:
        return len(self.t_s) < 2


@dataclass(frozen=True)
class SafeEnd:
    """Where the safe route ends short of the whole route (point S of Fig. 2): the plane
    through its last safe sample, facing the first unsafe one. The MPC's corridor keeps
    the stages past S behind it (autonomy.py), so a prediction never leaves the safe
    route, whether the map closed the route ahead or unobserved space begins there."""

    t_s: float              # route time of the last safe sample
    p_W_m: np.ndarray       # (3,) that sample
    n_W: np.ndarray         # (3,) unit normal, along the route, towards the unsafe part

    def halfspace(self) -> tuple[np.ndarray, float]:
        """(a (3,), b): the side of S the vehicle may be on, a . p <= b."""
        return self.n_W, float(self.n_W @ self.p_W_m)


@dataclass(frozen=True)
class LocalPlan:
    whole_route: RouteSlice
    safe_route: RouteSlice
    committed_route: RouteSlice
    replan_reason: Optional[str]     # None while the global route is still good
    unobserved_W_m: Optional[np.ndarray] = None   # (3,) where the route enters unobserved
                                                  # space, when that ends the safe route
    safe_end: Optional[SafeEnd] = None            # S, where it ends before the whole route


class LocalPlanner:
    """Slices a global KinoRoute into whole / safe / committed routes each tick."""

    def __init__(self, clearance_m: float, max_acc_mps2: float, horizon_s: float = 1.0,
                 max_deviation_m: float = 1.0, sample_dt_s: float = 0.05,
                 brake_fraction: float = 0.75, reaction_s: float = 0.3,
                 seen_radius_m: Optional[float] = None, stop_margin_m: float = 0.3,
                 seen_half_height_m: Optional[float] = None) -> None:
        self.clearance_m = clearance_m
        # the spheroid about each route point that must lie in observed space
        self.seen_radius_m = clearance_m if seen_radius_m is None else seen_radius_m
        self.seen_half_height_m = seen_half_height_m
        self.max_acc = max_acc_mps2
        self.brake_mps2 = brake_fraction * max_acc_mps2   # the stop it plans for
        self.reaction_s = reaction_s
        self.stop_margin_m = stop_margin_m
        self.horizon_s = horizon_s
        self.max_deviation_m = max_deviation_m
        self.dt = sample_dt_s

    def stop_distance_m(self, speed_mps: float) -> float:
        """The stop rule: the way a stop from this speed needs (a reaction, braking at
        brake_mps2, the stop margin). Unobserved space closer than that is too close."""
        return speed_mps ** 2 / (2 * self.brake_mps2) + speed_mps * self.reaction_s + \
            self.stop_margin_m

    def stoppable_speed_mps(self, distance_m: float, delay_s: float = 0.0) -> float:
        """The inverse of stop_distance_m: the speed whose stop needs distance_m, after
        flying delay_s more first (a camera frame's period: till the next frame, the
        seen space ahead shrinks by the way flown)."""
        room = max(0.0, distance_m - self.stop_margin_m)
        b, r = self.brake_mps2, self.reaction_s + delay_s
        return b * (-r + float(np.sqrt(r * r + 2.0 * room / b)))

    def progress(self, route: KinoRoute, p_W_m: np.ndarray) -> tuple[float, float]:
        """(route time of the sample closest to p, its distance)."""
        t, p, _, _ = route.sample(self.dt)
        d = np.linalg.norm(p - p_W_m, axis=1)
        k = int(np.argmin(d))
        return float(t[k]), float(d[k])

    def step(self, route: KinoRoute, p_W_m: np.ndarray, vmap: VoxelMap,
             observed: Optional[ObservedSpace] = None) -> LocalPlan:
        """The three routes from the vehicle at p (3,); ``observed`` is the space the
        camera has seen (None: everything in the map is known)."""
        p_W_m = np.asarray(p_W_m, float)
        t_a, deviation = self.progress(route, p_W_m)
        t = np.arange(t_a, route.duration_s, self.dt)
        t = np.append(t, route.duration_s)
        p, v, _ = route.state_at(t)
        inside = vmap.inside(p)
        n_whole = int(np.argmin(inside)) if not np.all(inside) else len(t)   # up to G'
        whole = RouteSlice(t[:n_whole], p[:n_whole], v[:n_whole])
        # the search keeps the clearance at its own check points; allow one voxel of
        # discretisation between those and these samples before calling the route blocked
        clear = vmap.clearance(whole.p_W_m) >= self.clearance_m - vmap.resolution_m
        # the clearance ball must pass through seen space, not only the centre; the one
        # the vehicle is in now counts as seen (staying in it is no safer than leaving)
        seen = observed.seen(whole.p_W_m, self.seen_radius_m,
                             free_ball=(p_W_m, self.seen_radius_m),
                             half_height_m=self.seen_half_height_m) \
            if observed is not None and n_whole else np.ones(n_whole, bool)
        good = clear & seen
        n_safe = int(np.argmin(good)) if not np.all(good) else n_whole        # up to S
        safe = RouteSlice(t[:n_safe], p[:n_safe], v[:n_safe])
        # H: the last point from which braking at max_acc still stops before S
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(safe.p_W_m, axis=0),
                                                               axis=1))]) if n_safe else \
            np.zeros(0)
        n_commit = 0
        if n_safe:
            left = arc[-1] - arc
            speed = np.linalg.norm(safe.v_W_mps, axis=1)
            stoppable = left >= speed ** 2 / (2 * self.max_acc)
            within = safe.t_s - safe.t_s[0] <= self.horizon_s
            ok = stoppable & within
            n_commit = int(np.argmin(ok)) if not np.all(ok) else n_safe
            if safe.t_s[-1] >= route.duration_s - 1e-9:   # S is the goal: commit to it all
                n_commit = max(n_commit, int(np.sum(within)))
        committed = RouteSlice(t[:n_commit], p[:n_commit], v[:n_commit])
        safe_end = None
        if 0 < n_safe < n_whole:
            step = whole.p_W_m[n_safe] - whole.p_W_m[n_safe - 1]
            length = float(np.linalg.norm(step))
            if length > 1e-6:
                safe_end = SafeEnd(float(whole.t_s[n_safe - 1]),
                                   whole.p_W_m[n_safe - 1].copy(), step / length)
        reason = None
        ends_unseen = n_safe < n_whole and not seen[n_safe]    # S: unobserved space begins
        unobserved = whole.p_W_m[n_safe].copy() if ends_unseen else None
        too_close = False                     # to stop before S, braking after a reaction
        if ends_unseen:
            speed = float(np.linalg.norm(v[0]))
            to_s = arc[-1] if n_safe else 0.0
            too_close = to_s < self.stop_distance_m(speed)
        if deviation > self.max_deviation_m:
            reason = f"vehicle {deviation:.2f} m off the route"
        elif not np.all(clear):
            reason = "the map changed under the route"
        elif too_close:
            reason = "unobserved space ahead"
        elif committed.empty and t_a < route.duration_s - self.dt:
            reason = "no committed route left"
        return LocalPlan(whole, safe, committed, reason, unobserved, safe_end)
