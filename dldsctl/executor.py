"""Executing many runs: skip finished ones, run the rest in parallel, show progress, summarise.

Local runs go through joblib (one process per run). Progress is read back from each run's
metrics.csv, which every run appends and flushes per iteration, so the parent needs no channel
to its workers.
"""

from __future__ import annotations

import threading
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from dldsctl import store


@dataclass
class Job:
    cfg: dict[str, Any]
    directory: Path

    @property
    def name(self) -> str:
        c = self.cfg
        return f"{c['task']}/{c['variant']}/seed-{c['seed']}"


@dataclass
class Outcome:
    name: str
    status: str  # done / skipped / locked / failed
    message: str = ""
    last: dict[str, Any] | None = None
    pid: int | None = None  # the process that ran it


def _same_run(stored: dict[str, Any], cfg: dict[str, Any]) -> bool:
    ignore = {"total_steps", "device", "task_requested"}
    return {k: v for k, v in stored.items() if k not in ignore} == {
        k: v for k, v in cfg.items() if k not in ignore
    }


def _stop_when_orphaned(on_iteration=None):
    """A per-iteration callback that stops the run once the process that started it is gone.

    Worker processes (joblib's) outlive a parent that was killed; without this they would go
    on writing the run store. The check runs after the iteration's checkpoint, so the run
    resumes cleanly later.
    """
    import os

    parent = os.getppid()

    def check(row: dict[str, Any]) -> None:
        if os.getppid() != parent:
            raise RuntimeError("the process that started this run has gone; stopped")
        if on_iteration is not None:
            on_iteration(row)

    return check


def run_job(cfg: dict[str, Any], directory: Path, on_iteration=None) -> Outcome:
    """Run one job in this process: lock, train (or resume), record any failure in error.log."""
    import os

    import torch

    from dldsctl.runner import train

    torch.set_num_threads(1)
    name = Job(cfg, directory).name
    lock = store.RunLock(directory)
    if not lock.acquire():
        return Outcome(name, "locked", "another dldsctl process is writing this run")
    try:
        if (directory / "config.yaml").exists():
            stored = store.read_config(directory)
            if not _same_run(stored, cfg):
                raise RuntimeError(
                    f"{directory} holds a run with a different configuration; "
                    "use another --experiment or --results"
                )
        last = train(cfg, directory, _stop_when_orphaned(on_iteration))
        return Outcome(name, "done", last=last, pid=os.getpid())
    except BaseException as exc:  # noqa: BLE001 - a run's failure must never reach the others
        (directory / "error.log").write_text(traceback.format_exc())
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        return Outcome(name, "failed", f"{type(exc).__name__}: {first}", pid=os.getpid())
    finally:
        lock.release()


def plan(jobs: Iterable[Job]) -> tuple[list[Job], list[Outcome]]:
    """Split jobs into those to run and those already finished or locked."""
    todo, skipped = [], []
    for job in jobs:
        d = job.directory
        if (d / "done").exists() and (d / "config.yaml").exists():
            stored = store.read_config(d)
            if stored.get("total_steps", 0) >= job.cfg["total_steps"] and _same_run(
                stored, job.cfg
            ):
                rows = store.read_metrics_rows(d)
                skipped.append(
                    Outcome(job.name, "skipped", "already done", rows[-1] if rows else None)
                )
                continue
        if store.RunLock(d).is_held_elsewhere():
            skipped.append(
                Outcome(job.name, "locked", "another dldsctl process is writing this run")
            )
            continue
        todo.append(job)
    return todo, skipped


Submit = Callable[[list[Job], Callable[[Outcome], None]], None]


def submit_local(jobs: list[Job], report: Callable[[Outcome], None], n_jobs: int) -> None:
    """Run jobs in joblib worker processes; ``report`` receives each outcome as it completes."""
    from joblib import Parallel, delayed

    if n_jobs == 1:
        for job in jobs:
            report(run_job(job.cfg, job.directory))
        return
    results = Parallel(n_jobs=n_jobs, return_as="generator_unordered")(
        delayed(run_job)(job.cfg, job.directory) for job in jobs
    )
    for outcome in results:
        report(outcome)


def progress_fields(last: dict[str, Any] | None) -> dict[str, Any]:
    """The progress-line fields from a metrics row (or nothing yet)."""
    if not last:
        return {"it": 0, "steps": 0, "success": "-", "sps": "-"}
    return {
        "it": int(last["iteration"]),
        "steps": int(last["env_steps"]),
        "success": f"{float(last['success_rate']):.2f}",
        "sps": f"{float(last['env_steps_per_s']):.0f}",
    }


def progress_from_store(job: Job) -> dict[str, Any] | None:
    """The last metrics row of a job's run directory (runs append and flush every iteration)."""
    rows = store.read_metrics_rows(job.directory)
    return rows[-1] if rows else None


def execute(
    jobs: list[Job],
    submit: Submit,
    console: Console,
    progress_of: Callable[[Job], dict[str, Any] | None] = progress_from_store,
) -> list[Outcome]:
    """Run ``jobs`` through ``submit`` with one progress line per run; returns every outcome."""
    from dldsctl.runner import Schedule

    todo, outcomes = plan(jobs)
    for o in outcomes:
        console.print(f"[dim]{o.name}: {o.message}, skipped[/dim]")
    if not todo:
        return outcomes
    finished: list[Outcome] = []
    error: list[BaseException] = []

    def worker() -> None:
        try:
            submit(todo, finished.append)
        except BaseException as exc:  # noqa: BLE001 - reported below, others kept
            error.append(exc)

    progress = Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("it {task.fields[it]}/{task.fields[total_it]}"),
        TextColumn("{task.fields[steps]:>8} steps"),
        TextColumn("success {task.fields[success]}"),
        TextColumn("{task.fields[sps]} steps/s"),
        TimeElapsedColumn(),
        console=console,
    )
    with progress:
        ids = {}
        for job in todo:
            sched = Schedule.of(job.cfg)
            ids[job.name] = progress.add_task(
                job.name,
                total=sched.iterations,
                total_it=sched.iterations,
                **progress_fields(progress_of(job)),
            )
        thread = threading.Thread(target=worker, daemon=True)
        thread.start()
        while thread.is_alive():
            thread.join(0.5)
            for job in todo:
                fields = progress_fields(progress_of(job))
                progress.update(ids[job.name], completed=fields["it"], **fields)
    done_names = {o.name for o in finished}
    for job in todo:
        if job.name not in done_names:
            reason = f"{type(error[0]).__name__}: {error[0]}" if error else "did not report back"
            finished.append(Outcome(job.name, "failed", reason))
    return outcomes + finished


def summary_table(outcomes: list[Outcome]) -> Table:
    table = Table(title="runs")
    for col in ("run", "status", "iterations", "env steps", "success", "eval success", "note"):
        table.add_column(col)
    style = {"done": "green", "skipped": "dim", "locked": "yellow", "failed": "red"}
    for o in sorted(outcomes, key=lambda o: o.name):
        last = o.last or {}
        table.add_row(
            o.name,
            f"[{style.get(o.status, '')}]{o.status}[/]",
            str(last.get("iteration", "")),
            str(last.get("env_steps", "")),
            _fmt(last.get("success_rate")),
            _fmt(last.get("eval_success_rate")),
            o.message,
        )
    return table


def _fmt(value: Any) -> str:
    if value in (None, ""):
        return ""
    return f"{float(value):.2f}"
