"""Zenoh authority on loopback: who may send goals, clouds and forces to the service.

The service's session authenticates every peer (user/password) and applies access
control: a peer without credentials cannot connect; a known user reads telemetry; only
command_users send on cmd/*, only sensor_users on sensing/* and estimation/*.
"""

from __future__ import annotations

import socket
import time

from kinojgm_onboard.config import ZenohSettings
from kinojgm_onboard.telemetry.publisher import ZenohBus
from kinojgm_onboard.telemetry.zenoh_session import open_session


def _endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _wait(pred, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.05)
    return pred()


def test_a_peer_without_credentials_cannot_command_and_a_viewer_only_reads(tmp_path):
    users = tmp_path / "users"
    users.write_text("kinojgm-onboard:svc-pw\noperator:op-pw\nsensors:sn-pw\nviewer:vw-pw\n")
    ep = _endpoint()
    bus = ZenohBus("uav1", ZenohSettings(listen=(ep,)), str(users))
    got: dict[str, list] = {"goal": [], "points": []}
    bus.subscribe("cmd", "goal", got["goal"].append)
    bus.subscribe("sensing", "points", got["points"].append)
    peers = {}
    try:
        for name, creds in (("stranger", None), ("wrong", ("operator", "guess")),
                            ("viewer", ("viewer", "vw-pw")), ("sensors", ("sensors", "sn-pw")),
                            ("operator", ("operator", "op-pw"))):
            peers[name] = open_session(connect=[ep], credentials=creds)
        seen = {name: [] for name in peers}
        subs = [s.declare_subscriber("kinojgm/uav1/telemetry/**",
                                     lambda smp, n=name: seen[n].append(1))
                for name, s in peers.items()]
        time.sleep(1.0)                              # sessions up (or refused)
        for name, s in peers.items():
            s.put("kinojgm/uav1/cmd/goal", name.encode())
            s.put("kinojgm/uav1/sensing/points", name.encode())
        assert _wait(lambda: got["goal"] and got["points"], 5.0)
        for _ in range(10):
            bus.publish("state", {"t_s": 0.0})
            time.sleep(0.05)
        time.sleep(0.5)
        assert got["goal"] == [b"operator"]            # nobody else commands
        assert got["points"] == [b"sensors"]           # nobody else adds obstacles
        assert seen["viewer"] and seen["operator"]     # known users read telemetry
        assert not seen["stranger"] and not seen["wrong"]
        del subs
    finally:
        for s in peers.values():
            s.close()
        bus.close()


def test_telemetry_says_its_encoding_and_schema_on_the_wire():
    """A subscriber that knows nothing of this project can tell what it receives: each
    telemetry put is application/json and carries "schema"."""
    import json

    from kinojgm_onboard.telemetry.payloads import JSON_ENCODING, SCHEMA
    ep = _endpoint()
    bus = ZenohBus("uav1", ZenohSettings(listen=(ep,)))
    peer = open_session(connect=[ep])
    got = []
    sub = peer.declare_subscriber(
        "kinojgm/uav1/telemetry/**",
        lambda s: got.append((str(s.encoding), bytes(s.payload.to_bytes()))))
    try:
        assert _wait(lambda: (bus.publish("health", {"ok": True}), bool(got))[1], 10.0)
        encoding, payload = got[0]
        assert encoding == JSON_ENCODING
        assert json.loads(payload) == {"schema": SCHEMA, "ok": True}
    finally:
        sub.undeclare()
        peer.close()
        bus.close()


def test_echo_prints_a_telemetry_stream_as_json_lines_for_a_viewer():
    """`kinojgm-onboard echo health` with a viewer's credentials, against an authenticated
    bus: it prints what the service publishes, one JSON object a line, then stops."""
    import json
    import subprocess
    import sys
    import threading

    from kinojgm_onboard import cli
    ep = _endpoint()
    import tempfile
    from pathlib import Path
    with tempfile.TemporaryDirectory() as tmp:
        users = Path(tmp) / "users"
        assert cli.main(["zenoh-users", str(users)]) == 0
        bus = ZenohBus("uav1", ZenohSettings(listen=(ep,)), users_file=str(users))
        stop = threading.Event()

        def publish() -> None:
            n = 0
            while not stop.is_set():
                bus.publish("health", {"n": n})
                n += 1
                time.sleep(0.05)
        pub = threading.Thread(target=publish, daemon=True)
        pub.start()
        try:
            res = subprocess.run([sys.executable, "-m", "kinojgm_onboard.cli", "echo", "health",
                                  "--connect", ep, "--credentials", f"{users}.viewer",
                                  "--count", "2", "--timeout", "30"],
                                 capture_output=True, text=True, timeout=60)
        finally:
            stop.set()
            pub.join(2)
            bus.close()
    assert res.returncode == 0, res.stderr[-1000:]
    lines = [json.loads(line) for line in res.stdout.splitlines()]
    assert len(lines) == 2 and all(obj["schema"] == 1 and "n" in obj for obj in lines)


def test_the_goal_and_land_commands_reach_the_service_with_an_operators_credentials(tmp_path):
    """`kinojgm-onboard goal X Y Z` and `land` as an operator would send them: they arrive
    on the service's bus as the documented payloads, named application/json; a
    credentials file that cannot be read exits 2 and sends nothing."""
    import subprocess
    import sys

    from kinojgm_onboard import cli
    from kinojgm_onboard.telemetry.payloads import decode_goal
    ep = _endpoint()
    users = tmp_path / "users"
    assert cli.main(["zenoh-users", str(users)]) == 0
    bus = ZenohBus("uav1", ZenohSettings(listen=(ep,)), users_file=str(users))
    got: list = []
    bus.subscribe("cmd", "goal", lambda data: got.append(("goal", data)))
    bus.subscribe("cmd", "land", lambda data: got.append(("land", data)))
    try:
        def send(*words: str) -> subprocess.CompletedProcess:
            return subprocess.run([sys.executable, "-m", "kinojgm_onboard.cli", *words,
                                   "--connect", ep, "--credentials", f"{users}.operator"],
                                  capture_output=True, text=True, timeout=60)
        assert send("goal", "3", "-4", "1.5").returncode == 0
        assert send("land").returncode == 0
        assert _wait(lambda: len(got) == 2, 10.0), got
        bad = tmp_path / "nobody"
        bad.write_text("no colon here\n")
        res = subprocess.run([sys.executable, "-m", "kinojgm_onboard.cli", "land",
                              "--connect", ep, "--credentials", str(bad)],
                             capture_output=True, text=True, timeout=60)
    finally:
        bus.close()
    assert [kind for kind, _ in got] == ["goal", "land"]
    assert decode_goal(got[0][1]).tolist() == [3.0, -4.0, 1.5]
    assert res.returncode == 2 and "kinojgm-onboard:" in res.stderr
