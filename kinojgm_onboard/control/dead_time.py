"""The commands in flight: the state the tick's command will meet.

A rate loop with dead time d (estimation/rate_response.py) answers a command sent at t
only from t + d; until then the vehicle flies the commands sent before it. An MPC that
solves from the state measured at t believes its first input acts at once, so against a
late rate loop it keeps pushing while the rates lag and reverses late. Here the MPC's
initial state is the one at t + d instead, predicted from the measured state through
the commands still in flight by the MPC's own model (model.rate_command_rk4): a Smith
predictor's idea, applied to the initial-value embedding. The prediction starts where
the state was measured, not at the tick: odometry that waited in a busy computer is
flown on through its age as well (a CI run's p99 was 47 ms, docs/bench/ci_failure).
With d = 0 and a fresh state it is the measured state itself.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from kinojgm_onboard.estimation.held_commands import HeldCommands
from kinojgm_onboard.model import rate_command_rk4

MAX_STEP_S = 0.02            # the prediction's RK4 step


class CommandsInFlight:
    """The MPC inputs sent at recent ticks, to predict through the dead time."""

    def __init__(self, keep_s: float) -> None:
        self.keep_s = keep_s                       # how far back the inputs are kept
        self._sent = HeldCommands()

    def clear(self) -> None:
        self._sent.clear()

    def sent(self, t_s: float, u: Optional[np.ndarray]) -> None:
        """The input u (4,) = [a_c m/s^2, w_cmd_B (3) rad/s] sent at t_s and held until the
        next; None when what the vehicle flies from t_s is not an MPC input (a fallback),
        which breaks the record."""
        if u is None or not np.all(np.isfinite(u)):
            self._sent.clear()
            return
        self._sent.append(t_s, u)
        self._sent.keep_from(t_s - self.keep_s)

    def state_at(self, x: np.ndarray, t_x_s: float, t_s: float, dead_time_s: float,
                 e_f: np.ndarray, tau_s: np.ndarray) -> Optional[np.ndarray]:
        """The state (13,) at t_s + dead_time_s that a command sent at t_s will meet, from
        x (13,) measured at t_x_s <= t_s: flown with the input sent at each time s - d for
        s in [t_x_s, t_s + d], e_f (3,) held and the rate lag tau_s (3,). None when the
        inputs sent since t_x_s - d are not all known."""
        t_end = t_s + dead_time_s
        if t_end - t_x_s <= 1e-9:
            return np.asarray(x, float)
        if not self._sent or self._sent.first_s > t_x_s - dead_time_s + 1e-9:
            return None
        times, inputs = self._sent.arrays()
        # where the vehicle's input changes in (t_x, t_s + d): a send time plus d
        switch = times + dead_time_s
        switch = switch[(switch > t_x_s) & (switch < t_end)]
        edges = np.r_[t_x_s, switch, t_end]
        x = np.asarray(x, float).copy()
        for a, b in zip(edges[:-1], edges[1:]):
            if b - a <= 1e-9:
                continue
            i = int(np.searchsorted(times, a - dead_time_s + 1e-9, side="right")) - 1
            u = inputs[i]
            n = int(np.ceil((b - a) / MAX_STEP_S))
            for _ in range(n):
                x = rate_command_rk4(x, u, e_f, (b - a) / n, tau_s)
        x[6:10] /= np.linalg.norm(x[6:10])
        return x
