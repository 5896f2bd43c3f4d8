"""Which force estimate the controller uses: the external one while it is fresh, else the
built-in observer, else none (zero). The choice is reported in telemetry."""

from __future__ import annotations

from typing import Optional

import numpy as np

from kinojgm_onboard.config import EstimationSettings


class ForceSource:
    """Holds the latest external estimate and the observer's, each with its time."""

    def __init__(self, settings: EstimationSettings) -> None:
        self.timeout_s = settings.external_timeout_s
        self.limit = settings.max_force_mps2
        self._external: Optional[tuple[float, np.ndarray, str]] = None
        self._observer: Optional[tuple[float, np.ndarray]] = None
        self.rejected = 0

    def external(self, t_s: float, e_f_W: np.ndarray, source: str = "external") -> bool:
        """An estimate (3,) ENU received at t_s; non-finite ones are refused."""
        e_f = np.asarray(e_f_W, float).reshape(-1)
        if e_f.shape != (3,) or not np.all(np.isfinite(e_f)):
            self.rejected += 1
            return False
        self._external = (t_s, np.clip(e_f, -self.limit, self.limit), source)
        return True

    def observer(self, t_s: float, e_f_W: np.ndarray) -> None:
        self._observer = (t_s, np.asarray(e_f_W, float))

    def current(self, t_s: float) -> tuple[np.ndarray, str]:
        """(e_f (3,), the source in use: 'external:<name>', 'observer' or 'none')."""
        if self._external is not None and t_s - self._external[0] <= self.timeout_s:
            return self._external[1].copy(), f"external:{self._external[2]}"
        if self._observer is not None and t_s - self._observer[0] <= self.timeout_s:
            return self._observer[1].copy(), "observer"
        return np.zeros(3), "none"
