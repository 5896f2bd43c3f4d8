"""The simulated vehicle in its world, with a simulated clock and no sockets.

:class:`SimVehicle` is the stepping API: ``advance(t_end_s)`` runs the autopilot's mode
logic and position loop at 50 Hz (20 Hz while an offboard attitude setpoint is held)
and the physics (with the inner loop) at ``physics.rate_hz`` up to
t_end_s, checks the body sphere against the world after every physics step, and takes
depth frames at the sensor's rate. The real-time runner (sitl/realtime.py) and the
in-process benchmarks drive the same object; only their clocks differ.
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import dataclass
from typing import Optional

import numpy as np

from sitl.autopilot import (MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_SET_MODE,
                            AttitudeSetpoint, FlightMode, PositionSetpoint, Px4Autopilot)
from sitl.battery import Battery
from sitl.config import SimConfig
from sitl.depth_sensor import DepthSensor
from sitl.disturbance import Disturbance, force_estimate
from sitl.physics import NXS, QuadrotorPhysics
from sitl.world import World, box_signed_distance, load_world, random_forest

log = logging.getLogger("sitl")

OUTER_RATE_HZ = 50.0   # mode logic and the position loop (the attitude loop runs at physics rate)
HELD_RATE_HZ = 20.0    # mode logic while an offboard attitude setpoint is simply held


@dataclass(frozen=True)
class DepthFrame:
    """One depth-sensor frame: world-frame points and the sensor pose they were seen from."""

    t_s: float
    p_W_m: np.ndarray    # (3,) sensor position
    q_WB: np.ndarray     # (4,) sensor attitude (camera along body x)
    points_W_m: np.ndarray  # (K, 3)


def make_world(config: SimConfig) -> World:
    """The world the config asks for: a file, or a seeded random forest."""
    w = config.world
    if w.file:
        return load_world(w.file)
    return random_forest(w.obstacles, np.random.default_rng([w.seed, 0]), size_m=w.size_m,
                         width_m=w.pillar_width_m, start_W_m=w.start_W_m, goal_W_m=w.goal_W_m,
                         clearance_m=w.clearance_m)


def _at_rest(p_W_m: np.ndarray) -> np.ndarray:
    """The vehicle state (13,) at rest, level, facing east, at p_W_m (3,)."""
    x = np.zeros(13)
    x[0:3] = p_W_m
    x[6] = 1.0
    return x


def make_physics(config: SimConfig):
    """The physics backend config.physics.backend names (both step the same NXS state)."""
    if config.physics.backend == "rotorpy":
        from sitl.rotorpy_backend import RotorPyPhysics   # an optional dependency
        return RotorPyPhysics(config.physics, config.inner_loop)
    return QuadrotorPhysics(config.vehicle, config.physics, config.inner_loop)


class SimVehicle:
    """Physics + autopilot + disturbance + world + depth sensor, on a simulated clock."""

    def __init__(self, config: SimConfig, world: Optional[World] = None,
                 start_W_m: Optional[np.ndarray] = None) -> None:
        self.config = config
        self.world = world if world is not None else make_world(config)
        rng_wind, rng_sensor, rng_estimate = np.random.default_rng(
            [config.world.seed, 1]).spawn(3)
        self._rng_sensor, self._rng_estimate = rng_sensor, rng_estimate
        self.physics = make_physics(config)
        # the FC knows its hover thrust as well as its own estimator learned it, not exactly
        self.autopilot = Px4Autopilot(config.autopilot, self.physics.airframe.hover_thrust
                                      * (1.0 + config.autopilot.hover_thrust_error))
        self.disturbance = Disturbance(config.disturbance, rng_wind)
        self.sensor = DepthSensor(config.sensor, self.world) if config.sensor.enabled else None
        start = np.asarray(self.world.start_W_m if start_W_m is None else start_W_m, float)
        self.xs = np.zeros(NXS)
        self.xs[:13] = _at_rest(start)
        self.t_s = 0.0
        self.battery = Battery(config.battery, self.physics.airframe.hover_thrust)
        self.a_ext_W_mps2 = np.zeros(3)       # the true disturbance in the last physics step
        self.frames: deque[DepthFrame] = deque(maxlen=4)
        self.collisions = 0
        self.in_collision = False
        self.ground_contacts = 0         # touch-downs that were not landings (see _check_flight)
        self.max_tilt_deg = 0.0          # while airborne
        self._airborne = False
        self.min_clearance_m = np.inf
        self._n_chunk = max(1, int(round(config.physics.rate_hz / OUTER_RATE_HZ)))
        self._n_held = max(1, int(round(config.physics.rate_hz / HELD_RATE_HZ)))
        self._next_frame_s = 0.0

    # ---------------------------------------------------------------- inputs
    def set_attitude_target(self, q_WB: np.ndarray, thrust: float,
                            w_B_radps: Optional[np.ndarray] = None) -> None:
        """An offboard attitude (or, with w_B_radps, body-rate) setpoint, ENU/FLU."""
        use_rates = w_B_radps is not None
        self.autopilot.on_setpoint(self.t_s, AttitudeSetpoint(
            np.asarray(q_WB, float), np.zeros(3) if w_B_radps is None else np.asarray(w_B_radps),
            float(thrust), use_rates))

    def set_position_target(self, p_W_m: np.ndarray, v_W_mps: np.ndarray, yaw_rad: float) -> None:
        """An offboard position/velocity setpoint, ENU (NaN entries ignored)."""
        self.autopilot.on_setpoint(self.t_s, PositionSetpoint(
            np.asarray(p_W_m, float), np.asarray(v_W_mps, float), float(yaw_rad)))

    def command(self, command: int, params: tuple[float, ...]) -> int:
        """A flight command (MAV_CMD number and params); returns its MAV_RESULT."""
        return self.autopilot.on_command(self.t_s, command, params)

    def hover_in_offboard(self, p_W_m: np.ndarray) -> None:
        """Put the vehicle hovering at p (3,), armed, in OFFBOARD with a setpoint stream
        primed: where in-process flights and benchmarks start."""
        self.xs[:] = 0.0
        self.xs[:13] = _at_rest(np.asarray(p_W_m, float))
        self.physics.hover(self.xs)
        self.command(MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))
        for _ in range(3):
            self.set_attitude_target([1.0, 0.0, 0.0, 0.0], self.physics.airframe.hover_thrust)
            self.advance(self.t_s + 0.02)
        self.command(MAV_CMD_DO_SET_MODE, (1.0, 6.0, 0.0))

    # ------------------------------------------------------------------ time
    def advance(self, t_end_s: float) -> None:
        """Simulate up to t_end_s (whole physics steps; stops at or just past it)."""
        dt = self.physics.dt_s
        while self.t_s < t_end_s - 1e-9:
            cmd = self.autopilot.tick(self.t_s, self.xs, self._n_chunk * dt)
            n_max = self._n_held if self.autopilot.holds_command else self._n_chunk
            n = min(n_max, max(1, int(np.ceil((t_end_s - self.t_s) / dt - 1e-9))))
            a_ext = self.disturbance.sample(self.t_s, dt, n)
            states = self.physics.advance(self.xs, cmd, a_ext)
            self.battery.drain(n * dt, float(cmd[7]), bool(cmd[9]))
            self._check_collision(states)
            self._check_flight(states)
            self.xs = states[-1]
            self.a_ext_W_mps2 = a_ext[-1]
            self.t_s += n * dt
            if self.sensor is not None and self.t_s >= self._next_frame_s:
                self._next_frame_s += 1.0 / self.config.sensor.rate_hz
                self.capture_frame()

    def capture_frame(self) -> None:
        """Scan now and queue the frame in ``frames`` (the sensor's own rhythm calls this
        from advance()); needs the sensor enabled."""
        pts = self.sensor.scan(self.xs[0:3], self.xs[6:10], self._rng_sensor)
        self.frames.append(DepthFrame(self.t_s, self.xs[0:3].copy(), self.xs[6:10].copy(),
                                      pts))

    def _check_flight(self, states: np.ndarray) -> None:
        """Count ground contacts in flight (the vehicle, once above 0.3 m, back on the ground
        other than in the FC's LAND) and the largest tilt while airborne. A touch-down in
        OFFBOARD counts however soft. Before, one under 1 m/s and near level counted as a
        landing, judged on the step's states, which the ground had already stopped and
        (RotorPy) levelled: a loop-back flight that hit the ground mid-route at 2.0 m/s and
        45 deg, and took off again, scored clean."""
        z = states[:, 2]
        if np.any(z > 0.3):
            self._airborne = True
        if self._airborne:
            q = states[:, 6:10]
            cos_tilt = 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2)
            self.max_tilt_deg = max(self.max_tilt_deg, float(np.degrees(np.arccos(
                np.clip(cos_tilt.min(), -1.0, 1.0)))))
            down = z <= 1e-6
            if np.any(down):
                if self.autopilot.mode is not FlightMode.LAND:
                    self.ground_contacts += 1
                    text = f"Ground contact in flight at {np.round(states[-1, 0:3], 2).tolist()}"
                    self.autopilot.events.append((2, text))
                    log.warning("t=%.2fs %s", self.t_s, text)
                self._airborne = False

    def _check_collision(self, states: np.ndarray) -> None:
        r = self.config.vehicle.radius_m
        near = self.world.boxes_near(states[-1, 0:3], r + 1.0)
        if len(near) == 0:
            self.in_collision = False
            return
        clearance = float(box_signed_distance(states[:, 0:3], near).min()) - r
        self.min_clearance_m = min(self.min_clearance_m, clearance)
        if clearance < 0.0 and not self.in_collision:
            self.collisions += 1
            p = states[-1, 0:3]
            text = f"Collision with obstacle at ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) ENU"
            self.autopilot.events.append((2, text))
            log.warning("t=%.2fs %s", self.t_s, text)
        self.in_collision = clearance < 0.0

    # --------------------------------------------------------------- outputs
    @property
    def p_W_m(self) -> np.ndarray:
        return self.xs[0:3]

    @property
    def v_W_mps(self) -> np.ndarray:
        return self.xs[3:6]

    @property
    def q_WB(self) -> np.ndarray:
        return self.xs[6:10]

    @property
    def w_B_radps(self) -> np.ndarray:
        return self.xs[10:13]

    def specific_force_B(self) -> np.ndarray:
        """Accelerometer reading (FLU, m/s^2)."""
        return self.physics.specific_force_B(self.xs, self.a_ext_W_mps2)

    def force_estimate_W(self) -> np.ndarray:
        """The disturbance as a VID-Fusion-like estimator would report it (ENU, m/s^2)."""
        return force_estimate(self.a_ext_W_mps2, self.config.disturbance.estimate_noise_mps2,
                              self._rng_estimate)
