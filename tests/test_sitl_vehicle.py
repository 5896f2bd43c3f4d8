"""The SITL in stepping mode: physics, wind, worlds, the depth sensor and PX4's rules."""

import dataclasses

import numpy as np
import pytest

from kinojgm_onboard.config import G_MPS2
from kinojgm_onboard.rotation import quat_from_euler_zyx
from sitl.autopilot import (MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_SET_MODE,
                            MAV_CMD_NAV_TAKEOFF, MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED,
                            FlightMode)
from sitl.config import DisturbanceSettings, PhysicsSettings, SimConfig, WorldSettings
from sitl.disturbance import Disturbance
from sitl.vehicle import SimVehicle
from sitl.world import World, WorldError, load_world, random_forest

CALM = DisturbanceSettings(noise_sigma_mps2=0.0)
OFFBOARD = (1.0, 6.0, 0.0)


def _flying(cfg: SimConfig, world=None) -> SimVehicle:
    """A vehicle that took off to 2.5 m and holds there."""
    v = SimVehicle(cfg, world)
    assert v.command(MAV_CMD_COMPONENT_ARM_DISARM, (1.0,)) == MAV_RESULT_ACCEPTED
    assert v.command(MAV_CMD_NAV_TAKEOFF, ()) == MAV_RESULT_ACCEPTED
    v.advance(8.0)
    assert v.p_W_m[2] == pytest.approx(2.5, abs=0.1)
    return v


def _stream(v: SimVehicle, q, thrust, until_s, period_s=0.02):
    while v.t_s < until_s - 1e-9:
        v.set_attitude_target(q, thrust)
        v.advance(v.t_s + period_s)


def test_offboard_hover_thrust_holds_altitude():
    cfg = SimConfig(disturbance=CALM)
    v = _flying(cfg)
    hover = v.physics.airframe.hover_thrust
    _stream(v, [1, 0, 0, 0], hover, v.t_s + 0.1)
    assert v.command(MAV_CMD_DO_SET_MODE, OFFBOARD) == MAV_RESULT_ACCEPTED
    z0, zs = v.p_W_m[2], []
    t_end = v.t_s + 5.0
    while v.t_s < t_end:
        _stream(v, [1, 0, 0, 0], hover, v.t_s + 0.1)
        zs.append(v.p_W_m[2])
    assert np.max(np.abs(np.array(zs) - z0)) < 0.2


def test_configured_hover_thrust_is_where_the_vehicle_hovers():
    cfg = SimConfig(disturbance=CALM, physics=PhysicsSettings(hover_thrust=0.62))
    v = _flying(cfg)
    assert v.physics.airframe.hover_thrust == pytest.approx(0.62)
    _stream(v, [1, 0, 0, 0], 0.62, v.t_s + 0.1)
    assert v.command(MAV_CMD_DO_SET_MODE, OFFBOARD) == MAV_RESULT_ACCEPTED
    z0 = v.p_W_m[2]
    _stream(v, [1, 0, 0, 0], 0.62, v.t_s + 3.0)
    assert abs(v.p_W_m[2] - z0) < 0.2 and abs(v.v_W_mps[2]) < 0.1


def test_wind_pushes_a_level_vehicle_as_eq1_predicts():
    cfg = SimConfig(disturbance=DisturbanceSettings(nominal_W_mps2=(0.0, 2.0, 0.0),
                                                   noise_sigma_mps2=0.0),
                    physics=PhysicsSettings(drag_body_per_s=(0.0, 0.0, 0.0)))
    v = _flying(cfg)
    hover = v.physics.airframe.hover_thrust
    _stream(v, [1, 0, 0, 0], hover, v.t_s + 0.1)
    v.command(MAV_CMD_DO_SET_MODE, OFFBOARD)
    _stream(v, [1, 0, 0, 0], hover, v.t_s + 0.5)   # let the attitude settle level
    y0, vy0, t0 = v.p_W_m[1], v.v_W_mps[1], v.t_s
    _stream(v, [1, 0, 0, 0], hover, t0 + 2.0)
    dt = v.t_s - t0
    assert v.p_W_m[1] - y0 == pytest.approx(vy0 * dt + 0.5 * 2.0 * dt * dt, rel=0.03)


def test_collision_is_detected_and_reported():
    box = np.array([[-15.0, -1.0, 0.0, -14.5, 1.0, 5.0]])
    world = World(box, np.array([-20, -20, 0.0]), np.array([40, 40, 5.0]),
                  np.array([-18.0, 0, 0]), np.array([18.0, 0, 1]))
    v = _flying(SimConfig(disturbance=CALM), world)
    assert v.collisions == 0
    pitch_forward = quat_from_euler_zyx(0.0, 0.25, 0.0)  # nose down: accelerate along +x
    thrust = v.physics.airframe.hover_thrust / np.cos(0.25)
    _stream(v, pitch_forward, thrust, v.t_s + 0.1)
    v.command(MAV_CMD_DO_SET_MODE, OFFBOARD)
    _stream(v, pitch_forward, thrust, v.t_s + 4.0)
    assert v.collisions >= 1
    assert v.min_clearance_m < 0
    assert any("Collision" in text for _, text in v.autopilot.events)


def test_depth_points_lie_on_obstacle_surfaces_in_range_and_view():
    cfg = SimConfig(world=WorldSettings(obstacles=499, seed=4), disturbance=CALM)
    v = _flying(cfg)
    frame = v.frames[-1]
    assert len(frame.points_W_m) > 10
    d = v.world.signed_distance(frame.points_W_m)
    assert np.all(np.abs(d) < 1e-6)
    rel = frame.points_W_m - frame.p_W_m
    assert np.all(np.linalg.norm(rel, axis=1) <= cfg.sensor.range_m + 1e-6)
    assert np.all(rel[:, 0] > 0)  # identity yaw: the camera looks along +x


def test_disturbance_is_bounded_reproducible_and_centred():
    s = DisturbanceSettings(nominal_W_mps2=(-1.0, 2.0, 0.0), noise_sigma_mps2=0.4,
                            noise_bound_mps2=0.5, noise_rate_hz=20.0)
    a = Disturbance(s, np.random.default_rng(5)).sample(0.0, 1 / 400, 40_000)
    b = Disturbance(s, np.random.default_rng(5)).sample(0.0, 1 / 400, 40_000)
    assert np.array_equal(a, b)
    noise = a - np.array([-1.0, 2.0, 0.0])
    assert np.max(np.abs(noise)) <= 0.5 + 1e-12
    assert np.abs(noise.mean(axis=0)).max() < 0.05
    # held for 1/20 s = 20 physics steps between draws
    assert np.all(a[0] == a[19]) and not np.all(a[19] == a[20])


def test_forest_respects_count_clearance_and_round_trips(tmp_path):
    w = random_forest(249, np.random.default_rng(1))
    assert w.boxes.shape == (249, 6)
    widths = w.boxes[:, 3] - w.boxes[:, 0]
    assert widths.min() >= 0.5 and widths.max() <= 0.7
    for keep_out in (w.start_W_m, w.goal_W_m):
        p = np.array([keep_out[0], keep_out[1], 1.0])
        assert w.signed_distance(p[None])[0] >= 2.0 - 1e-9
    again = random_forest(249, np.random.default_rng(1))
    assert np.array_equal(w.boxes, again.boxes)
    w.save(tmp_path / "w.npz")
    loaded = load_world(tmp_path / "w.npz")
    assert np.array_equal(loaded.boxes, w.boxes)


def test_bad_world_files_are_refused(tmp_path):
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(WorldError):
        load_world(tmp_path / "junk.npz")
    np.savez(tmp_path / "partial.npz", boxes=np.zeros((2, 6)))
    with pytest.raises(WorldError, match="missing"):
        load_world(tmp_path / "partial.npz")
    np.savez(tmp_path / "inverted.npz", boxes=np.array([[1.0, 1, 1, 0, 0, 0]]),
             origin=np.zeros(3), size=np.ones(3), start=np.zeros(3), goal=np.zeros(3))
    with pytest.raises(WorldError, match="max corner"):
        load_world(tmp_path / "inverted.npz")


def test_offboard_needs_a_stream_and_its_loss_means_hold_then_land():
    cfg = SimConfig(disturbance=CALM)
    cfg = dataclasses.replace(cfg, autopilot=dataclasses.replace(cfg.autopilot,
                                                                 failsafe_hold_s=2.0))
    v = _flying(cfg)
    assert v.command(MAV_CMD_DO_SET_MODE, OFFBOARD) == MAV_RESULT_DENIED
    v.set_attitude_target([1, 0, 0, 0], 0.5)       # one setpoint is not a stream
    assert v.command(MAV_CMD_DO_SET_MODE, OFFBOARD) == MAV_RESULT_DENIED
    hover = v.physics.airframe.hover_thrust
    _stream(v, [1, 0, 0, 0], hover, v.t_s + 0.5)
    assert v.command(MAV_CMD_DO_SET_MODE, OFFBOARD) == MAV_RESULT_ACCEPTED
    t_last = v.t_s
    v.advance(t_last + 0.9)
    assert v.autopilot.mode is FlightMode.OFFBOARD
    v.advance(t_last + 1.2)
    assert v.autopilot.mode is FlightMode.HOLD
    v.advance(t_last + 1.0 + 2.1)
    assert v.autopilot.mode is FlightMode.LAND
    v.advance(v.t_s + 10.0)
    assert v.p_W_m[2] == pytest.approx(0.0, abs=0.01) and not v.autopilot.armed
    assert v.ground_contacts == 0                   # the FC's LAND is a landing
    texts = [t for _, t in v.autopilot.events]
    assert any("offboard signal lost" in t for t in texts)
    assert any("landing" in t.lower() for t in texts)


def test_a_soft_touch_down_in_offboard_is_a_ground_contact():
    """A vehicle the companion lets sink onto the ground in OFFBOARD, level and slowly,
    has touched the ground in flight: only the FC's LAND lands. (Judged by speed and
    tilt, a loop-back flight that hit the ground mid-route at 2.0 m/s and 45 deg scored
    clean: the ground had stopped the states the check read.)"""
    v = _flying(SimConfig(disturbance=CALM))
    hover = v.physics.airframe.hover_thrust
    _stream(v, [1, 0, 0, 0], hover, v.t_s + 0.5)
    assert v.command(MAV_CMD_DO_SET_MODE, OFFBOARD) == MAV_RESULT_ACCEPTED
    speeds = []
    while v.p_W_m[2] > 1e-6 and v.t_s < 60.0:
        thrust = hover * (0.97 if v.v_W_mps[2] > -0.3 else 1.0)   # sink at about 0.3 m/s
        _stream(v, [1, 0, 0, 0], thrust, v.t_s + 0.05)
        speeds.append(abs(v.v_W_mps[2]))
    _stream(v, [1, 0, 0, 0], 0.3 * hover, v.t_s + 0.5)
    assert v.autopilot.mode is FlightMode.OFFBOARD and max(speeds) < 1.0
    assert v.ground_contacts == 1


def test_disarm_in_the_air_needs_force():
    v = _flying(SimConfig(disturbance=CALM))
    assert v.command(MAV_CMD_COMPONENT_ARM_DISARM, (0.0, 0.0)) == MAV_RESULT_DENIED
    assert v.autopilot.armed
    assert v.command(MAV_CMD_COMPONENT_ARM_DISARM, (0.0, 21196.0)) == MAV_RESULT_ACCEPTED
    assert not v.autopilot.armed


def test_on_the_ground_the_rate_integrator_holds_and_the_vehicle_lifts_off_level():
    """PX4's rate controller integrates only when not landed. The ground holds the rates
    at 0 against a 2 rad/s roll setpoint; an integrator that wound up there tipped the
    vehicle at lift-off. Held, a level lift-off after it stays level."""
    v = SimVehicle(SimConfig(disturbance=CALM))
    assert v.command(MAV_CMD_COMPONENT_ARM_DISARM, (1.0,)) == MAV_RESULT_ACCEPTED
    roll = np.array([2.0, 0.0, 0.0])
    for _ in range(25):
        v.set_attitude_target([1, 0, 0, 0], 0.2, w_B_radps=roll)
        v.advance(v.t_s + 0.02)
    assert v.command(MAV_CMD_DO_SET_MODE, OFFBOARD) == MAV_RESULT_ACCEPTED
    for _ in range(25):
        v.set_attitude_target([1, 0, 0, 0], 0.3, w_B_radps=roll)
        v.advance(v.t_s + 0.02)
    assert v.p_W_m[2] == 0.0
    assert np.abs(v.xs[17:20]).max() < 1e-9             # the rate integrator
    for _ in range(25):
        v.set_attitude_target([1, 0, 0, 0], 0.8, w_B_radps=np.zeros(3))
        v.advance(v.t_s + 0.02)
    q = v.q_WB
    assert v.p_W_m[2] > 0.1
    assert np.degrees(2 * np.arcsin(np.hypot(q[1], q[2]))) < 5.0
