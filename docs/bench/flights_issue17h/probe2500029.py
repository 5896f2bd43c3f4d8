"""Held-out case 2500029 (Zhou + GP-MPC, [-1, 2, 0], sensed map), which timed out on
seed 2500 with its searches running out of budget one after another. The flight as
case2500015.py traces it (ticks and events); at the first tick where the vehicle holds
(under 0.2 m/s) after a search ran out of budget, Kino-RS searches once more from there
with 1, 2, 4, 8 and 16 times the budget until one succeeds, and each search's status
and wall time go to the JSON too (`probes`):
python docs/bench/flights_issue17h/probe2500029.py OUT.json. Run from a checkout; at a
commit before the held restarts' doubled budget (15565d5) it reaches the stuck hover."""

import importlib.util
import pathlib
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[3]
sys.path[:0] = [str(ROOT)]

from kinojgm_onboard.planning.search import SearchProblem  # noqa: E402

_spec = importlib.util.spec_from_file_location(
    "case2500015", ROOT / "docs/bench/flights_issue17f/case2500015.py")
case2500015 = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(case2500015)                     # its tracer; its flight only as main

SEED, CASE, DISTURBANCE = 2500, 29, (-1.0, 2.0, 0.0)
probes = []


class Probed(case2500015.Traced):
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


if __name__ == "__main__":
    case2500015.trace_case(SEED, CASE, DISTURBANCE, sys.argv[1], Probed, probes=probes)
