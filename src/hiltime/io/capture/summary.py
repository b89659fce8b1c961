"""What is in a capture file, in the spirit of Wireshark's ``capinfos``."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from ...units import ns_to_s
from .decode import link_type_name
from .table import CaptureTable, UdpFlows

if TYPE_CHECKING:  # pandas loads in ~0.3 s: capinfo --json does without it
    import pandas as pd


@dataclass
class CaptureInfo:
    """Summary of one capture.

    Attributes
    ----------
    path, format : str
    size_bytes : int
    records : int
    link_types : list of dict
        ``{"link_type": int, "name": str, "records": int}`` per link type.
    first_ns, last_ns : int or None
        Earliest and latest record timestamp (None without records).
    duration_ns : int or None
        ``last_ns - first_ns``.
    out_of_order : int
        Records whose timestamp is earlier than the previous record's.
    flows : UdpFlows
        :meth:`CaptureTable.flows` (``udp_flows``: the same as a DataFrame).
    fragments : int
        IP fragments (not reassembled).
    damage : list of dict
        ``{"offset": int, "message": str, "stopped": bool}``.
    notes : list of str
    """

    path: str
    format: str
    size_bytes: int
    records: int
    link_types: list[dict[str, Any]]
    first_ns: int | None
    last_ns: int | None
    duration_ns: int | None
    out_of_order: int
    flows: UdpFlows
    fragments: int
    damage: list[dict[str, Any]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def udp_flows(self) -> pd.DataFrame:
        """The UDP flows table (:meth:`CaptureTable.udp_flows`)."""
        return self.flows.to_pandas()

    def to_pandas(self) -> pd.DataFrame:
        """The UDP flows table."""
        return self.udp_flows

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: ints stay ints (ns), flows as a list of objects."""
        flows = self.flows.to_records()
        return {
            "path": self.path,
            "format": self.format,
            "size_bytes": self.size_bytes,
            "records": self.records,
            "link_types": self.link_types,
            "first_ns": self.first_ns,
            "last_ns": self.last_ns,
            "duration_ns": self.duration_ns,
            "out_of_order": self.out_of_order,
            "fragments": self.fragments,
            "udp_flows": flows,
            "damage": self.damage,
            "notes": self.notes,
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    def to_text(self) -> str:
        """Human-readable, one fact per line."""
        lines = [
            f"File name:           {self.path}",
            f"File format:         {self.format}",
            f"File size:           {self.size_bytes} bytes",
            "Link types:          " + (", ".join(f"{d['name']} ({d['link_type']}): {d['records']}"
                                                 for d in self.link_types) or "none"),
            f"Records:             {self.records}",
        ]
        if self.first_ns is not None and self.last_ns is not None and self.duration_ns is not None:
            lines += [
                f"First record time:   {_fmt_ts(self.first_ns)}",
                f"Last record time:    {_fmt_ts(self.last_ns)}",
                f"Duration:            {ns_to_s(self.duration_ns):.9f} s",
            ]
        if self.out_of_order:
            lines.append(f"Out of order:        {self.out_of_order} records")
        if self.fragments:
            lines.append(f"IP fragments:        {self.fragments}")
        lines.append(f"UDP flows:           {len(self.flows)}")
        for row in self.flows.to_records():
            rate = "-" if row["rate_pps"] is None else f"{row['rate_pps']:.3f} pkt/s"
            lines.append(f"  {row['src']}:{row['sport']} -> {row['dst']}:{row['dport']}  {row['packets']} packets  {rate}")
        lines.append(f"Damage:              {len(self.damage) or 'none'}")
        for d in self.damage:
            lines.append(f"  {d['message']}")
        for n in self.notes:
            lines.append(f"Note:                {n}")
        return "\n".join(lines)


def _fmt_ts(ns: int) -> str:
    import pandas as pd  # text output only (nanosecond ISO time)

    stamp = pd.Timestamp(ns, unit="ns", tz="UTC") if -(2**63) < ns < 2**63 else None
    return f"{ns} ns ({stamp.isoformat() if stamp is not None else '?'})"


def summarize(cap: CaptureTable) -> CaptureInfo:
    """Summarise a :class:`CaptureTable`.

    Examples
    --------
    >>> summarize(read_capture("plant.pcap")).to_dict()["records"]  # doctest: +SKIP
    250000
    """
    n = cap.n_records
    lo = int(cap.link_type.min()) if n else 0
    if n and lo == int(cap.link_type.max()):  # the usual case; np.unique would sort a copy of the column
        types, counts = np.array([lo]), np.array([n])
    else:
        types, counts = np.unique(cap.link_type, return_counts=True)
    size = os.path.getsize(cap.path) if os.path.isfile(cap.path) else int(cap.buffer.shape[0])
    first = int(cap.ts_ns.min()) if n else None
    last = int(cap.ts_ns.max()) if n else None
    return CaptureInfo(
        path=cap.path,
        format=cap.format,
        size_bytes=size,
        records=n,
        link_types=[{"link_type": int(t), "name": link_type_name(int(t)), "records": int(c)}
                    for t, c in zip(types.tolist(), counts.tolist(), strict=True)],
        first_ns=first,
        last_ns=last,
        duration_ns=(last - first) if first is not None and last is not None else None,
        out_of_order=int(np.count_nonzero(np.diff(cap.ts_ns) < 0)),
        flows=cap.flows(),
        fragments=int(np.count_nonzero(cap.fragment)),
        damage=[{"offset": d.offset, "message": d.message, "stopped": d.stopped} for d in cap.damage],
        notes=list(cap.notes),
    )
