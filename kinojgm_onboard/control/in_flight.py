"""What the MPC is not told about the vehicle and learns in flight, applied to it.

Two numbers a user does not know well and the MPC's model needs: the flight
controller's hover thrust (the scale of the thrust setpoint; estimation/hover_thrust.py,
from the IMU) and its rate loop's time constants (estimation/rate_response.py, from each
tick's rate response to the command it held). Both are OCP parameters, so applying a
new estimate recompiles nothing. The service core (autonomy.py) and the MPC benchmark
(bench/mpc.py) fly with the same object, so a benchmark measures what the service does.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from kinojgm_onboard.config import (HOVER_THRUST_RANGE, EstimationSettings, MPCSettings,
                                    VehicleParams)
from kinojgm_onboard.control.mpc import GPMPC, MPCOutput, MPCStatus
from kinojgm_onboard.estimation.hover_thrust import HoverThrustEstimator
from kinojgm_onboard.estimation.rate_response import RateResponseEstimator


class InFlightModel:
    """The estimators of what the MPC is not told, each feeding its parameter to ``mpc``."""

    def __init__(self, mpc: GPMPC, vehicle: VehicleParams, mpc_settings: MPCSettings,
                 estimation: EstimationSettings) -> None:
        self.mpc = mpc
        self.hover_thrust: Optional[HoverThrustEstimator] = HoverThrustEstimator(
            vehicle.hover_thrust, estimation) if estimation.hover_thrust_estimate else None
        self.rate_response: Optional[RateResponseEstimator] = RateResponseEstimator(
            np.array(mpc_settings.rate_time_constant_s)) \
            if mpc_settings.estimate_rate_time_constant else None
        # a new flight starts from what the user said, not from the last flight's estimate
        mpc.set_hover_thrust(vehicle.hover_thrust)
        mpc.set_rate_time_constant(np.array(mpc_settings.rate_time_constant_s))

    def first_guess(self, hover_thrust: float) -> bool:
        """The flight controller's own hover-thrust estimate as the first guess, while
        nothing has been learned in flight (no IMU sample folded in yet): True if taken.
        A value outside HOVER_THRUST_RANGE is not taken."""
        lo, hi = HOVER_THRUST_RANGE
        if not lo <= hover_thrust <= hi:
            return False
        if self.hover_thrust is not None and \
                not self.hover_thrust.replace_first_guess(hover_thrust):
            return False
        self.mpc.set_hover_thrust(float(hover_thrust))
        return True

    def observe_imu(self, t_s: float, f_B_mps2: np.ndarray, q_WB: np.ndarray,
                    thrust_cmd: float, e_f_W_mps2: np.ndarray) -> None:
        """An IMU sample while flying: f_B (3,) FLU specific force, q_WB (4,), the thrust
        being commanded, e_f (3,) ENU: the hover thrust the thrust setpoint is scaled by."""
        if self.hover_thrust is not None:
            self.mpc.set_hover_thrust(self.hover_thrust.update(t_s, f_B_mps2, q_WB, thrust_cmd,
                                                               e_f_W_mps2))

    def after_tick(self, t_s: float, w_B_radps: np.ndarray, out: MPCOutput) -> None:
        """A control tick: the measured body rates w (3,) its state had, and its output,
        whose rate command is held until the next tick (only an OK solve's command is the
        MPC's; any other breaks the sequence)."""
        if self.rate_response is not None:
            cmd = out.w_B_radps if out.status is MPCStatus.OK else np.full(3, np.nan)
            self.mpc.set_rate_time_constant(self.rate_response.update(t_s, w_B_radps, cmd))
