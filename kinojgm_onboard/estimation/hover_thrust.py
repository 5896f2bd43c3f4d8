"""The flight controller's hover thrust, estimated in flight (after PX4's
mc_hover_thrust_estimator, a one-state Kalman filter).

The MPC commands a collective thrust per unit mass a_c; the flight controller takes a
normalised thrust 0..1. The scale between them, g / hover_thrust, is what a user knows
least well (battery voltage, props, payload all move it), and a wrong one is a steady
height error the MPC cannot remove. The accelerometer measures it: along body z the
specific force is the thrust's g T / T_hover plus what the disturbance lends there,
f_Bz = g T / T_hover + (R^T e_f)_z. Both the measurement and the commanded thrust are
low-passed alike, so the rotors' lag between them cancels to first order.

With the built-in force observer as the e_f source, the observer explains the same
residual as a disturbance, so the estimate learns little: it matters with an external
e_f (VID-Fusion's place), which does not see the thrust model.
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np

from kinojgm_onboard.config import G_MPS2, HOVER_THRUST_RANGE, EstimationSettings
from kinojgm_onboard.rotation import quat_to_rotmat

GATE_SIGMA = 3.0            # innovations beyond this many standard deviations are not used
MIN_THRUST = 0.04           # below this the vehicle is not flying on its thrust


class HoverThrustEstimator:
    """Zero-order Kalman filter on the normalised hover thrust."""

    def __init__(self, initial: float, settings: EstimationSettings) -> None:
        self.hover_thrust = float(initial)
        self.var = settings.hover_thrust_std ** 2
        self._q = settings.hover_thrust_drift_per_s ** 2
        self._r = settings.hover_thrust_accel_noise_mps2 ** 2
        self._tau = settings.hover_thrust_filter_s
        self._y: Optional[float] = None          # filtered thrust-only specific force
        self._t: Optional[float] = None          # filtered commanded thrust
        self._t_s: Optional[float] = None
        self.rejected = 0                        # innovations gated out

    def replace_first_guess(self, hover_thrust: float) -> bool:
        """A better first guess (the flight controller's own estimate), taken only while
        no IMU sample has been folded in: True if taken."""
        if self._t_s is not None:
            return False
        self.hover_thrust = float(hover_thrust)
        return True

    def update(self, t_s: float, f_B_mps2: np.ndarray, q_WB: np.ndarray, thrust_cmd: float,
               e_f_W_mps2: np.ndarray) -> float:
        """Fold in one IMU sample while flying: f_B (3,) FLU specific force, q_WB (4,), the
        normalised thrust being commanded, the disturbance e_f (3,) ENU. Returns the
        estimate."""
        f_B, e_f = np.asarray(f_B_mps2, float), np.asarray(e_f_W_mps2, float)
        if not (np.all(np.isfinite(f_B)) and np.all(np.isfinite(e_f)) and
                math.isfinite(thrust_cmd)):
            return self.hover_thrust
        y = float(f_B[2] - (quat_to_rotmat(q_WB).T @ e_f)[2])
        if self._t_s is None or t_s <= self._t_s or t_s - self._t_s > 1.0:
            self._y, self._t, self._t_s = y, float(thrust_cmd), t_s
            return self.hover_thrust
        dt = t_s - self._t_s
        alpha = 1.0 - math.exp(-dt / self._tau)
        self._y += alpha * (y - self._y)
        self._t += alpha * (float(thrust_cmd) - self._t)
        self._t_s = t_s
        self.var += self._q * dt
        if self._t < MIN_THRUST:
            return self.hover_thrust
        h = self.hover_thrust
        predicted = G_MPS2 * self._t / h
        H = -G_MPS2 * self._t / (h * h)
        S = H * H * self.var + self._r
        innovation = self._y - predicted
        if innovation * innovation > GATE_SIGMA ** 2 * S:
            self.rejected += 1
            return h
        gain = self.var * H / S
        self.hover_thrust = min(max(h + gain * innovation, HOVER_THRUST_RANGE[0]),
                                HOVER_THRUST_RANGE[1])
        self.var = max((1.0 - gain * H) * self.var, 1e-8)
        return self.hover_thrust
