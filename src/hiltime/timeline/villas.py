"""Pick one direction of a VILLASnode rig's samples and key them to rounds; the origin timestamps' delays.

Each VILLAS binary sample (:mod:`hiltime.io.villas`) of the direction is one packet, at
its datagram's capture time (several samples in one datagram share it).  The round key is
the ``sequence`` (u32, unwrapped in capture order) or the origin timestamp over the sample
time.  A looped-back VILLASnode path forwards a sample with its ``sequence`` and origin
timestamp kept (VILLASnode's ``fix`` hook only fills in missing ones), so the reply's
``sequence`` is the round of the sample it used, exactly, as a lockstep MAVLink reply's
``time_usec`` is: no matching by order is needed.

The origin timestamp is the sender's clock when the sample was made.  On the plant's
clock (the sender's), with the controller's arrivals mapped onto it by hiltime's clock
fit, it gives the one-way delay from the sample's making to its arrival at the
controller host (:func:`origin_delays`): the plant's own send latency (origin to its wire
time) plus the network's; VILLASnode's ``stats`` hook reports the same difference with the
receiver's clock uncorrected (``owd``), which holds the two clocks' offset as well.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from ..io.capture.table import CaptureTable
from ..io.villas import decode_capture
from ..rig import Host, MessageSpec
from .select import Direction, _unwrap, rig_datagrams

I64 = npt.NDArray[np.int64]
#: u32 ``sequence``
SEQUENCE_BITS = 32


def select_villas(cap: CaptureTable, name: str, src: Host, dst: Host, spec: MessageSpec, sample_time_ns: int, *,
                  dedupe_window_ns: int) -> Direction:
    """The VILLAS samples ``src -> dst`` in ``cap`` as a :class:`Direction`.

    ``Direction.stamp_ns`` holds each sample's origin timestamp (ns since the epoch, the
    sender's clock; for a forwarded reply the plant's).
    """
    index, ts, notes, dups = rig_datagrams(cap, name, src, dst, dedupe_window_ns)
    smp = decode_capture(cap, index)
    if smp.bad_datagrams:
        notes.append(f"{name}: {smp.bad_datagrams} datagram(s) ({smp.garbage_bytes} bytes) that are no whole "
                     "VILLAS binary samples ignored")
    data = smp.type == 0
    if (~data).any():
        notes.append(f"{name}: {int((~data).sum())} VILLAS start/stop sample(s) ignored")
    order = np.argsort(smp.record, kind="stable")  # samples in buffer order; records are in time order
    pos = np.searchsorted(index, smp.record[order]) if bool(np.all(index[1:] > index[:-1])) else None
    if pos is None:
        o = np.argsort(index, kind="stable")
        pos = o[np.searchsorted(index[o], smp.record[order])]
    take = order[data[order]]
    pos = pos[data[order]]
    f_ts = ts[pos]
    origin = smp.origin_ns[take]
    if spec.round.field == "sequence":
        rounds = _unwrap(smp.sequence[take], SEQUENCE_BITS)
    else:  # the origin timestamp over the sample time (in ns whatever the unit says: the header's own)
        rounds = (origin + np.int64(sample_time_ns // 2)) // np.int64(sample_time_ns)
    if not take.size and len(smp):
        notes.append(f"{name}: no VILLAS data sample")
    return Direction(name=name, ts_ns=f_ts, round=rounds.astype(np.int64), seq=None, consumed=None, duplicates=dups,
                     notes=notes, stamp_ns=origin.astype(np.int64))


def _stats(v: I64) -> dict[str, float | None]:
    if not v.size:
        return {"median": None, "p99": None, "max": None}
    f = v.astype(np.float64) / 1e9
    return {"median": float(np.median(f)), "p99": float(np.percentile(f, 99)), "max": float(f.max())}


def _first(d: Direction) -> tuple[I64, I64, I64]:
    """(round, capture time, origin) of the first sample of each round (>= 0)."""
    _, first = np.unique(d.round, return_index=True)
    first = first[d.round[first] >= 0]
    assert d.stamp_ns is not None
    return d.round[first], d.ts_ns[first], d.stamp_ns[first]


def _by_round(a: I64, b: I64) -> tuple[I64, I64]:
    """Positions in ``a`` and ``b`` (both sorted, unique) of their common rounds."""
    _, ia, ib = np.intersect1d(a, b, assume_unique=True, return_indices=True)
    return ia, ib


def origin_delays(po: Direction, pd_: Direction, bd: Direction,
                  to_ref: Callable[[I64], Any] | None) -> dict[str, object]:
    """What the origin timestamps tell (the summary's ``protocol.origin``), times in seconds.

    - ``one_way_s``: controller arrival (its capture, mapped onto the plant's clock by the
      clock fit) minus origin, per round: the sample's age when it reached the controller
      host, on the sender's clock (None without the controller's capture or a clock).
    - ``one_way_uncorrected_s``: the same on the controller's clock as read, VILLASnode's
      ``owd`` (the clocks' offset and drift in it).
    - ``send_s``: plant wire time minus origin (both the plant's clock): the sender's latency.
    - ``echo_round_trip_s``: reply arrival at the plant minus the origin it carries, when
      replies forward the plant's samples (their origin is the plant's for the same round).
    """
    out: dict[str, object] = {"rounds": 0}
    have_p = not po.empty and po.stamp_ns is not None
    have_c = not pd_.empty and pd_.stamp_ns is not None
    if have_c:
        rc, tc, oc = _first(pd_)
        out["rounds"] = int(rc.size)
        out["one_way_uncorrected_s"] = _stats(tc - oc)
        if to_ref is not None:
            out["one_way_s"] = _stats(np.asarray(to_ref(tc), np.int64) - oc)
        else:
            out["one_way_s"] = None
            out["unknown"] = "no clock fit (the plant's capture is needed): one-way delays on the sender's clock unknown"
    if have_p:
        rp, tp, op = _first(po)
        out["send_s"] = _stats(tp - op)
        if not bd.empty and bd.stamp_ns is not None:
            ok = bd.round >= 0
            rb, tb, ob = bd.round[ok], bd.ts_ns[ok], bd.stamp_ns[ok]
            pos = np.clip(np.searchsorted(rp, rb), 0, max(rp.size - 1, 0))
            echo = (rp[pos] == rb) & (op[pos] == ob) if rp.size else np.zeros(rb.size, bool)
            out["echoed"] = bool(echo.mean() > 0.5) if echo.size else None
            out["echo_round_trip_s"] = _stats(tb[echo] - ob[echo]) if echo.any() else None
    out["method"] = ("origin timestamps of the samples: arrival minus origin on the sender's (the plant's) clock, "
                     "the controller's arrivals mapped onto it by the clock fit")
    return out


__all__ = ["origin_delays", "select_villas"]
