"""The built-in force observer: e_f from the IMU and the commanded thrust (Eq. 1 and 2).

Eq. 1 gives the acceleration the model expects, a = R T/m e_z + g + e_f. The IMU measures
the specific force f_B = R^T (a - g), so e_f = R (f_B - T/m e_z): whatever the thrust does
not explain. A first-order low-pass filter (time constant tau) removes vibration and the
rotor lag between commanded and produced thrust. Used when no external estimate arrives.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from kinojgm_onboard.config import EstimationSettings, VehicleParams
from kinojgm_onboard.rotation import quat_to_rotmat


class ForceObserver:
    """Filtered residual between measured and modelled acceleration (ENU, m/s^2)."""

    def __init__(self, vehicle: VehicleParams, settings: EstimationSettings) -> None:
        self.thrust_to_acc = 4.0 * vehicle.rotor_thrust_max_N / vehicle.mass_kg
        self.tau_s = settings.observer_time_constant_s
        self.limit = settings.max_force_mps2
        self.e_f_W: Optional[np.ndarray] = None
        self._t_s: Optional[float] = None

    def update(self, t_s: float, f_B_mps2: np.ndarray, q_WB: np.ndarray,
               thrust_cmd: float) -> np.ndarray:
        """Fold in one IMU sample: f_B (3,) specific force FLU, q_WB (4,), the normalised
        thrust being commanded; returns the estimate e_f (3,) ENU."""
        raw = quat_to_rotmat(q_WB) @ (np.asarray(f_B_mps2, float)
                                      - [0.0, 0.0, thrust_cmd * self.thrust_to_acc])
        raw = np.clip(raw, -self.limit, self.limit)
        if self.e_f_W is None or self._t_s is None or t_s <= self._t_s:
            self.e_f_W = raw if self.e_f_W is None else self.e_f_W
        else:
            alpha = 1.0 - np.exp(-(t_s - self._t_s) / self.tau_s)
            self.e_f_W = self.e_f_W + alpha * (raw - self.e_f_W)
        self._t_s = t_s
        return self.e_f_W.copy()
