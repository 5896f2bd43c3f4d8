"""What the MPC learns in flight: the hover thrust from the IMU, the rate loop's lag from
the body rates, both applied to the MPC (control/in_flight.py)."""

import numpy as np
import pytest

from kinojgm_onboard.config import EstimationSettings, MPCSettings, VehicleParams
from kinojgm_onboard.control.in_flight import InFlightModel
from kinojgm_onboard.control.mpc import GPMPC, MPCOutput, MPCStatus
from kinojgm_onboard.estimation.hover_thrust import HoverThrustEstimator
from kinojgm_onboard.estimation.rate_response import RateResponseEstimator
from sitl.config import DisturbanceSettings, PhysicsSettings, SimConfig
from sitl.vehicle import SimVehicle


@pytest.mark.parametrize("true_hover", [0.35, 0.62])
def test_the_hover_thrust_estimate_finds_the_airframes_in_wind(true_hover):
    """The SITL airframe rescaled to hover at true_hover, in a [0, 2, 0] wind it leans
    into (tilted, so the wind lends body z a share the estimate must take out), held by a
    plain altitude loop on the estimate; the estimate starts at the service's 0.49."""
    sim = SimVehicle(SimConfig(
        disturbance=DisturbanceSettings(nominal_W_mps2=(0.0, 2.0, 0.0), noise_sigma_mps2=0.2),
        physics=PhysicsSettings(hover_thrust=true_hover)))
    sim.hover_in_offboard(np.array([0.0, 0.0, 2.0]))
    est = HoverThrustEstimator(VehicleParams().hover_thrust, EstimationSettings())
    e_f = np.array([0.0, 2.0, 0.0])
    lean = np.array([np.cos(0.1), np.sin(0.1), 0.0, 0.0])      # roll about 11 deg into it
    for _ in range(800):                                          # 8 s at 100 Hz
        a_z = 9.81 + 2.0 * (2.0 - sim.p_W_m[2]) - 2.0 * sim.v_W_mps[2]
        thrust = float(np.clip(est.hover_thrust * a_z / 9.81 / np.cos(0.2), 0.05, 1.0))
        sim.set_attitude_target(lean, thrust)
        sim.advance(sim.t_s + 0.01)
        est.update(sim.t_s, sim.specific_force_B(), sim.q_WB, thrust, e_f)
    assert est.hover_thrust == pytest.approx(true_hover, abs=0.015)


def test_bad_imu_samples_do_not_move_the_hover_thrust_estimate():
    est = HoverThrustEstimator(0.5, EstimationSettings())
    q = np.array([1.0, 0.0, 0.0, 0.0])
    for t, f in [(0.0, [0, 0, 9.81]), (0.01, [0, 0, np.nan]), (0.02, [np.inf, 0, 9.81])]:
        est.update(t, np.array(f, float), q, 0.5, np.zeros(3))
    assert est.hover_thrust == 0.5
    est.update(0.03, np.array([0.0, 0.0, 200.0]), q, 0.5, np.zeros(3))   # a 20 g spike
    assert est.hover_thrust == 0.5 and est.rejected == 1


def test_the_rate_lag_is_recovered_per_axis_from_ticks_of_held_commands():
    """A first-order lag per axis (0.06, 0.15, 0.4 s) under random held commands at 20 Hz,
    with gyro noise: the estimate finds each to within 10 %, and only once the commands
    have told it enough."""
    rng = np.random.default_rng(2)
    tau = np.array([0.06, 0.15, 0.4])
    est = RateResponseEstimator(np.array([0.08, 0.08, 0.25]))
    w, dt = np.zeros(3), 0.05
    c = rng.uniform(-1, 1, 3)
    est.update(0.0, w, c)
    assert not est.confident.any()
    for k in range(1, 400):
        w = c + (w - c) * np.exp(-dt / tau)
        c = rng.uniform(-1, 1, 3)
        out = est.update(k * dt, w + rng.normal(0, 0.005, 3), c)
    assert est.confident.all()
    assert out == pytest.approx(tau, rel=0.1)
    assert est.dead_time_s == 0.0             # a lag that answers at once has no dead time


def test_the_rate_lag_holds_steady_when_the_ticks_come_unevenly():
    """A 0.1 s lag, commands held for ticks 40-60 ms apart (a service woken by odometry):
    the estimate stays within 10 % of the lag and moves less than 2 % from tick to tick.
    Turned into a time constant with each newest tick's interval, it had jumped with the
    interval (0.17-0.23 s tick to tick in a loop-back flight), and the MPC's model with it."""
    rng = np.random.default_rng(6)
    tau = np.array([0.1, 0.1, 0.3])
    est = RateResponseEstimator(np.array([0.08, 0.08, 0.25]), estimate_dead_time=False)
    t, w, seen = 0.0, np.zeros(3), []
    for k in range(600):
        c = rng.uniform(-1, 1, 3)
        seen.append(est.update(t, w + rng.normal(0, 0.002, 3), c).copy())
        dt = 0.05 + rng.uniform(-0.01, 0.01)
        w = c + (w - c) * np.exp(-dt / tau)
        t += dt
    late = np.array(seen[-200:])
    assert late == pytest.approx(np.tile(tau, (200, 1)), rel=0.1)
    assert np.max(np.abs(np.diff(late, axis=0)) / late[1:]) < 0.02


@pytest.mark.parametrize("dead_time_s", [0.02, 0.04, 0.07])
def test_a_dead_time_before_the_lag_is_recovered_and_the_lag_with_it(dead_time_s):
    """The rate follows the command sent dead_time_s earlier through a first-order lag
    (0.1 s roll and pitch, 0.3 s yaw), commands held for 50 ms ticks with jitter and gyro
    noise: the estimate finds the dead time to the 10 ms grid and the lag to within 15 %;
    fitted blind to the dead time, the lag comes out slower."""
    rng = np.random.default_rng(4)
    tau = np.array([0.1, 0.1, 0.3])
    est = RateResponseEstimator(np.array([0.08, 0.08, 0.25]))
    blind = RateResponseEstimator(np.array([0.08, 0.08, 0.25]), estimate_dead_time=False)
    fine = 0.001                               # the simulation's step
    t, w, sent = 0.0, np.zeros(3), [(-1.0, np.zeros(3))]
    for _ in range(400):
        c = rng.uniform(-1, 1, 3)
        est.update(t, w + rng.normal(0, 0.005, 3), c)
        blind.update(t, w + rng.normal(0, 0.005, 3), c)
        sent.append((t, c))
        t_next = t + 0.05 + rng.uniform(-0.005, 0.005)
        while t < t_next - 1e-12:              # the rate meets the command sent d ago
            applied = [cc for ts, cc in sent if ts <= t - dead_time_s + 1e-12][-1]
            w = applied + (w - applied) * np.exp(-fine / tau)
            t += fine
    assert est.dead_time_s == pytest.approx(dead_time_s, abs=0.0101)
    assert est.tau_s == pytest.approx(tau, rel=0.15)
    assert np.all(blind.tau_s[:2] > 1.2 * tau[:2])


def test_the_dead_time_is_learnt_behind_the_command_whatever_the_odometrys_age():
    """The rates a tick sees were measured 0-40 ms before it (odometry that waited in a
    busy computer); the rate loop answers 30 ms after the command. Given each state's
    age, the estimate finds the 30 ms, which the tick then flies through after the age
    (control/dead_time.py). Told the rates were measured at the tick, it learns the
    dead time and the typical age together, which that tick would fly through twice."""
    rng = np.random.default_rng(5)
    tau, dead_time_s = np.array([0.1, 0.1, 0.3]), 0.03
    aged = RateResponseEstimator(np.array([0.08, 0.08, 0.25]))
    at_tick = RateResponseEstimator(np.array([0.08, 0.08, 0.25]))
    fine = 0.001
    t, w, sent, history = 0.0, np.zeros(3), [(-1.0, np.zeros(3))], [(-1.0, np.zeros(3))]
    for _ in range(400):
        age = float(rng.uniform(0.0, 0.04))
        t_w, w_seen = next((tt, ww) for tt, ww in reversed(history) if tt <= t - age + 1e-9)
        c = rng.uniform(-1, 1, 3)
        aged.update(t, w_seen, c, state_age_s=t - t_w)
        at_tick.update(t, w_seen, c)
        sent.append((t, c))
        t_next = t + 0.05 + rng.uniform(-0.005, 0.005)
        while t < t_next - 1e-12:
            applied = [cc for ts, cc in sent if ts <= t - dead_time_s + 1e-12][-1]
            w = applied + (w - applied) * np.exp(-fine / tau)
            t += fine
            history.append((t, w.copy()))
        history = history[-200:]
    assert aged.dead_time_s == pytest.approx(dead_time_s, abs=0.0101)
    assert aged.tau_s == pytest.approx(tau, rel=0.15)
    assert at_tick.dead_time_s >= dead_time_s + 0.02          # 0.05 s here


def _rate_step_fraction(dt_s: float) -> float:
    """How much of a 1 rad/s roll-rate step the SITL airframe's rate loop makes in dt_s."""
    sim = SimVehicle(SimConfig(disturbance=DisturbanceSettings(noise_sigma_mps2=0.0)))
    sim.hover_in_offboard(np.array([0.0, 0.0, 3.0]))
    sim.set_attitude_target(np.array([1.0, 0, 0, 0]), sim.physics.airframe.hover_thrust,
                            w_B_radps=np.array([1.0, 0.0, 0.0]))
    sim.advance(sim.t_s + dt_s)
    return float(sim.w_B_radps[0])


def _fit_on_the_sitl_airframe(estimate_dead_time: bool) -> RateResponseEstimator:
    """The estimator after rate commands held for a tick each (20 Hz), flown by the SITL's
    PX4 rate loop (second order and more); a tick without an MPC command breaks the
    sequence instead of being fitted."""
    sim = SimVehicle(SimConfig(disturbance=DisturbanceSettings(noise_sigma_mps2=0.0)))
    sim.hover_in_offboard(np.array([0.0, 0.0, 3.0]))
    hover = sim.physics.airframe.hover_thrust
    est = RateResponseEstimator(np.array([0.08, 0.08, 0.25]),
                                estimate_dead_time=estimate_dead_time)
    rng = np.random.default_rng(0)
    for k in range(200):
        c = np.r_[rng.uniform(-0.6, 0.6, 2), 0.0]
        est.update(sim.t_s, sim.w_B_radps.copy(), c)
        sim.set_attitude_target(np.array([1.0, 0, 0, 0]), hover, w_B_radps=c)
        sim.advance(sim.t_s + 0.05)
        if k % 10 == 0:                     # keep it near level: rates only, no drift home
            sim.xs[6:10] = [1.0, 0.0, 0.0, 0.0]
            est.update(sim.t_s, sim.w_B_radps.copy(), np.full(3, np.nan))
    assert est.confident[:2].all()
    return est


def test_the_rate_lag_and_dead_time_on_the_sitl_airframe_fit_its_step_response():
    """The fitted lag behind its dead time makes what the airframe's own step response
    makes in one 50 ms tick and in two, which is what the MPC predicts through its
    horizon's first stages; the lag alone, fitted with no dead time, makes the tick
    but falls short over two."""
    def made(est, t_s):
        return 1.0 - np.exp(-max(t_s - est.dead_time_s, 0.0) / est.tau_s[:2])
    with_dead_time = _fit_on_the_sitl_airframe(True)
    lag_alone = _fit_on_the_sitl_airframe(False)
    assert lag_alone.dead_time_s == 0.0
    assert 0.0 < with_dead_time.dead_time_s <= 0.05
    one, two = _rate_step_fraction(0.05), _rate_step_fraction(0.1)
    assert made(with_dead_time, 0.05) == pytest.approx(one, abs=0.05)
    assert made(with_dead_time, 0.1) == pytest.approx(two, abs=0.1)
    assert made(lag_alone, 0.05) == pytest.approx(one, abs=0.05)
    assert np.all(two - made(lag_alone, 0.1) > 0.2)


def test_the_in_flight_model_feeds_the_mpc_and_a_new_flight_starts_from_the_config():
    vehicle, s = VehicleParams(), MPCSettings(model="nmpc")
    mpc = GPMPC(vehicle, s)
    learned = InFlightModel(mpc, vehicle, s, EstimationSettings())
    q = np.array([1.0, 0.0, 0.0, 0.0])
    for k in range(300):      # hovering on 0.55 of thrust with 1 g measured: hover is 0.55
        learned.observe_imu(k * 0.01, np.array([0.0, 0.0, 9.81]), q, 0.55, np.zeros(3))
    assert mpc.hover_thrust == pytest.approx(0.55, abs=0.01)
    InFlightModel(mpc, vehicle, s, EstimationSettings())
    assert mpc.hover_thrust == vehicle.hover_thrust
    assert mpc.rate_time_constant_s == pytest.approx(s.rate_time_constant_s)


def _mpc_output(w_cmd: np.ndarray, a_c: float) -> MPCOutput:
    return MPCOutput(np.array([1.0, 0, 0, 0]), a_c / 20.0, w_cmd, np.r_[a_c, w_cmd],
                     np.zeros((21, 13)), MPCStatus.OK)


@pytest.mark.parametrize("case", ["on the ground", "thrust below the floor"])
def test_ticks_the_vehicle_cannot_answer_teach_the_rate_lag_nothing(case):
    """On the ground the rates stay 0 whatever the command, and below the MPC's thrust
    floor (a thrust it commanded before it had one, 0.05 of full) the rotors have little
    torque to spare: such ticks would teach a lag of 1 s (the bound), as a loop-back
    take-off did. The lag learnt in flight before them stays."""
    vehicle, s = VehicleParams(), MPCSettings(model="nmpc")
    mpc = GPMPC(vehicle, s)
    learned = InFlightModel(mpc, vehicle, s, EstimationSettings())
    rng = np.random.default_rng(3)
    tau, w = 0.1, np.zeros(3)
    for k in range(200):                       # flying: a 0.1 s lag, learnt
        c = np.r_[rng.uniform(-1, 1, 2), 0.0]
        learned.after_tick(0.05 * k, w, _mpc_output(c, 9.81))
        w = c + (w - c) * np.exp(-0.05 / tau)
    airborne = case != "on the ground"
    a_c = {"on the ground": 9.81, "thrust below the floor": 1.0}[case]
    learned.after_tick(10.0, w, _mpc_output(np.zeros(3), a_c), airborne)
    learnt = mpc.rate_time_constant_s.copy()
    assert learnt[:2] == pytest.approx(tau, rel=0.15)
    for k in range(201, 400):                  # commands that move nothing
        c = np.r_[rng.uniform(-1, 1, 2), 0.0]
        learned.after_tick(0.05 * k, w, _mpc_output(c, a_c), airborne)
    assert mpc.rate_time_constant_s == pytest.approx(learnt)


def test_the_flight_controllers_hover_thrust_is_the_first_guess_until_learning_starts():
    """PX4's MPC_THR_HOVER (its own estimator's) over vehicle:'s, before any IMU sample;
    once the vehicle has been learned in flight, or out of range, it is not taken."""
    mpc = GPMPC(VehicleParams(), MPCSettings(model="nmpc"))
    learned = InFlightModel(mpc, VehicleParams(), MPCSettings(model="nmpc"), EstimationSettings())
    assert mpc.hover_thrust == pytest.approx(VehicleParams().hover_thrust)
    assert not learned.first_guess(1.5)                               # not a hover thrust
    assert learned.first_guess(0.42)
    assert mpc.hover_thrust == 0.42 and learned.hover_thrust.hover_thrust == 0.42
    q = np.array([1.0, 0.0, 0.0, 0.0])
    for k in range(3):
        learned.observe_imu(0.01 * k, np.array([0.0, 0.0, 9.81]), q, 0.42, np.zeros(3))
    assert not learned.first_guess(0.6)
    assert mpc.hover_thrust == pytest.approx(0.42, abs=0.01)
