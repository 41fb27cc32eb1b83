"""A finished run damaged in the ways a store meets (copied files, flipped bytes, a
checkpoint of another run): resuming it is refused in one line and changes nothing."""

from __future__ import annotations

import shutil

import pytest
import torch
from helpers import TINY, dldsctl


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """Two tiny finished runs of one iteration: reach (the one damaged) and push."""
    root = tmp_path_factory.mktemp("store")
    for task in ("reach", "push"):
        args = ["run", "--algo", "ppo", "--task", task, "--steps", "500", *TINY]
        res = dldsctl(*args, "--results", str(root))
        assert res.returncode == 0, res.stderr
    return root


def _copy_of(finished, tmp_path, task="reach-v3"):
    source = next((finished / "default" / task).glob("*/seed-0"))
    target = tmp_path / "default" / task / source.parent.name / "seed-0"
    shutil.copytree(source, target)
    return target


def _edit_checkpoint(path, change):
    state = torch.load(path, weights_only=True)
    change(state)
    torch.save(state, path)


def _negative(state):
    state["iteration"] = -5


def _wrong_shape(state):
    state["policy"]["log_std"] = torch.zeros(3, 4)


def _flip(path):
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))


@pytest.mark.parametrize(
    "damage, words",
    [
        (lambda d, other: _edit_checkpoint(d / "checkpoint.pt", _negative), "negative"),
        (lambda d, other: _flip(d / "checkpoint.pt"), "CRC"),
        (lambda d, other: _edit_checkpoint(d / "checkpoint.pt", _wrong_shape), "does not fit"),
        (
            lambda d, other: shutil.copy(other / "checkpoint.pt", d / "checkpoint.pt"),
            "another run",
        ),
    ],
    ids=["negative-iteration", "flipped-bytes", "wrong-shape", "other-task"],
)
def test_resuming_a_damaged_run_is_refused_and_changes_nothing(finished, tmp_path, damage, words):
    run = _copy_of(finished, tmp_path)
    other = next((finished / "default" / "push-v3").glob("*/seed-0"))
    damage(run, other)
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    args = ["run", "--algo", "ppo", "--task", "reach", "--steps", "1000", *TINY]
    res = dldsctl(*args, "--results", str(tmp_path))
    assert res.returncode != 0
    assert words in res.stdout + res.stderr, res.stdout + res.stderr
    assert "Traceback" not in res.stdout + res.stderr
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before  # no error.log either


@pytest.mark.parametrize("linked", [".seed-0.lock", "error.log", "metrics.csv", "seed-0"])
def test_nothing_is_written_through_a_link_in_the_store(finished, tmp_path, linked):
    """A link where the store has a file (or the run directory itself): `run`
    refuses it in one line and the link's target outside the store is untouched."""
    run = _copy_of(finished, tmp_path)
    outside = tmp_path / "outside"
    outside.mkdir()
    target = outside / "target"
    if linked == "seed-0":
        shutil.move(run, target)
        run.symlink_to(target, target_is_directory=True)
    else:
        place = run.parent / linked if linked.startswith(".") else run / linked
        shutil.copy(place, target) if place.exists() else target.write_text("precious\n")
        place.unlink(missing_ok=True)
        place.symlink_to(target)
    before = sorted((p.name, p.read_bytes()) for p in outside.rglob("*") if p.is_file())
    args = ["run", "--algo", "ppo", "--task", "reach", "--steps", "1000", *TINY]
    res = dldsctl(*args, "--results", str(tmp_path))
    assert res.returncode != 0
    assert "symbolic link" in res.stdout + res.stderr and "Traceback" not in res.stderr
    after = sorted((p.name, p.read_bytes()) for p in outside.rglob("*") if p.is_file())
    assert after == before
