"""The Python API to the store (dldsctl.open_run, dldsctl.open_store) and exported policies:
a TorchScript file that plain torch loads and that acts as the tool does."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest
from helpers import dldsctl

import dldsctl as api
from dldsctl.errors import UsageError
from dldsctl.training.algos import REGISTRY


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """One tiny finished run of every built-in algorithm (one iteration of 500 env steps),
    made in this process as a worker makes it."""
    from dldsctl.runs.executor import run_job
    from dldsctl.storage.address import RunAddress
    from dldsctl.storage.config import resolve_config

    results = tmp_path_factory.mktemp("store")
    small = {"batch_size": 500, "num_envs": 5, "eval_episodes": 2, "eval_every": 1}
    for algo in REGISTRY:
        cfg = resolve_config(algo, "reach-v3", 0, 500, small)
        outcome = run_job(cfg, RunAddress.of(cfg).path(results))
        assert outcome.status == "done", outcome.message
    return results


def _observations(run) -> tuple[np.ndarray, np.ndarray]:
    """100 real observations and their episode steps: the run's own deterministic episode."""
    from dldsctl.env.metaworld import EnvBatch, Stream

    policy = run.policy
    envs = EnvBatch("reach-v3", 1, 7, stream=Stream.EVALUATE)
    obs, rows, steps = envs.reset(0), [], []
    for t in range(100):
        rows.append(obs[0].copy())
        steps.append(t)
        action = policy(obs[0], t)[0]
        obs, _, _ = envs.step(np.clip(action, -1, 1)[None])
    envs.close()
    return np.array(rows), np.array(steps, dtype=np.float32)


@pytest.mark.slow
def test_an_exported_policy_acts_as_the_tool_does_for_every_algorithm(trained, tmp_path):
    """`dldsctl export` for one algorithm; every algorithm's file loaded by a process that
    imports torch and numpy only, whose actions on 100 real observations equal the tool's."""
    from dldsctl.storage.export import export_run

    store = api.open_store(trained)
    assert {r.algo for r in store} == set(REGISTRY)
    runs = list(store)
    res = dldsctl("export", str(runs[0].path), "--out", str(tmp_path / f"{runs[0].algo}.pt"))
    assert res.returncode == 0, res.stderr
    expected = {}
    for run in runs[1:]:
        export_run(run.path, tmp_path / f"{run.algo}.pt")
    for run in runs:
        obs, steps = _observations(run)
        np.save(tmp_path / f"{run.algo}-obs.npy", obs)
        np.save(tmp_path / f"{run.algo}-steps.npy", steps)
        expected[run.algo] = (run.policy(obs, steps), run.config.get("rollout", 1))
    script = textwrap.dedent(
        f"""
        import sys, numpy as np, torch
        folder = {str(tmp_path)!r}
        for algo in {sorted(expected)!r}:
            policy = torch.jit.load(f"{{folder}}/{{algo}}.pt")
            obs = torch.from_numpy(np.load(f"{{folder}}/{{algo}}-obs.npy"))
            steps = torch.from_numpy(np.load(f"{{folder}}/{{algo}}-steps.npy"))
            np.save(f"{{folder}}/{{algo}}-exported.npy", policy(obs, steps).numpy())
            print(algo, int(policy.rollout))
        assert not any(m.startswith("dldsctl") for m in sys.modules), "dldsctl imported"
        """
    )
    loaded = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert loaded.returncode == 0, loaded.stderr
    rollouts = dict(line.split() for line in loaded.stdout.split("\n") if line)
    for algo, (actions, rollout) in expected.items():
        assert int(rollouts[algo]) == rollout, algo
        exported = np.load(tmp_path / f"{algo}-exported.npy")
        assert np.array_equal(exported, actions), algo


@pytest.mark.slow
def test_export_refuses_bad_input_in_one_line(trained, tmp_path):
    empty = tmp_path / "not-a-run"
    empty.mkdir()
    res = dldsctl("export", str(empty), "--out", str(tmp_path / "p.pt"))
    assert res.returncode == 2 and res.stderr.count("\n") == 1, res.stderr
    run = next(iter(api.open_store(trained)))
    blocked = tmp_path / "file"
    blocked.write_text("")
    res = dldsctl("export", str(run.path), "--out", str(blocked / "p.pt"))
    assert res.returncode == 2 and res.stderr.count("\n") == 1, res.stderr


@pytest.mark.slow
def test_the_api_reads_runs_from_any_working_directory(trained, tmp_path):
    """Only the public names of dldsctl, in a fresh process whose cwd is elsewhere."""
    path = next(iter(api.open_store(trained).runs(algo="dlds"))).path
    script = textwrap.dedent(
        f"""
        import numpy as np
        from dldsctl import open_run, open_store, StoredRun, Store, TrainedPolicy
        r = open_run({str(path)!r})
        assert isinstance(r, StoredRun) and r.status == "done" and r.algo == "dlds"
        assert list(r.metrics["iteration"]) == [1] and r.config["task"] == "reach-v3"
        assert isinstance(r.policy, TrainedPolicy) and r.policy.rollout == 5
        one = r.policy(np.zeros(39), 3)
        batch = r.policy(np.zeros((2, 39)), [3, 3])
        assert one.shape == (5, 4) and batch.shape == (2, 5, 4)
        assert np.allclose(batch[0], one, atol=1e-6)  # BLAS may round a batch of 2 apart
        noisy = r.policy(np.zeros(39), 3, deterministic=False)
        assert noisy.shape == (5, 4) and not np.array_equal(noisy, one)
        s = open_store({str(trained)!r})
        assert isinstance(s, Store) and len(s) == 7
        assert len(s.runs(task="reach-v2", status="done")) == 7
        assert [x.algo for x in s.runs(algo="ppo")] == ["ppo"]
        assert s.runs(profile="no-such-profile") == []
        print("ok")
        """
    )
    res = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path
    )
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr
    with pytest.raises(UsageError):
        api.open_run(tmp_path)
