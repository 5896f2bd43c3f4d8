"""Unit quaternions (w, x, y, z; Hamilton product, q_AB maps B-vectors into A).

Functions here take numpy arrays with the quaternion on the last axis, shape (..., 4).
"""

from __future__ import annotations

import math

import numpy as np


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a (x) b, shapes (..., 4)."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, float), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, float), -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternion with non-negative w, shape (..., 4)."""
    q = np.asarray(q, float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0.0, -q, q)


def quat_to_rotmat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix R_AB of q_AB, shape (..., 3, 3)."""
    w, x, y, z = np.moveaxis(np.asarray(q, float), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], axis=-2)


def rotmat_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w >= 0) of a rotation matrix, shape (3, 3) -> (4,)."""
    R = np.asarray(R, float)
    tr = np.trace(R)
    if tr > 0.0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    return quat_normalize(np.array(q))


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """q (.) v: vector v (..., 3) rotated by q (..., 4)."""
    return np.einsum("...ij,...j->...i", quat_to_rotmat(q), np.asarray(v, float))


def quat_from_euler_zyx(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """q = Rz(yaw) Ry(pitch) Rx(roll) (radians), shape (4,)."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.array([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ])


def euler_zyx_from_quat(q: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in radians of q = Rz(yaw) Ry(pitch) Rx(roll)."""
    w, x, y, z = np.asarray(q, float)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return float(roll), float(pitch), float(yaw)


def thrust_to_attitude(a_W: np.ndarray, yaw: float) -> tuple[np.ndarray, float]:
    """Attitude q_WB whose body z points along the wanted specific force a_W (3,), with yaw.

    Returns (q_WB (4,), |a_W|). Standard differential-flatness construction (body z along
    the thrust, body x as close to the yaw heading as possible); scalar arithmetic, as it
    runs in every position-loop tick.
    """
    ax, ay, az = (float(c) for c in a_W)
    norm = math.sqrt(ax * ax + ay * ay + az * az)
    zx, zy, zz = (ax / norm, ay / norm, az / norm) if norm > 1e-6 else (0.0, 0.0, 1.0)
    cx, cy = math.cos(yaw), math.sin(yaw)
    # y_B = z_B x x_C with x_C = (cx, cy, 0)
    yx, yy, yz = -zz * cy, zz * cx, zx * cy - zy * cx
    n = math.sqrt(yx * yx + yy * yy + yz * yz)
    if n < 1e-6:
        yx, yy, yz, n = -cy, cx, 0.0, 1.0
    yx, yy, yz = yx / n, yy / n, yz / n
    # x_B = y_B x z_B
    xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx
    R = np.array([[xx, yx, zx], [xy, yy, zy], [xz, yz, zz]])
    return rotmat_to_quat(R), norm


def thrust_to_attitudes(a_W: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """thrust_to_attitude for many stages at once: a_W (n, 3), yaw (n,) -> q_WB (n, 4)."""
    a = np.asarray(a_W, float)
    yaw = np.asarray(yaw, float)
    norm = np.linalg.norm(a, axis=1, keepdims=True)
    z = np.where(norm > 1e-6, a / np.maximum(norm, 1e-12), [0.0, 0.0, 1.0])
    c = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], axis=1)
    y = np.cross(z, c)
    n = np.linalg.norm(y, axis=1, keepdims=True)
    y = np.where(n > 1e-6, y / np.maximum(n, 1e-12), np.stack([-c[:, 1], c[:, 0], c[:, 2]], 1))
    x = np.cross(y, z)
    R = np.stack([x, y, z], axis=2)                  # columns: body axes in the world
    return rotmats_to_quats(R)


def rotmats_to_quats(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (w >= 0) of rotation matrices (n, 3, 3) -> (n, 4) (Shepperd)."""
    R = np.asarray(R, float)
    d = np.stack([R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2], R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]], 1)
    best = np.argmax(d, axis=1)
    q = np.empty((len(R), 4))
    for case in range(4):
        m = best == case
        if not np.any(m):
            continue
        r = R[m]
        if case == 0:
            s = 2.0 * np.sqrt(1.0 + d[m, 0])
            q[m] = np.stack([0.25 * s, (r[:, 2, 1] - r[:, 1, 2]) / s,
                             (r[:, 0, 2] - r[:, 2, 0]) / s, (r[:, 1, 0] - r[:, 0, 1]) / s], 1)
        elif case == 1:
            s = 2.0 * np.sqrt(1.0 + r[:, 0, 0] - r[:, 1, 1] - r[:, 2, 2])
            q[m] = np.stack([(r[:, 2, 1] - r[:, 1, 2]) / s, 0.25 * s,
                             (r[:, 0, 1] + r[:, 1, 0]) / s, (r[:, 0, 2] + r[:, 2, 0]) / s], 1)
        elif case == 2:
            s = 2.0 * np.sqrt(1.0 + r[:, 1, 1] - r[:, 0, 0] - r[:, 2, 2])
            q[m] = np.stack([(r[:, 0, 2] - r[:, 2, 0]) / s, (r[:, 0, 1] + r[:, 1, 0]) / s,
                             0.25 * s, (r[:, 1, 2] + r[:, 2, 1]) / s], 1)
        else:
            s = 2.0 * np.sqrt(1.0 + r[:, 2, 2] - r[:, 0, 0] - r[:, 1, 1])
            q[m] = np.stack([(r[:, 1, 0] - r[:, 0, 1]) / s, (r[:, 0, 2] + r[:, 2, 0]) / s,
                             (r[:, 1, 2] + r[:, 2, 1]) / s, 0.25 * s], 1)
    return quat_normalize(q)
