"""Loop-back flight: the SITL and the onboard service as two processes over MAVLink.

``python -m sitl`` simulates the vehicle in a random forest in wind and publishes depth
points and force estimates on zenoh; ``kinojgm-onboard run`` flies it over MAVLink on
127.0.0.1 (UDP, or a pseudo-terminal UART with --serial). This script is the ground
station: on the SITL's GCS link it sends the goal (SET_POSITION_TARGET_LOCAL_NED to
component 191, forwarded by the autopilot), watches the flight, sends MAV_CMD_NAV_LAND
to the service on arrival, and waits for the landing. The service's route telemetry is
read on zenoh. It prints a summary, writes a plot of the flight over the map and, with
--json, the figures.

    python sitl/run.py --obstacles 249 --wind 0,2,0 --plot out/flight.png --json out/run.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # runnable as a plain script from a checkout
    sys.path.insert(0, str(ROOT))

from pymavlink import mavutil  # noqa: E402

from kinojgm_onboard.config import RealtimeSettings  # noqa: E402
from kinojgm_onboard.frames import enu_to_ned, ned_to_enu  # noqa: E402
from kinojgm_onboard.settings import ConfigError, mapping_from_assignments  # noqa: E402
from sitl.world import load_world  # noqa: E402

SERVICE_COMPONENT = 191
MAV_CMD_NAV_LAND = 21
MAV_CMD_SET_MESSAGE_INTERVAL = 511
RADIUS_M = 0.2
LOG_TAIL = 40                     # lines of each log a failed test shows
# the SITL is the vehicle, which keeps its time on its own computer: above the service's
# default SCHED_FIFO, so the companion's load on this one cannot starve it. (A CI run's
# odometry came 62.5 ms apart on average where it is sent at 100 Hz, with the service at
# SCHED_FIFO and the SITL not: docs/bench/ci_failure.)
SITL_FIFO_PRIORITY = RealtimeSettings().fifo_priority + 10
SOAK_BATTERY_MAH = 100_000


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def lat_lon_of(goal_W_m, home_lat_deg: float, home_lon_deg: float,
               home_ned_m) -> tuple[float, float, float]:
    """A goal (3,) ENU as a ground station sends it: latitude, longitude (deg) and height
    above home (m), from HOME_POSITION's lat/lon and local position (NED). The ground
    station's own arithmetic (equirectangular), not the service's."""
    east, north, up = np.asarray(goal_W_m, float) - ned_to_enu(home_ned_m)
    lat = home_lat_deg + math.degrees(north / 6_378_137.0)
    lon = home_lon_deg + math.degrees(east / (6_378_137.0 * math.cos(math.radians(home_lat_deg))))
    return lat, lon, float(up)


REPOSITION_ATTEMPTS = 3


class GroundStation:
    """A pymavlink client on the SITL's GCS link, recording what the vehicle does; with
    ``signing_key`` it signs what it sends and takes only signed frames (as QGC does)."""

    def __init__(self, port: int, signing_key: Optional[bytes] = None) -> None:
        os.environ["MAVLINK20"] = "1"       # mavutil speaks MAVLink 1 until told: no signing
        mavutil.set_dialect("common")
        self.mav = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                              source_component=190)
        if signing_key is not None:
            self.mav.setup_signing(signing_key, sign_outgoing=True)
        self.track: list[tuple[float, np.ndarray]] = []   # (wall s, p ENU)
        self.speed: list[tuple[float, float]] = []        # (wall s, |v| m/s, the FC's estimate)
        self.texts: list[tuple[float, int, str]] = []      # (wall s, component, text)
        self.armed = False
        self.landed_state = 0
        self.modes: list[int] = []                          # the autopilot's custom_mode
        self.home = None                                    # the FC's HOME_POSITION

    def pump(self, until: float, want=None):
        while time.monotonic() < until:
            msg = self.mav.recv_match(blocking=True, timeout=0.05)
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "LOCAL_POSITION_NED":
                now = time.monotonic()
                self.track.append((now, ned_to_enu([msg.x, msg.y, msg.z])))
                self.speed.append((now, float(np.linalg.norm([msg.vx, msg.vy, msg.vz]))))
            elif kind == "STATUSTEXT":
                self.texts.append((time.monotonic(), msg.get_srcComponent(), msg.text))
            elif kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                self.armed = bool(msg.base_mode & 128)
                self.modes.append(msg.custom_mode)
            elif kind == "EXTENDED_SYS_STATE":
                self.landed_state = msg.landed_state
            elif kind == "HOME_POSITION":
                self.home = msg
            if want is not None and want(msg):
                return msg
        return None

    def said(self, words: str, since: float) -> bool:
        return any(t >= since and c == SERVICE_COMPONENT and words in text
                   for t, c, text in self.texts)

    def send_goal(self, goal_W_m: np.ndarray) -> None:
        n, e, d = enu_to_ned(goal_W_m)
        self.mav.mav.set_position_target_local_ned_send(
            0, 1, SERVICE_COMPONENT, 1, 0b0000_1111_1111_1000, n, e, d, 0, 0, 0, 0, 0, 0, 0, 0)

    def send_reposition(self, goal_W_m: np.ndarray, timeout_s: float = 5.0) -> Optional[int]:
        """The goal as QGroundControl's "Go to location" sends it: MAV_CMD_DO_REPOSITION in
        COMMAND_INT, lat/lon and altitude above home, placed through the FC's
        HOME_POSITION (waited for); to the service's component. Returns the ack's result."""
        if self.home is None and self.pump(time.monotonic() + 10.0, lambda m: m.get_type() ==
                                           "HOME_POSITION") is None:
            raise RuntimeError("no HOME_POSITION from the flight controller")
        h = self.home
        lat, lon, up = lat_lon_of(goal_W_m, h.latitude * 1e-7, h.longitude * 1e-7,
                                  [h.x, h.y, h.z])
        cmd = mavutil.mavlink.MAV_CMD_DO_REPOSITION
        result = None
        for _ in range(REPOSITION_ATTEMPTS):      # DENIED: e.g. no home yet; a GCS tries again
            self.mav.mav.command_int_send(1, SERVICE_COMPONENT,
                                          mavutil.mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                          cmd, 0, 0, -1.0, 0.0, 0.0, math.nan,
                                          int(round(lat * 1e7)), int(round(lon * 1e7)),
                                          float(up))
            ack = self.pump(time.monotonic() + timeout_s,
                            lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd)
            result = None if ack is None else int(ack.result)
            if result != mavutil.mavlink.MAV_RESULT_DENIED:
                break
            self.pump(time.monotonic() + 1.0)
        return result

    def command_service(self, cmd: int, timeout_s: float = 3.0) -> Optional[int]:
        self.mav.mav.command_long_send(1, SERVICE_COMPONENT, cmd, 0, 0, 0, 0, 0, 0, 0, 0)
        ack = self.pump(time.monotonic() + timeout_s,
                        lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd)
        return None if ack is None else int(ack.result)


class RouteListener:
    """Zenoh subscriber to the service's telemetry: routes, timing and health."""

    def __init__(self, endpoint: str, credentials: Optional[tuple[str, str]] = None) -> None:
        from kinojgm_onboard.telemetry.zenoh_session import open_session
        self.routes: list[np.ndarray] = []
        self.counts: dict[str, int] = {}
        self._lock = threading.Lock()
        self.session = open_session(connect=[endpoint], multicast=False,
                                    credentials=credentials)
        self.sub = self.session.declare_subscriber("kinojgm/uav1/telemetry/**", self._on)

    def _on(self, sample) -> None:
        stream = str(sample.key_expr).split("/telemetry/", 1)[1]
        with self._lock:
            self.counts[stream] = self.counts.get(stream, 0) + 1
            if stream == "route/global":
                self.routes.append(np.array(json.loads(bytes(sample.payload.to_bytes()))
                                            ["p_W_m"]))

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def start_process(cmd: list[str], ready: str, timeout_s: float, log_path: Path,
                  env: Optional[dict] = None) -> tuple[subprocess.Popen, list[str]]:
    """Start a process; wait for a line containing `ready`; return (process, its lines so
    far, still growing)."""
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, bufsize=1, env=env)
    lines: list[str] = []
    got = threading.Event()

    def reader() -> None:
        with open(log_path, "w") as log:
            for line in proc.stdout:
                log.write(line)
                log.flush()
                lines.append(line.rstrip())
                if ready in line:
                    got.set()

    threading.Thread(target=reader, daemon=True).start()
    if not got.wait(timeout_s):
        proc.kill()
        raise RuntimeError(f"{' '.join(cmd[1:4])} did not start in {timeout_s:.0f} s: see "
                           f"{log_path}")
    return proc, lines


def stop_process(proc: subprocess.Popen, timeout_s: float = 10.0) -> Optional[int]:
    """SIGTERM, a bounded wait, then SIGKILL; returns the exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


class Loopback:
    """The SITL and the service as two processes on 127.0.0.1, with free ports.

    ``start()`` brings both up; ``gcs_port`` is where a ground station listens (the
    SITL's GCS link sends there), ``zenoh_endpoint`` where the service's zenoh listens.
    ``secure`` (the default, as a shipped set-up): a fresh MAVLink signing key that the
    SITL, the service and the ground station share (``signing_key``), and zenoh users
    (``credentials(user)``: 'sensors' is the SITL, 'operator' may command, 'viewer' reads).
    """

    def __init__(self, workdir: Path, seed: int = 0, obstacles: int = 249,
                 wind: str = "0,2,0", serial: bool = False, prior_map: bool = False,
                 model: str = "gp_mpc", service_settings: Optional[dict] = None,
                 sitl_args: Sequence[str] = (), env: Optional[dict] = None,
                 secure: bool = True, service_nice: int = 0,
                 sitl_fifo: int = SITL_FIFO_PRIORITY) -> None:
        self.workdir, self.seed = workdir, seed
        self.obstacles, self.wind, self.serial = obstacles, wind, serial
        self.prior_map, self.model = prior_map, model
        self.service_settings = service_settings or {}
        self.sitl_args, self.env = list(sitl_args), env
        self.onboard_port, self.gcs_port = free_port(), free_port()
        self.sitl_onboard_target = self.onboard_port     # a test may put a relay between
        self.zenoh_endpoint = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
        self.world_file = workdir / f"world_{seed}.npz"
        self.stats_file = workdir / f"service_{seed}.json"
        self.config_file = workdir / f"service_{seed}.yaml"
        self.recordings_dir = workdir / f"recordings_{seed}"     # the service's MCAP files
        self.sitl: Optional[subprocess.Popen] = None
        self.service: Optional[subprocess.Popen] = None
        self.sitl_lines: list[str] = []
        self.service_lines: list[str] = []
        self.sitl_onboard_port = 0           # where the SITL's onboard link listens
        self.secure = secure
        self.service_nice = service_nice     # as the unit's Nice= (negative needs root)
        self.sitl_fifo = sitl_fifo           # SCHED_FIFO of the SITL (0: a normal process)
        self.signing_key: Optional[bytes] = None
        self._passwords: dict[str, str] = {}
        if secure:
            self._write_secrets()

    def _write_secrets(self) -> None:
        import secrets
        self.signing_key = secrets.token_bytes(32)
        self.key_file = self.workdir / f"signing_{self.seed}.key"
        self.key_file.write_text(self.signing_key.hex() + "\n")
        self._passwords = {u: secrets.token_hex(8) for u in
                           ("kinojgm-onboard", "sensors", "operator", "viewer")}
        self.users_file = self.workdir / f"zenoh_users_{self.seed}.txt"
        self.users_file.write_text("".join(f"{u}:{p}\n" for u, p in self._passwords.items()))
        self.sitl_auth_file = self.workdir / f"zenoh_sitl_{self.seed}.txt"
        self.sitl_auth_file.write_text(f"sensors:{self._passwords['sensors']}\n")
        for f in (self.key_file, self.users_file, self.sitl_auth_file):
            f.chmod(0o600)

    def credentials(self, user: str) -> Optional[tuple[str, str]]:
        """(user, password) for a zenoh client of this rig (None when not secure)."""
        return (user, self._passwords[user]) if self.secure else None

    def start_sitl(self) -> None:
        cmd = [sys.executable, "-m", "sitl", "--obstacles", str(self.obstacles), "--seed",
               str(self.seed), f"--wind={self.wind}", "--gcs", f"127.0.0.1:{self.gcs_port}",
               "--bind-gcs", "127.0.0.1:0", "--bind-onboard", "127.0.0.1:0",
               "--save-world", str(self.world_file), "--no-multicast",
               "--zenoh-connect", self.zenoh_endpoint, "--log-level", "WARNING",
               "--fifo-priority", str(self.sitl_fifo), *self.sitl_args]
        if self.secure:
            cmd += ["--signing-key", str(self.key_file), "--zenoh-auth",
                    str(self.sitl_auth_file)]
        cmd += ["--onboard-pty"] if self.serial else ["--onboard",
                                                      f"127.0.0.1:{self.sitl_onboard_target}"]
        self.sitl, self.sitl_lines = start_process(cmd, "ready", 60.0,
                                                   self.workdir / f"sitl_{self.seed}.log")
        for line in self.sitl_lines:
            if "onboard link listening on udp" in line:
                self.sitl_onboard_port = int(line.split(",")[0].rsplit(":", 1)[1])

    def write_config(self) -> Path:
        if self.serial:
            device = next(ln.rsplit(" ", 1)[1] for ln in self.sitl_lines if "on serial" in ln)
            url = f"serial:{device}:921600"
        else:
            url = f"udpin:127.0.0.1:{self.onboard_port}"
        settings = {
            "link": {"url": url},
            "zenoh": {"multicast": False, "listen": [self.zenoh_endpoint]},
            "mpc": {"model": self.model, "solver_build": "startup"},
            "mission": {"gp_model_file": str((ROOT / "config" / "gp_sitl.npz").resolve())},
            "mapping": {"prior_file": str(self.world_file) if self.prior_map else None},
            "planning": {"search": {"margin_m": 0.2}},
            "recording": {"dir": str(self.recordings_dir)}}
        if self.secure:
            settings["link"]["signing_key_file"] = str(self.key_file)
            settings["zenoh"]["users_file"] = str(self.users_file)
        _merge(settings, self.service_settings)
        self.config_file.write_text(json.dumps(settings))
        return self.config_file

    def start_service(self) -> None:
        self.write_config()
        nice = ["nice", "-n", str(self.service_nice)] if self.service_nice else []
        self.service, self.service_lines = start_process(
            [*nice, sys.executable, "-m", "kinojgm_onboard.cli", "run", "--config",
             str(self.config_file), "--stats-json", str(self.stats_file)],
            "running", 120.0, self.workdir / f"service_{self.seed}.log", self.env)

    def start(self) -> "Loopback":
        self.start_sitl()
        try:
            self.start_service()
        except BaseException:
            self.stop()
            raise
        return self

    def stop(self) -> dict:
        """Stop both (service first); returns the service's stats (empty if it had none)."""
        if self.service is not None:
            stop_process(self.service)
        if self.sitl is not None:
            stop_process(self.sitl)
        return json.loads(self.stats_file.read_text()) if self.stats_file.exists() else {}

    def vehicle_report(self) -> dict:
        """What the SITL said of the vehicle when it stopped: collisions, ground contacts in
        flight and the largest tilt while airborne (None where it said nothing)."""
        found = {"collisions": None, "ground_contacts": None, "max_tilt_deg": None}
        for line in self.sitl_lines:
            m = re.search(r"collisions (\d+); ground contacts in flight (\d+); max tilt in "
                          r"flight ([\d.]+) deg", line)
            if m:
                found = {"collisions": int(m[1]), "ground_contacts": int(m[2]),
                         "max_tilt_deg": float(m[3])}
        return found

    def __enter__(self) -> "Loopback":
        return self.start()

    def __exit__(self, exc_type, exc, tb) -> None:
        self.stop()
        if exc_type is not None:              # a failed test shows what both processes said
            for name, lines in (("sitl", self.sitl_lines), ("service", self.service_lines)):
                print(f"--- last lines of the {name} log ---", *lines[-LOG_TAIL:], sep="\n")


def _merge(into: dict, extra: dict) -> None:
    """Nested settings merged into ``into`` (a key of ``extra`` wins, sections merge)."""
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(into.get(key), dict):
            _merge(into[key], value)
        else:
            into[key] = value


def _settings_from(items: Sequence[str]) -> dict:
    """--set KEY=VALUE items as nested settings (the service validates them)."""
    try:
        return mapping_from_assignments(items)
    except ConfigError as exc:
        raise SystemExit(str(exc)) from exc


def fly(args: argparse.Namespace, seed: int, workdir: Path) -> dict:
    """One loop-back flight; returns its summary."""
    sitl_args = ["--physics", args.physics] + (
        ["--airframe", args.airframe] if args.physics == "rotorpy" else [])
    rig = Loopback(workdir, seed, args.obstacles, args.wind, args.serial, args.prior_map,
                   args.model, service_settings=_settings_from(args.set), sitl_args=sitl_args,
                   service_nice=getattr(args, "service_nice", 0),
                   sitl_fifo=getattr(args, "sitl_fifo", SITL_FIFO_PRIORITY))
    listener = None
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"])
            for _ in range(getattr(args, "cpu_hog", 0))]   # other work on the computer
    try:
        rig.start()
    except BaseException:
        _stop_hogs(hogs)
        raise
    try:
        listener = RouteListener(rig.zenoh_endpoint, rig.credentials("viewer"))
        gs = GroundStation(rig.gcs_port, rig.signing_key)
        if gs.pump(time.monotonic() + 10.0, lambda m: m.get_type() == "HEARTBEAT") is None:
            raise RuntimeError("no heartbeat on the GCS link")
        gs.mav.mav.command_long_send(1, 1, MAV_CMD_SET_MESSAGE_INTERVAL, 0, 32, 50_000,
                                     0, 0, 0, 0, 0)                  # positions at 20 Hz
        # the service is up: its heartbeat (component 191) is forwarded here
        if gs.pump(time.monotonic() + 10.0, lambda m: m.get_type() == "HEARTBEAT" and
                   m.get_srcComponent() == SERVICE_COMPONENT) is None:
            raise RuntimeError("the service's heartbeat never reached the ground station")
        world = load_world(rig.world_file)
        goal = np.asarray(args.goal if args.goal is not None else world.goal_W_m, float)
        if len(world.boxes) and float(world.signed_distance(goal[None, :])[0]) < 1.0:
            raise RuntimeError(f"goal {goal.tolist()} is within 1 m of a pillar of this forest")
        t_goal = time.monotonic()
        gs.send_goal(goal)
        arrived = False
        deadline = t_goal + args.timeout
        while time.monotonic() < deadline and not arrived:
            gs.pump(time.monotonic() + 0.2)
            arrived = gs.said("arrived", t_goal)
            if gs.said("landed in failsafe", t_goal):
                break
        t_arrive = time.monotonic()
        land_ack = gs.command_service(MAV_CMD_NAV_LAND)
        gs.pump(time.monotonic() + 1.0)
        landed = False
        t_end = time.monotonic() + 30.0
        while time.monotonic() < t_end and not landed:
            gs.pump(time.monotonic() + 0.2)
            landed = gs.landed_state == 1 and not gs.armed
    finally:
        if listener is not None:
            listener.close()
        stats = rig.stop()
        _stop_hogs(hogs)
    vehicle = rig.vehicle_report()
    t = np.array([tt for tt, _ in gs.track]) - t_goal
    track = np.array([p for _, p in gs.track])
    speed = np.array([(tt - t_goal, v) for tt, v in gs.speed]).reshape(-1, 2)
    flown = track[(t >= 0) & (t <= t_arrive - t_goal)] if len(track) else track
    clearance = float(world.signed_distance(track).min()) - RADIUS_M \
        if len(world.boxes) and len(track) else math.inf
    summary = {
        "success": bool(arrived and landed and clearance > 0 and vehicle["collisions"] == 0
                        and vehicle["ground_contacts"] == 0),
        "physics": args.physics,
        "airframe": args.airframe if args.physics == "rotorpy" else None,
        "max_tilt_deg": vehicle["max_tilt_deg"], "ground_contacts": vehicle["ground_contacts"],
        "collisions": vehicle["collisions"],
        "seed": seed, "obstacles": args.obstacles, "wind_mps2": args.wind,
        "link": "serial (pty, 921600 baud)" if args.serial else "udp",
        "mpc_model": args.model, "map": "prior + sensed" if args.prior_map else "sensed",
        "arrived": bool(arrived), "landed": bool(landed), "land_ack": land_ack,
        "flight_time_s": float(t_arrive - t_goal) if arrived else None,
        "path_length_m": float(np.sum(np.linalg.norm(np.diff(flown, axis=0), axis=1)))
        if len(flown) > 1 else 0.0,
        "mean_error_m": stats.get("tracking_error_m", {}).get("mean"),
        "max_error_m": stats.get("tracking_error_m", {}).get("max"),
        "min_clearance_m": clearance,
        "solve_ms_median": stats.get("tick_ms", {}).get("median"),
        "solve_ms_p99": stats.get("tick_ms", {}).get("p99"),
        "solve_cpu_ms_median": stats.get("tick_cpu_ms", {}).get("median"),
        "solve_cpu_ms_p99": stats.get("tick_cpu_ms", {}).get("p99"),
        "plan_ms_median": stats.get("plan_ms", {}).get("median"),
        "setpoint_period_ms": stats.get("setpoint_period_ms", {}).get("median"),
        "setpoint_jitter_p99_ms": stats.get("setpoint_period_ms", {}).get("jitter_p99"),
        "latency_p99_ms": stats.get("latency_ms", {}).get("p99"),
        "cpu_hogs": getattr(args, "cpu_hog", 0),
        "service_nice": getattr(args, "service_nice", 0),
        "sitl_fifo": getattr(args, "sitl_fifo", SITL_FIFO_PRIORITY),
        "realtime": stats.get("realtime"),
        "cpu_percent": stats.get("cpu_percent"),
        "max_rss_mb": stats.get("max_rss_mb"),
        "missed_deadlines": stats.get("missed_deadlines"),
        "mpc_failures": stats.get("mpc_failures"),
        "plans": stats.get("plans"),
        "telemetry_received": dict(listener.counts) if listener is not None else {},
        "service_events": [text for _, text in stats.get("events", [])][-30:],
        "recording": (stats.get("recording") or {}).get("files"),
    }
    summary["recording_mb"] = sum(Path(f).stat().st_size for f in summary["recording"]) / 1e6 \
        if summary["recording"] else None
    if args.plot:
        plot_path = args.plot if args.flights == 1 else \
            str(Path(args.plot).with_name(f"{Path(args.plot).stem}_{seed}.png"))
        _plot(plot_path, world, t, track, speed, listener.routes if listener else [], goal,
              summary)
        summary["plot"] = plot_path
        if summary["recording"]:               # the service's own view, from its recording
            timeline = str(Path(plot_path).with_name(f"{Path(plot_path).stem}_timeline.png"))
            try:
                from kinojgm_onboard.recording.plot import plot_flight
                summary["plot_timeline"] = str(plot_flight(summary["recording"], timeline))
            except (ImportError, ValueError) as exc:
                print(f"(no timeline plot: {exc})")
    return summary


def _stop_hogs(hogs: list) -> None:
    for h in hogs:
        h.kill()
        h.wait(5)


def _rss_mb(pid: int) -> Optional[float]:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def _free_goal(world, rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """A goal 1.5 m clear of every pillar, inside [lo, hi]."""
    for _ in range(1000):
        goal = np.array([rng.uniform(lo[0], hi[0]), rng.uniform(lo[1], hi[1]), 1.2])
        if not len(world.boxes) or world.signed_distance(goal[None, :])[0] > 1.5:
            return goal
    raise RuntimeError("no free goal in this forest")


def soak(args: argparse.Namespace, seconds: float, workdir: Path) -> dict:
    """Goals back to back for `seconds` in one service run: its memory over time, deadline
    misses, MPC fallbacks and failsafes (issue 16's soak)."""
    # a pack that lasts the soak (a 5 Ah one reaches battery_hold_pct in about 16 minutes
    # of hovering, and the service then rightly lands): the soak is of the software
    rig = Loopback(workdir, args.seed, args.obstacles, args.wind, args.serial, args.prior_map,
                   args.model, service_settings=_settings_from(args.set),
                   sitl_args=["--battery", "100", str(SOAK_BATTERY_MAH)])
    rng = np.random.default_rng(args.seed)
    goals, rss, t0 = [], [], time.monotonic()
    rig.start()
    try:
        gs = GroundStation(rig.gcs_port, rig.signing_key)
        if gs.pump(time.monotonic() + 10.0, lambda m: m.get_type() == "HEARTBEAT" and
                   m.get_srcComponent() == SERVICE_COMPONENT) is None:
            raise RuntimeError("the service's heartbeat never reached the ground station")
        world = load_world(rig.world_file)
        lo, hi = np.asarray(world.start_W_m)[0:2] + [2.0, -8.0], np.array([12.0, 8.0])
        t_rss = 0.0
        while time.monotonic() - t0 < seconds:
            goal = _free_goal(world, rng, lo, hi)
            t_goal = time.monotonic()
            gs.send_goal(goal)
            arrived = failsafe = False
            while time.monotonic() - t_goal < args.timeout and not (arrived or failsafe):
                gs.pump(time.monotonic() + 0.2)
                arrived = gs.said("arrived", t_goal)
                failsafe = gs.said("landed in failsafe", t_goal)
                if time.monotonic() - t_rss > 10.0:
                    t_rss = time.monotonic()
                    rss.append((t_rss - t0, _rss_mb(rig.service.pid)))
            goals.append({"goal": goal.tolist(), "arrived": bool(arrived),
                          "time_s": time.monotonic() - t_goal})
            done = time.monotonic() - t0
            sys.stderr.write(f"\rsoak [{'#' * int(40 * min(done / seconds, 1)):<40}] "
                             f"{done:.0f}/{seconds:.0f} s, {sum(g['arrived'] for g in goals)}"
                             f"/{len(goals)} goals")
            sys.stderr.flush()
            if failsafe:
                break
        sys.stderr.write("\n")
        gs.command_service(MAV_CMD_NAV_LAND)
        gs.pump(time.monotonic() + 15.0, lambda m: False)
    finally:
        stats = rig.stop()
    vehicle = rig.vehicle_report()
    samples = [(t, m) for t, m in rss if m is not None]
    settle = [m for t, m in samples if t >= min(120.0, seconds / 4)]
    out = {"seconds": time.monotonic() - t0, "goals": len(goals),
           "arrived": sum(g["arrived"] for g in goals),
           "rss_mb": {"first": samples[0][1] if samples else None,
                      "after_warm_up": settle[0] if settle else None,
                      "last": samples[-1][1] if samples else None,
                      "growth_after_warm_up": settle[-1] - settle[0] if settle else None},
           "rss_samples": samples,
           "missed_deadlines": stats.get("missed_deadlines"), "ticks": stats.get("ticks"),
           "tick_errors": stats.get("tick_errors"), "mpc_failures": stats.get("mpc_failures"),
           "plan_errors": stats.get("plan_errors"), "task_failures": stats.get("task_failures"),
           "latency_ms": stats.get("latency_ms"), "tick_ms": stats.get("tick_ms"),
           "failsafes": [t for _, t in stats.get("events", []) if t.startswith("failsafe")],
           "collisions": vehicle["collisions"], "ground_contacts": vehicle["ground_contacts"],
           "max_tilt_deg": vehicle["max_tilt_deg"], "per_goal": goals}
    if args.plot and samples:
        try:
            import matplotlib
            matplotlib.use("Agg")
            import matplotlib.pyplot as plt
            fig, ax = plt.subplots(figsize=(7, 3.5))
            ax.plot([t / 60 for t, _ in samples], [m for _, m in samples], "o-")
            ax.set(xlabel="minutes", ylabel="service RSS [MB]",
                   title=f"soak: {out['arrived']}/{out['goals']} goals, "
                         f"{out['missed_deadlines']} missed deadlines")
            fig.tight_layout()
            Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
            fig.savefig(args.plot, dpi=110)
            plt.close(fig)
            out["plot"] = args.plot
        except ImportError:
            pass
    return out


def _plot(path: str, world, t: np.ndarray, track: np.ndarray, speed: np.ndarray, routes: list,
          goal: np.ndarray, summary: dict) -> None:
    """The flight: the map with the routes and the track; height and speed over time.
    t (n,) s since the goal, track (n, 3) ENU m; speed (k, 2): (s since the goal, m/s),
    the flight controller's velocity estimate (positions differenced at 20 Hz spiked)."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib.patches import Rectangle
    except ImportError:
        print("(matplotlib is not installed: pip install '.[plot]' for the plot)")
        return
    fig, (ax_map, ax_z) = plt.subplots(1, 2, figsize=(13, 5.5),
                                       gridspec_kw={"width_ratios": [1, 1.2]})
    for b in world.boxes:
        ax_map.add_patch(Rectangle((b[0], b[1]), b[3] - b[0], b[4] - b[1], color="0.6"))
    for i, r in enumerate(routes):
        ax_map.plot(r[:, 0], r[:, 1], "-", color="tab:orange", lw=0.8, alpha=0.6,
                    label="planned routes (zenoh)" if i == 0 else None)
    if len(track):
        ax_map.plot(track[:, 0], track[:, 1], "b-", lw=1.6, label="flown")
        ax_map.plot(*track[0, :2], "go", label="start")
    ax_map.plot(*goal[:2], "r*", ms=12, label="goal")
    lo, hi = world.origin_m, world.origin_m + world.size_m
    ax_map.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), aspect="equal", xlabel="x east [m]",
               ylabel="y north [m]",
               title=f"{len(world.boxes)} pillars, wind {summary['wind_mps2']} m/s^2, "
                     f"{'success' if summary['success'] else 'FAILED'}")
    ax_map.legend(loc="upper right", fontsize=8)
    if len(track):
        ax_z.plot(t, track[:, 2], label="z up [m]")
    if len(speed):
        ax_z.plot(speed[:, 0], speed[:, 1], label="speed [m/s]", alpha=0.7)
    ax_z.axvline(0.0, color="k", ls=":", lw=0.8)
    ax_z.set(xlabel="time since the goal [s]", title=(
        f"flight {summary['flight_time_s'] or float('nan'):.1f} s, tracking error mean "
        f"{summary['mean_error_m'] or float('nan'):.3f} m, clearance "
        f"{summary['min_clearance_m']:.2f} m"))
    ax_z.grid(True)
    ax_z.legend()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


KEYS = ("success", "physics", "link", "map", "flight_time_s", "path_length_m",
        "max_tilt_deg", "ground_contacts", "collisions", "mean_error_m",
        "max_error_m", "min_clearance_m", "solve_ms_median", "solve_ms_p99", "plan_ms_median",
        "setpoint_jitter_p99_ms", "latency_p99_ms", "cpu_percent", "max_rss_mb",
        "missed_deadlines", "plot", "plot_timeline", "recording")


def _vector3(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z, got {text!r}")
    return tuple(float(v) for v in parts)  # type: ignore[return-value]


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="sitl/run.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--obstacles", type=int, default=249)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--wind", default="0,2,0", help="nominal disturbance X,Y,Z m/s^2, ENU")
    p.add_argument("--flights", type=int, default=1, help="flights, seeds seed, seed+1, ...")
    p.add_argument("--physics", default="native", choices=["native", "rotorpy"],
                   help="the SITL's physics (rotorpy: pip install -e '.[rotorpy]')")
    p.add_argument("--airframe", default="px4_sihsim_quadx",
                   help="with --physics rotorpy: the rotorpy.vehicles airframe")
    p.add_argument("--serial", action="store_true",
                   help="fly over a pseudo-terminal UART at 921600 baud instead of UDP")
    p.add_argument("--prior-map", action="store_true",
                   help="give the service the forest up front (default: it maps from depth)")
    p.add_argument("--model", default="gp_mpc", choices=["gp_mpc", "nmpc", "nominal"])
    p.add_argument("--goal", type=_vector3, help="goal X,Y,Z ENU (default: the world's)")
    p.add_argument("--timeout", type=float, default=90.0, help="seconds to reach the goal")
    p.add_argument("--plot", default="out/flight.png")
    p.add_argument("--json")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a service setting for the flight, e.g. planning.search.max_vel_mps=2 "
                        "(keys as in config/default.yaml, YAML values)")
    p.add_argument("--cpu-hog", type=int, default=0, metavar="N",
                   help="run N busy-loop processes beside the flight (latency under load)")
    p.add_argument("--service-nice", type=int, default=0, metavar="N",
                   help="run the service at this nice value (the unit's Nice=-10; negative "
                        "values need root)")
    p.add_argument("--sitl-fifo", type=int, default=SITL_FIFO_PRIORITY, metavar="N",
                   help="run the SITL at SCHED_FIFO N, above the service, as the vehicle keeps "
                        f"its time on its own computer (default {SITL_FIFO_PRIORITY}; 0: a "
                        "normal process; needs root or RLIMIT_RTPRIO, else it says so and "
                        "runs normally)")
    p.add_argument("--soak", type=float, metavar="SECONDS",
                   help="fly goals back to back this long in one service run (memory, "
                        "deadline misses, fallbacks); --json gets the figures")
    args = p.parse_args(argv)
    workdir = Path(tempfile.mkdtemp(prefix="kinojgm-run-"))
    if args.soak:
        out = soak(args, args.soak, workdir)
        for key in ("goals", "arrived", "missed_deadlines", "mpc_failures", "tick_errors",
                    "failsafes", "rss_mb", "collisions", "ground_contacts"):
            print(f"{key:>24}: {out[key]}")
        print(f"{'logs':>24}: {workdir}")
        if args.json:
            from kinojgm_onboard.bench.report import write_json
            write_json(args.json, out)
        return 0 if out["arrived"] == out["goals"] and not out["failsafes"] else 1
    results = []
    for i in range(args.flights):
        seed = args.seed + i
        print(f"flight {i + 1}/{args.flights} (seed {seed}) ...", flush=True)
        s = fly(args, seed, workdir)
        results.append(s)
        for key in KEYS:
            value = s.get(key)
            print(f"{key:>24}: {value:.3f}" if isinstance(value, float) else
                  f"{key:>24}: {value}")
    ok = sum(r["success"] for r in results)
    if args.flights > 1:
        print(f"{ok}/{args.flights} flights succeeded")
    print(f"{'logs':>24}: {workdir}")
    if args.json:
        from kinojgm_onboard.bench.report import write_json
        write_json(args.json, results[0] if args.flights == 1 else {
            "flights": results, "success_rate": ok / args.flights})
    return 0 if ok == args.flights else 1


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
