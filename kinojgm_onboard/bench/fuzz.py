"""Fuzz the parsers of outside input: `python -m kinojgm_onboard.bench fuzz --examples N`.

Each case feeds one input to a parser and checks its contract: it raises nothing but its
documented error, and what it accepts is well-formed (finite, in its frame, signed where
signing is on). tests/test_fuzz.py drives the same cases from hypothesis in CI; this
benchmark runs them for long (random and mutated-valid inputs), with a progress bar, and
writes the counts as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Callable, Optional, Sequence

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from kinojgm_onboard.link.codec import GcsCommandEvent, GoalEvent, MavlinkCodec, OdometryEvent
from kinojgm_onboard.settings import ConfigError, from_mapping
from kinojgm_onboard.telemetry.payloads import (PayloadError, PointCloud, decode_force,
                                                decode_goal, decode_points, encode_points)

KEY = bytes(range(1, 33))


def _codecs() -> tuple[MavlinkCodec, MavlinkCodec]:
    return (MavlinkCodec(), MavlinkCodec(signing_key=KEY, signing_time_s=1.7e9))


def codec_case(data: bytes, seed: int) -> int:
    """Bytes into the default and the keyed codec, as datagrams and as a stream: no raise;
    the default codec takes no goal or command; the keyed one takes nothing at all (these
    bytes carry no valid signature); every odometry accepted is finite and unit. Returns
    how many odometry events were accepted (the fuzz reaches the decoding, not only the
    framing)."""
    accepted = 0
    for codec in _codecs():
        for events in (codec.decode(data), codec.feed(data)):
            assert codec.signing_key is None or not events, events
            for ev in events:
                assert not isinstance(ev, (GoalEvent, GcsCommandEvent)), ev
                if isinstance(ev, OdometryEvent):
                    assert np.all(np.isfinite(ev.x))
                    assert abs(np.linalg.norm(ev.x[6:10]) - 1.0) < 1e-6
                    accepted += 1
    return accepted


def _decoded(decode: Callable, data: bytes):
    """What decode makes of data; None when it refuses it with PayloadError, its documented
    error; any other exception is a bug (AssertionError)."""
    try:
        return decode(data)
    except PayloadError:
        return None
    except Exception as exc:
        raise AssertionError(f"{type(exc).__name__} escaped the decoder") from exc


def check_points(decode: Callable, data: bytes) -> None:
    cloud = _decoded(decode, data)
    if cloud is not None:
        assert np.all(np.isfinite(cloud.points_W_m)) and np.all(np.isfinite(cloud.p_W_m))
        assert abs(np.linalg.norm(cloud.q_WB) - 1.0) < 1e-6


def check_goal(decode: Callable, data: bytes) -> None:
    p = _decoded(decode, data)
    if p is not None:
        assert p.shape == (3,) and np.all(np.isfinite(p))


def check_force(decode: Callable, data: bytes) -> None:
    est = _decoded(decode, data)
    if est is not None:
        assert est.e_f_W_mps2.shape == (3,) and np.all(np.isfinite(est.e_f_W_mps2))


def _json_bytes(value) -> bytes:
    if isinstance(value, bytes):
        return value
    try:
        return json.dumps(value).encode()
    except (ValueError, OverflowError, RecursionError):
        return repr(value).encode()


def points_case(data: bytes) -> None:
    check_points(decode_points, data)


def force_case(value) -> None:
    check_force(decode_force, _json_bytes(value))


def goal_case(value) -> None:
    check_goal(decode_goal, _json_bytes(value))


def config_case(value) -> None:
    """Any YAML-able value as the service's config: a ConfigError or a config."""
    from kinojgm_onboard.config import ServiceConfig
    try:
        from_mapping(ServiceConfig, value if isinstance(value, dict) else {"link": value})
    except ConfigError:
        return
    except Exception as exc:
        raise AssertionError(f"{type(exc).__name__} escaped the config loader: {exc}") from exc


# ------------------------------------------------------------- the long-run benchmark
def _valid_frames(rng: np.random.Generator) -> list[bytes]:
    """Well-formed frames to mutate: odometry, goals, commands, heartbeats."""
    fc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return [fc.odometry_encode(1, 1, 12, *rng.normal(size=3), list(q), *rng.normal(size=6),
                               [0.0] * 21, [0.0] * 21, 0, 0, 100).pack(fc),
            fc.heartbeat_encode(2, 12, 128, 6 << 16, 4).pack(fc),
            gcs.set_position_target_local_ned_encode(0, 1, 191, 1, 0b1111_1111_1000,
                                                     *rng.normal(size=3), 0, 0, 0, 0, 0, 0,
                                                     0, 0).pack(gcs),
            gcs.command_long_encode(1, 191, 21, 0, 0, 0, 0, 0, 0, 0, 0).pack(gcs)]


def _mutate(data: bytes, rng: np.random.Generator) -> bytes:
    buf = bytearray(data)
    for _ in range(int(rng.integers(1, 4))):
        op = rng.integers(3)
        if op == 0 and buf:
            buf[int(rng.integers(len(buf)))] = int(rng.integers(256))
        elif op == 1:
            buf[int(rng.integers(len(buf) + 1)):int(rng.integers(len(buf) + 1))] = b""
        else:
            at = int(rng.integers(len(buf) + 1))
            buf[at:at] = rng.bytes(int(rng.integers(1, 16)))
    return bytes(buf)


def run(examples: int, seed: int, progress: bool = True) -> dict:
    rng = np.random.default_rng(seed)
    cloud = encode_points(PointCloud(0.0, np.zeros(3), np.array([1.0, 0, 0, 0]),
                                     rng.normal(size=(20, 3)).astype(np.float32)))
    goal, force = b'{"p_W_m": [1.0, 2.0, 1.0]}', b'{"t_s": 1, "e_f_W_mps2": [0, 1, 0]}'
    counts = {"codec": 0, "points": 0, "goal": 0, "force": 0, "config": 0}
    odometry_accepted = 0
    failures: list[str] = []
    t0 = time.perf_counter()
    step = max(examples // 50, 1)
    for i in range(examples):
        which = i % 5
        try:
            if which == 0:
                frames = _valid_frames(rng)
                data = _mutate(frames[int(rng.integers(len(frames)))], rng) \
                    if rng.random() < 0.8 else rng.bytes(int(rng.integers(0, 300)))
                odometry_accepted += codec_case(data, int(rng.integers(2 ** 31)))
                counts["codec"] += 1
            elif which == 1:
                points_case(_mutate(cloud, rng))
                counts["points"] += 1
            elif which == 2:
                goal_case(_mutate(goal, rng))
                counts["goal"] += 1
            elif which == 3:
                force_case(_mutate(force, rng))
                counts["force"] += 1
            else:
                key = ["link", "mpc", "failsafe", "zenoh", "mapping"][int(rng.integers(5))]
                junk = [None, True, -1, 10 ** 400, 1e308, float("nan"), "1e3", "x", [1, 2],
                        {"url": 3}, {"horizon": 2.5}, {"hover_s": "2"}, {"listen": [1]}]
                config_case({key: junk[int(rng.integers(len(junk)))]})
                counts["config"] += 1
        except AssertionError as exc:
            failures.append(f"example {i}: {exc}")
        if progress and (i + 1) % step == 0:
            done = (i + 1) / examples
            sys.stderr.write(f"\rfuzz [{'#' * int(40 * done):<40}] {i + 1}/{examples}")
            sys.stderr.flush()
    if progress:
        sys.stderr.write("\n")
    return {"examples": examples, "seed": seed, "by_parser": counts,
            "odometry_accepted": odometry_accepted,
            "failures": len(failures), "first_failures": failures[:10],
            "seconds": time.perf_counter() - t0}


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m kinojgm_onboard.bench fuzz",
                                description=__doc__)
    p.add_argument("--examples", type=int, default=100_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", help="write the counts here")
    args = p.parse_args(argv)
    out = run(args.examples, args.seed)
    print(f"{'parser':<8} {'examples':>9}")
    for name, n in out["by_parser"].items():
        print(f"{name:<8} {n:>9}")
    print(f"odometry events accepted (mutations that still parse): {out['odometry_accepted']}")
    print(f"failures: {out['failures']} in {out['examples']} examples")
    for f in out["first_failures"]:
        print("  " + f)
    if args.json:
        from kinojgm_onboard.bench.report import write_json
        write_json(args.json, out)
    return 1 if out["failures"] else 0
