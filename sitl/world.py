"""Worlds of axis-aligned boxes: random forests like the paper's maps (Fig. 6).

The generator follows Fast-Planner's random_forest: square pillars of random width
standing from the ground to the top of the map at uniformly drawn places, none within a
clearance of the start or the goal. A world is saved as an .npz with ``boxes`` (M, 6:
min and max corners, metres, ENU), ``size`` (3), ``origin`` (3, the map's min corner),
``start`` (3) and ``goal`` (3): the same per-map layout the route benchmark's --cases reads.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


class WorldError(ValueError):
    """A world file is missing, malformed or inconsistent."""


@dataclass(frozen=True)
class World:
    """Obstacles as boxes (M, 6) inside the map [origin, origin + size]."""

    boxes: np.ndarray
    origin_m: np.ndarray
    size_m: np.ndarray
    start_W_m: np.ndarray
    goal_W_m: np.ndarray

    def signed_distance(self, p_W_m: np.ndarray) -> np.ndarray:
        """Distance from points (K, 3) to the nearest box surface (negative inside), (K,).

        Returns +inf for every point when the world has no boxes.
        """
        p = np.atleast_2d(np.asarray(p_W_m, float))
        if len(self.boxes) == 0:
            return np.full(len(p), np.inf)
        return box_signed_distance(p, self.boxes).min(axis=1)

    def boxes_near(self, p_W_m: np.ndarray, radius_m: float) -> np.ndarray:
        """The boxes whose footprint comes within radius_m of point p (3,), shape (L, 6)."""
        p = np.asarray(p_W_m, float)
        b = self.boxes
        keep = ((b[:, 0] - radius_m <= p[0]) & (p[0] <= b[:, 3] + radius_m)
                & (b[:, 1] - radius_m <= p[1]) & (p[1] <= b[:, 4] + radius_m))
        return b[keep]

    def save(self, path: str | Path) -> None:
        """Write the world as .npz (see the module docstring for the layout)."""
        np.savez(path, boxes=self.boxes, origin=self.origin_m, size=self.size_m,
                 start=self.start_W_m, goal=self.goal_W_m)


def box_signed_distance(p: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Signed distance of points (K, 3) to each box (M, 6), shape (K, M)."""
    lo = boxes[None, :, 0:3]
    hi = boxes[None, :, 3:6]
    q = np.maximum(lo - p[:, None, :], p[:, None, :] - hi)  # (K, M, 3), > 0 outside that axis
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    inside = np.minimum(q.max(axis=-1), 0.0)
    return outside + inside


def random_forest(n_obstacles: int, rng: np.random.Generator, *,
                  size_m: tuple[float, float, float] = (40.0, 40.0, 5.0),
                  width_m: tuple[float, float] = (0.5, 0.7),
                  start_W_m: tuple[float, float, float] = (-18.0, 0.0, 0.0),
                  goal_W_m: tuple[float, float, float] = (18.0, 0.0, 1.0),
                  clearance_m: float = 2.0, keep_out_W_m: np.ndarray | None = None,
                  max_tries: int = 100_000) -> World:
    """A forest of n full-height square pillars centred on the origin in x and y.

    No pillar comes within clearance_m (in xy) of the start, the goal or any point of
    keep_out_W_m (P, 3).
    """
    size = np.asarray(size_m, float)
    origin = np.array([-size[0] / 2, -size[1] / 2, 0.0])
    start, goal = np.asarray(start_W_m, float), np.asarray(goal_W_m, float)
    boxes = np.empty((n_obstacles, 6))
    count = tries = 0
    while count < n_obstacles:
        if tries > max_tries:
            raise WorldError(f"could not place {n_obstacles} pillars with {clearance_m} m "
                             f"clearance after {max_tries} tries")
        k = 2 * (n_obstacles - count) + 8
        tries += k
        xy = origin[:2] + rng.uniform(0.0, 1.0, (k, 2)) * size[:2]
        w = rng.uniform(width_m[0], width_m[1], k)
        half = w[:, None] / 2.0
        clear = np.ones(k, bool)
        points = [start[:2], goal[:2]] + ([] if keep_out_W_m is None else
                                          list(np.asarray(keep_out_W_m, float)[:, :2]))
        for keep_out in points:
            # distance from the keep-out point to the pillar's footprint
            d = np.linalg.norm(np.maximum(np.abs(xy - keep_out) - half, 0.0), axis=1)
            clear &= d >= clearance_m
        xy, half = xy[clear], half[clear]
        take = min(len(xy), n_obstacles - count)
        boxes[count:count + take, 0:2] = xy[:take] - half[:take]
        boxes[count:count + take, 3:5] = xy[:take] + half[:take]
        boxes[count:count + take, 2] = 0.0
        boxes[count:count + take, 5] = size[2]
        count += take
    return World(boxes=boxes, origin_m=origin, size_m=size, start_W_m=start, goal_W_m=goal)


def load_world(path: str | Path) -> World:
    """Read a world .npz, checking every array's shape (raises WorldError)."""
    path = Path(path)
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise WorldError(f"{path}: cannot read world file: {exc}") from exc
    with data:
        missing = {"boxes", "origin", "size", "start", "goal"} - set(data.files)
        if missing:
            raise WorldError(f"{path}: missing arrays {sorted(missing)}")
        boxes = np.asarray(data["boxes"], float).reshape(-1, 6) if data["boxes"].size else \
            np.zeros((0, 6))
        if data["boxes"].size and data["boxes"].shape[-1] != 6:
            raise WorldError(f"{path}: boxes must have shape (M, 6), got {data['boxes'].shape}")
        arrays = {k: np.asarray(data[k], float) for k in ("origin", "size", "start", "goal")}
    for k, a in arrays.items():
        if a.shape != (3,):
            raise WorldError(f"{path}: {k} must have shape (3,), got {a.shape}")
    if not (np.all(np.isfinite(boxes)) and all(np.all(np.isfinite(a)) for a in arrays.values())):
        raise WorldError(f"{path}: non-finite values")
    if np.any(boxes[:, 3:] < boxes[:, :3]):
        raise WorldError(f"{path}: a box has a max corner below its min corner")
    if np.any(arrays["size"] <= 0):
        raise WorldError(f"{path}: size must be positive")
    return World(boxes=boxes, origin_m=arrays["origin"], size_m=arrays["size"],
                 start_W_m=arrays["start"], goal_W_m=arrays["goal"])
