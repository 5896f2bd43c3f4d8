"""An outside route planner run on Table I's cases, side by side with ours (issue 17, item 2).

``bench routes --anchor-cmd CMD`` writes every map and start/goal pair to a file, runs
``CMD CASES OUT`` once, and reads one JSON line per pair back. The anchor sees the obstacles
our planners see: a voxel of the map's grid is occupied where our clearance bound (the
ESDF less its error) is under the planners' clearance, so "occupied" at a point means what
our edge check refuses. Its routes are judged by the same strict rule as ours
(routes.check_route) and timed by the anchor itself, in the same command as ours, so the
ratio of the two means holds however fast the machine is that day.

The file (all little-endian):
  line ``MAPS``; then per map a line ``nx ny nz res ox oy oz sx sy sz npairs vmax amax``,
  nx*ny*nz bytes of occupancy (1 occupied, index (i * ny + j) * nz + k), npairs * 9 float64
  (start p, start v, goal), and a newline.
Each output line: ``{"map", "pair", "status", "time_ms", "iterations", "pieces": [[ax, ay,
az, tau], ...], "shot": null | {"t", "coef": 3 rows of [c0, c1, c2, c3]}}``, the pieces being
constant accelerations from the start state and the shot the final cubic.

The project builds no anchor. The one measured in docs/benchmarks/routes.md is
Fast-Planner's kinodynamic_astar.cpp, compiled out of tree around a small main; its code
and build are not part of this repository.
"""

from __future__ import annotations

import json
import shlex
import subprocess
import tempfile
from pathlib import Path
from typing import Sequence

import numpy as np

from kinojgm_onboard.planning.route import KinoRoute, constant_acc_coef

# Fast-Planner's search result codes (kinodynamic_astar.h)
STATUS_NAMES = {1: "reach_horizon", 2: "reach_end", 3: "no_path", 4: "near_end"}


def write_cases(path: Path, maps: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray,
                                                 np.ndarray, np.ndarray]],
                resolution_m: float, max_vel_mps: float, max_acc_mps2: float) -> None:
    """maps: per map (occupied (nx, ny, nz) bool, origin (3,), size (3,), starts (K, 6)
    [p, v], goals (K, 3))."""
    with open(path, "wb") as f:
        f.write(f"{len(maps)}\n".encode())
        for occupied, origin, size, starts, goals in maps:
            nx, ny, nz = occupied.shape
            f.write((f"{nx} {ny} {nz} {resolution_m!r} " + " ".join(repr(float(x)) for x in
                                                                      (*origin, *size))
                     + f" {len(goals)} {max_vel_mps!r} {max_acc_mps2!r}\n").encode())
            f.write(np.ascontiguousarray(occupied, dtype=np.uint8).tobytes())
            f.write(np.ascontiguousarray(np.hstack([starts, goals]), dtype="<f8").tobytes())
            f.write(b"\n")


def route_of(line: dict, start_p: np.ndarray, start_v: np.ndarray) -> KinoRoute | None:
    """The anchor's route as a KinoRoute (None when it returned no pieces and no shot)."""
    coefs, durations = [], []
    p, v = np.asarray(start_p, float), np.asarray(start_v, float)
    for ax, ay, az, tau in line["pieces"]:
        a = np.array([ax, ay, az])
        coefs.append(constant_acc_coef(p, v, a))
        durations.append(tau)
        p, v = p + v * tau + 0.5 * a * tau ** 2, v + a * tau
    if line["shot"] is not None:
        coefs.append(np.asarray(line["shot"]["coef"], float).T)     # (4, 3)
        durations.append(line["shot"]["t"])
    if not coefs:
        return None
    return KinoRoute(0.0, np.array(coefs), np.array(durations), np.zeros(3))


def run_anchor(cmd: str, maps: Sequence, resolution_m: float, max_vel_mps: float,
               max_acc_mps2: float, timeout_s: float = 3600.0) -> list[dict]:
    """Run the anchor on the maps (see write_cases); its output lines, in order."""
    with tempfile.TemporaryDirectory(prefix="anchor-") as tmp:
        cases, out = Path(tmp) / "cases.bin", Path(tmp) / "out.jsonl"
        write_cases(cases, maps, resolution_m, max_vel_mps, max_acc_mps2)
        proc = subprocess.run([*shlex.split(cmd), str(cases), str(out)], capture_output=True,
                              text=True, timeout=timeout_s)
        if proc.returncode != 0:
            raise RuntimeError(f"anchor command {cmd!r} failed ({proc.returncode}): "
                               f"{proc.stderr.strip()[-500:]}")
        lines = [json.loads(s) for s in out.read_text().splitlines() if s.strip()]
    expected = sum(len(m[4]) for m in maps)
    if len(lines) != expected:
        raise RuntimeError(f"anchor command {cmd!r} answered {len(lines)} of {expected} pairs")
    return lines
