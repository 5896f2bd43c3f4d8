"""The service and the SITL as separate processes over real loopback MAVLink and zenoh.

Each test starts ``python -m sitl`` and ``kinojgm-onboard run`` (sitl/run.py's Loopback)
and talks to them as a ground station would: pymavlink or MAVSDK on the SITL's GCS link,
zenoh on the service's endpoint. Every wait is bounded.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import threading
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink
from pymavlink import mavutil

from conftest import run
from loopback_cases import (ARRIVAL_TIMEOUT_S, OBSTACLES, PX4_HOLD, PX4_LAND, SEED,
                            check_flight, flight_args, short_goal)
from sitl.run import GroundStation, Loopback, fly

def test_the_loopback_flight_over_a_serial_link(tmp_path):
    """Hardware-in-the-loop style: MAVLink over a pseudo-terminal UART at 921600 baud (the
    same flight over UDP is tests/test_loopback_run.py, through the script itself)."""
    summary = fly(flight_args(serial=True), SEED, tmp_path)
    assert summary["link"].startswith("serial")
    check_flight(summary)


def test_a_rotorpy_airframe_flies_through_the_forest_on_the_sensed_map_and_arrives_clean(
        tmp_path):
    """The service unchanged (the default config: the vehicle it is told is not this one)
    against RotorPy's PX4 SIH airframe (its own inertia, 2.5x the service's guess in
    roll, rotor aerodynamics, a slow PX4 rate loop): arrives, lands, touches nothing,
    never tips past 45 degrees."""
    summary = fly(flight_args(physics="rotorpy"), SEED, tmp_path)
    assert summary["physics"] == "rotorpy"
    check_flight(summary)
    assert summary["ground_contacts"] == 0 and summary["collisions"] == 0
    assert summary["max_tilt_deg"] <= 45.0


def service_ground_station(rig: Loopback) -> GroundStation:
    """A ground station on the SITL's GCS link that has heard the service's heartbeat."""
    gs = GroundStation(rig.gcs_port, rig.signing_key)
    assert gs.pump(time.monotonic() + 10, lambda m: m.get_type() == "HEARTBEAT" and
                   m.get_srcComponent() == 191) is not None
    return gs


def wait_for(predicate, timeout_s: float, what: str, pump=None) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pump is not None:
            pump(time.monotonic() + 0.1)
        else:
            time.sleep(0.05)
        if predicate():
            return
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def test_mavsdk_ground_station_sees_the_vehicle_arm_fly_and_land(tmp_path):
    """MAVSDK on the GCS link watches; the goal and the landing go in over zenoh, and an
    independent zenoh subscriber receives the service's telemetry."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    from kinojgm_onboard.telemetry.payloads import encode_goal
    from kinojgm_onboard.telemetry.zenoh_session import open_session

    async def body(rig: Loopback) -> dict:
        streams: dict[str, list] = {}
        session = open_session(connect=[rig.zenoh_endpoint], multicast=False,
                               credentials=rig.credentials("operator"))

        def on_sample(sample) -> None:
            name = str(sample.key_expr).split("/telemetry/", 1)[1]
            streams.setdefault(name, []).append(json.loads(bytes(sample.payload.to_bytes())))

        sub = session.declare_subscriber("kinojgm/uav1/telemetry/**", on_sample)
        mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        seen = {"armed": False, "in_air": False}
        try:
            await mavsdk.add_any_connection(f"udpin://127.0.0.1:{rig.gcs_port}")
            system = await mavsdk.first_autopilot(timeout_s=10.0)
            assert system is not None
            telemetry = TelemetryAsync(system)

            async def watch_armed():
                async for armed in telemetry.subscribe_armed():
                    seen["armed"] = seen["armed"] or armed
                    if seen["armed"] and not armed:
                        return

            async def watch_in_air():
                async for in_air in telemetry.subscribe_in_air():
                    seen["in_air"] = seen["in_air"] or in_air

            watchers = [asyncio.create_task(watch_armed()), asyncio.create_task(watch_in_air())]
            await asyncio.sleep(2.0)                # zenoh links up
            # malformed zenoh input is counted and dropped; the service flies on
            session.put("kinojgm/uav1/cmd/goal", b"{not json")
            session.put("kinojgm/uav1/sensing/points", b"KJPC\x01\x00 torn")
            session.put("kinojgm/uav1/estimation/force", b'{"t_s": 1, "e_f_W_mps2": [1]}')
            session.put("kinojgm/uav1/cmd/goal", encode_goal(short_goal()))
            deadline = time.monotonic() + ARRIVAL_TIMEOUT_S
            while time.monotonic() < deadline:
                states = streams.get("state", [])
                if states and states[-1]["phase"] == "arrived":
                    break
                await asyncio.sleep(0.2)
            assert streams["state"][-1]["phase"] == "arrived"
            assert seen["armed"] and seen["in_air"]
            session.put("kinojgm/uav1/cmd/land", b"{}")
            await asyncio.wait_for(watchers[0], 30.0)   # disarmed after landing
            watchers[1].cancel()
            return streams
        finally:
            sub.undeclare()
            session.close()
            mavsdk.destroy()

    # the estimator learns from vehicle:'s guess here, not from the FC's own estimate
    with Loopback(tmp_path, SEED, OBSTACLES,
                  service_settings={"estimation": {"hover_thrust_from_fc": False}}) as rig:
        streams = run(body(rig), ARRIVAL_TIMEOUT_S + 60.0)
    # the flight mapped the forest from depth clouds as it flew: its replay is bit-for-bit
    # too (the clouds are fused on the planning thread, in the journal's order)
    from kinojgm_onboard.recording.replay import replay
    report = replay(json.loads(rig.stats_file.read_text())["recording"]["files"])
    assert report.bit_for_bit, str(report.summary())
    for name in ("state", "force", "mpc", "gp", "route/global", "corridor", "route/committed",
                 "timing", "health"):
        assert streams.get(name), f"no telemetry on {name}"
    assert streams["force"][-1]["source"].startswith("external")   # the SITL's estimate
    assert len(streams["mpc"][-1]["pred_p_W_m"]) == 21
    failsafes = sorted({(s["failsafe"], str(s["cause"])) for s in streams["state"]
                        if s["failsafe"] != "none"})
    assert not failsafes, failsafes                      # (which failsafe, and why)
    # the malformed goal is counted; the operator's cloud and force never reach the
    # service at all (zenoh access control: only the 'sensors' user may send those)
    assert streams["health"][-1]["zenoh_dropped"] >= 1
    assert streams["health"][-1]["solver"] == "compiled"          # built before READY
    # the thrust scale, learnt in flight: the config's airframe says 0.49, the SITL's
    # vehicle (its own rotors, not the MPC's model) hovers at 0.454
    from sitl.config import SimConfig
    from kinojgm_onboard.config import ServiceConfig
    true_hover, told = SimConfig().vehicle.hover_thrust, ServiceConfig().vehicle.hover_thrust
    learnt = streams["health"][-1]["hover_thrust"]
    assert abs(learnt - true_hover) < 0.015 and abs(learnt - true_hover) < abs(told - true_hover)


def test_without_zenoh_the_service_flies_on_a_prior_map(tmp_path):
    """zenoh off (no clouds, no force estimate, no telemetry): the forest comes from a
    prior map file and e_f from the built-in observer; the flight still reaches its goal,
    given in latitude and longitude as QGroundControl's "Go to location" gives it."""
    rig = Loopback(tmp_path, SEED, OBSTACLES, prior_map=True,
                   service_settings={"zenoh": {"enabled": False}})
    with rig:
        gs = service_ground_station(rig)
        assert gs.send_reposition(np.array(short_goal())) == mavlink.MAV_RESULT_ACCEPTED
        wait_for(lambda: gs.said("arrived", 0.0), ARRIVAL_TIMEOUT_S, "arrival", gs.pump)
        # where it arrived is the goal in the local frame: lat/lon went through HOME_POSITION
        assert np.linalg.norm(gs.track[-1][1] - np.array(short_goal())) < 0.5
    stats = rig.stop()
    assert any("zenoh off" in line for line in rig.service_lines)
    assert stats["force_source"] == "observer"         # still hovering at the goal
    # the first guess of the thrust scale is the FC's own (PX4's MPC_THR_HOVER), not the
    # config's 0.49: the SITL autopilot's estimate, a few percent off its airframe's
    from sitl.config import SimConfig
    sim = SimConfig()
    fc_hover = sim.vehicle.hover_thrust * (1.0 + sim.autopilot.hover_thrust_error)
    assert f"hover thrust: first guess {fc_hover:.3f} from the FC's MPC_THR_HOVER" in \
        [t for _, t in stats["events"]]
    check_recording(stats, tmp_path)


def check_recording(stats: dict, tmp_path) -> None:
    """The flight's MCAP recording: Foxglove's schemas on the expected channels, log times
    on the FC's clock (TIMESYNC: they line up with the FC's own ODOMETRY stamps), a replay
    of the core that gives bit-for-bit the setpoints sent, and a plot."""
    import base64

    from mcap.reader import make_reader

    from kinojgm_onboard.recording.plot import plot_flight
    from kinojgm_onboard.recording.recorder import iter_json, read_metadata
    from kinojgm_onboard.recording.replay import replay

    rec = stats["recording"]
    assert rec["errors"] == 0 and rec["dropped"] == 0 and rec["time_base"] == "fc_boot"
    files = rec["files"]
    with open(files[0], "rb") as f:
        summary = make_reader(f).get_summary()
    schemas = {ch.topic: summary.schemas[ch.schema_id].name if ch.schema_id else None
               for ch in summary.channels.values()}
    counts = summary.statistics.channel_message_counts
    assert {t: schemas[t] for t in ("/tf", "/pose", "/scene/routes", "/scene/corridor",
                                    "/scene/map", "/log")} == {
        "/tf": "foxglove.FrameTransform", "/pose": "foxglove.PoseInFrame",
        "/scene/routes": "foxglove.SceneUpdate", "/scene/corridor": "foxglove.SceneUpdate",
        "/scene/map": "foxglove.SceneUpdate", "/log": "foxglove.Log"}
    for topic in ("/kinojgm/core", "/kinojgm/setpoint", "/mavlink/in", "/mavlink/out",
                  "/kinojgm/telemetry/state", "/kinojgm/telemetry/route/committed"):
        assert topic in schemas, topic
    by_topic = {ch.topic: counts.get(cid, 0) for cid, ch in summary.channels.items()}
    assert by_topic["/kinojgm/setpoint"] > 50 and by_topic["/tf"] == by_topic["/kinojgm/setpoint"]
    assert read_metadata(files[0])["time_base"] == "fc_boot"
    # each ODOMETRY frame's log time (when the service received it, on the FC's clock)
    # is its own FC time stamp plus the link's delay: a few ms, never before it
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    lags = [t_ns * 1e-3 - msg.time_usec for _, t_ns, e in iter_json(files[0], ["/mavlink/in"])
            for msg in parser.parse_buffer(base64.b64decode(e["b64"])) or []
            if msg.get_type() == "ODOMETRY"]
    assert len(lags) > 100
    assert -5e3 < np.median(lags) < 20e3, np.percentile(lags, [0, 50, 100])   # us
    report = replay(files)
    assert report.bit_for_bit, str(report.summary())
    assert report.ticks >= stats["ticks"] and report.searches >= 1   # (stats: a bit earlier)
    # a change the core must feel: the replay says where the setpoints part
    changed = replay(files, overrides={"mpc": {"max_rate_radps": [1.0, 1.0, 1.0]}})
    assert not changed.bit_for_bit and changed.first is not None
    png = plot_flight(files, tmp_path / "flight.png")
    assert png.stat().st_size > 20_000


def test_without_a_key_an_unsigned_goal_never_flies_the_vehicle(tmp_path):
    """The default config (no signing key, link.authority signed) over an unsigned link:
    one SET_POSITION_TARGET_LOCAL_NED from system 255 used to arm the vehicle and take
    off; now goals and LAND are refused and counted."""
    rig = Loopback(tmp_path, SEED, OBSTACLES, secure=False)
    with rig:
        gs = service_ground_station(rig)
        gs.send_goal(np.array(short_goal()))
        assert gs.command_service(mavlink.MAV_CMD_NAV_LAND, timeout_s=1.5) is None
        gs.pump(time.monotonic() + 3.0)
        assert not gs.armed
        assert not any(c == 191 and "goal" in text for _, c, text in gs.texts)
    stats = rig.stop()
    assert stats["codec"]["rx_unsigned"] >= 2
    assert any("goals and commands over MAVLink are refused" in ln for ln in rig.service_lines)


def test_unknown_systems_and_unsigned_commands_are_refused(tmp_path):
    """The shipped loop-back set-up: SITL, service and ground station share a key."""
    rig = Loopback(tmp_path, SEED, OBSTACLES)
    with rig:
        signed = service_ground_station(rig)
        signed.mav.close()
        # an unknown system, straight at the service's port: not the pinned FC address
        stranger = mavutil.mavlink_connection(f"udpout:127.0.0.1:{rig.onboard_port}",
                                              source_system=77, source_component=190)
        stranger.mav.command_long_send(1, 191, mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0,
                                       0)
        gs = GroundStation(rig.gcs_port)                   # trusted id, but no key
        assert gs.pump(time.monotonic() + 10, lambda m: m.get_type() == "HEARTBEAT") is not None
        gs.send_goal(np.array(short_goal()))
        assert gs.command_service(mavlink.MAV_CMD_NAV_LAND, timeout_s=1.5) is None
        assert not gs.armed
        gs.mav.close()
        gs = GroundStation(rig.gcs_port, rig.signing_key)          # now with the key
        assert gs.pump(time.monotonic() + 10, lambda m: m.get_type() == "HEARTBEAT") is not None
        assert gs.command_service(mavlink.MAV_CMD_NAV_LAND) == mavlink.MAV_RESULT_ACCEPTED
        t_high = time.monotonic()            # above the planners' ceiling (config default)
        gs.send_goal(np.array(short_goal()) + [0.0, 0.0, 3.0])
        wait_for(lambda: gs.said("goal refused: above ceiling_m", t_high), 5.0,
                 "the goal above the ceiling to be refused", gs.pump)
        assert not gs.armed
        gs.send_goal(np.array(short_goal()))
        wait_for(lambda: gs.armed, 10.0, "the signed goal to arm the vehicle", gs.pump)
        stranger.close()
    stats = rig.stop()
    assert stats["link_foreign_datagrams"] >= 1             # the stranger, never parsed


def test_killing_the_service_mid_flight_hands_the_vehicle_to_the_offboard_failsafe(tmp_path):
    rig = Loopback(tmp_path, SEED, OBSTACLES)
    with rig:
        gs = service_ground_station(rig)
        pump = gs.pump
        gs.send_goal(np.array(short_goal()))
        wait_for(lambda: gs.track and gs.track[-1][1][2] > 0.8 and gs.armed, 15.0,
                 "take-off", pump)
        rig.service.kill()                                   # no goodbye, no setpoints
        rig.service.wait(5)
        wait_for(lambda: PX4_HOLD in gs.modes, 5.0, "the SITL's HOLD failsafe", pump)
        wait_for(lambda: PX4_LAND in gs.modes, 10.0, "LAND after HOLD", pump)
        wait_for(lambda: gs.landed_state == 1 and not gs.armed, 20.0, "landed and disarmed",
                 pump)
        assert any("offboard signal lost" in text for _, c, text in gs.texts if c == 1)


def test_stopping_the_service_in_flight_hands_the_vehicle_to_hold_first(tmp_path):
    """systemctl stop (SIGTERM) while flying: HOLD is asked for while setpoints still flow,
    so the flight controller never sees the offboard stream die under it."""
    rig = Loopback(tmp_path, SEED, OBSTACLES)
    with rig:
        gs = service_ground_station(rig)
        gs.send_goal(np.array(short_goal()))
        wait_for(lambda: gs.said("take-off done", 0.0), 15.0, "take-off", gs.pump)
        t_stop = time.monotonic()
        rig.service.send_signal(signal.SIGTERM)
        assert rig.service.wait(10) == 0
        wait_for(lambda: PX4_HOLD in gs.modes, 3.0, "HOLD", gs.pump)
        assert gs.said("handing the vehicle", t_stop)
        assert not any("offboard signal lost" in text for t, c, text in gs.texts
                       if c == 1 and t >= t_stop)


def test_stale_odometry_makes_the_service_hover_then_land_and_systemd_hears_it(tmp_path):
    sock_path = str(tmp_path / "notify.sock")
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(sock_path)
    notify.settimeout(0.2)
    heard: list[str] = []
    stop = threading.Event()

    def listen() -> None:
        while not stop.is_set():
            try:
                heard.extend(notify.recv(4096).decode().split("\n"))
            except socket.timeout:
                pass

    listener = threading.Thread(target=listen, daemon=True)
    listener.start()
    env = dict(os.environ, NOTIFY_SOCKET=sock_path, WATCHDOG_USEC="2000000")
    rig = Loopback(tmp_path, SEED, OBSTACLES, env=env)
    try:
        with rig:
            gs = service_ground_station(rig)
            # READY=1 follows the stream requests, which may outlast the first heartbeat
            wait_for(lambda: "READY=1" in heard, 10.0, "READY=1")
            gs.send_goal(np.array(short_goal()))
            wait_for(lambda: gs.said("take-off done", 0.0), 15.0, "take-off", gs.pump)
            assert "WATCHDOG=1" in heard
            # the flight controller's estimator output stops reaching the service: turn
            # off ODOMETRY and LOCAL_POSITION_NED on the onboard link the service uses
            fault = mavutil.mavlink_connection(f"udpout:127.0.0.1:{rig.sitl_onboard_port}",
                                               source_system=255, source_component=190)
            fault.setup_signing(rig.signing_key, sign_outgoing=True)
            for msg_id in (mavlink.MAVLINK_MSG_ID_ODOMETRY,
                           mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
                fault.mav.command_long_send(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                            msg_id, -1, 0, 0, 0, 0, 0)
            wait_for(lambda: gs.said("failsafe hover: stale odometry", 0.0), 5.0,
                     "the hover failsafe", gs.pump)
            wait_for(lambda: gs.said("failsafe land", 0.0), 10.0, "escalation to land",
                     gs.pump)
            wait_for(lambda: gs.landed_state == 1 and not gs.armed, 25.0,
                     "landed and disarmed", gs.pump)
            fault.close()
        stats = rig.stop()
    finally:
        stop.set()
        listener.join(2)
        notify.close()
    texts = [t for _, t in stats["events"]]
    hover = next(i for i, t in enumerate(texts) if t.startswith("failsafe hover"))
    land = next(i for i, t in enumerate(texts) if t.startswith("failsafe land"))
    assert hover < land
    assert not any(t.startswith("failsafe hold") for t in texts[hover:land])


@pytest.mark.parametrize("text, where", [
    ("mpc:\n  horizon: twenty\n", "mpc.horizon"),
    ("link:\n  url: tcp:1.2.3.4\n  colour: red\n", "link.colour"),
])
def test_a_bad_config_exits_2_naming_the_key(tmp_path, text, where):
    import subprocess
    import sys
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    res = subprocess.run([sys.executable, "-m", "kinojgm_onboard.cli", "run", "--config",
                          str(bad)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    assert where in res.stderr


def test_a_config_the_service_cannot_fly_exits_2(tmp_path):
    import subprocess
    import sys
    cfg = tmp_path / "no_gp.yaml"
    cfg.write_text("link:\n  url: udpin:127.0.0.1:0\nzenoh:\n  enabled: false\n")
    res = subprocess.run([sys.executable, "-m", "kinojgm_onboard.cli", "run", "--config",
                          str(cfg)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    assert "gp_model_file" in res.stderr
    cfg.write_text("link:\n  url: serial/dev/ttyS0\nmpc:\n  model: nmpc\n"
                   "zenoh:\n  enabled: false\n")
    res = subprocess.run([sys.executable, "-m", "kinojgm_onboard.cli", "run", "--config",
                          str(cfg)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    assert "link url" in res.stderr


def test_a_supervised_task_that_dies_makes_the_service_exit_1_for_systemd(tmp_path):
    """The real `run` in its own process, with its setpoint streamer made to raise 1 s
    after start (the one fault injected): the service says which task ended and why,
    stops, and exits 1, so that systemd's Restart=on-failure restarts it."""
    import subprocess
    import sys
    cfg = tmp_path / "nmpc.yaml"
    cfg.write_text("link:\n  url: udpin:127.0.0.1:0\n  authority: allow_list\n"
                   "mpc:\n  model: nmpc\nzenoh:\n  enabled: false\n"
                   "realtime:\n  fifo_priority: 0\n"
                   f"recording:\n  dir: {tmp_path / 'recordings'}\n")
    stats = tmp_path / "stats.json"
    inject = (
        "import asyncio, sys\n"
        "from kinojgm_onboard import cli\n"
        "from kinojgm_onboard.service.app import OnboardService\n"
        "async def dies(self):\n"
        "    await asyncio.sleep(1.0)\n"
        "    raise RuntimeError('injected streamer fault')\n"
        "OnboardService._stream_loop = dies\n"
        "sys.exit(cli.main(sys.argv[1:]))\n")
    res = subprocess.run([sys.executable, "-c", inject, "run", "--config", str(cfg),
                          "--stats-json", str(stats)], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 1, res.stderr[-2000:]
    assert "kinojgm-streamer ended: RuntimeError('injected streamer fault')" in res.stderr
    assert json.loads(stats.read_text())["task_failures"] == 1
