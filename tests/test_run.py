"""`dldsctl run` end to end on the real Metaworld with tiny budgets."""

import os
import shutil
import signal
import subprocess
import sys
import time

import pytest
import yaml
from helpers import TINY, TINY_PPO, dldsctl, metrics_without_clock, tiny_run

from dldsctl.storage.metrics_row import header as metrics_header
from dldsctl.storage.store import RunLock


@pytest.mark.slow
def test_run_writes_the_run_store_and_skips_when_done(tmp_path):
    res = tiny_run(tmp_path, "--algo ppo --task reach-v2 --seeds 2 --steps 1000")
    assert res.returncode == 0, res.stderr
    assert "alias" in res.stdout
    variant = TINY_PPO
    for seed in (0, 1):
        d = tmp_path / "default" / "reach-v3" / variant / f"seed-{seed}"
        assert {"config.yaml", "metrics.csv", "checkpoint.pt", "done"} <= {
            p.name for p in d.iterdir()
        }
        cfg = yaml.safe_load((d / "config.yaml").read_text())
        assert cfg["task"] == "reach-v3" and cfg["task_requested"] == "reach-v2"
        assert cfg["seed"] == seed and cfg["batch_size"] == 500 and cfg["gamma"] == 0.99
        header = (d / "metrics.csv").read_text().splitlines()[0].split(",")
        assert header == metrics_header()
        rows = metrics_without_clock(d / "metrics.csv")
        assert [r["iteration"] for r in rows] == ["1", "2"]
        assert [r["env_steps"] for r in rows] == ["500", "1000"]
        assert [r["episodes"] for r in rows] == ["5", "10"]
        assert all(r["eval_success_rate"] != "" for r in rows)
    again = tiny_run(tmp_path, "--algo ppo --task reach-v2 --seeds 2 --steps 1000")
    assert again.returncode == 0
    assert again.stdout.count("already done, skipped") == 2


@pytest.mark.slow
@pytest.mark.slow
def test_a_long_eager_run_is_told_of_the_compiled_step_when_it_starts(tmp_path):
    """25 iterations (TINY's 500-step batches) are where compile=true pays: the command says
    so as it starts the run; once the run is finished, the same command has nothing to start
    and says nothing of it."""
    first = tiny_run(tmp_path, "--algo ppo --task reach-v2 --steps 12500")
    assert first.returncode == 0, first.stderr
    said = " ".join(first.stdout.split())
    assert "this run is eager and 25 iterations or longer: --set compile=true" in said
    again = tiny_run(tmp_path, "--algo ppo --task reach-v2 --steps 12500")
    assert again.returncode == 0, again.stderr
    assert "compile=true" not in again.stdout


def test_same_config_and_seed_give_identical_metrics_in_two_processes(tmp_path):
    for name in ("a", "b"):
        res = dldsctl(
            "run",
            "--algo",
            "ppo-multi",
            "--task",
            "push",
            "--seed",
            "3",
            "--steps",
            "1000",
            "--results",
            str(tmp_path / name),
            *TINY,
        )
        assert res.returncode == 0, res.stderr
    a, b = (next((tmp_path / n).rglob("metrics.csv")) for n in ("a", "b"))
    assert metrics_without_clock(a) == metrics_without_clock(b)
    assert len(metrics_without_clock(a)) == 2


@pytest.mark.slow
def test_a_killed_run_resumes_to_the_identical_csv(tmp_path):
    args = ["run", "--algo", "ppo", "--task", "reach", "--seed", "0", "--steps", "2500", *TINY]
    ref = dldsctl(*args, "--results", str(tmp_path / "ref"))
    assert ref.returncode == 0, ref.stderr
    proc = subprocess.Popen(
        [sys.executable, "-m", "dldsctl", *args, "--results", str(tmp_path / "cut")],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    deadline = time.time() + 120
    csv_path = None
    while time.time() < deadline:
        found = list((tmp_path / "cut").rglob("metrics.csv"))
        if found and len(found[0].read_text().splitlines()) >= 3:  # header + 2 iterations
            csv_path = found[0]
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert csv_path is not None and not (csv_path.parent / "done").exists()
    resumed = dldsctl(*args, "--results", str(tmp_path / "cut"))
    assert resumed.returncode == 0, resumed.stderr
    reference = next((tmp_path / "ref").rglob("metrics.csv"))
    assert metrics_without_clock(csv_path) == metrics_without_clock(reference)
    assert len(metrics_without_clock(csv_path)) == 5


@pytest.mark.slow
def test_a_run_with_a_damaged_checkpoint_is_refused_and_the_others_run(tmp_path):
    variant = TINY_PPO
    broken = tmp_path / "default" / "reach-v3" / variant / "seed-1"
    broken.mkdir(parents=True)
    (broken / "checkpoint.pt").write_bytes(b"not a checkpoint")  # a corrupted checkpoint
    res = tiny_run(tmp_path, "--algo ppo --task reach-v2 --seeds 2 --steps 500")
    assert res.returncode == 2
    assert "refused" in res.stdout
    errors = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(errors) == 1 and "seed-1/checkpoint.pt: cannot be read" in errors[0]
    assert sorted(p.name for p in broken.iterdir()) == ["checkpoint.pt"]  # left as it was
    assert (broken.parent / "seed-0" / "done").exists()


@pytest.mark.slow
@pytest.mark.parametrize("deleted", [False, True])
def test_a_locked_run_is_skipped(tmp_path, deleted):
    d = tmp_path / "default" / "reach-v3" / TINY_PPO / "seed-0"
    d.mkdir(parents=True)
    lock = RunLock(d)
    assert lock.acquire()
    try:
        if deleted:  # a user cleans up while the run still writes: still locked
            shutil.rmtree(d)
        res = tiny_run(tmp_path, "--algo ppo --task reach-v2 --steps 500")
    finally:
        lock.release()
    assert res.returncode == 0
    assert "another dldsctl process" in res.stdout
    assert not (d / "metrics.csv").exists()


@pytest.mark.slow
def test_from_reruns_a_stored_config_exactly(tmp_path):
    res = dldsctl(
        "run",
        "--algo",
        "dlds",
        "--task",
        "reach",
        "--seed",
        "1",
        "--steps",
        "500",
        "--results",
        str(tmp_path / "a"),
        *TINY,
    )
    assert res.returncode == 0, res.stderr
    src = next((tmp_path / "a").rglob("config.yaml")).parent
    res = dldsctl("run", "--from", str(src), "--results", str(tmp_path / "b"))
    assert res.returncode == 0, res.stderr
    copy = next((tmp_path / "b").rglob("metrics.csv"))
    assert metrics_without_clock(copy) == metrics_without_clock(src / "metrics.csv")


def test_a_config_stored_before_the_credit_or_exploration_key_reads_as_then(tmp_path):
    from dldsctl.storage.config import resolve_config
    from dldsctl.storage.config_file import read_config, write_config

    cfg = resolve_config("dlds", "reach-v3", 0, 1000, {"credit": "step"})
    write_config(tmp_path, cfg)
    assert read_config(tmp_path)["credit"] == "step"
    write_config(tmp_path, {k: v for k, v in cfg.items() if k != "credit"})
    assert read_config(tmp_path)["credit"] == "decision"
    # exploration came later still: such dlds runs explored independently; ppo never takes it
    write_config(tmp_path, {k: v for k, v in cfg.items() if k != "exploration"})
    assert read_config(tmp_path)["exploration"] == "independent"
    write_config(tmp_path, resolve_config("ppo", "reach-v3", 0, 1000, {}))
    assert "exploration" not in read_config(tmp_path)


@pytest.mark.slow
def test_bad_input_is_one_line_exit_2(tmp_path):
    cases = [
        (["--algo", "ppo", "--task", "reech-v2"], "unknown task 'reech-v2' (did you mean reach-v3"),
        (["--algo", "ppq", "--task", "reach-v2"], "unknown algorithm 'ppq' (did you mean ppo?)"),
        (
            ["--algo", "ppo", "--task", "reach-v2", "--set", "gama=0.9"],
            "unknown key 'gama'; valid keys: ",
        ),
        (
            ["--algo", "ppo", "--task", "reach-v2", "--set", "gamma=abc"],
            "--set gamma=abc: expected float",
        ),
        (
            ["--algo", "ppo", "--task", "reach-v2", "--set", "units=3"],
            "units: option does not apply to algorithm 'ppo'",
        ),
        (
            ["--algo", "dlds", "--task", "reach-v2", "--set", "units=0"],
            "units must be between 1 and the episode length 100",
        ),
        (
            ["--algo", "dlds", "--task", "reach-v2", "--set", "rollout=101"],
            "rollout must be between 1 and the episode length 100",
        ),
        (
            ["--algo", "dlds", "--task", "reach-v2", "--set", "dt=0"],
            "dt must be a positive number, got 0.0",
        ),
        (
            ["--algo", "dlds", "--task", "reach-v2", "--set", "credit=episode"],
            "credit must be one of decision, step, got episode",
        ),
        (
            ["--algo", "ndp", "--task", "reach-v2", "--set", "exploration=pink"],
            "must be one of independent, coherent, got pink",
        ),
        (
            ["--algo", "ppo", "--task", "reach-v2", "--set", "exploration=coherent"],
            "exploration: option does not apply",
        ),
        (
            ["--algo", "ppo", "--task", "reach-v2", "--steps", "0"],
            "--steps must be positive, got 0",
        ),
        (
            ["--algo", "ppo", "--task", "reach-v2", "--seeds", "0"],
            "--seeds must be at least 1, got 0",
        ),
        (
            ["--algo", "ppo", "--task", "reach-v2", "--backend", "slurm"],
            "'slurm' is not one of 'local', 'dask'",
        ),
        (["--algo", "ppo", "--task", "reach-v2", "--results", "/proc/nope"], "cannot write"),
    ]
    for args, message in cases:
        res = (
            dldsctl("run", *args, "--results", str(tmp_path))
            if "--results" not in args
            else dldsctl("run", *args)
        )
        assert res.returncode == 2, (args, res.stdout, res.stderr)
        assert message in res.stderr, (args, res.stderr)
        assert "Traceback" not in res.stderr
        assert len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert not any(tmp_path.rglob("config.yaml"))


@pytest.mark.slow
def test_workers_stop_when_the_run_command_is_killed(tmp_path):
    args = ["run", "--algo", "ppo", "--task", "reach", "--seeds", "2", "--steps", "50000", *TINY]
    proc = subprocess.Popen(
        [sys.executable, "-m", "dldsctl", *args, "--results", str(tmp_path)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.time() + 120
    while time.time() < deadline and len(list(tmp_path.rglob("metrics.csv"))) < 2:
        time.sleep(0.1)
    workers = [int(p.read_text()) for p in tmp_path.rglob(".seed-*.lock")]
    assert len(workers) == 2 and proc.pid not in workers
    proc.kill()  # only the parent: its worker processes are orphaned
    proc.wait()
    deadline = time.time() + 60  # an orphan notices at the end of its current iteration
    while time.time() < deadline and any(_alive(pid) for pid in workers):
        time.sleep(0.2)
    assert not any(_alive(pid) for pid in workers)
    logs = sorted(tmp_path.rglob("error.log"))
    assert len(logs) == 2 and all("has gone" in log.read_text() for log in logs)
    assert not list(tmp_path.rglob("done"))


def _alive(pid: int) -> bool:
    """Whether process ``pid`` still runs (a zombie, reaped by nobody yet, does not)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ")[-1][0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.slow
def test_extending_a_finished_run_equals_running_the_larger_budget(tmp_path):
    # evaluated every 2 iterations: the 1-iteration run evaluates at its last iteration, the
    # 3-iteration run does not evaluate there, so the extension must drop that evaluation
    def run(results, steps):
        return dldsctl(
            "run", "--algo", "ppo", "--task", "reach-v2", "--steps", steps,
            "--results", str(results), *TINY, "--set", "eval_every=2",
        )  # fmt: skip

    assert run(tmp_path / "a", "500").returncode == 0
    res = run(tmp_path / "a", "1500")
    assert res.returncode == 0, res.stderr
    assert run(tmp_path / "b", "1500").returncode == 0
    extended = metrics_without_clock(next((tmp_path / "a").rglob("metrics.csv")))
    direct = metrics_without_clock(next((tmp_path / "b").rglob("metrics.csv")))
    assert [r["eval_success_rate"] != "" for r in direct] == [False, True, True]
    assert extended == direct


@pytest.mark.slow
def test_minibatch_size_is_the_minibatch_count_it_implies(tmp_path):
    """500 samples an iteration: minibatches of 50 are 10 minibatches, not the default 32."""
    runs = {
        "size": ["--set", "minibatch_size=50"],
        "count": ["--set", "minibatches=10"],
        "default": [],
    }
    for name, extra in runs.items():
        res = dldsctl(
            "run",
            *["--algo", "ppo", "--task", "reach", "--steps", "500", "--results"],
            str(tmp_path / name),
            *TINY,
            *extra,
        )
        assert res.returncode == 0, res.stderr
    size, count, default = (
        metrics_without_clock(next((tmp_path / n).rglob("metrics.csv"))) for n in runs
    )
    assert next((tmp_path / "size").rglob("metrics.csv")).parent.parent.name.endswith(
        "minibatch_size=50_num_envs=5"
    )
    assert size == count
    assert size != default
