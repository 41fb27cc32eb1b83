"""Options that several commands share, and the choices of the choice options."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer


class Backend(StrEnum):
    """Where runs are made (``--backend``)."""

    LOCAL = "local"
    DASK = "dask"


class Segment(StrEnum):
    """How ``extract`` segments a demo (``--segment``)."""

    EQUAL = "equal"
    AUTO = "auto"


class Loss(StrEnum):
    """What ``extract`` fits a unit by (``--loss``)."""

    ONE_STEP = "one-step"
    ROLLOUT = "rollout"


class DemoGoals(StrEnum):
    """The goal variations of recorded demos (``demo --goals``)."""

    SPREAD = "spread"
    RANDOM = "random"


class Listing(StrEnum):
    """What ``list`` lists."""

    ALGOS = "algos"
    TASKS = "tasks"
    FIGURES = "figures"
    KEYS = "keys"


# -- training runs ----------------------------------------------------------------------------
BackendOpt = Annotated[Backend, typer.Option(help="local (a process per run) or dask (a cluster).")]
SchedulerOpt = Annotated[
    str | None,
    typer.Option(help="Dask scheduler, tcp://HOST:PORT.", envvar="DLDSCTL_SCHEDULER"),
]
SharedOpt = Annotated[
    bool, typer.Option(help="Dask workers write straight into --results (mounted on every node).")
]
TensorboardOpt = Annotated[
    bool,
    typer.Option(
        help="Also write every metrics.csv column as TensorBoard scalars, live, into each run's "
        "tensorboard/ (needs the tensorboard extra; local backend)."
    ),
]
JobsOpt = Annotated[
    int | None,
    typer.Option(help="Parallel processes (default: one per run, at most the CPU count)."),
]
ResultsOpt = Annotated[Path, typer.Option(help="Root of the run store.")]
SeedsOpt = Annotated[int | None, typer.Option(help="Run seeds 0..N-1.")]
SeedOpt = Annotated[list[int] | None, typer.Option(help="Run this seed (repeatable).")]
StepsOpt = Annotated[int | None, typer.Option(help="Env-step budget per run \\[default: 50000].")]
ExperimentOpt = Annotated[str, typer.Option(help="Experiment folder under the results root.")]


# -- figures ----------------------------------------------------------------------------------
ProfileOpt = Annotated[
    str | None,
    typer.Option(
        help="Profile of experiments.yaml (lite, learning, paper, …) "
        "\\[default: the figure's own profile key, else lite]."
    ),
]
SpecOpt = Annotated[
    Path | None,
    typer.Option(
        help="The experiments file \\[default: experiments.yaml beside --results, else in the "
        "working directory]."
    ),
]
FigureOutOpt = Annotated[
    Path | None, typer.Option(help="Output folder \\[default: <results>/figures].")
]
IterationOpt = Annotated[
    str | None,
    typer.Option(
        help="A checkpoint kept by keep_checkpoints: its iteration, or best (by the periodic "
        "evaluation) \\[default: the last].",
    ),
]
