"""The MAVLink session with the flight controller: one asyncio-side object around the
sans-IO codec, the byte transport and the command tracker.

It keeps :class:`FcState` (the flight controller as last heard) up to date, hands what
the rest of the service acts on to :class:`FcLinkHandlers` (a fresh state, an IMU
sample, a goal, a LAND, an event, a refused request), and sends: setpoints, mode and arm
requests with acks and retries, SET_MESSAGE_INTERVAL, HEARTBEAT at 1 Hz, STATUSTEXT.
Odometry that the plausibility gate refuses is counted and never reaches FcState.
"""

from __future__ import annotations

import asyncio
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from kinojgm_onboard.config import LinkSettings
from kinojgm_onboard.estimation.odometry_gate import OdometryGate
from kinojgm_onboard import frames
from kinojgm_onboard.link.codec import (CommandAckEvent, GcsCommandEvent, GlobalGoalEvent,
                                        GoalEvent, HeartbeatEvent, HomeEvent, ImuEvent,
                                        LandedStateEvent, MavlinkCodec, OdometryEvent,
                                        ParamValueEvent, StatusTextEvent,
                                        SysStatusEvent, SystemTimeEvent, TimesyncEvent,
                                        load_signing_key)
from kinojgm_onboard.link.commands import CommandTracker
from kinojgm_onboard.link.transport import open_transport
from kinojgm_onboard.recording.timesync import TimeSync

log = logging.getLogger("kinojgm")

# the odometry's time of measurement on the FC's clock (ODOMETRY.time_usec, through
# TIMESYNC) adds the FC's stream and the link's latency to its age, up to MAX_LINK_LAG_S
# (a state that old is stale anyway: mpc.max_state_age_s). A stamp more than
# IMPLAUSIBLE_LAG_S before receipt, or more than CLOCK_SLACK_S after it (a rebooted FC, a
# time not since boot) is not taken: the receipt time, and counted.
MAX_LINK_LAG_S = 0.1
IMPLAUSIBLE_LAG_S = 0.5
CLOCK_SLACK_S = 0.005        # the offset's own error: half an asymmetric round trip
MAX_SYNC_RTT_S = 0.02        # an offset from a longer round trip is unsure by half of it

MAV_LANDED_STATE_ON_GROUND = 1


@dataclass
class FcState:
    """The flight controller as last heard (event-loop thread only); times on the
    service's clock."""

    x: Optional[np.ndarray] = None          # (13,) p, v, q_WB, w_B (ENU/FLU)
    t_odometry_s: float = -np.inf           # when x arrived
    t_measured_s: float = -np.inf           # when x was measured (FcLink.measured_at)
    t_heartbeat_s: float = -np.inf
    t_message_s: float = -np.inf            # the newest message of any kind
    armed: bool = False
    mode: str = "other"                     # "offboard", "hold", "land" or "other"
    landed: bool = True
    battery: Optional[tuple[int, float]] = None     # (% remaining, volts)
    t_battery_s: float = -np.inf
    utc_minus_fc_boot_us: Optional[int] = None      # from SYSTEM_TIME, where the FC knows UTC
    home: Optional[HomeEvent] = None                # HOME_POSITION: goals in lat/lon need it
    params: dict = field(default_factory=dict)      # name -> value, as PARAM_VALUE said


@dataclass(frozen=True)
class FcLinkHandlers:
    """What the service does with what the link hears (all on the event-loop thread)."""

    odometry: Callable[[float], None]               # FcState.x was just updated at t
    imu: Callable[[float, ImuEvent], None]
    goal: Callable[[np.ndarray, str], bool]         # goal p (3,) ENU, its source: taken?
    land: Callable[[str], None]                     # a LAND from this source
    event: Callable[[str], None]                    # a line for the log and the events
    request_failed: Callable[[tuple], None]         # ("mode", name) / ("arm", bool)


class FcLink:
    """open() -> on_bytes from the transport; send / say / requests; close()."""

    def __init__(self, cfg: LinkSettings, state: FcState, gate: OdometryGate,
                 handlers: FcLinkHandlers, clock: Callable[[], float]) -> None:
        self.cfg = cfg
        self.state = state
        self.gate = gate
        self.on = handlers
        self.clock = clock
        self.tracker = CommandTracker(cfg.command_timeout_s, cfg.command_retries)
        self.codec: Optional[MavlinkCodec] = None
        self.transport = None
        self.link_up = asyncio.Event()
        self.odometry_refused = 0
        self.odometry_stamps_refused = 0         # stamps not taken (measured_at)
        self._interval_results: dict = {}
        self.timesync = TimeSync()               # the FC's boot clock (recordings' time base)
        # the recorder's tap: ("in" | "out", t_s, raw bytes) for every datagram / chunk
        self.tap: Optional[Callable[[str, float, bytes], None]] = None

    def measured_at(self, now: float, t_fc_s: float) -> float:
        """When odometry received at now (service clock) and stamped t_fc_s (the FC's boot
        clock) was measured, on the service's clock; now until TIMESYNC has an offset
        from a round trip of at most MAX_SYNC_RTT_S."""
        if not self.timesync.synced or self.timesync.rtt_s > MAX_SYNC_RTT_S:
            return now
        lag = now - self.timesync.local_s(int(round(t_fc_s * 1e9)))
        if not -CLOCK_SLACK_S <= lag <= IMPLAUSIBLE_LAG_S:
            self.odometry_stamps_refused += 1
            return now
        return now - min(max(lag, 0.0), MAX_LINK_LAG_S)

    async def open(self, config_dir: Path) -> None:
        cfg = self.cfg
        key = None
        if cfg.signing_key_file:
            p = Path(cfg.signing_key_file)
            key = load_signing_key(str(p if p.is_absolute() else config_dir / p))
        self.codec = MavlinkCodec(cfg.fc_sysid, cfg.fc_compid, cfg.gcs_sysids, cfg.autopilot,
                                  key, time.time(), cfg.authority)
        self._announce_authority()
        self.transport = open_transport(cfg.url, cfg.fc_address)
        await self.transport.start(self.on_bytes)

    def _announce_authority(self) -> None:
        """Say at every start who may command the vehicle (docs/service.md, threat model)."""
        cfg = self.cfg
        if cfg.signing_key_file:
            log.info("MAVLink signing on: every message taken must be signed with %s",
                     cfg.signing_key_file)
        elif cfg.authority == "allow_list":
            log.warning("UNAUTHENTICATED COMMANDS: link.authority is allow_list and there is no "
                        "signing key, so anyone on the link who claims system id %s can send "
                        "goals and LAND. Use signing (kinojgm-onboard keygen) where the "
                        "flight controller supports it.", "/".join(map(str, cfg.gcs_sysids)))
        else:
            log.warning("no link.signing_key_file: goals and commands over MAVLink are refused "
                        "(link.authority signed). Write a key with `kinojgm-onboard keygen`.")

    # ------------------------------------------------------------------ in
    def on_bytes(self, data: bytes) -> bool:
        """Handle received bytes; True when they carried the flight controller's messages."""
        now = self.clock()
        if self.tap is not None:
            self.tap("in", now, data)
        events = self.codec.feed(data) if self.transport.is_stream else self.codec.decode(data)
        st = self.state
        from_fc = False
        for ev in events:
            from_fc = from_fc or not isinstance(ev, (GoalEvent, GlobalGoalEvent,
                                                     GcsCommandEvent))
            if from_fc:
                st.t_message_s = now
            if isinstance(ev, OdometryEvent):
                if self.gate.check(ev.x, ev.quality, ev.position_var_m2):   # counts as none
                    self.odometry_refused += 1
                    continue
                st.x, st.t_odometry_s = ev.x, now
                st.t_measured_s = self.measured_at(now, ev.t_fc_s)
                self.on.odometry(now)
            elif isinstance(ev, ImuEvent):
                self.on.imu(now, ev)
            elif isinstance(ev, HeartbeatEvent):
                st.t_heartbeat_s, st.armed = now, ev.armed
                st.mode = next((m for m in ("offboard", "hold", "land")
                                if self.codec.is_mode(ev.custom_mode, m)), "other")
                self.link_up.set()
            elif isinstance(ev, SysStatusEvent):
                st.battery, st.t_battery_s = (ev.battery_remaining_pct, ev.voltage_V), now
            elif isinstance(ev, LandedStateEvent):
                st.landed = ev.landed_state == MAV_LANDED_STATE_ON_GROUND
            elif isinstance(ev, CommandAckEvent):
                self.tracker.on_ack(ev.command, ev.result)
            elif isinstance(ev, StatusTextEvent):
                self.on.event(f"FC: {ev.text}")
            elif isinstance(ev, TimesyncEvent):
                reply = self.timesync.on_timesync(now, ev.tc1_ns, ev.ts1_ns)
                if reply is not None:
                    self.send(self.codec.timesync(reply.tc1_ns, reply.ts1_ns))
            elif isinstance(ev, SystemTimeEvent):
                if ev.time_unix_us > 0:
                    st.utc_minus_fc_boot_us = ev.time_unix_us - ev.time_boot_us
            elif isinstance(ev, HomeEvent):
                st.home = ev
            elif isinstance(ev, ParamValueEvent):
                st.params[ev.name] = ev.value
            elif isinstance(ev, GoalEvent):
                self.on.goal(ev.p_W_m, f"MAVLink {ev.sysid}/{ev.compid}")
            elif isinstance(ev, GlobalGoalEvent):
                self._global_goal(ev)
            elif isinstance(ev, GcsCommandEvent):
                self._gcs_command(ev)
        return from_fc

    def ask_for_home(self) -> None:
        """HOME_POSITION once, now (PX4 sends it on change, and at the interval set)."""
        cmd, data = self.codec.request_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION)
        self.send(self.tracker.submit(self.clock(), cmd, data, "request:home"))

    def _global_goal(self, ev: GlobalGoalEvent) -> None:
        """A goal in lat/lon/alt: placed in the local frame through the FC's home (its
        HOME_POSITION), then taken like any goal; DO_REPOSITION gets its COMMAND_ACK."""
        home = self.state.home
        taken = False
        if home is None:
            self.on.event(f"goal from MAVLink {ev.sysid}/{ev.compid} in lat/lon")
            self.say("goal refused: no home position yet", 4)
            self.ask_for_home()                  # for the ground station's next try
        else:
            alt = ev.alt_m + (home.alt_m if ev.relative_alt else 0.0)
            p = home.p_W_m + frames.geodetic_offset_enu(ev.lat_deg, ev.lon_deg, alt,
                                                        home.lat_deg, home.lon_deg, home.alt_m)
            taken = bool(self.on.goal(p, f"MAVLink {ev.sysid}/{ev.compid}"))
        if ev.command is not None:
            self.send(self.codec.command_ack(ev.command, mavlink.MAV_RESULT_ACCEPTED if taken
                                             else mavlink.MAV_RESULT_DENIED, ev.sysid,
                                             ev.compid))

    def _gcs_command(self, ev: GcsCommandEvent) -> None:
        if ev.command == mavlink.MAV_CMD_NAV_LAND:
            self.on.land(f"MAVLink {ev.sysid}/{ev.compid}")
            result = mavlink.MAV_RESULT_ACCEPTED
        else:
            result = mavlink.MAV_RESULT_UNSUPPORTED
        self.send(self.codec.command_ack(ev.command, result, ev.sysid, ev.compid))

    # ----------------------------------------------------------------- out
    def send(self, data: bytes) -> None:
        if self.tap is not None:
            self.tap("out", self.clock(), data)
        self.transport.send(data)

    def say(self, text: str, severity: int = 6) -> None:
        """STATUSTEXT to the ground station (50 characters)."""
        self.send(self.codec.status_text(severity, f"kinojgm: {text}"[:50]))

    def send_requests(self, requests: list) -> None:
        now = self.clock()
        for kind, value in requests:
            label = f"{kind}:{value}"
            cmd, data = self.codec.set_mode(value) if kind == "mode" else \
                self.codec.arm(bool(value))
            self.send(self.tracker.submit(now, cmd, data, label))
            self.on.event(f"request {label}")

    def resend_due(self) -> None:
        for data in self.tracker.due(self.clock()):
            self.send(data)
        for result in self.tracker.drain():
            if result.label.startswith("interval:"):
                self._interval_results[result.label] = result
            if result.label.startswith("mode:") and result.accepted:
                # PX4 acknowledges a mode once in it; its HEARTBEAT says so up to 1 s later
                # (a LAND's descent streamed the hold's thrust until then)
                self.state.mode = result.label.split(":", 1)[1]
            if result.label.startswith(("mode:", "arm:")) and not result.accepted:
                kind, value = result.label.split(":")
                self.on.event(f"{result.label} failed (result {result.result})")
                self.on.request_failed((kind, value if kind == "mode" else value == "True"))

    async def request_streams(self) -> None:
        """Ask for what the service reads at the rates it needs, and turn off what it does
        not read (less to parse on the link's thread). Without ODOMETRY, the pair
        LOCAL_POSITION_NED + ATTITUDE_QUATERNION is asked for at the odometry rate."""
        cfg, M = self.cfg, mavlink
        ok = await self.interval(M.MAVLINK_MSG_ID_ODOMETRY, cfg.odometry_rate_hz)
        self.ask_for_home()                      # at once: a goal in lat/lon needs it
        pair_hz = 5.0 if ok else cfg.odometry_rate_hz
        if not ok:
            self.on.event("no ODOMETRY stream: using LOCAL_POSITION_NED + ATTITUDE_QUATERNION")
        for msg_id, hz in ((M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, pair_hz),
                           (M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, pair_hz),
                           (M.MAVLINK_MSG_ID_HIGHRES_IMU, cfg.imu_rate_hz),
                           (M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 2.0),
                           (M.MAVLINK_MSG_ID_HOME_POSITION, 0.2),     # goals in lat/lon
                           (M.MAVLINK_MSG_ID_HEARTBEAT, 2.0),
                           (M.MAVLINK_MSG_ID_ATTITUDE, None),
                           (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, None)):
            await self.interval(msg_id, hz)

    async def interval(self, msg_id: int, rate_hz: Optional[float]) -> bool:
        """SET_MESSAGE_INTERVAL (None: off), waiting for its ack; True when accepted."""
        cmd, data = self.codec.message_interval(msg_id, rate_hz)
        label = f"interval:{msg_id}"
        self.send(self.tracker.submit(self.clock(), cmd, data, label))
        for _ in range(80):                   # one pending command per id: one at a time
            if cmd not in self.tracker.pending:
                break
            self.resend_due()
            await asyncio.sleep(0.025)
        self.resend_due()
        result = self._interval_results.pop(label, None)
        return result is not None and result.accepted

    async def read_param(self, name: str, tries: int = 3, wait_s: float = 0.5
                         ) -> Optional[float]:
        """One of the flight controller's parameters (PARAM_REQUEST_READ, asked up to
        ``tries`` times ``wait_s`` apart), or None when it does not answer."""
        for _ in range(tries):
            self.state.params.pop(name, None)
            self.send(self.codec.param_request_read(name))
            deadline = self.clock() + wait_s
            while self.clock() < deadline:
                if name in self.state.params:
                    return self.state.params[name]
                await asyncio.sleep(0.02)
        return None

    async def heartbeat_loop(self) -> None:
        """HEARTBEAT at 1 Hz, with a TIMESYNC request (5 Hz until the first reply)."""
        n = 0
        while True:
            if n % 5 == 0:
                self.send(self.codec.heartbeat())
                self.resend_due()
            if n % 5 == 0 or not self.timesync.synced:
                self.send(self.codec.timesync(0, self.timesync.request(self.clock())))
            n += 1
            await asyncio.sleep(0.2)

    async def hand_over(self, timeout_s: float = 1.0) -> None:
        """Ask for HOLD while still streaming, so the vehicle is never without a controller."""
        cmd, data = self.codec.set_mode("hold")
        self.send(self.tracker.submit(self.clock(), cmd, data, "mode:hold"))
        deadline = self.clock() + timeout_s
        while self.clock() < deadline and self.state.mode != "hold":
            self.resend_due()
            await asyncio.sleep(0.02)

    @property
    def foreign_datagrams(self) -> int:
        return self.transport.foreign_datagrams if self.transport is not None else 0

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
