"""Preloaded into the worker processes of the local cluster (``LocalCluster(preload=...)``).

Ctrl-C in a terminal sends SIGINT to the whole process group.  Only the command should act
on it (it cancels the tasks and stops the cluster, keeping what is done); a worker that
acted too would only print a KeyboardInterrupt traceback.  So the workers ignore it.

Nor should a worker write to the terminal: a task's error reaches the command as the
task's exception, and what a worker logs when the command stops the cluster under it
("Failed to communicate with scheduler during heartbeat", with a traceback, seen
after a Ctrl-C) is noise in the middle of the command's own one-line message.  The
cluster's ``silence_logs`` only lowers the handlers while the worker runs, and the
worker restores them while it closes, so the level is set on the logger, for the
life of the process.
"""

from __future__ import annotations

import logging
import signal
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from distributed import Worker


def dask_setup(worker: Worker) -> None:
    logging.getLogger("distributed").setLevel(logging.CRITICAL)
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread: nothing to do from here
        pass
