"""GP-MPC: the paper's Eq. 7 by real-time iteration, over the inner loop it commands.

Optimal control problem, N intervals of Ts (multiple shooting), u_k = [a_c, w_cmd_B]:
  min  sum_k 1/2 |x_k - xref_k|^2_Q + 1/2 |u_k - u_hover|^2_R + rho (s_k + s_k^2 / 200)
       + 1/2 |x_N - xref_N|^2_QN + 1/2 |u_0 - u_sent|^2_Rd
  s.t. x_{k+1} = f_RK4(x_k, u_k, e_f) + B_d g(v_k)   Eq. 2 / Eq. 3 (g: the GP mean, Eq. 6)
       x_0 = x_hat                                  the estimate
       a_min <= a_c <= a_max, |w_cmd| <= w_max      thrust (both at the estimated
                                                    thrust scale: a_min_mps2) and
                                                    rate bounds
       A_k p_k <= b_k + s_k,  s_k >= 0              the safe corridor (Eq. 7), soft; its
                                                    walls taken at the reference altitude
                                                    (level_walls), each reference kept
                                                    inside it (admit_reference), a face
                                                    the vehicle is outside of eased to
                                                    where it can be (admit_vehicle; off
                                                    by default)
       T [qx, qy]_k <= t + s_k                      the tilt bound (an octagon, linear in
                                                    the state: tilt_rows), soft
The last term (not in the paper; weight_thrust_change, weight_rate_change, both 0 by
default) damps the command's change from the one last sent (u_sent). On the thrust it
ends the tick-by-tick alternation behind motors slower than the model's instant thrust,
at a cost in time and tracking; on the rates it delays the commands, and a slow rate
loop's limit cycle got worse (docs/benchmarks/vehicles.md).
The model f is Eq. 1's kinematics with the flight controller's rate loop as a first-order
response (model.rate_command_dynamics): the setpoint the service sends is u_0 itself,
body rates and a thrust the rate loop follows, which is what PX4's OFFBOARD and
ArduPilot's GUIDED_NOGPS take.
The ``model`` setting picks KinoJGM's GP-MPC (e_f and g), the 'Wu' NMPC (e_f only) or a
nominal MPC (neither).

Real-time iteration: each tick makes one Gauss-Newton SQP step from the previous solution
shifted by one interval, as acados does. One CasADi function (``ocp_qp``: one stage's
linearisation mapped over the horizon) writes the step's QP in HPIPM's stage-wise form
straight into the buffers HPIPM solves from (control/hpipm.py); the Gauss-Newton Hessian
of this cost is constant and diagonal, so only the dynamics, gradients and bounds change.
That function and the defect check run compiled to C when use_compiled() is given a cache
(kinojgm_onboard/compiled.py); the reference, e_f, the corridor and the GP's numbers are
its parameters, so neither a new route nor a GP refit (set_gp) recompiles. A step whose
result is not finite, or whose dynamics do not close, is rejected: the controller falls
back to the shifted previous plan, then to a hover setpoint, and says so in its output.

Frames: ENU/FLU. Inputs are validated; arrays carry their shapes in the docstrings.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import TYPE_CHECKING, Optional

import casadi as ca
import numpy as np

from kinojgm_onboard.config import G_MPS2, HOVER_THRUST_RANGE, MPCSettings, VehicleParams
from kinojgm_onboard.control.gp import GPResidual
from kinojgm_onboard.control.hpipm import STATUS, HpipmOcpQp, OcpQpDims
from kinojgm_onboard.control.native_call import InterpretedCall, NativeCall
from kinojgm_onboard.model import NU_RATES as NU
from kinojgm_onboard.model import NX, rate_command_dynamics

if TYPE_CHECKING:                     # the cache does I/O; the core is only given one
    from kinojgm_onboard.compiled import CompiledSet, SolverCache

BIG = 1e6
U_HOVER = np.array([G_MPS2, 0.0, 0.0, 0.0])   # [a_c, w_cmd] at hover
MAX_DEFECT = 20.0  # a step whose dynamics miss by more than this (any unit) is rejected
# the tick parameters' tail after the reference: e_f (3), a_max, the rate time constants
# (3), u_sent (NU)
P_TICK_TAIL = 7 + NU
TILT_FACES = 8     # the tilt bound's polygon
TILT_ROW_SCALE = 20.0   # a unit of slack is 1/20 of sin(tilt / 2) (about 6 degrees)
WALL_MAX_NZ = 0.5       # a corridor face with |n_z| below this (within 30 deg of vertical) is a wall
HARD_BRAKE_OF_TILT = 0.8   # the hardest stop asked for: this share of g tan(max_tilt)


def tilt_rows(max_tilt_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """The tilt bound as rows T (TILT_FACES, 2), t (TILT_FACES,) with T [qx, qy] <= t.

    Tilt is 2 asin(|(qx, qy)|) whatever the yaw, so tilt <= max_tilt is a disc in
    (qx, qy): linear in the state, its rows stay exact when the OCP is linearised (a
    bound on 1 - 2 (qx^2 + qy^2) has no gradient at level). An octagon with its corners
    on the disc; scaled so its slack weighs like the corridor's.
    """
    angles = np.arange(TILT_FACES) * 2.0 * np.pi / TILT_FACES
    T = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    t = np.full(TILT_FACES, np.sin(np.deg2rad(max_tilt_deg) / 2.0) * np.cos(np.pi / TILT_FACES))
    return TILT_ROW_SCALE * T, TILT_ROW_SCALE * t


def level_walls(A: np.ndarray, b: np.ndarray, z_ref_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Corridor rows A (S, K, 3), b (S, K) with every wall (|n_z| < WALL_MAX_NZ) taken at
    its stage's reference altitude z_ref_m (S,): n_x x + n_y y <= b - n_z z_ref.

    Why: the slack's exact penalty pulls the path along a violated face's normal at rho
    per metre, and the vertical is the channel the thrust moves at once. A pillar's face
    comes out tilted by a few degrees (the voxel points DecompUtil's planes touch), so
    wherever the path left a face the cheapest way back was down: at the optimum the
    altitude gives way by rho n_z / Q_z (0.8-2 m at n_z 0.05-0.13). At a hold pressed
    against a face by the wind, that thrust swung between its bounds and the vehicle sank
    into the ground (held-out case 700015, docs/notes.md). At the reference altitude each
    row is unchanged; floors, ceilings and steep faces (|n_z| >= WALL_MAX_NZ) keep theirs.
    """
    nz = A[..., 2]
    wall = np.abs(nz) < WALL_MAX_NZ                 # padding rows (A = 0) stay as they are
    A_level = A.copy()
    A_level[..., 2] = np.where(wall, 0.0, nz)
    return A_level, b - np.where(wall, nz * z_ref_m[:, None], 0.0)


def admit_reference(A: np.ndarray, b: np.ndarray, p_ref_m: np.ndarray,
                    margin_m: float) -> np.ndarray:
    """The corridor's b (S, K) with each face that stage k's reference p_ref_m[k] (S, 3)
    lies within margin_m of (inside, or outside by at most margin_m) moved out to leave
    the reference margin_m inside; A (S, K, 3).

    Why: the corridor's planes may pass through the route (Polyhedron.shrunk stops at the
    segment; a DecompUtil plane can cut close to a segment's end), so a vehicle holding
    its reference sat on a face. Any error outwards then cost the slack's exact penalty,
    any error inwards nothing: the QP's answer flipped tick by tick, and with the wind
    pushing against the face the thrust swung between its bounds (0.05 and 0.9). A face
    the reference is further outside is a route the map has since closed: it stays.
    """
    d = np.einsum("skj,sj->sk", A, p_ref_m) - b          # > 0: the reference is outside
    near = np.abs(d) <= margin_m                         # padding rows: d = -BIG
    return np.where(near, b + d + margin_m, b)


def hard_brake_mps2(max_tilt_deg: float) -> float:
    """The hardest deceleration asked of the vehicle (m/s^2): HARD_BRAKE_OF_TILT of what
    the tilt bound allows at hover, leaving the rest for wind and tracking."""
    return HARD_BRAKE_OF_TILT * G_MPS2 * float(np.tan(np.radians(max_tilt_deg)))


def admit_vehicle(A: np.ndarray, b: np.ndarray, p0_m: np.ndarray, v0_mps: np.ndarray,
                  t_s: np.ndarray, back_mps2: float, brake_mps2: float,
                  cap_m: float) -> np.ndarray:
    """The corridor's b (S, K) with each face the vehicle (at p0_m (3,), moving at
    v0_mps (3,)) is already outside of moved out to where the vehicle can be by stage
    time t_s (S,): its motion outwards stopped at brake_mps2, then pressing back in at
    back_mps2, 0 once back in; never more than cap_m out (the plane before the vehicle's
    radius was taken off it). A (S, K, 3); faces the vehicle is inside of stay.

    Why: stage 0 is the vehicle, so a face it is outside of cannot be met in the first
    stages, and the slack's exact penalty then asks for everything at once. On held-out
    case 2500015 a vehicle 0.085 m outside a face got rates at their bounds and a thrust
    of 0.74, 0.05, 0.05, 0.67, 0.90, dropped, and drifted into the pillar (docs/notes.md).
    The outward motion is still stopped hard: a gentle stop would let a vehicle that
    crossed a face towards an obstacle run on towards it.
    """
    d0 = np.einsum("skj,j->sk", A, p0_m) - b              # > 0: the vehicle is outside
    v_n = np.einsum("skj,j->sk", A, v0_mps)
    t = np.asarray(t_s, float)[:, None]
    t_stop = np.maximum(v_n, 0.0) / brake_mps2            # the outward motion stopped
    t1 = np.minimum(t, t_stop)
    t2 = np.maximum(t - t_stop, 0.0)                      # then (or at once) back in
    unavoidable = np.maximum(d0 + v_n * t1 - 0.5 * brake_mps2 * t1 ** 2
                             + np.minimum(v_n, 0.0) * t2 - 0.5 * back_mps2 * t2 ** 2, 0.0)
    scale = np.linalg.norm(A, axis=2)                       # rows are (nearly) unit normals
    return np.where(d0 > 0.0, b + np.minimum(unavoidable, cap_m * scale), b)


class MPCStatus(enum.Enum):
    OK = "ok"
    SHIFTED = "fallback_shifted"      # the step failed; the previous plan, shifted
    HOVER = "fallback_hover"          # no usable plan: level attitude, hover thrust
    REFUSED = "refused"               # the inputs were not usable (see reason)


@dataclass(frozen=True)
class MPCOutput:
    """What the flight controller gets, and what the service reports."""

    q_WB: np.ndarray            # (4,) attitude setpoint (ENU/FLU): the predicted next one
    thrust: float               # normalised collective thrust 0..1
    w_B_radps: np.ndarray       # (3,) body-rate command (FLU): the first input's rates
    u_first: np.ndarray         # (4,) first input [a_c (m/s^2), w_cmd_B (3) rad/s]
    predicted_x: np.ndarray     # (N + 1, 13)
    status: MPCStatus
    reason: str = ""
    qp_iterations: int = 0      # interior-point iterations of the tick's QP (0: no QP)


@dataclass(frozen=True)
class Corridor:
    """Per-stage half-spaces A p <= b: A (N + 1, K, 3), b (N + 1, K)."""

    A: np.ndarray
    b: np.ndarray

    @classmethod
    def unconstrained(cls, n_stages: int, faces: int) -> "Corridor":
        return cls(np.zeros((n_stages, faces, 3)), np.full((n_stages, faces), BIG))

    @classmethod
    def from_polyhedra(cls, polys: list, n_stages: int, faces: int) -> "Corridor":
        """One polyhedron per stage (the list is padded with its last one; rows past
        ``faces`` are dropped: the tightest first)."""
        A = np.zeros((n_stages, faces, 3))
        b = np.full((n_stages, faces), BIG)
        for k in range(n_stages):
            poly = polys[min(k, len(polys) - 1)]
            rows = min(faces, len(poly.b))
            A[k, :rows] = poly.A[:rows]
            b[k, :rows] = poly.b[:rows]
        return cls(A, b)


class GPMPC:
    """The tracking controller: call :meth:`step` every Ts with the state and reference."""

    def __init__(self, vehicle: VehicleParams, settings: MPCSettings,
                 gp: Optional[GPResidual] = None) -> None:
        if settings.model == "gp_mpc" and gp is None:
            raise ValueError("mpc.model is gp_mpc but no GP model was given")
        self.vehicle, self.s = vehicle, settings
        self.gp = gp if settings.model == "gp_mpc" else None
        self.N, self.K = settings.horizon, settings.corridor_faces
        # the GP's numbers are parameters of the OCP, laid out for this many points
        self.gp_inducing = self.gp.max_inducing if self.gp is not None else 0
        self.gp_parameters = (self.gp.parameters(self.gp_inducing) if self.gp is not None
                              else np.zeros(0))
        self.hover_thrust = vehicle.hover_thrust          # normalised; set_hover_thrust()
        self.rate_time_constant_s = np.array(settings.rate_time_constant_s, float)  # (3,)
        self._build()
        self._w: Optional[np.ndarray] = None       # the last solution
        self.u_sent = U_HOVER.copy()               # the last u_0 output (4,), Rd's origin
        self._prepared = False                     # prepare() filled the QP's buffers
        self._xref: Optional[np.ndarray] = None    # the prepared tick's reference
        self.qp_iterations = 0                     # of the last QP
        self.compiled: Optional["CompiledSet"] = None  # set by use_compiled()

    # ------------------------------------------------------------ building
    def discrete_dynamics(self) -> ca.Function:
        """Eq. 3 with the current rate time constants: f_disc(x, u, e_f[, gp]) -> x_next."""
        F = self._stage_dynamics()
        x, u, e_f = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("e_f", 3)
        env = ca.vertcat(e_f, ca.DM(self.rate_time_constant_s))
        if self.gp is None:
            return ca.Function("f_disc", [x, u, e_f], [F(x, u, env)])
        theta = ca.SX.sym("gp", len(self.gp_parameters))
        return ca.Function("f_disc", [x, u, e_f, theta], [F(x, u, env, theta)])

    def _stage_dynamics(self) -> ca.Function:
        """Eq. 3: x_{k+1} = f_RK4(x_k, u_k, e_f) + B_d g(v_k).

        f_RK4 is Eq. 2 (with e_f unless the model is nominal); g is the GP's mean residual
        acceleration at the stage's velocity, entering position and velocity through
        B_d = [Ts^2 / 2 I; Ts I; 0] (held over the interval, as in Eq. 3). Inputs x, u,
        env = [e_f (3), the rate time constants (3)] (parameters, so an estimate moves
        them without a recompile) and, for gp_mpc, the GP's numbers (``gp_parameters``).
        """
        s = self.s
        x = ca.SX.sym("x", NX)
        u = ca.SX.sym("u", NU)
        env = ca.SX.sym("env", 6)
        a = env[0:3] if s.model in ("gp_mpc", "nmpc") else ca.SX.zeros(3)
        tau = [env[3], env[4], env[5]]

        def f(xx):
            return ca.vertcat(*rate_command_dynamics(xx, u, a, tau))

        h = s.dt_s
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x_next = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if self.gp is None:
            return ca.Function("f_stage", [x, u, env], [x_next])
        theta = ca.SX.sym("gp", len(self.gp_parameters))
        g = GPResidual.casadi_mean_of(x[3:6], theta, self.gp_inducing)
        x_next = x_next + ca.vertcat(0.5 * h * h * g, h * g, ca.SX.zeros(NX - 6))
        return ca.Function("f_stage", [x, u, env, theta], [x_next])

    def _build(self) -> None:
        s, N, K = self.s, self.N, self.K
        F = self._stage_dynamics()
        nu = NU + 1                                   # per stage: a_c, w_cmd (3), slack
        nz = NX + nu
        self.nw, self._nz = N * nz + NX, nz
        n_gp = len(self.gp_parameters)
        # one stage of Eq. 3, linearised (Gauss-Newton: the dynamics' Jacobians), as one
        # function mapped over the horizon: small C, the same loop acados runs
        x, xn = ca.SX.sym("x", NX), ca.SX.sym("xn", NX)
        u, env = ca.SX.sym("u", nu), ca.SX.sym("env", 6)
        theta = ca.SX.sym("gp", n_gp)
        stage = [env, theta] if self.gp is not None else [env]
        f = F(x, u[:NU], *stage)
        lin = ca.Function("stage_lin", [x, u, xn, *stage], [
            ca.densify(ca.jacobian(f, x)), ca.densify(ca.jacobian(f, u)), f - xn])
        gap = ca.Function("stage_gap", [x, u, xn, *stage], [f - xn])
        shared = list(range(3, 3 + len(stage)))          # env and the GP: one per horizon
        lin_n = lin.map("stage_lin_n", "serial", N, shared, [])
        gap_n = gap.map("stage_gap_n", "serial", N, shared, [])
        # the decision vector w = [x_0, u_0, s_0, ..., x_{N-1}, u_{N-1}, s_{N-1}, x_N] and
        # the parameters, in three groups by how often they change: the reference and e_f
        # and a_max (every tick), the corridor (with the route), the GP's numbers (refits)
        w = ca.MX.sym("w", self.nw)
        p_tick = ca.MX.sym("p_tick", NX * (N + 1) + P_TICK_TAIL)
        p_corr = ca.MX.sym("p_corr", 4 * K * (N + 1))
        p_gp = ca.MX.sym("p_gp", n_gp)
        W = ca.reshape(w[:N * nz], nz, N)
        X, U, x_N = W[:NX, :], W[NX:, :], w[N * nz:]
        X_next = ca.horzcat(X[:, 1:], x_N)
        xref = ca.reshape(p_tick[:NX * (N + 1)], NX, N + 1)
        o = NX * (N + 1)
        env_mx = ca.vertcat(p_tick[o:o + 3], p_tick[o + 4:o + 7])      # e_f, rate taus
        a_max = p_tick[o + 3]
        a_min = self._a_min_of(a_max)
        u_sent = p_tick[o + 7:o + 7 + NU]
        stage_mx = [env_mx, p_gp] if self.gp is not None else [env_mx]
        A, B, b = lin_n(X, U, X_next, *stage_mx)
        # the cost's Gauss-Newton Hessian is constant and diagonal (set once, below); its
        # gradient at w:  Q (x_k - xref_k), R (u_k - u_hover), rho + rho s_k / 100, with
        # u_hover = [g, 0, 0, 0], and at stage 0 Rd (u_0 - u_sent)
        qd = self.state_weights()
        q = ca.horzcat(ca.repmat(ca.DM(qd), 1, N) * (X - xref[:, :N]),
                       qd * s.terminal_scale * (x_N - xref[:, N]))
        rho = s.slack_weight
        r = ca.vertcat(s.weight_thrust * (U[0, :] - G_MPS2),
                       s.weight_rate_command * U[1:NU, :],
                       rho + 0.01 * rho * U[NU, :])
        r[:NU, 0] += ca.DM(self.change_weights()) * (U[:NU, 0] - u_sent)
        # bounds on the step du: thrust, rates, and the slack's s >= 0 (no upper bound)
        w_max = ca.DM(np.asarray(s.max_rate_radps, float))
        lbu = ca.vertcat(a_min - U[0, :], -ca.repmat(w_max, 1, N) - U[1:NU, :], -U[NU, :])
        ubu = ca.vertcat(a_max - U[0, :], ca.repmat(w_max, 1, N) - U[1:NU, :],
                         ca.MX.zeros(1, N))
        # Eq. 7's corridor at stages 1..N-1, soft: A_k p_k <= b_k + s_k, linearised as
        # [A_k 0] dx_k - ds_k <= b_k + s_k - A_k p_k
        cA = ca.reshape(p_corr[:3 * K * (N + 1)], 3 * K, N + 1)
        cb = ca.reshape(p_corr[3 * K * (N + 1):], K, N + 1)
        Ap = sum(cA[j * K:(j + 1) * K, 1:N] * ca.repmat(X[j, 1:N], K, 1) for j in range(3))
        # the tilt bound at stages 1..N-1, soft with the same slack (tilt_rows)
        T, t_b = tilt_rows(s.max_tilt_deg)
        tilt_ug = ca.DM(t_b) - ca.mtimes(ca.DM(T), X[7:9, 1:N]) + \
            ca.repmat(U[NU, 1:N], len(t_b), 1)
        ug = ca.vertcat(cb[:, 1:N] + ca.repmat(U[NU, 1:N], K, 1) - Ap, tilt_ug)
        params = [p_tick, p_corr] + ([p_gp] if self.gp is not None else [])
        ocp_qp = ca.Function("ocp_qp", [w, *params], [A, B, b, q, r, lbu, ubu, ug])
        # the dynamics defect of a candidate step, to accept or reject it
        defect = ca.Function("defect", [w, *params],
                             [ca.norm_inf(gap_n(X, U, X_next, *stage_mx))])
        self._interpreted = {"ocp_qp": ocp_qp, "defect": defect}
        self._allocate(qd)
        self._exact: Optional[tuple] = None           # solve_exact()'s IPOPT, built on use

    def input_weights(self) -> np.ndarray:
        """The stage weights (4,) on [a_c - g, w_cmd] (the slack's are separate)."""
        s = self.s
        return np.array([s.weight_thrust] + [s.weight_rate_command] * (NU - 1))

    def change_weights(self) -> np.ndarray:
        """The first stage's weights Rd (4,) on [a_c, w_cmd] - u_sent."""
        s = self.s
        return np.array([s.weight_thrust_change] + [s.weight_rate_change] * (NU - 1))

    def state_weights(self) -> np.ndarray:
        """The stage weights (13,) on position, velocity, attitude and body rates."""
        s = self.s
        return np.concatenate([[s.weight_position] * 3, [s.weight_velocity] * 3,
                               [s.weight_attitude] * 4, [s.weight_rates] * 3])

    def _allocate(self, qd: np.ndarray) -> None:
        """The numpy buffers: the QP functions' inputs, HPIPM's QP (its constant Hessian
        set here, qd (13,) the state weights) and the step it returns."""
        s, N, K, nz, nu = self.s, self.N, self.K, self._nz, NU + 1
        rho = s.slack_weight
        self._w0 = np.zeros(self.nw)                  # the linearisation point
        self._w_try = np.zeros(self.nw)               # a candidate w0 + dw
        self._dw = np.zeros(self.nw)
        self._p = [np.zeros(NX * (N + 1) + P_TICK_TAIL), np.zeros(4 * K * (N + 1))] + \
            ([self.gp_parameters] if self.gp is not None else [])   # set_gp writes it
        self._defect_out = np.zeros(1)
        ubu_free = np.zeros((N + 1, nu), bool)
        ubu_free[:, NU] = True
        self.qp = HpipmOcpQp(
            OcpQpDims(nx=[NX] * (N + 1), nu=[nu] * N + [0], nbx=[NX] + [0] * N,
                      nbu=[nu] * N + [0], ng=[0] + [K + TILT_FACES] * (N - 1) + [0]),
            self._dw, [k * nz for k in range(N + 1)], [k * nz + NX for k in range(N)] + [0],
            mode=s.hpipm_mode, iter_max=s.qp_max_iter, ubu_free=ubu_free,
            lg_free=np.ones((N + 1, K + TILT_FACES), bool))
        qp = self.qp
        qp.Q[:N] = np.diag(qd)
        qp.Q[N] = np.diag(qd * s.terminal_scale)
        qp.R[:N] = np.diag(np.r_[self.input_weights(), 0.01 * rho])
        qp.R[0] += np.diag(np.r_[self.change_weights(), 0.0])
        qp.D[1:N, NU, :] = -1.0                       # the slack's column of D_k
        qp.set_diagonal_hessian()
        qp.C[1:N, 7:9, K:] = tilt_rows(s.max_tilt_deg)[0].T   # constant: linear in q
        self._qp_out = [qp.A, qp.B, qp.b, qp.q, qp.r[:N], qp.lbu[:N], qp.ubu[:N], qp.ug[1:N]]
        self._calls = self._bind(None)
        self._corridor_key: Optional[np.ndarray] = None
        self._unconstrained = Corridor.unconstrained(N + 1, K)

    def _bind(self, compiled: Optional["CompiledSet"]) -> dict:
        """The QP-data and defect calls on the buffers: compiled, or interpreted."""
        ins = [self._w0, *self._p]
        ins_try = [self._w_try, *self._p]
        f = self._interpreted
        if compiled is None:
            return {"ocp_qp": InterpretedCall(f["ocp_qp"], ins, self._qp_out),
                    "defect": InterpretedCall(f["defect"], ins_try, [self._defect_out])}
        return {"ocp_qp": NativeCall(compiled.path, f["ocp_qp"], ins, self._qp_out),
                "defect": NativeCall(compiled.path, f["defect"], ins_try, [self._defect_out])}

    def _exact_solver(self) -> tuple:
        """The same OCP as an NLP, for IPOPT (the benchmark's converged reference): the
        solver, the bounds on w (nw,) and the mask (n_g,) of the equality rows."""
        s, N, K, nz = self.s, self.N, self.K, self._nz
        F = self._stage_dynamics()
        w = ca.SX.sym("w", self.nw)
        p_tick = ca.SX.sym("p_tick", NX * (N + 1) + P_TICK_TAIL)
        p_corr = ca.SX.sym("p_corr", 4 * K * (N + 1))
        p_gp = ca.SX.sym("p_gp", len(self.gp_parameters))
        xref = ca.reshape(p_tick[:NX * (N + 1)], NX, N + 1)
        o = NX * (N + 1)
        stage = [ca.vertcat(p_tick[o:o + 3], p_tick[o + 4:o + 7])] + (
            [p_gp] if self.gp is not None else [])
        T, t_b = tilt_rows(s.max_tilt_deg)
        cA = ca.reshape(p_corr[:3 * K * (N + 1)], 3 * K, N + 1)
        cb = ca.reshape(p_corr[3 * K * (N + 1):], K, N + 1)
        qd = self.state_weights()
        J, G = 0, []
        for k in range(N):
            xk, uk = w[k * nz:k * nz + NX], w[k * nz + NX:k * nz + NX + NU]
            sk = w[k * nz + nz - 1]
            x_next = w[(k + 1) * nz:(k + 1) * nz + NX]
            J += 0.5 * ca.sum1(qd * (xk - xref[:, k]) ** 2) + 0.5 * s.weight_thrust * \
                (uk[0] - G_MPS2) ** 2 + 0.5 * s.weight_rate_command * ca.sumsqr(uk[1:]) + \
                s.slack_weight * (sk + 0.005 * sk ** 2)
            G.append(F(xk, uk, *stage) - x_next)
            if k > 0:
                G.append(ca.reshape(cA[:, k], K, 3) @ xk[0:3] - cb[:, k] - sk)
                G.append(ca.mtimes(ca.DM(T), xk[7:9]) - t_b - sk)
        J += 0.5 * ca.sum1(qd * s.terminal_scale * (w[N * nz:] - xref[:, N]) ** 2)
        J += 0.5 * ca.sum1(ca.DM(self.change_weights()) *
                           (w[NX:NX + NU] - p_tick[o + 7:o + 7 + NU]) ** 2)
        eq = np.concatenate([np.r_[np.ones(NX), np.zeros(K + TILT_FACES if k else 0)]
                             for k in range(N)]).astype(bool)
        params = [p_tick, p_corr] + ([p_gp] if self.gp is not None else [])
        solver = ca.nlpsol("ocp", "ipopt", {"x": w, "p": ca.vertcat(*params), "f": J,
                                            "g": ca.vertcat(*G)},
                           {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                            "ipopt.max_iter": 200})
        lbw, ubw = np.full(self.nw, -BIG), np.full(self.nw, BIG)
        w_max = np.asarray(s.max_rate_radps, float)
        for k in range(N):
            lbw[k * nz + NX] = self.a_min_mps2       # both set anew by solve_exact
            ubw[k * nz + NX] = self.a_max_mps2
            lbw[k * nz + NX + 1:k * nz + NX + NU] = -w_max
            ubw[k * nz + NX + 1:k * nz + NX + NU] = w_max
            lbw[k * nz + NX + NU] = 0.0
        return solver, lbw, ubw, eq

    def use_compiled(self, cache: "SolverCache", build: bool = True) -> bool:
        """Evaluate the QP data and the defect by their compiled twins from ``cache``
        (compiling them first if ``build``; see kinojgm_onboard/compiled.py). Both forms
        compute the same numbers. Returns whether the compiled ones are now in use. Safe to
        call from another thread while ticks run: each tick reads the calls once."""
        found = cache.build(list(self._interpreted.values())) if build else \
            cache.load(list(self._interpreted.values()))
        if found is not None:
            self._calls = self._bind(found)
            self.compiled = found
        return found is not None

    @property
    def a_max_mps2(self) -> float:
        """The collective thrust bound per unit mass: max_thrust at the thrust scale the
        hover thrust implies (g per hover_thrust)."""
        return self.s.max_thrust * G_MPS2 / self.hover_thrust

    @property
    def a_min_mps2(self) -> float:
        """The least collective thrust per unit mass: min_thrust at the thrust scale the
        hover thrust implies, at most min_thrust_of_hover of the hover (g per hover_thrust).
        Below PX4's MPC_THR_MIN (0.12) the mixer has little torque to spare: RotorPy's PX4
        SIH airframe rolled against its rate command at 0.05. The cap keeps a descent for
        a vehicle that hovers near or under the floor (RotorPy's Hummingbird, 0.098)."""
        return float(self._a_min_of(self.a_max_mps2))

    def _a_min_of(self, a_max):
        """a_min_mps2 from a_max at the same thrust scale (a float or, in the OCP, the tick
        parameter), so the OCP derives it instead of taking it as a parameter of its own."""
        s = self.s
        return ca.fmin(a_max * (s.min_thrust / s.max_thrust), s.min_thrust_of_hover * G_MPS2)

    def set_hover_thrust(self, hover_thrust: float) -> None:
        """The flight controller's normalised thrust at hover, as estimated in flight
        (estimation/hover_thrust.py): it scales the thrust setpoint and its bound. Takes
        effect at the next prepare() or step()."""
        lo, hi = HOVER_THRUST_RANGE
        if not lo <= hover_thrust <= hi:
            raise ValueError(f"hover thrust {hover_thrust} is outside {lo}..{hi}")
        self.hover_thrust = float(hover_thrust)

    def set_rate_time_constant(self, tau_s: np.ndarray) -> None:
        """The rate loop's time constants (3,) s, as estimated in flight
        (estimation/rate_response.py); they take effect at the next prepare() or step()."""
        tau = np.asarray(tau_s, float)
        if tau.shape != (3,) or not np.all((tau >= 0.005) & (tau <= 2.0)):
            raise ValueError(f"rate time constants {tau} are not three numbers in 0.005..2 s")
        self.rate_time_constant_s = tau.copy()

    def set_gp(self, gp: GPResidual) -> None:
        """Swap in a refitted GP (no rebuild: its numbers are OCP parameters). It may have
        at most ``gp_inducing`` points per output."""
        if self.gp is None:
            raise ValueError(f"mpc.model is {self.s.model}: it has no GP term")
        self.gp_parameters[:] = gp.parameters(self.gp_inducing)   # the OCP's buffer
        self.gp = gp

    def model_acceleration(self, v_W_mps: np.ndarray, e_f: np.ndarray) -> np.ndarray:
        """The external acceleration (3,) m/s^2 the model adds at velocity v (3,) with the
        force estimate e_f (3,): e_f (unless nominal) plus the GP's mean residual (Eq. 3's
        B_d g(v), held)."""
        a = np.asarray(e_f, float).copy() if self.s.model in ("gp_mpc", "nmpc") \
            else np.zeros(3)
        if self.gp is not None:
            a += self.gp.mean(np.asarray(v_W_mps, float)[None])[0]
        return a

    # ------------------------------------------------------------ running
    # The RTI's numbers live in numpy buffers that the compiled functions and HPIPM read
    # and write in place: a tick converts nothing (NativeCall, HpipmOcpQp).
    def _set_params(self, xref: np.ndarray, e_f: np.ndarray, corridor: Corridor,
                    x0: np.ndarray) -> None:
        """xref (N + 1, 13), e_f (3,) and the corridor, as the QP from x0 (13,) takes it,
        into the parameter buffers."""
        N = self.N
        self._p[0][:NX * (N + 1)] = xref.ravel()
        self._p[0][NX * (N + 1):NX * (N + 1) + 3] = e_f
        self._p[0][NX * (N + 1) + 3] = self.a_max_mps2
        self._p[0][NX * (N + 1) + 4:NX * (N + 1) + 7] = self.rate_time_constant_s
        self._p[0][NX * (N + 1) + 7:] = self.u_sent
        # the corridor as the QP takes it depends on the tick's reference and state
        # (level_walls, admit_reference, admit_vehicle); its buffers are rewritten only
        # where that changed it
        A, b = corridor.A, corridor.b
        if self.s.corridor_walls == "level":
            A, b = level_walls(A, b, xref[:, 2])
        if self.s.corridor_margin_m > 0.0:
            b = admit_reference(A, b, xref[:, 0:3], self.s.corridor_margin_m)
        if self.s.corridor_return_mps2 > 0.0:
            b = admit_vehicle(A, b, x0[0:3], x0[3:6], self.s.dt_s * np.arange(N + 1),
                              self.s.corridor_return_mps2, hard_brake_mps2(self.s.max_tilt_deg),
                              self.vehicle.radius_m)
        flat = np.concatenate([np.ascontiguousarray(A.transpose(0, 2, 1)).ravel(), b.ravel()])
        # CasADi's reshape is column-major: stage k's (K, 3) block is A_k in Fortran order
        if self._corridor_key is None or not np.array_equal(self._corridor_key, flat):
            self._corridor_key = flat
            self._p[1][:] = flat
            self.qp.C[1:N, 0:3, :self.K] = A[1:N].transpose(0, 2, 1)   # C_k^T blocks

    def initial_guess(self, x_hat: np.ndarray, xref: np.ndarray) -> np.ndarray:
        w = np.zeros(self.nw)
        for k in range(self.N):
            w[k * self._nz:k * self._nz + NX] = xref[k] if k else x_hat
            w[k * self._nz + NX] = G_MPS2
        w[self.N * self._nz:] = xref[self.N]
        return w

    def _shifted(self) -> np.ndarray:
        nz = self._nz
        w = self._w.copy()
        w[:-nz - NX] = self._w[nz:-NX]
        w[(self.N - 1) * nz:(self.N - 1) * nz + NX] = self._w[self.N * nz:]
        w[self.N * nz:] = self._w[self.N * nz:]
        return w

    def states(self, w: np.ndarray) -> np.ndarray:
        """The states (N + 1, 13) of a decision vector w (nw,)."""
        X = np.empty((self.N + 1, NX))
        X[:self.N] = w[:self.N * self._nz].reshape(self.N, self._nz)[:, :NX]
        X[self.N] = w[self.N * self._nz:]
        return X

    def step(self, x_hat: np.ndarray, xref: np.ndarray, e_f: np.ndarray,
             corridor: Optional[Corridor] = None, state_age_s: float = 0.0) -> MPCOutput:
        """One real-time iteration: x_hat (13,), xref (N + 1, 13), e_f (3,); state_age_s is
        how old the estimate is (the caller's clock). Both RTI phases at once."""
        reason = self.prepare(xref, e_f, corridor, x_hat)
        if reason:
            return self._fallback(MPCStatus.REFUSED, reason)
        return self.feedback(x_hat, state_age_s)

    def prepare(self, xref: np.ndarray, e_f: np.ndarray, corridor: Optional[Corridor],
                x_pred: np.ndarray) -> str:
        """The RTI's preparation phase, run before the state arrives: the QP linearised at
        the shifted last solution (its first state set to x_pred (13,), the state
        expected at the tick) for the tick's reference xref (N + 1, 13), e_f (3,) and
        corridor. Returns why it was refused, or ""."""
        self._prepared = False
        reason = _check_state(x_pred) or _check_reference(xref, e_f, self.N)
        if not reason and corridor is not None and not (
                np.all(np.isfinite(corridor.A)) and not np.any(np.isnan(corridor.b))):
            reason = "corridor has non-finite entries"
        if reason:
            return reason
        self._set_params(np.asarray(xref, float), np.asarray(e_f, float),
                         corridor or self._unconstrained, np.asarray(x_pred, float))
        self._xref = np.asarray(xref, float)     # for a cold start in feedback()
        self._w0[:] = self._shifted() if self._w is not None else \
            self.initial_guess(np.asarray(x_pred, float), xref)
        self._w0[:NX] = x_pred
        self._calls["ocp_qp"]()              # the Gauss-Newton QP at w0, into HPIPM's buffers
        self._prepared = True
        return ""

    @property
    def is_prepared(self) -> bool:
        """A prepared QP waits for feedback()."""
        return self._prepared

    def feedback(self, x_hat: np.ndarray, state_age_s: float = 0.0) -> MPCOutput:
        """The RTI's feedback phase: the prepared QP solved with the measured x_hat (13,)
        as x_0 (the initial-value embedding), then the setpoint. Only this phase lies
        between an odometry message and its setpoint."""
        prepared, self._prepared = self._prepared, False
        reason = "" if prepared else "no prepared QP"
        reason = reason or _check_state(x_hat)
        if not reason and not state_age_s <= self.s.max_state_age_s:
            reason = f"state estimate is {state_age_s:.3f} s old"
        if reason:
            return self._fallback(MPCStatus.REFUSED, reason)
        x_hat = np.asarray(x_hat, float)
        why = self._sqp_step(x_hat)
        if why and not np.array_equal(self._w0[:NX], x_hat):
            # linearised at a predicted state too far from the measured one: once more at it
            self._w0[:NX] = x_hat
            self._calls["ocp_qp"]()
            why = self._sqp_step(x_hat)
        if why and self._w is not None:
            # the warm start itself may be what fails: a plan shifted on after a failed
            # tick stays the linearisation point of every tick after it, so one failure
            # became every tick's (RotorPy's Hummingbird flew shifted plans in a trace
            # until it flipped). Once more from a cold start at x_hat and the reference.
            self._w0[:] = self.initial_guess(x_hat, self._xref)
            self._calls["ocp_qp"]()
            why = self._sqp_step(x_hat)
        if why:
            return self._fallback(MPCStatus.SHIFTED, why)
        self._w = self._w_try.copy()
        return self._output(self._w, MPCStatus.OK, qp_iterations=self.qp_iterations)

    def _sqp_step(self, x_hat: np.ndarray) -> str:
        """One Gauss-Newton SQP step from the prepared QP: dw with dx_0 = x_hat (13,) - x0,
        then w0 + dw into _w_try; or why it is not taken (solver failure, a dynamics
        defect)."""
        qp = self.qp
        qp.lbx[0] = qp.ubx[0] = x_hat - self._w0[:NX]
        status, self.qp_iterations = qp.solve()
        if status != 0:
            return f"QP solver failed: QP not solved ({STATUS.get(status, status)})"
        np.add(self._w0, self._dw, out=self._w_try)
        self._calls["defect"]()
        defect = float(self._defect_out[0])
        if not np.all(np.isfinite(self._w_try)) or not np.isfinite(defect) or \
                defect > MAX_DEFECT:
            return f"step rejected (dynamics defect {defect:.3g})"
        return ""

    def solve_exact(self, x_hat: np.ndarray, xref: np.ndarray, e_f: np.ndarray,
                    corridor: Optional[Corridor] = None) -> tuple[np.ndarray, bool]:
        """The same OCP solved to convergence by IPOPT (the benchmark's reference).

        Returns the states (N + 1, 13) and whether IPOPT converged.
        """
        if self._exact is None:
            self._exact = self._exact_solver()
        ipopt, lbw, ubw, eq = self._exact
        self._set_params(np.asarray(xref, float), np.asarray(e_f, float),
                         corridor or self._unconstrained, np.asarray(x_hat, float))
        self._prepared = False                   # the parameter buffers were overwritten
        p = np.concatenate(self._p)
        lbx, ubx = lbw.copy(), ubw.copy()
        lbx[:NX] = ubx[:NX] = x_hat
        nz = self._nz            # the thrust bounds at today's hover thrust, as the RTI's
        lbx[NX:self.N * nz:nz], ubx[NX:self.N * nz:nz] = self.a_min_mps2, self.a_max_mps2
        sol = ipopt(x0=self.initial_guess(x_hat, xref), p=p, lbx=lbx, ubx=ubx,
                    lbg=np.where(eq, 0.0, -BIG), ubg=0.0)
        ok = bool(ipopt.stats()["success"])
        return self.states(np.asarray(sol["x"]).ravel()), ok

    def reset(self) -> None:
        """Forget the warm start and the last command (after a mode change or a long gap)."""
        self._w = None
        self.u_sent = U_HOVER.copy()
        self._prepared = False

    def _output(self, w: np.ndarray, status: MPCStatus, reason: str = "",
                qp_iterations: int = 0) -> MPCOutput:
        X = self.states(w)
        u0 = w[NX:NX + NU].copy()
        q = X[1, 6:10] / np.linalg.norm(X[1, 6:10])
        thrust = min(max(float(u0[0]) * self.hover_thrust / G_MPS2, 0.0), 1.0)
        self.u_sent = u0.copy()
        return MPCOutput(q, thrust, u0[1:NU].copy(), u0, X, status, reason, qp_iterations)

    def _fallback(self, status: MPCStatus, reason: str) -> MPCOutput:
        if status is not MPCStatus.REFUSED and self._w is not None:
            self._w = self._shifted()
            return self._output(self._w, MPCStatus.SHIFTED, reason)
        self._w = None
        self.u_sent = U_HOVER.copy()
        q = np.array([1.0, 0.0, 0.0, 0.0])
        return MPCOutput(q, self.hover_thrust, np.zeros(3), U_HOVER.copy(),
                         np.zeros((self.N + 1, NX)),
                         MPCStatus.HOVER if status is not MPCStatus.REFUSED else status, reason)


def _check_state(x_hat) -> str:
    x_hat = np.asarray(x_hat, float)
    if x_hat.shape != (NX,) or not np.all(np.isfinite(x_hat)):
        return "state estimate is not a finite 13-vector"
    if abs(np.linalg.norm(x_hat[6:10]) - 1.0) > 0.1:
        return "state attitude is not a unit quaternion"
    return ""


def _check_reference(xref, e_f, N: int) -> str:
    xref, e_f = np.asarray(xref, float), np.asarray(e_f, float)
    if xref.shape != (N + 1, NX) or not np.all(np.isfinite(xref)):
        return f"reference must be a finite ({N + 1}, 13) array"
    if e_f.shape != (3,) or not np.all(np.isfinite(e_f)):
        return "force estimate is not a finite 3-vector"
    return ""
