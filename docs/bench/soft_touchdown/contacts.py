"""How a loop-back flight met the ground before the operator's landing, from its recording.

python docs/bench/soft_touchdown/contacts.py OUT.json REC.mcap [REC.mcap ...]

Per recording, before the operator's LAND: "touch_downs", each time the service's state
telemetry (/kinojgm/telemetry/state, about 10 Hz) goes from above 0.3 m to the ground
(z <= 1 mm); and "reported", each "FC: Ground contact in flight" the SITL reported (the
service logs it). For each, the last state sample before it: time from the first sample
(s), height (m), vertical speed (m/s) and tilt (deg). The impact falls after that sample.
"""

from __future__ import annotations

import json
import sys

import numpy as np
from mcap.reader import make_reader


def _tilt_deg(q) -> float:
    return float(np.degrees(2.0 * np.arcsin(min(1.0, float(np.hypot(q[1], q[2]))))))


def contacts(path: str) -> dict:
    states, land_t, reported_t = [], None, []
    with open(path, "rb") as fh:
        for _, ch, m in make_reader(fh).iter_messages(
                topics=["/kinojgm/telemetry/state", "/kinojgm/log"]):
            d = json.loads(m.data)
            if ch.topic == "/kinojgm/log":
                if land_t is None and d["text"].startswith("land (MAVLink"):
                    land_t = d["t_s"]
                if land_t is None and d["text"].startswith("FC: Ground contact in flight"):
                    reported_t.append(d["t_s"])
            else:
                states.append(d)
    t0, out, up, last = states[0]["t_s"], [], False, None

    def sample(st) -> dict:
        return {"t_s": round(st["t_s"] - t0, 2), "z_m": st["p_W_m"][2],
                "vz_mps": st["v_W_mps"][2], "tilt_deg": round(_tilt_deg(st["q_WB"]), 1)}

    for s in states:
        if land_t is not None and s["t_s"] >= land_t:
            break
        z = s["p_W_m"][2]
        if z > 0.3:
            up = True
        if up and z <= 1e-3 and last is not None:
            out.append(sample(last))
            up = False
        if z > 1e-3:
            last = s
    reported = [sample([st for st in states if st["t_s"] < t][-1]) for t in reported_t]
    return {"recording": path.rsplit("/", 1)[-1], "touch_downs": out, "reported": reported}


if __name__ == "__main__":
    rows = [contacts(p) for p in sys.argv[2:]]
    for r in rows:
        print(r["recording"], "touch-downs", r["touch_downs"], "reported", r["reported"])
    with open(sys.argv[1], "w") as fh:
        json.dump(rows, fh, indent=1)
