"""The compiled solver: the same numbers as CasADi's interpreter, cached on disk, rebuilt
when the cached file is bad, and a refitted GP needs no recompile."""

import casadi as ca
import numpy as np
import pytest

from kinojgm_onboard.config import MPCSettings, VehicleParams
from kinojgm_onboard.compiled import SolverCache
from kinojgm_onboard.control.gp import GPResidual
from kinojgm_onboard.control.mpc import GPMPC, MPCStatus
from kinojgm_onboard.model import hover_state, rate_command_rk4

VEH = VehicleParams()


def _tiny() -> list:
    x = ca.SX.sym("x", 2)
    return [ca.Function("tiny_f", [x], [ca.sin(x) * 2]), ca.Function("tiny_g", [x],
                                                                     [ca.dot(x, x)])]


def test_a_library_is_built_once_then_loaded_and_a_bad_one_is_rebuilt(tmp_path):
    cache = SolverCache(tmp_path)
    path = cache.path_for(_tiny())
    path.write_bytes(b"not a library")       # (before any load: a loaded file is mapped)
    assert cache.load(_tiny()) is None and not path.exists()
    first = cache.build(_tiny())
    assert first.built_now and first.path == path and first.compile_s > 0
    assert np.asarray(first.functions["tiny_f"]([0.5, 1.0])).ravel() == pytest.approx(
        2 * np.sin([0.5, 1.0]))
    again = SolverCache(tmp_path).build(_tiny())
    assert not again.built_now and again.path == first.path
    assert again.compile_s == pytest.approx(first.compile_s)       # from its record


def test_a_missing_compiler_is_a_clear_error(tmp_path):
    with pytest.raises(RuntimeError, match="no C compiler"):
        SolverCache(tmp_path, compiler="no-such-cc").build(_tiny())


def test_the_compiled_gp_mpc_flies_the_same_steps_as_the_interpreted_one(compiled_solvers):
    gp = GPResidual.load("config/gp_sitl.npz")
    fast, slow = GPMPC(VEH, MPCSettings(), gp), GPMPC(VEH, MPCSettings(), gp)
    assert fast.use_compiled(compiled_solvers, build=False)       # the session built it
    assert not fast.compiled.built_now and slow.compiled is None
    x = hover_state((0.0, 0.0, 1.0))
    ref = np.tile(hover_state((1.5, -1.0, 1.6)), (21, 1))
    for _ in range(15):
        a, b = fast.step(x, ref, np.array([0.0, 2.0, 0.0])), slow.step(
            x, ref, np.array([0.0, 2.0, 0.0]))
        assert a.status is MPCStatus.OK and b.status is MPCStatus.OK
        assert a.predicted_x == pytest.approx(b.predicted_x, abs=1e-8)
        x = a.predicted_x[1]            # the two along the same states


def test_a_refitted_gp_is_swapped_in_without_a_rebuild(compiled_solvers):
    rng = np.random.default_rng(4)
    v = rng.uniform(-3, 3, (300, 3))
    first = GPResidual.fit(v, -0.3 * v, inducing=20, rng=rng)
    mpc = GPMPC(VEH, MPCSettings(), first)
    assert mpc.use_compiled(compiled_solvers, build=False)   # any 20-point GP: one library
    refit = GPResidual.fit(v, 0.5 * v, inducing=20, rng=rng)
    mpc.set_gp(refit)
    f = mpc.discrete_dynamics()
    x = hover_state((0, 0, 1))
    x[3:6] = [1.5, -1.0, 0.5]
    u = np.array([9.81, 0.0, 0.0, 0.0])
    dv = np.asarray(f(x, u, np.zeros(3), mpc.gp_parameters)).ravel()[3:6] - rate_command_rk4(
        x, u, np.zeros(3), 0.05, MPCSettings().rate_time_constant_s)[3:6]
    assert dv == pytest.approx(refit.predict(x[3:6][None])[0][0] * 0.05, abs=1e-9)
    # and the compiled QP data follow it: a fresh interpreted twin agrees
    twin = GPMPC(VEH, MPCSettings(), refit)
    ref = np.tile(hover_state((1.0, 0.0, 1.0)), (21, 1))
    assert mpc.step(x, ref, np.zeros(3)).predicted_x == pytest.approx(
        twin.step(x, ref, np.zeros(3)).predicted_x, abs=1e-8)
    with pytest.raises(ValueError, match="inducing points"):
        mpc.set_gp(GPResidual.fit(v, v, inducing=30, rng=rng))


def test_a_compiled_function_runs_in_place_on_its_buffers_and_refuses_bad_ones(tmp_path):
    from kinojgm_onboard.control.native_call import InterpretedCall, NativeCall
    functions = _tiny()
    built = SolverCache(tmp_path).build(functions)
    x, y, n = np.array([0.5, 1.0]), np.zeros(2), np.zeros(1)
    native = NativeCall(built.path, functions[0], [x], [y])
    slow = InterpretedCall(functions[1], [x], [n])
    for value in ([0.5, 1.0], [-2.0, 3.0]):
        x[:] = value                       # the calls read the buffers as they are now
        native()
        slow()
        assert y == pytest.approx(2 * np.sin(value))
        assert n[0] == pytest.approx(np.dot(value, value))
    with pytest.raises(ValueError, match="buffer of 2 numbers"):
        NativeCall(built.path, functions[0], [np.zeros(3)], [y])
    with pytest.raises(ValueError, match="takes 1 inputs"):
        InterpretedCall(functions[1], [x, x], [n])
