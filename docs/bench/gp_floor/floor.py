"""The GP's length-scale floor: held-out error of quick GPs fitted with and without it.

python docs/bench/gp_floor/floor.py OUT.json SEED [SEED ...]

Per seed: the quick training flights `bench vehicles` trains on (bench/mpc.py train_gp,
quick, the SITL's default airframe), their residual pairs split 75 / 25 by the seed; per
floor (control/gp.py MIN_LENGTH_MPS, 0.01 m/s, and the buffer's 0.25 m/s cell) three outputs
fitted on the 75 % as GPResidual.fit fits them, and on the 25 %: the RMS residual per
axis left unexplained. Also the z output's length scales and how far its mean swings
along a vertical climb from rest, v = (0, 0, vz) for vz in -1..1.5 m/s (max - min),
where a small vehicle met a quick GP's swing at its start and flipped.
"""

from __future__ import annotations

import json
import sys

import numpy as np

from kinojgm_onboard.bench.mpc import train_gp
from kinojgm_onboard.config import VehicleParams
from kinojgm_onboard.control.gp import MIN_LENGTH_MPS, GPResidual, SparseGP, fit_hyper

FLOORS = (MIN_LENGTH_MPS, 0.25)     # the shipped bound, and the buffer's cell


def one_seed(seed: int) -> dict:
    _, (Z, Y) = train_gp(VehicleParams(), True, seed)
    held = np.random.default_rng(seed).random(len(Z)) < 0.25
    vz = np.linspace(-1.0, 1.5, 26)
    climb = np.stack([np.zeros_like(vz), np.zeros_like(vz), vz], axis=1)
    out = {"seed": seed, "samples": int(len(Z)), "held_out": int(held.sum()), "floors": []}
    for floor in FLOORS:
        outputs = []
        for axis in range(3):
            h = fit_hyper(Z[~held], Y[~held, axis], rng=np.random.default_rng(seed),
                          min_length_mps=floor)
            outputs.append(SparseGP.fit(Z[~held], Y[~held, axis], h, 20))
        gp = GPResidual(outputs, {})
        rms = np.sqrt(np.mean((Y[held] - gp.predict(Z[held])[0]) ** 2, axis=0))
        z_mean = gp.predict(climb)[0][:, 2]
        out["floors"].append({"floor_mps": floor, "held_out_rms_mps2": rms.tolist(),
                              "z_length_mps": outputs[2].hyper.length.tolist(),
                              "z_swing_on_climb_mps2": float(z_mean.max() - z_mean.min())})
    return out


def main(argv: list[str]) -> int:
    rows = []
    for seed in (int(s) for s in argv[1:]):
        r = one_seed(seed)
        rows.append(r)
        for f in r["floors"]:
            print(f"seed {seed} floor {f['floor_mps']:.2f}: held-out RMS "
                  f"{np.round(f['held_out_rms_mps2'], 3).tolist()} m/s^2, z lengths "
                  f"{np.round(f['z_length_mps'], 2).tolist()}, z swing on a climb "
                  f"{f['z_swing_on_climb_mps2']:.2f}")
    before = np.array([[r["floors"][0]["held_out_rms_mps2"] for r in rows]])[0]
    after = np.array([[r["floors"][1]["held_out_rms_mps2"] for r in rows]])[0]
    d = after - before
    summary = {"mean_rms_change_mps2": d.mean(axis=0).tolist(),
               "se_mps2": (d.std(axis=0, ddof=1) / np.sqrt(len(d))).tolist()
               if len(d) > 1 else None,
               "seeds_lower": (d < 0).sum(axis=0).tolist()}
    print(f"floor {FLOORS[1]} - {FLOORS[0]}, held-out RMS per axis: "
          f"{np.round(summary['mean_rms_change_mps2'], 4).tolist()} "
          f"(SE {np.round(summary['se_mps2'], 4).tolist() if summary['se_mps2'] else '-'}), "
          f"lower in {summary['seeds_lower']} of {len(d)} seeds")
    with open(argv[0], "w") as fh:
        json.dump({"seeds": rows, "summary": summary}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
