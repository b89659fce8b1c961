"""tcpdump captures that lose nothing: started before the traffic, stopped after it.

:meth:`Capture.start` returns only once tcpdump has reported ``listening on``
(the capture is active in the kernel); :meth:`Capture.stop` sends SIGINT,
waits, and parses the final statistics (``N packets dropped by kernel``).

Examples
--------
>>> parse_tcpdump_stats("5 packets captured\\n5 packets received by filter\\n0 packets dropped by kernel\\n")
{'captured': 5, 'received_by_filter': 5, 'dropped_by_kernel': 0}
"""

from __future__ import annotations

import os
import re
import select
import shutil
import signal
import subprocess
import time
from pathlib import Path

from ..errors import RigError
from .rt import capture_death_signal

SNAPLEN = 2048  # bytes; a rig datagram is a few hundred at most
RING_KIB = 8192
#: TCP runs: a stalled receiver gets the frames of many ticks in one (GSO) segment, which a 2 KiB
#: snap length would cut (a gap in the stream); 16 KiB holds ~0.8 s of a 250 Hz MAVLink link
TCP_SNAPLEN = 16384
TCP_RING_KIB = 32768  # the same 2048 ring frames as the UDP setting gives 4096 of
INSTALL_HINT = "tcpdump is not installed: install it with `apt-get install tcpdump`"

_STATS = {
    "captured": re.compile(r"(\d+) packets? captured"),
    "received_by_filter": re.compile(r"(\d+) packets? received by filter"),
    "dropped_by_kernel": re.compile(r"(\d+) packets? dropped by kernel"),
}


def require_tcpdump() -> str:
    """Path of tcpdump, or a one-line :class:`RigError` saying how to install it."""
    path = shutil.which("tcpdump")
    if path is None:
        raise RigError(INSTALL_HINT)
    return path


def tcpdump_version() -> str:
    try:
        out = subprocess.run(["tcpdump", "--version"], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return "unknown"
    return (out.stdout or out.stderr).splitlines()[0].strip() if (out.stdout or out.stderr) else "unknown"


def parse_tcpdump_stats(text: str) -> dict[str, int | None]:
    """The counters of tcpdump's final report (None where missing)."""
    out: dict[str, int | None] = {}
    for key, pat in _STATS.items():
        m = pat.search(text)
        out[key] = int(m.group(1)) if m else None
    return out


class Capture:
    """One tcpdump process writing ``path`` from ``iface`` (optionally inside a namespace)."""

    def __init__(self, path: Path, iface: str, bpf: str, prefix: list[str],
                 snaplen: int = SNAPLEN, ring_kib: int = RING_KIB) -> None:
        self.path = path
        self.iface = iface
        self.argv = [
            *prefix, require_tcpdump(), "-i", iface, "-n", "--immediate-mode", "-j", "host",
            "--time-stamp-precision=nano", "-U",
            # immediate mode uses one ring frame per packet, sized by the snap length (64 KiB on lo):
            # a short snap length and an 8 MiB ring hold thousands of packets while tcpdump waits for a CPU
            "-s", str(snaplen), "-B", str(ring_kib),
            # as root, keep root: the dropped-to "tcpdump" user may not write into the output dir
            *(["-Z", "root"] if os.geteuid() == 0 else []),
            "-w", str(path), bpf,
        ]
        self.proc: subprocess.Popen[bytes] | None = None
        self.stderr = b""
        self.stats: dict[str, int | None] = {}

    def start(self, timeout_s: float = 15.0) -> None:
        """Start tcpdump and wait until it reports that it is listening."""
        self.proc = subprocess.Popen(
            self.argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
            start_new_session=True,  # Ctrl-C reaches only the parent, which stops us in order
            preexec_fn=capture_death_signal,  # and if the parent is SIGKILLed, we still stop cleanly
        )
        assert self.proc.stderr is not None
        fd = self.proc.stderr.fileno()
        deadline = time.monotonic() + timeout_s
        while b"listening on" not in self.stderr:
            left = deadline - time.monotonic()
            if left <= 0:
                raise RigError(f"tcpdump on {self.iface}: did not start listening within {timeout_s:.0f} s")
            ready, _, _ = select.select([fd], [], [], left)
            if ready:
                chunk = os.read(fd, 4096)
                if not chunk:
                    self.proc.wait()
                    msg = self.stderr.decode(errors="replace").strip().splitlines()
                    raise RigError(f"tcpdump on {self.iface}: {msg[-1] if msg else 'exited'}")
                self.stderr += chunk

    def stop(self, timeout_s: float = 10.0) -> dict[str, int | None]:
        """SIGINT, wait, and parse the final statistics (idempotent)."""
        if self.proc is None:
            return self.stats
        proc, self.proc = self.proc, None
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
        self.stderr += err or b""
        self.stats = parse_tcpdump_stats(self.stderr.decode(errors="replace"))
        return self.stats
