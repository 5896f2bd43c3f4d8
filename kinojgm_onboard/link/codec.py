"""The service's MAVLink codec, sans-IO: bytes in, typed events out; setpoints in, bytes
out. Frames are converted here and only here (NED/FRD on the wire, ENU/FLU inside).

The service is component 191 (MAV_COMP_ID_ONBOARD_COMPUTER) of the flight controller's
system. It takes telemetry only from the configured flight controller, and goals and
commands only from the configured ground-station system ids. Authority (docs/service.md, "Who may
command the vehicle"): with a signing key, every frame, the flight controller's too, must
carry a valid MAVLink 2 signature (link/signing.py); without one, goals and commands are
refused unless ``authority`` is ``allow_list``. Everything else, and every byte that does
not parse, is counted in :class:`CodecStats` and dropped; nothing raises.

``decode(datagram)`` parses one UDP datagram on its own (a frame never spans datagrams);
``feed(chunk)`` parses a byte stream (serial), where frames do span reads.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional, Union

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from kinojgm_onboard import frames
from kinojgm_onboard.link.signing import CheckedParser, SignatureCheck
from kinojgm_onboard.rotation import quat_to_rotmat

COMPONENT_ID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER   # 191
RATES_AND_THRUST = 0b1000_0000                          # type_mask: ignore the attitude
ATTITUDE_AND_THRUST = 0b0000_0111                       # type_mask: ignore the rates
POS_IGNORE_POSITION = 0b0000_0000_0111
# what a ground station may send this component (goals, LAND), authenticated as set up
GCS_MESSAGES = ("SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT",
                "COMMAND_LONG", "COMMAND_INT")
SIGNING_EPOCH_S = 1420070400.0                          # 2015-01-01, the signing clock's 0

# PX4 custom modes as (main, sub); ArduPilot Copter mode numbers
PX4_MODES = {"offboard": (6, 0), "hold": (4, 3), "land": (4, 6)}
ARDUPILOT_MODES = {"offboard": 20, "hold": 17, "land": 9}   # GUIDED_NOGPS, BRAKE, LAND
ATTITUDE_FRESH_S = 0.1    # LOCAL_POSITION_NED pairs with an ATTITUDE_QUATERNION this recent
ODOMETRY_PREFERRED_S = 0.5  # ... but only when no ODOMETRY came this recently


@dataclass(frozen=True)
class OdometryEvent:
    """The vehicle's state in the software's frames: x (13,) = p, v, q_WB, w_B (ENU/FLU)."""

    t_fc_s: float          # the flight controller's clock
    x: np.ndarray
    quality: int = 0       # ODOMETRY.quality: -1 failed, 0 unknown, 1..100 worst..best
    position_var_m2: float = float("nan")   # the largest of x, y, z variances (NaN: unknown)


@dataclass(frozen=True)
class ImuEvent:
    """Specific force f_B (3,) FLU (m/s^2, gravity not removed) and body rates (FLU)."""

    t_fc_s: float
    f_B_mps2: np.ndarray
    w_B_radps: np.ndarray


@dataclass(frozen=True)
class HeartbeatEvent:
    armed: bool
    custom_mode: int
    system_status: int


@dataclass(frozen=True)
class CommandAckEvent:
    command: int
    result: int


@dataclass(frozen=True)
class StatusTextEvent:
    severity: int
    text: str


@dataclass(frozen=True)
class LandedStateEvent:
    landed_state: int


@dataclass(frozen=True)
class SysStatusEvent:
    battery_remaining_pct: int
    voltage_V: float


@dataclass(frozen=True)
class TimesyncEvent:
    """A TIMESYNC from the flight controller: a request (tc1 0) or a reply to ours (ns)."""

    tc1_ns: int
    ts1_ns: int


@dataclass(frozen=True)
class SystemTimeEvent:
    """SYSTEM_TIME: the FC's UTC (0: unknown) at its boot time (both in us)."""

    time_unix_us: int
    time_boot_us: int


@dataclass(frozen=True)
class GoalEvent:
    """A goal position p (3,) ENU from a ground station (SET_POSITION_TARGET_LOCAL_NED)."""

    p_W_m: np.ndarray
    sysid: int
    compid: int


@dataclass(frozen=True)
class GlobalGoalEvent:
    """A goal in latitude, longitude and altitude from a ground station: MAV_CMD_DO_REPOSITION
    (COMMAND_INT, as QGroundControl's "Go to location" sends it; ``command`` set, to be
    acknowledged) or SET_POSITION_TARGET_GLOBAL_INT (``command`` None)."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    relative_alt: bool        # alt is above home (GLOBAL_RELATIVE_ALT), else above MSL
    sysid: int
    compid: int
    command: Optional[int] = None


@dataclass(frozen=True)
class HomeEvent:
    """HOME_POSITION: home in lat/lon/alt (AMSL) and where it is in the local frame (ENU)."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    p_W_m: np.ndarray


@dataclass(frozen=True)
class ParamValueEvent:
    """A PARAM_VALUE from the flight controller: one of its parameters."""

    name: str
    value: float


@dataclass(frozen=True)
class GcsCommandEvent:
    """A COMMAND_LONG addressed to this component by a ground station (answer it)."""

    command: int
    params: tuple
    sysid: int
    compid: int


Event = Union[OdometryEvent, ImuEvent, HeartbeatEvent, CommandAckEvent, StatusTextEvent,
              LandedStateEvent, SysStatusEvent, TimesyncEvent, SystemTimeEvent, HomeEvent,
              ParamValueEvent, GoalEvent, GlobalGoalEvent, GcsCommandEvent]

# the flight controller's own hover-thrust estimate (normalised 0..1), by autopilot: PX4's
# hover thrust estimator stores it in MPC_THR_HOVER, ArduPilot's MOT_HOVER_LEARN in
# MOT_THST_HOVER
HOVER_THRUST_PARAM = {"px4": "MPC_THR_HOVER", "ardupilot": "MOT_THST_HOVER"}


@dataclass
class CodecStats:
    rx_messages: int = 0
    rx_bad: int = 0          # did not parse (framing, CRC, unknown id, bad signature)
    rx_foreign: int = 0      # from a system / component we do not take that message from
    rx_unsigned: int = 0     # without a valid signature where one is needed
    rx_malformed: int = 0    # parsed, but its fields make no sense (NaN, bad frame, ...)
    tx_messages: int = 0
    by_type: dict = field(default_factory=dict)


def load_signing_key(path: str) -> bytes:
    """A 32-byte MAVLink 2 secret key from a file: raw bytes or 64 hex digits."""
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise ValueError(f"link.signing_key_file: cannot read {path}: {exc.strerror}") from exc
    text = data.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) == 32:
        return data
    raise ValueError(f"{path}: a signing key is 32 raw bytes or 64 hex digits")


class MavlinkCodec:
    """Translate between one flight controller's MAVLink stream and typed events."""

    def __init__(self, fc_sysid: int = 1, fc_compid: int = 1,
                 gcs_sysids: tuple[int, ...] = (255, 245), autopilot: str = "px4",
                 signing_key: Optional[bytes] = None, signing_time_s: float = 0.0,
                 authority: str = "signed") -> None:
        """``signing_time_s``: Unix time now, which starts the outgoing signing clock;
        ``authority``: 'signed' (goals and commands need a signature) or 'allow_list'
        (without a key, unsigned goals from ``gcs_sysids`` are taken)."""
        if autopilot not in ("px4", "ardupilot"):
            raise ValueError(f"autopilot {autopilot!r}: expected 'px4' or 'ardupilot'")
        if authority not in ("signed", "allow_list"):
            raise ValueError(f"authority {authority!r}: expected 'signed' or 'allow_list'")
        self.fc = (fc_sysid, fc_compid)
        self.gcs_sysids = frozenset(gcs_sysids)
        self.autopilot = autopilot
        self.authority = authority
        self.signing_key = signing_key
        self._enc = mavlink.MAVLink(None, srcSystem=fc_sysid, srcComponent=COMPONENT_ID)
        self._check: Optional[SignatureCheck] = None
        if signing_key is not None:
            stamp = int(max(signing_time_s - SIGNING_EPOCH_S, 0.0) * 1e5)
            self._check = SignatureCheck(signing_key, stamp)     # spans datagrams: replays
            self._enc.signing.secret_key = signing_key
            self._enc.signing.timestamp = stamp
            self._enc.signing.sign_outgoing = True
        self._stream = self._parser()
        self._attitude: Optional[tuple[float, np.ndarray, np.ndarray]] = None  # t, q, w
        self._t_odometry_fc = -np.inf
        self.stats = CodecStats()

    def _parser(self) -> mavlink.MAVLink:
        return CheckedParser(self._check)

    @property
    def takes_commands(self) -> bool:
        """Whether any goal or command can be accepted at all with this set-up."""
        return self.signing_key is not None or self.authority == "allow_list"

    # -------------------------------------------------------------- decode
    def decode(self, datagram: bytes) -> list[Event]:
        """The events in one datagram."""
        return self._events(self._parser(), datagram)

    def feed(self, chunk: bytes) -> list[Event]:
        """The events completed by one chunk of a byte stream."""
        return self._events(self._stream, chunk)

    def _events(self, parser: mavlink.MAVLink, data: bytes) -> list[Event]:
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some framing errors even when robust
            self.stats.rx_bad += 1
            if parser is self._stream:
                self._stream = self._parser()
            return []
        events: list[Event] = []
        for msg in msgs:
            event = self._message(msg)
            if event is not None:
                events.append(event)
        return events

    def _message(self, msg) -> Optional[Event]:
        kind = msg.get_type()
        if kind == "BAD_DATA" or kind.startswith("UNKNOWN_"):
            self.stats.rx_bad += 1
            return None
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        try:
            if src == self.fc:
                if self.signing_key is not None and not msg.get_signed():
                    self.stats.rx_unsigned += 1
                    return None
                event = self._telemetry(kind, msg)
            elif kind in GCS_MESSAGES:
                if src[0] not in self.gcs_sysids or not self._addressed_to_us(msg):
                    self.stats.rx_foreign += 1
                    return None
                if not msg.get_signed() and (self.signing_key is not None or
                                             self.authority != "allow_list"):
                    self.stats.rx_unsigned += 1
                    return None
                event = self._ground_station(kind, msg)
            else:
                self.stats.rx_foreign += 1
                return None
        except (ValueError, TypeError, IndexError, OverflowError):
            self.stats.rx_malformed += 1
            return None
        self.stats.rx_messages += 1
        self.stats.by_type[kind] = self.stats.by_type.get(kind, 0) + 1
        return event

    def _addressed_to_us(self, msg) -> bool:
        return msg.target_system == self.fc[0] and msg.target_component == COMPONENT_ID

    def _telemetry(self, kind: str, msg) -> Optional[Event]:
        if kind == "ODOMETRY":
            if msg.frame_id != mavlink.MAV_FRAME_LOCAL_NED or \
                    msg.child_frame_id != mavlink.MAV_FRAME_BODY_FRD:
                raise ValueError("odometry frames other than LOCAL_NED / BODY_FRD")
            q_ned = _unit_quaternion(msg.q)
            v_frd = _finite([msg.vx, msg.vy, msg.vz])
            x = np.zeros(13)
            x[0:3] = frames.ned_to_enu(_finite([msg.x, msg.y, msg.z]))
            x[6:10] = frames.q_ned_frd_to_enu_flu(q_ned)
            x[3:6] = quat_to_rotmat(x[6:10]) @ frames.frd_to_flu(v_frd)   # body -> world
            x[10:13] = frames.frd_to_flu(_finite([msg.rollspeed, msg.pitchspeed,
                                                  msg.yawspeed]))
            self._t_odometry_fc = msg.time_usec * 1e-6
            cov = np.asarray(msg.pose_covariance[0:21], float)   # upper triangle, row-major
            var = float(np.max(cov[[0, 6, 11]])) if np.all(np.isfinite(cov[[0, 6, 11]])) \
                else float("nan")
            return OdometryEvent(self._t_odometry_fc, x, int(getattr(msg, "quality", 0)), var)
        if kind == "ATTITUDE_QUATERNION":
            q = frames.q_ned_frd_to_enu_flu(_unit_quaternion([msg.q1, msg.q2, msg.q3, msg.q4]))
            w = frames.frd_to_flu(_finite([msg.rollspeed, msg.pitchspeed, msg.yawspeed]))
            self._attitude = (msg.time_boot_ms * 1e-3, q, w)
            return None
        if kind == "LOCAL_POSITION_NED":   # odometry for flight controllers without ODOMETRY
            t = msg.time_boot_ms * 1e-3
            if self._attitude is None or abs(t - self._attitude[0]) > ATTITUDE_FRESH_S or \
                    abs(t - self._t_odometry_fc) < ODOMETRY_PREFERRED_S:
                return None
            x = np.zeros(13)
            x[0:3] = frames.ned_to_enu(_finite([msg.x, msg.y, msg.z]))
            x[3:6] = frames.ned_to_enu(_finite([msg.vx, msg.vy, msg.vz]))
            x[6:10], x[10:13] = self._attitude[1], self._attitude[2]
            return OdometryEvent(t, x)
        if kind == "HIGHRES_IMU":
            return ImuEvent(msg.time_usec * 1e-6,
                            frames.frd_to_flu(_finite([msg.xacc, msg.yacc, msg.zacc])),
                            frames.frd_to_flu(_finite([msg.xgyro, msg.ygyro, msg.zgyro])))
        if kind == "HEARTBEAT":
            return HeartbeatEvent(bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED),
                                  int(msg.custom_mode), int(msg.system_status))
        if kind == "COMMAND_ACK":
            return CommandAckEvent(int(msg.command), int(msg.result))
        if kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode(
                "utf-8", "replace")
            return StatusTextEvent(int(msg.severity), text.rstrip("\x00"))
        if kind == "EXTENDED_SYS_STATE":
            return LandedStateEvent(int(msg.landed_state))
        if kind == "SYS_STATUS":
            return SysStatusEvent(int(msg.battery_remaining), msg.voltage_battery * 1e-3)
        if kind == "TIMESYNC":
            return TimesyncEvent(int(msg.tc1), int(msg.ts1))
        if kind == "SYSTEM_TIME":
            return SystemTimeEvent(int(msg.time_unix_usec), int(msg.time_boot_ms) * 1000)
        if kind == "HOME_POSITION":
            lat, lon, alt = _geodetic(msg.latitude, msg.longitude, msg.altitude * 1e-3)
            return HomeEvent(lat, lon, alt, frames.ned_to_enu(_finite([msg.x, msg.y, msg.z])))
        if kind == "PARAM_VALUE":
            name = msg.param_id if isinstance(msg.param_id, str) else bytes(
                msg.param_id).decode("ascii", "replace")
            return ParamValueEvent(name.rstrip("\x00"), float(_finite([msg.param_value])[0]))
        return None

    def _ground_station(self, kind: str, msg) -> Event:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            if msg.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED or \
                    msg.type_mask & POS_IGNORE_POSITION:
                raise ValueError("a goal is a LOCAL_NED position")
            return GoalEvent(frames.ned_to_enu(_finite([msg.x, msg.y, msg.z])), *src)
        if kind == "SET_POSITION_TARGET_GLOBAL_INT":
            if msg.type_mask & POS_IGNORE_POSITION:
                raise ValueError("a goal is a position")
            return GlobalGoalEvent(*_geodetic(msg.lat_int, msg.lon_int, msg.alt),
                                   _relative_alt(msg.coordinate_frame), *src)
        if kind == "COMMAND_INT":
            if msg.command != mavlink.MAV_CMD_DO_REPOSITION:
                return GcsCommandEvent(int(msg.command), (msg.param1, msg.param2, msg.param3,
                                                          msg.param4, msg.x, msg.y, msg.z),
                                       *src)
            return GlobalGoalEvent(*_geodetic(msg.x, msg.y, msg.z), _relative_alt(msg.frame),
                                   *src, command=int(msg.command))
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                  msg.param7)
        return GcsCommandEvent(int(msg.command), params, *src)

    def is_mode(self, custom_mode: int, mode: str) -> bool:
        """Whether a HEARTBEAT's custom_mode is the named mode (offboard, hold, land)."""
        if self.autopilot == "ardupilot":
            return custom_mode == ARDUPILOT_MODES[mode]
        main, sub = PX4_MODES[mode]
        got_main, got_sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        return got_main == main and (main != 4 or got_sub == sub)

    # -------------------------------------------------------------- encode
    def _pack(self, msg) -> bytes:
        self.stats.tx_messages += 1
        return msg.pack(self._enc)

    def setpoint(self, t_s: float, q_WB: np.ndarray, w_B_radps: np.ndarray,
                 thrust: float, attitude: bool = False) -> bytes:
        """SET_ATTITUDE_TARGET in the autopilot's convention: PX4 takes body rates and
        thrust (``attitude``: the attitude instead, e.g. a level hover); ArduPilot
        (GUIDED_NOGPS) the attitude, the rates as feed-forward, and thrust."""
        w = frames.flu_to_frd(np.asarray(w_B_radps, float))
        thrust = float(np.clip(thrust, 0.0, 1.0))
        q = [float(c) for c in frames.q_enu_flu_to_ned_frd(np.asarray(q_WB, float))]
        if self.autopilot == "px4":
            mask = ATTITUDE_AND_THRUST if attitude else RATES_AND_THRUST
            if not attitude:
                q = [1.0, 0.0, 0.0, 0.0]
        else:
            mask = ATTITUDE_AND_THRUST if attitude else 0
        return self._pack(self._enc.set_attitude_target_encode(
            int(t_s * 1e3) & 0xFFFFFFFF, *self.fc, mask, q, *w, thrust))

    def command(self, command: int, *params: float) -> bytes:
        """A COMMAND_LONG to the flight controller."""
        p = list(params) + [0.0] * (7 - len(params))
        return self._pack(self._enc.command_long_encode(*self.fc, command, 0, *p))

    def set_mode(self, mode: str) -> tuple[int, bytes]:
        """(command id, bytes) of the MAV_CMD_DO_SET_MODE that selects offboard/hold/land."""
        custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.autopilot == "ardupilot":
            return mavlink.MAV_CMD_DO_SET_MODE, self.command(
                mavlink.MAV_CMD_DO_SET_MODE, custom, ARDUPILOT_MODES[mode])
        main, sub = PX4_MODES[mode]
        return mavlink.MAV_CMD_DO_SET_MODE, self.command(mavlink.MAV_CMD_DO_SET_MODE, custom,
                                                         main, sub)

    def arm(self, arm: bool) -> tuple[int, bytes]:
        cmd = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
        return cmd, self.command(cmd, 1.0 if arm else 0.0)

    def request_message(self, msg_id: int) -> tuple[int, bytes]:
        """MAV_CMD_REQUEST_MESSAGE: the flight controller sends msg_id once, now."""
        cmd = mavlink.MAV_CMD_REQUEST_MESSAGE
        return cmd, self.command(cmd, msg_id)

    def param_request_read(self, name: str) -> bytes:
        """PARAM_REQUEST_READ of one of the flight controller's parameters, by name."""
        return self._pack(self._enc.param_request_read_encode(*self.fc, name.encode()[:16], -1))

    def message_interval(self, msg_id: int, rate_hz: Optional[float]) -> tuple[int, bytes]:
        """SET_MESSAGE_INTERVAL for a message at rate_hz, or off (None)."""
        cmd = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
        return cmd, self.command(cmd, msg_id, -1.0 if rate_hz is None else 1e6 / rate_hz)

    def command_ack(self, command: int, result: int, sysid: int, compid: int) -> bytes:
        return self._pack(self._enc.command_ack_encode(command, result, 255, 0, sysid, compid))

    def timesync(self, tc1_ns: int, ts1_ns: int) -> bytes:
        """TIMESYNC to the flight controller: a request (tc1 0) or a reply to its request."""
        return self._pack(self._enc.timesync_encode(tc1_ns, ts1_ns))

    def status_text(self, severity: int, text: str) -> bytes:
        return self._pack(self._enc.statustext_encode(severity, text.encode()[:50]))

    def heartbeat(self) -> bytes:
        """This component's HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER)."""
        return self._pack(self._enc.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                                     mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                     mavlink.MAV_STATE_ACTIVE))


def _geodetic(lat_e7: int, lon_e7: int, alt_m: float) -> tuple[float, float, float]:
    lat, lon, alt = lat_e7 * 1e-7, lon_e7 * 1e-7, float(alt_m)
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and math.isfinite(alt)):
        raise ValueError(f"no such place: {lat}, {lon}, {alt}")
    return lat, lon, alt


def _relative_alt(frame: int) -> bool:
    """Whether a global frame's altitude is above home; terrain frames are refused (the
    service has no terrain model)."""
    if frame in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT):
        return False
    if frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
        return True
    raise ValueError(f"goal frame {frame}: only GLOBAL and GLOBAL_RELATIVE_ALT")


def _finite(values) -> np.ndarray:
    arr = np.asarray(values, float)
    if not np.all(np.isfinite(arr)):
        raise ValueError("non-finite field")
    return arr


def _unit_quaternion(values) -> np.ndarray:
    q = _finite(values)
    if abs(np.linalg.norm(q) - 1.0) > 0.05:
        raise ValueError("not a unit quaternion")
    return q / np.linalg.norm(q)

