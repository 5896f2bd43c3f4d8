"""Real ground stations fly the service over loopback: MAVProxy (pip MAVProxy) run
headless as a subprocess, signed, and MAVSDK, each on the SITL's GCS link, send
QGroundControl's kind of goal (a DO_REPOSITION in latitude and longitude, to component
191) and LAND. Every wait is bounded."""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import time

import numpy as np

from loopback_cases import ARRIVAL_TIMEOUT_S, OBSTACLES, SEED, short_goal
from sitl.run import GroundStation, Loopback, free_port, lat_lon_of, ned_to_enu

PASSPHRASE = "kinojgm-loopback-test"


def mavproxy_command() -> list[str]:
    """MAVProxy is a test dependency (pyproject.toml's test extra): missing, the test fails."""
    exe = shutil.which("mavproxy.py")
    assert exe is not None, "MAVProxy is not installed: pip install -e '.[test]'"
    return [sys.executable, exe]


def test_mavproxy_flies_a_goal_in_lat_lon_and_lands_it(tmp_path):
    cmd = mavproxy_command()
    rig = Loopback(tmp_path, SEED, OBSTACLES)
    # MAVProxy's signing key is the SHA-256 of a passphrase: give the rig that key
    rig.signing_key = hashlib.sha256(PASSPHRASE.encode()).digest()
    rig.key_file.write_text(rig.signing_key.hex() + "\n")
    watch_port = free_port()
    log = open(tmp_path / "mavproxy.log", "w")
    with rig:
        proxy = subprocess.Popen(
            [*cmd, f"--master=udpin:127.0.0.1:{rig.gcs_port}",
             f"--out=udpout:127.0.0.1:{watch_port}", "--source-system=255",
             "--source-component=190", "--target-system=1",
             "--default-modules=signing,cmdlong,misc", "--state-basedir", str(tmp_path)],
            stdin=subprocess.PIPE, stdout=log, stderr=subprocess.STDOUT,
            text=True, cwd=tmp_path, env={**os.environ, "MAVLINK20": "1"})
        try:
            gs = GroundStation(watch_port, rig.signing_key)     # what MAVProxy passes on

            def say(line: str) -> None:
                proxy.stdin.write(line + "\n")
                proxy.stdin.flush()

            assert gs.pump(time.monotonic() + 30.0, lambda m: m.get_type() == "HEARTBEAT"
                           and m.get_srcComponent() == 1) is not None, "MAVProxy passed nothing on"
            say(f"signing key {PASSPHRASE}")
            home = gs.pump(time.monotonic() + 30.0, lambda m: m.get_type() == "HOME_POSITION")
            assert home is not None, "no HOME_POSITION through MAVProxy"
            assert gs.pump(time.monotonic() + 20.0, lambda m: m.get_type() == "HEARTBEAT"
                           and m.get_srcComponent() == 191) is not None
            goal = np.array(short_goal())
            lat, lon, up = lat_lon_of(goal, home.latitude * 1e-7, home.longitude * 1e-7,
                                      [home.x, home.y, home.z])
            say("set target_component 191")
            for attempt in range(3):       # DENIED (no home yet): a ground station retries
                say(f"command_int GLOBAL_RELATIVE_ALT_INT DO_REPOSITION 0 0 -1 0 0 0 "
                    f"{int(round(lat * 1e7))} {int(round(lon * 1e7))} {up:.3f}")
                ack = gs.pump(time.monotonic() + 10.0, lambda m: m.get_type() == "COMMAND_ACK"
                              and m.command == 192 and m.get_srcComponent() == 191)
                if ack is None or ack.result != 2:
                    break
                gs.pump(time.monotonic() + 1.0)
            assert ack is not None and ack.result == 0, ack
            deadline = time.monotonic() + ARRIVAL_TIMEOUT_S
            while time.monotonic() < deadline and not gs.said("arrived", 0.0):
                gs.pump(time.monotonic() + 0.2)
            assert gs.said("arrived", 0.0)
            assert np.linalg.norm(gs.track[-1][1] - goal) < 0.5
            say("long NAV_LAND")
            deadline = time.monotonic() + 40.0
            while time.monotonic() < deadline and not (gs.landed_state == 1 and not gs.armed):
                gs.pump(time.monotonic() + 0.2)
            assert gs.landed_state == 1 and not gs.armed
        finally:
            proxy.terminate()
            try:
                proxy.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                proxy.kill()
            log.close()
            print("--- MAVProxy ---", (tmp_path / "mavproxy.log").read_text()[-3000:], sep="\n")


def test_mavsdk_sends_a_goal_in_lat_lon_to_the_service_and_lands_it(tmp_path):
    """MAVSDK as the ground station. Its Action.goto_location addresses the autopilot
    (PX4 would fly there itself, and the service stand by), so the same DO_REPOSITION
    goes to component 191 through MAVSDK's MavlinkDirect; so does the LAND. MAVSDK's
    Python API has no MAVLink signing: this rig takes unsigned goals from the allowed
    system ids (link.authority allow_list), as a bench set-up would."""
    import asyncio
    import json

    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync, MavlinkMessage
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    from conftest import run

    # no zenoh credentials either, so no depth clouds: the forest comes from a prior map
    rig = Loopback(tmp_path, SEED, OBSTACLES, secure=False, prior_map=True,
                   service_settings={"link": {"authority": "allow_list"},
                                     "zenoh": {"enabled": False}})

    async def body() -> dict:
        mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            await mavsdk.add_any_connection(f"udpin://127.0.0.1:{rig.gcs_port}")
            system = await mavsdk.first_autopilot(timeout_s=10.0)
            assert system is not None
            direct, tel = MavlinkDirectAsync(system), TelemetryAsync(system)
            heard: dict[str, list] = {"HOME_POSITION": [], "COMMAND_ACK": [], "STATUSTEXT": []}

            async def listen(name: str) -> None:
                async for msg in direct.subscribe_message(name):
                    heard[name].append((msg.component_id, json.loads(msg.fields_json)))

            tasks = [asyncio.create_task(listen(n)) for n in heard]

            async def until(pred, timeout_s: float, what: str) -> None:
                deadline = time.monotonic() + timeout_s
                while not pred():
                    assert time.monotonic() < deadline, f"no {what} in {timeout_s} s"
                    await asyncio.sleep(0.1)

            await until(lambda: heard["HOME_POSITION"], 15.0, "HOME_POSITION")
            home = heard["HOME_POSITION"][-1][1]
            goal = np.array(short_goal())
            lat, lon, up = lat_lon_of(goal, home["latitude"] * 1e-7, home["longitude"] * 1e-7,
                                      [home["x"], home["y"], home["z"]])

            def command(name: str, **fields) -> MavlinkMessage:
                body = {"target_system": 1, "target_component": 191, "confirmation": 0,
                        "current": 0, "autocontinue": 0, **fields}
                return MavlinkMessage(message_name=name, system_id=0, component_id=0,
                                      target_system_id=1, target_component_id=191,
                                      fields_json=json.dumps(body))

            for attempt in range(3):       # DENIED (no home yet): a ground station retries
                heard["COMMAND_ACK"].clear()
                await direct.send_message(command(
                    "COMMAND_INT", frame=6, command=192, param1=-1.0, param2=0.0,
                    param3=0.0, param4=0.0, x=int(round(lat * 1e7)), y=int(round(lon * 1e7)),
                    z=float(up)))
                await until(lambda: any(c == 191 and m["command"] == 192
                                        for c, m in heard["COMMAND_ACK"]), 10.0, "ack")
                ack = next(m for c, m in heard["COMMAND_ACK"]
                           if c == 191 and m["command"] == 192)
                if ack["result"] != 2:
                    break
                await asyncio.sleep(1.0)
            assert ack["result"] == 0, ack
            try:
                await until(lambda: any(c == 191 and "arrived" in m["text"]
                                        for c, m in heard["STATUSTEXT"]), ARRIVAL_TIMEOUT_S,
                            "arrival")
            except AssertionError:
                print("STATUSTEXT heard:", heard["STATUSTEXT"][-20:])
                raise
            pv = await asyncio.wait_for(tel.subscribe_position_velocity_ned().__anext__(), 5.0)
            at = ned_to_enu([pv.position.north_m, pv.position.east_m, pv.position.down_m])
            await direct.send_message(command(
                "COMMAND_LONG", command=21, param1=0.0, param2=0.0, param3=0.0, param4=0.0,
                param5=0.0, param6=0.0, param7=0.0))
            deadline = time.monotonic() + 40.0
            async for armed in tel.subscribe_armed():
                if not armed or time.monotonic() > deadline:
                    break
            for t in tasks:
                t.cancel()
            return {"at": at, "armed": armed}
        finally:
            mavsdk.destroy()

    with rig:
        out = run(body(), ARRIVAL_TIMEOUT_S + 90.0)
    assert np.linalg.norm(out["at"] - np.array(short_goal())) < 0.5
    assert not out["armed"]
