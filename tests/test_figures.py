"""experiments.yaml, plot, table, status and reproduce --dry-run on run stores written here."""

import csv
from pathlib import Path

import numpy as np
import pytest
import yaml
from helpers import assert_a_drawn_picture, assert_a_pdf, metrics_row, one_run_spec
from PIL import Image
from typer.testing import CliRunner

from dldsctl.cli import app
from dldsctl.storage import config_file, metrics_file
from dldsctl.storage.address import RunAddress
from dldsctl.storage.config import resolve_config

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "experiments.yaml"
runner = CliRunner()


def write_run(
    results: Path,
    algo: str,
    task: str,
    seed: int,
    success: list[float],
    overrides: dict | None = None,
    done: bool = True,
    profile: str = "lite",
) -> Path:
    cfg = resolve_config(algo, task, seed, 5000 * len(success), overrides or {}, experiment=profile)
    # the keys the profile's committed runs were made with (its `defaults`), not naming it
    baseline = yaml.safe_load(SPEC.read_text())["profiles"].get(profile, {}).get("defaults", {})
    cfg.update({k: v for k, v in baseline.items() if k in cfg})
    d = RunAddress.of(cfg).path(results)
    d.mkdir(parents=True)
    config_file.write_config(d, cfg)
    for i, s in enumerate(success, start=1):
        row = metrics_row(i, s, eval_success_rate=s if i == len(success) else "")
        metrics_file.append_metrics(d, row)
    if done:
        (d / "done").write_text("done\n")
    return d


def test_plot_writes_images_and_the_plotted_numbers(tmp_path, monkeypatch):
    """fig2 draws a line per variant at the mean over seeds inside a band that lies within the
    seeds' range (a point when they agree), writes PNG and PDF, and a CSV of what it drew."""
    from dldsctl.figures import plots

    curves = {0: [0.0, 0.2, 0.6], 1: [0.0, 0.4, 1.0], 2: [0.2, 0.6, 0.8]}
    for seed, s in curves.items():
        write_run(tmp_path, "dlds", "reach-v2", seed, s)
    write_run(tmp_path, "ppo", "reach-v2", 0, [0.0, 0.0, 0.2])
    spec = yaml.safe_load(SPEC.read_text())
    spec["profiles"]["lite"]["seeds"] = 3
    spec["figures"]["fig2"]["profiles"] = {"lite": {"tasks": ["reach-v2"]}}
    spec_path = tmp_path / "exp.yaml"
    spec_path.write_text(yaml.safe_dump(spec))
    drawn = []
    monkeypatch.setattr(plots.plt, "close", drawn.append)
    r = runner.invoke(app, ["plot", "fig2", "--results", str(tmp_path), "--spec", str(spec_path)])
    assert r.exit_code == 0, r.output
    fig_dir = tmp_path / "figures"
    assert Image.open(fig_dir / "fig2-lite.png").format == "PNG"
    assert (fig_dir / "fig2-lite.pdf").read_bytes().startswith(b"%PDF")
    assert (
        "missing" in r.output and "ppo/seed-1" in r.output and "dldsctl reproduce fig2" in r.output
    )
    (figure,) = drawn
    (panel,) = [ax for ax in figure.axes if ax.lines]
    lines = {line.get_label(): line for line in panel.lines}
    values = np.array(list(curves.values()))
    dlds = lines["dLDS (n=3) (3 seeds)"]
    np.testing.assert_allclose(dlds.get_xdata(), [50, 100, 150])
    np.testing.assert_allclose(dlds.get_ydata(), values.mean(axis=0))
    np.testing.assert_allclose(lines["PPO (1 seed)"].get_ydata(), [0.0, 0.0, 0.2])
    with open(fig_dir / "fig2-lite.csv") as f:
        rows = [row for row in csv.DictReader(f) if row["variant"] == "dlds"]
    assert [int(row["episodes"]) for row in rows] == [50, 100, 150]
    for i, row in enumerate(rows):
        assert row["seeds"] == "3"
        low, mean, high = (float(row[k]) for k in ("ci_low", "mean_success_rate", "ci_high"))
        assert mean == pytest.approx(values[:, i].mean())
        eps = 1e-12  # the bootstrap's means of equal numbers, up to rounding
        assert values[:, i].min() - eps <= low <= mean <= high <= values[:, i].max() + eps
        if values[:, i].std() > 0:
            assert low < mean < high
        else:
            assert low == pytest.approx(mean) == pytest.approx(high)
    t = runner.invoke(app, ["table", "fig2", "--results", str(tmp_path), "--spec", str(spec_path)])
    assert t.exit_code == 0, t.output
    md = (fig_dir / "fig2-lite-table.md").read_text()
    assert "| reach-v3 | dLDS (n=3) | 3 | 0.80" in md  # final evals 0.6, 1.0, 0.8


def test_plot_without_any_run_exits_2_naming_the_command(tmp_path):
    r = runner.invoke(app, ["plot", "fig3", "--results", str(tmp_path), "--spec", str(SPEC)])
    assert r.exit_code == 2
    assert "dldsctl reproduce fig3 --profile lite" in r.output


def test_every_figure_is_declared_and_fig2_lite_dry_run_lists_its_runs(tmp_path):
    r = runner.invoke(app, ["list", "figures"], catch_exceptions=False)
    doc = yaml.safe_load(SPEC.read_text())
    assert {f"fig{i}" for i in range(2, 10)} <= set(doc["figures"])
    assert all(f"fig{i}" in r.output for i in range(2, 10))
    r = runner.invoke(
        app,
        ["reproduce", "fig2", "--dry-run", "--results", str(tmp_path), "--spec", str(SPEC)],
        terminal_width=250,
    )
    assert r.exit_code == 0, r.output
    lite = doc["figures"]["fig2"]["profiles"]["lite"]["tasks"]
    seeds = doc["profiles"]["lite"]["seeds"]
    expected = len(lite) * 5 * seeds
    assert f"{expected} runs" in r.output
    for algo in ("ppo", "ppo-multi", "ndp", "ndp-res", "dlds"):
        assert r.output.count(f"/{algo}/seed-") == len(lite) * seeds
    assert not any(tmp_path.iterdir())  # nothing was run


def test_shared_runs_have_one_directory(tmp_path):
    from dldsctl.figures import spec as experiments

    doc = experiments.load(SPEC)
    fig2 = experiments.resolve_figure(doc, "fig2", "lite", SPEC)
    fig4 = experiments.resolve_figure(doc, "fig4", "lite", SPEC)
    dirs2 = {d for _, d in experiments.expand(fig2, tmp_path)}
    dirs4 = {d for _, d in experiments.expand(fig4, tmp_path)}
    assert tmp_path / "lite" / "reach-v3" / "dlds" / "seed-0" in dirs2 & dirs4
    assert tmp_path / "lite" / "reach-v3" / "dlds_units=5" / "seed-0" in dirs4


@pytest.mark.parametrize(
    "mutate,message",
    [
        (
            lambda d: d["figures"]["fig2"]["variants"][0].update(algo="ppx"),
            "fig2.variants[0].algo: unknown algorithm 'ppx'",
        ),
        (lambda d: d["figures"]["fig3"].update(tasks=["reech-v2"]), "fig3.tasks[0]"),
        (
            lambda d: d["figures"]["fig4"]["variants"][0].update(overrides={"unitz": 2}),
            "fig4.variants[0].overrides.unitz",
        ),
        (lambda d: d["figures"]["fig5"].pop("metric"), "fig5: missing 'metric'"),
        (
            lambda d: d["figures"]["fig6"]["variants"][0].update(overrides={"rollout": "five"}),
            "fig6.variants[0].overrides.rollout",
        ),
        (lambda d: d["profiles"]["lite"].update(seeds="two"), "seeds: expected an integer"),
        (lambda d: d["figures"]["fig7"].update(variants="dlds"), "fig7.variants: expected a list"),
        (
            lambda d: d["figures"]["lfd"].update(reference="dLDS + 11 demos"),
            "lfd.reference: 'dLDS + 11 demos' is not a variant's label",
        ),
        (lambda d: d["figures"]["lfd"].update(profile="lfdd"), "lfd.profile: no profile 'lfdd'"),
    ],
)
def test_validation_errors_name_file_figure_and_key(tmp_path, mutate, message):
    doc = yaml.safe_load(SPEC.read_text())
    mutate(doc)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(doc))
    named = message.split(".")[0].split(":")[0]
    fig = named if named in doc["figures"] else "fig2"
    r = runner.invoke(
        app, ["reproduce", fig, "--dry-run", "--spec", str(path), "--results", str(tmp_path)]
    )
    assert r.exit_code == 2, r.output
    assert str(path) in r.output and message in r.output


def test_malformed_yaml_is_one_line(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("figures: [unclosed\n")
    r = runner.invoke(app, ["status", "fig2", "--spec", str(path)])
    assert r.exit_code == 2 and "malformed YAML" in r.output


def test_status_shows_each_state(tmp_path):
    write_run(tmp_path, "dlds", "push-v2", 0, [0.1, 0.3])
    write_run(tmp_path, "dlds", "push-v2", 1, [0.1], done=False)
    failed = write_run(tmp_path, "dlds-nores", "push-v2", 0, [0.0], done=False)
    (failed / "error.log").write_text("Traceback (most recent call last):\nValueError: boom\n")
    r = runner.invoke(
        app, ["status", "fig5", "--results", str(tmp_path), "--spec", str(SPEC)], terminal_width=250
    )
    assert r.exit_code == 0, r.output
    lines = {
        tuple(c.strip() for c in ln.split("│")[1:5]): ln
        for ln in r.output.splitlines()
        if "│" in ln
    }
    assert "done" in lines[("push-v3", "dlds", "0", "done")]
    partial = lines[("push-v3", "dlds", "1", "partial")]
    assert "0.10" in partial and "min" in partial
    assert "ValueError: boom" in lines[("push-v3", "dlds-nores", "0", "failed")]
    assert ("push-v3", "dlds-nores", "1", "missing") in lines


def test_without_profile_a_figure_uses_its_own_and_status_shows_every_figure_so(tmp_path):
    """lfd names its profile (lfd); fig5 names none (lite)."""
    write_run(tmp_path, "dlds", "push-v2", 0, [0.1, 0.3], profile="lfd")
    write_run(tmp_path, "dlds", "push-v2", 1, [0.2, 0.4], profile="lite")
    rows = {}
    r = runner.invoke(
        app, ["status", "--results", str(tmp_path), "--spec", str(SPEC)], terminal_width=250
    )
    assert r.exit_code == 0, r.output
    assert "lfd (lfd)" in r.output and "fig5 (lite)" in r.output
    for ln in r.output.splitlines():
        cells = [c.strip() for c in ln.split("│")[1:5]]
        if len(cells) == 4:
            rows.setdefault(tuple(cells[:3]), set()).add(cells[3])
    assert rows[("push-v3", "dlds", "0")] == {"done", "missing"}  # lfd's run; fig5's lite seed 0
    assert rows[("push-v3", "dlds", "1")] == {"done", "missing"}  # fig5's run; lfd's seed 1
    dry = runner.invoke(
        app, ["reproduce", "lfd", "--dry-run", "--results", str(tmp_path), "--spec", str(SPEC)]
    )
    assert "lfd (lfd): 48 runs, 100000 env steps each" in dry.output, dry.output
    lite = runner.invoke(
        app,
        ["reproduce", "lfd", "--dry-run", "--profile", "lite", "--results", str(tmp_path)],
    )
    assert "lfd (lite): 32 runs, 50000 env steps each" in lite.output, lite.output


def test_a_profiles_overrides_reach_every_variant(tmp_path):
    from dldsctl.figures import spec as experiments

    doc = yaml.safe_load(SPEC.read_text())
    doc["profiles"]["tuned"] = {"seeds": 1, "steps": 1000, "overrides": {"clip": 0.2}}
    doc["figures"]["fig4"]["variants"][0]["overrides"] = {"clip": 0.3, "units": 7}
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump(doc))
    fig4 = experiments.resolve_figure(experiments.load(path), "fig4", "tuned", path)
    cfgs = [cfg for cfg, _ in experiments.expand(fig4, tmp_path)]
    assert {c["clip"] for c in cfgs} == {0.2, 0.3}
    assert all(c["clip"] == 0.3 for c in cfgs if c["units"] == 7)  # the variant's own wins
    assert all("clip=" in c["variant"] for c in cfgs)  # the run's name says what it ran
    doc["profiles"]["tuned"]["overrides"] = {"clipp": 0.2}
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(experiments.SpecError, match="profiles.tuned.overrides.clipp"):
        experiments.resolve_figure(experiments.load(path), "fig4", "tuned", path)


def test_a_dry_run_says_what_the_missing_runs_cost(tmp_path):
    """fig5 (lite: push, 2 seeds × 50,000 steps). Finished runs take 1 s per 5,000 steps."""
    write_run(tmp_path, "dlds", "push-v2", 0, [0.1] * 10)  # the rate on push
    write_run(tmp_path, "dlds-nores", "reach-v2", 0, [0.1] * 4)  # dlds-nores: another task's
    write_run(tmp_path, "dlds-nores", "push-v2", 0, [0.1] * 2, done=False)  # 40,000 steps left
    r = runner.invoke(
        app,
        ["reproduce", "fig5", "--dry-run", "--jobs", "1", "--results", str(tmp_path)],
        terminal_width=250,
    )
    assert r.exit_code == 0, r.output
    # 3 runs: 13 s (3 s start + 10 s), 11 s, 13 s, one after the other
    assert "to run: 3 runs (1 resuming), 140,000 env steps; about 0 min 37 s with --jobs 1" in (
        r.output
    )
    assert "from the rates of 2 finished runs (2 runs by the same algorithm's rate on other" in (
        r.output
    )
    r = runner.invoke(
        app, ["reproduce", "fig5", "--dry-run", "--jobs", "2", "--results", str(tmp_path)]
    )
    assert "about 0 min 24 s with --jobs 2" in r.output  # 13 + 11 on one worker, 13 on the other


def test_a_dry_run_of_long_eager_runs_advises_the_compiled_step(tmp_path):
    """paper (eager, 200 iterations a run) is told of compile=true; paper-setting, compiled
    already, and lite, whose runs are too short for the compile to pay, are not."""
    for profile, advised in (("paper", True), ("paper-setting", False), ("lite", False)):
        args = ["reproduce", "fig5", "--profile", profile, "--dry-run", "--results", str(tmp_path)]
        r = runner.invoke(app, args, terminal_width=250)
        assert r.exit_code == 0, r.output
        assert ("--set compile=true" in r.output) is advised, (profile, r.output)
    r = runner.invoke(
        app, ["reproduce", "fig5", "--profile", "paper", "--dry-run", "--results", str(tmp_path)]
    )
    assert "20 of these runs are eager and 25 iterations or longer" in " ".join(r.output.split())


@pytest.mark.slow
def test_table_aggregate_gives_rliables_numbers_computed_here_independently(tmp_path):
    """4 seeds × 2 tasks × 2 variants with known scores; every point estimate is recomputed
    here by hand (trimmed means, the optimality gap, pairwise comparisons), and every 95%
    interval holds its estimate."""
    rng = np.random.default_rng(3)
    tasks = ["reach-v3", "push-v3"]
    curves = {}  # (algo, task, seed) -> success rates of 4 iterations
    for algo in ("ppo", "dlds"):
        for task in tasks:
            for seed in range(4):
                s = list(np.round(rng.uniform(0, 1, 4) * 50) / 50)  # of 50 episodes each
                curves[(algo, task, seed)] = s
                # one goal variation: the expert's reference return is one episode, not 50
                write_run(tmp_path, algo, task, seed, s, overrides={"goals": "fixed"})
    spec = yaml.safe_load(SPEC.read_text())
    spec["profiles"]["lite"]["seeds"] = 4
    spec["profiles"]["lite"]["overrides"] = {"goals": "fixed"}
    spec["figures"]["fig2"]["profiles"] = {"lite": {"tasks": tasks}}
    spec["figures"]["fig2"]["variants"] = [
        {"algo": "ppo", "label": "PPO"},
        {"algo": "dlds", "label": "dLDS"},
    ]
    spec_path = tmp_path / "exp.yaml"
    spec_path.write_text(yaml.safe_dump(spec))
    args = ["table", "fig2", "--aggregate", "--results", str(tmp_path), "--spec", str(spec_path)]
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    with open(tmp_path / "figures" / "fig2-lite-aggregate.csv") as f:
        rows = list(csv.DictReader(f))
    got = {(x["kind"], x["measure"], x["task"], x["variant"], x["statistic"]): x for x in rows}

    def scores(algo: str, measure: str) -> np.ndarray:  # (runs, tasks)
        def train(s: list[float]) -> float:  # successes of the last 3 × 50 episodes
            return round(sum(x * 50 for x in s[-3:])) / 150

        pick = train if measure == "train" else (lambda s: s[-1])
        return np.array([[pick(curves[(algo, t, seed)]) for t in tasks] for seed in range(4)])

    def middle_mean(x: np.ndarray) -> float:  # IQM: drop the lowest and highest quarter
        x = np.sort(x.ravel())
        q = len(x) // 4
        return float(x[q : len(x) - q].mean())

    def p_improve(x: np.ndarray, y: np.ndarray) -> float:
        per_task = []
        for j in range(x.shape[1]):
            a, b = x[:, j][:, None], y[:, j][None, :]
            per_task.append(((a > b) + 0.5 * (a == b)).mean())
        return float(np.mean(per_task))

    labels = {"ppo": "PPO", "dlds": "dLDS"}
    for measure in ("train", "eval"):
        for algo, label in labels.items():
            x = scores(algo, measure)
            expect = {
                ("aggregate", "all", "iqm"): middle_mean(x),
                ("aggregate", "all", "optimality_gap"): float(np.mean(1 - np.minimum(x, 1))),
            }
            for j, task in enumerate(tasks):
                expect[("task", task, "mean")] = float(x[:, j].mean())
                expect[("task", task, "iqm")] = middle_mean(x[:, j])
            for (kind, task, stat), value in expect.items():
                row = got[(kind, measure, task, label, stat)]
                assert float(row["value"]) == pytest.approx(value, abs=1e-9), (measure, kind, stat)
                assert (
                    float(row["low"]) <= float(row["value"]) + 1e-12 <= float(row["high"]) + 2e-12
                )
        row = got[("improvement", measure, "all", "PPO", "P(dLDS > it)")]
        expected = p_improve(scores("dlds", measure), scores("ppo", measure))
        assert float(row["value"]) == pytest.approx(expected, abs=1e-9)
        assert 0 <= float(row["low"]) <= float(row["value"]) <= float(row["high"]) <= 1
    assert_a_drawn_picture(tmp_path / "figures" / "fig2-lite-profile.png")
    assert_a_pdf(tmp_path / "figures" / "fig2-lite-profile.pdf")
    with open(tmp_path / "figures" / "fig2-lite-profile.csv") as f:
        profiles = list(csv.DictReader(f))
    assert {row["variant"] for row in profiles} == {"PPO", "dLDS"}
    for row in profiles:
        low, high, fraction = (float(row[k]) for k in ("low", "high", "fraction"))
        assert 0 <= low <= high <= 1 and 0 <= fraction <= 1
    assert "Probability that dLDS improves" in r.output
    # the bootstrap is seeded: the same store gives the same intervals, to the bit
    first = (tmp_path / "figures" / "fig2-lite-aggregate.csv").read_bytes()
    assert runner.invoke(app, args).exit_code == 0
    assert (tmp_path / "figures" / "fig2-lite-aggregate.csv").read_bytes() == first
    # a figure's `reference` is the variant compared with the others
    spec["figures"]["fig2"]["reference"] = "PPO"
    spec_path.write_text(yaml.safe_dump(spec))
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    assert "Probability that PPO improves" in r.output
    with open(tmp_path / "figures" / "fig2-lite-aggregate.csv") as f:
        rows = {(x["measure"], x["variant"], x["statistic"]): x for x in csv.DictReader(f)}
    for measure in ("train", "eval"):
        row = rows[(measure, "dLDS", "P(PPO > it)")]
        expected = p_improve(scores("ppo", measure), scores("dlds", measure))
        assert float(row["value"]) == pytest.approx(expected, abs=1e-9)
    # --reps: fewer resamples, the same point estimates, other intervals; only with --aggregate
    full = {k: (v["value"], v["low"]) for k, v in rows.items()}
    quick = runner.invoke(app, [*args, "--reps", "100"])
    assert quick.exit_code == 0 and "(100 resamples)" in quick.output, quick.output
    with open(tmp_path / "figures" / "fig2-lite-aggregate.csv") as f:
        fewer = {(x["measure"], x["variant"], x["statistic"]): x for x in csv.DictReader(f)}
    assert {k: v["value"] for k, v in fewer.items()} == {k: v[0] for k, v in full.items()}
    assert {k: v["low"] for k, v in fewer.items()} != {k: v[1] for k, v in full.items()}
    alone = runner.invoke(app, ["table", "fig2", "--reps", "100", *args[3:]])
    assert alone.exit_code == 2 and "add --aggregate" in alone.output


def test_a_task_still_being_run_is_left_out_of_the_aggregate_not_shrinking_the_others():
    from dldsctl.figures.statistics import score_set

    run = {"train": 0.5, "eval": 1.0}
    cells = {("a", "PPO"): [run] * 3, ("a", "dLDS"): [run] * 3}
    cells.update({("b", "PPO"): [run] * 3, ("b", "dLDS"): [run] * 2})
    scores = score_set(cells, ["a", "b", "c"], ["PPO", "dLDS"])
    assert scores.tasks == ["a"] and scores.runs == 3
    assert scores.scores["train"]["dLDS"].shape == (3, 1)
    assert any("b: left out" in n and "unfinished" in n for n in scores.notes)
    assert any("c: left out" in n and "no finished run" in n for n in scores.notes)


def test_a_task_with_more_seeds_keeps_them_all_in_its_own_row():
    """Ten seeds on one task and three on another (paper-setting's task_seeds): the across-task
    statistics resample three runs a task, as rliable's matrices need; the task's own mean,
    IQM and interval use all ten."""
    from dldsctl.figures.statistics import per_task, score_set

    learnt = [{"train": 1.0, "eval": 1.0}] + [{"train": 0.0, "eval": 0.0}] * 9
    cells = {("hard", v): learnt for v in ("PPO", "dLDS")}
    cells.update({("easy", v): [{"train": 0.5, "eval": 1.0}] * 3 for v in ("PPO", "dLDS")})
    scores = score_set(cells, ["hard", "easy"], ["PPO", "dLDS"], {"hard": 10, "easy": 3})
    assert scores.tasks == ["hard", "easy"] and scores.runs == 3 and scores.most_runs == 10
    assert scores.scores["train"]["dLDS"].shape == (3, 2)
    assert scores.task_scores("train", "dLDS", "hard").shape == (10,)
    rows = {(r["task"], r["variant"], r["statistic"]): r for r in per_task(scores, "train", 200)}
    hard = rows[("hard", "dLDS", "mean")]
    assert hard["value"] == pytest.approx(0.1)  # one seed of ten, not one of the first three
    assert hard["low"] == 0.0 and hard["high"] < 0.4  # three runs would give [0, 1]
    assert rows[("easy", "PPO", "mean")]["value"] == 0.5
    assert any("hard / dLDS: 7 run(s)" in n and "per-task statistics" in n for n in scores.notes)


@pytest.mark.slow
def test_plot_and_status_work_from_outside_the_checkout(tmp_path, monkeypatch):
    """From another working directory the experiments file is the one beside --results (or
    --spec names it); with neither, one line says how to name it."""
    monkeypatch.chdir(tmp_path)
    committed = ROOT / "results"
    r = runner.invoke(app, ["status", "fig2", "--profile", "headline", "--results", str(committed)])
    assert r.exit_code == 0, r.output
    assert r.output.count("done") >= 105
    out = tmp_path / "figs"
    args = ["plot", "fig2", "--profile", "headline", "--results", str(committed), "--out", str(out)]
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    assert {p.name for p in out.iterdir()} >= {"fig2-headline.png", "fig2-headline.csv"}
    store_copy = tmp_path / "elsewhere" / "results"
    store_copy.mkdir(parents=True)
    r = runner.invoke(app, ["status", "fig2", "--results", str(store_copy)])
    assert r.exit_code == 2 and "--spec FILE" in r.output and "Traceback" not in r.output
    spec = tmp_path / "mine.yaml"
    spec.write_text(SPEC.read_text().replace("fig2:", "myfig:", 1))
    r = runner.invoke(app, ["list", "figures", "--spec", str(spec)])
    assert r.exit_code == 0 and "myfig:" in r.output and "fig2:" not in r.output


def test_a_users_spec_needs_no_lite_profile_when_the_profile_is_given(tmp_path):
    """A spec of one profile `p` whose figure names none: `--profile p` is enough; without it
    the one line says to give --profile."""
    path = one_run_spec(tmp_path / "mine.yaml", "ppo", "p", 1000)
    spec = yaml.safe_load(path.read_text())
    del spec["figures"]["one"]["profile"]
    path.write_text(yaml.safe_dump(spec))
    where = ["--spec", str(path), "--results", str(tmp_path / "r")]
    given = runner.invoke(app, ["status", "one", "--profile", "p", *where], terminal_width=250)
    assert given.exit_code == 0, given.output
    assert "missing" in given.output
    bare = runner.invoke(app, ["status", "one", *where])
    assert bare.exit_code == 2 and "give --profile (one of p)" in bare.output
