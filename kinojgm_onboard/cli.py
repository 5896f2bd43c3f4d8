"""`kinojgm-onboard`: the service's command line.

    kinojgm-onboard run --config FILE        fly (systemd runs this); --foxglove: live 3-D view
    kinojgm-onboard replay FILE.mcap...      re-run the core on a recording; where it diverges
    kinojgm-onboard plot FILE.mcap... [-o]   a PNG of a recorded flight
    kinojgm-onboard check-config FILE        validate a config and what it names (exit 2)
    kinojgm-onboard keygen FILE              write a MAVLink signing key (mode 0600)
    kinojgm-onboard zenoh-users FILE         write zenoh users (and FILE.<user> credentials)
    kinojgm-onboard goal X Y Z | land        send a goal / LAND over zenoh (as 'operator')
    kinojgm-onboard default-config           every key with its default and doc
    kinojgm-onboard build-solver [--config]  compile and cache the MPC (and the search)
    kinojgm-onboard train-gp --out FILE      fit the GP residual on SITL training flights

Exit codes: 0 done, 1 runtime failure (replay: the setpoints diverged), 2 bad
configuration or arguments.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import faulthandler
import gc
import json
import logging
import os
import signal
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

from kinojgm_onboard.config import ServiceConfig, load_service_config
from kinojgm_onboard.preflight import preflight
from kinojgm_onboard.service.realtime import make_realtime
from kinojgm_onboard.settings import ConfigError, render_yaml

DEFAULT_HEADER = """kinojgm-onboard service settings: every key, with its default.
Units are SI; frames ENU (world) and FLU (body).
Regenerate with: kinojgm-onboard default-config > config/default.yaml
"""

log = logging.getLogger("kinojgm")
SWITCH_INTERVAL_S = 0.0005


def _load(path: Optional[str]) -> tuple[ServiceConfig, Path]:
    if path is None:
        return ServiceConfig(), Path.cwd()
    return load_service_config(path), Path(path).resolve().parent


async def _run(config: ServiceConfig, config_dir: Path, stats_json: Optional[str]) -> int:
    from kinojgm_onboard.service.app import OnboardService
    service = OnboardService(config, config_dir)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    fatal = [f for f in preflight(config, config_dir) if f.fatal]
    if fatal:
        for f in fatal:
            print(f"kinojgm-onboard: config error: {f.key_path}: {f.message}", file=sys.stderr)
        return 2
    # the event loop receives the odometry and sends the setpoints: it runs at SCHED_FIFO
    # with the control thread (service/realtime.py); threads started from here on are normal
    service.stats.realtime["event_loop"] = make_realtime(config.realtime.fifo_priority,
                                                         "the event loop")
    try:
        await service.start()
    except (ValueError, OSError) as exc:
        print(f"kinojgm-onboard: cannot start: {exc}", file=sys.stderr)
        await service.stop()
        return 2 if isinstance(exc, ValueError) else 1
    # everything built so far (CasADi functions, numba dispatchers, the map) lives for the
    # whole run: keep the collector from walking it again (a full pass takes tens of ms,
    # and it stalls the control loop while it runs)
    gc.collect()
    gc.freeze()
    print("kinojgm-onboard: running", flush=True)
    waits = [asyncio.create_task(stop.wait()), asyncio.create_task(service.failed.wait())]
    await asyncio.wait(waits, return_when=asyncio.FIRST_COMPLETED)
    for w in waits:
        w.cancel()
    log.info("stopping" if not service.failed.is_set() else f"stopping: {service.failure}")
    report = service.report()
    await service.stop()
    if stats_json:
        Path(stats_json).parent.mkdir(parents=True, exist_ok=True)
        Path(stats_json).write_text(json.dumps(report, indent=2, default=str) + "\n")
    return 1 if service.failed.is_set() else 0


def _keygen(path: str, force: bool) -> int:
    """A random 32-byte key as 64 hex digits, readable by its owner only."""
    import secrets
    target = Path(path)
    if target.exists() and not force:
        print(f"kinojgm-onboard: {target} exists (--force to replace it)", file=sys.stderr)
        return 2
    target.parent.mkdir(parents=True, exist_ok=True)
    _write_private(target, secrets.token_hex(32) + "\n")
    print(f"{target}: a MAVLink 2 signing key; set link.signing_key_file to it and give the "
          "same key to the flight controller and the ground station (docs/service.md, the "
          "threat model)")
    return 0


def _build_solver(config: ServiceConfig, config_dir: Path) -> int:
    import numpy as np

    from kinojgm_onboard.autonomy import Autonomy
    from kinojgm_onboard.mapping.voxel_map import VoxelMap
    from kinojgm_onboard.service.app import load_gp, solver_cache
    if config.mpc.model == "gp_mpc" and not config.mission.gp_model_file:
        config = _with_model(config, "nmpc")      # nothing to build the GP term from
    try:
        gp = load_gp(config, config_dir)
    except ValueError as exc:
        print(f"kinojgm-onboard: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    vmap = VoxelMap.empty(np.zeros(3), (6.0, 6.0, 3.0), config.planning.map_resolution_m)
    auto = Autonomy(config, vmap, gp, np.random.default_rng(0), clock=time.perf_counter)
    compiled = "interpreted (mpc.solver_build: off)"
    if config.mpc.solver_build != "off":
        try:
            auto.mpc.use_compiled(solver_cache(config, config_dir), build=True)
        except RuntimeError as exc:
            print(f"kinojgm-onboard: the MPC cannot be compiled: {exc}", file=sys.stderr)
            return 1
        c = auto.mpc.compiled
        compiled = (f"compiled into {c.path} in {c.compile_s:.1f} s" if c.built_now
                    else f"found compiled in {c.path}")
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    auto.warm_up(np.array([3.0, 3.0, 1.5]))
    print(f"MPC ({config.mpc.model}, {config.mpc.qp_solver}) {compiled}; search compiled / "
          f"loaded: {t_build:.2f} s to build, {time.perf_counter() - t0:.2f} s for the first "
          "search and tick")
    return 0


def _with_model(config: ServiceConfig, model: str) -> ServiceConfig:
    import dataclasses
    return dataclasses.replace(config, mpc=dataclasses.replace(config.mpc, model=model))


def _train_gp(out: str, quick: bool, seed: int) -> int:
    from kinojgm_onboard.bench.mpc import train_gp
    gp, (Z, _) = train_gp(ServiceConfig().vehicle, quick, seed)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    gp.save(out)
    print(f"{out}: GP residual from {len(Z)} samples, {gp.inducing} inducing points")
    return 0


ZENOH_USERS = ("kinojgm-onboard", "operator", "sensors", "viewer")


def _zenoh_users(path: str, force: bool) -> int:
    """The service's zenoh.users_file with a random password per user, and one
    credentials file per user beside it (FILE.<user>) for the clients."""
    import secrets
    target = Path(path)
    if target.exists() and not force:
        print(f"kinojgm-onboard: {target} exists (--force to replace it)", file=sys.stderr)
        return 2
    target.parent.mkdir(parents=True, exist_ok=True)
    users = {u: secrets.token_urlsafe(18) for u in ZENOH_USERS}
    _write_private(target, "".join(f"{u}:{p}\n" for u, p in users.items()))
    for u, p in users.items():
        _write_private(target.with_name(f"{target.name}.{u}"), f"{u}:{p}\n")
    print(f"{target}: zenoh users {', '.join(users)}; {target.name}.<user> holds each one's "
          "credentials (the SITL or a camera driver: .sensors; a ground station: .operator)")
    return 0


def _write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
    os.chmod(path, 0o600)


def _client_session(args: argparse.Namespace):
    """A zenoh client session to --connect with the --credentials file's user, or None
    (said on stderr) when that file cannot be read."""
    from kinojgm_onboard.telemetry.zenoh_session import open_session, read_credentials
    creds = None
    if args.credentials:
        try:
            creds = read_credentials(args.credentials)
        except ValueError as exc:
            print(f"kinojgm-onboard: {exc}", file=sys.stderr)
            return None
    return open_session(connect=[args.connect], credentials=creds)


def _zenoh_command(args: argparse.Namespace) -> int:
    """A goal or LAND on kinojgm/<vehicle>/cmd/* with an operator's credentials."""
    from kinojgm_onboard.telemetry.payloads import JSON_ENCODING, SCHEMA, encode_goal
    from kinojgm_onboard.telemetry.zenoh_session import encoding, key
    session = _client_session(args)
    if session is None:
        return 2
    try:
        time.sleep(args.wait)                       # the session reaches the service
        json_put = encoding(JSON_ENCODING)
        if args.command == "goal":
            session.put(key(args.vehicle, "cmd", "goal"), encode_goal([args.x, args.y, args.z]),
                        encoding=json_put)
        else:
            session.put(key(args.vehicle, "cmd", "land"), f'{{"schema": {SCHEMA}}}'.encode(),
                        encoding=json_put)
        time.sleep(0.2)
    finally:
        session.close()
    print(f"sent {args.command} to {args.vehicle} at {args.connect}")
    return 0


class _JournalPriority(logging.Filter):
    """Adds record.priority, the syslog level journald reads from a "<N>" prefix."""

    LEVELS = ((logging.CRITICAL, 2), (logging.ERROR, 3), (logging.WARNING, 4),
              (logging.INFO, 6), (logging.DEBUG, 7))

    def filter(self, record: logging.LogRecord) -> bool:
        record.priority = next((p for lv, p in self.LEVELS if record.levelno >= lv), 7)
        return True


def _configure_logging(level: str, environ) -> logging.Handler:
    """Under systemd (JOURNAL_STREAM set) lines carry journald priorities ("<4>...": a
    warning shows as one in `journalctl -p warning`) and no time (journald stamps them);
    elsewhere, time and level."""
    handler = logging.StreamHandler()
    if environ.get("JOURNAL_STREAM"):
        handler.addFilter(_JournalPriority())
        handler.setFormatter(logging.Formatter("<%(priority)d>%(name)s: %(message)s"))
    else:
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: "
                                               "%(message)s"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level)
    return handler


def _echo(args: argparse.Namespace) -> int:
    """Print kinojgm/<vehicle>/telemetry/<stream> samples, one JSON line each, prefixed by
    the stream's name where the key expression matches several."""
    import queue

    from kinojgm_onboard.telemetry.zenoh_session import key
    samples: queue.Queue = queue.Queue(maxsize=1000)
    prefix = key(args.vehicle, "telemetry", "")

    def on_sample(sample) -> None:
        try:
            samples.put_nowait((str(sample.key_expr), bytes(sample.payload.to_bytes())))
        except queue.Full:                     # a slow terminal: drop, never block zenoh
            pass

    session = _client_session(args)
    if session is None:
        return 2
    sub = session.declare_subscriber(key(args.vehicle, "telemetry", args.stream), on_sample)
    shown = 0
    try:
        while not args.count or shown < args.count:
            try:
                name, payload = samples.get(timeout=args.timeout or None)
            except queue.Empty:
                print(f"kinojgm-onboard: nothing on {args.stream} for {args.timeout} s",
                      file=sys.stderr)
                return 1
            text = payload.decode("utf-8", "replace")
            print(text if "*" not in args.stream else f"{name[len(prefix):]} {text}",
                  flush=True)
            shown += 1
    except KeyboardInterrupt:
        pass
    finally:
        sub.undeclare()
        session.close()
    return 0


def _replay(args: argparse.Namespace) -> int:
    from kinojgm_onboard.recording.journal import ReplayError
    from kinojgm_onboard.recording.replay import replay
    from kinojgm_onboard.settings import mapping_from_assignments

    def progress(i: int, n: int) -> None:
        sys.stderr.write(f"\rreplay [{'#' * int(40 * i / max(n, 1)):<40}] {i}/{n} entries")
        sys.stderr.flush()
    try:
        report = replay(args.files, args.search_again, mapping_from_assignments(args.set),
                        progress)
    except (ReplayError, ConfigError, ValueError, OSError) as exc:
        print(f"\nkinojgm-onboard: replay: {exc}", file=sys.stderr)
        return 2
    sys.stderr.write("\n")
    out = report.summary()
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    print(f"{report.identical} of {report.ticks} setpoints bit-for-bit the recorded ones; "
          f"largest differences: thrust {report.max_thrust_diff:.3g}, rates "
          f"{report.max_rate_diff_radps:.3g} rad/s, attitude {report.max_attitude_diff:.3g}")
    if report.first is not None:
        f = report.first
        print(f"first divergence: tick {f.tick} at t {f.t_s:.3f} s: {f.what}")
    if report.stopped_at is not None:
        print(f"replay stopped at entry {report.stopped_at} of {report.entries}: the core "
              f"had parted from the recorded flight")
    if report.raced_ticks:
        print(f"{len(report.raced_ticks)} ticks ran beside a depth frame being fused (the live "
              f"tick may have seen part of it); first divergence at one of them: "
              f"{report.first is not None and report.first.tick in report.raced_ticks}")
    for m in report.search_mismatches:
        print(f"search {m[1]} of {m[0]}: {m[2]}")
    return 0 if report.bit_for_bit else 1


def _plot(args: argparse.Namespace) -> int:
    try:
        from kinojgm_onboard.recording.plot import plot_flight
        out = args.out or str(Path(args.files[0]).with_suffix(".png"))
        print(plot_flight(args.files, out))
    except ImportError as exc:
        print(f"kinojgm-onboard: plot needs matplotlib (pip install '.[plot]'): {exc}",
              file=sys.stderr)
        return 2
    except (ValueError, OSError) as exc:
        print(f"kinojgm-onboard: plot: {exc}", file=sys.stderr)
        return 2
    return 0


def _version() -> str:
    """The installed distribution's version (pyproject.toml), or "unknown" when the package
    runs from a tree that was never installed."""
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("kinojgm-onboard")
    except PackageNotFoundError:
        return "unknown"


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="kinojgm-onboard", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run the service")
    run.add_argument("--config", required=True)
    run.add_argument("--log-level", default="INFO")
    run.add_argument("--stats-json", help="write loop timings and counters here on exit")
    run.add_argument("--foxglove", nargs="?", type=int, const=8765, default=None,
                     metavar="PORT", help="serve the recording live to Foxglove (ws, "
                                          "recording.foxglove_host; default port 8765)")
    replay = sub.add_parser("replay", help="re-run the clock-free core on a recording and "
                                           "compare its setpoints with the recorded ones")
    replay.add_argument("files", nargs="+", help="the run's .mcap files, oldest first")
    replay.add_argument("--search-again", action="store_true",
                        help="run the route searches too (default: take the recorded routes)")
    replay.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="change a setting of the recorded config (e.g. mpc.horizon=25)")
    replay.add_argument("--json", help="write the report here")
    plot = sub.add_parser("plot", help="a PNG of a recorded flight")
    plot.add_argument("files", nargs="+", help="the run's .mcap files, oldest first")
    plot.add_argument("-o", "--out", help="the PNG (default: next to the first file)")
    check = sub.add_parser("check-config", help="validate a config file and exit")
    check.add_argument("file")
    sub.add_parser("default-config", help="print every setting with its default and its doc")
    keygen = sub.add_parser("keygen", help="write a MAVLink 2 signing key")
    keygen.add_argument("file")
    keygen.add_argument("--force", action="store_true", help="replace an existing key")
    users = sub.add_parser("zenoh-users", help="write a zenoh users file and credentials")
    users.add_argument("file")
    users.add_argument("--force", action="store_true", help="replace existing files")
    for name, helptext in (("goal", "send a goal (ENU metres) over zenoh"),
                           ("land", "send LAND over zenoh"),
                           ("echo", "print a telemetry stream (state, mpc, health, ...) as "
                                    "JSON lines")):
        cmd = sub.add_parser(name, help=helptext)
        if name == "goal":
            for axis in ("x", "y", "z"):
                cmd.add_argument(axis, type=float)
        if name == "echo":
            cmd.add_argument("stream", help="a telemetry stream (docs/interfaces.md), e.g. "
                                            "state, route/global; ** for all")
            cmd.add_argument("--count", type=int, default=0,
                             help="stop after this many samples (0: until Ctrl-C)")
            cmd.add_argument("--timeout", type=float, default=0.0,
                             help="give up after this many seconds without one (0: never)")
        cmd.add_argument("--connect", default="tcp/127.0.0.1:7448",
                         help="the service's zenoh endpoint")
        cmd.add_argument("--credentials", help="a user:password file (zenoh-users FILE.operator)")
        cmd.add_argument("--vehicle", default="uav1")
        if name != "echo":
            cmd.add_argument("--wait", type=float, default=1.0,
                             help="seconds to let the session connect first")
    build = sub.add_parser("build-solver", help="compile and cache the MPC and the search")
    build.add_argument("--config")
    train = sub.add_parser("train-gp", help="fit the GP residual on SITL training flights")
    train.add_argument("--out", required=True)
    train.add_argument("--quick", action="store_true")
    train.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.command == "default-config":
        print(render_yaml(ServiceConfig(), DEFAULT_HEADER), end="")
        return 0
    if args.command == "train-gp":
        return _train_gp(args.out, args.quick, args.seed)
    if args.command == "keygen":
        return _keygen(args.file, args.force)
    if args.command == "zenoh-users":
        return _zenoh_users(args.file, args.force)
    if args.command in ("goal", "land"):
        return _zenoh_command(args)
    if args.command == "echo":
        return _echo(args)
    if args.command == "replay":
        return _replay(args)
    if args.command == "plot":
        return _plot(args)
    try:
        config, config_dir = _load(getattr(args, "config", None) or getattr(args, "file", None))
    except ConfigError as exc:
        print(f"kinojgm-onboard: config error: {exc}", file=sys.stderr)
        return 2
    if args.command == "check-config":
        findings = preflight(config, config_dir)
        for f in findings:
            print(f"{args.file}: {f.key_path}: {'error' if f.fatal else 'warning'}: "
                  f"{f.message}", file=sys.stderr)
        if any(f.fatal for f in findings):
            return 2
        print(f"{args.file}: OK")
        return 0
    if args.command == "build-solver":
        return _build_solver(config, config_dir)
    _configure_logging(args.log_level.upper(), os.environ)
    faulthandler.enable()          # a crash in native code leaves every thread's traceback
    # the control thread should get the GIL back within a fraction of a tick, not after
    # Python's default 5 ms
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    if args.foxglove is not None:
        config = dataclasses.replace(config, recording=dataclasses.replace(
            config.recording, enabled=True, foxglove_port=args.foxglove))
    return asyncio.run(_run(config, config_dir, args.stats_json))


if __name__ == "__main__":
    sys.exit(main())
