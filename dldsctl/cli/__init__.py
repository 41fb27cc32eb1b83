"""The ``dldsctl`` command line: options, validation and printing; the work is done by the
layers below. Each module holds the commands of one area; ``app.py`` the application."""

from dldsctl.cli import demos, figures, trained, training  # noqa: F401 - they register commands
from dldsctl.cli.app import app, main, reflow_help

reflow_help()

__all__ = ["app", "main"]
