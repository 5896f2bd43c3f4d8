"""CasADi functions compiled to C once and cached on disk, so a restart does not recompile.

A library's file name is a SHA-256 of the generated C source, the CasADi version and the
compiler command. Any change to the problem (horizon, weights, model, corridor faces, the
GP's size) gives a new file; the reference, the corridor, e_f and the GP's numbers are
parameters, so new routes and GP refits never recompile. A library is written under a
temporary name and renamed, so two processes compiling at once cannot leave a torn file.

The GP-MPC's QP data are one stage's linearisation mapped over the horizon, so their C
is small; `bench mpc` records the compile time (solver.compile_s in docs/bench/mpc.json),
and `--interpreted` runs the same benchmark without them. The compiled functions are
called in place by control/native_call.py.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

import casadi as ca

log = logging.getLogger(__name__)

CFLAGS = ("-O1", "-shared", "-fPIC")
ENV_CACHE_DIR = "KINOJGM_CACHE_DIR"


def default_cache_dir() -> Path:
    """$KINOJGM_CACHE_DIR (the systemd unit sets it), else $XDG_CACHE_HOME/kinojgm-onboard,
    else ~/.cache/kinojgm-onboard."""
    if os.environ.get(ENV_CACHE_DIR):
        return Path(os.environ[ENV_CACHE_DIR])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "kinojgm-onboard"


@dataclass(frozen=True)
class CompiledSet:
    """Compiled twins of some CasADi functions, by name, and where they came from."""

    functions: dict[str, ca.Function]
    path: Path
    compile_s: float            # how long its compilation took (when it was built)
    built_now: bool             # False: loaded from the cache


class SolverCache:
    """Compiles named CasADi functions into one shared library per problem, on disk."""

    def __init__(self, directory: Optional[Path] = None, compiler: str = "gcc",
                 niceness: int = 0) -> None:
        self.directory = Path(directory) if directory is not None else default_cache_dir()
        self.compiler = compiler
        self.niceness = niceness     # > 0: the compiler runs under nice (a flying service)
        self._compiler_proc: Optional[subprocess.Popen] = None
        self._cancelled = False
        self._last_source: Optional[tuple] = None   # (functions, (key, source))

    def _source(self, functions: Sequence[ca.Function]) -> tuple[str, str]:
        """(key, C source) of the library holding ``functions``, generated once for the
        same functions (the service loads, then builds on a miss: 0.27 s each for the
        GP-MPC's)."""
        last = self._last_source
        if last is not None and len(last[0]) == len(functions) and \
                all(a is b for a, b in zip(last[0], functions)):
            return last[1]
        cg = ca.CodeGenerator("kinojgm_solver.c", {"with_header": False})
        for f in functions:
            cg.add(f)
        source = cg.dump()
        digest = hashlib.sha256()
        for part in (source, ca.__version__, self.compiler, *CFLAGS):
            digest.update(part.encode())
            digest.update(b"\0")
        self._last_source = (tuple(functions), (digest.hexdigest()[:24], source))
        return self._last_source[1]

    def path_of(self, key: str) -> Path:
        return self.directory / f"kinojgm_{key}.so"

    def path_for(self, functions: Sequence[ca.Function]) -> Path:
        """Where the library of ``functions`` is (or would be) cached."""
        return self.path_of(self._source(functions)[0])

    def load(self, functions: Sequence[ca.Function]) -> Optional[CompiledSet]:
        """The compiled twins from the cache, or None when they are not built (or the file
        does not load: it is then removed, to be rebuilt)."""
        key, _ = self._source(functions)
        return self._load(functions, self.path_of(key))

    def build(self, functions: Sequence[ca.Function]) -> CompiledSet:
        """The compiled twins, compiling them first when the cache lacks them. Raises
        RuntimeError when no compiler is found or it fails."""
        key, source = self._source(functions)
        path = self.path_of(key)
        found = self._load(functions, path)
        if found is not None:
            return found
        if shutil.which(self.compiler) is None:
            raise RuntimeError(f"no C compiler '{self.compiler}' to build the solver with")
        self.directory.mkdir(parents=True, exist_ok=True)
        nice = ["nice", "-n", str(self.niceness)] if self.niceness and shutil.which("nice") \
            else []
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory(dir=self.directory) as tmp:
            c_file, so_file = Path(tmp) / "solver.c", Path(tmp) / "solver.so"
            c_file.write_text(source)
            proc = subprocess.Popen([*nice, self.compiler, *CFLAGS, str(c_file), "-o",
                                     str(so_file), "-lm"], stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True)
            self._compiler_proc = proc
            if self._cancelled:
                proc.kill()
            _, stderr = proc.communicate()
            self._compiler_proc = None
            if self._cancelled:
                raise RuntimeError("the solver build was cancelled")
            if proc.returncode != 0:
                raise RuntimeError(f"{self.compiler} failed ({proc.returncode}): "
                                   f"{stderr.strip()[-400:]}")
            elapsed = time.perf_counter() - t0
            path.with_suffix(".json").write_text(json.dumps({
                "compile_s": elapsed, "casadi": ca.__version__,
                "command": [self.compiler, *CFLAGS], "c_bytes": len(source),
                "functions": [f.name() for f in functions]}))
            os.replace(so_file, path)          # atomic: no reader sees a partial file
        log.info("compiled the solver into %s in %.1f s", path, elapsed)
        found = self._load(functions, path, built_now=True)
        if found is None:
            raise RuntimeError(f"{path} was built but does not load")
        return found

    def cancel(self) -> None:
        """Stop a build running on another thread (its build() raises RuntimeError)."""
        self._cancelled = True
        proc = self._compiler_proc
        if proc is not None:
            proc.kill()

    @staticmethod
    def _load(functions: Sequence[ca.Function], path: Path,
              built_now: bool = False) -> Optional[CompiledSet]:
        if not path.is_file():
            return None
        try:
            loaded = {f.name(): ca.external(f.name(), str(path)) for f in functions}
        except RuntimeError as exc:
            log.warning("removing %s, which does not load: %s", path, exc)
            path.unlink(missing_ok=True)
            return None
        try:
            compile_s = float(json.loads(path.with_suffix(".json").read_text())["compile_s"])
        except (OSError, ValueError, KeyError, TypeError):
            compile_s = float("nan")           # the record is lost; the library is fine
        return CompiledSet(loaded, path, compile_s, built_now)

