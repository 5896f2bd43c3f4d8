"""The whole KinoJGM chain, in process: Kino-JSS, local planner, corridor and MPC fly the
stepping SITL through a forest in wind to the goal."""

import dataclasses
import time
from pathlib import Path

import numpy as np
import pytest

from kinojgm_onboard.autonomy import Autonomy, PlanRequest
from kinojgm_onboard.bench.mpc import advance_with_imu
from kinojgm_onboard.config import ServiceConfig
from kinojgm_onboard.control.gp import GPResidual
from kinojgm_onboard.control.mpc import hard_brake_mps2
from kinojgm_onboard.mapping.observed_space import ObservedSpace
from kinojgm_onboard.mapping.voxel_map import VoxelMap
from kinojgm_onboard.planning.route import KinoRoute
from kinojgm_onboard.planning.search import SearchProblem
from kinojgm_onboard.rotation import euler_zyx_from_quat
from sitl.config import DisturbanceSettings, SensorSettings, SimConfig, WorldSettings
from sitl.vehicle import SimVehicle

GOAL = np.array([18.0, 0.0, 1.0])
ROOT = Path(__file__).resolve().parents[1]


def _airborne_sim(obstacles: int, wind) -> SimVehicle:
    sim = SimVehicle(SimConfig(
        world=WorldSettings(obstacles=obstacles, seed=3, start_W_m=(-18, 0, 0),
                            goal_W_m=tuple(GOAL)),
        disturbance=DisturbanceSettings(nominal_W_mps2=wind, noise_sigma_mps2=0.25),
        sensor=SensorSettings(enabled=False)))
    sim.hover_in_offboard(np.array([-18.0, 0.0, 1.0]))
    return sim


def _nmpc_config(margin_m: float = 0.0) -> ServiceConfig:
    """The default config with the plain NMPC and the search's margin_m."""
    cfg = ServiceConfig()
    return dataclasses.replace(cfg, mpc=dataclasses.replace(cfg.mpc, model="nmpc"),
                               planning=dataclasses.replace(cfg.planning, search=dataclasses.replace(
                                   cfg.planning.search, margin_m=margin_m)))


def _nmpc_in_free_space() -> tuple[SimVehicle, Autonomy]:
    """The vehicle airborne in an empty, calm world, and the core with the plain NMPC."""
    cfg = ServiceConfig()
    cfg = dataclasses.replace(cfg, mpc=dataclasses.replace(cfg.mpc, model="nmpc"))
    sim = _airborne_sim(0, (0.0, 0.0, 0.0))
    vmap = VoxelMap.from_boxes(sim.world.boxes, sim.world.origin_m, sim.world.size_m, 0.1)
    return sim, Autonomy(cfg, vmap, None, np.random.default_rng(0), clock=time.perf_counter)


@pytest.mark.parametrize("rhythm", ["one_call", "prepared"])
def test_kinojgm_flies_through_a_forest_in_wind_to_the_goal(rhythm):
    """Both ways of running a tick: step() at once (the benchmarks), and the service's
    rhythm, prepare() for the next tick between ticks and control() with the measured
    state, where the prepared QP is used (only its solve lies between state and
    setpoint)."""
    cfg = _nmpc_config(margin_m=0.1)
    sim = _airborne_sim(149, (0.0, 2.0, 0.0))
    vmap = VoxelMap.from_boxes(sim.world.boxes, sim.world.origin_m, sim.world.size_m, 0.1)
    auto = Autonomy(cfg, vmap, None, np.random.default_rng(0), clock=time.perf_counter)
    auto.set_goal(GOAL)
    arrived = False
    prepared = ticks = 0
    for _ in range(int(45 / 0.05)):
        x, e_f = sim.xs[:13].copy(), sim.force_estimate_W()
        setpoint = auto.step(sim.t_s, x, e_f)
        ticks += 1
        assert np.all(np.isfinite(setpoint.q_WB)) and 0.0 <= setpoint.thrust <= 1.0
        sim.set_attitude_target(setpoint.q_WB, setpoint.thrust, w_B_radps=setpoint.w_B_radps)
        if rhythm == "prepared":
            prepared += auto.prepare(sim.t_s + 0.05, e_f)
        advance_with_imu(sim, auto.learned, setpoint.thrust, e_f, 0.05)
        if np.linalg.norm(sim.p_W_m - GOAL) < 0.3 and np.linalg.norm(sim.v_W_mps) < 0.3:
            arrived = True
            break
    assert arrived, (sim.p_W_m, auto.state.last_plan_status)
    assert sim.collisions == 0 and sim.min_clearance_m > 0.0
    assert auto.state.plans >= 1
    if rhythm == "prepared":
        assert prepared > 0.9 * ticks


def test_without_a_route_the_vehicle_holds_and_failed_plans_are_rate_limited():
    sim, auto = _nmpc_in_free_space()
    auto.set_goal(np.array([50.0, 0.0, 1.0]))         # outside the map: no route
    start = sim.p_W_m.copy()
    for _ in range(40):
        sp = auto.step(sim.t_s, sim.xs[:13].copy(), np.zeros(3))
        sim.set_attitude_target(sp.q_WB, sp.thrust, w_B_radps=sp.w_B_radps)
        advance_with_imu(sim, auto.learned, sp.thrust, np.zeros(3), 0.05)
    assert np.linalg.norm(sim.p_W_m - start) < 0.2
    assert auto.state.route is None and "outside the map" in auto.state.last_plan_status
    assert auto.state.plans <= 5                       # 2 s of ticks, one try per 0.5 s


def _hovering_autonomy(obstacles: int = 0):
    cfg = ServiceConfig()
    cfg = dataclasses.replace(cfg, mpc=dataclasses.replace(cfg.mpc, model="nmpc"))
    sim = _airborne_sim(obstacles, (0.0, 0.0, 0.0))
    vmap = VoxelMap.from_boxes(sim.world.boxes, sim.world.origin_m, sim.world.size_m, 0.1)
    return Autonomy(cfg, vmap, None, np.random.default_rng(0), clock=time.perf_counter), sim


def test_searches_from_a_held_vehicle_that_run_out_of_budget_get_a_doubled_budget_each_time():
    """A start, or a restart from rest (its route stopped short), that keeps running out
    of budget searches with twice the budget each time, up to MAX_BUDGET_SCALE; a restart
    from a moving vehicle keeps its budget. (With restarts left at 1x, held-out sensed
    case 2500029 hovered for 30 s, its searches running out of budget one after
    another; from there Kino-RS needed 8 s.)"""
    cfg = ServiceConfig()
    search = dataclasses.replace(cfg.planning.search, max_time_s=0.001, max_expansions=1)
    cfg = dataclasses.replace(cfg, mpc=dataclasses.replace(cfg.mpc, model="nmpc"),
                              planning=dataclasses.replace(cfg.planning, search=search))
    sim = _airborne_sim(249, (0.0, 0.0, 0.0))
    vmap = VoxelMap.from_boxes(sim.world.boxes, sim.world.origin_m, sim.world.size_m, 0.1)
    auto = Autonomy(cfg, vmap, None, np.random.default_rng(0), planner="kino_rs",
                    clock=time.perf_counter)
    auto.set_goal(GOAL)
    scales = []
    plan = auto.planner.plan

    def spied(vmap, problem, clock, clearance_m=None, budget_scale=1.0):
        scales.append(budget_scale)
        return plan(vmap, problem, clock, clearance_m, budget_scale)

    auto.planner.plan = spied
    p = sim.p_W_m.copy()

    def restart(v_W_mps):
        return PlanRequest("restart", sim.t_s, p, np.asarray(v_W_mps, float), None,
                           np.zeros(3), auto.goal, None)

    for _ in range(6):
        assert auto.solve(restart([0.05, 0.0, 0.0])) is None
    assert auto.state.last_plan_status.startswith("budget")
    assert scales == [1.0, 2.0, 4.0, 8.0, 16.0, 16.0]
    said = [text for _, text in auto.state.events if text.startswith("held search")]
    assert said == [f"held search: {k}x the budget" for k in (2, 4, 8, 16, 16)]
    auto.solve(restart([1.0, 0.0, 0.0]))                   # on the move: not held
    assert scales[-1] == 1.0


def test_a_route_found_after_a_long_search_starts_when_it_is_accepted():
    """The service's search runs on its own thread: a route asked for at t = 10 s and
    found at t = 14 s must not put the reference 4 s down the route."""
    auto, sim = _hovering_autonomy()
    auto.set_goal(np.array([-10.0, 0.0, 1.0]))
    x = sim.xs[:13].copy()
    req = auto.plan_request(10.0, x, np.zeros(3))
    assert req is not None and req.kind == "start"
    route = auto.solve(req)
    assert route is not None and route.t0_s == 10.0
    auto.accept(14.0, req, route)
    assert auto.state.route.t0_s == 14.0
    ref = auto.reference(14.0, x, np.zeros(3), auto.state.route, None)
    assert np.linalg.norm(ref[0, 0:3] - x[0:3]) < 0.05          # starts where it holds


def test_a_successor_found_after_its_start_point_passed_is_not_used():
    auto, sim = _hovering_autonomy()
    auto.set_goal(np.array([-10.0, 0.0, 1.0]))
    x = sim.xs[:13].copy()
    req = auto.plan_request(0.0, x, np.zeros(3))
    auto.accept(0.0, req, auto.solve(req))
    first = auto.state.route
    # a replan from H (0.3 s ahead), found 1 s after H
    p, v, a = (arr[0] for arr in first.state_at(np.array([0.3])))
    late = PlanRequest("from_committed", 0.3, p, v, a, np.zeros(3), auto.goal, first)
    auto.accept(1.3, late, auto.solve(late))
    assert auto.state.route is first and auto.state.next_route is None
    assert any("route dropped" in text for _, text in auto.state.events)


def test_a_prepared_tick_is_not_used_once_the_hold_point_moves():
    """A QP prepared for one hold point must not steer to it after the hold moved."""
    sim, auto = _nmpc_in_free_space()
    here = sim.p_W_m.copy()
    auto.hold(here)
    auto.control(sim.t_s, sim.xs[:13].copy(), np.zeros(3))
    assert auto.prepare(sim.t_s + 0.05, np.zeros(3))
    auto.hold(here + [2.0, 0.0, 0.0])                  # the supervisor moves the hold point
    auto.control(sim.t_s + 0.05, sim.xs[:13].copy(), np.zeros(3))
    pred = auto.state.mpc.predicted_x
    assert pred[-1, 0] > here[0] + 0.3                 # heading for the new point


def test_a_state_that_stops_updating_is_carried_on_by_the_prediction_not_corrected_again():
    """Odometry that stops (a link dying) left the MPC the same sinking state each tick:
    it corrected the same error again and again, and the vehicle it flew (the SITL's,
    not the MPC's model) climbed at 0.9 m/s after 0.25 s. Flown on the last solution's
    prediction, it levels off as the MPC meant it to."""
    sim, auto = _nmpc_in_free_space()
    auto.hold(sim.p_W_m.copy())
    _fly(sim, auto, 40, plan=False)
    sim.xs[5] = -0.6                                   # a gust pushes it down
    x_frozen, t_frozen = sim.xs[:13].copy(), sim.t_s
    for _ in range(5):                                 # 0 .. 0.2 s old (max_state_age_s)
        sp = auto.control(sim.t_s, x_frozen, np.zeros(3), sim.t_s - t_frozen)
        assert sp.mpc_status == "ok"
        sim.set_attitude_target(sp.q_WB, sp.thrust, w_B_radps=sp.w_B_radps)
        advance_with_imu(sim, auto.learned, sp.thrust, np.zeros(3), 0.05)
    assert abs(sim.v_W_mps[2]) < 0.2
    assert abs(sim.p_W_m[2] - x_frozen[2]) < 0.1
    sp = auto.control(sim.t_s, sim.xs[:13].copy(), np.zeros(3), 0.0)   # measured again
    assert np.allclose(auto.state.mpc.predicted_x[0], sim.xs[:13])


def test_odometry_that_waited_is_flown_on_through_its_age_before_the_mpc_solves_from_it():
    """A tick whose odometry waited 40 ms (a busy computer: a CI run's p99 was 47 ms)
    solves from where the vehicle is at the tick, flown on from the measurement by the
    commands sent since, not from where it was measured: at 1 m/s the difference is
    4 cm, which the MPC would otherwise correct as an error every such tick."""
    sim, auto = _nmpc_in_free_space()
    auto.hold(sim.p_W_m.copy())
    _fly(sim, auto, 40, plan=False)
    assert auto.learned.dead_time_s == 0.0          # the SITL's rate loop answers at once
    sim.xs[3] = 1.0                                  # moving east at 1 m/s
    x_measured = sim.xs[:13].copy()
    advance_with_imu(sim, auto.learned, auto.state.mpc.thrust, np.zeros(3), 0.04)
    assert np.linalg.norm(x_measured[0:3] - sim.p_W_m) > 0.035
    auto.control(sim.t_s, x_measured, np.zeros(3), state_age_s=0.04)
    assert np.linalg.norm(auto.state.mpc.predicted_x[0, 0:3] - sim.p_W_m) < 0.005


def test_a_held_vehicle_whose_searches_fail_between_refusals_counts_as_unrouted_after_look_s():
    """The service's no-route failsafe reads routed(): looking counts for failsafe.look_s
    from the first refusal, and failed searches in between do not start it again (they
    did, and a vehicle held in a pocket hovered until its battery failsafe)."""
    _, auto = _nmpc_in_free_space()
    look_s = auto.cfg.failsafe.look_s
    auto.set_goal(np.array([15.0, 0.0, 1.0]))
    assert not auto.routed(0.0, look_s)                  # no route yet, not looking
    for k in range(int(look_s) + 2):                     # refused, failed, refused, ...
        auto.look.refused(10.0 + k, np.array([0.0, 0.0, 1.0]))
        auto.look.searched(found=False)
    assert auto.routed(10.0 + look_s - 0.1, look_s)
    assert not auto.routed(10.0 + look_s + 0.1, look_s)


def test_a_route_that_ended_short_of_the_goal_is_no_route_for_the_failsafe():
    """A route that ends 15 m short of the goal (a braking stop, a partial route) counts
    as a route while it runs, and not once it has ended: the searches from its end have
    found nothing, and the no-route failsafe must start (it counted as routed, so a
    vehicle whose restarts kept failing there would have hovered until its battery ran
    low). A route that ends at the goal counts after its end too."""
    _, auto = _nmpc_in_free_space()
    look_s = auto.cfg.failsafe.look_s
    goal = np.array([15.0, 0.0, 1.0])
    auto.set_goal(goal)

    def resting_at(p_W_m: np.ndarray) -> KinoRoute:   # 1 s at rest at p, from t = 10 s
        return KinoRoute(10.0, np.array([[p_W_m, np.zeros(3), np.zeros(3), np.zeros(3)]]),
                         np.array([1.0]), np.zeros(3))

    auto.state.route = resting_at(np.array([0.0, 0.0, 1.0]))
    assert auto.routed(10.5, look_s)
    assert not auto.routed(11.5, look_s)
    auto.state.route = resting_at(goal + [0.1, 0.0, 0.0])
    assert auto.routed(11.5, look_s)


def _fly(sim: SimVehicle, auto: Autonomy, ticks: int, plan: bool = True) -> list[float]:
    """Ticks of the core (with its searches, or the control tick alone) flying the SITL in
    calm air; the vehicle's speed after each (m/s)."""
    speeds = []
    for _ in range(ticks):
        tick = auto.step if plan else auto.control
        sp = tick(sim.t_s, sim.xs[:13].copy(), np.zeros(3))
        sim.set_attitude_target(sp.q_WB, sp.thrust, w_B_radps=sp.w_B_radps)
        advance_with_imu(sim, auto.learned, sp.thrust, np.zeros(3), 0.05)
        speeds.append(float(np.linalg.norm(sim.v_W_mps)))
    return speeds


def _arrives(sim: SimVehicle, auto: Autonomy, goal: np.ndarray, limit_s: float) -> bool:
    """Fly on until the vehicle rests within 0.5 m of the goal (True) or limit_s runs out."""
    for _ in range(int(limit_s / 0.05)):
        _fly(sim, auto, 1)
        if np.linalg.norm(sim.p_W_m - goal) < 0.5 and np.linalg.norm(sim.v_W_mps) < 0.5:
            return True
    return False


def test_a_blocked_route_with_no_successor_brakes_from_the_reference_without_a_lunge():
    """FASTER's stop: the route is blocked ahead and no new one is found. The reference
    brakes from where it is to rest (continuous, within max_acc), and the vehicle slows
    down instead of lunging for a still point ahead."""
    sim, auto = _nmpc_in_free_space()
    auto.set_goal(np.array([15.0, 0.0, 1.0]))
    _fly(sim, auto, 60)                                # 3 s: up to speed on its route
    route, t = auto.state.route, sim.t_s
    p, v, a = (arr[0] for arr in route.state_at(np.array([t + 0.3 - route.t0_s])))
    speed0 = float(np.linalg.norm(sim.v_W_mps))
    assert speed0 > 1.5
    blocked = PlanRequest("from_committed", t + 0.3, p, v, a, np.zeros(3), auto.goal, route,
                          blocked=True)
    auto.accept(t, blocked, None)
    brake = auto.state.route
    p0, v0, _ = (arr[0] for arr in brake.state_at(np.array([0.0])))
    p_ref, v_ref, _ = (arr[0] for arr in route.state_at(np.array([t - route.t0_s])))
    assert p0 == pytest.approx(p_ref) and v0 == pytest.approx(v_ref)
    _, _, v_end, a_all = brake.sample(0.05)
    assert np.abs(v_end[-1]).max() < 1e-9
    assert np.abs(a_all).max() <= auto.cfg.planning.search.max_acc_mps2 + 1e-9
    speeds = _fly(sim, auto, 40, plan=False)
    assert max(speeds) < speed0 + 0.3                  # no lunge
    assert speeds[-1] < 0.3                            # at rest


def _blocked_by_a_wall(ahead_m: float):
    """A vehicle up to speed on its route, a wall seen ahead_m ahead of its reference,
    and the search finding nothing: the stop the core installs."""
    sim, auto = _nmpc_in_free_space()
    auto.set_goal(np.array([15.0, 0.0, 1.0]))
    _fly(sim, auto, 60)                                # 3 s: up to speed on its route
    route, t = auto.state.route, sim.t_s
    p_ref, v_ref, _ = (arr[0] for arr in route.state_at(np.array([t - route.t0_s])))
    ahead = p_ref + ahead_m * v_ref / np.linalg.norm(v_ref)
    auto.vmap.add_boxes(np.concatenate([ahead - [0.2, 3.0, 3.0], ahead + [0.2, 3.0, 3.0]]))
    auto.vmap.esdf()
    p, v, a = (arr[0] for arr in route.state_at(np.array([t + 0.3 - route.t0_s])))
    auto.accept(t, PlanRequest("from_committed", t + 0.3, p, v, a, np.zeros(3), auto.goal,
                               route, blocked=True), None)
    return sim, auto, route, ahead


def test_a_wall_inside_the_max_acc_stop_is_braked_for_harder_along_the_route():
    """A wall seen 1.6 m ahead, inside the 2 m/s^2 stop (2.25 m from 3 m/s, plus the
    vehicle's radius): the core brakes harder, up to what the MPC's tilt bound leaves,
    along the route's path, with its corridor, instead of holding a point it cannot stop
    at. The SITL's vehicle stops clear of the wall."""
    sim, auto, route, wall = _blocked_by_a_wall(1.6)
    brake = auto.state.route
    assert brake is not None and brake is not route
    _, _, v_all, a_all = brake.sample(0.02)
    a_max = auto.cfg.planning.search.max_acc_mps2
    assert np.abs(a_all).max() > a_max + 0.5 and np.abs(v_all[-1]).max() < 1e-9
    assert any("braking at" in text for _, text in auto.state.events)
    x_reached = []                     # the wall is the planner's: measure against it here
    for _ in range(40):
        speed = _fly(sim, auto, 1, plan=False)[-1]
        x_reached.append(sim.p_W_m[0])
    assert speed < 0.3
    assert max(x_reached) < wall[0] - 0.2 - auto.cfg.vehicle.radius_m


def test_a_blocked_stop_with_no_clear_braking_path_stops_from_the_vehicle_itself():
    """No successor and even braking straight at the hardest would hit something: at the
    next tick the core stops from where the vehicle is, as fast as it moves, along the
    clearest stop within the hard deceleration (planning/stop.py): a route with its own
    corridor, not a still point, which a moving vehicle overshoots with nothing to
    constrain it. A route found from the vehicle later replaces the stop."""
    sim, auto, route, _ = _blocked_by_a_wall(0.6)          # a wall inside any stop
    assert auto.state.route is None and auto.hold_W_m is None
    x = sim.xs[:13].copy()
    speed0 = float(np.linalg.norm(x[3:6]))
    auto.control(sim.t_s, x, np.zeros(3))
    stop = auto.state.route
    assert stop is not None and auto.hold_W_m is None
    p0, v0, _ = (arr[0] for arr in stop.state_at(np.array([0.0])))
    assert stop.t0_s == sim.t_s and p0 == pytest.approx(x[0:3]) and v0 == pytest.approx(x[3:6])
    _, _, v_all, a_all = stop.sample(0.01)
    assert np.abs(v_all[-1]).max() < 1e-9
    assert np.linalg.norm(a_all, axis=1).max() <= hard_brake_mps2(auto.cfg.mpc.max_tilt_deg) + 1e-6
    assert auto.corridor_of(stop) is not None
    assert any("stopping from the vehicle" in text for _, text in auto.state.events)
    speeds = _fly(sim, auto, 40, plan=False)
    assert max(speeds) <= speed0 + 0.1 and speeds[-1] < 0.3
    req = PlanRequest("restart", sim.t_s, sim.p_W_m.copy(), sim.v_W_mps.copy(), None,
                      np.zeros(3), auto.goal, stop)
    found = dataclasses.replace(route, t0_s=sim.t_s)                 # any route found
    auto.accept(sim.t_s, req, found)
    assert auto.state.route is found and auto.hold_W_m is None


def test_a_vehicle_about_at_rest_with_no_clear_braking_path_holds_where_it_is():
    """The same with the vehicle about at rest: there is no stop to make, so it holds the
    point where it is."""
    sim, auto = _nmpc_in_free_space()
    auto.set_goal(np.array([15.0, 0.0, 1.0]))
    _fly(sim, auto, 1)                          # a route found, just starting off
    route, t = auto.state.route, sim.t_s
    p, v, a = (arr[0] for arr in route.state_at(np.array([t - route.t0_s])))
    ahead = p + [0.3, 0.0, 0.0]                 # a box the vehicle's body nearly touches
    auto.vmap.add_boxes(np.concatenate([ahead - 0.15, ahead + 0.15]))
    auto.vmap.esdf()
    auto.accept(t, PlanRequest("from_committed", t, p, v, a, np.zeros(3), auto.goal, route,
                               blocked=True), None)
    assert auto.state.route is None
    x = sim.xs[:13].copy()
    assert np.linalg.norm(x[3:6]) < 0.05
    auto.control(sim.t_s, x, np.zeros(3))
    assert auto.state.route is None and auto.hold_W_m == pytest.approx(x[0:3])


def test_a_route_into_unobserved_space_stops_along_its_path_before_it_and_flies_on_once_seen():
    """FASTER's safe route: the camera has seen the space up to x = -8 m only. The route
    (searched with unobserved space as free) runs on past it, so the core stops along the
    route before that line, holds there while nothing more is seen, and flies on to the
    goal once the space ahead has been seen."""
    sim, auto = _nmpc_in_free_space()
    observed = ObservedSpace(sim.world.origin_m, sim.world.size_m, cell_m=0.2)
    observed.seen_cells[:60] = True                             # x < -8 m
    auto.observed = observed
    goal = np.array([15.0, 0.0, 1.0])
    auto.set_goal(goal)
    x_max, speeds = -np.inf, []
    for _ in range(200):                                        # 10 s
        speeds += _fly(sim, auto, 1)
        x_max = max(x_max, sim.p_W_m[0])
    events = [text for _, text in auto.state.events]
    assert "unobserved space ahead: stopping along the route" in events
    assert max(speeds) > 1.5                                    # it flew, then stopped
    assert x_max < -8.0 - auto.cfg.vehicle.radius_m             # its body stayed in seen space
    # it holds (the stop, look and back-off steps move it by a few tenths of a metre
    # between holds; on the independent airframe it is not always at rest at tick 200)
    assert min(speeds[-20:]) < 0.3
    observed.seen_cells[:] = True                               # the camera sees the rest
    assert _arrives(sim, auto, goal, 30.0)


def test_a_core_that_maps_with_its_camera_plans_no_faster_than_it_can_stop_within_its_view():
    """At full speed into new ground the route flies on when everything within the
    camera's range has been seen. The per-axis limits alone allow 4.2 m/s on a diagonal,
    from which no stop fits in that range: such a route stops and goes at the edge of
    the camera's view, again and again."""
    cfg = ServiceConfig()
    cfg = dataclasses.replace(cfg, mpc=dataclasses.replace(cfg.mpc, model="nmpc"))
    origin, size = np.array([-20.0, -20.0, 0.0]), np.array([40.0, 40.0, 5.0])
    vmap = VoxelMap.empty(origin, size, 0.1)
    start, goal = np.array([-18.0, -15.0, 1.0]), np.array([15.0, 17.0, 1.0])
    rng = np.random.default_rng(0)
    mapping = Autonomy(cfg, vmap, None, rng, clock=time.perf_counter,
                       observed=ObservedSpace(origin, size, cfg.mapping.observed_cell_m))
    knowing = Autonomy(cfg, vmap, None, rng, clock=time.perf_counter)
    assert knowing.max_speed_mps is None
    for auto, stops in ((mapping, False), (knowing, True)):
        route = auto.planner.plan(vmap, SearchProblem(start, np.zeros(3), goal),
                                  time.perf_counter).route
        t, p, v, _ = route.sample(0.05)
        fastest = int(np.argmax(np.linalg.norm(v, axis=1)))
        seen = ObservedSpace(origin, size, cfg.mapping.observed_cell_m)
        seen.mark_sphere(p[fastest], cfg.mapping.camera_range_m)
        local = auto.local.step(route, p[fastest], vmap, seen)
        assert (local.replan_reason == "unobserved space ahead") is stops
    assert np.max(np.linalg.norm(v, axis=1)) > 4.0
    assert 3.0 < mapping.max_speed_mps < 3.5


def _held_before_an_unseen_slab(unseen_behind: bool):
    """The core hovering in free space with a goal ahead and everything seen but a 1.2 m
    slab 0.45 m ahead (and, with unseen_behind, all from 0.3 m behind): (sim, auto,
    observed, goal, x where the slab begins)."""
    sim, auto = _nmpc_in_free_space()
    observed = ObservedSpace(sim.world.origin_m, sim.world.size_m, cell_m=0.2)
    observed.seen_cells[:] = True
    x0 = float(sim.p_W_m[0])
    i0 = int((x0 + 0.45 - sim.world.origin_m[0]) / 0.2)
    observed.seen_cells[i0:i0 + 6] = False                     # a 1.2 m slab ahead
    if unseen_behind:
        observed.seen_cells[:int((x0 - 0.3 - sim.world.origin_m[0]) / 0.2)] = False
    auto.observed = observed
    goal = np.array([15.0, 0.0, 1.0])
    auto.set_goal(goal)
    auto.look.near_field_pending = False             # the space ahead stays unseen from here
    return sim, auto, observed, goal, sim.world.origin_m[0] + 0.2 * i0


def test_a_held_vehicle_backs_off_to_see_space_its_camera_cannot_see_from_where_it_is():
    """The route starts into unobserved space right ahead of the held vehicle (below the
    camera's view, say), so no turn of the yaw sees it. After two refused routes the
    vehicle backs off through seen space, never entering the unseen part, and flies on
    once it has seen it from there."""
    sim, auto, observed, goal, unseen_x = _held_before_an_unseen_slab(unseen_behind=False)
    x0 = float(sim.p_W_m[0])
    x_min = x_max = x0
    looking = []                  # the service counts these holds as progress (look_s)
    for _ in range(80):                                         # 4 s
        _fly(sim, auto, 1)
        x_min, x_max = min(x_min, sim.p_W_m[0]), max(x_max, sim.p_W_m[0])
        looking.append(auto.state.look.since_s)
    events = [text for _, text in auto.state.events]
    assert "the route starts into unobserved space: holding, looking along it" in events
    assert any(text.startswith("unobserved space not seen from here: backing off")
               for text in events)
    assert any(t is not None for t in looking)
    assert x_min < x0 - 0.3                                     # it stepped back
    assert x_max + auto.cfg.vehicle.radius_m < unseen_x + 0.02     # never into the unseen
    observed.seen_cells[:] = True                               # seen from farther back
    assert _arrives(sim, auto, goal, 30.0)
    assert auto.state.look.since_s is None                   # a route was flown


def test_a_held_vehicle_with_no_seen_way_back_steps_sideways_to_look():
    """As above, but the space behind the vehicle is unseen too, so no straight step back
    is through seen space: the vehicle steps sideways instead, still never into the
    unseen part. (Before, it held there until its time ran out.)"""
    sim, auto, observed, goal, _ = _held_before_an_unseen_slab(unseen_behind=True)
    y0 = float(sim.p_W_m[1])
    side = 0.0
    unseen = 0
    for _ in range(80):                                         # 4 s
        _fly(sim, auto, 1)
        side = max(side, abs(sim.p_W_m[1] - y0))
        unseen += not observed.seen(sim.p_W_m[None], auto.cfg.vehicle.radius_m - 0.02)[0]
    events = [text for _, text in auto.state.events]
    assert any(text.startswith("unobserved space not seen from here: backing off")
               for text in events)
    assert side > 0.3                                           # it stepped sideways
    assert unseen == 0
    observed.seen_cells[:] = True
    assert _arrives(sim, auto, goal, 30.0)


def test_a_held_vehicle_that_never_saw_a_way_back_turns_to_look_then_backs_off():
    """Only a narrow box around the vehicle and ahead of it is seen, and the route starts
    into an unseen slab the camera cannot see (its blind spot, here cleared after every
    frame): no way back is seen, so the vehicle turns its camera along the way back,
    then backs off along it, never into the unseen. (It held there until the failsafe
    landed it: a loop-back flight that took off facing the forest, seed 1.)"""
    from kinojgm_onboard.mapping.observed_space import DepthCamera
    sim, auto, observed, goal, unseen_x = _held_before_an_unseen_slab(unseen_behind=False)
    m = auto.cfg.mapping
    camera = DepthCamera(m.camera_fov_deg, m.camera_pixels, m.camera_range_m)
    x0, y0 = float(sim.p_W_m[0]), float(sim.p_W_m[1])
    blind = ~observed.seen_cells.copy()            # the slab: the camera's blind spot
    ys = observed.origin_m[1] + observed.cell_m * (np.arange(observed.seen_cells.shape[1])
                                                   + 0.5)
    xs = observed.origin_m[0] + observed.cell_m * (np.arange(observed.seen_cells.shape[0])
                                                   + 0.5)
    observed.seen_cells[:] = False
    box_x = (xs > x0 - 0.3) & (xs < unseen_x)
    box_y = np.abs(ys - y0) < 0.3
    observed.seen_cells[np.ix_(box_x, box_y)] = True          # seen: ahead, narrowly
    x_min = x_max = x0
    for i in range(160):                                        # 8 s
        _fly(sim, auto, 1)
        if i % 3 == 0:                                          # the camera at 6.7 Hz
            observed.observe(camera, sim.p_W_m, sim.xs[6:10], np.zeros((0, 3)))
            observed.seen_cells[blind] = False
        x_min, x_max = min(x_min, sim.p_W_m[0]), max(x_max, sim.p_W_m[0])
    events = [text for _, text in auto.state.events]
    turned = next(i for i, t in enumerate(events)
                  if t.startswith("no seen way to back off: turning to look"))
    assert any(t.startswith("unobserved space not seen from here: backing off")
               for t in events[turned:])
    assert x_min < x0 - 0.3                                     # it stepped back
    assert x_max + auto.cfg.vehicle.radius_m < unseen_x + 0.02     # never into the unseen
    observed.seen_cells[:] = True
    assert _arrives(sim, auto, goal, 30.0)


def test_a_vehicle_held_in_a_cell_its_camera_never_saw_still_backs_off_to_look():
    """A stop can brake past the camera's view, into a cell no frame saw: every line away
    then began unseen, at the vehicle itself, and it held there until its time ran out
    (a sensed Table II flight). The ball its body fills is free, seen or not."""
    sim, auto, observed, goal, unseen_x = _held_before_an_unseen_slab(unseen_behind=False)
    # the cell where the body's front is: the vehicle's own ball is not all seen
    front = sim.p_W_m + [auto.cfg.vehicle.radius_m, 0.0, 0.0]
    cell = np.floor((front - observed.origin_m) / observed.cell_m).astype(int)
    observed.seen_cells[tuple(cell)] = False
    assert not observed.seen(sim.p_W_m[None], auto.cfg.vehicle.radius_m)[0]
    x0 = float(sim.p_W_m[0])
    x_min = x0
    for _ in range(80):                                         # 4 s
        _fly(sim, auto, 1)
        x_min = min(x_min, sim.p_W_m[0])
    events = [text for _, text in auto.state.events]
    assert any(text.startswith("unobserved space not seen from here: backing off")
               for text in events)
    assert x_min < x0 - 0.3
    observed.seen_cells[:] = True
    assert _arrives(sim, auto, goal, 30.0)


@pytest.mark.parametrize("margin_seen_aside", [True, False])
def test_backing_off_prefers_a_line_whose_margin_was_seen(margin_seen_aside):
    """With a 0.2 m margin, the safe route needs each point's margin seen, not only its
    body's ball: a face nobody saw may stand just past the body. The back-off line is held
    to the same where it can be. An unseen strip beside the straight way back, outside the
    body's ball and inside the margin, sends it off at a turn, through seen space; where
    every way's margin is unseen, the straight way back (its body's ball seen) still
    serves. (It took the straight way back in either case.)"""
    cfg = _nmpc_config(margin_m=0.2)
    sim = _airborne_sim(0, (0.0, 0.0, 0.0))
    vmap = VoxelMap.from_boxes(sim.world.boxes, sim.world.origin_m, sim.world.size_m, 0.1)
    observed = ObservedSpace(sim.world.origin_m, sim.world.size_m, cell_m=0.2)
    observed.seen_cells[:] = True
    auto = Autonomy(cfg, vmap, None, np.random.default_rng(0), clock=time.perf_counter,
                    observed=observed)
    p = sim.p_W_m.copy()
    radius = cfg.vehicle.radius_m
    cell = lambda q: np.floor((np.asarray(q) - observed.origin_m) / 0.2).astype(int)
    i0, i1 = max(0, cell(p + [-3.0, 0, 0])[0]), cell(p)[0] + 1
    jy = cell(p + [0, 2 * radius, 0])[1]               # the cell 0.4 m aside, +y
    observed.seen_cells[i0:i1, jy] = False
    if not margin_seen_aside:                          # and as far aside, -y
        observed.seen_cells[i0:i1, cell(p - [0, 2 * radius, 0])[1]] = False
    assert np.all(observed.seen(p - np.linspace(0, 0.6, 9)[:, None] * [1, 0, 0], radius,
                                free_ball=(p, radius)))           # the body's ball is seen
    auto.look.look_at_W = p + [1.0, 0.0, 0.0]                       # what it cannot see
    auto._see_from_farther(0.0, p)
    held = auto.hold_W_m
    assert held is not None and held[0] < p[0] - 0.3                 # it backs off
    back = np.linspace(p, held, 9)
    margin_seen = observed.seen(back, auto.local.seen_radius_m,
                                free_ball=(p, auto.local.seen_radius_m),
                                half_height_m=radius)
    if margin_seen_aside:
        assert np.all(margin_seen) and held[1] < p[1] - 0.1          # turned away from it
    else:
        assert abs(held[1] - p[1]) < 1e-9 and not np.all(margin_seen)


def test_a_hold_forgets_where_a_stop_before_unobserved_space_looked():
    """While stopped before unobserved space the reference yaw turns to it; a hold (the
    operator's, or a failsafe's) keeps the heading the vehicle has instead."""
    sim, auto = _nmpc_in_free_space()
    x = sim.xs[:13].copy()                                      # at rest, facing east
    auto.set_goal(np.array([15.0, 0.0, 1.0]))
    auto.look.look_at_W = x[0:3] + [0.0, 5.0, 0.0]                  # stopped: look north
    ref = auto.reference(sim.t_s, x, np.zeros(3), None, None)
    assert euler_zyx_from_quat(ref[0, 6:10])[2] == pytest.approx(np.pi / 2, abs=1e-6)
    auto.hold(x[0:3])
    auto._yaw_W = None
    ref = auto.reference(sim.t_s, x, np.zeros(3), None, None)
    assert euler_zyx_from_quat(ref[0, 6:10])[2] == pytest.approx(
        euler_zyx_from_quat(x[6:10])[2], abs=1e-6)


@pytest.mark.parametrize("start", ["committed_end", "lead"])
def test_a_replan_for_a_changed_map_starts_where_planning_replan_start_says(start):
    """The map changes far ahead on the route: the replan starts on the route at the
    committed route's end H (committed_end; Fig. 2), or replan_lead_s ahead (lead), and
    the vehicle flies its route meanwhile."""
    sim, auto = _nmpc_in_free_space()
    auto.cfg = dataclasses.replace(auto.cfg, planning=dataclasses.replace(
        auto.cfg.planning, replan_start=start))
    auto.set_goal(np.array([15.0, 0.0, 1.0]))
    _fly(sim, auto, 40)                                # 2 s: under way on its route
    route, t = auto.state.route, sim.t_s
    p_ref, v_ref, _ = (arr[0] for arr in route.state_at(np.array([t - route.t0_s])))
    ahead = p_ref + 6.0 * v_ref / np.linalg.norm(v_ref)      # on the route, past H
    auto.vmap.add_boxes(np.concatenate([ahead - 0.3, ahead + 0.3]))
    auto.vmap.esdf()
    req = auto.plan_request(t, sim.xs[:13].copy(), np.zeros(3))
    assert req is not None and req.kind == "from_committed"
    committed = auto.state.local.committed_route
    h_s = route.t0_s + float(committed.t_s[-1])
    assert h_s > t + auto.cfg.planning.replan_lead_s + 0.2     # H lies well ahead
    expected = h_s if start == "committed_end" else t + auto.cfg.planning.replan_lead_s
    assert req.t_s == pytest.approx(expected)
    assert req.p == pytest.approx(route.state_at(np.array([expected - route.t0_s]))[0][0])


def _route_closed_ahead(ahead_m: float):
    """A vehicle up to speed on its route, and the map closed by a wall across the route
    ahead_m ahead of the reference; the core has asked for a replan. The vehicle
    (SimVehicle), the core, the route, the time, the wall's centre (3,) and the request."""
    sim, auto = _nmpc_in_free_space()
    auto.set_goal(np.array([15.0, 0.0, 1.0]))
    _fly(sim, auto, 60)                                # 3 s: up to speed on its route
    route, t = auto.state.route, sim.t_s
    p_ref, v_ref, _ = (arr[0] for arr in route.state_at(np.array([t - route.t0_s])))
    assert np.linalg.norm(v_ref) > 1.5
    wall = p_ref + ahead_m * v_ref / np.linalg.norm(v_ref)
    auto.vmap.add_boxes(np.concatenate([wall - [0.2, 3.0, 3.0], wall + [0.2, 3.0, 3.0]]))
    auto.vmap.esdf()
    req = auto.plan_request(t, sim.xs[:13].copy(), np.zeros(3))
    assert req is not None and req.kind == "from_committed" and req.blocked
    return sim, auto, route, t, wall, req


def test_a_replan_for_a_map_closed_just_ahead_starts_at_the_safe_routes_end():
    """The map closes the route within replan_lead_s of the vehicle: the replan starts at
    S, the last point of the route known clear (Fig. 2), not replan_lead_s ahead in the
    part the map has just closed. (From there the successor began past S, and the
    reference held S at rest, then jumped to the successor at speed: held-out case
    4900014 cut a pillar's corner towards it.)"""
    _, auto, route, t, _, req = _route_closed_ahead(1.0)
    safe_end = auto.state.safe_end[1]
    t_safe_end = route.t0_s + safe_end.t_s
    assert t < t_safe_end < t + auto.cfg.planning.replan_lead_s       # S within the lead
    assert req.t_s == pytest.approx(t_safe_end)
    assert req.p == pytest.approx(safe_end.p_W_m, abs=1e-9)


def _stopped_at_a_closed_routes_safe_end():
    """The map closes the route 2.5 m ahead of a vehicle at speed, and the search for a
    new route is still running: 2 s of control ticks alone. The vehicle (SimVehicle),
    the core, S, the wall's centre (3,), the positions (40, 3) and speeds (40,)."""
    sim, auto, _, _, wall, _ = _route_closed_ahead(2.5)   # the search it would start
    safe_end = auto.state.local.safe_end
    reached, speeds = [], []
    for _ in range(40):                                       # 2 s with no search result
        speeds += _fly(sim, auto, 1, plan=False)
        reached.append(sim.p_W_m.copy())
    return sim, auto, safe_end, wall, np.array(reached), np.array(speeds)


def test_while_a_replan_for_a_closed_route_is_searched_the_mpc_stays_behind_the_safe_routes_end():
    """The corridor past the safe route's end S holds the MPC behind S (Fig. 2, Sec.
    II-A 3): the vehicle brakes and stops short of S at its altitude instead of tracking
    the old route into the wall."""
    sim, auto, safe_end, wall, reached, speeds = _stopped_at_a_closed_routes_safe_end()
    assert safe_end is not None and safe_end.p_W_m[0] < wall[0] - 0.2
    assert reached[:, 0].max() < safe_end.p_W_m[0] + 0.1
    assert np.abs(reached[:, 2] - safe_end.p_W_m[2]).max() < 0.3
    assert speeds[-1] < 0.3
    assert auto.state.ticks_behind_safe_end == 40            # each tick counted it


def test_a_vehicle_stopped_at_s_plans_on_from_where_it_is_when_the_route_opens_again():
    """Stopped at S, the route's clock has run on 2 s past it. When the map opens the
    route again (here the wall was a false return), S stays and the next search starts
    from the vehicle: the reference must not jump to where the old route is by now
    (held-out case 2500015: from rest to 0.59 m/s, then a touch on a pillar)."""
    sim, auto, safe_end, _, _, _ = _stopped_at_a_closed_routes_safe_end()
    route = auto.state.route
    auto.vmap = VoxelMap.from_boxes(sim.world.boxes, sim.world.origin_m, sim.world.size_m,
                                    0.1)
    assert auto.local.step(route, sim.p_W_m, auto.vmap, None).safe_end is None
    req = auto.plan_request(sim.t_s, sim.xs[:13].copy(), np.zeros(3))
    assert req is not None and req.kind == "restart"
    assert req.p == pytest.approx(sim.p_W_m) and auto.state.safe_end[1] is safe_end
    _fly(sim, auto, 1, plan=False)                   # the search runs: S, at rest, holds
    assert auto.state.reference[0:3] == pytest.approx(safe_end.p_W_m)
    assert auto.state.reference[3:6] == pytest.approx(np.zeros(3))
    auto.accept(sim.t_s, req, auto.solve(req))
    assert auto.state.route is not route
    _fly(sim, auto, 1, plan=False)
    assert np.linalg.norm(auto.state.reference[0:3] - sim.p_W_m) < 0.3
    assert np.linalg.norm(auto.state.reference[3:6]) < 0.5
    assert _arrives(sim, auto, np.array([15.0, 0.0, 1.0]), 20.0)


def test_on_the_ground_the_mpc_does_not_tilt_into_the_wind_the_ground_carries():
    """A vehicle on its skids in a 2 m/s^2 crosswind, the hold 1 m above: told it is
    airborne, the MPC rolls into the wind at once; told the FC reports it landed, it
    flies e_f's vertical part only and asks for no roll (a roll the skids cannot answer
    tipped RotorPy's PX4 SIH airframe at lift-off), and a prepared tick does the same."""
    cfg = ServiceConfig()
    cfg = dataclasses.replace(cfg, mpc=dataclasses.replace(cfg.mpc, model="nmpc"))
    vmap = VoxelMap.empty(np.array([-5.0, -5.0, 0.0]), (10.0, 10.0, 3.0), 0.1)
    x = np.zeros(13)
    x[6] = 1.0
    wind = np.array([0.0, 2.0, 0.0])
    rates = {}
    for airborne in (True, False):
        auto = Autonomy(cfg, vmap, None, np.random.default_rng(0), clock=time.perf_counter)
        auto.hold(np.array([0.0, 0.0, 1.0]))
        w = []
        for k in range(4):
            if k == 2:
                assert auto.prepare(0.05 * k, wind)
            w.append(auto.control(0.05 * k, x, wind, 0.0, airborne=airborne).w_B_radps)
        rates[airborne] = np.abs(np.array(w)[:, :2]).max()
    assert rates[True] > 1.0
    assert rates[False] < 0.1


def test_the_gp_learnt_in_flight_takes_nothing_from_ticks_on_the_ground():
    """A vehicle on its skids, held where it is: whatever the MPC's model predicts there,
    the ground holds the vehicle, and its push is no residual of the flying vehicle (it
    would be learnt at v = 0, where the vehicle hovers). Airborne, the same ticks pair."""
    cfg = ServiceConfig()
    vmap = VoxelMap.empty(np.array([-5.0, -5.0, 0.0]), (10.0, 10.0, 3.0), 0.1)
    gp = GPResidual.load(ROOT / "config" / "gp_sitl.npz")
    x = np.zeros(13)
    x[6] = 1.0
    samples = {}
    for airborne in (False, True):
        auto = Autonomy(cfg, vmap, gp, np.random.default_rng(0), clock=time.perf_counter)
        auto.hold(np.zeros(3))
        for k in range(6):
            auto.control(0.05 * k, x, np.zeros(3), 0.0, airborne=airborne)
        samples[airborne] = len(auto.online_gp.buffer)
    assert samples[False] == 0 and samples[True] > 0


def test_a_searched_route_keeps_the_corridor_built_on_the_search_thread_until_accepted():
    """The search's thread builds a found route's corridor from the map it searched on;
    a tick's take-over in the window before accept() must not drop it, or the next tick
    builds it again from the map as it is then."""
    auto, sim = _hovering_autonomy(obstacles=149)
    auto.set_goal(np.array([-10.0, 0.0, 1.0]))
    x = sim.xs[:13].copy()
    req = auto.plan_request(10.0, x, np.zeros(3))
    route = auto.solve(req)
    assert route is not None
    built = auto.corridor_of(route)
    assert built is not None
    auto._prune_corridors()                 # what a take-over on the control thread does
    auto.accept(10.2, req, route)
    assert auto.corridor_of(auto.state.route) is built


def test_ticks_flown_during_a_refused_search_replay_bit_for_bit():
    """The service runs a search on its planning thread while the control thread ticks.
    A search whose route starts into unobserved space is refused, and the refusal turns
    the held vehicle to look (and, the second time, backs it off). The ticks flown during
    that search did not see the refusal, so the journal must hold the search where its
    effect took place: a replay of the journal then gives bit for bit the setpoints sent.
    (Journaled where the search began, the replayed ticks saw the refusal early: the
    MAVSDK loop-back test's replay parted now and then, when a tick fell in a search.)"""
    from kinojgm_onboard.recording.journal import CoreJournal
    from kinojgm_onboard.recording.replay import replay_journal, use_recorded_searches

    sim, auto, _, _, _ = _held_before_an_unseen_slab(unseen_behind=False)
    _, replayed, _, _, _ = _held_before_an_unseen_slab(unseen_behind=False)
    journal = CoreJournal(lambda: sim.t_s)
    auto.attach_journal(journal)

    def tick() -> None:
        sp = auto.control(sim.t_s, sim.xs[:13].copy(), np.zeros(3))
        journal("output", t_s=sp.t_s, q_WB=sp.q_WB, thrust=sp.thrust,
                w_B_radps=sp.w_B_radps, mpc_status=sp.mpc_status)
        sim.set_attitude_target(sp.q_WB, sp.thrust, w_B_radps=sp.w_B_radps)
        advance_with_imu(sim, auto, sp.thrust, np.zeros(3), 0.05)   # journaled by the core

    search = auto.planner.inner.plan

    def search_beside_a_tick(*args, **kwargs):
        result = search(*args, **kwargs)
        tick()                                  # the control thread, while it searched
        return result

    auto.planner.inner.plan = search_beside_a_tick
    for _ in range(40):                                          # 2 s
        req = auto.plan_request(sim.t_s, sim.xs[:13].copy(), np.zeros(3))
        if req is not None:
            auto.accept(sim.t_s, req, auto.solve(req))
        tick()
    events = [text for _, text in auto.state.events]
    assert "the route starts into unobserved space: holding, looking along it" in events
    entries = journal.drain()
    assert sum(e["call"] == "search" for e in entries) >= 2
    use_recorded_searches(replayed, entries)
    report = replay_journal(replayed, None, entries)
    assert report.ticks > 40 and report.bit_for_bit, str(report.summary())
