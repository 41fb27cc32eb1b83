"""`dldsctl claims` on stores written from CSVs alone: each of the four verdicts, exact ties,
a claim over several tasks, missing runs, byte-identical files, and the docs' copy."""

from __future__ import annotations

import csv
from fractions import Fraction
from pathlib import Path

import pytest
import yaml
from helpers import metrics_row
from typer.testing import CliRunner

from dldsctl.cli import app
from dldsctl.figures import verdicts as vd
from dldsctl.figures.claim_spec import load_claims
from dldsctl.figures.spec import SpecError
from dldsctl.storage import config_file, metrics_file
from dldsctl.storage.address import RunAddress
from dldsctl.storage.config import resolve_config

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()
STEPS = 5000  # one iteration of 50 episodes a row


def spec(path: Path, claims: list[dict], seeds: int = 5) -> Path:
    """An experiments.yaml with one profile ``p`` and figure ``f``: PPO and dLDS on reach and
    push, and ``claims``."""
    doc = {
        "profiles": {"p": {"seeds": seeds, "steps": 4 * STEPS}},
        "figures": {
            "f": {
                "title": "f",
                "profile": "p",
                "metric": "success_rate",
                "tasks": ["reach-v2", "push-v2"],
                "variants": [{"algo": "ppo", "label": "PPO"}, {"algo": "dlds", "label": "dLDS"}],
            }
        },
        "claim_profiles": ["p"],
        "claims": claims,
    }
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def claim(cid: str, relation: str, **more) -> dict:
    base = {"id": cid, "quote": "words", "source": "§5.1", "figure": "f", "subject": "dLDS"}
    return {**base, "relation": relation, "against": ["PPO"], "measure": "final", **more}


def write_run(results: Path, algo: str, task: str, seed: int, successes: list[int]) -> None:
    """A finished run of 4 iterations whose iteration i has ``successes[i]`` of 50 episodes."""
    cfg = resolve_config(algo, task, seed, 4 * STEPS, {}, experiment="p")
    d = RunAddress.of(cfg).path(results)
    d.mkdir(parents=True)
    config_file.write_config(d, cfg)
    for i, s in enumerate(successes, start=1):
        row = metrics_row(i, s / 50)
        metrics_file.append_metrics(d, row)
    (d / "done").write_text("done\n")


def store_of(tmp_path: Path, runs: dict[tuple[str, str], list[list[int]]]) -> Path:
    results = tmp_path / "results"
    for (algo, task), seeds in runs.items():
        for seed, successes in enumerate(seeds):
            write_run(results, algo, task, seed, successes)
    return results


def decide(tmp_path: Path, claims: list[dict], runs, seeds: int = 5) -> tuple[dict, Path]:
    results = store_of(tmp_path, runs)
    path = spec(tmp_path / "experiments.yaml", claims, seeds)
    result = runner.invoke(app, ["claims", "--results", str(results), "--spec", str(path)])
    assert result.exit_code == 0, result.output
    rows = list(csv.DictReader((results / "figures" / "claims.csv").open()))
    verdicts = {r["claim"]: r["verdict"] for r in rows if r["task"] == "claim"}
    return verdicts, results


LEARNS = [[0, 20, 40, 50]] * 5  # final success 1.0
SOME = [[0, 5, 10, 15]] * 5  # final success 0.2
NOTHING = [[0, 0, 0, 0]] * 5


def test_holds_reversed_and_untestable(tmp_path):
    """dLDS learns reach and PPO does not: 'ahead' holds, 'behind' and 'level' are reversed; on
    push no run succeeds in one episode of ten: untestable (not shown: the next test)."""
    claims = [
        claim("ahead-reach", "ahead", tasks=["reach-v2"]),
        claim("behind-reach", "behind", tasks=["reach-v2"]),
        claim("ahead-push", "ahead", tasks=["push-v2"]),
        claim("level-reach", "level", tasks=["reach-v2"]),
    ]
    runs = {
        ("dlds", "reach-v2"): LEARNS,
        ("ppo", "reach-v2"): NOTHING,
        ("dlds", "push-v2"): [[0, 0, 0, 0], [0, 0, 0, 1], [0, 0, 1, 2], [0, 0, 0, 0], [0, 1, 1, 1]],
        ("ppo", "push-v2"): [[0, 0, 0, 1], [0, 0, 0, 0], [0, 0, 2, 1], [0, 0, 0, 0], [0, 0, 1, 0]],
    }
    verdicts, _ = decide(tmp_path, claims, runs)
    assert verdicts["ahead-reach"] == vd.HOLDS
    assert verdicts["behind-reach"] == vd.REVERSED
    assert verdicts["level-reach"] == vd.REVERSED  # one is ahead: not level
    # push: no run reaches 1 success in 10 episodes
    assert verdicts["ahead-push"] == vd.UNTESTABLE


def test_not_shown_names_the_seeds_that_would_decide(tmp_path):
    """Overlapping learners: neither direction is clear; the cell says how many seeds."""
    runs = {
        ("dlds", "push-v2"): [[0, 10, 20, 30], [0, 5, 10, 10], [0, 10, 30, 40]],
        ("ppo", "push-v2"): [[0, 10, 20, 25], [0, 5, 10, 15], [0, 10, 30, 35]],
        ("dlds", "reach-v2"): LEARNS[:3],
        ("ppo", "reach-v2"): LEARNS[:3],
    }
    verdicts, results = decide(tmp_path, [claim("c", "ahead", tasks=["push-v2"])], runs, seeds=3)
    assert verdicts["c"] == vd.NOT_SHOWN
    assert "seeds a cell would decide it" in (results / "figures" / "claims.md").read_text()


def test_equal_counts_tie_exactly_and_level_holds(tmp_path):
    """Runs with the same successes tie (P = 0.5 exactly, not a loss in the last bit), so two
    equal variants are level and neither is ahead."""
    runs = {("dlds", t): LEARNS for t in ("reach-v2", "push-v2")}
    runs |= {("ppo", t): LEARNS for t in ("reach-v2", "push-v2")}
    claims = [claim("level", "level"), claim("ahead", "ahead")]
    verdicts, results = decide(tmp_path, claims, runs)
    assert verdicts == {"level": vd.HOLDS, "ahead": vd.NOT_SHOWN}
    rows = list(csv.DictReader((results / "figures" / "claims.csv").open()))
    overall = [r for r in rows if r["claim"] == "level" and r["task"] == "all"]
    assert [float(r["value"]) for r in overall] == [0.5]
    assert (float(overall[0]["low"]), float(overall[0]["high"])) == (0.5, 0.5)


def test_ties_are_exact_where_float_means_differ():
    """139 of 150 successes as two float means that differ in the last bit still tie."""
    a, b = 0.9266666666666666, 0.9266666666666667
    assert a != b
    x = [Fraction(round(a * 150), 150)]
    y = [Fraction(round(b * 150), 150)]
    assert vd.improvement([(x, y)], "ahead", 1).value == 0.5


def test_a_claim_over_several_tasks_says_which_tasks_carry_it(tmp_path):
    """dLDS ahead on reach, untestable on push: the claim holds overall, carried by reach;
    the untestable task stays out of the overall statistic."""
    runs = {
        ("dlds", "reach-v2"): LEARNS,
        ("ppo", "reach-v2"): SOME,
        ("dlds", "push-v2"): NOTHING,
        ("ppo", "push-v2"): NOTHING,
    }
    verdicts, results = decide(tmp_path, [claim("two", "ahead")], runs)
    assert verdicts["two"] == vd.HOLDS
    md = (results / "figures" / "claims.md").read_text()
    assert "per task: reach holds, push untestable" in md


def test_fails_and_learns_against_the_threshold(tmp_path):
    """PPO fails reach where dLDS learns it; 'PPO learns reach' is reversed."""
    runs = {("dlds", "reach-v2"): LEARNS, ("ppo", "reach-v2"): NOTHING}
    runs |= {("dlds", "push-v2"): SOME, ("ppo", "push-v2"): SOME}
    claims = [
        claim("fails", "fails", subject="PPO", against=["dLDS"], tasks=["reach-v2"]),
        claim("learns", "learns", subject="PPO", against=["dLDS"], tasks=["reach-v2"]),
        claim("learns-push", "learns", subject="PPO", against=["dLDS"], tasks=["push-v2"]),
    ]
    verdicts, _ = decide(tmp_path, claims, runs)
    assert verdicts == {"fails": vd.HOLDS, "learns": vd.REVERSED, "learns-push": vd.HOLDS}


def test_missing_runs_are_named_and_the_exit_is_zero(tmp_path):
    """A claim whose runs the store lacks: no verdict, its runs named in claims-runs.csv, exit
    0; a claim with some of its seeds decides on those and says how many it lacks."""
    runs = {("dlds", "reach-v2"): LEARNS[:2], ("ppo", "reach-v2"): NOTHING[:2]}
    claims = [claim("reach", "ahead", tasks=["reach-v2"]), claim("push", "ahead", tasks=["push"])]
    verdicts, results = decide(tmp_path, claims, runs)
    assert verdicts["push"] == "no runs"
    assert verdicts["reach"] in vd.VERDICTS
    states = [
        (r["claim"], r["task"], r["state"])
        for r in csv.DictReader((results / "figures" / "claims-runs.csv").open())
    ]
    assert states.count(("push", "push-v3", "missing")) == 10
    assert states.count(("reach", "reach-v3", "read")) == 4
    assert states.count(("reach", "reach-v3", "missing")) == 6
    md = (results / "figures" / "claims.md").read_text()
    assert "6 of 10 runs lacking" in md
    assert "dldsctl reproduce f --profile p" in md


def test_a_second_call_writes_the_same_files_byte_for_byte(tmp_path):
    runs = {("dlds", "reach-v2"): SOME, ("ppo", "reach-v2"): [[0, 1, 2, 9]] * 5}
    _, results = decide(tmp_path, [claim("c", "ahead", tasks=["reach-v2"])], runs)
    files = ("claims.md", "claims.csv", "claims-runs.csv")
    first = {f: (results / "figures" / f).read_bytes() for f in files}
    path = tmp_path / "experiments.yaml"
    again = runner.invoke(app, ["claims", "--results", str(results), "--spec", str(path)])
    assert again.exit_code == 0
    assert first == {f: (results / "figures" / f).read_bytes() for f in files}


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"relation": "better"}, "relation"),
        ({"subject": "dLDS-x"}, "is not a label of f"),
        ({"measure": "speed"}, "measure"),
        ({"subject": ["dLDS", "PPO"], "against": []}, "expected a variant label"),
        ({"tasks": ["no-such-task"]}, "tasks"),
    ],
)
def test_a_malformed_claim_is_one_line_exit_2(tmp_path, change, message):
    results = tmp_path / "results"
    results.mkdir()
    path = spec(tmp_path / "experiments.yaml", [{**claim("c", "ahead"), **change}])
    result = runner.invoke(app, ["claims", "--results", str(results), "--spec", str(path)])
    assert result.exit_code == 2
    assert message in result.output and "Traceback" not in result.output


def test_every_claim_of_the_experiments_file_loads():
    """The repository's claims: every one valid, ids unique, the paper's §5.1 and §5.2."""
    doc = yaml.safe_load((ROOT / "experiments.yaml").read_text())
    claims = load_claims(doc, ROOT / "experiments.yaml")
    assert len({c.id for c in claims}) == len(claims) >= 20
    assert {c.figure for c in claims} >= {"fig2", "fig3", "fig4", "fig5", "fig6", "fig8", "fig9"}


def test_a_spec_without_claims_is_refused(tmp_path):
    with pytest.raises(SpecError, match="claims"):
        load_claims({"profiles": {}, "figures": {}}, tmp_path / "x.yaml")


def test_docs_results_holds_the_generated_claims_table():
    """docs/results.md's claims table is results/figures/claims.md, verbatim."""
    generated = (ROOT / "results" / "figures" / "claims.md").read_text()
    docs = (ROOT / "docs" / "results.md").read_text()
    begin, end = "<!-- claims.md begins -->\n", "<!-- claims.md ends -->"
    assert begin in docs and end in docs
    assert docs.split(begin, 1)[1].split(end, 1)[0] == generated
