"""The onboard service: one asyncio process around the clock-free core.

Tasks on the event loop:
- link:      bytes from the flight controller -> codec events (odometry, IMU, heartbeat,
             acks, goals); commands out with acks and retries; HEARTBEAT at 1 Hz;
- control:   a tick every Ts (triggered by the first odometry after Ts has passed, so the
             setpoint follows its state by one solve): supervisor -> GP-MPC on the
             control thread, with a deadline; the setpoint is sent at once;
- streamer:  the latest setpoint at link.setpoint_rate_hz whenever the service controls;
             a setpoint older than SETPOINT_MAX_AGE_S is replaced by a level hover;
- planner:   at PLAN_RATE_HZ, the local planner's triggers and the Kino-JSS search on the
             planning thread (the search is numba nogil: it runs beside the control tick);
- telemetry: zenoh JSON streams at zenoh.telemetry_rate_hz (and into the recording);
             systemd WATCHDOG=1 from the control loop.
The flight recorder (recording/) writes MCAP on its own thread: the core's inputs in the
order of effect, the raw MAVLink, setpoints, routes and corridors in 3-D, the log.
Force estimates arrive on zenoh threads and go straight into the force source. Depth
clouds are decoded there and fused on the planning thread, before each plan cycle: so a
search and the local planner's checks never read a map half-updated, and the journal
holds the fusions in the order the planner saw them (a replay of a sensed flight parted
from the recording where a check had raced a fusion).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import io
import logging
import os
import resource
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from kinojgm_onboard.autonomy import Autonomy, Setpoint, mission_map, observed_space_for
from kinojgm_onboard.config import G_MPS2, ServiceConfig
from kinojgm_onboard.compiled import SolverCache
from kinojgm_onboard.control.gp import GPResidual
from kinojgm_onboard.control.gp_online import fit_candidate
from kinojgm_onboard.control.mpc import GPMPC
from kinojgm_onboard.estimation.force_observer import ForceObserver
from kinojgm_onboard.estimation.force_source import ForceSource
from kinojgm_onboard.estimation.odometry_gate import OdometryGate
from kinojgm_onboard.link.codec import HOVER_THRUST_PARAM, ImuEvent
from kinojgm_onboard.link.transport import parse_url
from kinojgm_onboard.mapping.observed_space import DepthCamera, ObservedSpace
from kinojgm_onboard.mapping.voxel_map import VoxelMap
from kinojgm_onboard.recording.recorder import (FlightRecorder, RecorderLogHandler,
                                                default_directory)
from kinojgm_onboard.rotation import euler_zyx_from_quat, thrust_to_attitude
from kinojgm_onboard.service.fc_link import FcLink, FcLinkHandlers, FcState
from kinojgm_onboard.service.notify import Notifier
from kinojgm_onboard.service.realtime import make_realtime
from kinojgm_onboard.service.supervisor import Control, Inputs, NoRouteTimer, Phase, Supervisor
from kinojgm_onboard.service.telemetry_task import publish_telemetry
from kinojgm_onboard.service.zenoh_inputs import ZenohInputs
from kinojgm_onboard.telemetry.publisher import ZenohBus, open_bus

log = logging.getLogger("kinojgm")

PLAN_RATE_HZ = 10.0
STOPPED_CLOCK_JUMP_S = 1e9      # past any search's deadline
SETPOINT_MAX_AGE_S = 0.25       # a setpoint this old is replaced by a level hover
PREPARE_LEAD_S = 0.006          # the MPC's preparation runs this long before the next tick
WINDOW = 2000                   # samples kept for the timing figures (ring buffers)
PLAN_NICENESS = 5               # the search and telemetry threads, below the control thread
GP_NICENESS = 10                # the GP refits (seconds of scipy), lower still
BATTERY_FRESH_S = 5.0           # SYS_STATUS older than this says nothing of the battery
WATCHDOG_MAX_ERRORS = 20        # consecutive failed ticks: stop feeding the watchdog
SUPERVISION_MAX_ERRORS = 5      # consecutive failed supervisions: ask the FC for HOLD
DEPTH_QUEUE = 1000              # depth clouds waiting for the planning thread (100 s at 10 Hz)
FAILURE_LOG_EVERY = 100         # a repeated failure is logged again every this many times


def _pool(name: str, niceness: int) -> concurrent.futures.ThreadPoolExecutor:
    """One worker thread that runs at the process's nice value plus ``niceness``."""
    def lower() -> None:
        try:
            tid = threading.get_native_id()
            os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + niceness)
        except OSError as exc:           # e.g. a seccomp filter without setpriority
            log.warning("%s keeps the process's priority: %s", name, exc)
    return concurrent.futures.ThreadPoolExecutor(1, name, initializer=lower)


def solver_cache(cfg: ServiceConfig, config_dir: Path, niceness: int = 0) -> SolverCache:
    """The compiled-solver cache of mpc.solver_cache_dir (relative to the config file)."""
    d = cfg.mpc.solver_cache_dir
    return SolverCache((config_dir / d) if d else None, niceness=niceness)


def load_gp(cfg: ServiceConfig, config_dir: Path) -> Optional[GPResidual]:
    """The GP residual mpc.model gp_mpc needs (path relative to the config's directory);
    raises ValueError when it is missing or not a GPResidual file."""
    if cfg.mpc.model != "gp_mpc":
        return None
    if cfg.mission.gp_model_file is None:
        raise ValueError("mpc.model is gp_mpc but mission.gp_model_file is not set (train one "
                         "with `kinojgm-onboard train-gp`, or set mpc.model: nmpc)")
    path = Path(cfg.mission.gp_model_file)
    return GPResidual.load(path if path.is_absolute() else config_dir / path)


def percentile(values, q: float) -> float:
    return float(np.percentile(np.asarray(values, float), q)) if len(values) else float("nan")


@dataclass
class ServiceStats:
    """Counters and bounded timing windows (telemetry, the loop-back summary)."""

    ticks: int = 0
    tick_errors: int = 0
    plan_errors: int = 0
    missed_deadlines: int = 0
    mpc_failures: int = 0
    plans: int = 0
    setpoints_sent: int = 0
    zenoh_dropped: int = 0
    goals_refused: int = 0
    task_failures: int = 0
    tick_ms: deque = field(default_factory=lambda: deque(maxlen=WINDOW))
    # the control thread's own CPU time in a tick: tick_ms less this is time spent
    # waiting (for the GIL held by another thread, or for a core taken by another process)
    tick_cpu_ms: deque = field(default_factory=lambda: deque(maxlen=WINDOW))
    plan_ms: deque = field(default_factory=lambda: deque(maxlen=WINDOW))
    latency_ms: deque = field(default_factory=lambda: deque(maxlen=WINDOW))
    wake_ms: deque = field(default_factory=lambda: deque(maxlen=WINDOW))
    qp_iterations: deque = field(default_factory=lambda: deque(maxlen=WINDOW))
    period_ms: deque = field(default_factory=lambda: deque(maxlen=WINDOW))
    error_sum_m: float = 0.0        # tracking error while flying: running sum, count, max
    error_n: int = 0
    error_max_m: float = 0.0
    solver: str = "interpreted"     # the MPC's QP data: interpreted, or compiled (cached C)
    # which threads run at SCHED_FIFO (service/realtime.py)
    realtime: dict = field(default_factory=lambda: {"event_loop": False, "control": False})

    def summary(self) -> dict:
        period = np.asarray(self.period_ms, float)
        nominal = float(np.median(period)) if len(period) else float("nan")
        return {
            "ticks": self.ticks, "tick_errors": self.tick_errors,
            "plan_errors": self.plan_errors, "missed_deadlines": self.missed_deadlines,
            "mpc_failures": self.mpc_failures, "plans": self.plans,
            "setpoints_sent": self.setpoints_sent, "zenoh_dropped": self.zenoh_dropped,
            "goals_refused": self.goals_refused,
            "task_failures": self.task_failures, "solver": self.solver,
            "realtime": dict(self.realtime),
            "tick_ms": {"median": percentile(self.tick_ms, 50),
                        "p99": percentile(self.tick_ms, 99),
                        "max": float(max(self.tick_ms)) if self.tick_ms else float("nan")},
            "tick_cpu_ms": {"median": percentile(self.tick_cpu_ms, 50),
                            "p99": percentile(self.tick_cpu_ms, 99)},
            "plan_ms": {"median": percentile(self.plan_ms, 50),
                        "max": float(max(self.plan_ms)) if self.plan_ms else float("nan")},
            "latency_ms": {"median": percentile(self.latency_ms, 50),
                           "p99": percentile(self.latency_ms, 99)},
            "wake_ms": {"median": percentile(self.wake_ms, 50),
                        "p99": percentile(self.wake_ms, 99)},
            "qp_iterations": {"median": percentile(self.qp_iterations, 50),
                              "p99": percentile(self.qp_iterations, 99)},
            "setpoint_period_ms": {"median": nominal,
                                   "jitter_p99": percentile(np.abs(period - nominal), 99)
                                   if len(period) else float("nan")},
            "tracking_error_m": {"mean": self.error_sum_m / self.error_n if self.error_n
                                 else float("nan"),
                                 "max": self.error_max_m if self.error_n else float("nan")},
        }


class OnboardService:
    """start() -> run until stop() (or a signal, in cli.py); a bounded shutdown."""

    def __init__(self, config: ServiceConfig, config_dir: Path = Path("."),
                 clock: Callable[[], float] = time.monotonic,
                 environ=os.environ) -> None:
        self.cfg = config
        self.dir = config_dir
        self.clock = clock
        self.environ = environ
        self.stats = ServiceStats()
        self.notifier = Notifier(environ)
        self.supervisor = Supervisor(config.mission, config.failsafe,
                                     config.link.heartbeat_timeout_s)
        self.forces = ForceSource(config.estimation)
        self.fc = FcState()
        self.link = FcLink(config.link, self.fc, OdometryGate(config.estimation, config.mapping),
                           FcLinkHandlers(self._on_odometry, self._on_imu, self._on_goal,
                                          self._on_land, self._event, self._request_failed),
                           clock)
        self.failed = asyncio.Event()        # a supervised task died: cli.py exits non-zero
        self.failure: Optional[str] = None
        self.observer = ForceObserver(config.vehicle, config.estimation)
        self.autonomy: Optional[Autonomy] = None
        self._prior_boxes: Optional[np.ndarray] = None   # (n, 6) mapping.prior_file's boxes
        m = config.mapping
        self.camera = DepthCamera(m.camera_fov_deg, m.camera_pixels, m.camera_range_m)
        self.bus: Optional[ZenohBus] = None
        self.recorder: Optional[FlightRecorder] = None
        self._log_handler: Optional[RecorderLogHandler] = None
        # IMU samples for the core, fed on the control thread before each tick (so the
        # in-flight model learns in one order with the ticks: a replay sees the same)
        self._imu_pending: deque = deque(maxlen=256)
        # depth clouds for the map, fused on the planning thread before each plan cycle
        self._depth_pending: deque = deque(maxlen=DEPTH_QUEUE)
        self._tick_due = asyncio.Event()
        self._tasks: list[asyncio.Task] = []
        # the search must not starve the tick. The control thread runs at SCHED_FIFO
        # (realtime.fifo_priority), which preempts every other thread; the workers then keep
        # the process's nice value, since a worker that holds the GIL while a neighbour
        # preempts it holds up the control path too (docs/benchmarks/safety.md, "Latency
        # under load").
        # Without SCHED_FIFO they yield to it by niceness (Linux threads have their own).
        self._control_pool = concurrent.futures.ThreadPoolExecutor(
            1, "kinojgm-control", initializer=self._control_thread_starts)
        self._control_pool.submit(lambda: None).result()      # its scheduling is known now
        lower = 0 if self.stats.realtime["control"] else 1
        self._plan_pool = _pool("kinojgm-plan", lower * PLAN_NICENESS)
        self._telemetry_pool = _pool("kinojgm-telemetry", lower * PLAN_NICENESS)
        self._gp_pool = _pool("kinojgm-gp", lower * GP_NICENESS)
        self.control = Control.NONE
        self.setpoint: Optional[Setpoint] = None
        self._setpoint_attitude = False      # send the attitude (level hover), not rates
        self.t_setpoint = -np.inf
        self._t_tick = -np.inf
        self._tick_running = False
        self._prepare_task: Optional[asyncio.Task] = None
        self._solver_cache: Optional[SolverCache] = None
        self._no_route = NoRouteTimer()
        self._mpc_failures_in_row = 0
        self._errors_in_row = 0              # control ticks that raised, in a row
        self._supervision_errors_in_row = 0  # ticks whose supervision raised, in a row
        self._failures_seen: dict = {}       # (part, exception) -> times (_log_failure)
        self._hold_applied: Optional[np.ndarray] = None
        self._last_route = None
        self._cpu0 = (0.0, 0.0)
        self.events: deque = deque(maxlen=200)
        self._last_mpc_status = "ok"
        self._stopping = False
        m, margin = config.mapping, config.failsafe.geofence_margin_m
        self._fence_lo = np.asarray(m.origin_m, float) + margin       # (3,) ENU
        self._fence_hi = np.asarray(m.origin_m, float) + np.asarray(m.size_m) - margin

    # ------------------------------------------------------------ life-cycle
    async def start(self) -> None:
        """Build the core (map, GP, solver), open the link and zenoh, start the tasks."""
        cfg = self.cfg
        loop = asyncio.get_running_loop()
        parse_url(cfg.link.url)                      # a bad URL fails before the slow part
        self.notifier.notify("STATUS=building the map and the solver")
        gp = load_gp(cfg, self.dir)
        vmap = await loop.run_in_executor(self._plan_pool, self._build_map)
        self.autonomy = Autonomy(cfg, vmap, gp, np.random.default_rng(0),
                                 planner="kino_jss", clock=self._search_clock,
                                 observed=observed_space_for(cfg))
        await self._load_solver(loop)
        await loop.run_in_executor(self._control_pool, self._warm_up)
        self._start_recorder()
        await self.link.open(self.dir)
        users = str(self._path(cfg.zenoh.users_file)) if cfg.zenoh.users_file else None
        self.bus = open_bus(cfg.vehicle_name, cfg.zenoh, users)
        if self.bus is not None:
            ZenohInputs(cfg, self._on_depth_cloud, self.forces, self.stats, self.clock,
                        self._on_goal, self._on_land, self._event).subscribe(
                self.bus, loop, authenticated=users is not None)
        self._cpu0 = (time.process_time(), self.clock())
        for name, coro in (("heartbeat", self.link.heartbeat_loop()),
                           ("control", self._control_loop()),
                           ("streamer", self._stream_loop()),
                           ("planner", self._plan_loop()),
                           ("telemetry", self._telemetry_loop()),
                           ("gp", self._gp_loop()),
                           ("ready", self._announce_ready())):
            task = asyncio.create_task(coro, name=f"kinojgm-{name}")
            task.add_done_callback(self._task_done)
            self._tasks.append(task)
        log.info("service started: link %s, zenoh %s", cfg.link.url,
                 "on" if self.bus is not None else "off")
        if self.autonomy.max_speed_mps is not None:
            log.info("routes keep below %.2f m/s (planning.search.max_speed_mps, and with "
                     "mapping.track_observed what stops within the camera's %.1f m)",
                     self.autonomy.max_speed_mps, cfg.mapping.camera_range_m)

    def _start_recorder(self) -> None:
        """The flight recorder, with what a replay needs to rebuild the core: the config
        and the prior map. After the warm-up: its probe search and tick are not inputs."""
        rc = self.cfg.recording
        if not rc.enabled:
            return
        from kinojgm_onboard import __version__
        from kinojgm_onboard.settings import render_yaml
        attachments = {"config.yaml": render_yaml(self.cfg).encode()}
        if self._prior_boxes is not None:                # as _build_map read it
            buf = io.BytesIO()
            np.savez(buf, boxes=self._prior_boxes)
            attachments["prior_map.npz"] = buf.getvalue()
        if self.cfg.mpc.model == "gp_mpc" and self.cfg.mission.gp_model_file:
            attachments["gp_model.npz"] = self._path(self.cfg.mission.gp_model_file).read_bytes()
        directory = default_directory(rc.dir, self.dir, self.environ)
        rec = FlightRecorder(directory, self.clock, self.link.timesync, rc.max_file_mb,
                             rc.max_total_mb,
                             metadata={"version": __version__, "vehicle": self.cfg.vehicle_name,
                                       "solver": self.stats.solver,
                                       "solver_cache_dir": str(self._solver_cache.directory)
                                       if self._solver_cache is not None else "",
                                       "depth_frames": rc.depth_frames},
                             attachments=attachments, prior_boxes=self._prior_boxes,
                             live_port=rc.foxglove_port, live_host=rc.foxglove_host,
                             utc_minus_fc_boot_us=lambda: self.fc.utc_minus_fc_boot_us,
                             depth_frames=rc.depth_frames)
        try:
            rec.start()
        except (OSError, ImportError) as exc:   # a full disk must not stop a flight
            log.error("no flight recording: %s", exc)
            return
        self.recorder = rec
        self.link.tap = rec.tap
        self.autonomy.attach_journal(rec.journal)
        self._log_handler = RecorderLogHandler(rec)
        logging.getLogger("kinojgm").addHandler(self._log_handler)

    def _task_done(self, task: asyncio.Task) -> None:
        """Supervision: a task that ends by itself is a failure; it is logged once and the
        service stops with a non-zero exit, for systemd to restart it."""
        if task.cancelled() or self._stopping:
            return
        exc = task.exception()
        if exc is None and task.get_name() in ("kinojgm-ready", "kinojgm-gp",
                                               "kinojgm-build-solver"):
            return                                  # these end when their work is done
        self.stats.task_failures += 1
        self.failure = f"{task.get_name()} ended: {exc!r}" if exc is not None else \
            f"{task.get_name()} ended"
        log.critical("%s", self.failure, exc_info=exc)
        self.failed.set()

    def _search_clock(self) -> float:
        """The searches' budget clock: it runs out at once when the service stops, so a
        long search cannot hold up the exit (worker threads are joined at exit)."""
        return time.perf_counter() + (STOPPED_CLOCK_JUMP_S if self._stopping else 0.0)

    def _path(self, name: str) -> Path:
        p = Path(name)
        return p if p.is_absolute() else self.dir / p

    def _build_map(self) -> VoxelMap:
        if self.cfg.mapping.prior_file:
            with np.load(self._path(self.cfg.mapping.prior_file)) as data:
                self._prior_boxes = np.asarray(data["boxes"], float)
        return mission_map(self.cfg, self._prior_boxes)

    async def _load_solver(self, loop: asyncio.AbstractEventLoop) -> None:
        """The MPC's compiled QP data from the cache (kinojgm_onboard/compiled.py); when
        missing, built now (solver_build: startup) or in the background while the
        interpreted functions fly (background). Without a compiler those fly on."""
        mode, mpc = self.cfg.mpc.solver_build, self.autonomy.mpc
        if mode == "off":
            return
        cache = solver_cache(self.cfg, self.dir, niceness=10 if mode == "background" else 0)
        self._solver_cache = cache
        if await loop.run_in_executor(self._control_pool, mpc.use_compiled, cache, False):
            self._solver_ready(mpc)
        elif mode == "startup":
            self.notifier.notify("STATUS=compiling the MPC solver (once; cached)")
            await self._build_solver(loop, cache)
        else:
            self._tasks.append(asyncio.create_task(self._build_solver(loop, cache),
                                                   name="kinojgm-build-solver"))

    async def _build_solver(self, loop: asyncio.AbstractEventLoop, cache: SolverCache) -> None:
        mpc = self.autonomy.mpc
        log.info("compiling the MPC solver into %s (once; the interpreter flies meanwhile)",
                 cache.directory)
        try:
            await asyncio.to_thread(mpc.use_compiled, cache, True)
        except (RuntimeError, OSError) as exc:
            log.warning("the MPC stays interpreted: %s", exc)
            return
        self._solver_ready(mpc)

    def _solver_ready(self, mpc: GPMPC) -> None:
        self.stats.solver = "compiled"
        if self.autonomy.journal is not None:
            self.autonomy.journal("solver_compiled")
        log.info("MPC: compiled solver in use (%s, compiled in %.1f s)", mpc.compiled.path,
                 mpc.compiled.compile_s)

    def _warm_up(self) -> None:
        m = self.cfg.mapping
        self.autonomy.warm_up(np.asarray(m.origin_m) + 0.5 * np.asarray(m.size_m))
        if self.autonomy.observed is not None:
            # load the compiled ray marking before the first depth cloud needs it
            ObservedSpace(np.zeros(3), (1.0, 1.0, 1.0)).observe(
                self.camera, np.full(3, 0.5), np.array([1.0, 0.0, 0.0, 0.0]),
                np.zeros((0, 3)))

    async def _announce_ready(self) -> None:
        await self.link.link_up.wait()
        await self.link.request_streams()
        if self.cfg.estimation.hover_thrust_from_fc:
            await self._hover_thrust_from_fc()
        self.notifier.notify("READY=1", "STATUS=flight controller link up")
        log.info("flight controller link up")

    async def _hover_thrust_from_fc(self) -> None:
        """The FC's own hover-thrust estimate as the first guess (a vehicle: that is off
        by 0.1 of the hover thrust is a 2 m/s^2 thrust error at the first OFFBOARD tick)."""
        name = HOVER_THRUST_PARAM[self.cfg.link.autopilot]
        value = await self.link.read_param(name)
        if value is None:
            self._event(f"hover thrust: no {name} from the FC; first guess "
                        f"{self.cfg.vehicle.hover_thrust:.3f} from vehicle:")
            return
        taken = await asyncio.get_running_loop().run_in_executor(
            self._control_pool, self.autonomy.hover_thrust_first_guess, value)
        self._event(f"hover thrust: first guess {value:.3f} from the FC's {name}" if taken
                    else f"hover thrust: the FC's {name} {value:.3f} not taken (out of range, "
                         "or already learning in flight)")

    async def stop(self) -> None:
        """Hand a flying vehicle to the flight controller's HOLD, cancel the tasks (bounded
        waits), close the link and zenoh."""
        self.notifier.notify("STOPPING=1")
        self._stopping = True
        if self.link.transport is not None and self.fc.armed and self.fc.mode == "offboard":
            self._say("stopping: handing the vehicle to the flight controller's hold", 4)
            await self.link.hand_over()
        if self._prepare_task is not None:
            self._prepare_task.cancel()
        if self._solver_cache is not None:
            self._solver_cache.cancel()        # a compiler still running must not hold the exit
        for task in self._tasks:
            task.cancel()
        if self._tasks:
            await asyncio.wait(self._tasks, timeout=2.0)
        self._tasks.clear()
        self.link.close()
        if self.bus is not None:
            self.bus.close()
            self.bus = None
        self._control_pool.shutdown(wait=False, cancel_futures=True)
        self._plan_pool.shutdown(wait=False, cancel_futures=True)
        self._telemetry_pool.shutdown(wait=False, cancel_futures=True)
        self._gp_pool.shutdown(wait=False, cancel_futures=True)
        if self.recorder is not None:
            logging.getLogger("kinojgm").removeHandler(self._log_handler)
            self.recorder.close()
        self.notifier.close()

    def cpu_percent(self) -> float:
        """Process CPU (all threads) per wall second since start, in % of one core."""
        cpu0, wall0 = self._cpu0
        wall = self.clock() - wall0
        return 100.0 * (time.process_time() - cpu0) / wall if wall > 0 else float("nan")

    def report(self) -> dict:
        out = self.stats.summary()
        usage = resource.getrusage(resource.RUSAGE_SELF)
        out.update(cpu_percent=self.cpu_percent(), max_rss_mb=usage.ru_maxrss / 1024.0,
                   force_source=self.forces.current(self.clock())[1],
                   phase=self.supervisor.phase.value, failsafe=self.supervisor.failsafe.value,
                   codec=vars(self.link.codec.stats) if self.link.codec else {},
                   link_foreign_datagrams=self.link.foreign_datagrams,
                   odometry_refused=self.link.odometry_refused,
                   odometry_refused_by=dict(self.link.gate.refused),
                   odometry_stamps_refused=self.link.odometry_stamps_refused,
                   recording=self._recording_report(),
                   events=list(self.events))
        return out

    def _recording_report(self) -> Optional[dict]:
        rec = self.recorder
        if rec is None:
            return None
        return {"files": list(rec.stats.files), "messages": rec.stats.messages,
                "dropped": rec.stats.dropped + rec.journal.dropped, "errors": rec.stats.errors,
                "time_base": rec.stats.time_base, "live": rec.live_url}

    # ------------------------------------------------------------------ link
    def _on_odometry(self, now: float) -> None:
        """A fresh state: wake the control tick if one is due (FcLinkHandlers.odometry)."""
        if now - self._t_tick >= self._tick_period() and not self._tick_running:
            self._tick_due.set()

    def _on_imu(self, now: float, ev: ImuEvent) -> None:
        """The built-in force observer and the in-flight model, while airborne."""
        fc = self.fc
        if fc.x is None or not fc.armed or fc.landed:
            return
        thrust = self.setpoint.thrust if self.setpoint is not None and \
            self.control is not Control.NONE else 0.0
        self.forces.observer(now, self.observer.update(ev.t_fc_s, ev.f_B_mps2, fc.x[6:10],
                                                       thrust))
        self._imu_pending.append((ev.t_fc_s, ev.f_B_mps2, fc.x[6:10].copy(), thrust,
                                  self.forces.current(now)[0]))

    def _request_failed(self, request: tuple) -> None:
        gave_up = self.supervisor.retry(self.clock(), request)
        if gave_up:
            self._say(gave_up, 3)

    def _tick_period(self) -> float:
        # tick on the first odometry after Ts, less a quarter odometry period of slack
        return self.cfg.mpc.dt_s - 0.25 / self.cfg.link.odometry_rate_hz

    def _log_failure(self, what: str) -> None:
        """The exception being handled, with its traceback the first time this part fails
        this way; after that one line per FAILURE_LOG_EVERY (a failing part retries every
        tick: a traceback 20 times a second would bury the log)."""
        exc = sys.exc_info()[1]
        key = (what, type(exc).__name__, str(exc)[:200])
        n = self._failures_seen.get(key, 0) + 1
        self._failures_seen[key] = n
        if n == 1:
            log.exception(what)
        elif n % FAILURE_LOG_EVERY == 0:
            log.error("%s again (%d times): %r", what, n, exc)

    def _event(self, text: str) -> None:
        log.info(text)
        self.events.append((round(self.clock(), 3), text))

    def _say(self, text: str, severity: int = 6) -> None:
        """An event the ground station should see too (STATUSTEXT, 50 characters)."""
        self._event(text)
        self.link.say(text, severity)

    # -------------------------------------------------------------- operator
    def _on_goal(self, p_W_m: np.ndarray, source: str) -> bool:
        """A goal from the operator (MAVLink or zenoh): taken, or refused with the reason
        said to the ground station; returns whether it was taken."""
        m = self.cfg.mapping
        lo, hi = np.asarray(m.origin_m), np.asarray(m.origin_m) + np.asarray(m.size_m)
        why = ""
        if not np.all((p_W_m > lo) & (p_W_m < hi)):
            why = "outside the mission area"
        elif not self._in_fence(p_W_m):
            why = "inside the geofence margin"
        elif m.ceiling_m is not None and p_W_m[2] >= m.ceiling_m:
            why = f"above ceiling_m {m.ceiling_m}"      # the planners' map ends there
        if why:                       # the reason first: STATUSTEXT keeps 50 characters
            self.stats.goals_refused += 1
            self._event(f"goal {np.round(p_W_m, 2).tolist()} from {source}")
            self._say(f"goal refused: {why}")
            return False
        what = self.supervisor.set_goal(self.clock(), p_W_m)
        if what.startswith("refused"):                  # the reason within STATUSTEXT's 50
            self.stats.goals_refused += 1
            self._say(f"goal {what}")
            self._event(f"(goal {np.round(p_W_m, 2).tolist()} from {source})")
            return False
        self._say(f"goal {np.round(p_W_m, 1).tolist()}: {what}")
        self._event(f"(goal from {source})")
        return True

    def _in_fence(self, p_W_m: np.ndarray) -> bool:
        """Inside the geofence: the mission area less the margin (no floor: the ground)."""
        lo, hi = self._fence_lo, self._fence_hi
        return bool(np.all(p_W_m[0:2] > lo[0:2]) and np.all(p_W_m[0:2] < hi[0:2])
                    and p_W_m[2] < hi[2])

    def _on_land(self, source: str) -> None:
        what = self.supervisor.land(self.clock())
        self._say(f"land ({source}): {what}")

    # --------------------------------------------------------------- control
    def _inputs(self, now: float) -> Inputs:
        has_route = self.autonomy.routed(now, self.cfg.failsafe.look_s)
        route_missing_s = self._no_route.update(
            now, self.supervisor.phase is Phase.FLYING and not has_route)
        in_fence = self.fc.x is None or self._in_fence(self.fc.x[0:3])
        pct = volts = None
        if self.fc.battery is not None and now - self.fc.t_battery_s < BATTERY_FRESH_S:
            pct = float(self.fc.battery[0]) if self.fc.battery[0] >= 0 else None     # -1: unknown
            volts = self.fc.battery[1] if 0.0 < self.fc.battery[1] < 65.0 else None  # 65.535: unknown
        return Inputs(self.fc.x, now - self.fc.t_odometry_s, now - self.fc.t_heartbeat_s, self.fc.armed,
                      self.fc.mode, self.fc.landed, has_route, route_missing_s,
                      self._mpc_failures_in_row, in_fence, pct, volts,
                      now - self.fc.t_message_s if self.link.link_up.is_set() else 0.0)

    async def _control_loop(self) -> None:
        loop = asyncio.get_running_loop()
        period = self.cfg.mpc.dt_s
        # odometry wakes the tick; without it the tick runs on its own two odometry periods
        # late. (A timeout of one Ts raced the odometry it waited for: a tick woke before
        # the due message and flew on one up to an odometry period old, and the
        # odometry-to-setpoint latency's p99 was 13-15 ms against a tick p99 of 6-9 ms.)
        timeout = period + 2.0 / self.cfg.link.odometry_rate_hz
        deadline = self.cfg.failsafe.control_deadline_s
        while True:
            try:
                await asyncio.wait_for(self._tick_due.wait(), timeout)
            except asyncio.TimeoutError:
                pass                        # no odometry: tick anyway (failsafes run)
            self._tick_due.clear()
            now = self.clock()
            self._t_tick = now
            t_odo = self.fc.t_odometry_s
            wake_ms = (now - t_odo) * 1e3            # odometry in -> this tick awake
            try:
                self.link.resend_due()
                decision = self.supervisor.update(now, self._inputs(now))
            except Exception:                # a bug must not end the control loop either
                self._supervision_failed(now)
                continue
            self._supervision_errors_in_row = 0
            for text in decision.events:
                self._say(text, 4 if text.startswith("failsafe") else 6)
            self.link.send_requests(decision.requests)
            if decision.hand_over:        # a neutral last setpoint for the FC's loss timeout
                hover = self._open_loop_hover(now)
                self.link.send(self.link.codec.setpoint(now, hover.q_WB, hover.w_B_radps,
                                                        hover.thrust, attitude=True))
            self._apply_control(decision)
            self._feed_watchdog(now)
            if self.control is Control.LEVEL_HOVER:
                self._set_setpoint(self._open_loop_hover(now), attitude=True)
            elif self.control in (Control.AUTONOMY, Control.HOLD_POINT) and \
                    self.fc.x is not None:
                # its age from its measurement (TIMESYNC), not from its receipt
                x, age = self.fc.x.copy(), now - self.fc.t_measured_s
                e_f, _ = self.forces.current(now)
                self._tick_running = True
                if self.recorder is not None:
                    self.recorder.hold_off()        # it writes between ticks
                t0 = time.perf_counter()
                fut = loop.run_in_executor(self._control_pool, self._timed_control, now, x,
                                           e_f, age)
                try:
                    try:
                        sp = await asyncio.wait_for(asyncio.shield(fut), deadline)
                    except asyncio.TimeoutError:
                        self.stats.missed_deadlines += 1
                        sp = await fut                # late, but still the best setpoint
                except Exception as exc:             # a bug must not end the control loop
                    self._log_failure("control tick failed")
                    self.stats.tick_errors += 1
                    hover = self._open_loop_hover(now)
                    sp = Setpoint(now, hover.q_WB, hover.thrust, hover.w_B_radps,
                                  f"error: {exc}")
                finally:
                    self._tick_running = False
                self._errors_in_row = self._errors_in_row + 1 \
                    if sp.mpc_status.startswith("error") else 0
                self.stats.tick_ms.append((time.perf_counter() - t0) * 1e3)
                mpc = self.autonomy.state.mpc
                if mpc is not None and mpc.qp_iterations:
                    self.stats.qp_iterations.append(mpc.qp_iterations)
                self.stats.ticks += 1
                if sp.mpc_status != self._last_mpc_status:
                    self._event(f"MPC {sp.mpc_status}" + (f": {mpc.reason}" if mpc is not None
                                                           and mpc.reason else ""))
                    self._last_mpc_status = sp.mpc_status
                failed = sp.mpc_status != "ok"
                self._mpc_failures_in_row = self._mpc_failures_in_row + 1 if failed else 0
                self.stats.mpc_failures += int(failed)
                self._set_setpoint(sp, attitude=sp.mpc_status in ("refused", "fallback_hover")
                                   or sp.mpc_status.startswith("error"))
                self.stats.latency_ms.append((self.clock() - t_odo) * 1e3)
                if self.recorder is not None:
                    self.recorder.resume()
                self.stats.wake_ms.append(wake_ms)
                self._record_error(x)
                self._schedule_prepare(now + period)

    def _supervision_failed(self, now: float) -> None:
        """The tick's supervision (its inputs, the supervisor, the link's resends) raised:
        while the service flies the vehicle it gets the open-loop hover this tick, and
        after SUPERVISION_MAX_ERRORS ticks in a row the FC is asked for its own HOLD,
        which needs no setpoints, before the watchdog stops and systemd restarts us."""
        self._log_failure("control tick's supervision failed")
        self.stats.tick_errors += 1
        self._supervision_errors_in_row += 1
        try:
            if self.control is not Control.NONE:
                self._set_setpoint(self._open_loop_hover(now), attitude=True)
            if self._supervision_errors_in_row == SUPERVISION_MAX_ERRORS and \
                    self.control is not Control.NONE:
                self._say("failsafe: supervision failing, asking HOLD", 4)
                self.link.send_requests([("mode", "hold")])
        except Exception:
            self._log_failure("the open-loop hover after a failed supervision failed")
        self._feed_watchdog(now)

    def _control_thread_starts(self) -> None:
        self.stats.realtime["control"] = make_realtime(self.cfg.realtime.fifo_priority,
                                                       "the control thread")

    def _timed_control(self, now: float, x: np.ndarray, e_f: np.ndarray,
                       age: float) -> Setpoint:
        t0 = time.thread_time()
        auto = self.autonomy
        try:
            while self._imu_pending:
                auto.observe_imu(*self._imu_pending.popleft())
            sp = auto.control(now, x, e_f, age, airborne=self.fc.armed and not self.fc.landed)
            if auto.journal is not None:         # the output a replay compares with
                auto.journal("output", t_s=sp.t_s, q_WB=sp.q_WB, thrust=sp.thrust,
                             w_B_radps=sp.w_B_radps, mpc_status=sp.mpc_status,
                             reference=auto.state.reference)
            return sp
        finally:
            self.stats.tick_cpu_ms.append((time.thread_time() - t0) * 1e3)

    def _feed_watchdog(self, now: float) -> None:
        """WATCHDOG=1 only while the control loop ticks and the flight controller is heard
        (systemd restarts a service that is alive but deaf); never while a tick fails."""
        if not self.notifier.enabled:
            return
        heard = now - self.fc.t_heartbeat_s < self.cfg.link.heartbeat_timeout_s or \
            not self.link.link_up.is_set()        # before the link is first up: starting
        if heard and self._errors_in_row < WATCHDOG_MAX_ERRORS and \
                self._supervision_errors_in_row < WATCHDOG_MAX_ERRORS:
            self.notifier.notify("WATCHDOG=1")

    def _schedule_prepare(self, t_next: float) -> None:
        if self._prepare_task is not None:
            self._prepare_task.cancel()
        self._prepare_task = asyncio.create_task(self._prepare(t_next),
                                                 name="kinojgm-prepare")

    async def _prepare(self, t_next: float) -> None:
        """The MPC's preparation phase shortly before the next tick (the RTI's split): the
        tick then only solves the QP with the new state, and finds the solver's code and
        data still in the caches (a tick after 45 ms idle took 3.98 ms at the median
        against 2.74 ms back to back)."""
        await asyncio.sleep(max(0.0, t_next - PREPARE_LEAD_S - self.clock()))
        if self.control not in (Control.AUTONOMY, Control.HOLD_POINT) or self._tick_running:
            return
        e_f, _ = self.forces.current(self.clock())
        if self.recorder is not None:
            self.recorder.hold_off()                # until the tick's setpoint is out
        try:
            await asyncio.get_running_loop().run_in_executor(
                self._control_pool, self.autonomy.prepare, t_next, e_f)
        except Exception:                      # the tick then runs a whole RTI
            self._log_failure("MPC preparation failed")

    def _apply_control(self, decision) -> None:
        auto = self.autonomy
        self.control = decision.control
        if decision.control is Control.HOLD_POINT:
            if self._hold_applied is None or not np.allclose(self._hold_applied,
                                                            decision.hold_W_m):
                auto.hold(decision.hold_W_m)
                self._hold_applied = np.array(decision.hold_W_m, float)
        elif decision.control is Control.AUTONOMY:
            if self.supervisor.goal_changed or self._hold_applied is not None:
                self.supervisor.goal_changed = False
                self._hold_applied = None
                if self.supervisor.goal_W_m is not None:
                    auto.set_goal(self.supervisor.goal_W_m)
        elif decision.control is Control.NONE:
            self.setpoint = None

    def _record_error(self, x: np.ndarray) -> None:
        mpc = self.autonomy.state.mpc
        route = self.autonomy.state.route
        if mpc is not None and route is not None and self.supervisor.phase is Phase.FLYING:
            ref = route.state_at(np.array([self.clock() - route.t0_s]))[0][0]
            err = float(np.linalg.norm(x[0:3] - ref))
            self.stats.error_sum_m += err
            self.stats.error_n += 1
            self.stats.error_max_m = max(self.stats.error_max_m, err)

    def _open_loop_hover(self, now: float) -> Setpoint:
        """The open-loop hover (no usable state): the attitude and thrust that cancel
        gravity and the force estimate e_f (Eq. 1 at a = 0), level when there is none, so
        the wind does not carry the vehicle off while it waits."""
        yaw = euler_zyx_from_quat(self.fc.x[6:10])[2] if self.fc.x is not None else 0.0
        e_f, _ = self.forces.current(now)
        q, a = thrust_to_attitude(np.array([0.0, 0.0, G_MPS2]) - e_f, yaw)
        thrust = min(self.autonomy.mpc.hover_thrust * a / G_MPS2, 1.0)   # as estimated
        return Setpoint(now, q, thrust, np.zeros(3), "level_hover")

    def _set_setpoint(self, sp: Setpoint, attitude: bool) -> None:
        self.setpoint, self._setpoint_attitude = sp, attitude
        self.t_setpoint = self.clock()
        self._send_setpoint()
        if self.recorder is not None:
            self.recorder.setpoint(self.t_setpoint, sp, attitude, self.fc.x)

    def _send_setpoint(self) -> None:
        sp = self.setpoint
        self.link.send(self.link.codec.setpoint(self.clock(), sp.q_WB, sp.w_B_radps, sp.thrust,
                                                attitude=self._setpoint_attitude))
        self.stats.setpoints_sent += 1

    async def _stream_loop(self) -> None:
        period = 1.0 / self.cfg.link.setpoint_rate_hz
        next_s = self.clock()
        last_sent: Optional[float] = None
        while True:
            next_s += period
            delay = next_s - self.clock()
            if delay < -period:                 # fell behind (suspended): re-phase
                next_s = self.clock()
                delay = 0.0
            await asyncio.sleep(max(delay, 0.0))
            now = self.clock()
            if self.control is Control.NONE or self.setpoint is None:
                last_sent = None
                continue
            if now - self.t_setpoint > SETPOINT_MAX_AGE_S:
                self.setpoint, self._setpoint_attitude = self._open_loop_hover(now), True
            self._send_setpoint()
            if last_sent is not None:
                self.stats.period_ms.append((now - last_sent) * 1e3)
            last_sent = now

    # --------------------------------------------------------------- planner
    def _on_depth_cloud(self, cloud) -> None:       # zenoh thread
        if len(self._depth_pending) == DEPTH_QUEUE:
            self.stats.zenoh_dropped += 1            # the oldest goes: the planner is stuck
        self._depth_pending.append(cloud)

    def _fuse_depth_clouds(self) -> None:            # planning thread
        while self._depth_pending:
            cloud = self._depth_pending.popleft()
            self.autonomy.add_depth_frame(self.camera, cloud.p_W_m, cloud.q_WB,
                                          cloud.points_W_m)

    async def _plan_loop(self) -> None:
        loop = asyncio.get_running_loop()
        auto = self.autonomy
        while True:
            await asyncio.sleep(1.0 / PLAN_RATE_HZ)
            if self._depth_pending:
                try:
                    await loop.run_in_executor(self._plan_pool, self._fuse_depth_clouds)
                except Exception:                  # a bad cloud must not end the planning
                    self._log_failure("fusing a depth cloud failed")
                    self.stats.plan_errors += 1
            if self.control is not Control.AUTONOMY or self.fc.x is None or auto.goal is None \
                    or self._stopping:
                continue
            now = self.clock()
            x = self.fc.x.copy()
            e_f, _ = self.forces.current(now)

            def job():
                req = auto.plan_request(now, x, e_f)
                if req is None:
                    return None, None, 0.0
                t0 = time.perf_counter()
                route = auto.solve(req)
                return req, route, (time.perf_counter() - t0) * 1e3

            try:
                req, route, ms = await loop.run_in_executor(self._plan_pool, job)
            except Exception:                      # a bug must not end the planning loop
                self._log_failure("planning failed")
                self.stats.plan_errors += 1
                continue
            if req is not None:
                try:
                    auto.accept(self.clock(), req, route)
                except Exception:                  # nor may taking its result
                    self._log_failure("accepting a route failed")
                    self.stats.plan_errors += 1
                    continue
                self.stats.plans += 1
                self.stats.plan_ms.append(ms)
            while auto.state.events:
                _, text = auto.state.events.popleft()
                self._event(text)

    # -------------------------------------------------------- the online GP
    async def _gp_loop(self) -> None:
        """The GP refits of control/gp_online.py, each on its own thread (seconds of
        scipy), judged on held-out residuals and swapped in by the next control tick."""
        online = self.autonomy.online_gp
        if online is None:
            return
        loop = asyncio.get_running_loop()
        # one generator splits the data (the core's, replayed), one seeds the fits
        split_rng, fit_rng = np.random.default_rng(0), np.random.default_rng(1)
        inducing = self.autonomy.mpc.gp_inducing
        while True:
            await asyncio.sleep(1.0)
            now = self.clock()
            if not online.due(now):
                continue
            # the buffer and the GP in use belong to the control thread (OnlineGP is not
            # thread-safe): the snapshot and the judgement run there, the fit on its own
            snap = await loop.run_in_executor(self._control_pool, self.autonomy.gp_snapshot,
                                              now, split_rng)
            try:
                candidate = await loop.run_in_executor(self._gp_pool, fit_candidate, snap,
                                                       inducing, online.gp, fit_rng)
            except (ValueError, np.linalg.LinAlgError) as exc:   # a refit may fail: keep flying
                log.warning("GP refit failed: %s", exc)
                continue
            accepted = await loop.run_in_executor(self._control_pool, self.autonomy.gp_offer,
                                                  candidate, snap)
            h = online.history[-1]
            self._event(f"GP refit from {h['samples']} samples: held-out RMS "
                        f"{h['rms_in_use_mps2']:.3f} -> {h['rms_candidate_mps2']:.3f} m/s^2, "
                        f"{'swapped in' if accepted else 'kept the one in use'}")

    # ------------------------------------------------------------- telemetry
    async def _telemetry_loop(self) -> None:
        """Encoding routes and corridors to JSON takes milliseconds: it runs on its own
        thread, so the event loop (odometry in, setpoints out) is not held up by it."""
        loop = asyncio.get_running_loop()
        period = 1.0 / self.cfg.zenoh.telemetry_rate_hz
        while True:
            await asyncio.sleep(period)
            if self.bus is None and self.recorder is None:
                continue
            try:
                self._last_route = await loop.run_in_executor(
                    self._telemetry_pool, publish_telemetry, self, self._last_route)
            except Exception:                      # telemetry must never stop the service
                self._log_failure("telemetry failed")
