"""Incremental distance-field update for newly occupied voxels (numba, cached on disk).

Adding an obstacle can only shrink distances, and only within the field's cap, so each
new voxel lowers the field in the ball of radius ``cap`` around it: exact Euclidean
distances between voxel centres, as the full transform gives, below the cap. The cost is
proportional to the new voxels, not the map, so a depth frame folds in at sensor rate
where the full transform of a mission-sized map takes seconds.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def lower_around(esdf: np.ndarray, new_idx: np.ndarray, resolution_m: float,
                 cap_m: float) -> None:
    """esdf (nx, ny, nz) float32 in place; new_idx (K, 3) int64 newly occupied voxels."""
    nx, ny, nz = esdf.shape
    r = int(math.ceil(cap_m / resolution_m))
    for n in range(new_idx.shape[0]):
        ci, cj, ck = new_idx[n, 0], new_idx[n, 1], new_idx[n, 2]
        for i in range(max(ci - r, 0), min(ci + r + 1, nx)):
            di2 = (i - ci) * (i - ci)
            for j in range(max(cj - r, 0), min(cj + r + 1, ny)):
                dij2 = di2 + (j - cj) * (j - cj)
                if dij2 > r * r:
                    continue
                for k in range(max(ck - r, 0), min(ck + r + 1, nz)):
                    d = resolution_m * math.sqrt(dij2 + (k - ck) * (k - ck))
                    if d < esdf[i, j, k]:
                        esdf[i, j, k] = d
