"""GP-MPC: its dynamics are the model's, it tracks, stays in its corridor, fails safe.

The closed-loop tests fly the SITL's airframe (sitl/physics.py: its own rigid body,
rotors and PX4-structured rate loop), never the MPC's model."""

import numpy as np
import pytest

from kinojgm_onboard.config import G_MPS2, MPCSettings, VehicleParams
from kinojgm_onboard.control.gp import GPResidual
from kinojgm_onboard.control.mpc import (GPMPC, Corridor, MPCStatus, admit_reference,
                                         admit_vehicle, level_walls)
from kinojgm_onboard.model import hover_state, rate_command_rk4
from sitl.config import DisturbanceSettings, SimConfig
from sitl.vehicle import SimVehicle

VEH = VehicleParams()
TAU = MPCSettings().rate_time_constant_s


class Plant:
    """The SITL airframe hovering in OFFBOARD at p, flown by MPC outputs for Ts each."""

    def __init__(self, p, wind=(0.0, 0.0, 0.0)) -> None:
        self.sim = SimVehicle(SimConfig(disturbance=DisturbanceSettings(
            nominal_W_mps2=wind, noise_sigma_mps2=0.0)))
        self.sim.hover_in_offboard(np.asarray(p, float))

    @property
    def x(self) -> np.ndarray:
        return self.sim.xs[:13].copy()

    def fly(self, out) -> None:
        self.sim.set_attitude_target(out.q_WB, out.thrust, w_B_radps=out.w_B_radps)
        self.sim.advance(self.sim.t_s + 0.05)


@pytest.fixture(scope="module")
def nmpc():
    return GPMPC(VEH, MPCSettings(model="nmpc"))


def _hold(p, n=21):
    return np.tile(hover_state(p), (n, 1))


def test_ocp_dynamics_are_the_model(nmpc):
    f = nmpc.discrete_dynamics()
    rng = np.random.default_rng(0)
    for _ in range(10):
        x = hover_state(rng.normal(size=3))
        x[3:6] = rng.normal(size=3)
        x[10:13] = rng.normal(size=3) * 0.5
        u, e_f = np.r_[rng.uniform(5, 15), rng.normal(size=3)], rng.normal(size=3)
        assert np.asarray(f(x, u, e_f)).ravel() == pytest.approx(
            rate_command_rk4(x, u, e_f, 0.05, TAU), abs=1e-10)


def test_body_rates_follow_the_command_with_the_inner_loops_lag(nmpc):
    """The model the MPC predicts with: a rate command is reached as a first-order
    response with mpc.rate_time_constant_s, not at once."""
    f = nmpc.discrete_dynamics()
    x = hover_state((0, 0, 1))
    u = np.array([9.81, 1.0, 0.0, 0.0])
    for k in range(1, 5):
        x = np.asarray(f(x, u, np.zeros(3))).ravel()
        assert x[10] == pytest.approx(1.0 - np.exp(-k * 0.05 / TAU[0]), abs=1e-3)


def test_gp_mpc_dynamics_add_the_gp_mean():
    rng = np.random.default_rng(1)
    v = rng.uniform(-3, 3, (200, 3))
    gp = GPResidual.fit(v, -0.3 * v, inducing=20, rng=rng)
    mpc = GPMPC(VEH, MPCSettings(model="gp_mpc"), gp)
    x = hover_state((0, 0, 1))
    x[3:6] = [2.0, -1.0, 0.5]
    u = np.array([9.81, 0.0, 0.0, 0.0])
    with_gp = np.asarray(mpc.discrete_dynamics()(x, u, np.zeros(3), mpc.gp_parameters)).ravel()
    without = rate_command_rk4(x, u, np.zeros(3), 0.05, TAU)
    # Eq. 3: B_d g adds g Ts to the velocity and g Ts^2 / 2 to the position, g ~ -0.3 v
    g = gp.predict(x[3:6][None])[0][0]
    assert with_gp[3:6] - without[3:6] == pytest.approx(g * 0.05, abs=1e-9)
    assert with_gp[0:3] - without[0:3] == pytest.approx(g * 0.05 ** 2 / 2, abs=1e-9)
    assert g == pytest.approx(-0.3 * x[3:6], abs=0.1)


def test_tracks_a_step_and_refuses_bad_input(nmpc):
    nmpc.reset()
    plant = Plant((0, 0, 1))
    nmpc.set_hover_thrust(plant.sim.physics.airframe.hover_thrust)
    for _ in range(60):
        out = nmpc.step(plant.x, _hold((1.0, -0.5, 1.5)), np.zeros(3))
        assert out.status is MPCStatus.OK
        plant.fly(out)
    x = plant.x
    assert x[:3] == pytest.approx([1.0, -0.5, 1.5], abs=0.05)
    for bad, why in [(dict(x_hat=np.full(13, np.nan)), "state estimate"),
                     (dict(xref=_hold((0, 0, 1), 5)), "reference"),
                     (dict(e_f=np.array([np.inf, 0, 0])), "force estimate"),
                     (dict(state_age_s=0.5), "old")]:
        args = {**dict(x_hat=x, xref=_hold((1.0, -0.5, 1.5)), e_f=np.zeros(3)), **bad}
        out = nmpc.step(**args)
        assert out.status is MPCStatus.REFUSED and why in out.reason
        assert out.thrust == pytest.approx(nmpc.hover_thrust)


def test_commanded_rates_and_predicted_tilt_stay_within_their_bounds():
    """A reference 6 m away wants more than the bounds allow: the rate commands stay at
    mpc.max_rate_radps, the predicted tilt near mpc.max_tilt_deg, and the SITL airframe
    (whose rate loop lags the commands) is flown there without tipping over."""
    s = MPCSettings(model="nmpc", max_rate_radps=(1.5, 1.5, 1.0), max_tilt_deg=25.0)
    mpc = GPMPC(VEH, s)
    plant = Plant((0, 0, 2))
    mpc.set_hover_thrust(plant.sim.physics.airframe.hover_thrust)
    tilt_cap = np.sin(np.radians(s.max_tilt_deg) / 2.0)
    worst_tilt = 0.0
    for _ in range(80):
        out = mpc.step(plant.x, _hold((6.0, 0.0, 2.0)), np.zeros(3))
        assert out.status is MPCStatus.OK
        assert np.all(np.abs(out.w_B_radps) <= np.array(s.max_rate_radps) + 1e-6)
        # (from stage 5 on: a vehicle already past the bound needs rates to come back)
        h = np.hypot(out.predicted_x[5:-1, 7], out.predicted_x[5:-1, 8])
        assert np.max(h) <= tilt_cap + 0.02
        plant.fly(out)
        q = plant.x[6:10]
        worst_tilt = max(worst_tilt, np.degrees(np.arccos(1 - 2 * (q[1] ** 2 + q[2] ** 2))))
    # the airframe's rate loop is slower than the model's first order (its I term, the
    # motors): the true tilt overshoots the predicted bound by some degrees, not tens
    assert worst_tilt < s.max_tilt_deg + 10.0
    assert plant.x[:3] == pytest.approx([6.0, 0.0, 2.0], abs=0.1)


def test_the_thrust_setpoint_scales_with_the_hover_thrust(nmpc):
    """The same collective thrust is a larger normalised setpoint on weaker rotors."""
    nmpc.reset()
    x = hover_state((0, 0, 1))
    nmpc.set_hover_thrust(0.4)
    low = nmpc.step(x, _hold((0, 0, 1)), np.zeros(3))
    nmpc.reset()
    nmpc.set_hover_thrust(0.6)
    high = nmpc.step(x, _hold((0, 0, 1)), np.zeros(3))
    assert low.thrust == pytest.approx(0.4, abs=0.01)
    assert high.thrust == pytest.approx(0.6, abs=0.01)
    with pytest.raises(ValueError, match="outside"):
        nmpc.set_hover_thrust(1.2)
    nmpc.set_hover_thrust(VEH.hover_thrust)


@pytest.mark.parametrize("hover, least", [(0.49, 0.12), (0.098, 0.049)])
def test_the_least_thrust_keeps_rate_authority_and_leaves_a_descent(nmpc, hover, least):
    """A reference far below asks for the least thrust. It is min_thrust (PX4's
    MPC_THR_MIN, 0.12), where the mixer keeps torque for the rates; RotorPy's PX4 SIH
    airframe rolled against its command at the 0.05 it was. On a vehicle hovering at
    0.098 (RotorPy's Hummingbird) it is half the hover thrust, so it still descends."""
    nmpc.reset()
    nmpc.set_hover_thrust(hover)
    try:
        outs = [nmpc.step(hover_state((0, 0, 4)), _hold((0, 0, 0.5)), np.zeros(3))
                for _ in range(3)]
    finally:
        nmpc.set_hover_thrust(VEH.hover_thrust)
        nmpc.reset()
    assert all(o.status is MPCStatus.OK for o in outs)
    assert min(o.thrust for o in outs) == pytest.approx(least, abs=0.003)
    assert all(o.thrust < hover for o in outs)
    with pytest.raises(ValueError, match="min_thrust"):       # bounds that cross
        MPCSettings(min_thrust=0.5, max_thrust=0.3)


def test_predicted_path_stays_in_the_corridor_when_the_reference_leaves_it(nmpc):
    nmpc.reset()
    N = nmpc.N
    wall = Corridor(np.zeros((N + 1, nmpc.K, 3)), np.full((N + 1, nmpc.K), 1e6))
    A, b = wall.A.copy(), wall.b.copy()
    A[:, 0] = [1.0, 0.0, 0.0]      # x <= 0.5
    b[:, 0] = 0.5
    corridor = Corridor(A, b)
    plant = Plant((0, 0, 1))
    nmpc.set_hover_thrust(plant.sim.physics.airframe.hover_thrust)
    for _ in range(40):
        out = nmpc.step(plant.x, _hold((2.0, 0.0, 1.0)), np.zeros(3), corridor)
        plant.fly(out)
    x = plant.x
    assert out.status is MPCStatus.OK
    assert np.max(out.predicted_x[1:N, 0]) < 0.5 + 0.02
    assert x[0] < 0.55 and x[0] > 0.3       # pressed against the wall, not beyond it


def test_walls_are_taken_at_the_reference_altitude_and_the_reference_kept_inside():
    S, K = 3, 4
    A = np.zeros((S, K, 3))
    b = np.full((S, K), 1e6)
    wall = np.array([1.0, 0.0, 0.1]) / np.linalg.norm([1.0, 0.0, 0.1])
    A[:, 0], b[:, 0] = wall, wall @ [0.5, 0.0, 1.0]          # through (0.5, 0, 1)
    A[:, 1], b[:, 1] = [0.0, 0.0, -1.0], -0.3                 # a floor: z >= 0.3
    A[:, 2], b[:, 2] = [-1.0, 0.0, 0.0], 3.0                  # x >= -3, far from the path
    z_ref = np.array([1.0, 1.5, 0.5])
    A_l, b_l = level_walls(A, b, z_ref)
    p = np.array([[0.4, 0.0, 1.0], [0.4, 0.0, 1.5], [0.4, 0.0, 0.5]])
    # at the reference altitude each row is what it was; the wall no longer sees z
    assert np.einsum("skj,sj->sk", A_l, p) - b_l == pytest.approx(
        np.einsum("skj,sj->sk", A, p) - b)
    assert np.all(A_l[:, 0, 2] == 0.0) and np.all(A_l[:, 1] == A[:, 1])
    # a reference on the wall gets 0.1 m of room; one far outside it does not
    on_wall = np.array([[0.5, 0.0, 1.0]] * S)
    b_in = admit_reference(A_l, b_l, on_wall, 0.1)
    assert np.einsum("kj,j->k", A_l[0], on_wall[0]) - b_in[0] == pytest.approx(
        [-0.1, -0.7, -3.5, -1e6], abs=1e-6)
    outside = np.array([[2.0, 0.0, 1.0]] * S)
    assert admit_reference(A_l, b_l, outside, 0.1)[:, 0] == pytest.approx(b_l[:, 0])


def _hold_on_a_wall(settings: MPCSettings) -> tuple[np.ndarray, np.ndarray]:
    """Thrust (60,) and altitude (60,) of the SITL airframe holding a point on a corridor
    wall (tilted 6 degrees, as DecompUtil's planes come out) while the wind pushes it
    against the wall: held-out flight 700015's ground contact, reduced."""
    mpc = GPMPC(VEH, settings)
    N, K = mpc.N, mpc.K
    A, b = np.zeros((N + 1, K, 3)), np.full((N + 1, K), 1e6)
    n = np.array([1.0, 0.0, 0.1]) / np.linalg.norm([1.0, 0.0, 0.1])
    A[:, 0], b[:, 0] = n, n @ [0.5, 0.0, 1.0]
    wind = np.array([1.5, 0.0, 0.0])
    plant = Plant((0.5, 0.0, 1.0), wind=tuple(wind))
    mpc.set_hover_thrust(plant.sim.physics.airframe.hover_thrust)
    thrust, z = [], []
    for _ in range(60):
        out = mpc.step(plant.x, _hold((0.5, 0.0, 1.0)), wind, Corridor(A, b))
        assert out.status is MPCStatus.OK
        plant.fly(out)
        thrust.append(out.thrust)
        z.append(plant.x[2])
    return np.array(thrust[5:]), np.array(z)


def test_a_hold_on_a_corridor_wall_in_wind_keeps_its_thrust_and_altitude():
    thrust, z = _hold_on_a_wall(MPCSettings(model="nmpc"))
    assert 0.3 < thrust.min() and thrust.max() < 0.7
    assert np.all(np.abs(z - 1.0) < 0.05)
    # as the corridor was taken before: the thrust swings tick by tick, the altitude gives
    old, z_old = _hold_on_a_wall(MPCSettings(model="nmpc", corridor_margin_m=0.0,
                                             corridor_walls="as_built",
                                             corridor_return_mps2=0.0))
    swing = np.sqrt(np.mean(np.diff(thrust) ** 2))
    assert swing < np.sqrt(np.mean(np.diff(old) ** 2)) / 3
    assert np.max(np.abs(z_old - 1.0)) > 3 * np.max(np.abs(z - 1.0))


def test_a_face_the_vehicle_is_outside_of_is_eased_to_where_it_can_be_back_in():
    t = np.array([0.0, 0.2, 0.4, 0.6, 1.0])
    A = np.zeros((5, 4, 3))
    b = np.full((5, 4), 1e6)
    A[:, 0], b[:, 0] = [1.0, 0.0, 0.0], -0.1          # x <= -0.1: outside, moving out
    A[:, 1], b[:, 1] = [-1.0, 0.0, 0.0], -0.05        # x >= 0.05: outside, moving in
    A[:, 2], b[:, 2] = [0.0, 1.0, 0.0], 1.0           # y <= 1: inside, moving out
    p0, v0 = np.zeros(3), np.array([0.6, 2.0, 0.0])
    eased = admit_vehicle(A, b, p0, v0, t, 1.0, 3.0, 0.2)
    # moving out: stopped at 3 m/s^2 (0.2 s, 0.06 m farther), then back in at 1 m/s^2
    t1, t2 = np.minimum(t, 0.2), np.maximum(t - 0.2, 0.0)
    out = np.maximum(0.1 + 0.6 * t1 - 1.5 * t1 ** 2 - 0.5 * t2 ** 2, 0.0)
    assert eased[:, 0] - b[:, 0] == pytest.approx(np.minimum(out, 0.2))
    assert out[1] == pytest.approx(0.16) and out[-1] == 0.0
    # moving in at 0.6 m/s already: 0.05 - 0.6 t - t^2 / 2, none once back in
    assert eased[:, 1] - b[:, 1] == pytest.approx(
        np.maximum(0.05 - 0.6 * t - 0.5 * t ** 2, 0.0))
    assert np.all(eased[:, 2:] == b[:, 2:])           # inside, and padding: as they were
    # 0.55 m out, at rest: never more than the cap out
    capped = admit_vehicle(A, b, np.array([-0.5, 0.0, 0.0]), np.zeros(3), t, 1.0, 3.0, 0.2)
    assert capped[:, 1] - b[:, 1] == pytest.approx([0.2, 0.2, 0.2, 0.2, 0.05])


def _back_from_outside_a_face(settings: MPCSettings) -> tuple[np.ndarray, np.ndarray,
                                                              np.ndarray]:
    """Thrust (40,), the largest roll/pitch command (40,) and x (40,) of the SITL airframe
    at rest 0.085 m outside a corridor face, its reference 0.12 m inside, in a breeze along
    the face's normal: held-out case 2500015's first tick, reduced."""
    mpc = GPMPC(VEH, settings)
    N, K = mpc.N, mpc.K
    A, b = np.zeros((N + 1, K, 3)), np.full((N + 1, K), 1e6)
    A[:, 0], b[:, 0] = [1.0, 0.0, 0.0], -0.085
    wind = np.array([-1.0, 0.0, 0.0])
    plant = Plant((0.0, 0.0, 1.0), wind=tuple(wind))
    mpc.set_hover_thrust(plant.sim.physics.airframe.hover_thrust)
    thrust, rates, x = [], [], []
    for _ in range(40):
        out = mpc.step(plant.x, _hold((-0.205, 0.0, 1.0)), wind, Corridor(A, b))
        assert out.status is MPCStatus.OK
        plant.fly(out)
        thrust.append(out.thrust)
        rates.append(np.abs(out.w_B_radps[:2]).max())
        x.append(plant.x[0])
    return np.array(thrust), np.array(rates), np.array(x)


def test_a_vehicle_outside_a_face_goes_back_in_without_a_lunge():
    thrust, rates, x = _back_from_outside_a_face(MPCSettings(model="nmpc",
                                                             corridor_return_mps2=0.5))
    assert 0.35 < thrust.min() and thrust.max() < 0.6
    assert rates.max() < 0.5 * MPCSettings().max_rate_radps[0]
    assert np.all(x[20:] < -0.085)                   # inside the face within 1 s
    # with the face as it stands (off, the default): the rates to their bounds and the
    # thrust swinging (between its bounds, 0.12-0.90, at weight_thrust 0.02)
    old, old_rates, _ = _back_from_outside_a_face(MPCSettings(model="nmpc",
                                                             corridor_return_mps2=0.0))
    assert np.ptp(old) > 3 * np.ptp(thrust)
    assert old_rates.max() == pytest.approx(MPCSettings().max_rate_radps[0])


def test_a_failed_step_falls_back_to_the_shifted_plan_then_hover():
    # a QP solver allowed few iterations: fine near hover, fails on a far reference
    mpc = GPMPC(VEH, MPCSettings(model="nmpc", qp_max_iter=4))
    x = hover_state((0, 0, 1))
    for _ in range(5):
        good = mpc.step(x, _hold((0.0, 0, 1)), np.zeros(3))
    assert good.status is MPCStatus.OK
    far = _hold((40.0, -30.0, 4.0))
    out = mpc.step(x, far, np.zeros(3))
    assert out.status is MPCStatus.SHIFTED and "QP not solved" in out.reason
    assert np.all(np.isfinite(out.u_first)) and np.all(np.isfinite(out.q_WB))
    mpc.reset()
    out = mpc.step(x, far, np.zeros(3))
    assert out.status is MPCStatus.HOVER
    assert out.thrust == pytest.approx(mpc.hover_thrust)


def test_a_warm_start_that_fails_is_dropped_for_a_cold_start_at_once():
    """A stored plan the QP cannot be solved from (here: far off, fast, upside down, as a
    plan shifted on after failed ticks can be) must not become every later tick's
    linearisation point: at hover with a hold reference, the tick is solved from a cold
    start. (Kept as the warm start, RotorPy's Hummingbird flew 60 s on shifted plans.)"""
    mpc = GPMPC(VEH, MPCSettings(model="nmpc", qp_max_iter=4))
    x = hover_state((0, 0, 1))
    for _ in range(5):
        assert mpc.step(x, _hold((0.0, 0, 1)), np.zeros(3)).status is MPCStatus.OK
    w, nz = mpc._w.copy(), mpc._nz
    for k in range(mpc.N + 1):
        i = k * nz
        w[i:i + 3] += [30.0, 0.0, 0.0]
        w[i + 3:i + 13] = [20, 0, 0, 0, 1, 0, 0, 5, 5, 5]
    mpc._w = w
    for _ in range(3):
        out = mpc.step(x, _hold((0.0, 0, 1)), np.zeros(3))
        assert out.status is MPCStatus.OK, out.reason
        assert out.thrust == pytest.approx(mpc.hover_thrust, abs=0.05)


def test_prepared_then_fed_back_is_the_whole_step_and_tracks_from_a_predicted_state():
    """The RTI split: prepare() before the state arrives, feedback() with it. With the
    state the preparation assumed it is exactly one step(); with a state 5 cm off the
    prediction the setpoint still pulls towards the reference, and an unprepared
    feedback is refused with a reason."""
    a, b = GPMPC(VEH, MPCSettings(model="nmpc")), GPMPC(VEH, MPCSettings(model="nmpc"))
    x = hover_state((0.0, 0.0, 1.0))
    ref = _hold((0.5, 0.0, 1.0))
    e_f = np.array([0.0, 1.0, 0.0])
    for _ in range(3):                                    # the same warm starts in both
        whole = a.step(x, ref, e_f)
        assert b.prepare(ref, e_f, None, x) == "" and b.is_prepared
        split = b.feedback(x)
        assert not b.is_prepared
        assert split.status is whole.status is MPCStatus.OK
        assert split.q_WB == pytest.approx(whole.q_WB, abs=1e-9)
        assert split.thrust == pytest.approx(whole.thrust, abs=1e-9)
    b.prepare(ref, e_f, None, x)
    off = b.feedback(x + np.r_[-0.05, 0.0, 0.0, np.zeros(10)])
    assert off.status is MPCStatus.OK
    assert off.predicted_x[0, 0] == pytest.approx(-0.05)          # x_0 is the measured state
    assert off.predicted_x[-1, 0] > off.predicted_x[0, 0] + 0.1  # heading for the reference
    refused = b.feedback(x)
    assert refused.status is MPCStatus.REFUSED and "prepared" in refused.reason


def test_the_first_command_keeps_near_the_last_one_sent_by_its_change_weight():
    """Rd on u_0 - u_sent: asked to move 1 m aside from hover, the MPC without it rolls
    at once; with a heavy one its first command stays by the last one sent (hover), and
    every later one by the one before it. The last command is forgotten on reset()."""
    x = hover_state((0.0, 0.0, 1.0))
    aside = _hold((0.0, 1.0, 1.0))
    free = GPMPC(VEH, MPCSettings(model="nmpc"))
    held = GPMPC(VEH, MPCSettings(model="nmpc", weight_thrust_change=1e3,
                                  weight_rate_change=1e3))
    assert np.abs(free.step(x, aside, np.zeros(3)).u_first[1:]).max() > 0.5
    last = held.u_sent.copy()
    for _ in range(3):
        out = held.step(x, aside, np.zeros(3))
        assert out.status is MPCStatus.OK
        assert out.u_first == pytest.approx(last, abs=0.05)
        assert np.abs(out.u_first[1:]).max() > 1e-4      # it does move, slowly
        last = out.u_first.copy()
    held.reset()
    assert held.u_sent == pytest.approx([G_MPS2, 0.0, 0.0, 0.0])
