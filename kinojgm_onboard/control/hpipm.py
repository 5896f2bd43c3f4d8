"""HPIPM's OCP-structured QP solver, called directly (the libhpipm the casadi wheel ships).

The real-time iteration's QP has the stage structure HPIPM's Riccati-based interior-point
method exploits (as acados uses it):
  min  sum_k 1/2 [u_k; x_k]^T [R_k S_k; S_k^T Q_k] [u_k; x_k] + r_k^T u_k + q_k^T x_k
  s.t. x_{k+1} = A_k x_k + B_k u_k + b_k
       lbx_k <= x_k[idxbx_k] <= ubx_k,  lbu_k <= u_k[idxbu_k] <= ubu_k
       lg_k <= C_k x_k + D_k u_k <= ug_k
CasADi's conic plugin rebuilds this structure from sparse matrices on every call and bounds
every variable; here the problem data live in numpy buffers HPIPM reads in place (its
pointer arrays are built once), only the bounds that exist are declared, and one-sided
constraints are masked.

Matrix buffers hold column-major blocks: ``A[k]`` (C order, shape (nx, nx)) is A_k^T,
which is what a CasADi function writing horzcat(A_0, ..., A_{N-1}) produces in memory.
"""

from __future__ import annotations

import ctypes
import functools
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import casadi as ca
import numpy as np

MODES = {"speed_abs": 0, "speed": 1, "balance": 2, "robust": 3}   # enum hpipm_mode
STATUS = {0: "success", 1: "max_iter", 2: "min_step", 3: "nan"}

_P = ctypes.c_void_p


def _prototype_arity(header: Path, function: str) -> int:
    """How many parameters ``function`` takes, as the wheel's own header declares it."""
    text = header.read_text(errors="replace") if header.is_file() else ""
    match = re.search(r"\b" + function + r"\s*\(([^)]*)\)\s*;", text)
    if match is None:
        raise RuntimeError(f"{header} does not declare {function}: a libhpipm this module "
                           f"does not know (casadi {ca.__version__})")
    return len(match.group(1).split(","))


@functools.lru_cache(maxsize=None)
def _library() -> tuple[ctypes.CDLL, int]:
    """libhpipm from the casadi wheel (libblasfeo first, so its symbols resolve), and the
    arity of its d_ocp_qp_set_all (HPIPM added idxs_rev to it), read from the wheel's
    header: the calls below are checked against the library they go to. Loaded and
    declared once per process (every controller shares the library)."""
    here = Path(ca.__file__).parent
    set_all = _prototype_arity(here / "include" / "hpipm_d_ocp_qp.h", "d_ocp_qp_set_all")
    get_all = _prototype_arity(here / "include" / "hpipm_d_ocp_qp_sol.h",
                               "d_ocp_qp_sol_get_all")
    if set_all not in (26, 27) or get_all != 12:
        raise RuntimeError(f"libhpipm of casadi {ca.__version__} has an interface this module "
                           f"does not know (d_ocp_qp_set_all takes {set_all} arguments)")
    for name in ("libblasfeo.so.0", "libblasfeo.so"):
        if (here / name).exists():
            ctypes.CDLL(str(here / name), mode=os.RTLD_NOW | ctypes.RTLD_GLOBAL)
            break
    lib = ctypes.CDLL(str(here / "libhpipm.so"))
    for fn in ("d_ocp_qp_dim_strsize", "d_ocp_qp_strsize", "d_ocp_qp_sol_strsize",
               "d_ocp_qp_ipm_arg_strsize", "d_ocp_qp_ipm_ws_strsize"):
        getattr(lib, fn).restype = ctypes.c_size_t
        getattr(lib, fn).argtypes = []
    lib.d_ocp_qp_dim_memsize.restype = ctypes.c_size_t
    lib.d_ocp_qp_dim_memsize.argtypes = [ctypes.c_int]
    for fn in ("d_ocp_qp_memsize", "d_ocp_qp_sol_memsize", "d_ocp_qp_ipm_arg_memsize"):
        getattr(lib, fn).restype = ctypes.c_size_t
        getattr(lib, fn).argtypes = [_P]
    lib.d_ocp_qp_ipm_ws_memsize.restype = ctypes.c_size_t
    lib.d_ocp_qp_ipm_ws_memsize.argtypes = [_P, _P]
    lib.d_ocp_qp_dim_create.argtypes = [ctypes.c_int, _P, _P]
    for fn in ("nx", "nu", "nbx", "nbu", "ng"):    # dim_set_all's arity varies by version
        getattr(lib, f"d_ocp_qp_dim_set_{fn}").argtypes = [ctypes.c_int, ctypes.c_int, _P]
    lib.d_ocp_qp_create.argtypes = [_P, _P, _P]
    lib.d_ocp_qp_sol_create.argtypes = [_P, _P, _P]
    lib.d_ocp_qp_ipm_arg_create.argtypes = [_P, _P, _P]
    lib.d_ocp_qp_ipm_arg_set_default.argtypes = [ctypes.c_int, _P]
    lib.d_ocp_qp_ipm_arg_set_iter_max.argtypes = [_P, _P]
    lib.d_ocp_qp_ipm_ws_create.argtypes = [_P, _P, _P, _P]
    lib.d_ocp_qp_set_all.argtypes = [_P] * set_all
    lib.d_ocp_qp_set_ubu_mask.argtypes = [ctypes.c_int, _P, _P]
    lib.d_ocp_qp_set_lg_mask.argtypes = [ctypes.c_int, _P, _P]
    lib.d_ocp_qp_set_diag_H_flag.argtypes = [ctypes.c_int, _P, _P]
    lib.d_ocp_qp_sol_get_all.argtypes = [_P] * 12
    lib.d_ocp_qp_ipm_solve.argtypes = [_P] * 4
    lib.d_ocp_qp_ipm_get_status.argtypes = [_P, _P]
    lib.d_ocp_qp_ipm_get_iter.argtypes = [_P, _P]
    return lib, set_all


def _ptrs(buf: np.ndarray, offsets) -> ctypes.Array:
    """An array of pointers into ``buf`` (kept alive by the caller) at element offsets."""
    base, size = buf.ctypes.data, buf.itemsize
    return (_P * len(offsets))(*[base + size * int(o) for o in offsets])


@dataclass(frozen=True)
class OcpQpDims:
    """Stage sizes, each a list of N + 1 (nu[N] = 0)."""

    nx: list
    nu: list
    nbx: list
    nbu: list
    ng: list

    @property
    def N(self) -> int:
        return len(self.nx) - 1


class HpipmOcpQp:
    """One OCP QP and HPIPM's interior-point workspace for it, allocated once.

    Fill the data buffers (attributes A, B, b, Q, S, R, q, r, lbx, ubx, lbu, ubu, C, D,
    lg, ug; stage k's block is ``buf[k]``), then :meth:`solve`, which writes x_k and u_k
    into the solution buffer given at construction. ``ubu_free`` / ``lg_free`` (N + 1, nbu)
    / (N + 1, ng) booleans mark bounds that do not exist (masked out, their values unused).
    """

    def __init__(self, dims: OcpQpDims, solution: np.ndarray, x_offsets, u_offsets,
                 mode: str = "speed", iter_max: int = 100,
                 ubu_free: Optional[np.ndarray] = None,
                 lg_free: Optional[np.ndarray] = None) -> None:
        if mode not in MODES:
            raise ValueError(f"hpipm mode must be one of {sorted(MODES)}, not {mode!r}")
        lib, set_all_arity = _library()
        self._lib = lib
        N = dims.N
        nx, nu = max(dims.nx), max(dims.nu)
        nbx, nbu, ng = max(dims.nbx), max(dims.nbu), max(max(dims.ng), 1)
        self.dims = dims
        z = np.zeros
        self.A, self.B, self.b = z((N, nx, nx)), z((N, nu, nx)), z((N, nx))
        self.Q, self.S, self.R = z((N + 1, nx, nx)), z((N + 1, nx, nu)), z((N + 1, nu, nu))
        self.q, self.r = z((N + 1, nx)), z((N + 1, nu))
        self.lbx, self.ubx = z((N + 1, max(nbx, 1))), z((N + 1, max(nbx, 1)))
        self.lbu, self.ubu = z((N + 1, max(nbu, 1))), z((N + 1, max(nbu, 1)))
        self.C, self.D = z((N + 1, nx, ng)), z((N + 1, nu, ng))
        self.lg, self.ug = z((N + 1, ng)), z((N + 1, ng))
        self._idxbx = np.tile(np.arange(max(nbx, 1), dtype=np.int32), (N + 1, 1))
        self._idxbu = np.tile(np.arange(max(nbu, 1), dtype=np.int32), (N + 1, 1))
        if solution.dtype != np.float64 or not solution.flags.c_contiguous:
            raise ValueError("the solution buffer must be a contiguous float64 array")
        self.solution = solution
        self._scratch = z((N + 1, 2 * (nbx + nbu + ng) + 2 * nx + 2))
        self._keep = []                                     # buffers HPIPM points into

        def stages(buf: np.ndarray, n: int) -> ctypes.Array:
            return _ptrs(buf, [k * buf[0].size for k in range(n)])

        self._dim = self._alloc(lib.d_ocp_qp_dim_strsize())
        self._dim_mem = self._alloc(lib.d_ocp_qp_dim_memsize(N))
        lib.d_ocp_qp_dim_create(N, self._dim, self._dim_mem)
        for k in range(N + 1):                       # no soft constraints: ns stays 0
            for name in ("nx", "nu", "nbx", "nbu", "ng"):
                getattr(lib, f"d_ocp_qp_dim_set_{name}")(k, getattr(dims, name)[k], self._dim)
        self._qp = self._alloc(lib.d_ocp_qp_strsize())
        self._qp_mem = self._alloc(lib.d_ocp_qp_memsize(self._dim))
        lib.d_ocp_qp_create(self._dim, self._qp, self._qp_mem)
        self._sol = self._alloc(lib.d_ocp_qp_sol_strsize())
        self._sol_mem = self._alloc(lib.d_ocp_qp_sol_memsize(self._dim))
        lib.d_ocp_qp_sol_create(self._dim, self._sol, self._sol_mem)
        self._arg = self._alloc(lib.d_ocp_qp_ipm_arg_strsize())
        self._arg_mem = self._alloc(lib.d_ocp_qp_ipm_arg_memsize(self._dim))
        lib.d_ocp_qp_ipm_arg_create(self._dim, self._arg, self._arg_mem)
        lib.d_ocp_qp_ipm_arg_set_default(MODES[mode], self._arg)
        it = ctypes.c_int(int(iter_max))
        lib.d_ocp_qp_ipm_arg_set_iter_max(ctypes.byref(it), self._arg)
        self._ws = self._alloc(lib.d_ocp_qp_ipm_ws_strsize())
        self._ws_mem = self._alloc(lib.d_ocp_qp_ipm_ws_memsize(self._dim, self._arg))
        lib.d_ocp_qp_ipm_ws_create(self._dim, self._arg, self._ws, self._ws_mem)
        null = (_P * (N + 1))()
        self._set_args = [
            stages(self.A, N), stages(self.B, N), stages(self.b, N),
            stages(self.Q, N + 1), stages(self.S, N + 1), stages(self.R, N + 1),
            stages(self.q, N + 1), stages(self.r, N + 1),
            stages(self._idxbx, N + 1), stages(self.lbx, N + 1), stages(self.ubx, N + 1),
            stages(self._idxbu, N + 1), stages(self.lbu, N + 1), stages(self.ubu, N + 1),
            stages(self.C, N + 1), stages(self.D, N + 1),
            stages(self.lg, N + 1), stages(self.ug, N + 1),
            null, null, null, null, *[None] * (set_all_arity - 25), null, null, self._qp]
        sc = self._scratch
        self._get_args = [self._sol, _ptrs(solution, u_offsets), _ptrs(solution, x_offsets),
                          *[stages(sc, N + 1) for _ in range(9)]]
        # masks persist in HPIPM's QP (set_all leaves them): bounds that do not exist
        for k in range(N + 1):
            if ubu_free is not None and dims.nbu[k]:
                m = (~np.asarray(ubu_free[k][:dims.nbu[k]], bool)).astype(float)
                self._keep.append(m)
                lib.d_ocp_qp_set_ubu_mask(k, m.ctypes.data, self._qp)
            if lg_free is not None and dims.ng[k]:
                m = (~np.asarray(lg_free[k][:dims.ng[k]], bool)).astype(float)
                self._keep.append(m)
                lib.d_ocp_qp_set_lg_mask(k, m.ctypes.data, self._qp)
        self._status, self._iter = ctypes.c_int(0), ctypes.c_int(0)
        self._status_ref, self._iter_ref = ctypes.byref(self._status), ctypes.byref(self._iter)

    def _alloc(self, size: int) -> int:
        if not 0 <= size < 1 << 32:
            raise RuntimeError(f"libhpipm reported an implausible size ({size}): an ABI "
                               "this module does not know")
        buf = ctypes.create_string_buffer(int(size) + 64)
        self._keep.append(buf)
        return ctypes.addressof(buf)

    def set_diagonal_hessian(self) -> None:
        """Tell HPIPM that every stage's Hessian is diagonal (S = 0, Q and R diagonal)."""
        flag = ctypes.c_int(1)
        for k in range(self.dims.N + 1):
            self._lib.d_ocp_qp_set_diag_H_flag(k, ctypes.byref(flag), self._qp)

    def solve(self) -> tuple[int, int]:
        """Load the buffers, solve, write the primal solution. Returns (status, iterations):
        status 0 is success (see STATUS)."""
        lib = self._lib
        lib.d_ocp_qp_set_all(*self._set_args)
        lib.d_ocp_qp_ipm_solve(self._qp, self._sol, self._arg, self._ws)
        lib.d_ocp_qp_ipm_get_status(self._ws, self._status_ref)
        lib.d_ocp_qp_ipm_get_iter(self._ws, self._iter_ref)
        lib.d_ocp_qp_sol_get_all(*self._get_args)
        return self._status.value, self._iter.value
