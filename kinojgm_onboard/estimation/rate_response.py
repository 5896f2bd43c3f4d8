"""The flight controller's rate-loop time constants and dead time, estimated in flight.

The MPC predicts the body rates as a first-order response to its rate commands
(model.rate_command_dynamics). How fast that response is depends on the airframe's
inertia, the rate gains and the motors, none of which the service is told. Between two
control ticks the command is held, so the exact discretisation of a first-order lag is
  w_k - w_{k-1} = b (c_{k-1} - w_{k-1}),   b = 1 - exp(-dt / tau)
per axis: a regression of the rate change on the command's lead, solved by recursive
least squares with exponential forgetting. Only ticks where the command leads the rate
by enough to tell (EXCITATION_RADPS) count, and the estimate is used once their weight
adds up (MIN_WEIGHT); a real rate loop is not first order (its integrator, the motors),
so this is the first-order lag that fits it best at the control rate. The ticks' dt
varies (a service wakes on odometry, 45-70 ms apart in a loop-back flight), so b is
turned into tau with the mean dt of the ticks it was fitted on, weighted as they weigh
in b: turned with the newest tick's dt, tau followed each tick's interval (0.17-0.23 s
tick to tick at a steady 0.19) and the MPC's model with it.

A rate loop can also answer late: the link, the motors' spin-up and a slow rate P
(RotorPy's PX4 SIH airframe makes 10 % of a rate step only after 58 ms) delay the
response to a command by a dead time d. Then the rate follows the command that was sent
d earlier, c(t - d), and the regression above, blind to it, fits a slower lag instead;
an MPC that believes its command acts at once keeps pushing while the rate lags, then
reverses late, and the vehicle rocks between the rate bounds (tilted 45.9 degrees
against the MPC's 35 in a loop-back flight). So the same regression runs for each
candidate d of DEAD_TIMES_S on the command as it arrives, its mean over the tick
interval taken from the commands sent, and the d whose lag fits the roll and pitch
rates best is the dead time (control/dead_time.py solves from the state the next
command will meet). The candidates are compared over the ticks whose commands back to
t - 0.1 s are known; the plain regression (d = 0) runs on every tick, as it did alone,
and gives the lag whenever the dead time found is 0.

The rates are taken at the time they were measured, the commands at the tick that sent
them: the odometry a tick flies on is some milliseconds old, by an amount that grows
when the computer is busy (47 ms at the p99 in a CI run, docs/bench/ci_failure). The
dead time learnt is then the rate loop's behind the tick's command, not that plus the
odometry's typical age, which the tick predicts through itself (control/dead_time.py).
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np

from kinojgm_onboard.estimation.held_commands import HeldCommands, held_mean

EXCITATION_RADPS = 0.05      # |c - w| below this tells nothing about the lag
MIN_WEIGHT = 2.0             # sum of squared leads (rad^2/s^2) before the estimate is used
FORGET_S = 20.0              # the estimate's memory
TAU_RANGE_S = (0.02, 1.0)
DEAD_TIMES_S = np.round(np.arange(0.0, 0.1001, 0.01), 3)   # (J,) candidate dead times
MAX_TICK_S = 0.2             # a longer gap between ticks breaks the sequence


class RateResponseEstimator:
    """Per-axis first-order time constants of the rate loop and its dead time, from ticks
    of (w, c)."""

    def __init__(self, initial_tau_s: np.ndarray, estimate_dead_time: bool = True) -> None:
        self.tau_s = np.asarray(initial_tau_s, float).copy()      # (3,)
        self.dead_time_s = 0.0                   # until the candidates are told apart
        self._candidates = DEAD_TIMES_S if estimate_dead_time else np.array([0.0])
        # the plain regression (d = 0) over every tick, as the lag alone is fitted
        self._sxy0, self._sxx0 = np.zeros(3), np.zeros(3)
        # each candidate's over the ticks whose commands back to t - d_max are known, so
        # that their residuals compare over the same ticks
        n = len(self._candidates)
        self._sxy, self._sxx = np.zeros((n, 3)), np.zeros((n, 3))
        # sum of dt weighted as sxx: the fitted ticks' mean interval is sdt / sxx
        self._sdt0, self._sdt = np.zeros(3), np.zeros((n, 3))
        self._syy = np.zeros(3)
        self._last: Optional[tuple[float, np.ndarray, bool]] = None   # (t, w, answers)
        self._sent = HeldCommands()                  # the rate commands, as sent

    @property
    def confident(self) -> np.ndarray:
        """(3,) bool: axes whose estimate has enough weight to be used."""
        return self._sxx0 >= MIN_WEIGHT

    def _break(self) -> None:
        self._last = None
        self._sent.clear()

    def update(self, t_s: float, w_B_radps: np.ndarray, w_cmd_B_radps: np.ndarray,
               answers: bool = True, state_age_s: float = 0.0) -> np.ndarray:
        """A tick at t_s: the rates w (3,) measured state_age_s before it, and the rate
        command c (3,) sent at it (held until the next); answers: whether the vehicle can
        answer c until the next tick (not on the ground, not with its thrust at a bound,
        where the rotors have no torque to spare: such ticks taught a lag of 1 s, the
        bound, in a loop-back take-off). Returns the time constants (3,) s to predict
        with; the dead time is ``dead_time_s``."""
        w, c = np.asarray(w_B_radps, float), np.asarray(w_cmd_B_radps, float)
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(c)) and
                0.0 <= state_age_s <= MAX_TICK_S):
            self._break()
            return self.tau_s
        t_w = t_s - state_age_s
        last, self._last = self._last, (t_w, w.copy(), bool(answers))
        if last is not None and not 0.0 < t_w - last[0] <= MAX_TICK_S:
            self._sent.clear()
            last = None
        if last is not None and last[2] and self._sent:
            self._fold(last[0], last[1], t_w, w)
        self._sent.append(t_s, c)
        self._sent.keep_from(t_w - MAX_TICK_S - self._candidates[-1])   # the next fold's reach
        return self.tau_s

    def _fold(self, t0: float, w0: np.ndarray, t1: float, w1: np.ndarray) -> None:
        """The interval [t0, t1] between two rate measurements: its rate change against
        each candidate's command."""
        d = self._candidates
        t_sent, c_sent = self._sent.arrays()
        # every candidate's commands known: each one's held command (J, 3), d[0] = 0's first
        known = len(d) > 1 and t_sent[0] <= t0 - d[-1] + 1e-9
        held = held_mean(t_sent, c_sent, t0 - d, t1 - d) if known else None
        if known:
            c0 = held[0]
        elif t_sent[0] <= t0 + 1e-9:          # the commands held over it, sent at ticks
            c0 = held_mean(t_sent, c_sent, np.array([t0]), np.array([t1]))[0]
        else:                                  # measured before the first one known
            c0 = c_sent[-1]
        change, dt = w1 - w0, t1 - t0
        use = np.abs(c0 - w0) >= EXCITATION_RADPS                    # the same ticks for all
        keep = math.exp(-dt / FORGET_S)
        self._sxy0 = keep * self._sxy0 + np.where(use, (c0 - w0) * change, 0.0)
        self._sxx0 = keep * self._sxx0 + np.where(use, (c0 - w0) ** 2, 0.0)
        self._sdt0 = keep * self._sdt0 + np.where(use, (c0 - w0) ** 2 * dt, 0.0)
        if known:
            lead = held - w0                                         # (J, 3)
            self._sxy = keep * self._sxy + np.where(use, lead * change, 0.0)
            self._sxx = keep * self._sxx + np.where(use, lead * lead, 0.0)
            self._sdt = keep * self._sdt + np.where(use, lead * lead * dt, 0.0)
            self._syy = keep * self._syy + np.where(use, change * change, 0.0)
        ok = self.confident
        sxy, sxx, sdt = self._sxy0[ok], self._sxx0[ok], self._sdt0[ok]
        if np.all(self._sxx[0, :2] >= MIN_WEIGHT):
            # the residual of each candidate's best lag, roll and pitch
            sse = np.sum(self._syy[:2] - self._sxy[:, :2] ** 2 /
                         np.maximum(self._sxx[:, :2], 1e-12), axis=1)
            j = int(np.argmin(sse))
            self.dead_time_s = float(d[j])
            if j:
                sxy, sxx, sdt = self._sxy[j, ok], self._sxx[j, ok], self._sdt[j, ok]
        b = np.clip(sxy / np.maximum(sxx, 1e-12), 1e-3, 0.999)
        dt_fitted = sdt / np.maximum(sxx, 1e-12)
        self.tau_s[ok] = np.clip(-dt_fitted / np.log(1.0 - b), *TAU_RANGE_S)
