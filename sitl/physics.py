"""The simulated airframe and its flight controller's inner loops, at the physics rate.

This is the plant the service flies, so it shares no code and no parameter with the
service's model (kinojgm_onboard/model.py, config/default.yaml): its own rigid body with
the full inertia, rotors whose thrust is k w^2 behind a first-order motor lag, drag
linear in the velocity, and PX4's inner loops as PX4 structures them (mc_att_control's
attitude P, mc_rate_control's rate P/I/D/FF with the D term on the filtered angular
acceleration, the control allocator's mixer told a geometry that is not the true one,
with thrust given up first when a rotor saturates). A test scans the imports.

One physics step (RK4, default 1/400 s) runs, in this order: the attitude loop (in
attitude mode), the rate loop, the allocation, then the rotors and the rigid body with
the disturbance e_f, and a ground contact at z = 0. The loop runs compiled (numba) ``n``
steps per call, so hundreds of simulated seconds take a few real ones.

Extended state xs (NXS,) = [p_W (3) m, v_W (3) m/s, q_WB (4) w,x,y,z, w_B (3) rad/s,
rotor speeds (4) rad/s, rate integrator (3), filtered angular acceleration (3) rad/s^2,
last body rates (3) rad/s]: the first 13 are the vehicle state a flight controller
reports. Command cmd (10,) = [q_sp_WB (4, ENU/FLU), w_sp_B (3) rad/s, thrust (1,
normalised 0..1), use_rates (1: follow w_sp_B, 0: follow q_sp_WB), armed (1: 0 stops the
rotors)].
"""

from __future__ import annotations

import dataclasses
import math

import numba
import numpy as np

from sitl.config import G_MPS2, AirframeSettings, InnerLoopSettings, PhysicsSettings

NXS = 26
NCMD = 10
_ROT, _INT, _DW, _WPREV = 13, 17, 20, 23     # offsets in xs

# the parameter vector the compiled step reads (one array, so numba compiles one signature)
(_M, _JX, _JY, _JZ, _ARM, _KF, _KM, _WMAX, _TAU_M, _DX, _DY, _DZ, _ATT, _RP, _RI, _RD, _RFF,
 _ILIM, _RMAX, _DTERM, _SCALE, _DT) = (0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 15, 18, 21,
                                       24, 27, 30, 33, 34, 37)
NPAR = 38


def sim_airframe(airframe: AirframeSettings, physics: PhysicsSettings) -> AirframeSettings:
    """The airframe the SITL simulates: the rotors' thrust coefficient rescaled when
    physics.hover_thrust is set."""
    if physics.hover_thrust is None:
        return airframe
    t_max = airframe.mass_kg * G_MPS2 / (4.0 * physics.hover_thrust)
    return dataclasses.replace(airframe, thrust_coeff_N_per_radps2=t_max /
                               airframe.rotor_speed_max_radps ** 2)


def parameter_vector(airframe: AirframeSettings, physics: PhysicsSettings,
                     inner: InnerLoopSettings) -> np.ndarray:
    """The numbers the compiled step reads, shape (NPAR,)."""
    par = np.zeros(NPAR)
    par[_M] = airframe.mass_kg
    par[_JX:_JX + 3] = airframe.inertia_kgm2
    par[_ARM] = airframe.arm_length_m
    par[_KF] = airframe.thrust_coeff_N_per_radps2
    par[_KM] = airframe.torque_coeff_m
    par[_WMAX] = airframe.rotor_speed_max_radps
    par[_TAU_M] = physics.motor_time_constant_s
    par[_DX:_DX + 3] = physics.drag_body_per_s
    par[_ATT:_ATT + 3] = inner.attitude_gain
    par[_RP:_RP + 3] = inner.rate_p
    par[_RI:_RI + 3] = inner.rate_i
    par[_RD:_RD + 3] = inner.rate_d
    par[_RFF:_RFF + 3] = inner.rate_ff
    par[_ILIM:_ILIM + 3] = inner.rate_int_lim
    par[_RMAX:_RMAX + 3] = np.deg2rad(inner.max_rate_dps)
    par[_DTERM] = inner.dterm_cutoff_hz
    # The allocation turns the rate loop's torque (N m as the allocation is told the rotors:
    # CA_ROTOR_CT at full throttle, CA_ROTOR_KM, the true arm) into rotor commands, so the
    # torque that results is the true rotors' T_max / CA_ROTOR_CT times it.
    d = airframe.arm_length_m / math.sqrt(2.0)
    par[_SCALE] = par[_SCALE + 1] = 1.0 / (inner.rotor_ct_N * d)
    par[_SCALE + 2] = 1.0 / (inner.rotor_ct_N * inner.rotor_km_m) if inner.rotor_km_m > 0 else 0.0
    par[_DT] = 1.0 / physics.rate_hz
    return par


@numba.njit(cache=True)
def rate_loop(w_sp, w, state, dt, par, out_torque, landed=False):
    """mc_rate_control: the normalised torque (3,) for body-rate setpoint w_sp (3,) at
    rates w (3,); state = [integrator (3), filtered angular acceleration (3), last rates
    (3)] (9,), updated in place. Landed, the integrator holds (PX4's RateControl::update
    integrates only when not landed): the ground holds the rates at 0 against any
    setpoint, and an integrator wound up there tipped the vehicle at lift-off."""
    alpha = dt / (dt + 1.0 / (2.0 * math.pi * par[_DTERM]))
    for i in range(3):
        e = w_sp[i] - w[i]
        dw = (w[i] - state[6 + i]) / dt
        state[3 + i] += alpha * (dw - state[3 + i])
        state[6 + i] = w[i]
        u = par[_RP + i] * e + state[i] - par[_RD + i] * state[3 + i] + par[_RFF + i] * w_sp[i]
        out_torque[i] = min(max(u, -1.0), 1.0)
        if not landed:
            lim = par[_ILIM + i]
            state[i] = min(max(state[i] + par[_RI + i] * e * dt, -lim), lim)


@numba.njit(cache=True)
def attitude_loop(q, q_sp, par, out_w_sp):
    """mc_att_control's P loop: body-rate setpoint (3,) from attitude q (4,) to q_sp (4,)."""
    # q_err = q^-1 (x) q_sp
    aw, ax, ay, az = q[0], -q[1], -q[2], -q[3]
    bw, bx, by, bz = q_sp[0], q_sp[1], q_sp[2], q_sp[3]
    ew = aw * bw - ax * bx - ay * by - az * bz
    ex = aw * bx + ax * bw + ay * bz - az * by
    ey = aw * by - ax * bz + ay * bw + az * bx
    ez = aw * bz + ax * by - ay * bx + az * bw
    sign = 1.0 if ew >= 0.0 else -1.0
    out_w_sp[0] = 2.0 * par[_ATT] * sign * ex
    out_w_sp[1] = 2.0 * par[_ATT + 1] * sign * ey
    out_w_sp[2] = 2.0 * par[_ATT + 2] * sign * ez


# each rotor's sign in roll, pitch and yaw torque (X layout, FLU: 0 front-left, 1 rear-left,
# 2 rear-right, 3 front-right; rotors 0 and 2 turn one way)
X_MIX = np.array([[1.0, -1.0, 1.0], [1.0, 1.0, -1.0], [-1.0, 1.0, 1.0], [-1.0, -1.0, -1.0]])


@numba.njit(cache=True)
def allocate(thrust, torque, mix, out_u):
    """The control allocator: rotor commands (4,) in 0..1 from normalised collective
    thrust and the torque's rotor shares (3,), with each rotor's signs mix (4, 3), giving
    up thrust before torque when a rotor saturates (PX4's desaturation without airmode)."""
    for i in range(4):
        out_u[i] = (mix[i, 0] * torque[0] + mix[i, 1] * torque[1] + mix[i, 2] * torque[2]) / 4.0
    hi = max(max(out_u[0], out_u[1]), max(out_u[2], out_u[3]))
    lo = min(min(out_u[0], out_u[1]), min(out_u[2], out_u[3]))
    t = thrust
    if hi - lo > 1.0:                           # torque alone saturates: scale it down
        s = 1.0 / (hi - lo)
        for i in range(4):
            out_u[i] *= s
        hi, lo = hi * s, lo * s
    if t + hi > 1.0:
        t = 1.0 - hi
    if t + lo < 0.0 and thrust > 0.0:
        t = -lo if -lo + hi <= 1.0 else t
    for i in range(4):
        out_u[i] = min(max(out_u[i] + t, 0.0), 1.0)


@numba.njit(cache=True)
def _deriv(s, w_cmd, a_ext, par, out):
    """Time derivative of [p, v, q, w, rotor speeds] (17,) with rotor commands w_cmd (4,)."""
    qw, qx, qy, qz = s[6], s[7], s[8], s[9]
    wx, wy, wz = s[10], s[11], s[12]
    kf, km, arm = par[_KF], par[_KM], par[_ARM] / math.sqrt(2.0)
    t0, t1 = kf * s[13] * s[13], kf * s[14] * s[14]         # rotor thrusts (no allocation:
    t2, t3 = kf * s[15] * s[15], kf * s[16] * s[16]         # four RK4 stages a step)
    c = (t0 + t1 + t2 + t3) / par[_M]
    # R_WB columns
    r00 = 1 - 2 * (qy * qy + qz * qz)
    r01 = 2 * (qx * qy - qw * qz)
    r02 = 2 * (qx * qz + qw * qy)
    r10 = 2 * (qx * qy + qw * qz)
    r11 = 1 - 2 * (qx * qx + qz * qz)
    r12 = 2 * (qy * qz - qw * qx)
    r20 = 2 * (qx * qz - qw * qy)
    r21 = 2 * (qy * qz + qw * qx)
    r22 = 1 - 2 * (qx * qx + qy * qy)
    vx, vy, vz = s[3], s[4], s[5]
    vbx = r00 * vx + r10 * vy + r20 * vz
    vby = r01 * vx + r11 * vy + r21 * vz
    vbz = r02 * vx + r12 * vy + r22 * vz
    dbx, dby, dbz = -par[_DX] * vbx, -par[_DY] * vby, -par[_DZ] * vbz + c
    out[0], out[1], out[2] = vx, vy, vz
    out[3] = r00 * dbx + r01 * dby + r02 * dbz + a_ext[0]
    out[4] = r10 * dbx + r11 * dby + r12 * dbz + a_ext[1]
    out[5] = r20 * dbx + r21 * dby + r22 * dbz + a_ext[2] - G_MPS2
    out[6] = 0.5 * (-qx * wx - qy * wy - qz * wz)
    out[7] = 0.5 * (qw * wx + qy * wz - qz * wy)
    out[8] = 0.5 * (qw * wy - qx * wz + qz * wx)
    out[9] = 0.5 * (qw * wz + qx * wy - qy * wx)
    jx, jy, jz = par[_JX], par[_JY], par[_JZ]
    tx = arm * (t0 + t1 - t2 - t3)
    ty = arm * (-t0 + t1 + t2 - t3)
    tz = km * (t0 - t1 + t2 - t3)
    out[10] = (tx - (jz - jy) * wy * wz) / jx
    out[11] = (ty - (jx - jz) * wz * wx) / jy
    out[12] = (tz - (jy - jx) * wx * wy) / jz
    tau = par[_TAU_M]
    for i in range(4):
        out[13 + i] = (w_cmd[i] - s[13 + i]) / tau if tau > 0.0 else 0.0


@numba.njit(cache=True)
def inner_loops(s, cmd, dt, par, mix, w_cmd):
    """The flight controller's inner loops for one physics step: rotor speed commands
    w_cmd (4,) for command cmd (NCMD,) in state s (NXS,) (its controller part updated)."""
    w_sp, torque, u = np.empty(3), np.empty(3), np.empty(4)
    if cmd[8] > 0.5:
        for i in range(3):
            w_sp[i] = cmd[4 + i]
    else:
        attitude_loop(s[6:10], cmd[0:4], par, w_sp)
    for i in range(3):
        w_sp[i] = min(max(w_sp[i], -par[_RMAX + i]), par[_RMAX + i])
    if cmd[9] > 0.5:
        rate_loop(w_sp, s[10:13], s[_INT:NXS], dt, par, torque, s[2] <= 0.0)
        for i in range(3):
            torque[i] *= par[_SCALE + i]        # torque -> each rotor's share
        allocate(min(max(cmd[7], 0.0), 1.0), torque, mix, u)
        for i in range(4):
            w_cmd[i] = par[_WMAX] * math.sqrt(u[i])   # THR_MDL_FAC = 1: thrust ~ u
    else:
        for i in range(9):
            s[_INT + i] = 0.0
        for i in range(4):
            w_cmd[i] = 0.0


@numba.njit(cache=True)
def advance_native(xs, cmd, a_ext, par):
    """Run len(a_ext) physics steps with cmd (NCMD,) held; xs (NXS,), a_ext (n, 3).
    Returns the state after every step, (n, NXS)."""
    n = a_ext.shape[0]
    out = np.empty((n, NXS))
    s = xs.copy()
    dt = par[_DT]
    w_cmd = np.empty(4)
    k1, k2, k3, k4, tmp = (np.empty(17), np.empty(17), np.empty(17), np.empty(17),
                           np.empty(17))
    for step in range(n):
        inner_loops(s, cmd, dt, par, X_MIX, w_cmd)
        if par[_TAU_M] <= 0.0:
            for i in range(4):
                s[13 + i] = w_cmd[i]
        ext = a_ext[step]
        _deriv(s, w_cmd, ext, par, k1)
        for i in range(17):
            tmp[i] = s[i] + 0.5 * dt * k1[i]
        _deriv(tmp, w_cmd, ext, par, k2)
        for i in range(17):
            tmp[i] = s[i] + 0.5 * dt * k2[i]
        _deriv(tmp, w_cmd, ext, par, k3)
        for i in range(17):
            tmp[i] = s[i] + dt * k3[i]
        _deriv(tmp, w_cmd, ext, par, k4)
        for i in range(17):
            s[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        qn = math.sqrt(s[6] ** 2 + s[7] ** 2 + s[8] ** 2 + s[9] ** 2)
        for i in range(6, 10):
            s[i] /= qn
        if s[2] <= 0.0:     # the ground holds the vehicle at z = 0, stops it sliding, turning
            s[2] = 0.0
            s[3] = 0.0
            s[4] = 0.0
            s[5] = max(s[5], 0.0)
            s[10] = 0.0
            s[11] = 0.0
            s[12] = 0.0
        out[step] = s
    return out


def _rotmat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


class QuadrotorPhysics:
    """The native backend: steps the extended state xs (NXS,) n physics steps at a time."""

    def __init__(self, airframe: AirframeSettings, physics: PhysicsSettings,
                 inner: InnerLoopSettings) -> None:
        self.airframe = sim_airframe(airframe, physics)
        self.dt_s = 1.0 / physics.rate_hz
        self._drag = np.asarray(physics.drag_body_per_s, float)
        self._par = parameter_vector(self.airframe, physics, inner)

    def hover(self, xs: np.ndarray) -> None:
        """Set the rotors of xs (NXS,) in place to the speed that holds the vehicle up."""
        a = self.airframe
        xs[_ROT:_ROT + 4] = math.sqrt(a.mass_kg * G_MPS2 / (4.0 * a.thrust_coeff_N_per_radps2))

    def advance(self, xs: np.ndarray, cmd: np.ndarray, a_ext_W: np.ndarray) -> np.ndarray:
        """Run len(a_ext_W) physics steps with cmd (NCMD,) held: xs (NXS,), a_ext_W (n, 3).

        Returns the state after every step, shape (n, NXS).
        """
        return advance_native(np.asarray(xs, float), np.asarray(cmd, float),
                              np.ascontiguousarray(a_ext_W, float), self._par)

    def specific_force_B(self, xs: np.ndarray, a_ext_W: np.ndarray) -> np.ndarray:
        """What an accelerometer reads (FLU, m/s^2, gravity excluded) in state xs (NXS,)."""
        R = _rotmat(xs[6:10])
        a = self.airframe
        thrust = a.thrust_coeff_N_per_radps2 * float(np.sum(xs[_ROT:_ROT + 4] ** 2)) / a.mass_kg
        if xs[2] <= 0.0 and thrust < G_MPS2:
            # On the ground the ground's push makes up the rest of 1 g.
            return R.T @ np.array([0.0, 0.0, G_MPS2])
        v_B = R.T @ xs[3:6]
        return np.array([0.0, 0.0, thrust]) + R.T @ np.asarray(a_ext_W, float) - self._drag * v_B
