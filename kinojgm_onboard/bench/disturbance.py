"""`python -m kinojgm_onboard.bench disturbance`: does the disturbance in Kino-JSS's search
pay (issue 17, item 1)?

Kino-JSS plans from rest to rest across random forests (held-out seeds) under each wind
E_f, with ``planning.kino_jss.disturbance`` either way:
- paper: Alg. 3 line 3: the motions are thrust inputs u, each pyramid edge the thrust that
  gives the route its acceleration along the edge as far as ``thrust_acc_mps2`` allows
  under E_f; the route flies a = u + E_fcor, checkFea bounds a, v and u;
- cost_only (the default): the motions are the route's own acceleration; E_f enters only
  the edge cost.
Each route is also planned with E_f = 0. Both are then flown under the true wind by a
point mass whose thrust, per axis, has the authority the paper mode plans with
(``--authority``, default thrust_acc_mps2): feedforward of the route's a - E_f plus a PD
on the route's position and velocity, the thrust clipped to the authority. That is the
evaluation's vehicle, not the service's controller: it prices a route as a vehicle
that has that much thrust would fly it. Reported per route: flown time to rest at the
goal, the thrust's energy int |u|^2 dt, the objective the search minimises (energy +
w_time x time), the largest deviation from the route, the time the route asks more of the
thrust than the authority, and collisions (closer than the vehicle radius to a pillar).
The paper's claim is that the route planned with the true E_f costs less. Noise is off
(force_noise_mps2 = 0) so a pair differs only by E_f.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np
from tqdm import tqdm

from kinojgm_onboard.bench.report import format_mean_se as f
from kinojgm_onboard.bench.report import format_table, mean_se, write_json
from kinojgm_onboard.bench.suite import ORIGIN, SIZE
from kinojgm_onboard.config import KinoJSSSettings, SearchSettings
from kinojgm_onboard.mapping.voxel_map import VoxelMap
from kinojgm_onboard.planning.kino_jss import KinoJSS
from kinojgm_onboard.planning.route import KinoRoute
from kinojgm_onboard.planning.search import SearchProblem, SearchStatus
from sitl.world import random_forest

CLEARANCE_M = 0.4                      # vehicle radius + the flights' 0.2 m margin
WINDS = ((0.0, 1.0, 0.0), (0.0, 2.0, 0.0), (-1.0, 2.0, 0.0))
MODES = ("cost_only", "paper")
DT_S = 0.01


RADIUS_M = 0.2                         # the vehicle's radius: closer is a collision
KP, KD = 4.0, 4.0                      # the evaluation vehicle's PD on the route (1/s^2, 1/s)
SETTLE_M, SETTLE_MPS = 0.2, 0.2        # at rest at the goal: this close and this slow
OVERTIME_S = 15.0                      # a flight ends at the latest this long after the route


@dataclass
class Flown:
    """A route flown under the true wind by the evaluation's point mass."""

    time_s: float               # until at rest at the goal (or the overtime ran out)
    arrived: bool
    thrust_energy: float        # int |u|^2 dt
    max_deviation_m: float      # from the route's position
    over_authority_s: float     # time the route's a - E_f asks more than the authority
    min_clearance_m: float      # to the true pillars (ESDF)
    path_W_m: np.ndarray        # (n, 3) the flown positions, every DT_S

    @property
    def collided(self) -> bool:
        return self.min_clearance_m < RADIUS_M


def fly(route: KinoRoute, goal: np.ndarray, e_f_W_mps2: np.ndarray, authority_mps2: float,
        vmap: VoxelMap) -> Flown:
    """Track the route under the constant wind e_f (3,) with the thrust clipped per axis to
    authority_mps2 (semi-implicit Euler, DT_S)."""
    t_ref, p_ref, v_ref, a_ref = route.sample(DT_S)
    demand = np.abs(a_ref - e_f_W_mps2).max(axis=1)
    over_s = float(np.sum(demand > authority_mps2 + 1e-6) * DT_S)
    p, v = p_ref[0].copy(), v_ref[0].copy()
    energy, worst_dev, path = 0.0, 0.0, [p.copy()]
    n_max = len(t_ref) + int(OVERTIME_S / DT_S)
    arrived, k = False, 0
    for k in range(n_max):
        i = min(k, len(t_ref) - 1)
        u = a_ref[i] - e_f_W_mps2 + KP * (p_ref[i] - p) + KD * (v_ref[i] - v)
        u = np.clip(u, -authority_mps2, authority_mps2)
        v = v + (u + e_f_W_mps2) * DT_S
        p = p + v * DT_S
        energy += float(u @ u) * DT_S
        worst_dev = max(worst_dev, float(np.linalg.norm(p - p_ref[i])))
        path.append(p.copy())
        if k >= len(t_ref) - 1 and np.linalg.norm(p - goal) < SETTLE_M and \
                np.linalg.norm(v) < SETTLE_MPS:
            arrived = True
            break
    clear = vmap.clearance(np.asarray(path[::5]))
    return Flown((k + 1) * DT_S, arrived, energy, worst_dev, over_s, float(clear.min()),
                 np.asarray(path))


def plan(vmap: VoxelMap, mode: str, start: np.ndarray, goal: np.ndarray,
         e_f: np.ndarray, settings: SearchSettings, authority_mps2: float):
    """One Kino-JSS search from rest to rest: (result, wall ms)."""
    jss = KinoJSS(settings, KinoJSSSettings(force_noise_mps2=0.0, disturbance=mode,
                                            thrust_acc_mps2=authority_mps2),
                  CLEARANCE_M, np.random.default_rng(0))
    t0 = time.perf_counter()
    result = jss.plan(vmap, SearchProblem(start, np.zeros(3), goal, e_f), time.perf_counter)
    return result, (time.perf_counter() - t0) * 1e3


def _flown_record(result, goal, e_f, authority, vmap, w_time) -> dict:
    if result.status is not SearchStatus.REACHED:
        return {"status": result.status.value}
    f = fly(result.route, goal, e_f, authority, vmap)
    return {"status": "reached", "planned_s": result.route.duration_s, "flown_s": f.time_s,
            "arrived": f.arrived, "thrust_energy": f.thrust_energy,
            "objective": f.thrust_energy + w_time * f.time_s,
            "max_deviation_m": f.max_deviation_m, "over_authority_s": f.over_authority_s,
            "min_clearance_m": f.min_clearance_m, "collided": f.collided}


def summarise(records: list[dict], mode: str, wind) -> dict:
    """Paired differences (planned with the wind less planned calm) over the cases both
    planned, each flown under the wind."""
    rec = [r for r in records if r["mode"] == mode and r["wind_mps2"] == list(wind)]
    both = [r for r in rec if r["planned_with_wind"]["status"] == "reached"
            and r["planned_calm"]["status"] == "reached"]
    out = {"mode": mode, "wind_mps2": list(wind), "n": len(rec),
           "reached": sum(r["planned_with_wind"]["status"] == "reached" for r in rec) / len(rec),
           "search_ms_mean": float(np.mean([r["search_ms"] for r in rec])),
           "paired_n": len(both)}
    for key in ("flown_s", "thrust_energy", "objective", "max_deviation_m",
                "over_authority_s"):
        out[f"{key}_diff_mean_se"] = mean_se(
            [r["planned_with_wind"][key] - r["planned_calm"][key] for r in both])
    for name in ("planned_with_wind", "planned_calm"):
        out[name] = {
            "collided": sum(r[name]["collided"] for r in both),
            "not_arrived": sum(not r[name]["arrived"] for r in both),
            "over_authority_s_mean": float(np.mean([r[name]["over_authority_s"]
                                                    for r in both])) if both else None}
    out["wind_objective_lower"] = sum(
        r["planned_with_wind"]["objective"] < r["planned_calm"]["objective"] for r in both)
    return out


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m kinojgm_onboard.bench disturbance",
                                description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--maps", type=int, default=20)
    p.add_argument("--obstacles", type=int, default=249)
    p.add_argument("--seed", type=int, default=500,
                   help="first map seed (500 on: seeds no tuning run has used)")
    p.add_argument("--authority", type=float, default=None,
                   help="thrust authority per axis (m/s^2) of the paper mode's plan and of "
                        "the evaluation's vehicle (default: thrust_acc_mps2)")
    p.add_argument("--modes", nargs="*", default=list(MODES), choices=list(MODES))
    p.add_argument("--json")
    p.add_argument("--plot", help="PNG: the first map's routes with E_f = 0 and each wind")
    args = p.parse_args(argv)
    settings = SearchSettings()
    authority = args.authority or KinoJSSSettings().thrust_acc_mps2
    # load (or compile) the search kernels first, or the first search's budget pays for it
    empty = VoxelMap.empty(ORIGIN, SIZE, 0.1)
    for mode in args.modes:
        plan(empty, mode, np.array([-2.0, 0.0, 1.0]), np.array([2.0, 0.0, 1.0]),
             np.array([0.0, 1.0, 0.0]), settings, authority)
    records = []
    drawn = {}
    with tqdm(total=args.maps * len(WINDS) * len(args.modes), desc="searches",
              unit="case") as bar:
        for i in range(args.maps):
            seed = args.seed + i
            rng = np.random.default_rng(seed)
            start = np.array([-18.0, rng.uniform(-12, 12), 1.0])
            goal = np.array([18.0, rng.uniform(-12, 12), 1.0])
            world = random_forest(args.obstacles, rng, start_W_m=tuple(start),
                                  goal_W_m=tuple(goal))
            vmap = VoxelMap.from_boxes(world.boxes, ORIGIN, SIZE, 0.1)
            for mode in args.modes:
                calm, calm_ms = plan(vmap, mode, start, goal, np.zeros(3), settings, authority)
                for wind in WINDS:
                    e_f = np.array(wind)
                    windy, ms = plan(vmap, mode, start, goal, e_f, settings, authority)
                    records.append({
                        "seed": seed, "mode": mode, "wind_mps2": list(wind), "search_ms": ms,
                        "calm_search_ms": calm_ms,
                        "planned_with_wind": _flown_record(windy, goal, e_f, authority, vmap,
                                                           settings.w_time),
                        "planned_calm": _flown_record(calm, goal, e_f, authority, vmap,
                                                      settings.w_time)})
                    if i == 0:
                        drawn.setdefault(mode, (world, vmap, goal, calm.route, {}))[4][wind] = \
                            windy.route
                    bar.update(1)
    results = [summarise(records, mode, wind) for mode in args.modes for wind in WINDS]

    print(f"wind route less calm route, both flown under the wind; thrust authority "
          f"{authority:g} m/s^2 per axis")
    print(format_table(
        ["mode", "wind (m/s^2)", "reached", "search (ms)", "paired", "flown time (s)",
         "thrust energy", "objective", "max deviation (m)", "over authority (s)",
         "objective lower", "collided wind/calm", "not arrived wind/calm"],
        [[r["mode"], str(r["wind_mps2"]), f"{100 * r['reached']:.0f}%",
          f"{r['search_ms_mean']:.1f}", r["paired_n"], f(r["flown_s_diff_mean_se"], ".2f"),
          f(r["thrust_energy_diff_mean_se"], ".1f"), f(r["objective_diff_mean_se"], ".1f"),
          f(r["max_deviation_m_diff_mean_se"], ".2f"),
          f(r["over_authority_s_diff_mean_se"], ".2f"),
          f"{r['wind_objective_lower']} of {r['paired_n']}",
          f"{r['planned_with_wind']['collided']}/{r['planned_calm']['collided']}",
          f"{r['planned_with_wind']['not_arrived']}/{r['planned_calm']['not_arrived']}"]
         for r in results]))
    if args.json:
        write_json(args.json, {"obstacles": args.obstacles, "first_seed": args.seed,
                               "maps": args.maps, "clearance_m": CLEARANCE_M,
                               "authority_mps2": authority,
                               "evaluation": {"kp": KP, "kd": KD, "dt_s": DT_S,
                                              "radius_m": RADIUS_M},
                               "search": dataclasses.asdict(settings), "results": results,
                               "cases": records})
        print(f"wrote {args.json}")
    if args.plot and drawn:
        _plot(args.plot, drawn, authority)
    return 0


def _plot(path: str, drawn: dict, authority: float) -> None:
    """Per mode: the first map's routes planned with E_f = 0 and each wind; and, under the
    strongest crosswind, the calm route and the wind's route as the evaluation's vehicle
    flies them."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle
    fig, axes = plt.subplots(len(drawn), 2, figsize=(14, 7 * len(drawn)), squeeze=False)
    colours = ("tab:orange", "tab:red", "tab:purple")
    crosswind = (0.0, 2.0, 0.0)
    for row, (mode, (world, vmap, goal, calm, windy)) in zip(axes, drawn.items()):
        for ax in row:
            for b in world.boxes:
                ax.add_patch(Rectangle((b[0], b[1]), b[3] - b[0], b[4] - b[1], color="0.6"))
            ax.set(xlim=(-20, 20), ylim=(-20, 20), aspect="equal", xlabel="x east [m]",
                   ylabel="y north [m]")
        lines = [(calm, "tab:blue", "E_f = 0")] + [
            (route, colours[k % len(colours)], f"E_f = {list(wind)}")
            for k, (wind, route) in enumerate(windy.items())]
        for route, colour, label in lines:
            if route is not None:
                pts = route.sample(0.05)[1]
                row[0].plot(pts[:, 0], pts[:, 1], color=colour, lw=1.6,
                            label=f"{label}: {route.duration_s:.2f} s")
            else:
                row[0].plot([], [], color=colour, label=f"{label}: no route")
        row[0].set_title(f"Kino-JSS routes, disturbance: {mode}")
        row[0].legend(loc="upper left", fontsize=9)
        e_f = np.array(crosswind)
        for route, colour, label in ((calm, "tab:blue", "planned with E_f = 0"),
                                     (windy.get(crosswind), "tab:red",
                                      f"planned with E_f = {list(crosswind)}")):
            if route is None:
                continue
            f = fly(route, goal, e_f, authority, vmap)
            row[1].plot(f.path_W_m[:, 0], f.path_W_m[:, 1], color=colour, lw=1.6,
                        label=f"{label}: {f.time_s:.1f} s, off the route by up to "
                              f"{f.max_deviation_m:.2f} m"
                              f"{', collides' if f.collided else ''}")
        row[1].set_title(f"flown under E_f = {list(crosswind)} m/s^2, thrust "
                         f"{authority:g} m/s^2 per axis")
        row[1].legend(loc="upper left", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
