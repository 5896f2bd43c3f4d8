"""A bare pymavlink client over asyncio UDP, for tests that need to send exact bytes."""

from __future__ import annotations

import asyncio
from typing import Callable, Optional

from pymavlink.dialects.v20 import common as mavlink


class RawClient(asyncio.DatagramProtocol):
    """Listens where the SITL sends; sends to the SITL's bound address."""

    def __init__(self, sysid: int = 255, compid: int = 190) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.queue: asyncio.Queue = asyncio.Queue()
        self.transport = None
        self.remote: Optional[tuple[str, int]] = None

    @classmethod
    async def listen(cls, port: int, **kw) -> "RawClient":
        loop = asyncio.get_running_loop()
        _, proto = await loop.create_datagram_endpoint(lambda: cls(**kw),
                                                       local_addr=("127.0.0.1", port))
        return proto

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data, addr) -> None:
        self.remote = self.remote or addr
        for msg in self.parser.parse_buffer(data) or []:
            self.queue.put_nowait(msg)

    def send(self, msg) -> None:
        self.send_bytes(msg.pack(self.mav))

    def send_bytes(self, data: bytes) -> None:
        assert self.remote is not None, "nothing heard from the SITL yet"
        self.transport.sendto(data, self.remote)

    async def wait_for(self, kind: str, timeout_s: float = 5.0,
                       where: Callable = lambda m: True):
        async def loop():
            while True:
                msg = await self.queue.get()
                if msg.get_type() == kind and where(msg):
                    return msg
        return await asyncio.wait_for(loop(), timeout_s)

    async def command(self, command: int, *params: float, timeout_s: float = 3.0,
                      target=(1, 1)):
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.mav.command_long_encode(target[0], target[1], command, 0, *p))
        return await self.wait_for("COMMAND_ACK", timeout_s, lambda m: m.command == command)

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
