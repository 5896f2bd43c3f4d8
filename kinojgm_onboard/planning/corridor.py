"""Safe flight corridors: convex polyhedra along a route (Liu et al. 2017, DecompUtil-style).

For each segment p1 -> p2 of a polyline:
1. find_ellipsoid: an ellipsoid with the segment as its major axis (semi-axis L/2) whose
   two equal minor axes shrink until no obstacle point lies inside;
2. find_polyhedron: repeatedly take the obstacle point nearest to the ellipsoid (in its
   metric), add the plane tangent to the scaled ellipsoid there, and drop every point
   beyond it, until no point is left; a bounding box of half-size ``bbox_m`` around the
   segment closes the polyhedron.
The result is {p : A p <= b} with unit-norm rows, containing the segment and excluding
every occupied voxel centre near it. :meth:`Polyhedron.shrunk` pulls each plane in by up
to the vehicle radius (never past the segment), which is what the MPC constrains to.
(DecompUtil runs a second pass to shrink the two minor axes separately; we keep them equal.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kinojgm_onboard.mapping.voxel_map import VoxelMap


@dataclass(frozen=True)
class Polyhedron:
    """{p : A p <= b}, A (K, 3) with unit rows, b (K,), built around segment p1 -> p2."""

    A: np.ndarray
    b: np.ndarray
    p1: np.ndarray
    p2: np.ndarray

    def contains(self, p: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """Whether points (..., 3) satisfy every inequality."""
        return np.all(np.asarray(p) @ self.A.T <= self.b + tol, axis=-1)

    def shrunk(self, radius_m: float) -> "Polyhedron":
        """Each plane moved inward by radius_m, but never past the segment's end points."""
        slack = self.b - np.maximum(self.A @ self.p1, self.A @ self.p2)   # >= 0
        return Polyhedron(self.A, self.b - np.minimum(radius_m, slack), self.p1, self.p2)


def obstacle_points(vmap: VoxelMap, p1: np.ndarray, p2: np.ndarray, bbox_m: float) -> np.ndarray:
    """Centres of occupied voxels in the segment's box dilated by bbox_m, shape (K, 3)."""
    lo = vmap.index(np.minimum(p1, p2) - bbox_m)
    hi = vmap.index(np.maximum(p1, p2) + bbox_m) + 1
    lo = np.clip(lo, 0, vmap.shape)
    hi = np.clip(hi, 0, vmap.shape)
    # a private copy: the service's map gains voxels on another thread, and argwhere
    # counts the true voxels before it writes them (a count that changes in between
    # overruns its buffer)
    sub = vmap.occupied[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]].copy()
    idx = np.argwhere(sub) + lo
    return vmap.origin_m + (idx + 0.5) * vmap.resolution_m


def _segment_frame(p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
    d = p2 - p1
    n = np.linalg.norm(d)
    d = d / n if n > 1e-9 else np.array([1.0, 0.0, 0.0])
    helper = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(d, helper)
    e1 /= np.linalg.norm(e1)
    return np.stack([d, e1, np.cross(d, e1)])       # rows: the segment frame's axes


def find_ellipsoid(p1: np.ndarray, p2: np.ndarray, obstacles: np.ndarray,
                   max_minor_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centre (3,), rotation R (3, 3) rows = axes, semi-axes (3,)) of the empty ellipsoid."""
    c = 0.5 * (p1 + p2)
    R = _segment_frame(p1, p2)
    a = max(0.5 * np.linalg.norm(p2 - p1), 1e-3)
    b = max_minor_m
    if len(obstacles):
        q = (obstacles - c) @ R.T                       # segment-frame coordinates
        inside_x = np.abs(q[:, 0]) < a
        if np.any(inside_x):
            need = np.sqrt((q[inside_x, 1] ** 2 + q[inside_x, 2] ** 2) /
                           np.maximum(1.0 - (q[inside_x, 0] / a) ** 2, 1e-12))
            b = max(min(b, float(need.min())), 1e-3)
    return c, R, np.array([a, b, b])


def find_polyhedron(p1: np.ndarray, p2: np.ndarray, obstacles: np.ndarray,
                    bbox_m: float) -> Polyhedron:
    c, R, axes = find_ellipsoid(p1, p2, obstacles, bbox_m)
    # E = R^T diag(axes) : maps the unit ball to the ellipsoid; E^-1 its metric
    E_inv = np.diag(1.0 / axes) @ R
    rows, rhs = [], []
    pts = obstacles
    while len(pts):
        y = (pts - c) @ E_inv.T
        k = int(np.argmin(np.einsum("ij,ij->i", y, y)))
        q = pts[k]
        n = E_inv.T @ (E_inv @ (q - c))                 # gradient of the quadratic form at q
        n /= np.linalg.norm(n)
        rows.append(n)
        rhs.append(float(n @ q))
        keep = pts @ n < rhs[-1] - 1e-9
        keep[k] = False
        pts = pts[keep]
    lo = np.minimum(p1, p2) - bbox_m
    hi = np.maximum(p1, p2) + bbox_m
    for axis in range(3):
        e = np.zeros(3)
        e[axis] = 1.0
        rows += [e, -e]
        rhs += [hi[axis], -lo[axis]]
    return Polyhedron(np.array(rows), np.array(rhs), p1.copy(), p2.copy())


def safe_corridor(vmap: VoxelMap, polyline: np.ndarray, bbox_m: float = 1.5) -> list[Polyhedron]:
    """One polyhedron per segment of a polyline (M, 3)."""
    out = []
    for p1, p2 in zip(polyline[:-1], polyline[1:]):
        obs = obstacle_points(vmap, p1, p2, bbox_m)
        out.append(find_polyhedron(p1, p2, obs, bbox_m))
    return out
