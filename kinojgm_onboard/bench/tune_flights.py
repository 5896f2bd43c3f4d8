"""`python -m kinojgm_onboard.bench tune-flights`: the planners' heuristic weights tuned on
Table II flights over tuning seeds (issue 17, item 2), not on route figures.

`bench tune` tunes on routes, and its choice (lambda_heu 20) flew every method slower:
route figures do not predict flight time here (docs/benchmarks/routes.md). This flies
instead. Each planner is flown with the same GP-MPC (Kino-JSS as KinoJGM, Kino-RS as
Zhou + GP-MPC; Wu flies Kino-RS too and takes its weight), over the same weights, cases,
winds and maps, with the searches' wall time flown as in bench flights. The time weight
w_time is the same for both (10) and is not swept. The rule (RULE) was fixed before any
run. Only tuning seeds (below TUNING_SEEDS_BELOW) are accepted: Table II's held-out
seeds (300 and up) are never flown here.
"""

from __future__ import annotations

import argparse
from typing import Optional, Sequence

import numpy as np

from kinojgm_onboard.bench.campaign import run_campaign
from kinojgm_onboard.bench.flights import DISTURBANCES, flight, table_ii_cases, train_gp
from kinojgm_onboard.bench.report import format_table, write_json
from kinojgm_onboard.bench.routes import with_overrides
from kinojgm_onboard.bench.tune import WEIGHT_KEYS
from kinojgm_onboard.config import MPCSettings, PlanningSettings, VehicleParams

RULE = """\
1. a weight is eligible where its clean arrivals, over both maps and both winds, are
   within one flight of the most that any weight of that planner reached;
2. of the eligible weights, the one with the least mean flight time, over the flights
   that every eligible weight of that planner completed, is the planner's."""
TUNING_SEEDS_BELOW = 100
METHOD_OF = {"kino_jss": "KinoJGM", "kino_rs": "Zhou + GP-MPC"}   # the same GP-MPC


def summarise(records: list[dict], planner: str, weights: list[float]) -> list[dict]:
    """Per weight, one planner's clean arrivals and mean flight time (over the flights
    every weight of that planner completed, so the times compare the same cases), per
    map and over both."""
    def case(r):
        return r["map"], tuple(r["disturbance"]), r["seed"]
    mine = {w: [r for r in records if r["planner"] == planner and r["lambda_heu"] == w]
            for w in weights}
    done = {w: {case(r) for r in recs if r["success"]} for w, recs in mine.items()}
    common = set.intersection(*done.values()) if done else set()
    rows = []
    for w, recs in mine.items():
        row = {"planner": planner, "lambda_heu": w, "n": len(recs),
               "successes": sum(r["success"] for r in recs), "common_n": len(common)}
        for where, pick in (("all", None), ("known", "known"), ("sensed", "sensed")):
            times = [r["flight_time_s"] for r in recs if case(r) in common
                     and (pick is None or r["map"] == pick)]
            row[f"flight_time_common_s_{where}"] = float(np.mean(times)) if times else None
            row[f"successes_{where}"] = sum(r["success"] for r in recs
                                            if pick is None or r["map"] == pick)
        rows.append(row)
    return rows


def choose(records: list[dict], planner: str, weights: list[float]) -> tuple[float, list]:
    """RULE: (the planner's weight, the rows of its eligible weights, re-summarised over
    the flights those weights all completed)."""
    rows = summarise(records, planner, weights)
    best = max(r["successes"] for r in rows)
    eligible = [r["lambda_heu"] for r in rows if r["successes"] >= best - 1]
    rows_eligible = summarise(records, planner, eligible)
    pick = min(rows_eligible, key=lambda r: (r["flight_time_common_s_all"] is None,
                                             r["flight_time_common_s_all"] or 0.0))
    return pick["lambda_heu"], rows_eligible


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m kinojgm_onboard.bench tune-flights",
                                description=f"{__doc__}\nThe rule:\n{RULE}",
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--lambdas", default="2.5,5,10",
                   help="heuristic weights flown, the same for both planners")
    p.add_argument("--flights", type=int, default=20, help="cases per wind and map")
    p.add_argument("--seed", type=int, default=0,
                   help=f"the tuning seed (below {TUNING_SEEDS_BELOW})")
    p.add_argument("--maps", default="known,sensed")
    p.add_argument("--obstacles", type=int, default=249)
    p.add_argument("--margin", type=float, default=0.2)
    p.add_argument("--limit", type=float, default=60.0)
    p.add_argument("--workers", type=int, default=1,
                   help="flights side by side (each search's wall time is flown: more "
                        "workers than free cores slow the searches)")
    p.add_argument("--json")
    args = p.parse_args(argv)
    if not 0 <= args.seed < TUNING_SEEDS_BELOW:
        raise SystemExit(f"--seed: tuning seeds are 0..{TUNING_SEEDS_BELOW - 1}; the "
                         "held-out ones are never tuned on")
    weights = [float(w) for w in args.lambdas.split(",")]
    maps = args.maps.split(",")
    if not set(maps) <= {"known", "sensed"}:
        raise SystemExit("--maps: known and/or sensed")
    gp, _ = train_gp(VehicleParams(), False, args.seed)
    cases = table_ii_cases(args.seed, args.flights)
    jobs, tags = [], []
    for planner, method in METHOD_OF.items():
        for w in weights:
            planning = with_overrides(PlanningSettings(), [f"{WEIGHT_KEYS[planner]}={w}"])
            for where in maps:
                for dist in DISTURBANCES:
                    for seed, start, goal in cases:
                        jobs.append((method, dist, args.obstacles, seed, start, goal, gp,
                                     args.limit, args.margin, planning, where == "sensed",
                                     True, None, None, MPCSettings()))
                        tags.append({"planner": planner, "lambda_heu": w, "map": where})
    records = [{**tag, **{k: v for k, v in r.items() if k not in ("path", "boxes")}}
               for tag, r in zip(tags, run_campaign(flight, jobs, args.workers,
                                                    desc="tuning flights", unit="flight"))]
    out, chosen, basis = [], {}, {}
    for planner in METHOD_OF:
        chosen[planner], basis[planner] = choose(records, planner, weights)
        out += summarise(records, planner, weights)

    def f(x):
        return "-" if x is None else f"{x:.2f}"
    print(format_table(
        ["planner", "lambda_heu", "clean arrivals", "known", "sensed",
         "time, common (s)", "known (s)", "sensed (s)", "chosen"],
        [[r["planner"], r["lambda_heu"], f"{r['successes']}/{r['n']}", r["successes_known"],
          r["successes_sensed"], f"{f(r['flight_time_common_s_all'])} ({r['common_n']})",
          f(r["flight_time_common_s_known"]), f(r["flight_time_common_s_sensed"]),
          "yes" if chosen[r["planner"]] == r["lambda_heu"] else ""] for r in out]))
    for planner, w in chosen.items():
        times = ", ".join(f"{r['lambda_heu']:g}: {f(r['flight_time_common_s_all'])} s"
                          for r in basis[planner])
        print(f"{planner}: lambda_heu {w}  (--set {WEIGHT_KEYS[planner]}={w}); eligible, over "
              f"the {basis[planner][0]['common_n']} flights they all completed: {times}")
    if args.json:
        write_json(args.json, {"seed": args.seed, "flights_per_wind_and_map": args.flights,
                               "maps": maps, "obstacles": args.obstacles,
                               "margin_m": args.margin, "limit_s": args.limit,
                               "workers": args.workers, "gp_inducing": gp.inducing,
                               "w_time": PlanningSettings().search.w_time, "rule": RULE,
                               "rows": out, "chosen": chosen, "chosen_over": basis,
                               "flights": records})
        print(f"wrote {args.json}")
    return 0
