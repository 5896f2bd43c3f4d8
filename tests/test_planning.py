"""Kino-JSS and Kino-RS: feasible collision-free routes, the JSS jump, the heuristic, bad input."""

import dataclasses
import time

import numpy as np
import pytest

from kinojgm_onboard.bench.disturbance import fly
from kinojgm_onboard.bench.routes import Case, check_route
from kinojgm_onboard.bench.suite import generate as generate_suite
from kinojgm_onboard.config import KinoJSSSettings, SearchSettings
from kinojgm_onboard.mapping.voxel_map import VoxelMap
from kinojgm_onboard.planning.kino_jss import KinoJSS
from kinojgm_onboard.planning.kino_rs import KinoRS
from kinojgm_onboard.planning import guide
from kinojgm_onboard.planning import search as search_module
from kinojgm_onboard.planning import search_kernel
from kinojgm_onboard.planning.search import CHUNK, SearchProblem, SearchStatus, run_search
from sitl.world import box_signed_distance, random_forest

RADIUS = 0.2
SETTINGS = SearchSettings(max_time_s=20.0)
ORIGIN, SIZE = np.array([-20.0, -20.0, 0.0]), np.array([40.0, 40.0, 5.0])


def _planners():
    return [KinoJSS(SETTINGS, KinoJSSSettings(), RADIUS, np.random.default_rng(0)),
            KinoRS(SETTINGS, RADIUS)]


@pytest.fixture(scope="module")
def forest():
    world = random_forest(149, np.random.default_rng(5), start_W_m=(-18, 0, 1),
                          goal_W_m=(18, 3, 1))
    vmap = VoxelMap.from_boxes(world.boxes, ORIGIN, SIZE, 0.1)
    vmap.esdf()
    return world, vmap


@pytest.mark.parametrize("planner", _planners(), ids=lambda p: p.name)
def test_planners_find_feasible_collision_free_routes(forest, planner):
    world, vmap = forest
    start, goal = np.array([-18.0, 0.0, 1.0]), np.array([18.0, 3.0, 1.0])
    result = planner.plan(vmap, SearchProblem(start, np.zeros(3), goal), time.perf_counter)
    assert result.status is SearchStatus.REACHED, result
    case = Case(world.boxes, start[None], goal[None], ORIGIN, SIZE, 149)
    ok, why = check_route(result.route, goal, case, RADIUS, SETTINGS.max_vel_mps,
                          SETTINGS.max_acc_mps2)
    assert ok, why
    _, p, v, _ = result.route.sample(0.01)
    assert p[0] == pytest.approx(start) and v[-1] == pytest.approx(np.zeros(3), abs=1e-9)


def test_kino_rs_with_fast_planners_heuristic_is_greedier_and_still_feasible():
    """search.kino_rs_heuristic: fast_planner weighs the heuristic as kinodynamic_astar.cpp
    does (about twice ours at the same lambda_heu): over Table I's pairs in a 249-pillar
    forest it expands fewer nodes in all, and every route still passes the strict check."""
    from kinojgm_onboard.bench.routes import generate_cases
    case = generate_cases(249, maps=1, pairs=4, seed=99)[0]
    vmap = case.voxel_map(0.1)
    expansions = {}
    for heuristic in ("admissible", "fast_planner"):
        planner = KinoRS(dataclasses.replace(SETTINGS, kino_rs_heuristic=heuristic), RADIUS)
        expansions[heuristic] = 0
        for start, goal in zip(case.starts, case.goals):
            result = planner.plan(vmap, SearchProblem(start, np.zeros(3), goal),
                                  time.perf_counter)
            assert result.status is SearchStatus.REACHED
            ok, why = check_route(result.route, goal, case, RADIUS, SETTINGS.max_vel_mps,
                                  SETTINGS.max_acc_mps2)
            assert ok, why
            expansions[heuristic] += result.expansions
    assert expansions["fast_planner"] < 0.9 * expansions["admissible"], expansions


def test_kino_jss_jumps_through_free_space_without_inserting_nodes(forest):
    _, cluttered = forest
    empty = VoxelMap.empty(ORIGIN, SIZE, 0.1)
    jss = KinoJSS(SETTINGS, KinoJSSSettings(force_noise_mps2=0.0), RADIUS,
                  np.random.default_rng(0))
    problem = SearchProblem(np.array([-18.0, 0.0, 1.0]), np.zeros(3), np.array([18.0, 3.0, 1.0]))
    free = jss.plan(empty, problem, time.perf_counter)
    busy = jss.plan(cluttered, problem, time.perf_counter)
    grid = KinoRS(SETTINGS, RADIUS).plan(empty, problem, time.perf_counter)
    assert free.ok and busy.ok and grid.ok
    # In free space a few jumps cross the 36 m map (accelerate to the velocity limit, a
    # node, coast): every propagation but the jump ends stays out of the open set, where
    # Kino-RS inserts every step. Obstacles make it insert.
    assert free.expansions <= 5
    assert free.jump_steps > 2 * free.insertions
    assert grid.insertions > 5 * free.insertions
    assert busy.insertions > 3 * free.insertions


@pytest.mark.parametrize("planner", _planners(), ids=lambda p: p.name)
def test_a_route_through_free_space_is_close_to_time_optimal(planner):
    """From rest to rest 27 m along x the per-axis limits allow 10.5 s (2 m/s^2 up to
    3 m/s, cruise, brake). Both searches come within 10 % of it. Kino-JSS once did not:
    greedy, it took its gentle inner pyramid for the ground those long jumps covered, and
    it stopped by a slow one-shot from too close to the goal."""
    vmap = VoxelMap.empty(ORIGIN, SIZE, 0.1)
    result = planner.plan(vmap, SearchProblem(np.array([-15.0, 0.0, 1.0]), np.zeros(3),
                                              np.array([12.0, 0.0, 1.0])), time.perf_counter)
    assert result.status is SearchStatus.REACHED
    best = 27.0 / SETTINGS.max_vel_mps + SETTINGS.max_vel_mps / SETTINGS.max_acc_mps2
    assert best <= result.route.duration_s <= 1.1 * best


def test_kino_jss_does_not_drift_with_a_crosswind():
    """A route from rest to rest spends int |a - E|^2 dt = int |a|^2 dt + |E|^2 T on
    thrust, whichever way the wind blows: the speed the wind lends is braked away before
    the goal. So a wind from the south and one from the north give the same route. Priced
    at each step's thrust alone, downwind speed looked free: in this forest each route
    then ran downwind of the other's."""
    world = random_forest(249, np.random.default_rng(2), start_W_m=(-18, 0, 1),
                          goal_W_m=(18, 0, 1))
    vmap = VoxelMap.from_boxes(world.boxes, ORIGIN, SIZE, 0.1)
    start, goal = np.array([-18.0, 0.0, 1.0]), np.array([18.0, 0.0, 1.0])
    routes = []
    for e_f in ([0.0, 2.0, 0.0], [0.0, -2.0, 0.0]):
        jss = KinoJSS(SETTINGS, KinoJSSSettings(force_noise_mps2=0.0), RADIUS,
                      np.random.default_rng(0))
        result = jss.plan(vmap, SearchProblem(start, np.zeros(3), goal, np.array(e_f)),
                          time.perf_counter)
        assert result.status is SearchStatus.REACHED
        routes.append(result.route)
    (_, north, _, _), (_, south, _, _) = (r.sample(0.05) for r in routes)
    assert abs(np.mean(north[:, 1]) - np.mean(south[:, 1])) < 0.2
    assert routes[0].duration_s == pytest.approx(routes[1].duration_s, rel=0.02)


@pytest.fixture(scope="module")
def windy_forests():
    """Three 149-pillar forests, start and goal at y = 0: each wind's routes through them
    (disturbance: paper, noise off), planned with E_f = (0, 2, 0), (0, -2, 0) and 0."""
    start, goal = np.array([-18.0, 0.0, 1.0]), np.array([18.0, 0.0, 1.0])
    out = []
    for seed in (2, 3, 4):
        world = random_forest(149, np.random.default_rng(seed), start_W_m=tuple(start),
                              goal_W_m=tuple(goal))
        vmap = VoxelMap.from_boxes(world.boxes, ORIGIN, SIZE, 0.1)
        routes = {}
        for wind in (2.0, -2.0, 0.0):
            jss = KinoJSS(SETTINGS, KinoJSSSettings(force_noise_mps2=0.0, disturbance="paper"),
                          RADIUS, np.random.default_rng(0))
            result = jss.plan(vmap, SearchProblem(start, np.zeros(3), goal,
                                                  np.array([0.0, wind, 0.0])),
                              time.perf_counter)
            assert result.status is SearchStatus.REACHED, (seed, wind, result.message)
            routes[wind] = result.route
        out.append((vmap, goal, routes))
    return out


def test_with_the_disturbance_in_the_motions_the_wind_shapes_the_route_within_the_thrust(
        windy_forests):
    """disturbance: paper (Alg. 3 line 3): the motions are thrust inputs, the route flies
    a = u + E_f. Where the wind takes part of the thrust's authority (2 of 3 m/s^2 here),
    accelerating upwind is gentler than downwind, so a north wind and a south wind give
    different routes through the same forest (cost_only gives the same one under both:
    test_kino_jss_does_not_drift_with_a_crosswind). All along, the route's own
    acceleration keeps max_acc and the thrust's part a - E_f keeps thrust_acc_mps2, per
    axis."""
    thrust = KinoJSSSettings().thrust_acc_mps2
    for _, _, routes in windy_forests:
        paths = {}
        for wind in (2.0, -2.0):
            route = routes[wind]
            _, _, _, a = route.sample(0.01)
            assert np.all(np.abs(a) <= SETTINGS.max_acc_mps2 + 1e-6)
            assert np.all(np.abs(a - np.array([0.0, wind, 0.0])) <= thrust + 1e-6)
            paths[wind] = route.state_at(np.linspace(0.0, route.duration_s, 200))[0]
        gap = np.linalg.norm(paths[2.0] - paths[-2.0], axis=1)
        assert gap.mean() > 0.5, gap.mean()


def test_a_route_planned_with_the_wind_is_one_the_vehicle_can_fly_under_it(windy_forests):
    """Flown under the north wind by a vehicle whose thrust has the authority the search
    planned with (bench/disturbance.fly: feedforward plus PD, thrust clipped per axis), the
    route planned with E_f stays on its line and clear of the pillars; the route planned
    calm asks for more thrust than there is where it accelerates upwind, and falls off its
    line by more. (It is not cheaper in thrust or time: docs/benchmarks/disturbance.md.)"""
    thrust = KinoJSSSettings().thrust_acc_mps2
    e_f = np.array([0.0, 2.0, 0.0])
    for vmap, goal, routes in windy_forests:
        windy = fly(routes[2.0], goal, e_f, thrust, vmap)
        calm = fly(routes[0.0], goal, e_f, thrust, vmap)
        assert windy.arrived and not windy.collided
        assert windy.over_authority_s == 0.0 and windy.max_deviation_m < 0.1
        assert calm.over_authority_s > 0.5
        assert calm.max_deviation_m > windy.max_deviation_m + 0.05


@pytest.mark.parametrize("goal_z", [1.0, 2.5])
def test_kino_jss_glides_to_the_goals_height_from_a_slightly_sinking_start(goal_z):
    """A replan starts from the vehicle's state, which never holds its height exactly.
    The flat search's pyramid was built around the start's velocity, so a start sinking
    at 2 cm/s at 0.3 m/s kept sinking with every jump: its route dived to the floor's
    clearance and back, seconds longer, and flights sank with each replan. The pyramid is
    level now, and its motions glide to the goal's height."""
    vmap = VoxelMap.empty(ORIGIN, SIZE, 0.1)
    jss = KinoJSS(SETTINGS, KinoJSSSettings(), RADIUS, np.random.default_rng(0))
    start, goal = np.array([-15.0, 0.0, 1.0]), np.array([15.0, 3.0, goal_z])
    still = jss.plan(vmap, SearchProblem(start, np.zeros(3), goal), time.perf_counter)
    sinking = jss.plan(vmap, SearchProblem(start, np.array([0.3, 0.0, -0.02]), goal),
                       time.perf_counter)
    assert still.ok and sinking.ok
    _, p, _, _ = sinking.route.sample(0.05)
    assert p[:, 2].min() > min(1.0, goal_z) - 0.05
    assert p[:, 2].max() < max(1.0, goal_z) + 0.05
    assert np.all(np.diff(p[:, 2]) > -0.01)             # no dip on the way
    assert sinking.route.duration_s < still.route.duration_s + 0.5


@pytest.mark.parametrize("kind", ["kino_jss", "kino_rs"])
def test_a_speed_bound_holds_along_the_whole_route(forest, kind):
    """max_speed_mps bounds the speed itself, where the per-axis limits allow 3 * sqrt(2)
    m/s on a diagonal: the route keeps to it at every sample, one-shot included, and
    still reaches the goal."""
    world, vmap = forest
    bounded = dataclasses.replace(SETTINGS, max_speed_mps=2.5)
    planner = KinoJSS(bounded, KinoJSSSettings(), RADIUS, np.random.default_rng(0)) \
        if kind == "kino_jss" else KinoRS(bounded, RADIUS)
    start, goal = np.array([-18.0, -15.0, 1.0]), np.array([15.0, 17.0, 1.0])
    free = _planners()[0 if kind == "kino_jss" else 1].plan(
        vmap, SearchProblem(start, np.zeros(3), goal), time.perf_counter)
    result = planner.plan(vmap, SearchProblem(start, np.zeros(3), goal), time.perf_counter)
    assert free.ok and result.status is SearchStatus.REACHED
    assert np.max(np.linalg.norm(free.route.sample(0.01)[2], axis=1)) > 3.0
    _, _, v, _ = result.route.sample(0.01)
    assert np.max(np.linalg.norm(v, axis=1)) <= 2.5 + 1e-6
    case = Case(world.boxes, start[None], goal[None], ORIGIN, SIZE, 149)
    ok, why = check_route(result.route, goal, case, RADIUS, SETTINGS.max_vel_mps,
                          SETTINGS.max_acc_mps2)
    assert ok, why


def test_an_edge_passes_only_where_every_point_of_it_keeps_the_clearance(forest):
    """The edge check (search_kernel.edge_clear) against 3000 random edges through the
    forest, sampled every millimetre: a passed edge keeps the clearance from the true
    pillars, less the half sample spacing the trace allows near one; a refused edge comes
    closer than the clearance somewhere by the map's own bound."""
    world, vmap = forest
    esdf, mp = vmap.esdf(), np.array([*vmap.origin_m, vmap.resolution_m, vmap.error_m])
    rng = np.random.default_rng(11)
    clear, step = 0.45, SETTINGS.check_step_m
    passed = refused = 0
    for _ in range(3000):
        p = rng.uniform([-18.0, -18.0, 0.6], [18.0, 18.0, 2.4])
        if vmap.clearance(p) < clear:
            continue
        v, a, tau = rng.uniform(-3, 3, 3), rng.uniform(-2, 2, 3), rng.uniform(0.1, 0.8)
        t = np.linspace(0.0, tau, int(np.ceil(tau * 6.5 / 2e-3)) + 2)[:, None]
        points = p + v * t + 0.5 * a * t * t
        ok = search_kernel.edge_clear(esdf, mp, p, v, a, tau, clear, step)
        if ok:
            passed += 1
            lo, hi = points.min(axis=0) - 1.0, points.max(axis=0) + 1.0
            b = world.boxes
            near = b[np.all(b[:, 3:] >= lo, axis=1) & np.all(b[:, :3] <= hi, axis=1)]
            faces = np.minimum(points - ORIGIN, ORIGIN + SIZE - points)
            if not vmap.walls:
                faces = faces[:, 2:]
            true_least = min(box_signed_distance(points, near).min() if len(near) else np.inf,
                             faces.min())
            # (samples 2 mm apart: the least between them is at most 1 mm lower)
            assert true_least >= clear - 0.5 * step - 1e-3, (p, v, a, tau, true_least)
        else:
            refused += 1
            assert vmap.clearance(points).min() < clear, (p, v, a, tau)
    assert passed > 300 and refused > 300, (passed, refused)


def test_obvp_heuristic_never_overestimates_a_brute_force_search():
    rng = np.random.default_rng(2)
    w, vmax = 10.0, 3.0
    for _ in range(60):
        dp = rng.uniform(-8, 8, 3)
        v0 = rng.uniform(-3, 3, 3)
        h, t_star = search_kernel.obvp(*dp, *v0, w, vmax)
        # brute force: the cost of the optimal cubic of every duration on a fine grid
        best = np.inf
        t_min = np.abs(dp).max() / vmax
        for T in np.linspace(t_min, 40.0, 4000):
            # the minimum-energy cubic from (0, v0) to (dp, 0) in T, integrated numerically
            d = dp - v0 * T
            c3 = (-12.0 / T ** 3 * d - 6.0 / T ** 2 * v0) / 6.0
            c2 = 0.5 * (6.0 / T ** 2 * d + 2.0 / T * v0)
            tt = np.linspace(0, T, 400)[:, None]
            a = 2 * c2 + 6 * c3 * tt
            best = min(best, np.trapezoid(np.sum(a * a, axis=1), tt[:, 0]) + w * T)
        assert h / 1.0001 <= best * (1 + 1e-3) + 1e-6
        assert h / 1.0001 == pytest.approx(best, rel=0.02)
        assert t_star >= t_min - 1e-9


def test_the_closed_form_quartic_finds_the_heuristics_real_roots():
    """The OBVP heuristic's stationary times (Ferrari's method) are numpy's real roots of
    the same quartic, over start states from a few mm to 100 m from the goal."""
    rng = np.random.default_rng(5)
    out = np.empty(4)
    for _ in range(2000):
        dp = rng.normal(0, 10 ** rng.uniform(-3, 2), 3)
        v0 = rng.normal(0, 2, 3) * (rng.random() > 0.1)
        w = 10.0
        p, q, r = -4 * v0 @ v0 / w, 24 * v0 @ dp / w, -36 * dp @ dp / w
        ref = np.roots([1.0, 0.0, p, q, r])
        ref = np.sort(ref[np.abs(ref.imag) <= 1e-6 * (1 + np.abs(ref))].real)
        mine = np.sort(out[:search_kernel.depressed_quartic_roots(p, q, r, out)])
        positive = ref[ref > 1e-6 * (1 + np.abs(ref).max())]
        for t in positive:                    # every positive stationary time is found
            assert np.min(np.abs(mine - t)) <= 1e-6 * (1 + t)


@pytest.mark.parametrize("planner", _planners(), ids=lambda p: p.name)
def test_bad_input_gives_a_clear_result_not_a_hang(forest, planner):
    world, vmap = forest
    ok_start, ok_goal = np.array([-18.0, 0.0, 1.0]), np.array([18.0, 3.0, 1.0])
    pillar = world.boxes[0]
    inside_pillar = np.array([(pillar[0] + pillar[3]) / 2, (pillar[1] + pillar[4]) / 2, 1.0])
    cases = [
        (SearchProblem(np.array([np.nan, 0, 1.0]), np.zeros(3), ok_goal), "finite"),
        (SearchProblem(ok_start, np.zeros(3), np.array([50.0, 0, 1])), "outside the map"),
        (SearchProblem(ok_start, np.zeros(3), inside_pillar), "inside an obstacle"),
        (SearchProblem(inside_pillar, np.zeros(3), ok_goal), "start is in collision"),
    ]
    for problem, message in cases:
        result = planner.plan(vmap, problem, time.perf_counter)
        assert result.status is SearchStatus.INVALID and message in result.message


def test_every_search_is_bounded_in_expansions_and_time(forest):
    _, vmap = forest
    # a goal walled in: no route exists, so only the bounds end the search
    walled = vmap.occupied.copy()
    vm = VoxelMap(vmap.origin_m, vmap.resolution_m, walled)
    gi = vm.index(np.array([10.0, 10.0, 2.5]))
    vm.occupied[gi[0] - 12:gi[0] + 13, gi[1] - 12:gi[1] + 13, :] = True
    vm.occupied[gi[0] - 8:gi[0] + 9, gi[1] - 8:gi[1] + 9, :] = False
    problem = SearchProblem(np.array([-18.0, 0.0, 1.0]), np.zeros(3), np.array([10.0, 10.0, 2.5]))
    # one pass expands at most the cap (and the node it stops on); the coarser retry that
    # a search ended by the cap makes is a second pass within what is left of it
    for retry, passes in ((None, 1), (0.2, 2)):
        s = SearchSettings(max_expansions=50, retry_resolution_m=retry)
        for planner in (KinoRS(s, RADIUS),
                        KinoJSS(s, KinoJSSSettings(), RADIUS, np.random.default_rng(1))):
            result = planner.plan(vm, problem, time.perf_counter)
            assert result.status is SearchStatus.BUDGET
            assert 51 * (passes - 1) < result.expansions <= 51 * passes
    # the clock is read between compiled chunks of CHUNK expansions
    fake_clock = iter(np.arange(0.0, 100.0, 0.3)).__next__
    result = KinoRS(SearchSettings(max_time_s=1.0), RADIUS).plan(vm, problem, fake_clock)
    assert result.status is SearchStatus.BUDGET and result.expansions <= 4 * CHUNK


@pytest.mark.parametrize("heading_deg", [0.0, 22.5, 45.0, 90.0, 180.0])
def test_every_forced_neighbour_is_a_feasible_motion_whatever_the_heading(heading_deg):
    """With neighbour_cuboid: world, JSSNeighbor's cuboid (Fig. 3) gives a node by an
    obstacle the motions the pyramid lacks, braking while turning among them, and all of
    its points pass checkFea (Alg. 3 line 10) at any heading. (The heading layout, in
    the heading's frame and sized to max_acc, loses every point at a heading along a world
    axis.)"""
    jss = KinoJSS(SETTINGS, KinoJSSSettings(neighbour_cuboid="world"), RADIUS,
                  np.random.default_rng(0))
    vmap = VoxelMap.empty(ORIGIN, SIZE, 0.1)
    mp = np.array([*vmap.origin_m, vmap.resolution_m, vmap.error_m])
    prm = np.zeros(search_kernel.N_PRM)
    prm[search_kernel.P_TAU], prm[search_kernel.P_CLEAR] = SETTINGS.max_tau_s, RADIUS
    goal = np.array([10.0, 0.0, 2.5])
    p = np.array([0.0, 0.0, 2.5])
    h = np.radians(heading_deg)
    v = 2.5 * np.array([np.cos(h), np.sin(h), 0.0])
    tau, amax = SETTINGS.max_tau_s, jss.expansion.jss_amax
    for expansion, points in ((jss.expansion, 26), (jss.flat_expansion, 8)):
        out = np.zeros((expansion.cuboid.shape[0], 3))
        n = search_kernel.jss_neighbor(vmap.esdf(), mp, prm, expansion.cuboid, p, v, goal, out)
        assert n == points                      # free space: every point is free
        a = 2.0 * (out[:n] - p - v * tau) / tau ** 2          # posToMotion
        assert np.all(np.abs(a) <= amax + 1e-9)               # checkFea's bound on a
        # braking while turning: against the velocity on one axis, across it on another
        assert np.any((a[:, 0] * v[0] + a[:, 1] * v[1] < 0) & (np.abs(a[:, 0] * v[1] -
                                                                     a[:, 1] * v[0]) > 1.0))


def test_kino_jss_searches_with_vertical_tilts_where_the_flat_pyramid_runs_out():
    """A start walled in on every side by a 2.5 m wall: the flat search cannot leave it
    (its open set runs empty), so the search is repeated with the vertical tilts, which
    climb over."""
    walls = np.array([[-3.0, -3.0, 0.0, 3.0, -2.6, 2.5], [-3.0, 2.6, 0.0, 3.0, 3.0, 2.5],
                      [-3.0, -3.0, 0.0, -2.6, 3.0, 2.5], [2.6, -3.0, 0.0, 3.0, 3.0, 2.5]])
    vmap = VoxelMap.from_boxes(walls, ORIGIN, SIZE, 0.1)
    start, goal = np.array([0.0, 0.0, 1.0]), np.array([10.0, 0.0, 1.0])
    problem = SearchProblem(start, np.zeros(3), goal)
    jss = KinoJSS(SETTINGS, KinoJSSSettings(), RADIUS, np.random.default_rng(0))
    flat_only = run_search(vmap, problem, SETTINGS, RADIUS, jss.flat_expansion,
                           time.perf_counter)
    result = jss.plan(vmap, problem, time.perf_counter)
    assert flat_only.status is SearchStatus.NO_PATH
    assert result.ok and result.expansions > flat_only.expansions
    case = Case(walls, start[None], goal[None], ORIGIN, SIZE, len(walls))
    ok, why = check_route(result.route, goal, case, RADIUS, SETTINGS.max_vel_mps,
                          SETTINGS.max_acc_mps2)
    assert ok, why
    assert result.route.sample(0.01)[1][:, 2].max() > 2.5 + RADIUS    # over the wall


def test_on_floating_blocks_kino_jss_can_search_with_vertical_tilts_from_the_start(forest):
    """kino_jss.flat_first_min_full_height: a slab 1.5 m thick across the way, floating
    with 3 m of room above it. The flat search goes round its ends; where the map's
    obstacles do not stand floor to ceiling the search climbs over it from the start, on
    a shorter route that keeps the clearance. In a pillar forest the setting changes
    nothing."""
    slab = np.array([[-0.5, -8.0, 0.5, 0.5, 8.0, 2.0]])
    vmap = VoxelMap.from_boxes(slab, ORIGIN, SIZE, 0.1)
    start, goal = np.array([-10.0, 0.0, 1.2]), np.array([10.0, 0.0, 1.2])
    problem = SearchProblem(start, np.zeros(3), goal)
    routes = {}
    for floor in (None, 0.5):
        jss = KinoJSS(SETTINGS, KinoJSSSettings(flat_first_min_full_height=floor), RADIUS,
                      np.random.default_rng(0))
        result = jss.plan(vmap, problem, time.perf_counter)
        assert result.ok, result
        case = Case(slab, start[None], goal[None], ORIGIN, SIZE, 1)
        ok, why = check_route(result.route, goal, case, RADIUS, SETTINGS.max_vel_mps,
                              SETTINGS.max_acc_mps2)
        assert ok, why
        routes[floor] = result.route
    z_flat, z_full = (routes[f].sample(0.01)[1][:, 2].max() for f in (None, 0.5))
    assert z_flat < 2.0 and z_full > 2.0 + RADIUS                 # round it, and over it
    assert routes[0.5].duration_s < routes[None].duration_s
    # full-height pillars: flat first either way, the same route
    world, forest_map = forest
    problem = SearchProblem(np.array([-18.0, 0.0, 1.0]), np.zeros(3), np.array([18.0, 3.0, 1.0]))
    same = [KinoJSS(SETTINGS, KinoJSSSettings(flat_first_min_full_height=f), RADIUS,
                    np.random.default_rng(0)).plan(forest_map, problem, time.perf_counter)
            for f in (None, 0.5)]
    assert same[0].expansions == same[1].expansions
    assert np.array_equal(same[0].route.coefs, same[1].route.coefs)


def test_a_long_route_is_rebuilt_piece_by_piece_with_its_one_shot():
    """The route from the search's node store: every jump step's cubic, continuous in
    position and velocity, then the one-shot; more pieces than the first buffer holds."""
    from kinojgm_onboard.planning.search import SearchProblem, _route
    n_steps, tau = 70, 0.5
    P, V = np.zeros((2, 3)), np.zeros((2, 3))
    V[0] = [1.0, 0.0, 0.0]
    PAR, A0, AN = np.array([-1, 0]), np.array([0, 0]), np.array([0, n_steps])
    ACC = np.tile([0.2, -0.1, 0.0], (n_steps, 1))
    taus = np.full(n_steps, tau)
    shot = (np.zeros((4, 3)), 1.5)
    route = _route(SearchProblem(P[0], V[0], np.ones(3)), np.zeros(3), 1, P, V, PAR, A0, AN,
                   ACC, taus, shot)
    assert len(route.durations_s) == n_steps + 1
    assert route.duration_s == pytest.approx(n_steps * tau + 1.5)
    t = tau * np.arange(n_steps + 1)
    p, v, _ = route.state_at(t[:-1])
    a = ACC[0]
    assert p == pytest.approx(V[0] * t[:-1, None] + 0.5 * a * t[:-1, None] ** 2)
    assert v == pytest.approx(V[0] + a * t[:-1, None])


def test_a_search_out_of_expansions_at_a_wall_retries_with_a_coarser_closed_set():
    """search.retry_resolution_m: a walls-with-gaps case (the suite's tune split) on which
    Kino-JSS runs out of its 20000 expansions at the 0.1 m closed set is solved by the
    retry at 0.2 m, clear of the walls; a case solved the first time is untouched. Without
    the guide, which would solve it in the first pass."""
    cases = generate_suite("walls", 149, 2, 2, "tune")

    def plan(case, k, retry):
        s = SearchSettings(max_time_s=20.0, retry_resolution_m=retry, guide_cell_m=None)
        jss = KinoJSS(s, KinoJSSSettings(), 0.2, np.random.default_rng(0))
        problem = SearchProblem(case.starts[k], case.start_v(k), case.goals[k])
        return jss.plan(vmap, problem, time.perf_counter)

    vmap = cases[0].voxel_map(0.1)
    first, retried = plan(cases[0], 1, None), plan(cases[0], 1, 0.2)
    assert first.status is SearchStatus.BUDGET and first.expansions >= 20000
    assert retried.ok and retried.expansions > first.expansions
    p = retried.route.sample(0.01)[1]
    assert vmap.clearance(p).min() >= 0.2 - vmap.resolution_m
    vmap = cases[1].voxel_map(0.1)
    once, again = plan(cases[1], 1, None), plan(cases[1], 1, 0.2)
    assert once.ok and again.expansions == once.expansions
    assert np.array_equal(again.route.coefs, once.route.coefs)


def test_the_guide_measures_the_way_round_a_wall_through_its_gap():
    """planning/guide.py: behind a wall the guide's distance is the way through the wall's
    gap, not the straight line; a pocket the body cannot reach stays at inf, and the goal
    is at 0."""
    vmap = VoxelMap.from_boxes(np.array([[-0.2, -20.0, 0.0, 0.2, 4.0, 5.0],      # a wall at x = 0
                                         [-0.2, 6.0, 0.0, 0.2, 20.0, 5.0],      # its gap 4..6 m
                                         [-10.5, -10.5, 0.0, -9.5, -9.5, 5.0]]), # a solid block
                               ORIGIN, SIZE, 0.1)
    goal = np.array([10.0, 0.0, 2.0])
    field, gmp = guide.distance_field(vmap.esdf(), np.array([*vmap.origin_m,
                                      vmap.resolution_m, vmap.error_m]), 4, 0.2, goal)
    at = lambda p: field[tuple(np.floor((p - gmp[:3]) / gmp[3]).astype(int))]
    assert at(goal) == 0.0
    behind = np.array([-10.0, 0.0, 2.0])
    through_gap = np.linalg.norm([10.0, 5.0]) * 2             # (-10, 0) -> (0, 5) -> (10, 0)
    assert through_gap - 1.0 < at(behind) < through_gap * 1.1
    assert at(behind) > np.linalg.norm(behind - goal) + 1.0
    assert at(np.array([-10.0, -10.0, 2.0])) == np.inf          # inside the block


def test_the_lazy_guide_settles_the_exact_shortest_distances_whatever_it_is_asked_first():
    """planning/guide.py: the field a search settles on demand (an A* from the goal aimed
    at the search's start, resumed per query) holds, for every cell asked in any order,
    the shortest 26-connected distance scipy's Dijkstra finds over the same free cells;
    near the start it settles a fraction of the grid; and the bound a node is pushed with
    (guide_lower, which settles nothing) never exceeds that distance."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra
    case = generate_suite("walls", 149, 1, 2, "tune")[0]
    vmap = case.voxel_map(0.1)
    esdf, stride, radius = vmap.esdf(), 5, 0.2
    mp = np.array([*vmap.origin_m, vmap.resolution_m, vmap.error_m])
    start, goal = case.starts[0], case.goals[0]
    centres = [np.minimum(np.arange(0, n, stride) + stride // 2, n - 1) for n in esdf.shape]
    free = esdf[np.ix_(*centres)] - mp[4] >= radius
    shape = free.shape
    g_cell = tuple(np.clip(((goal - mp[:3]) / (mp[3] * stride)).astype(int), 0,
                           np.array(shape) - 1))
    free[g_cell] = True
    index = np.arange(free.size).reshape(shape)
    rows, cols, lengths = [], [], []
    for d in np.ndindex(3, 3, 3):
        d = np.array(d) - 1
        if not d.any():
            continue
        lo, hi = np.maximum(0, -d), np.array(shape) - np.maximum(0, d)
        a = tuple(slice(l, h) for l, h in zip(lo, hi))
        b = tuple(slice(l + o, h + o) for l, h, o in zip(lo, hi, d))
        both = free[a] & free[b]
        rows.append(index[a][both])
        cols.append(index[b][both])
        lengths.append(np.full(both.sum(), mp[3] * stride * np.linalg.norm(d)))
    graph = coo_matrix((np.concatenate(lengths), (np.concatenate(rows),
                                                  np.concatenate(cols))), (free.size,) * 2)
    exact = dijkstra(graph.tocsr(), indices=index[g_cell]).reshape(shape)
    beside = np.full(shape, np.inf)          # a blocked cell: its best free neighbour's + step
    padded = np.pad(np.where(free, exact, np.inf), 1, constant_values=np.inf)
    for d in np.ndindex(3, 3, 3):
        if d != (1, 1, 1):
            step = mp[3] * stride * np.linalg.norm(np.array(d) - 1)
            shifted = padded[tuple(slice(o, o + n) for o, n in zip(d, shape))]
            beside = np.minimum(beside, shifted + step)
    exact = np.where(free, exact, beside)

    state = guide.guide_state(esdf, mp, stride, radius, goal, start)
    rng = np.random.default_rng(0)
    every = np.argwhere(np.ones(shape, bool))
    some = every[rng.choice(len(every), 3000, replace=False)]
    centre = lambda c: (c + 0.5) * mp[3] * stride + mp[:3]

    def bounds_hold():               # the push-time bound never exceeds the distance
        for c in some:
            assert guide.guide_lower(state, *centre(c)) <= exact[tuple(c)] + 1e-9
    bounds_hold()
    cells = np.argwhere(free)
    near = cells[np.linalg.norm(cells * mp[3] * stride + mp[:3] - start, axis=1) < 2.0]
    for c in near:
        assert guide.cell_distance(state, *c) == pytest.approx(exact[tuple(c)], abs=1e-9)
    settled = (state[1] == guide.SETTLED).sum()
    assert settled < 0.5 * free.sum()
    bounds_hold()
    for c in rng.permutation(cells):
        assert guide.cell_distance(state, *c) == pytest.approx(exact[tuple(c)], abs=1e-9)
    whole, _ = guide.distance_field(esdf, mp, stride, radius, goal)
    assert np.array_equal(np.isfinite(whole), np.isfinite(exact))
    fin = np.isfinite(exact)
    assert np.allclose(whole[fin], exact[fin], atol=1e-9)


def test_the_unread_guide_is_typed_as_a_real_one():
    """search.NO_GUIDE (plain numpy, so importing the searches loads no compiled guide)
    has guide_state's numba types: the kernel keeps one signature, guided or not."""
    import numba
    real = guide.guide_state(np.ones((2, 2, 2), np.float32),
                             np.array([0.0, 0.0, 0.0, 0.1, 0.0]), 1, 0.2, np.zeros(3),
                             np.zeros(3))
    assert tuple(map(numba.typeof, search_module.NO_GUIDE)) == tuple(map(numba.typeof, real))


def test_with_the_guide_a_search_stalled_at_a_wall_finds_the_gap():
    """search.guide_cell_m: on a walls-with-gaps case (the suite's tune split) where
    Kino-JSS runs out of its 20000 expansions with the OBVP heuristic alone, the guide's
    lower bound leads it to the gap: solved in under a quarter of the expansions, clear of
    the walls, whether guided from the start or only once 2000 expansions went by without
    a route (search.guide_after_expansions: the search goes on from where it stalled).
    Kino-RS, which gets the same heuristic, solves it too (in under 0.6x)."""
    case = generate_suite("walls", 149, 2, 2, "tune")[0]
    vmap = case.voxel_map(0.1)
    problem = SearchProblem(case.starts[1], case.start_v(1), case.goals[1])
    for make, share in ((lambda s: KinoJSS(s, KinoJSSSettings(), 0.2,
                                           np.random.default_rng(0)), 0.25),
                        (lambda s: KinoRS(s, 0.2), 0.6)):
        alone = make(SearchSettings(max_time_s=20.0, retry_resolution_m=None,
                                    guide_cell_m=None)).plan(vmap, problem, time.perf_counter)
        assert alone.status is SearchStatus.BUDGET
        for after in (None, 2000):
            guided = make(SearchSettings(max_time_s=20.0, retry_resolution_m=None,
                                         guide_cell_m=0.4, guide_after_expansions=after)).plan(
                vmap, problem, time.perf_counter)
            assert guided.ok and guided.expansions < share * alone.expansions
            assert after is None or guided.expansions > after
            p = guided.route.sample(0.01)[1]
            assert vmap.clearance(p).min() >= 0.2 - vmap.resolution_m
