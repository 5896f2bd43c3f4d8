"""The paper's real-time GP, online: residuals collected in flight, refits off the control
path, a refit swapped into the MPC only when it predicts held-out residuals better.

Each control tick gives one pair (Eq. 3): the velocity v_{k-1} the last tick started from,
and the acceleration the MPC's model missed over the interval,
  g_k = g_now(v_{k-1}) + (v_k - v_pred_k) / Ts,
where v_pred_k is the velocity the last tick's solution predicted (its model includes the
GP in use, g_now, so adding g_now back gives the residual of the model without it). Pairs
go into the bounded, coverage-keeping ResidualBuffer. Every ``refit_s`` a snapshot is
split (by the caller's rng) into training and held-out samples; :func:`fit_candidate`
(pure, seconds of scipy: the caller runs it on a worker) fits a GP warm-started from the
one in use, and :meth:`OnlineGP.offer` accepts it only if its held-out RMS error is below
the current model's by ``min_gain``. An accepted GP waits until the start of the next
tick, when :meth:`OnlineGP.swap_into` hands it to the MPC, so a QP never reads
half-written numbers. Not thread-safe: everything but fit_candidate belongs on the thread
that runs the control ticks (the service runs snapshot and offer on its control thread).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from kinojgm_onboard.config import OnlineGPSettings
from kinojgm_onboard.control.gp import GPResidual, ResidualBuffer
from kinojgm_onboard.control.mpc import GPMPC, MPCOutput, MPCStatus


@dataclass(frozen=True)
class GPSnapshot:
    """A refit's data at t_s: training Z, Y (n, 3) and held-out Z, Y (m, 3)."""

    t_s: float
    Z: np.ndarray
    Y: np.ndarray
    Z_held: np.ndarray
    Y_held: np.ndarray


def rms_error(gp: GPResidual, Z: np.ndarray, Y: np.ndarray) -> float:
    """RMS of the residual left unexplained by gp's mean on Z, Y (n, 3), m/s^2."""
    return float(np.sqrt(np.mean((Y - gp.mean(Z)) ** 2)))


def fit_candidate(snapshot: GPSnapshot, inducing: int, previous: GPResidual,
                  rng: np.random.Generator) -> GPResidual:
    """A GP fitted to the snapshot's training part, warm-started from previous (pure)."""
    return GPResidual.fit(snapshot.Z, snapshot.Y, inducing=inducing, rng=rng,
                          provenance={"source": "online"}, previous=previous)


class OnlineGP:
    """Collects the residual pairs, says when a refit is due, judges candidates."""

    def __init__(self, settings: OnlineGPSettings, gp: GPResidual, dt_s: float) -> None:
        self.s, self.dt_s = settings, dt_s
        self.gp = gp                            # the model the MPC flies with
        self.buffer = ResidualBuffer(cell_mps=settings.buffer_cell_mps,
                                     capacity=settings.buffer_capacity)
        self._last: Optional[tuple[float, np.ndarray, float, np.ndarray]] = None
        self._next_refit_s: Optional[float] = None
        self.refits = self.accepted = 0
        self.history: list[dict] = []           # one record per judged candidate
        self._pending: Optional[GPResidual] = None   # accepted, for the next tick

    def observe(self, t_s: float, x: np.ndarray, out: MPCOutput, lead_s: float = 0.0) -> None:
        """A control tick: its state x (13,) measured at t_s, and its output (whose
        prediction the next measurement checks), solved from lead_s after t_s (the
        state's age and the rate loop's dead time, control/dead_time.py). Measurements
        more than 1.5 Ts apart, or after a fallback, pair nothing."""
        last = self._last
        self._last = (t_s, x[3:6].copy(), t_s + lead_s, out.predicted_x[:, 3:6].copy()) \
            if out.status is MPCStatus.OK else None
        if self._next_refit_s is None:
            self._next_refit_s = t_s + self.s.refit_s
        if last is None:
            return
        t0, v0, t_pred0, V = last
        dt = t_s - t0
        if not 0.5 * self.dt_s <= dt <= 1.5 * self.dt_s:
            return
        # the prediction where this measurement was taken (it starts at t_pred0)
        tau = float(np.clip((t_s - t_pred0) / self.dt_s, 0.0, len(V) - 1.0))
        k = min(int(tau), len(V) - 2)
        v_pred = V[k] + (tau - k) * (V[k + 1] - V[k])
        g = self.gp.mean(v0[None])[0] + (x[3:6] - v_pred) / dt
        if np.all(np.abs(g) <= self.s.max_residual_mps2):
            self.buffer.add(v0[None], g[None])

    def due(self, t_s: float) -> bool:
        """A refit is due: refit_s since the last, and enough samples."""
        return self._next_refit_s is not None and t_s >= self._next_refit_s and \
            len(self.buffer) >= self.s.min_samples

    def snapshot(self, t_s: float, rng: np.random.Generator) -> GPSnapshot:
        """The buffer now, split into training and held-out parts; the next refit is due
        refit_s from t_s."""
        self._next_refit_s = t_s + self.s.refit_s
        Z, Y = self.buffer.data()
        held = rng.random(len(Z)) < self.s.holdout_fraction
        return GPSnapshot(t_s, Z[~held], Y[~held], Z[held], Y[held])

    def offer(self, candidate: GPResidual, snapshot: GPSnapshot) -> bool:
        """A refit: accepted, for the next tick, when it explains the snapshot's held-out
        residuals better than the model in use by min_gain."""
        now = rms_error(self.gp, snapshot.Z_held, snapshot.Y_held)
        new = rms_error(candidate, snapshot.Z_held, snapshot.Y_held)
        ok = new < (1.0 - self.s.min_gain) * now
        self.refits += 1
        self.accepted += ok
        self.history.append({"t_s": snapshot.t_s, "samples": int(len(snapshot.Z)),
                             "held_out": int(len(snapshot.Z_held)), "rms_in_use_mps2": now,
                             "rms_candidate_mps2": new, "accepted": bool(ok)})
        if ok:
            self._pending = candidate
        return ok

    def swap_into(self, mpc: GPMPC) -> bool:
        """At the start of a tick, on the control thread: an accepted GP into the MPC (and
        residuals are measured against it from now on). True when one was swapped in."""
        pending, self._pending = self._pending, None
        if pending is None:
            return False
        mpc.set_gp(pending)
        self.gp = pending
        return True

    def refit_now(self, t_s: float, inducing: int, rng: np.random.Generator) -> Optional[bool]:
        """A due refit done at once, in the caller's thread (the benchmarks' form of what the
        service runs on a worker): whether it was accepted, or None when none was due."""
        if not self.due(t_s):
            return None
        snap = self.snapshot(t_s, rng)
        return self.offer(fit_candidate(snap, inducing, self.gp, rng), snap)
