"""Property-based fuzzing (hypothesis) of everything that parses outside input: the MAVLink
codec, the zenoh payload decoders and the config loader. Nothing may raise but the
documented error, and nothing malformed may be accepted. Long runs:
``python -m kinojgm_onboard.bench fuzz --examples N``."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kinojgm_onboard.bench.fuzz import (codec_case, config_case, force_case, goal_case,
                                        points_case)

FAST = settings(max_examples=300, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@FAST
@given(st.binary(max_size=600), st.integers(0, 2 ** 32 - 1))
def test_the_codec_takes_any_bytes_and_accepts_nothing_unsigned(data, seed):
    codec_case(data, seed)


@FAST
@given(st.binary(max_size=2000))
def test_the_point_decoder_takes_any_bytes(data):
    points_case(data)


@FAST
@given(st.one_of(st.binary(max_size=300), st.recursive(
    st.none() | st.booleans() | st.floats() | st.integers() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(
        st.sampled_from(["t_s", "e_f_W_mps2", "p_W_m", "frame", "source"]), inner,
        max_size=5), max_leaves=12)))
def test_the_force_and_goal_decoders_take_any_json(value):
    force_case(value)
    goal_case(value)


@FAST
@given(st.recursive(
    st.none() | st.booleans() | st.floats() | st.integers(min_value=-10 ** 500,
                                                          max_value=10 ** 500)
    | st.text(max_size=12),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(
        st.sampled_from(["link", "url", "mpc", "horizon", "dt_s", "zenoh", "listen",
                         "failsafe", "hover_s", "mapping", "size_m", "vehicle", "mass_kg",
                         "battery_land_pct", "battery_hold_pct", "x"]), inner, max_size=4),
    max_leaves=10))
def test_the_config_loader_takes_any_yaml_value(value):
    config_case(value)


def test_the_fuzz_cases_catch_what_they_claim():
    """The cases fail loudly on a decoder that lets an exception out or accepts junk."""
    from kinojgm_onboard.bench import fuzz
    with pytest.raises(AssertionError):
        fuzz.check_points(lambda data: (_ for _ in ()).throw(OverflowError()), b"x")
    with pytest.raises(AssertionError):
        fuzz.check_goal(lambda data: np.array([np.nan, 0.0, 0.0]), b"{}")
