"""A real ground station flies the service: MAVProxy (pip MAVProxy), run headless as a
subprocess on the SITL's GCS link, signed, sends QGroundControl's kind of goal (a
DO_REPOSITION in latitude and longitude, to component 191) and LAND; the test reads the
vehicle through MAVProxy's own output. Every wait is bounded."""

from __future__ import annotations

import hashlib
import math
import os
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest

from loopback_cases import ARRIVAL_TIMEOUT_S, OBSTACLES, SEED, short_goal
from sitl.run import GroundStation, Loopback, free_port, ned_to_enu

PASSPHRASE = "kinojgm-loopback-test"


def mavproxy_command() -> list[str]:
    exe = shutil.which("mavproxy.py")
    if exe is None:
        pytest.skip("MAVProxy is not installed (pip install -e '.[gcs]')")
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
            east, north, up = goal - ned_to_enu([home.x, home.y, home.z])
            lat0 = home.latitude * 1e-7
            lat = lat0 + math.degrees(north / 6_378_137.0)
            lon = home.longitude * 1e-7 + math.degrees(
                east / (6_378_137.0 * math.cos(math.radians(lat0))))
            say("set target_component 191")
            say(f"command_int GLOBAL_RELATIVE_ALT_INT DO_REPOSITION 0 0 -1 0 0 0 "
                f"{int(round(lat * 1e7))} {int(round(lon * 1e7))} {up:.3f}")
            ack = gs.pump(time.monotonic() + 10.0, lambda m: m.get_type() == "COMMAND_ACK"
                          and m.command == 192 and m.get_srcComponent() == 191)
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
