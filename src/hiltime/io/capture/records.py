"""The record index a format reader produces (before L2-L4 decoding)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from .table import Damage

# pcap walk status codes (the format modules turn them into Damage messages)
PCAP_OK = 0
PCAP_TRUNC_HEADER = 1  # EOF inside a record header
PCAP_TOO_BIG = 2  # caplen above the maximum libpcap accepts for the link type
PCAP_TRUNC_DATA = 3  # EOF inside the record data

# pcapng walk status codes
NG_OK = 0
NG_TRUNC_HEADER = 1
NG_BAD_LENGTH = 2  # total length < 12 or not a multiple of 4
NG_TRUNC_BODY = 3
NG_TRAILER = 4  # trailer length != header length
NG_BAD_BOM = 5  # section header with an unknown byte-order magic
NG_TOO_BIG = 6  # block larger than libpcap accepts


@dataclass
class Records:
    """Where each record's bytes are and what its header says.

    ``data_off`` is the offset of the packet bytes in the buffer the reader
    was given; the other arrays are as in :class:`~.table.CaptureTable`.
    """

    format: str
    ts_ns: npt.NDArray[np.int64]
    data_off: npt.NDArray[np.int64]
    caplen: npt.NDArray[np.int64]
    origlen: npt.NDArray[np.int64]
    link_type: npt.NDArray[np.int32]
    interface: npt.NDArray[np.int32]
    damage: list[Damage] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def max_snaplen_for_linktype(lt: int) -> int:
    """libpcap's ``max_snaplen_for_dlt``: the largest caplen it accepts."""
    if lt == 231:  # DBUS
        return 128 * 1024 * 1024
    if lt == 279:  # EBHSCR
        return 8 * 1024 * 1024
    if lt == 249:  # USBPCAP
        return 1024 * 1024
    return 262144  # MAXIMUM_SNAPLEN


def adjust_snapshot(lt: int, snaplen: int) -> int:
    """libpcap's ``pcap_adjust_snapshot``: 0 or > INT_MAX means the link type's maximum."""
    if snaplen == 0 or snaplen > 0x7FFFFFFF:
        return max_snaplen_for_linktype(lt)
    return snaplen
