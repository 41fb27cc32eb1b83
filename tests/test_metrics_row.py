"""The metrics row declared once: a new column is one declaration plus its producer, and every
store format a released dldsctl wrote stays readable beside the newest."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from dldsctl.storage import metrics_row, store
from dldsctl.storage.address import RunAddress
from dldsctl.storage.config import resolve_config
from dldsctl.storage.metrics_row import Column

SMALL = {"batch_size": 500, "num_envs": 5, "eval_episodes": 2, "eval_every": 1}


def _train(results: Path, seed: int) -> Path:
    from dldsctl.runs.executor import run_job

    cfg = resolve_config("ppo", "reach-v3", seed, 1000, SMALL)
    directory = RunAddress.of(cfg).path(results)
    assert run_job(cfg, directory).status.value == "done"
    return directory


def _as_format_1(directory: Path) -> None:
    """Rewrite a finished run as a run of the first format wrote it (18 columns, "N
    iterations" in done)."""
    path = directory / "metrics.csv"
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(
            f, metrics_row.header(1), extrasaction="ignore", lineterminator="\n"
        )
        writer.writeheader()
        writer.writerows(rows)
    (directory / "done").write_text(f"{len(rows)} iterations\n")


def test_every_format_is_a_prefix_filter_of_the_newest():
    assert len(metrics_row.header(1)) == 18 and len(metrics_row.header()) == 21
    assert metrics_row.format_of(metrics_row.header(1)) == 1
    assert metrics_row.format_of(metrics_row.header()) == metrics_row.latest_format() == 2
    assert metrics_row.format_of(metrics_row.header()[::-1]) is None
    assert metrics_row.newer_than(1) == {"final_success_rate", "action_std", "optimizer_steps"}


def test_a_cell_outside_its_bounds_is_named():
    row = {name: "1" for name in metrics_row.header()}
    newest, oldest = metrics_row.row_rules(2), metrics_row.row_rules(1)
    assert metrics_row.row_problem(row, 1, newest) == ""
    bad_rate = {**row, "success_rate": "1.5"}
    assert "success_rate is 1.5, outside [0, 1]" in metrics_row.row_problem(bad_rate, 1, newest)
    assert "not a whole number" in metrics_row.row_problem({**row, "episodes": "2.5"}, 1, newest)
    unwritten = {**row, "optimizer_steps": ""}
    assert metrics_row.row_problem(unwritten, 1, oldest) == ""
    assert "not a number" in metrics_row.row_problem(unwritten, 1, newest)


@pytest.mark.slow
def test_a_new_column_is_one_declaration_plus_its_producer(tmp_path, monkeypatch):
    """A throwaway column, declared as docs/architecture.md shows, with its cell added to the
    trainer's row: the new run writes it, and runs of both older formats are still done,
    checked and read beside it (their cells of it empty)."""
    from dldsctl.figures.aggregate import load_metrics
    from dldsctl.training.trainer import Trainer

    old_format_1 = _train(tmp_path, 0)
    _as_format_1(old_format_1)
    old_format_2 = _train(tmp_path, 1)

    extra = Column("grad_norm", "the actor's gradient norm", low=0.0, since=3)
    monkeypatch.setattr(metrics_row, "COLUMNS", (*metrics_row.COLUMNS, extra))
    produce = Trainer.iteration
    monkeypatch.setattr(Trainer, "iteration", lambda self: {**produce(self), "grad_norm": 0.5})
    new = _train(tmp_path, 2)

    header = (new / "metrics.csv").read_text().splitlines()[0].split(",")
    assert header == metrics_row.header(3) == [*metrics_row.header(2), "grad_norm"]
    for directory in (old_format_1, old_format_2, new):
        assert store.run_state(directory) == "done", store.damage(directory)
    assert list(load_metrics(new)["grad_norm"]) == [0.5, 0.5]
    assert load_metrics(old_format_2)["grad_norm"].isna().all()
    assert load_metrics(old_format_1)["optimizer_steps"].isna().all()

    # a producer that forgets the declared cell is told, not written around
    monkeypatch.setattr(Trainer, "iteration", produce)
    from dldsctl.runs.executor import run_job

    cfg = resolve_config("ppo", "reach-v3", 3, 1000, SMALL)
    outcome = run_job(cfg, RunAddress.of(cfg).path(tmp_path))
    assert outcome.status.value == "failed" and "without grad_norm" in outcome.message
