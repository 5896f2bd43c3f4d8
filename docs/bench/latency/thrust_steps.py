"""The thrust's and rate commands' change from tick to tick in recorded flights, and the
state's age.

python docs/bench/latency/thrust_steps.py OUT.json LABEL=RECORDINGS_GLOB [...]

Per recording (a sitl/run.py flight's MCAP, its core journal): the airborne ticks, the
RMS of the commanded thrust's change per tick and that change's lag-1 autocorrelation
(near -1: it alternates), the same of the roll and pitch rate commands (RMS of the
change's norm; lag-1 of roll's), and the mean / p95 state age the ticks flew on.
"""

from __future__ import annotations

import glob
import json
import sys

import numpy as np

from kinojgm_onboard.recording.journal import unpack
from kinojgm_onboard.recording.recorder import iter_json


def _lag1(d: np.ndarray) -> float:
    d = d - d.mean()
    return float(np.dot(d[1:], d[:-1]) / np.dot(d, d))


def steps(path: str) -> dict:
    thrust, rates, age, cur = [], [], [], None
    for _, _, e in iter_json(path, ["/kinojgm/core"]):
        if e["call"] == "control":
            cur = unpack(e["args"])
        elif e["call"] == "output" and cur is not None:
            if cur.get("airborne", True):
                out = unpack(e["args"])
                thrust.append(float(out["thrust"]))
                rates.append(list(out["w_B_radps"])[:2])
                age.append(float(cur.get("state_age_s", 0.0)))
            cur = None
    d, age = np.diff(np.array(thrust)), np.array(age)
    dw = np.diff(np.array(rates), axis=0)
    return {"recording": path, "ticks": len(thrust),
            "thrust_step_rms": float(np.sqrt(np.mean(d ** 2))), "thrust_step_lag1": _lag1(d),
            "rate_step_rms_radps": float(np.sqrt(np.mean(np.sum(dw ** 2, axis=1)))),
            "roll_rate_step_lag1": _lag1(dw[:, 0]),
            "age_ms_mean": float(1e3 * age.mean()),
            "age_ms_p95": float(1e3 * np.percentile(age, 95))}


def main() -> None:
    out, runs = sys.argv[1], dict(a.split("=", 1) for a in sys.argv[2:])
    table = {}
    for label, pattern in runs.items():
        table[label] = [steps(p) for p in sorted(glob.glob(pattern))]
        for r in table[label]:
            print(f"{label} {r['recording'].split('/')[-2]}: {r['ticks']} ticks, thrust step "
                  f"rms {r['thrust_step_rms']:.4f}, lag1 {r['thrust_step_lag1']:+.2f}, rates "
                  f"{r['rate_step_rms_radps']:.3f} rad/s, lag1 {r['roll_rate_step_lag1']:+.2f}, age "
                  f"{r['age_ms_mean']:.1f} ms (p95 {r['age_ms_p95']:.1f})")
    with open(out, "w", encoding="utf-8") as f:
        json.dump(table, f, indent=1)


if __name__ == "__main__":
    main()
