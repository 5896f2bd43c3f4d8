"""GPResidual: recovers a known residual, is unsure away from its data, holds its mean to
what it has seen, saves and loads; and the GP the benchmarks train models a climb."""

import casadi as ca
import numpy as np
import pytest

from kinojgm_onboard.bench.mpc import fly, train_gp
from kinojgm_onboard.config import MPCSettings, VehicleParams
from kinojgm_onboard.control.gp import RANGE_MARGIN_MPS2, GPResidual, ResidualBuffer
from kinojgm_onboard.control.mpc import GPMPC


def _residual(v):
    # a drag the nominal model does not know, plus a bump: what the GP must learn
    return np.stack([-0.3 * v[:, 0] * np.abs(v[:, 0]) * 0.3,
                     -0.4 * v[:, 1] + 0.3 * np.sin(2 * v[:, 1]),
                     -0.2 * v[:, 2]], axis=1)


@pytest.fixture(scope="module")
def model():
    rng = np.random.default_rng(0)
    v = rng.uniform(-3, 3, (600, 3))
    y = _residual(v) + rng.normal(0, 0.05, (600, 3))
    return GPResidual.fit(v, y, inducing=20, rng=rng, provenance={"source": "test"})


def test_gp_recovers_a_known_residual(model):
    rng = np.random.default_rng(1)
    v = rng.uniform(-2.5, 2.5, (400, 3))
    mean, _ = model.predict(v)
    truth = _residual(v)
    amplitude = np.abs(truth).max(axis=0)
    rmse = np.sqrt(np.mean((mean - truth) ** 2, axis=0))
    assert np.all(rmse < 0.15 * amplitude), (rmse, amplitude)
    assert model.inducing >= 20


def test_gp_variance_grows_away_from_the_data(model):
    near = np.zeros((1, 3))
    far = np.array([[9.0, 9.0, 9.0]])
    _, var_near = model.predict(near)
    _, var_far = model.predict(far)
    assert np.all(var_far > 5 * var_near)


def test_a_gp_fit_on_level_flights_is_held_to_what_it_saw_when_the_vehicle_rises():
    """Level flights (v_z within 0.15 m/s) with a steep z residual: unbounded, the mean
    at 0.8 m/s up is more than twice anything trained on (a small vehicle rising into such
    a GP flipped). The GP-MPC's mean (numpy and CasADi alike) stays within the margin of
    the range at the data, and inside the data it is the unbounded mean."""
    rng = np.random.default_rng(0)
    v = np.c_[rng.uniform(-2, 2, 60), rng.uniform(-2, 2, 60), rng.uniform(-0.15, 0.15, 60)]
    y = np.c_[-0.3 * v[:, 0], -0.3 * v[:, 1], 6.0 * v[:, 2]] + rng.normal(0, 0.05, (60, 3))
    gp = GPResidual.fit(v, y, rng=rng)
    z = gp.outputs[2]
    lo, hi = z.data_range
    assert hi - lo < 2.0 and hi < 1.0
    rising = np.array([[0.0, 0.0, 0.8]])
    assert z.raw_mean(rising)[0] > 2 * hi                        # the extrapolation
    assert gp.mean(rising)[0, 2] <= hi + RANGE_MARGIN_MPS2
    assert gp.predict(rising)[0][0, 2] == gp.mean(rising)[0, 2]
    sym = ca.SX.sym("z", 3)
    f = ca.Function("g", [sym], [GPResidual.casadi_mean_of(sym, ca.DM(gp.parameters(20)), 20)])
    assert np.asarray(f(rising[0])).ravel() == pytest.approx(gp.mean(rising)[0], abs=1e-9)
    inside = v[:10]
    raw = np.stack([o.raw_mean(inside) for o in gp.outputs], axis=1)
    held = np.all((raw >= [o.data_range[0] for o in gp.outputs]) &
                  (raw <= [o.data_range[1] for o in gp.outputs]), axis=1)
    assert held.all() and np.array_equal(gp.mean(inside), raw)          # at the data


def test_casadi_mean_matches_numpy(model):
    z = ca.SX.sym("z", 3)
    f = ca.Function("g", [z], [model.casadi_mean(z)])
    for v in np.random.default_rng(2).uniform(-3, 3, (10, 3)):
        assert np.asarray(f(v)).ravel() == pytest.approx(model.predict(v[None])[0][0], abs=1e-9)


def test_save_load_round_trip_with_provenance(model, tmp_path):
    model.save(tmp_path / "gp.npz")
    back = GPResidual.load(tmp_path / "gp.npz")
    v = np.random.default_rng(3).uniform(-3, 3, (20, 3))
    assert back.predict(v)[0] == pytest.approx(model.predict(v)[0])
    assert back.provenance["source"] == "test" and back.provenance["samples"] == 600
    (tmp_path / "bad.npz").write_bytes(b"nope")
    with pytest.raises(ValueError, match="not a GPResidual"):
        GPResidual.load(tmp_path / "bad.npz")


def test_buffer_is_bounded_and_keeps_the_velocity_range():
    buf = ResidualBuffer(cell_mps=0.5, capacity=100)
    rng = np.random.default_rng(4)
    fast = rng.uniform(-3, 3, (50, 3))
    buf.add(fast, np.zeros((50, 3)))
    for _ in range(200):                       # a long hover at near-zero velocity
        buf.add(rng.normal(0, 0.05, (10, 3)), np.zeros((10, 3)))
    buf.add(np.array([[np.nan, 0, 0]]), np.zeros((1, 3)))
    z, _ = buf.data()
    assert len(buf) <= 100 and np.all(np.isfinite(z))
    assert np.abs(z).max() > 2.0               # what was learnt at speed is still there


def test_the_mean_alone_is_predicts_mean_to_the_bit(model):
    """The control path reads the mean without the variance; it must be the same mean."""
    v = np.random.default_rng(4).uniform(-3, 3, (50, 3))
    assert np.array_equal(model.mean(v), model.predict(v)[0])
    assert np.array_equal(model.mean(v[0]), model.predict(v[0][None])[0])


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_noiseless_linear_residual_is_fitted_to_its_own_data(seed):
    """Noiseless drag, -0.3 v: the likelihood drives the noise to its floor and the length
    scales long, where K_mm is near singular (cond ~ 1e12). The weights are still solved
    well enough that the model reproduces its training data and the residual between
    (formed through S = (K_mm + K_mn K_nm / sn^2)^-1 explicitly, one output missed by 0.15
    m/s^2 on one machine's BLAS and not on another's)."""
    rng = np.random.default_rng(seed)
    v = rng.uniform(-3, 3, (200, 3))
    model = GPResidual.fit(v, -0.3 * v, inducing=20, rng=rng)
    assert np.abs(model.mean(v) - (-0.3 * v)).max() < 0.02
    probe = rng.uniform(-2.5, 2.5, (50, 3))
    assert model.mean(probe) == pytest.approx(-0.3 * probe, abs=0.05)


class _AllResiduals:
    """A residual sink that keeps every sample (a ResidualBuffer keeps one per cell)."""

    def __init__(self) -> None:
        self.z, self.y = [], []

    def add(self, z: np.ndarray, y: np.ndarray) -> None:
        self.z.extend(np.atleast_2d(z))
        self.y.extend(np.atleast_2d(y))


def test_the_trained_gp_models_a_climb_no_worse_than_the_nominal_model():
    """The GP the benchmarks train (quick) on a held-out climbing figure-eight, flown by
    the NMPC in the SITL: its residual error stays near the nominal model's on every axis.
    Trained on level figure-eights with the take-up learnt, a GP's z error on slow climbs
    was 6.5x the nominal model's (it learnt a lift of 2-3 m/s^2 in any climb), and a Table
    II flight climbing into it fell 0.3 m behind its route onto a pillar."""
    gp, _ = train_gp(VehicleParams(), True, 61)
    sink = _AllResiduals()
    fly(GPMPC(VehicleParams(), MPCSettings(model="nmpc")), 0.5, 15.0, (0.0, 2.0, 0.0), 0.25,
        961, sink, climb_m=1.2)
    Z, Y = np.array(sink.z), np.array(sink.y)
    assert np.ptp(Z[:, 2]) > 1.5                   # it climbed and sank at about 1 m/s
    rms_gp = np.sqrt(np.mean((Y - gp.mean(Z)) ** 2, axis=0))
    rms_nominal = np.sqrt(np.mean(Y ** 2, axis=0))
    assert np.all(rms_gp <= 1.25 * rms_nominal), (rms_gp, rms_nominal)
