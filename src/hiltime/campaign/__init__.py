"""Campaigns at scale on Dask: many runs (:func:`run_batch`) and the model's design space (:func:`run_sweep`).

- :mod:`.cluster` the Dask client: a local cluster of worker processes, or an existing scheduler
- :mod:`.runs`    one run directory -> a small :class:`RunResult` (what a worker sends back)
- :mod:`.batch`   ``hiltime batch``: the campaign directory, resumable
- :mod:`.sweep`   ``hiltime sweep``: grid points x replications of the latency model
- :mod:`.report`  the campaign's and the sweep's HTML and PDF
"""

from __future__ import annotations

from .batch import Campaign, run_batch
from .cluster import ClusterError, dask_client
from .runs import RunResult, process_run
from .sweep import Sweep, parse_grid, run_sweep

__all__ = ["Campaign", "ClusterError", "RunResult", "Sweep", "dask_client", "parse_grid", "process_run",
           "run_batch", "run_sweep"]
