"""RotorPy's multirotor physics as the SITL's second backend (pip install '.[rotorpy]').

RotorPy (a well-kept simulator of the field, with rotor drag, induced inflow and
translational lift) integrates the rigid body and the rotors; the flight controller's
inner loops on top are the native backend's (sitl/physics.py: PX4's attitude P, rate
PID and allocation), mixed for the airframe's own rotor geometry. The disturbance e_f,
a specific force, is added after each RotorPy step (exact for a force held over the
step). The state is the native backend's NXS layout, so SimVehicle, the MAVLink
endpoint and the depth sensor work unchanged.
"""

from __future__ import annotations

import importlib

import numpy as np
from scipy.spatial.transform import Rotation

from sitl.config import G_MPS2, AirframeSettings, InnerLoopSettings, PhysicsSettings
from sitl.physics import _ROT, NXS, inner_loops, parameter_vector


def _airframe_of(params: dict) -> AirframeSettings:
    """The airframe's numbers in the SITL's own terms (for the inner loops' allocation and
    the hover thrust the autopilot flies with)."""
    arm = float(np.mean([np.linalg.norm(r[:2]) for r in params["rotor_pos"].values()]))
    return AirframeSettings(
        mass_kg=params["mass"], inertia_kgm2=(params["Ixx"], params["Iyy"], params["Izz"]),
        arm_length_m=arm, rotor_speed_max_radps=params["rotor_speed_max"],
        thrust_coeff_N_per_radps2=params["k_eta"],
        torque_coeff_m=params["k_m"] / params["k_eta"])


def _mix(params: dict) -> np.ndarray:
    """Each RotorPy rotor's sign in roll, pitch and yaw torque (4, 3), from its position
    (FLU) and turning direction."""
    rows = []
    for r, d in zip(params["rotor_pos"].values(), params["rotor_directions"]):
        rows.append([np.sign(r[1]), -np.sign(r[0]), np.sign(d)])
    return np.array(rows, float)


class RotorPyPhysics:
    """The RotorPy backend: steps the extended state xs (NXS,) n physics steps at a time."""

    def __init__(self, physics: PhysicsSettings, inner: InnerLoopSettings) -> None:
        try:
            from rotorpy.vehicles.multirotor import Multirotor
        except ImportError as exc:               # an optional dependency
            raise RuntimeError("physics backend rotorpy needs RotorPy: pip install "
                               "-e '.[rotorpy]'") from exc
        name = physics.rotorpy_airframe
        try:
            module = importlib.import_module(f"rotorpy.vehicles.{name}_params")
        except ImportError as exc:
            raise ValueError(f"physics.rotorpy_airframe: rotorpy has no airframe {name!r} "
                             "(px4_sihsim_quadx, hummingbird, crazyflie, ...)") from exc
        self.params = dict(module.quad_params)
        self.airframe = _airframe_of(self.params)
        self.dt_s = 1.0 / physics.rate_hz
        self._par = parameter_vector(self.airframe, physics, inner)
        self._mix = _mix(self.params)
        self._quad = Multirotor(self.params, control_abstraction="cmd_motor_speeds",
                                aero=True, enable_ground=True)

    def hover(self, xs: np.ndarray) -> None:
        """Set the rotors of xs (NXS,) in place to the speed that holds the vehicle up."""
        xs[_ROT:_ROT + 4] = np.sqrt(self.params["mass"] * G_MPS2 /
                                    (4.0 * self.params["k_eta"]))

    def _state(self, xs: np.ndarray) -> dict:
        q = xs[6:10]
        return {"x": xs[0:3].copy(), "v": xs[3:6].copy(),
                "q": np.array([q[1], q[2], q[3], q[0]]), "w": xs[10:13].copy(),
                "wind": np.zeros(3), "rotor_speeds": xs[_ROT:_ROT + 4].copy()}

    def advance(self, xs: np.ndarray, cmd: np.ndarray, a_ext_W: np.ndarray) -> np.ndarray:
        """Run len(a_ext_W) physics steps with cmd (NCMD,) held: xs (NXS,), a_ext_W (n, 3).

        Returns the state after every step, shape (n, NXS).
        """
        s = np.asarray(xs, float).copy()
        cmd = np.asarray(cmd, float)
        out = np.empty((len(a_ext_W), NXS))
        w_cmd = np.empty(4)
        dt = self.dt_s
        for k, a in enumerate(np.asarray(a_ext_W, float)):
            inner_loops(s, cmd, dt, self._par, self._mix, w_cmd)
            st = self._step(self._state(s), w_cmd, dt)
            q = st["q"]
            s[0:3] = st["x"] + 0.5 * a * dt * dt
            s[3:6] = st["v"] + a * dt
            s[6:10] = [q[3], q[0], q[1], q[2]]
            s[10:13] = st["w"]
            s[_ROT:_ROT + 4] = st["rotor_speeds"]
            if s[2] <= 0.0:              # the ground, as the native backend has it
                s[2] = 0.0
                s[3:5] = 0.0
                s[5] = max(s[5], 0.0)
                s[10:13] = 0.0
            out[k] = s
        return out

    def _step(self, state: dict, w_cmd: np.ndarray, dt: float) -> dict:
        """RotorPy's Multirotor.step with one classic RK4 step in place of its solve_ivp
        (RK45): the same derivative (RotorPy's _s_dot_fn, rotor dynamics and aerodynamics
        included), the same clipping, ground handling and motor noise, 4x faster (solve_ivp
        cost 4.5 ms a step at 400 Hz: the SITL ran at 0.75x real time on a 2-core machine)."""
        quad = self._quad
        cmd = np.clip(w_cmd, quad.rotor_speed_min, quad.rotor_speed_max)
        s = quad._pack_state(state)
        k1 = quad._s_dot_fn(0.0, s, cmd)
        k2 = quad._s_dot_fn(0.5 * dt, s + 0.5 * dt * k1, cmd)
        k3 = quad._s_dot_fn(0.5 * dt, s + 0.5 * dt * k2, cmd)
        k4 = quad._s_dot_fn(dt, s + dt * k3, cmd)
        out = quad._unpack_state(s + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4))
        out["q"] = out["q"] / np.linalg.norm(out["q"])
        if quad._enable_ground and quad._on_ground(out):
            out = quad._handle_vehicle_on_ground(out)
        out["rotor_speeds"] = np.clip(
            out["rotor_speeds"] + np.random.normal(scale=np.abs(quad.motor_noise),
                                                   size=(quad.num_rotors,)),
            quad.rotor_speed_min, quad.rotor_speed_max)
        return out

    def specific_force_B(self, xs: np.ndarray, a_ext_W: np.ndarray) -> np.ndarray:
        """What an accelerometer reads (FLU, m/s^2, gravity excluded) in state xs (NXS,)."""
        st = self._state(xs)
        R = Rotation.from_quat(st["q"]).as_matrix()
        if xs[2] <= 0.0 and self.params["k_eta"] * float(np.sum(st["rotor_speeds"] ** 2)) < \
                self.params["mass"] * G_MPS2:
            return R.T @ np.array([0.0, 0.0, G_MPS2])
        force_B, _ = self._quad.compute_body_wrench(st["w"], st["rotor_speeds"], R.T @ st["v"])
        return force_B / self.params["mass"] + R.T @ np.asarray(a_ext_W, float)
