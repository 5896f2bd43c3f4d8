"""Kino-JSS: Kinodynamic Jump Space Search (the paper's Algorithms 1-3).

Algorithm 1, the best-first loop, is shared with Kino-RS (search.py). The expansion,
KinoJSSRecursion (Alg. 2) with JSSMotion (Alg. 3), is search_kernel.expand_jss; this
module sets it up. The choices the paper leaves open:

- JSSMotion (Alg. 3, lines 1-5): a small pyramid of accelerations (Fig. 4) around the
  node's heading (the velocity, or the goal direction at rest); its nine edges are the
  heading tilted by +-pyramid_half_angle_deg towards two lateral axes and scaled to the
  pyramid's magnitude in the infinity norm. Coasting and braking against the velocity
  close the set. E_fcor = E_f + N(0, force_noise) (line 1). Two ways for it to enter
  (``disturbance``; docs/benchmarks/disturbance.md has both measured):
  - paper (line 3): the motion set is thrust inputs u and the route flies
    a = u + E_fcor. Each edge d is the thrust that gives the route the acceleration s d
    under the estimate E_f, s as large as the pyramid's magnitude and the thrust's
    authority (thrust_acc_mps2, per axis, on u) allow: downwind s is the full magnitude,
    upwind it shrinks, or the edge is gone where the wind overpowers the thrust. Coasting
    is u = 0 (the route drifts with the wind, a = E_fcor), and a hold, u = -E_f, keeps the
    velocity. checkFea bounds the route's a (max_acc), v, and u (thrust_acc_mps2). So the
    route is what a vehicle with that thrust can fly under that wind: flown under a
    2 m/s^2 crosswind with 3 m/s^2 of thrust, routes planned calm came off their line
    and into pillars in 16 of 20 forests, routes planned with the wind in none. (As first
    built, the pyramid was laid out in u around the heading and shifted by E_f: under a
    2 m/s^2 crosswind no motion could turn upwind, and the search ran out of budget in
    20 of 20 forests.)
  - cost_only (the default): the pyramid is the route's own acceleration, u = a - E_fcor,
    and E_f enters only the edge cost; the route is the same under any wind whose thrust
    the vehicle has to spare.
  Inside the pyramid, a second at half magnitude with the three
  horizontal tilts only gives the search gentler accelerations: on 20 Table I cases per
  density, the paper's single pyramid gave control costs 7-10 % above Kino-RS's, the full
  nested pyramid (nine more motions) costs below Kino-RS's at about twice the search
  time, and these three keep the costs below Kino-RS's at 1.4-1.6x the single pyramid's
  time. The search runs first with the pyramid's horizontal tilts only (flat_first) and
  again with the vertical ones where that search's open set runs empty. In the pillar
  forests the vertical tilts made routes climb and sink for nothing, and the GP (trained
  on level flights) tracked them poorly: on one Table II flight the mean error was 0.065 m
  with them and 0.019 m without; on 20 Table I cases per density the flat search took
  12.0 / 3.8 / 2.6 ms against 31 ms at 499 pillars with a 0.05 vertical scale, but left 2
  of 20 starts at 499 pillars boxed in, which the second search frees. Among floating
  blocks the flat search goes round what it could climb over; flat_first_min_full_height
  (off by default) searches with the vertical tilts from the start on such maps. The flat
  search's pyramid is level (about the horizontal velocity), and every motion's vertical part
  steers to the glide slope to the goal's height: built about a sinking start's velocity,
  it kept sinking, and the route dived to the floor's clearance and back. checkFea bounds
  the route's own velocity and acceleration (per axis), as the tracker must follow them;
  the pyramid's magnitude is max_acc less 2.5 noise std.
- Jumping (Alg. 2, lines 3-6 and 18): each motion is propagated for max_tau steps
  without inserting anything in the open set. An axis whose next step would pass the
  velocity limit reaches the limit exactly and holds it; the other axes keep the motion
  (so a route at full speed still turns). (Coasting on all axes once any would pass the
  limit was measured first: a node at 2.1 m/s along x could never reach 3 m/s, and
  routes took 37 % longer than Kino-RS's on the Table I maps.) The edge cost counts the
  acceleration each step really applies. The jump inserts a node where an axis reaches its
  limit, so the search chooses afresh there (coast, turn, brake). It stops and
  inserts one node where checkOccupiedAround finds an obstacle within clearance +
  around_m of the node or of the points its next step coasts through (three ESDF
  lookups), or where its next step would collide, where its next step would enter
  shot_radius_m of the goal (the one-shot region: a node at speed one step inside it can
  be too close to stop by a cubic), or after jump_max_steps; it is dropped where an edge
  would collide, leave the map, exceed a limit (checkFea) or end in a closed voxel. The
  inner pyramids' gentler motions jump at most inner_jump_steps: at Fast-Planner's greedy
  heuristic weight a long gentle jump wins for the ground it covers, and routes then
  crept up to speed at half the acceleration.
- JSSNeighbor and posToMotion (Alg. 2 line 7, Alg. 3 lines 6-13): at a node inserted
  because of an obstacle, the forced neighbours are the free points of a cuboid around
  it (Fig. 3); each becomes the constant acceleration that reaches it in max_tau, kept
  when checkFea passes, and joins the node's motion set when the node is expanded. The
  cuboid is centred where the node would coast to in max_tau. A start near an obstacle
  carries forced neighbours too. Two layouts (neighbour_cuboid):
  - world (the default): world-aligned and sized to what the pyramid's magnitude
    reaches in max_tau (at most neighbour_offset_m), so every point is a feasible motion
    (+-that magnitude or 0 per axis, the corners of Kino-RS's input grid, braking while
    turning among them); the flat search keeps its horizontal ring of 8.
  - heading (as first built): in the node's heading frame, sized to what max_acc
    reaches. checkFea bounds the motions at the pyramid's magnitude, below max_acc, so
    every point with a heading-frame axis at +-1 has that axis past it: at a heading
    along a world axis all 26 points fail, at others most. Next to a pillar a node then
    has mostly the pyramid, coasting and braking, and routes brake almost to a stop
    where they must swerve. The world layout searches faster and finds routes shorter
    in time (docs/benchmarks/routes.md), and KinoJGM's sensed Table II flights are faster with it
    (docs/benchmarks/flights.md). It became the default once a held vehicle that cannot see the
    space its route starts into backs off to look (autonomy.py): before that, three of
    its forty sensed flights held there until their time ran out.

Edge cost (edge_cost: thrust): the thrust's energy. A route that ends at rest at the goal
spends int |a - E|^2 dt = int |a|^2 dt + |E|^2 T - 2 E . (v_end - v_start) on thrust, and
v_end = 0, so each step costs (|a|^2 + |E_fcor|^2 + w_time) tau: every second against
the wind costs |E|^2, and the heuristic's time weight is w_time + |E_f|^2. The step's
thrust term |m|^2 tau alone (as first built) left out the last term, what braking away
the speed the wind lent will cost: downwind speed looked free, the search drifted
downwind and braked back, and KinoJGM's known-map Table II flights took 18.02 / 18.71 s
against 16.70 / 16.69 s with the term, both at weight 4 (docs/benchmarks/flights.md;
docs/bench/flights_braking_term_lambda4.json).
edge_cost: kinematic prices the route's |a|^2 only, as Kino-RS does. The heuristic is
the OBVP's, weighted by lambda_heu.

Route duration (`bench routes`; docs/benchmarks/routes.md, for the figures): at Fast-Planner's
heuristic weight 5 with long inner jumps, Kino-JSS's routes took 23.8 / 18.0 / 17.3 s at
499 / 249 / 149 pillars against Kino-RS's 18.1 / 15.1 / 14.4 s (docs/bench/routes.json as
committed in 7400f03). Greedy at that weight, a jump that met a pillar braked more often
than it swerved, and the search preferred the gentle inner pyramid. The defaults now are
Kino-JSS's own weight (lambda_heu), checkOccupiedAround looking two expansions ahead
(around_lookahead_steps) and one-step inner jumps (inner_jump_steps). The weight is 2.5
since the braking term: at 4 KinoJGM's known-map Table II flights were slower than the
baselines' (docs/benchmarks/flights.md), at 2 the search took past Table I's 12 ms at 499 pillars
(docs/bench/routes_jss_lambda2.json).
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Optional

import numpy as np

from kinojgm_onboard.config import KinoJSSSettings, SearchSettings
from kinojgm_onboard.mapping.voxel_map import VoxelMap
from kinojgm_onboard.planning import search_kernel as K
from kinojgm_onboard.planning.search import (Expansion, GuideFields, SearchProblem,
                                             SearchResult, SearchStatus, retry_coarser,
                                             run_search)


class KinoJSS:
    """The paper's route planner; ``rng`` supplies the noise of Alg. 3 line 1."""

    name = "kino_jss"

    def __init__(self, settings: SearchSettings, jss: KinoJSSSettings, clearance_m: float,
                 rng: np.random.Generator) -> None:
        self.s, self.jss = settings, jss
        self.clearance_m = clearance_m
        t = np.tan(np.radians(jss.pyramid_half_angle_deg))
        tv = t * jss.vertical_tilt_scale
        tilts = np.array([(i * t, j * tv) for i in (-1, 0, 1) for j in (-1, 0, 1)])
        flat = np.array([(i * t, 0.0) for i in (-1, 0, 1)])
        # the pyramid's magnitude: max_acc less 2.5 noise std, so that a motion shifted
        # by the noise still passes checkFea
        jss_amax = max(0.5 * settings.max_acc_mps2,
                       settings.max_acc_mps2 - 2.5 * jss.force_noise_mps2)
        # Fig. 3 cuboid, centred where the node coasts to in max_tau: its 26 surface
        # points, world-aligned and scaled to what jss_amax reaches in max_tau, so that
        # every point is a feasible motion (posToMotion gives +-jss_amax or 0 per axis);
        # or, as first built, in the node's heading frame and scaled to max_acc's reach
        world = jss.neighbour_cuboid == "world"
        reach = 0.5 * (jss_amax if world else settings.max_acc_mps2) * settings.max_tau_s ** 2
        unit = np.array([(f, i, j) for f in (-1, 0, 1) for i in (-1, 0, 1)
                         for j in (-1, 0, 1) if (f, i, j) != (0, 0, 0)], float)
        cuboid = np.vstack([unit * min(jss.neighbour_offset_m, reach * scale)
                            for scale in jss.neighbour_scales])
        self.expansion = Expansion(
            kind=K.KIND_JSS, inputs=np.zeros((0, 3)), tilts=tilts, cuboid=cuboid,
            jss_amax=jss_amax,
            fea_amax=settings.max_acc_mps2, around_m=jss.around_m,
            around_lookahead=jss.around_lookahead_steps, lambda_heu=jss.lambda_heu,
            thrust_cost=jss.edge_cost == "thrust",
            force_in_motions=jss.disturbance == "paper", thrust_amax=jss.thrust_acc_mps2,
            jump_steps=jss.jump_max_steps, inner_jump_steps=jss.inner_jump_steps,
            pyramid_layers=jss.pyramid_layers,
            axis_to_goal=jss.pyramid_axis == "goal", cuboid_in_heading=not world,
            noise_sigma=jss.force_noise_mps2, rng=rng)
        # the flat search: a level pyramid, and a world cuboid's horizontal ring (8 points
        # per scale)
        self.flat_expansion = dataclasses.replace(
            self.expansion, tilts=flat, level=True,
            cuboid=cuboid[cuboid[:, 2] == 0.0] if world else cuboid) \
            if jss.flat_first and jss.vertical_tilt_scale > 0 else None

    def reseed(self, rng: np.random.Generator) -> None:
        """Draw Alg. 3's noise from rng from now on (a benchmark seeds each trial, so its
        route does not depend on the trials before it)."""
        self.expansion.rng = rng
        if self.flat_expansion is not None:
            self.flat_expansion.rng = rng

    def plan(self, vmap: VoxelMap, problem: SearchProblem, clock: Callable[[], float],
             clearance_m: Optional[float] = None, budget_scale: float = 1.0) -> SearchResult:
        guides: GuideFields = {}

        def plan_with(s: SearchSettings, scale: float) -> SearchResult:
            return self._plan(vmap, problem, clock, clearance_m, s, scale, guides)

        return retry_coarser(self.s, clock, budget_scale, plan_with)

    def _plan(self, vmap: VoxelMap, problem: SearchProblem, clock: Callable[[], float],
              clearance_m: Optional[float], s: SearchSettings,
              budget_scale: float, guides: GuideFields) -> SearchResult:
        def search(expansion: Expansion) -> SearchResult:
            return run_search(vmap, problem, s, clearance_m or self.clearance_m,
                              expansion, clock, budget_scale, guides)

        floor = self.jss.flat_first_min_full_height
        if self.flat_expansion is None or (floor is not None and
                                           vmap.full_height_fraction() < floor):
            return search(self.expansion)
        flat = search(self.flat_expansion)
        if flat.status is not SearchStatus.NO_PATH:
            return flat
        # the flat pyramid ran out of nodes (a pocket it cannot turn out of): search again
        # with the vertical tilts, which branch more
        return search(self.expansion).after(flat)
