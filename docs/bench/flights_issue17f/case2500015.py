"""Held-out case 2500015 (Zhou + GP-MPC, [-1, 2, 0], sensed map), where the vehicle
touched a pillar on seed 2500: each control tick's state, thrust, first input, QP
iterations, reference (p, v), centre clearance and the corridor's margin at each stage of
the predicted path (b - A p, m; negative: outside a face), and the core's events with
their times, go to a JSON:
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
    def _corridor(self, *args, **kwargs):
        self.last_corridor = super()._corridor(*args, **kwargs)
        return self.last_corridor

    def control(self, t_s, x, e_f, state_age_s=0.0):
        self.last_corridor = None
        sp = super().control(t_s, x, e_f, state_age_s)
        out, corridor = self.state.mpc, self.last_corridor
        margin = None
        if out is not None and corridor is not None:
            m = corridor.b - np.einsum("nkj,nj->nk", corridor.A, out.predicted_x[:, 0:3])
            margin = m.min(axis=1).tolist()
        ref = self.state.reference
        ticks.append(dict(t_s=float(t_s), p_W_m=x[0:3].tolist(), v_W_mps=x[3:6].tolist(),
                          thrust=float(sp.thrust), mpc_status=str(sp.mpc_status),
                          u_first=None if out is None else out.u_first.tolist(),
                          qp_iterations=None if out is None else out.qp_iterations,
                          reference_p_v=None if ref is None else ref[0:6].tolist(),
                          corridor_margin_m=margin,
                          events=[(float(t), str(e)) for t, e in self.state.events]))
        return sp


def trace_case(seed: int, case: int, disturbance, out_path: str, autonomy=Traced,
               **extra) -> dict:
    """Fly bench flights' case (Zhou + GP-MPC, sensed map) with the core autonomy (a
    Traced), and write the ticks, the events and extra to out_path; the flight's result."""
    flights.Autonomy = autonomy
    gp, _ = flights.train_gp(VehicleParams(), False, seed)
    _, start, goal = flights.table_ii_cases(seed, case + 1)[case]   # bench flights' --seed
    r = flights.flight("Zhou + GP-MPC", disturbance, 249, seed * 1000 + case, start, goal,
                       gp, 60.0, 0.2, None, True)
    boxes = np.asarray(r["boxes"])
    events = {}
    for tick in ticks:
        tick["clearance_centre_m"] = float(box_signed_distance(
            np.array([tick["p_W_m"]]), boxes).min())
        for t, e in tick.pop("events"):
            events.setdefault((t, e), None)
    print(f"success {r['success']}, collisions {r['collisions']}, least clearance "
          f"{r['min_clearance_m']:.4f} m")
    pathlib.Path(out_path).write_text(json.dumps(dict(
        seed=seed * 1000 + case, disturbance=disturbance, method="Zhou + GP-MPC",
        map="sensed", success=r["success"], collisions=r["collisions"],
        min_clearance_m=r["min_clearance_m"],
        events=[dict(t_s=t, text=e) for t, e in events], **extra, ticks=ticks), indent=1))
    return r


if __name__ == "__main__":
    trace_case(SEED, CASE, DISTURBANCE, sys.argv[1])
