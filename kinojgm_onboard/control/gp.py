"""GPResidual: the Gaussian process that learns what the nominal model misses (Eq. 3-6).

The residual g(x, u) of Eq. 3 is modelled per world axis as the acceleration the nominal
model (Eq. 1 with e_f) fails to predict, a function of the velocity v_W: one GP per
output axis, each over the 3-D velocity feature z = v_W (the paper trains over velocities
in [-3, 3] m/s).

- Kernel, Eq. 5: the rational quadratic
  k(z_i, z_j) = sf^2 (1 + (z_i - z_j)^T L^-2 (z_i - z_j) / (2 alpha))^-alpha
  with noise sn^2 on the diagonal.
- Mean and variance, Eq. 6, in a sparse form so prediction inside the MPC is cheap: with
  M inducing points Z_M (selected to cover the data), the DTC approximation
  mu(z) = k(z, Z_M) w,   var(z) = k(z, z) - k_zM (K_MM^-1 - S) k_Mz,
  S = (K_MM + K_MN K_NM / sn^2)^-1,  w = S K_MN y / sn^2.
  The mean is M kernel evaluations and a dot product, exported as a CasADi expression.
- Hyper-parameters by maximising the exact marginal likelihood on a subset of the data.
- Not in the paper: the mean is held, softly, to the range it takes at its training inputs
  (where the GP has data) widened by RANGE_MARGIN_MPS2 (bounded_mean). A GP fit on few
  flights had a z residual several m/s^2 from anything it was trained on 0.8 m/s up from
  rest, and a small vehicle rising into it flipped; a residual outside what was ever
  seen is not evidence, so the MPC flies with at most the margin beyond it.
- Online: a bounded buffer that keeps coverage of the velocity range (one slot per
  velocity cell, the newest sample wins), and refits the caller runs off the control path.

Shapes: features Z (N, 3), targets Y (N, 3). Pure numpy/scipy; no clock, no I/O but
save/load.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import casadi as ca
import numpy as np
from scipy.linalg import cho_factor, cho_solve, cholesky, solve_triangular
from scipy.optimize import minimize


@dataclass(frozen=True)
class RQHyper:
    """Hyper-parameters of one output's kernel (Eq. 5)."""

    sigma_f: float
    length: np.ndarray       # (D,) diagonal of L
    alpha: float
    sigma_n: float


def rq_kernel(A: np.ndarray, B: np.ndarray, h: RQHyper) -> np.ndarray:
    """Eq. 5 without the noise term: (n, D) x (m, D) -> (n, m)."""
    d = (A[:, None, :] - B[None, :, :]) / h.length
    r2 = np.einsum("ijk,ijk->ij", d, d)
    return h.sigma_f ** 2 * (1.0 + r2 / (2.0 * h.alpha)) ** (-h.alpha)


def _neg_log_marginal(theta: np.ndarray, Z: np.ndarray, y: np.ndarray) -> float:
    h = _unpack(theta, Z.shape[1])
    K = rq_kernel(Z, Z, h) + (h.sigma_n ** 2 + 1e-8) * np.eye(len(Z))
    try:
        c, low = cho_factor(K, lower=True)
    except np.linalg.LinAlgError:
        return 1e10
    a = cho_solve((c, low), y)
    return float(0.5 * y @ a + np.sum(np.log(np.diag(c))) + 0.5 * len(y) * np.log(2 * np.pi))


NOISE_FLOOR = 1e-3     # sigma_n's lower bound: noiseless data drove it to 1e-4 and A singular
JITTER = 1e-6          # on K_mm, relative to sigma_f^2 (long length scales make it near rank 1)
# the length scales' lower bound (m/s). Raised to the buffer's 0.25 m/s cell, quick fits'
# held-out z error fell (they took 0.01-0.06 m/s in vz), but their z mean swung more on
# a climb from rest, where the data are thin, so it stays (docs/bench/gp_floor)
MIN_LENGTH_MPS = 1e-2


def _unpack(theta: np.ndarray, dim: int) -> RQHyper:
    return RQHyper(sigma_f=float(np.exp(theta[0])), length=np.exp(theta[1:1 + dim]),
                   alpha=float(np.exp(theta[1 + dim])), sigma_n=float(np.exp(theta[2 + dim])))


def fit_hyper(Z: np.ndarray, y: np.ndarray, init: Optional[RQHyper] = None,
              max_points: int = 300, rng: Optional[np.random.Generator] = None,
              min_length_mps: float = MIN_LENGTH_MPS) -> RQHyper:
    """Maximise the marginal likelihood of one output on at most max_points samples,
    its length scales at least min_length_mps."""
    rng = rng or np.random.default_rng(0)
    if len(Z) > max_points:
        pick = rng.choice(len(Z), max_points, replace=False)
        Z, y = Z[pick], y[pick]
    dim = Z.shape[1]
    spread = np.maximum(Z.std(axis=0), min_length_mps)
    cold = RQHyper(float(max(y.std(), 1e-2)), spread, 1.0, float(max(0.1 * y.std(), 1e-3)))
    bounds = ([(np.log(1e-3), np.log(1e2))] + [(np.log(min_length_mps), np.log(1e2))] * dim
              + [(np.log(1e-2), np.log(1e2))] + [(np.log(NOISE_FLOOR), np.log(1e1))])
    lo, hi = np.array(bounds).T
    best = None
    # a warm start alone can stay in the corner of the last fit (a noiseless one sits at
    # the noise floor): the cold start runs too, and the likelier of the two is kept
    for start in ([init] if init is not None else []) + [cold]:
        theta0 = np.clip(np.concatenate([[np.log(start.sigma_f)], np.log(start.length),
                                         [np.log(start.alpha)], [np.log(start.sigma_n)]]),
                         lo, hi)
        res = minimize(_neg_log_marginal, theta0, args=(Z, y - y.mean()), method="L-BFGS-B",
                       bounds=bounds, options={"maxiter": 200})
        if best is None or res.fun < best.fun:
            best = res
    return _unpack(best.x, dim)


def select_inducing(Z: np.ndarray, m: int) -> np.ndarray:
    """m points that cover Z: greedy farthest-point selection, shape (m, D)."""
    if len(Z) <= m:
        return Z.copy()
    chosen = [int(np.argmin(np.linalg.norm(Z - Z.mean(axis=0), axis=1)))]
    d = np.linalg.norm(Z - Z[chosen[0]], axis=1)
    for _ in range(m - 1):
        k = int(np.argmax(d))
        chosen.append(k)
        d = np.minimum(d, np.linalg.norm(Z - Z[k], axis=1))
    return Z[chosen].copy()


RANGE_MARGIN_MPS2 = 0.5     # how far the mean may go beyond its range at the data


def bounded_mean(mu, lo, hi, margin: float = RANGE_MARGIN_MPS2):
    """mu inside [lo, hi] as it is; beyond, lo - m tanh((lo - mu) / m) or hi + m tanh((mu -
    hi) / m): continuous with its slope, never more than the margin m out. Works on numpy
    arrays and CasADi expressions alike."""
    if isinstance(mu, (ca.SX, ca.MX, ca.DM)):
        return ca.if_else(mu > hi, hi + margin * ca.tanh((mu - hi) / margin),
                          ca.if_else(mu < lo, lo - margin * ca.tanh((lo - mu) / margin), mu))
    mu = np.asarray(mu, float)
    return np.where(mu > hi, hi + margin * np.tanh((mu - hi) / margin),
                    np.where(mu < lo, lo - margin * np.tanh((lo - mu) / margin), mu))


@dataclass
class SparseGP:
    """One output: inducing points, weights and what the variance needs."""

    hyper: RQHyper
    Z_m: np.ndarray          # (M, D)
    w: np.ndarray            # (M,)
    mean_offset: float
    var_matrix: np.ndarray   # (M, M): K_MM^-1 - S
    # the least and largest raw mean where the GP has data (its training inputs; for a
    # model saved without it, its inducing points): bounded_mean holds the mean to it
    data_range: Optional[tuple[float, float]] = None

    def __post_init__(self) -> None:
        if self.data_range is None:
            m = self.raw_mean(self.Z_m)
            self.data_range = (float(m.min()), float(m.max()))

    @classmethod
    def fit(cls, Z: np.ndarray, y: np.ndarray, hyper: RQHyper, m: int) -> "SparseGP":
        Z_m = select_inducing(Z, m)
        offset = float(y.mean())
        sn2 = hyper.sigma_n ** 2
        M = len(Z_m)
        K_mm = rq_kernel(Z_m, Z_m, hyper) + JITTER * hyper.sigma_f ** 2 * np.eye(M)
        K_mn = rq_kernel(Z_m, Z, hyper)
        # S = (K_mm + K_mn K_nm / sn2)^-1 through K_mm = L L^T and B = I + V V^T / sn2,
        # V = L^-1 K_mn: the direct inverse fails on near-noiseless data (sn2 ~ 1e-8)
        L = cholesky(K_mm, lower=True)
        V = solve_triangular(L, K_mn, lower=True)
        B_chol = cho_factor(np.eye(M) + V @ V.T / sn2, lower=True)
        L_inv = solve_triangular(L, np.eye(M), lower=True)
        # w = S K_mn y / sn2 = L^-T B^-1 V y / sn2, by solves: through S formed explicitly
        # a noiseless fit with long length scales (cond K_mm ~ 1e12) missed its own
        # training data by half the signal, and by how much depended on the BLAS
        w = solve_triangular(L.T, cho_solve(B_chol, V @ (y - offset)) / sn2, lower=False)
        var_matrix = L_inv.T @ (L_inv - cho_solve(B_chol, L_inv))     # K_mm^-1 - S
        at_data = rq_kernel(Z, Z_m, hyper) @ w + offset
        return cls(hyper, Z_m, w, offset, var_matrix,
                   (float(at_data.min()), float(at_data.max())))

    def predict(self, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean (bounded_mean) and variance (n,) at features (n, D) (Eq. 6, sparse)."""
        k = rq_kernel(Z, self.Z_m, self.hyper)
        var = self.hyper.sigma_f ** 2 - np.einsum("ij,jk,ik->i", k, self.var_matrix, k)
        return bounded_mean(k @ self.w + self.mean_offset, *self.data_range), \
            np.maximum(var, 0.0)

    def raw_mean(self, Z: np.ndarray) -> np.ndarray:
        """Eq. 6's sparse mean (n,) at features (n, D), unbounded."""
        return rq_kernel(Z, self.Z_m, self.hyper) @ self.w + self.mean_offset

    def mean(self, Z: np.ndarray) -> np.ndarray:
        """The mean (n,) at features (n, D) alone, as predict() computes it."""
        return bounded_mean(self.raw_mean(Z), *self.data_range)

    def casadi_mean(self, z: ca.SX | ca.MX) -> ca.SX | ca.MX:
        """The mean as a CasADi expression of a (D, 1) feature, this model's numbers fixed."""
        return rq_mean_expr(z, ca.DM(self.parameters(len(self.Z_m))), len(self.Z_m))

    def parameters(self, inducing: int) -> np.ndarray:
        """The mean's numbers as rq_mean_expr takes them, padded to ``inducing`` points
        (a padded point has weight 0): (inducing * (D + 1) + D + 5,)."""
        m, dim = self.Z_m.shape
        if m > inducing:
            raise ValueError(f"the GP has {m} inducing points, the layout holds {inducing}")
        h = self.hyper
        Z_m = np.zeros((inducing, dim))
        Z_m[:m] = self.Z_m
        w = np.zeros(inducing)
        w[:m] = self.w * h.sigma_f ** 2
        return np.concatenate([Z_m.ravel(), w, 1.0 / h.length,
                               [1.0 / (2.0 * h.alpha), -h.alpha, self.mean_offset],
                               self.data_range])


def rq_mean_expr(z: ca.SX | ca.MX, theta: ca.SX | ca.MX | ca.DM, inducing: int,
                 dim: int = 3) -> ca.SX | ca.MX:
    """Eq. 6's sparse mean, sum_i w_i sf^2 (1 + |L^-1 (z - z_i)|^2 / (2 alpha))^-alpha +
    offset, of a (D, 1) feature z with the model's numbers in theta (SparseGP.parameters),
    so a compiled MPC takes a refitted GP without recompiling; held to its data range
    (bounded_mean) as SparseGP.mean is."""
    m = inducing
    Z_m = ca.reshape(theta[:m * dim], dim, m)          # column i: inducing point i
    w = theta[m * dim:m * (dim + 1)]
    inv_len = theta[m * (dim + 1):m * (dim + 1) + dim]
    c, neg_alpha, offset, lo, hi = (theta[m * (dim + 1) + dim + i] for i in range(5))
    total = offset
    for i in range(m):
        d = (z - Z_m[:, i]) * inv_len
        total += w[i] * (1.0 + c * ca.dot(d, d)) ** neg_alpha
    return bounded_mean(total, lo, hi)


@dataclass
class ResidualBuffer:
    """Training data with bounded size that keeps coverage of the velocity range.

    Velocities are binned in cells of ``cell_mps``; each cell keeps its newest sample, so an
    hour of hovering cannot push out what was learnt at speed.
    """

    cell_mps: float = 0.25
    capacity: int = 4000
    _cells: dict = field(default_factory=dict)
    _order: int = 0

    def add(self, z: np.ndarray, y: np.ndarray) -> None:
        """Add samples z (n, 3), y (n, 3); non-finite rows are dropped."""
        z = np.atleast_2d(z)
        y = np.atleast_2d(y)
        ok = np.all(np.isfinite(z), axis=1) & np.all(np.isfinite(y), axis=1)
        for zi, yi in zip(z[ok], y[ok]):
            key = tuple(np.floor(zi / self.cell_mps).astype(int))
            self._order += 1
            self._cells[key] = (self._order, zi.copy(), yi.copy())
        if len(self._cells) > self.capacity:   # drop the oldest cells
            keep = sorted(self._cells.items(), key=lambda kv: kv[1][0])[-self.capacity:]
            self._cells = dict(keep)

    def __len__(self) -> int:
        return len(self._cells)

    def data(self) -> tuple[np.ndarray, np.ndarray]:
        if not self._cells:
            return np.zeros((0, 3)), np.zeros((0, 3))
        items = list(self._cells.values())
        return np.array([i[1] for i in items]), np.array([i[2] for i in items])


@dataclass
class GPResidual:
    """Three SparseGPs, one per world axis of the residual acceleration (Eq. 3's g)."""

    outputs: list[SparseGP]
    provenance: dict

    @classmethod
    def fit(cls, Z: np.ndarray, Y: np.ndarray, inducing: int = 20,
            rng: Optional[np.random.Generator] = None, provenance: Optional[dict] = None,
            previous: Optional["GPResidual"] = None) -> "GPResidual":
        """Fit hyper-parameters (warm-started from ``previous``) and the sparse models."""
        if len(Z) < 5:
            raise ValueError(f"need at least 5 samples to fit the GP, got {len(Z)}")
        outs = []
        for axis in range(Y.shape[1]):
            init = previous.outputs[axis].hyper if previous is not None else None
            h = fit_hyper(Z, Y[:, axis], init=init, rng=rng)
            outs.append(SparseGP.fit(Z, Y[:, axis], h, inducing))
        prov = {"samples": int(len(Z)), "inducing": int(inducing),
                "velocity_range_mps": [float(Z.min()), float(Z.max())], **(provenance or {})}
        return cls(outs, prov)

    def predict(self, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and variance (n, 3) of the residual acceleration at velocities (n, 3)."""
        res = [o.predict(np.atleast_2d(Z)) for o in self.outputs]
        return np.stack([r[0] for r in res], axis=1), np.stack([r[1] for r in res], axis=1)

    def mean(self, Z: np.ndarray) -> np.ndarray:
        """The mean residual acceleration (n, 3) at velocities (n, 3), without the
        variance's M^2 work per point: what the control path needs each tick."""
        return np.stack([o.mean(np.atleast_2d(Z)) for o in self.outputs], axis=1)

    def casadi_mean(self, z: ca.SX | ca.MX) -> ca.SX | ca.MX:
        """The (3, 1) mean residual as a CasADi expression of the velocity (3, 1)."""
        return ca.vertcat(*[o.casadi_mean(z) for o in self.outputs])

    def parameters(self, inducing: int) -> np.ndarray:
        """All three outputs' numbers for casadi_mean_of, each padded to ``inducing``."""
        return np.concatenate([o.parameters(inducing) for o in self.outputs])

    @staticmethod
    def n_parameters(inducing: int, dim: int = 3) -> int:
        return 3 * (inducing * (dim + 1) + dim + 5)

    @staticmethod
    def casadi_mean_of(z: ca.SX | ca.MX, theta: ca.SX | ca.MX, inducing: int) -> ca.SX | ca.MX:
        """The (3, 1) mean residual at velocity z (3, 1) with the numbers theta
        (parameters(inducing)) as symbols: the MPC's form."""
        n = GPResidual.n_parameters(inducing) // 3
        return ca.vertcat(*[rq_mean_expr(z, theta[i * n:(i + 1) * n], inducing)
                            for i in range(3)])

    @property
    def inducing(self) -> int:
        return min(len(o.Z_m) for o in self.outputs)

    @property
    def max_inducing(self) -> int:
        return max(len(o.Z_m) for o in self.outputs)

    def save(self, path: str | Path) -> None:
        """Write the model as .npz with a JSON provenance record."""
        arrays = {}
        for i, o in enumerate(self.outputs):
            h = o.hyper
            arrays[f"z_m{i}"] = o.Z_m
            arrays[f"w{i}"] = o.w
            arrays[f"var{i}"] = o.var_matrix
            arrays[f"range{i}"] = np.array(o.data_range)
            arrays[f"hyper{i}"] = np.concatenate([[h.sigma_f, h.alpha, h.sigma_n, o.mean_offset],
                                                  h.length])
        arrays["provenance"] = np.array(json.dumps(self.provenance))
        np.savez(path, **arrays)

    @classmethod
    def load(cls, path: str | Path) -> "GPResidual":
        """Read a model written by save() (raises ValueError on a malformed file)."""
        try:
            data = np.load(path, allow_pickle=False)
            outs = []
            i = 0
            while f"w{i}" in data.files:
                hv = data[f"hyper{i}"]
                h = RQHyper(float(hv[0]), hv[4:].copy(), float(hv[1]), float(hv[2]))
                rng_i = tuple(float(r) for r in data[f"range{i}"]) \
                    if f"range{i}" in data.files else None     # older files: see data_range
                outs.append(SparseGP(h, data[f"z_m{i}"], data[f"w{i}"], float(hv[3]),
                                     data[f"var{i}"], rng_i))
                i += 1
            provenance = json.loads(str(data["provenance"]))
        except (OSError, KeyError, ValueError, IndexError) as exc:
            raise ValueError(f"{path}: not a GPResidual model: {exc}") from exc
        if len(outs) != 3:
            raise ValueError(f"{path}: expected 3 outputs, found {len(outs)}")
        return cls(outs, provenance)
