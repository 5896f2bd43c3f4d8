"""The mission and failsafe state machine, on a simulated clock (no I/O)."""

import numpy as np
import pytest

from kinojgm_onboard.config import FailsafeSettings, MissionSettings
from kinojgm_onboard.service.supervisor import (Control, Failsafe, Inputs, NoRouteTimer, Phase,
                                                 Supervisor)

FS = FailsafeSettings()
GOAL = np.array([5.0, 0.0, 1.0])


def inputs(**kw) -> Inputs:
    x = np.zeros(13)
    x[6] = 1.0
    base = dict(x=x, odometry_age_s=0.01, heartbeat_age_s=0.1, armed=False, fc_mode="other",
                landed=True, has_route=True, route_missing_s=0.0, solver_failures=0,
                in_geofence=True)
    base.update(kw)
    return Inputs(**base)


def airborne(z: float = 1.0, **kw) -> Inputs:
    x = np.zeros(13)
    x[6], x[2] = 1.0, z
    return inputs(**{"x": x, "armed": True, "fc_mode": "offboard", "landed": False, **kw})


def flying_supervisor() -> tuple[Supervisor, float]:
    sup = Supervisor(MissionSettings(), FS, heartbeat_timeout_s=1.5)
    t = 0.0
    sup.set_goal(t, GOAL)
    for _ in range(200):
        t += 0.05
        if sup.phase is Phase.STARTING:
            state = inputs(fc_mode="offboard" if t > 1.0 else "other", armed=t > 1.5)
        else:
            state = airborne()
        sup.update(t, state)
        if sup.phase is Phase.FLYING:
            return sup, t
    raise AssertionError(f"never got to FLYING ({sup.phase})")


def test_a_goal_on_the_ground_streams_first_then_offboard_then_arms_then_climbs():
    sup = Supervisor(MissionSettings(), FS, heartbeat_timeout_s=1.5)
    assert sup.set_goal(0.0, GOAL) == "taking off"
    d = sup.update(0.1, inputs())
    assert d.control is Control.HOLD_POINT and d.requests == []      # PX4: stream first
    assert d.hold_W_m[2] == pytest.approx(0.0)          # where it stands: no thrust to climb
    d = sup.update(0.7, inputs())
    assert d.requests == [("mode", "offboard")]
    assert sup.update(0.8, inputs()).requests == []                    # asked once
    d = sup.update(0.9, inputs(fc_mode="offboard"))
    assert d.requests == [("arm", True)]
    d = sup.update(1.0, inputs(fc_mode="offboard", armed=True))
    assert sup.phase is Phase.TAKEOFF and d.control is Control.HOLD_POINT
    sup.update(2.0, airborne(z=0.95))
    sup.update(2.5, airborne(z=0.95))
    assert sup.phase is Phase.FLYING
    at_goal = airborne()
    at_goal.x[0:3] = GOAL + [0.1, 0.0, 0.0]
    sup.update(5.0, at_goal)
    assert sup.phase is Phase.ARRIVED


def test_a_refused_request_is_asked_again_with_back_off_then_given_up():
    """An FC that refuses OFFBOARD used to get 1190 requests a minute."""
    m = MissionSettings()
    sup = Supervisor(m, FS, heartbeat_timeout_s=1.5)
    sup.set_goal(0.0, GOAL)
    t, asked, gave_up = 0.6, [], None
    while t < 60.0 and gave_up is None:
        if sup.update(t, inputs()).requests == [("mode", "offboard")]:
            asked.append(t)
            gave_up = sup.retry(t + 0.05, ("mode", "offboard"))     # refused at once
        t += 0.05
    assert len(asked) == m.request_attempts
    gaps = np.diff(asked)
    assert np.all(gaps[1:] > 1.9 * gaps[:-1] - 0.1)                  # doubling back-off
    assert "given up" in gave_up and sup.phase is Phase.IDLE
    assert all(sup.update(t + k, inputs()).requests == [] for k in range(10))


def test_stale_odometry_hovers_level_then_lands_without_a_hold():
    sup, t = flying_supervisor()
    d = sup.update(t + 0.05, airborne(odometry_age_s=0.5))
    assert sup.failsafe is Failsafe.HOVER and d.control is Control.LEVEL_HOVER
    d = sup.update(t + FS.hover_s - 0.1, airborne(odometry_age_s=2.0))
    assert sup.failsafe is Failsafe.HOVER and d.requests == []
    d = sup.update(t + FS.hover_s + 0.1, airborne(odometry_age_s=2.5))
    assert sup.failsafe is Failsafe.LAND and d.requests == [("mode", "land")]
    assert d.control is Control.LEVEL_HOVER          # streaming until the FC has it
    d = sup.update(t + FS.hover_s + 0.3, airborne(odometry_age_s=2.5, fc_mode="land"))
    assert d.control is Control.NONE
    sup.update(t + 9.0, inputs(fc_mode="land", odometry_age_s=0.01))
    assert sup.phase is Phase.IDLE and sup.failsafe is Failsafe.NONE


def test_the_no_route_timer_counts_from_the_first_tick_without_a_route_and_resets_on_one():
    timer = NoRouteTimer()
    assert timer.update(1.0, False) == 0.0
    assert [timer.update(t, True) for t in (2.0, 2.5, 4.0)] == [0.0, 0.5, 2.0]
    assert timer.update(4.1, False) == 0.0
    assert timer.update(5.0, True) == 0.0                 # a new gap starts from zero


def test_no_route_escalates_hover_hold_land_and_a_cause_that_clears_returns():
    sup, t = flying_supervisor()
    sup.update(t + 0.05, airborne(has_route=False, route_missing_s=1.0))
    assert sup.failsafe is Failsafe.NONE                              # not yet no_route_s
    d = sup.update(t + 0.1, airborne(has_route=False, route_missing_s=FS.no_route_s + 0.1))
    assert sup.failsafe is Failsafe.HOVER and d.control is Control.HOLD_POINT
    d = sup.update(t + 0.2, airborne())                               # a route again
    assert sup.failsafe is Failsafe.NONE and d.control is Control.AUTONOMY
    stuck = dict(has_route=False, route_missing_s=FS.no_route_s + 1.0)
    sup.update(t + 1.0, airborne(**stuck))
    d = sup.update(t + 1.0 + FS.hover_s + 0.05, airborne(**stuck))
    assert sup.failsafe is Failsafe.HOLD and d.requests == [("mode", "hold")]
    d = sup.update(t + 1.0 + FS.hover_s + 0.1, airborne(fc_mode="hold", **stuck))
    assert d.control is Control.NONE                                  # the FC holds
    d = sup.update(t + 1.0 + FS.hover_s + FS.hold_s + 0.2, airborne(fc_mode="hold", **stuck))
    assert sup.failsafe is Failsafe.LAND and d.requests == [("mode", "land")]


def test_a_geofence_breach_goes_straight_to_hold():
    sup, t = flying_supervisor()
    d = sup.update(t + 0.05, airborne(in_geofence=False))
    assert sup.failsafe is Failsafe.HOLD and d.requests == [("mode", "hold")]


def test_solver_failures_escalate_and_link_loss_only_waits():
    sup, t = flying_supervisor()
    sup.update(t + 0.05, airborne(solver_failures=FS.solver_failures))
    assert sup.failsafe is Failsafe.HOVER and sup.cause == "MPC solver failures"
    sup2, t2 = flying_supervisor()
    d = sup2.update(t2 + 0.05, airborne(heartbeat_age_s=5.0))
    assert sup2.failsafe is Failsafe.LINK_LOST and d.requests == []
    assert d.control is Control.HOLD_POINT                            # keep streaming
    sup2.update(t2 + 0.1, airborne())
    assert sup2.failsafe is Failsafe.NONE


def test_operator_landing_hands_over_to_the_flight_controller():
    sup, t = flying_supervisor()
    sup.land(t)
    d = sup.update(t + 0.05, airborne())
    assert sup.phase is Phase.LANDING and d.requests == [("mode", "land")]
    sup.update(t + 8.0, inputs(fc_mode="land"))
    assert sup.phase is Phase.IDLE
    # the FC leaves LAND as it disarms: nothing is streamed to the vehicle on the ground
    sup2, t2 = flying_supervisor()
    sup2.land(t2)
    sup2.update(t2 + 0.05, airborne())
    sup2.update(t2 + 0.1, airborne(fc_mode="land"))
    d = sup2.update(t2 + 8.0, inputs(fc_mode="hold"))
    assert sup2.phase is Phase.IDLE and d.control is Control.NONE and d.requests == []


def test_a_pilot_taking_the_vehicle_makes_the_service_stand_by():
    sup, t = flying_supervisor()
    d = sup.update(t + 0.05, airborne(fc_mode="other"))          # POSCTL from the RC
    assert sup.phase is Phase.IDLE and d.control is Control.NONE and d.requests == []
    assert any("not asked for" in e and "standing by" in e for e in d.events)


def test_the_pilot_taking_posctl_during_a_failsafe_hold_keeps_the_vehicle():
    """It used to get LAND requested hold_s later."""
    sup, t = flying_supervisor()
    d = sup.update(t + 0.05, airborne(in_geofence=False))
    assert d.requests == [("mode", "hold")]
    sup.update(t + 0.1, airborne(in_geofence=False, fc_mode="hold"))
    d = sup.update(t + 0.5, airborne(in_geofence=False, fc_mode="other"))   # the pilot
    assert sup.phase is Phase.IDLE and sup.failsafe is Failsafe.NONE
    for k in range(1, 200):                                   # 10 s: nothing asked for
        d = sup.update(t + 0.5 + 0.05 * k, airborne(in_geofence=False, fc_mode="other"))
        assert d.requests == [] and d.control is Control.NONE


def test_no_goal_is_taken_while_the_pilot_flies_until_landed():
    sup, t = flying_supervisor()
    sup.update(t + 0.05, airborne(fc_mode="other"))
    assert sup.phase is Phase.IDLE and sup.pilot_flying
    assert sup.set_goal(t + 0.1, GOAL).startswith("refused: the pilot flies")
    for k in range(40):
        assert sup.update(t + 0.2 + 0.05 * k, airborne(fc_mode="other")).requests == []
    sup.update(t + 5.0, inputs(fc_mode="other"))               # landed and disarmed
    assert sup.set_goal(t + 5.1, GOAL) == "taking off"
    configured = Supervisor(MissionSettings(goal_in_manual=True), FS, heartbeat_timeout_s=1.5)
    configured.update(0.0, airborne(fc_mode="other"))
    assert configured.set_goal(0.1, GOAL) == "taking off"


def test_disarmed_in_the_air_stands_by():
    sup, t = flying_supervisor()
    d = sup.update(t + 0.05, airborne(armed=False))
    assert sup.phase is Phase.IDLE and d.control is Control.NONE
    assert any("disarmed in the air" in e for e in d.events)


def test_the_disarm_after_a_failsafe_landing_is_a_landing_not_a_take_over():
    """A soak's battery landing said 'disarmed in the air' when the FC disarmed on the
    ground, and never 'landed in failsafe'."""
    sup, t = flying_supervisor()
    sup.update(t + 0.05, airborne(battery_pct=FS.battery_land_pct))
    assert sup.failsafe is Failsafe.LAND
    sup.update(t + 0.1, airborne(battery_pct=FS.battery_land_pct, fc_mode="land"))
    d = sup.update(t + 5.0, inputs(fc_mode="land", battery_pct=FS.battery_land_pct))
    assert sup.phase is Phase.IDLE and any("landed in failsafe" in e for e in d.events)
    assert not any("disarmed in the air" in e for e in d.events)


def test_battery_low_holds_then_lands_and_critical_lands_at_once():
    sup, t = flying_supervisor()
    d = sup.update(t + 0.05, airborne(battery_pct=FS.battery_hold_pct - 1))
    assert sup.failsafe is Failsafe.HOLD and sup.cause == "battery low"
    assert d.requests == [("mode", "hold")]
    sup.update(t + 0.07, airborne(battery_pct=FS.battery_hold_pct - 1))   # FC still offboard
    sup.update(t + 0.09, airborne(battery_pct=FS.battery_hold_pct - 1, fc_mode="hold"))
    assert sup.phase is Phase.FLYING and sup.failsafe is Failsafe.HOLD    # the hold we asked
    d = sup.update(t + 0.1, airborne(battery_pct=FS.battery_land_pct, fc_mode="hold"))
    assert sup.failsafe is Failsafe.LAND and d.requests == [("mode", "land")]
    assert sup.set_goal(t + 0.2, GOAL).startswith("refused")
    volts = Supervisor(MissionSettings(), FailsafeSettings(battery_land_V=13.2,
                                                           battery_hold_V=14.0), 1.5)
    volts.set_goal(0.0, GOAL)
    volts.phase = Phase.FLYING
    volts.update(1.0, airborne(battery_V=13.1))
    assert volts.failsafe is Failsafe.LAND


def test_a_dead_receive_link_stops_the_stream_and_asks_for_hold_then_land_unheard():
    """It used to stream the open-loop hover forever, so PX4's offboard-loss failsafe
    never tripped. Every FC message stopping at once is a lost link after link_silence_s
    (not heartbeat_timeout_s); without a state, the stream stops at once, and the FC is
    asked for its HOLD (a link dead one way still carries it), then LAND after hold_s."""
    sup, t = flying_supervisor()
    d = sup.update(t + 0.05, airborne(odometry_age_s=0.3, fc_silent_s=0.3))
    assert sup.failsafe is Failsafe.HOVER                      # stale odometry, first
    d = sup.update(t + 0.3, airborne(odometry_age_s=0.6, fc_silent_s=0.6))
    assert sup.failsafe is Failsafe.LINK_LOST and d.control is Control.NONE
    assert any("setpoints stopped" in e for e in d.events) and d.hand_over
    assert d.requests == [("mode", "hold")]
    deaf = airborne(heartbeat_age_s=2.0, odometry_age_s=2.0, fc_silent_s=2.0)
    asked = []
    for k in range(1, 200):
        t_k = t + 0.3 + 0.05 * k
        d = sup.update(t_k, deaf)
        assert d.control is Control.NONE
        asked += [(round(t_k - t - 0.3, 2), r) for r in d.requests]
        for r in d.requests:                             # never acknowledged: retried
            sup.retry(t_k + 0.5, r)
    assert asked and all(r == ("mode", "hold") for s, r in asked if s < FS.hold_s)
    assert ("mode", "land") in [r for s, r in asked if s >= FS.hold_s]
    assert all(r == ("mode", "land") for s, r in asked if s >= FS.hold_s)


def test_heard_again_after_the_hand_over_the_vehicle_stays_in_the_hold_failsafe():
    """The FC holds where the service asked it to; a new goal resumes from there, and the
    requests that went unanswered while the link was deaf are not held against it."""
    sup, t = flying_supervisor()
    sup.update(t + 0.05, airborne(odometry_age_s=0.6, fc_silent_s=0.6))
    deaf = airborne(heartbeat_age_s=2.0, odometry_age_s=2.0, fc_silent_s=2.0)
    for k in range(1, 30):
        for r in sup.update(t + 0.05 + 0.05 * k, deaf).requests:
            sup.retry(t + 0.05 + 0.05 * k, r)
    d = sup.update(t + 2.0, airborne(fc_mode="hold"))
    assert "link back" in d.events and sup.failsafe is Failsafe.HOLD
    assert sup.phase is Phase.FLYING and d.control is Control.NONE
    d = sup.update(t + 2.05, airborne(fc_mode="hold"))
    assert sup.phase is Phase.FLYING and sup.failsafe is Failsafe.HOLD     # not taken over
    assert sup.set_goal(t + 2.1, GOAL + [0.0, 1.0, 0.0]) == "flying to the new goal"
    d = sup.update(t + 2.15, airborne(fc_mode="hold"))
    assert d.requests == [("mode", "offboard")]
    # without a new goal, HOLD escalates to LAND as any HOLD failsafe does
    sup2, t2 = flying_supervisor()
    sup2.update(t2 + 0.05, airborne(odometry_age_s=0.6, fc_silent_s=0.6))
    sup2.update(t2 + 1.0, airborne(fc_mode="hold"))
    d = sup2.update(t2 + 1.05 + FS.hold_s, airborne(fc_mode="hold"))
    assert sup2.failsafe is Failsafe.LAND and d.requests == [("mode", "land")]


def test_heartbeats_lost_with_odometry_still_flowing_hold_for_link_lost_s_then_stop():
    sup, t = flying_supervisor()
    d = sup.update(t + 0.05, airborne(heartbeat_age_s=2.0))
    assert sup.failsafe is Failsafe.LINK_LOST and d.control is Control.HOLD_POINT
    d = sup.update(t + 0.05 + FS.link_lost_s + 0.1, airborne(heartbeat_age_s=3.0))
    assert d.control is Control.NONE and any("setpoints stopped" in e for e in d.events)


def test_the_open_loop_hover_is_bounded():
    fs = FailsafeSettings(hover_s=30.0, open_loop_max_s=3.0)
    sup = Supervisor(MissionSettings(), fs, heartbeat_timeout_s=1.5)
    sup.set_goal(0.0, GOAL)
    sup.phase, sup._seen_offboard = Phase.FLYING, True
    stale = airborne(odometry_age_s=5.0)
    assert sup.update(1.0, stale).control is Control.LEVEL_HOVER
    assert sup.update(3.9, stale).control is Control.LEVEL_HOVER
    d = sup.update(4.1, stale)
    assert d.control is Control.NONE and any("open loop" in e for e in d.events)


def test_take_off_and_arrival_timeouts():
    sup = Supervisor(MissionSettings(), FS, heartbeat_timeout_s=1.5)
    sup.set_goal(0.0, GOAL)
    t = 0.0
    while sup.phase is not Phase.TAKEOFF:
        t += 0.05
        sup.update(t, inputs(fc_mode="offboard" if t > 1.0 else "other", armed=t > 1.5))
    sup.update(t + FS.takeoff_timeout_s + 0.1, airborne(z=0.1))    # stuck on the ground
    assert sup.failsafe is Failsafe.HOLD and sup.cause == "take-off timeout"
    sup, t = flying_supervisor()
    sup.update(FS.arrival_timeout_s + 1.0, airborne())
    assert sup.failsafe is Failsafe.HOVER and sup.cause == "arrival timeout"


def test_a_new_goal_during_a_hold_takes_the_vehicle_back_into_offboard():
    sup, t = flying_supervisor()
    geo = airborne(in_geofence=False)
    sup.update(t + 0.05, geo)
    sup.update(t + 0.1, airborne(in_geofence=False, fc_mode="hold"))
    assert sup.failsafe is Failsafe.HOLD
    assert sup.set_goal(t + 0.2, GOAL) == "flying to the new goal"
    d = sup.update(t + 0.25, airborne(fc_mode="hold"))
    assert d.requests == [("mode", "offboard")] and d.control is Control.AUTONOMY
    d = sup.update(t + 0.3, airborne())                        # OFFBOARD again
    assert sup.phase is Phase.FLYING and d.requests == []


def test_a_landing_that_ends_in_hold_on_the_ground_is_landed_not_taken_over():
    """Seen in a loop-back flight: after the operator's LAND the FC disarmed and switched
    to HOLD on the ground, and the service said 'standing by: FC in hold'."""
    sup, t = flying_supervisor()
    sup.land(t)
    d = sup.update(t + 0.05, airborne())
    assert sup.phase is Phase.LANDING and d.requests == [("mode", "land")]
    d = sup.update(t + 5.0, inputs(fc_mode="hold"))              # landed, disarmed, HOLD
    assert sup.phase is Phase.IDLE and "landed and disarmed" in d.events
    assert not any("standing by" in e for e in d.events)


def test_a_landing_holds_where_the_vehicle_is_not_where_it_took_off():
    """Until the FC is in LAND the service holds a point: the take-off point, 36 m back
    across the forest, was held in a loop-back flight's recording (found by its plot)."""
    sup, t = flying_supervisor()
    far = airborne()
    far.x[0:3] = [30.0, 4.0, 1.2]
    sup.update(t + 0.05, far)
    sup.land(t + 0.1)
    d = sup.update(t + 0.15, far)
    assert sup.phase is Phase.LANDING and ("mode", "land") in d.requests
    assert d.control is Control.HOLD_POINT
    assert np.allclose(d.hold_W_m, far.x[0:3])


def test_the_take_off_climbs_along_a_ramp_not_a_step():
    """A hold point a whole take-off height up had the MPC stream full thrust on the
    ground: at arming the vehicle leapt up at 2.4 m/s. It rises at takeoff_speed_mps."""
    m = MissionSettings()
    sup = Supervisor(m, FS, heartbeat_timeout_s=1.5)
    sup.set_goal(0.0, GOAL)
    for t in (0.1, 0.7, 0.9):
        d = sup.update(t, inputs(fc_mode="offboard" if t > 0.8 else "other"))
        assert d.hold_W_m[2] == 0.0
    sup.update(1.0, inputs(fc_mode="offboard", armed=True))
    assert sup.phase is Phase.TAKEOFF
    t, heights = 1.0, []
    while sup.phase is Phase.TAKEOFF and t < 5.0:
        t += 0.05
        d = sup.update(t, airborne(z=heights[-1] if heights else 0.0))   # following it
        heights.append(d.hold_W_m[2])
    steps = np.diff([0.0, *heights])
    assert np.all(steps <= m.takeoff_speed_mps * 0.05 + 1e-9)
    assert heights[-1] == pytest.approx(m.takeoff_height_m)
    assert sup.phase is Phase.FLYING
