"""The store walk: every file and folder a store has, in turn replaced by a link to outside,
a folder (a plain file where a folder belongs), a FIFO and /dev/zero, under every command that
reads or writes the store. Each command ends within seconds with its work or one line, writes
nothing outside the store and loses nothing inside it.

The commands run in this process (the CLI's app, as a user's shell would run it, less the
interpreter's start-up), so that the 60 cases fit the test budget. The four commands that draw
figures or run episodes (`table --aggregate`, `plot`, `compare`, `evaluate`) are left out where
the replaced path is one that none of them reads (error.log, demos.npz, demos.json,
tensorboard/, the seed's lock, videos/): there they would redo the unchanged store's work, and
the five others still walk those paths.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from helpers import TINY, dldsctl, one_run_spec
from typer.testing import CliRunner

from dldsctl.cli import app

pytestmark = [pytest.mark.slow, pytest.mark.probe]

#: What may stand in a run's folder, and the store-level folders: (name, a folder?).
RUN_PATHS = (
    ("config.yaml", False),
    ("metrics.csv", False),
    ("checkpoint.pt", False),
    ("done", False),
    ("provenance.json", False),
    ("error.log", False),
    ("demos.npz", False),
    ("demos.json", False),
    ("tensorboard", True),
    ("checkpoints", True),
    ("videos", True),
)
STORE_PATHS = (("figures", True), ("references", True))
#: The run's paths that no figure-drawing or evaluating command reads.
UNREAD_BY_FIGURES = {
    "error.log",
    "demos.npz",
    "demos.json",
    "tensorboard",
    ".seed-0.lock",
    "videos",
}


def _draws_or_evaluates(args: list[str]) -> bool:
    return args[0] in ("plot", "compare", "evaluate") or "--aggregate" in args


#: A command must end within this many seconds (a hang on a FIFO would not).
LIMIT_S = 60


def _outside_link(path: Path, outside: Path, folder: bool) -> None:
    target = outside / ("folder" if folder else "file")
    path.symlink_to(target, target_is_directory=folder)


def _wrong_kind(path: Path, outside: Path, folder: bool) -> None:
    if folder:
        path.write_text("a file where a folder belongs\n")
    else:
        path.mkdir()


def _fifo(path: Path, outside: Path, folder: bool) -> None:
    os.mkfifo(path)


def _dev_zero(path: Path, outside: Path, folder: bool) -> None:
    path.symlink_to("/dev/zero")


KINDS: dict[str, Callable[[Path, Path, bool], None]] = {
    "link-outside": _outside_link,
    "wrong-kind": _wrong_kind,
    "fifo": _fifo,
    "dev-zero": _dev_zero,
}


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> tuple[Path, Path]:
    """A store with one finished run of the figure ``one`` (profile p) that kept the
    checkpoints of both its iterations, and the spec."""
    root = tmp_path_factory.mktemp("walk")
    spec = one_run_spec(root / "experiments.yaml", "ppo", "p", 1000, keep_checkpoints=1)
    res = dldsctl("reproduce", "one", "--spec", str(spec), "--results", str(root / "store"))
    assert res.returncode == 0, res.stderr
    return root / "store", spec


def _snapshot(root: Path) -> dict[str, bytes | str]:
    """Every entry under ``root``, not following links: a file's bytes, a link's target."""
    found: dict[str, bytes | str] = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            path = Path(dirpath) / name
            key = str(path.relative_to(root))
            if path.is_symlink():
                found[key] = f"-> {os.readlink(path)}"
            elif path.is_file():
                found[key] = path.read_bytes()
            elif not path.is_dir():
                found[key] = "special"
    return found


@contextlib.contextmanager
def _within(seconds: int) -> Iterator[None]:
    def expired(signum: int, frame: object) -> None:
        raise TimeoutError(f"the command took more than {seconds} s")

    previous = signal.signal(signal.SIGALRM, expired)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def _cases() -> list[tuple[str, bool, str, str]]:
    places = [("run", name, folder) for name, folder in RUN_PATHS]
    places += [("run", ".seed-0.lock", False), ("variant", "", True)]
    places += [("store", name, folder) for name, folder in STORE_PATHS]
    return [(where, name, folder, kind) for where, name, folder in places for kind in KINDS]


@pytest.mark.parametrize(
    ("where", "name", "folder", "kind"),
    _cases(),
    ids=[f"{w}-{n or 'folder'}-{k}" for w, n, _, k in _cases()],
)
def test_every_command_over_every_store_path(finished, tmp_path, where, name, folder, kind):
    source, spec = finished
    store = tmp_path / "store"
    shutil.copytree(source, store, symlinks=True)
    run = next(store.glob("p/reach-v3/*/seed-0"))
    outside = tmp_path / "outside"
    (outside / "folder").mkdir(parents=True)
    (outside / "file").write_text("not the store's\n")
    if where == "variant":  # the whole variant folder, its run inside, elsewhere
        shutil.copytree(run.parent, outside / "folder", dirs_exist_ok=True)
    path = {"run": run / name, "variant": run.parent, "store": store / name}[where]
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)
    KINDS[kind](path, outside, folder)
    before_outside, before_inside = _snapshot(outside), _snapshot(store)
    where_args = ["--results", str(store), "--spec", str(spec)]
    commands = [
        ["status", "one", *where_args],
        ["show", str(run)],
        ["table", "one", *where_args],
        ["table", "one", "--aggregate", "--reps", "100", *where_args],
        ["plot", "one", *where_args],
        ["compare", "p/reach-v3/*", "--results", str(store)],
        ["evaluate", str(run), "--episodes", "1"],
        ["export", str(run), "--out", str(tmp_path / "exported.pt")],
        ["run", "--algo", "ppo", "--task", "reach", "--steps", "1000", *TINY,
         "--experiment", "p", "--results", str(store)],
    ]  # fmt: skip
    if where == "run" and name in UNREAD_BY_FIGURES:
        commands = [c for c in commands if not _draws_or_evaluates(c)]
    runner = CliRunner()
    for args in commands:
        with _within(LIMIT_S):
            result = runner.invoke(app, args)
        said = f"{args[0]} ({where} {name} as {kind}): {result.output}"
        if result.exception is not None and not isinstance(result.exception, SystemExit):
            raise AssertionError(said) from result.exception
        assert result.exit_code in (0, 1, 2), said
        if result.exit_code:
            errors = [line for line in result.output.splitlines() if line.startswith("error:")]
            assert len(errors) == 1 and "Traceback" not in result.output, said
        assert _snapshot(outside) == before_outside, f"wrote outside the store: {said}"
        after = _snapshot(store)
        for key, content in before_inside.items():
            assert key in after, f"{key} was lost: {said}"
            if isinstance(content, bytes) and isinstance(after[key], bytes):
                assert len(after[key]) >= len(content), f"{key} was cut: {said}"
