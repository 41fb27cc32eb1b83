"""The store's second probe: no write before the check that guards it, `done` covers what
decides a run (its config too), and every reader of a finished run checks it is this run's."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import torch
import yaml
from helpers import TINY, dldsctl, metrics_without_clock, one_run_spec

from dldsctl.storage import config_file, store

pytestmark = [pytest.mark.slow, pytest.mark.probe]
TINY_STEPS = ["--steps", "1000", *TINY]  # two iterations of 500 env steps


@pytest.fixture(scope="module")
def made(tmp_path_factory) -> Path:
    """Finished two-iteration PPO runs of reach and push, and reach run straight to three."""
    root = tmp_path_factory.mktemp("store")
    for task in ("reach", "push"):
        res = dldsctl("run", "--algo", "ppo", "--task", task, *TINY_STEPS, "--results", str(root))
        assert res.returncode == 0, res.stderr
    three = root / "three"
    args = ["run", "--algo", "ppo", "--task", "reach", "--steps", "1500", *TINY]
    assert dldsctl(*args, "--results", str(three)).returncode == 0
    return root


def run_of(root: Path, task: str = "reach-v3") -> Path:
    return next((root / "default" / task).glob("*/seed-0"))


def copy_of(made: Path, tmp_path: Path, task: str = "reach-v3") -> Path:
    source = run_of(made, task)
    target = tmp_path / source.relative_to(made)
    shutil.copytree(source, target)
    return target


def one_line(res, *needles: str) -> None:
    out = res.stdout + res.stderr
    assert res.returncode == 2, out
    assert "Traceback" not in out, out
    for needle in needles:
        assert needle in out, out


def test_a_directory_in_place_of_the_checkpoint_loses_no_row(made, tmp_path):
    """A partial run whose checkpoint.pt is a directory is not a run without a checkpoint:
    resuming it is refused in one line and metrics.csv keeps its rows."""
    run = copy_of(made, tmp_path)
    (run / "done").unlink()
    (run / "checkpoint.pt").unlink()
    (run / "checkpoint.pt").mkdir()
    before = (run / "metrics.csv").read_bytes()
    res = dldsctl("run", "--algo", "ppo", "--task", "reach", "--steps", "1500", *TINY,
                  "--results", str(tmp_path))  # fmt: skip
    one_line(res, "not a plain file")
    assert (run / "metrics.csv").read_bytes() == before


def test_a_linked_experiment_folder_gets_no_demos_and_no_folders(made, tmp_path):
    """--demos into a store whose experiment folder is a link to elsewhere: refused before a
    folder or demos.npz is made there."""
    demos = tmp_path / "d.npz"
    res = dldsctl("demo", "--task", "reach-v2", "--episodes", "1", "--out", str(demos))
    assert res.returncode == 0, res.stderr
    outside = tmp_path / "outside"
    outside.mkdir()
    results = tmp_path / "results"
    results.mkdir()
    (results / "default").symlink_to(outside, target_is_directory=True)
    res = dldsctl("run", "--algo", "ppo", "--task", "reach", "--demos", str(demos), *TINY_STEPS,
                  "--results", str(results))  # fmt: skip
    one_line(res, "symbolic link")
    assert list(outside.iterdir()) == []


def test_an_edited_config_of_a_finished_run_is_damaged_not_done(made, tmp_path):
    """`done` covers config.yaml: a finished run whose total_steps was edited (or replaced by
    an extension killed at that moment) is damaged, never 'already done'."""
    run = copy_of(made, tmp_path)
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    cfg["total_steps"] = 1500
    (run / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    assert store.run_state(run) == "damaged"
    res = dldsctl("run", "--algo", "ppo", "--task", "reach", "--steps", "1500", *TINY,
                  "--results", str(tmp_path))  # fmt: skip
    one_line(res, "config.yaml: changed since the run finished")
    assert "already done" not in res.stdout


class Killed(BaseException):
    """The process killed right after a write (nothing after it runs)."""


@pytest.mark.parametrize(
    "write",
    [
        "dldsctl.storage.config_file.write_config",
        "dldsctl.storage.metrics_file.rewrite_metrics",
        "dldsctl.storage.metrics_file.append_metrics",
        "dldsctl.storage.checkpoint.save",
    ],
)
def test_an_extension_killed_at_any_write_resumes_to_the_uninterrupted_run(
    made, tmp_path, monkeypatch, write
):
    """A finished two-iteration run extended to three, killed right after each write of the
    extension: never done early, and the next `run` ends at the metrics.csv of a run made
    straight to three iterations (clock columns aside)."""
    import importlib

    from dldsctl.runs.stored_run import train_stored

    run = copy_of(made, tmp_path)
    cfg = {**config_file.read_config(run), "total_steps": 1500}
    module_name, name = write.rsplit(".", 1)
    module = importlib.import_module(module_name)
    real = getattr(module, name)

    def write_then_die(*args, **kwargs):
        real(*args, **kwargs)
        raise Killed

    monkeypatch.setattr(module, name, write_then_die)
    with pytest.raises(Killed):
        train_stored(cfg, run)
    monkeypatch.undo()
    assert store.run_state(run) != "done"
    res = dldsctl("run", "--algo", "ppo", "--task", "reach", "--steps", "1500", *TINY,
                  "--results", str(tmp_path))  # fmt: skip
    assert res.returncode == 0, res.stdout + res.stderr
    straight = run_of(made / "three") / "metrics.csv"
    assert metrics_without_clock(run / "metrics.csv") == metrics_without_clock(straight)


@pytest.mark.parametrize("command", ["evaluate", "export"])
def test_a_finished_runs_readers_refuse_another_runs_checkpoint(made, tmp_path, command):
    """push's checkpoint copied into a finished reach run: evaluate and export refuse it in one
    line (its digest is not the one `done` records) and write nothing."""
    run = copy_of(made, tmp_path)
    shutil.copy(run_of(made, "push-v3") / "checkpoint.pt", run / "checkpoint.pt")
    out = tmp_path / "policy.pt"
    extra = ["--out", str(out)] if command == "export" else ["--episodes", "1"]
    one_line(dldsctl(command, str(run), *extra), "checkpoint.pt: a checkpoint of another run")
    assert not out.exists()
    reach = copy_of(made, tmp_path / "other-seed")  # the same run's config, other weights
    state = torch.load(reach / "checkpoint.pt", weights_only=True)
    first = next(iter(state["policy"]))
    state["policy"][first] = state["policy"][first] + 1.0
    torch.save(state, reach / "checkpoint.pt")
    one_line(dldsctl(command, str(reach), *extra), "checkpoint.pt: changed since the run finished")
    assert not out.exists()


def _edit_checkpoint(run: Path, change) -> None:
    state = torch.load(run / "checkpoint.pt", weights_only=True)
    change(state)
    torch.save(state, run / "checkpoint.pt")


def _nan_weights(state) -> None:
    first = next(iter(state["policy"]))
    state["policy"][first] = torch.full_like(state["policy"][first], float("nan"))


def _more_episodes(state) -> None:
    state["episodes"] = 999


@pytest.mark.parametrize(
    ("change", "words"),
    [(_nan_weights, "NaN or infinite"), (_more_episodes, "counts 999 episodes")],
    ids=["nan-weights", "crafted-episodes"],
)
def test_a_crafted_checkpoint_is_refused_by_resume_and_export(made, tmp_path, change, words):
    """A partial run's checkpoint with NaN weights, or an episode counter its metrics.csv does
    not show: resume refuses it (nothing marked done, no row written); export refuses NaN."""
    run = copy_of(made, tmp_path)
    (run / "done").unlink()
    _edit_checkpoint(run, change)
    before = (run / "metrics.csv").read_bytes()
    res = dldsctl("run", "--algo", "ppo", "--task", "reach", *TINY_STEPS,
                  "--results", str(tmp_path))  # fmt: skip
    one_line(res, words)
    assert not (run / "done").exists()
    assert (run / "metrics.csv").read_bytes() == before
    if change is _nan_weights:
        one_line(dldsctl("export", str(run), "--out", str(tmp_path / "p.pt")), words)


def test_plot_and_tables_name_and_leave_out_a_stale_run(made, tmp_path):
    """A finished run made with other keys than the figure's, in the figure's folder: status
    calls it stale, and plot, table and table --aggregate name it and leave it out."""
    from dldsctl.figures import spec as experiments

    path = one_run_spec(tmp_path / "experiments.yaml", "ppo", "p", 1000)
    spec = yaml.safe_load(path.read_text())
    spec["profiles"]["p"]["overrides"]["clip"] = 0.3
    path.write_text(yaml.safe_dump(spec))
    figure = experiments.resolve_figure(experiments.load(path), "one", "p", path)
    (_, directory), *_ = experiments.expand(figure, tmp_path / "results")
    shutil.copytree(run_of(made), directory)  # clip 0.1, not the figure's 0.3
    where = ["--results", str(tmp_path / "results"), "--spec", str(path)]
    status = dldsctl("status", "one", *where)
    assert "stale" in status.stdout, status.stdout
    for args in (["plot", "one"], ["table", "one"], ["table", "one", "--aggregate"]):
        res = dldsctl(*args, *where)
        out = res.stdout + res.stderr
        assert "holds a run with other" in out and "left out" in out, (args, out)
        assert "Traceback" not in out


def _fifo(path: Path) -> None:
    import os

    path.unlink()
    os.mkfifo(path)


def _dev_zero(path: Path) -> None:
    path.unlink()
    path.symlink_to("/dev/zero")


@pytest.mark.parametrize(
    ("name", "replace", "words"),
    [
        ("metrics.csv", _fifo, "not a plain file"),
        ("done", _fifo, "not a plain file"),
        ("config.yaml", _fifo, "not a plain file"),
        ("metrics.csv", _dev_zero, "symbolic link"),
    ],
    ids=["fifo-metrics", "fifo-done", "fifo-config", "dev-zero-metrics"],
)
def test_a_fifo_or_a_device_in_the_store_is_one_line_not_a_hang(
    made, tmp_path, name, replace, words
):
    """A FIFO or /dev/zero where a file of a finished run should be: `run` and `show` end
    within seconds with one line, and read nothing from it."""
    run = copy_of(made, tmp_path)
    replace(run / name)
    res = dldsctl("run", "--algo", "ppo", "--task", "reach", *TINY_STEPS,
                  "--results", str(tmp_path), timeout=120)  # fmt: skip
    one_line(res, words)
    shown = dldsctl("show", str(run), timeout=120)
    assert "Traceback" not in shown.stdout + shown.stderr


@pytest.mark.parametrize(
    ("args", "words"),
    [(["--seeds", "100000"], "at most 1000 seeds"), (["--steps", str(10**20)], "at most")],
)
def test_absurd_seeds_and_steps_are_one_line(tmp_path, args, words):
    res = dldsctl("run", "--algo", "ppo", "--task", "reach", *args, "--results", str(tmp_path))
    one_line(res, words)
    assert not (tmp_path / "default").exists()


def test_nothing_is_written_through_a_linked_figures_folder_or_tensorboard(made, tmp_path):
    """A store whose figures/ folder links elsewhere: compare writes nothing there (one line);
    a run whose tensorboard/ links elsewhere: `run --tensorboard` refuses it and logs nothing."""
    outside = tmp_path / "outside"
    outside.mkdir()
    run = copy_of(made, tmp_path)
    (tmp_path / "figures").symlink_to(outside, target_is_directory=True)
    res = dldsctl("compare", "default/reach-v3/*", "--results", str(tmp_path))
    one_line(res, "symbolic link")
    (run / "done").unlink()
    (run / "tensorboard").symlink_to(outside, target_is_directory=True)
    res = dldsctl("run", "--algo", "ppo", "--task", "reach", "--steps", "1500", *TINY,
                  "--tensorboard", "--results", str(tmp_path))  # fmt: skip
    assert res.returncode == 2 and "symbolic link" in res.stdout + res.stderr
    assert list(outside.iterdir()) == []


def test_status_writes_no_lock_through_a_linked_variant_folder(made, tmp_path):
    """`status` probes each run's lock: through a variant folder that links to another store it
    leaves that store's lock file as it was (a reader writes nothing)."""
    from dldsctl.figures import spec as experiments

    path = one_run_spec(tmp_path / "experiments.yaml", "ppo", "p", 1000)
    figure = experiments.resolve_figure(experiments.load(path), "one", "p", path)
    (_, directory), *_ = experiments.expand(figure, tmp_path / "results")
    other = tmp_path / "other"
    shutil.copytree(run_of(made).parent, other)
    (other / ".seed-0.lock").write_text("12345\n")
    directory.parent.parent.mkdir(parents=True)
    directory.parent.symlink_to(other, target_is_directory=True)
    where = ["--results", str(tmp_path / "results"), "--spec", str(path)]
    res = dldsctl("status", "one", *where)
    assert "Traceback" not in res.stdout + res.stderr
    assert (other / ".seed-0.lock").read_text() == "12345\n"


def test_demo_into_a_folder_and_a_figure_of_damaged_runs_say_what_happened(made, tmp_path):
    """`demo --out DIR` is refused (it wrote DIR.npz beside the folder); `plot` of a figure
    whose only run is damaged names it and says none can be drawn."""
    folder = tmp_path / "demos"
    folder.mkdir()
    one_line(dldsctl("demo", "--task", "reach", "--out", str(folder)), "a folder")
    assert not (tmp_path / "demos.npz").exists()
    from dldsctl.figures import spec as experiments

    path = one_run_spec(tmp_path / "experiments.yaml", "ppo", "p", 1000)
    figure = experiments.resolve_figure(experiments.load(path), "one", "p", path)
    (cfg, directory), *_ = experiments.expand(figure, tmp_path / "results")
    shutil.copytree(run_of(made), directory)
    config_file.write_config(directory, cfg)  # the figure's config: the digest in done now differs
    res = dldsctl("plot", "one", "--results", str(tmp_path / "results"), "--spec", str(path))
    one_line(res, "none of the 1 runs of one (p) can be drawn", "changed since the run finished")


def test_environments_and_long_names_are_one_line_before_any_work(made, tmp_path):
    """A bad MUJOCO_GL, a closed stdout, ASCII-only stdio with a non-ASCII path and an --out
    name over 255 bytes: one line (or the command's work), never a traceback."""
    run = copy_of(made, tmp_path / "运行")  # a non-ASCII path
    long_name = "x" * 300
    for args in (
        ("demo", "--task", "reach", "--out", str(tmp_path / f"{long_name}.npz")),
        ("export", str(run), "--out", str(tmp_path / f"{long_name}.pt")),
        ("render", str(run), "--out", str(tmp_path / long_name / "r.gif")),
    ):
        one_line(dldsctl(*args), "over 255 bytes")
    assert list(tmp_path.iterdir()) == [tmp_path / "运行"]  # nothing made, nothing named so
    bogus = dldsctl("evaluate", str(run), "--episodes", "1", env={"MUJOCO_GL": "bogus"})
    one_line(bogus, "MUJOCO_GL=bogus", "egl")
    ascii_only = dldsctl("evaluate", str(run), "--episodes", "1", env={"PYTHONIOENCODING": "ascii"})
    assert ascii_only.returncode == 0, ascii_only.stderr
    assert "\\u8fd0\\u884c" in ascii_only.stdout and "success" in ascii_only.stdout
    import subprocess
    import sys

    closed = subprocess.run(
        f"{sys.executable} -m dldsctl show {run} >&-", shell=True, capture_output=True, text=True
    )
    assert closed.returncode == 0 and "Traceback" not in closed.stderr, closed.stderr


def test_a_figure_variants_out_of_range_key_names_the_file_and_the_figure(tmp_path):
    path = one_run_spec(tmp_path / "mine.yaml", "dlds", "p", 1000)
    spec = yaml.safe_load(path.read_text())
    spec["figures"]["one"]["variants"][0]["overrides"] = {"rollout": -3}
    path.write_text(yaml.safe_dump(spec))
    res = dldsctl("status", "one", "--spec", str(path), "--results", str(tmp_path / "r"))
    one_line(res, "mine.yaml: one.variants[0]: rollout must be between 1")


def test_a_failed_extract_keeps_the_old_set_of_files(tmp_path):
    """The third file of a fit (fit.png) cannot be written: fit.json and fit.npz stay the old
    ones, not a new pair beside an old picture."""
    import numpy as np

    line = tmp_path / "line.npy"
    np.save(line, np.linspace(0.0, 0.3, 40)[:, None] + 0.01 * np.sin(np.arange(40))[:, None])
    out = tmp_path / "fit"
    assert dldsctl("extract", str(line), "--out", str(out)).returncode == 0
    old = {name: (out / name).read_bytes() for name in ("fit.json", "fit.npz")}
    (out / "fit.png").unlink()
    (out / "fit.png").mkdir()  # a folder where the picture goes
    one_line(dldsctl("extract", str(line), "--units", "2", "--out", str(out)), "fit.png")
    assert {name: (out / name).read_bytes() for name in old} == old
    assert sorted(p.name for p in out.iterdir()) == ["fit.json", "fit.npz", "fit.png"]
