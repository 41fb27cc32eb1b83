"""``python -m dldsctl.runs.worker``: one run in a process of its own, for the local backend.

Reads ``{"cfg": …, "directory": …, "tensorboard": …}`` as JSON on stdin, trains (or resumes)
the run with ``executor.run_job`` and prints its Outcome as the last line of stdout, after
``local.OUTCOME_MARKER``. Ctrl-C (SIGINT, forwarded by the parent) stops the run at a
clean point and reports it as interrupted.
"""

from __future__ import annotations

import dataclasses
import json
import signal
import sys
from pathlib import Path

from dldsctl.runs.executor import run_job
from dldsctl.runs.local import OUTCOME_MARKER


def main() -> None:
    request = json.loads(sys.stdin.read())
    outcome = run_job(
        request["cfg"], Path(request["directory"]), tensorboard=request.get("tensorboard", False)
    )
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a late Ctrl-C must not cut the report
    sys.stdout.write(OUTCOME_MARKER + json.dumps(dataclasses.asdict(outcome)) + "\n")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
