"""`python -m kinojgm_onboard.bench gp`: the GP learned in flight, on and off, on a vehicle
whose drag the offline GP never saw.

The offline GP is trained as bench mpc trains it, on the SITL's default airframe (drag
0.35 / 0.35 / 0.05 per s). The evaluation vehicle drags more (--drag, default 0.8 / 0.8 /
0.3 per s): the GP-MPC flies the same figure-eight in wind [0, 2, 0] plus noise for
--seconds, once with the offline GP alone, once learning online (control/gp_online.py:
residuals at the control rate, a refit every gp.refit_s, swapped in only when it lowers
the held-out error), and, for scale, the NMPC with no GP. Printed and in the JSON: the
RMS position error per window of --window seconds, the refits and their held-out errors.
The plot is the tracking error over the flight.
"""

from __future__ import annotations

import argparse
from typing import Optional, Sequence

import numpy as np
from tqdm import tqdm

from kinojgm_onboard.bench.mpc import fly, train_gp
from kinojgm_onboard.bench.report import format_table, write_json
from kinojgm_onboard.config import MPCSettings, OnlineGPSettings, VehicleParams
from kinojgm_onboard.control.mpc import GPMPC
from sitl.config import PhysicsSettings


def windows(log: dict, window_s: float) -> list[float]:
    """RMS position error (m) per window of the flight."""
    err = np.linalg.norm(log["p"] - log["p_ref"], axis=1)
    t = log["t"] - log["t"][0]
    edges = np.arange(0.0, t[-1] + 1e-9, window_s)
    return [float(np.sqrt(np.mean(err[(t >= a) & (t < a + window_s)] ** 2)))
            for a in edges if np.any((t >= a) & (t < a + window_s))]


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m kinojgm_onboard.bench gp", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--window", type=float, default=10.0)
    p.add_argument("--speed", type=float, default=3.0, help="figure-eight peak speed (m/s)")
    p.add_argument("--drag", type=float, nargs=3, default=(0.8, 0.8, 0.3),
                   help="the evaluation vehicle's drag per unit mass, body x y z (1/s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="short offline training")
    p.add_argument("--json")
    p.add_argument("--plot")
    args = p.parse_args(argv)
    wind, noise = (0.0, 2.0, 0.0), 0.25
    vehicle = VehicleParams()
    gp, _ = train_gp(vehicle, args.quick, args.seed, wind, noise)
    physics = PhysicsSettings(drag_body_per_s=tuple(args.drag))
    runs = {"GP-MPC, offline GP": (MPCSettings(), None),
            "GP-MPC, learning online": (MPCSettings(), OnlineGPSettings()),
            "NMPC (no GP)": (MPCSettings(model="nmpc"), None)}
    logs = {}
    with tqdm(total=args.seconds * len(runs), desc="flights", unit="sim s") as bar:
        for name, (settings, online) in runs.items():
            mpc = GPMPC(vehicle, settings, gp if settings.model == "gp_mpc" else None)
            logs[name] = fly(mpc, args.speed, args.seconds, wind, noise, args.seed + 1, None,
                             bar, online=online, physics=physics)
    table, results = [], []
    for name, log in logs.items():
        w = windows(log, args.window)
        refits = log.get("gp_refits", [])
        results.append({"run": name, "rmse_m": log["rmse_m"], "rmse_per_window_m": w,
                        "refits": refits, "collisions": log["collisions"]})
        table.append([name, f"{log['rmse_m']:.3f}", " ".join(f"{x:.3f}" for x in w),
                      f"{sum(r['accepted'] for r in refits)}/{len(refits)}"])
    print(format_table(["run", "RMSE (m)", f"RMSE per {args.window:.0f} s window (m)",
                        "refits swapped in"], table))
    if args.json:
        write_json(args.json, {"drag_body_per_s": list(args.drag),
                               "offline_gp_trained_on_drag": list(PhysicsSettings().drag_body_per_s),
                               "wind_mps2": list(wind), "noise_mps2": noise,
                               "seconds": args.seconds, "speed_mps": args.speed,
                               "window_s": args.window, "results": results})
        print(f"wrote {args.json}")
    if args.plot:
        _plot(args.plot, logs, args)
    return 0


def _plot(path: str, logs: dict, args: argparse.Namespace) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from pathlib import Path
    fig, ax = plt.subplots(figsize=(10, 4.5))
    for name, log in logs.items():
        err = np.linalg.norm(log["p"] - log["p_ref"], axis=1)
        t = log["t"] - log["t"][0]
        k = max(1, int(round(1.0 / 0.05)))                  # a 1 s moving average
        smooth = np.convolve(err, np.ones(k) / k, mode="same")
        line, = ax.plot(t, smooth, label=f"{name} (RMSE {log['rmse_m']:.3f} m)")
        for r in log.get("gp_refits", []):            # refits: solid if swapped in
            ax.axvline(r["t_s"], color=line.get_color(), lw=0.8,
                       ls="-" if r["accepted"] else ":")
    ax.set(xlabel="time (s)", ylabel="position error, 1 s mean (m)",
           title=f"figure-eight at {args.speed} m/s, drag {list(args.drag)} /s "
                 f"(offline GP trained on {list(PhysicsSettings().drag_body_per_s)} /s)")
    ax.legend()
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
