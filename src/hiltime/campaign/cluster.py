"""The Dask cluster a campaign runs on: a local one started and stopped here, or an existing one.

Without a scheduler address a :class:`distributed.LocalCluster` of worker *processes*
(one thread each: the analyzer and the model are CPU-bound) is started on this
machine and stopped when the campaign ends, also after an error or Ctrl-C.  With an
address (``tcp://host:8786``) the campaign connects to that scheduler and leaves the
cluster running.
"""

from __future__ import annotations

import logging
import os
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING

from ..errors import HiltimeError, ParameterError

if TYPE_CHECKING:
    from distributed import Client

#: How long to wait for the scheduler to answer and for its first worker to connect.
CONNECT_TIMEOUT_S = 30.0
#: --workers above this is surely a typo (each local worker is a process).
MAX_LOCAL_WORKERS = 512


class ClusterError(HiltimeError, RuntimeError):
    """The Dask cluster cannot be started or reached, or has no workers."""


def default_workers() -> int:
    """The core count this process may use (the local cluster's default size)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def check_workers(workers: int | None) -> None:
    if workers is not None and not 1 <= workers <= MAX_LOCAL_WORKERS:
        raise ParameterError(f"--workers: must be in 1..{MAX_LOCAL_WORKERS}, got {workers}")


@contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None) -> Iterator[Client]:
    """A :class:`distributed.Client`, closed (and a local cluster stopped) on exit.

    Parameters
    ----------
    scheduler
        Address of a running scheduler (``tcp://host:8786``); None = start a local cluster.
    workers
        Local cluster: its number of worker processes (default: the core count).
        Existing cluster: wait until at least this many workers are connected (default 1).

    Examples
    --------
    >>> with dask_client(workers=1) as client:          # doctest: +SKIP
    ...     client.submit(sum, [1, 2]).result()
    3
    """
    check_workers(workers)
    # imported here, not at the top: `hiltime analyze` need not load Dask
    from distributed import Client, LocalCluster  # noqa: F811 - the runtime import of the name typed above

    cluster: LocalCluster | None = None
    client: Client | None = None
    try:
        if scheduler is None:
            try:
                cluster = LocalCluster(n_workers=workers or default_workers(), threads_per_worker=1,
                                       processes=True, dashboard_address=":0", silence_logs=logging.CRITICAL,
                                       preload=["hiltime.campaign._worker_init"])  # workers ignore Ctrl-C
            except (OSError, RuntimeError) as exc:
                raise ClusterError(f"cannot start a local Dask cluster: {_one_line(exc)}") from None
            client = Client(cluster)
        else:
            if "://" not in scheduler and ":" not in scheduler:
                raise ParameterError(f"--scheduler: expected an address like tcp://host:8786, got {scheduler!r}")
            try:
                client = Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S}s")
            except (OSError, TimeoutError, ValueError) as exc:
                raise ClusterError(f"{scheduler}: cannot connect to the Dask scheduler: {_one_line(exc)}") from None
            try:
                client.wait_for_workers(workers or 1, timeout=CONNECT_TIMEOUT_S)
            except TimeoutError:
                have = len(client.scheduler_info().get("workers", {}))
                raise ClusterError(f"{scheduler}: {have} worker(s) connected to the scheduler, waited "
                                   f"{CONNECT_TIMEOUT_S:g} s for {workers or 1} (start them with `dask worker {scheduler}`)") from None
            check_hiltime_on_workers(client, scheduler)
        yield client
    finally:
        if client is not None:
            try:
                client.close(timeout=10)
            except Exception:  # noqa: BLE001 - closing after an error; the cluster goes next
                pass
        if cluster is not None:
            try:
                cluster.close(timeout=20)
            except Exception:  # noqa: BLE001
                pass


def _hiltime_version() -> str:
    import hiltime

    return str(hiltime.__version__)


def check_hiltime_on_workers(client: Client, scheduler: str) -> None:
    """Every worker must import hiltime; another version than ours is worth a warning."""
    from .. import __version__
    from ..errors import HiltimeWarning

    try:
        versions = client.run(_hiltime_version)
    except ImportError as exc:
        raise ClusterError(f"{scheduler}: a worker cannot import hiltime ({_one_line(exc)}): install it on every "
                           "worker machine, in the same version") from None
    other = {w: v for w, v in versions.items() if v != __version__}
    if other:
        w, v = next(iter(other.items()))
        warnings.warn(f"{scheduler}: {len(other)} worker(s) run hiltime {v} (e.g. {w}), this is {__version__}: "
                      "results may differ from a local run", HiltimeWarning, stacklevel=2)


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__
