"""The body-rate step response of a SITL airframe under its own inner loops.

python docs/bench/vehicles_dead_time/step_response.py OUT.json [rotorpy_airframe]

Hovering at its hover thrust, the roll rate is commanded 1 rad/s at once; written: when
the rate reaches 10 %, 63 % and 90 % of the step, and its peak in the first 0.6 s.
"""

from __future__ import annotations

import dataclasses
import json
import sys

import numpy as np

from sitl.config import SimConfig
from sitl.physics import NCMD, NXS
from sitl.rotorpy_backend import RotorPyPhysics

if __name__ == "__main__":
    airframe = sys.argv[2] if len(sys.argv) > 2 else "px4_sihsim_quadx"
    cfg = SimConfig()
    physics = RotorPyPhysics(dataclasses.replace(cfg.physics, rotorpy_airframe=airframe),
                             cfg.inner_loop)
    p = physics.params
    hover = p["mass"] * 9.81 / (4 * p["k_eta"] * p["rotor_speed_max"] ** 2)
    xs = np.zeros(NXS)
    xs[2], xs[6] = 5.0, 1.0
    physics.hover(xs)
    cmd = np.zeros(NCMD)
    cmd[0], cmd[7], cmd[8], cmd[9] = 1.0, hover, 1.0, 1.0
    xs = physics.advance(xs, cmd, np.zeros((200, 3)))[-1]         # settle 0.5 s
    cmd[4] = 1.0
    n = int(0.6 / physics.dt_s)
    w = physics.advance(xs, cmd, np.zeros((n, 3)))[:, 10]
    t = np.arange(1, n + 1) * physics.dt_s
    out = {"airframe": airframe, "step_radps": 1.0, "hover_thrust": hover,
           **{f"t{int(f * 100)}_s": float(t[np.argmax(w >= f)]) for f in (0.1, 0.632, 0.9)},
           "peak_radps": float(w.max())}
    print(out)
    with open(sys.argv[1], "w") as fh:
        json.dump(out, fh, indent=1)
