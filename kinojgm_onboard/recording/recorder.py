"""The flight recorder: every service run writes MCAP files a user opens in Foxglove.

What is recorded (topics; JSON unless a Foxglove schema is named):
- ``/kinojgm/core``: the core's inputs and outputs (recording/journal.py), what
  ``kinojgm-onboard replay`` re-runs;
- ``/kinojgm/setpoint``: each setpoint sent (attitude, rates, thrust, MPC status);
- ``/mavlink/in``, ``/mavlink/out``: the raw MAVLink bytes, as received and sent;
- ``/tf`` (foxglove.FrameTransform world -> base_link), ``/pose`` (foxglove.PoseInFrame);
- ``/scene/routes`` (foxglove.SceneUpdate: global, whole, safe, committed routes and the
  MPC's horizon), ``/scene/corridor`` (the safe corridor's polyhedra), ``/scene/map``
  (the prior map's pillars), ``/sensing/points`` (foxglove.PointCloud: depth clouds);
- ``/kinojgm/telemetry/<stream>``: the zenoh telemetry payloads (docs/interfaces.md, "Zenoh keys");
- ``/log`` (foxglove.Log, for Foxglove's Log panel) and ``/kinojgm/log`` (JSON, for
  scripts: t_s, level as Python's logging numbers, name, text): the service's log lines,
  failsafes among them.

Time base: every message's log time is the flight controller's boot clock (ns), from
MAVLink TIMESYNC (recording/timesync.py), so the file lines up with the FC's ULog. Until
the first TIMESYNC reply the messages wait (up to SYNC_WAIT_S); an FC that never answers
gets a file on the companion's monotonic clock, and its metadata says so (a benchmark
passes no TimeSync: its simulated clock is the time base, "simulated"). The metadata
record "kinojgm" also gives the offsets to UTC (the companion's clock, and the FC's where
it sends SYSTEM_TIME).

Everything is queued by the caller's thread (a deque append) and written by the
recorder's own thread, between control ticks (``hold_off`` / ``resume``: a thread that
builds messages holds the interpreter lock the tick needs, and cost it 2-6 ms of p99
when it wrote beside the tick). That thread also serves the same channels live over Foxglove's
WebSocket protocol when asked (``recording.foxglove_port``). Files rotate at
``max_file_mb``; the oldest are deleted past ``max_total_mb``.
"""

from __future__ import annotations

import base64
import json
import logging
import os
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from kinojgm_onboard.recording.journal import SCHEMA, CoreJournal
from kinojgm_onboard.recording.timesync import TimeSync
from kinojgm_onboard.telemetry.publisher import plain

log = logging.getLogger("kinojgm.recording")

SYNC_WAIT_S = 10.0          # messages wait this long for the first TIMESYNC reply
FLUSH_S = 0.05              # the writer thread's period
MAX_HOLD_OFF_S = 0.03       # the longest one hold_off() keeps the writer waiting
QUEUE_MAX = 100_000         # items waiting to be written (a stalled disk drops the oldest)
PREFIX = "kinojgm-"

_LEVELS = {logging.DEBUG: "Debug", logging.INFO: "Info", logging.WARNING: "Warning",
           logging.ERROR: "Error", logging.CRITICAL: "Fatal"}


@dataclass
class RecorderStats:
    files: list = field(default_factory=list)       # paths written, oldest first
    messages: int = 0
    dropped: int = 0                                # queue full (the disk stalled)
    deleted: int = 0                                # old files removed for max_total_mb
    errors: int = 0
    time_base: str = ""           # fc_boot (TIMESYNC), companion_monotonic or simulated


class FlightRecorder:
    """start() -> feed it from any thread -> close()."""

    def __init__(self, directory: Path, clock: Callable[[], float],
                 timesync: Optional[TimeSync],
                 max_file_mb: float = 200.0, max_total_mb: float = 2000.0,
                 metadata: Optional[dict] = None, attachments: Optional[dict] = None,
                 prior_boxes: Optional[np.ndarray] = None, live_port: int = 0,
                 live_host: str = "127.0.0.1", utc_minus_fc_boot_us: Callable[[], Optional[int]]
                 = lambda: None, depth_frames: bool = True) -> None:
        self.dir = Path(directory)
        self.clock, self.timesync = clock, timesync
        self.max_file_bytes = int(max_file_mb * 1e6)
        self.max_total_bytes = int(max_total_mb * 1e6)
        self.metadata = dict(metadata or {})
        self.attachments = dict(attachments or {})      # name -> bytes, in every file
        self.prior_boxes = prior_boxes
        self.live_port, self.live_host = live_port, live_host
        self.utc_minus_fc_boot_us = utc_minus_fc_boot_us
        self.depth_frames = depth_frames
        self.journal = CoreJournal(clock)
        self.stats = RecorderStats()
        self._queue: deque = deque(maxlen=QUEUE_MAX)
        self._stop = threading.Event()
        self._may_write = threading.Event()      # cleared while a control tick runs
        self._may_write.set()
        self._hold_until = 0.0                   # ... but never past this (monotonic s)
        self._thread: Optional[threading.Thread] = None
        self._t_start = clock()
        self._writer = None
        self._server = None
        self._path: Optional[Path] = None
        self._utc_minus_clock_ns = time.time_ns() - int(round(clock() * 1e9))

    # ------------------------------------------------------------ life-cycle
    def start(self) -> None:
        import foxglove
        from foxglove.channels import (FrameTransformChannel, LogChannel, PointCloudChannel,
                                       PoseInFrameChannel, SceneUpdateChannel)
        self.dir.mkdir(parents=True, exist_ok=True)
        ctx = self._ctx = foxglove.Context()

        def json_channel(topic: str):
            return foxglove.Channel(topic, context=ctx)
        self._ch = {
            "core": json_channel("/kinojgm/core"),
            "setpoint": json_channel("/kinojgm/setpoint"),
            "mavlink_in": json_channel("/mavlink/in"),
            "mavlink_out": json_channel("/mavlink/out"),
            "tf": FrameTransformChannel("/tf", context=ctx),
            "pose": PoseInFrameChannel("/pose", context=ctx),
            "routes": SceneUpdateChannel("/scene/routes", context=ctx),
            "corridor": SceneUpdateChannel("/scene/corridor", context=ctx),
            "map": SceneUpdateChannel("/scene/map", context=ctx),
            "points": PointCloudChannel("/sensing/points", context=ctx),
            "log": LogChannel("/log", context=ctx),
            "log_json": json_channel("/kinojgm/log"),
        }
        self._telemetry: dict = {}
        if self.live_port:
            self._server = foxglove.start_server(name="kinojgm-onboard", host=self.live_host,
                                                 port=self.live_port, context=ctx)
            log.info("Foxglove live view on ws://%s:%d", self.live_host, self._server.port)
        self._thread = threading.Thread(target=self._run, name="kinojgm-recorder",
                                        daemon=True)
        self._thread.start()

    def close(self, timeout_s: float = 5.0) -> None:
        """Write what is queued, close the file (and the live server)."""
        self._stop.set()
        self._may_write.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
        if self._server is not None:
            self._server.stop()
            self._server = None

    @property
    def live_url(self) -> Optional[str]:
        return f"ws://{self.live_host}:{self._server.port}" if self._server else None

    # ------------------------------------------------------- feed (any thread)
    def tap(self, direction: str, t_s: float, data: bytes) -> None:
        """Raw MAVLink bytes in or out (FcLink.tap)."""
        self._put(("mavlink_" + direction, t_s, bytes(data)))

    def setpoint(self, t_s: float, sp, attitude: bool, x: Optional[np.ndarray]) -> None:
        """A setpoint sent after a tick at t_s, with the state x (13,) it was made for."""
        self._put(("setpoint", t_s, (sp, attitude, None if x is None else x.copy())))

    def telemetry(self, t_s: float, stream: str, obj: dict) -> None:
        """One zenoh telemetry payload (also drawn in 3-D where it is a route or horizon)."""
        self._put(("telemetry", t_s, (stream, obj)))

    def log_line(self, t_s: float, level: int, name: str, text: str) -> None:
        self._put(("log", t_s, (level, name, text)))

    def hold_off(self) -> None:
        """A control tick is about to run: write nothing until resume(), or for at most
        MAX_HOLD_OFF_S (a preparation whose tick never comes must not stall the file)."""
        self._hold_until = time.monotonic() + MAX_HOLD_OFF_S
        self._may_write.clear()

    def resume(self) -> None:
        self._may_write.set()

    def _wait_for_a_gap(self) -> None:
        """Between ticks: wait while a tick runs, up to its hold-off's end."""
        if self._may_write.is_set() or self._stop.is_set():
            return
        left = self._hold_until - time.monotonic()
        if left > 0.0:
            self._may_write.wait(left)

    def _put(self, item: tuple) -> None:
        if len(self._queue) == QUEUE_MAX:
            self.stats.dropped += 1
        self._queue.append(item)

    # ------------------------------------------------------------ the thread
    def _run(self) -> None:
        try:
            while not self._stop.wait(FLUSH_S):
                self._drain(final=False)
            self._drain(final=True)
        except Exception:                      # a recorder bug must not reach the flight
            self.stats.errors += 1
            log.exception("the flight recorder stopped")
        finally:
            self._close_file()

    def _drain(self, final: bool) -> None:
        if self._writer is None:
            waited = self.clock() - self._t_start
            if self.timesync is not None and not (self.timesync.synced or
                                                  waited > SYNC_WAIT_S or final):
                return
            if not (self._queue or self.journal.pending):
                return
            self._open_file()
        while self.journal.pending:
            self._wait_for_a_gap()
            entry = self.journal.take()
            if entry["call"] == "depth_frame":
                self._depth_frame(entry)
            self._log("core", entry["t_s"], entry)
        while self._queue:
            self._wait_for_a_gap()
            kind, t_s, data = self._queue.popleft()
            try:
                self._write(kind, t_s, data)
            except Exception:
                self.stats.errors += 1
                if self.stats.errors == 1:
                    log.exception("recording a %s failed", kind)
        if self._path is not None and self._path.stat().st_size > self.max_file_bytes:
            self._close_file()
            self._open_file()

    def _depth_frame(self, entry: dict) -> None:
        """A fused depth frame: drawn as a cloud, and kept in the journal when asked."""
        from kinojgm_onboard.recording import scene
        from kinojgm_onboard.recording.journal import unpack
        args = entry["args"]
        if self.depth_frames:
            points = unpack(args["points_W_m"])
            self._log("points", entry["t_s"], scene.point_cloud(self._ns(entry["t_s"]), points))
        else:
            args["points_W_m"] = None             # a replay refuses these (it says why)

    def _ns(self, t_s: float) -> int:
        """A time on the service's clock as the file's log time (ns, never negative)."""
        if self.stats.time_base == "fc_boot":
            return max(0, self.timesync.fc_ns(t_s))
        return max(0, int(round(t_s * 1e9)))

    def _log(self, kind: str, t_s: float, msg) -> None:
        self._ch[kind].log(msg, log_time=self._ns(t_s))
        self.stats.messages += 1

    def _write(self, kind: str, t_s: float, data) -> None:
        from kinojgm_onboard.recording import scene
        t_ns = self._ns(t_s)
        if kind in ("mavlink_in", "mavlink_out"):
            self._log(kind, t_s, {"t_s": t_s, "b64": base64.b64encode(data).decode("ascii")})
        elif kind == "setpoint":
            sp, attitude, x = data
            self._log("setpoint", t_s, {"t_s": sp.t_s, "q_WB": plain(sp.q_WB),
                                        "w_B_radps": plain(sp.w_B_radps),
                                        "thrust": float(sp.thrust), "attitude": attitude,
                                        "mpc_status": sp.mpc_status})
            if x is not None:
                self._log("tf", t_s, scene.body_transform(t_ns, x))
                self._log("pose", t_s, scene.body_pose(t_ns, x))
        elif kind == "telemetry":
            stream, obj = data
            self._telemetry_channel(stream).log({"schema": 1, **plain(obj)}, log_time=t_ns)
            self.stats.messages += 1
            self._draw(t_s, t_ns, stream, obj)
        elif kind == "log":
            from foxglove.messages import Log, LogLevel
            level, name, text = data
            self._log("log", t_s, Log(timestamp=scene.stamp(t_ns), message=text, name=name,
                                      level=getattr(LogLevel, _LEVELS.get(level, "Info"))))
            self._log("log_json", t_s, {"t_s": t_s, "level": level, "name": name, "text": text})

    def _telemetry_channel(self, stream: str):
        ch = self._telemetry.get(stream)
        if ch is None:
            import foxglove
            ch = self._telemetry[stream] = foxglove.Channel(f"/kinojgm/telemetry/{stream}",
                                                            context=self._ctx)
        return ch

    def _draw(self, t_s: float, t_ns: int, stream: str, obj: dict) -> None:
        """The 3-D view of the telemetry streams that have one."""
        from kinojgm_onboard.recording import scene
        if stream.startswith("route/"):
            self._log("routes", t_s, scene.routes_update(
                t_ns, {stream.split("/", 1)[1]: np.asarray(obj["p_W_m"], float)}))
        elif stream == "mpc":
            self._log("routes", t_s, scene.routes_update(
                t_ns, {"horizon": np.asarray(obj["pred_p_W_m"], float)}))
        elif stream == "corridor":
            self._log("corridor", t_s, scene.corridor_update(
                t_ns, [(np.asarray(p["A"], float), np.asarray(p["b"], float),
                        0.5 * (np.asarray(p["p1"], float) + np.asarray(p["p2"], float)))
                       for p in obj["polyhedra"]]))

    # ------------------------------------------------------------------ files
    def _open_file(self) -> None:
        import foxglove
        from foxglove.mcap import MCAPWriteOptions
        if self.timesync is None:               # a benchmark's own simulated clock
            self.stats.time_base = "simulated"
        elif not self.stats.time_base:
            self.stats.time_base = "fc_boot" if self.timesync.synced else "companion_monotonic"
            if not self.timesync.synced:
                log.warning("no TIMESYNC reply from the flight controller in %.0f s: the "
                            "recording's times are the companion's monotonic clock",
                            SYNC_WAIT_S)
        stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime())
        path = self.dir / f"{PREFIX}{stamp}-{len(self.stats.files):03d}.mcap"
        self._writer = foxglove.open_mcap(path, allow_overwrite=True, context=self._ctx,
                                          writer_options=MCAPWriteOptions(
                                              compression_threads=0))
        self._path = path
        self.stats.files.append(str(path))
        for name, data in self.attachments.items():
            self._writer.attach(log_time=self._ns(self.clock()),
                                create_time=self._ns(self.clock()), name=name,
                                media_type="application/octet-stream", data=data)
        self._writer.write_metadata("kinojgm", self._time_metadata())
        if self.prior_boxes is not None and len(self.prior_boxes):
            from kinojgm_onboard.recording import scene
            self._log("map", self.clock(), scene.boxes_update(self._ns(self.clock()),
                                                              self.prior_boxes))
        self._prune_old()
        log.info("recording to %s (time base %s)", path, self.stats.time_base)

    def _time_metadata(self) -> dict:
        utc_fc = self.utc_minus_fc_boot_us()
        offset = self.timesync.offset_ns if self.stats.time_base == "fc_boot" else 0
        return {k: str(v) for k, v in {
            **self.metadata, "schema": SCHEMA, "time_base": self.stats.time_base,
            # log time = service clock + this (ns); UTC = service clock + utc_minus_clock
            "log_time_minus_service_clock_ns": offset,
            "utc_minus_service_clock_ns": self._utc_minus_clock_ns,
            "utc_minus_fc_boot_us": "" if utc_fc is None else utc_fc,
            "timesync_rtt_s": "" if self.timesync is None or self.timesync.rtt_s is None
            else self.timesync.rtt_s,
        }.items()}

    def _close_file(self) -> None:
        if self._writer is None:
            return
        try:
            self._writer.write_metadata("kinojgm.end", self._time_metadata())
            self._writer.close()
        finally:
            self._writer = None

    def _prune_old(self) -> None:
        files = sorted(self.dir.glob(f"{PREFIX}*.mcap"), key=lambda p: p.stat().st_mtime)
        total = sum(p.stat().st_size for p in files)
        for p in files[:-1]:                      # never the one being written
            if total <= self.max_total_bytes:
                break
            total -= p.stat().st_size
            p.unlink()
            self.stats.deleted += 1


class RecorderLogHandler(logging.Handler):
    """The service's log lines into the recording's /log channel."""

    def __init__(self, recorder: FlightRecorder) -> None:
        super().__init__(logging.INFO)
        self.recorder = recorder

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.recorder.log_line(self.recorder.clock(), record.levelno, record.name,
                                   record.getMessage())
        except Exception:
            self.handleError(record)


def read_metadata(path: str | Path) -> dict:
    """The "kinojgm" metadata record of a recording (raises ValueError if none)."""
    from mcap.reader import make_reader
    with open(path, "rb") as f:
        for rec in make_reader(f).iter_metadata():
            if rec.name == "kinojgm":
                return dict(rec.metadata)
    raise ValueError(f"{path}: no kinojgm metadata (not a kinojgm-onboard recording)")


def read_attachment(path: str | Path, name: str) -> Optional[bytes]:
    from mcap.reader import make_reader
    with open(path, "rb") as f:
        for att in make_reader(f).iter_attachments():
            if att.name == name:
                return bytes(att.data)
    return None


def iter_json(path: str | Path, topics: list[str]):
    """(topic, log_time_ns, decoded JSON) of the recording's JSON channels, in log order."""
    from mcap.reader import make_reader
    with open(path, "rb") as f:
        for _, channel, msg in make_reader(f).iter_messages(topics=topics,
                                                            log_time_order=False):
            yield channel.topic, msg.log_time, json.loads(msg.data)


def default_directory(setting: str, config_dir: Path, environ=os.environ) -> Path:
    """recording.dir: empty is systemd's StateDirectory/recordings (else ./recordings);
    relative is relative to the config file's directory."""
    if not setting:
        state = environ.get("STATE_DIRECTORY")
        return Path(state.split(":")[0]) / "recordings" if state else Path("recordings")
    p = Path(setting)
    return p if p.is_absolute() else config_dir / p
