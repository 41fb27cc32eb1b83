"""What a finished run's files must agree on, checked by every reader of the store.

A run's ``done`` records what finished: its iterations, its env steps and the SHA-256 of
metrics.csv, of checkpoint.pt and of config.yaml (what decides its budget and variant; runs
finished before it was recorded lack it), as JSON. ``problem`` reads a run directory and names,
in one line, the first thing that does not hold: metrics.csv's iterations 1…N consecutive, env
steps increasing, every training cell a finite number (evaluation cells empty or finite, the
newer columns empty only in a file of the older 18), N equal to ``done``'s iterations and its
digests equal to the files'. Runs whose ``done`` predates these records ("N iterations", or
anything else) are checked with what their files allow: the CSV, its row count where ``done``
names one, and the checkpoint where it has one (readable, the run's own by config.yaml, at the
CSV's last iteration).
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import re
from pathlib import Path

from dldsctl.errors import UsageError
from dldsctl.files import NotPlainFileError, read_plain, write_atomic
from dldsctl.storage import metrics_row
from dldsctl.storage.config_file import read_config
from dldsctl.storage.kept_checkpoints import is_kept_name, kept_names
from dldsctl.storage.run_directory import RunDirectory


def digest(path: Path) -> str:
    return hashlib.sha256(read_plain(path)).hexdigest()


def done_record(directory: Path, iterations: int, env_steps: int) -> bytes:
    """The contents of ``done`` for a run that finished now."""
    record: dict = {
        "iterations": iterations,
        "env_steps": env_steps,
        "metrics_sha256": digest(RunDirectory(directory).metrics),
        "checkpoint_sha256": digest(RunDirectory(directory).checkpoint),
        "config_sha256": digest(RunDirectory(directory).config),
    }
    if RunDirectory(directory).provenance.is_file():
        record["provenance_sha256"] = digest(RunDirectory(directory).provenance)
    kept = {name: digest(directory / name) for name in kept_names(directory)}
    if kept:
        record["kept_sha256"] = kept
    return (json.dumps(record) + "\n").encode()


def converted_checkpoint(directory: Path) -> bool:
    """``checkpoint.convert`` of a run's checkpoint (False: already tensors only); a finished
    run's ``done`` that recorded the old file's digest records the converted file's (the same
    numbers, rewritten by dldsctl itself), so the run stays done."""
    path = RunDirectory(directory).checkpoint
    before = digest(path)
    from dldsctl.storage import checkpoint  # torch: a run's state is read without it

    if not checkpoint.convert(directory):
        return False
    record = read_done(directory)
    if record.get("checkpoint_sha256") == before:
        record["checkpoint_sha256"] = digest(path)
        write_atomic(RunDirectory(directory).done, (json.dumps(record) + "\n").encode())
    return True


def read_done(directory: Path) -> dict:
    """``done``'s record: the JSON of today, ``{"iterations": N}`` from "N iterations" (older
    runs), or ``{}`` for anything else."""
    try:
        text = read_plain(RunDirectory(directory).done, 2**16).decode(errors="replace")
    except (OSError, UsageError):
        return {}
    try:
        record = json.loads(text)
        return record if isinstance(record, dict) else {}
    except ValueError:
        match = re.fullmatch(r"\s*(\d+) iterations\s*", text)
        return {"iterations": int(match.group(1))} if match else {}


def metrics_problem(path: Path) -> tuple[int, str]:
    """(rows, "") for a sound metrics.csv, else (rows read, the first problem in one line)."""
    try:
        text = read_plain(path).decode("utf-8")
    except NotPlainFileError as exc:
        return 0, str(exc)
    except FileNotFoundError:
        return 0, f"{path}: missing"
    except IsADirectoryError:
        return 0, f"{path}: a directory, not a file"
    except UnicodeDecodeError as exc:
        return 0, f"{path}: not UTF-8 text (byte {exc.start})"
    except OSError as exc:
        return 0, f"{path}: cannot be read ({exc.strerror})"
    lines = text.split("\n")
    if not text.endswith("\n") and text:
        return 0, f"{path}: its last row is torn (no final newline)"
    header = lines[0].split(",") if lines and lines[0] else []
    version = metrics_row.format_of(header)
    if version is None:
        return 0, f"{path}: not a dldsctl metrics file (its header differs)"
    rules = metrics_row.row_rules(version)
    rows = list(csv.reader(io.StringIO(text)))[1:]
    last_steps = -1
    for number, row in enumerate(rows, start=1):
        where = f"{path}: row {number}"
        if len(row) != len(header):
            return number - 1, f"{where} has {len(row)} fields, not {len(header)}"
        cells = dict(zip(header, row, strict=True))
        reason = metrics_row.row_problem(cells, number, rules)
        if reason:
            return number - 1, f"{where}: {reason}"
        steps = int(float(cells["env_steps"]))
        if steps <= last_steps:
            return number - 1, f"{where}: env_steps {steps} does not increase"
        last_steps = steps
    return len(rows), ""


def problem(directory: Path) -> str:
    """The first reason the finished run in ``directory`` cannot be used, or ""."""
    path = RunDirectory(directory).metrics
    if not RunDirectory(directory).done.is_file():
        return f"{RunDirectory(directory).done}: not a plain file"
    rows, reason = metrics_problem(path)
    if reason:
        return reason
    if rows == 0:
        return f"{path}: no rows, but the run is marked done"
    record = read_done(directory)
    if "iterations" in record and record["iterations"] != rows:
        return f"{path}: {rows} rows, but done records {record['iterations']} iterations"
    recorded = {
        name: record[key]
        for key, name in (
            ("metrics_sha256", RunDirectory.METRICS),
            ("checkpoint_sha256", RunDirectory.CHECKPOINT),
            ("config_sha256", RunDirectory.CONFIG),
            ("provenance_sha256", RunDirectory.PROVENANCE),
        )
        if key in record
    }
    kept = record.get("kept_sha256", {})
    for name in kept if isinstance(kept, dict) else ():
        if not is_kept_name(name):
            return f"{RunDirectory(directory).done}: names '{name[:60]}', not a kept checkpoint"
        recorded[name] = kept[name]
    for name, expected in recorded.items():
        try:
            found = digest(directory / name)
        except NotPlainFileError as exc:
            return str(exc)
        except OSError:
            return f"{directory / name}: missing, but done records it"
        if found != expected:
            return f"{directory / name}: changed since the run finished (its digest differs)"
    if "checkpoint_sha256" not in record:
        return checkpoint_problem(directory, rows)
    return ""


def checkpoint_problem(directory: Path, rows: int) -> str:
    """Why the checkpoint of a finished run without digests does not go with its metrics.csv
    of ``rows`` rows and its config.yaml (another run's, unreadable, another iteration), or ""
    (also where it has none: such a run is read by its CSV alone)."""
    from dldsctl.storage import checkpoint  # torch, for runs finished before digests

    path = RunDirectory(directory).checkpoint
    try:
        state = checkpoint.load(directory, read_config(directory))
    except UsageError as exc:
        return str(exc)
    if state is not None and state["iteration"] != rows:
        return f"{path}: at iteration {state['iteration']}, but metrics.csv has {rows} rows"
    return ""
