"""Commands to the flight controller with acknowledgements and retries, sans-IO.

MAVLink commands are idempotent per id, so one is pending per command id: a new request
replaces the old one. ``submit`` returns the bytes to send now; ``due(t_s)`` the resends
whose ack is late; ``on_ack`` closes a pending command. A command whose retries run out
is reported as failed.
"""

from __future__ import annotations

from dataclasses import dataclass

MAV_RESULT_ACCEPTED = 0
MAV_RESULT_IN_PROGRESS = 5


@dataclass
class PendingCommand:
    label: str            # what the caller asked for, e.g. "mode:offboard"
    data: bytes
    sent_s: float
    tries: int


@dataclass(frozen=True)
class CommandResult:
    label: str
    command: int
    accepted: bool
    result: int           # MAV_RESULT, or -1 when no ack came


class CommandTracker:
    def __init__(self, timeout_s: float, retries: int) -> None:
        self.timeout_s = timeout_s
        self.retries = retries
        self.pending: dict[int, PendingCommand] = {}
        self.results: list[CommandResult] = []     # drained by the caller

    def submit(self, t_s: float, command: int, data: bytes, label: str) -> bytes:
        self.pending[command] = PendingCommand(label, data, t_s, 1)
        return data

    def busy(self, label: str) -> bool:
        return any(p.label == label for p in self.pending.values())

    def on_ack(self, command: int, result: int) -> None:
        pending = self.pending.get(command)
        if pending is None or result == MAV_RESULT_IN_PROGRESS:
            return
        del self.pending[command]
        self.results.append(CommandResult(pending.label, command,
                                          result == MAV_RESULT_ACCEPTED, result))

    def due(self, t_s: float) -> list[bytes]:
        """Resends due now; commands out of retries become failed results."""
        out = []
        for command, p in list(self.pending.items()):
            if t_s - p.sent_s < self.timeout_s:
                continue
            if p.tries > self.retries:
                del self.pending[command]
                self.results.append(CommandResult(p.label, command, False, -1))
                continue
            p.tries += 1
            p.sent_s = t_s
            out.append(p.data)
        return out

    def drain(self) -> list[CommandResult]:
        out, self.results = self.results, []
        return out
