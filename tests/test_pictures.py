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


def test_plot_lds_refuses_a_run_without_units(tmp_path):
    r = runner.invoke(app, ["plot", "lds", str(tmp_path)])
    assert r.exit_code == 2 and "checkpoint" in r.output


def test_render_records_an_upright_gif(dlds_run, tmp_path):
    out = tmp_path / "rollout.gif"
    r = runner.invoke(app, ["render", str(dlds_run), "--out", str(out), "--every", "10"])
    assert r.exit_code == 0, r.output
    gif = Image.open(out)
    assert gif.n_frames == 10
    frame = np.asarray(gif.convert("RGB"), dtype=float)
    assert frame.std() > 10  # a real picture, not a blank buffer


def test_evaluate_reports_deterministic_success_of_the_checkpoint(dlds_run):
    from dldsctl.runs.trained import evaluate_run

    r = runner.invoke(app, ["evaluate", str(dlds_run), "--episodes", "3"])
    assert r.exit_code == 0, r.output
    assert "over 3 deterministic episodes" in r.output
    first, again = evaluate_run(dlds_run, 3, seed=5), evaluate_run(dlds_run, 3, seed=5)
    assert first == again  # deterministic: the mean action, fixed goal variations
    assert first.mean_return > 0


def test_evaluate_refuses_a_directory_without_a_checkpoint(tmp_path):
    r = runner.invoke(app, ["evaluate", str(tmp_path)])
    assert r.exit_code == 2 and "checkpoint" in r.output
