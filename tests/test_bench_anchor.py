"""`bench routes --anchor-cmd`: an outside planner on Table I's maps, over a file protocol
(bench/anchor_routes.py). A stand-in anchor here reads the file as a C++ one would, checks
the occupancy it was sent, and answers with one straight cubic per pair."""

import json
import sys
import textwrap

import numpy as np
import pytest

from kinojgm_onboard.bench import routes
from kinojgm_onboard.bench.suite import Case
from kinojgm_onboard.config import PlanningSettings

RADIUS = 0.2
ORIGIN, SIZE = np.array([-20.0, -20.0, 0.0]), np.array([40.0, 40.0, 5.0])

# reads the cases file by its documented layout; per pair a cubic from the start at rest
# to the goal at rest in T seconds (the route a planner would give in empty space), with
# "iterations" the number of occupied voxels it was sent in that map
ANCHOR = textwrap.dedent("""
    import json, sys
    import numpy as np
    cases, out, T = sys.argv[-2], sys.argv[-1], float(sys.argv[1])
    with open(cases, "rb") as f, open(out, "w") as o:
        for m in range(int(f.readline())):
            head = f.readline().split()
            nx, ny, nz = (int(x) for x in head[:3])
            npairs = int(head[10])
            occ = np.frombuffer(f.read(nx * ny * nz), np.uint8)
            pairs = np.frombuffer(f.read(72 * npairs), "<f8").reshape(npairs, 9)
            f.readline()
            for k, row in enumerate(pairs):
                p0, g = row[:3], row[6:]
                dp = g - p0
                coef = [[p0[d], 0.0, 3 * dp[d] / T ** 2, -2 * dp[d] / T ** 3] for d in range(3)]
                o.write(json.dumps({"map": m, "pair": k, "status": 2, "time_ms": 1.5,
                                    "iterations": int(occ.sum()), "pieces": [],
                                    "shot": {"t": T, "coef": coef}}) + "\\n")
    """)


@pytest.fixture()
def anchor(tmp_path):
    path = tmp_path / "anchor.py"
    path.write_text(ANCHOR)
    return f"{sys.executable} {path}"


def _cases():
    """One map with a pillar across the first pair's straight line and none across the
    second's."""
    pillar = np.array([[-0.3, -0.3, 0.0, 0.3, 0.3, 5.0]])
    starts = np.array([[-18.0, 0.0, 1.0], [-18.0, 10.0, 1.0]])
    goals = np.array([[18.0, 0.0, 1.0], [18.0, 10.0, 1.0]])
    return {499: [Case(pillar, starts, goals, ORIGIN, SIZE, 1)]}


def test_the_anchor_sees_our_obstacles_and_its_routes_are_judged_by_our_rule(anchor):
    planning = PlanningSettings()
    cases = _cases()
    records = routes.anchor_trials(cases, planning, RADIUS, f"{anchor} 40", "stand_in")
    vmap = cases[499][0].voxel_map(planning.map_resolution_m)
    clearance = RADIUS + planning.search.margin_m
    sent = int(((vmap.esdf() - vmap.error_m) < clearance).sum())
    assert [r["expansions"] for r in records] == [sent, sent] and sent > 0
    through, beside = records
    assert not through["success"] and "closer than the vehicle radius" in through["why"]
    assert beside["success"] and beside["duration_s"] == pytest.approx(40.0)
    assert beside["time_ms"] == 1.5 and beside["planner"] == "stand_in"


def test_a_route_over_the_limits_is_told_apart_from_one_into_an_obstacle(anchor):
    """Fast-Planner's shot does not keep the acceleration limit: such a route fails the
    strict rule but counts as reaching the goal clear, limits aside."""
    records = routes.anchor_trials(_cases(), PlanningSettings(), RADIUS, f"{anchor} 8",
                                   "stand_in")
    through, beside = records
    assert not beside["success"] and "over the limit" in beside["why"]
    assert beside["success_without_limits"]
    assert not through["success_without_limits"]


def test_an_anchor_that_fails_or_answers_short_is_a_clear_error(tmp_path, anchor):
    short = tmp_path / "short.py"
    short.write_text(ANCHOR.replace('for k, row in enumerate(pairs):',
                                    'for k, row in enumerate(pairs[:1]):'))
    with pytest.raises(RuntimeError, match="answered 1 of 2 pairs"):
        routes.anchor_trials(_cases(), PlanningSettings(), RADIUS,
                             f"{sys.executable} {short} 40", "stand_in")
    with pytest.raises(RuntimeError, match="failed"):
        routes.anchor_trials(_cases(), PlanningSettings(), RADIUS,
                             f"{sys.executable} -c 'raise SystemExit(3)'", "stand_in")


def test_bench_routes_prints_our_planners_time_as_a_ratio_to_the_anchors(tmp_path, anchor,
                                                                          capsys):
    out = tmp_path / "routes.json"
    assert routes.main(["--densities", "149", "--maps", "1", "--pairs", "1", "--anchor-cmd",
                        f"{anchor} 40", "--anchor-name", "stand_in", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    report = json.loads(out.read_text())["anchor"]
    assert report["name"] == "stand_in"
    ratios = {r["planner"]: r for r in report["ratios"]}
    assert set(ratios) == {"kino_jss", "kino_rs"}
    assert all(r["mean_time_ratio"] > 0 for r in ratios.values())
    assert "kino_rs mean time is" in printed and "stand_in's" in printed
