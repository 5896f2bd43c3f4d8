"""Observed space from depth frames: what the camera saw is seen, what it could not is not."""

import numpy as np

from kinojgm_onboard.mapping.observed_space import DepthCamera, ObservedSpace
from kinojgm_onboard.planning.route import KinoRoute, constant_acc_coef, stop_along
from sitl.config import SensorSettings
from sitl.depth_sensor import DepthSensor
from sitl.world import World

CAMERA = DepthCamera((90.0, 60.0), (48, 32), 5.0)
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])            # looking along +x (ENU east)


def _world(boxes):
    return World(boxes=np.asarray(boxes, float), origin_m=np.array([-10.0, -10.0, 0.0]),
                 size_m=np.array([20.0, 20.0, 5.0]), start_W_m=np.zeros(3),
                 goal_W_m=np.zeros(3))


def test_a_frame_marks_the_space_in_front_of_a_pillar_seen_and_its_shadow_unseen():
    pillar = [2.0, -0.3, 0.0, 2.6, 0.3, 5.0]
    world = _world([pillar])
    sensor = DepthSensor(SensorSettings(), world)
    p = np.array([0.0, 0.0, 1.5])
    points = sensor.scan(p, LEVEL, np.random.default_rng(0))
    # the camera model recovers each return's pixel: the pillar's face at 2 m
    depth = CAMERA.depths(p, LEVEL, points)
    assert np.isclose(depth.min(), 2.0, atol=1e-2)
    assert np.sum(depth < 5.0) == len(points)
    space = ObservedSpace(world.origin_m, world.size_m, cell_m=0.2)
    space.observe(CAMERA, p, LEVEL, points)
    assert space.seen(np.array([[1.5, 0.0, 1.5]]))[0]             # before the pillar
    assert not space.seen(np.array([[3.5, 0.0, 1.5]]))[0]         # in its shadow
    assert space.seen(np.array([[4.0, 2.5, 1.5]]))[0]             # beside it: no return
    assert not space.seen(np.array([[-1.0, 0.0, 1.5]]))[0]        # behind the camera
    assert not space.seen(np.array([[0.0, 4.0, 1.5]]))[0]         # outside the 90 deg view
    assert not space.seen(np.array([[6.0, 0.0, 1.5]]))[0]         # beyond the range
    # a ball is seen only when all of it is: the vehicle's clearance reaches the shadow
    edge = np.array([[1.7, 0.0, 1.5]])
    assert space.seen(edge)[0] and not space.seen(edge + [0.5, 0, 0], radius_m=0.4)[0]


def test_a_frame_from_a_turned_vehicle_marks_where_it_looks():
    yaw = np.pi / 2                                              # looking north (+y)
    q = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    space = ObservedSpace(np.array([-10.0, -10.0, 0.0]), np.array([20.0, 20.0, 5.0]))
    space.observe(CAMERA, np.array([0.0, 0.0, 1.5]), q, np.zeros((0, 3)))
    assert space.seen(np.array([[0.0, 3.0, 1.5]]))[0]
    assert not space.seen(np.array([[3.0, 0.0, 1.5]]))[0]


def test_a_stop_along_a_curved_route_stays_on_its_path_and_comes_to_rest():
    route = KinoRoute(0.0, np.stack([
        constant_acc_coef(np.zeros(3), np.array([3.0, 0, 0]), np.array([0, 1.0, 0])),
        constant_acc_coef(np.array([6.0, 2.0, 0]), np.array([3.0, 2.0, 0]), np.zeros(3))]),
        np.array([2.0, 2.0]), np.zeros(3))
    stop = stop_along(route, 1.0, 1.5, t0_s=10.0)
    t, p, v, a = stop.sample(0.01)
    assert stop.t0_s == 10.0
    assert np.allclose(p[0], route.state_at(np.array([1.0]))[0][0])
    assert np.linalg.norm(v[-1]) < 1e-9 and np.all(np.diff(np.linalg.norm(v, axis=1)) < 1e-6)
    path = route.sample(0.001)[1]
    off = max(np.min(np.linalg.norm(path - q, axis=1)) for q in p)
    assert off < 0.01
    assert np.isclose(stop.duration_s, np.linalg.norm([3.0, 1.0]) / 1.5, rtol=1e-3)


def test_a_ball_is_unseen_where_an_unseen_cell_lies_between_its_sphere_points():
    """A 0.4 m ball with one unseen 0.2 m cell inside it, 0.28 m off its centre on a
    horizontal diagonal: none of the centre, axis and corner-diagonal points falls in that
    cell, and the ball must still count as unseen."""
    space = ObservedSpace(np.array([-2.0, -2.0, 0.0]), np.array([4.0, 4.0, 3.0]), cell_m=0.2)
    space.seen_cells[:] = True
    centre = np.array([[0.1, 0.1, 1.1]])                 # a cell centre
    cell = space._index(centre + [0.2, 0.2, 0.0])[0][0]   # the diagonal neighbour
    space.seen_cells[tuple(cell)] = False
    assert space.seen(centre)[0] and space.seen(centre, radius_m=0.1)[0]
    assert not space.seen(centre, radius_m=0.4)[0]
    # where the body is, the ball is free though unseen
    assert space.seen(centre, radius_m=0.4, free_ball=(centre[0], 0.4))[0]


def test_a_spheroid_reaches_up_and_down_only_its_half_height():
    """The local planner's margin test is a spheroid (the clearance across, the body's
    radius up and down): an unseen cell 0.3-0.5 m below the point fails the 0.4 m ball
    but not the spheroid of half height 0.2 m, and one 0.3 m beside it fails both."""
    space = ObservedSpace(np.array([-2.0, -2.0, 0.0]), np.array([4.0, 4.0, 3.0]), cell_m=0.2)
    space.seen_cells[:] = True
    centre = np.array([[0.1, 0.1, 1.1]])
    below = tuple(space._index(centre - [0.0, 0.0, 0.4])[0][0])     # z 0.6-0.8 m
    space.seen_cells[below] = False
    assert not space.seen(centre, radius_m=0.4)[0]
    assert space.seen(centre, radius_m=0.4, half_height_m=0.2)[0]
    space.seen_cells[below] = True
    space.seen_cells[tuple(space._index(centre + [0.3, 0.0, 0.0])[0][0])] = False
    assert not space.seen(centre, radius_m=0.4, half_height_m=0.2)[0]
