"""Observed space: the part of the mission area a depth camera has seen (after FASTER).

The local planner's safe route A -> S (Fig. 2) runs only through space the map has
observed; the route search may pass through unobserved space, as if it were free. A depth
cloud carries only the points that returned, so the camera model (MappingSettings'
camera_*) says which rays saw nothing within range: every pixel sees along its ray to its
nearest return, or to the range where nothing returned. Those rays are marked observed,
on a grid of ``cell_m`` (coarser than the occupancy map, so the fan of rays at the far end
of the range leaves no unmarked cells between neighbouring rays).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from kinojgm_onboard.rotation import quat_to_rotmat


@dataclass(frozen=True)
class DepthCamera:
    """A depth camera at the body origin looking along body x (FLU): a grid of rays."""

    fov_deg: tuple[float, float]     # horizontal, vertical
    pixels: tuple[int, int]          # rays horizontally, vertically
    range_m: float

    @functools.cached_property
    def rays_B(self) -> np.ndarray:
        """Unit rays (P, 3) in FLU, row-major over (vertical, horizontal) pixels."""
        az, el = self._angles
        A, E = np.meshgrid(az, el)
        return np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)],
                        axis=-1).reshape(-1, 3)

    @functools.cached_property
    def _angles(self) -> tuple[np.ndarray, np.ndarray]:
        """The pixels' azimuths (nh,) and elevations (nv,), rad."""
        nh, nv = self.pixels
        return (np.deg2rad(np.linspace(-self.fov_deg[0] / 2, self.fov_deg[0] / 2, nh)),
                np.deg2rad(np.linspace(-self.fov_deg[1] / 2, self.fov_deg[1] / 2, nv)))

    def depths(self, p_W_m: np.ndarray, q_WB: np.ndarray, points_W_m: np.ndarray) -> np.ndarray:
        """Each pixel's depth (P,) m: its nearest return among points (K, 3) seen from the
        pose (p_W_m (3,), q_WB (4,)), else the range."""
        nh, nv = self.pixels
        depth = np.full(nh * nv, self.range_m)
        pts = np.asarray(points_W_m, float).reshape(-1, 3)
        if not len(pts):
            return depth
        d_B = (pts - p_W_m) @ quat_to_rotmat(q_WB)           # rows: R^T (pt - p)
        dist = np.linalg.norm(d_B, axis=1)
        az = np.arctan2(d_B[:, 1], d_B[:, 0])
        el = np.arctan2(d_B[:, 2], np.hypot(d_B[:, 0], d_B[:, 1]))
        az_grid, el_grid = self._angles
        i = _nearest(az_grid, az)
        j = _nearest(el_grid, el)
        inside = (i >= 0) & (j >= 0)
        np.minimum.at(depth, j[inside] * nh + i[inside], dist[inside])
        return depth


def _nearest(grid: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Index of the grid angle nearest x, or -1 beyond half a step past either end."""
    if len(grid) == 1:
        return np.where(np.abs(x - grid[0]) < 1e-6, 0, -1)
    step = grid[1] - grid[0]
    k = np.rint((x - grid[0]) / step).astype(np.int64)
    return np.where((k >= 0) & (k < len(grid)), k, -1)


class ObservedSpace:
    """Which cells of [origin_m, origin_m + size_m) a camera has seen; starts unseen."""

    def __init__(self, origin_m, size_m, cell_m: float = 0.2) -> None:
        self.origin_m = np.asarray(origin_m, float)
        self.cell_m = float(cell_m)
        shape = np.maximum(np.ceil(np.asarray(size_m, float) / self.cell_m), 1).astype(int)
        self.seen_cells = np.zeros(tuple(shape), bool)

    def _index(self, p_W_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        idx = np.floor((np.asarray(p_W_m, float).reshape(-1, 3) - self.origin_m)
                       / self.cell_m).astype(np.int64)
        inside = np.all((idx >= 0) & (idx < self.seen_cells.shape), axis=1)
        return idx, inside

    def mark(self, points_W_m: np.ndarray) -> None:
        """Mark the cells of points (K, 3) seen (points outside are skipped)."""
        idx, inside = self._index(points_W_m)
        idx = idx[inside]
        self.seen_cells[idx[:, 0], idx[:, 1], idx[:, 2]] = True

    def mark_sphere(self, centre_W_m: np.ndarray, radius_m: float) -> None:
        """Mark a ball seen: where the vehicle is (its body fills it)."""
        r = np.arange(-radius_m, radius_m + 1e-9, self.cell_m / 2)
        g = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
        self.mark(np.asarray(centre_W_m, float) + g[np.linalg.norm(g, axis=1) <= radius_m])

    def observe(self, camera: DepthCamera, p_W_m: np.ndarray, q_WB: np.ndarray,
                points_W_m: np.ndarray) -> None:
        """Mark what one depth frame saw: every ray up to its depth, the return included."""
        p = np.asarray(p_W_m, float)
        depth = camera.depths(p, q_WB, points_W_m)                     # (P,)
        rays_W = camera.rays_B @ quat_to_rotmat(q_WB).T                # (P, 3)
        _mark_rays(self.seen_cells, self.origin_m, self.cell_m, p, rays_W, depth,
                   self.cell_m / 2)

    def seen(self, p_W_m: np.ndarray, radius_m: float = 0.0,
             free_ball: tuple[np.ndarray, float] | None = None,
             half_height_m: float | None = None) -> np.ndarray:
        """Whether points (n, 3) lie in seen cells (outside the area: unseen), (n,); with
        radius_m, whether their balls do (with half_height_m, a spheroid that reaches only
        that far up and down). Points in free_ball (centre (3,), radius), known free though
        maybe unseen (where the body is), count as seen.

        A ball is tested at its centre, 14 points on its sphere and a lattice of cell_m / 2
        inside it, so no cell it overlaps by more than a quarter cell goes untested. (As
        first built, the centre and the 14 sphere points only: a 0.4 m ball passed with an
        unseen pillar corner 0.29 m from its centre, between them, and a sensed Table II
        flight passed 0.06 m from that pillar, docs/notes.md.)"""
        p = np.ascontiguousarray(np.asarray(p_W_m, float).reshape(-1, 3))
        offsets = _ball_offsets(float(radius_m), self.cell_m,
                                float(radius_m if half_height_m is None else half_height_m))
        centre, r = (np.zeros(3), -1.0) if free_ball is None else \
            (np.asarray(free_ball[0], float), float(free_ball[1]))
        out = np.empty(len(p), np.bool_)
        _balls_seen(self.seen_cells, self.origin_m, self.cell_m, p, offsets, centre,
                    r + 1e-9, out)
        return out


@functools.lru_cache(maxsize=16)
def _ball_offsets(radius_m: float, cell_m: float, half_height_m: float) -> np.ndarray:
    """The test points of a spheroid (k, 3) about its centre, radius_m across and
    half_height_m up and down: the centre first, its axes and diagonals, then a lattice
    of cell_m / 2 inside it."""
    if radius_m <= 0:
        return np.zeros((1, 3))
    scale = np.array([radius_m, radius_m, max(half_height_m, 0.0)])
    step = cell_m / 2
    n = int(np.floor(scale.max() / step))
    r = np.arange(-n, n + 1) * step
    g = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
    inside = np.linalg.norm(g / np.maximum(scale, 1e-9), axis=1) <= 1.0 + 1e-9
    g = g[inside & np.any(g != 0.0, axis=1)]
    return np.ascontiguousarray(np.vstack([_BALL * scale, g]))


@njit(cache=True, nogil=True)
def _balls_seen(seen, origin, cell, pts, offsets, free_centre, free_r, out):
    """out[n]: every test point p[n] + offsets[k] is in a seen cell, or within free_r of
    free_centre (free_r < 0: no free ball)."""
    nx, ny, nz = seen.shape
    for n in range(pts.shape[0]):
        ok = True
        for k in range(offsets.shape[0]):
            x = pts[n, 0] + offsets[k, 0]
            y = pts[n, 1] + offsets[k, 1]
            z = pts[n, 2] + offsets[k, 2]
            i = int(math.floor((x - origin[0]) / cell))
            j = int(math.floor((y - origin[1]) / cell))
            m = int(math.floor((z - origin[2]) / cell))
            if 0 <= i < nx and 0 <= j < ny and 0 <= m < nz and seen[i, j, m]:
                continue
            if free_r >= 0.0 and (x - free_centre[0]) ** 2 + (y - free_centre[1]) ** 2 + \
                    (z - free_centre[2]) ** 2 <= free_r * free_r:
                continue
            ok = False
            break
        out[n] = ok


@njit(cache=True, nogil=True)
def _mark_rays(seen, origin, cell, p, rays, depth, step):
    """Mark the cells along each ray (P, 3) from p to its depth (P,), every step m."""
    nx, ny, nz = seen.shape
    for r in range(rays.shape[0]):
        n = int(depth[r] / step) + 1
        for k in range(n + 1):
            s = min(k * step, depth[r])
            i = int(math.floor((p[0] + rays[r, 0] * s - origin[0]) / cell))
            j = int(math.floor((p[1] + rays[r, 1] * s - origin[1]) / cell))
            m = int(math.floor((p[2] + rays[r, 2] * s - origin[2]) / cell))
            if 0 <= i < nx and 0 <= j < ny and 0 <= m < nz:
                seen[i, j, m] = True


_BALL = np.vstack([np.zeros(3), np.eye(3), -np.eye(3),
                   np.array([(i, j, k) for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)])
                   / np.sqrt(3.0)])                       # (15, 3): centre, axes, diagonals
