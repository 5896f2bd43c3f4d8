"""The SITL over real UDP on 127.0.0.1: PX4 rules and hostile input, with raw pymavlink."""

import asyncio
import dataclasses
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from conftest import free_udp_port, run
from raw_mavlink import RawClient
from sitl.autopilot import FlightMode
from sitl.config import DisturbanceSettings, LinkSettings, SimConfig
from sitl.realtime import RealtimeSitl

OFFBOARD_MODE = (1.0, 6.0, 0.0)


def _config(port: int, **autopilot) -> SimConfig:
    cfg = SimConfig(link=LinkSettings(onboard=f"127.0.0.1:{port}", gcs="", zenoh=False),
                    disturbance=DisturbanceSettings(noise_sigma_mps2=0.0))
    return dataclasses.replace(cfg, autopilot=dataclasses.replace(cfg.autopilot, **autopilot))


async def _connected(port: int, **kw) -> RawClient:
    client = await RawClient.listen(port, **kw)
    await client.wait_for("HEARTBEAT", 3.0)
    return client


def _attitude_target(client: RawClient, thrust: float):
    client.send(client.mav.set_attitude_target_encode(0, 1, 1, 0b0000_0111, [1, 0, 0, 0],
                                                      0, 0, 0, thrust))


def test_heartbeat_identifies_a_px4_autopilot():
    async def body():
        port = free_udp_port()
        async with RealtimeSitl(_config(port)):
            client = await _connected(port)
            hb = await client.wait_for("HEARTBEAT", 3.0)
            assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
            assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
            assert hb.type == mavlink.MAV_TYPE_QUADROTOR
            assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            assert hb.custom_mode == FlightMode.HOLD.custom_mode
            for kind in ("ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "ODOMETRY", "HIGHRES_IMU",
                         "SYS_STATUS", "EXTENDED_SYS_STATE"):
                await client.wait_for(kind, 3.0)
            ack = await client.command(512, float(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED
            ver = await client.wait_for("AUTOPILOT_VERSION", 2.0)
            assert ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            await client.command(512, float(mavlink.MAVLINK_MSG_ID_HOME_POSITION))
            home = await client.wait_for("HOME_POSITION", 2.0)
            assert (home.x, home.y) == (0.0, -18.0)  # start (-18, 0, 0) ENU is y = -18 NED
            client.close()
    run(body(), 30)


def test_every_command_long_is_acked():
    async def body():
        port = free_udp_port()
        async with RealtimeSitl(_config(port)):
            client = await _connected(port)
            for cmd, params, result in [
                (400, (1.0,), mavlink.MAV_RESULT_ACCEPTED),            # arm
                (176, OFFBOARD_MODE, mavlink.MAV_RESULT_DENIED),       # no stream yet
                (176, (1.0, 42.0, 0.0), mavlink.MAV_RESULT_DENIED),    # no such mode
                (31000, (), mavlink.MAV_RESULT_UNSUPPORTED),           # unknown command
                (511, (math.nan, 1e5), mavlink.MAV_RESULT_DENIED),     # NaN message id
                (511, (float(mavlink.MAVLINK_MSG_ID_ODOMETRY), 5000.0),
                 mavlink.MAV_RESULT_ACCEPTED),
                (400, (0.0,), mavlink.MAV_RESULT_ACCEPTED),            # disarm on the ground
            ]:
                ack = await client.command(cmd, *params)
                assert ack.result == result, (cmd, ack.result)
                assert ack.target_system == 255
            client.close()
    run(body(), 30)


def test_set_message_interval_changes_the_stream_rate():
    async def body():
        port = free_udp_port()
        async with RealtimeSitl(_config(port)):
            client = await _connected(port)
            await client.command(511, float(mavlink.MAVLINK_MSG_ID_ODOMETRY), 5000.0)  # 200 Hz
            t0 = None
            n = 0
            loop = asyncio.get_running_loop()
            while True:
                await client.wait_for("ODOMETRY", 1.0)
                now = loop.time()
                t0 = t0 or now
                n += 1
                if now - t0 >= 1.0:
                    break
            assert n > 120, n  # well above the default 50 Hz
            client.close()
    run(body(), 30)


def test_offboard_needs_a_stream_and_loss_fails_safe():
    async def body():
        port = free_udp_port()
        async with RealtimeSitl(_config(port, failsafe_hold_s=1.0)) as sitl:
            client = await _connected(port)
            assert (await client.command(400, 1.0)).result == mavlink.MAV_RESULT_ACCEPTED
            takeoff = await client.command(22, *[math.nan] * 7)  # NaN: PX4's default height
            assert takeoff.result == mavlink.MAV_RESULT_ACCEPTED
            await asyncio.sleep(3.0)
            ack = await client.command(176, *OFFBOARD_MODE)
            assert ack.result == mavlink.MAV_RESULT_DENIED
            for _ in range(10):
                _attitude_target(client, sitl.vehicle.physics.airframe.hover_thrust)
                await asyncio.sleep(0.05)
            ack = await client.command(176, *OFFBOARD_MODE)
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED
            hb = await client.wait_for("HEARTBEAT", 2.0,
                                       lambda m: m.custom_mode == FlightMode.OFFBOARD.custom_mode)
            assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            # stop streaming: hold after COM_OF_LOSS_T, land after failsafe_hold_s
            text = await client.wait_for("STATUSTEXT", 3.0, lambda m: b"lost" in _text(m))
            assert text.severity <= mavlink.MAV_SEVERITY_CRITICAL
            await client.wait_for("HEARTBEAT", 3.0,
                                  lambda m: m.custom_mode == FlightMode.HOLD.custom_mode)
            await client.wait_for("HEARTBEAT", 3.0,
                                  lambda m: m.custom_mode == FlightMode.LAND.custom_mode)
            await client.wait_for("EXTENDED_SYS_STATE", 10.0,
                                  lambda m: m.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND)
            client.close()
    run(body(), 45)


def _text(msg) -> bytes:
    t = msg.text
    return t.encode() if isinstance(t, str) else bytes(t)


def test_garbage_truncation_and_strangers_are_counted_and_dropped():
    async def body():
        port = free_udp_port()
        async with RealtimeSitl(_config(port)) as sitl:
            client = await _connected(port)
            rng = np.random.default_rng(0)
            for i in range(200):
                client.send_bytes(rng.integers(0, 256, rng.integers(1, 300), dtype=np.uint8)
                                  .tobytes())
                if i % 20 == 0:
                    await asyncio.sleep(0.01)  # a burst must not overflow the socket buffer
            good = client.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(
                client.mav)
            for cut in range(1, len(good) - 1, 3):
                client.send_bytes(good[:cut])
            client.send_bytes(b"\xfd" * 64)        # start markers with nothing behind
            stranger = RawClient(sysid=77)
            stranger.transport, stranger.remote = client.transport, client.remote
            stranger.send(stranger.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
            _attitude_target(client, float("nan"))  # malformed setpoint
            await asyncio.sleep(0.3)
            stats = sitl.endpoint.stats()["onboard"]
            assert stats.rx_bad_frames > 0 and stats.rx_truncated > 0
            assert stats.rx_untrusted >= 1
            assert stats.rx_malformed >= 1
            assert not sitl.vehicle.autopilot.armed   # neither the stranger nor a fragment armed it
            # and it still answers
            while not client.queue.empty():
                client.queue.get_nowait()
            ack = await client.command(400, 1.0)
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED
            assert sitl.vehicle.autopilot.armed
            client.close()
    run(body(), 30)


def test_a_ground_station_loads_and_sets_parameters_and_finds_no_mission():
    """QGroundControl's parameter load used to stall: PARAM_REQUEST_LIST and
    MISSION_REQUEST_LIST got no reply."""
    async def body():
        port = free_udp_port()
        async with RealtimeSitl(_config(port)) as sitl:
            client = await _connected(port)
            client.send(client.mav.param_request_list_encode(1, 1))
            first = await client.wait_for("PARAM_VALUE", 2.0)
            names = {first.param_id}
            while len(names) < first.param_count:
                names.add((await client.wait_for("PARAM_VALUE", 2.0)).param_id)
            assert {"COM_OF_LOSS_T", "MPC_LAND_SPEED", "MAV_SIGN_CFG"} <= names
            client.send(client.mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", 2.5,
                                                    mavlink.MAV_PARAM_TYPE_REAL32))
            got = await client.wait_for("PARAM_VALUE", 2.0,
                                        lambda m: m.param_id == "COM_OF_LOSS_T")
            assert got.param_value == 2.5 and sitl.vehicle.autopilot.settings.com_of_loss_t_s == 2.5
            client.send(client.mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", float("nan"),
                                                    mavlink.MAV_PARAM_TYPE_REAL32))
            got = await client.wait_for("PARAM_VALUE", 2.0,
                                        lambda m: m.param_id == "COM_OF_LOSS_T")
            assert got.param_value == 2.5                         # refused: the old value
            client.send(client.mav.param_request_read_encode(1, 1, b"MAV_SYS_ID", -1))
            assert (await client.wait_for("PARAM_VALUE", 2.0)).param_value == 1.0
            # PX4's hover thrust estimate, which the service reads: the autopilot's own,
            # off the airframe's true one by the error its settings give
            client.send(client.mav.param_request_read_encode(1, 1, b"MPC_THR_HOVER", -1))
            true_hover = sitl.vehicle.physics.airframe.hover_thrust
            error = sitl.vehicle.config.autopilot.hover_thrust_error
            assert error != 0.0
            assert (await client.wait_for("PARAM_VALUE", 2.0)).param_value == \
                pytest.approx(true_hover * (1.0 + error), abs=1e-6)
            client.send(client.mav.mission_request_list_encode(1, 1, 0))
            assert (await client.wait_for("MISSION_COUNT", 2.0)).count == 0
            client.close()
    run(body(), 30)


def test_a_nan_message_interval_is_refused_and_the_stream_goes_on():
    """SET_MESSAGE_INTERVAL(ODOMETRY, NaN) used to be acknowledged and stop ODOMETRY."""
    async def body():
        port = free_udp_port()
        async with RealtimeSitl(_config(port)):
            client = await _connected(port)
            ack = await client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                                       float(mavlink.MAVLINK_MSG_ID_ODOMETRY), float("nan"))
            assert ack.result == mavlink.MAV_RESULT_DENIED
            await client.wait_for("ODOMETRY", 1.0)
            client.close()
    run(body(), 30)
