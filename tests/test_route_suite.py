"""The varied route suite (bench/suite.py, `bench routes --suite`): cases a planner can be
scored on, seeds that keep tuning and reporting apart, and the exact success check on
round obstacles."""

import json

import numpy as np
import pytest

from kinojgm_onboard.bench import routes, suite
from kinojgm_onboard.planning.route import KinoRoute, constant_acc_coef

RADIUS = 0.2


@pytest.mark.parametrize("generator", sorted(suite.GENERATORS))
def test_every_generator_gives_cases_a_planner_can_start(generator):
    """Starts and goals inside the map, clear of every obstacle by more than the vehicle
    radius and at least 20 m apart; start velocities within the 3 m/s per-axis limit."""
    for case in suite.generate(generator, 249, maps=2, pairs=3, split="tune"):
        vmap = case.voxel_map(0.1)
        assert vmap.occupied.any()
        for k, (s, g) in enumerate(zip(case.starts, case.goals)):
            assert np.hypot(*(g - s)[:2]) >= suite.MIN_PAIR_DISTANCE_M
            assert vmap.inside(s) and vmap.inside(g)
            assert vmap.clearance(s) > RADIUS and vmap.clearance(g) > RADIUS
            assert np.all(np.abs(case.start_v(k)) <= 3.0)


def test_the_tuning_and_held_out_splits_never_share_a_map():
    tune = suite.generate("square", 149, maps=3, pairs=2, split="tune")
    held = suite.generate("square", 149, maps=3, pairs=2, split="heldout")
    again = suite.generate("square", 149, maps=3, pairs=2, split="heldout")
    for a in tune:
        assert all(not np.array_equal(a.boxes, b.boxes) for b in held)
    assert all(np.array_equal(a.boxes, b.boxes) for a, b in zip(held, again))


def test_a_start_at_speed_heads_at_a_pillar_and_a_goal_hides_behind_one():
    for case in suite.generate("at_speed", 149, maps=2, pairs=3, split="tune"):
        vmap = case.voxel_map(0.1)
        for k, s in enumerate(case.starts):
            v = case.start_v(k)
            assert 2.0 - 1e-9 <= np.linalg.norm(v) <= 3.0 + 1e-9
            ahead = s + np.outer(np.linspace(0.0, 5.5, 56), v / np.linalg.norm(v))
            assert vmap.clearance(ahead).min() < RADIUS      # coasting on would hit it
    for case in suite.generate("behind_pillar", 149, maps=2, pairs=3, split="tune"):
        vmap = case.voxel_map(0.1)
        for s, g in zip(case.starts, case.goals):
            line = g + np.outer(np.linspace(0.5, 1.5, 21), (s - g) / np.linalg.norm(s - g))
            assert vmap.clearance(line).min() < RADIUS


def test_round_obstacles_are_in_the_map_and_in_the_strict_check():
    """A cylinder's voxels are the voxel centres inside it, and a route through it fails
    the strict check (against the true circle, not the voxels) where one beside it passes."""
    case = routes.Case(np.zeros((0, 6)), np.zeros((1, 3)), np.zeros((1, 3)),
                       suite.ORIGIN, suite.SIZE, 1,
                       cylinders=np.array([[0.0, 0.0, 0.5, 0.0, 5.0]]))
    vmap = case.voxel_map(0.1)
    assert vmap.clearance(np.array([0.0, 0.0, 1.0])) < 0.0
    assert vmap.clearance(np.array([0.8, 0.0, 1.0])) > 0.0
    d = suite.cylinder_signed_distance(np.array([[1.0, 0.0, 1.0], [0.0, 0.0, 1.0]]),
                                       case.cylinders)
    assert d[:, 0] == pytest.approx([0.5, -0.5])

    def straight(y):
        start, goal = np.array([-3.0, y, 1.0]), np.array([3.0, y, 1.0])
        return KinoRoute(0.0, constant_acc_coef(start, np.array([1.0, 0.0, 0.0]),
                                                np.zeros(3))[None], np.array([6.0]),
                         np.zeros(3)), goal
    route, goal = straight(0.0)
    assert routes.check_route(route, goal, case, RADIUS, 3.0, 2.0)[0] is False
    route, goal = straight(0.8)
    assert routes.check_route(route, goal, case, RADIUS, 3.0, 2.0) == (True, "")


def test_the_suite_reports_pairs_and_targets(tmp_path):
    """`bench routes --suite` writes per-case paired differences and the issue's targets."""
    out = tmp_path / "suite.json"
    assert routes.main(["--suite", "--generators", "round,at_speed", "--densities", "149",
                        "--maps", "1", "--pairs", "2", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["split"] == "heldout" and report["cases"] == "suite"
    assert {(p["generator"], p["n"]) for p in report["paired"]} == {("round", 2),
                                                                     ("at_speed", 2)}
    for row in report["results"]:
        assert row["n"] == 2 and row["time_ms"]["mean"] > 0
    assert report["targets"] == []            # the targets are for 499 obstacles


def test_every_failed_search_is_listed_with_its_reason(tmp_path):
    """The JSON keeps every case a planner failed, where and why (the printout shows ten):
    with a cap of 5 expansions no search through a forest reaches its goal."""
    out = tmp_path / "routes.json"
    assert routes.main(["--densities", "149", "--maps", "1", "--pairs", "2",
                        "--set", "search.max_expansions=5",
                        "--set", "search.retry_resolution_m=null", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    failed = {(r["planner"], r["map"], r["pair"]) for r in report["failures"]}
    expected = sum(round(row["n"] * (1 - row["success_rate"])) for row in report["results"])
    assert len(report["failures"]) == expected == 4 and len(failed) == 4
    # every trial is in the JSON, so two runs can be paired case by case
    assert len(report["trials"]) == sum(row["n"] for row in report["results"])
    assert {(r["planner"], r["map"], r["pair"]) for r in report["trials"]
            if not r["success"]} == failed
    assert all(r["status"] == "budget" and r["why"] == "budget" and r["expansions"] == 5
               for r in report["failures"])             # a capped search stops at its cap


def test_every_start_at_speed_can_stop_straight_clear_of_the_obstacles():
    """A start at speed keeps a way out: its straight stop at the paper's 2 m/s^2 per axis
    stays clear of every obstacle (the pillar ahead stands beyond it), and the forest
    keeps its density (a pillar in the way is drawn again elsewhere). Before, 5 of these
    75 stops ran into a pillar."""
    from sitl.world import box_signed_distance
    for case in suite.generate("at_speed", 499, maps=25, pairs=3, split="tune"):
        for k, s in enumerate(case.starts):
            stop = suite.straight_stop_xy(s, case.start_v(k))
            points = np.column_stack([stop, np.full(len(stop), s[2])])
            assert box_signed_distance(points, case.boxes).min() >= RADIUS
        assert len(case.boxes) >= 499
