"""The run service that ``run``, ``reproduce`` and the dask backend share: a request becomes
jobs (configs checked, run directories named, demo files placed) and jobs become outcomes on
the chosen backend."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rich.console import Console

from dldsctl.errors import UsageError
from dldsctl.files import ensure_writable_dir, refuse_link, write_atomic
from dldsctl.lfd.demos import check_demo_steps, file_digest, load_demo_set
from dldsctl.runs.jobs import Job, Outcome
from dldsctl.storage import config, config_file, store
from dldsctl.storage.address import RunAddress
from dldsctl.storage.run_directory import RunDirectory
from dldsctl.training.settings import RunSettings

BACKENDS = ("local", "dask")


@dataclass(frozen=True)
class Execution:
    """Where and how a batch of runs is made (``--jobs``, ``--backend``, ``--scheduler``,
    ``--shared-results``, ``--tensorboard``)."""

    jobs: int | None = None
    backend: str = "local"
    scheduler: str | None = None
    shared: bool = False
    tensorboard: bool = False

    def check(self) -> None:
        """One line for an unknown backend, or TensorBoard where it cannot be written."""
        if self.backend not in BACKENDS:
            raise UsageError(f"--backend must be local or dask, got '{self.backend}'")
        if self.tensorboard:
            if self.backend != "local":
                raise UsageError("--tensorboard works with the local backend only")
            from dldsctl.runs.tensorboard import require

            require()


@dataclass(frozen=True)
class RunRequest:
    """What ``dldsctl run`` asks for: an algorithm and task with seeds and ``--set`` pairs, or
    a stored run to re-run (``from_run``); ``demo_file``: demos to start from."""

    algo: str | None = None
    task: str | None = None
    seeds: list[int] = field(default_factory=lambda: [0])
    steps: int | None = None
    pairs: list[str] = field(default_factory=list)
    experiment: str = "default"
    from_run: Path | None = None
    demo_file: Path | None = None

    def configs(self) -> tuple[list[dict[str, Any]], Path | None]:
        """The checked configs, and the demo file their runs start from (or None: read once
        here and checked against the configs' task and episode length)."""
        if self.steps is not None and self.steps <= 0:
            raise UsageError(f"--steps must be positive, got {self.steps}")
        if self.from_run is not None:
            if self.demo_file is not None:
                raise UsageError("--from re-runs a stored run with its own demos; drop --demos")
            if not RunDirectory(self.from_run).config.is_file():
                raise UsageError(f"--from {self.from_run}: no config.yaml there")
            stored = config_file.read_config(self.from_run)
            where = f"{self.from_run / 'config.yaml'}: "
            cfg = config.from_stored(stored, where, self.steps)
            run = RunSettings.of(cfg)
            if not run.demos.demo_file:
                return [cfg], None
            demos = RunDirectory(self.from_run).demos
            if not demos.is_file():
                raise UsageError(f"{demos}: the demos of this run are missing")
            load_demo_set(demos, run.task, run.sampling.episode_length)
            return [cfg], demos
        if self.algo is None or self.task is None:
            raise UsageError("run needs --algo and --task (or --from RUN_DIR)")
        demo_keys = None
        if self.demo_file is not None:
            from dldsctl.env.metaworld import resolve_task

            demos = load_demo_set(self.demo_file, resolve_task(self.task).name, None)
            demo_keys = {"demos": demos.episodes, "demo_file": file_digest(self.demo_file)}
        cfgs = config.resolve_seeds(
            self.algo, self.task, self.seeds, self.steps, self.pairs, self.experiment, demo_keys
        )
        if self.demo_file is not None:
            length = RunSettings.of(cfgs[0]).sampling.episode_length
            check_demo_steps(demos, self.demo_file, length)
        return cfgs, self.demo_file


def jobs_of(
    cfgs: list[dict[str, Any]], results: Path, execution: Execution, demo_file: Path | None
) -> list[Job]:
    """One job per config in the store ``results`` (checked writable), each run directory
    given the demos it starts from."""
    execution.check()
    jobs = [Job(c, RunAddress.of(c).path(results), execution.tensorboard) for c in cfgs]
    if any(job.settings.sampling.video_every for job in jobs):
        if execution.backend != "local":
            raise UsageError("video_every works with the local backend only")
        from dldsctl.storage.render import require_pyav

        require_pyav("video_every")
    ensure_writable_dir(results, "results directory ")
    if demo_file is not None:
        digest = jobs[0].settings.demos.demo_file
        place_demos(demo_file, digest, [job.directory for job in jobs], execution.backend)
    return jobs


def place_demos(source: Path, digest: str, directories: list[Path], backend: str) -> None:
    """Copy a demo file (``RunRequest.configs`` has read and checked it) into every run
    directory as demos.npz, where it is not already; ``digest``: the runs' ``demo_file``."""
    if backend != "local":
        raise UsageError("runs from a demo file (--demos) work with the local backend only")
    if file_digest(source) != digest:
        raise UsageError(f"{source}: not the demos this run names (digest {digest})")
    for directory in directories:  # every target checked before the first is written
        store.refuse_linked_run(directory)
        refuse_link(RunDirectory(directory).demos)
    data = source.read_bytes()
    for directory in directories:
        target = RunDirectory(directory).demos
        if target.is_file() and file_digest(target) == digest:
            continue
        directory.mkdir(parents=True, exist_ok=True)
        write_atomic(target, data)


def make(jobs: list[Job], execution: Execution, console: Console) -> list[Outcome]:
    """Make the runs of ``jobs`` (from ``jobs_of``, which checked the execution) on its
    backend, one progress line per run; the dask backend's client lives for this call only."""
    from dldsctl.runs.display import execute, progress_from_store
    from dldsctl.runs.local import LocalBackend
    from dldsctl.runs.planning import parallel_runs

    if execution.backend == "local":
        return execute(jobs, LocalBackend(parallel_runs(execution.jobs, len(jobs))), console)
    from dldsctl.runs import cluster

    client = cluster.connect(execution.scheduler)
    try:
        workers = len(client.nthreads())
        console.print(f"dask scheduler {client.scheduler.address}: {workers} workers")
        shared = execution.shared
        progress = progress_from_store if shared else cluster.progress_via(client)
        return execute(jobs, cluster.DaskBackend(client, shared=shared), console, progress)
    finally:
        client.close()
