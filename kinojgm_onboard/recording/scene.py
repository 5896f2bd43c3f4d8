"""Foxglove's well-known messages for what the service knows: the vehicle's pose, the
routes (global / whole / safe / committed) and the MPC's predicted horizon, the safe
corridor's polyhedra, the prior map's pillars and the depth clouds. Pure functions of
arrays; frames are ENU ("world") and FLU ("base_link"), positions in metres.
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np
from foxglove.messages import (Color, CubePrimitive, FrameTransform, LinePrimitive,
                               LinePrimitiveLineType, PackedElementField,
                               PackedElementFieldNumericType, Point3, PointCloud, Pose,
                               PoseInFrame, Quaternion, SceneEntity, SceneUpdate, Timestamp,
                               TriangleListPrimitive, Vector3)

WORLD, BODY = "world", "base_link"

# route name -> (r, g, b, a, line width m)
ROUTE_STYLE = {
    "global": (0.55, 0.55, 0.55, 1.0, 0.04),
    "whole": (0.2, 0.5, 1.0, 1.0, 0.05),
    "safe": (0.1, 0.8, 0.3, 1.0, 0.06),
    "committed": (1.0, 0.6, 0.0, 1.0, 0.08),
    "horizon": (0.9, 0.1, 0.6, 1.0, 0.05),
}


def stamp(t_ns: int) -> Timestamp:
    return Timestamp(sec=int(t_ns // 1_000_000_000), nsec=int(t_ns % 1_000_000_000))


def _pose(p=(0.0, 0.0, 0.0), q_wxyz=(1.0, 0.0, 0.0, 0.0)) -> Pose:
    return Pose(position=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                orientation=Quaternion(w=float(q_wxyz[0]), x=float(q_wxyz[1]),
                                       y=float(q_wxyz[2]), z=float(q_wxyz[3])))


def _points(p: np.ndarray) -> list:
    return [Point3(x=float(a), y=float(b), z=float(c)) for a, b, c in np.asarray(p, float)]


def body_transform(t_ns: int, x: np.ndarray) -> FrameTransform:
    """world -> base_link from the state x (13,) (p, v, q_WB w-first, w_B)."""
    return FrameTransform(timestamp=stamp(t_ns), parent_frame_id=WORLD, child_frame_id=BODY,
                          translation=Vector3(x=float(x[0]), y=float(x[1]), z=float(x[2])),
                          rotation=Quaternion(w=float(x[6]), x=float(x[7]), y=float(x[8]),
                                              z=float(x[9])))


def body_pose(t_ns: int, x: np.ndarray) -> PoseInFrame:
    return PoseInFrame(timestamp=stamp(t_ns), frame_id=WORLD, pose=_pose(x[0:3], x[6:10]))


def route_entity(t_ns: int, name: str, p_W_m: np.ndarray) -> SceneEntity:
    """One route (n, 3) as a line strip, styled by its name (ROUTE_STYLE)."""
    r, g, b, a, width = ROUTE_STYLE[name]
    line = LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=_pose(), thickness=width,
                         scale_invariant=False, points=_points(p_W_m),
                         color=Color(r=r, g=g, b=b, a=a))
    return SceneEntity(timestamp=stamp(t_ns), frame_id=WORLD, id=f"route/{name}", lines=[line])


def routes_update(t_ns: int, routes: dict[str, Optional[np.ndarray]]) -> SceneUpdate:
    return SceneUpdate(entities=[route_entity(t_ns, name, p) for name, p in routes.items()
                                 if p is not None and len(p) >= 2])


def polyhedron_triangles(A: np.ndarray, b: np.ndarray, inside: np.ndarray
                         ) -> Optional[np.ndarray]:
    """The surface of {p : A p <= b} as triangles (T, 3, 3), from a point strictly inside
    it (a corridor polyhedron's seed segment's midpoint); None when that point is not
    inside or the set is unbounded (scipy's Qhull: half-space intersection, then hull)."""
    from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError
    A, b = np.asarray(A, float), np.asarray(b, float)
    if not np.all(A @ inside < b - 1e-9):
        return None
    try:
        with np.errstate(divide="ignore", invalid="ignore"):   # unbounded: inf vertices
            verts = HalfspaceIntersection(np.c_[A, -b], np.asarray(inside, float)).intersections
        if not np.all(np.isfinite(verts)):
            return None
        hull = ConvexHull(verts)
    except QhullError:
        return None
    return verts[hull.simplices]


def corridor_update(t_ns: int, polyhedra: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]]
                    ) -> SceneUpdate:
    """The safe corridor: one translucent entity per polyhedron (A (K, 3), b (K,), a point
    inside (3,))."""
    entities = []
    for i, (A, b, inside) in enumerate(polyhedra):
        tri = polyhedron_triangles(A, b, inside)
        if tri is None:
            continue
        prim = TriangleListPrimitive(pose=_pose(), points=_points(tri.reshape(-1, 3)),
                                     color=Color(r=0.1, g=0.8, b=0.3, a=0.12))
        entities.append(SceneEntity(timestamp=stamp(t_ns), frame_id=WORLD,
                                    id=f"corridor/{i}", triangles=[prim]))
    return SceneUpdate(entities=entities)


def boxes_update(t_ns: int, boxes: np.ndarray) -> SceneUpdate:
    """Obstacles as boxes (n, 6) = min corner, max corner (the prior map's format)."""
    cubes = []
    for box in np.asarray(boxes, float).reshape(-1, 6):
        lo, hi = box[0:3], box[3:6]
        cubes.append(CubePrimitive(pose=_pose(0.5 * (lo + hi)),
                                   size=Vector3(x=float(hi[0] - lo[0]), y=float(hi[1] - lo[1]),
                                                z=float(hi[2] - lo[2])),
                                   color=Color(r=0.45, g=0.35, b=0.25, a=0.9)))
    return SceneUpdate(entities=[SceneEntity(timestamp=stamp(t_ns), frame_id=WORLD,
                                             id="map/prior", cubes=cubes)])


_XYZ = [PackedElementField(name=n, offset=4 * i, type=PackedElementFieldNumericType.Float32)
        for i, n in enumerate("xyz")]


def point_cloud(t_ns: int, points_W_m: np.ndarray) -> PointCloud:
    """Depth returns (K, 3) in the world frame, packed float32."""
    data = np.ascontiguousarray(np.asarray(points_W_m, np.float32).reshape(-1, 3)).tobytes()
    return PointCloud(timestamp=stamp(t_ns), frame_id=WORLD, pose=_pose(), point_stride=12,
                      fields=_XYZ, data=data)
