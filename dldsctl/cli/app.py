"""The command-line application: its group, consoles and one-line errors, help text reflowed
to the terminal, and the entry point."""

from __future__ import annotations

import errno
import inspect
import logging
import os
import platform
import re
import signal
import sys
from typing import Any

import typer
from rich.console import Console
from rich.markup import escape

from dldsctl.errors import Interrupted, UsageError, library_memory_message

#: The order ``dldsctl --help`` lists the commands in.
COMMAND_ORDER = (
    "demo",
    "extract",
    "run",
    "bench",
    "reproduce",
    "plot",
    "status",
    "table",
    "render",
    "evaluate",
    "export",
    "convert-checkpoint",
    "list",
)


class _Group(typer.core.TyperGroup):
    """Turns UsageError anywhere below into one line on stderr and exit code 2, and Ctrl-C
    into one line and exit code 130 (runs are left partial, to resume)."""

    def list_commands(self, ctx):  # type: ignore[no-untyped-def]
        """The commands in the order of a session's work (not of their modules' imports)."""
        names = super().list_commands(ctx)
        return sorted(names, key=lambda n: COMMAND_ORDER.index(n) if n in COMMAND_ORDER else 99)

    def invoke(self, ctx):  # type: ignore[no-untyped-def]
        try:
            return super().invoke(ctx)
        except UsageError as exc:
            one_line(str(exc))
            raise typer.Exit(2) from None
        except Interrupted as exc:
            partial = sum(o.status == "interrupted" for o in exc.outcomes)
            one_line(
                f"interrupted: {partial} run(s) left partial; the same command resumes them",
                "stopped:",
            )
            raise typer.Exit(130) from None
        except KeyboardInterrupt:
            one_line("interrupted", "stopped:")
            raise typer.Exit(130) from None
        except OSError as exc:
            if exc.errno == errno.ENAMETOOLONG:
                one_line(f"{exc.filename}: {exc.strerror}")
                raise typer.Exit(2) from None
            if exc.errno not in _MACHINE_ERRNOS:
                raise
            where = f"{exc.filename}: " if exc.filename else ""
            one_line(f"{where}{exc.strerror} (nothing was left half-written)")
            raise typer.Exit(1) from None
        except MemoryError:
            one_line("out of memory (a smaller batch_size or hidden_sizes needs less)")
            raise typer.Exit(1) from None
        except ImportError as exc:
            message = library_memory_message(str(exc))
            if message is None:
                raise
            one_line(message)
            raise typer.Exit(1) from None


#: What the machine (not the input) refuses: a full disk or quota, a read-only folder or one
#: without permission, too many open files.
_MACHINE_ERRNOS = {
    errno.ENOSPC,
    errno.EDQUOT,
    errno.EROFS,
    errno.EACCES,
    errno.EPERM,
    errno.EMFILE,
    errno.ENFILE,
}


def _is_terminal(stream: Any) -> bool:
    """Whether ``stream`` is a terminal (False for a closed one, ``>&-``, which is None)."""
    return stream is not None and stream.isatty()


err_console = Console(stderr=True)
# Piped output (logs, grep, tests) gets wide tables instead of elided cells.
console = Console(width=None if _is_terminal(sys.stdout) else 200)
app = typer.Typer(
    cls=_Group,
    name="dldsctl",
    help="Train, compare and inspect deep sequenced LDS (dLDS) policies on Metaworld "
    "(paper: 'Deep Sequenced Linear Dynamical Systems for Manipulation Policy Learning').",
    rich_markup_mode="rich",
    context_settings={"help_option_names": ["-h", "--help"]},
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)


def one_line(message: str, label: str = "error:") -> None:
    """``message`` as one line on stderr, after a red ``label`` (the message is not markup:
    its square brackets print as they are)."""
    text = escape(" ".join(message.split()))
    err_console.print(f"[red]{label}[/red] {text}", highlight=False, soft_wrap=True)


def warn(lines: list[str]) -> None:
    for line in lines:
        one_line(line, "[yellow]warning:[/yellow]")


def note_alias(task: str) -> str:
    """The Metaworld 3 name of ``task``, saying so when the user gave an alias."""
    from dldsctl.env.metaworld import resolve_task

    t = resolve_task(task)
    if t.is_alias:
        console.print(f"'{t.requested}' is an alias of Metaworld 3's '{t.name}'")
    return t.name


def execution_of(
    jobs: int | None, backend: str, scheduler: str | None, shared: bool, tensorboard: bool
) -> Any:
    from dldsctl.runs.service import Execution

    return Execution(jobs, backend, scheduler, shared, tensorboard)


def finish(outcomes: list) -> None:
    """The summary table; exit 2 if the store refused a run, 1 if a run failed."""
    from dldsctl.runs.display import summary_table
    from dldsctl.runs.jobs import RunStatus

    console.print(summary_table(outcomes))
    refused = [o for o in outcomes if o.status == RunStatus.REFUSED]
    for o in refused:
        one_line(o.message)
    if refused:
        raise typer.Exit(2)
    if any(o.status == RunStatus.FAILED for o in outcomes):
        raise typer.Exit(1)


def usable_streams() -> None:
    """Output is never why a command fails: a closed stdout or stderr (``>&-``) becomes the
    null device, and a character that the stream's encoding lacks (``PYTHONIOENCODING=ascii``,
    the C locale) is written as a backslash escape instead of raising."""
    for name in ("stdout", "stderr"):
        stream = getattr(sys, name)
        if stream is None:
            setattr(sys, name, open(os.devnull, "w"))  # noqa: SIM115 (open for the process)
        elif hasattr(stream, "reconfigure"):
            stream.reconfigure(errors="backslashreplace")


#: The values of MUJOCO_GL that MuJoCo accepts on this system (``mujoco/gl_context.py``
#: raises a RuntimeError at ``import mujoco`` for any other).
_MUJOCO_GL_VALUES = (
    "disable",
    "disabled",
    "off",
    "false",
    "0",
    "enable",
    "enabled",
    "on",
    "true",
    "1",
    "glfw",
) + {"Linux": ("glx", "egl", "osmesa"), "Windows": ("wgl",), "Darwin": ("cgl",)}.get(
    platform.system(), ()
)


def check_mujoco_gl() -> None:
    """UsageError for a MUJOCO_GL that would make ``import mujoco`` fail (in every command
    that steps an env, not only ``render``), before any work."""
    value = os.environ.get("MUJOCO_GL", "").lower().strip()
    if value and value not in _MUJOCO_GL_VALUES:
        renderers = [v for v in _MUJOCO_GL_VALUES if v in ("egl", "osmesa", "glfw", "glx")]
        raise UsageError(
            f"MUJOCO_GL={os.environ['MUJOCO_GL']}: MuJoCo takes {', '.join(renderers)} "
            "(or unset it)"
        )


def _interrupt(signum: int, frame: object) -> None:
    """SIGTERM's handler: the Ctrl-C path (runs stopped at a clean point, left partial)."""
    raise KeyboardInterrupt


_LIST_ITEM = re.compile(r"^(- |\* |\d+\. )")


def _reflowed(doc: str) -> str:
    """A command's docstring with each paragraph and each list item on one line: Typer's rich
    mode keeps a docstring's line breaks, which a terminal narrower than the source's lines
    turns into ragged text."""
    paragraphs = []
    for paragraph in inspect.cleandoc(doc).split("\n\n"):
        lines: list[str] = []
        for line in paragraph.splitlines():
            line = line.strip()
            if lines and not _LIST_ITEM.match(line):
                lines[-1] = f"{lines[-1]} {line}"
            else:
                lines.append(line)
        paragraphs.append("\n".join(lines))
    return "\n\n".join(paragraphs)


def reflow_help() -> None:
    """Every registered command's help, reflowed (``_reflowed``)."""
    for command in app.registered_commands:
        command.help = _reflowed(command.help or inspect.getdoc(command.callback) or "")


def _one_line_record(record: logging.LogRecord) -> bool:
    """A library's log record as its message alone, without the traceback it may carry (e.g.
    distributed's client, closing after the scheduler is lost, logs its cancelled tasks'):
    dldsctl says in one line what such a failure means."""
    if not record.name.startswith("dldsctl"):
        record.exc_info = record.exc_text = record.stack_info = None
    return True


def main() -> None:
    """Entry point of the `dldsctl` console script.

    Every error a user can cause ends as one line on stderr: UsageError and click's own usage
    errors with exit code 2, Ctrl-C with exit code 130 (runs left partial, to resume). SIGTERM
    (`kill`, a job scheduler's stop) is Ctrl-C: the runs stop at once, partial, not failed.
    """
    from typer.exceptions import TyperException

    usable_streams()
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    for handler in logging.getLogger().handlers:
        handler.addFilter(_one_line_record)
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        check_mujoco_gl()
    except UsageError as exc:
        one_line(str(exc))
        sys.exit(2)
    try:
        code = app(standalone_mode=False)
    except TyperException as exc:  # click's usage errors: unknown option, missing argument, …
        ctx = getattr(exc, "ctx", None)
        hint = f" (see: {ctx.command_path} --help)" if ctx is not None else ""
        if exc.format_message():  # empty for a bare `dldsctl`, which prints its help
            one_line(f"{exc.format_message()}{hint}")
        code = getattr(exc, "exit_code", 2)
    except typer.Abort:
        one_line("interrupted", "stopped:")
        code = 130
    sys.exit(code if isinstance(code, int) else 0)
