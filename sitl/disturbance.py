"""The paper's aerodynamic disturbance (Section IV-A): e_f,k = n_f + w_k, in m/s^2.

n_f is the nominal force (optionally plus a slow Ornstein-Uhlenbeck gust), w_k Gaussian
noise clipped to a bound (0.5 m/s^2 in the paper), drawn at ``noise_rate_hz`` and held
between draws. All randomness comes from the Generator passed in.
"""

from __future__ import annotations

import numpy as np

from sitl.config import DisturbanceSettings


class Disturbance:
    """A reproducible disturbance sequence, sampled one physics step at a time."""

    def __init__(self, settings: DisturbanceSettings, rng: np.random.Generator) -> None:
        self.settings = settings
        self._rng = rng
        self._noise = np.zeros(3)
        self._gust = np.zeros(3)
        self._next_draw_s = 0.0
        self.nominal_W_mps2 = np.asarray(settings.nominal_W_mps2, float)

    def sample(self, t_s: float, dt_s: float, n: int) -> np.ndarray:
        """e_f for the n physics steps starting at t_s, shape (n, 3)."""
        s = self.settings
        out = np.empty((n, 3))
        period = 1.0 / s.noise_rate_hz
        decay = np.exp(-dt_s / s.gust_time_constant_s)
        gust_step = s.gust_sigma_mps2 * np.sqrt(1.0 - decay * decay)
        for i in range(n):
            t = t_s + i * dt_s
            if t + 1e-12 >= self._next_draw_s:
                self._noise = np.clip(self._rng.normal(0.0, s.noise_sigma_mps2, 3)
                                      if s.noise_sigma_mps2 > 0 else np.zeros(3),
                                      -s.noise_bound_mps2, s.noise_bound_mps2)
                self._next_draw_s += period * max(1.0, np.floor((t - self._next_draw_s) / period)
                                                  + 1.0)
            if s.gust_sigma_mps2 > 0.0:
                self._gust = decay * self._gust + gust_step * self._rng.normal(0.0, 1.0, 3)
            out[i] = self.nominal_W_mps2 + self._gust + self._noise
        return out


def force_estimate(true_W_mps2: np.ndarray, sigma_mps2: float,
                   rng: np.random.Generator) -> np.ndarray:
    """What a VID-Fusion-like estimator would report for the true force (3,)."""
    noise = rng.normal(0.0, sigma_mps2, 3) if sigma_mps2 > 0 else np.zeros(3)
    return np.asarray(true_W_mps2, float) + noise
