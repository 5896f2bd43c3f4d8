"""systemd's notify protocol (sd_notify(3)): READY=1, WATCHDOG=1, STATUS=..., STOPPING=1.

A datagram to the AF_UNIX socket named by $NOTIFY_SOCKET ('@' starts an abstract name).
Without the variable (not under systemd) every call is a no-op.
"""

from __future__ import annotations

import os
import socket
from typing import Mapping, Optional


class Notifier:
    def __init__(self, environ: Mapping[str, str] = os.environ) -> None:
        path = environ.get("NOTIFY_SOCKET", "")
        self._address: Optional[str] = ("\0" + path[1:]) if path.startswith("@") else \
            (path or None)
        usec = environ.get("WATCHDOG_USEC", "")
        self.watchdog_s: Optional[float] = int(usec) * 1e-6 if usec.isdigit() else None
        self._sock: Optional[socket.socket] = None
        if self._address is not None:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            self._sock.setblocking(False)
        self.sent = 0

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, *fields: str) -> bool:
        """Send 'KEY=value' fields in one message; False when it could not be sent."""
        if self._sock is None:
            return False
        try:
            self._sock.sendto("\n".join(fields).encode(), self._address)
        except OSError:
            return False
        self.sent += 1
        return True

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
