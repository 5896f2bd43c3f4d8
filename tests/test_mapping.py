"""Voxel map and sliding window: rasterised boxes, conservative clearance, the window drops."""

import numpy as np
import pytest

from kinojgm_onboard.mapping.sliding_map import SlidingVoxelMap
from kinojgm_onboard.mapping.voxel_map import VoxelMap
from sitl.world import box_signed_distance, random_forest


def test_clearance_is_a_lower_bound_on_the_true_distance():
    world = random_forest(60, np.random.default_rng(0), size_m=(10.0, 10.0, 3.0),
                          start_W_m=(-4, 0, 0), goal_W_m=(4, 0, 1))
    vmap = VoxelMap.from_boxes(world.boxes, world.origin_m, world.size_m, 0.1)
    pts = world.origin_m + np.random.default_rng(1).uniform(0, 1, (5000, 3)) * world.size_m
    true = np.minimum(box_signed_distance(pts, world.boxes).min(axis=1),
                      np.minimum(pts[:, 2], world.size_m[2] - pts[:, 2]))
    lower = vmap.clearance(pts)
    outside = true > 0
    assert np.all(lower[outside] <= true[outside] + 1e-9)
    assert np.all(lower[~outside] <= 1e-9)           # inside an obstacle: always a collision
    assert np.mean(true[outside] - lower[outside]) < 0.2   # and not uselessly loose
    assert np.all(vmap.clearance(np.array([[100.0, 0, 1]])) == -np.inf)


def test_points_mark_voxels_and_bad_points_are_skipped():
    vmap = VoxelMap.empty([0, 0, 0], [4, 4, 2], 0.1)
    n = vmap.add_points(np.array([[1.05, 1.05, 1.05], [np.nan, 1, 1], [9, 9, 9]]))
    assert n == 1 and vmap.occupied.sum() == 1 and vmap.occupied[10, 10, 10]


def test_sliding_window_follows_the_vehicle_and_drops_what_leaves():
    window = SlidingVoxelMap((10.0, 10.0), 0.1, (0.0, 3.0))
    window.insert_cloud(np.array([[-4.0, 0.0, 1.0], [3.0, 2.0, 1.0]]))
    assert window.map.occupied.sum() == 2
    assert not window.recentre(np.array([0.5, 0.0, 1.0]))    # within recentre_m: no move
    assert window.recentre(np.array([3.0, 0.0, 1.0]))
    assert window.centre_m[0] == pytest.approx(3.0)
    assert window.map.occupied.sum() == 1                      # (-4, 0) left the window
    assert window.map.clearance(np.array([3.0, 2.0, 1.0])) < 0  # (3, 2) kept, same place
    window.recentre(np.array([30.0, 0.0, 1.0]))
    assert window.map.occupied.sum() == 0


def test_full_height_fraction_tells_pillars_from_floating_blocks_and_follows_new_obstacles():
    origin, size = np.array([-5.0, -5.0, 0.0]), np.array([10.0, 10.0, 5.0])
    vmap = VoxelMap.empty(origin, size, 0.1)
    assert vmap.full_height_fraction() == 1.0                        # nothing in it
    vmap.add_boxes(np.array([[-1.0, -1.0, 0.0, 0.0, 0.0, 5.0]]))     # a pillar, floor to ceiling
    assert vmap.full_height_fraction() == 1.0
    vmap.add_boxes(np.array([[2.0, 2.0, 1.0, 3.0, 3.0, 2.0]]))       # a floating block, as wide
    assert vmap.full_height_fraction() == pytest.approx(0.5)
    vmap.add_points(np.array([[-3.05, -3.05, 4.05]]))                 # one voxel, high up
    assert vmap.full_height_fraction() == pytest.approx(100 / 201)
