"""A run's metrics.csv: a row appended and flushed per iteration, the rows a checkpoint covers
kept on resume (in any format of ``metrics_row``), the complete rows read back."""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any

from dldsctl.files import NotPlainFileError, append_synced, read_plain, write_atomic
from dldsctl.storage import metrics_row
from dldsctl.storage.run_directory import RunDirectory, StoreError


def read_metrics_rows(directory: Path) -> list[dict[str, str]]:
    """The complete rows of metrics.csv (a row torn by a crash, with cells missing, is not)."""
    path = RunDirectory(directory).metrics
    if not path.exists():
        return []
    text = read_plain(path).decode("utf-8", errors="replace")
    rows = csv.DictReader(io.StringIO(text, newline=""))
    return [row for row in rows if None not in row.values() and None not in row]


def rows_to_resume(directory: Path, iteration: int) -> list[dict[str, str]]:
    """The rows 1…``iteration`` of metrics.csv, which a checkpoint at ``iteration`` covers.

    Rows after them (written before a crash hit the checkpoint) and a torn last row (a crash in
    mid-line) are dropped and made again; a file that lacks any covered row, or whose header or
    numbering is not dldsctl's, is refused with a StoreError naming it.
    """
    path = RunDirectory(directory).metrics
    if iteration == 0:
        return []
    fix = f"cannot resume the run (delete {directory} to start it over)"
    if not path.is_file():
        raise StoreError(f"{path}: missing, but checkpoint.pt covers {iteration} iterations; {fix}")
    try:
        text = read_plain(path).decode("utf-8")
    except NotPlainFileError as exc:
        raise StoreError(f"{exc}; {fix}") from None
    except UnicodeDecodeError as exc:
        raise StoreError(f"{path}: not UTF-8 text (byte {exc.start}); {fix}") from None
    lines = text.split("\n")
    lines.pop()  # the empty string after the final newline, or a torn last row
    header = lines[0].split(",") if lines else []
    version = metrics_row.format_of(header)
    if version is None:
        raise StoreError(f"{path}: not a dldsctl metrics file (its header differs); {fix}")
    rules = metrics_row.row_rules(version)
    rows = list(csv.DictReader(io.StringIO("\n".join(lines) + "\n")))
    for number, row in enumerate(rows[:iteration], start=1):
        if None in row.values() or None in row or row["iteration"] != str(number):
            raise StoreError(f"{path}: row {number} is damaged; {fix}")
        reason = metrics_row.row_problem(row, number, rules)
        if reason:
            raise StoreError(f"{path}: row {number}: {reason}; {fix}")
    if len(rows) < iteration:
        raise StoreError(
            f"{path}: holds {len(rows)} complete row(s), but checkpoint.pt covers {iteration} "
            f"iterations; {fix}"
        )
    return rows[:iteration]


def rewrite_metrics(
    directory: Path, kept: list[dict[str, str]], blank_last_eval: bool = False
) -> None:
    """Replace metrics.csv by the header and ``kept`` (those rows the checkpoint covers).

    ``blank_last_eval`` empties the evaluation of the last kept row: a run extended to a larger
    budget evaluated there only because it was its last iteration then.
    """
    path = RunDirectory(directory).metrics
    if not path.exists() and not kept:
        return
    if blank_last_eval and kept:
        kept[-1].update({column: "" for column in metrics_row.sparse_columns()})
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=metrics_row.header(), lineterminator="\n")
    writer.writeheader()
    writer.writerows(kept)
    write_atomic(path, buf.getvalue().encode())


def append_metrics(directory: Path, row: dict[str, Any]) -> None:
    """Append one row (writing the header first if the file is new), flushed to disk."""
    path = RunDirectory(directory).metrics
    header = metrics_row.header()
    missing = [name for name in header if name not in row]
    if missing:
        raise ValueError(f"a metrics row without {', '.join(missing)} (no producer wrote it)")
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=header, lineterminator="\n")
    if not path.exists():
        writer.writeheader()
    writer.writerow(row)
    append_synced(path, buf.getvalue())
