"""Executing many runs: skip finished ones, run the rest in parallel, show progress, summarise.

Local runs each get a process of their own (``python -m dldsctl.runs.worker``), dispatched by
joblib's threading backend, so that a run whose process dies fails alone. Progress is read
back from each run's metrics.csv, which every run appends and flushes per iteration, so the
parent needs no channel to its workers.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import torch
from joblib import Parallel, delayed
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from dldsctl.errors import Interrupted, UsageError
from dldsctl.files import write_atomic
from dldsctl.runs import store
from dldsctl.runs.address import RunAddress
from dldsctl.runs.stored_run import load_resumable, train_stored
from dldsctl.training.settings import Schedule


@dataclass
class Job:
    cfg: dict[str, Any]
    directory: Path
    tensorboard: bool = False  # also write each metrics row as TensorBoard scalars

    @property
    def name(self) -> str:
        return RunAddress.of(self.cfg).name


@dataclass
class Outcome:
    name: str
    status: str  # done / skipped / locked / refused / failed / interrupted
    message: str = ""
    last: dict[str, Any] | None = None
    pid: int | None = None  # the process that ran it


def _same_run(stored: dict[str, Any], cfg: dict[str, Any]) -> bool:
    return not store.differing_keys(stored, cfg)


def _stop_when_orphaned(on_iteration=None):
    """A per-iteration callback that stops the run once the process that started it is gone.

    Worker processes outlive a parent that was killed; without this they would go on writing
    the run store. The check runs after the iteration's checkpoint, so the run
    resumes cleanly later.
    """
    parent = os.getppid()

    def check(row: dict[str, Any]) -> None:
        if os.getppid() != parent:
            raise RuntimeError("the process that started this run has gone; stopped")
        if on_iteration is not None:
            on_iteration(row)

    return check


def run_job(
    cfg: dict[str, Any],
    directory: Path,
    on_iteration: Callable[[dict[str, Any]], None] | None = None,
    tensorboard: bool = False,
) -> Outcome:
    """Run one job in this process: lock, train (or resume), record any failure in error.log.

    Ctrl-C (KeyboardInterrupt) leaves the run partial, not failed: the iteration in progress is
    dropped and the run resumes from its last checkpoint. ``tensorboard``: each iteration's
    row also goes to ``<run>/tensorboard/`` (``runs/tensorboard.py``).
    """
    torch.set_num_threads(1)
    name = Job(cfg, directory).name
    try:
        store.refuse_linked_run(directory)
        lock = store.RunLock(directory)
        locked = lock.acquire()
    except UsageError as exc:
        return Outcome(name, "refused", str(exc))
    if not locked:
        return Outcome(name, "locked", store.held_message(directory))
    try:
        if (directory / "config.yaml").exists():
            stored = store.read_config(directory)
            if not _same_run(stored, cfg):
                raise RuntimeError(
                    f"{directory} holds a run with a different configuration; "
                    "use another --experiment or --results"
                )
        report = _stop_when_orphaned(on_iteration)
        with contextlib.ExitStack() as stack:
            if tensorboard:
                from dldsctl.runs.tensorboard import ScalarLog

                log = ScalarLog(directory)
                stack.callback(log.close)
                report = _also(report, log.write)
            last = train_stored(cfg, directory, report)
        return Outcome(name, "done", last=last, pid=os.getpid())
    except KeyboardInterrupt:
        return Outcome(name, "interrupted", "stopped by Ctrl-C; resumes", pid=os.getpid())
    except UsageError as exc:  # the run's files or inputs cannot be used: left as they are
        return Outcome(name, "refused", str(exc).splitlines()[0], pid=os.getpid())
    except BaseException as exc:  # noqa: BLE001 - a run's failure must never reach the others
        with contextlib.suppress(OSError, UsageError):
            write_atomic(directory / "error.log", traceback.format_exc().encode())
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        return Outcome(name, "failed", f"{type(exc).__name__}: {first}", pid=os.getpid())
    finally:
        lock.release()


def _also(
    first: Callable[[dict[str, Any]], None], then: Callable[[dict[str, Any]], None]
) -> Callable[[dict[str, Any]], None]:
    def both(row: dict[str, Any]) -> None:
        first(row)
        then(row)

    return both


def refusal(job: Job) -> str | None:
    """Why a run's directory cannot be resumed as it is (a one-line message), or None.

    Reads the checkpoint as training would (tensors only, never code) and checks that
    metrics.csv holds every row the checkpoint covers, before any run starts.
    """
    d = job.directory
    try:
        store.refuse_linked_run(d)
        if (d / "config.yaml").exists():
            store.read_config(d)
        load_resumable(d, job.cfg)
    except UsageError as exc:
        return str(exc)
    return None


def plan(jobs: Iterable[Job]) -> tuple[list[Job], list[Outcome]]:
    """Split jobs into those to run and those already finished, locked or refused."""
    todo, skipped = [], []
    for job in jobs:
        d = job.directory
        try:
            store.refuse_linked_run(d)
        except UsageError as exc:
            skipped.append(Outcome(job.name, "refused", str(exc)))
            continue
        if (d / "done").exists() and (d / "config.yaml").exists():
            try:
                stored = store.read_config(d)
            except UsageError as exc:
                skipped.append(Outcome(job.name, "refused", str(exc)))
                continue
            damaged = store.damage(d)
            if damaged:
                fix = f"; move {d} away to make the run again"
                skipped.append(Outcome(job.name, "refused", damaged + fix))
                continue
            differ = store.differing_keys(stored, job.cfg)
            if differ:
                skipped.append(Outcome(job.name, "refused", store.stale_message(d, differ)))
                continue
            if stored.get("total_steps", 0) >= job.cfg["total_steps"]:
                rows = store.read_metrics_rows(d)
                skipped.append(
                    Outcome(job.name, "skipped", "already done", rows[-1] if rows else None)
                )
                continue
        if store.RunLock(d).is_held_elsewhere():
            skipped.append(Outcome(job.name, "locked", store.held_message(d)))
            continue
        reason = refusal(job)
        if reason is not None:
            skipped.append(Outcome(job.name, "refused", reason))
            continue
        todo.append(job)
    return todo, skipped


class Backend(Protocol):
    """Where runs execute: ``submit`` runs them and reports each outcome as it completes;
    ``interrupt`` (called from the main thread on Ctrl-C) makes ``submit`` return soon,
    ``force`` on a second Ctrl-C."""

    def submit(self, jobs: list[Job], report: Callable[[Outcome], None]) -> None: ...

    def interrupt(self, force: bool) -> None: ...


#: The last line a worker process prints: this marker and its Outcome as JSON.
OUTCOME_MARKER = "dldsctl-outcome "


class LocalBackend:
    """Every run in a process of its own (``python -m dldsctl.runs.worker``), at most ``n_jobs`` at
    once, dispatched by joblib's threading backend.

    A run whose process dies (a segfault, SIGKILL, out of memory) fails alone: the others go
    on. Worker processes run in their own session, so Ctrl-C reaches them once, forwarded by
    ``interrupt``.
    """

    def __init__(self, n_jobs: int) -> None:
        self.n_jobs = n_jobs
        self.stopping = threading.Event()
        self.lock = threading.Lock()
        self.children: dict[str, subprocess.Popen] = {}

    def submit(self, jobs: list[Job], report: Callable[[Outcome], None]) -> None:
        outcomes = Parallel(
            n_jobs=self.n_jobs, backend="threading", return_as="generator_unordered"
        )(delayed(self.run_in_process)(job) for job in jobs)
        for outcome in outcomes:
            report(outcome)

    def run_in_process(self, job: Job) -> Outcome:
        with self.lock:
            if self.stopping.is_set():
                return Outcome(job.name, "interrupted", "not started")
            proc = subprocess.Popen(
                [sys.executable, "-m", "dldsctl.runs.worker"],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                start_new_session=True,
            )
            self.children[job.name] = proc
        request = json.dumps(
            {"cfg": job.cfg, "directory": str(job.directory), "tensorboard": job.tensorboard}
        )
        out, err = proc.communicate(request)
        with self.lock:
            del self.children[job.name]
        for line in reversed(out.splitlines()):
            if line.startswith(OUTCOME_MARKER):
                return Outcome(**json.loads(line[len(OUTCOME_MARKER) :]))
        if self.stopping.is_set():
            return Outcome(job.name, "interrupted", "stopped by Ctrl-C; resumes", pid=proc.pid)
        how = (
            f"its process was killed by {signal.Signals(-proc.returncode).name}"
            if proc.returncode < 0
            else f"its process exited with code {proc.returncode}"
        )
        log = job.directory / "error.log"
        if job.directory.is_dir():
            with contextlib.suppress(OSError, UsageError):
                write_atomic(log, f"{how} before it reported back\n{err[-20000:]}".encode())
        return Outcome(job.name, "failed", how, pid=proc.pid)

    def interrupt(self, force: bool) -> None:
        with self.lock:
            self.stopping.set()
            for proc in self.children.values():
                with contextlib.suppress(ProcessLookupError):
                    proc.send_signal(signal.SIGKILL if force else signal.SIGINT)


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
    backend: Backend,
    console: Console,
    progress_of: Callable[[Job], dict[str, Any] | None] = progress_from_store,
) -> list[Outcome]:
    """Run ``jobs`` on ``backend`` with one progress line per run; returns every outcome.

    Ctrl-C stops every run at a clean point (a second Ctrl-C at once) and raises Interrupted.
    """
    todo, outcomes = plan(jobs)
    for o in outcomes:
        if o.status != "refused":
            console.print(f"[dim]{o.name}: {o.message}, skipped[/dim]")
    if not todo:
        return outcomes
    finished: list[Outcome] = []
    error: list[BaseException] = []

    def record(outcome: Outcome) -> None:
        """Keep an outcome and say it at once: a line above the progress bars, and the only
        news a log file gets while the runs go on (bars are drawn on terminals only)."""
        finished.append(outcome)
        console.print(outcome_line(outcome), highlight=False)

    def worker() -> None:
        try:
            backend.submit(todo, record)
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
        try:
            while thread.is_alive():
                thread.join(0.5)
                for job in todo:
                    fields = progress_fields(progress_of(job))
                    progress.update(ids[job.name], completed=fields["it"], **fields)
        except KeyboardInterrupt:
            _stop(backend, thread)
            interrupted = True
        else:
            interrupted = False
    done_names = {o.name for o in finished}
    for job in todo:
        if job.name not in done_names:
            reason = f"{type(error[0]).__name__}: {error[0]}" if error else "did not report back"
            finished.append(Outcome(job.name, "interrupted" if interrupted else "failed", reason))
    if interrupted:
        raise Interrupted(outcomes + finished)
    return outcomes + finished


def _stop(backend: Backend, thread: threading.Thread) -> None:
    """After Ctrl-C: ask every run to stop and wait for them; a second Ctrl-C forces it.
    Once they have stopped, further Ctrl-C is ignored while the command reports and exits."""
    backend.interrupt(force=False)
    while thread.is_alive():
        try:
            thread.join(0.2)
        except KeyboardInterrupt:
            backend.interrupt(force=True)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def outcome_line(o: Outcome) -> str:
    """One line for a run that has finished, failed or stopped, e.g. for a log file."""
    last = o.last or {}
    facts = [o.status]
    if last:
        facts.append(f"{last.get('iteration')} iterations, {last.get('env_steps')} env steps")
        facts.append(f"success {_fmt(last.get('success_rate'))}")
        if last.get("eval_success_rate") not in (None, ""):
            facts.append(f"eval success {_fmt(last.get('eval_success_rate'))}")
    if o.message:
        facts.append(o.message)
    return f"{o.name}: {', '.join(facts)}"


def summary_table(outcomes: list[Outcome]) -> Table:
    table = Table(title="runs")
    for col in ("run", "status", "iterations", "env steps", "success", "eval success", "note"):
        table.add_column(col)
    style = {
        "done": "green",
        "skipped": "dim",
        "locked": "yellow",
        "failed": "red",
        "refused": "red",
        "interrupted": "yellow",
    }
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
