"""The flight recorder's parts without a flight: the journal's exact encoding, TIMESYNC's
offset, the recorder's files (time base, rotation, size cap), the corridor's geometry.
The recorded loop-back flight, its replay and its plot are in test_service_loopback.py."""

from __future__ import annotations

import json

import numpy as np
import pytest

from kinojgm_onboard.control.gp import GPResidual
from kinojgm_onboard.planning.route import KinoRoute
from kinojgm_onboard.recording.journal import CoreJournal, pack, unpack
from kinojgm_onboard.recording.recorder import (FlightRecorder, iter_json, read_attachment,
                                                read_metadata)
from kinojgm_onboard.recording.scene import polyhedron_triangles
from kinojgm_onboard.recording.timesync import TimeSync


def test_journal_values_come_back_bit_for_bit_through_json():
    rng = np.random.default_rng(3)
    x = rng.normal(size=13) * 1e3
    x[2] = np.nextafter(1.0, 2.0)                # a value JSON's short repr could round
    route = KinoRoute(0.1 + 0.2, rng.normal(size=(2, 4, 3)), np.array([0.3, 0.7]),
                      np.array([0.0, 2.0, 0.0]))
    journal = CoreJournal(lambda: 12.5)
    journal("control", t_s=1 / 3, x=x, e_f=np.array([np.nan, np.inf, -0.0]), k=np.int64(7),
            route=route, none=None, flags=(True, "ok"))
    (entry,) = json.loads(json.dumps(journal.drain()))
    args = unpack(entry["args"])
    assert entry["seq"] == 0 and entry["t_s"] == 12.5 and entry["call"] == "control"
    assert args["t_s"] == 1 / 3
    assert args["x"].tobytes() == x.tobytes()
    assert np.isnan(args["e_f"][0]) and args["e_f"][1] == np.inf
    assert np.signbit(args["e_f"][2])
    assert args["k"] == 7 and args["none"] is None and args["flags"] == [True, "ok"]
    r = args["route"]
    assert r.t0_s == route.t0_s and r.coefs.tobytes() == route.coefs.tobytes()
    assert r.durations_s.tobytes() == route.durations_s.tobytes()


def test_a_gp_in_the_journal_predicts_what_it_did():
    rng = np.random.default_rng(0)
    Z = rng.uniform(-3, 3, size=(60, 3))
    Y = np.c_[-0.3 * Z[:, 0], 0.1 * Z[:, 1] ** 2, np.zeros(60)] + rng.normal(0, 0.02, (60, 3))
    gp = GPResidual.fit(Z, Y, inducing=10, rng=rng)
    back = unpack(json.loads(json.dumps(pack({"gp": gp}))))["gp"]
    q = rng.uniform(-3, 3, size=(5, 3))
    assert np.array_equal(back.predict(q)[0], gp.predict(q)[0])


def test_journal_entries_are_numbered_in_the_order_they_were_taken():
    journal = CoreJournal(lambda: 0.0)
    assert journal.position() == 0
    seqs = [journal("a"), journal("b"), journal("c")]
    assert seqs == [0, 1, 2] and journal.position() == 3
    assert [e["call"] for e in journal.drain()] == ["a", "b", "c"]
    assert journal.drain() == []


class FakeFc:
    """An FC clock 1234.5 s ahead of ours, with one-way delays of its own."""

    OFFSET_NS = 1_234_500_000_000

    def reply(self, ts1_ns: int, t_sent_s: float, up_s: float, down_s: float):
        tc1 = int((t_sent_s + up_s) * 1e9) + self.OFFSET_NS
        return t_sent_s + up_s + down_s, tc1, ts1_ns


def test_timesync_finds_the_fc_clock_to_within_half_the_shortest_round_trip():
    sync, fc = TimeSync(), FakeFc()
    assert not sync.synced
    with pytest.raises(RuntimeError):
        sync.fc_ns(1.0)
    t = 100.0
    delays = [(0.004, 0.030), (0.001, 0.0012), (0.020, 0.002), (0.0005, 0.0006)]
    for up, down in delays:
        ts1 = sync.request(t)
        t_rx, tc1, echo = fc.reply(ts1, t, up, down)
        assert sync.on_timesync(t_rx, tc1, echo) is None
        t += 1.0
    assert sync.synced and sync.exchanges == 4
    assert sync.rtt_s == pytest.approx(0.0011)
    # the best exchange: 0.5 ms up, 0.6 ms down -> off by (0.6 - 0.5) / 2 ms
    assert abs(sync.fc_ns(t) - (int(t * 1e9) + fc.OFFSET_NS)) <= 0.06e6
    # a request from the FC (tc1 0) gets our clock back, its ts1 echoed
    reply = sync.on_timesync(t, 0, 777)
    assert reply.tc1_ns == int(round(t * 1e9)) and reply.ts1_ns == 777
    # a reply to nobody's request (a round trip in the future, or too slow) is ignored
    assert sync.on_timesync(t, 5, int((t + 1) * 1e9)) is None
    assert sync.on_timesync(t, 5, int((t - 5) * 1e9)) is None
    assert sync.exchanges == 4


class Clock:
    def __init__(self) -> None:
        self.t = 50.0

    def __call__(self) -> float:
        return self.t


def test_the_recorder_waits_for_timesync_then_stamps_every_message_on_the_fc_clock(tmp_path):
    clock, sync = Clock(), TimeSync()
    rec = FlightRecorder(tmp_path, clock, sync, attachments={"config.yaml": b"a: 1\n"},
                         metadata={"vehicle": "uav9"})
    rec.start()
    rec.journal("set_goal", goal_W_m=np.ones(3))
    rec.tap("in", 50.0, b"\xfd\x09raw")
    rec.log_line(50.01, 30, "kinojgm", "failsafe: hover")
    ts1 = sync.request(50.0)
    sync.on_timesync(50.002, ts1 + 10**9 * 7 + 1_000_000, ts1)     # FC = ours + 7 s
    rec.close()
    (path,) = rec.stats.files
    meta = read_metadata(path)
    assert meta["time_base"] == "fc_boot" and meta["vehicle"] == "uav9"
    offset = int(meta["log_time_minus_service_clock_ns"])
    assert offset == sync.offset_ns and abs(offset - 7 * 10**9) < 10**6
    assert read_attachment(path, "config.yaml") == b"a: 1\n"
    got = {topic: (t_ns, e) for topic, t_ns, e in
           iter_json(path, ["/kinojgm/core", "/mavlink/in", "/kinojgm/log"])}
    assert got["/kinojgm/core"][0] == 50 * 10**9 + offset
    assert got["/kinojgm/core"][1]["call"] == "set_goal"
    assert got["/mavlink/in"][0] == 50 * 10**9 + offset
    assert got["/kinojgm/log"][1]["text"] == "failsafe: hover"
    assert rec.stats.errors == 0 and rec.stats.dropped == 0


def test_without_a_timesync_reply_the_file_says_it_is_on_the_companion_clock(tmp_path):
    clock = Clock()
    rec = FlightRecorder(tmp_path, clock, TimeSync())
    rec.start()
    rec.journal("hold", p_W_m=None)
    rec.close()                                  # never synced: written at close
    (path,) = rec.stats.files
    assert read_metadata(path)["time_base"] == "companion_monotonic"
    ((_, t_ns, _),) = list(iter_json(path, ["/kinojgm/core"]))
    assert t_ns == 50 * 10**9


def test_files_rotate_at_max_file_mb_and_the_oldest_go_past_max_total_mb(tmp_path, monkeypatch):
    import kinojgm_onboard.recording.recorder as recorder
    monkeypatch.setattr(recorder, "SYNC_WAIT_S", 0.0)
    clock = Clock()
    rec = FlightRecorder(tmp_path, clock, TimeSync(), max_file_mb=1.0, max_total_mb=2.5)
    rec.start()
    rng = np.random.default_rng(1)
    for i in range(60):                          # ~0.13 MB of incompressible data each
        rec.journal("depth_frame", p_W_m=np.zeros(3), q_WB=np.array([1.0, 0, 0, 0]),
                    points_W_m=rng.normal(size=(5000, 3)).astype(np.float32), began=i)
        clock.t += 0.1
        if i % 5 == 4:
            import time
            time.sleep(0.15)                     # let the writer thread drain and rotate
    rec.close()
    assert len(rec.stats.files) >= 4
    left = sorted(tmp_path.glob("kinojgm-*.mcap"))
    assert rec.stats.deleted >= 1 and len(left) < len(rec.stats.files)
    assert sum(p.stat().st_size for p in left) <= 2.5e6 + 1.2e6     # cap + the open file
    for p in left:                               # every file stands alone: it has metadata
        assert read_metadata(p)["schema"] == "1"


def test_a_corridor_polyhedron_becomes_the_triangles_of_its_surface():
    # the unit cube as six half-spaces
    A = np.vstack([np.eye(3), -np.eye(3)])
    b = np.r_[np.ones(3), np.zeros(3)]
    tri = polyhedron_triangles(A, b, np.full(3, 0.5))
    assert tri.shape[1:] == (3, 3) and len(tri) == 12
    assert np.allclose(np.sort(np.unique(tri.reshape(-1, 3), axis=0), axis=0)[[0, -1]],
                       [[0, 0, 0], [1, 1, 1]])
    area = sum(0.5 * np.linalg.norm(np.cross(t[1] - t[0], t[2] - t[0])) for t in tri)
    assert area == pytest.approx(6.0)
    assert polyhedron_triangles(A, b, np.array([0.5, 0.5, 1.5])) is None   # not inside
    assert polyhedron_triangles(A[:5], b[:5], np.full(3, 0.5)) is None      # unbounded


def _ws_frames(sock, want: int, timeout_s: float = 5.0) -> list:
    """The first `want` text frames a WebSocket server sends (unmasked, as servers send)."""
    import time as _time
    sock.settimeout(timeout_s)
    buf, out, deadline = b"", [], _time.monotonic() + timeout_s
    while len(out) < want and _time.monotonic() < deadline:
        buf += sock.recv(65536)
        while len(buf) >= 2:
            n, head = buf[1] & 0x7F, 2
            if n == 126:
                n, head = int.from_bytes(buf[2:4], "big"), 4
            elif n == 127:
                n, head = int.from_bytes(buf[2:10], "big"), 10
            if len(buf) < head + n:
                break
            if buf[0] & 0x0F == 1:                       # a text frame
                out.append(json.loads(buf[head:head + n]))
            buf = buf[head + n:]
    return out


def test_the_live_view_speaks_foxglove_websocket_and_advertises_the_channels(tmp_path):
    import base64
    import os
    import socket

    from conftest import free_tcp_port
    port = free_tcp_port()
    rec = FlightRecorder(tmp_path, Clock(), TimeSync(), live_port=port)
    rec.start()
    try:
        assert rec.live_url == f"ws://127.0.0.1:{port}"
        with socket.create_connection(("127.0.0.1", port), timeout=5.0) as sock:
            key = base64.b64encode(os.urandom(16)).decode()
            sock.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                          f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                          "Sec-WebSocket-Version: 13\r\n"
                          "Sec-WebSocket-Protocol: foxglove.sdk.v1, foxglove.websocket.v1\r\n"
                          "\r\n").encode())
            head = b""
            while b"\r\n\r\n" not in head:
                head += sock.recv(1)
            assert head.startswith(b"HTTP/1.1 101"), head
            ops = _ws_frames(sock, 2)
        assert ops[0]["op"] == "serverInfo" and ops[0]["name"] == "kinojgm-onboard"
        topics = {ch["topic"]: ch.get("schemaName") for ch in ops[1]["channels"]}
        assert ops[1]["op"] == "advertise"
        assert topics["/scene/routes"] == "foxglove.SceneUpdate" and "/kinojgm/core" in topics
    finally:
        rec.close()


def test_a_hold_off_whose_tick_never_comes_does_not_stall_the_file(tmp_path, monkeypatch):
    """The service holds the writer off from a tick's preparation to its setpoint; a
    preparation whose tick never came (control switched off, shutdown) held every
    message 30 ms, and the file was cut short at exit."""
    import time

    import kinojgm_onboard.recording.recorder as recorder
    monkeypatch.setattr(recorder, "SYNC_WAIT_S", 0.0)
    rec = FlightRecorder(tmp_path, Clock(), TimeSync())
    rec.start()
    rec.hold_off()                                    # ... and no resume()
    for i in range(2000):
        rec.journal("imu", i=i)
    t0 = time.monotonic()
    rec.close()
    assert time.monotonic() - t0 < 3.0
    (path,) = rec.stats.files
    assert len(list(iter_json(path, ["/kinojgm/core"]))) == 2000


def test_a_benchmark_flight_is_recorded_on_its_simulated_clock_and_plots(tmp_path):
    """bench flights --record: the same channels as the service's recordings, simulated
    time; replay refuses it, saying why (the benchmark builds its core its own way)."""
    from kinojgm_onboard.bench.flights import flight
    from kinojgm_onboard.config import PlanningSettings
    from kinojgm_onboard.recording.journal import ReplayError
    from kinojgm_onboard.recording.plot import plot_flight
    from kinojgm_onboard.recording.replay import replay

    out = flight("Wu", (0.0, 2.0, 0.0), 149, 500, np.array([-6.0, 0.0, 1.0]),
                 np.array([2.0, 1.0, 1.0]), None, 12.0, 0.2, PlanningSettings(), False, False,
                 record_dir=str(tmp_path))
    (path,) = sorted(tmp_path.glob("*/*.mcap"))
    meta = read_metadata(path)
    assert meta["time_base"] == "simulated" and meta["method"] == "Wu"
    ticks = [e for _, _, e in iter_json(path, ["/kinojgm/core"]) if e["call"] == "control"]
    assert len(ticks) >= out["flight_time_s"] / 0.05 - 2
    assert plot_flight([path], tmp_path / "bench.png").stat().st_size > 20_000
    with pytest.raises(ReplayError, match="viewing and plotting only"):
        replay([path])
