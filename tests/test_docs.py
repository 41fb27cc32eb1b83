"""The documentation that must not drift from the code."""

import re
from pathlib import Path

import click

from dldsctl.storage.config import BASE_DEFAULTS, KEY_MEANINGS, format_value, key_table
from dldsctl.training.algos import REGISTRY

ROOT = Path(__file__).resolve().parents[1]


def doc_key_table() -> list[tuple[str, str, str, str]]:
    """The rows of docs/store.md's config-key table."""
    text = _without_metrics_table((ROOT / "docs" / "store.md").read_text())
    rows = []
    for line in text.splitlines():
        if line.startswith("| `"):
            key, default, algos, meaning = (c.strip() for c in line.strip("|").split(" | "))
            rows.append((key.strip("`"), default, algos, meaning))
    return rows


METRICS_BEGIN, METRICS_END = "<!-- metrics columns begin -->\n", "<!-- metrics columns end -->"


def _without_metrics_table(text: str) -> str:
    return text[: text.index(METRICS_BEGIN)] + text[text.index(METRICS_END) :]


def test_the_metrics_column_table_of_the_docs_is_the_codes():
    from dldsctl.storage.metrics_row import markdown_table

    text = (ROOT / "docs" / "store.md").read_text()
    shown = text[text.index(METRICS_BEGIN) + len(METRICS_BEGIN) : text.index(METRICS_END)]
    assert shown == markdown_table()


def test_the_config_key_table_of_the_docs_is_the_codes():
    assert doc_key_table() == key_table()
    keys = [row[0] for row in doc_key_table()]
    options = {k for a in REGISTRY.values() for k in a.options}
    assert sorted(keys) == sorted({*BASE_DEFAULTS, *options}) == sorted(KEY_MEANINGS)
    defaults = dict((row[0], row[1]) for row in doc_key_table())
    assert defaults["learning_rate"] == format_value(BASE_DEFAULTS["learning_rate"]) == "0.0003"


def test_the_readme_stays_a_users_page():
    """A page a user reads through: set-up, tour, commands, where things go, results; the
    method, the store and the numbers' history live in docs/, each linked from it."""
    readme = (ROOT / "README.md").read_text()
    docs = sorted(p.stem for p in (ROOT / "docs").glob("*.md"))
    assert {"method", "store", "results", "api", "extending", "research-log"} <= set(docs)
    for doc in docs:
        assert f"docs/{doc}.md" in readme, f"docs/{doc}.md is not linked from the README"
    for path in re.findall(r"`((?:docs|examples|tests|dldsctl)/[\w./-]+)`", readme):
        assert (ROOT / path.rstrip("/")).exists(), f"README names {path}, which does not exist"


def test_every_command_line_of_the_readme_is_one_the_cli_takes():
    """A command the README shows, and each of its options, exists (``status --out`` did not)."""
    import typer.main

    from dldsctl.cli import app

    group = typer.main.get_command(app)
    readme = (ROOT / "README.md").read_text()
    lines = re.findall(r"dldsctl ([a-z]+)((?: [^#`\n]*)?)", readme)
    assert len(lines) >= 15
    for name, rest in lines:
        assert name in group.commands, f"README shows `dldsctl {name}`, which is no command"
        command = group.commands[name]
        if isinstance(command, click.Group) and rest.split():
            command = command.commands.get(rest.split()[0], command)
        options = {o for param in command.params for o in param.opts + param.secondary_opts}
        for option in re.findall(r"(?<![\w-])--[a-z][a-z-]*", rest):
            assert option in options, f"README shows `dldsctl {name} … {option}`, not an option"


def test_help_shows_the_defaults_it_spells_out():
    """Square brackets in a help text are rich markup unless escaped: an unescaped
    "[default: …]" vanishes from --help."""
    from typer.testing import CliRunner

    from dldsctl.cli import app

    runner = CliRunner()
    for command, shown in (
        ("run", "[default: 50000]"),
        ("plot", "[default: the figure's own profile key, else lite]"),
        ("plot", "[default: <results>/figures]"),
        ("status", "[default: every figure]"),
        ("extract", "[default: beside the demo]"),
    ):
        out = runner.invoke(app, [command, "--help"]).output  # boxed and wrapped at 80
        assert shown in " ".join(out.replace("│", " ").split()), (command, shown)


def test_help_wraps_a_paragraph_to_the_terminal_not_to_the_source_lines():
    """A command's docstring is wrapped at ~95 columns in the source; --help shows each of its
    paragraphs as one text that the terminal wraps, not the source's lines."""
    from typer.testing import CliRunner

    from dldsctl.cli import app

    wide = CliRunner().invoke(app, ["run", "--help"], env={"COLUMNS": "400"}).output
    lines = [line.strip() for line in wide.splitlines()]
    assert any(
        line.startswith("Finished runs are skipped")
        and line.endswith("the same command resumes them.")
        for line in lines
    ), wide
