"""Per-flight lines of sitl/run.py JSONs, side by side: what the latency notes quote.

python docs/bench/latency/summary.py OUT.json LABEL=RUN.json [LABEL=RUN.json ...]

For each run: its commit, the SITL's and the service's scheduling, and per flight the
seed, clean or not, flight time, largest tilt, ground contacts, collisions and the
odometry-to-setpoint p99; then the clean count.
"""

from __future__ import annotations

import json
import sys


def summary(path: str) -> dict:
    run = json.load(open(path))
    flights = [{k: f.get(k) for k in ("seed", "success", "flight_time_s", "max_tilt_deg",
                                      "ground_contacts", "collisions", "latency_p99_ms",
                                      "cpu_hogs", "sitl_fifo", "realtime")}
               for f in run["flights"]]
    return {"commit": run["commit"], "clean": sum(bool(f["success"]) for f in flights),
            "flights": flights}


def main() -> None:
    out, runs = sys.argv[1], dict(a.split("=", 1) for a in sys.argv[2:])
    table = {label: summary(path) for label, path in runs.items()}
    for label, s in table.items():
        print(f"{label}: {s['clean']} of {len(s['flights'])} clean at {s['commit'][:7]}")
        for f in s["flights"]:
            t = "-" if f["flight_time_s"] is None else f"{f['flight_time_s']:.1f} s"
            print(f"  seed {f['seed']}: {'clean' if f['success'] else 'lost '} {t:>7}, tilt "
                  f"{f['max_tilt_deg']:.1f} deg, contacts {f['ground_contacts']}, collisions "
                  f"{f['collisions']}, latency p99 {f['latency_p99_ms']:.1f} ms")
    with open(out, "w") as fh:
        json.dump(table, fh, indent=1)


if __name__ == "__main__":
    main()
