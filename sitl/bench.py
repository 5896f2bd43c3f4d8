"""`python -m sitl.bench`: how much faster than real time the stepping SITL runs.

Flies the stepping-mode vehicle (400 Hz physics and inner loop, the depth sensor on, wind
and noise on) through a 499-pillar forest in two phases: under the SITL's own position
hold (its 50 Hz position loop runs in Python) and in OFFBOARD with attitude setpoints
at 20 Hz, as the service flies it. The real-time factor is simulated seconds per wall
second.
"""

from __future__ import annotations

import argparse
import logging
import time
from typing import Optional, Sequence

import numpy as np
from tqdm import tqdm

from kinojgm_onboard.bench.report import format_table, write_json

from kinojgm_onboard.rotation import thrust_to_attitude
from sitl.autopilot import MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_SET_MODE, MAV_CMD_NAV_TAKEOFF
from sitl.config import G_MPS2, DisturbanceSettings, SimConfig, WorldSettings
from sitl.vehicle import SimVehicle

SETPOINT_PERIOD_S = 0.05


def _phase(v: SimVehicle, seconds: float, offboard: bool, bar: tqdm) -> dict:
    # the attitude and thrust that cancel the nominal wind (the noise makes it wander)
    q_sp, a = thrust_to_attitude(np.array([0.0, 0.0, G_MPS2]) - v.disturbance.nominal_W_mps2,
                                 0.0)
    thrust = a / G_MPS2 * v.physics.airframe.hover_thrust
    t0, scans = v.t_s, 0
    wall0 = time.perf_counter()
    end = v.t_s + seconds
    while v.t_s < end - 1e-9:
        if offboard:
            v.set_attitude_target(q_sp, thrust)
        v.advance(v.t_s + SETPOINT_PERIOD_S)
        scans += len(v.frames)
        v.frames.clear()
        bar.update(SETPOINT_PERIOD_S)
    wall = time.perf_counter() - wall0
    return {"sim_s": v.t_s - t0, "wall_s": wall, "rtf": (v.t_s - t0) / wall,
            "depth_frames": scans}


def run(seconds: float, obstacles: int, seed: int) -> dict:
    cfg = SimConfig(world=WorldSettings(obstacles=obstacles, seed=seed),
                    disturbance=DisturbanceSettings(nominal_W_mps2=(0.0, 2.0, 0.0),
                                                    noise_sigma_mps2=0.25))
    v = SimVehicle(cfg)
    v.command(MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))
    v.command(MAV_CMD_NAV_TAKEOFF, ())
    results = []
    with tqdm(total=2 * seconds, unit="sim s", desc="sitl", leave=False) as bar:
        hold = _phase(v, seconds, offboard=False, bar=bar)
        for _ in range(3):  # prime the setpoint stream, then enter OFFBOARD
            v.set_attitude_target([1.0, 0.0, 0.0, 0.0], v.physics.airframe.hover_thrust)
            v.advance(v.t_s + SETPOINT_PERIOD_S)
        v.command(MAV_CMD_DO_SET_MODE, (1.0, 6.0, 0.0))
        off = _phase(v, seconds, offboard=True, bar=bar)
    results.append({"phase": "position_hold", **hold})
    results.append({"phase": "offboard_attitude", **off})
    return {"physics_hz": cfg.physics.rate_hz, "sensor_hz": cfg.sensor.rate_hz,
            "sensor_rays": int(np.prod(cfg.sensor.pixels)), "obstacles": obstacles,
            "results": results}


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl.bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=60.0, help="simulated seconds per phase")
    p.add_argument("--quick", action="store_true", help="10 simulated seconds per phase")
    p.add_argument("--obstacles", type=int, default=499)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", help="write the report here")
    args = p.parse_args(argv)
    logging.getLogger("sitl").setLevel(logging.ERROR)  # a drifting hover may touch a pillar
    report = run(10.0 if args.quick else args.seconds, args.obstacles, args.seed)
    rows = [[r["phase"], r["sim_s"], r["wall_s"], r["rtf"], r["depth_frames"]]
            for r in report["results"]]
    print(f"SITL stepping mode: {report['physics_hz']:.0f} Hz physics, depth sensor "
          f"{report['sensor_rays']} rays at {report['sensor_hz']:.0f} Hz, "
          f"{report['obstacles']} pillars, wind [0, 2, 0] + noise")
    print(format_table(["phase", "sim s", "wall s", "x real time", "depth frames"], rows))
    if args.json:
        write_json(args.json, report)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
