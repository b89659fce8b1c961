"""The pcap record walk in numpy: guess where the records are, verify every guess.

Walking a pcap file is sequential (each record's caplen says where the next one
starts), which is why :func:`hiltime.io.capture._kernels.walk_pcap` is a compiled
loop.  Loading numba costs more than walking a million records, though, so this
walk does without it for the files that are the rule: record sizes that repeat
(a HIL rig's datagrams have a few fixed sizes, in a steady order).

Each step guesses the next ``k`` record offsets from the period of the sizes seen
so far, reads every guessed header in one gather and keeps the guesses up to the
first one that the previous record's caplen does not confirm.  A kept offset is
therefore exactly where the sequential walk puts it: a wrong guess costs time,
never a wrong record.  A record that is damage (caplen over the maximum, data or
header past the end) ends the walk as the compiled loop ends it.  When guessing
breaks, the next records are read one by one (more of them where it keeps breaking)
before guessing again; when most records had to be read one by one (sizes without a
pattern), the rest of the file goes to the compiled loop (the ``fallback``).
"""

from __future__ import annotations

import struct
import sys
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from .records import PCAP_OK, PCAP_TOO_BIG, PCAP_TRUNC_DATA, PCAP_TRUNC_HEADER

I64 = npt.NDArray[np.int64]
U32 = npt.NDArray[np.uint32]

#: (n, status, status_offset, status_value, n_over_snap, first_over_snap_off, ts_ns, data_off, caplen, origlen)
WalkResult = tuple[int, int, int, int, int, int, I64, I64, I64, I64]

_K_MIN = 64
_K_MAX = 1 << 17
_PERIOD_MAX = 32  # longest repeating pattern of record sizes looked for
_PERIOD_WINDOW = 512  # over this many of the latest records
_RESYNC = 4  # records read one by one where the pattern broke
_ONE_BY_ONE_MAX = 4096  # records read one by one at most between two guesses
#: the compiled walk takes over once more than this many records, and most, were read one by one
_GIVE_UP_ONE_BY_ONE = 100_000


class _Headers:
    """The 16-byte record header at any byte offset of ``buf``, as four 32-bit words.

    One gather per record of a strided view (no copy; stride 1 byte) whose items are
    16 bytes: a record's seconds, fraction, caplen and origlen come in one read of its
    cache line instead of one per field.  The words are in the machine's byte order
    (numpy gathers a byte-swapped dtype several times slower): a big-endian file's
    words are swapped after the gather.
    """

    def __init__(self, buf: npt.NDArray[np.uint8], big: bool) -> None:
        m = max(buf.shape[0] - 15, 0)
        src = buf if m else np.zeros(16, np.uint8)
        self.rows = np.ndarray(shape=(m,), dtype="V16", buffer=src, strides=(1,))
        self.swap = big == (sys.byteorder == "little")

    def __getitem__(self, idx: I64) -> U32:
        """The headers at ``idx`` as a (k, 4) uint32 array: seconds, fraction, caplen, origlen."""
        v = self.rows[idx].view(np.uint32).reshape(-1, 4)
        return v.byteswap() if self.swap else v


def _period(strides: I64) -> int:
    """The shortest p <= 32 with which the latest record sizes repeat (best match if none repeats)."""
    h = strides[-_PERIOD_WINDOW:]
    best, best_hits = 1, -1
    for p in range(1, min(_PERIOD_MAX, h.size - 1) + 1):
        hits = int(np.count_nonzero(h[p:] == h[:-p]))
        if hits == h.size - p:
            return p
        if hits > best_hits:
            best, best_hits = p, hits
    return best


def walk_pcap(buf: npt.NDArray[np.uint8], start: int, big: bool, hdrsize: int, nano: bool, snapshot: int,
              maxsnap: int, lengths_mode: int,
              fallback: Callable[[int], WalkResult] | None = None) -> WalkResult:
    """Walk the pcap records of ``buf`` from ``start``: the result of the compiled walk, in numpy.

    ``fallback(pos)`` walks from offset ``pos`` to the end (the compiled loop), used
    when the record sizes have no pattern to guess from; without one, guessing goes on.

    Examples
    --------
    >>> from hiltime.synth.pcapwrite import pcap_bytes  # doctest: +SKIP
    >>> n, status, *_ = walk_pcap(buf, 24, False, 16, False, 262144, 262144, 0)  # doctest: +SKIP
    """
    end = int(buf.shape[0])
    hdr = _Headers(buf, big)
    pos = int(start)
    out = _Columns(nano)  # the verified records, filled as they are found
    recent = np.empty(0, np.int64)  # latest record strides (header + caplen)
    k = _K_MIN
    period = 0  # of the record sizes; 0 = to be found from `recent`
    fails = 0  # guessing steps in a row that kept fewer than _K_MIN records
    n_kept = n_one = 0
    view = memoryview(buf.data)
    unpack = struct.Struct(">II" if big else "<II").unpack_from  # (caplen, origlen) as stored
    status, where, value = PCAP_OK, end, 0
    rest: WalkResult | None = None
    while True:
        if pos == end:
            break
        if end - pos < hdrsize:
            status, where, value = PCAP_TRUNC_HEADER, pos, end - pos
            break
        if recent.size == 0:
            pattern = hdrsize + _lengths(hdr[np.array([pos], np.int64)], lengths_mode)[0]
        else:
            period = period or _period(recent)
            pattern = recent[-period:]
        guess = np.tile(pattern, k // pattern.size + 1)[:k]
        offs = np.empty(k, np.int64)
        offs[0] = pos
        np.cumsum(guess[:-1], out=offs[1:])
        offs[1:] += pos
        offs = offs[: int(np.searchsorted(offs, end - hdrsize, side="right"))]  # whole headers only
        h = hdr[offs]
        cl = _lengths(h, lengths_mode)[0]
        nxt = offs + hdrsize + cl
        # record i is where the walk puts it if every record before it was confirmed
        wrong = np.flatnonzero(nxt[:-1] != offs[1:])
        m = int(wrong[0]) + 1 if wrong.size else offs.size
        bad = np.flatnonzero((cl[:m] > maxsnap) | (nxt[:m] > end))
        if bad.size:
            m = int(bad[0])
        if m:
            out.add(offs[:m], h[:m], lengths_mode, (end - pos) // max(int(nxt[0] - offs[0]), 1))
            n_kept += m
            j = max(0, m - _PERIOD_WINDOW)
            recent = np.concatenate((recent[-_PERIOD_WINDOW:], nxt[j:m] - offs[j:m]))
            pos = int(nxt[m - 1])
        if bad.size:  # the record at pos is damage: the walk stops there
            c = int(cl[m])
            status, where, value = (PCAP_TOO_BIG if c > maxsnap else PCAP_TRUNC_DATA), pos, c
            break
        if m == offs.size:
            k = min(2 * k, _K_MAX)
            continue
        # the pattern broke (a reordered or odd-sized record): step over the next records one
        # by one, then guess again with the same period (found anew where it kept failing);
        # where guessing keeps failing (replies overtaking requests for a while), more of them
        k = max(_K_MIN, min(k, 2 * m))  # the next run is likely as long as this one
        if m < _K_MIN:
            fails += 1
            period = 0
        else:
            fails = 0
        todo = max(_RESYNC, period) if fails < 2 else min(_K_MIN << fails, _ONE_BY_ONE_MAX)
        one: list[int] = []
        for _ in range(todo):
            if end - pos < hdrsize:
                break
            c, o = unpack(view, pos + 8)
            if lengths_mode == 1 or (lengths_mode == 2 and c > o):
                c = o
            if c > maxsnap or end - pos - hdrsize < c:
                break  # damage: the next step finds it and stops
            one.append(pos)
            pos += hdrsize + c
        if one:
            n_one += len(one)
            last = np.array(one, np.int64)
            out.add(last, hdr[last], lengths_mode, 0)
            n_kept += len(one)
            recent = np.concatenate((recent[-_PERIOD_WINDOW:], np.diff(last), [pos - one[-1]]))
        if fallback is not None and n_one > _GIVE_UP_ONE_BY_ONE and 2 * n_one > n_kept:
            rest = fallback(pos)
            break
    off, ts, cl, ol = out.columns()
    off += hdrsize
    over = cl > snapshot
    n_over = int(np.count_nonzero(over))
    first_over = int(off[int(np.argmax(over))]) - hdrsize if n_over else -1
    if n_over:
        cl[over] = snapshot  # libpcap reads `snapshot` bytes and reports that caplen
    n = int(off.size)
    if rest is not None:
        n2, status, where, value, over2, first2, ts2, off2, cl2, ol2 = rest
        n += n2
        if first_over < 0:
            first_over = first2
        n_over += over2
        ts, off, cl, ol = (np.concatenate(p) for p in ((ts, ts2), (off, off2), (cl, cl2), (ol, ol2)))
    return n, status, where, value, n_over, first_over, ts, off, cl, ol


class _Columns:
    """The walk's output columns (offset, timestamp, caplen, origlen), filled chunk by chunk.

    Sized at the first chunk for the records the rest of the file holds at that chunk's
    first record size, and doubled where it holds more: no list of pieces to join and no
    temporaries the size of the file (the first touch of fresh memory is much of a walk's
    cost).  Pages past the last record are never touched.
    """

    def __init__(self, nano: bool) -> None:
        self.n = 0
        self.scale = 1 if nano else 1000
        self.cols = [np.empty(0, np.int64) for _ in range(4)]

    def add(self, offs: I64, heads: U32, lengths_mode: int, expect: int) -> None:
        """Append the records at ``offs`` (headers ``heads``); ``expect``: records still to come, a guess."""
        k = offs.shape[0]
        if self.n + k > self.cols[0].shape[0]:
            size = max(self.n + max(k, expect) + 1, 2 * self.cols[0].shape[0])
            for i, col in enumerate(self.cols):
                grown = np.empty(size, np.int64)
                grown[: self.n] = col[: self.n]
                self.cols[i] = grown
        s = slice(self.n, self.n + k)
        off, ts, cl, ol = self.cols
        off[s] = offs
        cl[s], ol[s] = _lengths(heads, lengths_mode)
        t = ts[s]
        t[:] = heads[:, 0]
        t *= 1_000_000_000
        t += heads[:, 1].view(np.int32).astype(np.int64) * self.scale  # the fraction is signed, as libpcap reads it
        self.n += k

    def columns(self) -> tuple[I64, I64, I64, I64]:
        """(offset, ts_ns, caplen, origlen) of the records added."""
        off, ts, cl, ol = (c[: self.n] for c in self.cols)
        return off, ts, cl, ol


def _lengths(heads: U32, lengths_mode: int) -> tuple[I64, I64]:
    """(caplen, origlen) of record headers (:class:`_Headers`), swapped as the file's version says."""
    cl = heads[:, 2].astype(np.int64)
    ol = heads[:, 3].astype(np.int64)
    if lengths_mode == 1:
        return ol, cl
    if lengths_mode == 2:
        swap = cl > ol
        return np.where(swap, ol, cl), np.where(swap, cl, ol)
    return cl, ol
