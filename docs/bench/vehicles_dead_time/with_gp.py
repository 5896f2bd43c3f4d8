"""`bench vehicles` with a GP file, for a checkout whose bench vehicles has no --gp
(before 2026-12-24's dead-time work): run from that checkout,

PYTHONPATH=CHECKOUT python docs/bench/vehicles_dead_time/with_gp.py GP.npz [bench vehicles args]

The quick GP bench vehicles trains first depends on the code that flies its training
flights, so two commits compared that way fly different GPs.
"""

from __future__ import annotations

import sys

from kinojgm_onboard.bench import vehicles
from kinojgm_onboard.control.gp import GPResidual

if __name__ == "__main__":
    gp = GPResidual.load(sys.argv[1])
    vehicles.train_gp = lambda *args, **kw: (gp, None)
    sys.exit(vehicles.main(sys.argv[2:]))
