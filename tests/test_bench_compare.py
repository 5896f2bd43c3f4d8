"""bench compare: two sets of flights paired case by case."""

import json

import pytest

from kinojgm_onboard.bench import compare


def _write(path, flights):
    path.write_text(json.dumps({"flights": flights}))
    return str(path)


def _flight(method, seed, time_s, err, success=True, dist=(0.0, 2.0, 0.0), clearance=0.3):
    return {"method": method, "disturbance": list(dist), "seed": seed, "success": success,
            "flight_time_s": time_s, "mean_error_m": err, "min_clearance_m": clearance}


def test_flights_are_paired_by_case_and_failures_are_left_out_of_the_differences(tmp_path):
    a = _write(tmp_path / "a.json", [_flight("KinoJGM", 1, 10.0, 0.10),
                                     _flight("KinoJGM", 2, 12.0, 0.20),
                                     _flight("KinoJGM", 3, 99.0, 0.90, success=False,
                                             clearance=-0.01),
                                     _flight("Wu", 1, 11.0, 0.15)])
    b = _write(tmp_path / "b.json", [_flight("KinoJGM", 2, 13.0, 0.10),
                                     _flight("KinoJGM", 1, 12.0, 0.10),
                                     _flight("KinoJGM", 3, 14.0, 0.10)])
    out = tmp_path / "cmp.json"
    assert compare.main([a, b, "--json", str(out)]) == 0
    row, = json.loads(out.read_text())["results"]
    assert (row["cases"], row["a_success"], row["b_success"], row["both"]) == (3, 2, 3, 2)
    mean, se = row["flight_time_s_diff"]
    assert mean == pytest.approx(-1.5) and se == pytest.approx(0.5)
    assert row["mean_error_m_diff"][0] == pytest.approx(0.05)
    # the least clearance counts the failed flight too: where a collision shows
    assert (row["a_min_clearance_m"], row["b_min_clearance_m"]) == (-0.01, 0.3)


def test_the_time_difference_also_gets_a_sign_test_that_a_stuck_flight_cannot_swamp(tmp_path):
    """A faster in 9 of 10 cases by 0.5 s, slower in one by 10 s (a flight that got
    stuck): the mean says A is slower; the count, the median and the sign test say A
    is faster in most cases."""
    times_b = [20.0] * 10
    times_a = [19.5] * 9 + [30.0]
    a = _write(tmp_path / "a.json", [_flight("KinoJGM", k, t, 0.1)
                                     for k, t in enumerate(times_a)])
    b = _write(tmp_path / "b.json", [_flight("KinoJGM", k, t, 0.1)
                                     for k, t in enumerate(times_b)])
    out = tmp_path / "cmp.json"
    assert compare.main([a, b, "--json", str(out)]) == 0
    row, = json.loads(out.read_text())["results"]
    assert row["flight_time_s_diff"][0] == pytest.approx(0.55)       # the mean: slower
    assert (row["a_faster"], row["a_slower"]) == (9, 1)
    assert row["flight_time_s_diff_median"] == pytest.approx(-0.5)
    assert row["flight_time_sign_p"] == pytest.approx(22 / 1024)      # 2 (1 + 10) / 2^10
    png = tmp_path / "cmp.png"
    assert compare.main([a, b, "--plot", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_one_file_compares_two_methods_and_a_missing_method_says_which_there_are(tmp_path):
    a = _write(tmp_path / "a.json", [_flight("KinoJGM", 1, 10.0, 0.1), _flight("Wu", 1, 11.0, 0.2)])
    rows = compare.paired(compare._flights(a, "KinoJGM"), compare._flights(a, "Wu"))
    assert rows[0]["flight_time_s_diff"] == (pytest.approx(-1.0), None)
    with pytest.raises(SystemExit, match="Wu"):
        compare.main([a, "--b", "Nobody"])
