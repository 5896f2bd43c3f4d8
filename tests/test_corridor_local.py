"""Safe flight corridors and the local planner's whole / safe / committed routes."""

import time

import numpy as np
import pytest

from kinojgm_onboard.config import KinoJSSSettings, SearchSettings
from kinojgm_onboard.mapping.observed_space import ObservedSpace
from kinojgm_onboard.mapping.voxel_map import VoxelMap
from kinojgm_onboard.planning.corridor import safe_corridor
from kinojgm_onboard.planning.kino_jss import KinoJSS
from kinojgm_onboard.planning.local import LocalPlanner
from kinojgm_onboard.planning.route import KinoRoute, constant_acc_coef
from kinojgm_onboard.planning.search import SearchProblem
from sitl.world import random_forest

ORIGIN, SIZE = np.array([-20.0, -20.0, 0.0]), np.array([40.0, 40.0, 5.0])


@pytest.fixture(scope="module")
def planned():
    world = random_forest(249, np.random.default_rng(8), start_W_m=(-18, 0, 1),
                          goal_W_m=(18, 0, 1))
    vmap = VoxelMap.from_boxes(world.boxes, ORIGIN, SIZE, 0.1)
    jss = KinoJSS(SearchSettings(max_time_s=20.0), KinoJSSSettings(), 0.2,
                  np.random.default_rng(0))
    result = jss.plan(vmap, SearchProblem(np.array([-18.0, 0, 1]), np.zeros(3),
                                          np.array([18.0, 0, 1])), time.perf_counter)
    assert result.ok
    return vmap, result.route


def test_corridor_contains_the_committed_route_and_excludes_every_occupied_voxel(planned):
    vmap, route = planned
    local = LocalPlanner(0.2, 2.0, horizon_s=3.0).step(route, route.knots[0], vmap)
    committed = local.committed_route
    assert not committed.empty
    polyline = committed.p_W_m[::10]
    polyline = np.vstack([polyline, committed.p_W_m[-1]]) if \
        not np.allclose(polyline[-1], committed.p_W_m[-1]) else polyline
    corridor = safe_corridor(vmap, polyline)
    occupied = vmap.origin_m + (np.argwhere(vmap.occupied) + 0.5) * vmap.resolution_m
    for k, poly in enumerate(corridor):
        seg = np.linspace(polyline[k], polyline[k + 1], 20)
        assert np.all(poly.contains(seg))
        assert not np.any(poly.contains(occupied, tol=-1e-9))
        shrunk = poly.shrunk(0.2)
        assert np.all(shrunk.contains(seg, tol=1e-9))
    # the route between the polyline points lies in the union of the polyhedra
    inside = np.any([poly.contains(committed.p_W_m, tol=0.05) for poly in corridor], axis=0)
    assert np.all(inside)


def test_local_planner_slices_and_asks_to_replan(planned):
    vmap, route = planned
    planner = LocalPlanner(0.2, 2.0, horizon_s=1.0)
    plan = planner.step(route, route.knots[0], vmap)
    assert plan.replan_reason is None
    w, s, c = plan.whole_route, plan.safe_route, plan.committed_route
    assert len(w.t_s) >= len(s.t_s) >= len(c.t_s) >= 2
    assert c.t_s[-1] - c.t_s[0] <= 1.0 + 1e-9
    # only part of the map observed: the safe route stops where knowledge ends
    observed = ObservedSpace(ORIGIN, SIZE, cell_m=0.2)
    observed.seen_cells[:40] = True                              # x < -12 m
    part = planner.step(route, route.knots[0], vmap, observed)
    assert part.safe_route.p_W_m[:, 0].max() < -11.9
    assert part.replan_reason is None        # at rest, 6 m short of the unobserved space
    assert plan.safe_end is None                      # all seen and clear: no S
    a, b = part.safe_end.halfspace()                  # S: its plane keeps the safe route
    assert np.all(part.safe_route.p_W_m @ a <= b + 1e-9)
    assert np.all(part.whole_route.p_W_m[len(part.safe_route.t_s)] @ a > b)
    # flying at speed just short of it: the route cannot stop in time
    t_near = route.sample(0.05)[0][np.argmax(route.sample(0.05)[1][:, 0] > -13.0)]
    p_near, v_near, _ = route.state_at(np.array([t_near]))
    assert np.linalg.norm(v_near) > 1.0
    near = planner.step(route, p_near[0], vmap, observed)
    assert near.replan_reason == "unobserved space ahead"
    # an obstacle appears on the route: the planner asks for a new one
    changed = VoxelMap(vmap.origin_m, vmap.resolution_m, vmap.occupied.copy())
    mid = route.state_at(np.array([route.duration_s / 2]))[0][0]
    changed.add_boxes(np.array([np.concatenate([mid - 0.3, mid + 0.3])]))
    assert planner.step(route, route.knots[0], changed).replan_reason == \
        "the map changed under the route"
    assert "off the route" in planner.step(route, route.knots[0] + [0, 3.0, 0], vmap).replan_reason


def test_a_route_at_the_stoppable_speed_flies_on_where_a_faster_one_must_stop():
    """stoppable_speed_mps is the local planner's own stop rule solved for the speed: at it
    a route can fly on with unobserved space that far ahead, a little faster it cannot.
    The searches keep below it for the depth camera's range (autonomy.py), so a route into
    new ground does not stop and go at the edge of what the camera has seen."""
    vmap = VoxelMap.empty(ORIGIN, SIZE, 0.1)
    observed = ObservedSpace(ORIGIN, SIZE, cell_m=0.2)
    observed.seen_cells[:] = True
    observed.seen_cells[int((-6.0 - ORIGIN[0]) / 0.2):] = False     # x >= -6 m unseen
    planner = LocalPlanner(0.2, 2.0)
    start = np.array([-15.0, 0.0, 1.0])
    seen_ahead_m = 9.0 - 0.2                # to where the clearance ball meets unseen cells
    speed = planner.stoppable_speed_mps(seen_ahead_m)
    assert 3.0 < speed < 6.0
    for v, reason in ((speed - 0.05, None), (speed + 0.2, "unobserved space ahead")):
        route = KinoRoute(0.0, constant_acc_coef(start, np.array([v, 0.0, 0.0]),
                                                 np.zeros(3))[None], np.array([4.0]),
                          np.zeros(3))
        assert planner.step(route, start, vmap, observed).replan_reason == reason
    # till the next depth frame the seen space ahead shrinks by the way flown: at the
    # speed that allows for a frame period (less a margin for the 0.05 s samples, 0.22 m
    # apart here), the route still flies on a period later; at the one that does not, not
    period_s = 0.1
    for v, delay_s, reason in ((planner.stoppable_speed_mps(seen_ahead_m, period_s) - 0.1,
                                period_s, None),
                               (speed - 0.02, 0.0, "unobserved space ahead")):
        route = KinoRoute(0.0, constant_acc_coef(start, np.array([v, 0.0, 0.0]),
                                                 np.zeros(3))[None], np.array([4.0]),
                          np.zeros(3))
        later = start + [v * period_s, 0.0, 0.0]
        assert planner.step(route, later, vmap, observed).replan_reason == reason, delay_s


def test_the_safe_route_keeps_its_margin_from_a_pillar_nobody_saw():
    """The map holds only what returned, so a pillar whose faces towards the route the
    camera never saw is not in it. The safe route must end before it passes such a pillar
    inside its clearance (body 0.2 m + margin 0.2 m), though the body itself would clear
    it; at the clearance it flies on. The pillar's cells are unseen: the rays that passed
    beside it marked everything round it seen (a sensed Table II flight, 2026-12-25)."""
    vmap = VoxelMap.empty(ORIGIN, SIZE, 0.1)
    observed = ObservedSpace(ORIGIN, SIZE, cell_m=0.2)
    observed.seen_cells[:] = True
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([0.6, 0.6, 5.0])      # the pillar
    i0, i1 = ((np.stack([lo, hi]) - ORIGIN) / 0.2).round().astype(int)
    observed.seen_cells[i0[0]:i1[0], i0[1]:i1[1], i0[2]:i1[2]] = False
    planner = LocalPlanner(0.4, 2.0)
    for gap_m, safe in ((0.29, False), (0.45, True)):     # centre to the pillar's face
        start = np.array([-5.0, hi[1] + gap_m, 1.0])      # passes north of it
        route = KinoRoute(0.0, constant_acc_coef(start, np.array([1.0, 0.0, 0.0]),
                                                 np.zeros(3))[None], np.array([10.0]),
                          np.zeros(3))
        local = planner.step(route, start, vmap, observed)
        passing_x = local.safe_route.p_W_m[-1, 0]
        if safe:
            assert local.safe_end is None and passing_x > hi[0]
        else:
            # S before the pillar, where the clearance ball first reaches its cells
            assert local.safe_end is not None and local.unobserved_W_m is not None
            assert -0.45 < passing_x < lo[0]
