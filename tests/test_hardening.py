"""What a shared or damaged run store, bad input and Ctrl-C must not do (one test per class).

1 checkpoints run no code · 2 no path leaves --results · 3 no silently wrong curves ·
4 nonsense configs refused up front, divergence stopped · 5 Ctrl-C leaves runs partial ·
6 a dead worker fails only its run · 7 one line instead of a traceback · 8 concurrent commands
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from helpers import TINY, TINY_PPO, dldsctl, metrics_without_clock, tiny_run

from dldsctl.errors import UsageError
from dldsctl.files import ensure_writable_dir
from dldsctl.storage import checkpoint, metrics_file, store

ROOT = Path(__file__).resolve().parents[1]


def one_line_error(res: subprocess.CompletedProcess, *needles: str) -> None:
    """Exit code 2, no traceback, one line on stderr that holds every needle."""
    assert res.returncode == 2, (res.stdout, res.stderr)
    assert "Traceback" not in res.stderr + res.stdout
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, res.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    """A finished two-iteration dLDS run (copied by the tests that damage it)."""
    root = tmp_path_factory.mktemp("store")
    res = tiny_run(root, "--algo dlds --task reach-v2 --steps 1000")
    assert res.returncode == 0, res.stderr
    return next(root.rglob("done")).parent


def copy_run(run: Path, root: Path) -> Path:
    """A copy of ``run`` at the same place under ``root`` (results/<exp>/<task>/<variant>)."""
    target = root / run.relative_to(run.parents[3])
    shutil.copytree(run, target)
    return target


class Payload:
    """Pickles to a call of os.system: loading it with plain pickle runs a shell command."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


# -- 1 ---------------------------------------------------------------------------------------
@pytest.mark.slow
def test_a_malicious_checkpoint_is_refused_by_every_command_and_runs_nothing(finished, tmp_path):
    run = copy_run(finished, tmp_path / "results")
    (run / "done").unlink()  # partial: `run` would resume it
    marker = tmp_path / "pwned"
    state = torch.load(run / "checkpoint.pt", weights_only=True)
    state["norm"]["count"] = Payload(marker)
    torch.save(state, run / "checkpoint.pt")
    torch.load(run / "checkpoint.pt", weights_only=False)  # the payload is live …
    assert marker.exists()
    marker.unlink()  # … and from here on nothing may trigger it
    commands = [
        ("evaluate", str(run), "--episodes", "1"),
        ("render", str(run), "--out", str(tmp_path / "r.gif")),
        ("plot", "lds", str(run), "--out", str(tmp_path)),
        ("convert-checkpoint", str(run)),
        ("run", "--from", str(run), "--results", str(tmp_path / "results")),
    ]
    for args in commands:
        one_line_error(dldsctl(*args), "checkpoint.pt", "refused")
        assert not marker.exists(), args
    assert not (run / "done").exists() and not (run / "error.log").exists()


@pytest.mark.slow
def test_an_old_numpy_checkpoint_converts_once_to_the_same_numbers(finished, tmp_path):
    run = copy_run(finished, tmp_path)
    before = dldsctl("evaluate", str(run), "--episodes", "1")
    assert before.returncode == 0, before.stderr
    new = torch.load(run / "checkpoint.pt", weights_only=True)
    old = {
        **new,
        "norm": {k: (v.numpy() if torch.is_tensor(v) else v) for k, v in new["norm"].items()},
    }
    torch.save(old, run / "checkpoint.pt")
    one_line_error(dldsctl("evaluate", str(run), "--episodes", "1"), "convert-checkpoint")
    res = dldsctl("convert-checkpoint", str(tmp_path))
    assert res.returncode == 0 and "converted 1" in res.stdout, res.stderr
    again = checkpoint.load(run)
    for key in ("mean", "var"):
        assert torch.equal(again["norm"][key], new["norm"][key])
    assert again["norm"]["count"] == new["norm"]["count"]
    assert all(torch.equal(again["policy"][k], v) for k, v in new["policy"].items())
    after = dldsctl("evaluate", str(run), "--episodes", "1")
    assert after.returncode == 0, after.stderr
    score = [line for line in before.stdout.splitlines() if "success" in line]
    assert score and score == [line for line in after.stdout.splitlines() if "success" in line]


# -- 2 ---------------------------------------------------------------------------------------
@pytest.mark.slow
def test_no_name_from_a_user_or_a_file_writes_outside_the_results_root(finished, tmp_path):
    results = tmp_path / "inside" / "results"
    for experiment in ("../../escape", str(tmp_path / "absolute"), "..", ".hidden", "a/b", ""):
        res = tiny_run(results, f"--algo ppo --task reach --steps 500 --experiment={experiment}")
        one_line_error(res, "experiment")
    run = copy_run(finished, tmp_path / "src")
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    (run / "config.yaml").write_text(yaml.safe_dump({**cfg, "experiment": "../../escape"}))
    one_line_error(dldsctl("run", "--from", str(run), "--results", str(results)), "experiment")
    (run / "config.yaml").write_text(yaml.safe_dump({**cfg, "variant": "../../../escape"}))
    res = dldsctl("run", "--from", str(run), "--results", str(results), "--steps", "500")
    assert res.returncode == 0, res.stderr
    made = [p.relative_to(results) for p in results.rglob("done")]
    assert made == [Path("default/reach-v3") / cfg["variant"] / "seed-0/done"]  # rebuilt name
    spec = yaml.safe_load((ROOT / "experiments.yaml").read_text())
    spec["profiles"]["../escape"] = spec["profiles"]["lite"]
    (tmp_path / "spec.yaml").write_text(yaml.safe_dump(spec))
    res = dldsctl(
        "reproduce",
        "fig2",
        "--profile",
        "../escape",
        "--spec",
        str(tmp_path / "spec.yaml"),
        "--results",
        str(results),
    )
    one_line_error(res, "profile")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["inside", "spec.yaml", "src"]


# -- 3 ---------------------------------------------------------------------------------------
@pytest.mark.slow
def test_resume_holds_exactly_the_rows_its_checkpoint_covers(finished, tmp_path):
    reference = metrics_without_clock(finished / "metrics.csv")
    torn = copy_run(finished, tmp_path / "torn")
    (torn / "done").unlink()
    text = (torn / "metrics.csv").read_text()
    (torn / "metrics.csv").write_text(text + "3,1500,15,0.0,12")  # row 3 cut mid-line
    res = tiny_run(tmp_path / "torn", "--algo dlds --task reach-v2 --steps 1500")
    assert res.returncode == 0, res.stderr
    resumed = metrics_without_clock(torn / "metrics.csv")
    assert resumed[:2] == reference and [r["iteration"] for r in resumed] == ["1", "2", "3"]
    short = copy_run(finished, tmp_path / "short")
    (short / "done").unlink()
    lines = (short / "metrics.csv").read_text().splitlines(keepends=True)
    (short / "metrics.csv").write_text("".join(lines[:-1]))  # lost its last row
    res = tiny_run(tmp_path / "short", "--algo dlds --task reach-v2 --steps 1000")
    one_line_error(res, "metrics.csv", "holds 1 complete row(s)", "covers 2 iterations")
    (short / "metrics.csv").unlink()
    res = tiny_run(tmp_path / "short", "--algo dlds --task reach-v2 --steps 1000")
    one_line_error(res, "metrics.csv: missing")
    assert not (short / "done").exists()


@pytest.mark.slow
def test_plot_table_and_status_name_the_finished_runs_whose_cells_are_nan(tmp_path):
    """A finished run with a NaN training cell and an empty scheduled evaluation is damaged:
    each reader names its file, the row and the column in one warning and leaves it out."""
    from test_figures import SPEC, write_run

    for seed in (0, 1):
        write_run(tmp_path, "ppo", "reach-v2", seed, [0.1, 0.5, 0.9])
    hole = tmp_path / "lite" / "reach-v3" / "ppo" / "seed-1" / "metrics.csv"
    rows = hole.read_text().splitlines()
    cells = rows[3].split(",")
    cells[3] = "nan"  # success_rate of iteration 3
    cells[6] = ""  # its (final, scheduled) evaluation
    hole.write_text("\n".join([*rows[:3], ",".join(cells)]) + "\n")
    common = ("--results", str(tmp_path), "--spec", str(SPEC))
    for args in (
        ("plot", "fig2", "--out", str(tmp_path / "f"), *common),
        ("table", "fig2", "--out", str(tmp_path / "f"), *common),
        ("status", "fig2", *common),
    ):
        res = dldsctl(*args)
        assert res.returncode == 0, res.stderr
        warning = [ln for ln in res.stderr.splitlines() if "warning" in ln]
        assert len(warning) == 1 and str(hole) in warning[0], res.stderr
        assert "row 3: success_rate is nan" in warning[0] and "left out" in warning[0]


# -- 4 ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "setting, needle",
    [
        ("learning_rate=0", "learning_rate must be a positive number, got 0.0"),
        ("learning_rate=nan", "learning_rate must be a positive number, got nan"),
        ("lds_learning_rate=-1e-3", "lds_learning_rate must be a positive number"),
        ("gamma=0", "gamma must be in (0, 1], got 0.0"),
        ("gamma=1.5", "gamma must be in (0, 1], got 1.5"),
        ("gae_lambda=-0.1", "gae_lambda must be in [0, 1], got -0.1"),
        ("gae_lambda=1.01", "gae_lambda must be in [0, 1], got 1.01"),
        ("hidden_sizes=64,0", "hidden_sizes must be one or more positive widths, got [64, 0]"),
        ("hidden_sizes=-4", "positive widths, got [-4]"),
        ("batch_size=999", "below one round of num_envs × episode_length = 1000"),
        ("clip=0", "clip must be a positive number, got 0.0"),
    ],
)
def test_nonsense_settings_are_one_line_before_any_run_directory(tmp_path, setting, needle):
    res = dldsctl(
        "run", "--algo", "dlds", "--task", "reach", "--set", setting, "--results", str(tmp_path)
    )
    one_line_error(res, needle)
    assert not tmp_path.exists() or not any(tmp_path.iterdir())


@pytest.mark.slow
def test_the_same_checks_serve_run_from_and_experiments_yaml(finished, tmp_path):
    one_line_error(tiny_run(tmp_path / "r", "--algo ppo --task reach --seed -1"), "seed")
    run = copy_run(finished, tmp_path / "src")
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    for bad in ({"gamma": 2.0}, {"learning_rate": "fast"}, {"surprise": 1}, {"seed": -3}):
        (run / "config.yaml").write_text(yaml.safe_dump({**cfg, **bad}))
        res = dldsctl("run", "--from", str(run), "--results", str(tmp_path / "r"))
        one_line_error(res, "config.yaml", next(iter(bad)))
    spec = yaml.safe_load((ROOT / "experiments.yaml").read_text())
    spec["figures"]["fig2"]["variants"][0]["overrides"] = {"gae_lambda": 3}
    (tmp_path / "spec.yaml").write_text(yaml.safe_dump(spec))
    res = dldsctl("reproduce", "fig2", "--dry-run", "--spec", str(tmp_path / "spec.yaml"))
    one_line_error(res, "gae_lambda")
    assert not (tmp_path / "r").exists()


@pytest.mark.slow
def test_a_diverging_run_stops_with_a_clear_error_and_a_finite_checkpoint(tmp_path):
    args = ("--algo", "ppo", "--task", "reach", "--steps", "1500", "--results", "r", *TINY)
    res = dldsctl("run", *args, "--set", "learning_rate=1e30", cwd=tmp_path)
    assert res.returncode == 1
    log = next(tmp_path.rglob("error.log")).read_text()
    assert "training diverged at iteration" in log and "non-finite" in log
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()  # MuJoCo never saw a NaN action
    run = next(tmp_path.rglob("error.log")).parent
    assert not (run / "done").exists()
    state = checkpoint.load(run)
    if state is not None:  # only iterations before the divergence were written
        assert all(torch.isfinite(v).all() for v in state["policy"].values())
        assert len(metrics_file.read_metrics_rows(run)) == state["iteration"]


# -- 5 ---------------------------------------------------------------------------------------
def start_run(results: Path, *args: str) -> subprocess.Popen:
    """`dldsctl run` in a session of its own, with Ctrl-C's default meaning restored (a test
    run in the background, as CI may be, inherits SIGINT ignored)."""
    return subprocess.Popen(
        [sys.executable, "-m", "dldsctl", "run", "--results", str(results), *args, *TINY],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


def wait_for_rows(results: Path, runs: int, rows: int = 1, timeout: float = 120) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        found = [metrics_file.read_metrics_rows(p.parent) for p in results.rglob("metrics.csv")]
        if len(found) >= runs and all(len(f) >= rows for f in found):
            return
        time.sleep(0.1)
    raise AssertionError("the runs did not start")


@pytest.mark.slow
@pytest.mark.parametrize("seeds, presses", [(1, 1), (2, 2)])
def test_ctrl_c_leaves_every_run_partial_and_exits_130(tmp_path, seeds, presses):
    proc = start_run(
        tmp_path, "--algo", "ppo", "--task", "reach", "--seeds", str(seeds), "--steps", "5000"
    )
    wait_for_rows(tmp_path, seeds)
    for _ in range(presses):
        proc.send_signal(signal.SIGINT)
        time.sleep(0.2)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "Segmentation" not in err
    assert [ln for ln in err.splitlines() if ln.strip()] == [
        f"stopped: interrupted: {seeds} run(s) left partial; the same command resumes them"
    ]
    runs = sorted(p.parent for p in tmp_path.rglob("config.yaml"))
    assert len(runs) == seeds
    for run in runs:
        assert store.run_state(run) == "partial"
        done = checkpoint.load(run)["iteration"]
        assert done >= 1 and len(metrics_file.rows_to_resume(run, done)) == done


@pytest.mark.slow
def test_kill_stops_the_runs_as_ctrl_c_does(tmp_path):
    """SIGTERM (`kill PID`) reaches the workers at once: the run stops partial, not failed one
    iteration later, and no worker is left writing the store."""
    proc = start_run(tmp_path, "--algo", "ppo", "--task", "reach", "--steps", "5000")
    wait_for_rows(tmp_path, 1)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert [ln for ln in err.splitlines() if ln.strip()] == [
        "stopped: interrupted: 1 run(s) left partial; the same command resumes them"
    ]
    (run,) = (p.parent for p in tmp_path.rglob("config.yaml"))
    assert store.run_state(run) == "partial"  # "running" while a worker held its lock


# -- 6 ---------------------------------------------------------------------------------------
@pytest.mark.slow
def test_a_killed_worker_fails_its_own_run_and_the_others_finish(tmp_path):
    proc = start_run(
        tmp_path, "--algo", "ppo", "--task", "reach", "--seeds", "2", "--steps", "3000"
    )
    wait_for_rows(tmp_path, 2)
    variant = tmp_path / "default" / "reach-v3" / TINY_PPO
    victim = int((variant / ".seed-1.lock").read_text())
    assert victim != proc.pid
    os.kill(victim, signal.SIGKILL)
    out, err = proc.communicate(timeout=180)
    assert proc.returncode == 1, err
    assert (variant / "seed-0" / "done").exists()
    assert len(metrics_file.read_metrics_rows(variant / "seed-0")) == 6
    assert store.run_state(variant / "seed-1") == "failed"
    assert "SIGKILL" in (variant / "seed-1" / "error.log").read_text()


# -- 7 ---------------------------------------------------------------------------------------
@pytest.mark.slow
def test_tracebacks_become_one_line(finished, tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    unwritable = str(blocker / "sub")  # even root cannot make a folder inside a file
    from test_figures import SPEC, write_run

    write_run(tmp_path / "store", "ppo", "reach-v2", 0, [0.5])
    figure_args = ("--results", str(tmp_path / "store"), "--spec", str(SPEC), "--out", unwritable)
    one_line_error(dldsctl("plot", "fig2", *figure_args), "cannot write")
    one_line_error(dldsctl("table", "fig2", *figure_args), "cannot write")
    one_line_error(dldsctl("plot", "lds", str(finished), "--out", unwritable), "cannot write")
    corrupt = copy_run(finished, tmp_path / "corrupt")
    (corrupt / "checkpoint.pt").write_bytes(b"\x00 not a checkpoint")
    for args in (
        ("evaluate", str(corrupt)),
        ("render", str(corrupt)),
        ("plot", "lds", str(corrupt)),
    ):
        one_line_error(dldsctl(*args), "checkpoint.pt", "cannot be read")
    malformed = copy_run(finished, tmp_path / "malformed")
    (malformed / "config.yaml").write_text("algo: [dlds\n")
    res = dldsctl("run", "--from", str(malformed), "--results", str(tmp_path / "out"))
    one_line_error(res, "config.yaml", "malformed YAML")
    assert not (tmp_path / "out").exists()
    cuda = copy_run(finished, tmp_path / "cuda")  # a config of an older, CUDA-capable dldsctl
    cfg = yaml.safe_load((cuda / "config.yaml").read_text())
    (cuda / "config.yaml").write_text(yaml.safe_dump({**cfg, "device": "cuda"}))
    res = dldsctl("run", "--from", str(cuda), "--steps", "500", "--results", str(tmp_path / "out"))
    assert res.returncode == 0, res.stderr  # runs on the CPU: dldsctl is CPU-only now
    assert "device" not in yaml.safe_load(next((tmp_path / "out").rglob("config.yaml")).read_text())
    one_line_error(dldsctl("run", "--device", "cuda"), "No such option: --device")
    one_line_error(dldsctl("run", "--algo", "ppo", "--tsak", "reach"), "No such option: --tsak")
    one_line_error(dldsctl("evaluate"), "Missing argument")


#: Runs the CLI's entry point on argv, then prints its exit code and which heavy libraries
#: it had loaded by then.
_IMPORT_PROBE = """
import sys
from dldsctl.cli import main
sys.argv = ["dldsctl", *sys.argv[1:]]
try:
    main()
except SystemExit as exc:
    heavy = [m for m in ("torch", "mujoco", "matplotlib", "pandas", "scipy") if m in sys.modules]
    print("exit", exc.code, *heavy)
"""


@pytest.mark.slow
def test_a_mistyped_name_is_answered_before_torch_or_matplotlib_load(tmp_path):
    for args in (
        ("run", "--algo", "ppq", "--task", "reach"),
        ("run", "--algo", "ppo", "--task", "reach", "--set", "gama=0.9"),
        ("run", "--algo", "ppo", "--task", "reach", "--steps", "0"),
        ("reproduce", "fgi2"),
        ("plot", "fgi2"),
        ("table", "fgi2"),
        ("status", "fgi2"),
        ("extract", "no-such-demo.npy"),
        ("evaluate", "no-such-run"),
        ("render", "no-such-run"),
    ):
        res = subprocess.run(
            [sys.executable, "-c", _IMPORT_PROBE, *args],
            capture_output=True,
            text=True,
            cwd=tmp_path,
            timeout=120,
        )
        assert res.stdout.splitlines()[-1] == "exit 2", (args, res.stdout, res.stderr)
        assert len(res.stderr.strip().splitlines()) == 1, res.stderr


@pytest.mark.slow
def test_extract_writes_all_three_files_or_none(tmp_path):
    one_dim = tmp_path / "line.npy"
    np.save(one_dim, np.linspace(0.0, 0.3, 40)[:, None] + 0.01 * np.sin(np.arange(40))[:, None])
    res = dldsctl("extract", str(one_dim), "--out", str(tmp_path / "fit1"))
    assert res.returncode == 0, res.stderr
    assert sorted(p.name for p in (tmp_path / "fit1").iterdir()) == [
        "fit.json",
        "fit.npz",
        "fit.png",
    ]
    huge = tmp_path / "huge.npy"
    np.save(huge, np.random.default_rng(0).normal(size=(50, 3)) * 1e200)
    res = dldsctl("extract", str(huge), "--out", str(tmp_path / "fit2"))
    one_line_error(res, "NaN or infinite")
    assert not list(tmp_path.glob("fit2/fit.*"))


# -- 8 ---------------------------------------------------------------------------------------
def test_many_writers_probing_one_results_directory_do_not_collide(tmp_path):
    errors: list[UsageError] = []

    def probe() -> None:
        for _ in range(1000):
            try:
                ensure_writable_dir(tmp_path)
            except UsageError as exc:
                errors.append(exc)

    threads = [threading.Thread(target=probe) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert list(tmp_path.iterdir()) == []  # no probe left behind
