"""Planning a batch of runs: which to make, which are finished, locked or refused, and how
many processes make them."""

from __future__ import annotations

import os
from collections.abc import Iterable

from dldsctl.errors import UsageError
from dldsctl.runs.jobs import Job, Outcome, RunStatus
from dldsctl.storage import config_file, metrics_file, store
from dldsctl.storage.run_directory import RunDirectory


def parallel_runs(jobs: int | None, runs: int) -> int:
    """The processes that make ``runs`` runs: ``--jobs`` when given, else one per run, at most
    the CPU count (at least 1); UsageError for ``--jobs`` below 1."""
    if jobs is not None and jobs < 1:
        raise UsageError(f"--jobs must be at least 1, got {jobs}")
    return jobs if jobs is not None else max(1, min(runs, os.cpu_count() or 1))


def refusal(job: Job) -> str | None:
    """Why a run's directory cannot be resumed as it is (a one-line message), or None.

    Reads the checkpoint as training would (tensors only, never code) and checks that
    metrics.csv holds every row the checkpoint covers, before any run starts.
    """
    d = job.directory
    try:
        store.refuse_linked_run(d)
        if RunDirectory(d).config.exists():
            config_file.read_config(d)
        if os.path.lexists(RunDirectory(d).checkpoint):  # torch loads only to read one
            from dldsctl.runs.stored_run import load_resumable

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
            skipped.append(Outcome(job.name, RunStatus.REFUSED, str(exc)))
            continue
        if RunDirectory(d).done.exists() and RunDirectory(d).config.exists():
            try:
                stored = config_file.read_config(d)
            except UsageError as exc:
                skipped.append(Outcome(job.name, RunStatus.REFUSED, str(exc)))
                continue
            damaged = store.damage(d)
            if damaged:
                fix = f"; move {d} away to make the run again"
                skipped.append(Outcome(job.name, RunStatus.REFUSED, damaged + fix))
                continue
            differ = config_file.differing_keys(stored, job.cfg)
            if differ:
                stale = config_file.stale_message(d, differ)
                skipped.append(Outcome(job.name, RunStatus.REFUSED, stale))
                continue
            if stored.get("total_steps", 0) >= job.settings.total_steps:
                rows = metrics_file.read_metrics_rows(d)
                skipped.append(
                    Outcome(job.name, RunStatus.SKIPPED, "already done", rows[-1] if rows else None)
                )
                continue
        if store.RunLock(d).is_held_elsewhere():
            skipped.append(Outcome(job.name, RunStatus.LOCKED, store.held_message(d)))
            continue
        reason = refusal(job)
        if reason is not None:
            skipped.append(Outcome(job.name, RunStatus.REFUSED, reason))
            continue
        todo.append(job)
    return todo, skipped
