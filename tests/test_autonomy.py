"""The whole KinoJGM chain, in process: Kino-JSS, local planner, corridor and MPC fly the
stepping SITL through a forest in wind to the goal."""

import dataclasses
import time

import numpy as np

from kinojgm_onboard.autonomy import Autonomy
from kinojgm_onboard.config import ServiceConfig
from kinojgm_onboard.mapping.voxel_map import VoxelMap
from sitl.config import DisturbanceSettings, SensorSettings, SimConfig, WorldSettings
from sitl.vehicle import SimVehicle

GOAL = np.array([18.0, 0.0, 1.0])


def _airborne_sim(obstacles: int, wind) -> SimVehicle:
    sim = SimVehicle(SimConfig(
        world=WorldSettings(obstacles=obstacles, seed=3, start_W_m=(-18, 0, 0),
                            goal_W_m=tuple(GOAL)),
        disturbance=DisturbanceSettings(nominal_W_mps2=wind, noise_sigma_mps2=0.25),
        sensor=SensorSettings(enabled=False)))
    sim.hover_in_offboard(np.array([-18.0, 0.0, 1.0]))
    return sim


def test_kinojgm_flies_through_a_forest_in_wind_to_the_goal():
    cfg = ServiceConfig()
    cfg = dataclasses.replace(cfg, mpc=dataclasses.replace(cfg.mpc, model="nmpc"),
                              planning=dataclasses.replace(cfg.planning, search=dataclasses.replace(
                                  cfg.planning.search, margin_m=0.1)))
    sim = _airborne_sim(149, (0.0, 2.0, 0.0))
    vmap = VoxelMap.from_boxes(sim.world.boxes, sim.world.origin_m, sim.world.size_m, 0.1)
    auto = Autonomy(cfg, vmap, None, np.random.default_rng(0), clock=time.perf_counter)
    auto.set_goal(GOAL)
    arrived = False
    for _ in range(int(45 / 0.05)):
        setpoint = auto.step(sim.t_s, sim.xs[:13].copy(), sim.force_estimate_W())
        assert np.all(np.isfinite(setpoint.q_WB)) and 0.0 <= setpoint.thrust <= 1.0
        sim.set_attitude_target(setpoint.q_WB, setpoint.thrust, w_B_radps=setpoint.w_B_radps)
        sim.advance(sim.t_s + 0.05)
        if np.linalg.norm(sim.p_W_m - GOAL) < 0.3 and np.linalg.norm(sim.v_W_mps) < 0.3:
            arrived = True
            break
    assert arrived, (sim.p_W_m, auto.state.last_plan_status)
    assert sim.collisions == 0 and sim.min_clearance_m > 0.0
    assert auto.state.plans >= 1


def test_without_a_route_the_vehicle_holds_and_failed_plans_are_rate_limited():
    cfg = ServiceConfig()
    cfg = dataclasses.replace(cfg, mpc=dataclasses.replace(cfg.mpc, model="nmpc"))
    sim = _airborne_sim(0, (0.0, 0.0, 0.0))
    vmap = VoxelMap.from_boxes(sim.world.boxes, sim.world.origin_m, sim.world.size_m, 0.1)
    auto = Autonomy(cfg, vmap, None, np.random.default_rng(0), clock=time.perf_counter)
    auto.set_goal(np.array([50.0, 0.0, 1.0]))         # outside the map: no route
    start = sim.p_W_m.copy()
    for _ in range(40):
        sp = auto.step(sim.t_s, sim.xs[:13].copy(), np.zeros(3))
        sim.set_attitude_target(sp.q_WB, sp.thrust, w_B_radps=sp.w_B_radps)
        sim.advance(sim.t_s + 0.05)
    assert np.linalg.norm(sim.p_W_m - start) < 0.2
    assert auto.state.route is None and "outside the map" in auto.state.last_plan_status
    assert auto.state.plans <= 5                       # 2 s of ticks, one try per 0.5 s
