"""`python -m kinojgm_onboard.bench <name>`: routes (Table I), mpc (GP-MPC), flights (Table II),
vehicles (Table II on vehicles the service is not told), gp (the GP learned in flight),
fuzz (the parsers of outside input), disturbance (E_f in Kino-JSS's search, both ways),
compare (paired statistics of two sets of flights), tune (one tuning protocol for both
planners' heuristic weights, on the suite's tuning split), tune-flights (the same weights
tuned on Table II flights over tuning seeds), kernel (the route search's compiled kernel
against another revision's, side by side)."""

import sys

from kinojgm_onboard.bench import (compare, disturbance, flights, fuzz, gp_online, kernel, mpc,
                                   routes, tune, tune_flights, vehicles)

BENCHES = {"routes": routes.main, "mpc": mpc.main, "flights": flights.main,
           "vehicles": vehicles.main, "gp": gp_online.main, "fuzz": fuzz.main,
           "disturbance": disturbance.main, "compare": compare.main, "tune": tune.main,
           "tune-flights": tune_flights.main, "kernel": kernel.main}


def main() -> int:
    if len(sys.argv) < 2 or sys.argv[1] not in BENCHES:
        print(f"usage: python -m kinojgm_onboard.bench {{{','.join(BENCHES)}}} [--help]",
              file=sys.stderr)
        return 2
    return BENCHES[sys.argv[1]](sys.argv[2:])


if __name__ == "__main__":
    sys.exit(main())
