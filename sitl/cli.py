"""`python -m sitl`: the real-time simulated vehicle (PX4-like MAVLink over UDP, zenoh)."""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import logging
import signal
import sys
from typing import Optional, Sequence

from kinojgm_onboard.service.realtime import make_realtime
from kinojgm_onboard.settings import ConfigError, load_yaml, render_yaml
from sitl.config import SimConfig
from sitl.realtime import RealtimeSitl, parse_hostport
from sitl.vehicle import make_world
from sitl.world import WorldError

log = logging.getLogger("sitl")

SIM_HEADER = """SITL settings: python -m sitl --config FILE. Every key, with its default;
command-line flags override them. Regenerate with: python -m sitl --print-config
"""


def _vector3(text: str) -> tuple[float, float, float]:
    try:
        parts = tuple(float(p) for p in text.split(","))
    except ValueError:
        parts = ()
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z (three numbers), got {text!r}")
    return parts  # type: ignore[return-value]


def _nonneg(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = -1.0
    if not v >= 0.0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return v


def _fifo_priority(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = -1
    if not 0 <= v <= 98:
        raise argparse.ArgumentTypeError(f"expected 0-98, got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sitl", description=__doc__)
    p.add_argument("--config", help="YAML with SITL settings (see config/sim.yaml)")
    p.add_argument("--obstacles", type=int, help="pillars in a random forest (paper: 499/249/149)")
    p.add_argument("--seed", type=int, help="seed of the forest, wind noise and sensor")
    p.add_argument("--wind", type=_vector3, help="nominal disturbance n_f X,Y,Z in m/s^2, ENU")
    p.add_argument("--physics", choices=["native", "rotorpy"],
                   help="the physics backend (default native; rotorpy needs "
                        "pip install '.[rotorpy]')")
    p.add_argument("--airframe", help="with --physics rotorpy: rotorpy.vehicles airframe "
                                      "(px4_sihsim_quadx, hummingbird, crazyflie)")
    p.add_argument("--noise", type=_nonneg, help="std of the disturbance noise w_k (m/s^2)")
    p.add_argument("--world", help="load the world from this .npz")
    p.add_argument("--save-world", help="write the world to this .npz and go on")
    p.add_argument("--onboard", help="address to send the onboard link to (default "
                                     "127.0.0.1:14540)")
    p.add_argument("--gcs", help="address to send the GCS link to (default 127.0.0.1:14550); "
                                 "'' turns it off")
    p.add_argument("--bind-onboard", default="127.0.0.1:14580",
                   help="local address of the onboard link (PX4 SITL: 14580)")
    p.add_argument("--bind-gcs", default="127.0.0.1:18570",
                   help="local address of the GCS link (PX4 SITL: 18570)")
    p.add_argument("--onboard-pty", action="store_true",
                   help="make the onboard link a pseudo-terminal (a UART stand-in) and print "
                        "its device instead of using UDP")
    p.add_argument("--vehicle", help="vehicle name in zenoh keys (default uav1)")
    p.add_argument("--no-zenoh", action="store_true", help="do not publish on zenoh")
    p.add_argument("--zenoh-listen", action="append", default=None, help="zenoh listen endpoint")
    p.add_argument("--zenoh-connect", action="append", default=None,
                   help="zenoh connect endpoint")
    p.add_argument("--no-multicast", action="store_true", help="no zenoh multicast scouting")
    p.add_argument("--battery", type=float, nargs=2, metavar=("PCT", "MAH"),
                   help="start charge %% and capacity (mAh) of the simulated battery")
    p.add_argument("--refuse-mode", action="append", default=None, metavar="MODE",
                   help="a mode the simulated FC refuses (fault injection), e.g. offboard")
    p.add_argument("--zenoh-auth", help="file with the SITL's zenoh user:password")
    p.add_argument("--signing-key", help="MAVLink 2 signing key file: sign all, take signed only")
    p.add_argument("--fifo-priority", type=_fifo_priority, default=0, metavar="N",
                   help="run the SITL at SCHED_FIFO N (1-98): the vehicle keeps its time and "
                        "its streams as a flight controller on its own computer does, whatever "
                        "else this computer runs (needs root or RLIMIT_RTPRIO; refused, the SITL "
                        "runs as a normal process and says so)")
    p.add_argument("--log-level", default="INFO")
    p.add_argument("--print-config", action="store_true",
                   help="print every SITL setting with its doc (config/sim.yaml) and exit")
    return p


def config_from_args(args: argparse.Namespace) -> SimConfig:
    """The SimConfig from --config (or the defaults) with the flags applied."""
    cfg = load_yaml(SimConfig, args.config) if args.config else SimConfig()
    world, dist, link = cfg.world, cfg.disturbance, cfg.link
    if args.obstacles is not None:
        if args.obstacles < 0:
            raise ConfigError("--obstacles", "", "expected a whole number >= 0")
        world = dataclasses.replace(world, obstacles=args.obstacles)
    if args.seed is not None:
        world = dataclasses.replace(world, seed=args.seed)
    if args.world is not None:
        world = dataclasses.replace(world, file=args.world)
    if args.wind is not None:
        dist = dataclasses.replace(dist, nominal_W_mps2=args.wind)
    if args.noise is not None:
        dist = dataclasses.replace(dist, noise_sigma_mps2=args.noise)
    if args.onboard is not None:
        link = dataclasses.replace(link, onboard=args.onboard)
    if args.gcs is not None:
        link = dataclasses.replace(link, gcs=args.gcs)
    if args.no_zenoh:
        link = dataclasses.replace(link, zenoh=False)
    if args.zenoh_listen:
        link = dataclasses.replace(link, zenoh_listen=tuple(args.zenoh_listen))
    if args.zenoh_connect:
        link = dataclasses.replace(link, zenoh_connect=tuple(args.zenoh_connect))
    if args.no_multicast:
        link = dataclasses.replace(link, zenoh_multicast=False)
    if args.zenoh_auth:
        link = dataclasses.replace(link, zenoh_auth_file=args.zenoh_auth)
    if args.signing_key:
        link = dataclasses.replace(link, signing_key_file=args.signing_key)
    physics = cfg.physics
    if args.physics is not None:
        physics = dataclasses.replace(physics, backend=args.physics)
    if args.airframe is not None:
        physics = dataclasses.replace(physics, rotorpy_airframe=args.airframe)
    cfg = dataclasses.replace(cfg, world=world, disturbance=dist, link=link, physics=physics)
    if args.refuse_mode:
        cfg = dataclasses.replace(cfg, autopilot=dataclasses.replace(
            cfg.autopilot, refuse_modes=tuple(m.lower() for m in args.refuse_mode)))
    if args.battery is not None:
        cfg = dataclasses.replace(cfg, battery=dataclasses.replace(
            cfg.battery, start_pct=args.battery[0], capacity_mAh=args.battery[1]))
    if args.vehicle:
        cfg = dataclasses.replace(cfg, vehicle_name=args.vehicle)
    return cfg


async def serve(cfg: SimConfig, bind: dict[str, tuple[str, int]], save_world: Optional[str],
                onboard_pty: bool = False) -> int:
    world = make_world(cfg)
    if save_world:
        world.save(save_world)
        print(f"sitl: world written to {save_world}", flush=True)
    sitl = RealtimeSitl(cfg, world)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    await sitl.start(bind, onboard_pty)
    if sitl.pty_device:
        print(f"sitl: MAVLink onboard link on serial {sitl.pty_device}", flush=True)
    for name, local in sitl.local_addresses.items():
        remote = cfg.link.onboard if name == "onboard" else cfg.link.gcs
        print(f"sitl: MAVLink {name} link listening on udp {local[0]}:{local[1]}, "
              f"sending to {remote}", flush=True)
    if cfg.link.zenoh:
        print(f"sitl: zenoh kinojgm/{cfg.vehicle_name}/sensing/points and "
              f"kinojgm/{cfg.vehicle_name}/estimation/force", flush=True)
    print(f"sitl: {len(world.boxes)} obstacles, start {world.start_W_m.round(2).tolist()}, wind "
          f"{cfg.disturbance.nominal_W_mps2} m/s^2, ready", flush=True)
    stopper = asyncio.create_task(stop.wait())
    done, _ = await asyncio.wait({stopper, sitl._task}, return_when=asyncio.FIRST_COMPLETED)
    crashed = sitl._task in done and not sitl._task.cancelled() and sitl._task.exception()
    stopper.cancel()
    await sitl.stop()
    stats = {name: vars(s) for name, s in sitl.endpoint.stats().items()}
    v = sitl.vehicle
    print(f"sitl: stopped; collisions {v.collisions}; ground contacts in flight "
          f"{v.ground_contacts}; max tilt in flight {v.max_tilt_deg:.1f} deg; link stats "
          f"{ {n: {k: v for k, v in s.items() if k != 'by_type'} for n, s in stats.items()} }",
          flush=True)
    if crashed:
        log.error("simulation loop failed: %r", crashed)
        return 1
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    if args.print_config:
        print(render_yaml(SimConfig(), SIM_HEADER), end="")
        return 0
    logging.basicConfig(level=args.log_level.upper(), format="%(levelname)s %(name)s: %(message)s")
    try:
        cfg = config_from_args(args)
        bind = {"onboard": parse_hostport(args.bind_onboard, "--bind-onboard")}
        if cfg.link.gcs:
            bind["gcs"] = parse_hostport(args.bind_gcs, "--bind-gcs")
        parse_hostport(cfg.link.onboard, "--onboard")
        if cfg.link.gcs:
            parse_hostport(cfg.link.gcs, "--gcs")
        make_world(cfg)  # fail early on a bad world file
    except (ConfigError, WorldError, ValueError) as exc:
        print(f"sitl: error: {exc}", file=sys.stderr)
        return 2
    # the physics and the streams run on this thread (what it starts, zenoh, stays normal)
    make_realtime(args.fifo_priority, "the SITL",
                  "a busy core may make the vehicle's clock and streams late. Run the SITL as "
                  "root or with RLIMIT_RTPRIO {priority}, or --fifo-priority 0 to silence this")
    try:
        return asyncio.run(serve(cfg, bind, args.save_world, args.onboard_pty))
    except OSError as exc:
        print(f"sitl: error: {exc}", file=sys.stderr)
        return 2
