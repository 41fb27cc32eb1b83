"""Commands of learning from demonstration: `demo` and `extract`."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from dldsctl.cli.app import app, console, note_alias
from dldsctl.cli.options import DemoGoals, Loss, Segment
from dldsctl.errors import UsageError
from dldsctl.files import check_name_fits, check_out_file, ensure_writable_dir, write_atomic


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
        DemoGoals,
        typer.Option(
            help="An .npz's goal variations: spread (cover the task's 50, as training from "
            "demos=N does) or random (each drawn from the demo stream)."
        ),
    ] = DemoGoals.SPREAD,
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

    name = note_alias(task)
    check_name_fits(out, "--out")
    if out.is_dir():
        raise UsageError(f"--out {out}: a folder; name the .npz or .npy file to write")
    if not (out.suffix == ".npy" and episodes == 1):
        out = out.with_suffix(".npz")
    check_out_file(out, (out.suffix,))
    if out.suffix == ".npy":
        (one,) = record_expert(name, seed, 1, max_steps, stop_at_success)
        successes, rows = [one.success_step], len(one.positions)
        buffer = io.BytesIO()
        np.save(buffer, one.positions)
        write_atomic(out, buffer.getvalue())
    else:
        demos = record_demos(name, seed, episodes, max_steps, goals=goals.value)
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
        Segment, typer.Option(help="equal (Eq. 15) or auto (best breakpoints, one demo).")
    ] = Segment.EQUAL,
    loss: Annotated[
        Loss,
        typer.Option(
            help="one-step (Eq. 13) or rollout (then the open-loop error of each segment's "
            "Euler rollout, Eq. 7, what a policy executes)."
        ),
    ] = Loss.ONE_STEP,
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
    ex = fit_units(ys, str(demo_file), units, segment.value, steps, lr, loss=loss.value)
    shape = f"T={len(ys[0])}" if len(ys) == 1 else f"{len(ys)} demos of T={len(ys[0])}"
    table = Table(
        title=f"dLDS units of {demo_file} ({shape}, {loss.value} loss, "
        f"fitted in {ex.seconds:.2f} s)"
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
