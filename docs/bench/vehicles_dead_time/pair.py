"""Pair two `bench vehicles` JSONs flight by flight (cell, seed): after - before.

python docs/bench/vehicles_dead_time/pair.py AFTER.json BEFORE.json OUT.json

Per cell: clean flights and max tilt of each; over all paired flights and per cell: the
mean +- SE of after - before in tracking error, rate and thrust steps (the limit
cycle's measures) and tilt.
"""

from __future__ import annotations

import json
import sys

import numpy as np

METRICS = ("mean_error_m", "rate_step_rms_radps", "thrust_step_rms", "max_tilt_deg")


def _diffs(pairs: list[tuple[dict, dict]], m: str) -> dict:
    d = np.array([a[m] - b[m] for a, b in pairs if a[m] is not None and b[m] is not None])
    se = float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else float("nan")
    return {"mean": float(d.mean()), "se": se, "lower_in": int(np.sum(d < 0)), "n": len(d)}


def main(after_path: str, before_path: str, out_path: str) -> None:
    after, before = json.load(open(after_path)), json.load(open(before_path))
    key = lambda f: (f["cell"], f["method"], f["seed"])        # noqa: E731
    b = {key(f): f for f in before["flights"]}
    pairs = [(f, b[key(f)]) for f in after["flights"] if key(f) in b]
    cells = sorted({f["cell"] for f, _ in pairs})
    out = {"after": {"file": after_path, "commit": after["commit"]},
           "before": {"file": before_path, "commit": before["commit"]},
           "seed": after["seed"], "map": after["map"], "flights": len(pairs),
           "all": {m: _diffs(pairs, m) for m in METRICS}, "cells": {}}
    print(f"{'cell':32s} {'clean':>9s} {'max tilt':>13s} " +
          " ".join(f"{m:>22s}" for m in METRICS[:3]))
    for c in cells:
        cp = [p for p in pairs if p[0]["cell"] == c]
        row = {"clean_after": sum(a["success"] for a, _ in cp),
               "clean_before": sum(bb["success"] for _, bb in cp),
               "max_tilt_after": max(a["max_tilt_deg"] for a, _ in cp),
               "max_tilt_before": max(bb["max_tilt_deg"] for _, bb in cp),
               **{m: _diffs(cp, m) for m in METRICS}}
        out["cells"][c] = row
        print(f"{c:32s} {row['clean_after']:>4d}/{row['clean_before']:<4d} "
              f"{row['max_tilt_after']:6.1f}/{row['max_tilt_before']:<6.1f} " +
              " ".join(f"{row[m]['mean']:+10.3f} +- {row[m]['se']:.3f}" for m in METRICS[:3]))
    print(f"{'all':32s} {'':>9s} {'':>13s} " + " ".join(
        f"{out['all'][m]['mean']:+10.3f} +- {out['all'][m]['se']:.3f}" for m in METRICS[:3]))
    with open(out_path, "w") as fh:
        json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:4])
