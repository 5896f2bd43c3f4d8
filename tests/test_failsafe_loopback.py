"""Failsafes a real flight needs, over loopback with the SITL and the service as processes:
a receive link that dies one way, a pilot who takes the vehicle, an FC that refuses
OFFBOARD, a battery that runs down. Every wait is bounded."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from loopback_cases import OBSTACLES, PX4_HOLD, PX4_LAND, SEED, short_goal
from sitl.run import GroundStation, Loopback, free_port

PX4_POSCTL = 3 << 16


def ground_station(rig: Loopback) -> GroundStation:
    gs = GroundStation(rig.gcs_port, rig.signing_key)
    assert gs.pump(time.monotonic() + 10, lambda m: m.get_type() == "HEARTBEAT" and
                   m.get_srcComponent() == 191) is not None
    return gs


def flying(rig: Loopback) -> GroundStation:
    """A ground station whose goal has the vehicle flying a second past its take-off."""
    gs = ground_station(rig)
    gs.send_goal(np.array(short_goal()))
    wait_for(gs, lambda: gs.said("take-off done", 0.0), 20.0, "take-off")
    gs.pump(time.monotonic() + 1.0)
    return gs


def wait_for(gs: GroundStation, predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        gs.pump(time.monotonic() + 0.1)
        if predicate():
            return
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


class OneWayRelay:
    """UDP between the SITL's onboard link and the service; ``cut_down()`` drops what the
    flight controller sends (the service still reaches the FC)."""

    def __init__(self, service_port: int) -> None:
        self.port = free_port()
        self.fc_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.fc_side.bind(("127.0.0.1", self.port))
        self.service_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.service_side.bind(("127.0.0.1", 0))
        for s in (self.fc_side, self.service_side):
            s.settimeout(0.05)
        self.service = ("127.0.0.1", service_port)
        self.fc = None
        self.down = threading.Event()
        self.stop = threading.Event()
        self.threads = [threading.Thread(target=self._pump, args=(a,), daemon=True)
                        for a in (True, False)]
        for t in self.threads:
            t.start()

    def _pump(self, from_fc: bool) -> None:
        src = self.fc_side if from_fc else self.service_side
        while not self.stop.is_set():
            try:
                data, addr = src.recvfrom(65536)
            except socket.timeout:
                continue
            if from_fc:
                self.fc = addr
                if not self.down.is_set():
                    self.service_side.sendto(data, self.service)
            elif self.fc is not None:
                self.fc_side.sendto(data, self.fc)

    def cut_down(self) -> None:
        self.down.set()

    def close(self) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(1.0)
        self.fc_side.close()
        self.service_side.close()


def cut_one_way(workdir, after_the_cut) -> tuple[GroundStation, float, dict]:
    """A loop-back flight whose receive link a relay cuts a second after its take-off;
    after_the_cut(gs, t_cut) runs with the rig still up. Returns the ground station, the
    cut's time and the rig's stats. (docs/bench/failsafe/link_cut.py flies it N times.)"""
    rig = Loopback(workdir, SEED, OBSTACLES)
    relay = OneWayRelay(rig.onboard_port)
    rig.sitl_onboard_target = relay.port
    try:
        with rig:
            gs = flying(rig)
            t_cut = time.monotonic()
            relay.cut_down()
            after_the_cut(gs, t_cut)
        stats = rig.stop()
    finally:
        relay.close()
    return gs, t_cut, stats


def test_a_receive_link_that_dies_one_way_ends_landed_and_disarmed(tmp_path):
    """It used to stream the open-loop hover forever: PX4's offboard-loss failsafe never
    tripped, and a by-hand flight climbed to 7.5 m and was still airborne 60 s later. Then
    it waited for that failsafe, COM_OF_LOSS_T on the last setpoint flown open loop, and
    the climb on a hover thrust estimated high reached 2.9 m (a CI run: 6.7 m); now the
    FC is asked for HOLD, then LAND, over the half of the link that still works."""
    def after_the_cut(gs: GroundStation, t_cut: float) -> None:
        wait_for(gs, lambda: PX4_HOLD in gs.modes[-1:], 10.0, "HOLD")
        wait_for(gs, lambda: PX4_LAND in gs.modes, 15.0, "LAND")
        wait_for(gs, lambda: gs.landed_state == 1 and not gs.armed, 30.0,
                 "landed and disarmed")
        peak = max(p[2] for t, p in gs.track if t > t_cut)
        z_cut = [p[2] for t, p in gs.track if t <= t_cut][-1]
        assert peak < z_cut + 0.5, (z_cut, peak)
        # asked for, ahead of the FC's own failsafe on the last setpoint
        assert not any("offboard signal lost" in text for t, c, text in gs.texts
                       if c == 1 and t > t_cut)

    _, _, stats = cut_one_way(tmp_path, after_the_cut)
    texts = [t for _, t in stats["events"]]
    assert any("link lost" in t and "setpoints stopped" in t for t in texts)
    assert "request mode:hold" in texts and "request mode:land" in texts


def test_a_pilot_who_takes_posctl_keeps_the_vehicle(tmp_path):
    """Any mode the service did not ask for wins: no OFFBOARD, HOLD or LAND requested after,
    and a new goal is refused while the pilot flies."""
    rig = Loopback(tmp_path, SEED, OBSTACLES)
    with rig:
        gs = flying(rig)
        t_pilot = time.monotonic()
        gs.mav.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                     mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3, 0, 0, 0, 0, 0)
        wait_for(gs, lambda: gs.said("standing by", t_pilot), 5.0, "the service to stand by")
        gs.send_goal(np.array(short_goal()) + [0.0, 1.0, 0.0])
        wait_for(gs, lambda: gs.said("refused: the pilot flies", t_pilot), 5.0,
                 "the goal to be refused")
        gs.pump(time.monotonic() + 8.0)
        assert gs.modes[-1] == PX4_POSCTL and gs.armed
    stats = rig.stop()
    t_standby = next(ts for ts, t in stats["events"] if t.startswith("standing by"))
    late = [t for ts, t in stats["events"] if t.startswith("request") and ts > t_standby]
    assert not late, late


def test_a_flight_controller_that_refuses_offboard_is_asked_a_few_times_then_left(tmp_path):
    """It used to get 1190 OFFBOARD requests a minute."""
    rig = Loopback(tmp_path, SEED, OBSTACLES, sitl_args=["--refuse-mode", "offboard"])
    with rig:
        gs = ground_station(rig)
        gs.send_goal(np.array(short_goal()))
        wait_for(gs, lambda: gs.said("given up", 0.0), 30.0, "the service to give up")
        gs.pump(time.monotonic() + 3.0)
        assert not gs.armed
    stats = rig.stop()
    asked = [t for _, t in stats["events"] if t == "request mode:offboard"]
    assert len(asked) == 4                           # mission.request_attempts


def test_a_battery_that_runs_down_holds_then_lands(tmp_path):
    """SYS_STATUS used to be read and never acted on."""
    rig = Loopback(tmp_path, SEED, OBSTACLES, sitl_args=["--battery", "30", "150"])
    with rig:
        gs = ground_station(rig)
        gs.send_goal(np.array(short_goal()))
        wait_for(gs, lambda: gs.said("failsafe hold: battery low", 0.0), 40.0, "battery low")
        wait_for(gs, lambda: PX4_HOLD in gs.modes, 5.0, "HOLD")
        wait_for(gs, lambda: PX4_LAND in gs.modes, 20.0, "LAND")
        wait_for(gs, lambda: gs.landed_state == 1 and not gs.armed, 30.0, "landed and disarmed")
