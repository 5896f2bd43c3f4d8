"""One row per set of loop-back flights: clean flights, tilt, time and how the commands moved.

python docs/bench/liftoff/summary.py OUT.json docs/bench/liftoff/loopback_*[0-9a-f].json

Each set is a `sitl/run.py --json` file with its chatter.py JSON beside it (the same name
ending _chatter.json, from the flights' MCAP recordings). Per set: clean flights of all,
the range of max tilt, the mean flight time of the clean ones, and per flight's range
of the share of ticks with a roll or pitch rate command at its bound, of the mean
tick-to-tick thrust change and of that change's lag-1 autocorrelation (near -0.5 and
below: the thrust alternates from tick to tick).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np


def row(path: Path) -> dict:
    run = json.loads(path.read_text())
    chatter = json.loads(path.with_name(path.stem + "_chatter.json").read_text())
    flights = run["flights"]
    clean = [f for f in flights if f["success"]]

    def span(key: str, rows: list[dict]) -> list[float]:
        values = [r[key] for r in rows]
        return [float(min(values)), float(max(values))]

    return {"set": path.stem, "commit": run["commit"],
            "seeds": [f.get("seed") for f in flights],
            "clean": len(clean), "flights": len(flights),
            "max_tilt_deg": span("max_tilt_deg", flights),
            "mean_flight_time_s": float(np.mean([f["flight_time_s"] for f in clean]))
            if clean else None,
            "flight_time_s": [f["flight_time_s"] for f in flights],
            "rates_at_bound": span("rates_at_bound", chatter),
            "mean_thrust_change": span("mean_thrust_change", chatter),
            "thrust_change_lag1": span("thrust_change_lag1", chatter)}


def main(argv: list[str]) -> int:
    rows = [row(Path(p)) for p in argv[1:] if not p.endswith("_chatter.json")]

    def r2(v: list[float], fmt: str) -> str:
        return f"{v[0]:{fmt}}-{v[1]:{fmt}}"

    for r in rows:
        print(f"{r['set']}: {r['clean']}/{r['flights']} clean, tilt {r2(r['max_tilt_deg'], '.1f')}"
              f" deg, time {r['mean_flight_time_s']:.1f} s, rates at a bound "
              f"{r2(r['rates_at_bound'], '.2f')}, thrust change "
              f"{r2(r['mean_thrust_change'], '.3f')}, lag-1 {r2(r['thrust_change_lag1'], '.2f')}")
    Path(argv[0]).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
