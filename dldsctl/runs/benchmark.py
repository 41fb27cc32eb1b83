"""``dldsctl bench``'s work below the command line: the plans (one run's settings per task and
algorithm), the tables of what ``training/bench.py`` measured, and the extraction timing line.
"""

from __future__ import annotations

from pathlib import Path

from rich.table import Table

from dldsctl.storage.config import resolve_seeds
from dldsctl.training.bench import TaskBench
from dldsctl.training.settings import RunSettings

#: The task measured when none is named.
DEFAULT_TASK = "reach-v3"


def bench_plans(
    algos: list[str], tasks: list[str], steps: int, pairs: list[str]
) -> dict[str, list[RunSettings]]:
    """Per task (its v3 name), the settings of one seed-0 run of every algorithm, with the
    ``--set`` pairs applied and checked as ``run`` checks them."""
    plans = {}
    for name in tasks or [DEFAULT_TASK]:
        cfgs = [resolve_seeds(a, name, [0], steps, pairs, "bench")[0] for a in algos]
        plans[cfgs[0]["task"]] = [RunSettings.of(cfg) for cfg in cfgs]
    return plans


def _rounds(repeat: int) -> str:
    return f", median of {repeat}" if repeat > 1 else ""


def env_table(found: dict[str, TaskBench], num_envs: int, repeat: int) -> Table:
    """Random-action env-steps/s per task: stock, fast, physics only and their ratios."""
    table = Table(title=f"random-action env-steps/s, {num_envs} envs{_rounds(repeat)}")
    for col in ("task", "stock", "fast", "physics only", "fast / stock"):
        table.add_column(col)
    table.add_column("fast time / physics time")
    for name, measured in found.items():
        stock, fast, physics, gain, over = measured.env_row()
        table.add_row(
            name, f"{stock:.0f}", f"{fast:.0f}", f"{physics:.0f}", f"{gain:.2f}", f"{over:.2f}"
        )
    return table


def training_table(
    found: dict[str, TaskBench], plans: dict[str, list[RunSettings]], repeat: int
) -> Table:
    """Training env-steps/s per task and algorithm, against stock and physics, and where the
    time goes."""
    table = Table(title=f"training (one process, 1 thread){_rounds(repeat)}")
    for col in ("task", "algo", "env step", "train steps/s", "train / stock", "after 1st"):
        table.add_column(col)
    for col in ("train / physics", "after 1st", "env", "inference", "update", "other"):
        table.add_column(col)
    for name, measured in found.items():
        for run in plans[name]:
            row = measured.training_row(run.policy.algo)
            ratios = (
                row.stock_ratio,
                row.later_stock_ratio,
                row.physics_ratio,
                row.later_physics_ratio,
            )
            table.add_row(
                name,
                run.policy.algo,
                run.execution.env,
                f"{row.steps_per_s:.0f}",
                *(f"{x:.2f}" if x is not None else "-" for x in ratios),
                *(f"{100 * x:.0f}%" for x in row.shares),
            )
    return table


def extraction_line(demo: Path) -> str:
    """The time of a 1-unit extraction of ``demo`` (Algorithm 1) and its fit beside the least
    squares of Eq. 6, in one line."""
    import torch

    from dldsctl.lfd.demos import load_demo
    from dldsctl.lfd.fitting import time_extraction

    torch.set_num_threads(1)
    t = time_extraction(load_demo(demo), str(demo))
    stable = "stable" if t.least_squares_stable else "not stable"
    return (
        f"extract {demo} (T={t.rows}, 1 unit): {t.seconds:.2f} s, one-step MSE "
        f"{t.one_step_mse:.3e} = {t.one_step_mse / t.least_squares_mse:.3f} × least squares "
        f"({t.least_squares_mse:.3e}, {stable})"
    )
