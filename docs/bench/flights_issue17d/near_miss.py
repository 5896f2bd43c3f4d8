"""The seed-1900 near miss (Zhou + GP-MPC, case 1900017, [-1, 2, 0], known map) re-flown
with the MPC's corridor and without it (Autonomy._corridor replaced by an unconstrained
one: a diagnostic, not a setting). Each tick's state, reference error and thrust, and the
routes' least distance to a box (centre, m), go to a JSON:
python docs/bench/flights_issue17d/near_miss.py OUT.json [COMMIT]. Run from a checkout."""

import json
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[3]
sys.path[:0] = [str(ROOT)]

import kinojgm_onboard.bench.flights as flights  # noqa: E402
from kinojgm_onboard.config import VehicleParams  # noqa: E402
from kinojgm_onboard.control.mpc import Corridor  # noqa: E402
from sitl.world import box_signed_distance  # noqa: E402

SEED, CASE, DISTURBANCE = 1900, 17, (-1.0, 2.0, 0.0)
AUTONOMY = flights.Autonomy


def fly(gp, start, goal, corridor: bool) -> dict:
    ticks, routes = [], []

    class Traced(AUTONOMY):
        def control(self, t_s, x, e_f, state_age_s=0.0):
            sp = super().control(t_s, x, e_f, state_age_s)
            route = self.state.route
            if route is not None and not any(route is r for r in routes):
                routes.append(route)
            ref = route.state_at(np.array([t_s - route.t0_s]))[0][0] if route else None
            ticks.append(dict(t_s=float(t_s), p_W_m=x[0:3].tolist(), v_W_mps=x[3:6].tolist(),
                              error_m=None if ref is None else (x[0:3] - ref).tolist(),
                              thrust=float(sp.thrust)))
            return sp

        if not corridor:
            def _corridor(self, t_s, route, nxt, safe_end):
                return Corridor.unconstrained(self.mpc.N + 1, self.mpc.K)

    flights.Autonomy = Traced
    r = flights.flight("Zhou + GP-MPC", DISTURBANCE, 249, SEED * 1000 + CASE, start, goal, gp,
                       60.0, 0.2)
    boxes = np.asarray(r["boxes"])
    for tick in ticks:
        tick["clearance_centre_m"] = float(box_signed_distance(
            np.array([tick["p_W_m"]]), boxes).min())
    route_clearance = [float(box_signed_distance(
        route.state_at(np.arange(0.0, route.duration_s, 0.01))[0], boxes).min())
        for route in routes]
    return dict(corridor=corridor, routes_flown=len(routes),
                route_clearance_centre_m=route_clearance, min_clearance_m=r["min_clearance_m"],
                collisions=r["collisions"], flight_time_s=r["flight_time_s"],
                success=r["success"], plans=r["plans"], ticks=ticks)


gp, _ = flights.train_gp(VehicleParams(), False, SEED)
_, start, goal = flights.table_ii_cases(SEED, CASE + 1)[CASE]   # bench flights' --seed 1900
runs = [fly(gp, start, goal, corridor) for corridor in (True, False)]
for run in runs:
    print(f"corridor {run['corridor']}: least clearance {run['min_clearance_m']:.4f} m, "
          f"collisions {run['collisions']}, {run['flight_time_s']:.2f} s")
pathlib.Path(sys.argv[1]).write_text(json.dumps(dict(
    commit=sys.argv[2] if len(sys.argv) > 2 else None, seed=SEED * 1000 + CASE,
    disturbance=DISTURBANCE, method="Zhou + GP-MPC", map="known", runs=runs), indent=1))
