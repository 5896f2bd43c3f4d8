"""What every benchmark report carries: the machine, the commit, a table, a JSON file."""

from __future__ import annotations

import json
import os
import platform
import subprocess
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np


def machine_info() -> dict[str, Any]:
    """The facts that make a timing comparable: CPU, cores, Python and key libraries."""
    import casadi
    import numpy
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "numpy": numpy.__version__, "casadi": casadi.__version__,
            "platform": platform.platform()}


def git_commit(cwd: Path | None = None) -> str:
    """The checkout's commit, '+dirty(files)' naming uncommitted tracked changes, or 'unknown'."""
    cwd = cwd or Path(__file__).resolve().parents[2]
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True,
                             text=True, timeout=5, check=True).stdout.strip()
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                                cwd=cwd, capture_output=True, text=True, timeout=5).stdout
        files = [line[3:] for line in status.splitlines() if len(line) > 3]
        return sha + (f"+dirty({','.join(files)})" if files else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def format_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A plain aligned text table."""
    cells = [[str(h) for h in headers]] + [[_fmt(c) for c in row] for row in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.3g}" if abs(value) < 1000 else f"{value:.0f}"
    return str(value)


def write_json(path: str | Path, payload: dict[str, Any]) -> None:
    """Write a report with the machine and the commit added."""
    out = {"machine": machine_info(), "commit": git_commit(), **payload}
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(out, indent=2) + "\n")


def mean_se(x: Sequence[float]) -> tuple[Optional[float], Optional[float]]:
    """Mean and standard error of paired differences (None where there are too few)."""
    if len(x) < 2:
        return (float(x[0]) if len(x) else None), None
    return float(np.mean(x)), float(np.std(x, ddof=1) / np.sqrt(len(x)))


def format_mean_se(pair: Sequence[Optional[float]], fmt: str = ".2f") -> str:
    """A (mean, standard error) pair as 'mean +- se', 'mean' alone, or '-'."""
    mean, se = pair
    if mean is None:
        return "-"
    return f"{mean:{fmt}}" + ("" if se is None else f" +- {se:{fmt}}")
