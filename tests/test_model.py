"""Eq. 1 / Eq. 2: the model's physics, its CasADi twin and its discretisation."""

import numpy as np
import pytest

from kinojgm_onboard.config import G_MPS2, VehicleParams
from kinojgm_onboard import model
from kinojgm_onboard.rotation import quat_from_euler_zyx, rotate

P = VehicleParams()


def test_hover_thrust_balances_gravity():
    x = model.hover_state((0.0, 0.0, 1.0))
    u = np.full(4, P.mass_kg * G_MPS2 / 4)
    assert np.allclose(model.f(x, u, np.zeros(3), P), 0.0, atol=1e-12)
    assert 4 * P.rotor_thrust_max_N * P.hover_thrust == pytest.approx(P.mass_kg * G_MPS2)


def test_free_fall_matches_g():
    x = model.hover_state((0.0, 0.0, 100.0))
    t, dt = 0.0, 0.01
    while t < 2.0 - 1e-9:
        x = model.rk4_step(x, np.zeros(4), np.zeros(3), dt, P)
        t += dt
    # z = z0 - g t^2 / 2 and v = -g t, within 1 %
    assert (100.0 - x[2]) == pytest.approx(0.5 * G_MPS2 * 4.0, rel=0.01)
    assert -x[5] == pytest.approx(G_MPS2 * 2.0, rel=0.01)


def test_external_force_enters_as_specific_force():
    x = model.hover_state()
    u = np.full(4, P.mass_kg * G_MPS2 / 4)
    xd = model.f(x, u, np.array([0.0, 2.0, 0.0]), P)
    assert xd[3:6] == pytest.approx([0.0, 2.0, 0.0])


def test_tilted_thrust_points_along_body_z():
    q = quat_from_euler_zyx(0.2, -0.1, 0.7)
    x = model.hover_state()
    x[6:10] = q
    u = np.full(4, 3.0)
    a = model.f(x, u, np.zeros(3), P)[3:6]
    expected = rotate(q, [0.0, 0.0, 12.0 / P.mass_kg]) - [0.0, 0.0, G_MPS2]
    assert a == pytest.approx(expected)


def test_torques_follow_the_allocation_matrix():
    x = model.hover_state()
    u = np.array([3.0, 2.0, 2.5, 2.2])
    wrench = model.allocation_matrix(P) @ u
    w_dot = model.f(x, u, np.zeros(3), P)[10:13]
    assert w_dot == pytest.approx(wrench[1:] / np.asarray(P.inertia_kgm2))


def test_casadi_twin_matches_numpy():
    rng = np.random.default_rng(3)
    fc = model.casadi_dynamics(P)
    rk = model.casadi_rk4(P, 0.05)
    for _ in range(20):
        x = rng.normal(size=13)
        x[6:10] /= np.linalg.norm(x[6:10])
        u, a = rng.uniform(0, 5, 4), rng.normal(size=3)
        assert np.asarray(fc(x, u, a)).ravel() == pytest.approx(model.f(x, u, a, P), abs=1e-10)
        assert np.asarray(rk(x, u, a)).ravel() == pytest.approx(
            model.rk4_step(x, u, a, 0.05, P, normalize=False), abs=1e-10)


def test_rk4_converges_at_fourth_order():
    rng = np.random.default_rng(7)
    x0 = model.hover_state((0, 0, 2))
    x0[10:13] = [1.5, -1.0, 0.8]
    x0[3:6] = [1.0, 0.5, -0.3]
    u = np.array([2.6, 2.4, 2.7, 2.3])
    a = rng.normal(size=3)

    def integrate(dt):
        x = x0.copy()
        for _ in range(int(round(1.0 / dt))):
            x = model.rk4_step(x, u, a, dt, P, normalize=False)
        return x

    ref = integrate(1 / 1600)
    errors = [np.linalg.norm(integrate(dt) - ref) for dt in (1 / 25, 1 / 50, 1 / 100)]
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(orders > 3.7), orders
