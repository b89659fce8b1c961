"""Preloaded into the worker processes of the local cluster (``LocalCluster(preload=...)``).

Ctrl-C in a terminal sends SIGINT to the whole process group.  Only the command should act
on it (it cancels the tasks and stops the cluster, keeping what is done); a worker that
acted too would only print a KeyboardInterrupt traceback.  So the workers ignore it.
"""

from __future__ import annotations

import signal
from typing import Any


def dask_setup(worker: Any) -> None:
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread: nothing to do from here
        pass
