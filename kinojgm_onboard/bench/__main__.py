"""`python -m kinojgm_onboard.bench <name>`: routes (Table I), mpc (GP-MPC speed, tracking)."""

import sys

from kinojgm_onboard.bench import mpc, routes

BENCHES = {"routes": routes.main, "mpc": mpc.main}


def main() -> int:
    if len(sys.argv) < 2 or sys.argv[1] not in BENCHES:
        print(f"usage: python -m kinojgm_onboard.bench {{{','.join(BENCHES)}}} [--help]",
              file=sys.stderr)
        return 2
    return BENCHES[sys.argv[1]](sys.argv[2:])


if __name__ == "__main__":
    sys.exit(main())
