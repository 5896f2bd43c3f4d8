"""The commands sent at recent ticks, each held until the next: what the rate-loop estimate
(estimation/rate_response.py) and the state the next command meets (control/dead_time.py)
both read back.

Sans-IO and clock-free: times are the caller's. A record is ascending in time; it keeps
the newest command sent before a horizon (it is held over the horizon) and drops older.
"""

from __future__ import annotations

from collections import deque

import numpy as np


class HeldCommands:
    """(t_s, command) pairs, ascending; each command held until the next one's time."""

    def __init__(self) -> None:
        self._sent: deque[tuple[float, np.ndarray]] = deque()

    def __len__(self) -> int:
        return len(self._sent)

    def clear(self) -> None:
        self._sent.clear()

    def append(self, t_s: float, command: np.ndarray) -> None:
        """A command (k,) sent at t_s, after every one recorded."""
        self._sent.append((float(t_s), np.asarray(command, float).copy()))

    def keep_from(self, horizon_s: float) -> None:
        """Forget what no question from horizon_s on can reach: the commands sent before
        the last one sent at or before it."""
        while len(self._sent) > 1 and self._sent[1][0] <= horizon_s:
            self._sent.popleft()

    @property
    def first_s(self) -> float:
        """The oldest send time recorded (raises when empty)."""
        return self._sent[0][0]

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Send times (n,) and commands (n, k)."""
        return (np.array([t for t, _ in self._sent]),
                np.array([c for _, c in self._sent]))


def held_mean(t_sent: np.ndarray, c_sent: np.ndarray, a_s: np.ndarray,
              b_s: np.ndarray) -> np.ndarray:
    """The mean over [a_j, b_j] of the command held from each send time: t_sent (n,)
    ascending, c_sent (n, 3), each held until the next (the last one on); a_s, b_s (J,)
    with t_sent[0] <= a_j < b_j. Returns (J, 3)."""
    starts = t_sent[None, :]
    ends = np.r_[t_sent[1:], np.inf][None, :]
    overlap = np.clip(np.minimum(b_s[:, None], ends) - np.maximum(a_s[:, None], starts),
                      0.0, None)                                    # (J, n)
    return overlap @ c_sent / (b_s - a_s)[:, None]
