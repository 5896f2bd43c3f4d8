"""HPIPM called directly: the same optimum as an independent solver (IPOPT on the sparse
form of the same problem), masked bounds are not enforced, and a failure is a status, not a
crash."""

import casadi as ca
import numpy as np
import pytest

from kinojgm_onboard.control.hpipm import HpipmOcpQp, OcpQpDims

N, NX, NU, NG = 6, 3, 2, 2


def _random_qp(seed: int, ub_free: bool = False):
    """A stage-structured QP in the layout of the MPC's (x_k, u_k interleaved in one w), its
    HPIPM form and its sparse form for qrqp."""
    rng = np.random.default_rng(seed)
    nz = NX + NU
    nw = N * nz + NX
    w = np.zeros(nw)
    dims = OcpQpDims(nx=[NX] * (N + 1), nu=[NU] * N + [0], nbx=[NX] + [0] * N,
                     nbu=[NU] * N + [0], ng=[0] + [NG] * (N - 1) + [0])
    free = np.zeros((N + 1, NU), bool)
    free[:, 1] = ub_free
    qp = HpipmOcpQp(dims, w, [k * nz for k in range(N + 1)],
                    [k * nz + NX for k in range(N)] + [0], mode="robust",
                    ubu_free=free, lg_free=np.ones((N + 1, NG), bool))
    A = [np.eye(NX) + 0.1 * rng.normal(size=(NX, NX)) for _ in range(N)]
    B = [rng.normal(size=(NX, NU)) for _ in range(N)]
    b = [0.1 * rng.normal(size=NX) for _ in range(N)]
    Q = [np.diag(rng.uniform(0.5, 2.0, NX)) for _ in range(N + 1)]
    R = [np.diag(rng.uniform(0.1, 1.0, NU)) for _ in range(N)]
    q = [rng.normal(size=NX) for _ in range(N + 1)]
    r = [3.0 * rng.normal(size=NU) for _ in range(N)]
    if ub_free:
        for r_k in r:
            r_k[1] = -5.0                      # pushes u[1] up, past where a bound would be
    C = [rng.normal(size=(NG, NX)) for _ in range(N)]
    ug = [0.3 + 0.1 * rng.random(NG) for _ in range(N)]
    x0 = 0.2 * rng.normal(size=NX)
    for k in range(N):
        qp.A[k], qp.B[k], qp.b[k] = A[k].T, B[k].T, b[k]
        qp.Q[k], qp.R[k], qp.q[k], qp.r[k] = Q[k], R[k], q[k], r[k]
        qp.lbu[k], qp.ubu[k] = -0.3, 0.3
        if k:
            qp.C[k], qp.ug[k] = C[k].T, ug[k]
    qp.Q[N], qp.q[N] = Q[N], q[N]
    qp.lbx[0] = qp.ubx[0] = x0
    # the sparse form: min 1/2 w' H w + g' w, dynamics and constraints as rows of G w
    H, g = np.zeros((nw, nw)), np.zeros(nw)
    lbw, ubw = np.full(nw, -np.inf), np.full(nw, np.inf)
    lbw[:NX] = ubw[:NX] = x0
    rows, lo, hi = [], [], []
    for k in range(N):
        xs, us = slice(k * nz, k * nz + NX), slice(k * nz + NX, (k + 1) * nz)
        H[xs, xs], H[us, us], g[xs], g[us] = Q[k], R[k], q[k], r[k]
        lbw[us] = -0.3
        ubw[us] = 0.3
        if ub_free:
            ubw[k * nz + NX + 1] = np.inf
        row = np.zeros((NX, nw))
        row[:, xs], row[:, us] = A[k], B[k]
        row[:, (k + 1) * nz:(k + 1) * nz + NX] = -np.eye(NX)
        rows.append(row), lo.append(-b[k]), hi.append(-b[k])
        if k:
            row = np.zeros((NG, nw))
            row[:, xs] = C[k]
            rows.append(row), lo.append(np.full(NG, -np.inf)), hi.append(ug[k])
    xs = slice(N * nz, N * nz + NX)
    H[xs, xs], g[xs] = Q[N], q[N]
    G = np.vstack(rows)
    v = ca.SX.sym("w", nw)
    solver = ca.nlpsol("ref", "ipopt", {"x": v, "f": 0.5 * ca.bilin(H, v, v) + ca.dot(g, v),
                                        "g": G @ v},
                       {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                        "ipopt.tol": 1e-12})
    ref = solver(lbg=np.concatenate(lo), ubg=np.concatenate(hi), lbx=lbw, ubx=ubw)
    assert solver.stats()["success"]
    return qp, w, np.asarray(ref["x"]).ravel(), G, np.concatenate(hi)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_hpipm_finds_the_optimum_an_independent_qp_solver_finds(seed):
    qp, w, ref, G, hi = _random_qp(seed)
    status, iterations = qp.solve()
    assert status == 0 and iterations > 0
    assert w == pytest.approx(ref, abs=1e-5)
    assert np.max(np.abs(w[:N * (NX + NU)].reshape(N, NX + NU)[:, NX:])) == pytest.approx(0.3, abs=1e-6)


def test_a_masked_bound_is_not_enforced():
    qp, w, ref, _, _ = _random_qp(3, ub_free=True)
    assert qp.solve()[0] == 0
    assert w == pytest.approx(ref, abs=1e-5)
    second = w[:N * (NX + NU)].reshape(N, NX + NU)[:, NX + 1]
    assert np.max(second) > 0.3 + 1e-3         # the masked upper bound of 0.3 is passed


def test_a_qp_that_cannot_be_solved_in_its_iterations_is_a_status():
    qp, w, _, _, _ = _random_qp(4)
    few = HpipmOcpQp(qp.dims, np.zeros_like(w), [k * 5 for k in range(N + 1)],
                     [k * 5 + NX for k in range(N)] + [0], iter_max=1)
    for name in ("A", "B", "b", "Q", "R", "q", "r", "lbx", "ubx", "lbu", "ubu", "C", "ug"):
        getattr(few, name)[:] = getattr(qp, name)
    few.lg[:] = -1e9
    status, iterations = few.solve()
    assert status == 1 and iterations == 1
