"""The SITL's MAVLink 2 side, sans-IO: bytes in, bytes out, no sockets and no clock.

:class:`MavlinkAutopilot` speaks for system 1, component 1 (MAV_AUTOPILOT_PX4) on one or
more links. ``receive(link, data, t_s)`` parses a datagram with pymavlink, checks who sent
it and what it is for, and maps it onto the SimVehicle (setpoints, flight commands) or
answers it (COMMAND_ACK for every command, REQUEST_MESSAGE, SET_MESSAGE_INTERVAL,
TIMESYNC). ``poll(t_s)`` returns the telemetry streams due on each link. Bad bytes,
messages from untrusted systems and malformed setpoints are counted in :class:`LinkStats`
and dropped; nothing a peer sends can raise out of ``receive``.

It uses pymavlink directly, not the service's link layer, so a codec bug cannot hide on
both ends of a test. Frames: ENU/FLU inside, NED/FRD on the wire.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from kinojgm_onboard import frames
from kinojgm_onboard.rotation import euler_zyx_from_quat, quat_to_rotmat
from sitl.autopilot import (MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED, MAV_RESULT_UNSUPPORTED,
                            FlightMode)
from sitl.vehicle import SimVehicle

log = logging.getLogger("sitl.mavlink")

SYSTEM_ID = 1
COMPONENT_ID = 1
EARTH_RADIUS_M = 6_378_137.0

# Default stream rates (Hz) per link kind; SET_MESSAGE_INTERVAL changes them per link.
DEFAULT_STREAMS_HZ = {
    "onboard": {
        mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
        mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
        mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
        mavlink.MAVLINK_MSG_ID_ATTITUDE: 10.0,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
        mavlink.MAVLINK_MSG_ID_ODOMETRY: 50.0,
        mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: 50.0,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
        mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    },
    "gcs": {
        mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
        mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
        mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
        mavlink.MAVLINK_MSG_ID_ATTITUDE: 10.0,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
        mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    },
}

MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520

# type_mask bits of SET_ATTITUDE_TARGET and SET_POSITION_TARGET_LOCAL_NED
ATT_IGNORE_RATES = 0b0000_0111
ATT_IGNORE_THRUST = 0b0100_0000
ATT_IGNORE_ATTITUDE = 0b1000_0000
POS_IGNORE_POSITION = 0b0000_0000_0111
POS_IGNORE_VELOCITY = 0b0000_0011_1000
POS_IGNORE_YAW = 0b0100_0000_0000

SENSORS_PRESENT = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                   | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
                   | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                   | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_AHRS
                   | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                   | mavlink.MAV_SYS_STATUS_PREARM_CHECK)


@dataclass
class LinkStats:
    """What a link received: handled, and counted-and-dropped by reason."""

    rx_messages: int = 0
    rx_bad_frames: int = 0
    rx_truncated: int = 0
    rx_untrusted: int = 0
    rx_unsigned: int = 0        # signing on: a frame without a valid signature
    rx_not_for_us: int = 0
    rx_malformed: int = 0
    rx_unhandled: int = 0
    commands: int = 0
    acks_sent: int = 0
    forwarded: int = 0
    tx_messages: int = 0
    by_type: dict[str, int] = field(default_factory=dict)


class _Link:
    """One MAVLink channel: its encoder (sequence numbers), streams and stats."""

    def __init__(self, name: str, kind: str) -> None:
        self.name = name
        self.encoder = mavlink.MAVLink(None, srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)
        self.interval_s = {mid: 1.0 / hz for mid, hz in DEFAULT_STREAMS_HZ[kind].items()}
        self.next_due_s: dict[int, float] = {mid: 0.0 for mid in self.interval_s}
        self.stats = LinkStats()
        self.outbox: list[bytes] = []
        self.stream_parser = _new_parser()       # serial links: frames span reads

    def send(self, msg: mavlink.MAVLink_message) -> None:
        self.outbox.append(msg.pack(self.encoder))
        self.stats.tx_messages += 1


class MavlinkAutopilot:
    """PX4-like MAVLink endpoint for a SimVehicle, over named links ('onboard', 'gcs')."""

    def __init__(self, vehicle: SimVehicle, links: dict[str, str],
                 signing_key: Optional[bytes] = None, signing_time_s: float = 0.0) -> None:
        """``links`` maps a link name to its kind ('onboard' or 'gcs'); with
        ``signing_key`` (PX4's MAV_SIGN_CFG) all is signed and only signed frames taken."""
        self.vehicle = vehicle
        self.links = {name: _Link(name, kind) for name, kind in links.items()}
        self.signing: Optional[mavlink.MAVLinkSigning] = None
        if signing_key is not None:
            stamp = int(max(signing_time_s - 1420070400.0, 0.0) * 1e5)
            self.signing = mavlink.MAVLinkSigning()      # pymavlink's own checks, as PX4's
            self.signing.secret_key, self.signing.timestamp = signing_key, stamp
            self.signing.allow_unsigned_callback = lambda _mav, _msg_id: True
            for link_id, link in enumerate(self.links.values()):
                link.encoder.signing.secret_key = signing_key
                link.encoder.signing.timestamp = stamp
                link.encoder.signing.link_id = link_id
                link.encoder.signing.sign_outgoing = True
                link.stream_parser.signing = self.signing
        self.trusted = set(vehicle.config.autopilot.trusted_sysids)
        lat, lon, alt = vehicle.config.autopilot.home_lat_lon_alt
        self._home = (lat, lon, alt)
        self._home_W = np.array(vehicle.world.start_W_m, float)
        self._handlers: dict[str, Callable[[_Link, mavlink.MAVLink_message, float], None]] = {
            "COMMAND_LONG": self._on_command,
            "COMMAND_INT": self._on_command,
            "SET_ATTITUDE_TARGET": self._on_attitude_target,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_position_target,
            "TIMESYNC": self._on_timesync,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
        }
        self._encode = self._encoders()
        self._passive = {"HEARTBEAT", "SYSTEM_TIME", "REQUEST_DATA_STREAM", "PING"}

    # ------------------------------------------------------------------ input
    def receive(self, link_name: str, data: bytes, t_s: float) -> None:
        """Handle one datagram received on a link at simulated time t_s."""
        link = self.links[link_name]
        # A MAVLink frame never spans UDP datagrams: parse each one afresh, so a torn
        # frame cannot swallow the next datagram's messages.
        parser = _new_parser()
        if self.signing is not None:
            parser.signing = self.signing
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some framing errors even when robust
            link.stats.rx_bad_frames += 1
            return
        if parser.buf_len() > 0:
            link.stats.rx_truncated += 1
        for msg in msgs:
            self._dispatch(link, msg, t_s)

    def receive_stream(self, link_name: str, data: bytes, t_s: float) -> None:
        """Handle bytes read from a serial link (frames may continue in the next read)."""
        link = self.links[link_name]
        try:
            msgs = link.stream_parser.parse_buffer(data) or []
        except Exception:
            link.stats.rx_bad_frames += 1
            link.stream_parser = _new_parser()
            if self.signing is not None:
                link.stream_parser.signing = self.signing
            return
        for msg in msgs:
            self._dispatch(link, msg, t_s)

    def _dispatch(self, link: _Link, msg: mavlink.MAVLink_message, t_s: float) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA" or kind.startswith("UNKNOWN_"):  # unknown ids carry no CRC check
            link.stats.rx_bad_frames += 1
            return
        if msg.get_srcSystem() not in self.trusted:
            link.stats.rx_untrusted += 1
            return
        if self.signing is not None and not msg.get_signed():
            link.stats.rx_unsigned += 1
            return
        link.stats.rx_messages += 1
        link.stats.by_type[kind] = link.stats.by_type.get(kind, 0) + 1
        if self._forward(link, msg):
            return
        handler = self._handlers.get(kind)
        if handler is None:
            if kind not in self._passive:
                link.stats.rx_unhandled += 1
            return
        try:
            handler(link, msg, t_s)
        except (ValueError, TypeError, OverflowError, IndexError) as exc:
            link.stats.rx_malformed += 1
            log.debug("dropped malformed %s: %s", kind, exc)

    def _forward(self, link: _Link, msg) -> bool:
        """PX4's MAV_x_FORWARD: pass on what is not addressed to the autopilot alone (a
        ground station's goal for the onboard computer, its heartbeats); returns True when
        the message was for another component only."""
        target_sys = getattr(msg, "target_system", 0)
        target_comp = getattr(msg, "target_component", 0)
        for_us_only = target_sys == SYSTEM_ID and target_comp == COMPONENT_ID
        if for_us_only or len(self.links) < 2:
            return False
        data = bytes(msg.get_msgbuf())
        for other in self.links.values():
            if other is not link:
                other.outbox.append(data)
                other.stats.forwarded += 1
        return target_sys not in (0, SYSTEM_ID) or target_comp not in (0, COMPONENT_ID)

    def _for_us(self, link: _Link, msg) -> bool:
        ok = msg.target_system in (0, SYSTEM_ID) and getattr(msg, "target_component", 0) in (
            0, COMPONENT_ID)
        if not ok:
            link.stats.rx_not_for_us += 1
        return ok

    def _on_command(self, link: _Link, msg, t_s: float) -> None:
        if not self._for_us(link, msg):
            return
        link.stats.commands += 1
        if msg.get_type() == "COMMAND_INT":
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        else:
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                      msg.param7)
        cmd = msg.command
        requested = None  # a message asked for, sent after the ACK as PX4 does
        try:
            if cmd == MAV_CMD_SET_MESSAGE_INTERVAL:
                result = self._set_interval(link, int(params[0]), params[1], t_s)
            elif cmd in (MAV_CMD_REQUEST_MESSAGE, MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
                msg_id = int(params[0]) if cmd == MAV_CMD_REQUEST_MESSAGE else \
                    mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
                requested = self._encode.get(msg_id)
                result = MAV_RESULT_UNSUPPORTED if requested is None else MAV_RESULT_ACCEPTED
            else:
                result = self.vehicle.command(cmd, params)
        except (ValueError, OverflowError) as exc:  # e.g. a NaN message id
            link.stats.rx_malformed += 1
            log.debug("command %d with bad parameters: %s", cmd, exc)
            result = MAV_RESULT_DENIED
        link.send(link.encoder.command_ack_encode(cmd, result, 255, 0, msg.get_srcSystem(),
                                                  msg.get_srcComponent()))
        link.stats.acks_sent += 1
        if requested is not None:
            link.send(requested(link, t_s))

    def _set_interval(self, link: _Link, msg_id: int, interval_us: float, t_s: float) -> int:
        if msg_id not in self._encode:
            return MAV_RESULT_UNSUPPORTED
        if not math.isfinite(interval_us):
            return MAV_RESULT_DENIED           # NaN would stop the stream for good
        if interval_us < 0:
            link.interval_s.pop(msg_id, None)
        elif interval_us == 0:
            kind_defaults = DEFAULT_STREAMS_HZ["onboard"]
            if msg_id in kind_defaults:
                link.interval_s[msg_id] = 1.0 / kind_defaults[msg_id]
        else:
            link.interval_s[msg_id] = max(interval_us * 1e-6, 0.002)
        link.next_due_s[msg_id] = t_s
        return MAV_RESULT_ACCEPTED

    def _on_attitude_target(self, link: _Link, msg, t_s: float) -> None:
        if not self._for_us(link, msg):
            return
        mask = msg.type_mask
        use_att = not mask & ATT_IGNORE_ATTITUDE
        use_rates = (mask & ATT_IGNORE_RATES) != ATT_IGNORE_RATES
        if not (use_att or use_rates) or mask & ATT_IGNORE_THRUST:
            raise ValueError("attitude target with neither attitude nor rates, or no thrust")
        q = np.asarray(msg.q, float)
        rates = np.array([msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate], float)
        thrust = float(msg.thrust)
        if not (math.isfinite(thrust) and -1e-6 <= thrust <= 1.0 + 1e-6):
            raise ValueError(f"thrust {thrust} outside 0..1")
        if use_att and not (np.all(np.isfinite(q)) and abs(np.linalg.norm(q) - 1.0) < 0.05):
            raise ValueError(f"attitude {q} is not a unit quaternion")
        if not use_att and not np.all(np.isfinite(rates)):
            raise ValueError("non-finite body rates")
        q_enu = frames.q_ned_frd_to_enu_flu(q) if use_att else self.vehicle.q_WB
        self.vehicle.set_attitude_target(
            q_enu, thrust, None if use_att else frames.frd_to_flu(rates))

    def _on_position_target(self, link: _Link, msg, t_s: float) -> None:
        if not self._for_us(link, msg):
            return
        if msg.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
            raise ValueError(f"frame {msg.coordinate_frame} not supported")
        mask = msg.type_mask
        nan3 = np.full(3, math.nan)
        p = nan3 if mask & POS_IGNORE_POSITION else frames.ned_to_enu([msg.x, msg.y, msg.z])
        v = nan3 if mask & POS_IGNORE_VELOCITY else frames.ned_to_enu([msg.vx, msg.vy, msg.vz])
        yaw = math.nan if mask & POS_IGNORE_YAW else math.pi / 2 - msg.yaw
        if np.all(np.isnan(p)) and np.all(np.isnan(v)):
            raise ValueError("position target with neither position nor velocity")
        self.vehicle.set_position_target(p, v, yaw)

    # ------------------------------------------------------- the PARAM protocol
    def _params(self) -> dict[str, tuple[float, int]]:
        """PX4 parameters the SITL has, name -> (value, MAV_PARAM_TYPE), as PX4 reports
        them (enough for QGroundControl to finish its parameter load)."""
        a = self.vehicle.autopilot.settings
        real, int32 = mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_INT32
        return {"COM_OF_LOSS_T": (a.com_of_loss_t_s, real),
                "COM_DISARM_LAND": (a.disarm_after_land_s, real),
                "MIS_TAKEOFF_ALT": (a.takeoff_alt_m, real),
                "MPC_LAND_SPEED": (a.land_speed_mps, real),
                # PX4's hover thrust estimate: the SITL autopilot's own, off the airframe's
                # true one by autopilot.hover_thrust_error
                "MPC_THR_HOVER": (self.vehicle.autopilot.hover_thrust, real),
                "MAV_SIGN_CFG": (1.0 if self.signing is not None else 0.0, int32),
                "MAV_SYS_ID": (float(SYSTEM_ID), int32),
                "SYS_AUTOSTART": (10040.0, int32)}          # PX4 SIH quadrotor X

    _SETTABLE = {"COM_OF_LOSS_T": "com_of_loss_t_s", "COM_DISARM_LAND": "disarm_after_land_s",
                 "MIS_TAKEOFF_ALT": "takeoff_alt_m", "MPC_LAND_SPEED": "land_speed_mps"}

    def _param_value(self, link: _Link, name: str) -> None:
        params = self._params()
        value, kind = params[name]
        link.send(link.encoder.param_value_encode(name.encode(), float(value), kind,
                                                  len(params), list(params).index(name)))

    def _on_param_request_list(self, link: _Link, msg, t_s: float) -> None:
        if self._for_us(link, msg):
            for name in self._params():
                self._param_value(link, name)

    def _on_param_request_read(self, link: _Link, msg, t_s: float) -> None:
        if not self._for_us(link, msg):
            return
        params = self._params()
        name = _param_name(msg.param_id)
        if msg.param_index >= 0:
            if msg.param_index >= len(params):
                raise ValueError(f"no parameter index {msg.param_index}")
            name = list(params)[msg.param_index]
        if name not in params:
            raise ValueError(f"no parameter {name!r}")
        self._param_value(link, name)

    def _on_param_set(self, link: _Link, msg, t_s: float) -> None:
        """Set one of the settable parameters (a finite value in its setting's range); the
        answer is its PARAM_VALUE, the old value when the set is refused, as PX4 does."""
        if not self._for_us(link, msg):
            return
        name = _param_name(msg.param_id)
        if name not in self._params():
            raise ValueError(f"no parameter {name!r}")
        key = self._SETTABLE.get(name)
        value = float(msg.param_value)
        if key is not None and math.isfinite(value):
            ap = self.vehicle.autopilot
            meta = {f.name: f.metadata for f in dataclasses.fields(ap.settings)}[key]
            if meta.get("lo", -math.inf) <= value <= meta.get("hi", math.inf):
                ap.settings = dataclasses.replace(ap.settings, **{key: value})
        self._param_value(link, name)

    def _on_mission_request_list(self, link: _Link, msg, t_s: float) -> None:
        """An empty mission: the service flies goals, not missions."""
        if self._for_us(link, msg):
            link.send(link.encoder.mission_count_encode(msg.get_srcSystem(),
                                                        msg.get_srcComponent(), 0,
                                                        getattr(msg, "mission_type", 0)))

    def _on_timesync(self, link: _Link, msg, t_s: float) -> None:
        if msg.tc1 == 0:
            now_ns = int(t_s * 1e9)
            link.send(link.encoder.timesync_encode(now_ns, msg.ts1))

    # ----------------------------------------------------------------- output
    def poll(self, t_s: float) -> dict[str, list[bytes]]:
        """Everything due on each link at t_s: replies, status texts and streams."""
        events = list(self.vehicle.autopilot.events)
        self.vehicle.autopilot.events.clear()
        out = {}
        for name, link in self.links.items():
            for severity, text in events:
                link.send(link.encoder.statustext_encode(severity, text.encode()[:50]))
            for msg_id, interval in link.interval_s.items():
                due = link.next_due_s.get(msg_id, t_s)
                if t_s + 1e-9 >= due:
                    link.send(self._encode[msg_id](link, t_s))
                    # keep the rate without bursts after a stall
                    link.next_due_s[msg_id] = max(due + interval, t_s)
            out[name], link.outbox = link.outbox, []
        return out

    def _encoders(self) -> dict[int, Callable[[_Link, float], mavlink.MAVLink_message]]:
        return {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state,
            mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._attitude_quaternion,
            mavlink.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position,
            mavlink.MAVLINK_MSG_ID_ODOMETRY: self._odometry,
            mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: self._highres_imu,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
        }

    def _heartbeat(self, link: _Link, t_s: float):
        ap = self.vehicle.autopilot
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if ap.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if ap.mode is FlightMode.OFFBOARD:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        elif ap.mode is FlightMode.POSCTL:
            base |= (mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
                     | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED)
        else:
            base |= (mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
                     | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED)
        status = mavlink.MAV_STATE_ACTIVE if ap.armed else mavlink.MAV_STATE_STANDBY
        return link.encoder.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR,
                                             mavlink.MAV_AUTOPILOT_PX4, base, ap.custom_mode,
                                             status)

    def _sys_status(self, link: _Link, t_s: float):
        bat = self.vehicle.battery
        return link.encoder.sys_status_encode(
            SENSORS_PRESENT, SENSORS_PRESENT, SENSORS_PRESENT, 150,
            int(round(bat.voltage_V * 1e3)), int(round(bat.current_A * 100)),
            bat.remaining_pct, 0, 0, 0, 0, 0, 0)

    def _extended_sys_state(self, link: _Link, t_s: float):
        return link.encoder.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED,
                                                      self.vehicle.autopilot.landed_state)

    def _q_ned(self) -> np.ndarray:
        return frames.q_enu_flu_to_ned_frd(self.vehicle.q_WB)

    def _attitude_quaternion(self, link: _Link, t_s: float):
        w = frames.flu_to_frd(self.vehicle.w_B_radps)
        return link.encoder.attitude_quaternion_encode(_ms(t_s), *self._q_ned(), *w, [0, 0, 0, 0])

    def _attitude(self, link: _Link, t_s: float):
        roll, pitch, yaw = euler_zyx_from_quat(self._q_ned())
        w = frames.flu_to_frd(self.vehicle.w_B_radps)
        return link.encoder.attitude_encode(_ms(t_s), roll, pitch, yaw, *w)

    def _local_position(self, link: _Link, t_s: float):
        p = frames.enu_to_ned(self.vehicle.p_W_m)
        v = frames.enu_to_ned(self.vehicle.v_W_mps)
        return link.encoder.local_position_ned_encode(_ms(t_s), *p, *v)

    def _odometry(self, link: _Link, t_s: float):
        p = frames.enu_to_ned(self.vehicle.p_W_m)
        q = self._q_ned()
        v_frd = frames.flu_to_frd(quat_to_rotmat(self.vehicle.q_WB).T @ self.vehicle.v_W_mps)
        w = frames.flu_to_frd(self.vehicle.w_B_radps)
        cov = [math.nan] + [0.0] * 20
        return link.encoder.odometry_encode(
            _us(t_s), mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, *p, q, *v_frd, *w,
            cov, cov, 0, mavlink.MAV_ESTIMATOR_TYPE_VIO, 100)

    def _highres_imu(self, link: _Link, t_s: float):
        acc = frames.flu_to_frd(self.vehicle.specific_force_B())
        gyro = frames.flu_to_frd(self.vehicle.w_B_radps)
        alt = float(self.vehicle.p_W_m[2]) + self._home[2]
        pressure_hpa = 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588
        return link.encoder.highres_imu_encode(_us(t_s), *acc, *gyro, 0.2, 0.0, 0.4,
                                               pressure_hpa, 0.0, alt, 25.0, 0x1FFF)

    def _geodetic(self, p_W: np.ndarray) -> tuple[int, int, int]:
        lat0, lon0, alt0 = self._home
        lat = lat0 + math.degrees(p_W[1] / EARTH_RADIUS_M)
        lon = lon0 + math.degrees(p_W[0] / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
        return int(round(lat * 1e7)), int(round(lon * 1e7)), int(round((alt0 + p_W[2]) * 1e3))

    def _global_position(self, link: _Link, t_s: float):
        p = self.vehicle.p_W_m
        lat, lon, alt = self._geodetic(p)
        v = frames.enu_to_ned(self.vehicle.v_W_mps) * 100.0
        yaw_ned = euler_zyx_from_quat(self._q_ned())[2]
        hdg = int(round(math.degrees(yaw_ned) % 360.0 * 100)) % 36000
        rel = int(round((p[2] - self._home_W[2]) * 1e3))
        return link.encoder.global_position_int_encode(_ms(t_s), lat, lon, alt, rel,
                                                       *(int(round(c)) for c in v), hdg)

    def _home_position(self, link: _Link, t_s: float):
        lat, lon, alt = self._geodetic(self._home_W)
        x, y, z = frames.enu_to_ned(self._home_W)
        return link.encoder.home_position_encode(lat, lon, alt, x, y, z, [1, 0, 0, 0], 0, 0, 0,
                                                 _us(t_s))

    def _autopilot_version(self, link: _Link, t_s: float):
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)
        version = (1 << 24) | (15 << 16) | (0 << 8) | 255  # reports as PX4 v1.15.0 release
        return link.encoder.autopilot_version_encode(caps, version, version, 0, 1, [0] * 8,
                                                     [0] * 8, [0] * 8, 0x26AC, 0x11, 1)

    def stats(self) -> dict[str, LinkStats]:
        return {name: link.stats for name, link in self.links.items()}


def _new_parser() -> mavlink.MAVLink:
    parser = mavlink.MAVLink(None, srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)
    parser.robust_parsing = True
    return parser


def _param_name(raw) -> str:
    text = raw if isinstance(raw, str) else bytes(raw).decode("ascii", "replace")
    return text.rstrip("\x00")


def _ms(t_s: float) -> int:
    return int(t_s * 1e3) & 0xFFFFFFFF


def _us(t_s: float) -> int:
    return int(t_s * 1e6)

