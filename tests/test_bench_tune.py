"""bench tune: the one tuning protocol's rule, on records of known figures."""

from kinojgm_onboard.bench.tune import choose, summarise


def _rec(planner, case, time_ms, success, cost, duration_s=10.0):
    return {"planner": planner, "generator": "square", "map": 0, "pair": case,
            "time_ms": time_ms, "success": success, "ctrl_cost": cost,
            "duration_s": duration_s if success else None}


def test_the_fastest_weight_whose_routes_are_as_good_as_the_best_is_chosen():
    records = {
        1.5: [_rec("kino_rs", k, 300.0, True, 10.0) for k in range(100)],
        5.0: [_rec("kino_rs", k, 100.0, True, 10.4) for k in range(100)],     # +4 %
        10.0: [_rec("kino_rs", k, 50.0, True, 11.0) for k in range(100)],     # +10 %
        20.0: [_rec("kino_rs", k, 20.0, k >= 5, 10.0) for k in range(100)],   # 95 %
    }
    rows = summarise(records, "kino_rs")
    assert [r["common_n"] for r in rows] == [95] * 4       # costs over cases all solved
    assert choose(rows)["lambda_heu"] == 5.0


def test_a_planner_is_judged_on_its_own_records_only():
    records = {2.5: [_rec("kino_jss", 0, 5.0, True, 1.0), _rec("kino_rs", 0, 1.0, False, None)],
               5.0: [_rec("kino_jss", 0, 9.0, True, 1.0), _rec("kino_rs", 0, 2.0, True, 3.0)]}
    assert choose(summarise(records, "kino_jss"))["lambda_heu"] == 2.5
    assert choose(summarise(records, "kino_rs"))["lambda_heu"] == 5.0


def test_the_cost_bound_is_taken_among_the_weights_that_succeed():
    """The least cost may come from a weight that fails the success bound (a slow one
    that runs out of budget on hard cases): the bound is then the succeeding ones'."""
    records = {
        1.0: [_rec("kino_rs", k, 900.0, k < 90, 5.0) for k in range(100)],    # 90 %
        5.0: [_rec("kino_rs", k, 100.0, True, 8.0) for k in range(100)],
        10.0: [_rec("kino_rs", k, 50.0, True, 8.2) for k in range(100)],      # +2.5 %
    }
    assert choose(summarise(records, "kino_rs"))["lambda_heu"] == 10.0


def test_a_fast_search_whose_routes_take_longer_to_fly_is_not_chosen():
    """A greedier weight finds routes sooner, but routes that take longer to fly cost
    more flight time than the search saves (Table II at lambda_heu 20): a weight whose
    mean route duration is over 3 % above the least is not eligible."""
    records = {
        2.5: [_rec("kino_jss", k, 10.0, True, 10.0, 13.5) for k in range(100)],
        5.0: [_rec("kino_jss", k, 7.0, True, 10.2, 13.8) for k in range(100)],    # +2.2 %
        20.0: [_rec("kino_jss", k, 4.0, True, 10.4, 16.0) for k in range(100)],   # +19 %
    }
    rows = summarise(records, "kino_jss")
    assert [r["duration_s_common"] for r in rows] == [13.5, 13.8, 16.0]
    assert choose(rows)["lambda_heu"] == 5.0


def _flight(planner, w, case, time_s, success, where="known"):
    return {"planner": planner, "lambda_heu": w, "map": where, "disturbance": [0.0, 2.0, 0.0],
            "seed": case, "flight_time_s": time_s, "success": success}


def test_tuning_on_flights_takes_the_fastest_weight_within_one_flight_of_the_most_arrivals():
    """bench tune-flights' rule: 2.5 arrives 40 / 40 but flies slower; 5 arrives 39 / 40
    and is faster on the flights both completed; 10 is fastest but arrives 37 / 40."""
    from kinojgm_onboard.bench.tune_flights import choose as choose_flights
    records = [_flight("kino_jss", 2.5, k, 16.0, True) for k in range(40)] + \
        [_flight("kino_jss", 5.0, k, 15.5, k != 3) for k in range(40)] + \
        [_flight("kino_jss", 10.0, k, 14.0, k >= 3) for k in range(40)] + \
        [_flight("kino_rs", 2.5, k, 10.0, True) for k in range(40)]         # not judged
    w, basis = choose_flights(records, "kino_jss", [2.5, 5.0, 10.0])
    assert w == 5.0
    assert [r["lambda_heu"] for r in basis] == [2.5, 5.0]
    assert basis[0]["common_n"] == 39                       # the flights both completed
    assert basis[1]["flight_time_common_s_all"] == 15.5


def test_tuning_on_flights_refuses_a_held_out_seed():
    import pytest

    from kinojgm_onboard.bench.tune_flights import main
    with pytest.raises(SystemExit, match="tuning seeds"):
        main(["--seed", "1900"])
