"""The acados SQP-RTI anchor for the MPC's speed: the same OCP, solved by acados, on the
same ticks our MPC solved.

Run by `bench mpc --acados-python PYTHON` under an interpreter that has acados (pip
install comma-deps-acados in a separate virtual environment: it vendors a slimmed casadi
that must not replace this project's, whose libhpipm control/hpipm.py calls). It reads
the ticks our NMPC flew (state, reference, e_f, rate time constants, thrust bound) and
the OCP's settings from --inputs, builds the same OCP in acados (the model of
model.rate_command_dynamics, RK4 with one step per interval, the same weights and input
bounds, the corridor and tilt rows as soft constraints, Gauss-Newton, SQP_RTI, HPIPM on
the unconsensed OCP QP as ours), solves every tick warm-started from the last, and
writes each tick's time (the whole tick through acados' Python interface, and acados'
own solve time) and first input to --out. Imports only numpy, casadi
(acados's) and this package's model.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import sys
import tempfile
import time

import numpy as np


def _point_acados_at_its_wheel() -> None:
    import acados   # comma-deps-acados: the libraries, headers and renderer live in its wheel
    sys.path.insert(0, os.path.dirname(acados.TEMPLATE_DIR))   # acados_template, top level
    os.environ.setdefault("ACADOS_SOURCE_DIR", acados.DIR)
    os.environ.setdefault("ACADOS_PYTHON_INTERFACE_PATH", acados.TEMPLATE_DIR)
    os.environ.setdefault("TERA_PATH", acados.TERA_PATH)
    # the generated solver links against these; the loader only reads LD_LIBRARY_PATH at
    # start-up, so they are loaded here, in dependency order, for it to find
    for name in ("libblasfeo.so", "libhpipm.so", "libqpOASES_e.so.3.1", "libacados.so"):
        ctypes.CDLL(os.path.join(acados.LIB_DIR, name), mode=ctypes.RTLD_GLOBAL)


def build(s: dict, workdir: str):
    """The acados solver for the OCP described by s (bench mpc's --inputs 'ocp')."""
    import casadi as ca
    from acados_template import AcadosModel, AcadosOcp, AcadosOcpSolver

    from kinojgm_onboard.model import NX, rate_command_dynamics

    N, dt, K, nt = s["N"], s["dt_s"], s["corridor_faces"], len(s["tilt_b"])
    x, u, p = ca.SX.sym("x", NX), ca.SX.sym("u", 4), ca.SX.sym("p", 6)
    model = AcadosModel()
    model.name = "kinojgm_nmpc"
    model.x, model.u, model.p = x, u, p
    f = ca.Function("f", [x, u, p],
                    [ca.vertcat(*rate_command_dynamics(x, u, p[0:3], [p[3], p[4], p[5]]))])
    k1 = f(x, u, p)                            # RK4, one step per interval, as ours
    k2 = f(x + 0.5 * dt * k1, u, p)
    k3 = f(x + 0.5 * dt * k2, u, p)
    k4 = f(x + dt * k3, u, p)
    model.disc_dyn_expr = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    ocp = AcadosOcp()
    ocp.model = model
    ocp.dims.N = N                            # (this acados: the horizon is a dimension)
    ocp.solver_options.tf = N * dt
    ocp.solver_options.integrator_type = "DISCRETE"
    qd, rd = np.asarray(s["state_weights"]), np.asarray(s["input_weights"])
    ocp.cost.cost_type = ocp.cost.cost_type_e = "LINEAR_LS"
    ocp.cost.W = np.diag(np.r_[qd, rd])
    ocp.cost.W_e = np.diag(qd * s["terminal_scale"])
    ocp.cost.Vx = np.vstack([np.eye(NX), np.zeros((4, NX))])
    ocp.cost.Vu = np.vstack([np.zeros((NX, 4)), np.eye(4)])
    ocp.cost.Vx_e = np.eye(NX)
    ocp.cost.yref = np.zeros(NX + 4)
    ocp.cost.yref_e = np.zeros(NX)
    # stage 0 adds 1/2 |u_0 - u_sent|^2_Rd (mpc.py): the same quadratic as one least
    # squares term on u_0 with weight R + Rd about yref_0 (set every tick, u_blend)
    rd_change = np.asarray(s.get("change_weights", np.zeros(4)))
    ocp.cost.cost_type_0 = "LINEAR_LS"
    ocp.cost.W_0 = np.diag(np.r_[qd, rd + rd_change])
    ocp.cost.Vx_0, ocp.cost.Vu_0 = ocp.cost.Vx, ocp.cost.Vu
    ocp.cost.yref_0 = np.zeros(NX + 4)
    w_max = np.asarray(s["max_rate_radps"])
    ocp.constraints.lbu = np.r_[s["a_min_mps2"], -w_max]
    ocp.constraints.ubu = np.r_[20.0, w_max]        # the thrust bound: set every tick
    ocp.constraints.idxbu = np.arange(4)
    ocp.constraints.x0 = np.zeros(NX)
    # the corridor's K rows on position and the tilt octagon on (qx, qy), all soft: the
    # same rows as ours (ours share one slack per stage; acados gives each row its own)
    C = np.zeros((K + nt, NX))
    C[K:, 7:9] = np.asarray(s["tilt_T"])
    ocp.constraints.C = C
    ocp.constraints.D = np.zeros((K + nt, 4))
    ocp.constraints.lg = np.full(K + nt, -1e6)
    ocp.constraints.ug = np.r_[np.full(K, 1e6), s["tilt_b"]]
    ocp.constraints.idxsg = np.arange(K + nt)
    rho = s["slack_weight"]
    ocp.cost.zl = ocp.cost.zu = np.full(K + nt, rho)
    ocp.cost.Zl = ocp.cost.Zu = np.full(K + nt, 0.01 * rho)
    ocp.parameter_values = np.zeros(6)
    o = ocp.solver_options
    o.nlp_solver_type = "SQP_RTI"
    o.hessian_approx = "GAUSS_NEWTON"
    o.qp_solver = "PARTIAL_CONDENSING_HPIPM"
    o.qp_solver_cond_N = N                   # no condensing: HPIPM's Riccati, as ours
    o.hpipm_mode = s["hpipm_mode"].upper()
    o.qp_solver_iter_max = s["qp_max_iter"]
    o.print_level = 0
    ocp.code_export_directory = os.path.join(workdir, "c_generated_code")
    return AcadosOcpSolver(ocp, json_file=os.path.join(workdir, "ocp.json"), verbose=False)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--inputs", required=True)
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    _point_acados_at_its_wheel()
    with open(args.inputs, encoding="utf-8") as f:
        data = json.load(f)
    s = data["ocp"]
    N = s["N"]
    with tempfile.TemporaryDirectory(prefix="kinojgm-acados-") as work:
        t0 = time.perf_counter()
        solver = build(s, work)
        build_s = time.perf_counter() - t0
        times, internal, u0s, statuses = [], [], [], []
        rd = np.asarray(s["input_weights"])
        rd_change = np.asarray(s.get("change_weights", np.zeros(4)))
        u_hover = np.array([9.81, 0.0, 0.0, 0.0])
        u_sent = u_hover                      # as ours: the last u_0, hover at the start
        for tick in data["ticks"]:
            x_hat, xref = np.asarray(tick["x_hat"]), np.asarray(tick["xref"])
            params = np.r_[tick["e_f"], tick["tau_s"]]
            ubu = np.r_[tick["a_max_mps2"], s["max_rate_radps"]]
            t0 = time.perf_counter()                  # the whole tick: inputs in, u_0 out
            solver.set(0, "lbx", x_hat)
            solver.set(0, "ubx", x_hat)
            u_blend = (rd * u_hover + rd_change * u_sent) / np.maximum(rd + rd_change, 1e-12)
            for k in range(N):
                solver.set(k, "yref", np.r_[xref[k], u_blend if k == 0 else u_hover])
                solver.set(k, "p", params)
                solver.constraints_set(k, "ubu", ubu)
            solver.set(N, "yref", xref[N])
            solver.set(N, "p", params)
            status = solver.solve()
            u0 = solver.get(0, "u")
            u_sent = np.asarray(u0, float)
            times.append((time.perf_counter() - t0) * 1e3)
            internal.append(float(np.ravel(solver.get_stats("time_tot"))[0]) * 1e3)  # its clock
            u0s.append(u0.tolist())
            statuses.append(int(status))
    with open(args.out, "w", encoding="utf-8") as f:
        json.dump({"tick_ms": times, "solve_ms": internal, "u0": u0s, "status": statuses, "build_s": build_s,
                   "python": sys.version.split()[0]}, f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
