"""What was learned: `plot lds`, `render` and `evaluate` on a real (tiny) dLDS run."""

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from dldsctl.cli import app
from dldsctl.runs.address import RunAddress
from dldsctl.runs.config import resolve_config
from dldsctl.runs.stored_run import train_stored

runner = CliRunner()


@pytest.fixture(scope="module")
def dlds_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("store")
    cfg = resolve_config(
        "dlds", "reach-v2", 0, 500, {"batch_size": 500, "num_envs": 5, "eval_every": 0}
    )
    d = RunAddress.of(cfg).path(root)
    train_stored(cfg, d)
    return d


def test_plot_lds_draws_every_unit(dlds_run, tmp_path):
    r = runner.invoke(app, ["plot", "lds", str(dlds_run), "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    img = np.asarray(Image.open(tmp_path / "lds.png"))
    assert img.shape[1] > 2.5 * img.shape[0]  # three unit panels side by side


def tiny_run(root, algo: str):
    cfg = resolve_config(
        algo, "reach-v2", 0, 500, {"batch_size": 500, "num_envs": 5, "eval_every": 0}
    )
    d = RunAddress.of(cfg).path(root)
    train_stored(cfg, d)
    return d


def test_plot_lds_refuses_a_directory_without_a_checkpoint(tmp_path):
    r = runner.invoke(app, ["plot", "lds", str(tmp_path)])
    assert r.exit_code == 2 and "no checkpoint.pt" in r.output


@pytest.mark.parametrize("algo", ["ppo", "olds"])  # no units / units predicted per decision
def test_plot_lds_refuses_a_run_without_global_units(tmp_path, algo):
    run = tiny_run(tmp_path, algo)
    r = runner.invoke(app, ["plot", "lds", str(run), "--out", str(tmp_path)])
    assert r.exit_code == 2 and f"a '{algo}' run has no global dLDS units" in r.output
    assert not (tmp_path / "lds.png").exists()


def test_render_records_an_upright_gif(dlds_run, tmp_path):
    out = tmp_path / "rollout.gif"
    r = runner.invoke(app, ["render", str(dlds_run), "--out", str(out), "--every", "10"])
    assert r.exit_code == 0, r.output
    gif = Image.open(out)
    assert gif.n_frames == 10
    frame = np.asarray(gif.convert("RGB"), dtype=int)
    assert frame.std() > 10  # a real picture, not a blank buffer
    # upright: the wooden table fills the lower half of the corner camera's view, not the upper
    r, g, b = frame[..., 0], frame[..., 1], frame[..., 2]
    wood = (r > g + 15) & (g > b + 10) & (r > 70) & (r < 200) & (g < 150)
    half = frame.shape[0] // 2
    assert wood[half:].mean() > 0.1 and wood[half:].mean() > 10 * wood[:half].mean()


def test_evaluate_reports_deterministic_success_of_the_checkpoint(dlds_run):
    from dldsctl.runs.trained import evaluate_run

    r = runner.invoke(app, ["evaluate", str(dlds_run), "--episodes", "3"])
    assert r.exit_code == 0, r.output
    assert "over 3 deterministic episodes" in r.output
    first, again = evaluate_run(dlds_run, 3, seed=5), evaluate_run(dlds_run, 3, seed=5)
    assert first == again  # deterministic: the mean action, fixed goal variations
    other = evaluate_run(dlds_run, 3, seed=6)
    assert other.mean_return != first.mean_return  # another seed: other goal variations
    assert first.success_rate in (0.0, 1 / 3, 2 / 3, 1.0)


def test_evaluate_refuses_a_directory_without_a_checkpoint(tmp_path):
    r = runner.invoke(app, ["evaluate", str(tmp_path)])
    assert r.exit_code == 2 and "checkpoint" in r.output
