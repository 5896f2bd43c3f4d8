"""A simulated depth camera: obstacle surface points by ray casting against the world's boxes.

The camera sits at the body origin looking along body x (FLU). Each frame casts a fixed
grid of rays over the field of view and returns the nearest box hit of each ray within
range, in the world frame (ENU). The ground is not an obstacle and is not returned.
"""

from __future__ import annotations

import numpy as np

from kinojgm_onboard.mapping.observed_space import DepthCamera
from kinojgm_onboard.rotation import quat_to_rotmat
from sitl.config import SensorSettings
from sitl.world import World


class DepthSensor:
    """Ray-casts ``pixels`` rays over ``fov_deg`` against a World."""

    def __init__(self, settings: SensorSettings, world: World) -> None:
        self.settings = settings
        self.world = world
        # the service's camera model, so that it knows which rays returned nothing
        self.camera = DepthCamera(settings.fov_deg, settings.pixels, settings.range_m)
        self.rays_B = self.camera.rays_B   # (P, 3) unit rays in FLU

    def scan(self, p_W_m: np.ndarray, q_WB: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Surface points (K, 3) seen from pose (p_W_m (3,), q_WB (4,))."""
        s = self.settings
        boxes = self.world.boxes_near(p_W_m, s.range_m)
        if len(boxes) == 0:
            return np.zeros((0, 3))
        R = quat_to_rotmat(q_WB)
        # Cull boxes wholly behind the camera plane.
        centre = 0.5 * (boxes[:, 0:3] + boxes[:, 3:6]) - p_W_m
        half_diag = 0.5 * np.linalg.norm(boxes[:, 3:6] - boxes[:, 0:3], axis=1)
        boxes = boxes[centre @ R[:, 0] > -half_diag]
        if len(boxes) == 0:
            return np.zeros((0, 3))
        d = self.rays_B @ R.T                                          # (P, 3) world rays
        d = np.where(np.abs(d) < 1e-12, 1e-12, d)
        inv = 1.0 / d
        # Slab test per axis on (P, L) arrays (faster than reducing a trailing axis of 3).
        t_near = np.full((len(d), len(boxes)), -np.inf)
        t_far = np.full((len(d), len(boxes)), np.inf)
        for k in range(3):
            a = np.outer(inv[:, k], boxes[:, k] - p_W_m[k])
            b = np.outer(inv[:, k], boxes[:, k + 3] - p_W_m[k])
            np.maximum(t_near, np.minimum(a, b), out=t_near)
            np.minimum(t_far, np.maximum(a, b), out=t_far)
        hit = (t_far >= t_near) & (t_near > 0.0) & (t_near <= s.range_m)
        t = np.where(hit, t_near, np.inf).min(axis=1)                  # (P,)
        seen = np.isfinite(t)
        t = t[seen]
        if s.noise_m > 0:
            t = t + rng.normal(0.0, s.noise_m, t.shape)
        return p_W_m + d[seen] * t[:, None]
