"""bench kernel: this tree's search kernel against another revision's, side by side."""

import json
from pathlib import Path

import pytest

from kinojgm_onboard.bench import kernel
from kinojgm_onboard.planning import search, search_kernel

ROOT = Path(__file__).resolve().parents[1]


def test_a_revision_s_kernel_searches_as_this_tree_s_and_is_put_back_after(tmp_path):
    """HEAD's kernel, loaded from git as a module of its own, searches a case the same
    node for node as this tree's (a clean checkout: the same code), the report says so,
    and the planners call this tree's kernel again afterwards."""
    other = kernel.kernel_at("HEAD", ROOT)
    assert other is not search_kernel and Path(other.__file__).parent != \
        Path(search_kernel.__file__).parent
    out = tmp_path / "kernel.json"
    assert kernel.main(["--against", "HEAD", "--generators", "round", "--density", "149",
                        "--maps", "1", "--pairs", "2", "--rounds", "1",
                        "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert len(report["trials"]) == 2 and all(t["same"] for t in report["trials"])
    overall = [r for r in report["results"] if r["generator"] == "all"][0]
    assert overall["same"] == overall["n"] == 2 and overall["ratio_a_to_b"] > 0
    assert search.K is search_kernel


def test_a_revision_without_the_kernel_is_refused_with_its_name():
    with pytest.raises(SystemExit, match="--against no-such-revision"):
        kernel.kernel_at("no-such-revision", ROOT)
