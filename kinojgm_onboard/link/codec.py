"""The service's MAVLink codec, sans-IO: datagrams in, typed events out; setpoints in,
bytes out. Frames are converted here and only here (NED/FRD on the wire, ENU/FLU inside).

The service is system ``sysid`` (the vehicle's), component 191
(MAV_COMP_ID_ONBOARD_COMPUTER). Messages from systems or components other than the
configured flight controller are counted and dropped, as are bytes that do not parse.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Union

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from kinojgm_onboard import frames
from kinojgm_onboard.rotation import quat_to_rotmat

COMPONENT_ID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER   # 191
RATES_AND_THRUST = 0b1000_0000                          # type_mask: ignore the attitude


@dataclass(frozen=True)
class OdometryEvent:
    """The vehicle's state in the software's frames: x (13,) = p, v, q_WB, w_B (ENU/FLU)."""

    t_fc_s: float          # the flight controller's clock
    x: np.ndarray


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


Event = Union[OdometryEvent, HeartbeatEvent, CommandAckEvent, StatusTextEvent,
              LandedStateEvent]


@dataclass
class CodecStats:
    rx_messages: int = 0
    rx_bad: int = 0
    rx_foreign: int = 0
    rx_malformed: int = 0
    tx_messages: int = 0
    by_type: dict = field(default_factory=dict)


class MavlinkCodec:
    """Translate between one flight controller's MAVLink stream and typed events."""

    def __init__(self, fc_sysid: int = 1, fc_compid: int = 1) -> None:
        self.fc = (fc_sysid, fc_compid)
        self._enc = mavlink.MAVLink(None, srcSystem=fc_sysid, srcComponent=COMPONENT_ID)
        self.stats = CodecStats()

    # -------------------------------------------------------------- decode
    def decode(self, datagram: bytes) -> list[Event]:
        """The events in one datagram; nothing in it can raise."""
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        try:
            msgs = parser.parse_buffer(datagram) or []
        except Exception:  # pymavlink raises on some framing errors even when robust
            self.stats.rx_bad += 1
            return []
        events: list[Event] = []
        for msg in msgs:
            kind = msg.get_type()
            if kind == "BAD_DATA" or kind.startswith("UNKNOWN_"):
                self.stats.rx_bad += 1
                continue
            if (msg.get_srcSystem(), msg.get_srcComponent()) != self.fc:
                self.stats.rx_foreign += 1
                continue
            self.stats.rx_messages += 1
            self.stats.by_type[kind] = self.stats.by_type.get(kind, 0) + 1
            try:
                event = self._event(kind, msg)
            except (ValueError, TypeError, IndexError):
                self.stats.rx_malformed += 1
                continue
            if event is not None:
                events.append(event)
        return events

    def _event(self, kind: str, msg):
        if kind == "ODOMETRY":
            if msg.frame_id != mavlink.MAV_FRAME_LOCAL_NED or \
                    msg.child_frame_id != mavlink.MAV_FRAME_BODY_FRD:
                raise ValueError("odometry frames other than LOCAL_NED / BODY_FRD")
            q_ned = np.asarray(msg.q, float)
            values = [msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.rollspeed,
                      msg.pitchspeed, msg.yawspeed, *q_ned]
            if not all(math.isfinite(v) for v in values) or \
                    abs(np.linalg.norm(q_ned) - 1.0) > 0.05:
                raise ValueError("non-finite odometry or a non-unit quaternion")
            x = np.zeros(13)
            x[0:3] = frames.ned_to_enu([msg.x, msg.y, msg.z])
            x[6:10] = frames.q_ned_frd_to_enu_flu(q_ned)
            v_flu = frames.frd_to_flu([msg.vx, msg.vy, msg.vz])     # body-frame velocity
            x[3:6] = quat_to_rotmat(x[6:10]) @ v_flu
            x[10:13] = frames.frd_to_flu([msg.rollspeed, msg.pitchspeed, msg.yawspeed])
            return OdometryEvent(msg.time_usec * 1e-6, x)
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
        return None

    # -------------------------------------------------------------- encode
    def rates_setpoint(self, t_s: float, w_B_radps: np.ndarray, thrust: float) -> bytes:
        """SET_ATTITUDE_TARGET with body rates (FLU in, FRD out) and normalised thrust."""
        w = frames.flu_to_frd(np.asarray(w_B_radps, float))
        thrust = float(np.clip(thrust, 0.0, 1.0))
        msg = self._enc.set_attitude_target_encode(int(t_s * 1e3) & 0xFFFFFFFF, *self.fc,
                                                   RATES_AND_THRUST, [1.0, 0.0, 0.0, 0.0],
                                                   *w, thrust)
        self.stats.tx_messages += 1
        return msg.pack(self._enc)

    def command(self, command: int, *params: float) -> bytes:
        """A COMMAND_LONG to the flight controller."""
        p = list(params) + [0.0] * (7 - len(params))
        msg = self._enc.command_long_encode(*self.fc, command, 0, *p)
        self.stats.tx_messages += 1
        return msg.pack(self._enc)

    def heartbeat(self) -> bytes:
        """This component's HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER)."""
        msg = self._enc.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                         mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                         mavlink.MAV_STATE_ACTIVE)
        self.stats.tx_messages += 1
        return msg.pack(self._enc)
