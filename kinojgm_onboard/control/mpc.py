"""GP-MPC: the paper's Eq. 7 over the full model of Eq. 1, by real-time iteration.

Optimal control problem, N intervals of Ts (multiple shooting):
  min  sum_k |x_k - xref_k|^2_Q + |u_k - u_hover|^2_R + rho (s_k + s_k^2 / 100) + |x_N - xref_N|^2_QN
  s.t. x_{k+1} = f_RK4(x_k, u_k, e_f) + B_d g(v_k)   Eq. 2 / Eq. 3 (g: the GP mean, Eq. 6)
       x_0 = x_hat                                  the estimate
       T_min <= u_k <= T_max                        rotor thrusts
       A_k p_k <= b_k + s_k,  s_k >= 0              the safe corridor (Eq. 7), soft
The ``model`` setting picks KinoJGM's GP-MPC (e_f and g), the 'Wu' NMPC (e_f only) or a
nominal MPC (neither).

Real-time iteration: each tick makes one Gauss-Newton SQP step from the previous solution
shifted by one interval, as acados does. One CasADi function returns the step's whole QP
(Hessian J^T J, gradient J^T r, linearised dynamics and corridor, in the stage-wise block
structure), which the QP solver (HPIPM by default, structure-exploiting) then solves. A step whose result is not finite, or whose dynamics do not close, is
rejected: the controller falls back to the shifted previous plan, then to a hover
setpoint, and says so in its output.

Frames: ENU/FLU. Inputs are validated; arrays carry their shapes in the docstrings.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, replace
from typing import Optional

import casadi as ca
import numpy as np

from kinojgm_onboard.config import G_MPS2, MPCSettings, VehicleParams
from kinojgm_onboard.control.gp import GPResidual
from kinojgm_onboard.model import NU, NX, dynamics

BIG = 1e6
MAX_DEFECT = 20.0  # a step whose dynamics miss by more than this (any unit) is rejected


class MPCStatus(enum.Enum):
    OK = "ok"
    SHIFTED = "fallback_shifted"      # the step failed; the previous plan, shifted
    HOVER = "fallback_hover"          # no usable plan: level attitude, hover thrust
    REFUSED = "refused"               # the inputs were not usable (see reason)


@dataclass(frozen=True)
class MPCOutput:
    """What the flight controller gets, and what the service reports."""

    q_WB: np.ndarray            # (4,) attitude setpoint (ENU/FLU)
    thrust: float               # normalised collective thrust 0..1
    w_B_radps: np.ndarray       # (3,) body-rate feed-forward
    rotor_thrusts_N: np.ndarray  # (4,) first input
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
        self.hover_rotor_N = vehicle.mass_kg * G_MPS2 / 4.0
        self._build()
        self._w: Optional[np.ndarray] = None
        self._prepared: Optional[tuple] = None     # (w0, p, H, g, A, G) from prepare()

    # ------------------------------------------------------------ building
    def discrete_dynamics(self) -> ca.Function:
        """Eq. 3: x_{k+1} = f_RK4(x_k, u_k, e_f) + B_d g(v_k).

        f_RK4 is Eq. 2 (with e_f unless the model is nominal); g is the GP's mean residual
        acceleration at the stage's velocity, entering position and velocity through
        B_d = [Ts^2 / 2 I; Ts I; 0] (held over the interval, as in Eq. 3).
        """
        s, veh = self.s, self.vehicle
        x = ca.SX.sym("x", NX)
        u = ca.SX.sym("u", NU)
        e_f = ca.SX.sym("e_f", 3)
        a = e_f if s.model in ("gp_mpc", "nmpc") else ca.SX.zeros(3)

        def f(xx):
            return ca.vertcat(*dynamics(xx, u, a, veh))

        h = s.dt_s
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x_next = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if self.gp is not None:
            g = self.gp.casadi_mean(x[3:6])
            x_next = x_next + ca.vertcat(0.5 * h * h * g, h * g, ca.SX.zeros(NX - 6))
        return ca.Function("f_disc", [x, u, e_f], [x_next])

    def _build(self) -> None:
        s, N, K = self.s, self.N, self.K
        F = self.discrete_dynamics()
        nz = NX + NU + 1                              # per stage: x, u, slack
        self.nw = N * nz + NX
        w = ca.SX.sym("w", self.nw)
        xs = [w[k * nz:k * nz + NX] for k in range(N)] + [w[N * nz:N * nz + NX]]
        us = [w[k * nz + NX:k * nz + NX + NU] for k in range(N)]
        ss = [w[k * nz + NX + NU] for k in range(N)]
        # parameters: x_hat, references, e_f, corridor
        x_hat = ca.SX.sym("x_hat", NX)
        xref = ca.SX.sym("xref", NX, N + 1)
        e_f = ca.SX.sym("e_f", 3)
        cA = ca.SX.sym("cA", K * 3, N + 1)
        cb = ca.SX.sym("cb", K, N + 1)
        p = ca.vertcat(x_hat, ca.vec(xref), e_f, ca.vec(cA), ca.vec(cb))
        qd = np.concatenate([[s.weight_position] * 3, [s.weight_velocity] * 3,
                             [s.weight_attitude] * 4, [s.weight_rates] * 3])
        sq, sqN = np.sqrt(qd), np.sqrt(qd * s.terminal_scale)
        sr = np.sqrt(s.weight_thrust)
        res, lin = [], 0
        for k in range(N):
            res += [sq * (xs[k] - xref[:, k]), sr * (us[k] - self.hover_rotor_N),
                    np.sqrt(0.01 * s.slack_weight) * ss[k]]
            lin += s.slack_weight * ss[k]
        res.append(sqN * (xs[N] - xref[:, N]))
        r = ca.vertcat(*res)
        # rows stage by stage (the block structure a structure-exploiting QP solver such as
        # HPIPM expects): the dynamics k -> k + 1 (A x_k + B u_k - x_{k+1}), then stage k's
        # corridor on x_k and its slack s_k; x_0 is fixed by bounds
        rows, is_eq = [], []
        for k in range(N):
            rows.append(F(xs[k], us[k], e_f) - xs[k + 1])
            is_eq += [True] * NX
            if k > 0:
                A_k = ca.reshape(cA[:, k], K, 3)
                rows.append(ca.mtimes(A_k, xs[k][0:3]) - cb[:, k] - ss[k])
                is_eq += [False] * K
        J = ca.jacobian(r, w)
        H = ca.mtimes(J.T, J)                      # Gauss-Newton Hessian, full symmetric
        grad = ca.mtimes(J.T, r) + ca.gradient(lin, w)
        G = ca.vertcat(*rows)
        A = ca.jacobian(G, w)
        eq_mask = np.array(is_eq)
        # bounds on w: thrusts and slack; the step is in dw = w_new - w
        lbw = np.full(self.nw, -BIG)
        ubw = np.full(self.nw, BIG)
        for k in range(N):
            lbw[k * nz + NX:k * nz + NX + NU] = self.vehicle.rotor_thrust_min_N
            ubw[k * nz + NX:k * nz + NX + NU] = self.vehicle.rotor_thrust_max_N
            lbw[k * nz + NX + NU] = 0.0
        self._lbw, self._ubw, self._nz = lbw, ubw, nz
        qp_data = ca.Function("qp_data", [w, p], [H, grad, A, G, x_hat])
        self.qp_data = qp_data
        Hs, As = ca.Sparsity(H.sparsity()), ca.Sparsity(A.sparsity())
        opts = {"error_on_fail": False}
        if s.qp_solver == "qrqp":
            opts.update({"print_iter": False, "print_header": False, "print_info": False,
                         "max_iter": s.qp_max_iter})
        elif s.qp_solver == "hpipm":
            opts.update({"N": N, "nx": [NX] * (N + 1), "nu": [NU + 1] * N + [0],
                         "ng": [0] + [K] * (N - 1) + [0], "hpipm": {"iter_max": s.qp_max_iter,
                                                                "mode": s.hpipm_mode}})
        elif s.qp_solver == "osqp":
            opts.update({"osqp": {"verbose": False, "eps_abs": 1e-5, "eps_rel": 1e-5,
                                  "max_iter": 40 * s.qp_max_iter, "polish": True},
                         "warm_start_primal": True})
        self.qp = ca.conic("qp", s.qp_solver, {"h": Hs, "a": As}, opts)
        self._eq_mask = eq_mask
        self._nlp = {"x": w, "p": p, "f": 0.5 * ca.dot(r, r) + lin, "g": G}
        self._ipopt: Optional[ca.Function] = None
        # the dynamics defect of a candidate step, to accept or reject it
        self.defect = ca.Function("defect", [w, p], [ca.norm_inf(G[np.flatnonzero(eq_mask)])])

    # ------------------------------------------------------------ running
    def pack(self, x_hat: np.ndarray, xref: np.ndarray, e_f: np.ndarray,
             corridor: Corridor) -> np.ndarray:
        """Parameters: x_hat (13,), xref (N + 1, 13), e_f (3,), corridor A (N+1, K, 3), b."""
        # CasADi's vec() is column-major: stage k's (K, 3) block is A_k in Fortran order
        cA = np.concatenate([A_k.flatten(order="F") for A_k in corridor.A])
        return np.concatenate([x_hat, xref.reshape(-1), e_f, cA, corridor.b.reshape(-1)])

    def initial_guess(self, x_hat: np.ndarray, xref: np.ndarray) -> np.ndarray:
        w = np.zeros(self.nw)
        for k in range(self.N):
            w[k * self._nz:k * self._nz + NX] = xref[k] if k else x_hat
            w[k * self._nz + NX:k * self._nz + NX + NU] = self.hover_rotor_N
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
        nz = self._nz
        return np.array([w[k * nz:k * nz + NX] for k in range(self.N)] + [w[self.N * nz:]])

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
        self._prepared = None
        reason = _check_state(x_pred) or _check_reference(xref, e_f, self.N)
        if not reason and corridor is not None and not (
                np.all(np.isfinite(corridor.A)) and not np.any(np.isnan(corridor.b))):
            reason = "corridor has non-finite entries"
        if reason:
            return reason
        x_pred, xref = np.asarray(x_pred, float), np.asarray(xref, float)
        corridor = corridor or Corridor.unconstrained(self.N + 1, self.K)
        p = self.pack(x_pred, xref, np.asarray(e_f, float), corridor)
        w0 = self._shifted() if self._w is not None else self.initial_guess(x_pred, xref)
        w0[:NX] = x_pred
        self._prepared = self._linearise(w0, p)
        return ""

    def _linearise(self, w0: np.ndarray, p: np.ndarray) -> tuple:
        """(w0, p, H, g, A, G): the Gauss-Newton QP at w0."""
        return (w0, p, *self.qp_data(w0, p)[:4])

    @property
    def is_prepared(self) -> bool:
        """A prepared QP waits for feedback()."""
        return self._prepared is not None

    def feedback(self, x_hat: np.ndarray, state_age_s: float = 0.0) -> MPCOutput:
        """The RTI's feedback phase: the prepared QP solved with the measured x_hat (13,)
        as x_0 (the initial-value embedding), then the setpoint. Only this phase lies
        between an odometry message and its setpoint."""
        prepared, self._prepared = self._prepared, None
        reason = "no prepared QP" if prepared is None else _check_state(x_hat)
        if not reason and not state_age_s <= self.s.max_state_age_s:
            reason = f"state estimate is {state_age_s:.3f} s old"
        if reason:
            return self._fallback(MPCStatus.REFUSED, reason)
        x_hat = np.asarray(x_hat, float)
        w_next, why = self._sqp_step(prepared, x_hat)
        w0, p = prepared[0], prepared[1]
        if w_next is None and not np.array_equal(w0[:NX], x_hat):
            # linearised at a predicted state too far from the measured one: once more at it
            w0 = w0.copy()
            w0[:NX] = x_hat
            w_next, why = self._sqp_step(self._linearise(w0, p), x_hat)
        if w_next is None:
            return self._fallback(MPCStatus.SHIFTED, why)
        self._w = w_next
        return replace(self._output(w_next, MPCStatus.OK),
                       qp_iterations=int(self.qp.stats().get("iter_count", 0)))

    def _sqp_step(self, qp: tuple, x_hat: np.ndarray) -> tuple[Optional[np.ndarray], str]:
        """The step of the linearised QP qp (from _linearise) with x_0 = x_hat, and "", or
        None and why it is not taken (solver failure, a dynamics defect)."""
        w0, p, H, g, A, G = qp
        try:
            w_next = self._qp_step(w0, H, g, A, G, x_hat)
            defect = float(self.defect(w_next, p))
        except RuntimeError as exc:
            return None, f"QP solver failed: {exc}"
        if not np.all(np.isfinite(w_next)) or not np.isfinite(defect) or defect > MAX_DEFECT:
            return None, f"step rejected (dynamics defect {defect:.3g})"
        return w_next, ""

    def _qp_step(self, w0: np.ndarray, H, g, A, G, x_hat: np.ndarray) -> np.ndarray:
        """One Gauss-Newton SQP step from w0: the QP in dw = w - w0, then w0 + dw.

        (The QP is called from here, not from inside one CasADi function: CasADi 3.8.2's
        hpipm plugin crashed when embedded in an MX graph, and runs fine called directly.)
        """
        G = np.asarray(G).ravel()
        lba = np.where(self._eq_mask, -G, -BIG)
        lbx, ubx = self._lbw - w0, self._ubw - w0
        lbx[:NX] = ubx[:NX] = x_hat - w0[:NX]                  # x_0 = x_hat
        sol = self.qp(h=H, g=g, a=A, lba=lba, uba=-G, lbx=lbx, ubx=ubx)
        if not self.qp.stats().get("success", False):
            raise RuntimeError(f"QP not solved ({self.qp.stats().get('return_status', '?')})")
        return w0 + np.asarray(sol["x"]).ravel()

    def solve_exact(self, x_hat: np.ndarray, xref: np.ndarray, e_f: np.ndarray,
                    corridor: Optional[Corridor] = None) -> tuple[np.ndarray, bool]:
        """The same OCP solved to convergence by IPOPT (the benchmark's reference).

        Returns the states (N + 1, 13) and whether IPOPT converged.
        """
        if self._ipopt is None:
            self._ipopt = ca.nlpsol("ocp", "ipopt", self._nlp,
                                    {"ipopt.print_level": 0, "print_time": False,
                                     "ipopt.sb": "yes", "ipopt.max_iter": 200})
        corridor = corridor or Corridor.unconstrained(self.N + 1, self.K)
        p = self.pack(x_hat, xref, e_f, corridor)
        lbx, ubx = self._lbw.copy(), self._ubw.copy()
        lbx[:NX] = ubx[:NX] = x_hat
        lbg = np.where(self._eq_mask, 0.0, -BIG)
        sol = self._ipopt(x0=self.initial_guess(x_hat, xref), p=p, lbx=lbx, ubx=ubx, lbg=lbg,
                          ubg=0.0)
        ok = bool(self._ipopt.stats()["success"])
        return self.states(np.asarray(sol["x"]).ravel()), ok

    def reset(self) -> None:
        """Forget the warm start (after a mode change or a long gap)."""
        self._w = None
        self._prepared = None

    def _output(self, w: np.ndarray, status: MPCStatus, reason: str = "") -> MPCOutput:
        X = self.states(w)
        u0 = w[NX:NX + NU]
        q = X[1, 6:10] / np.linalg.norm(X[1, 6:10])
        thrust = float(np.clip(u0.sum() / (4 * self.vehicle.rotor_thrust_max_N), 0.0, 1.0))
        return MPCOutput(q, thrust, X[1, 10:13].copy(), u0.copy(), X, status, reason)

    def _fallback(self, status: MPCStatus, reason: str) -> MPCOutput:
        if status is not MPCStatus.REFUSED and self._w is not None:
            self._w = self._shifted()
            return self._output(self._w, MPCStatus.SHIFTED, reason)
        self._w = None
        hover = np.full(NU, self.hover_rotor_N)
        q = np.array([1.0, 0.0, 0.0, 0.0])
        return MPCOutput(q, self.vehicle.hover_thrust, np.zeros(3), hover,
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
