"""`python -m kinojgm_onboard.bench mpc`: GP-MPC speed and tracking in the stepping SITL.

1. Training (the paper's "aggressive trajectories", velocities up to 3 m/s): the NMPC
   (e_f, no GP) flies figure-eights of growing speed through the SITL in wind, rising and
   sinking 1 m at up to 1 m/s as it goes (TRAIN_CLIMB_M); each tick after the first
   TAKE_UP_S records the velocity and the residual acceleration, measured minus what Eq. 1
   predicts from the attitude, the commanded thrust and the force estimate. A GPResidual
   is fitted. (Trained on level figure-eights, a GP saw vertical speed only where the
   aggressive turns' own residual lifted the vehicle, and learnt a lift of 2-3 m/s^2 in
   any climb: on held-out slow climbs its z error was 6.5x the nominal model's, and a
   Table II flight climbing into it fell 0.3 m behind its route onto a pillar.)
2. Evaluation: a figure-eight peaking near 3 m/s in wind [0, 2, 0] plus noise, flown by
   the GP-MPC (KinoJGM), the NMPC ("Wu": e_f, no GP) and a nominal MPC (neither). The SITL
   has linear drag and rotor lag that no controller's model knows.
   Errors count after the first SETTLE_S seconds (the flight starts at rest, the reference
   at speed); the JSON also gives them including that take-up.
3. Timing: every controller tick as Python sees it (state and reference in, setpoint out),
   and full IPOPT solves of the same OCP in the same run; then the GP-MPC once more as the
   service runs it (each tick's QP prepared before its state arrives), timing the
   feedback phase, the part between odometry and setpoint.

The controllers run compiled (kinojgm_onboard/compiled.py, cached; --interpreted for CasADi's
interpreter). Writes (--json) {"machine", "commit", "tick_ms": {"median", "p99", "max"},
"ipopt_ms": {"median"}, "gp_inducing", "build_s", "cold_start_s", "solver", "feedback_ms":
{"median", "p99", "rmse_m"}, "tracking": {"rmse_gp_m", "rmse_nogp_m", "rmse_nominal_m"},
...}; --plot DIR draws the references, the flown paths and the GP's learnt residual.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Optional, Protocol, Sequence

import numpy as np
from tqdm import tqdm

from kinojgm_onboard.bench.report import format_table, write_json
from kinojgm_onboard.config import (G_MPS2, EstimationSettings, MPCSettings, OnlineGPSettings,
                                    VehicleParams)
from kinojgm_onboard.compiled import SolverCache
from kinojgm_onboard.control.gp import GPResidual, ResidualBuffer
from kinojgm_onboard.control.gp_online import OnlineGP
from kinojgm_onboard.control.in_flight import InFlightModel
from kinojgm_onboard.control.mpc import GPMPC, MPCStatus, tilt_rows
from kinojgm_onboard.estimation.force_source import ForceSource
from kinojgm_onboard.model import hover_state
from kinojgm_onboard.rotation import quat_to_rotmat, thrust_to_attitude
from sitl.config import DisturbanceSettings, PhysicsSettings, SensorSettings, SimConfig
from sitl.vehicle import SimVehicle

CENTRE = np.array([0.0, 0.0, 2.0])
SETTLE_S = 2.0   # tracking errors count from here: the flight starts at rest, the reference does not
# residuals are learnt from here on: the take-up from rest to a reference at speed is the
# inner loop catching up, no function of the velocity (its first tick's z residual, -7.3
# m/s^2 at rest, set the z output's length scale in vz to 0.04 m/s)
TAKE_UP_S = 1.0
CLIMB_RADPS = 1.0   # the training flights' vertical oscillation (rad/s)


def figure_eight(t: np.ndarray, speed_mps: float, e_f: np.ndarray,
                 climb_m: float = 0.0) -> np.ndarray:
    """Reference states (n, 13) of a 6 x 3 m figure-eight whose peak speed is ~speed_mps,
    level, or rising and sinking climb_m about its centre at CLIMB_RADPS."""
    a_x, a_y = 6.0, 3.0
    w = speed_mps / np.hypot(a_x, a_y)               # peak speed at the crossing
    w_z = CLIMB_RADPS
    t = np.atleast_1d(t)
    p = CENTRE + np.stack([a_x * np.sin(w * t), a_y * np.sin(2 * w * t),
                           climb_m * np.sin(w_z * t)], axis=1)
    v = np.stack([a_x * w * np.cos(w * t), 2 * a_y * w * np.cos(2 * w * t),
                  climb_m * w_z * np.cos(w_z * t)], axis=1)
    acc = np.stack([-a_x * w * w * np.sin(w * t), -4 * a_y * w * w * np.sin(2 * w * t),
                    -climb_m * w_z * w_z * np.sin(w_z * t)], axis=1)
    x = np.zeros((len(t), 13))
    x[:, 0:3], x[:, 3:6] = p, v
    for k in range(len(t)):
        x[k, 6:10], _ = thrust_to_attitude(acc[k] - e_f + [0, 0, G_MPS2], 0.0)
    return x


def _sim(wind, noise, seed, physics: Optional[PhysicsSettings] = None) -> SimVehicle:
    cfg = SimConfig(disturbance=DisturbanceSettings(nominal_W_mps2=tuple(wind),
                                                    noise_sigma_mps2=noise),
                    sensor=SensorSettings(enabled=False), physics=physics or PhysicsSettings())
    cfg = dataclasses.replace(cfg, world=dataclasses.replace(cfg.world, seed=seed))
    v = SimVehicle(cfg, start_W_m=CENTRE + np.array([0.0, 0.0, -2.0]))
    v.hover_in_offboard(CENTRE)          # the figure-eight starts at its centre
    return v


IMU_PER_TICK = 5          # IMU samples per 50 ms control tick (100 Hz)


class ImuSink(Protocol):
    """What takes the IMU in flight: an InFlightModel, or the core (Autonomy), which
    journals each sample before it hands it on."""

    def observe_imu(self, t_s: float, f_B_mps2: np.ndarray, q_WB: np.ndarray,
                    thrust_cmd: float, e_f_W_mps2: np.ndarray) -> None: ...


def advance_with_imu(sim: SimVehicle, learned: ImuSink, thrust: float,
                     e_f: np.ndarray, dt_s: float) -> None:
    """Fly the SITL on for dt_s with the IMU read at 100 Hz into what the controller learns
    in flight, as the service feeds it HIGHRES_IMU."""
    n = max(1, int(round(dt_s / 0.05 * IMU_PER_TICK)))
    for _ in range(n):
        sim.advance(sim.t_s + dt_s / n)
        learned.observe_imu(sim.t_s, sim.specific_force_B(), sim.q_WB, thrust, e_f)


def fly(mpc: GPMPC, speed: float, seconds: float,
        wind, noise, seed: int, buffer: Optional[ResidualBuffer] = None,
        bar: Optional[tqdm] = None, split: bool = False,
        online: Optional[OnlineGPSettings] = None,
        physics: Optional[PhysicsSettings] = None,
        record: Optional[list] = None, climb_m: float = 0.0) -> dict:
    """Fly a figure-eight of peak speed ``speed`` (rising and sinking climb_m) for
    ``seconds`` through the stepping SITL; buffer: learn its residuals after TAKE_UP_S.

    With ``split``, as the service runs it: the next tick's QP is prepared after each tick
    (at the state the solution predicts), and the timed tick is the feedback phase only."""
    sim = _sim(wind, noise, seed, physics)
    s = mpc.s
    offline_gp = mpc.gp
    learner = OnlineGP(online, mpc.gp, s.dt_s) if online is not None and mpc.gp else None
    rng = np.random.default_rng(seed)
    dt, N = s.dt_s, mpc.N
    mpc.reset()
    learned = InFlightModel(mpc, VehicleParams(), s, EstimationSettings())   # as the service
    forces = ForceSource(EstimationSettings())     # the estimates as the service takes them
    log = {"t": [], "p": [], "p_ref": [], "tick_ms": [], "status": []}
    t0 = sim.t_s
    t_end = t0 + seconds
    while sim.t_s < t_end - 1e-9:
        t = sim.t_s - t0
        forces.external(sim.t_s, sim.force_estimate_W(), "sitl")
        e_f = forces.current(sim.t_s)[0]                   # n_f
        x_hat = sim.xs[:13].copy()
        # as the service solves: from the state the command will meet (control/dead_time.py)
        x_met, t_met = learned.state_met(t, x_hat, e_f)
        xref = figure_eight(t_met + dt * np.arange(N + 1), speed, e_f, climb_m)
        swapped = learner is not None and learner.swap_into(mpc)   # (a prepared QP: old GP)
        if record is not None:           # the tick's inputs, for the acados anchor
            record.append({"x_hat": x_met.tolist(), "xref": xref.tolist(),
                           "e_f": np.asarray(e_f).tolist(),
                           "tau_s": mpc.rate_time_constant_s.tolist(),
                           "hover_thrust": mpc.hover_thrust, "a_max_mps2": mpc.a_max_mps2})
        tick0 = time.perf_counter()
        out = mpc.feedback(x_met) if split and mpc.is_prepared and not swapped else \
            mpc.step(x_met, xref, e_f)
        log["tick_ms"].append((time.perf_counter() - tick0) * 1e3)
        learned.after_tick(t, x_hat[10:13], out)
        if learner is not None:
            learner.observe(t, x_hat, out, t_met - t)
            learner.refit_now(t, mpc.gp_inducing, rng)
        if split and out.status is MPCStatus.OK:
            mpc.prepare(figure_eight(t_met + dt + dt * np.arange(N + 1), speed, e_f,
                                     climb_m), e_f, None, out.predicted_x[1])
        # body rates + thrust: the MPC plans the attitude motion itself, and a rate
        # command leaves less of the flight controller's own attitude loop in the way
        sim.set_attitude_target(out.q_WB, out.thrust, w_B_radps=out.w_B_radps)
        v0 = sim.v_W_mps.copy()
        advance_with_imu(sim, learned, out.thrust, e_f, dt)
        if buffer is not None and t >= TAKE_UP_S:   # residual: measured minus the MPC's,
            # at n_f as the MPC flies it and as the online GP's residuals are (gp_online)
            a_model = quat_to_rotmat(x_hat[6:10])[:, 2] * out.u_first[0] \
                - [0, 0, G_MPS2] + e_f
            buffer.add(v0[None], ((sim.v_W_mps - v0) / dt - a_model)[None])
        log["t"].append(sim.t_s)
        log["p"].append(sim.p_W_m.copy())
        log["p_ref"].append(figure_eight(np.array([sim.t_s - t0]), speed, e_f,
                                         climb_m)[0, 0:3])
        log["status"].append(out.status.value)
        if bar is not None:
            bar.update(dt)
    for k in ("t", "p", "p_ref", "tick_ms"):
        log[k] = np.array(log[k])
    err = np.linalg.norm(log["p"] - log["p_ref"], axis=1)
    settled = log["t"] - log["t"][0] >= SETTLE_S     # after the take-up from rest
    log["rmse_m"] = float(np.sqrt(np.mean(err[settled] ** 2)))
    log["rmse_all_m"] = float(np.sqrt(np.mean(err ** 2)))
    log["collisions"] = sim.collisions
    if learner is not None:
        log["gp_refits"] = learner.history
        mpc.set_gp(offline_gp)              # the next flight starts from the offline GP
    return log


TRAIN_SPEEDS, TRAIN_SPEEDS_QUICK = [0.8, 1.5, 2.2, 3.0, 3.5], [1.0, 2.0, 3.0]
TRAIN_S, TRAIN_S_QUICK = 20.0, 12.0
TRAIN_CLIMB_M = 1.0        # vertical speeds up to 1 m/s, as the routes climb


def train_gp(vehicle: VehicleParams, quick: bool, seed: int, wind=(0.0, 2.0, 0.0),
             noise: float = 0.25, bar: Optional[tqdm] = None,
             nmpc: Optional[GPMPC] = None) -> tuple[GPResidual, tuple]:
    """The paper's training: aggressive figure-eights (up to 3.5 m/s, rising and sinking
    TRAIN_CLIMB_M) flown by the NMPC; returns the fitted GPResidual and its training data
    (Z, Y)."""
    speeds = TRAIN_SPEEDS_QUICK if quick else TRAIN_SPEEDS
    nmpc = nmpc or GPMPC(vehicle, MPCSettings(model="nmpc"))
    buffer = ResidualBuffer(cell_mps=0.2)
    for i, speed in enumerate(speeds):
        fly(nmpc, speed, TRAIN_S_QUICK if quick else TRAIN_S, wind, noise,
            seed + 10 + i, buffer, bar, climb_m=TRAIN_CLIMB_M)
    Z, Y = buffer.data()
    gp = GPResidual.fit(Z, Y, inducing=20, rng=np.random.default_rng(seed),
                        provenance={"source": "SITL figure-eight training flights",
                                    "speeds_mps": speeds, "climb_m": TRAIN_CLIMB_M,
                                    "wind_mps2": list(wind),
                                    "seed": seed})
    return gp, (Z, Y)


def acados_anchor(python: str, mpc: GPMPC, ticks: list[dict]) -> dict:
    """The NMPC's ticks solved by acados SQP-RTI (bench/acados_anchor.py under ``python``)
    and, in this process right after, by ``mpc`` (a fresh NMPC), each timed as a whole
    tick on the same inputs: the speed anchor, measured side by side."""
    theirs = run_acados(python, anchor_ocp(mpc), ticks)
    mpc.reset()
    ours, u0 = [], []
    for tick in ticks:
        mpc.set_rate_time_constant(np.array(tick["tau_s"]))
        mpc.set_hover_thrust(tick["hover_thrust"])
        t0 = time.perf_counter()
        o = mpc.step(np.array(tick["x_hat"]), np.array(tick["xref"]), np.array(tick["e_f"]))
        ours.append((time.perf_counter() - t0) * 1e3)
        u0.append(o.u_first)
    gap = np.abs(np.array(u0) - np.array(theirs["u0"]))
    return {"ticks": len(ticks), "acados_tick_ms": _stats(theirs["tick_ms"]),
            "acados_solve_ms": _stats(theirs["solve_ms"]),      # without its Python calls
            "ours_tick_ms": _stats(ours),
            "ratio_median": float(np.median(ours) / np.median(theirs["tick_ms"])),
            "ratio_to_acados_solve_median": float(np.median(ours) /
                                                  np.median(theirs["solve_ms"])),
            "acados_status_nonzero": int(np.sum(np.array(theirs["status"]) != 0)),
            "u0_gap_median": np.median(gap, axis=0).tolist(),
            "acados_build_s": theirs["build_s"], "acados_python": theirs["python"]}


def anchor_ocp(mpc: GPMPC) -> dict:
    """The OCP's sizes, weights and bounds as bench/acados_anchor.py builds it."""
    s = mpc.s
    T, t_b = tilt_rows(s.max_tilt_deg)
    return {"N": mpc.N, "dt_s": s.dt_s, "corridor_faces": mpc.K, "tilt_T": T.tolist(),
           "tilt_b": t_b.tolist(), "state_weights": mpc.state_weights().tolist(),
           "input_weights": mpc.input_weights().tolist(), "terminal_scale": s.terminal_scale,
           "change_weights": mpc.change_weights().tolist(),
           "max_rate_radps": list(s.max_rate_radps), "a_min_mps2": mpc.a_min_mps2,
           "slack_weight": s.slack_weight, "hpipm_mode": s.hpipm_mode,
           "qp_max_iter": s.qp_max_iter}


def run_acados(python: str, ocp: dict, ticks: list[dict]) -> dict:
    """bench/acados_anchor.py under ``python`` on the ticks: its per-tick times and u_0."""
    with tempfile.TemporaryDirectory(prefix="kinojgm-anchor-") as work:
        inputs, out = Path(work) / "inputs.json", Path(work) / "out.json"
        inputs.write_text(json.dumps({"ocp": ocp, "ticks": ticks}))
        env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
        subprocess.run([python, "-m", "kinojgm_onboard.bench.acados_anchor", "--inputs",
                        str(inputs), "--out", str(out)], check=True, env=env, cwd=work,
                       timeout=900)
        return json.loads(out.read_text())


def _stats(ms: list[float]) -> dict:
    return {"median": float(np.median(ms)), "p99": float(np.percentile(ms, 99))}


def run(quick: bool, seed: int, settings: MPCSettings = MPCSettings(),
        cache: Optional[SolverCache] = None, acados_python: Optional[str] = None) -> dict:
    """Train, fly and time; the controllers run compiled from ``cache`` (built if missing)
    unless it is None; with acados_python, the acados anchor too (acados_anchor)."""
    vehicle = VehicleParams()
    wind, noise = (0.0, 2.0, 0.0), 0.25

    def controller(model: str, gp: Optional[GPResidual] = None) -> GPMPC:
        mpc = GPMPC(vehicle, dataclasses.replace(settings, model=model), gp)
        if cache is not None:
            mpc.use_compiled(cache, build=True)
        return mpc

    train_s = (TRAIN_S_QUICK * len(TRAIN_SPEEDS_QUICK) if quick
               else TRAIN_S * len(TRAIN_SPEEDS))
    eval_s = 15.0 if quick else 40.0
    with tqdm(total=train_s + 4 * eval_s, desc="mpc", unit="sim s") as bar:
        nmpc = controller("nmpc")
        gp, (Z, Y) = train_gp(vehicle, quick, seed, wind, noise, bar, nmpc)
        t0 = time.perf_counter()
        gpmpc = controller("gp_mpc", gp)
        build_s = time.perf_counter() - t0           # with the compilation, if it ran now
        compiled = gpmpc.compiled
        # cold start, the cache warm: build the OCP, load the library, first tick
        t0 = time.perf_counter()
        cold = controller("gp_mpc", gp)
        x_hat = hover_state(CENTRE)
        xref = figure_eight(0.05 * np.arange(cold.N + 1), 3.0, np.array(wind))
        cold.step(x_hat, xref, np.array(wind))
        cold_start_s = time.perf_counter() - t0
        flights = {}
        nmpc_ticks: list[dict] = []
        for name, mpc in (("gp_mpc", gpmpc), ("nmpc", nmpc),
                          ("nominal", controller("nominal"))):
            flights[name] = fly(mpc, 3.0, eval_s, wind, noise, seed + 1, None, bar,
                                record=nmpc_ticks if name == "nmpc" else None)
        flights["gp_mpc_split"] = fly(gpmpc, 3.0, eval_s, wind, noise, seed + 1, None,
                                      bar, split=True)
    ipopt_ms = []
    ticks = flights["gp_mpc"]["tick_ms"]
    for k in range(0, len(flights["gp_mpc"]["t"]), max(1, len(ticks) // (5 if quick else 20))):
        p = flights["gp_mpc"]["p"][k]
        x = hover_state(p)
        xref = figure_eight(flights["gp_mpc"]["t"][k] + 0.05 * np.arange(gpmpc.N + 1), 3.0,
                            np.array(wind))
        t0 = time.perf_counter()
        gpmpc.solve_exact(x, xref, np.array(wind))
        ipopt_ms.append((time.perf_counter() - t0) * 1e3)
    statuses = {n: {s: int(np.sum(np.array(f["status"]) == s)) for s in
                    {m.value for m in MPCStatus}} for n, f in flights.items()}
    return {
        "tick_ms": {"median": float(np.median(ticks)), "p99": float(np.percentile(ticks, 99)),
                    "max": float(np.max(ticks))},
        "tick_ms_by_model": {n: {"median": float(np.median(f["tick_ms"])),
                                 "p99": float(np.percentile(f["tick_ms"], 99))}
                             for n, f in flights.items()},
        "ipopt_ms": {"median": float(np.median(ipopt_ms)), "n": len(ipopt_ms)},
        "gp_inducing": gp.inducing, "gp_samples": len(Z),
        "build_s": build_s, "cold_start_s": cold_start_s,
        "solver": {"compiled": compiled is not None, "qp_solver": settings.qp_solver,
                   "hpipm_mode": settings.hpipm_mode,
                   "compile_s": compiled.compile_s if compiled else None,
                   "compiled_in_this_run": bool(compiled and compiled.built_now)},
        # the service's rhythm: the feedback phase alone lies between odometry and setpoint
        "feedback_ms": {"median": float(np.median(flights["gp_mpc_split"]["tick_ms"])),
                        "p99": float(np.percentile(flights["gp_mpc_split"]["tick_ms"], 99)),
                        "rmse_m": flights["gp_mpc_split"]["rmse_m"]},
        "tracking": {"rmse_gp_m": flights["gp_mpc"]["rmse_m"],
                     "rmse_nogp_m": flights["nmpc"]["rmse_m"],
                     "rmse_nominal_m": flights["nominal"]["rmse_m"],
                     "settle_s": SETTLE_S,
                     "rmse_including_take_up_m": {n: f["rmse_all_m"] for n, f in flights.items()}},
        "statuses": statuses, "wind_mps2": list(wind), "noise_sigma_mps2": noise,
        "acados": acados_anchor(acados_python, controller("nmpc"), nmpc_ticks)
        if acados_python else None,
        "_flights": flights, "_gp": gp, "_train": (Z, Y),
    }


def _plot(directory: str, report: dict) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    flights = report["_flights"]
    fig, axes = plt.subplots(1, 3, figsize=(16, 5))
    ref = flights["gp_mpc"]["p_ref"]
    axes[0].plot(ref[:, 0], ref[:, 1], "k--", lw=1, label="reference")
    for name, colour in (("gp_mpc", "tab:blue"), ("nmpc", "tab:orange"),
                         ("nominal", "tab:red")):
        f = flights[name]
        axes[0].plot(f["p"][:, 0], f["p"][:, 1], color=colour, lw=1.2,
                     label=f"{name} (RMSE {f['rmse_m']:.3f} m)")
        axes[1].plot(f["t"], np.linalg.norm(f["p"] - f["p_ref"], axis=1), color=colour,
                     label=name)
    axes[0].set(aspect="equal", xlabel="x [m]", ylabel="y [m]",
                title="figure-eight at 3 m/s, wind [0, 2, 0] + noise")
    axes[0].legend(fontsize=8)
    axes[1].set(xlabel="t [s]", ylabel="position error [m]", title="error over time")
    axes[1].legend()
    Z, Y = report["_train"]
    gp = report["_gp"]
    vs = np.linspace(-3.5, 3.5, 100)
    for axis, colour in zip(range(2), ("tab:blue", "tab:green")):
        grid = np.zeros((100, 3))
        grid[:, axis] = vs
        mean, var = gp.predict(grid)
        axes[2].scatter(Z[:, axis], Y[:, axis], s=3, color=colour, alpha=0.3)
        axes[2].plot(vs, mean[:, axis], color=colour, label=f"residual a_{'xy'[axis]}")
        axes[2].fill_between(vs, mean[:, axis] - 2 * np.sqrt(var[:, axis]),
                             mean[:, axis] + 2 * np.sqrt(var[:, axis]), color=colour,
                             alpha=0.15)
    axes[2].set(xlabel="velocity along the axis [m/s]", ylabel="residual [m/s^2]",
                title="the GP's learnt residual (mean +- 2 sd), training samples")
    axes[2].legend()
    fig.tight_layout()
    fig.savefig(out / "mpc_tracking.png", dpi=100)
    plt.close(fig)


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m kinojgm_onboard.bench mpc", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="shorter flights (under a minute)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json")
    p.add_argument("--plot")
    p.add_argument("--save-gp", help="write the fitted GPResidual (with provenance) here")
    p.add_argument("--interpreted", action="store_true",
                   help="CasADi's interpreter instead of the compiled, cached solver")
    p.add_argument("--hpipm-mode", choices=["speed_abs", "speed", "balance", "robust"],
                   default=MPCSettings().hpipm_mode)
    p.add_argument("--acados-python", metavar="PYTHON",
                   help="an interpreter with comma-deps-acados (in its own virtual "
                        "environment: it vendors a casadi of its own): the NMPC's ticks are "
                        "solved by acados SQP-RTI and by ours, side by side")
    args = p.parse_args(argv)
    report = run(args.quick, args.seed, MPCSettings(hpipm_mode=args.hpipm_mode),
                 None if args.interpreted else SolverCache(), args.acados_python)
    if args.save_gp:
        report["_gp"].save(args.save_gp)
        print(f"GP model written to {args.save_gp}")
    t, tr = report["tick_ms"], report["tracking"]
    rmse = {"gp_mpc": tr["rmse_gp_m"], "nmpc": tr["rmse_nogp_m"],
            "nominal": tr["rmse_nominal_m"], "gp_mpc_split": report["feedback_ms"]["rmse_m"]}
    rows = [[name, v["median"], v["p99"], rmse[name]]
            for name, v in report["tick_ms_by_model"].items()]
    print(format_table(["controller", "tick median ms", "tick p99 ms", "RMSE m"], rows))
    print(f"GP-MPC tick: median {t['median']:.2f} ms, p99 {t['p99']:.2f} ms, max "
          f"{t['max']:.2f} ms; IPOPT on the same OCP: median {report['ipopt_ms']['median']:.1f} "
          f"ms ({report['ipopt_ms']['median'] / t['median']:.0f}x the tick)")
    sv = report["solver"]
    how = (f"compiled ({sv['compile_s']:.1f} s to compile"
           + (", in this run)" if sv["compiled_in_this_run"] else ", cached)")
           if sv["compiled"] else "interpreted")
    print(f"GP: {report['gp_inducing']} inducing points per axis from {report['gp_samples']} "
          f"samples; solver {how}, hpipm {sv['hpipm_mode']}; build {report['build_s']:.2f} s, "
          f"cold start with the cache warm {report['cold_start_s']:.2f} s")
    fb = report["feedback_ms"]
    print(f"GP-MPC as the service runs it (the next tick's QP prepared between ticks): the "
          f"feedback phase median {fb['median']:.2f} ms, p99 {fb['p99']:.2f} ms, RMSE "
          f"{fb['rmse_m']:.3f} m")
    print(f"statuses: {report['statuses']}")
    a = report["acados"]
    if a is not None:
        print(f"acados anchor, the NMPC's {a['ticks']} ticks, whole tick: acados SQP-RTI median "
              f"{a['acados_tick_ms']['median']:.2f} ms, ours {a['ours_tick_ms']['median']:.2f} "
              f"ms: ours / acados = {a['ratio_median']:.2f} (to acados' own solve time, "
              f"{a['acados_solve_ms']['median']:.2f} ms: "
              f"{a['ratio_to_acados_solve_median']:.2f}); acados statuses not 0: "
              f"{a['acados_status_nonzero']}; median |u0 ours - acados| {a['u0_gap_median']}")
    if args.plot:
        _plot(args.plot, report)
    if args.json:
        write_json(args.json, {k: v for k, v in report.items() if not k.startswith("_")})
        print(f"wrote {args.json}")
    return 0
