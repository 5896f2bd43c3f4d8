"""The body-centred sliding window of Section III-A (after FASTER and Fast-Planner).

A VoxelMap of fixed shape whose origin follows the vehicle in whole voxels: when the
vehicle has moved more than ``recentre_m`` from the window centre, the grid is shifted
and what leaves the window is dropped, so drift in the state estimate cannot pile up
stale obstacles far behind. Depth clouds are fused in world coordinates.
"""

from __future__ import annotations

import numpy as np

from kinojgm_onboard.mapping.voxel_map import VoxelMap


class SlidingVoxelMap:
    """A window of ``size_m`` centred on the vehicle (z fixed: the floor to the ceiling)."""

    def __init__(self, size_m, resolution_m: float, z_range_m=(0.0, 5.0),
                 recentre_m: float = 1.0) -> None:
        size = np.array([size_m[0], size_m[1], z_range_m[1] - z_range_m[0]], float)
        self.map = VoxelMap.empty(np.array([-size[0] / 2, -size[1] / 2, z_range_m[0]]), size,
                                  resolution_m, walls=False)  # beyond the window: unknown
        self.recentre_m = recentre_m

    @property
    def centre_m(self) -> np.ndarray:
        return self.map.origin_m + self.map.size_m / 2

    def recentre(self, p_W_m: np.ndarray) -> bool:
        """Follow the vehicle at p (3,) in x and y; returns whether the window moved."""
        offset = np.asarray(p_W_m, float)[:2] - self.centre_m[:2]
        if np.max(np.abs(offset)) < self.recentre_m:
            return False
        shift = np.round(offset / self.map.resolution_m).astype(int)   # voxels
        occ = self.map.occupied
        moved = np.zeros_like(occ)
        nx, ny = occ.shape[:2]
        sx, sy = shift
        # new[i, j] = old[i + sx, j + sy] where that exists; the rest is unknown (free)
        src_x = slice(max(sx, 0), nx + min(sx, 0))
        dst_x = slice(max(-sx, 0), nx + min(-sx, 0))
        src_y = slice(max(sy, 0), ny + min(sy, 0))
        dst_y = slice(max(-sy, 0), ny + min(-sy, 0))
        if abs(sx) < nx and abs(sy) < ny:
            moved[dst_x, dst_y] = occ[src_x, src_y]
        self.map.occupied = moved
        self.map.origin_m = self.map.origin_m + np.array([sx, sy, 0]) * self.map.resolution_m
        self.map._esdf = None
        return True

    def insert_cloud(self, points_W_m: np.ndarray) -> int:
        """Fuse a depth cloud (K, 3) world points; returns how many fell in the window."""
        return self.map.add_points(points_W_m)
