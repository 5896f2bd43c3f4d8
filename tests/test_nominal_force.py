"""The nominal force n_f (Sec. III-D): the planner and the MPC use the mean of the force
estimates over a short window, not each noisy sample e_f,k = n_f + w_k."""

import dataclasses
import time

import numpy as np
import pytest

from kinojgm_onboard.autonomy import Autonomy
from kinojgm_onboard.bench.mpc import advance_with_imu
from kinojgm_onboard.config import EstimationSettings, ServiceConfig
from kinojgm_onboard.estimation.force_source import ForceSource
from kinojgm_onboard.estimation.nominal_force import NominalForce
from kinojgm_onboard.mapping.voxel_map import VoxelMap
from sitl.config import DisturbanceSettings, SensorSettings, SimConfig, WorldSettings
from sitl.vehicle import SimVehicle


def test_the_nominal_force_is_the_mean_of_the_window_before_the_newest_sample():
    n_f = NominalForce(0.3)
    assert n_f.value() is None
    for k, y in enumerate([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]):
        out = n_f.add(0.1 * k, [0.0, y, 0.0])
    assert out == pytest.approx([0.0, 7.0, 0.0])          # 0.5, 0.6, 0.7 s: 6, 7, 8
    assert n_f.add(5.0, [0.0, -1.0, 0.0]) == pytest.approx([0.0, -1.0, 0.0])  # a gap
    assert n_f.add(1.0, [0.0, 3.0, 0.0]) == pytest.approx([0.0, 3.0, 0.0])    # clock back
    assert NominalForce(0.0).add(0.0, [1.0, 2.0, 3.0]) == pytest.approx([1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="window"):
        NominalForce(-0.1)


def test_the_force_source_gives_noisy_estimates_as_their_mean_and_restarts_after_a_gap():
    rng = np.random.default_rng(4)
    src = ForceSource(EstimationSettings(nominal_force_window_s=0.3))
    raw = []
    for k in range(200):                                  # 20 Hz, noise 0.27 m/s^2
        e_f = np.array([-1.0, 2.0, 0.0]) + rng.normal(0.0, 0.27, 3)
        src.external(0.05 * k, e_f, "vid-fusion")
        raw.append(np.linalg.norm(src.current(0.05 * k)[0] - [-1.0, 2.0, 0.0]))
    assert np.mean(raw[10:]) < 0.5 * 0.27 * np.sqrt(3)    # the mean of 6 samples
    # stale (timed out), then a new estimate: the old window is not averaged in
    src.external(20.0, np.array([0.0, 0.5, 0.0]))
    assert src.current(20.0)[0] == pytest.approx([0.0, 0.5, 0.0])


def _hover_in_noisy_wind(window_s: float) -> tuple[float, float]:
    """A 4 s hold in [-1, 2, 0] m/s^2 of wind with the paper's noise (0.25 m/s^2, plus
    the estimator's 0.1), the estimates taken as the service takes them; the command's
    tick-to-tick RMS change after the first second: (thrust, body rates rad/s)."""
    cfg = ServiceConfig()
    cfg = dataclasses.replace(
        cfg, mpc=dataclasses.replace(cfg.mpc, model="nmpc"),
        estimation=dataclasses.replace(cfg.estimation, nominal_force_window_s=window_s))
    sim = SimVehicle(SimConfig(
        world=WorldSettings(obstacles=0, seed=3, start_W_m=(0, 0, 0), goal_W_m=(5, 0, 1)),
        disturbance=DisturbanceSettings(nominal_W_mps2=(-1.0, 2.0, 0.0), noise_sigma_mps2=0.25),
        sensor=SensorSettings(enabled=False)))
    sim.hover_in_offboard(np.array([0.0, 0.0, 1.0]))
    vmap = VoxelMap.from_boxes(sim.world.boxes, sim.world.origin_m, sim.world.size_m, 0.1)
    auto = Autonomy(cfg, vmap, None, np.random.default_rng(0), clock=time.perf_counter)
    forces = ForceSource(cfg.estimation)
    commands = []
    for _ in range(80):
        forces.external(sim.t_s, sim.force_estimate_W(), "sitl")
        e_f = forces.current(sim.t_s)[0]
        sp = auto.step(sim.t_s, sim.xs[:13].copy(), e_f)
        sim.set_attitude_target(sp.q_WB, sp.thrust, w_B_radps=sp.w_B_radps)
        advance_with_imu(sim, auto.learned, sp.thrust, e_f, 0.05)
        commands.append(np.r_[sp.thrust, sp.w_B_radps])
    assert sim.collisions == 0 and sim.ground_contacts == 0
    step = np.diff(np.array(commands)[20:], axis=0)
    return (float(np.sqrt(np.mean(step[:, 0] ** 2))),
            float(np.sqrt(np.mean(np.sum(step[:, 1:] ** 2, axis=1)))))


def test_a_hold_in_noisy_wind_does_not_chase_the_estimates_noise():
    """Fed each sample, the MPC turned the noise into rate commands that changed by 1.2
    rad/s RMS from tick to tick at a hold (and thrust swings of 0.06-0.9 on a turn that
    cut into a pillar, case 1900017); on n_f they change by a quarter of that."""
    thrust_nf, rates_nf = _hover_in_noisy_wind(ServiceConfig().estimation.nominal_force_window_s)
    thrust_raw, rates_raw = _hover_in_noisy_wind(0.0)
    assert rates_nf < 0.5 and rates_nf < 0.5 * rates_raw
    assert thrust_nf < 0.6 * thrust_raw
