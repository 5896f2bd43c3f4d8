"""Reduced cases of a blocked route with no clear brake: the vehicle flies its route in
an empty world (the SITL's own airframe and inner loop, the plain NMPC), a pillar
(0.4 x 0.4 m, full height) appears in the planner's map ahead_m ahead of it and side_m
to its left, and the search finds nothing. Each case's least body clearance from the
pillar over the next 3 s goes to a JSON, with whether the core found no clear brake:
python docs/bench/flights_issue17h/blocked_stops.py OUT.json. Run from a checkout; fly
two commits side by side from worktrees and compare case by case. With `--trace TICKS
AHEAD SIDE OUT.json`, one case's ticks (position, velocity, reference, thrust, body
rates, body clearance) and the core's events go to OUT.json instead.

Two grids: near (ahead 0.5-0.9 m, up to 3 m/s: mostly past saving) and farther
(ahead 0.9-1.3 m at 3 m/s, the pillar's corner just inside the straight stop)."""

import dataclasses
import json
import pathlib
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[3]
sys.path[:0] = [str(ROOT)]

from kinojgm_onboard.autonomy import Autonomy, PlanRequest  # noqa: E402
from kinojgm_onboard.bench.mpc import advance_with_imu  # noqa: E402
from kinojgm_onboard.config import ServiceConfig  # noqa: E402
from kinojgm_onboard.mapping.voxel_map import VoxelMap  # noqa: E402
from sitl.config import DisturbanceSettings, SensorSettings, SimConfig, WorldSettings  # noqa: E402
from sitl.vehicle import SimVehicle  # noqa: E402
from sitl.world import box_signed_distance  # noqa: E402

NEAR = [(t, a, s, w) for t in (8, 14, 20, 40) for a in (0.5, 0.7, 0.9)
        for s in (0.0, 0.2, 0.35) for w in (0.0, 1.5)]
FARTHER = [(t, a, s, 0.0) for t in (14, 20, 40) for a in (0.9, 1.1, 1.3)
           for s in (0.3, 0.4, 0.5)]


def case(ticks: int, ahead_m: float, side_m: float, wind_mps2: float,
         trace: list | None = None) -> dict:
    """One reduced case: ticks of flight from hover (the speed), then the pillar; each
    tick after the pillar appears goes to trace where given."""
    cfg = ServiceConfig()
    cfg = dataclasses.replace(cfg, mpc=dataclasses.replace(cfg.mpc, model="nmpc"))
    w = np.array([wind_mps2, 0.0, 0.0])
    sim = SimVehicle(SimConfig(
        world=WorldSettings(obstacles=0, seed=3, start_W_m=(-18, 0, 0), goal_W_m=(18, 0, 1)),
        disturbance=DisturbanceSettings(nominal_W_mps2=tuple(w), noise_sigma_mps2=0.25),
        sensor=SensorSettings(enabled=False)))
    sim.hover_in_offboard(np.array([-18.0, 0.0, 1.0]))
    vmap = VoxelMap.from_boxes(sim.world.boxes, sim.world.origin_m, sim.world.size_m, 0.1)
    auto = Autonomy(cfg, vmap, None, np.random.default_rng(0), clock=time.perf_counter)
    auto.set_goal(np.array([15.0, 0.0, 1.0]))

    def tick(plan: bool):
        sp = (auto.step if plan else auto.control)(sim.t_s, sim.xs[:13].copy(), w)
        sim.set_attitude_target(sp.q_WB, sp.thrust, w_B_radps=sp.w_B_radps)
        advance_with_imu(sim, auto.learned, sp.thrust, w, 0.05)
        return sp

    for _ in range(ticks):
        tick(True)
    route, t = auto.state.route, sim.t_s
    fwd = sim.v_W_mps / np.linalg.norm(sim.v_W_mps)
    c = sim.p_W_m + ahead_m * fwd + side_m * np.array([-fwd[1], fwd[0], 0.0])
    box = np.concatenate([c - [0.2, 0.2, 3.0], c + [0.2, 0.2, 3.0]])[None]
    vmap.add_boxes(box)
    vmap.esdf()
    radius = cfg.vehicle.radius_m
    start_clear = float(box_signed_distance(sim.p_W_m[None], box).min() - radius)
    speed = float(np.linalg.norm(sim.v_W_mps))
    p, v, a = (arr[0] for arr in route.state_at(np.array([t + 0.3 - route.t0_s])))
    auto.accept(t, PlanRequest("from_committed", t + 0.3, p, v, a, w, auto.goal, route,
                               blocked=True), None)
    how = auto.state.events[-1][1]
    least = np.inf
    for _ in range(60):
        sp = tick(False)
        clear = float(box_signed_distance(sim.p_W_m[None], box).min() - radius)
        least = min(least, clear)
        if trace is not None:
            trace.append(dict(t_s=sim.t_s, p_W_m=sim.p_W_m.tolist(), v_W_mps=sim.v_W_mps.tolist(),
                              reference_p_W_m=auto.state.reference[0:3].tolist(),
                              thrust=float(sp.thrust), w_B_radps=np.asarray(sp.w_B_radps).tolist(),
                              body_clearance_m=clear))
    if trace is not None:
        trace.append(dict(events=[text for _, text in auto.state.events]))
    return dict(ticks=ticks, ahead_m=ahead_m, side_m=side_m, wind_mps2=wind_mps2,
                speed_mps=speed, start_body_clearance_m=start_clear,
                no_clear_brake="braking blocked" in how, least_body_clearance_m=least,
                end_speed_mps=float(np.linalg.norm(sim.v_W_mps)))


def main() -> None:
    if sys.argv[1:2] == ["--trace"]:
        ticks, ahead_m, side_m, path = int(sys.argv[2]), float(sys.argv[3]), \
            float(sys.argv[4]), sys.argv[5]
        trace: list = []
        result = case(ticks, ahead_m, side_m, 0.0, trace)
        pathlib.Path(path).write_text(json.dumps(dict(case=result, ticks=trace), indent=1))
        return
    out = []
    for grid, cases in (("near", NEAR), ("farther", FARTHER)):
        for args in cases:
            out.append(dict(grid=grid, **case(*args)))
            print(len(out), out[-1], flush=True)
    pathlib.Path(sys.argv[1]).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
