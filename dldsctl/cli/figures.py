"""Commands of the figures: `reproduce`, `plot`, `status` and `table`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from dldsctl.cli.app import app, console, execution_of, finish, warn
from dldsctl.cli.options import (
    Backend,
    BackendOpt,
    FigureOutOpt,
    JobsOpt,
    ProfileOpt,
    ResultsOpt,
    SchedulerOpt,
    SharedOpt,
    SpecOpt,
    TensorboardOpt,
)
from dldsctl.errors import UsageError


def figures_folder(results: Path, out: Path | None) -> Path:
    """Where a figure command writes: ``--out``, or the store's figures/ folder, which may not
    be a link (nothing is written outside the store through one) nor anything but a folder,
    checked before the figure's work."""
    if out is not None:
        return out
    from dldsctl.files import refuse_non_folder

    return refuse_non_folder(results / "figures")


def _figure(fig: str, profile: str | None, spec: Path | None, results: Path) -> Any:
    from dldsctl.figures import spec as experiments

    path = experiments.find(spec, results)
    return experiments.resolve_figure(experiments.load(path), fig, profile, path)


def _missing_message(missing: list, fig: str, profile: str, total: int) -> str:
    if not missing:
        return (
            f"none of the {total} runs of {fig} ({profile}) can be drawn (each is named above: "
            "damaged, stale or without the metric)"
        )
    names = ", ".join(m.address.name for m in missing)
    return (
        f"{len(missing)} of {total} runs of {fig} ({profile}) are missing: {names}; "
        f"make them with: dldsctl reproduce {fig} --profile {profile}"
    )


def _print_drawing(drawing: Any) -> None:
    for p in drawing.paths:
        console.print(f"wrote {p}")
    warn(drawing.warnings)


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
    backend: BackendOpt = Backend.LOCAL,
    scheduler: SchedulerOpt = None,
    shared_results: SharedOpt = False,
    tensorboard: TensorboardOpt = False,
) -> None:
    """Run every run a figure still lacks (resuming partial ones), then plot it.

    --dry-run lists every run with its state and what the rest will cost: runs, env steps and
    the wall time for --jobs, from the rates of the store's finished runs.
    """
    from dldsctl.figures import spec as experiments
    from dldsctl.storage import store

    figure = _figure(
        fig, profile, spec, results
    )  # a bad name or spec answers before the imports below
    profile = figure.profile
    runs = experiments.expand(figure, results)
    if dry_run:
        table = Table(title=f"{fig} ({profile}): {len(runs)} runs, {figure.steps} env steps each")
        for col in ("task", "variant", "seed", "state", "run directory"):
            table.add_column(col)
        states = [store.planned_state(d, cfg) for cfg, d in runs]
        for (cfg, d), state in zip(runs, states, strict=True):
            table.add_row(cfg["task"], cfg["variant"], str(cfg["seed"]), state, str(d))
        console.print(table)
        from dldsctl.runs.estimate import compile_advice, cost, describe
        from dldsctl.runs.planning import parallel_runs

        left = sum(state not in ("done", "running") for state in states)
        console.print(describe(cost(runs, results, parallel_runs(jobs, left))))
        todo = [cfg for (cfg, _), state in zip(runs, states, strict=True) if state != "done"]
        if advice := compile_advice(todo):
            console.print(advice)
        return
    from dldsctl.figures.recipes import draw
    from dldsctl.runs.display import summary_table
    from dldsctl.runs.jobs import RunStatus
    from dldsctl.runs.service import jobs_of, make

    execution = execution_of(jobs, backend, scheduler, shared_results, tensorboard)
    job_list = jobs_of([cfg for cfg, _ in runs], results, execution, None)
    outcomes = make(job_list, execution, console)
    locked = {o.name for o in outcomes if o.status == RunStatus.LOCKED}
    if locked:
        # another process makes them: a figure now would lack them, so say who and stop
        console.print(summary_table(outcomes))
        first = next(j for j in job_list if j.name in locked)
        raise UsageError(
            f"{len(locked)} run(s) of {fig} ({profile}) are being made by another process "
            f"({store.RunLock(first.directory).holder()}); run `dldsctl reproduce {fig} "
            f"--profile {profile}` again once it has finished, to draw the figure"
        )
    _print_drawing(draw(figure, profile, results, figures_folder(results, None)))
    finish(outcomes)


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

    drawing = draw(figure, profile, results, figures_folder(results, out))
    total = len(runs_of(figure, results))
    if not drawing.paths:
        warn(drawing.warnings)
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
    from dldsctl.figures.status import status_lines

    lines, warnings = status_lines(figures, results)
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
    for line in lines:
        s = line.summary
        table.add_row(
            line.task,
            line.variant,
            str(line.seed),
            f"[{style.get(s['state'], 'dim')}]{s['state']}[/]",
            str(s["iterations"]) if s["iterations"] else "",
            f"{s['success']:.2f}" if s["success"] is not None else "",
            f"{s['eta_s'] / 60:.0f} min" if s["eta_s"] is not None else "",
            s["error"],
        )
    console.print(table)
    warn(warnings)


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
    reps: Annotated[
        int | None,
        typer.Option(
            min=100,
            max=100_000,
            help="Bootstrap resamples of each --aggregate interval \\[default: 2000; rliable "
            "suggests 50,000 for a paper's final numbers, fewer give a quick look].",
        ),
    ] = None,
) -> None:
    """Final success rate per task and variant (mean, IQM, 95% bootstrap CIs) as Markdown + CSV.

    With --aggregate: <fig>-<profile>-aggregate.md/.csv and the performance profiles
    <fig>-<profile>-profile.png/.pdf/.csv (rliable, 95% stratified-bootstrap CIs).
    """
    figure = _figure(fig, profile, spec, results)  # before matplotlib and pandas load
    from dldsctl.figures.recipes import tabulate, tabulate_aggregate

    if reps is not None and not aggregate:
        raise UsageError("--reps sets the resamples of --aggregate's intervals; add --aggregate")
    folder = figures_folder(results, out)
    if aggregate:
        made = tabulate_aggregate(figure, figure.profile, results, folder, reps)
    else:
        made = tabulate(figure, figure.profile, results, folder)
    console.print(made.text, markup=False, highlight=False)
    warn(made.warnings)
    for path in made.paths:
        console.print(f"wrote {path}")


@app.command()
def claims(
    profile: Annotated[
        list[str] | None,
        typer.Option(
            help="A profile to decide the claims under; repeat it for several "
            "\\[default: experiments.yaml's claim_profiles]."
        ),
    ] = None,
    results: ResultsOpt = Path("results"),
    out: FigureOutOpt = None,
    spec: SpecOpt = None,
) -> None:
    """Decide every claim of experiments.yaml's `claims:` (the paper's §5.1 and §5.2) under each
    profile: holds, reversed, not shown or untestable, with the numbers and the runs read.

    One rule for every claim (docs/method.md): rliable's probability of improvement with a 95%
    stratified-bootstrap interval, scores compared as counts of successful episodes. Writes
    claims.md, claims.csv and claims-runs.csv (every run read or lacking) into <results>/figures.
    A verdict is a result, not an error: exit 0, whatever the claims' runs lack.
    """
    from dldsctl.figures import spec as experiments
    from dldsctl.figures.claim_spec import load_claims

    path = experiments.find(spec, results)
    doc = experiments.load(path)
    claim_list = load_claims(doc, path)
    profiles = list(profile or experiments.claim_profiles(doc, path))  # resolve_figure
    # names an unknown one, before anything is written
    from dldsctl.figures.claims import cell, report

    made = report(claim_list, profiles, doc, path, results, figures_folder(results, out))
    table = Table(title=f"the paper's claims under {', '.join(profiles)}", show_lines=True)
    table.add_column("claim")
    for p in profiles:
        table.add_column(p)
    by = {(d.claim.id, d.profile): d for d in made.decisions}
    for c in claim_list:
        table.add_row(c.id, *(cell(by[(c.id, p)]).replace("**", "") for p in profiles))
    console.print(table)
    lacking = {r.directory for d in made.decisions for r in d.runs if r.state != "read"}
    if lacking:
        console.print(
            f"[yellow]{len(lacking)} runs the claims read are not in the store as finished runs "
            f"(each named in {made.paths[2]})[/yellow]"
        )
    for p in made.paths:
        console.print(f"wrote {p}")


@app.command()
def compare(
    selection: Annotated[
        list[str],
        typer.Argument(
            help="Runs as <experiment>/<task>/<variant>, globs allowed (quote them), e.g. "
            "'headline-standard/push-v3/dlds*'; each experiment and variant is one group."
        ),
    ],
    reference: Annotated[
        str | None,
        typer.Option(
            help="The group P(improvement) is measured from, as <experiment>/<variant> "
            "\\[default: the first group]."
        ),
    ] = None,
    metric: Annotated[str, typer.Option(help="The metric of the curves.")] = "success_rate",
    name: Annotated[str, typer.Option(help="The output files' name.")] = "compare",
    results: ResultsOpt = Path("results"),
    out: FigureOutOpt = None,
) -> None:
    """Compare stored runs that no figure declares (a sweep's cells, a plugin's runs beside a
    profile's): per task the final training success and the sample efficiency with 95% CIs,
    P(reference improves on each group) over the tasks both ran, and the curves (PNG, PDF; the
    numbers as Markdown and CSV in <results>/figures)."""
    from dldsctl.figures.spec import metric_labels

    if metric not in metric_labels():
        raise UsageError(f"--metric {metric}: one of {', '.join(metric_labels())}")
    from dldsctl.storage.address import check_name

    check_name(name, "--name")
    from dldsctl.figures.compare import compare as compare_runs
    from dldsctl.figures.compare import select

    groups, warnings = select(results, selection)
    made = compare_runs(
        groups, reference or groups[0].label, metric, figures_folder(results, out), name
    )
    console.print(made.text, markup=False, highlight=False)
    warn(warnings)
    for path in made.paths:
        console.print(f"wrote {path}")
