"""What the service takes from zenoh: depth clouds (decoded on zenoh's thread, handed on
for the planning thread to fuse), force estimates into the force source (on zenoh's
thread), goals and LAND onto the event loop. Only with
zenoh authentication (zenoh.users_file: access control decides who may send what), or
where the config asks for unauthenticated inputs; a payload that does not decode is
counted in ``stats.zenoh_dropped`` and dropped."""

from __future__ import annotations

import asyncio
import logging
from typing import Callable

import numpy as np

from kinojgm_onboard.config import ServiceConfig
from kinojgm_onboard.telemetry.payloads import (PayloadError, PointCloud, decode_force,
                                                decode_goal, decode_points)

log = logging.getLogger("kinojgm")


class ZenohInputs:
    def __init__(self, cfg: ServiceConfig, on_points: Callable[[PointCloud], None], forces,
                 stats, clock: Callable[[], float],
                 on_goal: Callable[[np.ndarray, str], bool],
                 on_land: Callable[[str], None], on_event: Callable[[str], None]) -> None:
        self.cfg, self.on_points, self.forces = cfg, on_points, forces
        self.stats, self.clock = stats, clock
        self.on_goal, self.on_land, self.on_event = on_goal, on_land, on_event

    def subscribe(self, bus, loop: asyncio.AbstractEventLoop, authenticated: bool) -> bool:
        """Subscribe where allowed; returns whether any input is taken."""
        z = self.cfg.zenoh
        if not (authenticated or z.unauthenticated_inputs):
            log.warning("zenoh carries telemetry only: no zenoh.users_file, so goals, LAND, "
                        "depth clouds and force estimates on zenoh are not taken")
            return False
        if not authenticated:
            log.warning("UNAUTHENTICATED ZENOH INPUTS (zenoh.unauthenticated_inputs): any peer "
                        "that reaches %s can send goals, LAND, obstacles and forces",
                        ", ".join(z.listen) or "this session")
        bus.subscribe("sensing", "points", self.points)
        bus.subscribe("estimation", "force", self.force)
        bus.subscribe("cmd", "goal", lambda data: loop.call_soon_threadsafe(self.goal, data))
        bus.subscribe("cmd", "land", lambda data: loop.call_soon_threadsafe(self.on_land,
                                                                             "zenoh"))
        return True

    def points(self, data: bytes) -> None:              # zenoh thread
        try:
            cloud = decode_points(data, self.cfg.mapping.max_cloud_points)
        except PayloadError:
            self.stats.zenoh_dropped += 1
            return
        self.on_points(cloud)

    def force(self, data: bytes) -> None:               # zenoh thread
        try:
            est = decode_force(data)
        except PayloadError:
            self.stats.zenoh_dropped += 1
            return
        self.forces.external(self.clock(), est.e_f_W_mps2, est.source)

    def goal(self, data: bytes) -> None:                # event loop
        try:
            p = decode_goal(data)
        except PayloadError as exc:
            self.stats.zenoh_dropped += 1
            self.on_event(f"zenoh goal dropped: {exc}")
            return
        self.on_goal(p, "zenoh")
