"""The `dldsctl` command line: options, validation and printing; the work is in the library.

Each command imports what it needs inside its body, so that `dldsctl --help` and a usage error
answer at once instead of after torch, MuJoCo and matplotlib have loaded (seconds).
"""

from __future__ import annotations

import errno
import inspect
import io
import logging
import os
import re
import signal
import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from dldsctl.errors import Interrupted, UsageError
from dldsctl.files import ensure_writable_dir, write_atomic


class _Group(typer.core.TyperGroup):
    """Turns UsageError anywhere below into one line on stderr and exit code 2, and Ctrl-C
    into one line and exit code 130 (runs are left partial, to resume)."""

    def invoke(self, ctx):  # type: ignore[no-untyped-def]
        try:
            return super().invoke(ctx)
        except UsageError as exc:
            _one_line(str(exc))
            raise typer.Exit(2) from None
        except Interrupted as exc:
            partial = sum(o.status == "interrupted" for o in exc.outcomes)
            _one_line(
                f"interrupted: {partial} run(s) left partial; the same command resumes them",
                "stopped:",
            )
            raise typer.Exit(130) from None
        except KeyboardInterrupt:
            _one_line("interrupted", "stopped:")
            raise typer.Exit(130) from None
        except OSError as exc:
            if exc.errno not in _MACHINE_ERRNOS:
                raise
            where = f"{exc.filename}: " if exc.filename else ""
            _one_line(f"{where}{exc.strerror} (nothing was left half-written)")
            raise typer.Exit(1) from None
        except MemoryError:
            _one_line("out of memory (a smaller batch_size or hidden_sizes needs less)")
            raise typer.Exit(1) from None


#: What the machine (not the input) refuses: a full disk or quota, a read-only folder or one
#: without permission, too many open files.
_MACHINE_ERRNOS = {
    errno.ENOSPC,
    errno.EDQUOT,
    errno.EROFS,
    errno.EACCES,
    errno.EPERM,
    errno.EMFILE,
    errno.ENFILE,
}


err_console = Console(stderr=True)
# Piped output (logs, grep, tests) gets wide tables instead of elided cells.
console = Console(width=None if sys.stdout.isatty() else 200)
app = typer.Typer(
    cls=_Group,
    name="dldsctl",
    help="Train, compare and inspect deep sequenced LDS (dLDS) policies on Metaworld "
    "(paper: 'Deep Sequenced Linear Dynamical Systems for Manipulation Policy Learning').",
    rich_markup_mode="rich",
    context_settings={"help_option_names": ["-h", "--help"]},
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)


def _one_line(message: str, label: str = "error:") -> None:
    """``message`` as one line on stderr, after a red ``label`` (the message is not markup:
    its square brackets print as they are)."""
    text = escape(" ".join(message.split()))
    err_console.print(f"[red]{label}[/red] {text}", highlight=False, soft_wrap=True)


def _warn(lines: list[str]) -> None:
    for line in lines:
        _one_line(line, "[yellow]warning:[/yellow]")


def _note_alias(task: str) -> str:
    """The Metaworld 3 name of ``task``, saying so when the user gave an alias."""
    from dldsctl.env.metaworld import resolve_task

    t = resolve_task(task)
    if t.is_alias:
        console.print(f"'{t.requested}' is an alias of Metaworld 3's '{t.name}'")
    return t.name


# -- learning from demonstration --------------------------------------------------------------
@app.command()
def demo(
    task: Annotated[str, typer.Option(help="Metaworld task, e.g. reach-v2 (alias of reach-v3).")],
    out: Annotated[
        Path, typer.Option(help=".npz: the full record (for training); .npy: one hand path.")
    ],
    seed: Annotated[
        int, typer.Option(min=0, max=2**32 - 1, help="MT1 seed of the goal variations.")
    ] = 0,
    episodes: Annotated[int, typer.Option(min=1, help="Episodes to record.")] = 1,
    max_steps: Annotated[
        int,
        typer.Option(
            min=1, max=500, help="Steps per episode, at most Metaworld's 500 (training: 100)."
        ),
    ] = 100,
    stop_at_success: Annotated[
        bool, typer.Option(help="A .npy path ends at the expert's first success.")
    ] = True,
    goals: Annotated[
        str,
        typer.Option(
            help="An .npz's goal variations: spread (cover the task's 50, as training from "
            "demos=N does) or random (each drawn from the demo stream)."
        ),
    ] = "spread",
) -> None:
    """Record Metaworld's scripted expert: an .npz on goal variations that cover the task's
    (--goals spread) or drawn from a stream that training and evaluation never draw (random;
    a .npy's single path is that stream's first episode).

    An .npz (or any --episodes above 1) holds every episode's --max-steps steps: task, obs
    (E, T+1, 39), actions (E, T, 4), hand (E, T+1, 3), rewards and success (E, T); `extract`
    fits units to its hand paths and `run --demos FILE` trains from it. A .npy holds one
    episode's hand positions obs[:, 0:3], (T, 3), up to the first success
    (--no-stop-at-success: all --max-steps steps).
    """
    import numpy as np

    from dldsctl.lfd.demos import record_demos, record_expert

    name = _note_alias(task)
    ensure_writable_dir(out.parent, "output directory ")
    if out.suffix == ".npy" and episodes == 1:
        (one,) = record_expert(name, seed, 1, max_steps, stop_at_success)
        successes, rows = [one.success_step], len(one.positions)
        buffer = io.BytesIO()
        np.save(buffer, one.positions)
        write_atomic(out, buffer.getvalue())
    else:
        out = out.with_suffix(".npz")
        demos = record_demos(name, seed, episodes, max_steps, goals=goals)
        successes, rows = demos.success_steps(), max_steps + 1
        demos.save(out)
    for i, step in enumerate(successes):
        status = (
            f"[green]succeeded at step {step}[/green]"
            if step is not None
            else f"[red]did not succeed in {max_steps} steps[/red]"
        )
        console.print(f"episode {i}: expert {status}; {rows} rows")
    console.print(f"wrote {out}")


@app.command()
def extract(
    demo_file: Annotated[
        Path,
        typer.Argument(
            metavar="DEMO",
            help=".npz of `dldsctl demo` (every episode), .npy (T, m), one-array .npz or .csv",
        ),
    ],
    units: Annotated[int, typer.Option(help="Number of dLDS units n.")] = 1,
    segment: Annotated[
        str, typer.Option(help="equal (Eq. 15) or auto (best breakpoints, one demo).")
    ] = "equal",
    loss: Annotated[
        str,
        typer.Option(
            help="one-step (Eq. 13) or rollout (then the open-loop error of each segment's "
            "Euler rollout, Eq. 7, what a policy executes)."
        ),
    ] = "one-step",
    steps: Annotated[int, typer.Option(min=1, help="Loss evaluations of the gradient fit.")] = 200,
    lr: Annotated[
        float, typer.Option(min=0.0, help="Step scale of the gradient fit (L-BFGS).")
    ] = 1.0,
    out: Annotated[
        Path | None, typer.Option(help="Output directory \\[default: beside the demo].")
    ] = None,
) -> None:
    """Fit dLDS units to demonstrations (Algorithm 1) beside the least squares of Eq. 6.

    Several demos (the episodes of an .npz of `dldsctl demo`) are fitted jointly: unit j to
    segment j of every demo, each segment with its own goal. Writes fit.json (per unit:
    segment, goal, eigenvalues, R, one-step and open-loop MSE, and the closed-form fit),
    fit.npz (Q, Λ, R and the parameters of every unit) and fit.png (demo vs reconstruction).
    """
    from dldsctl.lfd.demos import load_trajectories

    ys = load_trajectories(demo_file)  # a bad file answers before torch loads
    out_dir = ensure_writable_dir(out if out is not None else demo_file.parent, "output directory ")
    import torch

    from dldsctl.lfd.fitfiles import write_fit
    from dldsctl.lfd.fitting import extract as fit_units
    from dldsctl.maths.lds import is_stable

    torch.set_num_threads(1)
    ex = fit_units(ys, str(demo_file), units, segment, steps, lr, loss=loss)
    shape = f"T={len(ys[0])}" if len(ys) == 1 else f"{len(ys)} demos of T={len(ys[0])}"
    table = Table(
        title=f"dLDS units of {demo_file} ({shape}, {loss} loss, fitted in {ex.seconds:.2f} s)"
    )
    columns = ("unit", "rows", "goal", "eigenvalues", "one-step MSE", "open-loop MSE")
    for col in (*columns, "least-squares MSE", "LS stable"):
        table.add_column(col)
    for j, u in enumerate(ex.units):
        table.add_row(
            str(j),
            f"{u.start}–{u.end}",
            ", ".join(f"{g:.3f}" for g in u.goal),
            ", ".join(f"{e:.3f}" for e in sorted(u.eigenvalues)),
            f"{u.one_step_mse:.3e}",
            f"{u.rollout_mse:.3e}",
            f"{ex.least_squares_mse(j):.3e}",
            "yes" if is_stable(ex.least_squares[j]) else "no",
        )
    console.print(table)
    for path in write_fit(ex, out_dir):
        console.print(f"wrote {path}")


# -- training runs ----------------------------------------------------------------------------
BackendOpt = Annotated[str, typer.Option(help="local (a process per run) or dask (a cluster).")]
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


def _check_tensorboard(tensorboard: bool, backend: str) -> None:
    """--tensorboard needs the extra and the local backend (one line, exit 2 otherwise)."""
    if not tensorboard:
        return
    if backend != "local":
        raise UsageError("--tensorboard works with the local backend only")
    from dldsctl.runs.tensorboard import require

    require()


def _execute(job_list: list, jobs: int | None, backend: str, scheduler: str | None, shared: bool):
    """Run jobs on the chosen backend with progress lines and return their outcomes."""
    from dldsctl.runs import executor

    if backend not in ("local", "dask"):
        raise UsageError(f"--backend must be local or dask, got '{backend}'")
    if backend == "local":
        n_jobs = jobs if jobs is not None else min(len(job_list), os.cpu_count() or 1)
        if n_jobs < 1:
            raise UsageError(f"--jobs must be at least 1, got {n_jobs}")
        return executor.execute(job_list, executor.LocalBackend(n_jobs), console)
    from dldsctl.runs import cluster

    client = cluster.connect(scheduler)
    try:
        console.print(
            f"dask scheduler {client.scheduler.address}: {len(client.nthreads())} workers"
        )
        progress = executor.progress_from_store if shared else cluster.progress_via(client)
        return executor.execute(
            job_list, cluster.DaskBackend(client, shared=shared), console, progress
        )
    finally:
        client.close()


def _finish(outcomes: list) -> None:
    """The summary table; exit 2 if the store refused a run, 1 if a run failed."""
    from dldsctl.runs import executor

    console.print(executor.summary_table(outcomes))
    refused = [o for o in outcomes if o.status == "refused"]
    for o in refused:
        _one_line(o.message)
    if refused:
        raise typer.Exit(2)
    if any(o.status == "failed" for o in outcomes):
        raise typer.Exit(1)


@app.command()
def run(
    algo: Annotated[str | None, typer.Option(help="Algorithm (see `dldsctl list algos`).")] = None,
    task: Annotated[str | None, typer.Option(help="Metaworld task, e.g. reach-v2.")] = None,
    seeds: Annotated[int | None, typer.Option(help="Run seeds 0..N-1.")] = None,
    seed: Annotated[list[int] | None, typer.Option(help="Run this seed (repeatable).")] = None,
    steps: Annotated[
        int | None, typer.Option(help="Env-step budget per run \\[default: 50000].")
    ] = None,
    jobs: JobsOpt = None,
    results: ResultsOpt = Path("results"),
    experiment: Annotated[
        str, typer.Option(help="Experiment folder under the results root.")
    ] = "default",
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
    backend: BackendOpt = "local",
    scheduler: SchedulerOpt = None,
    shared_results: SharedOpt = False,
    tensorboard: TensorboardOpt = False,
) -> None:
    """Train seeded runs in parallel into results/<experiment>/<task>/<variant>/seed-<n>/.

    Finished runs are skipped, partial ones resume from their checkpoint, and one failing run
    never stops the others (its traceback is in its error.log; the exit code is then 1).
    Ctrl-C stops every run at a clean point (exit code 130); the same command resumes them.

    With demonstrations (--set demos=N or --demos FILE) a run starts its policy from them: the
    dLDS units from their fit, the actor by behaviour cloning (the best of bc_candidates clones
    in selection_episodes episodes), then PPO with a decaying demo term (docs/method.md); each
    run keeps its demos as demos.npz.
    """
    from dldsctl.env.metaworld import resolve_task
    from dldsctl.lfd.demos import RUN_DEMOS, file_digest, load_demo_set
    from dldsctl.runs import config, store
    from dldsctl.runs.address import RunAddress

    if steps is not None and steps <= 0:
        raise UsageError(f"--steps must be positive, got {steps}")
    demo_source = None
    if from_ is not None:
        if demos is not None:
            raise UsageError("--from re-runs a stored run with its own demos; drop --demos")
        if not (from_ / "config.yaml").is_file():
            raise UsageError(f"--from {from_}: no config.yaml there")
        stored = store.read_config(from_)
        cfgs = [config.from_stored(stored, f"{from_ / 'config.yaml'}: ", steps)]
        if cfgs[0]["demo_file"]:
            demo_source = from_ / RUN_DEMOS
    else:
        if algo is None or task is None:
            raise UsageError("run needs --algo and --task (or --from RUN_DIR)")
        if seeds is not None and seed:
            raise UsageError("give either --seeds N or --seed S ..., not both")
        if seeds is not None and seeds < 1:
            raise UsageError(f"--seeds must be at least 1, got {seeds}")
        seed_list = list(range(seeds)) if seeds is not None else (seed or [0])
        demo_keys = None
        if demos is not None:
            demo_source = demos
            episodes = load_demo_set(demos, resolve_task(task).name, None).episodes
            demo_keys = {"demos": episodes, "demo_file": file_digest(demos)}
        cfgs = config.resolve_seeds(algo, task, seed_list, steps, set_ or [], experiment, demo_keys)
        _note_alias(task)
    _check_tensorboard(tensorboard, backend)
    ensure_writable_dir(results, "results directory ")
    from dldsctl.runs import executor  # torch: only once the input is known to be good

    job_list = [executor.Job(c, RunAddress.of(c).path(results), tensorboard) for c in cfgs]
    if demo_source is not None:
        _place_demos(demo_source, cfgs[0], [job.directory for job in job_list], backend)
    _finish(_execute(job_list, jobs, backend, scheduler, shared_results))


def _place_demos(source: Path, cfg: dict, directories: list[Path], backend: str) -> None:
    """Copy a demo file into every run directory as demos.npz (checked against the config:
    the task, the episode length, the digest), where it is not already."""
    import shutil

    from dldsctl.lfd.demos import RUN_DEMOS, file_digest, load_demo_set

    if backend != "local":
        raise UsageError("runs from a demo file (--demos) work with the local backend only")
    if not source.is_file():
        raise UsageError(f"{source}: the demos of this run are missing")
    load_demo_set(source, cfg["task"], cfg["episode_length"])
    if file_digest(source) != cfg["demo_file"]:
        raise UsageError(f"{source}: not the demos this run names (digest {cfg['demo_file']})")
    for directory in directories:
        target = directory / RUN_DEMOS
        if target.resolve() == source.resolve():
            continue
        if target.is_file() and file_digest(target) == cfg["demo_file"]:
            continue
        directory.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(source, target)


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
    Then, per algorithm, training env-steps/s and its ratio to the stock rate: overall and
    without the first iteration (which holds torch.compile's one-off compile under --set
    compile=true), and where the training time goes. With several tasks and --repeat N every
    task is measured once per round, N rounds, and each column is the median of the N (a
    single measurement moves by up to ~20% on a shared machine; the ratios move less).
    """
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from dldsctl.runs.config import resolve_seeds
    from dldsctl.training.bench import TaskBench, env_rates
    from dldsctl.training.bench import bench as measure

    names = algo or ["ppo"]
    plans = {}
    for name in task or ["reach-v3"]:
        cfgs = [resolve_seeds(a, name, [0], steps, set_ or [], "bench")[0] for a in names]
        plans[cfgs[0]["task"]] = cfgs
    found = {t: TaskBench(t) for t in plans}
    first = next(iter(plans.values()))[0]
    rounds = f", median of {repeat}" if repeat > 1 else ""
    columns = (TextColumn("{task.description}"), BarColumn(), TimeElapsedColumn())
    with Progress(*columns, console=console, transient=True) as progress:
        job = progress.add_task("bench", total=repeat * len(plans) * (1 + len(names)))
        for _ in range(repeat):
            for name, cfgs in plans.items():
                c = cfgs[0]
                progress.update(job, description=f"{name}: random actions")
                rates = env_rates(name, c["num_envs"], 0, steps, c["episode_length"])
                found[name].rates.append(rates)
                progress.advance(job)
                for a, cfg in zip(names, cfgs, strict=True):
                    progress.update(job, description=f"{name}: training {a}")
                    found[name].training.setdefault(a, []).append(measure(cfg, steps, rates.stock))
                    progress.advance(job)
    envs = Table(title=f"random-action env-steps/s, {first['num_envs']} envs{rounds}")
    for col in ("task", "stock", "fast", "physics only", "fast / stock"):
        envs.add_column(col)
    envs.add_column("fast time / physics time")
    for name, measured in found.items():
        stock, fast, physics, gain, over = measured.env_row()
        envs.add_row(
            name, f"{stock:.0f}", f"{fast:.0f}", f"{physics:.0f}", f"{gain:.2f}", f"{over:.2f}"
        )
    console.print(envs)
    table = Table(title=f"training (one process, 1 thread){rounds}")
    for col in ("task", "algo", "env step", "train steps/s", "train / stock"):
        table.add_column(col)
    for col in ("after 1st iteration", "env", "inference", "update", "other"):
        table.add_column(col)
    for name, measured in found.items():
        for a, cfg in zip(names, plans[name], strict=True):
            rate, ratio, later, shares = measured.training_row(a)
            table.add_row(
                name,
                a,
                cfg["env"],
                f"{rate:.0f}",
                f"{ratio:.2f}",
                f"{later:.2f}" if later is not None else "-",
                *(f"{100 * x:.0f}%" for x in shares),
            )
    console.print(table)
    if extract_demo is not None:
        import torch

        from dldsctl.lfd.demos import load_demo
        from dldsctl.lfd.fitting import time_extraction

        torch.set_num_threads(1)
        t = time_extraction(load_demo(extract_demo), str(extract_demo))
        stable = "stable" if t.least_squares_stable else "not stable"
        console.print(
            f"extract {extract_demo} (T={t.rows}, 1 unit): {t.seconds:.2f} s, one-step MSE "
            f"{t.one_step_mse:.3e} = {t.one_step_mse / t.least_squares_mse:.3f} × least squares "
            f"({t.least_squares_mse:.3e}, {stable})"
        )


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


def _figure(fig: str, profile: str | None, spec: Path | None, results: Path) -> Any:
    from dldsctl.figures import spec as experiments

    path = experiments.find(spec, results)
    return experiments.resolve_figure(experiments.load(path), fig, profile, path)


def _missing_message(missing: list, fig: str, profile: str, total: int) -> str:
    names = ", ".join(m.address.name for m in missing)
    return (
        f"{len(missing)} of {total} runs of {fig} ({profile}) are missing: {names}; "
        f"make them with: dldsctl reproduce {fig} --profile {profile}"
    )


def _print_drawing(drawing: Any) -> None:
    for p in drawing.paths:
        console.print(f"wrote {p}")
    _warn(drawing.warnings)


@app.command()
def reproduce(
    fig: Annotated[str, typer.Argument(help="Figure of experiments.yaml, e.g. fig2.")],
    profile: ProfileOpt = None,
    jobs: JobsOpt = None,
    dry_run: Annotated[
        bool, typer.Option(help="List every run with its state; run nothing.")
    ] = False,
    results: ResultsOpt = Path("results"),
    spec: SpecOpt = None,
    backend: BackendOpt = "local",
    scheduler: SchedulerOpt = None,
    shared_results: SharedOpt = False,
    tensorboard: TensorboardOpt = False,
) -> None:
    """Run every run a figure still lacks (resuming partial ones), then plot it.

    --dry-run lists every run with its state and what the rest will cost: runs, env steps and
    the wall time for --jobs, from the rates of the store's finished runs.
    """
    from dldsctl.figures import spec as experiments
    from dldsctl.runs import store

    figure = _figure(
        fig, profile, spec, results
    )  # a bad name or spec answers before the imports below
    profile = figure.profile
    runs = experiments.expand(figure, profile, results)
    if dry_run:
        table = Table(title=f"{fig} ({profile}): {len(runs)} runs, {figure.steps} env steps each")
        for col in ("task", "variant", "seed", "state", "run directory"):
            table.add_column(col)
        for cfg, d in runs:
            table.add_row(cfg["task"], cfg["variant"], str(cfg["seed"]), store.run_state(d), str(d))
        console.print(table)
        from dldsctl.runs.estimate import cost, describe

        left = sum(store.run_state(d) not in ("done", "running") for _, d in runs)
        n_jobs = jobs if jobs is not None else max(1, min(left, os.cpu_count() or 1))
        console.print(describe(cost(runs, results, n_jobs)))
        return
    _check_tensorboard(tensorboard, backend)
    ensure_writable_dir(results, "results directory ")
    from dldsctl.figures.recipes import draw
    from dldsctl.runs import executor

    job_list = [executor.Job(cfg, d, tensorboard) for cfg, d in runs]
    outcomes = _execute(job_list, jobs, backend, scheduler, shared_results)
    locked = {o.name for o in outcomes if o.status == "locked"}
    if locked:
        # another process makes them: a figure now would lack them, so say who and stop
        console.print(executor.summary_table(outcomes))
        first = next(j for j in job_list if j.name in locked)
        raise UsageError(
            f"{len(locked)} run(s) of {fig} ({profile}) are being made by another process "
            f"({store.RunLock(first.directory).holder()}); run `dldsctl reproduce {fig} "
            f"--profile {profile}` again once it has finished, to draw the figure"
        )
    _print_drawing(draw(figure, profile, results, results / "figures"))
    _finish(outcomes)


@app.command()
def plot(
    target: Annotated[str, typer.Argument(help="A figure (fig2 … fig9) or 'lds'.")],
    run_dir: Annotated[
        Path | None, typer.Argument(help="With 'lds': a dLDS run directory.")
    ] = None,
    profile: ProfileOpt = None,
    results: ResultsOpt = Path("results"),
    out: FigureOutOpt = None,
    spec: SpecOpt = None,
) -> None:
    """Redraw a figure from results/ alone (mean over seeds, 95% bootstrap band), or the units
    of a dLDS run (`dldsctl plot lds RUN_DIR`)."""
    if target == "lds":
        from dldsctl.figures.units import draw_units

        if run_dir is None:
            raise UsageError("plot lds needs a run directory: dldsctl plot lds RUN_DIR")
        console.print(f"wrote {draw_units(run_dir, out)}")
        return
    figure = _figure(target, profile, spec, results)  # before matplotlib and pandas load
    profile = figure.profile
    from dldsctl.figures.recipes import draw, runs_of

    drawing = draw(figure, profile, results, out or results / "figures")
    total = len(runs_of(figure, profile, results))
    if not drawing.paths:
        _warn(drawing.warnings)
        raise UsageError(_missing_message(drawing.missing, target, profile, total))
    _print_drawing(drawing)
    if drawing.missing:
        message = _missing_message(drawing.missing, target, profile, total)
        console.print(f"[yellow]{message}[/yellow]")


@app.command()
def status(
    fig: Annotated[str | None, typer.Argument(help="Figure \\[default: every figure].")] = None,
    profile: ProfileOpt = None,
    results: ResultsOpt = Path("results"),
    spec: SpecOpt = None,
) -> None:
    """Each run of a figure: done / partial (iterations, last success) / failed / missing, ETA;
    stale: a run made with other keys than the figure's (before a default changed); damaged:
    marked done, but its files do not agree (the reason in the last column)."""
    from dldsctl.figures import spec as experiments

    names = (
        [fig]
        if fig
        else experiments.figure_names(experiments.load(experiments.find(spec, results)))
    )
    figures = {name: _figure(name, profile, spec, results) for name in names}  # before pandas loads
    from dldsctl.figures.aggregate import holes_warning, run_summary
    from dldsctl.figures.recipes import runs_of

    seen = set()
    warnings = []
    shown = ", ".join(f"{name} ({figures[name].profile})" for name in names)
    table = Table(title=f"runs of {shown}")
    for col in ("task", "variant", "seed", "state", "iterations", "last success", "ETA", "error"):
        table.add_column(col)
    style = {
        "done": "green",
        "partial": "yellow",
        "running": "cyan",
        "failed": "red",
        "stale": "magenta",
        "damaged": "red",
    }
    for name in names:
        figure = figures[name]
        expected = {d: cfg for cfg, d in experiments.expand(figure, figure.profile, results)}
        for r in runs_of(figure, figure.profile, results):
            if r.directory in seen:
                continue
            seen.add(r.directory)
            s = run_summary(r.directory, expected[r.directory])
            if s["state"] == "damaged":
                warnings.append(f"{s['error']}; the run is left out of figures and tables")
                s["error"] = "damaged: see below"
            if s["holes"]:
                warnings.append(
                    holes_warning(r.directory, "success_rate", s["holes"], "shown as nan")
                )
            a = r.address
            table.add_row(
                a.task,
                a.variant,
                str(a.seed),
                f"[{style.get(s['state'], 'dim')}]{s['state']}[/]",
                str(s["iterations"]) if s["iterations"] else "",
                f"{s['success']:.2f}" if s["success"] is not None else "",
                f"{s['eta_s'] / 60:.0f} min" if s["eta_s"] is not None else "",
                s["error"],
            )
    console.print(table)
    _warn(warnings)


@app.command("table")
def table_(
    fig: Annotated[str, typer.Argument(help="Figure of experiments.yaml.")],
    profile: ProfileOpt = None,
    results: ResultsOpt = Path("results"),
    out: FigureOutOpt = None,
    spec: SpecOpt = None,
    aggregate: Annotated[
        bool,
        typer.Option(
            help="rliable's statistics instead: per task mean and IQM, across tasks IQM and "
            "optimality gap, P(dLDS improves on each variant), and performance profiles; "
            "final training success and last evaluation both."
        ),
    ] = False,
) -> None:
    """Final success rate per task and variant (mean, IQM, 95% bootstrap CIs) as Markdown + CSV.

    With --aggregate: <fig>-<profile>-aggregate.md/.csv and the performance profiles
    <fig>-<profile>-profile.png/.pdf/.csv (rliable, 95% stratified-bootstrap CIs).
    """
    figure = _figure(fig, profile, spec, results)  # before matplotlib and pandas load
    from dldsctl.figures.recipes import tabulate, tabulate_aggregate

    made = (tabulate_aggregate if aggregate else tabulate)(
        figure, figure.profile, results, out or results / "figures"
    )
    console.print(made.text, markup=False, highlight=False)
    _warn(made.warnings)
    for path in made.paths:
        console.print(f"wrote {path}")


# -- a trained run ----------------------------------------------------------------------------
@app.command()
def render(
    run_dir: Annotated[Path, typer.Argument(help="A run directory with a checkpoint.pt.")],
    out: Annotated[Path, typer.Option(help="Output GIF.")] = Path("rollout.gif"),
    episodes: Annotated[int, typer.Option(min=1, help="Deterministic episodes to record.")] = 1,
    every: Annotated[int, typer.Option(min=1, help="Keep one frame every N env steps.")] = 2,
) -> None:
    """Record the trained policy with MuJoCo's offscreen renderer (MUJOCO_GL=egl by default)."""
    from dldsctl.runs.store import require_checkpoint

    require_checkpoint(run_dir)  # before torch and MuJoCo load
    from dldsctl.runs.render import render_run

    if out.is_dir() or out.suffix.lower() != ".gif":
        raise UsageError(f"--out {out}: name a .gif file to write")
    ensure_writable_dir(out.parent, "output directory ")
    n, successes = render_run(run_dir, episodes, out, every)
    console.print(f"wrote {out}: {n} frames, success per episode: {successes}")


@app.command()
def evaluate(
    run_dir: Annotated[Path, typer.Argument(help="A run directory with a checkpoint.pt.")],
    episodes: Annotated[int, typer.Option(min=1, help="Deterministic episodes.")] = 50,
    seed: Annotated[
        int, typer.Option(min=0, max=2**32 - 1, help="Seed of the goal variations.")
    ] = 1000,
) -> None:
    """Deterministic (mean-action) success of a run's checkpoint on goals it never saw.

    The periodic evaluation in metrics.csv uses 10 episodes; this gives a tighter number. A
    `goals: fixed` run is also scored on its own goal variation and on the other 49 of its
    seed, one episode each (how far it generalises).
    """
    from dldsctl.runs.store import read_config, require_checkpoint

    require_checkpoint(run_dir)  # before torch and MuJoCo load
    from dldsctl.runs.trained import evaluate_fixed_goal, evaluate_run

    if read_config(run_dir).get("goals") == "fixed":
        fixed = evaluate_fixed_goal(run_dir)
        console.print(
            f"{run_dir}: its goal variation {fixed.variation}: success "
            f"{fixed.own.success_rate:.2f}, return {fixed.own.mean_return:.1f}; the other "
            f"{fixed.others.episodes} variations of its seed: success "
            f"{fixed.others.success_rate:.2f}, mean return {fixed.others.mean_return:.1f}"
        )
    result = evaluate_run(run_dir, episodes, seed)
    console.print(
        f"{run_dir}: success {result.success_rate:.2f} over {result.episodes} deterministic "
        f"episodes, mean return {result.mean_return:.1f}"
    )


@app.command()
def export(
    run_dir: Annotated[Path, typer.Argument(help="A run directory with a checkpoint.pt.")],
    out: Annotated[Path, typer.Option(help="The TorchScript file to write.")] = Path("policy.pt"),
) -> None:
    """Write the run's trained policy as TorchScript, for use without dldsctl.

    `torch.jit.load(out)` gives a module mapping raw observations (B, 39) and episode steps
    (B,) to the decision's k mean actions (B, k, 4), the observation normaliser baked in; its
    buffer `rollout` is k. Clip the actions to [-1, 1] before env.step (docs/api.md).
    """
    from dldsctl.runs.store import require_checkpoint

    require_checkpoint(run_dir)  # before torch loads
    ensure_writable_dir(out.parent if str(out.parent) else Path("."), "output directory ")
    if out.is_dir():
        raise UsageError(f"--out {out} is a directory; name the file to write")
    from dldsctl.runs.export import export_run

    module = export_run(run_dir, out)
    console.print(f"wrote {out}: TorchScript, {int(module.rollout)} action(s) a decision")


@app.command("convert-checkpoint")
def convert_checkpoint(
    paths: Annotated[
        list[Path], typer.Argument(help="Run directories, or folders to search for them.")
    ],
) -> None:
    """Rewrite checkpoints of an older dldsctl (NumPy arrays inside) as tensors only.

    dldsctl reads checkpoints with torch's restricted unpickler, which refuses the NumPy arrays
    that older checkpoints hold. This converts them once, in place; it admits NumPy's array
    constructors and nothing else while reading, so a checkpoint that holds any other object
    is refused here too. The numbers in the file do not change.
    """
    from dldsctl.runs import checkpoint

    found = checkpoint.find(paths)
    converted = sum(checkpoint.convert(d) for d in found)
    console.print(
        f"converted {converted} checkpoint(s); {len(found) - converted} already in the "
        "tensor-only format"
    )


# -- registries -------------------------------------------------------------------------------
@app.command("list")
def list_(
    what: Annotated[str, typer.Argument(help="algos, tasks, figures or keys")],
    spec: SpecOpt = None,
    results: ResultsOpt = Path("results"),
) -> None:
    """List the algorithms, the Metaworld tasks (the paper's seven marked), the figures of
    experiments.yaml or the config keys (with their defaults and meaning)."""
    if what == "figures":
        from dldsctl.figures import spec as experiments

        doc = experiments.load(experiments.find(spec, results))
        for name in experiments.figure_names(doc):
            console.print(f"{name}: {doc['figures'][name].get('title', '')}")
    elif what == "algos":
        from dldsctl.training.algos import algorithms, plugins

        table = Table("algorithm", "options (defaults)", "description", "from")
        for a in algorithms().values():
            opts = ", ".join(f"{k}={v}" for k, v in a.options.items())
            table.add_row(a.name, opts, a.summary, a.source)
        console.print(table)
        for reason in plugins()[1].values():
            err_console.print(f"warning: {reason}")
    elif what == "tasks":
        from dldsctl.env.metaworld import PAPER_TASKS, all_tasks

        for name in all_tasks():
            mark = "  [bold](paper)[/bold]" if name in PAPER_TASKS else ""
            console.print(f"{name}{mark}")
    elif what == "keys":
        from dldsctl.runs.config import key_table

        table = Table("key", "default", "algorithms", "meaning")
        for row in key_table():
            table.add_row(*row)
        console.print(table)
    else:
        raise UsageError(f"list expects algos, tasks, figures or keys, got '{what}'")


def _interrupt(signum: int, frame: object) -> None:
    """SIGTERM's handler: the Ctrl-C path (runs stopped at a clean point, left partial)."""
    raise KeyboardInterrupt


_LIST_ITEM = re.compile(r"^(- |\* |\d+\. )")


def _reflowed(doc: str) -> str:
    """A command's docstring with each paragraph and each list item on one line: Typer's rich
    mode keeps a docstring's line breaks, which a terminal narrower than the source's lines
    turns into ragged text."""
    paragraphs = []
    for paragraph in inspect.cleandoc(doc).split("\n\n"):
        lines: list[str] = []
        for line in paragraph.splitlines():
            line = line.strip()
            if lines and not _LIST_ITEM.match(line):
                lines[-1] = f"{lines[-1]} {line}"
            else:
                lines.append(line)
        paragraphs.append("\n".join(lines))
    return "\n\n".join(paragraphs)


for _command in app.registered_commands:
    _command.help = _reflowed(_command.help or inspect.getdoc(_command.callback) or "")


def main() -> None:
    """Entry point of the `dldsctl` console script.

    Every error a user can cause ends as one line on stderr: UsageError and click's own usage
    errors with exit code 2, Ctrl-C with exit code 130 (runs left partial, to resume). SIGTERM
    (`kill`, a job scheduler's stop) is Ctrl-C: the runs stop at once, partial, not failed.
    """
    from typer.exceptions import TyperException

    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        code = app(standalone_mode=False)
    except TyperException as exc:  # click's usage errors: unknown option, missing argument, …
        ctx = getattr(exc, "ctx", None)
        hint = f" (see: {ctx.command_path} --help)" if ctx is not None else ""
        if exc.format_message():  # empty for a bare `dldsctl`, which prints its help
            _one_line(f"{exc.format_message()}{hint}")
        code = getattr(exc, "exit_code", 2)
    except typer.Abort:
        _one_line("interrupted", "stopped:")
        code = 130
    sys.exit(code if isinstance(code, int) else 0)
