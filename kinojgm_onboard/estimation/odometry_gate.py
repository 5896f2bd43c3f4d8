"""Plausibility of the odometry the controller is about to trust, pure.

A state estimate far outside the mission area, faster than any quadrotor of this class,
spinning faster than its rate loop allows, or flagged by its estimator as failed or as
too uncertain (ODOMETRY's quality and pose covariance) is refused: it then counts as no odometry, and the stale-odometry failsafe acts on it
instead of the MPC chasing it.
"""

from __future__ import annotations

import numpy as np

from kinojgm_onboard.config import EstimationSettings, MappingSettings


class OdometryGate:
    """``check(x, quality)`` -> '' when plausible, else why not; counts refusals."""

    def __init__(self, estimation: EstimationSettings, mapping: MappingSettings) -> None:
        slack = estimation.odometry_area_slack_m
        self.lo_m = np.asarray(mapping.origin_m, float) - slack            # (3,) ENU
        self.hi_m = self.lo_m + np.asarray(mapping.size_m, float) + 2 * slack
        self.max_speed_mps = estimation.odometry_max_speed_mps
        self.max_rate_radps = estimation.odometry_max_rate_radps
        self.min_quality = estimation.odometry_min_quality
        self.max_var_m2 = estimation.odometry_max_position_std_m ** 2
        self.refused: dict[str, int] = {}

    def check(self, x: np.ndarray, quality: int = 0,
              position_var_m2: float = float("nan")) -> str:
        """x (13,) = p, v, q_WB, w_B (ENU/FLU); the estimator's own quality and position
        variance (NaN: not reported)."""
        why = ""
        if quality < self.min_quality:
            why = "quality"
        elif position_var_m2 > self.max_var_m2:          # False for NaN
            why = "covariance"
        elif not (np.all(x[0:3] >= self.lo_m) and np.all(x[0:3] <= self.hi_m)):
            why = "outside the mission area"
        elif np.linalg.norm(x[3:6]) > self.max_speed_mps:
            why = "speed"
        elif np.max(np.abs(x[10:13])) > self.max_rate_radps:
            why = "body rates"
        if why:
            self.refused[why] = self.refused.get(why, 0) + 1
        return why
