"""The service's MAVLink codec against the SITL over UDP on 127.0.0.1: frames, commands."""

import asyncio

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from conftest import free_udp_port, run
from kinojgm_onboard.config import G_MPS2
from kinojgm_onboard.link.codec import (COMPONENT_ID, CommandAckEvent, GcsCommandEvent,
                                        GlobalGoalEvent, GoalEvent, HeartbeatEvent, ImuEvent,
                                        MavlinkCodec, OdometryEvent, load_signing_key)
from kinojgm_onboard.rotation import quat_from_euler_zyx
from sitl.autopilot import FlightMode
from sitl.config import DisturbanceSettings, LinkSettings, SimConfig
from sitl.realtime import RealtimeSitl

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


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
            # running steadily (its first physics step loads compiled code)
            await link.next(OdometryEvent, lambda e: e.t_fc_s > 0.5)
            # a tilted, moving, turning state, so every conversion shows
            sitl.vehicle.xs[0:3] = [1.0, -2.0, 3.0]
            sitl.vehicle.xs[3:6] = [1.5, -1.0, 0.8]
            sitl.vehicle.xs[6:10] = quat_from_euler_zyx(0.1, -0.2, 0.7)
            sitl.vehicle.xs[10:13] = [0.05, -0.1, 0.2]
            truth, t_set = sitl.vehicle.xs[:13].copy(), sitl.vehicle.t_s
            # the first odometry sent after the change: the vehicle, disarmed, has fallen
            # freely since, for as long as the SITL's loop took to send it (tens of ms,
            # more on a loaded machine), so the truth is carried forward by that time
            odo = await link.next(OdometryEvent, lambda e: e.t_fc_s > t_set + 1e-6)
            dt = odo.t_fc_s - t_set
            assert dt < 0.25
            g = np.array([0.0, 0.0, -G_MPS2])
            p_then = truth[0:3] + truth[3:6] * dt + 0.5 * g * dt ** 2
            v_then = truth[3:6] + g * dt
            assert odo.x[0:3] == pytest.approx(p_then, abs=0.02 + 0.1 * dt)   # drag aside
            assert odo.x[3:6] == pytest.approx(v_then, abs=0.05 + 1.0 * dt)
            assert odo.x[6:10] == pytest.approx(truth[6:10], abs=0.01 + 0.3 * dt)
            assert odo.x[10:13] == pytest.approx(truth[10:13], abs=0.05)
            sitl.vehicle.xs[:13] = 0.0
            sitl.vehicle.xs[6] = 1.0
            sitl.vehicle.xs[2] = 0.0
            link.transport.sendto(codec.heartbeat(), link.remote)
            link.transport.sendto(codec.command(400, 1.0), link.remote)
            ack = await link.next(CommandAckEvent, lambda e: e.command == 400)
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED
            hover = sitl.vehicle.physics.airframe.hover_thrust
            for _ in range(10):
                link.transport.sendto(codec.setpoint(0.0, IDENTITY, np.zeros(3), hover), link.remote)
                await asyncio.sleep(0.05)
            async def stream():                 # OFFBOARD needs the stream kept up
                while True:
                    link.transport.sendto(codec.setpoint(0.0, IDENTITY, np.zeros(3), hover),
                                          link.remote)
                    await asyncio.sleep(0.05)

            streamer = asyncio.create_task(stream())
            link.transport.sendto(codec.command(176, 1.0, 6.0, 0.0), link.remote)
            ack = await link.next(CommandAckEvent, lambda e: e.command == 176)
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED
            hb = await link.next(HeartbeatEvent,
                                 lambda e: e.custom_mode == FlightMode.OFFBOARD.custom_mode)
            streamer.cancel()
            assert hb.armed
            # a yaw-rate command in FLU turns the vehicle left (ENU yaw grows), lifting off
            # (on the ground, the ground holds it); PX4's yaw rate loop takes a while
            for _ in range(30):
                link.transport.sendto(codec.setpoint(0.0, IDENTITY, np.array([0, 0, 0.5]),
                                                     1.1 * hover), link.remote)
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


def _gcs(sysid=255, key=None, stamp=3 * 10**13):
    gcs = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=190)
    if key is not None:
        gcs.signing.secret_key = key
        gcs.signing.sign_outgoing = True
        gcs.signing.timestamp = stamp
    return gcs


def _goal_bytes(gcs, n=2.0, e=1.0, d=-1.5, target=(1, COMPONENT_ID)):
    return gcs.set_position_target_local_ned_encode(0, *target, 1, 0b1111_1111_1000, n, e, d,
                                                    0, 0, 0, 0, 0, 0, 0, 0).pack(gcs)


def test_without_a_key_no_goal_or_command_is_taken_unless_the_allow_list_is_chosen():
    """The default authority: an unsigned goal from system 255 used to arm the vehicle."""
    codec = MavlinkCodec(gcs_sysids=(255,))
    gcs = _gcs()
    assert codec.decode(_goal_bytes(gcs)) == []
    assert codec.decode(gcs.command_long_encode(1, COMPONENT_ID, 21, 0, 0, 0, 0, 0, 0, 0,
                                                0).pack(gcs)) == []
    assert codec.stats.rx_unsigned == 2 and not codec.takes_commands
    fc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    assert len(codec.decode(fc.heartbeat_encode(2, 12, 0, 0, 3).pack(fc))) == 1


def test_goals_and_commands_come_only_from_ground_stations_addressed_to_us():
    codec = MavlinkCodec(gcs_sysids=(255,), authority="allow_list")
    (goal,) = codec.decode(_goal_bytes(_gcs()))
    assert isinstance(goal, GoalEvent)
    assert goal.p_W_m == pytest.approx([1.0, 2.0, 1.5])                  # NED -> ENU
    assert codec.decode(_goal_bytes(_gcs(sysid=77))) == []                # unknown system
    assert codec.decode(_goal_bytes(_gcs(), target=(1, 1))) == []         # for the autopilot
    gcs = _gcs()
    (cmd,) = codec.decode(gcs.command_long_encode(1, COMPONENT_ID, 21, 0, 0, 0, 0, 0, 0, 0,
                                                  0).pack(gcs))
    assert isinstance(cmd, GcsCommandEvent) and cmd.command == 21 and cmd.sysid == 255
    assert codec.stats.rx_foreign == 2


def test_goals_in_latitude_and_longitude_decode_and_are_checked_like_any_goal():
    """QGroundControl's "Go to location" (DO_REPOSITION in COMMAND_INT) and
    SET_POSITION_TARGET_GLOBAL_INT, to this component, under the same authority."""
    codec = MavlinkCodec(gcs_sysids=(255,), authority="allow_list")
    gcs = _gcs()
    rel = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    (goal,) = codec.decode(gcs.command_int_encode(
        1, COMPONENT_ID, rel, mavlink.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, float("nan"),
        473977420, 85455940, 2.5).pack(gcs))
    assert isinstance(goal, GlobalGoalEvent) and goal.command == mavlink.MAV_CMD_DO_REPOSITION
    assert (goal.lat_deg, goal.lon_deg, goal.alt_m) == pytest.approx((47.397742, 8.545594, 2.5))
    assert goal.relative_alt and goal.sysid == 255
    (goal,) = codec.decode(gcs.set_position_target_global_int_encode(
        0, 1, COMPONENT_ID, mavlink.MAV_FRAME_GLOBAL_INT, 0b1111_1111_1000, 473977420,
        85455940, 490.0, 0, 0, 0, 0, 0, 0, 0, 0).pack(gcs))
    assert isinstance(goal, GlobalGoalEvent) and goal.command is None and not goal.relative_alt
    # not for us, an unknown system, a terrain frame, no position, no such place: dropped
    for data in (
            gcs.command_int_encode(1, 1, rel, mavlink.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, 0,
                                   473977420, 85455940, 2.5).pack(gcs),
            _gcs(sysid=77).command_int_encode(1, COMPONENT_ID, rel, 192, 0, 0, -1, 0, 0, 0,
                                              473977420, 85455940, 2.5).pack(_gcs(sysid=77)),
            gcs.command_int_encode(1, COMPONENT_ID, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
                                   192, 0, 0, -1, 0, 0, 0, 473977420, 85455940, 2.5).pack(gcs),
            gcs.set_position_target_global_int_encode(0, 1, COMPONENT_ID, 6, 0b1111_1111_1111,
                                                      473977420, 85455940, 2.0, 0, 0, 0, 0,
                                                      0, 0, 0, 0).pack(gcs),
            gcs.command_int_encode(1, COMPONENT_ID, rel, 192, 0, 0, -1, 0, 0, 0, 990000000,
                                   85455940, 2.5).pack(gcs)):
        assert codec.decode(data) == []
    assert codec.stats.rx_foreign == 2 and codec.stats.rx_malformed == 3
    # without a key and with the default authority, none is taken
    strict = MavlinkCodec(gcs_sysids=(255,))
    assert strict.decode(gcs.command_int_encode(
        1, COMPONENT_ID, rel, 192, 0, 0, -1, 0, 0, 0, 473977420, 85455940, 2.5).pack(gcs)) == []
    assert strict.stats.rx_unsigned == 1


def test_home_position_places_a_latitude_and_longitude_in_the_local_frame():
    from kinojgm_onboard.frames import geodetic_offset_enu
    codec = MavlinkCodec()
    fc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    (home,) = codec.decode(fc.home_position_encode(473977420, 85455940, 488000, 1.0, -18.0,
                                                   -0.5, [1, 0, 0, 0], 0, 0, 0).pack(fc))
    assert home.p_W_m == pytest.approx([-18.0, 1.0, 0.5])            # NED -> ENU
    assert home.alt_m == pytest.approx(488.0)
    # 10 m north and 20 m east of home, 3 m up
    lat = home.lat_deg + np.degrees(10.0 / 6_378_137.0)
    lon = home.lon_deg + np.degrees(20.0 / (6_378_137.0 * np.cos(np.radians(home.lat_deg))))
    d = geodetic_offset_enu(lat, lon, 491.0, home.lat_deg, home.lon_deg, home.alt_m)
    assert d == pytest.approx([20.0, 10.0, 3.0], abs=1e-6)


def test_with_a_signing_key_only_signed_commands_pass_and_ours_are_signed(tmp_path):
    key = bytes(range(1, 33))
    path = tmp_path / "key"
    path.write_text(key.hex() + "\n")
    assert load_signing_key(str(path)) == key
    codec = MavlinkCodec(signing_key=key, signing_time_s=1.7e9)
    assert codec.decode(_goal_bytes(_gcs())) == []                        # unsigned
    assert codec.decode(_goal_bytes(_gcs(key=bytes(32)))) == []           # wrong key
    assert codec.stats.rx_unsigned == 2          # a bad signature counts as none
    (goal,) = codec.decode(_goal_bytes(_gcs(key=key, stamp=3 * 10**13 + 100)))
    assert isinstance(goal, GoalEvent)
    # a replay of that signed frame is refused (its timestamp is not newer)
    assert codec.decode(_goal_bytes(_gcs(key=key, stamp=3 * 10**13 + 100))) == []
    # the flight controller's telemetry too must be signed
    fc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    assert codec.decode(fc.heartbeat_encode(2, 12, 0, 0, 3).pack(fc)) == []
    fc.signing.secret_key, fc.signing.sign_outgoing = key, True
    fc.signing.timestamp = 3 * 10**13 + 200
    assert len(codec.decode(fc.heartbeat_encode(2, 12, 0, 0, 3).pack(fc))) == 1
    # what we send carries a valid signature
    check = mavlink.MAVLink(None)
    check.signing.secret_key = key
    (msg,) = check.parse_buffer(codec.heartbeat())
    assert msg.get_signed()
    path.write_bytes(b"short")
    with pytest.raises(ValueError, match="32 raw bytes"):
        load_signing_key(str(path))
    with pytest.raises(ValueError, match="signing_key_file: cannot read"):
        load_signing_key(str(tmp_path / "missing.key"))


def test_a_byte_stream_parses_across_reads_and_recovers_from_garbage():
    codec = MavlinkCodec()
    fc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    imu = fc.highres_imu_encode(1_000_000, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0, 0, 0, 1013,
                                0, 0, 25, 0x1FFF).pack(fc)
    beat = fc.heartbeat_encode(2, 12, 0, 0, 3)
    stream = (b"\x00junk" + imu + beat.pack(fc) + b"\xfd\x03zz"   # a false start of frame
              + beat.pack(fc) + beat.pack(fc) + beat.pack(fc))
    events = []
    for i in range(0, len(stream), 7):                  # 7-byte reads: frames span reads
        events += codec.feed(stream[i:i + 7])
    kinds = [type(e) for e in events]
    assert kinds[:2] == [ImuEvent, HeartbeatEvent]
    assert kinds[-1] is HeartbeatEvent and len(kinds) >= 4    # back in step after it
    assert events[0].f_B_mps2 == pytest.approx([0.1, -0.2, 9.8])        # FRD -> FLU


def test_local_position_with_attitude_stands_in_for_odometry():
    codec = MavlinkCodec()
    fc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    q_ned = [0.7071068, 0.0, 0.0, 0.7071068]            # yaw 90 deg NED = ENU identity
    assert codec.decode(fc.attitude_quaternion_encode(1000, *q_ned, 0, 0, 0, [0, 0, 0, 0])
                        .pack(fc)) == []
    (odo,) = codec.decode(fc.local_position_ned_encode(1010, 1.0, 2.0, -3.0, 0.5, 0, 0)
                          .pack(fc))
    assert odo.x[0:3] == pytest.approx([2.0, 1.0, 3.0])
    assert odo.x[3:6] == pytest.approx([0.0, 0.5, 0.0])
    assert odo.x[6:10] == pytest.approx([1.0, 0, 0, 0], abs=1e-6)
    # a position without a recent attitude gives nothing
    assert codec.decode(fc.local_position_ned_encode(5000, 1, 2, -3, 0, 0, 0).pack(fc)) == []


def test_px4_and_ardupilot_setpoint_and_mode_conventions():
    parse = mavlink.MAVLink(None)
    q = np.array([0.9238795, 0.0, 0.0, 0.3826834])     # yaw 45 deg ENU
    px4, ardu = MavlinkCodec(autopilot="px4"), MavlinkCodec(autopilot="ardupilot")
    (m,) = parse.parse_buffer(px4.setpoint(0.0, q, np.array([0.1, 0.2, 0.3]), 0.6))
    assert m.type_mask == 0b1000_0000                    # rates + thrust
    assert [m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate] == pytest.approx(
        [0.1, -0.2, -0.3])
    (m,) = parse.parse_buffer(px4.setpoint(0.0, q, np.zeros(3), 0.6, attitude=True))
    assert m.type_mask == 0b0000_0111 and abs(np.linalg.norm(m.q) - 1) < 1e-6
    (m,) = parse.parse_buffer(ardu.setpoint(0.0, q, np.array([0.1, 0.2, 0.3]), 0.6))
    assert m.type_mask == 0 and m.thrust == pytest.approx(0.6)          # attitude + rates
    cmd, data = px4.set_mode("offboard")
    (m,) = parse.parse_buffer(data)
    assert (m.command, m.param2, m.param3) == (176, 6, 0)
    (m,) = parse.parse_buffer(px4.set_mode("land")[1])
    assert (m.param2, m.param3) == (4, 6)
    (m,) = parse.parse_buffer(ardu.set_mode("offboard")[1])
    assert m.param2 == 20                                 # GUIDED_NOGPS
    assert px4.is_mode((6 << 16), "offboard") and not px4.is_mode((4 << 16) | (3 << 24), "land")
    assert ardu.is_mode(9, "land")
    with pytest.raises(ValueError):
        MavlinkCodec(autopilot="betaflight")


def test_odometry_is_preferred_to_the_position_and_attitude_pair():
    codec = MavlinkCodec()
    fc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    odo = fc.odometry_encode(1_000_000, 1, 12, 1, 2, -3, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0,
                             [0] * 21, [0] * 21).pack(fc)
    assert len(codec.decode(odo)) == 1
    codec.decode(fc.attitude_quaternion_encode(1000, 1, 0, 0, 0, 0, 0, 0, [0] * 4).pack(fc))
    assert codec.decode(fc.local_position_ned_encode(1010, 1, 2, -3, 0, 0, 0).pack(fc)) == []


def test_a_forged_timestamp_does_not_lock_out_the_genuine_ground_station():
    """pymavlink records a stream's timestamp before it checks the signature: one keyless
    frame stamped 2^48 - 1 used to lock the genuine sender out until restart."""
    key = bytes(range(1, 33))
    codec = MavlinkCodec(signing_key=key, signing_time_s=1.7e9)
    forged = _gcs(key=bytes(32), stamp=2**48 - 10)            # wrong key, stamp far ahead
    for _ in range(3):
        assert codec.decode(_goal_bytes(forged)) == []
    genuine = _gcs(key=key, stamp=3 * 10**13 + 100)
    (goal,) = codec.decode(_goal_bytes(genuine))
    assert isinstance(goal, GoalEvent)


def test_the_signed_stream_table_is_bounded():
    from kinojgm_onboard.link.signing import MAX_STREAMS, SignatureCheck
    key = bytes(range(1, 33))
    codec = MavlinkCodec(signing_key=key, signing_time_s=1.7e9, gcs_sysids=tuple(range(2, 256)))
    for sysid in range(2, 256):                  # genuine, signed, each its own stream
        codec.decode(_goal_bytes(_gcs(sysid=sysid, key=key, stamp=3 * 10**13 + sysid)))
    for sysid in range(2, 256):                  # forged: never enter the table at all
        codec.decode(_goal_bytes(_gcs(sysid=sysid, key=bytes(32), stamp=3 * 10**13)))
    assert len(codec._check.streams) == MAX_STREAMS
    check = SignatureCheck(key, 0, max_streams=4)
    assert not check.verify(b"short", 1, 1) and check.rejected == 1


def test_the_flight_controllers_parameters_are_read_by_name_and_a_nan_one_is_dropped():
    from kinojgm_onboard.link.codec import HOVER_THRUST_PARAM, ParamValueEvent
    codec = MavlinkCodec()
    fc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    (m,) = mavlink.MAVLink(None).parse_buffer(codec.param_request_read(HOVER_THRUST_PARAM["px4"]))
    assert (m.target_system, m.param_id, m.param_index) == (1, "MPC_THR_HOVER", -1)
    real = mavlink.MAV_PARAM_TYPE_REAL32
    (ev,) = codec.decode(fc.param_value_encode(b"MPC_THR_HOVER", 0.42, real, 9, 3).pack(fc))
    assert ev == ParamValueEvent("MPC_THR_HOVER", pytest.approx(0.42))
    assert codec.decode(fc.param_value_encode(b"MPC_THR_HOVER", float("nan"), real, 9, 3)
                        .pack(fc)) == []
    assert codec.stats.rx_malformed == 1
    assert HOVER_THRUST_PARAM["ardupilot"] == "MOT_THST_HOVER"
