"""`python -m dldsctl` runs the command line."""

from dldsctl.cli import main

main()
