"""The simulated airframe: Eq. 1 plus what a real vehicle adds, at the physics rate.

One physics step (RK4, default 1/400 s) runs, in this order: the PX4-like inner loop
(attitude P -> body-rate P with gyroscopic feed-forward -> mixer -> rotor commands), a
first-order rotor lag, Eq. 1 from kinojgm_onboard.model with the disturbance e_f and a
linear body drag added to the specific force, and a ground contact at z = 0. It is
compiled once into a CasADi function and run ``n`` steps per call (mapaccum), so
hundreds of simulated seconds take a few real ones.

Extended state xs (17,) = [x (13, see model.py), rotor thrusts (4) N].
Command cmd (10,) = [q_sp_WB (4, ENU/FLU), w_sp_B (3) rad/s, thrust (1, normalised 0..1),
use_rates (1: follow w_sp_B, 0: follow q_sp_WB), armed (1: 0 stops the rotors)].
"""

from __future__ import annotations

import dataclasses
from functools import lru_cache

import casadi as ca
import numpy as np

from kinojgm_onboard.config import G_MPS2, VehicleParams
from kinojgm_onboard.model import NX, allocation_matrix, dynamics
from kinojgm_onboard.rotation import quat_to_rotmat
from sitl.config import InnerLoopSettings, PhysicsSettings

NXS = NX + 4
NCMD = 10


def sim_vehicle(vehicle: VehicleParams, physics: PhysicsSettings) -> VehicleParams:
    """The vehicle the SITL simulates: rotors rescaled when physics.hover_thrust is set."""
    if physics.hover_thrust is None:
        return vehicle
    t_max = vehicle.mass_kg * G_MPS2 / (4.0 * physics.hover_thrust)
    return dataclasses.replace(vehicle, rotor_thrust_max_N=t_max)


def _quat_mul_sx(a, b):
    aw, ax, ay, az = a[0], a[1], a[2], a[3]
    bw, bx, by, bz = b[0], b[1], b[2], b[3]
    return [aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw]


def _step_function(vehicle: VehicleParams, physics: PhysicsSettings,
                   inner: InnerLoopSettings) -> ca.Function:
    dt = 1.0 / physics.rate_hz
    xs = ca.SX.sym("xs", NXS)
    cmd = ca.SX.sym("cmd", NCMD)
    a_ext = ca.SX.sym("a_ext", 3)
    x = xs[0:NX]
    q, w = x[6:10], x[10:13]
    J = np.asarray(vehicle.inertia_kgm2)

    # Inner loop, sampled once per physics step (zero-order hold over the step).
    q_err = _quat_mul_sx([q[0], -q[1], -q[2], -q[3]], cmd[0:4])  # q_WB^-1 (x) q_sp
    sign = ca.if_else(q_err[0] >= 0, 1.0, -1.0)
    w_sp = []
    for i in range(3):
        w_att = 2.0 * inner.attitude_gain[i] * sign * q_err[i + 1]
        w_i = ca.if_else(cmd[8] > 0.5, cmd[4 + i], w_att)
        lim = np.deg2rad(inner.max_rate_dps[i])
        w_sp.append(ca.fmin(ca.fmax(w_i, -lim), lim))
    Jw = [J[i] * w[i] for i in range(3)]
    gyro = [w[1] * Jw[2] - w[2] * Jw[1], w[2] * Jw[0] - w[0] * Jw[2], w[0] * Jw[1] - w[1] * Jw[0]]
    tau = [J[i] * inner.rate_gain[i] * (w_sp[i] - w[i]) + gyro[i] for i in range(3)]
    collective = ca.fmin(ca.fmax(cmd[7], 0.0), 1.0) * 4.0 * vehicle.rotor_thrust_max_N
    mixer = np.linalg.inv(allocation_matrix(vehicle))
    wrench = ca.vertcat(collective, *tau)
    rotor_cmd = ca.fmin(ca.fmax(ca.mtimes(ca.DM(mixer), wrench), vehicle.rotor_thrust_min_N),
                        vehicle.rotor_thrust_max_N) * (cmd[9] > 0.5)

    drag = np.asarray(physics.drag_body_per_s)
    tau_m = physics.motor_time_constant_s

    def deriv(s):
        xq = s[0:NX]
        qq = xq[6:10]
        v = xq[3:6]
        # a_drag = -R D R^T v, with R = R_WB(q)
        R = _rotmat_sx(qq)
        v_B = ca.mtimes(R.T, v)
        a_drag = -ca.mtimes(R, drag * v_B)
        th = s[NX:NXS]
        dx = dynamics(xq, th, a_ext + a_drag, vehicle)
        dth = (rotor_cmd - th) / tau_m if tau_m > 0 else ca.SX.zeros(4)
        return ca.vertcat(*dx, dth)

    s0 = xs if tau_m > 0 else ca.vertcat(x, rotor_cmd)
    k1 = deriv(s0)
    k2 = deriv(s0 + 0.5 * dt * k1)
    k3 = deriv(s0 + 0.5 * dt * k2)
    k4 = deriv(s0 + dt * k3)
    s1 = s0 + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    qn = s1[6:10] / ca.norm_2(s1[6:10])
    # Ground contact: the ground holds the vehicle at z = 0 and stops it sliding or turning.
    grounded = s1[2] <= 0.0
    p_next = ca.vertcat(s1[0], s1[1], ca.fmax(s1[2], 0.0))
    v_next = ca.if_else(grounded, ca.vertcat(0.0, 0.0, ca.fmax(s1[5], 0.0)), s1[3:6])
    w_next = ca.if_else(grounded, ca.vertcat(0.0, 0.0, 0.0), s1[10:13])
    out = ca.vertcat(p_next, v_next, qn, w_next, s1[NX:NXS])
    return ca.Function("sitl_step", [xs, cmd, a_ext], [out])


def _rotmat_sx(q):
    w, x, y, z = q[0], q[1], q[2], q[3]
    return ca.vertcat(
        ca.horzcat(1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        ca.horzcat(2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        ca.horzcat(2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))


class QuadrotorPhysics:
    """Steps the extended state xs (17,) n physics steps at a time."""

    def __init__(self, vehicle: VehicleParams, physics: PhysicsSettings,
                 inner: InnerLoopSettings) -> None:
        self.vehicle = sim_vehicle(vehicle, physics)
        self.dt_s = 1.0 / physics.rate_hz
        self._drag = np.asarray(physics.drag_body_per_s, float)
        self._step = _step_function(self.vehicle, physics, inner)
        self._chunk = lru_cache(maxsize=8)(self._make_chunk)

    def _make_chunk(self, n: int) -> ca.Function:
        return self._step.mapaccum("sitl_chunk", n)

    def advance(self, xs: np.ndarray, cmd: np.ndarray, a_ext_W: np.ndarray) -> np.ndarray:
        """Run len(a_ext_W) physics steps with cmd held: xs (17,), cmd (10,), a_ext_W (n, 3).

        Returns the state after every step, shape (n, 17).
        """
        n = len(a_ext_W)
        out = self._chunk(n)(xs, np.tile(np.asarray(cmd, float)[:, None], (1, n)),
                             np.asarray(a_ext_W, float).T)
        return np.asarray(out).T

    def specific_force_B(self, xs: np.ndarray, a_ext_W: np.ndarray) -> np.ndarray:
        """What an accelerometer reads (FLU, m/s^2, gravity excluded) in state xs (17,)."""
        R = quat_to_rotmat(xs[6:10])
        thrust = xs[NX:NXS].sum() / self.vehicle.mass_kg
        if xs[2] <= 0.0 and thrust < G_MPS2:
            # On the ground the ground's push makes up the rest of 1 g.
            return R.T @ np.array([0.0, 0.0, G_MPS2])
        v_B = R.T @ xs[3:6]
        return np.array([0.0, 0.0, thrust]) + R.T @ np.asarray(a_ext_W, float) - self._drag * v_B
