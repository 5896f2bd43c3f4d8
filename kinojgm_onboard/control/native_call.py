"""Compiled CasADi functions called in place on numpy buffers (NativeCall), and the same
contract by CasADi's interpreter (InterpretedCall), so the MPC's tick converts nothing
when a compiler built its functions (kinojgm_onboard/compiled.py) and still runs without
one."""

from __future__ import annotations

import ctypes
from pathlib import Path
from typing import Sequence

import casadi as ca
import numpy as np


class NativeCall:
    """A compiled CasADi function called in place: it reads its inputs from, and writes its
    outputs into, numpy buffers fixed at construction, so a call converts nothing.

    ``inputs`` and ``outputs`` are float64 C-contiguous arrays, one per argument, each as
    many numbers as the argument's dense (column-major) form.
    """

    def __init__(self, library: Path, f: ca.Function, inputs: Sequence, outputs: Sequence):
        _check_buffers(f, inputs, outputs)
        lib = ctypes.CDLL(str(library))
        fn, work = getattr(lib, f.name()), getattr(lib, f.name() + "_work")
        sizes = [ctypes.c_longlong(0) for _ in range(4)]      # casadi_int: long long
        work.argtypes = [ctypes.c_void_p] * 4
        if work(*[ctypes.byref(v) for v in sizes]):
            raise RuntimeError(f"{f.name()}_work failed in {library}")
        sz_arg, sz_res, sz_iw, sz_w = (max(int(v.value), 1) for v in sizes)
        self._keep = (list(inputs), list(outputs), np.zeros(sz_iw, np.int64),
                      np.zeros(sz_w))
        arg = (ctypes.c_void_p * max(sz_arg, len(inputs)))(*[a.ctypes.data for a in inputs])
        res = (ctypes.c_void_p * max(sz_res, len(outputs)))(*[a.ctypes.data for a in outputs])
        fn.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_int]
        fn.restype = ctypes.c_int
        self._fn, self.name = fn, f.name()
        self._args = (arg, res, self._keep[2].ctypes.data, self._keep[3].ctypes.data, 0)

    def __call__(self) -> None:
        if self._fn(*self._args):
            raise RuntimeError(f"the compiled {self.name} returned an error")


class InterpretedCall:
    """The same contract as NativeCall, by CasADi's interpreter (no compiler needed)."""

    def __init__(self, f: ca.Function, inputs: Sequence, outputs: Sequence) -> None:
        _check_buffers(f, inputs, outputs)
        self._f, self._inputs, self._outputs = f, list(inputs), list(outputs)
        self.name = f.name()

    def __call__(self) -> None:
        res = self._f(*[ca.DM(a.reshape(-1)) for a in self._inputs])
        res = res if isinstance(res, (list, tuple)) else [res]
        for out, value in zip(self._outputs, res):
            out.reshape(-1)[:] = np.asarray(ca.densify(value)).ravel(order="F")


def _check_buffers(f: ca.Function, inputs: Sequence, outputs: Sequence) -> None:
    if len(inputs) != f.n_in() or len(outputs) != f.n_out():
        raise ValueError(f"{f.name()} takes {f.n_in()} inputs and {f.n_out()} outputs")
    for kind, bufs, sp in (("input", inputs, f.sparsity_in), ("output", outputs,
                                                                f.sparsity_out)):
        for i, a in enumerate(bufs):
            n = sp(i).numel()
            if not sp(i).is_dense():
                raise ValueError(f"{f.name()}'s {kind} {i} is not dense")
            if a.dtype != np.float64 or not a.flags.c_contiguous or a.size != n:
                raise ValueError(f"{f.name()}'s {kind} {i} needs a contiguous float64 "
                                 f"buffer of {n} numbers")
