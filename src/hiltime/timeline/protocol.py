"""Pick one direction of a protocol rig's traffic (MAVLink, VILLAS) and key its messages to rounds.

A protocol profile names the message and the field that keys the round (see
:class:`hiltime.rig.MessageSpec`).  Each message of that kind from the named
system/component is one packet of the direction, at its datagram's capture time
(several frames in one datagram share it); other messages, other senders and
frames whose CRC fails are left out and counted in the notes.  MAVLink frames are
decoded by :mod:`hiltime.io.mavlink`, VILLAS samples by :mod:`hiltime.io.villas`.

Keys: a time field (``time_usec`` in us) keys round ``rint(value / sample time)``,
exactly in integers; a counter (VILLAS ``sequence``) is the round.  A reply whose
time is 0 has no round yet (PX4 sends none before its first HIL_SENSOR; a board
that replies anyway has no simulator time to give).  The MAVLink header ``seq``
(8 bits) is unwrapped in capture order when the profile makes it the seq.
"""

from __future__ import annotations

import warnings
from collections import Counter
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from numba import njit

from ..clock import fit_clock
from ..errors import AnalysisError, HiltimeWarning
from ..io.capture.table import CaptureTable
from ..io.mavlink import FrameTable, decode_bytes, decode_capture, decode_tcp, fields
from ..io.tcp import tcp_streams
from ..rig import ROUND_UNITS, Host, MessageSpec, RigProfile
from .select import NONE, Direction, _unwrap, rig_datagrams
from .villas import origin_delays, select_villas

I64 = npt.NDArray[np.int64]
#: HIL_ACTUATOR_CONTROLS.flags bit 0: the flight stack runs in lockstep with the simulator.
LOCKSTEP_FLAG = 1



@dataclass(frozen=True)
class ProtocolFindings:
    """What a protocol rig's packets tell beyond the timeline (the summary's ``protocol``).

    Attributes
    ----------
    name : the profile's protocol (``mavlink``).
    lockstep : the replies carry the lockstep flag (None: no reply seen).
    board_clock : the board clock's drift from the replies' own time stamps
        (:func:`board_clock`): ``drift_ppm`` (None with ``unknown``: why), ``pairs``, ``method``.
    timesync : the flight stack's own two-way clock exchange (:func:`timesync_clock`).
    origin : VILLAS: the delays the samples' origin timestamps give
        (:func:`hiltime.timeline.villas.origin_delays`); None for MAVLink.
    """

    name: str
    lockstep: bool | None
    board_clock: dict[str, object]
    timesync: dict[str, object]
    origin: dict[str, object] | None = None

    def to_dict(self) -> dict[str, object]:
        out: dict[str, object] = {"name": self.name, "lockstep": self.lockstep, "board_clock": dict(self.board_clock),
                                  "timesync": dict(self.timesync)}
        if self.origin is not None:
            out["origin"] = dict(self.origin)
        return out

def key_to_round(values: I64, spec: MessageSpec, sample_time_ns: int) -> I64:
    """Round per key value: nearest whole sample time for a time field, the value for a counter.

    Examples
    --------
    >>> from hiltime.rig import RoundField
    >>> spec = MessageSpec("HIL_SENSOR", RoundField("time_usec", "us"))
    >>> key_to_round(np.array([4000, 8001, 11999]), spec, 4_000_000).tolist()
    [1, 2, 3]
    """
    scale = ROUND_UNITS[spec.round.unit]
    v = np.asarray(values, dtype=np.int64)
    if scale is None:
        return v
    ns = v * np.int64(scale)
    return (ns + np.int64(sample_time_ns // 2)) // np.int64(sample_time_ns)


def key_to_ns(values: I64, spec: MessageSpec) -> I64 | None:
    """A time key in ns (None for a counter)."""
    scale = ROUND_UNITS[spec.round.unit]
    return None if scale is None else np.asarray(values, np.int64) * np.int64(scale)


def _mavlink_notes(name: str, frames: FrameTable, chosen: npt.NDArray[np.bool_], spec: MessageSpec) -> list[str]:
    notes: list[str] = []
    bad = ~frames.crc_ok
    if bad.any():
        notes.append(f"{name}: {int(bad.sum())} MAVLink frame(s) with a bad CRC or an unknown message id ignored")
    other = frames.crc_ok & ~chosen
    if other.any():
        names = frames.names()[other]
        who = [f"{n} {s}/{c}" for n, s, c in zip(names.tolist(), frames.sysid[other].tolist(),
                                                   frames.compid[other].tolist(), strict=True)]
        top = ", ".join(f"{k} x{v}" for k, v in Counter(who).most_common(6))
        notes.append(f"{name}: {int(other.sum())} other MAVLink frame(s) ignored (message system/component: {top})")
    if frames.garbage_bytes or frames.cut_frames:
        notes.append(f"{name}: {frames.garbage_bytes} byte(s) that are no MAVLink frame and "
                     f"{frames.cut_frames} frame(s) cut by the datagram's end ignored")
    if not chosen.any() and len(frames):
        notes.append(f"{name}: no {spec.message} frame" + (f" from system {spec.sysid}" if spec.sysid is not None else "")
                     + (f" component {spec.compid}" if spec.compid is not None else ""))
    return notes


def select_mavlink(
    cap: CaptureTable, name: str, src: Host, dst: Host, spec: MessageSpec, sample_time_ns: int, *,
    dedupe_window_ns: int, replies: bool, transport: str = "udp",
) -> Direction:
    """The ``spec.message`` frames ``src -> dst`` in ``cap`` as a :class:`Direction`.

    Over TCP, the direction's byte stream is reassembled (:mod:`hiltime.io.tcp`) and each
    frame takes the capture time of the segment that delivered its last byte; gaps in the
    stream (bytes the capture lost) are reported, and no frame is read across one.

    ``Direction.stamp_ns`` holds the key field in ns (the simulator's time, or without
    lockstep the board's), ``Direction.lockstep`` whether replies carry the lockstep
    flag (HIL_ACTUATOR_CONTROLS.flags bit 0; None for other messages).
    """
    assert spec.message is not None
    dups = 0
    if transport == "tcp":
        frames, index, ts, notes = _tcp_frames(cap, name, src, dst)
    else:
        index, ts, notes, dups = rig_datagrams(cap, name, src, dst, dedupe_window_ns)
        frames = decode_capture(cap, index)
    want = [spec.round.field] + (["flags"] if spec.message == "HIL_ACTUATOR_CONTROLS" else [])
    mf = fields(frames, spec.message, want, sysid=spec.sysid, compid=spec.compid)
    chosen = np.zeros(len(frames), dtype=bool)
    chosen[mf.frame] = True
    notes += _mavlink_notes(name, frames, chosen, spec)
    # frames come in the order of ``index`` (time order); each takes its datagram's time
    pos = np.searchsorted(index, mf.record) if bool(np.all(index[1:] > index[:-1])) else _positions(index, mf.record)
    f_ts = ts[pos]
    key = np.asarray(mf[spec.round.field]).astype(np.int64)
    rounds = key_to_round(key, spec, sample_time_ns)
    if replies:
        rounds = np.where(key == 0, NONE, rounds)
    seq = None
    if spec.seq == "header":
        raw = frames.seq[mf.frame].astype(np.int64)
        seq = _unwrap(raw, 8)
    lockstep = None
    if "flags" in want:
        flags = np.asarray(mf["flags"]).astype(np.uint64)
        lock = (flags & np.uint64(LOCKSTEP_FLAG)) != 0
        lockstep = bool(lock[key != 0].mean() > 0.5) if (key != 0).any() else None
    ts_frames = fields(frames, "TIMESYNC", ["tc1", "ts1"])
    ts_pos = _positions(index, ts_frames.record) if len(ts_frames) else np.empty(0, np.int64)
    timesync = np.stack([np.asarray(ts_frames["tc1"]).astype(np.int64), np.asarray(ts_frames["ts1"]).astype(np.int64),
                         ts[ts_pos]], axis=1) if len(ts_frames) else np.empty((0, 3), np.int64)
    return Direction(name=name, ts_ns=f_ts, round=rounds, seq=seq, consumed=None, duplicates=dups,
                     notes=notes, stamp_ns=key_to_ns(key, spec), lockstep=lockstep, timesync=timesync)


def _tcp_frames(cap: CaptureTable, name: str, src: Host, dst: Host) -> tuple[FrameTable, I64, I64, list[str]]:
    """The frames of the TCP direction ``src -> dst`` (ports; addresses too when they match),
    with the records that delivered them: (frames, record index, ts, notes)."""
    streams = [s for s in tcp_streams(cap) if (s.sport, s.dport) == (src.port, dst.port)]
    exact = [s for s in streams if (s.src, s.dst) == (src.address, dst.address)]
    notes: list[str] = []
    if streams and not exact:
        notes.append(f"{name}: no TCP stream has the profile's addresses {src.address} -> {dst.address}; "
                     f"matched on ports {src.port} -> {dst.port} alone")
    chosen = exact or streams
    if not chosen:
        empty = np.empty(0, np.int64)
        return decode_bytes(b""), empty, empty, notes
    if len(chosen) > 1:
        notes.append(f"{name}: {len(chosen)} TCP connections on these ports (reconnections); each read on its own")
    frags = max(s.fragments for s in chosen)
    if frags:  # not reassembled (counted and warned): TCP over a path that fragments is rare and lossy
        warnings.warn(f"{name}: {frags} TCP record(s) inside IP fragments from {src.address} to {dst.address} were "
                      "not reassembled: the frames they carry are missing from the timeline", HiltimeWarning, stacklevel=2)
    tables = [decode_tcp(s) for s in chosen]
    for s in chosen:
        lost = sum(g.size for g in s.gaps)
        if lost:
            notes.append(f"{name}: the TCP stream has {len(s.gaps)} gap(s), {lost} byte(s) the capture did not "
                         "record; frames in them are missing from the timeline (none is read across a gap)")
    frames = tables[0] if len(tables) == 1 else _concat(tables)
    rec = np.unique(frames.record)
    ts = np.asarray(cap.ts_ns, np.int64)[rec]
    order = np.argsort(ts, kind="stable")
    return frames, rec[order], ts[order], notes


def _concat(tables: list[FrameTable]) -> FrameTable:
    """Frames of several streams as one table (each stream's own buffer offsets made global)."""
    shift = np.cumsum([0] + [t.buffer.size for t in tables[:-1]])
    cols = {k: np.concatenate([getattr(t, k) for t in tables]) for k in
            ("record", "version", "payload_len", "seq", "sysid", "compid", "msgid", "status", "signed")}
    offset = np.concatenate([t.offset + s for t, s in zip(tables, shift, strict=True)])
    return FrameTable(offset=offset, buffer=np.concatenate([t.buffer for t in tables]),
                      garbage_bytes=sum(t.garbage_bytes for t in tables), cut_frames=sum(t.cut_frames for t in tables),
                      **cols)


def _positions(index: I64, records: I64) -> I64:
    order = np.argsort(index, kind="stable")
    return order[np.searchsorted(index[order], records)]




def select_protocol(cap: CaptureTable, role: str, profile: RigProfile, *, dedupe_window_ns: int) -> tuple[Direction, Direction]:
    """Both directions of a protocol rig in one host's capture: (plant -> controller, controller -> plant)."""
    assert profile.messages is not None
    p, c = profile.plant, profile.controller
    out_, in_ = ("plant out", "plant in") if role == "plant" else ("controller in", "controller out")
    ts = profile.sample_time_ns
    m = profile.messages
    if m.protocol == "villas":
        return (select_villas(cap, out_, p, c, m.plant_to_controller, ts, dedupe_window_ns=dedupe_window_ns),
                select_villas(cap, in_, c, p, m.controller_to_plant, ts, dedupe_window_ns=dedupe_window_ns))
    if m.protocol != "mavlink":
        raise AnalysisError(f"{profile.source}: payload.protocol: the analyzer has no round timeline for {m.protocol!r}")
    fwd = select_mavlink(cap, out_, p, c, m.plant_to_controller, ts,
                         dedupe_window_ns=dedupe_window_ns, replies=False, transport=m.transport)
    rev = select_mavlink(cap, in_, c, p, m.controller_to_plant, ts,
                         dedupe_window_ns=dedupe_window_ns, replies=True, transport=m.transport)
    return fwd, rev


@njit(cache=True, nogil=True)
def _replay_fifo(arr_t: I64, arr_round: I64, send_t: I64, capacity: np.int64) -> I64:
    """The round each send used: a FIFO of ``capacity`` that drops arrivals when full,
    popped once per send (its oldest arrival; an empty FIFO repeats the last round)."""
    out = np.full(send_t.shape[0], -1, np.int64)
    fifo = np.empty(capacity + 1, np.int64)  # capacity >= 1 (the profile says so)
    head = 0
    size = 0
    i = 0
    last = np.int64(-1)
    for j in range(send_t.shape[0]):
        while i < arr_t.shape[0] and arr_t[i] <= send_t[j]:
            if size < capacity:
                fifo[(head + size) % capacity] = arr_round[i]
                size += 1
            i += 1
        if size > 0:
            last = fifo[head]
            head = int((head + 1) % capacity)
            size -= 1
        out[j] = last
    return out


def _read_times(bo: Direction) -> I64:
    """When each reply's control step read its input, on the controller capture's clock.

    The reply's ``time_usec`` is the board's time at the step; mapped onto the capture's
    clock by the lower envelope of (capture time - board time) it falls at most the shortest
    step's duration early.  A message that arrived after the step read its input (while it
    computed) is then not counted as read.  Without usable board times: the send times.
    """
    t = np.asarray(bo.ts_ns, np.int64)
    good = bo.stamp_ns > 0 if bo.stamp_ns is not None else np.zeros(t.size, bool)
    if int(good.sum()) < 3 or bo.stamp_ns is None:
        return np.ascontiguousarray(t)
    empty = np.empty(0, np.int64)
    # the envelope LP alone, as for the board clock (the window-minima refinement follows a load
    # that delays whole windows of replies, and would put reads late)
    fit = fit_clock(bo.stamp_ns[good], t[good], empty, empty, steps="none", segments="none", method="lp")
    read = np.where(good, np.minimum(np.asarray(fit.to_local(bo.stamp_ns), np.int64), t), t)
    return np.ascontiguousarray(np.maximum.accumulate(read))


def replies_without_lockstep(pd_: Direction, bo: Direction, bd: Direction, capacity: int, notes: list[str]) -> None:
    """Key replies that carry the board's own time (no lockstep) to rounds, in place.

    At the controller, the plant messages that reached it and the replies it sent are
    replayed through its receive buffer as the profile gives it (``capacity`` messages,
    arrivals dropped when full, one popped per reply, an empty buffer repeating the last
    round), each reply read at the board time it carries (:func:`_read_times`).  The plant host's
    copy of a reply takes the round of the controller's copy with the same header seq.
    Without the controller's capture a reply's round is not known: it stays -1.
    """
    for d in (bo, bd):
        if d.stamp_ns is not None:
            d.round = np.full(d.ts_ns.size, NONE, np.int64)
    if bo.empty or pd_.empty:
        notes.append("replies carry the board's clock, not the simulator's time (no lockstep): without the "
                     "controller's capture the round each reply answers is not known")
        return
    ok = pd_.round >= 0
    read = _read_times(bo)
    bo.round = _replay_fifo(np.ascontiguousarray(pd_.ts_ns[ok]), np.ascontiguousarray(pd_.round[ok]), read,
                            np.int64(capacity))
    # a message that arrived between a step's read (as estimated) and its reply's send may have
    # been read by it or not: the controller's drops and empty reads can be off by that many
    arr = pd_.ts_ns[ok]
    unsure = int((np.searchsorted(arr, bo.ts_ns, side="right") - np.searchsorted(arr, read, side="right")).sum())
    if unsure:
        notes.append(f"replies without lockstep: {unsure} plant message(s) reached the controller while a step was "
                     "computing (between its read, from the board time, and its reply): whether that step read them "
                     f"is not in the captures, so controller_buffer_drops and controller_empty_reads may each be off by up to {unsure}")
    notes.append("replies carry the board's clock, not the simulator's time (no lockstep): each reply is keyed to "
                 f"a round by replaying the controller's capture through its receive buffer ({capacity} message(s), "
                 "full: arrivals dropped), one message per reply, read at the board time the reply carries")
    if not bd.empty and bd.seq is not None and bo.seq is not None and bo.seq.size:
        order = np.argsort(bo.seq, kind="stable")
        j = np.clip(np.searchsorted(bo.seq[order], bd.seq), 0, order.size - 1)
        jj = order[j]
        bd.round = np.where(bo.seq[jj] == bd.seq, bo.round[jj], NONE)



def renumber_header_seq(bo: Direction, bd: Direction) -> None:
    """Make the header seq count replies only, in place (the controller's capture has them all).

    A flight stack's header seq counts every frame it sends on the link (TIMESYNC,
    HEARTBEAT ... between the replies), so consecutive replies need not have consecutive
    seqs.  The controller's own capture holds every frame it sent: each reply there gets
    its rank, and the plant host's copy of a reply (the same header seq) gets that rank too.
    Without the controller's capture the seqs stay as sent.
    """
    if bo.seq is None or bo.empty:
        return
    sent = bo.seq
    others = sent - sent[0] - np.arange(sent.size, dtype=np.int64)  # other frames before each reply
    if bd.seq is not None and not bd.empty:
        i = np.clip(np.searchsorted(sent, bd.seq, side="right") - 1, 0, sent.size - 1)
        bd.seq = bd.seq - sent[0] - others[i]
    bo.seq = sent - sent[0] - others


def board_clock(bd: Direction) -> dict[str, object]:
    """The board's own clock against the plant's: a third clock estimate, beside the captures'.

    Without lockstep each reply carries the board's time at its send (``time_usec``); the
    plant's capture has its arrival on the plant's clock (the simulator's host).  Their
    lower envelope (the one-way delay) over time gives the board clock's drift against
    the plant's, from the packets and one capture, independent of the controller's
    capture and its timestamps.  With lockstep the board's clock is in no packet (None,
    with why).
    """
    if bd.lockstep is not False or bd.stamp_ns is None:
        why = ("lockstep replies carry the simulator's time, not the board's: the board clock is in no packet"
               if bd.lockstep else "no reply without lockstep in the plant's capture")
        return {"drift_ppm": None, "pairs": 0, "unknown": why}
    ok = bd.stamp_ns > 0
    if int(ok.sum()) < 3:
        return {"drift_ppm": None, "pairs": int(ok.sum()), "unknown": "fewer than 3 replies with a board time"}
    empty = np.empty(0, np.int64)
    # the lower-envelope LP alone: the window-minima refinement regresses each window's
    # minimum, and on a loaded board whole windows of replies leave late (a stall, a slow
    # control step after it) -- 176.5 ppm for a true 150 on a rig run with ~100 ms stalls,
    # where the LP's supporting line through the floor gave 149.94
    fit = fit_clock(empty, empty, bd.stamp_ns[ok], bd.ts_ns[ok], steps="none", segments="none", method="lp")
    return {"drift_ppm": float(fit.drift_ppm), "pairs": int(ok.sum()),
            "method": "lower envelope of the replies' time_usec (board clock) against their arrival in the plant's capture"}


def timesync_clock(answers: Direction, requests: Direction, *, capture_drift_ppm: float | None) -> dict[str, object]:
    """The flight stack's TIMESYNC exchanges as a clock estimate of its own.

    The flight stack asks with ``ts1`` = its clock (``tc1`` 0); the simulator answers with
    ``tc1`` = its clock and ``ts1`` echoed.  As the flight stack does, each exchange is
    taken at its midpoint: the simulator's ``tc1`` against the board's ``ts1`` plus half the
    round trip, the round trip measured on the controller's capture (request out to answer
    in; ``requests`` = the controller's replies direction, ``answers`` = the plant's
    messages as the controller received them), and only the exchanges with the shortest
    round trips (at most the median) are kept, as PX4 rejects slow ones.  The line through
    them is the board's drift against the simulator, beside hiltime's (``capture_drift_ppm``);
    ``resolution_ppm`` bounds its error (a simulator that answers at its next tick makes
    round trips of a sample time or more, so this estimate is far coarser than the captures').
    ``offset_s`` is the board's clock minus the simulator's at the first exchange kept, as the
    flight stack estimates it (``offset_bound_s``: half the longest round trip kept); it is
    between the two applications' clocks (PX4's board clock counts from boot), which are not the
    captures' clocks, so it is no estimate of hiltime's ``clock.offset_s``.
    """
    ans = answers.timesync if answers.timesync is not None else np.empty((0, 3), np.int64)
    req = requests.timesync if requests.timesync is not None else np.empty((0, 3), np.int64)
    ans, req = ans[ans[:, 0] != 0], req[req[:, 0] == 0]
    if not ans.size or not req.size:
        return {"exchanges": 0, "drift_ppm": None,
                "unknown": "no TIMESYNC request and answer in the controller's capture"}
    order = np.argsort(req[:, 1], kind="stable")
    j = np.clip(np.searchsorted(req[order, 1], ans[:, 1]), 0, order.size - 1)
    hit = req[order[j], 1] == ans[:, 1]
    tc1, ts1 = ans[hit, 0], ans[hit, 1]
    rtt = ans[hit, 2] - req[order[j[hit]], 2]
    n = int(tc1.size)
    if n < 3:
        return {"exchanges": n, "drift_ppm": None, "unknown": "fewer than 3 TIMESYNC exchanges"}
    fast = rtt <= np.median(rtt)
    mid = ts1[fast] + rtt[fast] // 2
    slope = np.polyfit((mid - mid[0]).astype(np.float64), (tc1[fast] - mid).astype(np.float64), 1)[0]
    drift = float(-slope / (1.0 + slope) * 1e6)  # the board's rate against the simulator's
    # a midpoint is off by at most half its round trip (all of it one way): the line's slope by
    # at most the longest round trip kept over the span
    span = float(mid[-1] - mid[0])
    resolution = float(rtt[fast].max()) / span * 1e6 if span > 0 else None
    # the offset as the flight stack takes it (board minus simulator at the first exchange kept, on
    # the line): in the two applications' clocks, which need not be the captures' (PX4: boot time)
    offset = -float(np.polyval(np.polyfit((mid - mid[0]).astype(np.float64), (tc1[fast] - mid).astype(np.float64), 1), 0.0))
    return {"exchanges": n, "used": int(fast.sum()), "round_trip_median_s": float(np.median(rtt)) / 1e9,
            "resolution_ppm": resolution, "offset_s": offset / 1e9, "offset_bound_s": float(rtt[fast].max()) / 2e9,
            "drift_ppm": drift, "minus_capture_drift_ppm": None if capture_drift_ppm is None else drift - capture_drift_ppm,
            "method": "TIMESYNC midpoints (tc1 against ts1 + round trip / 2) of the exchanges with at most the "
                      "median round trip, a straight line"}

__all__ = ["LOCKSTEP_FLAG", "ProtocolFindings", "board_clock", "origin_delays", "select_villas", "renumber_header_seq", "timesync_clock", "key_to_ns", "key_to_round", "replies_without_lockstep", "select_mavlink", "select_protocol"]
