"""Loop-back flight: the SITL as its own process, flown over MAVLink on 127.0.0.1.

Until the onboard service lands (issue 5) this flies the SITL alone: it starts
``python -m sitl`` in a random forest in wind, and a plain pymavlink client arms the
vehicle, takes off, hovers under the SITL's own position hold for --hover-s seconds and
lands. It prints a summary, writes a plot of the flight over the map and, with --json,
the figures.

    python sitl/run.py --obstacles 249 --wind 0,2,0 --plot out/flight.png
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # runnable as a plain script from a checkout
    sys.path.insert(0, str(ROOT))

from pymavlink import mavutil  # noqa: E402

from kinojgm_onboard.frames import ned_to_enu  # noqa: E402
from sitl.world import load_world  # noqa: E402


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Flight:
    """A pymavlink client on the SITL's onboard link, recording the position stream."""

    def __init__(self, port: int) -> None:
        self.mav = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                              source_component=190)
        self.track: list[tuple[float, np.ndarray]] = []  # (wall s, p ENU)
        self.texts: list[str] = []

    def pump(self, until: float, want: Optional[str] = None):
        """Read until the wall time `until`, or until a message of type `want` arrives."""
        while time.monotonic() < until:
            msg = self.mav.recv_match(blocking=True, timeout=0.05)
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "LOCAL_POSITION_NED":
                self.track.append((time.monotonic(), ned_to_enu([msg.x, msg.y, msg.z])))
            elif kind == "STATUSTEXT":
                self.texts.append(msg.text)
            if want is not None and kind == want:
                return msg
        return None

    def command(self, cmd: int, *params: float, timeout_s: float = 3.0) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.mav.command_long_send(1, 1, cmd, 0, *p)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            ack = self.pump(deadline, "COMMAND_ACK")
            if ack is not None and ack.command == cmd:
                return ack.result
        raise TimeoutError(f"no COMMAND_ACK for command {cmd}")

    def wait(self, predicate, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.pump(time.monotonic() + 0.1)
            if self.track and predicate(self.track[-1][1]):
                return True
        return False


def fly(args: argparse.Namespace) -> dict:
    port = _free_udp_port()
    workdir = Path(tempfile.mkdtemp(prefix="kinojgm-run-"))
    world_file = workdir / "world.npz"
    cmd = [sys.executable, "-m", "sitl", "--obstacles", str(args.obstacles), "--seed",
           str(args.seed), "--wind", args.wind, "--onboard", f"127.0.0.1:{port}", "--gcs", "",
           "--bind-onboard", "127.0.0.1:0", "--no-zenoh", "--save-world", str(world_file),
           "--log-level", "WARNING"]
    sitl = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    try:
        for line in sitl.stdout:
            if "ready" in line:
                break
        else:
            raise RuntimeError("the SITL exited before it was ready")
        flight = Flight(port)
        if flight.pump(time.monotonic() + 5.0, "HEARTBEAT") is None:
            raise RuntimeError("no heartbeat from the SITL")
        t0 = time.monotonic()
        results = {"arm": flight.command(400, 1.0),
                   "takeoff": flight.command(22, *[math.nan] * 6, math.nan)}
        reached = flight.wait(lambda p: p[2] > args.height - 0.15, 20.0)
        t_hover = time.monotonic()
        flight.pump(t_hover + args.hover_s)
        hover = np.array([p for t, p in flight.track if t >= t_hover])
        results["land"] = flight.command(21)
        landed = flight.wait(lambda p: p[2] < 0.05, 30.0)
        flight.pump(time.monotonic() + 1.0)
        t = np.array([t for t, _ in flight.track]) - t0
        track = np.array([p for _, p in flight.track])
    finally:
        sitl.terminate()
        try:
            sitl.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            sitl.kill()
    start = track[0] if len(track) else np.zeros(3)
    drift = np.linalg.norm(hover[:, :2] - hover[0, :2], axis=1) if len(hover) else np.array([0])
    world = load_world(world_file)
    clearance = float(world.signed_distance(track).min()) - 0.2 if len(world.boxes) else math.inf
    summary = {
        "mode": "sitl-only hover (the onboard service is not wired in yet)",
        "success": bool(reached and landed and all(r == 0 for r in results.values())),
        "commands": results, "takeoff_reached": bool(reached), "landed": bool(landed),
        "flight_time_s": float(t[-1]) if len(t) else 0.0,
        "hover_height_error_max_m": float(np.max(np.abs(hover[:, 2] - args.height)))
        if len(hover) else math.nan,
        "hover_drift_max_m": float(drift.max()),
        "min_clearance_m": clearance,
        "statustext": flight.texts,
        "obstacles": args.obstacles, "wind_mps2": args.wind, "seed": args.seed,
    }
    if args.plot:
        _plot(args.plot, world, t, track, start, summary)
    return summary


def _plot(path: str, world, t: np.ndarray, track: np.ndarray, start: np.ndarray,
          summary: dict) -> None:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib.patches import Rectangle
    except ImportError:
        print("(matplotlib is not installed: pip install '.[plot]' for the plot)")
        return
    fig, (ax_map, ax_z) = plt.subplots(1, 2, figsize=(12, 5), gridspec_kw={"width_ratios": [1, 1.3]})
    for b in world.boxes:
        ax_map.add_patch(Rectangle((b[0], b[1]), b[3] - b[0], b[4] - b[1], color="0.6"))
    ax_map.plot(track[:, 0], track[:, 1], "b-", lw=1.5, label="flown")
    ax_map.plot(*start[:2], "go", label="start")
    lo, hi = world.origin_m, world.origin_m + world.size_m
    ax_map.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), aspect="equal", xlabel="x east [m]",
               ylabel="y north [m]", title=f"{len(world.boxes)} pillars, wind {summary['wind_mps2']}")
    ax_map.legend(loc="upper right")
    ax_z.plot(t, track[:, 2], label="z up [m]")
    ax_z.plot(t, track[:, 0] - start[0], label="x - x0 [m]")
    ax_z.plot(t, track[:, 1] - start[1], label="y - y0 [m]")
    ax_z.set(xlabel="time [s]", ylabel="m", title="take-off, hover, land")
    ax_z.grid(True)
    ax_z.legend()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="sitl/run.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--obstacles", type=int, default=249)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--wind", default="0,2,0", help="nominal disturbance X,Y,Z m/s^2, ENU")
    p.add_argument("--hover-s", type=float, default=8.0)
    p.add_argument("--height", type=float, default=2.5, help="the SITL's takeoff height")
    p.add_argument("--plot", default="out/flight.png")
    p.add_argument("--json")
    args = p.parse_args(argv)
    summary = fly(args)
    for key in ("mode", "success", "flight_time_s", "hover_height_error_max_m",
                "hover_drift_max_m", "min_clearance_m"):
        value = summary[key]
        print(f"{key:>26}: {value:.3f}" if isinstance(value, float) else f"{key:>26}: {value}")
    if args.plot:
        print(f"{'plot':>26}: {args.plot}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(summary, indent=2) + "\n")
    return 0 if summary["success"] else 1


if __name__ == "__main__":
    sys.exit(main())
