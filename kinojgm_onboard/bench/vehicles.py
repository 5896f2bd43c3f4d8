"""`python -m kinojgm_onboard.bench vehicles`: the Table II flights on vehicles the service
is not told (issue 15's mismatch matrix).

Each cell of --vehicles (default config/vehicles.yaml: inertia x1 / x2 / x5 of the
service's, mass -20 / +20 %, hover thrust 0.35 / 0.65, rate loops of 10/s with 80 ms
motors and 25/s with 30 ms, RotorPy's PX4 SIH and Hummingbird airframes) is the SITL's
vehicle, physics and inner loop; the service flies it with its default config, learning
the hover thrust and the rate lag in flight. The same start / goal cases and the same GP
(trained on the SITL's default airframe, as a user would train once) for every cell.

Per cell and method: the clean-flight rate (arrived at rest within 0.5 m of the goal,
no collision, no ground contact in flight; flights start hovering in OFFBOARD and end on
arrival, so take-off and landing are the loop-back flights' part, sitl/run.py), the
largest tilt in flight over the cell's flights, the mean tracking error and the mean
flight time of the clean flights. Targets (issue 15): clean >= 95 %, max tilt <= 45 deg.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import yaml
from tqdm import tqdm

from kinojgm_onboard.bench.flights import METHODS, RHYTHMS, flight
from kinojgm_onboard.bench.mpc import train_gp
from kinojgm_onboard.bench.report import format_table, write_json
from kinojgm_onboard.bench.routes import with_overrides
from kinojgm_onboard.config import MPCSettings, VehicleParams
from kinojgm_onboard.control.gp import GPResidual
from kinojgm_onboard.settings import ConfigError, from_mapping
from sitl.config import SimConfig

ROOT = Path(__file__).resolve().parents[2]
TARGET_CLEAN, TARGET_TILT_DEG = 0.95, 45.0


def load_cells(path: str) -> dict[str, SimConfig]:
    """The named SITL configs of a vehicles file (see config/vehicles.yaml)."""
    with open(path, encoding="utf-8") as f:
        data = yaml.safe_load(f)
    if not isinstance(data, dict) or not data:
        raise ConfigError(path, "", "expected a mapping of cell names to partial SITL configs")
    return {str(name): from_mapping(SimConfig, cell or {}, source=path, path=str(name))
            for name, cell in data.items()}


def summarise(records: list[dict]) -> dict:
    """One cell and method's figures from its flights."""
    clean = [r for r in records if r["success"]]
    errs = [r["mean_error_m"] for r in records if r["mean_error_m"] is not None]
    rate = len(clean) / len(records)
    tilt = max(r["max_tilt_deg"] for r in records)
    return {"n": len(records), "clean_rate": rate, "max_tilt_deg": tilt,
            "mean_error_m": float(np.mean(errs)) if errs else None,
            "flight_time_s": float(np.mean([r["flight_time_s"] for r in clean]))
            if clean else None,
            "collisions": int(sum(r["collisions"] for r in records)),
            "ground_contacts": int(sum(r["ground_contacts"] for r in records)),
            "meets_targets": bool(rate >= TARGET_CLEAN and tilt <= TARGET_TILT_DEG)}


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m kinojgm_onboard.bench vehicles",
                                description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vehicles", default=str(ROOT / "config" / "vehicles.yaml"),
                   help="YAML of named partial SITL configs (default config/vehicles.yaml)")
    p.add_argument("--cells", nargs="*", help="only these cells (names as in the file)")
    p.add_argument("--methods", nargs="*", default=["KinoJGM"], choices=list(METHODS))
    p.add_argument("--flights", type=int, default=5, help="flights per cell and method")
    p.add_argument("--map", choices=("known", "sensed"), default="known")
    p.add_argument("--wind", type=float, nargs=3, default=(0.0, 2.0, 0.0),
                   metavar=("X", "Y", "Z"), help="nominal disturbance, ENU m/s^2")
    p.add_argument("--obstacles", type=int, default=249)
    p.add_argument("--limit", type=float, default=60.0, help="time limit per flight (s)")
    p.add_argument("--seed", type=int, default=100,
                   help="seed of the cases (default 100: not Table II's tuning seeds 0-39)")
    p.add_argument("--gp", help="fly this GP file (e.g. config/gp_sitl.npz, the one the "
                                "service ships) instead of training a quick one on the SITL's "
                                "default airframe first: the same GP whatever the code that "
                                "trains it")
    p.add_argument("--mpc-set", action="append", default=[], metavar="KEY=VALUE",
                   help="override an MPC setting, as bench flights' --mpc-set: one code "
                        "and one GP flown with a setting and without")
    p.add_argument("--rhythm", choices=RHYTHMS, default="one_call",
                   help="one_call: each tick's QP built and solved at once; prepared: the "
                        "next tick's QP prepared after each tick, as the service runs it")
    p.add_argument("--json")
    p.add_argument("--plot", help="PNG of clean rate and max tilt per cell")
    args = p.parse_args(argv)
    mpc = with_overrides(MPCSettings(), args.mpc_set, "mpc", "--mpc-set")
    try:
        cells = load_cells(args.vehicles)
    except (OSError, ConfigError) as exc:
        raise SystemExit(f"bench vehicles: {exc}") from exc
    if args.cells:
        unknown = sorted(set(args.cells) - set(cells))
        if unknown:
            raise SystemExit(f"bench vehicles: no cells {unknown} in {args.vehicles}")
        cells = {k: v for k, v in cells.items() if k in args.cells}
    gp = GPResidual.load(args.gp) if args.gp else train_gp(VehicleParams(), True, args.seed)[0]
    rng = np.random.default_rng(args.seed)
    cases = [(int(args.seed * 1000 + i), np.array([-18.0, rng.uniform(-12, 12), 1.0]),
              np.array([18.0, rng.uniform(-12, 12), 1.0])) for i in range(args.flights)]
    records, results = [], []
    t0 = time.perf_counter()
    total = len(cells) * len(args.methods) * len(cases)
    with tqdm(total=total, desc="flights", unit="flight") as bar:
        for name, vehicle in cells.items():
            for method in args.methods:
                here = []
                for seed, start, goal in cases:
                    r = flight(method, args.wind, args.obstacles, seed, start, goal, gp,
                               args.limit, 0.2, sensed=args.map == "sensed", vehicle=vehicle,
                               mpc=mpc, rhythm=args.rhythm)
                    r = {k: v for k, v in r.items() if k not in ("path", "boxes")}
                    here.append({"cell": name, **r})
                    bar.update(1)
                records += here
                results.append({"cell": name, "method": method, **summarise(here)})

    def f(x, fmt):
        return "-" if x is None else format(x, fmt)

    print(format_table(
        ["vehicle", "method", "n", "clean", "max tilt (deg)", "err (m)", "time (s)",
         "targets"],
        [[r["cell"], r["method"], r["n"], f"{100 * r['clean_rate']:.0f}%",
          f"{r['max_tilt_deg']:.1f}", f(r["mean_error_m"], ".3f"), f(r["flight_time_s"], ".2f"),
          "met" if r["meets_targets"] else "missed"] for r in results]))
    if args.json:
        write_json(args.json, {"map": args.map, "wind_mps2": list(args.wind),
                               "obstacles": args.obstacles, "seed": args.seed,
                               "gp": args.gp or "trained quick on the SITL default",
                               "mpc_overrides": args.mpc_set, "rhythm": args.rhythm,
                               "vehicles_file": args.vehicles,
                               "targets": {"clean_rate": TARGET_CLEAN,
                                           "max_tilt_deg": TARGET_TILT_DEG},
                               "wall_s": time.perf_counter() - t0,
                               "results": results, "flights": records})
        print(f"wrote {args.json}")
    if args.plot:
        _plot(args.plot, results)
    return 0


def _plot(path: str, results: list[dict]) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    labels = [f"{r['cell']}\n{r['method']}" for r in results]
    y = np.arange(len(results))
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 0.5 * len(results) + 1.5), sharey=True)
    a.barh(y, [100 * r["clean_rate"] for r in results],
           color=["tab:green" if r["clean_rate"] >= TARGET_CLEAN else "tab:red"
                  for r in results])
    a.axvline(100 * TARGET_CLEAN, color="k", ls="--", lw=1)
    a.set(xlabel="clean flights (%)", xlim=(0, 100), yticks=y)
    a.set_yticklabels(labels, fontsize=8)
    b.barh(y, [r["max_tilt_deg"] for r in results],
           color=["tab:green" if r["max_tilt_deg"] <= TARGET_TILT_DEG else "tab:red"
                  for r in results])
    b.axvline(TARGET_TILT_DEG, color="k", ls="--", lw=1)
    b.set(xlabel="max tilt in flight (deg)")
    a.invert_yaxis()
    fig.suptitle("The service's default config on vehicles it is not told")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
