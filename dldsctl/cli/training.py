"""Commands that train: `run` and `bench`."""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from dldsctl.cli.app import app, console, execution_of, finish, note_alias, warn
from dldsctl.cli.options import (
    Backend,
    BackendOpt,
    ExperimentOpt,
    JobsOpt,
    ResultsOpt,
    SchedulerOpt,
    SeedOpt,
    SeedsOpt,
    SharedOpt,
    StepsOpt,
    TensorboardOpt,
)
from dldsctl.errors import UsageError


@app.command()
def run(
    algo: Annotated[str | None, typer.Option(help="Algorithm (see `dldsctl list algos`).")] = None,
    task: Annotated[str | None, typer.Option(help="Metaworld task, e.g. reach-v2.")] = None,
    seeds: SeedsOpt = None,
    seed: SeedOpt = None,
    steps: StepsOpt = None,
    jobs: JobsOpt = None,
    results: ResultsOpt = Path("results"),
    experiment: ExperimentOpt = "default",
    set_: Annotated[
        list[str] | None,
        typer.Option("--set", help="Override a config key: key=value (repeatable)."),
    ] = None,
    from_: Annotated[
        Path | None, typer.Option("--from", help="Re-run a stored run's config.yaml exactly.")
    ] = None,
    demos: Annotated[
        Path | None,
        typer.Option(
            help="Start from these demos (an .npz of `dldsctl demo` of the same task); "
            "--set demos=N records N expert demos instead."
        ),
    ] = None,
    backend: BackendOpt = Backend.LOCAL,
    scheduler: SchedulerOpt = None,
    shared_results: SharedOpt = False,
    tensorboard: TensorboardOpt = False,
) -> None:
    """Train seeded runs in parallel into results/<experiment>/<task>/<variant>/seed-<n>/.

    Finished runs are skipped, partial ones resume from their checkpoint, and one failing run
    never stops the others (its traceback is in its error.log; the exit code is then 1).
    Ctrl-C stops every run at a clean point (exit code 130); the same command resumes them.

    A run of 25 iterations or more (125,000 env steps at the default batch) trains faster with
    --set compile=true (a C++ compiler needed; other float rounding, so a variant of its own):
    the command says so when it starts such a run eager (docs/performance.md).

    With demonstrations (--set demos=N or --demos FILE) a run starts its policy from them: the
    dLDS units from their fit, the actor by behaviour cloning (the best of bc_candidates clones
    in selection_episodes episodes), then PPO with a decaying demo term (docs/method.md); each
    run keeps its demos as demos.npz.
    """
    from dldsctl.runs.service import RunRequest, jobs_of, make

    seed_list = _seed_list(seeds, seed)
    request = RunRequest(algo, task, seed_list, steps, set_ or [], experiment, from_, demos)
    cfgs, demo_file = request.configs()
    if from_ is None and task is not None:
        note_alias(task)
    execution = execution_of(jobs, backend, scheduler, shared_results, tensorboard)
    job_list = jobs_of(cfgs, results, execution, demo_file)
    from dldsctl.storage.provenance import note

    notes = [note(from_, "re-running its config with today's")] if from_ is not None else []
    notes += [note(j.directory, "resuming it with today's") for j in job_list if j.resumes]
    warn([n for n in notes if n])
    if from_ is None:
        from dldsctl.runs.estimate import compile_advice

        if advice := compile_advice([j.cfg for j in job_list if j.starts_afresh]):
            console.print(advice)
    finish(make(job_list, execution, console))


def _seed_list(seeds: int | None, seed: list[int] | None) -> list[int]:
    if seeds is not None and seed:
        raise UsageError("give either --seeds N or --seed S ..., not both")
    if seeds is not None and seeds < 1:
        raise UsageError(f"--seeds must be at least 1, got {seeds}")
    from dldsctl.storage.address import MAX_SEEDS

    if seeds is not None and seeds > MAX_SEEDS or len(seed or []) > MAX_SEEDS:
        raise UsageError(f"at most {MAX_SEEDS} seeds a command, got {seeds or len(seed or [])}")
    return list(range(seeds)) if seeds is not None else (seed or [0])


@app.command()
def sweep(
    algo: Annotated[str, typer.Option(help="Algorithm (see `dldsctl list algos`).")],
    task: Annotated[str, typer.Option(help="Metaworld task, e.g. reach-v2.")],
    grid: Annotated[
        list[str],
        typer.Option(
            help="An axis of the grid: key=v1,v2,… (repeatable; a list value in brackets, "
            "hidden_sizes=[64,64],[32,32])."
        ),
    ],
    seeds: SeedsOpt = None,
    seed: SeedOpt = None,
    steps: StepsOpt = None,
    jobs: JobsOpt = None,
    results: ResultsOpt = Path("results"),
    experiment: ExperimentOpt = "default",
    set_: Annotated[
        list[str] | None,
        typer.Option("--set", help="A key every cell shares: key=value (repeatable)."),
    ] = None,
    dry_run: Annotated[
        bool, typer.Option(help="List every run with its state and the cost; run nothing.")
    ] = False,
    backend: BackendOpt = Backend.LOCAL,
    scheduler: SchedulerOpt = None,
    shared_results: SharedOpt = False,
    tensorboard: TensorboardOpt = False,
) -> None:
    """Run every combination of the --grid values, each an ordinary variant.

    `dldsctl sweep --algo dlds --task push --grid units=1,3,5 --grid rollout=1,5 --seeds 3`
    makes 18 runs into results/<experiment>/push-v3/dlds_rollout=…_units=…/seed-<n>/: finished
    cells are skipped, partial ones resume, and `dldsctl compare` puts them side by side.
    """
    from dldsctl.runs.service import RunRequest, jobs_of, make
    from dldsctl.runs.sweep import grid_pairs

    seed_list = _seed_list(seeds, seed)
    cfgs = []
    for pairs in grid_pairs(grid, set_ or []):
        request = RunRequest(algo, task, seed_list, steps, [*(set_ or []), *pairs], experiment)
        cfgs += request.configs()[0]
    note_alias(task)
    if dry_run:
        from dldsctl.runs.estimate import cost, describe
        from dldsctl.runs.planning import parallel_runs
        from dldsctl.storage import store
        from dldsctl.storage.address import RunAddress

        runs = [(c, RunAddress.of(c).path(results)) for c in cfgs]
        table = Table(title=f"sweep: {len(runs)} runs")
        for col in ("variant", "seed", "state", "run directory"):
            table.add_column(col)
        states = [store.planned_state(d, c) for c, d in runs]
        for (c, d), state in zip(runs, states, strict=True):
            table.add_row(c["variant"], str(c["seed"]), state, str(d))
        console.print(table)
        left = sum(state not in ("done", "running") for state in states)
        console.print(describe(cost(runs, results, parallel_runs(jobs, left))))
        return
    execution = execution_of(jobs, backend, scheduler, shared_results, tensorboard)
    finish(make(jobs_of(cfgs, results, execution, None), execution, console))


@app.command()
def bench(
    task: Annotated[
        list[str] | None, typer.Option(help="Metaworld task(s) (repeatable). \\[default: reach-v3]")
    ] = None,
    algo: Annotated[
        list[str] | None, typer.Option(help="Algorithm(s) to measure (repeatable).")
    ] = None,
    steps: Annotated[int, typer.Option(min=1, help="Env steps per measurement.")] = 20_000,
    repeat: Annotated[
        int, typer.Option(min=1, help="Measure everything N times in turns; show the medians.")
    ] = 1,
    set_: Annotated[
        list[str] | None, typer.Option("--set", help="Override a config key: key=value.")
    ] = None,
    extract_demo: Annotated[
        Path | None, typer.Option(help="Also time a 1-unit extraction of this demo.")
    ] = None,
) -> None:
    """Env-steps/s of the stock and the fast env step and of training, measured in this process.

    First the random-action rates of one env batch: stock Metaworld (the anchor), the fast env
    step (--set env=fast, the default; the same numbers) and MuJoCo's physics alone (the limit).
    Then, per algorithm, training env-steps/s and its ratio to the stock rate and to the
    physics-only rate (1 would be training at the simulator's own speed): overall and without
    the first iteration (which holds torch.compile's one-off compile under --set
    compile=true), and where the training time goes. With several tasks and --repeat N every
    task is measured once per round, N rounds, and each column is the median of the N (a
    single measurement moves by up to ~20% on a shared machine; the ratios move less).
    """
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from dldsctl.runs.benchmark import bench_plans, env_table, extraction_line, training_table
    from dldsctl.training.bench import measure_tasks

    names = algo or ["ppo"]
    plans = bench_plans(names, task or [], steps, set_ or [])
    columns = (TextColumn("{task.description}"), BarColumn(), TimeElapsedColumn())
    with Progress(*columns, console=console, transient=True) as progress:
        bar = progress.add_task("bench", total=repeat * len(plans) * (1 + len(names)))
        measured = itertools.count()

        def next_measurement(what: str) -> None:
            progress.update(bar, description=what, completed=next(measured))

        found = measure_tasks(plans, steps, repeat, next_measurement)
    num_envs = next(iter(plans.values()))[0].sampling.num_envs
    console.print(env_table(found, num_envs, repeat))
    console.print(training_table(found, plans, repeat))
    if extract_demo is not None:
        console.print(extraction_line(extract_demo))
