"""The stop / look / back-off state machine before unobserved space
(planning/unobserved.py), on its own: each transition the core relies on."""

import numpy as np
import pytest

from kinojgm_onboard.planning.unobserved import (ESCAPE_S, TURN_S, UNSEEN_LOOKS, Look,
                                                 LookBeforeGoing)

AHEAD = np.array([2.0, 0.0, 1.0])


def test_the_near_field_is_marked_once_per_goal():
    look = LookBeforeGoing()
    assert not look.take_near_field()              # no goal yet
    look.new_goal()
    assert look.take_near_field()
    assert not look.take_near_field()              # never again while it flies
    look.new_goal()
    assert look.take_near_field()                  # the next goal's first search


def test_routes_refused_for_unobserved_space_hold_then_back_off_then_start_counting_again():
    look = LookBeforeGoing()
    look.new_goal()
    outcomes = [look.refused(10.0 + i, AHEAD) for i in range(2 * UNSEEN_LOOKS)]
    assert outcomes == ([False] * (UNSEEN_LOOKS - 1) + [True]) * 2
    assert look.mode is Look.LOOKING
    assert look.since_s == 10.0                    # looking since the first refusal
    np.testing.assert_array_equal(look.look_at_W, AHEAD)
    until = look.back_off(20.0)
    assert until == pytest.approx(20.0 + ESCAPE_S)
    assert look.mode is Look.BACKING_OFF
    assert look.backing_off(20.5) and not look.backing_off(until)


def test_only_a_route_ends_the_looking_and_its_count():
    """Looking counts as progress for failsafe.look_s from the first refusal; failed
    searches in between do not start that window again."""
    look = LookBeforeGoing()
    look.new_goal()
    look.refused(1.0, AHEAD)
    look.searched(found=False)                     # a failed search: still counting
    assert look.since_s == 1.0 and look.refusals == 1
    look.refused(2.0, AHEAD)                       # the count reached UNSEEN_LOOKS = 2
    look.searched(found=False)
    look.refused(3.0, AHEAD)
    assert look.since_s == 1.0                     # since the first refusal, still
    look.searched(found=True)
    assert look.refusals == 0 and look.since_s is None
    look.route_taken()
    assert look.mode is Look.GO and look.look_at_W is None


def test_a_stop_starts_once_per_route_and_the_camera_looks_only_while_stopped_or_held():
    look = LookBeforeGoing()
    look.new_goal()
    route, stop, other = object(), object(), object()
    assert look.look_target(route) is None
    assert look.unobserved_ahead(route, AHEAD)     # brake: a stop starts
    look.stopping_on(stop)
    assert look.mode is Look.STOPPING
    assert not look.unobserved_ahead(stop, AHEAD + 1.0)   # already stopping on it
    np.testing.assert_array_equal(look.look_target(stop), AHEAD + 1.0)
    np.testing.assert_array_equal(look.look_target(None), AHEAD + 1.0)   # held
    assert look.look_target(other) is None         # another route flies: its own heading
    look.held()                                    # a hold forgets where to look
    assert look.look_target(None) is None


def test_a_back_off_that_still_holds_drops_the_stop_and_a_new_goal_clears_everything():
    look = LookBeforeGoing()
    look.new_goal()
    look.unobserved_ahead(object(), AHEAD)
    look.stopping_on(object())
    look.back_off(5.0)
    assert look.back_off_ended_without_route(5.5)
    assert look.stop_route is None
    assert not look.back_off_ended_without_route(5.0 + ESCAPE_S + 0.1)
    look.refused(7.0, AHEAD)
    look.new_goal()
    assert (look.mode, look.look_at_W, look.stop_route, look.refusals, look.since_s) == \
        (Look.GO, None, None, 0, None)
    assert not look.backing_off(-1e9)


def test_with_no_seen_way_back_it_turns_to_look_then_looks_at_the_unseen_again():
    look = LookBeforeGoing()
    look.new_goal()
    behind = np.array([-2.0, 0.0, 1.0])
    until = look.turn_to_look(4.0, behind)
    assert until == pytest.approx(4.0 + TURN_S) and look.mode is Look.TURNING
    np.testing.assert_array_equal(look.look_target(None), behind)
    assert look.backing_off(4.0 + TURN_S / 2)      # no search while it turns
    look.refused(until, AHEAD)                     # the next search: back to the unseen
    np.testing.assert_array_equal(look.look_target(None), AHEAD)
