"""pcapng: several sections (each with its own byte order) and interfaces.

Follows libpcap 1.10 (``sf-pcapng.c``) where it defines behaviour:

* Blocks are walked by their total length; a length < 12, not a multiple of 4,
  over 16 MiB, beyond EOF, or not repeated in the trailer is damage: reading
  stops there and every packet before it is kept.
* A new Section Header Block restarts the interface numbering (its IDBs are
  new interfaces; :attr:`CaptureTable.interface` counts them over the file).
* Enhanced (6), Simple (3) and obsolete Packet (2) Blocks are packets; every
  other block type is skipped.
* ``if_tsresol`` (10^-k or 2^-k, default 10^-6) and ``if_tsoffset`` (seconds)
  convert timestamps as libpcap does: ``sec = t // R + offset``; the fraction
  is scaled with unsigned 64-bit integer arithmetic.
* An SPB has no timestamp (0, plus ``if_tsoffset``) and belongs to interface 0
  of its section; its caplen is ``min(len, snaplen of interface 0)``.
* An IDB option whose value runs past the block ends the options (damage, reading
  goes on; libpcap refuses the file).
* A packet on an interface with no preceding IDB in its section, or whose
  data does not fit in its block, is damage (reading stops).
* caplen above the link type's maximum is damage; above the interface's
  snapshot length it is cut to it, as for pcap.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ...errors import CaptureFormatError
from .records import (
    NG_BAD_BOM,
    NG_BAD_LENGTH,
    NG_OK,
    NG_TOO_BIG,
    NG_TRAILER,
    NG_TRUNC_BODY,
    NG_TRUNC_HEADER,
    Records,
    adjust_snapshot,
    max_snaplen_for_linktype,
)
from .table import Damage

NAME = "pcapng"

BT_SHB = 0x0A0D0D0A
BT_IDB = 1
BT_OPB = 2
BT_SPB = 3
BT_EPB = 6

_WALK_MESSAGES = {
    NG_TRUNC_HEADER: "truncated block header ({v} of 8 bytes)",
    NG_BAD_LENGTH: "block total length {v} is < 12 or not a multiple of 4",
    NG_TRUNC_BODY: "truncated block (total length {v} runs past the end of the file)",
    NG_TRAILER: "block trailer does not repeat the total length {v}",
    NG_BAD_BOM: "section header with an unknown byte-order magic",
    NG_TOO_BIG: "block total length {v} exceeds the 16 MiB maximum",
}


def is_format(head: bytes) -> bool:
    """True if ``head`` starts with a pcapng Section Header Block.

    Examples
    --------
    >>> is_format(bytes.fromhex("0a0d0d0a1c0000004d3c2b1a"))
    True
    """
    return head[:4] == b"\x0a\x0d\x0d\x0a" and (len(head) < 12 or head[8:12] in (b"\x4d\x3c\x2b\x1a", b"\x1a\x2b\x3c\x4d"))


@dataclass
class _Interface:
    link_type: int
    snapshot: int
    resol: int  # timestamp units per second
    binary: bool  # resol is a power of 2
    tsoffset: int  # seconds
    options_cut: bool = False  # an option ran past the block: the options from it on are unread


def _parse_idb(body: bytes, big: bool) -> _Interface | str:
    """An IDB's fields and options; a string says what is wrong."""
    o = ">" if big else "<"
    if len(body) < 20:
        return "interface description block too short"
    lt = int(np.frombuffer(body, f"{o}u2", 1, 8)[0])
    snaplen = int(np.frombuffer(body, f"{o}u4", 1, 12)[0])
    resol, binary, tsoffset = 1_000_000, False, 0
    p, end = 16, len(body) - 4
    while p + 4 <= end:
        code, olen = (int(x) for x in np.frombuffer(body, f"{o}u2", 2, p))
        if code == 0:
            break
        if p + 4 + olen > end:
            # the value runs into the trailer or past it: libpcap 1.10 refuses the file ("block of
            # type 1 ... is too short"); here the options end there, with damage that says so
            return _Interface(lt, adjust_snapshot(lt, snaplen), resol, binary, tsoffset, True)
        val = body[p + 4 : p + 4 + olen]
        if code == 9 and olen == 1:
            v = val[0]
            if v & 0x80:
                if (v & 0x7F) > 63:
                    return f"if_tsresol 2^-{v & 0x7F} is too fine"
                resol, binary = 1 << (v & 0x7F), True
            else:
                if v > 19:
                    return f"if_tsresol 10^-{v} is too fine"
                resol, binary = 10**v, False
        elif code == 14 and olen == 8:
            tsoffset = int(np.frombuffer(val, f"{o}i8", 1)[0])
        p += 4 + ((olen + 3) & ~3)
    return _Interface(lt, adjust_snapshot(lt, snaplen), resol, binary, tsoffset)


def _ts_to_ns(t: np.ndarray, itf: _Interface) -> np.ndarray:
    """libpcap's conversion of a raw 64-bit timestamp to ns (unsigned arithmetic, wraps)."""
    with np.errstate(over="ignore"):
        r = np.uint64(itf.resol)
        sec = (t // r).astype(np.int64) + np.int64(itf.tsoffset)
        frac = t % r
        if itf.resol == 1_000_000_000:
            fns = frac
        elif not itf.binary and itf.resol < 1_000_000_000:
            fns = frac * np.uint64(1_000_000_000 // itf.resol)
        elif not itf.binary:
            fns = frac // np.uint64(itf.resol // 1_000_000_000)
        else:
            fns = (frac * np.uint64(1_000_000_000)) // r
        return sec * np.int64(1_000_000_000) + fns.astype(np.int64)


#: int64 ns end at 9 223 372 036.854775807 s (2262) and begin at -9 223 372 037 s + 145 224 192 ns (1677)
_END_S, _END_FRAC_NS = 9_223_372_036, 854_775_807


def _wrapped(t: np.ndarray, ts: np.ndarray, itf: _Interface) -> npt.NDArray[np.bool_]:
    """Which raw timestamps ``t`` are outside int64 ns, so that :func:`_ts_to_ns` (giving ``ts``)
    wrapped them around: a 64-bit count of coarse units, or an offset, can reach past 1677..2262."""
    with np.errstate(over="ignore"):
        secs = t // np.uint64(itf.resol)
        total = secs.astype(np.float64) + itf.tsoffset  # exact near the ends (below 2^53)
        sec = secs.astype(np.int64) + np.int64(itf.tsoffset)  # as _ts_to_ns has it
        frac_ns = ts - sec * np.int64(1_000_000_000)  # exact: ts wrapped alike
    first_s = -_END_S - 1
    return ((total > _END_S) | ((total == _END_S) & (frac_ns > _END_FRAC_NS))
            | (total < first_s) | ((total == first_s) & (frac_ns < 1_000_000_000 - _END_FRAC_NS - 1)))


def parse(buf: npt.NDArray[np.uint8], name: str) -> Records:
    """Index every packet of a pcapng file held in ``buf``.

    Raises
    ------
    CaptureFormatError
        The first Section Header Block is missing, truncated or unsupported.
    """
    head = bytes(buf[:28])
    if not is_format(head):
        raise CaptureFormatError(f"{name}: offset 0: not a pcapng file")
    if len(head) < 28:
        raise CaptureFormatError(f"{name}: offset 0: truncated pcapng section header ({len(head)} bytes)")
    from . import _kernels  # numba loads in ~0.5 s: not when only classic pcap files are read

    z = np.empty(0, dtype=np.int64)
    zb = np.empty(0, dtype=np.bool_)
    n = _kernels.walk_pcapng(buf, 0, False, False, z, z, z, zb)[0]
    boff = np.empty(n, dtype=np.int64)
    btype = np.empty(n, dtype=np.int64)
    blen = np.empty(n, dtype=np.int64)
    bbig = np.empty(n, dtype=np.bool_)
    _, status, where, value = _kernels.walk_pcapng(buf, 0, False, True, boff, btype, blen, bbig)
    if n == 0:
        msg = _WALK_MESSAGES.get(status, "damaged").format(v=value)
        raise CaptureFormatError(f"{name}: offset {where}: first section header block: {msg}")

    damage: list[Damage] = []
    stop = n  # blocks at index >= stop are not used (damage at `stop`)
    stop_off, stop_why = -1, ""  # the damage that ended reading, if any
    if status != NG_OK:
        stop_off, stop_why = int(where), _WALK_MESSAGES[status].format(v=value)

    # Section headers and interface descriptions (few): a Python loop.
    interfaces: list[_Interface] = []
    section_base: list[int] = []  # first global interface index of each section
    meta = np.flatnonzero((btype == BT_SHB) | (btype == BT_IDB))
    for k in meta.tolist():
        o, ln, big = int(boff[k]), int(blen[k]), bool(bbig[k])
        body = bytes(buf[o : o + ln])
        if btype[k] == BT_SHB:
            vmaj = int(np.frombuffer(body, ">u2" if big else "<u2", 1, 12)[0]) if ln >= 28 else -1
            if vmaj != 1:
                why = "too short" if ln < 28 else f"unsupported version {vmaj}"
                if k == 0:
                    raise CaptureFormatError(f"{name}: offset 0: section header block {why}")
                stop, stop_off, stop_why = k, o, f"section header block {why}"
                break
            section_base.append(len(interfaces))
        else:
            itf = _parse_idb(body, big)
            if isinstance(itf, str):
                stop, stop_off, stop_why = k, o, itf
                break
            interfaces.append(itf)
            if itf.options_cut:
                damage.append(Damage(o, f"{name}: offset {o}: interface description block: an option "
                                        "runs past the block's end; the options from it on are ignored"))

    is_shb = btype[:stop] == BT_SHB
    is_idb = btype[:stop] == BT_IDB
    section = np.cumsum(is_shb) - 1
    idb_before = np.cumsum(is_idb) - is_idb  # IDBs (global) before each block
    shb_idx = np.flatnonzero(is_shb)
    sec_first_itf = idb_before[shb_idx]  # == section_base
    pk = np.flatnonzero(np.isin(btype[:stop], (BT_EPB, BT_SPB, BT_OPB)))
    po, pt, pl, pb = boff[pk], btype[pk], blen[pk], bbig[pk]
    psec = section[pk]
    n_local = idb_before[pk] - sec_first_itf[psec]  # interfaces defined so far in the section

    is_spb = pt == BT_SPB
    m = pk.size
    local_id = np.zeros(m, dtype=np.int64)
    t = np.zeros(m, dtype=np.uint64)
    cap = np.zeros(m, dtype=np.int64)
    orig = np.zeros(m, dtype=np.int64)
    data_off = np.zeros(m, dtype=np.int64)
    short = np.zeros(m, dtype=np.bool_)
    if m:
        _kernels.pcapng_packet_fields(buf, po, pt, pl, pb, local_id, t, cap, orig, data_off, short)
    fixed = np.where(is_spb, 16, 32)  # header + fixed fields + trailer
    no_itf = ~short & (local_id >= n_local)
    gid = np.where(no_itf | short, 0, sec_first_itf[psec] + local_id)
    n_itf = len(interfaces)
    if n_itf:
        lt_tab = np.array([i.link_type for i in interfaces], dtype=np.int64)
        snap_tab = np.array([i.snapshot for i in interfaces], dtype=np.int64)
    else:
        lt_tab = snap_tab = np.zeros(1, dtype=np.int64)
    gid = np.minimum(gid, max(n_itf - 1, 0))
    cap = np.where(is_spb, np.minimum(cap, snap_tab[gid]), cap)
    room = pl - fixed
    too_big = cap > np.array([max_snaplen_for_linktype(int(x)) for x in lt_tab])[gid]
    overflow = cap > room
    bad = short | no_itf | too_big | overflow
    if bad.any():
        j = int(np.argmax(bad))
        o = int(po[j])
        if short[j]:
            why = f"packet block of type {int(pt[j])} too short ({int(pl[j])} bytes)"
        elif no_itf[j]:
            why = f"packet on interface {int(local_id[j])}, but no interface description block for it"
        elif too_big[j]:
            why = f"packet caplen {int(cap[j])} is larger than the maximum for its link type"
        else:
            why = f"packet caplen {int(cap[j])} does not fit in its block ({int(room[j])} bytes)"
        stop_off, stop_why = o, why
        keep = np.arange(pk.size) < j
        pk = pk[keep]
        po, gid, cap, orig, data_off = po[keep], gid[keep], cap[keep], orig[keep], data_off[keep]
        t = t[keep]

    over = cap > snap_tab[gid]
    if over.any():
        first = int(po[int(np.argmax(over))])
        damage.append(Damage(first, f"{name}: offset {first}: {int(over.sum())} packets with caplen "
                                    "larger than their interface's snapshot length, cut to it"))
        cap = np.minimum(cap, snap_tab[gid])
    ts = np.zeros(pk.size, dtype=np.int64)
    n_wrapped = 0
    for g, itf in enumerate(interfaces):
        sel = gid == g
        if sel.any():
            ts[sel] = _ts_to_ns(t[sel], itf)
            n_wrapped += int(np.count_nonzero(_wrapped(t[sel], ts[sel], itf)))
    if stop_off >= 0:
        damage.append(Damage(stop_off, f"{name}: offset {stop_off}: {stop_why}; reading stopped, "
                                       f"{pk.size} packets before it kept", True))
    notes: list[str] = []
    if n_wrapped:
        notes.append(f"{n_wrapped} timestamps before 1677 or beyond 2262 (outside int64 nanoseconds) wrapped around")
    if len(section_base) > 1:
        notes.append(f"{len(section_base)} sections")
    return Records(
        format=NAME,
        ts_ns=ts,
        data_off=data_off.astype(np.int64),
        caplen=cap.astype(np.int64),
        origlen=orig.astype(np.int64),
        link_type=lt_tab[gid].astype(np.int32) if pk.size else np.zeros(0, dtype=np.int32),
        interface=gid.astype(np.int32),
        damage=damage,
        notes=notes,
    )
