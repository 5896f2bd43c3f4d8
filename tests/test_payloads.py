"""Zenoh payloads: the documented layouts round-trip, and malformed payloads are refused."""

import json

import numpy as np
import pytest

from kinojgm_onboard.telemetry.payloads import (ForceEstimate, PayloadError, PointCloud,
                                                decode_force, decode_points, encode_force,
                                                encode_points)


def test_point_cloud_round_trips_and_refuses_bad_payloads():
    pts = np.random.default_rng(0).normal(size=(50, 3)).astype(np.float32)
    cloud = PointCloud(1.5, np.array([1.0, 2.0, 3.0]), np.array([1.0, 0, 0, 0]), pts)
    data = encode_points(cloud)
    assert len(data) == 48 + 12 * 50
    back = decode_points(data)
    assert back.t_s == 1.5 and np.array_equal(back.points_W_m, pts)
    assert back.p_W_m == pytest.approx([1.0, 2.0, 3.0])
    for bad in (data[:20], b"NOPE" + data[4:], data[:-4]):
        with pytest.raises(PayloadError):
            decode_points(bad)


def test_force_estimate_round_trips_and_refuses_bad_payloads():
    est = decode_force(encode_force(ForceEstimate(2.0, np.array([0.0, 2.0, 0.0]), "sitl")))
    assert est.e_f_W_mps2 == pytest.approx([0.0, 2.0, 0.0]) and est.source == "sitl"
    for bad in (b"not json", json.dumps({"t_s": 1.0}).encode(),
                json.dumps({"t_s": 1.0, "e_f_W_mps2": [0, 1]}).encode(),
                json.dumps({"t_s": 1.0, "e_f_W_mps2": [0, "nan", 0]}).encode(),
                json.dumps({"t_s": 1.0, "e_f_W_mps2": [0, 1, 0], "frame": "NED"}).encode()):
        with pytest.raises(PayloadError):
            decode_force(bad)


def test_decoders_never_let_overflow_or_recursion_escape():
    """decode_force / decode_goal used to raise OverflowError and RecursionError."""
    from kinojgm_onboard.telemetry.payloads import decode_goal
    deep = b"[" * 100_000 + b"]" * 100_000
    huge = b'{"t_s": 1, "e_f_W_mps2": [1e400, 0, 0]}'
    big_int = b'{"p_W_m": [' + b"9" * 400 + b', 0, 1]}'
    for data in (deep, huge, big_int, b'"a string"', b"[1, 2]", b"null", b"\xff\xfe"):
        for decode in (decode_force, decode_goal):
            with pytest.raises(PayloadError):
                decode(data)


def test_a_huge_cloud_is_decimated_and_nan_points_and_bad_attitudes_dropped():
    """A 640 x 480 frame used to stall the other threads for 0.4-0.7 s."""
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(640 * 480, 3)).astype(np.float32)
    pts[::7] = np.nan
    cloud = decode_points(encode_points(PointCloud(0.0, np.zeros(3), np.array([1.0, 0, 0, 0]),
                                                   pts)), max_points=4096)
    assert len(cloud.points_W_m) <= 4096 and np.all(np.isfinite(cloud.points_W_m))
    assert len(cloud.points_W_m) > 3000
    for q in ([2.0, 0, 0, 0], [0.0, 0, 0, 0]):
        with pytest.raises(PayloadError, match="unit quaternion"):
            decode_points(encode_points(PointCloud(0.0, np.zeros(3), np.array(q), pts[:10])))


def test_json_payloads_carry_their_schema_and_a_newer_schema_is_refused_not_guessed():
    from kinojgm_onboard.telemetry.payloads import SCHEMA, decode_goal, encode_goal
    assert json.loads(encode_goal([1.0, 2.0, 3.0]))["schema"] == SCHEMA
    est = ForceEstimate(2.0, np.array([0.0, 2.0, 0.0]), "sitl")
    assert json.loads(encode_force(est))["schema"] == SCHEMA
    # a hand-written goal without a schema is schema 1
    assert decode_goal(b'{"p_W_m": [1, 2, 3]}') == pytest.approx([1.0, 2.0, 3.0])
    assert decode_goal(b'{"schema": 1.0, "p_W_m": [1, 2, 3]}') == pytest.approx([1, 2, 3])
    for schema in (SCHEMA + 1, 0, "1", True, 1.5, None):
        data = json.dumps({"schema": schema, "p_W_m": [1, 2, 3]}).encode()
        with pytest.raises(PayloadError, match="schema"):
            decode_goal(data)
