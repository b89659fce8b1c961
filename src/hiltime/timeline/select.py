"""Pick one direction of the rig's UDP traffic out of a capture and decode its counters.

Unrelated traffic on the same host is left out by the rig's ports (and
addresses, when they appear in the capture); duplicates (the same datagram
seen twice, e.g. by ``tcpdump -i any``) are removed and counted; counters are
unwrapped (``u16``/``u32`` wrap) into int64 round numbers.
"""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from ..io.capture.table import CaptureTable
from ..rig import FieldSpec, Host, PayloadLayout

I64 = npt.NDArray[np.int64]
NONE = np.int64(-1)
#: Bytes of each datagram compared to tell a datagram seen twice from a new one (protocol rigs).
DIGEST_BYTES = 512


@dataclass
class Direction:
    """The rig packets of one direction as seen in one capture, in capture order.

    ``ts_ns`` are in the clock of the capturing host.  ``round`` is the
    unwrapped round counter (-1 = the sender's "none yet" value); ``seq`` and
    ``consumed`` are present when the profile has those fields (else None).
    """

    name: str
    ts_ns: I64
    round: I64
    seq: I64 | None = None
    consumed: I64 | None = None
    duplicates: int = 0
    short_payloads: int = 0
    notes: list[str] = field(default_factory=list)
    #: protocol rigs: the key field per packet in ns (the simulator's or the board's time), None for raw
    stamp_ns: I64 | None = None
    #: MAVLink replies: they carry the lockstep flag (HIL_ACTUATOR_CONTROLS.flags bit 0); None: not told
    lockstep: bool | None = None
    #: MAVLink: the TIMESYNC frames in this direction, ``int64[k, 3]``: tc1, ts1 (ns; tc1 = 0: a request)
    #: and the capture time of the datagram (TCP: segment) that carried it; None for raw
    timesync: I64 | None = None

    def __len__(self) -> int:
        return int(self.ts_ns.size)

    @property
    def empty(self) -> bool:
        return self.ts_ns.size == 0


def _addr16(address: str) -> bytes:
    ip = ipaddress.ip_address(address)
    if ip.version == 4:
        return b"\x00" * 10 + b"\xff\xff" + ip.packed
    return ip.packed


def _raw_field(cap: CaptureTable, index: I64, spec: FieldSpec) -> tuple[npt.NDArray[Any], npt.NDArray[np.bool_]]:
    values, ok = cap.udp_field(index, spec.offset, spec.dtype)
    return np.asarray(values), np.asarray(ok, dtype=bool)


def _to_counter(values: npt.NDArray[Any], spec: FieldSpec, has_none: bool = True) -> tuple[I64, npt.NDArray[np.bool_]]:
    """Integer counter values and a mask of "none yet" (all ones / -1 / NaN).

    "None yet" means before the sender had any value: the sentinel counts as none only up to
    the first real value, so that an unsigned counter passing through all ones on its way to
    wrapping is not mistaken for it.  Fields without that meaning (the plant's round, the
    controller's seq) have ``has_none=False``.
    """
    if spec.is_float:
        v = values.astype(np.float64)
        bad = ~np.isfinite(v) | (v < 0)
        out = np.where(bad, -1, np.rint(np.where(bad, 0, v))).astype(np.int64)
        return out, bad
    out = values.astype(np.int64)  # u64 above 2**63 is not a counter anyone sends
    if not has_none:
        return out, np.zeros(out.size, dtype=bool)
    sentinel = (values == np.iinfo(spec.dtype).max) if spec.type.startswith("u") else (values == -1)
    seen = np.cumsum(~sentinel) > 0
    return out, sentinel & ~seen


def _unwrap(values: I64, bits: int | None) -> I64:
    """Undo counter wrap-around in capture order (like Wireshark's sequence analysis).

    ``bits`` up to 62 (the fields' 8, 16 and 32); a 64-bit counter's int64 steps wrap at
    2**64 by themselves: it is returned as it is (as is a float's, ``bits`` None)."""
    if bits is None or bits > 62 or values.size == 0:
        return values
    mod = np.int64(1) << np.int64(bits)
    half = mod // 2
    d = np.diff(values)
    d += half  # a power of two: the modulo is a mask
    d &= mod - 1
    d -= half  # shortest signed step
    out = np.empty_like(values)
    out[0] = values[0]
    out[1:] = values[0] + np.cumsum(d)
    return out


def payload_digest(cap: CaptureTable, index: I64, size: int) -> npt.NDArray[np.uint64]:
    """A 64-bit digest of each record's first ``size`` payload bytes (and its length), to
    tell a datagram seen twice from two datagrams with the same counters."""
    n = index.size
    plen = np.asarray(cap.payload_len, dtype=np.int64)[index]
    h = plen.astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)
    off = 0
    with np.errstate(over="ignore"):
        while off < size:  # words of 8 bytes, the tail in words of 4, 2 and 1
            k = next(w for w in (8, 4, 2, 1) if w <= size - off)
            vals, ok = cap.udp_field(index, off, np.dtype(f"<u{k}"))
            ok = np.asarray(ok, bool)
            w = np.where(ok, np.asarray(vals).astype(np.uint64), np.uint64(0))
            part = ~ok & (plen > off)  # records that end inside this word: their last bytes one by one
            if part.any():
                w[part] = _tail_word(cap, index[part], off, k)
            h = (h ^ w) * np.uint64(0x100000001B3) + np.uint64(off + 1)
            off += k
    return h if n else np.zeros(0, np.uint64)


def _tail_word(cap: CaptureTable, index: I64, off: int, k: int) -> npt.NDArray[np.uint64]:
    """The little-endian word of the bytes ``off .. off + k`` that the records ``index`` have
    (0 for the bytes past their end)."""
    word = np.zeros(index.size, dtype=np.uint64)
    for j in range(k):
        b, ok = cap.udp_field(index, off + j, np.dtype("u1"))
        word |= np.where(np.asarray(ok, bool), np.asarray(b).astype(np.uint64), np.uint64(0)) << np.uint64(8 * j)
    return word


def dedupe_datagrams(cap: CaptureTable, index: I64, ts: I64, window_ns: int) -> npt.NDArray[np.bool_]:
    """Records to keep: a datagram whose bytes equal the one before it within the window is a copy."""
    keep = np.ones(index.size, dtype=bool)
    if index.size > 1:
        size = int(min(DIGEST_BYTES, int(np.asarray(cap.payload_len)[index].max())))
        digest = payload_digest(cap, index, size)
        keep[1:] = ~((digest[1:] == digest[:-1]) & ((ts[1:] - ts[:-1]) <= window_ns))
    return keep


def wrap_bits(spec: FieldSpec) -> int | None:
    """Counter width for wrap-around (None for floats, which do not wrap in practice)."""
    return None if spec.is_float else spec.size * 8


def rig_datagrams(cap: CaptureTable, name: str, src: Host, dst: Host,
                  dedupe_window_ns: int) -> tuple[I64, I64, list[str], int]:
    """:func:`rig_records` without the duplicated datagrams (:func:`dedupe_datagrams`), noted:
    (index, ts_ns, notes, duplicates removed)."""
    index, ts, notes = rig_records(cap, name, src, dst)
    keep = dedupe_datagrams(cap, index, ts, dedupe_window_ns)
    dups = int((~keep).sum())
    if dups:
        notes.append(f"{name}: {dups} duplicate datagram(s) removed")
    return index[keep], ts[keep], notes, dups


def rig_records(cap: CaptureTable, name: str, src: Host, dst: Host) -> tuple[I64, I64, list[str]]:
    """The records of the rig's datagrams ``src -> dst`` in ``cap``, in time order: (index, ts_ns, notes).

    Matched on the UDP ports; the addresses must match too when the rig's addresses occur
    in the capture at all (else a note says the ports alone were used).
    """
    notes: list[str] = []
    # by flow (the capture's flows are grouped once): ports and addresses are compared per
    # flow, not per record
    groups = cap.flow_groups()
    heads = groups.rows[groups.first]  # the first record of each flow
    port_f = (cap.sport[heads] == src.port) & (cap.dport[heads] == dst.port)
    member = port_f[groups.codes]
    rows, codes = groups.rows[member], groups.codes[member]
    keep = ~((cap.payload_len[rows] <= 0) & cap.fragment[rows])
    rows, codes = rows[keep], codes[keep]
    if rows.size:
        s16, d16 = _addr16(src.address), _addr16(dst.address)
        by_addr = (port_f & (cap.src_ip[heads] == s16) & (cap.dst_ip[heads] == d16))[codes]
        if by_addr.any():
            rows = rows[by_addr]
        else:
            notes.append(
                f"{name}: no packet has the profile's addresses {src.address} -> {dst.address}; "
                f"matched on ports {src.port} -> {dst.port} alone"
            )
    index = rows.astype(np.int64)
    ts = np.asarray(cap.ts_ns, dtype=np.int64)[index]
    # capture order is file order; sort by time (stable) in case of multi-interface pcapng
    # (or a capture's own reordering); a capture in time order is left as it is
    if ts.size > 1 and not bool((ts[1:] >= ts[:-1]).all()):
        order = np.argsort(ts, kind="stable")
        index, ts = index[order], ts[order]

    return index, ts, notes


def select_direction(
    cap: CaptureTable,
    name: str,
    src: Host,
    dst: Host,
    layout: PayloadLayout,
    *,
    dedupe_window_ns: int,
    replies: bool,
) -> Direction:
    """Select the datagrams ``src -> dst`` of the rig in ``cap`` and decode their counters.

    Packets are matched on the UDP ports; the addresses are required to match
    too when the rig's addresses occur in the capture at all (a capture taken
    behind NAT, or of a rig whose profile gives other addresses, still works
    on the ports alone, with a note).
    """
    index, ts, notes = rig_records(cap, name, src, dst)

    rspec = layout["round"]
    raw, ok = _raw_field(cap, index, rspec)
    short = int((~ok).sum())
    if short:
        notes.append(f"{name}: {short} datagram(s) too short for the payload layout; ignored")
        index, ts, raw = index[ok], ts[ok], raw[ok]
    # the plant's round is always a real value; a reply's round is "none yet" before the
    # controller ever got a packet
    rounds, none = _to_counter(raw, rspec, has_none=replies)

    extra: dict[str, I64 | None] = {}
    for fname in ("seq", "consumed"):
        spec = layout.get(fname)
        if spec is None:
            extra[fname] = None
            continue
        fraw, fok = _raw_field(cap, index, spec)
        vals, fnone = _to_counter(fraw, spec, has_none=fname == "consumed")
        vals = np.where(fok & ~fnone, vals, -1)
        extra[fname] = vals

    # Duplicates: the same datagram (same bytes) seen again within the window.  The whole
    # payload is compared, not only the counters: a controller that read an empty buffer
    # sends the same round again, a moment later, in a datagram of its own.
    keep = np.ones(ts.size, dtype=bool)
    if ts.size > 1:
        same = rounds[1:] == rounds[:-1]
        for arr in extra.values():
            if arr is not None:
                same &= arr[1:] == arr[:-1]
        same &= (ts[1:] - ts[:-1]) <= dedupe_window_ns
        # the payloads are compared only where the counters and the time say "maybe the same"
        # (a few datagrams): digesting every payload costs more than the rest of the selection
        cand = np.flatnonzero(same)
        if cand.size:
            digest = payload_digest(cap, index[np.concatenate((cand, cand + 1))], layout.size)
            same[cand] = digest[: cand.size] == digest[cand.size :]
        dup = same
        keep[1:] = ~dup
    dups = int((~keep).sum())
    if dups:
        notes.append(f"{name}: {dups} duplicate datagram(s) removed")
    ts, rounds, none = ts[keep], rounds[keep], none[keep]
    for k, arr in extra.items():
        if arr is not None:
            extra[k] = arr[keep]

    bits = wrap_bits(rspec)
    valid = ~none
    if valid.any() and bits is not None:
        rounds = rounds.copy()
        rounds[valid] = _unwrap(rounds[valid], bits)
    rounds = np.where(valid, rounds, NONE)
    for fname in ("seq", "consumed"):
        arr = extra[fname]
        spec = layout.get(fname)
        if arr is not None and spec is not None:
            v = arr >= 0
            if v.any():
                arr = arr.copy()
                arr[v] = _unwrap(arr[v], wrap_bits(spec))
                extra[fname] = arr
    return Direction(
        name=name,
        ts_ns=ts,
        round=rounds,
        seq=extra["seq"],
        consumed=extra["consumed"],
        duplicates=dups,
        short_payloads=short,
        notes=notes,
    )
