"""The run's child processes (endpoints, bridge, tcpdump) and the signals that stop them.

Every child is registered as it starts, so that SIGINT/SIGTERM/SIGHUP or a failure
stops all of them, in reverse order of importance.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType
from typing import Any

from ..errors import RigError
from .rt import parent_death_signal
from .tcpdump import Capture


class Processes:
    """Every child process of a run, stopped in reverse order of importance."""

    def __init__(self) -> None:
        self.endpoints: list[subprocess.Popen[bytes]] = []
        self.bridge: subprocess.Popen[bytes] | None = None
        self.captures: list[Capture] = []

    def stop_all(self) -> None:
        for proc in self.endpoints:
            terminate(proc)
        if self.bridge is not None:
            terminate(self.bridge)
        for cap in self.captures:
            cap.stop()


def terminate(proc: subprocess.Popen[bytes], timeout_s: float = 5.0) -> None:
    if proc.poll() is None:
        try:
            proc.terminate()
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    for stream in (proc.stdin, proc.stdout, proc.stderr):
        if stream is not None:
            try:
                stream.close()
            except OSError:
                pass


class Terminated(KeyboardInterrupt):
    """SIGTERM/SIGHUP turned into the same unwinding as Ctrl-C."""


@contextmanager
def signals_unwind() -> Iterator[None]:
    """Make SIGINT/SIGTERM/SIGHUP raise, and ignore them while cleaning up."""
    sigs = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    if threading.current_thread() is not threading.main_thread():
        yield  # only the main thread may set handlers; the caller's own handling applies
        return

    def _raise(signum: int, frame: FrameType | None) -> None:
        raise Terminated(f"signal {signum}")

    for s in sigs:
        signal.signal(s, _raise)
    try:
        yield
    finally:
        for s in sigs:
            signal.signal(s, signal.SIG_IGN)


def restore_signals(old: dict[signal.Signals, Any]) -> None:
    if threading.current_thread() is not threading.main_thread():
        return
    for s, h in old.items():
        signal.signal(s, h)


def wait_ready(proc: subprocess.Popen[bytes], what: str, timeout_s: float = 30.0) -> None:
    """Wait for the child's ``ready`` line on stdout."""
    assert proc.stdout is not None

    fd = proc.stdout.fileno()
    buf = b""
    deadline = time.monotonic() + timeout_s
    while b"ready" not in buf:
        left = deadline - time.monotonic()
        if left <= 0:
            raise RigError(f"{what}: not ready within {timeout_s:.0f} s")
        r, _, _ = select.select([fd], [], [], left)
        if r:
            chunk = os.read(fd, 1024)
            if not chunk:
                err = proc.stderr.read().decode(errors="replace").strip().splitlines() if proc.stderr else []
                raise RigError(f"{what}: exited before it was ready: {err[-1] if err else 'no message'}")
            buf += chunk


def start_child(prefix: list[str], module: str, config: Path, registry: list[subprocess.Popen[bytes]]) -> subprocess.Popen[bytes]:
    """Start ``python -m module config`` and register it at once, for the cleanup."""
    proc = subprocess.Popen(
        [*prefix, sys.executable, "-m", module, str(config)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        start_new_session=True,  # Ctrl-C reaches the parent only; it stops children in order
        preexec_fn=parent_death_signal,
    )
    registry.append(proc)
    return proc
