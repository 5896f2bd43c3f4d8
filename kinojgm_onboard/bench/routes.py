"""`python -m kinojgm_onboard.bench routes`: the paper's Table I, Kino-JSS against Kino-RS.

On 40 x 40 x 5 m random forests of 499, 249 and 149 pillars (max velocity 3 m/s, max
acceleration 2 m/s^2), both planners get the same maps, the same start/goal pairs
(start (-18, y0, 1), goal (18, y1, 1)) and the same map, collision, propagation and
heuristic code. A trial succeeds only when the route reaches the goal and, sampled every
10 ms (the final one-shot included), keeps the vehicle radius from every true pillar,
stays in the map and within the velocity and acceleration limits. Planning time is wall
time of ``plan()`` (the map and its distance field are built beforehand, as a mapping
thread would); control cost is the integral of |a|^2 dt; "route s" is the route's duration.

--cases FILE runs an external set instead: an .npz with ``boxes`` (maps, M, 6),
``starts`` and ``goals`` (maps, K, 3), ``size`` (3) and ``origin`` (3). --suite runs the
varied held-out suite of bench/suite.py instead. Every run prints per-case paired
differences (Kino-JSS less Kino-RS, mean and standard error); the suite also prints
issue 17's targets at 499 obstacles.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Optional, Sequence, TypeVar

import numpy as np
from kinojgm_onboard.bench.anchor_routes import STATUS_NAMES, route_of, run_anchor
from kinojgm_onboard.bench.campaign import run_campaign
from kinojgm_onboard.bench.report import format_mean_se, format_table, mean_se, write_json
from kinojgm_onboard.config import PlanningSettings, VehicleParams
from kinojgm_onboard.mapping.voxel_map import VoxelMap
from kinojgm_onboard.planning.kino_jss import KinoJSS
from kinojgm_onboard.planning.kino_rs import KinoRS
from kinojgm_onboard.planning.route import KinoRoute
from kinojgm_onboard.planning.search import (RoutePlanner, SearchProblem, SearchStatus,
                                             warm_up_guide)
from kinojgm_onboard.settings import ConfigError, from_mapping, mapping_from_assignments
from kinojgm_onboard.bench.suite import GENERATORS, ORIGIN, SIZE, Case, cylinder_signed_distance
from kinojgm_onboard.bench.suite import generate as generate_suite
from sitl.world import box_signed_distance, random_forest

T = TypeVar("T")


def generate_cases(obstacles: int, maps: int, pairs: int, seed: int) -> list[Case]:
    cases = []
    for m in range(maps):
        rng = np.random.default_rng([seed, obstacles, m])
        starts = np.column_stack([np.full(pairs, -18.0), rng.uniform(-15, 15, pairs),
                                  np.ones(pairs)])
        goals = np.column_stack([np.full(pairs, 18.0), rng.uniform(-15, 15, pairs),
                                 np.ones(pairs)])
        world = random_forest(obstacles, rng, start_W_m=tuple(starts[0]),
                              goal_W_m=tuple(goals[0]), keep_out_W_m=np.vstack([starts, goals]),
                              clearance_m=2.0)
        cases.append(Case(world.boxes, starts, goals, world.origin_m, world.size_m, obstacles))
    return cases


def load_cases(path: str) -> list[Case]:
    data = np.load(path, allow_pickle=False)
    boxes, starts, goals = data["boxes"], data["starts"], data["goals"]
    if boxes.ndim != 3 or boxes.shape[2] != 6 or starts.shape != goals.shape or \
            starts.ndim != 3 or len(starts) != len(boxes):
        raise ValueError(f"{path}: expected boxes (maps, M, 6), starts and goals (maps, K, 3)")
    return [Case(boxes[i], starts[i], goals[i], np.asarray(data["origin"], float),
                 np.asarray(data["size"], float), boxes.shape[1]) for i in range(len(boxes))]


def check_route(route: KinoRoute, goal: np.ndarray, case: Case, radius_m: float,
                max_vel: float, max_acc: float, dt_s: float = 0.01) -> tuple[bool, str]:
    """The strict success rule (see the module docstring): (ok, reason if not)."""
    t, p, v, a = route.sample(dt_s)
    if np.linalg.norm(p[-1] - goal) > 0.05:
        return False, "does not reach the goal"
    lo, hi = case.origin, case.origin + case.size
    if np.any(p < lo) or np.any(p > hi):
        return False, "leaves the map"
    if np.abs(v).max() > max_vel + 1e-6:
        return False, f"velocity {np.abs(v).max():.2f} m/s over the limit"
    if np.abs(a).max() > max_acc + 1e-6:
        return False, f"acceleration {np.abs(a).max():.2f} m/s^2 over the limit"
    b = case.boxes
    near = b[(b[:, 3] >= p[:, 0].min() - 1) & (b[:, 0] <= p[:, 0].max() + 1)
             & (b[:, 4] >= p[:, 1].min() - 1) & (b[:, 1] <= p[:, 1].max() + 1)]
    c = case.cylinders
    near_c = c[(c[:, 0] + c[:, 2] >= p[:, 0].min() - 1) & (c[:, 0] - c[:, 2] <= p[:, 0].max() + 1)
               & (c[:, 1] + c[:, 2] >= p[:, 1].min() - 1)
               & (c[:, 1] - c[:, 2] <= p[:, 1].max() + 1)]
    for chunk in np.array_split(p, max(1, len(p) // 500)):
        if (len(near) and box_signed_distance(chunk, near).min() < radius_m) or \
                (len(near_c) and cylinder_signed_distance(chunk, near_c).min() < radius_m):
            return False, "comes closer than the vehicle radius to an obstacle"
    if p[:, 2].min() < radius_m:
        return False, "touches the ground"
    return True, ""


def warm_up(planners: list[RoutePlanner], planning: PlanningSettings) -> None:
    """Load (or compile) the search kernels once, outside the timed runs."""
    vmap = VoxelMap.empty(ORIGIN, SIZE, planning.map_resolution_m)
    problem = SearchProblem(np.array([-18.0, 0.0, 1.0]), np.zeros(3), np.array([18.0, 0.0, 1.0]))
    for planner in planners:
        planner.plan(vmap, problem, time.perf_counter)
    if planning.search.guide_cell_m is not None:
        warm_up_guide()


def noise_seed(seed: int, density: int, ci: int, k: int, generator: str) -> tuple:
    """Kino-JSS's noise seed (Alg. 3 line 1) for pair k of map ci: per case, so a route is
    the same whichever trials ran before it, in whichever process."""
    return (seed, density, ci, k) if generator == "forest" else \
        (seed, density, ci, k, 1 + list(GENERATORS).index(generator))


def planners_for(planning: PlanningSettings, radius_m: float,
                 seed: int) -> list[RoutePlanner]:
    """Kino-JSS and Kino-RS with the same clearance."""
    clearance = radius_m + planning.search.margin_m
    return [KinoJSS(planning.search, planning.kino_jss, clearance, np.random.default_rng(seed)),
            KinoRS(planning.search, clearance)]


def map_trials(density: int, ci: int, case: Case, planning: PlanningSettings,
               radius_m: float, seed: int) -> list[dict]:
    """Both planners on every start/goal pair of one map: a campaign's job (the planners
    are built here, in the worker). Kino-JSS's noise (Alg. 3 line 1) is seeded per pair,
    so a route is the same whichever trials ran before it, in whichever process."""
    s = planning.search
    planners = planners_for(planning, radius_m, seed)
    warm_up(planners, planning)
    vmap = case.voxel_map(planning.map_resolution_m)
    vmap.esdf()
    if planning.kino_jss.flat_first_min_full_height is not None:
        vmap.full_height_fraction()  # the map's own preprocessing, untimed like its ESDF
    records = []
    for k, (start, goal) in enumerate(zip(case.starts, case.goals)):
        problem = SearchProblem(start, case.start_v(k), goal)
        planners[0].reseed(np.random.default_rng(noise_seed(seed, density, ci, k,
                                                            case.generator)))
        for planner in planners:
            t0 = time.perf_counter()
            result = planner.plan(vmap, problem, time.perf_counter)
            elapsed = time.perf_counter() - t0
            ok, why = False, result.message or result.status.value
            cost = None
            if result.status is SearchStatus.REACHED and result.route is not None:
                ok, why = check_route(result.route, goal, case, radius_m, s.max_vel_mps,
                                      s.max_acc_mps2)
                cost = result.route.control_cost()
            records.append(_record(planner.name, case, ci, k, elapsed * 1e3,
                                   result.status.value, ok, why, cost, result.route,
                                   result.expansions, result.insertions))
    return records


def _record(planner: str, case: Case, ci: int, k: int, time_ms: float, status: str, ok: bool,
            why: str, cost: Optional[float], route: Optional[KinoRoute], expansions: int,
            insertions: int) -> dict:
    """One trial: planner on pair k of map ci, as rows_of and the JSON read it."""
    return {"planner": planner, "generator": case.generator, "obstacles": case.obstacles,
            "map": ci, "pair": k, "time_ms": time_ms, "success": ok, "status": status,
            "why": "" if ok else why, "ctrl_cost": cost, "expansions": expansions,
            "duration_s": route.duration_s if ok else None, "insertions": insertions,
            "route": route}


def run(cases: dict, planning: PlanningSettings, radius_m: float,
        seed: int = 0, workers: int = 1, ray_address: Optional[str] = None
        ) -> tuple[list[dict], list[dict]]:
    """All trials of both planners, a map per job; ``cases`` maps a label (a density, or
    a suite's (generator, density)) to its maps. Returns (per-trial records, per-(planner,
    generator, density) rows)."""
    jobs = [(case.obstacles, ci, case, planning, radius_m, seed)
            for group in cases.values() for ci, case in enumerate(group)]
    records = [r for recs in run_campaign(map_trials, jobs, workers, ray_address,
                                          desc="routes", unit="map") for r in recs]
    return records, rows_of(records, [p.name for p in planners_for(planning, radius_m, seed)])


def rows_of(records: list[dict], names: Sequence[str]) -> list[dict]:
    """Per (generator, density) and planner: time, cost, duration and success statistics."""
    rows = []
    for generator, density in dict.fromkeys((r["generator"], r["obstacles"]) for r in records):
        for name in names:
            rec = [r for r in records if r["planner"] == name and r["obstacles"] == density
                   and r["generator"] == generator]
            times = np.array([r["time_ms"] for r in rec])
            costs = np.array([r["ctrl_cost"] for r in rec if r["success"]])
            rows.append({
                "planner": name, "generator": generator, "obstacles": density, "n": len(rec),
                "time_ms": _stats(times), "ctrl_cost": _stats(costs),
                "duration_s": _stats(np.array([r["duration_s"] for r in rec if r["success"]])),
                "success_rate": float(np.mean([r["success"] for r in rec])) if rec else 0.0,
                "expansions_mean": float(np.mean([r["expansions"] for r in rec])),
                "insertions_mean": float(np.mean([r["insertions"] for r in rec])),
            })
    return rows


def anchor_trials(cases: dict, planning: PlanningSettings, radius_m: float, cmd: str,
                  name: str) -> list[dict]:
    """An outside planner (bench/anchor_routes.py) on the same maps and pairs as run()'s,
    judged by the same strict rule; records in run()'s form, planner ``name``."""
    s = planning.search
    clearance = radius_m + s.margin_m
    maps, keys = [], []
    for group in cases.values():
        for ci, case in enumerate(group):
            vmap = case.voxel_map(planning.map_resolution_m)
            occupied = (vmap.esdf() - vmap.error_m) < clearance
            starts = np.array([np.r_[p, case.start_v(k)] for k, p in enumerate(case.starts)])
            maps.append((occupied, vmap.origin_m, vmap.size_m, starts, case.goals))
            keys.append((ci, case))
    lines = run_anchor(cmd, maps, planning.map_resolution_m, s.max_vel_mps, s.max_acc_mps2)
    records, it = [], iter(lines)
    for ci, case in keys:
        for k, (start, goal) in enumerate(zip(case.starts, case.goals)):
            line = next(it)
            route = route_of(line, start, case.start_v(k))
            status = STATUS_NAMES.get(line["status"], str(line["status"]))
            ok, why, cost = False, status, None
            clear = False
            if route is not None and line["shot"] is not None:
                ok, why = check_route(route, goal, case, radius_m, s.max_vel_mps,
                                      s.max_acc_mps2)
                # Fast-Planner leaves the limits to its B-spline optimisation: the shot
                # does not keep them (kinodynamic_astar.cpp's computeShotTraj)
                clear = ok or check_route(route, goal, case, radius_m, np.inf, np.inf)[0]
                cost = route.control_cost()
            records.append({**_record(name, case, ci, k, float(line["time_ms"]), status, ok,
                                      why, cost, route, int(line["iterations"]), 0),
                            "success_without_limits": clear})
    return records


def paired(records: list[dict]) -> list[dict]:
    """Per (generator, density): Kino-JSS less Kino-RS on the same case, mean and its
    standard error: time over every case, control cost and route duration over the cases
    both planners solved strictly."""
    out = []
    for generator, density in dict.fromkeys((r["generator"], r["obstacles"]) for r in records):
        by_case: dict = {}
        for r in records:
            if r["generator"] == generator and r["obstacles"] == density:
                by_case.setdefault((r["map"], r["pair"]), {})[r["planner"]] = r
        pairs = [c for c in by_case.values() if "kino_jss" in c and "kino_rs" in c]
        both = [c for c in pairs if c["kino_jss"]["success"] and c["kino_rs"]["success"]]

        def diff(key, group):
            mean, se = mean_se([c["kino_jss"][key] - c["kino_rs"][key] for c in group])
            return {"mean": mean, "se": se}
        out.append({"generator": generator, "obstacles": density, "n": len(pairs),
                    "both_solved": len(both), "time_ms_diff": diff("time_ms", pairs),
                    "ctrl_cost_diff": diff("ctrl_cost", both),
                    "duration_s_diff": diff("duration_s", both)})
    return out


# issue 17's targets for Kino-JSS on the held-out suite at 499 pillars
TARGETS = {"time_ratio_to_kino_rs": 0.5, "mean_ms_at_499": 8.0, "worst_to_mean": 5.0,
           "success_rate": 0.99}


def target_checks(rows: list[dict], pairs: list[dict]) -> list[dict]:
    """Kino-JSS against the targets, per generator at 499 pillars (all generators pooled
    last): each check's value and whether it passes."""
    out = []
    gens = sorted({r["generator"] for r in rows if r["obstacles"] == 499})
    for generator in gens + ["all"]:
        pick = [r for r in rows if r["obstacles"] == 499 and
                (generator == "all" or r["generator"] == generator)]
        jss = [r for r in pick if r["planner"] == "kino_jss"]
        rs = [r for r in pick if r["planner"] == "kino_rs"]
        if not jss or not rs:
            continue

        def pooled(rs_or_jss, key):
            n = sum(r["n"] for r in rs_or_jss)
            return sum(r[key]["mean"] * r["n"] for r in rs_or_jss if r[key]["mean"] is not None) / n
        jss_ms, rs_ms = pooled(jss, "time_ms"), pooled(rs, "time_ms")
        worst = max(r["time_ms"]["max"] for r in jss)
        success = sum(r["success_rate"] * r["n"] for r in jss) / sum(r["n"] for r in jss)
        cost = [p["ctrl_cost_diff"]["mean"] for p in pairs if p["obstacles"] == 499 and
                (generator == "all" or p["generator"] == generator) and
                p["ctrl_cost_diff"]["mean"] is not None]
        checks = {"time_ratio_to_kino_rs": (jss_ms / rs_ms, jss_ms / rs_ms <= 0.5),
                  "mean_ms_at_499": (jss_ms, jss_ms <= 8.0),
                  "worst_to_mean": (worst / jss_ms, worst / jss_ms <= 5.0),
                  "success_rate": (success, success >= 0.99),
                  "ctrl_cost_minus_kino_rs": (float(np.mean(cost)) if cost else None,
                                              bool(cost) and float(np.mean(cost)) <= 0.0)}
        out.append({"generator": generator,
                    **{k: {"value": v, "pass": bool(ok)} for k, (v, ok) in checks.items()}})
    return out


def component_timings(records: list[dict], cases_by_density: dict[int, list[Case]],
                      planning: PlanningSettings, radius_m: float, repeats: int = 20) -> dict:
    """Corridor time for committed routes, and sliding-map update time per depth cloud."""
    from kinojgm_onboard.mapping.sliding_map import SlidingVoxelMap
    from kinojgm_onboard.planning.corridor import safe_corridor
    from kinojgm_onboard.planning.local import LocalPlanner
    from sitl.config import SensorSettings
    from sitl.depth_sensor import DepthSensor
    from sitl.world import World

    density = max(cases_by_density)
    case = cases_by_density[density][0]
    vmap = VoxelMap.from_boxes(case.boxes, case.origin, case.size, planning.map_resolution_m)
    local = LocalPlanner(radius_m, planning.search.max_acc_mps2)
    corridor_ms = []
    for r in records:
        if r["planner"] != "kino_jss" or not r["success"] or r["obstacles"] != density:
            continue
        route = r["route"]
        for t in np.linspace(0.0, route.duration_s * 0.8, 4):
            p = route.state_at(np.array([t]))[0][0]
            committed = local.step(route, p, vmap).committed_route
            if committed.empty:
                continue
            poly = committed.p_W_m[::max(1, len(committed.t_s) // 3)]
            poly = np.vstack([poly, committed.p_W_m[-1]])
            t0 = time.perf_counter()
            safe_corridor(vmap, poly)
            corridor_ms.append((time.perf_counter() - t0) * 1e3)
    world = World(case.boxes, case.origin, case.size, case.starts[0], case.goals[0])
    sensor = DepthSensor(SensorSettings(), world)
    window = SlidingVoxelMap((20.0, 20.0), planning.map_resolution_m, (0.0, float(case.size[2])))
    rng = np.random.default_rng(0)
    update_ms = []
    for k in range(repeats):
        p = np.array([-18.0 + 0.5 * k, case.starts[0][1], 1.0])
        cloud = sensor.scan(p, np.array([1.0, 0, 0, 0]), rng)
        t0 = time.perf_counter()
        window.recentre(p)
        window.insert_cloud(cloud)
        update_ms.append((time.perf_counter() - t0) * 1e3)
    return {"corridor_ms": _stats(np.array(corridor_ms)), "corridor_n": len(corridor_ms),
            "map_update_ms": _stats(np.array(update_ms)), "map_update_n": len(update_ms)}


def _stats(x: np.ndarray) -> dict:
    if len(x) == 0:
        return {"mean": None, "std": None, "max": None}
    return {"mean": float(x.mean()), "std": float(x.std()), "max": float(x.max())}


def _anchor_report(cases: dict, planning: PlanningSettings, radius_m: float,
                   records: list[dict], cmd: str, name: str) -> dict:
    """Run the anchor, print its rows and our planners' time over its, per case and mean."""
    theirs = anchor_trials(cases, planning, radius_m, cmd, name)
    rows = rows_of(theirs, [name])
    print(f"\n{name} (run after ours, in this command: {cmd}):")
    print(_table(rows))
    by_case = {(r["generator"], r["obstacles"], r["map"], r["pair"]): r for r in theirs}
    ratios = []
    for row in rows:
        g, d = row["generator"], row["obstacles"]
        for planner in dict.fromkeys(r["planner"] for r in records):
            ours = [r for r in records if r["planner"] == planner and r["generator"] == g
                    and r["obstacles"] == d]
            per_case = np.array([r["time_ms"] / max(by_case[(g, d, r["map"], r["pair"])]
                                                    ["time_ms"], 1e-6) for r in ours])
            mean_ratio = float(np.mean([r["time_ms"] for r in ours]) / row["time_ms"]["mean"])
            ratios.append({"planner": planner, "generator": g, "obstacles": d,
                           "mean_time_ratio": mean_ratio,
                           "median_case_ratio": float(np.median(per_case)),
                           "max_case_ratio": float(per_case.max())})
            print(f"{g}, {d} obstacles: {planner} mean time is {mean_ratio:.2f}x {name}'s "
                  f"(per case: median {np.median(per_case):.2f}x, max {per_case.max():.1f}x)")
    clear = {d: float(np.mean([r["success_without_limits"] for r in theirs
                               if r["obstacles"] == d])) for d in {r["obstacles"] for r in theirs}}
    print(f"{name}: routes that reach the goal clear of obstacles, limits aside: "
          + ", ".join(f"{100 * v:.0f}% at {d}" for d, v in sorted(clear.items())))
    return {"name": name, "cmd": cmd, "results": rows, "ratios": ratios,
            "success_without_limits": {str(d): v for d, v in clear.items()},
            "statuses": {st: sum(r["status"] == st for r in theirs)
                         for st in dict.fromkeys(r["status"] for r in theirs)},
            "failures": [{k: r[k] for k in ("obstacles", "map", "pair", "status", "why")}
                         for r in theirs if not r["success"]][:50]}


def _table(rows: list[dict]) -> str:
    def f(v):
        return "-" if v is None else f"{v:.2f}"
    body = [[r["generator"], r["obstacles"], r["planner"], r["n"], f(r["time_ms"]["mean"]),
             f(r["time_ms"]["std"]),
             f(r["time_ms"]["max"]), f(r["ctrl_cost"]["mean"]), f(r["ctrl_cost"]["std"]),
             f(r["ctrl_cost"]["max"]), f"{100 * r['success_rate']:.1f}%",
             f(r["duration_s"]["mean"]), f"{r['expansions_mean']:.0f}",
             f"{r['insertions_mean']:.0f}"] for r in rows]
    return format_table(["generator", "obstacles", "planner", "n", "time mean ms", "std", "max",
                         "ctrl cost mean", "std", "max", "success", "route s", "expanded",
                         "inserted"], body)


def _paired_table(pairs: list[dict]) -> str:
    def f(d):
        return format_mean_se((d["mean"], d["se"]))
    return format_table(["generator", "obstacles", "cases", "both solved", "time ms",
                         "ctrl cost", "route s"],
                        [[p["generator"], p["obstacles"], p["n"], p["both_solved"],
                          f(p["time_ms_diff"]), f(p["ctrl_cost_diff"]),
                          f(p["duration_s_diff"])] for p in pairs])


def _targets_table(checks: list[dict]) -> str:
    keys = ["time_ratio_to_kino_rs", "mean_ms_at_499", "worst_to_mean", "success_rate",
            "ctrl_cost_minus_kino_rs"]

    def f(c):
        v = c["value"]
        return ("-" if v is None else f"{v:.3g}") + (" ok" if c["pass"] else " MISS")
    return format_table(["generator", "JSS / RS time (<= 0.5)", "JSS mean ms (<= 8)",
                         "worst / mean (<= 5)", "success (>= 0.99)", "cost - RS (<= 0)"],
                        [[c["generator"]] + [f(c[k]) for k in keys] for c in checks])


def _plot(directory: str, records: list[dict], cases_by_density: dict[int, list[Case]],
          count: int = 3) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    colours = {"kino_jss": "tab:blue", "kino_rs": "tab:red"}
    from matplotlib.patches import Circle
    for cases in cases_by_density.values():
        case = cases[0]
        density, generator = case.obstacles, case.generator
        for k in range(min(count, len(case.starts))):
            fig, ax = plt.subplots(figsize=(7, 7))
            for b in case.boxes:
                ax.add_patch(Rectangle((b[0], b[1]), b[3] - b[0], b[4] - b[1],
                                       color="0.6" if b[5] - b[2] >= case.size[2] else "0.8"))
            for c in case.cylinders:
                ax.add_patch(Circle((c[0], c[1]), c[2], color="0.6"))
            for r in records:
                if r["obstacles"] == density and r["generator"] == generator and \
                        r["map"] == 0 and r["pair"] == k and r["route"]:
                    _, p, _, _ = r["route"].sample(0.05)
                    ax.plot(p[:, 0], p[:, 1], color=colours.get(r["planner"], "k"), lw=1.6,
                            label=f"{r['planner']} {r['time_ms']:.0f} ms"
                                  f"{'' if r['success'] else ' (fail: ' + r['why'] + ')'}")
            ax.plot(*case.starts[k][:2], "go")
            ax.plot(*case.goals[k][:2], "r*", ms=12)
            lo, hi = case.origin, case.origin + case.size
            ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), aspect="equal",
                   title=f"{generator}, {density} obstacles, map 0, pair {k}", xlabel="x [m]",
                   ylabel="y [m]")
            ax.legend(loc="upper left", fontsize=8)
            fig.tight_layout()
            name = f"routes_{density}_{k}.png" if generator == "forest" else \
                f"routes_{generator}_{density}_{k}.png"
            fig.savefig(out / name, dpi=100)
            plt.close(fig)


def with_overrides(settings: T, items: Sequence[str], path: str = "planning",
                   source: str = "--set") -> T:
    """settings (a config section, by default planning's) with KEY=VALUE overrides,
    validated like a config file."""
    try:
        data = mapping_from_assignments(items)
        return from_mapping(type(settings), data, source=source, path=path) \
            if data else settings
    except ConfigError as exc:
        raise SystemExit(str(exc)) from exc


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m kinojgm_onboard.bench routes",
                                description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--densities", default="499,249,149")
    p.add_argument("--maps", type=int, default=20, help="maps per density")
    p.add_argument("--pairs", type=int, default=5, help="start/goal pairs per map")
    p.add_argument("--quick", action="store_true", help="2 maps x 3 pairs per density")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cases", help="an external .npz of maps and start/goal pairs")
    p.add_argument("--suite", action="store_true",
                   help="the varied suite (bench/suite.py) instead of Table I's forests: "
                        "every generator at every density, --maps maps of --pairs pairs")
    p.add_argument("--split", choices=("tune", "heldout"), default="heldout",
                   help="the suite's seeds: tune for choosing settings, heldout (default) "
                        "for reporting; the two never share a seed")
    p.add_argument("--generators", default=",".join(GENERATORS),
                   help="the suite's generators, comma-separated")
    p.add_argument("--json", help="write the report here")
    p.add_argument("--plot", help="draw a few routes of both planners into this folder")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a planning setting, e.g. kino_jss.pyramid_layers=2 or "
                        "search.max_time_s=2 (YAML values; keys as in config/default.yaml "
                        "under planning)")
    p.add_argument("--workers", type=int, default=1,
                   help="maps side by side in local processes (routes and costs as a serial "
                        "run's; times then include the processes' contention for cores, so "
                        "the tables quote serial runs)")
    p.add_argument("--anchor-cmd", metavar="CMD",
                   help="an outside planner run as CMD CASES OUT on the same maps and pairs, "
                        "after ours, in this command (bench/anchor_routes.py gives the "
                        "protocol); its times are printed as ratios to ours")
    p.add_argument("--anchor-name", default="anchor", help="its name in the tables")
    p.add_argument("--ray", metavar="ADDRESS",
                   help="fan the maps out over a Ray cluster (pip install -e '.[ray]')")
    args = p.parse_args(argv)
    planning = with_overrides(PlanningSettings(), args.set)
    vehicle = VehicleParams()
    if args.cases:
        cases = load_cases(args.cases)
        by_density = {int(cases[0].obstacles): cases}
    elif args.suite:
        maps, pairs = (1, 2) if args.quick else (args.maps, args.pairs)
        by_density = {(g, int(d)): generate_suite(g, int(d), maps, pairs, args.split)
                      for g in args.generators.split(",") for d in args.densities.split(",")}
    else:
        maps, pairs = (2, 3) if args.quick else (args.maps, args.pairs)
        by_density = {int(d): generate_cases(int(d), maps, pairs, args.seed)
                      for d in args.densities.split(",")}
    records, rows = run(by_density, planning, vehicle.radius_m, args.seed, args.workers,
                        args.ray)
    print(_table(rows))
    for row_jss, row_rs in zip(rows[0::2], rows[1::2]):
        a, b = row_jss["time_ms"]["mean"], row_rs["time_ms"]["mean"]
        if a and b:
            print(f"{row_jss['generator']}, {row_jss['obstacles']} obstacles: Kino-JSS mean "
                  f"time is {a / b:.2f} of Kino-RS's ({100 * (1 - a / b):.0f}% lower)")
    pairs_table = paired(records)
    print("\nper case, Kino-JSS less Kino-RS (mean +- standard error):")
    print(_paired_table(pairs_table))
    extra: dict = {"paired": pairs_table}
    if args.suite:
        extra["targets"] = target_checks(rows, pairs_table)
        extra["split"] = args.split
        print("\nissue 17's targets for Kino-JSS at 499 obstacles:")
        print(_targets_table(extra["targets"]))
    else:
        extra.update(component_timings(records, by_density, planning, vehicle.radius_m))
        c, u = extra["corridor_ms"], extra["map_update_ms"]
        if c["mean"] is not None:
            print(f"corridor for a committed route: mean {c['mean']:.2f} ms, max "
                  f"{c['max']:.2f} ms ({extra['corridor_n']} routes)")
        print(f"sliding-map update from one depth cloud: mean {u['mean']:.2f} ms, max "
              f"{u['max']:.2f} ms ({extra['map_update_n']} clouds)")
    if args.anchor_cmd:
        extra["anchor"] = _anchor_report(by_density, planning, vehicle.radius_m, records,
                                         args.anchor_cmd, args.anchor_name)
    trials = [{k: v for k, v in r.items() if k != "route"} for r in records]
    failures = [{k: t[k] for k in ("planner", "generator", "obstacles", "map", "pair",
                                    "status", "why", "time_ms", "expansions")}
                for t in trials if not t["success"]]
    for r in failures[:10]:
        print(f"  fail: {r['planner']} {r['obstacles']} map {r['map']} pair {r['pair']}: "
              f"{r['why']}")
    if len(failures) > 10:
        print(f"  ... and {len(failures) - 10} more (all in the JSON's failures)")
    if args.json:
        write_json(args.json, {"search": vars(planning.search), "kino_jss": vars(planning.kino_jss),
                               "recovery_planner": planning.recovery_planner,
                               "cases": "suite" if args.suite else (args.cases or "table1"),
                               "radius_m": vehicle.radius_m, "seed": args.seed,
                               "workers": "ray" if args.ray else args.workers,
                               "results": rows, **extra, "failures": failures,
                               # every trial, for pairing two runs case by case
                               "trials": trials})
        print(f"wrote {args.json}")
    if args.plot:
        _plot(args.plot, records, by_density)
    return 0
