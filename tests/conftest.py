"""Shared test helpers: loopback ports, bounded asyncio runs, the compiled MPC cache."""

from __future__ import annotations

import asyncio
import concurrent.futures
import os
import socket
from pathlib import Path
from typing import Awaitable, TypeVar

import pytest

from kinojgm_onboard.config import MPCSettings, VehicleParams
from kinojgm_onboard.compiled import ENV_CACHE_DIR, SolverCache
from kinojgm_onboard.control.gp import GPResidual
from kinojgm_onboard.control.mpc import GPMPC

T = TypeVar("T")


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run(coro: Awaitable[T], timeout_s: float = 60.0) -> T:
    """Run a coroutine to completion on a fresh event loop, bounded by timeout_s."""
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


@pytest.fixture
def udp_port() -> int:
    return free_udp_port()


ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session", autouse=True)
def compiled_solvers():
    """The MPC libraries the services under test use (GP-MPC with the shipped GP, and the
    NMPC, default settings), compiled once into a cache shared by the whole session and
    its subprocesses, so no service compiles in the background while a test flies."""
    os.environ.setdefault(ENV_CACHE_DIR, str(ROOT / ".pytest_cache" / "kinojgm-solver"))
    vehicle = VehicleParams()
    gp = GPResidual.load(ROOT / "config" / "gp_sitl.npz")
    mpcs = [GPMPC(vehicle, MPCSettings(model="gp_mpc"), gp),
            GPMPC(vehicle, MPCSettings(model="nmpc"))]
    cache = SolverCache()
    with concurrent.futures.ThreadPoolExecutor(len(mpcs)) as pool:   # one compiler per core
        built = list(pool.map(lambda m: m.use_compiled(cache, build=True), mpcs))
    assert all(built)
    return cache


@pytest.fixture
def sitl_config(tmp_path) -> Path:
    """config/sitl.yaml as a user sets it up: beside it the GP file, and in local/ the
    signing key and zenoh users made by the CLI (git-ignored in the checkout)."""
    from kinojgm_onboard import cli
    root = Path(__file__).resolve().parents[1] / "config"
    (tmp_path / "sitl.yaml").write_text((root / "sitl.yaml").read_text())
    (tmp_path / "gp_sitl.npz").symlink_to(root / "gp_sitl.npz")
    assert cli.main(["keygen", str(tmp_path / "local" / "signing.key")]) == 0
    assert cli.main(["zenoh-users", str(tmp_path / "local" / "zenoh_users")]) == 0
    return tmp_path / "sitl.yaml"
