"""The real-time reference rig: ``hiltime rig run``.

Two OS processes (plant, controller) exchange real UDP datagrams laid out as
the rig profile says, each on absolute CLOCK_MONOTONIC deadlines, over
loopback or network namespaces joined by veth (optionally through netem or
a userspace impairment bridge), captured by tcpdump at both ends.  The
controller's clock is emulated (offset, drift, steps); either process can be
stalled (``--stall``).  See README.md.
"""

from __future__ import annotations

from .clockemu import EmulatedClock, parse_clock_step
from .config import RigRunConfig
from .impair import Impairment, parse_impairment
from .outputs import RigRunResult, summary_text
from .pcaptime import pcap_timestamps, rewrite_pcap_file, rewrite_pcap_times
from .rt import SchedInfo, TickStats, set_realtime, sleep_until, tick_stats
from .run import run_rig
from .scope import scope_csv_text, write_scope_csv
from .stall import StallSpec, parse_stall, stall_ticks

__all__ = [
    "EmulatedClock",
    "Impairment",
    "RigRunConfig",
    "RigRunResult",
    "SchedInfo",
    "StallSpec",
    "TickStats",
    "parse_clock_step",
    "parse_impairment",
    "parse_stall",
    "pcap_timestamps",
    "rewrite_pcap_file",
    "rewrite_pcap_times",
    "run_rig",
    "scope_csv_text",
    "set_realtime",
    "sleep_until",
    "stall_ticks",
    "summary_text",
    "tick_stats",
    "write_scope_csv",
]
