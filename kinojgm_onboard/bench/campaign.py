"""Campaigns past one process: the same jobs run serially, on local worker processes, or
on a Ray cluster, with one progress bar and the results in the jobs' order (so the
JSON is laid out as a serial run's).

A job is a module-level function and its arguments (both picklable). Whether the figures
themselves match a serial run's is the benchmark's business: a flight that flies each
search's wall time (bench flights' default) is slowed by flights beside it; with
``--no-search-latency`` flights are deterministic and match bit for bit.
"""

from __future__ import annotations

import concurrent.futures
import multiprocessing
import os
from typing import Any, Callable, Optional, Sequence

from tqdm import tqdm


def default_workers() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:          # not Linux
        return os.cpu_count() or 1


def run_campaign(fn: Callable[..., Any], jobs: Sequence[tuple], workers: int = 1,
                 ray_address: Optional[str] = None, desc: str = "jobs",
                 unit: str = "job") -> list:
    """fn(*job) for every job; results in the jobs' order. workers 1: in this process;
    more: that many local processes (spawned: no state shared with this one); with
    ray_address ("auto", "local" or host:port), on Ray (pip install '.[ray]')."""
    jobs = list(jobs)
    with tqdm(total=len(jobs), desc=desc, unit=unit) as bar:
        if ray_address is not None:
            return _on_ray(fn, jobs, ray_address, bar)
        if workers <= 1:
            out = []
            for job in jobs:
                out.append(fn(*job))
                bar.update(1)
            return out
        ctx = multiprocessing.get_context("spawn")
        results: list = [None] * len(jobs)
        with concurrent.futures.ProcessPoolExecutor(workers, mp_context=ctx) as pool:
            futures = {pool.submit(fn, *job): i for i, job in enumerate(jobs)}
            for fut in concurrent.futures.as_completed(futures):
                results[futures[fut]] = fut.result()
                bar.update(1)
        return results


def _on_ray(fn: Callable[..., Any], jobs: list, address: str, bar: tqdm) -> list:
    try:
        import ray
    except ImportError as exc:
        raise RuntimeError("--ray needs Ray: pip install -e '.[ray]'") from exc
    started = not ray.is_initialized()
    if started:
        if address == "local":
            ray.init(include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    try:
        remote = ray.remote(fn)
        refs = [remote.remote(*job) for job in jobs]
        index = {ref: i for i, ref in enumerate(refs)}
        results: list = [None] * len(jobs)
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                results[index[ref]] = ray.get(ref)
                bar.update(1)
        return results
    finally:
        if started:
            ray.shutdown()
