"""The service's MAVLink codec against the SITL over UDP on 127.0.0.1: frames, commands."""

import asyncio

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from conftest import free_udp_port, run
from kinojgm_onboard.link.codec import (COMPONENT_ID, CommandAckEvent, HeartbeatEvent,
                                        MavlinkCodec, OdometryEvent)
from kinojgm_onboard.rotation import quat_from_euler_zyx
from sitl.autopilot import FlightMode
from sitl.config import DisturbanceSettings, LinkSettings, SimConfig
from sitl.realtime import RealtimeSitl


class _Port(asyncio.DatagramProtocol):
    def __init__(self, codec):
        self.codec, self.events, self.transport, self.remote = codec, asyncio.Queue(), None, None

    def connection_made(self, transport):
        self.transport = transport

    def datagram_received(self, data, addr):
        self.remote = self.remote or addr
        for e in self.codec.decode(data):
            self.events.put_nowait(e)

    async def next(self, kind, where=lambda e: True, timeout_s=3.0):
        async def loop():
            while True:
                e = await self.events.get()
                if isinstance(e, kind) and where(e):
                    return e
        return await asyncio.wait_for(loop(), timeout_s)


def test_odometry_decodes_to_the_sitl_state_and_commands_fly_offboard():
    async def body():
        port = free_udp_port()
        cfg = SimConfig(link=LinkSettings(onboard=f"127.0.0.1:{port}", gcs="", zenoh=False),
                        disturbance=DisturbanceSettings(noise_sigma_mps2=0.0))
        async with RealtimeSitl(cfg) as sitl:
            codec = MavlinkCodec()
            loop = asyncio.get_running_loop()
            _, link = await loop.create_datagram_endpoint(lambda: _Port(codec),
                                                          local_addr=("127.0.0.1", port))
            # a tilted, moving, turning state, so every conversion shows
            sitl.vehicle.xs[0:3] = [1.0, -2.0, 3.0]
            sitl.vehicle.xs[3:6] = [1.5, -1.0, 0.8]
            sitl.vehicle.xs[6:10] = quat_from_euler_zyx(0.1, -0.2, 0.7)
            sitl.vehicle.xs[10:13] = [0.05, -0.1, 0.2]
            truth, t_set = sitl.vehicle.xs[:13].copy(), sitl.vehicle.t_s
            # the first odometry sent after the change (the vehicle, disarmed, has moved on
            # for at most a few tens of milliseconds: free fall, so loose on velocity)
            odo = await link.next(OdometryEvent, lambda e: e.t_fc_s > t_set + 1e-6)
            assert odo.t_fc_s - t_set < 0.05
            assert odo.x[0:3] == pytest.approx(truth[0:3], abs=0.1)
            assert odo.x[6:10] == pytest.approx(truth[6:10], abs=0.02)
            assert odo.x[3:6] == pytest.approx(truth[3:6], abs=0.5)
            assert odo.x[10:13] == pytest.approx(truth[10:13], abs=0.05)
            sitl.vehicle.xs[:13] = 0.0
            sitl.vehicle.xs[6] = 1.0
            sitl.vehicle.xs[2] = 0.0
            link.transport.sendto(codec.heartbeat(), link.remote)
            link.transport.sendto(codec.command(400, 1.0), link.remote)
            ack = await link.next(CommandAckEvent, lambda e: e.command == 400)
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED
            hover = sitl.vehicle.physics.vehicle.hover_thrust
            for _ in range(10):
                link.transport.sendto(codec.setpoint(0.0, np.array([1.0, 0, 0, 0]), np.zeros(3), hover), link.remote)
                await asyncio.sleep(0.05)
            link.transport.sendto(codec.command(176, 1.0, 6.0, 0.0), link.remote)
            ack = await link.next(CommandAckEvent, lambda e: e.command == 176)
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED
            hb = await link.next(HeartbeatEvent,
                                 lambda e: e.custom_mode == FlightMode.OFFBOARD.custom_mode)
            assert hb.armed
            # a yaw-rate command in FLU turns the vehicle left (ENU yaw grows)
            for _ in range(10):
                link.transport.sendto(codec.setpoint(0.0, np.array([1.0, 0, 0, 0]), np.array([0, 0, 0.5]), hover),
                                      link.remote)
                await asyncio.sleep(0.05)
            assert sitl.vehicle.w_B_radps[2] == pytest.approx(0.5, abs=0.1)
            link.transport.close()
            assert codec.stats.rx_messages > 10 and codec.stats.rx_bad == 0
    run(body(), 30)


def test_foreign_garbage_and_malformed_messages_are_counted_and_dropped():
    codec = MavlinkCodec()
    stranger = mavlink.MAVLink(None, srcSystem=77, srcComponent=1)
    fc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    assert codec.decode(stranger.heartbeat_encode(2, 12, 0, 0, 3).pack(stranger)) == []
    assert codec.decode(b"\xfd\x09garbage" * 5) == []
    nan_odo = fc.odometry_encode(0, 1, 12, np.nan, 0, 0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0,
                                 [0] * 21, [0] * 21).pack(fc)
    assert codec.decode(nan_odo) == []
    assert codec.stats.rx_foreign == 1 and codec.stats.rx_malformed == 1
    assert codec.stats.rx_bad >= 1
    assert COMPONENT_ID == 191
