"""How much of a loop-back flight the MPC spent at its bounds, from its MCAP recordings.

python docs/bench/vehicles_dead_time/chatter.py OUT.json REC.mcap [REC.mcap ...]

Per recording (the /kinojgm/setpoint channel, one entry per control tick): the share of
ticks with the thrust at a bound (within 0.01 of the flight's least, or above 0.89), the
share with a roll or pitch rate command at its 2 rad/s bound, the mean tick-to-tick
change of the thrust, and the lag-1 autocorrelation of that change (near -0.5 and below:
the thrust alternates up, down, up from tick to tick). A limit cycle flips between the
bounds tick by tick.
"""

from __future__ import annotations

import json
import sys

import numpy as np
from mcap.reader import make_reader


def chatter(path: str) -> dict:
    with open(path, "rb") as fh:
        rows = [json.loads(m.data) for _, _, m in
                make_reader(fh).iter_messages(topics=["/kinojgm/setpoint"])]
    thrust = np.array([r["thrust"] for r in rows])
    rates = np.array([r["w_B_radps"][:2] for r in rows])
    return {"recording": path, "ticks": len(rows),
            "thrust_at_bound": float(np.mean((thrust < thrust.min() + 0.01) | (thrust > 0.89))),
            "rates_at_bound": float(np.mean(np.any(np.abs(rates) > 1.99, axis=1))),
            "mean_thrust_change": float(np.mean(np.abs(np.diff(thrust)))),
            "thrust_change_lag1": _lag1(np.diff(thrust))}


def _lag1(x: np.ndarray) -> float:
    x = x - x.mean()
    return float(np.sum(x[1:] * x[:-1]) / np.sum(x * x))


if __name__ == "__main__":
    out = [chatter(p) for p in sys.argv[2:]]
    for r in out:
        print(f"{r['recording']}: {r['ticks']} ticks, thrust at a bound {r['thrust_at_bound']:.2f}, "
              f"rates at a bound {r['rates_at_bound']:.2f}, mean thrust change "
              f"{r['mean_thrust_change']:.3f}, its lag-1 autocorrelation "
              f"{r['thrust_change_lag1']:.2f}")
    with open(sys.argv[1], "w") as fh:
        json.dump(out, fh, indent=1)
