"""What was learned: `plot lds`, `render` and `evaluate` on a real (tiny) dLDS run."""

import sys

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from dldsctl.cli import app
from dldsctl.errors import UsageError
from dldsctl.runs.stored_run import train_stored
from dldsctl.storage.address import RunAddress
from dldsctl.storage.config import resolve_config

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


def test_plot_lds_draws_every_unit(dlds_run, tmp_path, monkeypatch):
    """lds.png has a panel per learned unit, titled with that unit's eigenvalues, whose arrows
    are ẏ = R_j y of the checkpoint's own R_j (read back from it)."""
    from dldsctl.figures import plots
    from dldsctl.storage.trained import load_trained

    drawn = []
    monkeypatch.setattr(plots.plt, "close", drawn.append)
    r = runner.invoke(app, ["plot", "lds", str(dlds_run), "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    assert Image.open(tmp_path / "lds.png").size[0] > 0
    (figure,) = drawn
    policy = load_trained(dlds_run)[1]
    units = policy.lds_matrices().detach().double().numpy()
    panels = [ax for ax in figure.axes if ax.get_title().startswith("unit ")]
    assert len(panels) == len(units) == 3
    for j, (ax, rj) in enumerate(zip(panels, units, strict=True)):
        eig = ", ".join(f"{e:.2f}" for e in sorted(np.linalg.eigvals(rj).real))
        assert ax.get_title() == f"unit {j}: eig {eig}"
        arrows = ax.collections[0]  # the quiver
        points = np.column_stack([arrows.X, arrows.Y, np.zeros(arrows.N)])
        expected = points @ rj.T
        np.testing.assert_allclose(arrows.U, expected[:, 0], rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(arrows.V, expected[:, 1], rtol=1e-6, atol=1e-9)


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


def mp4_frames(path) -> list[np.ndarray]:
    """The frames of an MP4, decoded back (what a player shows)."""
    import av

    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        assert stream.codec_context.name == "h264"
        return [f.to_ndarray(format="rgb24") for f in container.decode(stream)]


def test_render_records_an_mp4_of_the_gifs_frames(dlds_run, tmp_path):
    """The same episode as the GIF, frame for frame (H.264 is lossy: close, not equal)."""
    gif, mp4 = tmp_path / "r.gif", tmp_path / "r.mp4"
    for out in (gif, mp4):
        r = runner.invoke(app, ["render", str(dlds_run), "--out", str(out), "--every", "10"])
        assert r.exit_code == 0, r.output
        assert "10 frames" in r.output
    frames = mp4_frames(mp4)
    image = Image.open(gif)
    assert len(frames) == image.n_frames == 10
    for i, frame in enumerate(frames):
        image.seek(i)
        reference = np.asarray(image.convert("RGB"), dtype=float)
        assert frame.shape == reference.shape
        assert np.abs(frame - reference).mean() < 12, i  # GIF's palette and H.264 both lose


def test_without_pyav_an_mp4_is_one_line_and_exit_2(dlds_run, tmp_path, monkeypatch):
    from dldsctl.runs.service import Execution, jobs_of

    monkeypatch.setitem(sys.modules, "av", None)  # import av raises ImportError
    r = runner.invoke(app, ["render", str(dlds_run), "--out", str(tmp_path / "x.mp4")])
    assert r.exit_code == 2 and "video extra" in r.output, r.output
    assert not (tmp_path / "x.mp4").exists()
    cfg = resolve_config("ppo", "reach-v2", 0, 500, {"video_every": 1})
    with pytest.raises(UsageError, match="video_every needs PyAV"):
        jobs_of([cfg], tmp_path / "store", Execution(), None)
    assert not (tmp_path / "store").exists()


@pytest.mark.slow
def test_video_every_writes_an_episode_and_changes_no_number(tmp_path):
    """``video_every: 1``: an MP4 of a deterministic episode at each iteration, and the same
    metrics as the run without it."""
    from helpers import metrics_without_clock
    from helpers import tiny_run as cli_run

    plain = cli_run(tmp_path / "plain", "--algo ppo --task reach-v2 --steps 1000")
    filmed = cli_run(
        tmp_path / "filmed", "--algo ppo --task reach-v2 --steps 1000 --set video_every=1"
    )
    assert plain.returncode == 0 and filmed.returncode == 0, filmed.stderr
    (run,) = [d.parent for d in (tmp_path / "filmed").rglob("done")]
    (other,) = [d.parent for d in (tmp_path / "plain").rglob("done")]
    assert run.relative_to(tmp_path / "filmed") == other.relative_to(tmp_path / "plain")
    videos = sorted(p.name for p in (run / "videos").iterdir())
    assert videos == ["iteration-1.mp4", "iteration-2.mp4"]
    assert len(mp4_frames(run / "videos" / "iteration-2.mp4")) == 50  # 100 steps, every 2nd
    assert metrics_without_clock(run / "metrics.csv") == metrics_without_clock(
        other / "metrics.csv"
    )


@pytest.mark.slow
def test_evaluate_reports_what_the_checkpoints_policy_does(dlds_run):
    """`evaluate` prints the success and return of the checkpoint's mean-action policy: the same
    numbers as an independent rollout through the Python API on evaluate's env stream, each
    decision's k actions applied in turn; another seed meets other goal variations."""
    import dldsctl
    from dldsctl.env.metaworld import EnvBatch, Stream
    from dldsctl.storage.trained import evaluate_run

    r = runner.invoke(app, ["evaluate", str(dlds_run), "--episodes", "3", "--seed", "5"])
    assert r.exit_code == 0, r.output
    result = evaluate_run(dlds_run, 3, seed=5)
    said = " ".join(r.output.split())
    assert f"success {result.success_rate:.2f} over 3 deterministic episodes" in said
    assert f"mean return {result.mean_return:.1f}" in said
    run = dldsctl.open_run(dlds_run)
    length = run.config["episode_length"]
    envs = EnvBatch(run.config["task"], 3, 5, stream=Stream.EVALUATE)
    obs, t = envs.reset(0), 0
    success, returns = np.zeros(3, dtype=bool), np.zeros(3)
    while t < length:
        plans = run.policy(obs, t)  # (3, k, 4), one batch as evaluate makes
        for j in range(min(plans.shape[1], length - t)):
            action = np.clip(plans[:, j], -1, 1).astype(np.float64)  # as the tool steps
            obs, reward, succeeded = envs.step(action)
            returns, success, t = returns + reward, success | succeeded, t + 1
    envs.close()
    assert result.success_rate == pytest.approx(success.mean())
    assert result.mean_return == pytest.approx(returns.mean(), rel=1e-6)
    assert evaluate_run(dlds_run, 3, seed=6).mean_return != pytest.approx(result.mean_return)


def test_evaluate_refuses_a_directory_without_a_checkpoint(tmp_path):
    r = runner.invoke(app, ["evaluate", str(tmp_path)])
    assert r.exit_code == 2 and "checkpoint" in r.output
