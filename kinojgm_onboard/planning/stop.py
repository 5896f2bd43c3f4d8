"""The clearest stop: where a vehicle with no route and no clear brake should come to rest.

FASTER's safety asks for a stop when the route is blocked and no new one is found. The
core brakes along the route, or straight (autonomy.py ``_braking_route``); where even the
hardest straight stop passes too close to something, a vehicle that holds the point it
is at still overshoots it by its stopping distance, wherever the MPC's unconstrained
swerve takes it (held-out case 2500015 touched a pillar after such a hold). This module
chooses among stops within the hard deceleration that curve aside as well: swerves
(the deceleration turned off straight back, then the sideways speed braked) and single
cubics to rest points around the straight stop's, backing away included; it takes the
one whose path keeps the most clearance. Pure: the map comes in as callables.
"""

from __future__ import annotations

from typing import Callable, Optional

import numpy as np

from kinojgm_onboard.planning.route import KinoRoute

# swerves: the first piece's deceleration is turned from straight back by these angles
# (deg), towards these bearings around the motion (deg; 0: left, 90: up)
SWERVE_DEG = (15.0, 30.0, 45.0)
BEARING_DEG = np.arange(0.0, 360.0, 45.0)
# cubics to rest points around the straight stop's: along the motion (short of it too: a
# slow vehicle can back away) and across it (m)
ALONG_M = (-0.6, -0.3, -0.15, 0.0, 0.15, 0.3, 0.6)
ACROSS_M = np.arange(-0.6, 0.6 + 1e-9, 0.15)
DURATIONS_S = np.arange(0.1, 4.0 + 1e-9, 0.05)   # the cubics' durations tried
SAMPLE_DT_S = 0.02                               # the paths' clearance is checked so often
LEAST_STEP_M = 0.02       # least clearances this close count as equal (then: the rest point)
MIN_SPEED_MPS = 0.05                             # slower than this, holding is the stop


def _frame(v_W_mps: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit vectors (3,) along the motion, to its left (horizontal) and up from both."""
    fwd = np.asarray(v_W_mps, float) / float(np.linalg.norm(v_W_mps))
    side = np.cross([0.0, 0.0, 1.0], fwd)
    side = side / np.linalg.norm(side) if np.linalg.norm(side) > 1e-6 else np.array(
        [0.0, 1.0, 0.0])
    return fwd, side, np.cross(fwd, side)


def _swerves(p0: np.ndarray, v0: np.ndarray, a_max_mps2: float, frame: tuple
             ) -> tuple[np.ndarray, np.ndarray]:
    """Two-piece stops at a_max_mps2 (coefs (n, 2, 4, 3), durations (n, 2)): the first
    decelerates along a direction turned from straight back by a SWERVE_DEG angle until
    the motion forwards has stopped, the second brakes the sideways speed left. Angle 0
    is the straight hard stop (its second piece lasts 0 s)."""
    speed = float(np.linalg.norm(v0))
    fwd, side, up = frame
    th = np.radians(np.array([0.0, *SWERVE_DEG]))
    ph = np.radians(BEARING_DEG)
    th, ph = np.concatenate([[0.0], np.repeat(th[1:], len(ph))]), \
        np.concatenate([[0.0], np.tile(ph, len(th) - 1)])
    across = np.cos(ph)[:, None] * side + np.sin(ph)[:, None] * up          # (n, 3)
    a1 = a_max_mps2 * (-np.cos(th)[:, None] * fwd + np.sin(th)[:, None] * across)
    t1 = speed / (a_max_mps2 * np.cos(th))
    p1 = p0 + v0 * t1[:, None] + 0.5 * a1 * t1[:, None] ** 2
    v1 = v0 + a1 * t1[:, None]                                # sideways only
    t2 = np.linalg.norm(v1, axis=1) / a_max_mps2
    a2 = -a_max_mps2 * across * (t2 > 0)[:, None]
    zero = np.zeros_like(p1)
    coefs = np.stack([np.stack([np.broadcast_to(p0, p1.shape), np.broadcast_to(v0, p1.shape),
                                0.5 * a1, zero], axis=1),
                      np.stack([p1, v1, 0.5 * a2, zero], axis=1)], axis=1)
    return coefs, np.stack([t1, t2], axis=1)


def _hermite_to_rest(p0: np.ndarray, v0: np.ndarray, q: np.ndarray,
                     T: np.ndarray) -> np.ndarray:
    """Cubic coefficients (n, 4, 3) from (p0, v0) (3,) to rest at q (n, 3) in T (n,)."""
    dp = q - p0
    Tc = T[:, None]
    c2 = (3 * dp / Tc - 2 * v0) / Tc
    c3 = (-2 * dp / Tc + v0) / Tc ** 2
    return np.stack([np.broadcast_to(p0, dp.shape), np.broadcast_to(v0, dp.shape), c2, c3],
                    axis=1)


def _shortest_durations(p0: np.ndarray, v0: np.ndarray, q: np.ndarray,
                        a_max_mps2: float) -> np.ndarray:
    """For each rest point q (n, 3), the shortest duration in DURATIONS_S whose cubic
    keeps |a| <= a_max_mps2 (n,); NaN where none does. A cubic's acceleration is linear
    in time, so its largest is at one end: a(0) = 6 dp / T^2 - 4 v0 / T and
    a(T) = -6 dp / T^2 + 2 v0 / T."""
    T = DURATIONS_S[None, :, None]
    dp = (q - p0)[:, None, :]
    a0 = np.linalg.norm(6 * dp / T ** 2 - 4 * v0 / T, axis=2)
    a1 = np.linalg.norm(-6 * dp / T ** 2 + 2 * v0 / T, axis=2)
    ok = np.maximum(a0, a1) <= a_max_mps2 + 1e-9                      # (n, durations)
    first = np.argmax(ok, axis=1)
    return np.where(ok.any(axis=1), DURATIONS_S[first], np.nan)


def _cubics(p0: np.ndarray, v0: np.ndarray, a_max_mps2: float, frame: tuple
            ) -> tuple[np.ndarray, np.ndarray]:
    """One-cubic stops (coefs (n, 2, 4, 3), durations (n, 2); the second piece, 0 s, is
    the rest) to points around the straight stop's, each as quick as a_max_mps2 allows."""
    speed = float(np.linalg.norm(v0))
    fwd, side, up = frame
    al, si, vu = (g.reshape(-1, 1) for g in np.meshgrid(ALONG_M, ACROSS_M, ACROSS_M,
                                                         indexing="ij"))
    q = p0 + fwd * speed ** 2 / (2 * a_max_mps2) + al * fwd + si * side + vu * up
    T = _shortest_durations(p0, v0, q, a_max_mps2)
    q, T = q[np.isfinite(T)], T[np.isfinite(T)]
    rest = np.stack([q, np.zeros_like(q), np.zeros_like(q), np.zeros_like(q)], axis=1)
    coefs = np.stack([_hermite_to_rest(p0, v0, q, T), rest], axis=1)
    return coefs, np.stack([T, np.zeros_like(T)], axis=1)


def _paths(coefs: np.ndarray, durations_s: np.ndarray) -> np.ndarray:
    """Two-piece stops (coefs (n, 2, 4, 3), durations (n, 2)) sampled at least every
    SAMPLE_DT_S, ends included: positions (n, m, 3)."""
    total = durations_s.sum(axis=1)
    frac = np.linspace(0.0, 1.0, int(np.ceil(total.max() / SAMPLE_DT_S)) + 1)
    t = total[:, None] * frac[None, :]                                   # (n, m)
    second = t > durations_s[:, :1]
    tau = np.where(second, t - durations_s[:, :1], t)
    c = np.where(second[..., None, None], coefs[:, None, 1], coefs[:, None, 0])  # (n,m,4,3)
    powers = np.stack([np.ones_like(tau), tau, tau ** 2, tau ** 3], axis=-1)
    return np.einsum("nmk,nmkj->nmj", powers, c)


def clearest_stop(p_W_m: np.ndarray, v_W_mps: np.ndarray, a_max_mps2: float,
                  clearance_m: Callable[[np.ndarray], np.ndarray], want_m: float,
                  t0_s: float, e_f_W_mps2: np.ndarray,
                  seen: Optional[Callable[[np.ndarray], np.ndarray]] = None,
                  margin_seen: Optional[tuple[Callable[[np.ndarray], np.ndarray], float]]
                  = None) -> Optional[KinoRoute]:
    """The stop from (p_W_m, v_W_mps) (3,) to rest within a_max_mps2 whose path keeps the
    most clearance, counted up to want_m (m), then whose rest point has the most, then
    the quickest; a route starting at t0_s, or None below MIN_SPEED_MPS (hold where it
    is). The candidates: swerves at a_max (the straight stop among them) and cubics to
    points around the straight stop's (backing away included).

    clearance_m maps points (..., 3) to their clearance (...); seen, where given, maps
    points (n, 3) to whether they were observed (n,): an unseen point counts as touching
    (clearance 0), so a stop keeps to seen space where any does. margin_seen, where
    given, is (the same test of the clearance's spheroid about a point, the clearance a
    point is credited with where that fails: the body's radius): a face nobody saw may
    stand just past the body, so a stop whose margin was seen is preferred to one whose
    body alone was, and that to one in unseen space; no stop is lost to it.

    The stops assume the deceleration at once; the vehicle needs about 0.25 s to tilt
    into it (at the rate bound), so from 3 m/s it flies about 0.75 m farther than they
    say. Judging the stops shifted on by that delay chose worse ones in the reduced
    cases (docs/notes.md), so they are judged as they are."""
    p0, v0 = np.asarray(p_W_m, float), np.asarray(v_W_mps, float)
    if np.linalg.norm(v0) < MIN_SPEED_MPS:
        return None
    frame = _frame(v0)                 # (along, left, up), shared by both families
    parts = [_swerves(p0, v0, a_max_mps2, frame), _cubics(p0, v0, a_max_mps2, frame)]
    coefs = np.concatenate([c for c, _ in parts])
    durations = np.concatenate([d for _, d in parts])
    path = _paths(coefs, durations)                                      # (n, m, 3)
    clear = np.asarray(clearance_m(path), float)
    for test, credit_m in ((seen, 0.0), margin_seen or (None, 0.0)):
        if test is not None:
            unseen = ~np.asarray(test(path.reshape(-1, 3)), bool).reshape(clear.shape)
            clear = np.where(unseen, np.minimum(clear, credit_m), clear)
    least = np.floor(np.minimum(clear.min(axis=1), want_m) / LEAST_STEP_M)
    rest = np.minimum(clear[:, -1], want_m)
    best = np.lexsort((durations.sum(axis=1), -rest, -least))[0]
    keep = durations[best] > 0.0
    return KinoRoute(t0_s, coefs[best][keep], durations[best][keep],
                     np.asarray(e_f_W_mps2, float).copy())
