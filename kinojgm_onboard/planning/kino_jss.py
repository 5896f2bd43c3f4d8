"""Kino-JSS: Kinodynamic Jump Space Search (the paper's Algorithms 1-3).

Algorithm 1, the best-first loop, is shared with Kino-RS (search.py). This module is
the expansion, KinoJSSRecursion (Alg. 2), with JSSMotion (Alg. 3):

- JSSMotion (Alg. 3, lines 1-5): a small pyramid of accelerations (Fig. 4), shifted by the
  disturbance estimate plus Gaussian noise, E_fcor = E_f + N(0, force_noise). The
  pyramid's apex is the node; its axis d is the heading (the velocity, or the goal
  direction at rest); its nine edges are d tilted by +-pyramid_half_angle_deg towards
  two lateral axes and scaled to max_acc in the infinity norm. Two more motions close
  the set: coasting (zero kinematic acceleration) and braking against the velocity.
  A motion m is the *commanded* acceleration; the route accelerates at m + E_fcor.
- Jumping (Alg. 2, lines 3-6 and 18): each motion is propagated for max_tau steps
  without inserting anything in the open set. The jump keeps its motion while the
  velocity limit allows and coasts at constant velocity after that. It stops and
  inserts one node where checkOccupiedAround finds an obstacle within clearance +
  around_m of the node or of the points its next step coasts through (three ESDF
  lookups), or where its next step would collide, where it comes within shot_radius_m of the goal, or after
  jump_max_steps; it is dropped where an edge would collide, leave the map, exceed a
  limit (checkFea) or end in a closed voxel.
- JSSNeighbor and posToMotion (Alg. 2 line 7, Alg. 3 lines 6-13): at a node inserted
  because of an obstacle, the forced neighbours are the free points of a cuboid around
  it (Fig. 3); each becomes the constant acceleration that reaches it in max_tau, kept
  when checkFea passes, and joins the node's motion set when the node is expanded. The
  cuboid is centred where the node would coast to in max_tau and sized to what max_acc
  reaches in that time (at most neighbour_offset_m), so near obstacles the node branches
  as widely as Kino-RS's input grid while in free space it keeps to the pyramid. A start
  near an obstacle carries forced neighbours too.

Edge cost and heuristic are Kino-RS's: (|m|^2 + w_time) tau per step and the OBVP
heuristic weighted by lambda_heu.
"""

from __future__ import annotations

import math
from typing import Callable, Optional

import numpy as np

from kinojgm_onboard.config import KinoJSSSettings, SearchSettings
from kinojgm_onboard.mapping.voxel_map import VoxelMap
from kinojgm_onboard.planning.kinodynamic import propagate, segments_clear
from kinojgm_onboard.planning.search import (BestFirstSearch, SearchProblem, SearchResult,
                                             Successors)


def _frame(d: np.ndarray) -> np.ndarray:
    """Rows (d, e1, e2): a right-handed frame with d the unit heading and e1 horizontal."""
    dx, dy, dz = (float(c) for c in d)
    n = math.sqrt(dx * dx + dy * dy + dz * dz)
    dx, dy, dz = dx / n, dy / n, dz / n
    h = math.sqrt(dx * dx + dy * dy)
    if h < 1e-6:                           # heading straight up or down
        e1 = (0.0, 1.0, 0.0)
    else:
        e1 = (-dy / h, dx / h, 0.0)        # z x d, normalised
    e2 = (dy * e1[2] - dz * e1[1], dz * e1[0] - dx * e1[2], dx * e1[1] - dy * e1[0])
    return np.array([(dx, dy, dz), e1, e2])


class KinoJSS:
    """The paper's route planner."""

    name = "kino_jss"

    def __init__(self, settings: SearchSettings, jss: KinoJSSSettings, clearance_m: float,
                 rng: np.random.Generator) -> None:
        self.s, self.jss = settings, jss
        self.clearance_m = clearance_m
        self.rng = rng
        t = np.tan(np.radians(jss.pyramid_half_angle_deg))
        self._tilts = np.array([(i * t, j * t) for i in (-1, 0, 1) for j in (-1, 0, 1)])
        # Fig. 3 cuboid in the node's (d, e1, e2) frame, centred on where the node coasts to
        # in max_tau: its 26 surface points, scaled to what max_acc reaches in max_tau.
        reach = 0.5 * settings.max_acc_mps2 * settings.max_tau_s ** 2
        half = min(jss.neighbour_offset_m, reach)
        self._cuboid = np.array([(f, i, j) for f in (-1, 0, 1) for i in (-1, 0, 1)
                                 for j in (-1, 0, 1) if (f, i, j) != (0, 0, 0)], float) * half

    def plan(self, vmap: VoxelMap, problem: SearchProblem,
             clock: Callable[[], float]) -> SearchResult:
        e_f = np.asarray(problem.e_f, float)
        search = BestFirstSearch(vmap, problem, self.s, self.clearance_m, e_f)
        start_neighbours = None
        p0, v0 = np.asarray(problem.start_p, float), np.asarray(problem.start_v, float)
        goal = np.asarray(problem.goal_p, float)
        if np.all(np.isfinite(p0)) and np.all(np.isfinite(v0)) and np.all(np.isfinite(goal)) \
                and vmap.inside(p0) and self.occupied_around(vmap, p0[None], v0[None])[0]:
            start_neighbours = self.jss_neighbor(vmap, p0, v0, goal)
        return search.run(self._expand, clock, start_neighbours)

    # ------------------------------------------------------------ Alg. 3
    def jss_motion(self, p: np.ndarray, v: np.ndarray, goal: np.ndarray,
                   e_f: np.ndarray) -> np.ndarray:
        """The pyramid motion set, as commanded accelerations m (11, 3)."""
        # leave room for the noise on E_f (Alg. 3 line 1) inside the acceleration limit
        a_max = max(0.5 * self.s.max_acc_mps2,
                    self.s.max_acc_mps2 - 2.5 * self.jss.force_noise_mps2)
        speed = np.linalg.norm(v)
        heading = v if speed > 0.3 else goal - p
        if np.linalg.norm(heading) < 1e-6:
            heading = np.array([1.0, 0.0, 0.0])
        d, e1, e2 = _frame(heading)
        dirs = d[None] + self._tilts[:, :1] * e1[None] + self._tilts[:, 1:] * e2[None]
        dirs = a_max * dirs / np.abs(dirs).max(axis=1, keepdims=True)
        extra = [-e_f]                                   # coast: kinematic a = 0
        if speed > 0.3:
            brake = -v / np.abs(v).max() * a_max
            extra.append(brake)
        return np.vstack([dirs, np.array(extra)])

    def pos_to_motion(self, p: np.ndarray, v: np.ndarray, targets: np.ndarray,
                      e_f: np.ndarray) -> np.ndarray:
        """posToMotion + checkFea: commanded accelerations that reach targets (K, 3) in
        max_tau from (p, v), keeping only feasible ones, shape (K', 3)."""
        tau = self.s.max_tau_s
        a = 2.0 * (targets - p - v * tau) / (tau * tau)
        m = a - e_f
        feasible = (np.abs(a - e_f).max(axis=1) <= self.s.max_acc_mps2 - 2.5 *
                    self.jss.force_noise_mps2 + 1e-9) & \
            (np.abs(v + a * tau).max(axis=1) <= self.s.max_vel_mps + 1e-9)
        return m[feasible]

    def jss_neighbor(self, vmap: VoxelMap, p: np.ndarray, v: np.ndarray,
                     goal: np.ndarray) -> np.ndarray:
        """Forced neighbours: free points of the Fig. 3 cuboid around p, shape (K, 3)."""
        heading = v if np.linalg.norm(v) > 0.3 else goal - p
        if np.linalg.norm(heading) < 1e-6:
            return np.zeros((0, 3))
        pts = p + v * self.s.max_tau_s + self._cuboid @ _frame(heading)
        free = vmap.clearance(pts) >= self.clearance_m
        return pts[free]

    # ------------------------------------------------------------ Alg. 2
    def _expand(self, srch: BestFirstSearch, node: int) -> Successors:
        s, jss = self.s, self.jss
        p0, v0 = srch.p[node], srch.v[node]
        goal = srch.goal
        noise = self.rng.normal(0.0, jss.force_noise_mps2, 3) if jss.force_noise_mps2 > 0 \
            else np.zeros(3)
        e_fcor = srch.e_f + noise                            # Alg. 3 line 1
        motions = self.jss_motion(p0, v0, goal, srch.e_f)
        neighbours = srch.extra[node]
        if neighbours is not None and len(neighbours):       # Alg. 3 lines 6-13
            motions = np.vstack([motions, self.pos_to_motion(p0, v0, neighbours, e_fcor)])
        return self._jump(srch, p0, v0, motions, e_fcor)

    def _jump(self, srch: BestFirstSearch, p0: np.ndarray, v0: np.ndarray,
              motions: np.ndarray, e_fcor: np.ndarray) -> Successors:
        """Propagate every motion until it stops (see the module docstring), batched."""
        s, jss = self.s, self.jss
        vmap, tau = srch.vmap, s.max_tau_s
        n = len(motions)
        p = np.repeat(p0[None], n, axis=0)
        v = np.repeat(v0[None], n, axis=0)
        m = motions.copy()
        active = np.ones(n, bool)
        accs: list[list[np.ndarray]] = [[] for _ in range(n)]
        cost = np.zeros(n)
        out_p, out_v, out_cost, out_pieces, out_extra = [], [], [], [], []
        start_key = srch.keys(p0)[0]

        def emit_node(j: int, obstacle: bool) -> None:
            out_p.append(p[j].copy())
            out_v.append(v[j].copy())
            out_cost.append(cost[j])
            out_pieces.append((np.array(accs[j]), np.full(len(accs[j]), tau)))
            out_extra.append(self.jss_neighbor(vmap, p[j], v[j], srch.goal) if obstacle
                             else None)
        for step in range(jss.jump_max_steps):
            idx = np.flatnonzero(active)
            if len(idx) == 0:
                break
            a = m[idx] + e_fcor
            p1, v1 = propagate(p[idx], v[idx], a, tau)
            over = np.abs(v1).max(axis=1) > s.max_vel_mps + 1e-9
            if np.any(over):                                  # keep the speed: coast
                m[idx[over]] = -e_fcor
                a[over] = 0.0
                p1[over], v1[over] = propagate(p[idx[over]], v[idx[over]], a[over], tau)
            srch.jump_steps += len(idx)
            # checkFea: the route's acceleration beyond E_f must stay within the limit
            ok = vmap.inside(p1) & (np.abs(a - srch.e_f).max(axis=1) <= s.max_acc_mps2 + 1e-9)
            keys = srch.keys(p1)
            ok &= keys != start_key
            ok &= np.array([int(k) not in srch.closed for k in keys])
            blocked = np.zeros(len(idx), bool)
            sel = np.flatnonzero(ok)
            if len(sel):
                clear = segments_clear(vmap, p[idx[sel]], v[idx[sel]], a[sel], tau,
                                       self.clearance_m, s.check_step_m)
                ok[sel[~clear]] = False
                blocked[sel[~clear]] = True
            # A jump that has moved and now runs into an obstacle stops where it is: an
            # obstacle is around it (the jump point of JPS), so it becomes a node.
            for j in idx[blocked & (step > 0)]:
                emit_node(j, obstacle=True)
            active[idx[~ok]] = False
            live = idx[ok]
            if len(live) == 0:
                break
            p[live], v[live] = p1[ok], v1[ok]
            cost[live] += (np.einsum("ij,ij->i", m[live], m[live]) + s.w_time) * tau
            for j, a_j in zip(live, a[ok]):
                accs[j].append(a_j)
            near_obstacle = self.occupied_around(vmap, p[live], v[live])
            near_goal = np.linalg.norm(p[live] - srch.goal, axis=1) <= s.shot_radius_m
            stopped = np.linalg.norm(v[live], axis=1) < 0.05
            last = step == jss.jump_max_steps - 1
            emit = near_obstacle | near_goal | stopped | last
            for j, obstacle in zip(live[emit], near_obstacle[emit]):
                emit_node(j, obstacle)
            active[live[emit]] = False
        if not out_p:
            return Successors(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), [], [])
        return Successors(np.array(out_p), np.array(out_v), np.array(out_cost), out_pieces,
                          out_extra)

    def occupied_around(self, vmap: VoxelMap, p: np.ndarray, v: np.ndarray) -> np.ndarray:
        """checkOccupiedAround (Alg. 2 line 6) for states (N, 3): an obstacle within
        clearance + around_m of the node or of where its next step leads, shape (N,)."""
        tau = self.s.max_tau_s
        probe = np.stack([p, p + 0.5 * tau * v, p + tau * v], axis=1)      # (N, 3, 3)
        return np.any(vmap.clearance(probe) < self.clearance_m + self.jss.around_m, axis=1)
