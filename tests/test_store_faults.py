"""A finished run damaged in the ways a store meets (copied files, flipped bytes, a
checkpoint of another run): resuming it is refused in one line and changes nothing."""

from __future__ import annotations

import shutil

import pytest
import torch
from helpers import TINY, dldsctl, one_run_spec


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


@pytest.mark.slow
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
    (run / "done").unlink()  # a partial run: resumed from its checkpoint
    other = next((finished / "default" / "push-v3").glob("*/seed-0"))
    damage(run, other)
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    args = ["run", "--algo", "ppo", "--task", "reach", "--steps", "1000", *TINY]
    res = dldsctl(*args, "--results", str(tmp_path))
    assert res.returncode != 0
    assert words in res.stdout + res.stderr, res.stdout + res.stderr
    assert "Traceback" not in res.stdout + res.stderr
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before  # no error.log either


@pytest.mark.slow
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


def _rows(path):
    return path.read_text().splitlines(keepends=True)


CSV_DAMAGE = {
    "lost-last-row": lambda lines: lines[:-1],
    "lost-middle-row": lambda lines: [lines[0], lines[2]],
    "swapped-rows": lambda lines: [lines[0], lines[2], lines[1]],
    "torn-last-row": lambda lines: [*lines[:-1], lines[-1][:12]],
    "duplicate-row": lambda lines: [*lines, lines[-1]],
    "inf-cell": lambda lines: [lines[0], lines[1].replace(",0.", ",inf,", 1), lines[2]],
    "header-only": lambda lines: lines[:1],
    "19-fields": lambda lines: [lines[0], lines[1].rstrip("\n") + ",1\n", lines[2]],
    "abc-cell": lambda lines: [lines[0], "abc" + lines[1][1:], lines[2]],
    "empty-file": lambda lines: [],
}


@pytest.fixture(scope="module")
def two_iterations(tmp_path_factory):
    """A finished two-iteration ppo run under a profile of its own, and a spec naming it."""
    root = tmp_path_factory.mktemp("two")
    args = ["run", "--algo", "ppo", "--task", "reach", "--steps", "1000", *TINY]
    res = dldsctl(*args, "--experiment", "tiny", "--results", str(root / "results"))
    assert res.returncode == 0, res.stderr
    one_run_spec(root / "spec.yaml", "ppo", "tiny", 1000)
    return root


def _damaged_copy(two_iterations, tmp_path, damage):
    results = tmp_path / "results"
    shutil.copytree(two_iterations / "results", results)
    run = next(results.rglob("seed-0"))
    csv_path = run / "metrics.csv"
    if damage == "non-utf8":
        csv_path.write_bytes(csv_path.read_bytes().replace(b"0.", b"\xff.", 1))
    elif damage == "a-directory":
        csv_path.unlink()
        csv_path.mkdir()
    elif damage == "changed-checkpoint":
        _flip(run / "checkpoint.pt")
    elif damage in LEGACY_DAMAGE:
        (run / "done").write_text("2 iterations")  # a done of before the digests
        _edit_checkpoint(run / "checkpoint.pt", LEGACY_DAMAGE[damage])
    else:
        csv_path.write_text("".join(CSV_DAMAGE[damage](_rows(csv_path))))
    return results, run


#: Checkpoints that a done without digests (written before them) cannot vouch for.
LEGACY_DAMAGE = {
    "legacy-checkpoint-behind": lambda state: state.update(iteration=1),
    "legacy-checkpoint-of-another-run": lambda state: state["config"].update(learning_rate=0.5),
}
DAMAGE = [
    *sorted(CSV_DAMAGE),
    "non-utf8",
    "a-directory",
    "changed-checkpoint",
    *LEGACY_DAMAGE,
]


@pytest.mark.slow
def test_a_finished_run_without_digests_is_checked_by_what_its_files_allow(
    two_iterations, tmp_path
):
    """A done written before the digests ("2 iterations"): done while its checkpoint and CSV
    agree, damaged (naming the checkpoint) when the checkpoint is one iteration behind."""
    from dldsctl.storage import store

    results = tmp_path / "results"
    shutil.copytree(two_iterations / "results", results)
    run = next(results.rglob("seed-0"))
    (run / "done").write_text("2 iterations")
    assert store.run_state(run) == "done"
    _edit_checkpoint(run / "checkpoint.pt", LEGACY_DAMAGE["legacy-checkpoint-behind"])
    assert store.run_state(run) == "damaged"
    assert store.damage(run) == (
        f"{run / 'checkpoint.pt'}: at iteration 1, but metrics.csv has 2 rows"
    )


@pytest.mark.slow
@pytest.mark.parametrize("damage", DAMAGE)
def test_a_damaged_finished_run_is_damaged_not_done(two_iterations, tmp_path, damage):
    from dldsctl.storage import store

    _, run = _damaged_copy(two_iterations, tmp_path, damage)
    assert store.run_state(run) == "damaged"
    reason = store.damage(run)
    assert ("metrics.csv" in reason or "checkpoint.pt" in reason) and "\n" not in reason


@pytest.mark.slow
@pytest.mark.parametrize("damage", ["lost-last-row", "non-utf8", "legacy-checkpoint-behind"])
def test_every_reader_names_a_damaged_finished_run(two_iterations, tmp_path, damage):
    """status, plot, table and run ("already done") each name the damaged metrics.csv in one
    line, leave the run out, and change no file of it."""
    results, run = _damaged_copy(two_iterations, tmp_path, damage)
    before = sorted(p.name for p in run.iterdir())
    common = ["--spec", str(two_iterations / "spec.yaml"), "--results", str(results)]
    for command in (["status", "one"], ["plot", "one"], ["table", "one"]):
        out = [] if command[0] == "status" else ["--out", str(tmp_path / "f")]
        res = dldsctl(*command, *common, *out)
        assert "Traceback" not in res.stdout + res.stderr, (command, res.stderr)
        named = "checkpoint.pt" if damage.startswith("legacy") else "metrics.csv"
        assert named in res.stdout + res.stderr, (command, res.stdout, res.stderr)
    again = ["run", "--algo", "ppo", "--task", "reach", "--steps", "1000", *TINY]
    res = dldsctl(*again, "--experiment", "tiny", "--results", str(results))
    assert res.returncode != 0 and "Traceback" not in res.stderr
    assert named in res.stdout + res.stderr
    assert sorted(p.name for p in run.iterdir()) == before


BOUNDS = [
    (["--set", "dt=nan"], "dt"),
    (["--set", "dt=inf"], "dt"),
    (["--set", "hidden_sizes="], "hidden_sizes"),
    (["--set", "hidden_sizes=100000,100000"], "hidden_sizes"),
    (["--set", "units=1000"], "units"),
    (["--set", "init_log_std=700"], "init_log_std"),
    (["--set", "batch_size=1000000000000"], "batch_size"),
    (["--seed", str(2**32)], "seed"),
    (["--experiment", "x" * 300], "255"),
    (["--experiment", "a\nb"], "printable"),
]


@pytest.mark.slow
def test_values_no_run_can_finish_with_are_one_line_before_any_directory(tmp_path):
    for extra, word in BOUNDS:
        res = dldsctl(
            "run", "--algo", "dlds", "--task", "reach", *extra, "--results", str(tmp_path)
        )
        assert res.returncode == 2, (extra, res.stderr)
        assert res.stderr.count("\n") == 1 and word in res.stderr, (extra, res.stderr)
    for command in (
        ["demo", "--task", "reach", "--out", str(tmp_path / "d.npy")],
        ["evaluate", "x"],
    ):
        res = dldsctl(*command, "--seed", "-1")
        assert res.returncode == 2 and "Traceback" not in res.stderr
    assert not any(tmp_path.iterdir())


def test_a_spec_with_a_duplicate_figure_or_absurd_seeds_is_one_line(tmp_path):
    figure = "{metric: success_rate, tasks: [reach], variants: [{algo: ppo, label: P}]}"
    duplicate = (
        f"profiles: {{lite: {{seeds: 2, steps: 10}}}}\nfigures:\n  a: {figure}\n  a: {figure}\n"
    )
    absurd = f"profiles: {{lite: {{seeds: 200000000, steps: 10}}}}\nfigures:\n  a: {figure}\n"
    for text, word in ((duplicate, "duplicate key 'a'"), (absurd, "at most 1000")):
        path = tmp_path / "spec.yaml"
        path.write_text(text)
        res = dldsctl("status", "a", "--spec", str(path), "--results", str(tmp_path))
        assert res.returncode == 2 and word in res.stderr, res.stderr


@pytest.mark.slow
def test_a_second_reproduce_names_what_the_first_is_making_and_draws_nothing(
    two_iterations, tmp_path
):
    import os

    import yaml

    from dldsctl.storage import store

    results = tmp_path / "results"
    shutil.copytree(two_iterations / "results", results)
    spec = yaml.safe_load((two_iterations / "spec.yaml").read_text())
    spec["profiles"]["tiny"]["steps"] = 1500  # the run needs extending: it is to do
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump(spec))
    lock = store.RunLock(next(results.rglob("seed-0")))
    assert lock.acquire()  # the first reproduce, making the run
    try:
        res = dldsctl("reproduce", "one", "--spec", str(path), "--results", str(results))
    finally:
        lock.release()
    assert res.returncode == 2
    assert f"being made by another process (pid {os.getpid()})" in res.stderr
    assert not (results / "figures").exists()


@pytest.mark.slow
def test_a_full_disk_is_one_line_and_keeps_the_older_file(two_iterations, tmp_path, monkeypatch):
    """Every write dldsctl makes goes through a temporary file and a rename: when the disk is
    full (here: fsync fails as on a full filesystem), `table` exits 1 with one line, the older
    table is whole and no temporary file is left."""
    import errno
    import os

    from typer.testing import CliRunner

    from dldsctl import files
    from dldsctl.cli import app

    out = tmp_path / "figures"
    out.mkdir()
    (out / "one-tiny-table.md").write_text("the older table\n")

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(files.os, "fsync", full)
    spec = str(two_iterations / "spec.yaml")
    results = str(two_iterations / "results")
    res = CliRunner().invoke(
        app, ["table", "one", "--spec", spec, "--results", results, "--out", str(out)]
    )
    assert res.exit_code == 1, res.output
    assert "No space left on device" in res.output
    assert (out / "one-tiny-table.md").read_text() == "the older table\n"
    assert sorted(p.name for p in out.iterdir()) == ["one-tiny-table.md"]


@pytest.mark.slow
def test_bad_files_and_options_are_one_line_not_a_traceback(finished, tmp_path):
    import numpy as np

    run = _copy_of(finished, tmp_path)
    bare = tmp_path / "bare"
    bare.mkdir()
    torch.save(torch.zeros(3), bare / "checkpoint.pt")
    empty = tmp_path / "empty.npz"
    np.savez(empty, hand=np.zeros((0, 101, 3)), obs=np.zeros((0, 101, 39)))
    cases = [
        ["render", str(run), "--out", str(tmp_path)],
        ["render", str(run), "--out", str(tmp_path / "x.avi")],
        ["demo", "--task", "reach", "--max-steps", "600", "--out", str(tmp_path / "d.npy")],
        ["convert-checkpoint", str(bare)],
        ["extract", str(empty), "--out", str(tmp_path / "fit")],
    ]
    for args in cases:
        res = dldsctl(*args)
        assert res.returncode == 2, (args, res.stderr)
        assert res.stderr.count("\n") == 1 and "Traceback" not in res.stderr, (args, res.stderr)
    # a partial run whose metrics.csv is not UTF-8 is refused on resume, in one line
    (run / "done").unlink()
    csv_path = run / "metrics.csv"
    csv_path.write_bytes(csv_path.read_bytes().replace(b"0.", b"\xff.", 1))
    args = ["run", "--algo", "ppo", "--task", "reach", "--steps", "1000", *TINY]
    res = dldsctl(*args, "--results", str(tmp_path))
    assert res.returncode == 2 and "not UTF-8" in res.stderr and "Traceback" not in res.stderr


@pytest.mark.slow
@pytest.mark.parametrize(
    "limit, words",
    [("ulimit -n 8", "Too many open files"), ("ulimit -v 400000", "out of memory while loading")],
)
def test_a_machine_limit_at_start_up_is_one_line_and_writes_no_run(tmp_path, limit, words):
    """Too few file descriptors or too little address space for torch: one line, exit 1, no
    traceback, and no run directory left behind."""
    import subprocess
    import sys

    command = (
        f"{limit}; exec {sys.executable} -m dldsctl run --algo ppo --task reach --steps 1000 "
        f"--results {tmp_path}"
    )
    res = subprocess.run(["bash", "-c", command], capture_output=True, text=True, timeout=120)
    assert res.returncode == 1, (res.stdout, res.stderr)
    assert "Traceback" not in res.stderr
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    if not lines:  # only the run's worker loads torch: the run fails, its reason in one line
        lines = [line for line in res.stdout.splitlines() if ": failed, " in line]
    assert len(lines) == 1 and words in lines[0], (res.stdout, res.stderr)
    assert not any(tmp_path.rglob("config.yaml"))
