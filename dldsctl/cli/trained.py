"""Commands on a trained run and the registries: `render`, `evaluate`, `export`,
`convert-checkpoint` and `list`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from dldsctl.cli.app import app, console, err_console, warn
from dldsctl.cli.options import IterationOpt, Listing, ResultsOpt, SpecOpt
from dldsctl.errors import UsageError
from dldsctl.files import check_out_file


# -- a trained run ----------------------------------------------------------------------------
def _kept_named(run_dir: Path, iteration: str | None) -> tuple[str | None, str]:
    """The checkpoint ``--iteration`` names, resolved once ("best" becomes its number; None:
    the last), and how the output names it ("" or " (iteration N)"); UsageError where the run
    kept none such."""
    from dldsctl.storage.kept_checkpoints import chosen_path

    _, number = chosen_path(run_dir, iteration)
    return (None, "") if number is None else (str(number), f" (iteration {number})")


@app.command()
def render(
    run_dir: Annotated[Path, typer.Argument(help="A run directory with a checkpoint.pt.")],
    out: Annotated[Path, typer.Option(help="Output file: .gif, or .mp4 (the video extra).")] = Path(
        "rollout.gif"
    ),
    episodes: Annotated[int, typer.Option(min=1, help="Deterministic episodes to record.")] = 1,
    every: Annotated[int, typer.Option(min=1, help="Keep one frame every N env steps.")] = 2,
    iteration: IterationOpt = None,
) -> None:
    """Record the trained policy with MuJoCo's offscreen renderer (MUJOCO_GL=egl by default)
    as an animated GIF or an H.264 MP4."""
    from dldsctl.storage.store import require_checkpoint

    require_checkpoint(run_dir)  # before torch and MuJoCo load
    from dldsctl.storage.render import FORMATS, check_format, render_run

    check_out_file(out, FORMATS)
    check_format(out)
    iteration, named = _kept_named(run_dir, iteration)
    n, successes = render_run(run_dir, episodes, out, every, iteration=iteration)
    console.print(f"wrote {out}{named}: {n} frames, success per episode: {successes}")


@app.command()
def evaluate(
    run_dir: Annotated[Path, typer.Argument(help="A run directory with a checkpoint.pt.")],
    episodes: Annotated[int, typer.Option(min=1, help="Deterministic episodes.")] = 50,
    seed: Annotated[
        int, typer.Option(min=0, max=2**32 - 1, help="Seed of the goal variations.")
    ] = 1000,
    iteration: IterationOpt = None,
) -> None:
    """Deterministic (mean-action) success of a run's checkpoint on goals it never saw.

    The periodic evaluation in metrics.csv uses 10 episodes; this gives a tighter number. A
    `goals: fixed` run is also scored on its own goal variation and on the other 49 of its
    seed, one episode each (how far it generalises).
    """
    from dldsctl.storage.store import require_checkpoint

    require_checkpoint(run_dir)  # before torch and MuJoCo load
    from dldsctl.storage.provenance import note
    from dldsctl.storage.trained import evaluate_fixed_goal, evaluate_loaded, load_trained
    from dldsctl.training.settings import RunSettings

    warn([n for n in [note(run_dir, "evaluating it with today's")] if n])
    iteration, named = _kept_named(run_dir, iteration)
    loaded = load_trained(run_dir, iteration)  # once, for both evaluations
    if RunSettings.of(loaded[0]).goal is not None:
        fixed = evaluate_fixed_goal(loaded)
        console.print(
            f"{run_dir}{named}: its goal variation {fixed.variation}: success "
            f"{fixed.own.success_rate:.2f}, return {fixed.own.mean_return:.1f}; the other "
            f"{fixed.others.episodes} variations of its seed: success "
            f"{fixed.others.success_rate:.2f}, mean return {fixed.others.mean_return:.1f}"
        )
    result = evaluate_loaded(loaded, episodes, seed)
    console.print(
        f"{run_dir}{named}: success {result.success_rate:.2f} over {result.episodes} deterministic "
        f"episodes, mean return {result.mean_return:.1f}"
    )


@app.command()
def show(
    run_dir: Annotated[Path, typer.Argument(help="A run directory.")],
) -> None:
    """A run's state, config and provenance: the dldsctl version and commit, the versions of
    Python, torch, NumPy, MuJoCo, Metaworld and Gymnasium, the CPU and torch's threads that
    made it ("unknown" for a run made before they were recorded)."""
    from dldsctl.storage import config_file, metrics_file, provenance, store
    from dldsctl.storage.kept_checkpoints import kept_iterations
    from dldsctl.storage.run_directory import RunDirectory

    if not RunDirectory(run_dir).config.is_file():
        raise UsageError(f"{run_dir}: no config.yaml (not a run directory?)")
    cfg = config_file.read_config(run_dir)
    state = store.run_state(run_dir)
    rows = metrics_file.read_metrics_rows(run_dir)
    table = Table(title=f"{run_dir}", show_header=False)
    table.add_column("entry")
    table.add_column("value")
    table.add_row("state", state + (f" ({store.damage(run_dir)})" if state == "damaged" else ""))
    for key in ("algo", "task", "seed", "variant", "total_steps"):
        table.add_row(key, str(cfg.get(key)))
    if rows:
        last = rows[-1]
        table.add_row("iterations", f"{last['iteration']} ({last['env_steps']} env steps)")
        table.add_row("last success rate", last["success_rate"])
    kept = kept_iterations(run_dir)
    if kept:
        table.add_row("kept checkpoints", "iterations " + ", ".join(map(str, kept)))
    for entry, value in provenance.describe(run_dir):
        table.add_row(entry, value)
    console.print(table)
    warn([n for n in [provenance.note(run_dir, "today's differs")] if n])


@app.command()
def export(
    run_dir: Annotated[Path, typer.Argument(help="A run directory with a checkpoint.pt.")],
    out: Annotated[Path, typer.Option(help="The TorchScript file to write.")] = Path("policy.pt"),
    iteration: IterationOpt = None,
) -> None:
    """Write the run's trained policy as TorchScript, for use without dldsctl.

    `torch.jit.load(out)` gives a module mapping raw observations (B, 39) and episode steps
    (B,) to the decision's k mean actions (B, k, 4), the observation normaliser baked in; its
    buffer `rollout` is k. Clip the actions to [-1, 1] before env.step (docs/api.md).
    """
    from dldsctl.storage.store import require_checkpoint

    require_checkpoint(run_dir)  # before torch loads
    check_out_file(out)
    from dldsctl.storage.export import export_run

    iteration, named = _kept_named(run_dir, iteration)
    module = export_run(run_dir, out, iteration)
    console.print(f"wrote {out}{named}: TorchScript, {int(module.rollout)} action(s) a decision")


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
    from dldsctl.storage import checkpoint
    from dldsctl.storage.integrity import converted_checkpoint

    found = checkpoint.find(paths)
    converted = sum(converted_checkpoint(d) for d in found)
    console.print(
        f"converted {converted} checkpoint(s); {len(found) - converted} already in the "
        "tensor-only format"
    )


# -- registries -------------------------------------------------------------------------------
@app.command("list")
def list_(
    what: Annotated[Listing, typer.Argument(help="What to list.")],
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
    else:
        from dldsctl.storage.config import key_table

        table = Table("key", "default", "algorithms", "meaning")
        for row in key_table():
            table.add_row(*row)
        console.print(table)
