"""The GP learned in flight: residual pairs from the MPC's own predictions, refits judged
on held-out residuals, an accepted one swapped in at a tick boundary."""

import numpy as np
import pytest

from kinojgm_onboard.config import MPCSettings, OnlineGPSettings, VehicleParams
from kinojgm_onboard.control.gp import GPResidual
from kinojgm_onboard.control.gp_online import OnlineGP, fit_candidate
from kinojgm_onboard.control.mpc import GPMPC, MPCOutput, MPCStatus

DT = 0.05
SETTINGS = OnlineGPSettings(refit_s=5.0, min_samples=60)


def _drag_gp(k: float, rng) -> GPResidual:
    """A GP of the residual g(v) = -k v, fitted on [-3, 3] m/s."""
    v = rng.uniform(-3, 3, (300, 3))
    return GPResidual.fit(v, -k * v, inducing=20, rng=rng)


def _output(v_pred: np.ndarray, status=MPCStatus.OK) -> MPCOutput:
    X = np.zeros((21, 13))
    X[:, 6] = 1.0
    X[1, 3:6] = v_pred
    return MPCOutput(np.array([1.0, 0, 0, 0]), 0.5, np.zeros(3), np.array([9.81, 0, 0, 0]),
                     X, status)


def _fly_drag(online: OnlineGP, k_true: float, ticks: int, rng, t0: float = 0.0) -> float:
    """Ticks of a vehicle whose residual is -k_true v, manoeuvring by commanded
    accelerations the model knows, predicted by the model with the GP in use; returns the
    time after the last."""
    v = rng.uniform(-2.5, 2.5, 3)
    t = t0
    for _ in range(ticks):
        a_cmd = -1.5 * v + rng.normal(0, 4.0, 3)         # wander over [-3, 3] m/s
        v_pred = v + DT * (a_cmd + online.gp.predict(v[None])[0][0])
        x = np.zeros(13)
        x[3:6] = v
        online.observe(t, x, _output(v_pred))
        v = v + DT * (a_cmd - k_true * v) + rng.normal(0, 0.005, 3)
        t += DT
    return t


def test_pairs_are_the_residual_the_models_gp_missed_plus_its_own():
    """A vehicle with residual -0.6 v flown on a GP that knows -0.3 v: the buffered targets
    are the whole -0.6 v, not the -0.3 v the model missed."""
    rng = np.random.default_rng(0)
    online = OnlineGP(SETTINGS, _drag_gp(0.3, rng), DT)
    x, t = np.zeros(13), 0.0
    for v in rng.uniform(-2.5, 2.5, (100, 3)):
        x[3:6] = v
        online.observe(t, x.copy(), _output(v + DT * online.gp.predict(v[None])[0][0]))
        x[3:6] = v + DT * (-0.6 * v)
        t += DT
        online.observe(t, x.copy(), _output(np.full(3, np.nan), MPCStatus.SHIFTED))
        t += DT                      # a fallback tick: its prediction pairs with nothing
    Z, Y = online.buffer.data()
    assert len(Z) > 50
    assert Y == pytest.approx(-0.6 * Z, abs=0.05)


def test_a_refit_that_explains_the_new_drag_is_swapped_in_once_and_a_worse_one_is_not():
    rng = np.random.default_rng(1)
    offline = _drag_gp(0.3, rng)
    online = OnlineGP(SETTINGS, offline, DT)
    t = _fly_drag(online, 0.8, 40, rng)
    assert not online.due(t)                             # too few samples, too soon
    t = _fly_drag(online, 0.8, 400, rng, t)
    assert online.due(t)
    snap = online.snapshot(t, rng)
    assert not online.due(t) and len(snap.Z_held) > 0
    worse = _drag_gp(0.0, rng)
    assert not online.offer(worse, snap)
    better = fit_candidate(snap, 20, online.gp, rng)
    assert online.offer(better, snap)
    h = online.history[-1]
    assert h["rms_candidate_mps2"] < 0.5 * h["rms_in_use_mps2"]
    mpc = GPMPC(VehicleParams(), MPCSettings(), offline)
    assert online.swap_into(mpc) and mpc.gp is better and online.gp is better
    assert not online.swap_into(mpc)                     # once
    v = np.array([[-1.5, 1.0, 0.5]])        # where it flew (beyond, the mean is held to
    assert mpc.gp.predict(v)[0][0] == pytest.approx(-0.8 * v[0], abs=0.15)   # what it saw)


def test_refit_now_is_none_until_due_then_the_judged_result():
    rng = np.random.default_rng(2)
    online = OnlineGP(SETTINGS, _drag_gp(0.3, rng), DT)
    t = _fly_drag(online, 0.8, 50, rng)
    assert online.refit_now(t, 20, rng) is None
    t = _fly_drag(online, 0.8, 400, rng, t)
    assert online.refit_now(t, 20, rng) is True and online.refits == 1
