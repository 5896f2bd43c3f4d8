"""A voxel occupancy grid with a Euclidean distance field, for the planners' collision queries.

Occupied voxels come from boxes (world files, the benchmarks) or from depth points. The
distance field (ESDF) is the distance from each voxel centre to the nearest occupied
voxel centre, with the floor and the ceiling counted as occupied, and the side walls too
when ``walls`` is set (a whole known map, not a sliding window), so routes keep their
clearance inside the map. :meth:`VoxelMap.clearance` turns it into
a *lower bound* on the true distance to an obstacle surface by subtracting the grid's
worst-case error (res * sqrt(3): half a voxel diagonal at the query and at the obstacle),
so a check ``clearance >= r`` on the map is a check against the true geometry.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np
from scipy import ndimage

from kinojgm_onboard.mapping.esdf_update import lower_around


@dataclass
class VoxelMap:
    """Occupancy (nx, ny, nz) over [origin_m, origin_m + shape * resolution_m)."""

    origin_m: np.ndarray                 # (3,) min corner
    resolution_m: float
    occupied: np.ndarray                 # (nx, ny, nz) bool
    walls: bool = True                   # the side faces count as obstacles
    esdf_cap_m: Optional[float] = None   # cap the field here; points then update it in place
    _esdf: Optional[np.ndarray] = field(default=None, repr=False)
    _full_height: Optional[float] = field(default=None, repr=False)

    @classmethod
    def empty(cls, origin_m, size_m, resolution_m: float, walls: bool = True,
              ceiling_m: Optional[float] = None) -> "VoxelMap":
        """An empty map of the box origin_m + [0, size_m), cut at height ceiling_m (a
        virtual ceiling: the map's top face, which routes keep their clearance from)."""
        size = np.array(size_m, float)
        if ceiling_m is not None:
            size[2] = min(size[2], ceiling_m - float(origin_m[2]))
        shape = np.maximum(1, np.round(size / resolution_m).astype(int))
        return cls(np.asarray(origin_m, float), float(resolution_m), np.zeros(shape, bool),
                   walls)

    @classmethod
    def from_boxes(cls, boxes: np.ndarray, origin_m, size_m, resolution_m: float,
                   ceiling_m: Optional[float] = None) -> "VoxelMap":
        """Mark every voxel whose centre lies inside one of the boxes (M, 6: min, max)."""
        m = cls.empty(origin_m, size_m, resolution_m, ceiling_m=ceiling_m)
        m.add_boxes(boxes)
        return m

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.occupied.shape)  # type: ignore[return-value]

    @property
    def size_m(self) -> np.ndarray:
        return np.asarray(self.occupied.shape) * self.resolution_m

    @property
    def error_m(self) -> float:
        """Worst-case gap between the ESDF and the true distance to the obstacles."""
        return self.resolution_m * np.sqrt(3.0)

    def add_boxes(self, boxes: np.ndarray) -> None:
        res = self.resolution_m
        for b in np.asarray(boxes, float).reshape(-1, 6):
            lo = np.ceil((b[:3] - self.origin_m) / res - 0.5).astype(int)
            hi = np.floor((b[3:] - self.origin_m) / res - 0.5).astype(int) + 1
            lo = np.clip(lo, 0, self.shape)
            hi = np.clip(hi, 0, self.shape)
            if np.all(hi > lo):
                self.occupied[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = True
        self._esdf = self._full_height = None

    def add_cylinders(self, cylinders: np.ndarray) -> None:
        """Mark every voxel whose centre lies inside one of the upright cylinders (C, 5:
        centre x, y, radius, bottom z, top z)."""
        res = self.resolution_m
        centres = [self.origin_m[d] + (np.arange(self.shape[d]) + 0.5) * res for d in range(3)]
        for cx, cy, r, z0, z1 in np.asarray(cylinders, float).reshape(-1, 5):
            i = np.flatnonzero(np.abs(centres[0] - cx) <= r)
            j = np.flatnonzero(np.abs(centres[1] - cy) <= r)
            k = np.flatnonzero((centres[2] >= z0) & (centres[2] <= z1))
            if not (len(i) and len(j) and len(k)):
                continue
            inside = (centres[0][i, None] - cx) ** 2 + (centres[1][None, j] - cy) ** 2 <= r * r
            block = self.occupied[i[0]:i[-1] + 1, j[0]:j[-1] + 1, k[0]:k[-1] + 1]
            block |= inside[:, :, None]
        self._esdf = self._full_height = None

    def add_points(self, points_W_m: np.ndarray) -> int:
        """Mark the voxels of points (K, 3) occupied (non-finite and outside points are
        skipped); returns how many voxels became occupied. With ``esdf_cap_m`` the distance
        field is updated around the new voxels instead of being recomputed."""
        pts = np.asarray(points_W_m, float).reshape(-1, 3)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        idx = np.floor((pts - self.origin_m) / self.resolution_m).astype(np.int64)
        inside = np.all((idx >= 0) & (idx < self.shape), axis=1)
        idx = idx[inside]
        if len(idx):
            idx = np.unique(idx, axis=0)
            idx = idx[~self.occupied[idx[:, 0], idx[:, 1], idx[:, 2]]]
        if len(idx):
            self.occupied[idx[:, 0], idx[:, 1], idx[:, 2]] = True
            self._full_height = None
            if self.esdf_cap_m is not None and self._esdf is not None:
                lower_around(self._esdf, idx, self.resolution_m, self.esdf_cap_m)
            else:
                self._esdf = None
        return int(len(idx))

    def esdf(self) -> np.ndarray:
        """Distance (m) from each voxel centre to the nearest occupied centre or map face."""
        if self._esdf is None:
            w = 1 if self.walls else 0
            nx, ny, nz = self.shape
            padded = np.zeros((nx + 2 * w, ny + 2 * w, nz + 2), bool)
            padded[w:w + nx, w:w + ny, 1:-1] = ~self.occupied
            d = ndimage.distance_transform_edt(padded, sampling=self.resolution_m)
            d = d[w:w + nx, w:w + ny, 1:-1]
            if self.esdf_cap_m is not None:
                d = np.minimum(d, self.esdf_cap_m)
            self._esdf = np.ascontiguousarray(d, dtype=np.float32)
        return self._esdf

    def full_height_fraction(self) -> float:
        """Of the map's columns (x, y) with an occupied voxel, the fraction occupied from
        floor to ceiling: 1 in a pillar forest, near 0 among floating blocks (1 in an empty
        map). Kept until the occupancy changes."""
        if self._full_height is None:
            some = np.count_nonzero(self.occupied.any(axis=2))
            self._full_height = 1.0 if some == 0 else \
                float(np.count_nonzero(self.occupied.all(axis=2))) / some
        return self._full_height

    def index(self, p_W_m: np.ndarray) -> np.ndarray:
        """Voxel indices (..., 3) of points (..., 3); may lie outside the map."""
        return np.floor((np.asarray(p_W_m, float) - self.origin_m) / self.resolution_m).astype(
            np.int64)

    def inside(self, p_W_m: np.ndarray) -> np.ndarray:
        """Whether points (..., 3) lie in the map, shape (...)."""
        idx = self.index(p_W_m)
        return np.all((idx >= 0) & (idx < np.asarray(self.shape)), axis=-1)

    def clearance(self, p_W_m: np.ndarray) -> np.ndarray:
        """A lower bound on the distance from points (..., 3) to any obstacle (m).

        Points outside the map get -inf: the planners never leave it.
        """
        esdf = self.esdf()
        idx = self.index(p_W_m)
        shape = np.asarray(self.shape)
        ok = np.all((idx >= 0) & (idx < shape), axis=-1)
        safe = np.where(ok[..., None], idx, 0)
        d = esdf[safe[..., 0], safe[..., 1], safe[..., 2]].astype(float) - self.error_m
        return np.where(ok, d, -np.inf)
