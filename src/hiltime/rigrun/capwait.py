"""Waiting for tcpdump to write what it has read before a capture is stopped."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from ..errors import HiltimeError
from .pcaptime import pcap_timestamps
from .tcpdump import Capture


def records_in(path: Path) -> int:
    try:
        return len(pcap_timestamps(path.read_bytes(), str(path)))
    except (OSError, HiltimeError):
        return -1  # not yet a complete file


def wait_quiet(captures: list[Capture], quiet_s: float = 0.15, timeout_s: float = 3.0) -> None:
    """Wait until no capture file has grown for ``quiet_s`` (or the timeout)."""
    last = [records_in(c.path) for c in captures]
    since = time.monotonic()
    end = since + timeout_s
    while time.monotonic() < end:
        time.sleep(0.03)
        now = [records_in(c.path) for c in captures]
        if now != last:
            last, since = now, time.monotonic()
        elif time.monotonic() - since >= quiet_s:
            return


def expected_records(kind: str, engine: str, endpoints: dict[str, Any], bridge: dict[str, Any] | None) -> list[int | None]:
    """How many UDP frames each capture must hold, where that is known (netem loses an unknown number)."""
    sent_p, sent_c = endpoints["plant"]["sent"], endpoints["controller"]["sent"]
    if kind == "loopback":
        return [sent_p + sent_c, sent_p + sent_c]
    if engine == "none":
        return [sent_p + sent_c, sent_p + sent_c]
    if bridge is not None:
        d = bridge["directions"]
        return [sent_p + d["b_to_a"]["udp_forwarded"], sent_c + d["a_to_b"]["udp_forwarded"]]
    return [None, None]


def wait_written(captures: list[Capture], expected: list[int | None], timeout_s: float = 5.0) -> None:
    """Wait until each capture file holds its expected record count (else until it is quiet)."""
    end = time.monotonic() + timeout_s
    for cap, want in zip(captures, expected, strict=True):
        if want is None:
            wait_quiet([cap])
            continue
        while records_in(cap.path) < want and time.monotonic() < end:
            time.sleep(0.02)
