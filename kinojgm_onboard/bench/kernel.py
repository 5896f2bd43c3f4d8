"""`python -m kinojgm_onboard.bench kernel --against REV`: the route search's compiled
kernel (planning/search_kernel.py) in this tree against the one at git revision REV, side
by side on the suite's held-out cases.

For kernel changes meant to be pure speed-ups. Both kernels search every case in turn,
A (this tree) then B (REV), --rounds times, and each keeps its best time, so the machine's
drift from minute to minute (runs one after the other moved by -11 to +17 % on identical
searches, docs/notes.md) falls on both alike. It checks that the two search the same node
for node (expansions, status and the route's coefficients) and prints, per generator, the
time of A as a fraction of B's over the cases both searched alike. REV's kernel is
compiled once into a folder under the system's temporary directory (numba's cache).

The planners call the kernel through planning/search.py's module globals; `kernel_in_use`
swaps them for the length of one search and puts them back. Each kernel keeps its own
entry points (search._EntryPoint) for the whole run: a new one per search would send
every search's first call through numba's argument typing, and only B's.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType
from typing import Iterator, Optional, Sequence

import numpy as np
from tqdm import tqdm

from kinojgm_onboard.bench.report import format_table, write_json
from kinojgm_onboard.bench.routes import noise_seed, planners_for, warm_up, with_overrides
from kinojgm_onboard.bench.suite import GENERATORS
from kinojgm_onboard.bench.suite import generate as generate_suite
from kinojgm_onboard.config import PlanningSettings, VehicleParams
from kinojgm_onboard.planning import search
from kinojgm_onboard.planning import search_kernel as tree_kernel
from kinojgm_onboard.planning.search import SearchProblem

KERNEL_PATH = "kinojgm_onboard/planning/search_kernel.py"
# what planning/search.py and the planners read off the kernel: equal in both, or the two
# kernels do not take the same arguments
LAYOUT = ("N_PRM", "KIND_RS", "KIND_JSS", "RUNNING", "REACHED", "NO_PATH", "BUDGET",
          "MEMORY", "C_EXP", "C_INS", "C_JUMP", "C_BEST", "C_GOALNODE", "C_NB", "C_NODES")


def kernel_at(rev: str, repo: Path) -> ModuleType:
    """The kernel module as it is at git revision rev of repo (compiled on first use)."""
    try:
        sha = subprocess.run(["git", "rev-parse", "--short", rev], cwd=repo, check=True,
                             capture_output=True, text=True).stdout.strip()
        source = subprocess.run(["git", "show", f"{sha}:{KERNEL_PATH}"], cwd=repo,
                                check=True, capture_output=True, text=True).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        raise SystemExit(f"--against {rev}: no {KERNEL_PATH} there ({exc})") from exc
    folder = Path(tempfile.gettempdir()) / f"kinojgm-kernel-{sha}"
    folder.mkdir(exist_ok=True)
    path = folder / f"search_kernel_{sha}.py"
    if not path.exists() or path.read_text() != source:
        path.write_text(source)
    name = f"search_kernel_{sha}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module        # numba's cache finds a function's module by name
    spec.loader.exec_module(module)
    for name in LAYOUT + tuple(n for n in dir(tree_kernel) if n.startswith("P_")):
        if getattr(module, name, None) != getattr(tree_kernel, name):
            raise SystemExit(f"--against {rev}: its kernel's {name} differs from this "
                             f"tree's, so the two do not take the same arguments")
    return module


def entry_points(kernel: ModuleType) -> tuple:
    """(kernel, its run, its route_pieces) as planning/search.py calls them."""
    if kernel is tree_kernel:
        return kernel, search._run, search._route_pieces
    return kernel, search._EntryPoint(kernel.run), search._EntryPoint(kernel.route_pieces)


@contextlib.contextmanager
def kernel_in_use(entries: tuple) -> Iterator[None]:
    """planning/search.py calls entries' kernel (entry_points) inside the block."""
    saved = search.K, search._run, search._route_pieces
    search.K, search._run, search._route_pieces = entries
    try:
        yield
    finally:
        search.K, search._run, search._route_pieces = saved


def _same(a, b) -> bool:
    if a.expansions != b.expansions or a.status is not b.status:
        return False
    if (a.route is None) != (b.route is None):
        return False
    return a.route is None or (np.array_equal(a.route.coefs, b.route.coefs) and
                               np.array_equal(a.route.durations_s, b.route.durations_s))


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m kinojgm_onboard.bench kernel",
                                description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--against", required=True, help="git revision of the kernel to compare")
    p.add_argument("--generators", default=",".join(GENERATORS))
    p.add_argument("--density", type=int, default=499)
    p.add_argument("--maps", type=int, default=10)
    p.add_argument("--pairs", type=int, default=3)
    p.add_argument("--split", choices=("tune", "heldout"), default="heldout")
    p.add_argument("--rounds", type=int, default=3, help="searches per case and kernel; "
                                                         "the best time counts")
    p.add_argument("--planners", default="kino_jss", help="kino_jss, kino_rs or both")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="planning setting, as bench routes --set")
    p.add_argument("--json")
    args = p.parse_args(argv)
    generators = [g for g in args.generators.split(",") if g]
    names = [n for n in args.planners.split(",") if n]
    for g in generators:
        if g not in GENERATORS:
            raise SystemExit(f"--generators: {g!r} is not one of {', '.join(GENERATORS)}")
    if not set(names) <= {"kino_jss", "kino_rs"} or not names or args.rounds < 1:
        raise SystemExit("--planners: kino_jss and/or kino_rs; --rounds: at least 1")
    repo = Path(__file__).resolve().parents[2]
    other = kernel_at(args.against, repo)
    planning = with_overrides(PlanningSettings(), args.set)
    radius = VehicleParams().radius_m
    kernels = {"A": entry_points(tree_kernel), "B": entry_points(other)}
    planners = {}
    for label, entries in kernels.items():           # each warmed up under its kernel
        with kernel_in_use(entries):
            planners[label] = {pl.name: pl for pl in planners_for(planning, radius, args.seed)
                               if pl.name in names}
            warm_up(list(planners[label].values()), planning)
    trials = []
    total = len(generators) * args.maps * args.pairs * len(names)
    with tqdm(total=total, desc="cases", unit="case") as bar:
        for g in generators:
            for ci, case in enumerate(generate_suite(g, args.density, args.maps, args.pairs,
                                                     args.split)):
                vmap = case.voxel_map(planning.map_resolution_m)
                vmap.esdf()
                for k in range(len(case.starts)):
                    problem = SearchProblem(case.starts[k], case.start_v(k), case.goals[k])
                    for name in names:
                        best, results = {"A": np.inf, "B": np.inf}, {}
                        for _ in range(args.rounds):
                            for label, entries in kernels.items():
                                planner = planners[label][name]
                                if name == "kino_jss":   # the noise seeded per case
                                    planner.reseed(np.random.default_rng(noise_seed(
                                        args.seed, args.density, ci, k, g)))
                                with kernel_in_use(entries):
                                    t0 = time.perf_counter()
                                    results[label] = planner.plan(vmap, problem,
                                                                  time.perf_counter)
                                    best[label] = min(best[label], time.perf_counter() - t0)
                        trials.append(dict(planner=name, generator=g, map=ci, pair=k,
                                           same=_same(results["A"], results["B"]),
                                           expansions=results["A"].expansions,
                                           time_ms_a=1e3 * best["A"],
                                           time_ms_b=1e3 * best["B"]))
                        bar.update(1)
    rows, summary = [], []
    for name in names:
        for g in generators + ["all"]:
            cell = [t for t in trials if t["planner"] == name and g in ("all", t["generator"])]
            same = [t for t in cell if t["same"]]
            a = float(sum(t["time_ms_a"] for t in same))
            b = float(sum(t["time_ms_b"] for t in same))
            ratio = a / b if b > 0 else None
            summary.append(dict(planner=name, generator=g, n=len(cell), same=len(same),
                                mean_ms_a=a / len(same) if same else None,
                                mean_ms_b=b / len(same) if same else None,
                                ratio_a_to_b=ratio))
            rows.append([name, g, f"{len(same)} / {len(cell)}",
                         summary[-1]["mean_ms_a"], summary[-1]["mean_ms_b"], ratio])
    print(format_table(["planner", "generator", "same searches", "A mean (ms)",
                        "B mean (ms)", "A / B"], rows))
    print(f"A: this tree; B: {args.against}; best of {args.rounds} per case and kernel")
    if args.json:
        write_json(args.json, dict(against=args.against, density=args.density,
                                   split=args.split, rounds=args.rounds,
                                   overrides=list(args.set), results=summary,
                                   trials=trials))
        print(f"wrote {args.json}")
    differ = [t for t in trials if not t["same"]]
    if differ:
        print(f"{len(differ)} searches differ between the kernels (first: "
              f"{differ[0]['planner']} {differ[0]['generator']} map {differ[0]['map']} "
              f"pair {differ[0]['pair']}): the times compare different searches there",
              file=sys.stderr)
    return 0
