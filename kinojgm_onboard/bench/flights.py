"""`python -m kinojgm_onboard.bench flights`: the paper's Table II in the stepping SITL.

Three methods fly the same forests, starts and goals under the disturbances [0, 2, 0] and
[-1, 2, 0] m/s^2 plus noise (std 0.25, bound 0.5), through the same core the service
runs (kinojgm_onboard.autonomy):
- KinoJGM: Kino-JSS + GP-MPC;
- Wu: Kino-RS + NMPC (the MPC with e_f, no GP);
- Zhou + GP-MPC: Kino-RS + GP-MPC.
The GP is trained first by the MPC benchmark's figure-eight flights (bench/mpc.py). A
flight succeeds when the vehicle comes to rest within 0.5 m of the goal inside the time
limit without touching a pillar. Flight time counts to arrival; the position error is
the mean distance to the planned route's reference point over the flight. The time is
also given over the cases that every method completed. As in the service, a search's
route arrives when the search's wall time has passed in simulated time, while the vehicle
flies on (--no-search-latency: at once, as if searches took no time).

Differences from the paper's setup, stated: with --map known (the default) the forest is
known to the planner from the start; --map sensed maps it from the SITL's depth frames as
the service does (unobserved space free for the search, the safe route only through
observed space); forests have 249 pillars on the 40 x 40 x 5 m map by default
(--obstacles).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections import Counter
from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np

from kinojgm_onboard.autonomy import Autonomy
from kinojgm_onboard.bench.campaign import default_workers, run_campaign
from kinojgm_onboard.bench.mpc import advance_with_imu, train_gp
from kinojgm_onboard.bench.report import format_table, write_json
from kinojgm_onboard.bench.routes import with_overrides
from kinojgm_onboard.config import MPCSettings, PlanningSettings, ServiceConfig, VehicleParams
from kinojgm_onboard.estimation.force_source import ForceSource
from kinojgm_onboard.mapping.observed_space import ObservedSpace
from kinojgm_onboard.mapping.voxel_map import VoxelMap
from kinojgm_onboard.service.supervisor import NoRouteTimer
from sitl.config import DisturbanceSettings, SensorSettings, SimConfig, WorldSettings
from sitl.vehicle import SimVehicle

METHODS = {  # name: (planner, mpc model)
    "KinoJGM": ("kino_jss", "gp_mpc"),
    "Wu": ("kino_rs", "nmpc"),
    "Zhou + GP-MPC": ("kino_rs", "gp_mpc"),
}
DISTURBANCES = [(0.0, 2.0, 0.0), (-1.0, 2.0, 0.0)]
TICK_S = 0.05
RHYTHMS = ("one_call", "prepared")   # how a tick runs the MPC (flight()'s rhythm)


class PlanningThread:
    """The service's planning thread in simulated time: one search at a time, and its
    route installed at the first tick after the search's wall time (by ``wall_clock``)
    has passed in simulated time; with latency off, at once. The vehicle flies its old
    route, or holds, meanwhile."""

    def __init__(self, auto: Autonomy, latency: bool = True,
                 wall_clock: Callable[[], float] = time.perf_counter) -> None:
        self.auto, self.latency, self.wall_clock = auto, latency, wall_clock
        self.searching = None          # (request, route, simulated time it arrives)

    def tick(self, t_s: float, x: np.ndarray, e_f: np.ndarray) -> None:
        """Before the control tick at t_s: start a search if one is due, install a route
        whose time has come. x (13,), e_f (3,)."""
        if self.searching is None:
            req = self.auto.plan_request(t_s, x, e_f)
            if req is not None:
                t0 = self.wall_clock()
                route = self.auto.solve(req)
                wall_s = self.wall_clock() - t0 if self.latency else 0.0
                self.searching = (req, route, t_s + wall_s)
        if self.searching is not None and t_s >= self.searching[2] - 1e-9:
            self.auto.accept(t_s, self.searching[0], self.searching[1])
            self.searching = None


def flight(method: str, disturbance, obstacles: int, seed: int, start, goal, gp,
           limit_s: float, margin_m: float,
           planning: Optional[PlanningSettings] = None, sensed: bool = False,
           search_latency: bool = True, vehicle: Optional[SimConfig] = None,
           record_dir: Optional[str] = None, mpc: Optional[MPCSettings] = None,
           rhythm: str = "one_call") -> dict:
    """One flight; search_latency: see PlanningThread; vehicle: a SimConfig whose vehicle,
    physics and inner loop the SITL flies (default: config/sim.yaml's); record_dir: write
    an MCAP recording of it there (simulated time; for Foxglove and `kinojgm-onboard
    plot`); mpc: the MPC's settings (its model is the method's). rhythm: one_call, each
    tick's QP built and solved at once; prepared, as the service runs it: after each tick
    the next one's QP is prepared (Autonomy.prepare), and the tick solves it with the state
    when its inputs still match (RHYTHMS)."""
    if rhythm not in RHYTHMS:
        raise ValueError(f"rhythm must be one of {RHYTHMS}, not {rhythm!r}")
    planner, model = METHODS[method]
    cfg = ServiceConfig()
    planning = planning or cfg.planning
    cfg = dataclasses.replace(
        cfg, mpc=dataclasses.replace(mpc or cfg.mpc, model=model),
        planning=dataclasses.replace(planning, search=dataclasses.replace(
            planning.search, margin_m=margin_m)))
    sim = SimVehicle(dataclasses.replace(
        vehicle or SimConfig(),
        world=WorldSettings(obstacles=obstacles, seed=seed, start_W_m=tuple(start),
                            goal_W_m=tuple(goal)),
        disturbance=DisturbanceSettings(nominal_W_mps2=tuple(disturbance),
                                        noise_sigma_mps2=0.25),
        sensor=SensorSettings(enabled=sensed)))
    sim.hover_in_offboard(start)
    world = sim.world
    observed = None
    if sensed:      # as the service maps: an empty map that the depth frames fill
        vmap = VoxelMap.empty(world.origin_m, world.size_m, cfg.planning.map_resolution_m,
                              ceiling_m=cfg.mapping.ceiling_m)
        vmap.esdf_cap_m = cfg.mapping.esdf_max_m
        if cfg.mapping.track_observed:
            observed = ObservedSpace(world.origin_m, world.size_m, cfg.mapping.observed_cell_m)
        sim.capture_frame()                           # what the camera sees at the start
    else:
        vmap = VoxelMap.from_boxes(world.boxes, world.origin_m, world.size_m,
                                   cfg.planning.map_resolution_m, cfg.mapping.ceiling_m)
    auto = Autonomy(cfg, vmap, gp if model == "gp_mpc" else None,
                    np.random.default_rng(seed), planner=planner, clock=time.perf_counter,
                    observed=observed)
    # as the service starts: load the compiled search and MPC before the clock runs, so
    # the first search's budget is not spent loading (or compiling) them
    auto.warm_up(np.asarray(start, float))
    if cfg.estimation.hover_thrust_from_fc:   # as the service reads MPC_THR_HOVER at link up,
        auto.hover_thrust_first_guess(sim.autopilot.hover_thrust)   # after its warm-up
    hover_thrust_start = auto.mpc.hover_thrust
    rec = _recorder(record_dir, cfg, method, disturbance, seed, sim, world, sensed) \
        if record_dir else None
    recorded_route = None
    if rec is not None:
        auto.attach_journal(rec.journal)
    auto.set_goal(np.asarray(goal, float))
    t0 = sim.t_s
    errors, path, commands = [], [], []
    events: Counter = Counter()
    no_route = NoRouteTimer()                   # the service's no-route timer, as it runs
    no_route_failsafe_s: Optional[float] = None
    arrived = False
    planning_thread = PlanningThread(auto, search_latency)
    refit_rng = np.random.default_rng(seed)
    forces = ForceSource(cfg.estimation)      # the estimates as the service takes them (n_f)
    while sim.t_s - t0 < limit_s:
        while sim.frames:
            frame = sim.frames.popleft()
            auto.add_depth_frame(sim.sensor.camera, frame.p_W_m, frame.q_WB, frame.points_W_m)
        forces.external(sim.t_s, sim.force_estimate_W(), "sitl")
        x, e_f = sim.xs[:13].copy(), forces.current(sim.t_s)[0]
        planning_thread.tick(sim.t_s, x, e_f)
        sp = auto.control(sim.t_s, x, e_f)
        if rhythm == "prepared":
            auto.prepare(sim.t_s + TICK_S, e_f)
        while auto.state.events:            # the core's own account, counted by kind
            events[event_kind(auto.state.events.popleft()[1])] += 1
        # when the service's supervisor would start its no-route failsafe (hover, hold,
        # land): a flight that times out without it is one the service hovers on
        route_missing_s = no_route.update(sim.t_s, not auto.routed(sim.t_s, cfg.failsafe.look_s))
        if no_route_failsafe_s is None and route_missing_s > cfg.failsafe.no_route_s:
            no_route_failsafe_s = float(sim.t_s - t0)
        if rec is not None:
            recorded_route = _record_tick(rec, sim.t_s, sp, x, auto, recorded_route)
        if auto.online_gp is not None:   # the service refits on a worker; here at once
            auto.online_gp.refit_now(sim.t_s, auto.mpc.gp_inducing, refit_rng)
        sim.set_attitude_target(sp.q_WB, sp.thrust, w_B_radps=sp.w_B_radps)
        advance_with_imu(sim, auto.learned, sp.thrust, e_f, TICK_S)
        path.append(sim.p_W_m.copy())
        commands.append(np.r_[sp.thrust, sp.w_B_radps])
        route = auto.state.route
        if route is not None:
            ref = route.state_at(np.array([sim.t_s - route.t0_s]))[0][0]
            errors.append(float(np.linalg.norm(sim.p_W_m - ref)))
        if sim.collisions or sim.ground_contacts:
            break
        if np.linalg.norm(sim.p_W_m - goal) < 0.5 and np.linalg.norm(sim.v_W_mps) < 0.5:
            arrived = True
            break
    if rec is not None:
        rec.close()
    # the command's change from tick to tick, RMS: the bang-bang of a hold on a corridor
    # face swung the thrust 0.05 <-> 0.9 every tick; a steady cruise changes it little
    step = np.diff(np.array(commands), axis=0) if len(commands) > 1 else np.zeros((1, 4))
    return {"method": method, "disturbance": list(disturbance), "seed": seed,
            "success": bool(arrived and sim.collisions == 0 and sim.ground_contacts == 0),
            "flight_time_s": float(sim.t_s - t0), "collisions": int(sim.collisions),
            "ground_contacts": int(sim.ground_contacts), "max_tilt_deg": sim.max_tilt_deg,
            "mean_error_m": float(np.mean(errors)) if errors else None,
            "min_clearance_m": float(sim.min_clearance_m), "plans": auto.state.plans,
            "plan_failures": auto.state.plan_failures,
            "ticks_behind_safe_end": auto.state.ticks_behind_safe_end,
            "ticks": len(commands), "prepared_ticks": auto.state.prepared_ticks,
            "hover_thrust_start": float(hover_thrust_start),
            "hover_thrust_end": float(auto.mpc.hover_thrust),
            "thrust_step_rms": float(np.sqrt(np.mean(step[:, 0] ** 2))),
            "thrust_step_lag1": lag1_autocorrelation(step[:, 0]),
            "rate_step_rms_radps": float(np.sqrt(np.mean(np.sum(step[:, 1:] ** 2, axis=1)))),
            "events": dict(sorted(events.items())),
            "no_route_failsafe_s": no_route_failsafe_s,
            "path": np.array(path),
            "boxes": world.boxes}


def lag1_autocorrelation(x: np.ndarray) -> Optional[float]:
    """The lag-1 autocorrelation of a series x (n,): near -1 where it alternates tick by
    tick (a thrust that answers each change with its opposite), None if too short or
    flat."""
    x = np.asarray(x, float) - np.mean(x)
    den = float(np.dot(x, x))
    return float(np.dot(x[:-1], x[1:]) / den) if len(x) > 2 and den > 0.0 else None


def table_ii_cases(seed: int, n: int) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """The n cases of --seed seed: (the flight's seed, start (3,), goal (3,)), west to
    east across the forest."""
    rng = np.random.default_rng(seed)
    return [(int(seed * 1000 + i), np.array([-18.0, rng.uniform(-12, 12), 1.0]),
             np.array([18.0, rng.uniform(-12, 12), 1.0])) for i in range(n)]


def event_kind(text: str) -> str:
    """A core event's kind, without its figures: 'plan failed', 'holding at', ... (a
    blocked stop says whether it could brake or held where it was)."""
    if "braking blocked" in text:
        return "route blocked: no clear braking path, stopping from the vehicle"
    if text.startswith("stopping from the vehicle"):
        return "stopping from the vehicle"
    if text.startswith("route blocked") and "braking at" in text:
        return f"route blocked: braking at {text.split('braking at ', 1)[1].split(' ')[0]} m/s^2"
    head = text.split(":", 1)[0]
    return "holding at" if head.startswith("holding at") else head


def _recorder(directory: str, cfg: ServiceConfig, method: str, disturbance, seed: int,
              sim: SimVehicle, world, sensed: bool):
    """A flight recorder on the simulation's clock, for one benchmark flight."""
    from kinojgm_onboard.recording.recorder import FlightRecorder
    from kinojgm_onboard.settings import render_yaml
    rec = FlightRecorder(
        Path(directory) / f"{method.replace(' ', '').replace('+', '_')}_{seed}_"
                          f"{'_'.join(f'{d:g}' for d in disturbance)}",
        clock=lambda: sim.t_s, timesync=None,
        metadata={"source": "bench flights", "method": method, "seed": seed,
                  "disturbance_mps2": list(disturbance), "map": "sensed" if sensed else "known",
                  "replayable": False,
                  "why_not_replayable": "the benchmark builds its map and refits its GP its "
                                        "own way, not as the service does"},
        attachments={"config.yaml": render_yaml(cfg).encode()},
        prior_boxes=None if sensed else world.boxes)
    rec.start()
    return rec


def _record_tick(rec, t_s: float, sp, x: np.ndarray, auto: Autonomy, last_route):
    """What a plot and Foxglove need of one tick: the output (with its reference), the
    setpoint and pose, and the route whenever a new one is flown (returns it)."""
    rec.journal("output", t_s=sp.t_s, q_WB=sp.q_WB, thrust=sp.thrust, w_B_radps=sp.w_B_radps,
                mpc_status=sp.mpc_status, reference=auto.state.reference)
    rec.setpoint(t_s, sp, False, x)
    route = auto.state.route
    if route is not None and route is not last_route:
        t = np.linspace(0.0, route.duration_s, 60)
        rec.telemetry(t_s, "route/global", {"t0_s": route.t0_s, "p_W_m": route.state_at(t)[0]})
    mpc = auto.state.mpc
    if mpc is not None:
        rec.telemetry(t_s, "mpc", {"t_s": t_s, "status": mpc.status.value,
                                   "pred_p_W_m": mpc.predicted_x[:, 0:3]})
    return route if route is not None else last_route


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m kinojgm_onboard.bench flights",
                                description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--flights", type=int, default=10, help="flights per method and "
                                                            "disturbance")
    p.add_argument("--quick", action="store_true", help="3 flights each, short GP training")
    p.add_argument("--obstacles", type=int, default=249)
    p.add_argument("--margin", type=float, default=0.2, help="planning clearance beyond the "
                                                              "vehicle radius (m)")
    p.add_argument("--limit", type=float, default=60.0, help="time limit per flight (s)")
    p.add_argument("--case", type=int, action="append", default=None, metavar="I",
                   help="fly only case I of the --flights cases (0-based, repeatable): "
                        "to re-fly one flight of a run, e.g. with --record")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--map", choices=("known", "sensed"), default="known",
                   help="known: the planner has the forest from the start; sensed: it maps "
                        "the forest from the SITL's depth frames as it flies, as the "
                        "service does")
    p.add_argument("--methods", nargs="*", default=list(METHODS), choices=list(METHODS),
                   help="only these methods (default: all three)")
    p.add_argument("--json")
    p.add_argument("--plot")
    p.add_argument("--no-search-latency", action="store_true",
                   help="install each search's route at once, as if searches took no time "
                        "(default: it arrives when the search's wall time has passed in "
                        "simulated time, as in the service)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a planning setting for every method, as bench routes' "
                        "--set (e.g. kino_jss.lambda_heu=2)")
    p.add_argument("--mpc-set", action="append", default=[], metavar="KEY=VALUE",
                   help="override an MPC setting for every method (its model stays the "
                        "method's), e.g. corridor_walls=as_built")
    p.add_argument("--workers", type=int, default=None,
                   help="flights side by side in local processes (default: the machine's "
                        "cores with --no-search-latency, whose flights are deterministic; "
                        "else 1, since flights beside each other slow each other's "
                        "searches, whose wall time is flown)")
    p.add_argument("--record", metavar="DIR",
                   help="an MCAP recording of every flight in DIR (simulated time; open "
                        "in Foxglove, or `kinojgm-onboard plot`)")
    p.add_argument("--ray", metavar="ADDRESS",
                   help="fan the flights out over a Ray cluster (auto, local or "
                        "HOST:PORT; pip install -e '.[ray]')")
    args = p.parse_args(argv)
    workers = args.workers if args.workers is not None else (
        default_workers() if args.no_search_latency else 1)
    planning = with_overrides(PlanningSettings(), args.set)
    mpc = with_overrides(MPCSettings(), args.mpc_set, "mpc", "--mpc-set")
    n = 3 if args.quick else args.flights
    vehicle = VehicleParams()
    gp, _ = train_gp(vehicle, args.quick, args.seed)
    cases = table_ii_cases(args.seed, n)
    if args.case:
        if any(not 0 <= i < n for i in args.case):
            raise SystemExit(f"--case: each index must be in 0..{n - 1}")
        cases = [cases[i] for i in sorted(set(args.case))]
    methods = list(dict.fromkeys(args.methods))
    jobs = [(method, dist, args.obstacles, seed, start, goal, gp, args.limit, args.margin,
             planning, args.map == "sensed", not args.no_search_latency, None, args.record,
             mpc)
            for dist in DISTURBANCES for method in methods for seed, start, goal in cases]
    records = run_campaign(flight, jobs, workers, args.ray, desc="flights", unit="flight")
    results = []
    for dist in DISTURBANCES:
        here = [r for r in records if r["disturbance"] == list(dist)]
        # the cases every method completed: times over each method's own successes favour
        # a method that fails the hard cases
        common = {seed for seed, _, _ in cases
                  if all(r["success"] for r in here if r["seed"] == seed)}
        for method in methods:
            rec = [r for r in here if r["method"] == method]
            ok = [r for r in rec if r["success"]]
            errs = [r["mean_error_m"] for r in rec if r["mean_error_m"] is not None]
            both = [r["flight_time_s"] for r in ok if r["seed"] in common]
            results.append({
                "method": method, "disturbance": list(dist), "n": len(rec),
                "success_rate": len(ok) / len(rec),
                "flight_time_s": float(np.mean([r["flight_time_s"] for r in ok])) if ok else None,
                "common_n": len(common),
                "flight_time_common_s": float(np.mean(both)) if both else None,
                "mean_error_m": float(np.mean(errs)) if errs else None,
                "collisions": int(sum(r["collisions"] for r in rec)),
                # the body's least distance to a pillar, and the flights that came closer
                # than the planning margin the routes promise
                "least_clearance_m": float(min(r["min_clearance_m"] for r in rec)),
                "under_margin": int(sum(r["min_clearance_m"] < args.margin for r in rec)),
                "thrust_step_rms": float(np.mean([r["thrust_step_rms"] for r in rec])),
            })

    def f(x, fmt):
        return "-" if x is None else format(x, fmt)

    rows = [[str(r["disturbance"]), r["method"], r["n"], f"{100 * r['success_rate']:.0f}%",
             f(r["flight_time_s"], ".2f"), f"{f(r['flight_time_common_s'], '.2f')} "
             f"({r['common_n']})", f(r["mean_error_m"], ".3f"), r["collisions"],
             f(r["least_clearance_m"], ".3f"), r["under_margin"],
             f(r["thrust_step_rms"], ".3f")]
            for r in results]
    print(format_table(["disturbance", "method", "n", "success", "time (s)",
                        "time, cases all completed (s)", "err (m)", "collisions",
                        "least clearance (m)", f"under {args.margin:g} m",
                        "thrust step RMS"], rows))
    if args.json:
        write_json(args.json, {"map": args.map, "search_latency": not args.no_search_latency,
                               "workers": "ray" if args.ray else workers,
                               "obstacles": args.obstacles,
                               "margin_m": args.margin, "limit_s": args.limit,
                               "gp_inducing": gp.inducing, "overrides": args.set,
                               "mpc_overrides": args.mpc_set,
                               "results": results,
                               "flights": [{k: v for k, v in r.items()
                                            if k not in ("path", "boxes")} for r in records]})
        print(f"wrote {args.json}")
    if args.plot:
        _plot(args.plot, records, cases)
    return 0


def _plot(directory: str, records: list[dict], cases) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    colours = {"KinoJGM": "tab:blue", "Wu": "tab:orange", "Zhou + GP-MPC": "tab:green"}
    for dist in DISTURBANCES:
        seed = cases[0][0]
        recs = [r for r in records if r["seed"] == seed and r["disturbance"] == list(dist)]
        fig, ax = plt.subplots(figsize=(8, 8))
        for b in recs[0]["boxes"]:
            ax.add_patch(Rectangle((b[0], b[1]), b[3] - b[0], b[4] - b[1], color="0.6"))
        for r in recs:
            ax.plot(r["path"][:, 0], r["path"][:, 1], color=colours[r["method"]], lw=1.5,
                    label=f"{r['method']}: {'ok' if r['success'] else 'fail'}, "
                          f"{r['flight_time_s']:.1f} s, err {r['mean_error_m'] or 0:.2f} m")
        ax.plot(*cases[0][1][:2], "go")
        ax.plot(*cases[0][2][:2], "r*", ms=12)
        ax.set(xlim=(-20, 20), ylim=(-20, 20), aspect="equal", xlabel="x [m]", ylabel="y [m]",
               title=f"flights in disturbance {list(dist)} m/s^2 + noise")
        ax.legend(loc="upper left", fontsize=8)
        fig.tight_layout()
        fig.savefig(out / f"flights_{dist[0]:+.0f}_{dist[1]:+.0f}.png", dpi=100)
        plt.close(fig)
