"""Quadrotor dynamics of the paper's Eq. 1, the model the MPC predicts with, and RK4 (Eq. 2).

Two models share the state. :func:`dynamics` is Eq. 1 as the paper writes it, with the
rotor thrusts as input. :func:`rate_command_dynamics` is what the MPC predicts with,
because a companion computer does not command rotors: it sends body rates and a
collective thrust to the flight controller, whose rate loop follows them with a lag
(about 0.1 s on a PX4 airframe; a model that assumes the rates are reached at once
commands ever larger rates and flips the vehicle). It keeps Eq. 1's translational and
attitude kinematics and replaces the rotational dynamics by that first-order response.

State x (13,) = [p_W (3) m, v_W (3) m/s, q_WB (4) w,x,y,z, w_B (3) rad/s], ENU world, FLU
body. Input u (4,) = rotor thrusts T_0..T_3 in N (X layout: 0 front-left, 1 rear-left,
2 rear-right, 3 front-right). The aerodynamic disturbance e_f enters as a specific force
a_ext_W (3,) in m/s^2 (the paper quotes disturbances in m/s^2; Eq. 1's e_f / m).

:func:`dynamics` is written with scalar arithmetic only, so the same lines serve floats,
numpy arrays (batched along any axis) and CasADi symbols: one model for the SITL, the
MPC and the tests.
"""

from __future__ import annotations

from typing import Any, Sequence

import casadi as ca
import numpy as np

from kinojgm_onboard.config import G_MPS2, VehicleParams

NX = 13
NU = 4
NU_RATES = 4     # rate_command_dynamics' input: [a_c (m/s^2), w_cmd_B (3) rad/s]


def allocation_matrix(params: VehicleParams) -> np.ndarray:
    """Map rotor thrusts (4,) to [collective thrust, tau_x, tau_y, tau_z] (4,), shape (4, 4)."""
    a = params.arm_length_m / np.sqrt(2.0)
    k = params.torque_coeff_m
    return np.array([
        [1.0, 1.0, 1.0, 1.0],
        [a, a, -a, -a],
        [-a, a, a, -a],
        [k, -k, k, -k],
    ])


def dynamics(x: Sequence[Any], u: Sequence[Any], a_ext: Sequence[Any],
             params: VehicleParams) -> list[Any]:
    """Eq. 1: the time derivative of x, as a list of 13 scalars (float, array or CasADi)."""
    _, _, _, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz = (x[i] for i in range(NX))
    t0, t1, t2, t3 = (u[i] for i in range(NU))
    m = params.mass_kg
    jx, jy, jz = params.inertia_kgm2
    a = params.arm_length_m / np.sqrt(2.0)
    k = params.torque_coeff_m
    c = t0 + t1 + t2 + t3
    # q_WB (.) [0, 0, c]: the third column of R_WB times the collective thrust.
    ax = 2.0 * (qx * qz + qw * qy) * c / m + a_ext[0]
    ay = 2.0 * (qy * qz - qw * qx) * c / m + a_ext[1]
    az = (1.0 - 2.0 * (qx * qx + qy * qy)) * c / m - G_MPS2 + a_ext[2]
    # q_dot = 1/2 Lambda(w_B) q = 1/2 q (x) [0, w_B]
    dqw = 0.5 * (-qx * wx - qy * wy - qz * wz)
    dqx = 0.5 * (qw * wx + qy * wz - qz * wy)
    dqy = 0.5 * (qw * wy - qx * wz + qz * wx)
    dqz = 0.5 * (qw * wz + qx * wy - qy * wx)
    # w_dot = J^-1 (tau_B - w x J w)
    tx = a * (t0 + t1 - t2 - t3)
    ty = a * (-t0 + t1 + t2 - t3)
    tz = k * (t0 - t1 + t2 - t3)
    dwx = (tx - (jz - jy) * wy * wz) / jx
    dwy = (ty - (jx - jz) * wz * wx) / jy
    dwz = (tz - (jy - jx) * wx * wy) / jz
    return [vx, vy, vz, ax, ay, az, dqw, dqx, dqy, dqz, dwx, dwy, dwz]


def rate_command_dynamics(x: Sequence[Any], u: Sequence[Any], a_ext: Sequence[Any],
                          rate_time_constant_s: Sequence[float]) -> list[Any]:
    """The MPC's model: x_dot (13 scalars) for x (13,) and u = [a_c, w_cmd_B (3)].

    a_c is the collective thrust per unit mass (m/s^2) along body z, so the mass and the
    rotors' size drop out (the flight controller's thrust scale is estimated online,
    estimation/hover_thrust.py); the body rates follow w_cmd_B with time constant
    rate_time_constant_s (3,) per axis, the closed rate loop of the flight controller.
    """
    _, _, _, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz = (x[i] for i in range(NX))
    c, cx, cy, cz = (u[i] for i in range(NU_RATES))
    ax = 2.0 * (qx * qz + qw * qy) * c + a_ext[0]           # Eq. 1, translational part
    ay = 2.0 * (qy * qz - qw * qx) * c + a_ext[1]
    az = (1.0 - 2.0 * (qx * qx + qy * qy)) * c - G_MPS2 + a_ext[2]
    dqw = 0.5 * (-qx * wx - qy * wy - qz * wz)
    dqx = 0.5 * (qw * wx + qy * wz - qz * wy)
    dqy = 0.5 * (qw * wy - qx * wz + qz * wx)
    dqz = 0.5 * (qw * wz + qx * wy - qy * wx)
    kx, ky, kz = (1.0 / t for t in rate_time_constant_s)
    return [vx, vy, vz, ax, ay, az, dqw, dqx, dqy, dqz,
            kx * (cx - wx), ky * (cy - wy), kz * (cz - wz)]


def f(x: np.ndarray, u: np.ndarray, a_ext: np.ndarray, params: VehicleParams) -> np.ndarray:
    """Eq. 1 in numpy: x (13,), u (4,), a_ext (3,) -> x_dot (13,)."""
    return np.array(dynamics(x, u, a_ext, params), dtype=float)


def rk4_step(x: np.ndarray, u: np.ndarray, a_ext: np.ndarray, dt_s: float,
             params: VehicleParams, normalize: bool = True) -> np.ndarray:
    """Eq. 2: one RK4 step of Eq. 1 with u and a_ext held; x (13,) -> (13,)."""
    k1 = f(x, u, a_ext, params)
    k2 = f(x + 0.5 * dt_s * k1, u, a_ext, params)
    k3 = f(x + 0.5 * dt_s * k2, u, a_ext, params)
    k4 = f(x + dt_s * k3, u, a_ext, params)
    out = x + dt_s / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    if normalize:
        out[6:10] /= np.linalg.norm(out[6:10])
    return out


def rate_command_rk4(x: np.ndarray, u: np.ndarray, a_ext: np.ndarray, dt_s: float,
                     rate_time_constant_s: Sequence[float]) -> np.ndarray:
    """One RK4 step (Eq. 2) of the MPC's model, unnormalised: x (13,), u (4,) -> (13,)."""
    def fx(xx: np.ndarray) -> np.ndarray:
        return np.array(rate_command_dynamics(xx, u, a_ext, rate_time_constant_s), float)
    k1 = fx(x)
    k2 = fx(x + 0.5 * dt_s * k1)
    k3 = fx(x + 0.5 * dt_s * k2)
    k4 = fx(x + dt_s * k3)
    return x + dt_s / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def casadi_dynamics(params: VehicleParams) -> ca.Function:
    """Eq. 1 as a CasADi SX function f(x[13], u[4], a_ext[3]) -> x_dot[13]."""
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    a_ext = ca.SX.sym("a_ext", 3)
    return ca.Function("f_quad", [x, u, a_ext], [ca.vertcat(*dynamics(x, u, a_ext, params))],
                       ["x", "u", "a_ext"], ["x_dot"])


def casadi_rk4(params: VehicleParams, dt_s: float) -> ca.Function:
    """Eq. 2 as a CasADi SX function f_RK(x[13], u[4], a_ext[3]) -> x_next[13]."""
    fc = casadi_dynamics(params)
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    a_ext = ca.SX.sym("a_ext", 3)
    k1 = fc(x, u, a_ext)
    k2 = fc(x + 0.5 * dt_s * k1, u, a_ext)
    k3 = fc(x + 0.5 * dt_s * k2, u, a_ext)
    k4 = fc(x + dt_s * k3, u, a_ext)
    return ca.Function("f_rk4", [x, u, a_ext], [x + dt_s / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)],
                       ["x", "u", "a_ext"], ["x_next"])


def hover_state(p_W_m: Sequence[float] = (0.0, 0.0, 0.0), yaw_rad: float = 0.0) -> np.ndarray:
    """A state at rest at p_W_m with the given yaw, shape (13,)."""
    x = np.zeros(NX)
    x[0:3] = p_W_m
    x[6] = np.cos(yaw_rad / 2.0)
    x[9] = np.sin(yaw_rad / 2.0)
    return x
