"""The nominal force n_f: the mean of the force estimates over a short window (Sec. III-D).

The paper models the estimate as e_f,k = n_f + w_k, with n_f "a constant value calculated
in short duration" and w_k zero-mean noise (Eq. 2, 3), and Fig. 8 plots n_f. The route
and the MPC's horizon need what the force will be over the next seconds: its expected
value n_f, not one sample e_f,k. Fed one sample each tick, the MPC chased the noise: at
0.27 m/s^2 of noise the thrust swung between 0.06 and 0.9 from tick to tick, and on a
held-out case (seed 1900017) the vehicle cut a turn into a pillar (docs/notes.md).

Sans-IO and clock-free: each sample carries its own time.
"""

from __future__ import annotations

from collections import deque
from typing import Optional

import numpy as np


class NominalForce:
    """n_f (ENU, m/s^2): the mean of the samples of the last ``window_s`` before the
    newest one (window_s 0: the newest sample alone)."""

    def __init__(self, window_s: float) -> None:
        if not window_s >= 0.0:
            raise ValueError(f"the nominal force's window must be >= 0 s, got {window_s}")
        self.window_s = float(window_s)
        self._samples: deque[tuple[float, np.ndarray]] = deque()

    def add(self, t_s: float, e_f_W_mps2: np.ndarray) -> np.ndarray:
        """One estimate e_f (3,) taken at t_s; returns n_f (3,). A sample older than the
        newest one (a clock that went back) starts the window again."""
        e_f = np.asarray(e_f_W_mps2, float).reshape(3)
        if self._samples and t_s < self._samples[-1][0]:
            self.reset()
        self._samples.append((float(t_s), e_f.copy()))
        while self._samples[0][0] <= t_s - self.window_s and len(self._samples) > 1:
            self._samples.popleft()
        return self.value()

    def value(self) -> Optional[np.ndarray]:
        """n_f (3,), or None before the first sample."""
        if not self._samples:
            return None
        return np.mean([e_f for _, e_f in self._samples], axis=0)

    def reset(self) -> None:
        self._samples.clear()
