"""The thrust's tick-to-tick alternation of loop-back flights, airborne and on the ground apart.

python docs/bench/thrust_lag/phases.py OUT.json REC.mcap [REC.mcap ...]

Per recording: the /kinojgm/setpoint thrust, each tick labelled by the nearest
/kinojgm/telemetry/state before it as airborne (z >= 0.5 m and not landed) or not; for
each part the number of thrust changes, their mean size and their lag-1 autocorrelation
(near -0.5 and below: up, down, up from tick to tick). chatter.py gives the whole flight's.
"""

from __future__ import annotations

import json
import sys

import numpy as np
from mcap.reader import make_reader

from kinojgm_onboard.bench.flights import lag1_autocorrelation


def phases(path: str) -> dict:
    setpoints, states = [], []
    with open(path, "rb") as fh:
        for _, ch, m in make_reader(fh).iter_messages(
                topics=["/kinojgm/setpoint", "/kinojgm/telemetry/state"]):
            (setpoints if ch.topic == "/kinojgm/setpoint" else states).append(json.loads(m.data))
    t_state = np.array([s["t_s"] for s in states])
    z = np.array([s["p_W_m"][2] for s in states])
    landed = np.array([bool(s["landed"]) for s in states])
    t = np.array([s["t_s"] for s in setpoints])
    change = np.diff(np.array([s["thrust"] for s in setpoints]))
    i = np.clip(np.searchsorted(t_state, t[1:]) - 1, 0, len(t_state) - 1)
    airborne = (z[i] >= 0.5) & ~landed[i]
    out = {"recording": path}
    for name, mask in (("airborne", airborne), ("ground", ~airborne)):
        d = change[mask]
        out[name] = {"changes": int(len(d)),
                     "mean_thrust_change": float(np.mean(np.abs(d))) if len(d) else None,
                     "thrust_change_lag1": lag1_autocorrelation(d)}
    return out


if __name__ == "__main__":
    rows = [phases(p) for p in sys.argv[2:]]
    for r in rows:
        a = r["airborne"]
        print(f"{r['recording']}: airborne {a['changes']} changes, mean "
              f"{a['mean_thrust_change']:.3f}, lag-1 {a['thrust_change_lag1']:.2f}")
    with open(sys.argv[1], "w") as fh:
        json.dump(rows, fh, indent=1)
