"""Making a batch of runs on a backend with one progress line per run, and the lines and
table that report what came of them. Progress is read back from each run's metrics.csv,
which every run appends and flushes per iteration, so the parent needs no channel to its
workers."""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from dldsctl.errors import Interrupted
from dldsctl.runs.jobs import Job, Outcome, RunStatus
from dldsctl.runs.local import Backend
from dldsctl.runs.planning import plan
from dldsctl.storage import metrics_file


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
    rows = metrics_file.read_metrics_rows(job.directory)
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
        if o.status != RunStatus.REFUSED:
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
            sched = job.settings.schedule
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
            finished.append(
                Outcome(
                    job.name, RunStatus.INTERRUPTED if interrupted else RunStatus.FAILED, reason
                )
            )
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
        RunStatus.DONE: "green",
        RunStatus.SKIPPED: "dim",
        RunStatus.LOCKED: "yellow",
        RunStatus.FAILED: "red",
        RunStatus.REFUSED: "red",
        RunStatus.INTERRUPTED: "yellow",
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
