"""keep_checkpoints: every N-th iteration's checkpoint kept beside the last, read by evaluate,
render, export and the API with --iteration (a number or best), under the store's checks."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import metrics_without_clock, tiny_run
from typer.testing import CliRunner

import dldsctl
from dldsctl.cli import app

runner = CliRunner()
KEEP = "--set keep_checkpoints=2"


def _one_line_error(result, *needles: str) -> None:
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.output
    for needle in needles:
        assert needle in lines[0], lines[0]


@pytest.fixture(scope="module")
def kept(tmp_path_factory) -> Path:
    """A finished four-iteration dLDS run that kept iterations 2 and 4."""
    root = tmp_path_factory.mktemp("kept")
    res = tiny_run(root, f"--algo dlds --task reach-v2 --steps 2000 {KEEP}")
    assert res.returncode == 0, res.stderr
    return next(root.rglob("done")).parent


@pytest.mark.slow
def test_the_kept_checkpoints_are_the_runs_at_their_iterations(kept):
    """Kept at 2 and 4 (the variant is the run's without the key: it changes no number), each
    recorded by done; the one at 4 is the last checkpoint, the one at 2 an earlier policy."""
    assert "keep_checkpoints" not in kept.parent.name
    assert sorted(p.name for p in (kept / "checkpoints").iterdir()) == [
        "iteration-2.pt",
        "iteration-4.pt",
    ]
    record = json.loads((kept / "done").read_text())
    assert set(record["kept_sha256"]) == {
        "checkpoints/iteration-2.pt",
        "checkpoints/iteration-4.pt",
    }
    run = dldsctl.open_run(kept)
    assert run.kept_iterations == [2, 4]
    obs = np.full(39, 0.1)
    last, at_four, at_two = run.policy(obs, 0), run.policy_at(4)(obs, 0), run.policy_at(2)(obs, 0)
    assert (last == at_four).all()
    assert not (last == at_two).all()


@pytest.mark.slow
def test_evaluate_render_and_export_take_an_iteration_or_best(kept, tmp_path):
    rows = metrics_without_clock(kept / "metrics.csv")
    best = max(
        (2, 4),
        key=lambda i: (
            float(rows[i - 1]["eval_success_rate"]),
            float(rows[i - 1]["eval_return"]),
            -i,
        ),
    )
    r = runner.invoke(app, ["evaluate", str(kept), "--iteration", "best", "--episodes", "2"])
    assert r.exit_code == 0, r.output
    assert f"(iteration {best})" in r.output
    out = tmp_path / "p2.pt"
    r = runner.invoke(app, ["export", str(kept), "--iteration", "2", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "(iteration 2)" in r.output
    module = torch.jit.load(str(out))
    raw = torch.full((1, 39), 0.1, dtype=torch.float64)
    expected = dldsctl.open_run(kept).policy_at(2)(raw[0].numpy(), 0)
    assert torch.allclose(
        module(raw, torch.tensor([0.0]))[0].double(), torch.as_tensor(expected).double(), atol=1e-6
    )
    gif = tmp_path / "r.gif"
    r = runner.invoke(app, ["render", str(kept), "--iteration", "4", "--out", str(gif)])
    assert r.exit_code == 0, r.output
    assert gif.stat().st_size > 0
    _one_line_error(
        runner.invoke(app, ["evaluate", str(kept), "--iteration", "3"]), "iteration 3", "kept: 2, 4"
    )
    _one_line_error(runner.invoke(app, ["export", str(kept), "--iteration", "later"]), "best")


@pytest.mark.slow
def test_a_damaged_or_swapped_kept_checkpoint_is_refused_in_one_line(kept, tmp_path):
    run = tmp_path / kept.relative_to(kept.parents[3])
    shutil.copytree(kept, run)
    two = run / "checkpoints" / "iteration-2.pt"
    original = two.read_bytes()
    flipped = bytearray(original)
    flipped[len(flipped) // 2] ^= 0xFF
    two.write_bytes(bytes(flipped))
    _one_line_error(runner.invoke(app, ["evaluate", str(run), "--iteration", "2"]), str(two))
    # a kept checkpoint replaced by another of the run: its digest differs from done's
    shutil.copy(run / "checkpoints" / "iteration-4.pt", two)
    _one_line_error(
        runner.invoke(app, ["export", str(run), "--iteration", "2", "--out", str(tmp_path / "x")]),
        str(two),
        "digest differs",
    )
    # in a run not (yet) finished, a kept checkpoint must hold the iteration it is named for
    (run / "done").unlink()
    _one_line_error(
        runner.invoke(app, ["evaluate", str(run), "--iteration", "2"]), "holds iteration 4"
    )
    assert not (tmp_path / "x").exists()
    two.write_bytes(original)
    shutil.copy(kept / "done", run / "done")
    (run / "checkpoints" / "iteration-4.pt").unlink()
    _one_line_error(runner.invoke(app, ["evaluate", str(run), "--iteration", "2"]), "missing")


@pytest.mark.slow
def test_a_resumed_run_keeps_what_an_uninterrupted_one_keeps(kept, tmp_path):
    """Three iterations, then the budget of four: the same metrics and the same kept
    checkpoint at 2; one kept after the iteration it resumes from (a run cut before its last
    checkpoint.pt) is dropped and made again."""
    res = tiny_run(tmp_path, f"--algo dlds --task reach-v2 --steps 1500 {KEEP}")
    assert res.returncode == 0, res.stderr
    run = next(tmp_path.rglob("done")).parent
    stray = run / "checkpoints" / "iteration-6.pt"
    shutil.copy(run / "checkpoints" / "iteration-2.pt", stray)
    res = tiny_run(tmp_path, f"--algo dlds --task reach-v2 --steps 2000 {KEEP}")
    assert res.returncode == 0, res.stderr
    assert metrics_without_clock(run / "metrics.csv") == metrics_without_clock(kept / "metrics.csv")
    assert not stray.exists()
    for i in (2, 4):
        ours = torch.load(run / "checkpoints" / f"iteration-{i}.pt", weights_only=True)
        theirs = torch.load(kept / "checkpoints" / f"iteration-{i}.pt", weights_only=True)
        for name, tensor in theirs["policy"].items():
            assert torch.equal(ours["policy"][name], tensor), (i, name)
