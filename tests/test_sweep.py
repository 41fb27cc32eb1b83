"""`dldsctl sweep`: a grid of settings as ordinary variants, and `compare` over them."""

from __future__ import annotations

import pytest
from helpers import TINY, dldsctl

from dldsctl.errors import UsageError
from dldsctl.runs.sweep import grid_pairs, split_values


def test_a_grid_is_the_cartesian_product_in_the_order_given():
    assert grid_pairs(["units=1,3", "rollout=1,5"], []) == [
        ["units=1", "rollout=1"],
        ["units=1", "rollout=5"],
        ["units=3", "rollout=1"],
        ["units=3", "rollout=5"],
    ]


def test_list_values_stay_whole_in_brackets():
    assert split_values("[64,64],[32,32]") == ["[64,64]", "[32,32]"]
    assert grid_pairs(["hidden_sizes=[64,64],[32]"], []) == [
        ["hidden_sizes=[64,64]"],
        ["hidden_sizes=[32]"],
    ]


@pytest.mark.parametrize(
    ("grid", "fixed", "words"),
    [
        (["units"], [], "key=v1,v2"),
        (["units=1,,3"], [], "separated by commas"),
        (["units=1,1"], [], "given twice"),
        (["units=1,3", "units=5"], [], "given twice"),
        (["units=1,3"], ["units=5"], "given twice"),
        (
            ["units=" + ",".join(map(str, range(40))), "rollout=" + ",".join(map(str, range(40)))],
            [],
            "at most",
        ),  # fmt: skip
    ],
)
def test_a_malformed_grid_is_one_line(grid, fixed, words):
    with pytest.raises(UsageError, match=words):
        grid_pairs(grid, fixed)


@pytest.mark.slow
def test_a_sweep_makes_every_cell_once_and_compare_puts_them_side_by_side(tmp_path):
    """2 × 2 cells × 2 seeds: 8 runs; a second call makes none; compare tabulates the four
    variants and draws their curves."""
    args = ["sweep", "--algo", "dlds", "--task", "reach-v2", "--grid", "units=1,3"]
    args += ["--grid", "rollout=1,5", "--seeds", "2", "--steps", "1000", *TINY]
    res = dldsctl(*args, "--results", str(tmp_path), "--jobs", "2", timeout=900)
    assert res.returncode == 0, res.stdout + res.stderr
    done = sorted(p.parent for p in tmp_path.rglob("done"))
    assert len(done) == 8
    assert len({d.parent.name for d in done}) == 4
    before = {d: (d / "metrics.csv").read_bytes() for d in done}
    again = dldsctl(*args, "--results", str(tmp_path))
    assert again.returncode == 0 and "already done" in again.stdout, again.stdout
    assert {d: (d / "metrics.csv").read_bytes() for d in done} == before
    assert sorted(p.parent for p in tmp_path.rglob("done")) == done
    out = tmp_path / "cmp"
    res = dldsctl(
        "compare", "default/reach-v3/dlds*", "--results", str(tmp_path), "--out", str(out)
    )
    assert res.returncode == 0, res.stdout + res.stderr
    assert res.stdout.count("| reach | default/dlds") == 4, res.stdout
    assert {p.suffix for p in out.iterdir()} >= {".png", ".pdf", ".csv", ".md"}
