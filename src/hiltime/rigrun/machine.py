"""What the machine was doing during a run, and the realtime/monotonic clock offset."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any


def cpu_jiffies() -> dict[str, int]:
    """Aggregate CPU time counters from /proc/stat (user, system, idle, steal ...), in ticks."""
    names = ("user", "nice", "system", "idle", "iowait", "irq", "softirq", "steal")
    try:
        first = Path("/proc/stat").read_text().splitlines()[0].split()
    except (OSError, IndexError):
        return {}
    return {n: int(v) for n, v in zip(names, first[1:], strict=False)}


def machine_load(before: dict[str, int], after: dict[str, int]) -> dict[str, Any]:
    """What the machine was doing during the run: the context of the jitter figures."""
    hz = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    delta = {k: (after.get(k, 0) - before.get(k, 0)) * 1000 // hz for k in before}
    try:
        load = os.getloadavg()
    except OSError:
        load = (float("nan"),) * 3
    return {"cpus": os.cpu_count(), "loadavg_1_5_15": list(load),
            "cpu_ms_during_run": delta,  # summed over CPUs; "steal" = time the hypervisor took
            }


def realtime_minus_monotonic() -> int:
    """CLOCK_REALTIME - CLOCK_MONOTONIC (ns), from the tightest of a few bracketed reads."""
    best: tuple[int, int] | None = None
    for _ in range(50):
        a = time.monotonic_ns()
        r = time.time_ns()
        b = time.monotonic_ns()
        if best is None or b - a < best[0]:
            best = (b - a, r - (a + b) // 2)
    assert best is not None
    return best[1]
