"""`dldsctl demo` and `dldsctl extract` as a user runs them, on the real Metaworld expert."""

import json
from pathlib import Path

import numpy as np
import pytest
from helpers import assert_a_drawn_picture
from typer.testing import CliRunner

from dldsctl.cli import app

runner = CliRunner()


@pytest.fixture(scope="module")
def reach_demo(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("demo") / "d.npy"
    result = runner.invoke(app, ["demo", "--task", "reach-v2", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "alias" in result.output and "succeeded at step" in result.output
    return out


def test_demo_saves_hand_positions_until_success(reach_demo):
    y = np.load(reach_demo)
    assert y.ndim == 2 and y.shape[1] == 3 and 10 < len(y) <= 101
    assert y.dtype == np.float64
    assert np.linalg.norm(y[-1] - y[0]) > 0.05  # the hand moved towards the goal


def test_demo_with_several_episodes_writes_an_npz(tmp_path):
    result = runner.invoke(
        app, ["demo", "--task", "push", "--episodes", "2", "--out", str(tmp_path / "p.npy")]
    )
    assert result.exit_code == 0, result.output
    with np.load(tmp_path / "p.npz") as z:
        assert sorted(z.keys()) == ["actions", "hand", "obs", "rewards", "success", "task"]
        assert z["hand"].shape == (2, 101, 3) and str(z["task"]) == "push-v3"
        np.testing.assert_array_equal(z["hand"], z["obs"][..., :3])


def test_extract_writes_the_three_files(reach_demo, tmp_path):
    out = tmp_path / "fit"
    result = runner.invoke(app, ["extract", str(reach_demo), "--units", "3", "--out", str(out)])
    assert result.exit_code == 0, result.output
    doc = json.loads((out / "fit.json").read_text())
    y = np.load(reach_demo)
    assert doc["T"] == len(y) and doc["dim"] == 3 and len(doc["units"]) == 3
    assert doc["units"][0]["start"] == 0 and doc["units"][-1]["end"] == len(y) - 1
    for a, b in zip(doc["units"], doc["units"][1:], strict=False):
        assert a["end"] == b["start"]
    for u in doc["units"]:
        assert all(-1 < e < 0 for e in u["eigenvalues"])
        assert np.allclose(u["goal"], y[u["end"]])
        assert u["one_step_mse"] < 1e-4
        segment, r, goal = y[u["start"] : u["end"] + 1], np.array(u["R"]), np.array(u["goal"])
        rollout = [segment[0]]
        for _ in range(len(segment) - 1):  # Eq. 7 open loop: y ← y + R (y − g)
            rollout.append(rollout[-1] + r @ (rollout[-1] - goal))
        np.testing.assert_allclose(u["rollout_mse"], ((np.array(rollout) - segment) ** 2).mean())
        assert set(u["least_squares"]) == {"R", "eigenvalues", "stable", "one_step_mse"}
    with np.load(out / "fit.npz") as z:
        assert (
            z["Q"].shape == (3, 3, 3) and z["Lambda"].shape == (3, 3) and z["R"].shape == (3, 3, 3)
        )
    assert_a_drawn_picture(out / "fit.png")


def _segment_residual(y: np.ndarray, start: int, end: int) -> float:
    """The one-step squared error of Eq. 6's least-squares unit on rows start…end."""
    seg = y[start : end + 1]
    x, d = seg[:-1] - seg[-1], seg[1:] - seg[:-1]
    r_t, *_ = np.linalg.lstsq(x, d, rcond=None)
    return float(((x @ r_t - d) ** 2).sum())


def test_extract_auto_segments_and_csv_input(reach_demo, tmp_path):
    """--segment auto puts the breakpoints where the least-squares units fit best (no worse
    than equal segments), and the demo as CSV gives the fit its .npy gives."""
    from dldsctl.maths.lds import auto_segments, equal_segments

    y = np.load(reach_demo)
    csv = tmp_path / "csv" / "d.csv"
    csv.parent.mkdir()
    np.savetxt(csv, y, delimiter=",")
    fits = {}
    for name, source in (("csv", csv), ("npy", reach_demo)):
        out = tmp_path / f"fit-{name}"
        args = ["extract", str(source), "--units", "2", "--segment", "auto", "--out", str(out)]
        result = runner.invoke(app, args)
        assert result.exit_code == 0, result.output
        fits[name] = json.loads((out / "fit.json").read_text())["units"]
    assert len(fits["csv"]) == 2
    for a, b in zip(fits["csv"], fits["npy"], strict=True):
        assert (a["start"], a["end"]) == (b["start"], b["end"])
        np.testing.assert_allclose(a["R"], b["R"], rtol=1e-12)
        np.testing.assert_allclose(a["goal"], b["goal"], rtol=1e-12)
    found = [(u["start"], u["end"]) for u in fits["csv"]]
    assert found == [tuple(s) for s in auto_segments(y, 2)]
    auto = sum(_segment_residual(y, a, b) for a, b in found)
    equal = sum(_segment_residual(y, a, b) for a, b in equal_segments(len(y), 2))
    assert auto <= equal


def bad(tmp_path: Path, name: str, data) -> Path:
    path = tmp_path / name
    if isinstance(data, bytes):
        path.write_bytes(data)
    else:
        np.save(path, data)
    return path


@pytest.mark.parametrize(
    "name,data,message",
    [
        ("text.npy", b"hello", "not a numeric array"),
        ("strings.npy", np.array([["a", "b"], ["c", "d"]]), "not a numeric array"),
        ("flat.npy", np.zeros(10), "dimension"),
        ("nan.npy", np.array([[0.0, 1.0, np.nan]] * 10), "NaN or inf"),
        ("short.npy", np.random.default_rng(0).normal(size=(4, 3)), "too few"),
        ("still.npy", np.ones((20, 3)), "singular"),
    ],
)
def test_extract_bad_demo_is_one_line_exit_2_nothing_written(tmp_path, name, data, message):
    path = bad(tmp_path, name, data)
    result = runner.invoke(app, ["extract", str(path)])
    assert result.exit_code == 2
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0]
    assert not (tmp_path / "fit.json").exists()


def test_extract_missing_file_and_bad_units(tmp_path, reach_demo):
    r = runner.invoke(app, ["extract", str(tmp_path / "none.npy")])
    assert r.exit_code == 2 and "not found" in r.output
    r = runner.invoke(app, ["extract", str(reach_demo), "--units", "0"])
    assert r.exit_code == 2 and "at least 1" in r.output
    r = runner.invoke(app, ["extract", str(reach_demo), "--units", "1000", "--out", str(tmp_path)])
    assert r.exit_code == 2 and "rows" in r.output
    assert not (tmp_path / "fit.json").exists()


def test_unwritable_output_and_unknown_task(tmp_path, reach_demo):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    r = runner.invoke(app, ["extract", str(reach_demo), "--out", str(blocker / "sub")])
    assert r.exit_code == 2 and "cannot write" in r.output
    r = runner.invoke(app, ["demo", "--task", "reech-v2", "--out", str(tmp_path / "d.npy")])
    assert r.exit_code == 2 and "reach-v3" in r.output


def test_the_clis_choices_are_the_ones_the_library_accepts():
    """Each choice-valued option offers exactly what its module accepts (the CLI keeps its own
    copies so that a mistyped value is answered before torch loads)."""
    from dldsctl.cli import options
    from dldsctl.lfd.demos import DEMO_GOAL_CHOICES
    from dldsctl.lfd.fitting import SEGMENTS
    from dldsctl.maths.unit_fit import LOSSES
    from dldsctl.runs.service import BACKENDS

    for enum, library in [
        (options.DemoGoals, DEMO_GOAL_CHOICES),
        (options.Segment, SEGMENTS),
        (options.Loss, LOSSES),
        (options.Backend, BACKENDS),
    ]:
        assert tuple(member.value for member in enum) == library, enum.__name__
