"""`python -m sitl` as a process: it says where it is, publishes on zenoh, stops cleanly."""

import json
import os
import signal
import struct
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from conftest import free_tcp_port, free_udp_port
from kinojgm_onboard.telemetry.zenoh_session import open_session
from sitl.world import load_world


def _start(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "sitl", "--log-level", "WARNING", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_ready(proc: subprocess.Popen, timeout_s: float = 20.0) -> list[str]:
    lines: list[str] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        if "ready" in line:
            return lines
    proc.kill()
    raise AssertionError(f"SITL not ready: {lines} {proc.stderr.read()}")


def _stop(proc: subprocess.Popen) -> tuple[int, str]:
    proc.send_signal(signal.SIGINT)
    try:
        out, _ = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    return proc.returncode, out


def test_sitl_process_prints_its_links_publishes_on_zenoh_and_stops_on_sigint(tmp_path):
    zport = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    proc = _start("--obstacles", "499", "--seed", "3", "--wind", "0,2,0",
                  "--onboard", f"127.0.0.1:{free_udp_port()}", "--gcs", "",
                  "--bind-onboard", "127.0.0.1:0", "--zenoh-listen", endpoint,
                  "--no-multicast", "--save-world", str(tmp_path / "w.npz"))
    try:
        lines = _wait_ready(proc)
        text = "".join(lines)
        assert "MAVLink onboard link listening on udp 127.0.0.1:" in text
        assert "kinojgm/uav1/sensing/points" in text
        got: dict[str, list[bytes]] = {"points": [], "force": []}
        lock = threading.Lock()

        def on_sample(sample):
            with lock:
                got[str(sample.key_expr).rsplit("/", 1)[1]].append(
                    bytes(sample.payload.to_bytes()))

        session = open_session(connect=[endpoint], multicast=False)
        try:
            sub = session.declare_subscriber("kinojgm/uav1/**", on_sample)
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline:
                with lock:
                    if len(got["points"]) >= 3 and len(got["force"]) >= 10:
                        break
                time.sleep(0.05)
            sub.undeclare()
        finally:
            session.close()
        with lock:
            points, forces = list(got["points"]), list(got["force"])
        assert len(points) >= 3 and len(forces) >= 10
        # decode by the README's documented layouts, independently of our codec
        magic, version, _, t_s, *rest = struct.unpack_from("<4sHHd3f4fI", points[-1])
        assert magic == b"KJPC" and version == 1
        n = rest[-1]
        assert len(points[-1]) == 48 + 12 * n
        force = json.loads(forces[-1])
        assert force["frame"] == "ENU"
        assert force["e_f_W_mps2"][1] == pytest.approx(2.0, abs=0.8)
        # the saved world is the one flown: every point lies on one of its pillars
        if n:
            pts = np.frombuffer(points[-1], "<f4", offset=48).reshape(n, 3)
            d = load_world(tmp_path / "w.npz").signed_distance(pts.astype(float))
            assert np.all(np.abs(d) < 1e-3)
    finally:
        code, out = _stop(proc)
    assert code == 0
    assert "stopped" in out


@pytest.mark.parametrize("args,message", [
    (["--wind", "1,2"], "expected X,Y,Z"),
    (["--noise", "-1"], "expected a number >= 0"),
    (["--obstacles", "many"], "invalid int value"),
    (["--world", "/nonexistent/world.npz"], "cannot read world file"),
    (["--onboard", "localhost"], "expected host:port"),
    (["--fifo-priority", "99"], "--fifo-priority: expected 0-98"),
])
def test_bad_flags_and_files_exit_2_with_a_clear_message(args, message):
    proc = subprocess.run([sys.executable, "-m", "sitl", *args], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2
    assert message in proc.stderr


def test_bad_config_file_exits_2_with_the_key_path(tmp_path):
    cfg = tmp_path / "sim.yaml"
    cfg.write_text("disturbance:\n  noise_sigma_mps2: loud\n")
    proc = subprocess.run([sys.executable, "-m", "sitl", "--config", str(cfg)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "disturbance.noise_sigma_mps2" in proc.stderr and str(cfg) in proc.stderr


def _fifo_allowed() -> bool:
    """Whether this user may run a process at SCHED_FIFO (root, or RLIMIT_RTPRIO)."""
    probe = subprocess.run([sys.executable, "-c",
                            "import os; os.sched_setscheduler(0, os.SCHED_FIFO, "
                            "os.sched_param(20))"], capture_output=True, timeout=30)
    return probe.returncode == 0


def test_the_sitl_keeps_its_time_at_sched_fifo_where_allowed_and_says_so_where_not():
    """--fifo-priority: the vehicle is not starved by what else the computer runs (the
    loop-back rigs run it above the service). Where the user may not, it flies as a
    normal process and its log says why."""
    proc = subprocess.Popen([sys.executable, "-m", "sitl", "--log-level", "INFO",
                             "--fifo-priority", "20", "--onboard",
                             f"127.0.0.1:{free_udp_port()}", "--gcs", "", "--bind-onboard",
                             "127.0.0.1:0", "--no-zenoh"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        text = "".join(_wait_ready(proc))
        policy = os.sched_getscheduler(proc.pid) & ~getattr(os, "SCHED_RESET_ON_FORK", 0)
    finally:
        _stop(proc)
    if _fifo_allowed():
        assert policy == os.SCHED_FIFO
        assert "the SITL runs at SCHED_FIFO 20" in text
    else:
        assert policy == os.SCHED_OTHER
        assert "the SITL stays a normal thread" in text
