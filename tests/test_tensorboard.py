"""`run --tensorboard`: every metrics.csv column as a TensorBoard scalar, beside the CSV."""

import csv
import subprocess
import sys

import pytest
from helpers import TINY, TINY_PPO, dldsctl
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator


@pytest.mark.slow
def test_every_metrics_column_is_a_scalar_at_its_env_step(tmp_path):
    res = dldsctl(
        *["run", "--algo", "ppo", "--task", "reach", "--steps", "1000", "--tensorboard"],
        *["--results", str(tmp_path), *TINY],
    )
    assert res.returncode == 0, res.stderr
    run = tmp_path / "default" / "reach-v3" / TINY_PPO / "seed-0"
    with open(run / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    events = EventAccumulator(str(run / "tensorboard"))
    events.Reload()
    columns = [c for c in rows[0] if c not in ("iteration", "env_steps")]
    assert sorted(events.Tags()["scalars"]) == sorted(columns)
    for column in columns:
        logged = {e.step: e.value for e in events.Scalars(column)}
        expected = {int(r["env_steps"]): float(r[column]) for r in rows}
        assert logged.keys() == expected.keys() == {500, 1000}
        for step, value in expected.items():
            assert abs(logged[step] - value) <= 1e-6 * max(1.0, abs(value))  # float32 events


def test_without_the_extra_the_switch_is_one_line_and_exit_2(tmp_path):
    blocked = (
        "import sys; sys.modules['tensorboard'] = None; from dldsctl.cli import main; "
        f"sys.argv = ['dldsctl', 'run', '--algo', 'ppo', '--task', 'reach', '--tensorboard', "
        f"'--results', {str(tmp_path)!r}]; main()"
    )
    res = subprocess.run([sys.executable, "-c", blocked], capture_output=True, text=True)
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [
        "error: --tensorboard needs the tensorboard extra: pip install -e '.[tensorboard]'"
    ]
    assert not any(tmp_path.iterdir())  # nothing ran
    res = dldsctl(
        *["run", "--algo", "ppo", "--task", "reach", "--tensorboard", "--backend", "dask"],
        *["--results", str(tmp_path)],
    )
    assert res.returncode == 2 and "local backend only" in res.stderr
