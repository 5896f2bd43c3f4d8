"""The core's inputs, in the order it took them: what `kinojgm-onboard replay` re-runs.

The clock-free core (autonomy.py) is deterministic given its inputs: the calls the service
makes into it (goals, holds, plan requests, searches' results, control ticks, MPC
preparations, IMU samples, depth frames, the online GP's refits), in their order. The
core hands each call to a :class:`CoreJournal` where it takes effect (under its lock,
for the calls that share state across threads), so the order written is the order of
effect. A search's wall-clock budget makes its result depend on the machine: the
searches' results are journaled too (:class:`RecordingPlanner`) and a replay takes them
(:class:`RecordedPlanner`) unless asked to search again.

Entries are plain dicts (JSON); arrays travel as raw little-endian bytes in base64, so a
replay sees bit-for-bit the values the service saw (NaN and inf included).
"""

from __future__ import annotations

import base64
import io
import threading
from collections import deque
from typing import Any, Callable, Optional

import numpy as np

from kinojgm_onboard.control.gp import GPResidual
from kinojgm_onboard.planning.route import KinoRoute
from kinojgm_onboard.planning.search import SearchResult, SearchStatus

SCHEMA = 1


def pack_array(a) -> dict:
    """An array as {dtype, shape, b64} (exact; f8 stays f8)."""
    a = np.asarray(a)                     # tobytes() writes C order whatever the layout
    if a.dtype.byteorder == ">":
        a = a.astype(a.dtype.newbyteorder("<"))
    return {"dtype": a.dtype.str, "shape": list(a.shape),
            "b64": base64.b64encode(a.tobytes()).decode("ascii")}


def unpack_array(d: dict) -> np.ndarray:
    return np.frombuffer(base64.b64decode(d["b64"]), dtype=np.dtype(d["dtype"])).reshape(
        d["shape"]).copy()


def pack(value: Any) -> Any:
    """A journal value: arrays packed, floats kept exactly (JSON's repr round-trips),
    non-finite floats as arrays (JSON has no NaN)."""
    if isinstance(value, np.ndarray):
        return {"array": pack_array(value)}
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if np.isfinite(v) else {"array": pack_array(np.array(v))}
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, KinoRoute):
        return {"route": {"t0_s": pack(value.t0_s), "coefs": pack(value.coefs),
                          "durations_s": pack(value.durations_s),
                          "e_f_W_mps2": pack(value.e_f_W_mps2)}}
    if isinstance(value, GPResidual):
        buf = io.BytesIO()
        value.save(buf)
        return {"gp_npz": base64.b64encode(buf.getvalue()).decode("ascii")}
    if isinstance(value, (list, tuple)):
        return [pack(v) for v in value]
    if isinstance(value, dict):
        return {k: pack(v) for k, v in value.items()}
    return value


def unpack(value: Any) -> Any:
    if isinstance(value, dict):
        if set(value) == {"array"}:
            a = unpack_array(value["array"])
            return a[()] if a.shape == () else a
        if set(value) == {"gp_npz"}:
            return GPResidual.load(io.BytesIO(base64.b64decode(value["gp_npz"])))
        if set(value) == {"route"}:
            r = value["route"]
            return KinoRoute(float(unpack(r["t0_s"])), unpack(r["coefs"]),
                             unpack(r["durations_s"]), unpack(r["e_f_W_mps2"]))
        return {k: unpack(v) for k, v in value.items()}
    if isinstance(value, list):
        return [unpack(v) for v in value]
    return value


class CoreJournal:
    """Numbered entries, appended from any thread (cheap: arrays copied, a deque append;
    the encoding waits for the recorder's thread, which drains them). ``clock`` stamps
    each entry with the service's time."""

    def __init__(self, clock: Callable[[], float], maxlen: int = 200_000) -> None:
        self.clock = clock
        self._next = 0
        self._lock = threading.Lock()      # seq and append together: one order for all
        self.pending: deque = deque(maxlen=maxlen)
        self.dropped = 0                   # entries lost to a full queue (recorder stalled)

    def __call__(self, call: str, **args: Any) -> int:
        entry = {"call": call, "args": {k: v.copy() if isinstance(v, np.ndarray) else v
                                        for k, v in args.items()}}
        with self._lock:
            seq, self._next = self._next, self._next + 1
            entry["seq"], entry["t_s"] = seq, self.clock()
            if len(self.pending) == self.pending.maxlen:
                self.dropped += 1
            self.pending.append(entry)
        return seq

    def position(self) -> int:
        """The seq the next entry will get."""
        return self._next

    def take(self) -> Optional[dict]:
        """The oldest entry not yet taken, encoded (JSON-ready), or None."""
        try:
            entry = self.pending.popleft()
        except IndexError:
            return None
        entry["args"] = pack(entry["args"])
        return entry

    def drain(self) -> list[dict]:
        """Every entry not yet taken, encoded."""
        out = []
        while (entry := self.take()) is not None:
            out.append(entry)
        return out


def pack_result(res: SearchResult) -> dict:
    return {"status": res.status.value, "route": res.route, "expansions": res.expansions,
            "insertions": res.insertions, "jump_steps": res.jump_steps,
            "message": res.message}


def unpack_result(d: dict) -> SearchResult:
    return SearchResult(SearchStatus(d["status"]), d["route"], int(d["expansions"]),
                        int(d["insertions"]), int(d["jump_steps"]), d["message"])


class RecordingPlanner:
    """A route planner whose every result goes into the journal ("search")."""

    def __init__(self, inner, journal: CoreJournal) -> None:
        self.inner, self.journal = inner, journal
        self.name = inner.name

    def plan(self, vmap, problem, clock, clearance_m=None, budget_scale: float = 1.0):
        res = self.inner.plan(vmap, problem, clock, clearance_m, budget_scale)
        self.journal("search", planner=self.name, result=pack_result(res))
        return res

    def __getattr__(self, name: str):
        return getattr(self.inner, name)


class RecordedPlanner:
    """Replays the journaled results of one planner, in order (``searched`` again when a
    replay searches for itself: then the journal's results are only compared)."""

    def __init__(self, name: str, results: list[SearchResult],
                 inner: Optional[object] = None) -> None:
        self.name, self.inner = name, inner
        self._results = deque(results)
        self.mismatches: list[tuple[int, str]] = []      # (search index, what differs)
        self._n = 0

    def plan(self, vmap, problem, clock, clearance_m=None, budget_scale: float = 1.0):
        if not self._results:
            raise ReplayError(f"{self.name}: more searches than the recording holds")
        recorded = self._results.popleft()
        self._n += 1
        if self.inner is None:
            return recorded
        res = self.inner.plan(vmap, problem, clock, clearance_m, budget_scale)
        if res.status is not recorded.status:
            self.mismatches.append((self._n, f"{res.status.value} != {recorded.status.value}"))
        return res

    def __getattr__(self, name: str):
        if self.inner is None:
            raise AttributeError(name)
        return getattr(self.inner, name)


class ReplayError(RuntimeError):
    """A recording this code cannot replay (say why)."""
