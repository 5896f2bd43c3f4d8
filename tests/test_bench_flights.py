"""Table II's flights charge each search its time, as the service's planning thread does."""

import dataclasses
import itertools
import time

import numpy as np
import pytest

from kinojgm_onboard.autonomy import Autonomy
from kinojgm_onboard.bench.flights import TICK_S, PlanningThread
from kinojgm_onboard.config import ServiceConfig
from kinojgm_onboard.mapping.voxel_map import VoxelMap

START, GOAL = np.array([-15.0, 0.0, 1.0]), np.array([15.0, 0.0, 1.0])


def _hover_state() -> np.ndarray:
    """x (13,): at rest at START, level (quaternion w first), no body rates."""
    return np.concatenate([START, np.zeros(3), [1.0, 0.0, 0.0, 0.0], np.zeros(3)])


@pytest.mark.parametrize("latency", [True, False])
def test_a_search_s_route_arrives_when_its_search_time_has_passed(latency):
    """A search that took 0.12 s by the wall clock is waited for: its route is installed
    at the first tick after 0.12 s of simulated flight, and starts there (the vehicle
    holds until then). With latency off it is installed at once, as if free."""
    cfg = ServiceConfig()
    cfg = dataclasses.replace(cfg, mpc=dataclasses.replace(cfg.mpc, model="nmpc"))
    vmap = VoxelMap.empty((-20.0, -20.0, 0.0), (40.0, 40.0, 5.0), 0.1)
    auto = Autonomy(cfg, vmap, None, np.random.default_rng(0), clock=time.perf_counter)
    auto.set_goal(GOAL)
    wall_clock = itertools.count(0.0, 0.12).__next__      # every search takes 0.12 s
    thread = PlanningThread(auto, latency, wall_clock)
    installed = None
    for k in range(6):
        t_s = k * TICK_S
        thread.tick(t_s, _hover_state(), np.zeros(3))
        if auto.state.route is not None:
            installed = t_s
            break
    assert auto.state.plans == 1
    if latency:
        assert installed == pytest.approx(3 * TICK_S)      # 0.15 s: the first tick after
        assert auto.state.route.t0_s == pytest.approx(3 * TICK_S)
    else:
        assert installed == 0.0


def test_the_core_s_events_are_counted_by_kind_without_their_figures():
    from kinojgm_onboard.bench.flights import event_kind
    assert event_kind("holding at [1.0, 2.0, 1.0], 1.95 m/s") == "holding at"
    assert event_kind("plan failed: budget") == event_kind("plan failed: no_path")
    assert event_kind("stopping from the vehicle at 0.57 m/s to [1.0, 2.0, 1.0] in 0.31 s, "
                      "least clearance 0.21 m") == event_kind(
        "stopping from the vehicle at 2.97 m/s to [3.0, 2.0, 1.0] in 0.94 s, least "
        "clearance 0.25 m") == "stopping from the vehicle"
    assert event_kind("route blocked and no new one: stopping (braking blocked: stopping "
                      "from the vehicle)") != event_kind("route blocked and no new one: stopping "
                                                    "(braking at 2.0 m/s^2 from [0, 0, 1] at "
                                                    "[2, 0, 0] m/s)")
    assert event_kind("route blocked and no new one: stopping (braking at 5.5 m/s^2 from "
                      "[0, 0, 1] at [2, 0, 0] m/s)") == "route blocked: braking at 5.5 m/s^2"
