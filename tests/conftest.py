"""Shared test helpers: loopback ports and bounded asyncio runs."""

from __future__ import annotations

import asyncio
import socket
from typing import Awaitable, TypeVar

import pytest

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
