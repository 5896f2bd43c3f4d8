"""Kinodynamic routes: a start time and a chain of cubic pieces p(t) = c0 + c1 t + c2 t^2 + c3 t^3.

Search edges are constant-acceleration pieces (c3 = 0); the final one-shot to the goal is
a full cubic. Positions are ENU metres, times seconds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np


@dataclass(frozen=True)
class KinoRoute:
    """A time-parameterised route: ``coefs`` (K, 4, 3) per piece and ``durations_s`` (K,)."""

    t0_s: float
    coefs: np.ndarray
    durations_s: np.ndarray
    e_f_W_mps2: np.ndarray  # the disturbance the route was planned with (3,)

    @property
    def duration_s(self) -> float:
        return float(self.durations_s.sum())

    @property
    def knots(self) -> np.ndarray:
        """Start position of every piece and the end position, shape (K + 1, 3)."""
        ends = _eval(self.coefs[-1], self.durations_s[-1])[0]
        return np.vstack([self.coefs[:, 0, :], ends[None]])

    def sample(self, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Route at times 0, dt, ..., duration (relative to t0): t (n,), p, v, a (n, 3)."""
        t = np.append(np.arange(0.0, self.duration_s, dt_s), self.duration_s)
        p, v, a = self.state_at(t)
        return t, p, v, a

    def state_at(self, t_rel_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration (n, 3) at route-relative times (n,) (clamped)."""
        t = np.clip(np.atleast_1d(np.asarray(t_rel_s, float)), 0.0, self.duration_s)
        starts = np.concatenate([[0.0], np.cumsum(self.durations_s)[:-1]])
        k = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(starts) - 1)
        tau = np.minimum(t - starts[k], self.durations_s[k])
        c = self.coefs[k]                                    # (n, 4, 3)
        tt = tau[:, None]
        p = c[:, 0] + c[:, 1] * tt + c[:, 2] * tt ** 2 + c[:, 3] * tt ** 3
        v = c[:, 1] + 2 * c[:, 2] * tt + 3 * c[:, 3] * tt ** 2
        a = 2 * c[:, 2] + 6 * c[:, 3] * tt
        return p, v, a

    def control_cost(self, dt_s: float = 0.01) -> float:
        """Integral of |a - e_f|^2 dt: the paper's control cost (Table I), trapezoidal."""
        t, _, _, a = self.sample(dt_s)
        u2 = np.sum((a - self.e_f_W_mps2) ** 2, axis=1)
        return float(np.trapezoid(u2, t))


def _eval(coef: np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray]:
    p = coef[0] + coef[1] * tau + coef[2] * tau ** 2 + coef[3] * tau ** 3
    v = coef[1] + 2 * coef[2] * tau + 3 * coef[3] * tau ** 2
    return p, v


def constant_acc_coef(p0: np.ndarray, v0: np.ndarray, a: np.ndarray) -> np.ndarray:
    """The cubic coefficients (4, 3) of p0 + v0 t + a t^2 / 2."""
    return np.stack([p0, v0, 0.5 * np.asarray(a, float), np.zeros(3)])


def stop_along(route: KinoRoute, t_rel_s: float, decel_mps2: float, t0_s: float,
               dt_s: float = 0.05) -> Optional[KinoRoute]:
    """A route that follows ``route``'s path from its time t_rel_s and brakes along it at
    decel_mps2 (harder where the path ends sooner) to rest, starting at t0_s; None when
    the route is already at rest there. Pieces are cubic Hermite curves through the
    stop's samples every dt_s, so the stop stays on the path the route has cleared."""
    grid = np.append(np.arange(0.0, route.duration_s, 0.01), route.duration_s)
    ahead = grid[int(np.searchsorted(grid, t_rel_s)):]   # the 0.01 s grid past t_rel_s
    if len(ahead) < 2:
        return None
    t = np.append(t_rel_s, ahead)
    p, v, _ = route.state_at(t)                          # only the part still to fly
    speed = float(np.linalg.norm(v[0]))
    if speed < 1e-3:
        return None
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    decel = max(decel_mps2, speed ** 2 / (2 * max(arc[-1], 1e-6)))
    T = speed / decel
    n = max(int(np.ceil(T / dt_s)), 1)
    ts = np.linspace(0.0, T, n + 1)
    s = np.minimum(speed * ts - 0.5 * decel * ts ** 2, arc[-1])       # arc of the stop
    tau = np.interp(s, arc, t)                                          # route time there
    ps, vs = route.state_at(tau)[:2]
    tangent = vs / np.maximum(np.linalg.norm(vs, axis=1, keepdims=True), 1e-9)
    vs = tangent * (speed - decel * ts)[:, None]
    vs[-1] = 0.0
    h = T / n
    dp = ps[1:] - ps[:-1]
    coefs = np.stack([ps[:-1], vs[:-1],
                      (3 * dp / h - 2 * vs[:-1] - vs[1:]) / h,
                      (-2 * dp / h + vs[:-1] + vs[1:]) / h ** 2], axis=1)   # (n, 4, 3)
    return KinoRoute(t0_s, coefs, np.full(n, h), route.e_f_W_mps2)
