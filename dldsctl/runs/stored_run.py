"""A stored run: train (or resume) one config into its run directory.

The trainer's iterations are written as they finish: the metrics.csv row first, then the
checkpoint, both while Ctrl-C is held back. A resume reads the checkpoint (tensors only) and
keeps exactly the rows it covers, so the resumed CSV equals that of an uninterrupted run
(wall-clock columns aside).
"""

from __future__ import annotations

import json
import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch

from dldsctl.errors import UsageError
from dldsctl.files import write_atomic
from dldsctl.lfd.demos import DemoSet, file_digest, load_demo_set, record_demos
from dldsctl.storage import (
    checkpoint,
    config_file,
    kept_checkpoints,
    metrics_file,
    provenance,
)
from dldsctl.storage.integrity import done_record
from dldsctl.storage.run_directory import RunDirectory
from dldsctl.training.settings import RunSettings
from dldsctl.training.trainer import Trainer


def load_resumable(
    directory: Path, cfg: dict[str, Any] | None = None
) -> tuple[dict[str, Any] | None, list[dict[str, str]]]:
    """The checkpoint of ``directory`` and the metrics rows it covers, both checked (and,
    given ``cfg``, that the checkpoint is that run's).

    Raises CheckpointError / StoreError (one line naming the file) when the run cannot resume.
    """
    state = checkpoint.load(directory, cfg)
    done = state["iteration"] if state is not None else 0
    rows = metrics_file.rows_to_resume(directory, done)
    if rows and state is not None and int(float(rows[-1]["episodes"])) != state["episodes"]:
        raise checkpoint.CheckpointError(
            f"{directory / checkpoint.FILE}: counts {state['episodes']} episodes at iteration "
            f"{done}, metrics.csv {rows[-1]['episodes']}; damaged"
        )
    return state, rows


@contextmanager
def interrupts_deferred() -> Iterator[None]:
    """Hold Ctrl-C back while the run's files are written: a SIGINT that arrives inside the
    block raises KeyboardInterrupt after it, so metrics.csv and checkpoint.pt agree. (Signal
    handlers belong to the main thread; in any other thread, or where Ctrl-C is ignored, this
    does nothing.)"""
    main = threading.current_thread() is threading.main_thread()
    if not main or signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        yield
        return
    pending: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: pending.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if pending:
        raise KeyboardInterrupt


def train_stored(
    cfg: dict[str, Any],
    directory: Path,
    on_iteration: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Run (or resume) ``cfg`` in ``directory`` until its budget; returns the last CSV row."""
    torch.set_num_threads(1)
    state, kept = load_resumable(directory, cfg)
    directory.mkdir(parents=True, exist_ok=True)
    run = RunSettings.of(cfg)  # the config.yaml written below stays the dict it came as
    trainer = Trainer(run, demos_of_run(run, directory), fresh=state is None)
    if state is not None:
        try:
            trainer.load_state_dict(state)
        except (RuntimeError, KeyError, ValueError, TypeError) as exc:
            trainer.close()
            first = str(exc).strip().splitlines()[0][:200] if str(exc).strip() else ""
            raise checkpoint.CheckpointError(
                f"{directory / checkpoint.FILE}: does not fit the run's config "
                f"({type(exc).__name__}: {first}); move it away to start the run over"
            ) from None
    # `done` goes first: a run killed at any later write is partial, never done early
    RunDirectory(directory).done.unlink(missing_ok=True)
    config_file.write_config(directory, cfg)
    provenance.record(directory, trainer.done_iterations)
    if trainer.demo_report is not None:
        report = json.dumps(trainer.demo_report, indent=2, allow_nan=False).encode()
        write_atomic(RunDirectory(directory).demo_report, report)
    done = trainer.done_iterations
    kept_checkpoints.drop_after(directory, done)
    # a row that was the last of a smaller budget may have been evaluated for that reason only
    stale_eval = 0 < done < trainer.schedule.iterations and not trainer.evaluates_at(done)
    metrics_file.rewrite_metrics(directory, kept, blank_last_eval=stale_eval)
    RunDirectory(directory).error_log.unlink(missing_ok=True)
    row: dict[str, Any] = {}
    keep_every, video_every = run.sampling.keep_checkpoints, run.sampling.video_every
    try:
        while trainer.done_iterations < trainer.schedule.iterations:
            row = trainer.iteration()
            with interrupts_deferred():
                metrics_file.append_metrics(directory, row)
                state = {**trainer.state_dict(), "config": cfg}
                if _every(keep_every, trainer.done_iterations):
                    kept_checkpoints.keep(directory, trainer.done_iterations, state)
                checkpoint.save(directory, state)
            if _every(video_every, trainer.done_iterations):
                from dldsctl.storage.render import write_training_video

                write_training_video(directory, trainer.done_iterations, trainer)
            if on_iteration is not None:
                on_iteration(row)
    finally:
        trainer.close()
    steps = trainer.done_iterations * trainer.schedule.steps_per_iteration
    write_atomic(
        RunDirectory(directory).done, done_record(directory, trainer.done_iterations, steps)
    )
    rows = metrics_file.read_metrics_rows(directory)
    return rows[-1] if rows else row


def _every(n: int, iteration: int) -> bool:
    """Whether ``iteration`` is one of every ``n``-th (never for ``n`` 0: the key is off)."""
    return n > 0 and iteration % n == 0


def demos_of_run(run: RunSettings, directory: Path) -> DemoSet | None:
    """The demos a run trains from: None without; with ``demo_file``, the run's demos.npz
    (checked against the digest); otherwise the recipe, ``demos`` expert episodes of the
    run's seed on the goal variations ``demo_goals`` picks, recorded again (the same numbers
    every time) and kept in the run as demos.npz for inspection."""
    wanted = run.demos
    if wanted.demos == 0:
        return None
    path = RunDirectory(directory).demos
    length = run.sampling.episode_length
    if wanted.demo_file:
        if not path.is_file():
            raise UsageError(f"{directory}: the run's demos ({RunDirectory.DEMOS}) are missing")
        if file_digest(path) != wanted.demo_file:
            raise UsageError(f"{path}: not the demos of this run (digest {wanted.demo_file})")
        demos = load_demo_set(path, run.task, length)
        if demos.episodes != wanted.demos:
            raise UsageError(f"{path}: {demos.episodes} episodes, the run names {wanted.demos}")
        return demos
    demos = record_demos(
        run.task, run.seed, wanted.demos, length, run.execution.env, wanted.demo_goals
    )
    if not path.exists():
        demos.save(path)
    return demos
