"""Held-out case 2500015 (Zhou + GP-MPC, [-1, 2, 0], sensed map), where the vehicle
touched a pillar on seed 2500: each control tick's state, thrust and centre clearance, and
the core's events with their times, go to a JSON:
python docs/bench/flights_issue17f/case2500015.py OUT.json. Run from a checkout."""

import json
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[3]
sys.path[:0] = [str(ROOT)]

import kinojgm_onboard.bench.flights as flights  # noqa: E402
from kinojgm_onboard.config import VehicleParams  # noqa: E402
from sitl.world import box_signed_distance  # noqa: E402

SEED, CASE, DISTURBANCE = 2500, 15, (-1.0, 2.0, 0.0)
ticks = []


class Traced(flights.Autonomy):
    def control(self, t_s, x, e_f, state_age_s=0.0):
        sp = super().control(t_s, x, e_f, state_age_s)
        ticks.append(dict(t_s=float(t_s), p_W_m=x[0:3].tolist(), v_W_mps=x[3:6].tolist(),
                          thrust=float(sp.thrust), mpc_status=str(sp.mpc_status),
                          events=[(float(t), str(e)) for t, e in self.state.events]))
        return sp


flights.Autonomy = Traced
gp, _ = flights.train_gp(VehicleParams(), False, SEED)
_, start, goal = flights.table_ii_cases(SEED, CASE + 1)[CASE]   # bench flights' --seed 2500
r = flights.flight("Zhou + GP-MPC", DISTURBANCE, 249, SEED * 1000 + CASE, start, goal, gp,
                   60.0, 0.2, None, True)
boxes = np.asarray(r["boxes"])
events = {}
for tick in ticks:
    tick["clearance_centre_m"] = float(box_signed_distance(
        np.array([tick["p_W_m"]]), boxes).min())
    for t, e in tick.pop("events"):
        events.setdefault((t, e), None)
print(f"success {r['success']}, collisions {r['collisions']}, least clearance "
      f"{r['min_clearance_m']:.4f} m")
pathlib.Path(sys.argv[1]).write_text(json.dumps(dict(
    seed=SEED * 1000 + CASE, disturbance=DISTURBANCE, method="Zhou + GP-MPC", map="sensed",
    success=r["success"], collisions=r["collisions"], min_clearance_m=r["min_clearance_m"],
    events=[dict(t_s=t, text=e) for t, e in events], ticks=ticks), indent=1))
