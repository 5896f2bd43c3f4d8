"""`python -m kinojgm_onboard.bench disturbance`: does the disturbance in Kino-JSS's search
pay (issue 17, item 1)?

Kino-JSS plans from rest to rest across random forests (held-out seeds) under each wind
E_f, with ``planning.kino_jss.disturbance`` either way:
- paper: Alg. 3 line 3 as written: the motions are thrust inputs u, the route's
  acceleration is u + E_fcor, and checkFea and the edge cost take u;
- cost_only (the default): the motions are the route's own acceleration; E_f enters only
  the edge cost.
Each route is also planned with E_f = 0, and both are priced as the vehicle would fly them
under the true wind: the thrust's energy int |a - E_f|^2 dt (the route's own a, tracked
exactly) and the duration. The paper's claim is that the route planned with the true
E_f costs less. Noise is off (force_noise_mps2 = 0) so a pair differs only by E_f.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from typing import Optional, Sequence

import numpy as np
from tqdm import tqdm

from kinojgm_onboard.bench.report import format_table, write_json
from kinojgm_onboard.config import KinoJSSSettings, SearchSettings
from kinojgm_onboard.mapping.voxel_map import VoxelMap
from kinojgm_onboard.planning.kino_jss import KinoJSS
from kinojgm_onboard.planning.route import KinoRoute
from kinojgm_onboard.planning.search import SearchProblem, SearchStatus
from sitl.world import random_forest

ORIGIN, SIZE = np.array([-20.0, -20.0, 0.0]), np.array([40.0, 40.0, 5.0])
CLEARANCE_M = 0.4                      # vehicle radius + the flights' 0.2 m margin
WINDS = ((0.0, 1.0, 0.0), (0.0, 2.0, 0.0), (-1.0, 2.0, 0.0))
MODES = ("cost_only", "paper")
DT_S = 0.01


def flown_cost(route: KinoRoute, e_f_W_mps2: np.ndarray) -> float:
    """The thrust's energy int |a - E_f|^2 dt of flying the route under the wind e_f (3,)."""
    _, _, _, a = route.sample(DT_S)
    return float(np.sum((a - e_f_W_mps2) ** 2) * DT_S)


def plan(vmap: VoxelMap, mode: str, start: np.ndarray, goal: np.ndarray,
         e_f: np.ndarray, settings: SearchSettings):
    """One Kino-JSS search from rest to rest: (result, wall ms)."""
    jss = KinoJSS(settings, KinoJSSSettings(force_noise_mps2=0.0, disturbance=mode),
                  CLEARANCE_M, np.random.default_rng(0))
    t0 = time.perf_counter()
    result = jss.plan(vmap, SearchProblem(start, np.zeros(3), goal, e_f), time.perf_counter)
    return result, (time.perf_counter() - t0) * 1e3


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m kinojgm_onboard.bench disturbance",
                                description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--maps", type=int, default=20)
    p.add_argument("--obstacles", type=int, default=249)
    p.add_argument("--seed", type=int, default=500,
                   help="first map seed (500 on: seeds no tuning run has used)")
    p.add_argument("--json")
    p.add_argument("--plot", help="PNG: the first map's routes with E_f = 0 and each wind")
    args = p.parse_args(argv)
    settings = SearchSettings()
    # load (or compile) the search kernels first, or the first search's budget pays for it
    empty = VoxelMap.empty(ORIGIN, SIZE, 0.1)
    for mode in MODES:
        plan(empty, mode, np.array([-2.0, 0.0, 1.0]), np.array([2.0, 0.0, 1.0]),
             np.array([0.0, 1.0, 0.0]), settings)
    records = []
    drawn = {}
    with tqdm(total=args.maps * len(WINDS) * len(MODES), desc="searches",
              unit="case") as bar:
        for i in range(args.maps):
            seed = args.seed + i
            rng = np.random.default_rng(seed)
            start = np.array([-18.0, rng.uniform(-12, 12), 1.0])
            goal = np.array([18.0, rng.uniform(-12, 12), 1.0])
            world = random_forest(args.obstacles, rng, start_W_m=tuple(start),
                                  goal_W_m=tuple(goal))
            vmap = VoxelMap.from_boxes(world.boxes, ORIGIN, SIZE, 0.1)
            for mode in MODES:
                calm, calm_ms = plan(vmap, mode, start, goal, np.zeros(3), settings)
                for wind in WINDS:
                    e_f = np.array(wind)
                    windy, ms = plan(vmap, mode, start, goal, e_f, settings)
                    rec = {"seed": seed, "mode": mode, "wind_mps2": list(wind),
                           "status": windy.status.value, "search_ms": ms,
                           "calm_status": calm.status.value, "calm_search_ms": calm_ms}
                    for name, res in (("planned_with_wind", windy), ("planned_calm", calm)):
                        ok = res.status is SearchStatus.REACHED
                        rec[name] = {"duration_s": res.route.duration_s if ok else None,
                                     "thrust_energy": flown_cost(res.route, e_f) if ok
                                     else None}
                    records.append(rec)
                    if i == 0:
                        drawn.setdefault(mode, (world, calm.route, {}))[2][wind] = windy.route
                    bar.update(1)
    results = []
    for mode in MODES:
        for wind in WINDS:
            rec = [r for r in records if r["mode"] == mode and r["wind_mps2"] == list(wind)]
            both = [r for r in rec if r["status"] == "reached" and r["calm_status"] == "reached"]
            d_e = [r["planned_with_wind"]["thrust_energy"] - r["planned_calm"]["thrust_energy"]
                   for r in both]
            d_t = [r["planned_with_wind"]["duration_s"] - r["planned_calm"]["duration_s"]
                   for r in both]

            def mean_se(x):
                return (float(np.mean(x)), float(np.std(x, ddof=1) / np.sqrt(len(x)))) \
                    if len(x) > 1 else (None, None)
            results.append({
                "mode": mode, "wind_mps2": list(wind), "n": len(rec),
                "reached": sum(r["status"] == "reached" for r in rec) / len(rec),
                "search_ms_mean": float(np.mean([r["search_ms"] for r in rec])),
                "paired_n": len(both),
                "energy_diff_mean_se": mean_se(d_e), "duration_diff_mean_se": mean_se(d_t),
                "wind_route_cheaper": sum(x < -1e-9 for x in d_e),
                "routes_identical": sum(abs(x) < 1e-9 and abs(y) < 1e-9
                                        for x, y in zip(d_e, d_t))})

    def f(pair, fmt):
        return "-" if pair[0] is None else f"{pair[0]:{fmt}} +- {pair[1]:{fmt}}"
    print(format_table(
        ["mode", "wind (m/s^2)", "n", "reached", "search (ms)", "paired",
         "energy: wind - calm", "duration: wind - calm (s)", "wind route cheaper",
         "identical"],
        [[r["mode"], str(r["wind_mps2"]), r["n"], f"{100 * r['reached']:.0f}%",
          f"{r['search_ms_mean']:.1f}", r["paired_n"], f(r["energy_diff_mean_se"], ".2f"),
          f(r["duration_diff_mean_se"], ".3f"), r["wind_route_cheaper"],
          r["routes_identical"]] for r in results]))
    if args.json:
        write_json(args.json, {"obstacles": args.obstacles, "first_seed": args.seed,
                               "maps": args.maps, "clearance_m": CLEARANCE_M,
                               "search": dataclasses.asdict(settings), "results": results,
                               "cases": records})
        print(f"wrote {args.json}")
    if args.plot and drawn:
        _plot(args.plot, drawn)
    return 0


def _plot(path: str, drawn: dict) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle
    fig, axes = plt.subplots(1, len(drawn), figsize=(7 * len(drawn), 7))
    colours = ("tab:orange", "tab:red", "tab:purple")
    for ax, (mode, (world, calm, windy)) in zip(np.atleast_1d(axes), drawn.items()):
        for b in world.boxes:
            ax.add_patch(Rectangle((b[0], b[1]), b[3] - b[0], b[4] - b[1], color="0.6"))
        lines = [(calm, "tab:blue", "E_f = 0")] + [
            (route, colours[k % len(colours)], f"E_f = {list(wind)}")
            for k, (wind, route) in enumerate(windy.items())]
        for route, colour, label in lines:
            if route is not None:
                pts = route.sample(0.05)[1]
                ax.plot(pts[:, 0], pts[:, 1], color=colour, lw=1.6,
                        label=f"{label}: {route.duration_s:.2f} s")
            else:
                ax.plot([], [], color=colour, label=f"{label}: no route")
        ax.set(xlim=(-20, 20), ylim=(-20, 20), aspect="equal", xlabel="x east [m]",
               ylabel="y north [m]", title=f"Kino-JSS, disturbance: {mode}")
        ax.legend(loc="upper left", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
