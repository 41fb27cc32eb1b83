"""Algorithm plugins: the example plugin installed with pip, trained, resumed, re-run from its
config, evaluated, exported and drawn in a figure; a broken plugin answered in one line."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from helpers import TINY, dldsctl, metrics_without_clock

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "goal-spring"


@pytest.fixture(scope="module")
def plugin_path(tmp_path_factory) -> Path:
    """The example plugin installed with pip into a folder of its own (the test venv stays as
    it is); every command below runs with that folder on PYTHONPATH."""
    target = tmp_path_factory.mktemp("plugins")
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation"]
        + ["--target", str(target), str(EXAMPLE)],
        check=True,
        capture_output=True,
    )
    broken = target / "broken_plugins-0.1.dist-info"
    broken.mkdir()
    (broken / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-plugins\nVersion: 0.1\n")
    (broken / "entry_points.txt").write_text(
        "[dldsctl.algorithms]\nbroken = no_such_module_here:ALGORITHM\nppo = os:path\n"
        "exits = exiting_plugin:ALGORITHM\nparses = parsing_plugin:ALGORITHM\n"
    )
    # plugins that end the process at import: one calls sys.exit, one parses its own arguments
    (target / "exiting_plugin.py").write_text("import sys\nsys.exit('no GPU here')\n")
    (target / "parsing_plugin.py").write_text(
        "import argparse\np = argparse.ArgumentParser()\np.add_argument('--gpu', required=True)\n"
        "p.parse_args()\n"
    )
    return target


def cli(plugin_path: Path, *args: str) -> subprocess.CompletedProcess:
    return dldsctl(*args, timeout=600, env={"COLUMNS": "250", "PYTHONPATH": str(plugin_path)})


@pytest.mark.slow
def test_the_example_plugin_trains_resumes_and_reruns(plugin_path, tmp_path):
    listed = cli(plugin_path, "list", "algos")
    assert listed.returncode == 0, listed.stderr
    assert "goal-spring" in listed.stdout and "dldsctl-goal-spring" in listed.stdout
    assert "gain_scale" in cli(plugin_path, "list", "keys").stdout
    run = ["run", "--algo", "goal-spring", "--task", "reach-v2", "--results", str(tmp_path)]
    first = cli(plugin_path, *run, "--steps", "500", "--set", "gain_scale=0.5", *TINY)
    assert first.returncode == 0, first.stderr
    directory = next(tmp_path.rglob("seed-0"))
    assert directory.parent.name.startswith("goal-spring_")
    longer = cli(plugin_path, *run, "--steps", "1000", "--set", "gain_scale=0.5", *TINY)
    assert longer.returncode == 0, longer.stderr
    rows = metrics_without_clock(directory / "metrics.csv")
    assert [r["iteration"] for r in rows] == ["1", "2"]
    again = cli(plugin_path, "run", "--from", str(directory), "--results", str(tmp_path / "b"))
    assert again.returncode == 0, again.stderr
    assert metrics_without_clock(next((tmp_path / "b").rglob("metrics.csv"))) == rows
    evaluated = cli(plugin_path, "evaluate", str(directory), "--episodes", "2")
    assert evaluated.returncode == 0 and "success" in evaluated.stdout, evaluated.stderr
    exported = cli(plugin_path, "export", str(directory), "--out", str(tmp_path / "p.pt"))
    assert exported.returncode == 0, exported.stderr
    import torch  # the exported policy runs without the plugin or dldsctl

    module = torch.jit.load(str(tmp_path / "p.pt"))
    obs = torch.zeros(3, 39, dtype=torch.float64)
    obs[:, :3] = torch.tensor([0.0, 0.6, 0.2], dtype=torch.float64)
    actions = module(obs, torch.zeros(3))
    assert actions.shape == (3, int(module.rollout), 4) and bool(torch.isfinite(actions).all())


@pytest.mark.slow
def test_a_figure_that_names_the_plugin_is_reproduced_and_drawn(plugin_path, tmp_path):
    spec = yaml.safe_load((ROOT / "experiments.yaml").read_text())
    spec["profiles"]["tiny"] = {
        "seeds": 1,
        "steps": 500,
        "overrides": {"batch_size": 500, "num_envs": 5, "eval_episodes": 2},
    }
    spec["figures"] = {
        "springs": {
            "title": "goal spring vs dLDS",
            "metric": "success_rate",
            "tasks": ["reach-v2"],
            "variants": [
                {"algo": "goal-spring", "label": "goal spring"},
                {"algo": "dlds", "label": "dLDS"},
            ],
        }
    }
    path = tmp_path / "experiments.yaml"
    path.write_text(yaml.safe_dump(spec))
    common = ["--profile", "tiny", "--spec", str(path), "--results", str(tmp_path / "r")]
    made = cli(plugin_path, "reproduce", "springs", *common)
    assert made.returncode == 0, made.stderr
    drawn = cli(plugin_path, "plot", "springs", *common, "--out", str(tmp_path / "f"))
    assert drawn.returncode == 0, drawn.stderr
    sidecar = (tmp_path / "f" / "springs-tiny.csv").read_text()
    assert "goal spring" in sidecar and "dLDS" in sidecar


def test_a_broken_plugin_is_one_line_when_asked_for_and_harmless_otherwise(plugin_path, tmp_path):
    asked = cli(plugin_path, "run", "--algo", "broken", "--task", "reach", "--results", "x")
    assert asked.returncode == 2
    assert asked.stderr.count("\n") == 1 and "broken-plugins" in asked.stderr
    assert "fails to load" in asked.stderr and "Traceback" not in asked.stderr
    assert not (Path.cwd() / "x").exists()
    for name, words in (("exits", "SystemExit: no GPU here"), ("parses", "SystemExit: 2")):
        exited = cli(plugin_path, "run", "--algo", name, "--task", "reach", "--results", "x")
        assert exited.returncode == 2 and exited.stderr.count("\n") == 1, exited.stderr
        assert words in exited.stderr and "usage:" not in exited.stderr + exited.stdout
    listed = cli(plugin_path, "list", "algos")
    assert listed.returncode == 0 and "goal-spring" in listed.stdout
    assert "clashes with the built-in algorithm 'ppo'" in listed.stderr
    keys = cli(plugin_path, "list", "keys")
    assert keys.returncode == 0, keys.stderr
    assert "gain_scale" in keys.stdout and "learning_rate" in keys.stdout  # the broken ones
    # take nothing from the working plugin's keys or the built-in ones
