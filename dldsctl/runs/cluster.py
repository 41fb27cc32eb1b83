"""The dask.distributed backend: each run is one future on a cluster the user already runs.

dldsctl builds the ``distributed.Client`` itself, submits every run with
``client.submit(fn, …, pure=False, key=<run id>)`` and consumes ``as_completed``; plain futures
report a worker killed by its task (``KilledWorker``) or a task that cannot be deserialised at
once, where joblib's dask backend would wait forever.

Results come back to the client as the run's files (default) and are written into the local
run store, or, with ``shared=True``, workers write straight into a results path every node
mounts. Runs are idempotent: dask re-runs the task of a worker that died, and a run is a pure
function of its config (and of the checkpoint it resumes from).

``distributed`` is imported inside the functions that use it: only ``--backend dask`` needs it,
and it takes a second to load.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from dldsctl.errors import UsageError
from dldsctl.files import refuse_link, write_atomic
from dldsctl.runs.executor import run_job
from dldsctl.runs.jobs import STOPPED, Job, Outcome, RunStatus
from dldsctl.storage.address import RunAddress
from dldsctl.storage.kept_checkpoints import is_kept_name, kept_names
from dldsctl.storage.run_directory import RunDirectory
from dldsctl.storage.store import RunLock, held_message

#: The files a run returns to the client, ``done`` last so that it is written last.
CONNECT_TIMEOUT = 10.0
ENV_SCHEDULER = "DLDSCTL_SCHEDULER"
#: A run whose future the client cancelled on its own: the connection to the scheduler was lost.
LOST_SCHEDULER = (
    "the dask scheduler was lost before this run came back; the same command, on a running "
    "cluster, resumes it from its last checkpoint"
)


def run_id(job: Job) -> str:
    return f"dldsctl:{RunAddress.of(job.cfg).key}"


def connect(address: str | None, timeout: float = CONNECT_TIMEOUT):
    """A Client for ``address`` (or $DLDSCTL_SCHEDULER); UsageError if none answers in time."""
    address = address or os.environ.get(ENV_SCHEDULER)
    if not address:
        raise UsageError(f"--backend dask needs --scheduler tcp://HOST:PORT (or ${ENV_SCHEDULER})")
    try:
        from distributed import Client
    except ImportError:  # pragma: no cover - a dependency of dldsctl
        raise UsageError("--backend dask needs the 'distributed' package") from None
    try:
        return Client(address, timeout=f"{timeout}s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise UsageError(
            f"cannot connect to the dask scheduler at {address} within {timeout:g} s "
            f"({type(exc).__name__})"
        ) from None
    except Exception as exc:  # noqa: BLE001 - a service that speaks another protocol
        raise UsageError(
            f"{address} does not answer as a dask scheduler ({type(exc).__name__})"
        ) from None


def _publish(key: str) -> Callable[[dict[str, Any]], None]:
    """A per-iteration callback that shares the last metrics row through a dask Variable."""
    from distributed import Variable, get_client

    var = Variable(f"progress-{key}", client=get_client())

    def on_iteration(row: dict[str, Any]) -> None:
        var.set({**row, "pid": os.getpid()})

    return on_iteration


def run_remote(
    cfg: dict[str, Any], files: dict[str, bytes], key: str
) -> tuple[Outcome, dict[str, bytes]]:
    """On a worker: resume from ``files`` in a scratch directory, return the run's files."""
    scratch = Path(tempfile.mkdtemp(prefix="dldsctl-"))
    try:
        directory = scratch / "run"
        directory.mkdir()
        for name, data in files.items():
            (directory / name).parent.mkdir(exist_ok=True)  # checkpoints/ of kept ones
            (directory / name).write_bytes(data)
        outcome = run_job(cfg, directory, _publish(key))
        out = {
            n: (directory / n).read_bytes()
            for n in [*kept_names(directory), *RunDirectory.RETURNED]
            if (directory / n).exists()
        }
        return outcome, out
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def run_shared(cfg: dict[str, Any], directory: str, key: str) -> tuple[Outcome, dict[str, bytes]]:
    """On a worker: run straight into a results directory that every node mounts."""
    return run_job(cfg, Path(directory), _publish(key)), {}


def write_back(directory: Path, files: dict[str, bytes]) -> None:
    """Install a run's returned files into the local run store (atomic, the kept checkpoints
    first, ``done`` last); a kept checkpoint the worker dropped goes here too."""
    directory.mkdir(parents=True, exist_ok=True)
    for name in kept_names(directory):
        if name not in files:
            (directory / name).unlink()
    returned_kept = [n for n in files if is_kept_name(n)]
    if returned_kept:
        refuse_link(RunDirectory(directory).kept)
        RunDirectory(directory).kept.mkdir(exist_ok=True)
    for name in returned_kept:
        write_atomic(directory / name, files[name])
    for name in RunDirectory.RETURNED:
        if name in files:
            write_atomic(directory / name, files[name])
        elif name in (RunDirectory.ERROR_LOG, RunDirectory.DONE):
            (directory / name).unlink(missing_ok=True)


def record_failure(directory: Path, message: str) -> None:
    """A run the cluster lost (its worker killed, its task unreadable) gets an error.log in the
    store, as a local run's failure does, so that `status` shows it failed and why; the rest
    of the run's files are left as they were (it resumes from them)."""
    text = f"{message}\nthe dask task of this run failed; the workers' logs say more\n"
    with contextlib.suppress(OSError, UsageError):
        directory.mkdir(parents=True, exist_ok=True)
        write_atomic(RunDirectory(directory).error_log, text.encode())


class DaskBackend:
    """Runs as futures on a dask.distributed cluster (``submit_dask``); Ctrl-C cancels them.

    ``remote`` replaces the function that runs on the worker (tests use it to misbehave).
    """

    def __init__(self, client, shared: bool = False, remote: Callable | None = None) -> None:
        self.client, self.shared, self.remote = client, shared, remote
        self.futures: list = []
        self.stopping = False

    def submit(self, jobs: list[Job], report: Callable[[Outcome], None]) -> None:
        submit_dask(
            jobs,
            report,
            self.client,
            self.shared,
            self.remote,
            self.futures,
            lambda: self.stopping,
        )

    def interrupt(self, force: bool) -> None:
        self.stopping = True
        self.client.cancel(list(self.futures), force=True)


def submit_dask(
    jobs: list[Job],
    report: Callable[[Outcome], None],
    client,
    shared: bool = False,
    remote: Callable | None = None,
    submitted: list | None = None,
    stopping: Callable[[], bool] = lambda: False,
) -> None:
    """Submit every job as a future and report outcomes as they complete.

    Without ``shared``, this process (the one that owns the store) holds each run's lock from
    before its files are read until its returned files are written back, so that a local run
    or a second dask run of the same config is refused; with ``shared`` the workers take it
    where the store is mounted. ``submitted`` receives the futures as they are made (so that
    they can be cancelled). A future cancelled while ``stopping()`` is False was cancelled by
    the client itself, which does so when it loses the scheduler: that run failed.
    """
    from distributed import Variable, as_completed

    futures = {}
    locks: dict[str, RunLock] = {}
    try:
        for job in jobs:
            if not shared:
                lock = RunLock(job.directory)
                if not lock.acquire():
                    report(Outcome(job.name, RunStatus.LOCKED, held_message(job.directory)))
                    continue
                locks[job.name] = lock
            key = run_id(job)
            Variable(f"progress-{key}", client=client).set(None)  # no stale progress
            fut = _submit_one(client, job, key, shared, remote)
            futures[fut] = job
            if submitted is not None:
                submitted.append(fut)
        for fut in as_completed(list(futures)):
            job = futures[fut]
            if fut.cancelled():
                if stopping():
                    report(Outcome(job.name, RunStatus.INTERRUPTED, STOPPED))
                    continue
                record_failure(job.directory, LOST_SCHEDULER)
                report(Outcome(job.name, RunStatus.FAILED, LOST_SCHEDULER))
                continue
            try:
                outcome, files = fut.result()
            except Exception as exc:  # KilledWorker, deserialisation errors, …
                first = (str(exc).splitlines() or [""])[0]
                message = f"{type(exc).__name__}: {first}"[:300]
                record_failure(job.directory, message)
                report(Outcome(job.name, RunStatus.FAILED, message))
                continue
            if files:
                write_back(job.directory, files)
            report(outcome)
            fut.release()
    finally:
        for lock in locks.values():
            lock.release()


def _submit_one(client, job: Job, key: str, shared: bool, remote: Callable | None):
    """The future of one run: its directory on a shared store, or its files sent along."""
    if shared:
        return client.submit(
            remote or run_shared, job.cfg, str(job.directory), key, pure=False, key=key
        )
    sent = (RunDirectory.CONFIG, RunDirectory.METRICS, RunDirectory.CHECKPOINT)
    files = {
        n: (job.directory / n).read_bytes()
        for n in [*sent, *kept_names(job.directory)]
        if (job.directory / n).exists()
    }
    return client.submit(remote or run_remote, job.cfg, files, key, pure=False, key=key)


def progress_via(client) -> Callable[[Job], dict[str, Any] | None]:
    """Progress for runs whose files stay on the workers until they finish."""
    from distributed import Variable

    def progress_of(job: Job) -> dict[str, Any] | None:
        try:
            return Variable(f"progress-{run_id(job)}", client=client).get(timeout=0.05)
        except Exception:  # not set yet
            return None

    return progress_of
