"""The varied case suite for Table I (`bench routes --suite`): maps the planners were not
tuned on.

Table I's own cases are one generator (random_forest: full-height square pillars, starts
at x = -18, goals at x = 18, from rest). Tuning on them and reporting on them says little
of other maps, so the suite draws from several generators, each at several densities:

- square: full-height square pillars 0.5-0.7 m wide (the paper's forest) between random
  starts and goals at least 20 m apart;
- square_wide: the same with widths 0.3-1.2 m;
- round: full-height round pillars, radius 0.2-0.5 m;
- floating: blocks 0.5-1.5 m a side at random heights (under, over and between), and
  starts and goals at 0.8-2.5 m;
- walls: four full-height walls across the way, each with two or three gaps 1.4-2.4 m
  wide, and the density's pillars between them (none in a gap);
- at_speed: the square forest, but every start moves at 2-3 m/s straight at a pillar
  3-5 m ahead, with its straight stop kept clear of the forest as a start at rest is;
- behind_pillar: the square forest, with a pillar 1.2 m in front of every goal, on the
  line from the start.

Seeds come in two splits that never meet: ``tune`` (for choosing settings) and
``heldout`` (for reporting). The held-out seeds are a million apart from the tuning
ones; a tuning run must use ``--split tune``.

Obstacles are boxes (M, 6) and upright cylinders (C, 5: x, y, radius, z0, z1); the
strict success check measures the route against both exactly (not the voxel map).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from kinojgm_onboard.mapping.voxel_map import VoxelMap

SIZE = np.array([40.0, 40.0, 5.0])
ORIGIN = np.array([-20.0, -20.0, 0.0])
SPLITS = {"tune": 0, "heldout": 1_000_000}
KEEP_OUT_M = 1.2          # no obstacle this close (in xy) to a start or a goal
STOP_DECEL_MPS2 = 2.0     # the paper's acceleration limit per axis: a start at speed's stop
MIN_PAIR_DISTANCE_M = 20.0
SQUARE_WIDTHS_M = (0.5, 0.7)   # the paper's forest: full-height square pillars this wide


@dataclass
class Case:
    """One map with its start/goal pairs (Table I's and the suite's)."""

    boxes: np.ndarray      # (M, 6)
    starts: np.ndarray     # (K, 3)
    goals: np.ndarray      # (K, 3)
    origin: np.ndarray
    size: np.ndarray
    obstacles: int
    cylinders: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))  # (C, 5)
    start_vs: Optional[np.ndarray] = None      # (K, 3) start velocities (None: at rest)
    generator: str = "forest"                  # Table I's random_forest, or a suite's

    def voxel_map(self, resolution_m: float) -> VoxelMap:
        vmap = VoxelMap.from_boxes(self.boxes, self.origin, self.size, resolution_m)
        if len(self.cylinders):
            vmap.add_cylinders(self.cylinders)
        return vmap

    def start_v(self, k: int) -> np.ndarray:
        return np.zeros(3) if self.start_vs is None else np.asarray(self.start_vs[k], float)


def cylinder_signed_distance(p: np.ndarray, cylinders: np.ndarray) -> np.ndarray:
    """Signed distance of points (K, 3) to each upright cylinder (C, 5), shape (K, C)."""
    dr = np.hypot(p[:, None, 0] - cylinders[None, :, 0],
                  p[:, None, 1] - cylinders[None, :, 1]) - cylinders[None, :, 2]
    dz = np.maximum(cylinders[None, :, 3] - p[:, None, 2], p[:, None, 2] - cylinders[None, :, 4])
    outside = np.hypot(np.maximum(dr, 0.0), np.maximum(dz, 0.0))
    return outside + np.minimum(np.maximum(dr, dz), 0.0)


def _pairs(rng: np.random.Generator, n: int, z_range=(1.0, 1.0),
           x_start=(-18.0, 18.0), x_goal=(-18.0, 18.0)) -> tuple[np.ndarray, np.ndarray]:
    """n start/goal pairs (n, 3) each, at least MIN_PAIR_DISTANCE_M apart in xy."""
    starts, goals = np.empty((n, 3)), np.empty((n, 3))
    k = 0
    while k < n:
        s = np.array([rng.uniform(*x_start), rng.uniform(-18, 18), rng.uniform(*z_range)])
        g = np.array([rng.uniform(*x_goal), rng.uniform(-18, 18), rng.uniform(*z_range)])
        if np.hypot(*(g - s)[:2]) >= MIN_PAIR_DISTANCE_M:
            starts[k], goals[k] = s, g
            k += 1
    return starts, goals


def _footprint_distance(xy: np.ndarray, half: np.ndarray, points: np.ndarray,
                        round_: bool) -> np.ndarray:
    """xy distance from each obstacle (n,) to the nearest of points (P, 2)."""
    if len(points) == 0:
        return np.full(len(xy), np.inf)
    d = np.abs(xy[:, None, :] - points[None, :, :])                       # (n, P, 2)
    if round_:
        dist = np.linalg.norm(d, axis=2) - half[:, None]
    else:
        dist = np.linalg.norm(np.maximum(d - half[:, None, None], 0.0), axis=2)
    return dist.min(axis=1)


def _scatter(rng: np.random.Generator, n: int, keep_out_xy: np.ndarray, half_range,
             round_: bool, lo_xy=(-20.0, -20.0), hi_xy=(20.0, 20.0)):
    """n obstacle footprints (centres (n, 2), half sizes (n,)) kept KEEP_OUT_M from every
    keep-out point."""
    xy_out, half_out = np.empty((0, 2)), np.empty(0)
    tries = 0
    while len(xy_out) < n:
        tries += 1
        if tries > 1000:
            raise RuntimeError(f"could not place {n} obstacles")
        k = 2 * (n - len(xy_out)) + 8
        xy = rng.uniform(lo_xy, hi_xy, (k, 2))
        half = rng.uniform(*half_range, k)
        ok = _footprint_distance(xy, half, keep_out_xy, round_) >= KEEP_OUT_M
        take = min(int(ok.sum()), n - len(xy_out))
        xy_out = np.vstack([xy_out, xy[ok][:take]])
        half_out = np.concatenate([half_out, half[ok][:take]])
    return xy_out, half_out


def _halves(widths: tuple[float, float]) -> tuple[float, float]:
    """A width range as the half-size range _scatter draws from."""
    return widths[0] / 2, widths[1] / 2


def _square_boxes(xy: np.ndarray, half: np.ndarray, z0=0.0, z1=5.0) -> np.ndarray:
    z0 = np.broadcast_to(z0, len(xy))
    z1 = np.broadcast_to(z1, len(xy))
    return np.column_stack([xy - half[:, None], z0, xy + half[:, None], z1])


def square(rng, density, pairs, widths=SQUARE_WIDTHS_M):
    starts, goals = _pairs(rng, pairs)
    xy, half = _scatter(rng, density, np.vstack([starts, goals])[:, :2], _halves(widths),
                        False)
    return _square_boxes(xy, half), np.zeros((0, 5)), starts, goals, np.zeros((pairs, 3))


def square_wide(rng, density, pairs):
    return square(rng, density, pairs, widths=(0.3, 1.2))


def round_(rng, density, pairs):
    starts, goals = _pairs(rng, pairs)
    xy, r = _scatter(rng, density, np.vstack([starts, goals])[:, :2], (0.2, 0.5), True)
    cylinders = np.column_stack([xy, r, np.zeros(density), np.full(density, SIZE[2])])
    return np.zeros((0, 6)), cylinders, starts, goals, np.zeros((pairs, 3))


def floating(rng, density, pairs):
    starts, goals = _pairs(rng, pairs, z_range=(0.8, 2.5))
    xy, half = _scatter(rng, density, np.vstack([starts, goals])[:, :2], (0.25, 0.75), False)
    z0 = rng.uniform(0.0, 4.0, density)
    z1 = np.minimum(z0 + rng.uniform(0.5, 2.0, density), SIZE[2])
    return _square_boxes(xy, half, z0, z1), np.zeros((0, 5)), starts, goals, np.zeros((pairs, 3))


def walls(rng, density, pairs):
    starts, goals = _pairs(rng, pairs, x_start=(-18.0, -15.0), x_goal=(15.0, 18.0))
    boxes, gaps = [], []
    for x in np.array([-10.0, -3.0, 4.0, 11.0]) + rng.uniform(-1.0, 1.0, 4):
        n_gaps = int(rng.integers(2, 4))
        centres = np.sort(rng.uniform(-17.0, 17.0, n_gaps))
        widths = rng.uniform(1.4, 2.4, n_gaps)
        edges = [-20.0]
        for c, w in zip(centres, widths):
            edges += [c - w / 2, c + w / 2]
            gaps.append([x, c])
        edges.append(20.0)
        for y0, y1 in zip(edges[0::2], edges[1::2]):
            if y1 > y0:
                boxes.append([x - 0.15, y0, 0.0, x + 0.15, y1, SIZE[2]])
    # the pillars keep out of the gaps too, so every gap stays open
    keep_out = np.vstack([starts[:, :2], goals[:, :2], np.array(gaps)])
    xy, half = _scatter(rng, density, keep_out, _halves(SQUARE_WIDTHS_M), False)
    return (np.vstack([np.array(boxes), _square_boxes(xy, half)]), np.zeros((0, 5)),
            starts, goals, np.zeros((pairs, 3)))


def _extra_pillars(centres: np.ndarray, owners: list[int], starts: np.ndarray,
                   goals: np.ndarray) -> np.ndarray:
    """Pillars 0.6 m wide at centres (n, 2), each placed for pair owners[i]; one that comes
    within KEEP_OUT_M of another pair's start or goal is left out."""
    out = []
    for c, k in zip(centres, owners):
        others = np.vstack([np.delete(starts, k, 0), np.delete(goals, k, 0)])[:, :2]
        if _footprint_distance(c[None], np.array([0.3]), others, False)[0] >= KEEP_OUT_M:
            out.append(_square_boxes(c[None], np.array([0.3]))[0])
    return np.array(out).reshape(-1, 6)


def straight_stop_xy(p0: np.ndarray, v0: np.ndarray, n: int = 30) -> np.ndarray:
    """Points (n, 2) of the stop from p0 (3,) at v0 (3,), each axis braking at
    STOP_DECEL_MPS2 until it is at rest."""
    t_axis = np.abs(v0[:2]) / STOP_DECEL_MPS2
    t = np.minimum(np.linspace(0.0, t_axis.max(), n)[:, None], t_axis)
    return p0[:2] + v0[:2] * t - 0.5 * STOP_DECEL_MPS2 * np.sign(v0[:2]) * t * t


def at_speed(rng, density, pairs):
    boxes, cyl, starts, goals, _ = square(rng, density, pairs)
    v0 = np.zeros((pairs, 3))
    centres = []
    for k in range(pairs):
        heading = np.arctan2(*(goals[k] - starts[k])[1::-1]) + rng.uniform(-0.5, 0.5)
        direction = np.array([np.cos(heading), np.sin(heading)])
        v0[k, :2] = rng.uniform(2.0, 3.0) * direction          # within 3 m/s per axis
        centres.append(starts[k, :2] + rng.uniform(3.0, 5.0) * direction)
    ahead = _extra_pillars(np.array(centres), list(range(pairs)), starts, goals)
    # every start keeps a way out: its straight stop stays KEEP_OUT_M from the forest, as
    # a start at rest does (the pillar ahead stands beyond it). Without this, starts
    # whose stop ran into a pillar failed every planner within a few expansions; the
    # forest's pillars in the way are drawn again elsewhere
    stops = np.vstack([straight_stop_xy(starts[k], v0[k]) for k in range(pairs)])
    centres_xy, halves = (boxes[:, :2] + boxes[:, 3:5]) / 2, (boxes[:, 3] - boxes[:, 0]) / 2
    keep = _footprint_distance(centres_xy, halves, stops, False) >= KEEP_OUT_M
    xy, half = _scatter(rng, int((~keep).sum()), np.vstack([starts[:, :2], goals[:, :2], stops]),
                        _halves(SQUARE_WIDTHS_M), False)
    return np.vstack([boxes[keep], _square_boxes(xy, half), ahead]), cyl, starts, goals, v0


def behind_pillar(rng, density, pairs):
    boxes, cyl, starts, goals, v0 = square(rng, density, pairs)
    centres = [g[:2] - 1.2 * (g - s)[:2] / np.linalg.norm((g - s)[:2])
               for s, g in zip(starts, goals)]
    front = _extra_pillars(np.array(centres), list(range(pairs)), starts, goals)
    return np.vstack([boxes, front]), cyl, starts, goals, v0


GENERATORS: dict[str, Callable] = {
    "square": square, "square_wide": square_wide, "round": round_, "floating": floating,
    "walls": walls, "at_speed": at_speed, "behind_pillar": behind_pillar}


def generate(generator: str, density: int, maps: int, pairs: int, split: str) -> list[Case]:
    """``maps`` cases of one generator and density, seeded by the split."""
    if generator not in GENERATORS:
        raise ValueError(f"unknown generator {generator!r}; choose from {sorted(GENERATORS)}")
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; choose from {sorted(SPLITS)}")
    index = list(GENERATORS).index(generator)
    out = []
    for m in range(maps):
        rng = np.random.default_rng([SPLITS[split] + m, index, density])
        boxes, cylinders, starts, goals, v0 = GENERATORS[generator](rng, density, pairs)
        out.append(Case(boxes, starts, goals, ORIGIN.copy(), SIZE.copy(), density,
                        cylinders=cylinders, start_vs=v0, generator=generator))
    return out
