"""The service's control-tick periods and the measured vertical speed's smoothness, from
the core's journal in loop-back recordings.

python docs/bench/thrust_lag/tick_periods.py OUT.json REC.mcap [REC.mcap ...]

Per recording: the periods between control ticks (ms: mean, 5th and 95th percentiles,
least and most) against the MPC's 50 ms intervals, and, over the airborne ticks (z >=
0.5 m), the lag-1 autocorrelation of the measured vz's change beside the thrust's.
"""

from __future__ import annotations

import json
import sys

import numpy as np

from kinojgm_onboard.bench.flights import lag1_autocorrelation
from kinojgm_onboard.recording.journal import unpack
from kinojgm_onboard.recording.recorder import iter_json


def periods(path: str) -> dict:
    ticks, thrust = [], []
    for _, _, e in iter_json(path, ["/kinojgm/core"]):
        if e["call"] == "control":
            a = unpack(e["args"])
            ticks.append((a["t_s"], a["x"]))
        elif e["call"] == "output":
            thrust.append(float(unpack(e["args"])["thrust"]))
    n = min(len(ticks), len(thrust))
    t = np.array([tk[0] for tk in ticks[:n]])
    x = np.array([tk[1] for tk in ticks[:n]])
    dt_ms = np.diff(t) * 1e3
    up = (x[1:, 2] >= 0.5) & (x[:-1, 2] >= 0.5)
    return {"recording": path.rsplit("/", 1)[-1], "ticks": int(n),
            "period_ms": {"mean": float(dt_ms.mean()),
                          "p5": float(np.percentile(dt_ms, 5)),
                          "p95": float(np.percentile(dt_ms, 95)),
                          "min": float(dt_ms.min()), "max": float(dt_ms.max())},
            "airborne_vz_change_lag1": lag1_autocorrelation(np.diff(x[:, 5])[up]),
            "airborne_thrust_change_lag1":
                lag1_autocorrelation(np.diff(np.array(thrust[:n]))[up])}


if __name__ == "__main__":
    rows = [periods(p) for p in sys.argv[2:]]
    for r in rows:
        p = r["period_ms"]
        print(f"{r['recording']}: period {p['mean']:.1f} ms (5-95 % {p['p5']:.0f}-"
              f"{p['p95']:.0f}), vz change lag-1 {r['airborne_vz_change_lag1']:.2f}, thrust "
              f"change lag-1 {r['airborne_thrust_change_lag1']:.2f}")
    with open(sys.argv[1], "w") as fh:
        json.dump(rows, fh, indent=1)
