"""Held-out case 2500029 (Zhou + GP-MPC, [-1, 2, 0], sensed map), which timed out on
seed 2500 with its searches running out of budget one after another. The flight as
case2500015.py traces it (ticks and events); at the first tick where the vehicle holds
(under 0.2 m/s) after a search ran out of budget, Kino-RS searches once more from there
with 1, 2, 4, 8 and 16 times the budget until one succeeds, and each search's status
and wall time go to the JSON too (`probes`):
python docs/bench/flights_issue17h/probe2500029.py OUT.json. Run from a checkout; at a
commit before the held restarts' doubled budget (15565d5) it reaches the stuck hover."""

import json
import pathlib
import sys

import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[3]
sys.path[:0] = [str(ROOT)]

import kinojgm_onboard.bench.flights as flights  # noqa: E402
from kinojgm_onboard.config import VehicleParams  # noqa: E402
from kinojgm_onboard.planning.search import SearchProblem  # noqa: E402
from sitl.world import box_signed_distance  # noqa: E402

SEED, CASE, DISTURBANCE = 2500, 29, (-1.0, 2.0, 0.0)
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


probes = []


class Probed(Traced):
    probed = False

    def control(self, t_s, x, e_f, state_age_s=0.0):
        sp = super().control(t_s, x, e_f, state_age_s)
        if not self.probed and self.state.last_plan_status.startswith("budget") and \
                np.linalg.norm(x[3:6]) < 0.2:
            self.probed = True
            for scale in (1.0, 2.0, 4.0, 8.0, 16.0):
                problem = SearchProblem(x[0:3].copy(), x[3:6].copy(), self.goal,
                                        np.array(e_f, float), start_a=np.zeros(3), t0_s=t_s)
                t0 = time.perf_counter()
                r = self.planner.plan(self.vmap, problem, self._clock, None, scale)
                probes.append(dict(t_s=float(t_s), p_W_m=x[0:3].tolist(), budget_scale=scale,
                                   status=r.status.value,
                                   wall_s=time.perf_counter() - t0))
                print(probes[-1], flush=True)
                if r.ok:
                    break
        return sp


flights.Autonomy = Probed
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
    events=[dict(t_s=t, text=e) for t, e in events], probes=probes, ticks=ticks), indent=1))
