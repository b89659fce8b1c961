"""Classic pcap (libpcap savefile): microsecond and nanosecond magic, both byte orders.

The rules are libpcap 1.10's (``sf-pcap.c``), so that a file reads here exactly
as tcpdump reads it, with one difference:

* ``tv_sec`` is unsigned 32-bit, as the pcap specification has it and Wireshark
  reads it: captures made after January 2038 read correctly
  (time_2038_overflow.pcap as 2038-01-19T03:14:08Z = 2**31 s, time_2106_max.pcap
  as 2106-02-07T06:28:15Z = 2**32 - 1 s).  libpcap 1.10 reads it as ``bpf_int32``
  and sign-extends it (1901-12-13 and 1969-12-31 for those two files).
* The fraction is ``bpf_int32`` and sign-extended, as libpcap reads it.
* The fraction is not normalised: a nanosecond file with a fraction >= 1e9
  (timestamp_invalid_nano.pcap) gives ``sec * 1e9 + frac``.
* Versions 2.0-2.4 and 543.0 are read, others refused (libpcap refuses them too);
  2.0-2.2 and 543.0 files have caplen/len swapped; 2.3 swaps them when caplen > len.
* A snapshot length of 0 or > INT_MAX means the link type's maximum.
* caplen above the link type's maximum (262144 for most) is damage: reading stops.
* caplen above the snapshot length (but sane) is cut to the snapshot length.
* EOF inside a record header or its data is damage: reading stops; every
  record before it is kept.  EOF exactly at a record boundary is the end.
* The link type field's upper 6 bits (FCS length) are masked off.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from ...errors import CaptureFormatError
from . import walk
from .records import (
    PCAP_TOO_BIG,
    PCAP_TRUNC_DATA,
    PCAP_TRUNC_HEADER,
    Records,
    adjust_snapshot,
    max_snaplen_for_linktype,
)
from .table import Damage

# magic (as read little-endian) -> (big-endian file, nanosecond, record header size)
_MAGICS: dict[bytes, tuple[bool, bool, int]] = {
    b"\xd4\xc3\xb2\xa1": (False, False, 16),
    b"\xa1\xb2\xc3\xd4": (True, False, 16),
    b"\x4d\x3c\xb2\xa1": (False, True, 16),
    b"\xa1\xb2\x3c\x4d": (True, True, 16),
    # Alexey Kuznetzov's patched format: 8 more bytes per record header
    b"\x34\xcd\xb2\xa1": (False, False, 24),
    b"\xa1\xb2\xcd\x34": (True, False, 24),
}

NAME = "pcap"


def is_format(head: bytes) -> bool:
    """True if ``head`` starts with a pcap magic number.

    Examples
    --------
    >>> is_format(bytes.fromhex("d4c3b2a1020004000000"))
    True
    """
    return head[:4] in _MAGICS


def parse(buf: npt.NDArray[np.uint8], name: str) -> Records:
    """Index every record of a pcap file held in ``buf``.

    Raises
    ------
    CaptureFormatError
        The file header is missing, truncated or of an unsupported version.
    """
    head = bytes(buf[:24])
    if head[:4] not in _MAGICS:
        raise CaptureFormatError(f"{name}: offset 0: not a pcap file (magic {head[:4].hex()})")
    big, nano, hdrsize = _MAGICS[head[:4]]
    if len(head) < 24:
        raise CaptureFormatError(f"{name}: offset 0: truncated pcap file header ({len(head)} of 24 bytes)")
    order = ">" if big else "<"
    vmaj, vmin = np.frombuffer(head, dtype=f"{order}u2", count=2, offset=4).tolist()
    snaplen, lt_raw = np.frombuffer(head, dtype=f"{order}u4", count=2, offset=16).tolist()
    if vmaj < 2:
        raise CaptureFormatError(f"{name}: offset 4: archaic pcap savefile format (version {vmaj}.{vmin})")
    if not (vmaj == 2 and vmin <= 4 or vmaj == 543 and vmin == 0):
        raise CaptureFormatError(f"{name}: offset 4: unsupported pcap savefile version {vmaj}.{vmin} "
                                 f"(libpcap and this reader take 2.0 to 2.4 and 543.0); is it a pcap file?")
    lt = int(lt_raw) & 0x03FFFFFF
    snapshot = adjust_snapshot(lt, int(snaplen))
    if hdrsize == 24 and lt == 1:
        snapshot += 14  # libpcap: Kuznetzov captures may be cooked; allow the MAC header
    if vmaj == 2 and vmin < 3 or vmaj == 543:
        lengths_mode = 1
    elif vmaj == 2 and vmin == 3:
        lengths_mode = 2
    else:
        lengths_mode = 0
    maxsnap = max_snaplen_for_linktype(lt)
    n, status, where, value, n_over, first_over, ts, off, cl, ol = walk.walk_pcap(
        buf, 24, big, hdrsize, nano, snapshot, maxsnap, lengths_mode,
        fallback=lambda pos: _compiled_walk(buf, pos, big, hdrsize, nano, snapshot, maxsnap, lengths_mode))
    damage: list[Damage] = []
    kept = f"{n} records before it kept"
    if status == PCAP_TRUNC_HEADER:
        damage.append(Damage(where, f"{name}: offset {where}: truncated record header "
                                    f"({value} of {hdrsize} bytes); {kept}", True))
    elif status == PCAP_TOO_BIG:
        damage.append(Damage(where, f"{name}: offset {where}: record caplen {value} is larger than "
                                    f"the maximum {maxsnap} (snapshot length {snapshot}); "
                                    f"reading stopped, {kept}", True))
    elif status == PCAP_TRUNC_DATA:
        damage.append(Damage(where, f"{name}: offset {where}: truncated record data (caplen {value}, "
                                    f"{len(buf) - where - hdrsize} bytes left); {kept}", True))
    if n_over:
        damage.insert(0, Damage(first_over, f"{name}: offset {first_over}: {n_over} records with caplen "
                                            f"larger than the snapshot length {snapshot}, cut to it"))
    return Records(
        format=NAME,
        ts_ns=ts,
        data_off=off,
        caplen=cl,
        origlen=ol,
        link_type=np.full(n, lt, dtype=np.int32),
        interface=np.zeros(n, dtype=np.int32),
        damage=damage,
    )


def _compiled_walk(buf: npt.NDArray[np.uint8], start: int, big: bool, hdrsize: int, nano: bool, snapshot: int,
                   maxsnap: int, lengths_mode: int) -> walk.WalkResult:
    """The compiled walk from ``start``: for files whose record sizes have no pattern to guess."""
    from . import _kernels  # numba loads in ~0.5 s: only for the files that need it

    args = (buf, start, big, hdrsize, nano, snapshot, maxsnap, lengths_mode)
    dummy = np.empty(0, dtype=np.int64)
    n = _kernels.walk_pcap(*args, False, dummy, dummy, dummy, dummy)[0]
    ts, off, cl, ol = (np.empty(n, dtype=np.int64) for _ in range(4))
    n2, status, where, value, n_over, first_over = _kernels.walk_pcap(*args, True, ts, off, cl, ol)
    assert n2 == n
    return n, status, where, value, n_over, first_over, ts, off, cl, ol
