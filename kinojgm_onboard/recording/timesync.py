"""The flight controller's clock, as seen from the companion computer (MAVLink TIMESYNC).

Sans-IO and clock-free: the link sends ``request(now_s)`` now and then and feeds every
TIMESYNC it hears to ``on_timesync``; ``fc_ns(t_s)`` maps a time on the service's clock
to the FC's boot clock (the one PX4's ULog and ArduPilot's dataflash logs stamp with),
so a recording lines up with the FC's own log.

The offset is the one of the exchange with the shortest round trip among the last
WINDOW (the one least stretched by queueing), as PX4's own Timesync does in spirit.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Optional

WINDOW = 16                  # exchanges kept
MAX_RTT_S = 0.2              # a reply slower than this says little about the offset


@dataclass(frozen=True)
class TimesyncReply:
    """What to send back to a peer's TIMESYNC request: (tc1, ts1) in ns."""

    tc1_ns: int
    ts1_ns: int


class TimeSync:
    """Offset of the FC's boot clock from the service's clock, from TIMESYNC exchanges."""

    def __init__(self) -> None:
        self._samples: deque = deque(maxlen=WINDOW)      # (rtt_s, offset_ns)
        self.offset_ns: Optional[int] = None             # fc_ns = t_s * 1e9 + offset_ns
        self.rtt_s: Optional[float] = None
        self.exchanges = 0

    @staticmethod
    def request(now_s: float) -> int:
        """ts1 of a request sent now (tc1 = 0): our clock in ns."""
        return int(round(now_s * 1e9))

    def on_timesync(self, now_s: float, tc1_ns: int, ts1_ns: int) -> Optional[TimesyncReply]:
        """A TIMESYNC heard at now_s. A reply to ours (tc1 != 0) updates the offset; a
        request (tc1 == 0) gets our time back, so the FC can estimate its offset too."""
        now_ns = int(round(now_s * 1e9))
        if tc1_ns == 0:
            return TimesyncReply(now_ns, ts1_ns)
        rtt_s = (now_ns - ts1_ns) * 1e-9
        if not 0.0 <= rtt_s <= MAX_RTT_S:              # not ours, or stale
            return None
        # the FC read its clock (tc1) half-way through the round trip
        self._samples.append((rtt_s, tc1_ns - (ts1_ns + now_ns) // 2))
        self.rtt_s, self.offset_ns = min(self._samples)
        self.exchanges += 1
        return None

    @property
    def synced(self) -> bool:
        return self.offset_ns is not None

    def local_s(self, fc_ns: int) -> float:
        """The time on the service's clock of the FC's boot time fc_ns (raises before a
        sync): fc_ns's inverse."""
        if self.offset_ns is None:
            raise RuntimeError("no TIMESYNC reply yet")
        return (fc_ns - self.offset_ns) * 1e-9

    def fc_ns(self, t_s: float) -> int:
        """The FC's boot time (ns) at t_s on the service's clock (raises before a sync)."""
        if self.offset_ns is None:
            raise RuntimeError("no TIMESYNC reply yet")
        return int(round(t_s * 1e9)) + self.offset_ns
