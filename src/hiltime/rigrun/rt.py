"""Real-time helpers for the rig's periodic loops.

A loop wakes at absolute ``CLOCK_MONOTONIC`` deadlines (never "sleep one
period", which accumulates every wake-up's lateness).  The coarse part of the
wait is ``clock_nanosleep(TIMER_ABSTIME)`` (through libc) or a ``select`` on the
receive socket with a timeout recomputed from the absolute deadline, so the
socket is drained while waiting; the last ``spin_ns`` are a busy-wait, which is
what brings the wake-up lateness below 100 µs on a loaded machine.

Examples
--------
>>> import time
>>> t0 = time.monotonic_ns() + 1_000_000
>>> sleep_until(t0)
>>> time.monotonic_ns() >= t0
True
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import select
import socket
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

CLOCK_MONOTONIC = 1
TIMER_ABSTIME = 1


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def _load_clock_nanosleep() -> Any:
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        fn = libc.clock_nanosleep
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec), ctypes.POINTER(_Timespec)]
    fn.restype = ctypes.c_int
    return fn


_clock_nanosleep = _load_clock_nanosleep()


def sleep_until(deadline_ns: int) -> None:
    """Sleep until ``time.monotonic_ns() >= deadline_ns`` (absolute deadline).

    Uses ``clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`` when libc has it
    (restarted after signals), else ``time.sleep`` on the remaining time.
    """
    if _clock_nanosleep is not None:
        ts = _Timespec(deadline_ns // 1_000_000_000, deadline_ns % 1_000_000_000)
        while time.monotonic_ns() < deadline_ns:
            if _clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, ctypes.byref(ts), None) not in (0, 4):
                break  # not EINTR: fall through to the portable loop
        else:
            return
    while (remaining := deadline_ns - time.monotonic_ns()) > 0:
        time.sleep(remaining / 1e9)


PR_SET_PDEATHSIG = 1


def wait_draining(sock: socket.socket, drain: Callable[[], None], deadline_ns: int, spin_ns: int) -> None:
    """Call ``drain`` whenever ``sock`` is readable until the absolute monotonic ``deadline_ns``;
    busy-wait the last ``spin_ns`` (a receive buffer's wait for its next tick)."""
    while (remaining := deadline_ns - spin_ns - time.monotonic_ns()) > 0:
        try:
            readable, _, _ = select.select([sock], [], [], remaining / 1e9)
        except InterruptedError:
            readable = [sock]
        if readable:
            drain()
    while time.monotonic_ns() < deadline_ns:
        pass


def parent_death_signal(signum: int = 15) -> None:
    """In a child before exec: get ``signum`` (default SIGTERM) when the parent dies.

    A safety net for a parent killed with SIGKILL (its cleanup cannot run);
    it survives ``exec`` (``ip netns exec`` included).  Silently does nothing
    where prctl is unavailable.
    """
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signum, 0, 0, 0)
    except (OSError, AttributeError):
        pass


def capture_death_signal() -> None:
    """:func:`parent_death_signal` with SIGINT: tcpdump then flushes and exits cleanly."""
    parent_death_signal(2)


@dataclass(frozen=True)
class SchedInfo:
    """What scheduling the process actually got."""

    policy: str  # "SCHED_FIFO" or "SCHED_OTHER"
    priority: int
    note: str  # why FIFO was not obtained, or ""


def set_realtime(priority: int) -> SchedInfo:
    """Try SCHED_FIFO at ``priority``; fall back silently to the default policy.

    ``priority <= 0`` asks for no real-time scheduling.  The result says what
    was obtained and why not, so the caller can report it.
    """
    if priority <= 0:
        return SchedInfo("SCHED_OTHER", 0, "real-time scheduling not requested")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        return SchedInfo("SCHED_OTHER", 0, f"SCHED_FIFO refused: {exc}")
    return SchedInfo("SCHED_FIFO", priority, "")


@dataclass(frozen=True)
class TickStats:
    """Timing of one periodic loop; times in nanoseconds.

    Attributes
    ----------
    ticks : number of ticks run.
    lateness_p50_ns, lateness_p99_ns, lateness_max_ns : wake-up time minus the
        absolute deadline (>= 0), percentiles over all ticks.
    period_jitter_p99_ns : 99th percentile of ``|wake[k] - wake[k-1] - period|``.
    exec_p50_ns, exec_max_ns : step duration (work done in a tick).
    overruns : ticks whose work ended after the next tick's deadline.
    """

    ticks: int
    lateness_p50_ns: int
    lateness_p99_ns: int
    lateness_max_ns: int
    period_jitter_p99_ns: int
    exec_p50_ns: int
    exec_max_ns: int
    overruns: int

    def to_dict(self) -> dict[str, int]:
        return {k: int(v) for k, v in asdict(self).items()}


def tick_stats(
    deadline_ns: npt.NDArray[np.int64], wake_ns: npt.NDArray[np.int64], end_ns: npt.NDArray[np.int64]
) -> TickStats:
    """Summarise a loop from its deadlines, wake-up and step-end times (int64 ns).

    Examples
    --------
    >>> d = np.array([0, 10, 20]); w = d + np.array([1, 2, 3]); e = w + 1
    >>> tick_stats(d, w, e).lateness_max_ns
    3
    """
    d = np.asarray(deadline_ns, dtype=np.int64)
    w = np.asarray(wake_ns, dtype=np.int64)
    e = np.asarray(end_ns, dtype=np.int64)
    if d.size == 0:
        return TickStats(0, 0, 0, 0, 0, 0, 0, 0)
    late = w - d
    ex = e - w
    if d.size > 1:
        period = np.diff(d)
        pj = np.abs(np.diff(w) - period)
        pj99 = int(np.percentile(pj, 99))
        overruns = int(np.count_nonzero(e[:-1] > d[1:]))
    else:
        pj99 = 0
        overruns = 0
    return TickStats(
        ticks=int(d.size),
        lateness_p50_ns=int(np.percentile(late, 50)),
        lateness_p99_ns=int(np.percentile(late, 99)),
        lateness_max_ns=int(late.max()),
        period_jitter_p99_ns=pj99,
        exec_p50_ns=int(np.percentile(ex, 50)),
        exec_max_ns=int(ex.max()),
        overruns=overruns,
    )
