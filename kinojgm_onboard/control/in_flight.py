"""What the MPC is not told about the vehicle and learns in flight, applied to it.

What a user does not know well and the MPC's model needs: the flight controller's hover
thrust (the scale of the thrust setpoint; estimation/hover_thrust.py, from the IMU) and
its rate loop's time constants and dead time (estimation/rate_response.py, from each
tick's rate response to the commands sent). The first two are OCP parameters, so a new
estimate recompiles nothing; the dead time moves the state each tick solves from, the
one its command will meet (control/dead_time.py). The service core (autonomy.py) and
the MPC benchmark (bench/mpc.py) fly with the same object, so a benchmark measures what
the service does.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from kinojgm_onboard.config import (HOVER_THRUST_RANGE, EstimationSettings, MPCSettings,
                                    VehicleParams)
from kinojgm_onboard.control.dead_time import CommandsInFlight
from kinojgm_onboard.control.mpc import GPMPC, MPCOutput, MPCStatus
from kinojgm_onboard.estimation.hover_thrust import HoverThrustEstimator
from kinojgm_onboard.estimation.rate_response import DEAD_TIMES_S, RateResponseEstimator


# a low thrust leaves the rotors little torque to spare to answer a rate command as they
# do in flight (at the upper bound PX4's allocator gives up thrust first, keeping the
# torque): the rates tell the lag above this collective thrust per unit mass, PX4's
# MPC_THR_MIN (0.12 of full thrust) at a 0.49 hover, or at the MPC's own floor (mpc.py
# a_min_mps2, set where the mixer keeps that torque) where that is lower
ANSWER_MIN_A_C_MPS2 = 2.4
FLOOR_TOLERANCE_MPS2 = 1e-3     # a QP's solution at its bound is on it to this


class InFlightModel:
    """The estimators of what the MPC is not told, each feeding its parameter to ``mpc``."""

    def __init__(self, mpc: GPMPC, vehicle: VehicleParams, mpc_settings: MPCSettings,
                 estimation: EstimationSettings) -> None:
        self.mpc = mpc
        self.hover_thrust: Optional[HoverThrustEstimator] = HoverThrustEstimator(
            vehicle.hover_thrust, estimation) if estimation.hover_thrust_estimate else None
        self.rate_response: Optional[RateResponseEstimator] = RateResponseEstimator(
            np.array(mpc_settings.rate_time_constant_s),
            estimate_dead_time=mpc_settings.compensate_dead_time) \
            if mpc_settings.estimate_rate_time_constant else None
        # the commands sent, kept only where a dead time is learnt to predict through (and
        # back to the oldest state the MPC flies from)
        self.in_flight: Optional[CommandsInFlight] = CommandsInFlight(
            float(DEAD_TIMES_S[-1]) + mpc_settings.dt_s + mpc_settings.max_state_age_s) \
            if self.rate_response is not None and mpc_settings.compensate_dead_time else None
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

    @property
    def dead_time_s(self) -> float:
        """The rate loop's dead time as estimated now (0 while not learnt, or off)."""
        return self.rate_response.dead_time_s if self.rate_response is not None else 0.0

    def state_met(self, t_s: float, x: np.ndarray, e_f: np.ndarray,
                  state_age_s: float = 0.0) -> tuple[np.ndarray, float]:
        """The state (13,) the command of a tick at t_s will meet, and when: x (13,)
        measured state_age_s before t_s, flown on through its age and the dead time by
        the commands in flight and the MPC's model; e_f (3,). (x, t_s) when there is
        nothing to fly through, or those commands are not all known."""
        d = self.dead_time_s
        if self.in_flight is None or d + state_age_s <= 0.0:
            return x, t_s
        a = self.mpc.model_acceleration(x[3:6], e_f)
        met = self.in_flight.state_at(x, t_s - state_age_s, t_s, d, a,
                                      self.mpc.rate_time_constant_s)
        return (x, t_s) if met is None else (met, t_s + d)

    def after_tick(self, t_s: float, w_B_radps: np.ndarray, out: MPCOutput,
                   airborne: bool = True, state_age_s: float = 0.0) -> None:
        """A control tick: the body rates w (3,) its state had, measured state_age_s
        before t_s, and its output, whose command is held until the next tick (only an
        OK solve's command is the MPC's; any other breaks the sequence). The rates tell
        the lag only while airborne and with the thrust above ANSWER_MIN_A_C_MPS2 or at
        the MPC's floor."""
        ok = out.status is MPCStatus.OK
        if self.in_flight is not None:
            self.in_flight.sent(t_s, out.u_first if ok else None)
        if self.rate_response is not None:
            cmd = out.w_B_radps if ok else np.full(3, np.nan)
            a_c = float(out.u_first[0])
            answers = airborne and a_c >= min(ANSWER_MIN_A_C_MPS2, self.mpc.a_min_mps2) - \
                FLOOR_TOLERANCE_MPS2
            self.mpc.set_rate_time_constant(self.rate_response.update(t_s, w_B_radps, cmd,
                                                                      answers, state_age_s))
