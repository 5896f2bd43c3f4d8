"""The service's small parts: command retries, the force estimate, systemd notify, URLs."""

import socket

import numpy as np
import pytest

from kinojgm_onboard.config import EstimationSettings, VehicleParams
from kinojgm_onboard.estimation.force_observer import ForceObserver
from kinojgm_onboard.estimation.force_source import ForceSource
from kinojgm_onboard.link.commands import CommandTracker
from kinojgm_onboard.link.transport import parse_url
from kinojgm_onboard.service.notify import Notifier
from sitl.config import DisturbanceSettings, SensorSettings, SimConfig
from sitl.vehicle import SimVehicle


def test_commands_are_retried_until_acked_and_fail_when_retries_run_out():
    tr = CommandTracker(timeout_s=0.5, retries=2)
    assert tr.submit(0.0, 176, b"mode", "mode:offboard") == b"mode"
    assert tr.due(0.4) == []
    assert tr.due(0.6) == [b"mode"]                      # first retry
    tr.on_ack(176, 5)                                    # IN_PROGRESS: keep waiting
    assert tr.busy("mode:offboard")
    tr.on_ack(176, 0)
    (res,) = tr.drain()
    assert res.accepted and res.label == "mode:offboard" and not tr.pending
    tr.submit(1.0, 400, b"arm", "arm:True")
    assert tr.due(1.6) == [b"arm"] and tr.due(2.2) == [b"arm"]
    assert tr.due(2.8) == []                             # out of retries
    (res,) = tr.drain()
    assert not res.accepted and res.result == -1
    tr.on_ack(999, 0)                                    # an ack nobody asked for
    assert tr.drain() == []


def test_the_observer_recovers_the_wind_from_the_imu_and_the_commanded_thrust():
    """Hover in the stepping SITL under a [0, 2, 0] disturbance; feed the observer what the
    service would have: the IMU's specific force, the attitude, the commanded thrust."""
    sim = SimVehicle(SimConfig(disturbance=DisturbanceSettings(nominal_W_mps2=(0.0, 2.0, 0.0),
                                                               noise_sigma_mps2=0.0),
                               sensor=SensorSettings(enabled=False)))
    sim.hover_in_offboard(np.array([0.0, 0.0, 2.0]))
    obs = ForceObserver(VehicleParams(), EstimationSettings())
    hover = VehicleParams().hover_thrust
    for _ in range(60):                                  # 3 s at 20 Hz, level and still
        sim.xs[3:6] = 0.0
        sim.set_attitude_target(np.array([1.0, 0, 0, 0]), hover)
        sim.advance(sim.t_s + 0.05)
        e_f = obs.update(sim.t_s, sim.specific_force_B(), sim.q_WB, hover)
    # the vertical part is what the service's thrust model gets wrong about this airframe
    thrust_error = 9.81 * (hover / sim.physics.airframe.hover_thrust - 1.0)
    assert e_f == pytest.approx([0.0, 2.0, thrust_error], abs=0.3)


def test_an_external_estimate_is_used_while_fresh_then_the_observer_then_none():
    src = ForceSource(EstimationSettings(external_timeout_s=0.3))
    assert src.current(0.0)[1] == "none"
    src.observer(0.0, np.array([0.1, 0.0, 0.0]))
    src.external(0.1, np.array([0.0, 2.0, 0.0]), "vid-fusion")
    e_f, source = src.current(0.2)
    assert source == "external:vid-fusion" and e_f == pytest.approx([0, 2, 0])
    assert not src.external(0.25, np.array([np.nan, 0, 0]))          # refused, counted
    assert src.rejected == 1
    src.observer(0.5, np.array([0.0, 1.5, 0.0]))
    e_f, source = src.current(0.6)                                   # external is stale
    assert source == "observer" and e_f == pytest.approx([0, 1.5, 0])
    assert src.current(2.0)[1] == "none"


def test_notify_speaks_the_systemd_protocol_to_a_path_and_an_abstract_socket(tmp_path):
    path = str(tmp_path / "notify")
    for address, env in ((path, path), ("\0kinojgm-test-notify", "@kinojgm-test-notify")):
        server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        server.bind(address)
        server.settimeout(2.0)
        n = Notifier({"NOTIFY_SOCKET": env, "WATCHDOG_USEC": "3000000"})
        assert n.watchdog_s == 3.0
        assert n.notify("READY=1", "STATUS=link up")
        assert server.recv(256) == b"READY=1\nSTATUS=link up"
        n.close()
        server.close()
    assert not Notifier({}).enabled and not Notifier({}).notify("READY=1")


@pytest.mark.parametrize("url, kind", [("udpin:127.0.0.1:14540", "udpin"),
                                       ("udpout:10.0.0.2:14550", "udpout"),
                                       ("serial:/dev/ttyTHS0:921600", "serial")])
def test_link_urls_parse(url, kind):
    assert parse_url(url).kind == kind


@pytest.mark.parametrize("url", ["tcp:1.2.3.4:5", "udpin:host", "serial:/dev/ttyS0:123",
                                 "udpin:1.2.3.4:99999", "nonsense"])
def test_bad_link_urls_say_what_was_expected(url):
    with pytest.raises(ValueError, match="link url"):
        parse_url(url)


def test_absurd_odometry_is_refused_by_the_gate():
    """|p| up to 3e38 m, |v| > 100 m/s and a failed estimator used to be flown on."""
    from kinojgm_onboard.config import EstimationSettings, MappingSettings
    from kinojgm_onboard.estimation.odometry_gate import OdometryGate
    gate = OdometryGate(EstimationSettings(), MappingSettings())
    x = np.zeros(13)
    x[6], x[2] = 1.0, 1.0
    assert gate.check(x) == ""
    for field, value, why in ((slice(0, 1), 3e38, "outside the mission area"),
                              (slice(3, 4), 120.0, "speed"),
                              (slice(10, 11), 80.0, "body rates")):
        bad = x.copy()
        bad[field] = value
        assert gate.check(bad) == why
    assert gate.check(x, quality=-1) == "quality"
    assert gate.check(x, position_var_m2=4.0) == "covariance"
    assert gate.check(x, position_var_m2=float("nan")) == ""         # not reported
    assert sum(gate.refused.values()) == 5


def test_an_external_force_is_bounded_in_norm_and_slew():
    """e_f = [8, 8, 0] m/s^2 from any zenoh peer used to tilt the open-loop hover 50 deg."""
    from kinojgm_onboard.config import EstimationSettings
    from kinojgm_onboard.estimation.force_source import ForceSource
    s = EstimationSettings()
    src = ForceSource(s)
    src.external(0.0, np.array([8.0, 8.0, 0.0]))
    e_f, _ = src.current(0.0)
    assert np.linalg.norm(e_f) <= s.max_force_rate_mps3 * s.external_timeout_s + 1e-9
    for k in range(1, 40):
        src.external(0.05 * k, np.array([8.0, 8.0, 0.0]))
    e_f, _ = src.current(2.0)
    assert np.linalg.norm(e_f) == pytest.approx(s.max_force_mps2)
    assert src.limited > 0


def test_a_spoofed_heartbeat_from_another_port_cannot_redirect_the_setpoints():
    """The transport pins the flight controller's address: a datagram from elsewhere is
    counted and never parsed (it used to redirect the whole setpoint stream)."""
    import asyncio
    import socket

    from conftest import run
    from kinojgm_onboard.link.transport import LinkUrl, UdpTransport
    from pymavlink.dialects.v20 import common as mavlink

    async def body():
        transport = UdpTransport(LinkUrl("udpin", "127.0.0.1", 0))
        heard = []
        await transport.start(lambda data: heard.append(data) or True)
        port = transport.local_address[1]
        fc, spoof = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
        for s in (fc, spoof):
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
        enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        hb = enc.heartbeat_encode(2, 12, 0, 0, 3).pack(enc)
        fc.sendto(hb, ("127.0.0.1", port))
        for _ in range(100):
            await asyncio.sleep(0.01)
            if transport.remote is not None:
                break
        assert transport.remote == fc.getsockname()
        spoof.sendto(hb, ("127.0.0.1", port))
        await asyncio.sleep(0.1)
        assert transport.remote == fc.getsockname() and transport.foreign_datagrams == 1
        assert len(heard) == 1
        transport.send(b"setpoint")
        await asyncio.sleep(0.05)
        assert fc.recv(100) == b"setpoint"
        with pytest.raises(BlockingIOError):
            spoof.recv(100)
        transport.close()
        fc.close()
        spoof.close()

    run(body(), 10)


def _service_on_a_stub_link(core):
    """The service with this core, a real codec and a transport that keeps what it is
    sent; the vehicle hovering level at 1 m."""
    from kinojgm_onboard.config import ServiceConfig
    from kinojgm_onboard.link.codec import MavlinkCodec
    from kinojgm_onboard.service.app import OnboardService

    class Sent:
        is_stream, foreign_datagrams = False, 0

        def __init__(self):
            self.frames = []

        def send(self, data):
            self.frames.append(data)

    svc = OnboardService(ServiceConfig())
    svc.autonomy, svc.link.codec, svc.link.transport = core, MavlinkCodec(), Sent()
    svc.fc.x = np.zeros(13)
    svc.fc.x[6], svc.fc.x[2] = 1.0, 1.0
    return svc


async def _ticks(svc, n: int, period_s: float) -> bool:
    """Run the control loop for n odometry-driven ticks; True if it is still running."""
    import asyncio
    task = asyncio.create_task(svc._control_loop())
    for _ in range(n):                        # odometry keeps arriving
        svc.fc.t_odometry_s = svc.clock()
        svc._tick_due.set()
        await asyncio.sleep(period_s)
    alive = not task.done()
    task.cancel()
    svc._control_pool.shutdown(wait=True)
    return alive


def test_a_tick_that_misses_its_deadline_and_then_raises_does_not_end_the_control_loop(
        caplog):
    """The raise used to happen inside the TimeoutError handler and end the control task
    while the streamer went on."""
    import time
    from collections import deque
    from types import SimpleNamespace

    from conftest import run
    from kinojgm_onboard.service.supervisor import Control, Decision

    class LateThenRaises:
        state = SimpleNamespace(mpc=None, route=None, events=deque())
        mpc = SimpleNamespace(hover_thrust=0.5)
        calls = 0

        def routed(self, t_s, look_s):
            return False

        def control(self, *args, **kwargs):
            LateThenRaises.calls += 1
            time.sleep(0.06)                     # past the 40 ms deadline
            raise RuntimeError("a bug in the core")

        def prepare(self, *args):
            return False

        def hold(self, p):
            pass

    async def body():
        svc = _service_on_a_stub_link(LateThenRaises())
        svc.supervisor.update = lambda t, inp: Decision(Control.HOLD_POINT,
                                                        hold_W_m=np.array([0.0, 0.0, 1.0]))
        return await _ticks(svc, 10, 0.08), svc

    alive, svc = run(body(), 20)
    assert alive and LateThenRaises.calls >= 3
    logged = [r for r in caplog.records if r.getMessage() == "control tick failed"]
    assert len(logged) == 1 and logged[0].exc_info               # once, with its traceback
    assert svc.stats.tick_errors >= 3 and svc.stats.missed_deadlines >= 3
    assert svc.setpoint is not None and svc.setpoint.mpc_status.startswith("error")


def test_a_supervision_that_raises_keeps_the_setpoints_flowing_then_asks_for_hold(caplog):
    """The tick's inputs and the supervisor ran outside any try: one exception there ended
    the control task, and the service with it, with the vehicle in the air."""
    from collections import deque
    from types import SimpleNamespace

    from conftest import run
    from kinojgm_onboard.service.app import SUPERVISION_MAX_ERRORS
    from kinojgm_onboard.service.supervisor import Control

    class Core:
        state = SimpleNamespace(mpc=None, route=None, events=deque())
        mpc = SimpleNamespace(hover_thrust=0.5)

        def routed(self, t_s, look_s):
            raise RuntimeError("a bug in the supervisor's inputs")

    async def body():
        svc = _service_on_a_stub_link(Core())
        svc.control = Control.AUTONOMY                # flying when the bug strikes
        return await _ticks(svc, SUPERVISION_MAX_ERRORS + 3, 0.06), svc

    alive, svc = run(body(), 20)
    assert alive
    assert svc.stats.tick_errors >= SUPERVISION_MAX_ERRORS + 2
    assert svc.setpoint is not None and svc.setpoint.mpc_status == "level_hover"
    assert svc.stats.setpoints_sent >= SUPERVISION_MAX_ERRORS + 2     # one every tick
    texts = [t for _, t in svc.events]
    assert texts.count("request mode:hold") == 1                      # asked once
    logged = [r for r in caplog.records if r.getMessage() == "control tick's supervision failed"]
    assert len(logged) == 1 and logged[0].exc_info


def _fc_link_on_a_stub(settings, state, handlers, clock):
    """An FcLink whose transport keeps what it sends: (link, the datagrams sent)."""
    from kinojgm_onboard.config import MappingSettings
    from kinojgm_onboard.estimation.odometry_gate import OdometryGate
    from kinojgm_onboard.link.codec import MavlinkCodec
    from kinojgm_onboard.service.fc_link import FcLink

    link = FcLink(settings, state, OdometryGate(EstimationSettings(), MappingSettings()),
                  handlers, clock)
    sent = []
    link.codec = MavlinkCodec()
    link.transport = type("T", (), {"is_stream": False, "send": lambda self, d: sent.append(d),
                                    "foreign_datagrams": 0})()
    return link, sent


def test_the_fc_link_keeps_the_fc_state_and_hands_on_what_the_service_acts_on():
    from kinojgm_onboard.config import LinkSettings
    from kinojgm_onboard.service.fc_link import FcLinkHandlers, FcState
    from pymavlink.dialects.v20 import common as mavlink

    heard: dict = {"odometry": [], "events": [], "failed": []}
    handlers = FcLinkHandlers(heard["odometry"].append, lambda t, ev: None,
                              lambda p, src: None, lambda src: None, heard["events"].append,
                              heard["failed"].append)
    state, now = FcState(), [100.0]
    link, sent = _fc_link_on_a_stub(LinkSettings(command_retries=0, command_timeout_s=0.1),
                                    state, handlers, lambda: now[0])
    fc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)

    def odometry(x_ned):
        return fc.odometry_encode(1, 1, 12, *x_ned, [1.0, 0, 0, 0], 0, 0, 0, 0, 0, 0,
                                  [0.0] * 21, [0.0] * 21, 0, 0, 100).pack(fc)

    assert link.on_bytes(odometry([1.0, 2.0, -1.0]))
    assert state.x[0:3] == pytest.approx([2.0, 1.0, 1.0]) and heard["odometry"] == [100.0]
    link.on_bytes(odometry([3e38, 0.0, -1.0]))                 # absurd: refused, not kept
    assert state.x[1] == pytest.approx(1.0) and link.odometry_refused == 1
    link.on_bytes(fc.heartbeat_encode(2, 12, 128, 6 << 16, 4).pack(fc))
    assert state.mode == "offboard" and state.armed and link.link_up.is_set()
    link.send_requests([("mode", "hold")])
    assert sent and heard["events"] == ["request mode:hold"]
    now[0] += 1.0
    link.resend_due()                                          # no ack, no retries left
    assert heard["failed"] == [("mode", "hold")]
    # an accepted mode is the FC's mode at once, not at its next (1 Hz) HEARTBEAT: a
    # LAND's descent used to be streamed the hold's setpoints (0.9 thrust) until then
    link.send_requests([("mode", "land")])
    link.on_bytes(fc.command_ack_encode(mavlink.MAV_CMD_DO_SET_MODE,
                                        mavlink.MAV_RESULT_ACCEPTED).pack(fc))
    link.resend_due()
    assert state.mode == "land" and heard["failed"] == [("mode", "hold")]


def test_odometry_is_aged_from_its_own_stamp_through_timesync_within_bounds():
    """ODOMETRY.time_usec is the FC's boot clock; once TIMESYNC has the offset, the state's
    age counts the stream's and the link's latency (30 ms here), which receipt time hid.
    Up to MAX_LINK_LAG_S; a stamp that cannot be (2 s old: a rebooted FC; from the
    future) is not taken, and counted; nor is any while the offset came from a long
    round trip."""
    from kinojgm_onboard.config import LinkSettings
    from kinojgm_onboard.service.fc_link import MAX_LINK_LAG_S, FcLinkHandlers, FcState
    from pymavlink.dialects.v20 import common as mavlink

    ignore = (lambda *a: None)
    state, now = FcState(), [100.0]
    link, sent = _fc_link_on_a_stub(LinkSettings(), state, FcLinkHandlers(*([ignore] * 6)),
                                    lambda: now[0])
    fc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    boot_s = 90.0                                       # the FC booted at our t = 90 s

    def odometry_measured_at(t_s):
        return fc.odometry_encode(int(round((t_s - boot_s) * 1e6)), 1, 12, 0.0, 0.0, -1.0,
                                  [1.0, 0, 0, 0], 0, 0, 0, 0, 0, 0, [0.0] * 21, [0.0] * 21,
                                  0, 0, 100).pack(fc)

    link.on_bytes(odometry_measured_at(99.97))          # no offset yet: its receipt
    assert state.t_measured_s == 100.0
    # a 50 ms round trip: an offset unsure by 25 ms is not taken to age the state
    link.on_bytes(fc.timesync_encode(int(round((99.975 - boot_s) * 1e9)),
                                     int(round(99.95e9))).pack(fc))
    link.on_bytes(odometry_measured_at(99.97))
    assert link.timesync.synced and state.t_measured_s == 100.0
    # our request went out 2 ms ago; the FC read its clock half-way through the trip
    ts1 = int(round(99.998e9))
    link.on_bytes(fc.timesync_encode(int(round((99.999 - boot_s) * 1e9)), ts1).pack(fc))
    assert link.timesync.synced
    link.on_bytes(odometry_measured_at(99.97))
    assert state.t_measured_s == pytest.approx(99.97, abs=1e-6)
    assert state.t_odometry_s - state.t_measured_s == pytest.approx(0.03, abs=1e-6)
    link.on_bytes(odometry_measured_at(99.8))           # late, but could be: at most
    assert state.t_measured_s == pytest.approx(100.0 - MAX_LINK_LAG_S)
    assert link.odometry_stamps_refused == 0
    for t in (98.0, 100.5):                             # cannot be
        link.on_bytes(odometry_measured_at(t))
        assert state.t_measured_s == 100.0 and state.t_odometry_s == 100.0
    assert link.odometry_stamps_refused == 2


def test_a_parameter_is_read_from_the_fc_within_its_tries_or_given_up():
    """The hover thrust's first guess is read at link up, before READY=1: an FC that does
    not answer costs a bounded wait and gives None; one that answers (after other
    parameters) gives its value."""
    import asyncio
    import time

    from conftest import run
    from kinojgm_onboard.config import LinkSettings
    from kinojgm_onboard.service.fc_link import FcLinkHandlers, FcState
    from pymavlink.dialects.v20 import common as mavlink

    def ignore(*_):
        return None
    link, sent = _fc_link_on_a_stub(LinkSettings(), FcState(), FcLinkHandlers(*([ignore] * 6)),
                                    time.monotonic)
    fc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    parser = mavlink.MAVLink(None)

    def value(name: bytes, v: float) -> bytes:
        return fc.param_value_encode(name, v, mavlink.MAV_PARAM_TYPE_REAL32, 400, 0).pack(fc)

    async def body():
        t0 = time.monotonic()
        silent = await link.read_param("MPC_THR_HOVER", tries=2, wait_s=0.1)
        waited = time.monotonic() - t0
        asked = [parser.decode(bytearray(d)) for d in sent]
        loop = asyncio.get_running_loop()
        loop.call_later(0.02, link.on_bytes, value(b"MPC_LAND_SPEED", 0.7))
        loop.call_later(0.04, link.on_bytes, value(b"MPC_THR_HOVER", 0.43))
        answered = await link.read_param("MPC_THR_HOVER", tries=2, wait_s=1.0)
        return silent, waited, asked, answered

    silent, waited, asked, answered = run(body(), 10.0)
    assert silent is None and 0.2 <= waited < 1.0
    assert [m.get_type() for m in asked] == ["PARAM_REQUEST_READ"] * 2
    assert asked[0].param_id == "MPC_THR_HOVER" and asked[0].param_index == -1
    assert answered == pytest.approx(0.43)


def test_a_serial_device_that_goes_away_is_closed_and_retried_without_spinning():
    """A closed serial port used to spin the event loop at 100 % CPU (end of file keeps a
    descriptor readable) while the watchdog was still fed."""
    import asyncio
    import os
    import pty
    import time

    from conftest import run
    from kinojgm_onboard.link.transport import LinkUrl, SerialTransport

    async def body():
        master, slave = pty.openpty()
        device = os.ttyname(slave)
        os.close(slave)
        transport = SerialTransport(LinkUrl("serial", device=device, baud=921600))
        heard = []
        await transport.start(lambda data: heard.append(data) or True)
        os.write(master, b"hello")
        await asyncio.sleep(0.1)
        assert b"".join(heard) == b"hello" and transport.connected
        os.close(master)                              # the device goes away
        cpu0 = time.process_time()
        await asyncio.sleep(1.0)
        cpu = time.process_time() - cpu0
        assert not transport.connected and transport.reconnects == 0
        transport.send(b"dropped while away")         # no raise
        transport.close()
        return cpu

    assert run(body(), 10) < 0.3


def test_a_goal_inside_the_geofence_margin_is_refused_and_said():
    import dataclasses

    from kinojgm_onboard.config import FailsafeSettings, ServiceConfig
    from kinojgm_onboard.link.codec import MavlinkCodec
    from kinojgm_onboard.service.app import OnboardService

    cfg = dataclasses.replace(ServiceConfig(), failsafe=FailsafeSettings(geofence_margin_m=3.0))
    svc = OnboardService(cfg)
    sent = []
    svc.link.codec = MavlinkCodec()
    svc.link.transport = type("T", (), {"send": lambda self, d: sent.append(d)})()
    svc._on_goal(np.array([-18.5, 0.0, 1.0]), "test")        # 1.5 m from the area's edge
    assert svc.stats.goals_refused == 1 and svc.supervisor.goal_W_m is None
    assert any("inside the geofence margin" in t for _, t in svc.events) and sent
    svc._on_goal(np.array([0.0, 0.0, 1.0]), "test")
    assert svc.supervisor.goal_W_m is not None


@pytest.mark.parametrize("priority", [0, 10])
def test_the_control_thread_is_realtime_when_allowed_and_the_workers_yield_only_without(
        priority):
    """realtime.fifo_priority puts the control thread at SCHED_FIFO where the process may
    (root, CAP_SYS_NICE or LimitRTPRIO); the service reports what took. The search's
    thread runs below a normal control thread by niceness, and at the process's own nice
    value beside a realtime one (a worker preempted while it holds the GIL would stall
    the control path)."""
    import dataclasses
    import os
    import threading

    from kinojgm_onboard.config import RealtimeSettings, ServiceConfig
    from kinojgm_onboard.service.app import PLAN_NICENESS, OnboardService
    from kinojgm_onboard.service.realtime import is_realtime

    cfg = dataclasses.replace(ServiceConfig(), realtime=RealtimeSettings(fifo_priority=priority))
    svc = OnboardService(cfg)
    try:
        realtime = svc._control_pool.submit(is_realtime).result(5)
        assert realtime == svc.stats.realtime["control"]
        assert svc.report()["realtime"]["control"] == realtime
        if priority == 0:
            assert not realtime

        def nice() -> int:
            return os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
        offset = svc._plan_pool.submit(nice).result(5) - os.getpriority(os.PRIO_PROCESS, 0)
        assert offset == (0 if realtime else min(PLAN_NICENESS, 19 - os.nice(0)))
        assert not svc._plan_pool.submit(is_realtime).result(5)   # never the workers
    finally:
        for pool in (svc._control_pool, svc._plan_pool, svc._telemetry_pool, svc._gp_pool):
            pool.shutdown(wait=True)
