"""Which force estimate the controller uses: the external one while it is fresh, else the
built-in observer, else none (zero). The choice is reported in telemetry. The external
estimates are used as their nominal force n_f, their mean over a short window
(estimation/nominal_force.py); the observer is a low-pass filter of its own.

An external estimate is a command in disguise (e_f = [8, 8, 0] m/s^2 tilts an open-loop
hover by 50 degrees), so it is bounded in norm (``max_force_mps2``) and in how fast it
may move from the estimate in use (``max_force_rate_mps3``)."""

from __future__ import annotations

from typing import Optional

import numpy as np

from kinojgm_onboard.config import EstimationSettings
from kinojgm_onboard.estimation.nominal_force import NominalForce


class ForceSource:
    """Holds the latest external estimate and the observer's, each with its time."""

    def __init__(self, settings: EstimationSettings) -> None:
        self.timeout_s = settings.external_timeout_s
        self.limit = settings.max_force_mps2
        self.rate_limit = settings.max_force_rate_mps3
        self._external: Optional[tuple[float, np.ndarray, str]] = None   # (t, n_f, source)
        self._nominal = NominalForce(settings.nominal_force_window_s)
        self._observer: Optional[tuple[float, np.ndarray]] = None
        self.rejected = 0
        self.limited = 0             # estimates clipped in norm or slewed

    def external(self, t_s: float, e_f_W: np.ndarray, source: str = "external") -> bool:
        """An estimate (3,) ENU received at t_s; non-finite ones are refused, the rest
        bounded in norm and slew-limited from the estimate in use, then averaged into n_f.
        A stale external estimate's window is not carried over to the next one."""
        e_f = np.asarray(e_f_W, float).reshape(-1)
        if e_f.shape != (3,) or not np.all(np.isfinite(e_f)):
            self.rejected += 1
            return False
        prev, _ = self.current(t_s)
        dt = self.timeout_s if self._external is None else \
            float(np.clip(t_s - self._external[0], 0.0, self.timeout_s))
        bounded = _clip_norm(prev + _clip_norm(e_f - prev, self.rate_limit * dt), self.limit)
        self.limited += int(not np.allclose(bounded, e_f))
        if self._external is None or t_s - self._external[0] > self.timeout_s:
            self._nominal.reset()
        self._external = (t_s, self._nominal.add(t_s, bounded), source)
        return True

    def observer(self, t_s: float, e_f_W: np.ndarray) -> None:
        self._observer = (t_s, _clip_norm(np.asarray(e_f_W, float), self.limit))

    def current(self, t_s: float) -> tuple[np.ndarray, str]:
        """(e_f (3,), the source in use: 'external:<name>' (its n_f), 'observer' or
        'none')."""
        if self._external is not None and t_s - self._external[0] <= self.timeout_s:
            return self._external[1].copy(), f"external:{self._external[2]}"
        if self._observer is not None and t_s - self._observer[0] <= self.timeout_s:
            return self._observer[1].copy(), "observer"
        return np.zeros(3), "none"


def _clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v * (limit / n) if n > limit else v
