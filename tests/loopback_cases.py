"""The loop-back flights' shared case: a short goal into a seeded forest, and what a
successful flight must show."""

from __future__ import annotations

import argparse

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from sitl.config import SimConfig, WorldSettings
from sitl.vehicle import make_world

PX4_HOLD = (4 << 16) | (3 << 24)
PX4_LAND = (4 << 16) | (6 << 24)
SEED, OBSTACLES = 3, 149
# a ~10 s flight; the bound is generous for a loaded CI machine (a failure prints the logs)
ARRIVAL_TIMEOUT_S = 90.0


def short_goal(seed: int = SEED, obstacles: int = OBSTACLES) -> tuple[float, float, float]:
    """A goal about 12 m into the same forest the SITL will generate, 1 m clear of pillars."""
    world = make_world(SimConfig(world=WorldSettings(obstacles=obstacles, seed=seed)))
    for y in (0.0, 2.0, -2.0, 4.0, -4.0):
        goal = np.array([-6.0, y, 1.2])
        if world.signed_distance(goal[None, :])[0] > 1.0:
            return tuple(goal)
    raise AssertionError("no clear goal in this forest")


def flight_args(**overrides) -> argparse.Namespace:
    args = dict(obstacles=OBSTACLES, wind="0,2,0", serial=False, prior_map=False,
                model="gp_mpc", goal=short_goal(), timeout=ARRIVAL_TIMEOUT_S, plot=None,
                flights=1, set=[], physics="native", airframe="px4_sihsim_quadx")
    args.update(overrides)
    return argparse.Namespace(**args)


def check_flight(summary: dict) -> None:
    assert summary["arrived"], summary["service_events"]
    assert summary["landed"], summary["service_events"]
    assert summary["min_clearance_m"] > 0.0          # never touched a pillar
    assert summary["ground_contacts"] == 0, summary["service_events"]
    assert summary["land_ack"] == mavlink.MAV_RESULT_ACCEPTED
    assert summary["mean_error_m"] < 0.5
    assert summary["success"]
    # the setpoint stream kept its 100 Hz rhythm, and zenoh carried the telemetry
    assert 9.0 < summary["setpoint_period_ms"] < 11.0
    assert summary["telemetry_received"].get("route/global", 0) >= 1
