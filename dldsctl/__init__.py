"""dldsctl: reproduce and extend deep sequenced LDS (dLDS) policies on Metaworld.

Layers, bottom to top; a module imports only from its own and those before it here (checked by
tests/test_layers.py):
errors → files → toolchain → maths → env → lfd → training → runs → figures → api → cli.

The Python API (docs/api.md): ``open_run(path)`` and ``open_store(results)``.
"""

from dldsctl.api import Store, StoredRun, TrainedPolicy, open_run, open_store

__all__ = ["Store", "StoredRun", "TrainedPolicy", "open_run", "open_store"]
