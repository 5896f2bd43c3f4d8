"""`python -m kinojgm_onboard.bench compare A.json [B.json]`: paired statistics of two sets
of Table II flights over the same cases.

A flight is a case (disturbance, seed: the same forest, start and goal in both runs).
A is one method in A.json (--a), B a method in B.json, or in A.json again when B.json is
not given (--b). Per disturbance it prints each side's successes, and over the cases both
flew cleanly the mean difference A - B and its standard error: flight time, mean
position error and the RMS of the thrust and the body-rate commands' change from tick to
tick; and each side's least clearance over all the cases. Flight time also gets how
many cases A flew faster, the median difference and the sign test's two-sided p: on a
sensed map a few flights that get stuck can take 10 s longer, and the mean alone then
says little about the other cases. Where two
runs differ in a setting (--set, --mpc-set), this is the paired test of that setting.
"""

from __future__ import annotations

import argparse
import json
from typing import Optional, Sequence

import numpy as np
from scipy.stats import binomtest

from kinojgm_onboard.bench.report import format_mean_se as f
from kinojgm_onboard.bench.report import format_table, mean_se, write_json


def _flights(path: str, method: str) -> dict:
    data = json.loads(open(path).read())
    out = {(tuple(f["disturbance"]), f["seed"]): f for f in data["flights"]
           if f["method"] == method}
    if not out:
        methods = sorted({f["method"] for f in data["flights"]})
        raise SystemExit(f"{path}: no flights of method {method!r} (it has {methods})")
    return out


def paired(a: dict, b: dict) -> list[dict]:
    """Per disturbance: successes of each side and the paired differences A - B."""
    rows = []
    for dist in dict.fromkeys(k[0] for k in a):
        keys = [k for k in a if k[0] == dist and k in b]
        both = _both_clean(a, b, dist)
        time_diffs = _diffs(a, b, both, "flight_time_s")
        rows.append({
            "disturbance": list(dist), "cases": len(keys),
            "a_success": sum(a[k]["success"] for k in keys),
            "b_success": sum(b[k]["success"] for k in keys), "both": len(both),
            "flight_time_s_diff": mean_se(time_diffs), **_signs(time_diffs),
            "mean_error_m_diff": mean_se(_diffs(a, b, both, "mean_error_m")),
            # the command's tick-to-tick change (flights written before it was kept: None)
            "thrust_step_rms_diff": mean_se(_diffs(a, b, both, "thrust_step_rms")),
            "rate_step_rms_radps_diff": mean_se(_diffs(a, b, both, "rate_step_rms_radps")),
            # the least clearance over all the cases, clean or not (m, to the centre)
            "a_min_clearance_m": _least(a, keys, "min_clearance_m"),
            "b_min_clearance_m": _least(b, keys, "min_clearance_m")})
    return rows


def _signs(diffs: list[float]) -> dict:
    """How many of the paired time differences favour A, their median, and the exact
    sign test's two-sided p over the cases that differ (ties dropped)."""
    d = np.asarray(diffs, float)
    faster, slower = int(np.sum(d < 0.0)), int(np.sum(d > 0.0))
    return {"a_faster": faster, "a_slower": slower,
            "flight_time_s_diff_median": float(np.median(d)) if d.size else None,
            "flight_time_sign_p": (float(binomtest(faster, faster + slower).pvalue)
                                   if faster + slower else None)}


def _least(side: dict, keys: list, field: str) -> Optional[float]:
    values = [side[k][field] for k in keys if side[k].get(field) is not None]
    return min(values) if values else None


def _both_clean(a: dict, b: dict, dist: tuple) -> list:
    """The cases of one disturbance that both sides flew cleanly."""
    return [k for k in a if k[0] == dist and k in b and a[k]["success"] and b[k]["success"]]


def _diffs(a: dict, b: dict, both: list, field: str) -> list[float]:
    """A - B of a per-flight figure, case by case (cases where an older JSON lacks it are
    left out)."""
    return [a[k][field] - b[k][field] for k in both if field in a[k] and field in b[k]]


def _m(x: Optional[float], fmt: str = ".3f") -> str:
    return "-" if x is None else f"{x:{fmt}}"


def _signs_cell(r: dict) -> str:
    p = r["flight_time_sign_p"]
    return f"{r['a_faster']}/{r['both']} (p {'-' if p is None else f'{p:.3f}'})"


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m kinojgm_onboard.bench compare",
                                description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("a_json")
    p.add_argument("b_json", nargs="?")
    p.add_argument("--a", default="KinoJGM", help="A's method")
    p.add_argument("--b", default=None, help="B's method (default: A's)")
    p.add_argument("--json")
    p.add_argument("--plot", help="a PNG of each case's time difference A - B, sorted, per "
                                  "disturbance (where one stuck flight is seen at a glance)")
    args = p.parse_args(argv)
    b_method = args.b or args.a
    if args.b_json is None and b_method == args.a:
        raise SystemExit("one JSON: give --b, a method other than A's")
    a = _flights(args.a_json, args.a)
    b = _flights(args.b_json or args.a_json, b_method)
    rows = paired(a, b)

    print(f"A = {args.a} ({args.a_json}), B = {b_method} ({args.b_json or args.a_json})")
    print(format_table(["disturbance", "cases", "A clean", "B clean", "both",
                        "time A - B (s)", "A faster (sign p)", "median (s)",
                        "error A - B (m)", "thrust step RMS A - B",
                        "rate step RMS A - B (rad/s)", "least clearance A / B (m)"],
                       [[str(r["disturbance"]), r["cases"], r["a_success"], r["b_success"],
                         r["both"], f(r["flight_time_s_diff"], ".2f"), _signs_cell(r),
                         _m(r["flight_time_s_diff_median"], ".2f"),
                         f(r["mean_error_m_diff"], ".3f"),
                         f(r["thrust_step_rms_diff"], ".4f"),
                         f(r["rate_step_rms_radps_diff"], ".3f"),
                         f"{_m(r['a_min_clearance_m'])} / {_m(r['b_min_clearance_m'])}"]
                        for r in rows]))
    if args.json:
        write_json(args.json, {"a": {"json": args.a_json, "method": args.a},
                               "b": {"json": args.b_json or args.a_json, "method": b_method},
                               "results": rows})
    if args.plot:
        _plot(args.plot, a, b, rows, f"{args.a} - {b_method}")
    return 0


def _plot(path: str, a: dict, b: dict, rows: list[dict], label: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(rows), figsize=(5 * len(rows), 4), squeeze=False,
                             sharey=True)
    for ax, r in zip(axes[0], rows):
        d = np.sort(_diffs(a, b, _both_clean(a, b, tuple(r["disturbance"])),
                           "flight_time_s"))
        ax.bar(np.arange(d.size), d, color=np.where(d < 0, "tab:blue", "tab:red"))
        ax.axhline(0.0, color="k", lw=0.8)
        if r["flight_time_s_diff_median"] is not None:
            ax.axhline(r["flight_time_s_diff_median"], color="0.4", ls="--", lw=1,
                       label="median")
            ax.legend(loc="upper left", fontsize=8)
        mean, se = (float("nan") if v is None else v for v in r["flight_time_s_diff"])
        ax.set(title=f"{r['disturbance']}: {mean:+.2f} +- {se:.2f} s, faster in "
                     f"{r['a_faster']}/{r['both']}", xlabel="case (sorted)")
    axes[0][0].set_ylabel(f"flight time {label} (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
