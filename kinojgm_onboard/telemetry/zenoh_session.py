"""Opening a zenoh session from plain settings (peer mode; explicit endpoints in tests)."""

from __future__ import annotations

import json
from typing import Sequence

import zenoh


def open_session(listen: Sequence[str] = (), connect: Sequence[str] = (),
                 multicast: bool = True, mode: str = "peer") -> zenoh.Session:
    """A zenoh session; ``listen``/``connect`` are endpoints such as tcp/127.0.0.1:7447."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast)))
    return zenoh.open(conf)


def key(vehicle: str, area: str, stream: str) -> str:
    """The project's key layout: kinojgm/<vehicle>/<area>/<stream>."""
    return f"kinojgm/{vehicle}/{area}/{stream}"
