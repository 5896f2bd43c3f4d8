"""A Table II campaign fanned out gives a serial run's flights, in the serial run's order:
on local worker processes and on a local Ray instance (bench/campaign.py)."""

from __future__ import annotations

import numpy as np

from kinojgm_onboard.bench.campaign import run_campaign
from kinojgm_onboard.bench.flights import flight
from kinojgm_onboard.config import PlanningSettings


def tiny_campaign() -> list[tuple]:
    """Two short flights of the Wu baseline (no GP to train), searches free of latency so
    each flight is deterministic."""
    cases = [(500, (-6.0, 0.0, 1.0), (2.0, 1.0, 1.0)), (501, (-6.0, 1.0, 1.0), (1.0, -1.0, 1.0))]
    return [("Wu", (0.0, 2.0, 0.0), 149, seed, np.array(start), np.array(goal), None, 12.0,
             0.2, PlanningSettings(), False, False) for seed, start, goal in cases]


def same_flights(a: list[dict], b: list[dict]) -> None:
    assert [r["seed"] for r in a] == [r["seed"] for r in b]
    for ra, rb in zip(a, b):
        assert np.array_equal(ra["path"], rb["path"])
        assert {k: v for k, v in ra.items() if k not in ("path", "boxes")} == \
            {k: v for k, v in rb.items() if k not in ("path", "boxes")}


def test_local_worker_processes_fly_what_a_serial_run_flies():
    jobs = tiny_campaign()
    serial = run_campaign(flight, jobs, workers=1, desc="serial")
    assert len(serial) == 2 and all(len(r["path"]) > 20 for r in serial)
    same_flights(serial, run_campaign(flight, jobs, workers=2, desc="processes"))


def test_a_local_ray_instance_flies_what_a_serial_run_flies():
    jobs = tiny_campaign()
    same_flights(run_campaign(flight, jobs[:1], workers=1),
                 run_campaign(flight, jobs[:1], ray_address="local", desc="ray"))


def test_table_one_on_worker_processes_finds_a_serial_run_s_routes():
    """bench routes --workers: each pair's Kino-JSS noise is seeded by the pair, so the
    routes, costs and node counts are a serial run's (the times are not: contention)."""
    from kinojgm_onboard.bench.routes import generate_cases
    from kinojgm_onboard.bench.routes import run as run_routes
    cases = {149: generate_cases(149, 2, 2, seed=4)}
    serial, _ = run_routes(cases, PlanningSettings(), 0.2, seed=4, workers=1)
    fanned, _ = run_routes(cases, PlanningSettings(), 0.2, seed=4, workers=2)
    assert len(serial) == 8
    for a, b in zip(serial, fanned):
        assert (a["planner"], a["map"], a["pair"]) == (b["planner"], b["map"], b["pair"])
        assert (a["success"], a["expansions"], a["insertions"], a["ctrl_cost"]) == \
            (b["success"], b["expansions"], b["insertions"], b["ctrl_cost"])
        if a["route"] is not None:
            assert np.array_equal(a["route"].coefs, b["route"].coefs)
