"""The dask backend against a real cluster on 127.0.0.1 (a scheduler and 2 workers with nannies)."""

import contextlib
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from helpers import (
    TINY,
    TINY_PPO,
    dldsctl,
    dldsctl_started,
    metrics_without_clock,
    tiny_run,
)
from rich.console import Console

from dldsctl.errors import UsageError
from dldsctl.runs import cluster, display
from dldsctl.runs.jobs import Job
from dldsctl.storage import store
from dldsctl.storage.address import RunAddress
from dldsctl.storage.config import resolve_config

DASK = str(Path(sys.executable).with_name("dask"))
SMALL = {"batch_size": 500, "num_envs": 5, "eval_episodes": 2, "eval_every": 1}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def local_cluster(workers: int = 2):
    """A dask scheduler and ``workers`` worker processes (one thread each) on 127.0.0.1; yields
    the address and the scheduler's process."""
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "start_new_session": True}
    procs = [
        subprocess.Popen(
            [DASK, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
            **quiet,
        )
    ]
    worker = [DASK, "worker", address, "--nworkers", str(workers), "--nthreads", "1"]
    procs.append(subprocess.Popen([*worker, "--no-dashboard", "--host", "127.0.0.1"], **quiet))
    try:
        client = cluster.connect(address, timeout=30)
        client.wait_for_workers(workers, timeout=60)
        client.close()
        yield address, procs[0]
    finally:
        for p in procs[::-1]:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
            p.wait()


@pytest.fixture(scope="module")
def scheduler():
    with local_cluster() as (address, _):
        yield address


def jobs_for(root: Path, seeds, steps=1000, task="reach-v3", **more):
    out = []
    for s in seeds:
        cfg = resolve_config("ppo", task, s, steps, {**SMALL, **more})
        out.append(Job(cfg, RunAddress.of(cfg).path(root)))
    return out


def run_on(address: str, jobs, **kwargs):
    client = cluster.connect(address)
    try:
        return display.execute(
            jobs,
            cluster.DaskBackend(client, **kwargs),
            Console(quiet=True),
            cluster.progress_via(client),
        )
    finally:
        client.close()


@pytest.mark.slow
def test_runs_execute_on_workers_and_fill_the_store_as_a_local_run(scheduler, tmp_path):
    """The same files as local runs make, kept checkpoints included (keep_checkpoints)."""
    keep = "--set keep_checkpoints=1"
    res = tiny_run(tmp_path / "local", f"--algo ppo --task reach-v2 --seeds 2 --steps 1000 {keep}")
    assert res.returncode == 0, res.stderr
    outcomes = run_on(scheduler, jobs_for(tmp_path / "dask", [0, 1], keep_checkpoints=1))
    assert [o.status for o in outcomes] == ["done", "done"]
    assert all(o.pid is not None and o.pid != os.getpid() for o in outcomes)
    for seed in (0, 1):
        rel = Path("default/reach-v3") / TINY_PPO / f"seed-{seed}"
        local, remote = tmp_path / "local" / rel, tmp_path / "dask" / rel
        assert {p.name for p in remote.iterdir()} == {
            "config.yaml",
            "provenance.json",
            "metrics.csv",
            "checkpoint.pt",
            "checkpoints",
            "done",
        }
        assert metrics_without_clock(local / "metrics.csv") == metrics_without_clock(
            remote / "metrics.csv"
        )
        assert store.damage(remote) == ""  # done's digests of the kept ones hold
        for i in (1, 2):
            ours = torch.load(remote / "checkpoints" / f"iteration-{i}.pt", weights_only=True)
            theirs = torch.load(local / "checkpoints" / f"iteration-{i}.pt", weights_only=True)
            assert ours["iteration"] == theirs["iteration"] == i
            assert all(torch.equal(ours["policy"][k], v) for k, v in theirs["policy"].items())


@pytest.mark.slow
def test_the_cli_backend_and_shared_results(scheduler, tmp_path):
    res = dldsctl(
        "run",
        "--algo",
        "dlds",
        "--task",
        "reach-v2",
        "--seed",
        "0",
        "--steps",
        "500",
        "--results",
        str(tmp_path),
        "--backend",
        "dask",
        "--scheduler",
        scheduler,
        "--shared-results",
        *TINY,
    )
    assert res.returncode == 0, res.stderr
    assert "workers" in res.stdout
    (remote,) = [done.parent for done in tmp_path.rglob("done")]
    assert store.damage(remote) == ""  # done's digests hold for the files the worker wrote
    local = tmp_path / "local"
    args = ["--algo", "dlds", "--task", "reach-v2", "--seed", "0", "--steps", "500", *TINY]
    assert dldsctl("run", *args, "--results", str(local)).returncode == 0
    (here,) = [done.parent for done in local.rglob("done")]
    assert here.relative_to(local) == remote.relative_to(tmp_path)  # the same address
    assert metrics_without_clock(here / "metrics.csv") == metrics_without_clock(
        remote / "metrics.csv"
    )  # a run on the cluster is the run this machine makes


@pytest.mark.slow
def test_a_worker_killed_mid_run_still_yields_a_complete_run(scheduler, tmp_path):
    jobs = jobs_for(tmp_path, [5], steps=3000)
    client = cluster.connect(scheduler)
    killed = []

    def progress(job):
        row = cluster.progress_via(client)(job)
        if row and not killed:
            killed.append(row["pid"])
            os.kill(row["pid"], signal.SIGKILL)  # the worker running it dies mid-run
        return row

    try:
        outcomes = display.execute(
            jobs,
            cluster.DaskBackend(client),
            Console(quiet=True),
            progress,
        )
    finally:
        client.close()
    assert killed and outcomes[0].status == "done"
    assert outcomes[0].pid != killed[0]
    rows = metrics_without_clock(jobs[0].directory / "metrics.csv")
    assert [r["iteration"] for r in rows] == [str(i) for i in range(1, 7)]
    assert (jobs[0].directory / "done").exists()


@pytest.mark.slow
def test_a_run_that_always_kills_its_worker_fails_and_the_others_are_kept(scheduler, tmp_path):
    def kill_own_worker_for_seed_9(cfg, files, key):  # nested: pickled by value for the workers
        if cfg["seed"] == 9:
            os.kill(os.getpid(), signal.SIGKILL)
        return cluster.run_remote(cfg, files, key)

    jobs = jobs_for(tmp_path, [0, 9], steps=500)
    start = time.time()
    outcomes = {
        o.name.split("/")[-1]: o for o in run_on(scheduler, jobs, remote=kill_own_worker_for_seed_9)
    }
    assert time.time() - start < 240
    assert outcomes["seed-9"].status == "failed" and "KilledWorker" in outcomes["seed-9"].message
    assert outcomes["seed-0"].status == "done"
    assert (jobs[0].directory / "done").exists()
    assert "KilledWorker" in (jobs[1].directory / "error.log").read_text()
    assert store.run_state(jobs[1].directory) == "failed"


@pytest.mark.slow
def test_a_wrong_address_fails_within_the_timeout(tmp_path):
    start = time.time()
    with pytest.raises(UsageError, match="cannot connect to the dask scheduler at tcp://127.0.0.1"):
        cluster.connect(f"tcp://127.0.0.1:{free_port()}", timeout=2)
    assert time.time() - start < 15
    res = dldsctl(
        "run",
        "--algo",
        "ppo",
        "--task",
        "reach",
        "--backend",
        "dask",
        "--scheduler",
        f"tcp://127.0.0.1:{free_port()}",
        "--steps",
        "500",
        "--results",
        str(tmp_path),
    )
    assert res.returncode == 2 and "cannot connect to the dask scheduler" in res.stderr
    assert not any(tmp_path.rglob("config.yaml"))


def test_the_store_owner_holds_each_runs_lock_while_dask_runs_it(scheduler, tmp_path):
    """A run a local process is writing is refused by the dask backend (no file touched), and
    while a dask run is out on a worker its lock is held on the machine that owns the store,
    so a local `dldsctl run` of the same config is refused in turn."""
    [job] = jobs_for(tmp_path, [0])
    holder = store.RunLock(job.directory)
    assert holder.acquire()
    try:
        [outcome] = run_on(scheduler, [job])
    finally:
        holder.release()
    assert outcome.status == "locked" and f"pid {os.getpid()}" in outcome.message
    assert not (job.directory / "metrics.csv").exists()

    def sees_the_lock(cfg, files, key, directory=str(job.directory), name=job.name):  # on a worker
        from pathlib import Path as P

        from dldsctl.runs.jobs import Outcome as O
        from dldsctl.storage.store import RunLock

        held = RunLock(P(directory)).is_held_elsewhere()
        return O(name, "done", "held" if held else "free"), {}

    [probe] = run_on(scheduler, [job], remote=sees_the_lock)
    assert probe.message == "held"


def _wait_for_writer(directory: Path, proc: subprocess.Popen, timeout: float = 120) -> None:
    """Until the run's lock is held by a process other than this one (``proc`` is writing)."""
    deadline = time.monotonic() + timeout
    while not store.RunLock(directory).is_held_elsewhere():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the first run never took its lock"
        time.sleep(0.2)


@pytest.mark.slow
@pytest.mark.parametrize("first", ["local", "dask"])
def test_a_local_and_a_dask_run_of_one_config_started_together(scheduler, tmp_path, first):
    """Two `dldsctl run` of one config on one store, one local and one on the cluster: the
    second is skipped with a line naming the holder's pid, the first finishes, and the run's
    metrics.csv has each iteration once, the numbers of a run made alone."""
    common = ["run", "--algo", "ppo", "--task", "reach-v2", "--seed", "0", "--steps", "4000"]
    on_dask = ["--backend", "dask", "--scheduler", scheduler]
    backends = {"local": [], "dask": on_dask}
    second = "dask" if first == "local" else "local"
    results = tmp_path / "results"
    [job] = jobs_for(results, [0], steps=4000)
    one = dldsctl_started(*common, *TINY, "--results", str(results), *backends[first])
    _wait_for_writer(job.directory, one)
    other = dldsctl(*common, *TINY, "--results", str(results), *backends[second])
    out, err = one.communicate(timeout=300)
    assert one.returncode == 0, err
    assert other.returncode == 0 and "Traceback" not in other.stderr, other.stderr
    holder = re.search(r"locked .*another dldsctl process \(pid (\d+)\)", other.stdout)
    assert holder, other.stdout
    # a dask run's lock is held by the process that owns the store, a local one's by its worker
    assert first == "local" or int(holder.group(1)) == one.pid
    rows = metrics_without_clock(job.directory / "metrics.csv")
    assert [int(r["iteration"]) for r in rows] == list(range(1, 9))
    alone = tiny_run(tmp_path / "alone", " ".join(common[1:]))
    assert alone.returncode == 0, alone.stderr
    [made_alone] = (tmp_path / "alone").rglob("metrics.csv")
    assert rows == metrics_without_clock(made_alone)


@pytest.mark.slow
@pytest.mark.probe
def test_a_scheduler_lost_mid_run_is_a_failure_not_a_ctrl_c(tmp_path):
    """The scheduler killed while a run is on a worker: the run is reported failed (exit 1,
    the reason in its row and its error.log), not "stopped by Ctrl-C" with exit 0."""
    overrides = {"batch_size": 500, "num_envs": 5, "eval_episodes": 2, "eval_every": 1}
    cfg = resolve_config("ppo", "reach-v3", 0, 50000, overrides)
    job = Job(cfg, RunAddress.of(cfg).path(tmp_path))
    with local_cluster(workers=1) as (address, scheduler_process):
        started = dldsctl_started(
            "run", "--algo", "ppo", "--task", "reach-v3", "--steps", "50000", *TINY,
            "--results", str(tmp_path), "--backend", "dask", "--scheduler", address,
        )  # fmt: skip
        watcher = cluster.connect(address)
        deadline = time.time() + 120
        while cluster.progress_via(watcher)(job) is None and time.time() < deadline:
            time.sleep(0.5)  # until the run has reported its first iteration
        os.killpg(scheduler_process.pid, signal.SIGKILL)
        out, err = started.communicate(timeout=120)
    assert started.returncode == 1, out + err
    assert "scheduler was lost" in out and "Ctrl-C" not in out + err
    assert "Traceback" not in out + err
    assert store.run_state(job.directory) == "failed"
