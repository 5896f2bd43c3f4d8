"""The flight controller's rate-loop time constants, estimated in flight.

The MPC predicts the body rates as a first-order response to its rate commands
(model.rate_command_dynamics). How fast that response is depends on the airframe's
inertia, the rate gains and the motors, none of which the service is told. Between two
control ticks the command is held, so the exact discretisation of a first-order lag is
  w_k - w_{k-1} = b (c_{k-1} - w_{k-1}),   b = 1 - exp(-dt / tau)
per axis: a regression of the rate change on the command's lead, solved by recursive
least squares with exponential forgetting. Only ticks where the command leads the rate
by enough to tell (EXCITATION_RADPS) count, and the estimate is used once their weight
adds up (MIN_WEIGHT); a real rate loop is not first order (its integrator, the motors),
so this is the first-order lag that fits it best at the control rate.
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np

EXCITATION_RADPS = 0.05      # |c - w| below this tells nothing about the lag
MIN_WEIGHT = 2.0             # sum of squared leads (rad^2/s^2) before the estimate is used
FORGET_S = 20.0              # the estimate's memory
TAU_RANGE_S = (0.02, 1.0)


class RateResponseEstimator:
    """Per-axis first-order time constants of the rate loop, from ticks of (w, c)."""

    def __init__(self, initial_tau_s: np.ndarray) -> None:
        self.tau_s = np.asarray(initial_tau_s, float).copy()      # (3,)
        self._sxy = np.zeros(3)
        self._sxx = np.zeros(3)
        self._last: Optional[tuple[float, np.ndarray, np.ndarray]] = None

    @property
    def confident(self) -> np.ndarray:
        """(3,) bool: axes whose estimate has enough weight to be used."""
        return self._sxx >= MIN_WEIGHT

    def update(self, t_s: float, w_B_radps: np.ndarray, w_cmd_B_radps: np.ndarray) -> np.ndarray:
        """The measured rates w (3,) at a tick and the rate command c (3,) sent at it (held
        until the next). Returns the time constants (3,) s to predict with."""
        w, c = np.asarray(w_B_radps, float), np.asarray(w_cmd_B_radps, float)
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(c))):
            self._last = None
            return self.tau_s
        last, self._last = self._last, (t_s, w.copy(), c.copy())
        if last is None:
            return self.tau_s
        t0, w0, c0 = last
        dt = t_s - t0
        if not 0.0 < dt <= 0.2:
            return self.tau_s
        lead, change = c0 - w0, w - w0
        use = np.abs(lead) >= EXCITATION_RADPS
        keep = math.exp(-dt / FORGET_S)
        self._sxy = keep * self._sxy + np.where(use, lead * change, 0.0)
        self._sxx = keep * self._sxx + np.where(use, lead * lead, 0.0)
        ok = self.confident
        b = np.clip(self._sxy[ok] / self._sxx[ok], 1e-3, 0.999)
        self.tau_s[ok] = np.clip(-dt / np.log(1.0 - b), *TAU_RANGE_S)
        return self.tau_s
