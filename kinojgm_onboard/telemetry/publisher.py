"""Zenoh telemetry out, and the service's zenoh inputs in (points, force, goals).

Every stream is ``kinojgm/<vehicle>/telemetry/<stream>``, a UTF-8 JSON object (docs/interfaces.md
lists each stream's fields) with ``"schema": payloads.SCHEMA``, put with the zenoh
Encoding ``application/json``. Publishing never raises into the service: a failed put is
counted. Without zenoh (not installed, no network, disabled) the service flies on.
"""

from __future__ import annotations

import json
import logging
from typing import Callable, Optional

import numpy as np

from kinojgm_onboard.config import ZenohSettings
from kinojgm_onboard.telemetry.payloads import JSON_ENCODING, SCHEMA
from kinojgm_onboard.telemetry.zenoh_session import encoding, key

log = logging.getLogger("kinojgm.telemetry")


def plain(value):
    """JSON-ready: arrays to (nested) lists of floats rounded to 1 mm / 1e-4."""
    if isinstance(value, np.ndarray):
        return np.round(value.astype(float), 4).tolist()
    if isinstance(value, (np.floating, float)):
        return round(float(value), 6)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    return value


class ZenohBus:
    """One zenoh session: JSON telemetry publishers and the service's subscriptions."""

    def __init__(self, vehicle: str, settings: ZenohSettings,
                 users_file: Optional[str] = None) -> None:
        """``users_file``: settings.users_file resolved (None: no authentication)."""
        from kinojgm_onboard.telemetry.zenoh_session import (access_rules, open_session,
                                                             read_users)
        self.vehicle = vehicle
        self.authenticated = users_file is not None
        if users_file is not None:
            users = read_users(users_file)
            if settings.user not in users:
                raise ValueError(f"zenoh.users_file {users_file} has no line for zenoh.user "
                                 f"{settings.user!r}")
            self.session = open_session(
                settings.listen, settings.connect, settings.multicast,
                credentials=(settings.user, users[settings.user]), users_file=users_file,
                access=access_rules(vehicle, sorted(users), settings.command_users,
                                    settings.sensor_users))
        else:
            self.session = open_session(settings.listen, settings.connect, settings.multicast)
        self._pubs: dict = {}
        self._subs: list = []
        self.put_errors = 0
        self.published = 0

    def publish(self, stream: str, obj: dict) -> None:
        """Put obj (JSON-able, numpy allowed) on kinojgm/<vehicle>/telemetry/<stream>."""
        try:
            pub = self._pubs.get(stream)
            if pub is None:
                pub = self._pubs[stream] = self.session.declare_publisher(
                    key(self.vehicle, "telemetry", stream), encoding=encoding(JSON_ENCODING))
            pub.put(json.dumps({"schema": SCHEMA, **plain(obj)}).encode())
            self.published += 1
        except Exception as exc:   # zenoh errors must not reach the control loop
            self.put_errors += 1
            log.debug("telemetry %s: %s", stream, exc)

    def subscribe(self, area: str, stream: str, handler: Callable[[bytes], None]) -> None:
        """handler(payload bytes) runs on a zenoh thread for each sample."""
        def on_sample(sample) -> None:
            handler(bytes(sample.payload.to_bytes()))
        self._subs.append(self.session.declare_subscriber(key(self.vehicle, area, stream),
                                                          on_sample))

    def close(self) -> None:
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception:
                pass
        self._subs.clear()
        self.session.close()


def open_bus(vehicle: str, settings: ZenohSettings,
             users_file: Optional[str] = None) -> Optional[ZenohBus]:
    """A ZenohBus, or None (logged) when zenoh is disabled or cannot start."""
    if not settings.enabled:
        return None
    try:
        return ZenohBus(vehicle, settings, users_file)
    except Exception as exc:
        log.warning("zenoh unavailable, flying without telemetry: %s", exc)
        return None
