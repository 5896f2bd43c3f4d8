"""Byte transports for the MAVLink link (asyncio): UDP datagrams or a serial byte stream.

A transport only moves bytes: it hands what it receives to ``on_bytes`` and sends what it
is given. ``on_bytes`` returns whether the bytes carried the flight controller's
(authenticated, where signing is on) messages. A ``udpin`` link pins the flight
controller's address, configured or the first one confirmed so, for the life of the
process: datagrams from any other address are counted and never read, so nothing can
redirect the setpoint stream. A serial link that reaches end of file (the device went
away) is closed and reopened with back-off. URLs, as in config ``link.url``:
- ``udpin:HOST:PORT``   listen there; send to the flight controller's address as seen;
- ``udpout:HOST:PORT``  send there from an ephemeral port; take replies;
- ``serial:/dev/ttyTHS0:921600``  a UART (raw mode, 8N1, no flow control).
"""

from __future__ import annotations

import asyncio
import os
import socket
import termios
import tty
from dataclasses import dataclass
from typing import Callable, Optional

MAX_WRITE_BACKLOG = 64 * 1024   # bytes kept for a slow UART before the oldest are dropped
RECONNECT_FIRST_S = 0.1         # a lost serial device is reopened after this, doubling
RECONNECT_MAX_S = 2.0


@dataclass(frozen=True)
class LinkUrl:
    kind: str                 # "udpin", "udpout" or "serial"
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0


def parse_url(url: str) -> LinkUrl:
    """Parse a link URL; raises ValueError naming what was expected."""
    scheme, sep, rest = url.partition(":")
    if not sep:
        raise ValueError(f"link url {url!r}: expected udpin:HOST:PORT, udpout:HOST:PORT or "
                         "serial:DEVICE:BAUD")
    head, sep, tail = rest.rpartition(":")
    if scheme in ("udpin", "udpout"):
        if not sep or not tail.isdigit() or not 0 <= int(tail) <= 65535:
            raise ValueError(f"link url {url!r}: expected {scheme}:HOST:PORT")
        return LinkUrl(scheme, host=head or "127.0.0.1", port=int(tail))
    if scheme == "serial":
        if not sep or not head or not tail.isdigit():
            raise ValueError(f"link url {url!r}: expected serial:DEVICE:BAUD")
        if not hasattr(termios, f"B{tail}"):
            raise ValueError(f"link url {url!r}: baud rate {tail} is not supported")
        return LinkUrl("serial", device=head, baud=int(tail))
    raise ValueError(f"link url {url!r}: unknown scheme {scheme!r} (udpin, udpout, serial)")


def parse_address(text: str) -> tuple[str, int]:
    """HOST:PORT (link.fc_address); raises ValueError naming what was expected."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) <= 65535:
        raise ValueError(f"address {text!r}: expected HOST:PORT")
    return host, int(port)


class _Udp(asyncio.DatagramProtocol):
    def __init__(self, on_bytes: Callable[[bytes], bool], remote, learn: bool) -> None:
        self.on_bytes, self.remote, self.learn = on_bytes, remote, learn
        self.transport: Optional[asyncio.DatagramTransport] = None
        self.foreign_datagrams = 0        # from an address other than the pinned one

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        if self.remote is not None and tuple(addr[:2]) != tuple(self.remote[:2]):
            self.foreign_datagrams += 1
            return
        if self.on_bytes(data) and self.learn and self.remote is None:
            self.remote = addr            # pinned: the first address the FC spoke from

    def error_received(self, exc) -> None:   # ICMP unreachable: the peer is not up yet
        pass


class UdpTransport:
    """MAVLink over UDP: one datagram carries whole frames."""

    is_stream = False

    def __init__(self, url: LinkUrl, fc_address: Optional[tuple[str, int]] = None) -> None:
        self.url = url
        self.fc_address = fc_address
        self._proto: Optional[_Udp] = None

    async def start(self, on_bytes: Callable[[bytes], bool]) -> None:
        loop = asyncio.get_running_loop()
        if self.url.kind == "udpin":
            pinned = None if self.fc_address is None else \
                (socket.gethostbyname(self.fc_address[0]), self.fc_address[1])
            _, self._proto = await loop.create_datagram_endpoint(
                lambda: _Udp(on_bytes, pinned, pinned is None),
                local_addr=(self.url.host, self.url.port))
        else:
            _, self._proto = await loop.create_datagram_endpoint(
                lambda: _Udp(on_bytes, (socket.gethostbyname(self.url.host), self.url.port),
                             False),
                local_addr=("0.0.0.0" if self.url.host != "127.0.0.1" else "127.0.0.1", 0))

    @property
    def local_address(self) -> tuple[str, int]:
        return self._proto.transport.get_extra_info("sockname")[:2]

    @property
    def remote(self) -> Optional[tuple[str, int]]:
        """Where setpoints go: the pinned flight controller (None: not heard yet)."""
        return None if self._proto is None else self._proto.remote

    @property
    def foreign_datagrams(self) -> int:
        return 0 if self._proto is None else self._proto.foreign_datagrams

    def send(self, data: bytes) -> None:
        if self._proto is not None and self._proto.transport is not None and \
                self._proto.remote is not None:
            self._proto.transport.sendto(data, self._proto.remote)

    def close(self) -> None:
        if self._proto is not None and self._proto.transport is not None:
            self._proto.transport.close()
        self._proto = None


class SerialTransport:
    """MAVLink over a UART (or a pseudo-terminal standing in for one): a byte stream."""

    is_stream = True

    foreign_datagrams = 0
    remote = None

    def __init__(self, url: LinkUrl) -> None:
        self.url = url
        self._fd: Optional[int] = None
        self._backlog = bytearray()
        self.dropped_bytes = 0
        self.reconnects = 0
        self._on_bytes: Optional[Callable[[bytes], bool]] = None
        self._reopen: Optional[asyncio.Task] = None
        self._closed = False

    async def start(self, on_bytes: Callable[[bytes], bool]) -> None:
        self._on_bytes = on_bytes
        self._open()

    def _open(self) -> None:
        on_bytes = self._on_bytes
        fd = os.open(self.url.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            tty.setraw(fd)
            attrs = termios.tcgetattr(fd)
            speed = getattr(termios, f"B{self.url.baud}")
            attrs[4] = attrs[5] = speed                       # ispeed, ospeed
            attrs[2] &= ~(termios.CRTSCTS | termios.PARENB | termios.CSTOPB)
            attrs[2] |= termios.CLOCAL | termios.CREAD
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except (termios.error, OSError):
            os.close(fd)
            raise
        self._fd = fd

        def readable() -> None:
            try:
                data = os.read(fd, 4096)
            except BlockingIOError:
                return
            except OSError:       # the other end went away (a pty's master closed)
                data = b""
            if data:
                on_bytes(data)
            else:                 # end of file: stop polling it (it stays readable)
                self._lost()

        asyncio.get_running_loop().add_reader(fd, readable)

    def _lost(self) -> None:
        """The device went away: close it and reopen with back-off (0.1 s doubling to
        2 s); meanwhile nothing is read and sends are dropped."""
        self._close_fd()
        if not self._closed and self._reopen is None:
            self._reopen = asyncio.get_running_loop().create_task(self._reopen_loop())

    async def _reopen_loop(self) -> None:
        delay = RECONNECT_FIRST_S
        try:
            while not self._closed:
                await asyncio.sleep(delay)
                try:
                    self._open()
                except (OSError, termios.error):
                    delay = min(2 * delay, RECONNECT_MAX_S)
                    continue
                self.reconnects += 1
                return
        finally:
            self._reopen = None

    def send(self, data: bytes) -> None:
        if self._fd is None:
            return
        self._backlog += data
        self._flush()

    def _flush(self) -> None:
        if self._fd is None:
            return
        loop = asyncio.get_running_loop()
        try:
            n = os.write(self._fd, self._backlog)
            del self._backlog[:n]
        except BlockingIOError:
            pass
        except OSError:
            self._backlog.clear()
        if len(self._backlog) > MAX_WRITE_BACKLOG:
            cut = len(self._backlog) - MAX_WRITE_BACKLOG
            self.dropped_bytes += cut
            del self._backlog[:cut]
        if self._backlog:
            loop.add_writer(self._fd, self._writable)
        else:
            loop.remove_writer(self._fd)

    def _writable(self) -> None:
        self._flush()

    @property
    def connected(self) -> bool:
        return self._fd is not None

    def _close_fd(self) -> None:
        if self._fd is not None:
            loop = asyncio.get_running_loop()
            loop.remove_reader(self._fd)
            loop.remove_writer(self._fd)
            os.close(self._fd)
            self._fd = None
            self._backlog.clear()

    def close(self) -> None:
        self._closed = True
        if self._reopen is not None:
            self._reopen.cancel()
        self._close_fd()


def open_transport(url: str, fc_address: Optional[str] = None) -> UdpTransport | SerialTransport:
    parsed = parse_url(url)
    if parsed.kind == "serial":
        return SerialTransport(parsed)
    pinned = parse_address(fc_address) if fc_address else None
    return UdpTransport(parsed, pinned if parsed.kind == "udpin" else None)
