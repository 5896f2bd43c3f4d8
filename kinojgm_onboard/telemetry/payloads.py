"""Zenoh payload layouts, pure encode/decode (documented in docs/interfaces.md, "Zenoh keys").

Point clouds (``kinojgm/<vehicle>/sensing/points``), little-endian binary::

    offset size  field
    0      4     magic b"KJPC"
    4      2     version (uint16) = 1
    6      2     flags (uint16) = 0
    8      8     t_s (float64), the sender's clock
    16     12    sensor position p_W_m, ENU (3 x float32)
    28     16    sensor attitude q_WB w, x, y, z, ENU/FLU (4 x float32)
    44     4     n, the number of points (uint32)
    48     12 n  points x, y, z in the world frame, ENU metres (n x 3 float32)

Force estimates (``kinojgm/<vehicle>/estimation/force``), UTF-8 JSON::

    {"t_s": 12.3, "e_f_W_mps2": [0.0, 2.0, 0.0], "frame": "ENU", "source": "sitl"}

e_f is the aerodynamic disturbance as a specific force (m/s^2, the paper's units).

Goals (``kinojgm/<vehicle>/cmd/goal``), UTF-8 JSON: ``{"p_W_m": [18.0, 0.0, 1.0]}``
(ENU metres; ``"frame"`` may say "ENU"). Landing (``kinojgm/<vehicle>/cmd/land``): any
payload. Telemetry streams are JSON objects (see telemetry/publisher.py and docs/interfaces.md).

Every put says what it carries in its zenoh Encoding: ``application/json`` for the JSON
payloads, ``POINTS_ENCODING`` for clouds. Every JSON object we write has ``"schema":
SCHEMA``; a reader takes an object without one (a hand-written goal) as schema 1, and
refuses a newer one rather than guess at its fields.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass

import numpy as np

POINTS_MAGIC = b"KJPC"
POINTS_VERSION = 1
_POINTS_HEADER = struct.Struct("<4sHHd3f4fI")
SCHEMA = 1                     # the JSON payloads' layout version ("schema" field)
JSON_ENCODING = "application/json"
POINTS_ENCODING = "application/x-kinojgm-points;v=1"   # the KJPC layout above
MAX_JSON_BYTES = 4096          # a goal or a force estimate is well under 200 bytes
DEFAULT_MAX_POINTS = 4096      # a cloud with more points is decimated to about this many
_JSON_ERRORS = (ValueError, KeyError, TypeError, AttributeError, OverflowError,
                RecursionError)


class PayloadError(ValueError):
    """A zenoh payload that does not follow its documented layout."""


@dataclass(frozen=True)
class PointCloud:
    """Depth points in the world frame with the sensor pose they were seen from."""

    t_s: float
    p_W_m: np.ndarray        # (3,)
    q_WB: np.ndarray         # (4,)
    points_W_m: np.ndarray   # (n, 3) float32


@dataclass(frozen=True)
class ForceEstimate:
    """An external force estimate (VID-Fusion's output in the paper)."""

    t_s: float
    e_f_W_mps2: np.ndarray   # (3,)
    source: str


def encode_points(cloud: PointCloud) -> bytes:
    pts = np.ascontiguousarray(cloud.points_W_m, dtype="<f4").reshape(-1, 3)
    head = _POINTS_HEADER.pack(POINTS_MAGIC, POINTS_VERSION, 0, float(cloud.t_s),
                               *map(float, cloud.p_W_m), *map(float, cloud.q_WB), len(pts))
    return head + pts.tobytes()


def decode_points(data: bytes, max_points: int = DEFAULT_MAX_POINTS) -> PointCloud:
    """A cloud with its non-finite points dropped and, past ``max_points``, every k-th
    point kept (a 640 x 480 frame must not stall the control thread); raises PayloadError
    on a bad layout or a sensor pose that is not finite or not a unit quaternion."""
    if len(data) < _POINTS_HEADER.size:
        raise PayloadError(f"point cloud of {len(data)} bytes is shorter than its header")
    magic, version, _flags, t_s, *rest = _POINTS_HEADER.unpack_from(data)
    if magic != POINTS_MAGIC or version != POINTS_VERSION:
        raise PayloadError(f"not a version-{POINTS_VERSION} point cloud (magic {magic!r})")
    p, q, n = rest[0:3], rest[3:7], rest[7]
    if len(data) != _POINTS_HEADER.size + 12 * n:
        raise PayloadError(f"point cloud says {n} points but carries {len(data)} bytes")
    if not (math.isfinite(t_s) and np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
        raise PayloadError("point cloud header has non-finite values")
    q = np.array(q, float)
    if abs(np.linalg.norm(q) - 1.0) > 0.05:
        raise PayloadError(f"point cloud attitude {q.round(3).tolist()} is not a unit quaternion")
    pts = np.frombuffer(data, dtype="<f4", offset=_POINTS_HEADER.size).reshape(n, 3)
    if n > max_points:
        pts = pts[::-(-n // max_points)]
    pts = pts[np.isfinite(pts).all(axis=1)]
    return PointCloud(t_s, np.array(p), q / np.linalg.norm(q), pts)


def encode_force(est: ForceEstimate) -> bytes:
    return json.dumps({"schema": SCHEMA, "t_s": est.t_s,
                       "e_f_W_mps2": [float(v) for v in est.e_f_W_mps2],
                       "frame": "ENU", "source": est.source}).encode()


def _json(data: bytes, what: str):
    if len(data) > MAX_JSON_BYTES:
        raise PayloadError(f"{what} of {len(data)} bytes is longer than {MAX_JSON_BYTES}")
    obj = json.loads(data)
    schema = obj.get("schema", 1) if isinstance(obj, dict) else 1
    if isinstance(schema, bool) or not isinstance(schema, (int, float)) or \
            not 1 <= schema <= SCHEMA or schema != int(schema):
        raise PayloadError(f"{what} has schema {schema!r}; this service reads schema "
                           f"1..{SCHEMA}")
    return obj


def decode_force(data: bytes) -> ForceEstimate:
    try:
        obj = _json(data, "force estimate")
        t_s = float(obj["t_s"])
        e_f = np.array([float(v) for v in obj["e_f_W_mps2"]])
        frame = obj.get("frame", "ENU")
        source = str(obj.get("source", "unknown"))[:64]
    except _JSON_ERRORS as exc:
        raise PayloadError(f"bad force estimate: {exc}") from exc
    if e_f.shape != (3,) or not np.all(np.isfinite(e_f)) or not math.isfinite(t_s):
        raise PayloadError("force estimate must carry a finite 3-vector and time")
    if frame != "ENU":
        raise PayloadError(f"force estimate frame {frame!r} is not ENU")
    return ForceEstimate(t_s, e_f, source)


def decode_goal(data: bytes) -> np.ndarray:
    """A goal position (3,) ENU from its JSON payload."""
    try:
        obj = _json(data, "goal")
        p = np.array([float(v) for v in obj["p_W_m"]])
        frame = obj.get("frame", "ENU")
    except _JSON_ERRORS as exc:
        raise PayloadError(f"bad goal: {exc}") from exc
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise PayloadError("a goal is a finite 3-vector p_W_m")
    if frame != "ENU":
        raise PayloadError(f"goal frame {frame!r} is not ENU")
    return p


def encode_goal(p_W_m) -> bytes:
    return json.dumps({"schema": SCHEMA, "p_W_m": [float(v) for v in p_W_m],
                       "frame": "ENU"}).encode()
