"""Replay: the clock-free core re-run on a recording's inputs, its setpoints compared with
the ones the service sent (a regression tool after a change of code or config).

The core is rebuilt as the service built it, from what the recording carries (its
config, prior map and GP model), warmed up the same way, and then takes the journal's
entries (recording/journal.py) in their order. The searches' results come from the
recording (their wall-clock budget makes them machine-dependent) unless ``search_again``;
everything else is computed anew. With the same code and config the setpoints are
bit-for-bit the recorded ones; where they are not, the report says from which tick on.

A tick that ran while a depth frame was being fused beside it (the map is written on a
sensor thread) may have seen part of it: the report counts such ticks, and a divergence
that starts at one is no regression.
"""

from __future__ import annotations

import io
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np
import yaml

from kinojgm_onboard.recording.journal import (RecordedPlanner, ReplayError, unpack,
                                               unpack_result)
from kinojgm_onboard.recording.recorder import iter_json, read_attachment, read_metadata

CALLS_BEFORE = 24         # journal calls a divergence report lists, up to its tick's output


@dataclass
class Divergence:
    tick: int
    t_s: float
    what: str
    calls_before: list = field(default_factory=list)   # the journal's last calls up to it


@dataclass
class ReplayReport:
    ticks: int = 0
    identical: int = 0
    first: Optional[Divergence] = None
    max_thrust_diff: float = 0.0
    max_rate_diff_radps: float = 0.0
    max_attitude_diff: float = 0.0          # |q - q_recorded| (quaternion components)
    status_changes: int = 0                 # ticks whose MPC status differs
    raced_ticks: list = field(default_factory=list)   # ticks beside a depth-frame fusion
    searches: int = 0
    search_mismatches: list = field(default_factory=list)
    entries: int = 0
    stopped_at: Optional[int] = None        # the entry where the core parted from the journal

    @property
    def bit_for_bit(self) -> bool:
        return self.ticks > 0 and self.identical == self.ticks and self.stopped_at is None

    def summary(self) -> dict:
        return {"ticks": self.ticks, "identical": self.identical,
                "bit_for_bit": self.bit_for_bit,
                "first_divergence": None if self.first is None else vars(self.first),
                "max_thrust_diff": self.max_thrust_diff,
                "max_rate_diff_radps": self.max_rate_diff_radps,
                "max_attitude_diff": self.max_attitude_diff,
                "status_changes": self.status_changes,
                "ticks_beside_a_depth_frame": len(self.raced_ticks),
                "searches": self.searches, "search_mismatches": self.search_mismatches,
                "entries": self.entries, "stopped_at_entry": self.stopped_at}


def load_recorded_config(path: Path, overrides: Optional[dict] = None):
    """The ServiceConfig the recording was made with, with overrides (a nested mapping)."""
    from kinojgm_onboard.config import ServiceConfig
    from kinojgm_onboard.settings import from_mapping
    text = read_attachment(path, "config.yaml")
    if text is None:
        raise ReplayError(f"{path}: no config.yaml attachment (not a service recording)")
    data = yaml.safe_load(text.decode())
    for key, value in _flatten(overrides or {}):
        node = data
        for part in key[:-1]:
            node = node.setdefault(part, {})
        node[key[-1]] = value
    return from_mapping(ServiceConfig, data, source=f"{path}:config.yaml")


def _flatten(d: dict, prefix: tuple = ()):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _flatten(v, prefix + (k,))
        else:
            yield prefix + (k,), v


def read_journal(paths: Sequence[Path]) -> list[dict]:
    """The journal's entries of one run's files (oldest first), in seq order."""
    entries = [e for p in paths for _, _, e in iter_json(p, ["/kinojgm/core"])]
    entries.sort(key=lambda e: e["seq"])
    seqs = [e["seq"] for e in entries]
    if seqs and seqs != list(range(seqs[0], seqs[0] + len(seqs))):
        raise ReplayError("the journal has gaps (a file of the run is missing, or the "
                          "recorder dropped entries): pass every file of the run, in order")
    if seqs and seqs[0] != 0:
        raise ReplayError(f"the journal starts at entry {seqs[0]}: pass the run's first file too")
    return entries


def build_core(path: Path, cfg, search_again: bool, entries: list[dict]):
    """The core as the service built it (service/app.py: _build_map, start, _warm_up)."""
    from kinojgm_onboard.autonomy import Autonomy, mission_map, observed_space_for
    from kinojgm_onboard.compiled import SolverCache
    from kinojgm_onboard.control.gp import GPResidual
    from kinojgm_onboard.mapping.observed_space import DepthCamera
    m = cfg.mapping
    boxes = None
    if m.prior_file:
        prior = read_attachment(path, "prior_map.npz")
        if prior is None:
            raise ReplayError(f"{path}: the config has a prior map the recording does not carry")
        with np.load(io.BytesIO(prior)) as data:
            boxes = np.asarray(data["boxes"], float)
    vmap = mission_map(cfg, boxes)
    gp = None
    if cfg.mpc.model == "gp_mpc":
        blob = read_attachment(path, "gp_model.npz")
        if blob is None:
            raise ReplayError(f"{path}: mpc.model gp_mpc but no gp_model.npz attachment")
        gp = GPResidual.load(io.BytesIO(blob))
    observed = observed_space_for(cfg)
    auto = Autonomy(cfg, vmap, gp, np.random.default_rng(0), planner="kino_jss",
                    clock=time.perf_counter, observed=observed)
    meta = read_metadata(path)
    if meta.get("solver") == "compiled":
        cache_dir = meta.get("solver_cache_dir") or None
        auto.mpc.use_compiled(SolverCache(Path(cache_dir) if cache_dir else None), True)
    camera = DepthCamera(m.camera_fov_deg, m.camera_pixels, m.camera_range_m)
    auto.warm_up(np.asarray(m.origin_m) + 0.5 * np.asarray(m.size_m))
    use_recorded_searches(auto, entries, search_again)
    return auto, camera


def use_recorded_searches(auto, entries: list[dict], search_again: bool = False) -> None:
    """The core's planners answer with the journal's search results, in their order
    (searching again beside them, and only comparing, with search_again)."""
    results: dict[str, list] = {}
    for e in entries:
        if e["call"] == "search":
            a = unpack(e["args"])
            results.setdefault(a["planner"], []).append(unpack_result(a["result"]))
    auto.planner = RecordedPlanner(auto.planner.name, results.get(auto.planner.name, []),
                                   auto.planner if search_again else None)
    if auto.recovery is not None:
        auto.recovery = RecordedPlanner(auto.recovery.name,
                                        results.get(auto.recovery.name, []),
                                        auto.recovery if search_again else None)


def replay(paths: Sequence[str | Path], search_again: bool = False,
           overrides: Optional[dict] = None,
           progress: Optional[Callable[[int, int], None]] = None) -> ReplayReport:
    """Re-run the core on the recording (all files of one run, oldest first)."""
    paths = [Path(p) for p in paths]
    meta = read_metadata(paths[0])
    if meta.get("replayable", "True") != "True":
        raise ReplayError(f"{paths[0]}: {meta.get('source', 'this recording')} is for viewing "
                          f"and plotting only: {meta.get('why_not_replayable', '')}")
    cfg = load_recorded_config(paths[0], overrides)
    entries = read_journal(paths)
    auto, camera = build_core(paths[0], cfg, search_again, entries)
    return replay_journal(auto, camera, entries, progress)


def replay_journal(auto, camera, entries: list[dict],
                   progress: Optional[Callable[[int, int], None]] = None) -> ReplayReport:
    """Feed a core built as the recorded one was (its planners answering from the
    journal: use_recorded_searches) the journal's entries, decoded JSON-ready dicts in
    seq order, and compare each tick's setpoint with the recorded output."""
    report = ReplayReport(entries=len(entries))
    reqs: dict[int, object] = {}
    routes: dict[int, object] = {}
    split_rng = np.random.default_rng(0)         # as service/app.py's _gp_loop
    snapshot = None
    last: Optional[tuple] = None                  # (tick, sp) awaiting its recorded output
    fusing: list[int] = []                        # seq where each depth frame began
    control_seqs: list[tuple[int, int]] = []      # (seq, tick)
    recent: deque = deque(maxlen=CALLS_BEFORE)    # "seq call" of the last entries
    for i, e in enumerate(entries):
        call, a = e["call"], unpack(e["args"])
        recent.append(f"{e['seq']} {call}")
        if call == "set_goal":
            auto.set_goal(a["goal_W_m"])
        elif call == "hold":
            auto.hold(a["p_W_m"])
        elif call == "plan_request":
            reqs[e["seq"]] = auto.plan_request(a["t_s"], a["x"], a["e_f"])
        elif call in ("solve", "accept") and reqs.get(a["request"]) is None:
            # the replayed core asked for no search where the service did: what follows
            # would replay a different flight
            report.stopped_at = e["seq"]
            if report.first is None:
                report.first = Divergence(report.ticks, float(e["t_s"]),
                                          f"no plan request where the recording has one "
                                          f"(entry {a['request']})", list(recent))
            break
        elif call == "solve":
            routes[a["request"]] = auto.solve(reqs[a["request"]])
            report.searches += 1
        elif call == "accept":
            auto.accept(a["t_s"], reqs[a["request"]], routes.get(a["request"]))
        elif call == "prepare":
            auto.prepare(a["t_s"], a["e_f"])
        elif call == "control":
            sp = auto.control(a["t_s"], a["x"], a["e_f"], a["state_age_s"],
                              a.get("airborne", True))   # (not journaled before 2026-12-24)
            last = (report.ticks, sp)
            control_seqs.append((e["seq"], report.ticks))
            report.ticks += 1
        elif call == "output":
            if last is None:
                raise ReplayError(f"entry {e['seq']}: an output without its tick")
            had_diverged = report.first is not None
            _compare(report, last[0], last[1], a)
            if report.first is not None and not had_diverged:
                report.first.calls_before = list(recent)
            last = None
        elif call == "imu":
            auto.observe_imu(a["t_s"], a["f_B_mps2"], a["q_WB"], a["thrust_cmd"],
                             a["e_f_W_mps2"])
        elif call == "depth_frame":
            if a["points_W_m"] is None:
                raise ReplayError("recorded with recording.depth_frames off: the depth "
                                  "frames a sensed-map replay needs are not in it")
            auto.add_depth_frame(camera, a["p_W_m"], a["q_WB"], a["points_W_m"])
            fusing.append((a["began"], e["seq"]))
        elif call == "hover_thrust_first_guess":
            auto.hover_thrust_first_guess(a["hover_thrust"])
        elif call == "gp_snapshot":
            snapshot = auto.gp_snapshot(a["t_s"], split_rng)
        elif call == "gp_offer":
            auto.gp_offer(a["candidate"], snapshot)
        elif call == "solver_compiled":
            from kinojgm_onboard.compiled import SolverCache
            auto.mpc.use_compiled(SolverCache(), True)
        elif call != "search":
            raise ReplayError(f"entry {e['seq']}: unknown call {call!r} (a newer recording?)")
        if progress is not None and i % 500 == 0:
            progress(i, len(entries))
    for began, ended in fusing:
        report.raced_ticks += [tick for seq, tick in control_seqs if began <= seq < ended]
    for planner in (auto.planner, auto.recovery):
        if isinstance(planner, RecordedPlanner):
            report.search_mismatches += [(planner.name, *m) for m in planner.mismatches]
    return report


def _compare(report: ReplayReport, tick: int, sp, rec: dict) -> None:
    dq = float(np.max(np.abs(sp.q_WB - rec["q_WB"])))
    dw = float(np.max(np.abs(sp.w_B_radps - rec["w_B_radps"])))
    dt = abs(float(sp.thrust) - float(rec["thrust"]))
    same_status = sp.mpc_status == rec["mpc_status"]
    report.max_attitude_diff = max(report.max_attitude_diff, dq)
    report.max_rate_diff_radps = max(report.max_rate_diff_radps, dw)
    report.max_thrust_diff = max(report.max_thrust_diff, dt)
    report.status_changes += int(not same_status)
    if dq == 0.0 and dw == 0.0 and dt == 0.0 and same_status:
        report.identical += 1
    elif report.first is None:
        what = [f"{name} differs by {d:.3g}" for name, d in
                (("attitude", dq), ("rates", dw), ("thrust", dt)) if d > 0]
        if not same_status:
            what.append(f"MPC status {sp.mpc_status} != {rec['mpc_status']}")
        report.first = Divergence(tick, float(rec["t_s"]), "; ".join(what))
