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
structure), which the QP solver (HPIPM by default, structure-exploiting) then solves.
That function and the defect check run compiled to C when use_compiled() is given a cache
(kinojgm_onboard/compiled.py); the reference, e_f, the corridor and the GP's numbers are
its parameters, so neither a new route nor a GP refit (set_gp) recompiles. A step whose
result is not finite, or whose dynamics do not close, is rejected: the controller falls
back to the shifted previous plan, then to a hover setpoint, and says so in its output.

Frames: ENU/FLU. Inputs are validated; arrays carry their shapes in the docstrings.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Optional

import casadi as ca
import numpy as np

from kinojgm_onboard.config import G_MPS2, MPCSettings, VehicleParams
from kinojgm_onboard.control.gp import GPResidual
from kinojgm_onboard.model import NU, NX, dynamics

if TYPE_CHECKING:                     # the cache does I/O; the core only takes one
    from kinojgm_onboard.compiled import CompiledSet, SolverCache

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
        # the GP's numbers are parameters of the OCP, laid out for this many points
        self.gp_inducing = self.gp.max_inducing if self.gp is not None else 0
        self.gp_parameters = (self.gp.parameters(self.gp_inducing) if self.gp is not None
                              else np.zeros(0))
        self.hover_rotor_N = vehicle.mass_kg * G_MPS2 / 4.0
        self._build()
        self._w: Optional[np.ndarray] = None
        self._prepared: Optional[tuple] = None     # _linearise() of prepare()
        self.compiled: Optional["CompiledSet"] = None  # set by use_compiled()

    # ------------------------------------------------------------ building
    def discrete_dynamics(self) -> ca.Function:
        """Eq. 3: x_{k+1} = f_RK4(x_k, u_k, e_f) + B_d g(v_k).

        f_RK4 is Eq. 2 (with e_f unless the model is nominal); g is the GP's mean residual
        acceleration at the stage's velocity, entering position and velocity through
        B_d = [Ts^2 / 2 I; Ts I; 0] (held over the interval, as in Eq. 3). Inputs x, u,
        e_f and, for gp_mpc, the GP's numbers (``gp_parameters``).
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
        if self.gp is None:
            return ca.Function("f_disc", [x, u, e_f], [x_next])
        theta = ca.SX.sym("gp", len(self.gp_parameters))
        g = GPResidual.casadi_mean_of(x[3:6], theta, self.gp_inducing)
        x_next = x_next + ca.vertcat(0.5 * h * h * g, h * g, ca.SX.zeros(NX - 6))
        return ca.Function("f_disc", [x, u, e_f, theta], [x_next])

    def _build(self) -> None:
        s, N, K = self.s, self.N, self.K
        F = self.discrete_dynamics()
        nz = NX + NU + 1                              # per stage: x, u, slack
        self.nw = N * nz + NX
        w = ca.SX.sym("w", self.nw)
        xs = [w[k * nz:k * nz + NX] for k in range(N)] + [w[N * nz:N * nz + NX]]
        us = [w[k * nz + NX:k * nz + NX + NU] for k in range(N)]
        ss = [w[k * nz + NX + NU] for k in range(N)]
        # parameters in three groups, by how often they change: the reference and e_f
        # (every tick), the corridor (with the route), the GP's numbers (with a refit)
        xref = ca.SX.sym("xref", NX, N + 1)
        e_f = ca.SX.sym("e_f", 3)
        cA = ca.SX.sym("cA", K * 3, N + 1)
        cb = ca.SX.sym("cb", K, N + 1)
        theta = ca.SX.sym("gp", len(self.gp_parameters))
        params = [ca.vertcat(ca.vec(xref), e_f), ca.vertcat(ca.vec(cA), ca.vec(cb)), theta]
        stage = [e_f, theta] if self.gp is not None else [e_f]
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
            rows.append(F(xs[k], us[k], *stage) - xs[k + 1])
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
        eq = np.array(is_eq, float)
        # bounds on w: thrusts and slack; the step is in dw = w_new - w
        lbw = np.full(self.nw, -BIG)
        ubw = np.full(self.nw, BIG)
        for k in range(N):
            lbw[k * nz + NX:k * nz + NX + NU] = self.vehicle.rotor_thrust_min_N
            ubw[k * nz + NX:k * nz + NX + NU] = self.vehicle.rotor_thrust_max_N
            lbw[k * nz + NX + NU] = 0.0
        self._lbw, self._ubw, self._nz = lbw, ubw, nz
        # the QP in dw as the solver takes it; the bounds on dx_0 come in feedback()
        qp_data = ca.Function("qp_data", [w, *params], [
            H, ca.densify(grad), A, ca.densify(-G * eq - BIG * (1 - eq)), ca.densify(-G),
            (lbw - w)[NX:], (ubw - w)[NX:]])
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
        self._eq_mask = eq.astype(bool)
        self._nlp = {"x": w, "p": ca.vertcat(*params), "f": 0.5 * ca.dot(r, r) + lin, "g": G}
        self._ipopt: Optional[ca.Function] = None
        # the dynamics defect of a candidate step, to accept or reject it
        defect = ca.Function("defect", [w, *params],
                             [ca.norm_inf(G[np.flatnonzero(self._eq_mask)])])
        self._interpreted = {"qp_data": qp_data, "defect": defect}
        self.qp_data, self.defect = qp_data, defect
        self._corridor_dm: Optional[tuple[np.ndarray, ca.DM]] = None
        self._gp_dm = ca.DM(self.gp_parameters)

    def use_compiled(self, cache: "SolverCache", build: bool = True) -> bool:
        """Evaluate the QP data and the defect by their compiled twins from ``cache``
        (compiling them first if ``build``; see kinojgm_onboard/compiled.py). Both forms
        compute the same numbers. Returns whether the compiled ones are now in use. Safe to call
        from another thread while ticks run: each tick reads the functions once."""
        found = cache.build(list(self._interpreted.values())) if build else \
            cache.load(list(self._interpreted.values()))
        if found is not None:
            self.compiled = found
            self.qp_data, self.defect = found.functions["qp_data"], found.functions["defect"]
        return found is not None

    def set_gp(self, gp: GPResidual) -> None:
        """Swap in a refitted GP (no rebuild: its numbers are OCP parameters). It may have
        at most ``gp_inducing`` points per output."""
        if self.gp is None:
            raise ValueError(f"mpc.model is {self.s.model}: it has no GP term")
        self.gp_parameters = gp.parameters(self.gp_inducing)
        self._gp_dm = ca.DM(self.gp_parameters)
        self.gp = gp

    # ------------------------------------------------------------ running
    # Numbers cross into CasADi once: numpy -> DM converts element by element (0.09 ms for
    # the corridor's 1,344 numbers), so the RTI's data stay DMs from prepare() to
    # feedback(), and the corridor and the GP are converted only when they change.
    # (CasADi's zero-copy FunctionBuffer is no way round: with the hpipm plugin its
    # second evaluation returns a wrong step.)
    def _params(self, xref: np.ndarray, e_f: np.ndarray, corridor: Corridor) -> list:
        """The OCP's parameters as DMs: xref (N + 1, 13), e_f (3,), the corridor."""
        flat = np.concatenate([np.ascontiguousarray(corridor.A.transpose(0, 2, 1)).ravel(),
                               corridor.b.ravel()])
        # CasADi's vec() is column-major: stage k's (K, 3) block is A_k in Fortran order
        if self._corridor_dm is None or not np.array_equal(self._corridor_dm[0], flat):
            self._corridor_dm = (flat, ca.DM(flat))
        return [ca.DM(np.concatenate([xref.ravel(), e_f])), self._corridor_dm[1], self._gp_dm]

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
        params = self._params(xref, np.asarray(e_f, float), corridor)
        w0 = self._shifted() if self._w is not None else self.initial_guess(x_pred, xref)
        w0[:NX] = x_pred
        self._prepared = self._linearise(w0, params)
        return ""

    def _linearise(self, w0: np.ndarray, params: list) -> tuple:
        """(w0, params, QP data): the Gauss-Newton QP at w0 (13,), as DMs."""
        w0_dm = ca.DM(w0)
        return (w0, w0_dm, params, self.qp_data(w0_dm, *params))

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
        w0, params = prepared[0], prepared[2]
        if w_next is None and not np.array_equal(w0[:NX], x_hat):
            # linearised at a predicted state too far from the measured one: once more at it
            w0 = w0.copy()
            w0[:NX] = x_hat
            w_next, why = self._sqp_step(self._linearise(w0, params), x_hat)
        if w_next is None:
            return self._fallback(MPCStatus.SHIFTED, why)
        self._w = w_next
        return replace(self._output(w_next, MPCStatus.OK),
                       qp_iterations=int(self.qp.stats().get("iter_count", 0)))

    def _sqp_step(self, qp: tuple, x_hat: np.ndarray) -> tuple[Optional[np.ndarray], str]:
        """One Gauss-Newton SQP step: the linearised QP qp (from _linearise) in
        dw = w - w0 with x_0 = x_hat (13,), then w0 + dw; or None and why it is not taken
        (solver failure, a dynamics defect)."""
        w0, w0_dm, params, (H, g, A, lba, uba, lbx, ubx) = qp
        dx0 = ca.DM(x_hat - w0[:NX])
        # (The QP is called from here, not from inside one CasADi function: CasADi 3.8.2's
        # hpipm plugin crashed when embedded in an MX graph, and runs fine called directly.)
        sol = self.qp(h=H, g=g, a=A, lba=lba, uba=uba, lbx=ca.vertcat(dx0, lbx),
                      ubx=ca.vertcat(dx0, ubx))
        stats = self.qp.stats()
        if not stats.get("success", False):
            return None, f"QP solver failed: QP not solved ({stats.get('return_status', '?')})"
        w_next = w0_dm + sol["x"]
        defect = float(self.defect(w_next, *params))
        w_next = w_next.full().ravel()
        if not np.all(np.isfinite(w_next)) or not np.isfinite(defect) or defect > MAX_DEFECT:
            return None, f"step rejected (dynamics defect {defect:.3g})"
        return w_next, ""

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
        p = ca.vertcat(*self._params(np.asarray(xref, float), np.asarray(e_f, float),
                                     corridor))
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
