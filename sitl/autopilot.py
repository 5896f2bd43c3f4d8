"""The PX4-like flight controller's mode logic: sans-IO and clock-free.

It takes commands and setpoints as typed values with the time they arrived, and in
:meth:`Px4Autopilot.tick` turns the vehicle state into the inner-loop command of
sitl/physics.py. It knows nothing of MAVLink bytes; sitl/mavlink_endpoint.py maps
messages onto it. The rules are PX4's: OFFBOARD only while a setpoint stream of at least
2 Hz is already flowing; on offboard loss for COM_OF_LOSS_T the vehicle holds, then lands;
disarming in the air is refused unless forced; a landed vehicle disarms itself.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass
from typing import Optional

import numpy as np

from kinojgm_onboard.rotation import euler_zyx_from_quat, thrust_to_attitude
from sitl.config import G_MPS2, AutopilotSettings

# MAVLink enums used in the mode logic (values from the MAVLink common dialect).
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4

MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400

MAV_LANDED_STATE_ON_GROUND = 1
MAV_LANDED_STATE_IN_AIR = 2
MAV_LANDED_STATE_TAKEOFF = 3
MAV_LANDED_STATE_LANDING = 4

FORCE_DISARM_MAGIC = 21196  # param2 of ARM_DISARM that forces a disarm in the air (PX4)


class FlightMode(enum.Enum):
    """PX4 modes the SITL flies, as (main mode, sub mode) of PX4's custom_mode."""

    POSCTL = (3, 0)
    TAKEOFF = (4, 2)
    HOLD = (4, 3)
    LAND = (4, 6)
    OFFBOARD = (6, 0)

    @property
    def custom_mode(self) -> int:
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @classmethod
    def from_px4(cls, main: int, sub: int) -> Optional["FlightMode"]:
        """The mode of PX4's main/sub mode numbers (sub matters only in AUTO), or None."""
        for mode in cls:
            if mode.value[0] == main and (main != 4 or mode.value[1] == sub):
                return mode
        return None


@dataclass(frozen=True)
class AttitudeSetpoint:
    """An offboard attitude or body-rate setpoint (ENU/FLU)."""

    q_WB: np.ndarray          # (4,) attitude, used when use_rates is False
    w_B_radps: np.ndarray     # (3,) body rates, used when use_rates is True
    thrust: float             # normalised collective thrust 0..1
    use_rates: bool


@dataclass(frozen=True)
class PositionSetpoint:
    """An offboard position / velocity setpoint (ENU); NaN entries are ignored."""

    p_W_m: np.ndarray         # (3,)
    v_W_mps: np.ndarray       # (3,)
    yaw_rad: float


@dataclass(frozen=True)
class PositionGains:
    """PX4-style cascaded position (P) and velocity (PID) loops."""

    pos_p: tuple[float, float, float] = (0.95, 0.95, 1.0)
    vel_p: tuple[float, float, float] = (1.8, 1.8, 4.0)
    vel_i: tuple[float, float, float] = (0.4, 0.4, 2.0)
    max_vel_mps: tuple[float, float] = (5.0, 3.0)    # horizontal, vertical
    max_tilt_rad: float = math.radians(45.0)


class Px4Autopilot:
    """Arming, modes, failsafes and the position controller of a PX4-like autopilot."""

    def __init__(self, settings: AutopilotSettings, hover_thrust: float,
                 gains: PositionGains = PositionGains()) -> None:
        self.settings = settings
        self.hover_thrust = hover_thrust    # the FC's own estimate (MPC_THR_HOVER)
        self.gains = gains
        self.armed = False
        self.mode = FlightMode.HOLD
        self.landed_state = MAV_LANDED_STATE_ON_GROUND
        self.events: deque[tuple[int, str]] = deque(maxlen=64)  # (MAV_SEVERITY, text)
        self.offboard_setpoint: Optional[AttitudeSetpoint | PositionSetpoint] = None
        self._setpoint_times: deque[float] = deque(maxlen=32)
        self._hold_W_m: Optional[np.ndarray] = None
        self._hold_yaw = 0.0
        self._vel_integral = np.zeros(3)
        self._mode_since_s = 0.0
        self._failsafe = False
        self._landed_since_s: Optional[float] = None
        self._takeoff_alt_m = settings.takeoff_alt_m

    # ----------------------------------------------------------------- inputs
    def on_setpoint(self, t_s: float, setpoint: AttitudeSetpoint | PositionSetpoint) -> None:
        """An offboard setpoint arrived at t_s (any time, in any mode)."""
        self.offboard_setpoint = setpoint
        self._setpoint_times.append(t_s)

    def offboard_stream_ok(self, t_s: float) -> bool:
        """True while setpoints arrive at no less than offboard_min_rate_hz."""
        period = 1.0 / self.settings.offboard_min_rate_hz
        recent = [t for t in self._setpoint_times if t_s - t <= 1.0]
        return (len(self._setpoint_times) > 0 and t_s - self._setpoint_times[-1] <= period
                and len(recent) >= max(2, int(self.settings.offboard_min_rate_hz)))

    def on_command(self, t_s: float, command: int, params: tuple[float, ...]) -> int:
        """Handle a flight COMMAND_LONG / COMMAND_INT; returns its MAV_RESULT."""
        p = [float(v) for v in params] + [math.nan] * (7 - len(params))
        if command == MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm(t_s, p[0] >= 0.5, _as_int(p[1]) == FORCE_DISARM_MAGIC)
        if command == MAV_CMD_DO_SET_MODE:
            main, sub = _as_int(p[1]), _as_int(p[2])
            mode = FlightMode.from_px4(main, sub)
            if mode is None:
                self._say(4, f"mode {main}/{sub} not available")
                return MAV_RESULT_DENIED
            return self._set_mode(t_s, mode)
        if command == MAV_CMD_NAV_TAKEOFF:
            if not self.armed:
                self._say(4, "Takeoff denied: not armed")
                return MAV_RESULT_DENIED
            # param7 is the altitude AMSL; NaN (or one below 0.5 m over home) means the default
            rel = p[6] - self.settings.home_lat_lon_alt[2] if math.isfinite(p[6]) else math.nan
            self._takeoff_alt_m = rel if rel >= 0.5 else self.settings.takeoff_alt_m
            return self._set_mode(t_s, FlightMode.TAKEOFF)
        if command == MAV_CMD_NAV_LAND:
            return self._set_mode(t_s, FlightMode.LAND)
        return MAV_RESULT_UNSUPPORTED

    # ------------------------------------------------------------------ logic
    def _say(self, severity: int, text: str) -> None:
        self.events.append((severity, text))

    def _arm(self, t_s: float, arm: bool, force: bool) -> int:
        if arm:
            if not self.armed:
                self.armed = True
                self._vel_integral[:] = 0.0
                self._landed_since_s = t_s if self.landed_state == MAV_LANDED_STATE_ON_GROUND \
                    else None
                self._say(6, "Armed")
            return MAV_RESULT_ACCEPTED
        if self.armed and self.landed_state != MAV_LANDED_STATE_ON_GROUND and not force:
            self._say(4, "Disarm denied: in air")
            return MAV_RESULT_DENIED
        if self.armed:
            self._disarm()
        return MAV_RESULT_ACCEPTED

    def _disarm(self) -> None:
        self.armed = False
        self._say(6, "Disarmed")
        if self.mode in (FlightMode.LAND, FlightMode.TAKEOFF):
            self.mode = FlightMode.HOLD

    def _set_mode(self, t_s: float, mode: FlightMode) -> int:
        if mode.name.lower() in self.settings.refuse_modes:
            self._say(4, f"{mode.name.capitalize()} denied")
            return MAV_RESULT_DENIED
        if mode is FlightMode.OFFBOARD and not self.offboard_stream_ok(t_s):
            self._say(4, "Offboard denied: no setpoint stream")
            return MAV_RESULT_DENIED
        if mode is not self.mode:
            self.mode = mode
            self._mode_since_s = t_s
            self._failsafe = False
            self._hold_W_m = None
        return MAV_RESULT_ACCEPTED

    def _update_landed(self, t_s: float, xs: np.ndarray) -> None:
        on_ground = xs[2] < 0.05 and abs(xs[5]) < 0.3
        if not self.armed:
            self.landed_state = MAV_LANDED_STATE_ON_GROUND if on_ground else self.landed_state
            return
        if on_ground and self.mode is not FlightMode.TAKEOFF:
            if self._landed_since_s is None:
                self._landed_since_s = t_s
            if self.landed_state != MAV_LANDED_STATE_ON_GROUND and t_s - self._landed_since_s > 0.3:
                self.landed_state = MAV_LANDED_STATE_ON_GROUND
                self._say(6, "Landing detected")
            if (self.landed_state == MAV_LANDED_STATE_ON_GROUND
                    and self.mode in (FlightMode.LAND, FlightMode.HOLD, FlightMode.POSCTL)
                    and t_s - self._landed_since_s > self.settings.disarm_after_land_s):
                self._disarm()
        elif xs[2] > 0.15:
            self._landed_since_s = None
            self.landed_state = {FlightMode.TAKEOFF: MAV_LANDED_STATE_TAKEOFF,
                                 FlightMode.LAND: MAV_LANDED_STATE_LANDING}.get(
                self.mode, MAV_LANDED_STATE_IN_AIR)

    def tick(self, t_s: float, xs: np.ndarray, dt_s: float) -> np.ndarray:
        """Advance the mode logic to t_s and give the inner-loop command (10,) for xs (17,)."""
        self._update_landed(t_s, xs)
        if self.mode is FlightMode.OFFBOARD and self.setpoint_age(t_s) > \
                self.settings.com_of_loss_t_s:
            self.mode, self._mode_since_s, self._hold_W_m = FlightMode.HOLD, t_s, None
            self._failsafe = True
            self._say(2, "Failsafe: offboard signal lost, holding")
        if self._failsafe and self.mode is FlightMode.HOLD and \
                t_s - self._mode_since_s >= self.settings.failsafe_hold_s:
            self.mode, self._mode_since_s = FlightMode.LAND, t_s
            self._failsafe = False
            self._say(2, "Failsafe: landing")
        if not self.armed:
            return _command(xs[6:10], 0.0, armed=False)
        if self.mode is FlightMode.OFFBOARD and isinstance(self.offboard_setpoint,
                                                           AttitudeSetpoint):
            sp = self.offboard_setpoint
            out = _command(sp.q_WB, sp.thrust)
            out[4:7] = sp.w_B_radps
            out[8] = 1.0 if sp.use_rates else 0.0
            return out
        if self.landed_state == MAV_LANDED_STATE_ON_GROUND and self.mode is not \
                FlightMode.TAKEOFF and not (self.mode is FlightMode.OFFBOARD):
            return _command(xs[6:10], 0.0)  # idle on the ground
        return self._position_control(xs, dt_s)

    @property
    def holds_command(self) -> bool:
        """True while the inner-loop command only changes when a new setpoint arrives."""
        return (self.armed and self.mode is FlightMode.OFFBOARD
                and isinstance(self.offboard_setpoint, AttitudeSetpoint))

    def setpoint_age(self, t_s: float) -> float:
        return t_s - self._setpoint_times[-1] if self._setpoint_times else math.inf

    def _position_control(self, xs: np.ndarray, dt_s: float) -> np.ndarray:
        p, v = xs[0:3], xs[3:6]
        if self._hold_W_m is None:
            self._hold_W_m = p.copy()
            self._hold_yaw = euler_zyx_from_quat(xs[6:10])[2]
            if self.mode is FlightMode.TAKEOFF:
                self._hold_W_m[2] = self._takeoff_alt_m
        p_sp, v_ff, yaw = self._hold_W_m.copy(), np.zeros(3), self._hold_yaw
        if self.mode is FlightMode.LAND:
            p_sp[2] = math.nan
            v_ff[2] = -self.settings.land_speed_mps
        elif self.mode is FlightMode.OFFBOARD and isinstance(self.offboard_setpoint,
                                                             PositionSetpoint):
            sp = self.offboard_setpoint
            p_sp = np.where(np.isfinite(sp.p_W_m), sp.p_W_m, math.nan)
            v_ff = np.where(np.isfinite(sp.v_W_mps), sp.v_W_mps, 0.0)
            yaw = sp.yaw_rad if math.isfinite(sp.yaw_rad) else yaw
        elif self.mode is FlightMode.TAKEOFF and abs(p[2] - p_sp[2]) < 0.1:
            self.mode = FlightMode.HOLD
            self._say(6, "Takeoff complete")
        g = self.gains
        err = np.where(np.isfinite(p_sp), p_sp - p, 0.0)
        v_sp = np.asarray(g.pos_p) * err + v_ff
        h = np.linalg.norm(v_sp[:2])
        if h > g.max_vel_mps[0]:
            v_sp[:2] *= g.max_vel_mps[0] / h
        v_sp[2] = np.clip(v_sp[2], -g.max_vel_mps[1], g.max_vel_mps[1])
        v_err = v_sp - v
        # anti-windup: the integral may supply up to 5 m/s^2 (strong wind) per axis
        i_max = 5.0 / np.asarray(g.vel_i)
        self._vel_integral = np.clip(self._vel_integral + v_err * dt_s, -i_max, i_max)
        a_sp = np.asarray(g.vel_p) * v_err + np.asarray(g.vel_i) * self._vel_integral
        a_sp[2] += G_MPS2
        a_sp[2] = max(a_sp[2], 0.3 * G_MPS2)
        h = np.linalg.norm(a_sp[:2])
        h_max = a_sp[2] * math.tan(g.max_tilt_rad)
        if h > h_max:
            a_sp[:2] *= h_max / h
        q_sp, a_norm = thrust_to_attitude(a_sp, yaw)
        thrust = a_norm / G_MPS2 * self.hover_thrust
        return _command(q_sp, float(np.clip(thrust, 0.0, 1.0)))

    # ---------------------------------------------------------------- outputs
    @property
    def custom_mode(self) -> int:
        return self.mode.custom_mode


def _as_int(value: float) -> int:
    """A MAVLink float parameter as an integer (NaN, the 'unset' value, gives 0)."""
    return int(value) if math.isfinite(value) else 0


def _command(q_WB: np.ndarray, thrust: float, armed: bool = True) -> np.ndarray:
    """An inner-loop command (10,) following attitude q_WB with normalised thrust."""
    out = np.zeros(10)
    out[0:4] = q_WB
    out[7] = thrust
    out[9] = 1.0 if armed else 0.0
    return out
