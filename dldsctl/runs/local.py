"""The local backend: every run in a process of its own, dispatched by joblib's threading
backend, so that a run whose process dies fails alone."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
from collections.abc import Callable
from typing import Protocol

from joblib import Parallel, delayed

from dldsctl.errors import UsageError, library_memory_message
from dldsctl.files import write_atomic
from dldsctl.runs.jobs import STOPPED, Job, Outcome, RunStatus
from dldsctl.storage.run_directory import RunDirectory


class Backend(Protocol):
    """Where runs execute: ``submit`` runs them and reports each outcome as it completes;
    ``interrupt`` (called from the main thread on Ctrl-C) makes ``submit`` return soon,
    ``force`` on a second Ctrl-C."""

    def submit(self, jobs: list[Job], report: Callable[[Outcome], None]) -> None: ...

    def interrupt(self, force: bool) -> None: ...


#: The last line a worker process prints: this marker and its Outcome as JSON.
OUTCOME_MARKER = "dldsctl-outcome "


def worker_environment(job: Job) -> dict[str, str] | None:
    """The environment of a run's worker: this process's, with MUJOCO_GL=egl (headless
    offscreen rendering, as ``render`` uses) where the run writes videos and none is set;
    MuJoCo reads it once, when the worker imports it. None: this process's, unchanged."""
    if not job.settings.sampling.video_every or os.environ.get("MUJOCO_GL"):
        return None
    from dldsctl.storage.render import HEADLESS_GL

    return {**os.environ, "MUJOCO_GL": HEADLESS_GL}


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
                return Outcome(job.name, RunStatus.INTERRUPTED, "not started")
            proc = subprocess.Popen(
                [sys.executable, "-m", "dldsctl.runs.worker"],
                env=worker_environment(job),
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
            return Outcome(job.name, RunStatus.INTERRUPTED, STOPPED, pid=proc.pid)
        how = (
            f"its process was killed by {signal.Signals(-proc.returncode).name}"
            if proc.returncode < 0
            else f"its process exited with code {proc.returncode}"
        )
        last = err.strip().splitlines()[-1] if err.strip() else ""
        how = library_memory_message(last) or how  # it could not load torch
        log = RunDirectory(job.directory).error_log
        if job.directory.is_dir():
            with contextlib.suppress(OSError, UsageError):
                write_atomic(log, f"{how} before it reported back\n{err[-20000:]}".encode())
        return Outcome(job.name, RunStatus.FAILED, how, pid=proc.pid)

    def interrupt(self, force: bool) -> None:
        with self.lock:
            self.stopping.set()
            for proc in self.children.values():
                with contextlib.suppress(ProcessLookupError):
                    proc.send_signal(signal.SIGKILL if force else signal.SIGINT)
