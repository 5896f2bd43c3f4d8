"""ENU/FLU <-> NED/FRD: every conversion round-trips and agrees with the conventions."""

import numpy as np
import pytest

from kinojgm_onboard import frames
from kinojgm_onboard.rotation import (euler_zyx_from_quat, quat_from_euler_zyx, quat_mul,
                                      quat_normalize, quat_to_rotmat, rotate)

RNG = np.random.default_rng(11)


def _random_quats(n):
    return quat_normalize(RNG.normal(size=(n, 4)))


@pytest.mark.parametrize("fwd,back", [(frames.enu_to_ned, frames.ned_to_enu),
                                      (frames.flu_to_frd, frames.frd_to_flu)])
def test_vectors_round_trip(fwd, back):
    v = RNG.normal(size=(50, 3))
    assert back(fwd(v)) == pytest.approx(v)


def test_quaternions_round_trip():
    q = _random_quats(50)
    back = np.array([frames.q_ned_frd_to_enu_flu(frames.q_enu_flu_to_ned_frd(qi)) for qi in q])
    assert back == pytest.approx(q)


def test_known_world_axes():
    # east in ENU is y in NED; up is minus down
    assert frames.enu_to_ned([1.0, 0.0, 0.0]) == pytest.approx([0.0, 1.0, 0.0])
    assert frames.enu_to_ned([0.0, 0.0, 2.0]) == pytest.approx([0.0, 0.0, -2.0])


def test_identity_attitude_faces_east():
    # FLU body x along ENU x (east) is NED/FRD yaw +90 deg, level
    roll, pitch, yaw = euler_zyx_from_quat(frames.q_enu_flu_to_ned_frd([1.0, 0, 0, 0]))
    assert (roll, pitch) == pytest.approx((0.0, 0.0), abs=1e-12)
    assert np.degrees(yaw) == pytest.approx(90.0)


def test_attitude_conversion_rotates_vectors_consistently():
    # R_NED_FRD v_FRD must equal enu_to_ned(R_ENU_FLU v_FLU) for the same physical vector
    for q in _random_quats(20):
        v_flu = RNG.normal(size=3)
        lhs = rotate(frames.q_enu_flu_to_ned_frd(q), frames.flu_to_frd(v_flu))
        rhs = frames.enu_to_ned(rotate(q, v_flu))
        assert lhs == pytest.approx(rhs)


def test_body_rates_convert_as_body_vectors():
    # a body rate about FLU z (yaw left) is a negative rate about FRD z
    assert frames.flu_to_frd([0.1, 0.2, 0.3]) == pytest.approx([0.1, -0.2, -0.3])


def test_rotation_helpers_agree():
    q = quat_from_euler_zyx(0.3, -0.2, 1.1)
    assert euler_zyx_from_quat(q) == pytest.approx((0.3, -0.2, 1.1))
    R = quat_to_rotmat(q)
    assert R @ R.T == pytest.approx(np.eye(3))
    assert quat_to_rotmat(quat_mul(q, q)) == pytest.approx(R @ R)
