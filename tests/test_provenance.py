"""Every run records what made it: versions, commit, CPU; `done` covers it, `show` prints it,
and resume, `run --from` and `evaluate` say in one line when today's software differs."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from helpers import TINY, dldsctl

from dldsctl.storage import store

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def made(tmp_path_factory) -> Path:
    """A finished two-iteration PPO run on reach."""
    root = tmp_path_factory.mktemp("store")
    args = ["run", "--algo", "ppo", "--task", "reach", "--steps", "1000", *TINY]
    res = dldsctl(*args, "--results", str(root))
    assert res.returncode == 0, res.stderr
    return next(root.rglob("done")).parent


def test_a_new_run_records_versions_commit_and_cpu_under_done(made, tmp_path):
    record = json.loads((made / "provenance.json").read_text())["made_with"]
    import torch

    assert record["torch"] == torch.__version__
    assert record["python"] and record["cpu"] and record["torch_threads"] == 1
    for package in ("numpy", "mujoco", "metaworld", "gymnasium", "dldsctl"):
        assert record[package] != "not installed"
    if (ROOT / ".git").exists():
        assert len(record["git_commit"]) == 40 and record["git_dirty"] in (True, False)
    shown = dldsctl("show", str(made))
    assert shown.returncode == 0 and record["cpu"][:20] in shown.stdout
    copy = tmp_path / "copy"
    shutil.copytree(made, copy)
    (copy / "provenance.json").write_text(json.dumps({"made_with": {**record, "torch": "1.0"}}))
    assert store.run_state(copy) == "damaged"  # done's digest covers it


def test_other_software_is_one_line_on_resume_run_from_and_evaluate(made, tmp_path):
    """A partial run made by another torch: resuming it says so and goes on; so do `run
    --from` and `evaluate`."""
    results = tmp_path / "results"
    run = results / made.relative_to(made.parents[3])
    shutil.copytree(made, run)
    (run / "done").unlink()
    record = json.loads((run / "provenance.json").read_text())
    record["made_with"]["torch"] = "1.0"
    (run / "provenance.json").write_text(json.dumps(record))
    args = ["run", "--algo", "ppo", "--task", "reach", "--steps", "1500", *TINY]
    res = dldsctl(*args, "--results", str(results))
    assert res.returncode == 0, res.stderr
    assert "made with other software (torch 1.0 →" in res.stdout + res.stderr
    resumed = json.loads((run / "provenance.json").read_text())
    assert resumed["made_with"]["torch"] == "1.0"
    assert resumed["resumed_with"][0]["from_iteration"] == 2
    evaluated = dldsctl("evaluate", str(run), "--episodes", "1")
    assert evaluated.returncode == 0
    assert "made with other software" in evaluated.stdout + evaluated.stderr
    again = dldsctl("run", "--from", str(run), "--results", str(tmp_path / "again"))
    assert again.returncode == 0, again.stderr
    assert "made with other software (torch 1.0 →" in again.stdout + again.stderr


def test_a_run_made_before_provenance_reads_unknown(made, tmp_path):
    old = tmp_path / "old"
    shutil.copytree(made, old)
    (old / "provenance.json").unlink()
    (old / "done").write_text("2 iterations\n")  # a done of the time, without digests
    shown = dldsctl("show", str(old))
    assert shown.returncode == 0 and "unknown" in shown.stdout
    assert store.run_state(old) == "done"
