"""The clearest stop (planning/stop.py): where a vehicle with no route and no clear brake
comes to rest, chosen on a map given as callables."""

import numpy as np
import pytest

from kinojgm_onboard.planning.stop import clearest_stop

A_HARD = 5.5


def _pillar(x_m: float, y_m: float, radius_m: float = 0.25):
    """The clearance (m) of points (..., 3) from a vertical round pillar."""
    return lambda p: np.hypot(p[..., 0] - x_m, p[..., 1] - y_m) - radius_m


def _straight_least(clearance, speed_mps: float) -> float:
    t = np.linspace(0.0, speed_mps / A_HARD, 200)
    path = np.stack([speed_mps * t - 0.5 * A_HARD * t ** 2, 0 * t, 0 * t + 1.0], axis=1)
    return float(clearance(path).min())


def _checked(stop, p0, v0):
    """The stop's path (n, 3), after checking it starts at (p0, v0), ends at rest and keeps
    within the hard deceleration."""
    _, p, v, a = stop.sample(0.01)
    assert p[0] == pytest.approx(p0) and v[0] == pytest.approx(v0)
    assert np.abs(v[-1]).max() < 1e-9
    assert np.linalg.norm(a, axis=1).max() <= A_HARD + 1e-6
    return p


def test_in_free_space_the_clearest_stop_is_the_straight_hard_stop():
    p0, v0 = np.array([0.0, 0.0, 1.0]), np.array([2.0, 0.0, 0.0])
    stop = clearest_stop(p0, v0, A_HARD, lambda p: np.full(p.shape[:-1], 5.0), 0.45, 3.0,
                         np.zeros(3))
    p = _checked(stop, p0, v0)
    assert stop.t0_s == 3.0
    assert stop.duration_s == pytest.approx(2.0 / A_HARD)
    assert p[-1] == pytest.approx(p0 + [2.0 ** 2 / (2 * A_HARD), 0.0, 0.0])


@pytest.mark.parametrize("pillar_y_m", [0.1, -0.1])
def test_a_pillar_inside_the_straight_stop_is_passed_on_the_side_away_from_it(pillar_y_m):
    """At 2 m/s a pillar 0.6 m ahead, just off the line: the straight stop ends 0.01 m
    from it; the stop chosen swerves away while braking and keeps more clearance."""
    clearance = _pillar(0.6, pillar_y_m)
    p0, v0 = np.array([0.0, 0.0, 1.0]), np.array([2.0, 0.0, 0.0])
    stop = clearest_stop(p0, v0, A_HARD, clearance, 0.45, 0.0, np.zeros(3))
    p = _checked(stop, p0, v0)
    straight = _straight_least(clearance, 2.0)
    assert straight < 0.02
    assert clearance(p).min() > straight + 0.02
    assert np.sign(p[-1, 1]) == -np.sign(pillar_y_m)


def test_a_slow_vehicle_near_a_pillar_comes_to_rest_away_from_it():
    """At 0.5 m/s, 0.2 m (centre) short of a pillar: every stop passes as close as the
    straight one, which then rests there; the stop chosen comes back and rests far from
    it, for the hover until the next route."""
    clearance = _pillar(0.45, 0.0)
    p0, v0 = np.array([0.0, 0.0, 1.0]), np.array([0.5, 0.0, 0.0])
    stop = clearest_stop(p0, v0, A_HARD, clearance, 0.45, 0.0, np.zeros(3))
    p = _checked(stop, p0, v0)
    straight_rest = float(clearance(p0 + v0 * 0.5 / (2 * A_HARD)))
    assert p[-1, 0] < 0.0
    assert float(clearance(p[-1])) > straight_rest + 0.2
    assert clearance(p).min() >= _straight_least(clearance, 0.5) - 0.02


@pytest.mark.parametrize("seen_side", [1.0, -1.0])
def test_a_stop_keeps_to_seen_space_where_one_does(seen_side):
    """A pillar right on the line, passed as clear on either side on the map, but only one
    side of the line was seen: the stop swerves to that side and stays in it."""
    p0, v0 = np.array([0.0, 0.0, 1.0]), np.array([2.0, 0.0, 0.0])
    stop = clearest_stop(p0, v0, A_HARD, _pillar(0.75, 0.0), 0.45, 0.0, np.zeros(3),
                         seen=lambda p: seen_side * p[:, 1] >= -1e-9)
    p = _checked(stop, p0, v0)
    assert np.all(seen_side * p[:, 1] >= -1e-9)
    assert seen_side * p[-1, 1] > 0.1


def test_a_vehicle_about_at_rest_gets_no_stop_it_holds_instead():
    assert clearest_stop(np.zeros(3), np.array([0.01, 0.0, 0.0]), A_HARD,
                         lambda p: np.full(p.shape[:-1], 5.0), 0.45, 0.0, np.zeros(3)) is None


@pytest.mark.parametrize("seen_side", [1.0, -1.0])
def test_a_stop_keeps_to_the_side_whose_margin_was_seen(seen_side):
    """Both sides of a pillar on the line were seen as far as the body's ball goes, but
    the margin beyond it only on one: the stop swerves to that side, since a face nobody
    saw may stand just past the body on the other."""
    p0, v0 = np.array([0.0, 0.0, 1.0]), np.array([2.0, 0.0, 0.0])
    stop = clearest_stop(p0, v0, A_HARD, _pillar(0.75, 0.0), 0.45, 0.0, np.zeros(3),
                         seen=lambda p: np.ones(len(p), bool),
                         margin_seen=(lambda p: seen_side * p[:, 1] >= -1e-9, 0.2))
    p = _checked(stop, p0, v0)
    assert np.all(seen_side * p[:, 1] >= -1e-9)
    assert seen_side * p[-1, 1] > 0.1
