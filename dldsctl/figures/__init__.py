"""Figures: experiments.yaml (the paper's figures as data), aggregation over seeds, the
plots and tables. May import runs/, training/ and below; never cli.py."""

from pathlib import Path

#: The experiments file and the profile that the figure commands use unless told otherwise.
DEFAULT_FILE = Path("experiments.yaml")
DEFAULT_PROFILE = "lite"
