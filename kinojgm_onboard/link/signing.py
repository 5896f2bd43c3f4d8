"""MAVLink 2 signature checks that an unkeyed sender cannot influence, sans-IO.

pymavlink's own check records a stream's timestamp *before* it compares the signature, so
one keyless frame stamped 2^48 - 1 locks the genuine sender of that (link, system,
component) out until restart, and its table of streams grows by one entry per forged
triple. Here the signature is checked first: a frame that fails it changes nothing; the
table holds at most ``max_streams`` streams, the least recently heard dropped first.

The rules otherwise follow the MAVLink signing spec: the signature is the first 48 bits
of sha256(key + frame up to and including the timestamp); a stream's timestamps must
increase; a stream not yet heard may start at most one minute before the newest
timestamp seen.
"""

from __future__ import annotations

import hashlib
import hmac
import struct
from collections import OrderedDict

from pymavlink.dialects.v20 import common as mavlink

NEW_STREAM_SLACK = 60 * 100_000        # one minute in the signing clock's 10 us ticks
MAX_STREAMS = 64


class SignatureCheck:
    """Verify signed frames for one key; ``latest`` is the newest accepted timestamp."""

    def __init__(self, key: bytes, timestamp_now: int, max_streams: int = MAX_STREAMS) -> None:
        if len(key) != 32:
            raise ValueError("a MAVLink signing key has 32 bytes")
        self._key = bytes(key)
        self.latest = int(timestamp_now)
        self.max_streams = max_streams
        self.streams: OrderedDict[tuple[int, int, int], int] = OrderedDict()
        self.rejected = 0

    def verify(self, frame: bytes, src_system: int, src_component: int) -> bool:
        """Whether one whole signed frame (header to signature) is genuine and fresh."""
        if len(frame) < 13:
            self.rejected += 1
            return False
        expected = hashlib.sha256(self._key + bytes(frame[:-6])).digest()[:6]
        if not hmac.compare_digest(expected, bytes(frame[-6:])):
            self.rejected += 1
            return False
        link_id = frame[-13]
        low, high = struct.unpack("<IH", bytes(frame[-12:-6]))
        stamp = low + (high << 32)
        key = (link_id, src_system, src_component)
        last = self.streams.get(key)
        if (last is not None and stamp <= last) or \
                (last is None and stamp + NEW_STREAM_SLACK < self.latest):
            self.rejected += 1            # a replay, or a stream from long ago
            return False
        self.streams[key] = stamp
        self.streams.move_to_end(key)
        while len(self.streams) > self.max_streams:
            self.streams.popitem(last=False)
        self.latest = max(self.latest, stamp)
        return True


class CheckedParser(mavlink.MAVLink):
    """pymavlink's parser with :class:`SignatureCheck` in place of its own check; unsigned
    frames and failed signatures still parse, marked unsigned, for the caller's policy."""

    def __init__(self, check: SignatureCheck | None) -> None:
        super().__init__(None)
        self.robust_parsing = True
        self._check = check
        if check is not None:
            self.signing.secret_key = b"\0" * 32        # makes pymavlink call check_signature
            self.signing.allow_unsigned_callback = lambda _mav, _msg_id: True

    def check_signature(self, msgbuf, srcSystem: int, srcComponent: int) -> bool:  # noqa: N803
        return self._check is not None and self._check.verify(msgbuf, srcSystem, srcComponent)
