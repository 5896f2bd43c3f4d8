"""The SITL on the wall clock: UDP MAVLink links and zenoh around a SimVehicle.

The simulated clock follows time.monotonic(); every few milliseconds the loop advances
the vehicle to now, hands received datagrams to the sans-IO MavlinkAutopilot, sends what
it returns, and publishes depth frames and force estimates on zenoh.
"""

from __future__ import annotations

import asyncio
import logging
import os
import time
import tty
from typing import Optional

from kinojgm_onboard.telemetry.payloads import (ForceEstimate, PointCloud, encode_force,
                                                encode_points)
from sitl.config import SimConfig
from sitl.mavlink_endpoint import MavlinkAutopilot
from sitl.vehicle import SimVehicle
from sitl.world import World

log = logging.getLogger("sitl")

LOOP_PERIOD_S = 0.0025
FORCE_RATE_HZ = 50.0
MAX_PEERS = 4


def parse_hostport(text: str, what: str) -> tuple[str, int]:
    """'udp://host:port', 'udpout://host:port' or 'host:port' -> (host, port)."""
    rest = text.split("://", 1)[1] if "://" in text else text
    host, sep, port = rest.rpartition(":")
    if not sep or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"{what}: expected host:port, got {text!r}")
    return host or "127.0.0.1", int(port)


class _UdpLink(asyncio.DatagramProtocol):
    """One UDP link: sends to its remote (and to whoever else talks to it)."""

    def __init__(self, sitl: "RealtimeSitl", name: str, remote: tuple[str, int]) -> None:
        self.sitl, self.name = sitl, name
        self.peers: list[tuple[str, int]] = [remote]
        self.transport: Optional[asyncio.DatagramTransport] = None

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        stats = self.sitl.endpoint.links[self.name].stats
        before = stats.rx_messages
        self.sitl.endpoint.receive(self.name, data, self.sitl.now_s())
        if stats.rx_messages > before and addr not in self.peers:
            self.peers = (self.peers + [addr])[-MAX_PEERS:]
        self.sitl.flush()

    def error_received(self, exc) -> None:  # ICMP port unreachable: nobody listens yet
        log.debug("link %s: %s", self.name, exc)

    def send(self, datagrams: list[bytes]) -> None:
        if self.transport is None:
            return
        for data in datagrams:
            for peer in self.peers:
                self.transport.sendto(data, peer)


class _PtyLink:
    """The onboard link as a pseudo-terminal: the SITL holds the master end; the service
    opens ``device`` (the slave) as its UART."""

    def __init__(self, sitl: "RealtimeSitl", name: str) -> None:
        self.sitl, self.name = sitl, name
        self.master, slave = os.openpty()
        tty.setraw(slave)
        self.device = os.ttyname(slave)
        os.close(slave)                 # the service opens it by name
        os.set_blocking(self.master, False)
        self.dropped_bytes = 0
        asyncio.get_running_loop().add_reader(self.master, self._readable)

    def _readable(self) -> None:
        try:
            data = os.read(self.master, 4096)
        except (BlockingIOError, OSError):   # EIO: no process has the slave open
            return
        self.sitl.endpoint.receive_stream(self.name, data, self.sitl.now_s())
        self.sitl.flush()

    def send(self, datagrams: list[bytes]) -> None:
        for data in datagrams:
            try:
                n = os.write(self.master, data)
            except (BlockingIOError, OSError):
                n = 0
            self.dropped_bytes += len(data) - n

    def close(self) -> None:
        asyncio.get_running_loop().remove_reader(self.master)
        os.close(self.master)


class RealtimeSitl:
    """The SITL process's body: start(), run until stopped, stop()."""

    def __init__(self, config: SimConfig, world: Optional[World] = None) -> None:
        self.config = config
        self.vehicle = SimVehicle(config, world)
        links = {"onboard": "onboard"}
        if config.link.gcs:
            links["gcs"] = "gcs"
        key = None
        if config.link.signing_key_file:
            from kinojgm_onboard.link.codec import load_signing_key
            key = load_signing_key(config.link.signing_key_file)
        self.endpoint = MavlinkAutopilot(self.vehicle, links, signing_key=key,
                                         signing_time_s=time.time())
        self._udp: dict[str, _UdpLink] = {}
        self._zenoh = None
        self._pub_points = self._pub_force = None
        self._t0 = 0.0
        self._task: Optional[asyncio.Task] = None
        self.local_addresses: dict[str, tuple[str, int]] = {}
        self.pty_device: Optional[str] = None

    def now_s(self) -> float:
        return time.monotonic() - self._t0

    async def start(self, bind: Optional[dict[str, tuple[str, int]]] = None,
                    onboard_pty: bool = False) -> None:
        """Bind the links (default: ephemeral local ports) and start the loop; with
        ``onboard_pty`` the onboard link is a pseudo-terminal (``self.pty_device``)."""
        loop = asyncio.get_running_loop()
        remotes = {} if onboard_pty else {
            "onboard": parse_hostport(self.config.link.onboard, "link.onboard")}
        if onboard_pty:
            self._udp["onboard"] = _PtyLink(self, "onboard")
            self.pty_device = self._udp["onboard"].device
        if "gcs" in self.endpoint.links:
            remotes["gcs"] = parse_hostport(self.config.link.gcs, "link.gcs")
        for name, remote in remotes.items():
            local = (bind or {}).get(name, ("127.0.0.1", 0))
            transport, proto = await loop.create_datagram_endpoint(
                lambda n=name, r=remote: _UdpLink(self, n, r), local_addr=local)
            self._udp[name] = proto
            self.local_addresses[name] = transport.get_extra_info("sockname")[:2]
        if self.config.link.zenoh:
            from kinojgm_onboard.telemetry.payloads import JSON_ENCODING, POINTS_ENCODING
            from kinojgm_onboard.telemetry.zenoh_session import (encoding, key, open_session,
                                                                 read_credentials)
            link = self.config.link
            creds = read_credentials(link.zenoh_auth_file) if link.zenoh_auth_file else None
            self._zenoh = open_session(link.zenoh_listen, link.zenoh_connect,
                                       link.zenoh_multicast, credentials=creds)
            name = self.config.vehicle_name
            self._pub_points = self._zenoh.declare_publisher(
                key(name, "sensing", "points"), encoding=encoding(POINTS_ENCODING))
            self._pub_force = self._zenoh.declare_publisher(
                key(name, "estimation", "force"), encoding=encoding(JSON_ENCODING))
        self._t0 = time.monotonic()
        self._task = asyncio.create_task(self._run(), name="sitl-loop")

    def flush(self) -> None:
        """Send everything the endpoint has due now."""
        for name, datagrams in self.endpoint.poll(self.vehicle.t_s).items():
            self._udp[name].send(datagrams)

    async def _run(self) -> None:
        next_force = 0.0
        while True:
            self.vehicle.advance(self.now_s())
            self.flush()
            if self._zenoh is not None:
                while self.vehicle.frames:
                    f = self.vehicle.frames.popleft()
                    self._pub_points.put(encode_points(PointCloud(f.t_s, f.p_W_m, f.q_WB,
                                                                  f.points_W_m)))
                if self.vehicle.t_s >= next_force:
                    next_force = self.vehicle.t_s + 1.0 / FORCE_RATE_HZ
                    self._pub_force.put(encode_force(ForceEstimate(
                        self.vehicle.t_s, self.vehicle.force_estimate_W(), "sitl")))
            else:
                self.vehicle.frames.clear()
            await asyncio.sleep(LOOP_PERIOD_S)

    async def stop(self) -> None:
        """Stop the loop, close the sockets and zenoh (bounded)."""
        if self._task is not None:
            self._task.cancel()
            try:
                await asyncio.wait_for(self._task, 2.0)
            except (asyncio.CancelledError, asyncio.TimeoutError):
                pass
            self._task = None
        for proto in self._udp.values():
            if isinstance(proto, _PtyLink):
                proto.close()
            elif proto.transport is not None:
                proto.transport.close()
        self._udp.clear()
        if self._zenoh is not None:
            self._zenoh.close()
            self._zenoh = None

    async def __aenter__(self) -> "RealtimeSitl":
        await self.start()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.stop()
