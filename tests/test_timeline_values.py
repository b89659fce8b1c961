"""Outlier rule and payload layouts, value by value, on counters built by hand.

The rule (:mod:`hiltime.timeline.outliers`): between two packets the round may run ahead of
the time, or back, by at most ``jump_tolerance`` rounds (10 s of rounds, between 100 and
10 000); a pause longer than an hour with the counter not following is a break too.  Each
case below is on the edge of one of these limits, so that moving a limit by one flips it.
"""

from __future__ import annotations

import copy
import ipaddress
import struct
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest

from hiltime.errors import AnalysisError, HiltimeWarning
from hiltime.io.capture import read_capture
from hiltime.io.capture.table import CaptureTable
from hiltime.rig import FieldSpec, Host, PayloadLayout, load_rig, parse_rig
from hiltime.synth.pcapwrite import write_pcap
from hiltime.timeline.layout import NO_CONSUMED, ROUND_CONSUMED, Layout, layout_of
from hiltime.timeline.outliers import (
    JUMP_MAX_ROUNDS,
    JUMP_MIN_ROUNDS,
    STALL_MAX_S,
    consistent_mask,
    jump_tolerance,
    round_range,
    set_aside_outliers,
)
from hiltime.timeline.select import (
    DIGEST_BYTES,
    NONE,
    Direction,
    _to_counter,
    _unwrap,
    dedupe_datagrams,
    payload_digest,
    rig_datagrams,
    select_direction,
    wrap_bits,
)

ROOT = Path(__file__).resolve().parents[1]
TS = 5_000_000
TOL = jump_tolerance(TS)  # 2000 rounds = 10 s at 5 ms
H = int(STALL_MAX_S * 1e9)


def test_jump_tolerance_is_ten_seconds_of_rounds_within_its_bounds() -> None:
    assert TOL == 2000
    assert jump_tolerance(10**9) == JUMP_MIN_ROUNDS == 100  # 10 rounds of 1 s: raised to 100
    assert jump_tolerance(100_000_000) == 100
    assert jump_tolerance(50_000_000) == 200
    assert jump_tolerance(1_000_000) == JUMP_MAX_ROUNDS == 10_000
    assert jump_tolerance(999_000) == 10_000  # would be 10 010
    assert jump_tolerance(0) == 10_000 and jump_tolerance(-5) == 10_000  # no division by zero
    assert jump_tolerance(3_000_000) == 3333  # rounded: 3333.3
    assert jump_tolerance(2_999_000) == 3334  # 3334.4 rounded down, not up
    assert isinstance(jump_tolerance(TS), int)
    assert jump_tolerance(1_049_373) == 9529  # 9529.4999989: exactly 1e9 ns per second


def _mask(r: list[int], t_rounds: list[float], prefer: tuple[int, int] | None = None) -> list[bool]:
    t = (np.array(t_rounds, dtype=np.float64) * TS).astype(np.int64)
    return consistent_mask(np.array(r, np.int64), t, TS, prefer).tolist()


def test_a_counter_may_run_ahead_or_back_by_the_tolerance_and_no_more() -> None:
    # ahead of the time by exactly TOL: kept; by TOL + 1: the later packets are another run
    assert _mask([0, 1, 2 + TOL, 3 + TOL], [0, 1, 2, 3]) == [True] * 4
    assert _mask([0, 1, 2, 3 + TOL + 1, 4 + TOL + 1], [0, 1, 2, 3, 4]) == [True, True, True, False, False]
    # back by exactly TOL: kept; by TOL + 1 rounds: set aside
    assert _mask([5000, 5001, 5002, 5002 - TOL, 5003 - TOL], [0, 1, 2, 3, 4]) == [True] * 5
    assert _mask([5000, 5001, 5002, 5002 - TOL - 1, 5003 - TOL - 1], [0, 1, 2, 3, 4]) == [True] * 3 + [False] * 2
    # the time running ahead of the counter (a sender that paused) is no break
    assert _mask([0, 1, 2, 3], [0, 1, 2, 3 + 50 * TOL]) == [True] * 4


def test_a_pause_longer_than_an_hour_breaks_unless_the_counter_followed_half_of_it() -> None:
    hour = H / TS  # rounds in STALL_MAX_S
    # just over an hour without the counter moving: a break (the longer run wins)
    assert _mask([0, 1, 2, 3, 4], [0, 1, 2, 3, 4 + hour + 1]) == [True] * 4 + [False]
    # exactly an hour: still one run
    assert _mask([0, 1, 2, 3, 4], [0, 1, 2, 3, 3 + hour]) == [True] * 5
    # over an hour with the counter following more than half of it: one run
    assert _mask([0, 1, 2, 3, 4 + int(hour * 0.6)], [0, 1, 2, 3, 4 + hour + 1]) == [True] * 5
    pause = int(hour) + 2  # rounds of time in the pause (even)
    assert _mask([0, 1, 2, 3, 3 + pause // 2], [0, 1, 2, 3, 3 + pause]) == [True] * 5  # exactly half
    assert _mask([0, 1, 2, 3, 3 + int(pause * 0.4)], [0, 1, 2, 3, 3 + pause]) == [True] * 4 + [False]


def test_at_a_one_nanosecond_sample_time_the_counter_follows_the_time_round_for_ns() -> None:
    t = np.array([0, 1, 2, 30_002, 30_003], np.int64)
    assert consistent_mask(t.copy(), t, 1).tolist() == [True] * 5

def test_the_longest_run_is_kept_and_runs_that_continue_it_rejoin() -> None:
    far = 10**9
    # a stray in the middle: both sides continue each other around it
    assert _mask([10, 11, far, 12, 13], [0, 1, 2, 3, 4]) == [True, True, False, True, True]
    # the later run is longer: the earlier one, far away, is set aside
    assert _mask([far, far + 1, 0, 1, 2], [0, 1, 2, 3, 4]) == [False, False, True, True, True]
    # the earlier run is longer: the later jump is set aside
    assert _mask([0, 1, 2, far, far + 1], [0, 1, 2, 3, 4]) == [True, True, True, False, False]
    # runs before the main one that continue it are taken back, one by one, backwards
    assert _mask([0, far, 2, far + 5, 4, 5, 6], [0, 1, 2, 3, 4, 5, 6]) == [True, False, True, False] + [True] * 3
    assert _mask([5], [0]) == [True] and _mask([], []) == []
    assert _mask([0, far], [0, 1]) == [True, False]  # two packets are enough to tell
    # the last run is no earlier run: it is not taken back by the backward pass
    assert _mask([0, 1, 2, 2500, 1900], [0, 1, 2, 3, 4]) == [True, True, True, False, False]
    got = consistent_mask(np.array([0, 1, far]), np.array([0, TS, 2 * TS]), TS)
    assert got.dtype == np.bool_

def test_prefer_keeps_the_run_with_the_rounds_another_direction_kept() -> None:
    far = 10**9
    r, t = [far, far + 1, far + 2, 0, 1], [0, 1, 2, 3, 4]
    assert _mask(r, t) == [True, True, True, False, False]  # alone: the longer run
    assert _mask(r, t, prefer=(0, 50)) == [False, False, False, True, True]  # the plant kept 0..50
    # a preferred range no run touches: the longest run, as without it
    assert _mask(r, t, prefer=(far // 2, far // 2 + 10)) == [True, True, True, False, False]
    # the range is widened by the tolerance: rounds TOL past its end still count as inside
    assert _mask(r, t, prefer=(-TOL - 50, -TOL)) == [False, False, False, True, True]
    assert _mask(r, t, prefer=(-TOL - 50, -TOL - 1)) == [True, True, True, False, False]
    assert _mask(r, t, prefer=(far + 2 + TOL, far + 3 + TOL))[:3] == [True, True, True]
    # the lower end is widened by the tolerance too, and includes its bound
    assert _mask(r, t, prefer=(TOL + 1, TOL + 50)) == [False, False, False, True, True]
    # equal hits (round 2; round far): the longer run
    r2, t2 = [0, 1, 2, far, far + 1], [0, 1, 2, 3, 4]
    assert _mask(r2, t2, prefer=(2 + TOL, far - TOL)) == [True, True, True, False, False]
    # a hit in the first run counts from the first packet
    assert _mask([0, far, far + 1, far + 2], [0, 1, 2, 3], prefer=(-TOL, 0)) == [True, False, False, False]


def _direction(rounds: list[int], ts: list[int], **kw: object) -> Direction:
    return Direction("plant out", np.array(ts, np.int64), np.array(rounds, np.int64), **kw)  # type: ignore[arg-type]


def test_set_aside_outliers_names_how_many_and_the_farthest() -> None:
    n, base = 12, 10**6
    rounds = [base + k for k in range(n)]
    rounds[4], rounds[8] = base + 10**9, 3
    ts = [k * TS for k in range(n)]
    seq = np.arange(n, dtype=np.int64) + 100
    d = _direction(rounds, ts, seq=seq, consumed=seq - 1, stamp_ns=seq * 7, notes=["x"])
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        kept = set_aside_outliers(d, TS, "plant.pcap")
    keep = [k for k in range(n) if k not in (4, 8)]
    assert kept.round.tolist() == [base + k for k in keep]
    assert kept.ts_ns.tolist() == [k * TS for k in keep]
    assert kept.seq is not None and kept.seq.tolist() == [k + 100 for k in keep]
    assert kept.consumed is not None and kept.consumed.tolist() == [k + 99 for k in keep]
    assert kept.stamp_ns is not None and kept.stamp_ns.tolist() == [(k + 100) * 7 for k in keep]
    assert kept.notes == ["x"] and kept.notes is not d.notes
    msgs = [str(x.message) for x in w if issubclass(x.category, HiltimeWarning)]
    assert msgs == ["plant.pcap: plant out: 2 of 12 datagram(s) set aside: their round counter or timestamp "
                    "does not follow the others (a bit flip, a stray packet or a counter that jumps); "
                    "rounds 1000000..1000011 kept, e.g. round 1001000000 set aside"]
    # the farthest below the kept range is named when it is the farther
    rounds[4] = base + 10**5
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        set_aside_outliers(_direction(rounds, ts), TS, "p")
    assert str(w[0].message).endswith("; rounds 1000000..1000011 kept, e.g. round 3 set aside")


def test_two_packets_and_a_preferred_range_are_used() -> None:
    far = 10**9
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        assert set_aside_outliers(_direction([0, far], [0, TS]), TS, "p").round.tolist() == [0]
        assert set_aside_outliers(_direction([0, far, -1], [0, TS, 2 * TS]), TS, "p").round.tolist() == [0, -1]
        d = _direction([far, far + 1, far + 2, 0, 1], [k * TS for k in range(5)])
        assert set_aside_outliers(d, TS, "p").round.tolist() == [far, far + 1, far + 2]
        assert set_aside_outliers(d, TS, "p", prefer=(0, 50)).round.tolist() == [0, 1]
    assert len(w) == 4


def test_set_aside_outliers_keeps_a_clean_direction_itself() -> None:
    d = _direction([0, 1, 2, -1, 3], [0, TS, 2 * TS, 3 * TS, 4 * TS])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert set_aside_outliers(d, TS, "p") is d
        one = _direction([7], [0])
        assert set_aside_outliers(one, TS, "p") is one
        none_yet = _direction([-1, -1, -1], [0, TS, 2 * TS])  # no rounds at all: nothing to judge by
        assert set_aside_outliers(none_yet, TS, "p") is none_yet


def test_packets_without_a_round_are_kept_within_an_hour_of_the_run() -> None:
    t0 = 1_700_000_000 * 10**9  # epoch-scale times
    ts = [t0 + k * TS for k in range(10)] + [t0 + 9 * TS + H, t0 + 9 * TS + H + 1, t0 - H, t0 - H - 1]
    rounds = list(range(10)) + [-1, -1, -1, -1]
    rounds[5] = 10**9  # a stray round at an ordinary time: set aside, not taken back with the others
    d = _direction(rounds, ts)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        kept = set_aside_outliers(d, TS, "c.pcap")
    ok = [0, 1, 2, 3, 4, 6, 7, 8, 9]
    assert kept.ts_ns.tolist() == [t0 + k * TS for k in ok] + [t0 + 9 * TS + H, t0 - H]
    assert kept.round.tolist() == ok + [-1, -1]
    msg = str(w[0].message)
    assert msg.startswith("c.pcap: plant out: 3 of 14 datagram(s) set aside")
    assert msg.endswith("e.g. round 1000000000 set aside")  # 1 ns outside the kept span: nothing far


def test_a_timestamp_days_outside_the_run_is_named_in_days() -> None:
    day = 86_400 * 10**9
    d = _direction(list(range(11)), [k * TS for k in range(10)] + [10 * day])
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        kept = set_aside_outliers(d, TS, "c.pcap")
    assert kept.round.tolist() == list(range(10))
    days = (10 * day - 9 * TS) / day
    assert str(w[0].message).endswith(f"; rounds 0..9 kept, e.g. round 10 set aside; "
                                      f"the farthest timestamped {days:.4g} days outside the run")
    # just over an hour outside the kept span: named too (the limit is STALL_MAX_S past the span)
    d2 = _direction(list(range(11)), [k * TS for k in range(10)] + [9 * TS + H + 1])
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        set_aside_outliers(d2, TS, "c.pcap")
    assert str(w[0].message).endswith(f"the farthest timestamped {(H + 1) / day:.4g} days outside the run")
    # exactly an hour outside: not named (the limit is a pause of the run)
    d3 = _direction([*range(10), 10**9], [k * TS for k in range(10)] + [9 * TS + H])
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        set_aside_outliers(d3, TS, "c.pcap")
    assert str(w[0].message).endswith("e.g. round 1000000000 set aside")
    # the days to four digits, at a rounding edge: 1.00050000005 days reads 1.001
    off = 86_443_200_004_320
    d4 = _direction([*range(10), 10**9], [k * TS for k in range(10)] + [9 * TS + off])
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        set_aside_outliers(d4, TS, "c.pcap")
    assert str(w[0].message).endswith("the farthest timestamped 1.001 days outside the run")


def test_a_counter_that_never_follows_the_time_is_refused() -> None:
    rng = np.random.default_rng(3)
    r = rng.integers(0, 10**12, 8)
    d = _direction(r.tolist(), [k * TS for k in range(8)])
    with pytest.raises(AnalysisError, match=r"^p\.pcap: plant out: the round counter makes no sense: only 1 of 8 "):
        set_aside_outliers(d, TS, "p.pcap")
    # seven packets are too few to call the layout wrong: the stray ones are set aside instead
    d7 = _direction(r[:7].tolist(), [k * TS for k in range(7)])
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        assert len(set_aside_outliers(d7, TS, "p.pcap")) == 1
    # two in eight following each other is exactly a quarter: kept
    r2 = r.copy()
    r2[1] = r2[0] + 1
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        assert len(set_aside_outliers(_direction(r2.tolist(), [k * TS for k in range(8)]), TS, "p")) == 2


def test_round_range() -> None:
    assert round_range(_direction([-1, 5, 3, 9, -1], [0, 1, 2, 3, 4])) == (3, 9)
    assert round_range(_direction([-1, -1], [0, 1])) is None
    assert round_range(_direction([0], [0])) == (0, 0)


def test_layout_names_unknowns_and_notes() -> None:
    plain = Layout(has_seq=False, consumed=None)
    assert plain.name == "round" and not plain.plant_side
    assert plain.unknown() == dict.fromkeys(("T_r", "D_q2", "plant_buffer_drops", "plant_empty_reads"), NO_CONSUMED)
    assert plain.notes() == [
        f"payload layout 'round': T_r, D_q2, plant_buffer_drops, plant_empty_reads unknown: {NO_CONSUMED}",
        "payload layout 'round': replies carry no 'seq': each arrival is matched to a send carrying the same "
        "round, in order (per round, the last arrival to the last send before it)",
    ]
    assert plain.notes(matched=False) == plain.notes()[:1]
    by_round = Layout(has_seq=False, consumed="round")
    assert by_round.name == "round+consumed" and by_round.plant_side
    assert by_round.unknown() == {"plant_buffer_drops": ROUND_CONSUMED, "plant_empty_reads": ROUND_CONSUMED}
    assert by_round.notes()[0] == (f"payload layout 'round+consumed': plant_buffer_drops, plant_empty_reads "
                                   f"unknown: {ROUND_CONSUMED}")
    full = Layout(has_seq=True, consumed="seq")
    assert full.name == "round+seq+consumed" and full.unknown() == {} and full.notes() == []
    assert full.to_dict() == {"name": "round+seq+consumed", "seq": True, "consumed": "seq", "unknown": {}}
    assert Layout(has_seq=True, consumed=None).name == "round+seq"
    assert Layout(has_seq=True, consumed=None).notes()[0].startswith("payload layout 'round+seq': T_r, D_q2")
    assert len(Layout(has_seq=True, consumed=None).notes()) == 1  # seq: no matching note


def test_layout_of_a_profile_follows_its_seq_and_consumed_fields() -> None:
    doc = tomllib.loads((ROOT / "captures/sim-slow/rig.toml").read_text())

    def layout(drop_seq: bool, drop_consumed: bool) -> Layout:
        d = copy.deepcopy(doc)
        if drop_seq:
            del d["payload"]["controller_to_plant"]["seq"]
        if drop_consumed:
            del d["payload"]["plant_to_controller"]["consumed"]
        return layout_of(parse_rig(d))

    assert layout(False, False) == Layout(has_seq=True, consumed="seq")
    assert layout(True, False) == Layout(has_seq=False, consumed="round")
    assert layout(False, True) == Layout(has_seq=True, consumed=None)
    assert layout(True, True) == Layout(has_seq=False, consumed=None)
    # a protocol profile (MAVLink): the header's seq, no consumed field
    assert layout_of(load_rig(ROOT / "rigs/px4-hil.toml")) == Layout(has_seq=True, consumed=None)


# --- duplicated datagrams (select.dedupe_datagrams, rig_datagrams) --------------------------------

def _udp_frame(src: str, dst: str, sport: int, dport: int, payload: bytes) -> bytes:
    """Ethernet + IPv4 + UDP around ``payload`` (checksums left 0, which readers accept)."""
    udp = struct.pack(">HHHH", sport, dport, 8 + len(payload), 0) + payload
    ip = struct.pack(">BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), 1, 0, 64, 17, 0,
                     ipaddress.IPv4Address(src).packed, ipaddress.IPv4Address(dst).packed)
    return b"\x02\x00\x00\x00\x00\x02" + b"\x02\x00\x00\x00\x00\x01" + b"\x08\x00" + ip + udp


def _capture(tmp_path: Path, records: list[tuple[int, bytes]],
             hosts: list[tuple[str, str]] | None = None, ports: list[tuple[int, int]] | None = None) -> CaptureTable:
    hosts = hosts or [("10.0.0.1", "10.0.0.2")] * len(records)
    ports = ports or [(25000, 25001)] * len(records)
    frames = [_udp_frame(a, b, sp, dp, p)
              for (_, p), (a, b), (sp, dp) in zip(records, hosts, ports, strict=True)]
    off = np.concatenate([[0], np.cumsum([len(f) for f in frames])]).astype(np.int64)
    write_pcap(tmp_path / "d.pcap", np.array([t for t, _ in records], dtype=np.int64), b"".join(frames), off)
    return read_capture(tmp_path / "d.pcap")


def test_a_datagram_seen_again_within_the_window_is_a_copy(tmp_path: Path) -> None:
    """Kept or a copy, record by record: a copy has the same bytes (all of them, the length too)
    and comes within the window (inclusive) of the one before it."""
    a = bytes(range(40))
    b = a[:33] + b"\xff" + a[34:]  # differs past the first 8-byte word
    records = [(0, a), (1_000, a),            # a copy 1 us later
               (500_000, a),                  # the same bytes 499 us later: at the window's edge, a copy
               (1_000_001, a),                # 500.001 us later: a datagram of its own
               (1_000_002, b),                # one byte differs
               (1_000_003, b[:39]),           # one byte shorter
               (1_000_004, b[:39]),           # a copy of that
               (2_000_000, a[:8])]            # 8 bytes only
    cap = _capture(tmp_path, records)
    ts = np.array([t for t, _ in records], dtype=np.int64)
    index = np.arange(len(records), dtype=np.int64)
    assert dedupe_datagrams(cap, index, ts, 499_000).tolist() == [True, False, False, True, True, True, False, True]
    assert dedupe_datagrams(cap, index, ts, 998).tolist() == [True, True, True, True, True, True, False, True]
    assert dedupe_datagrams(cap, index[:1], ts[:1], 10**9).tolist() == [True]
    assert dedupe_datagrams(cap, index[:2], ts[:2], 10**9).tolist() == [True, False]


def test_payload_digest_tells_bytes_apart_as_they_are(tmp_path: Path) -> None:
    """Two records' digests are equal exactly where their first ``size`` bytes and lengths are
    (compared as bytes); records shorter than ``size`` compare their own bytes.  Before, a size
    that was not a multiple of 8 read only the first byte of its last 3, 5, 6 or 7: two datagrams
    of 13 bytes differing in bytes 9 to 12 were one datagram seen twice."""
    rng = np.random.default_rng(5)
    base = [rng.integers(0, 256, int(n), dtype=np.uint8).tobytes() for n in rng.integers(9, 30, 6)]
    payloads = [base[i] for i in rng.integers(0, 6, 40)]
    for k in range(0, 40, 7):  # one byte changed somewhere
        p = bytearray(payloads[k])
        p[int(rng.integers(0, len(p)))] ^= 0x10
        payloads[k] = bytes(p)
    cap = _capture(tmp_path, [(i * 1000, p) for i, p in enumerate(payloads)])
    index = np.arange(40, dtype=np.int64)
    for size in (1, 5, 7, 8, 13, 22, 30):
        d = payload_digest(cap, index, size)
        assert d.dtype == np.uint64 and d.size == 40
        for i in range(40):
            for j in range(i):
                same = payloads[i][:size] == payloads[j][:size] and len(payloads[i]) == len(payloads[j])
                assert (d[i] == d[j]) == same, (size, i, j)
    assert payload_digest(cap, index[:0], 8).dtype == np.uint64 and payload_digest(cap, index[:0], 8).size == 0
    assert DIGEST_BYTES >= 512  # the whole of a rig's datagram, in practice


def test_rig_datagrams_removes_the_copies_and_says_how_many(tmp_path: Path) -> None:
    a, b = bytes(range(16)), bytes(range(1, 17))
    cap = _capture(tmp_path, [(0, a), (10, a), (5_000_000, b), (10_000_000, a), (10_000_100, a), (10_000_200, a)])
    src, dst = Host("10.0.0.1", 25000, 1, TS), Host("10.0.0.2", 25001, 1, TS)
    index, ts, notes, dups = rig_datagrams(cap, "plant out", src, dst, 1_000)
    assert index.tolist() == [0, 2, 3] and ts.tolist() == [0, 5_000_000, 10_000_000]
    assert dups == 3 and notes == ["plant out: 3 duplicate datagram(s) removed"]
    index, ts, notes, dups = rig_datagrams(cap, "plant out", src, dst, 5)
    assert index.tolist() == [0, 1, 2, 3, 4, 5] and dups == 0 and notes == []


def test_a_run_before_the_main_one_is_checked_forwards_in_time_only() -> None:
    """One round a minute: 10 rounds, a pause of 71 minutes with the counter not following (a
    break), then 20 rounds.  The first 10 are set aside: checked forwards in time (their last
    against the main run's first) they break.  Checked backwards in time from the main run's last
    packet (a walk that started from run 0, not from the main run + 1) they would look continuous:
    30 rounds back in 89 minutes is within the 100-round tolerance, and a pause has no meaning
    backwards."""
    s = 60 * 10**9
    assert jump_tolerance(s) == JUMP_MIN_ROUNDS == 100 and STALL_MAX_S * 1e9 < 71 * s
    t = np.concatenate([np.arange(10), 80 + np.arange(20)]).astype(np.int64) * s
    r = np.arange(30, dtype=np.int64)
    assert consistent_mask(r, t, s).tolist() == [False] * 10 + [True] * 20


def test_rig_records_match_the_addresses_when_the_capture_has_them(tmp_path: Path) -> None:
    """The rig's ports from two hosts pairs: only the profile's addresses are the rig's; a capture
    without them (taken behind NAT) is matched on the ports alone, with a note."""
    p = bytes(16)
    records = [(i * 1_000_000, p) for i in range(6)]
    pairs = [("10.0.0.1", "10.0.0.2"), ("10.0.0.9", "10.0.0.2"), ("10.0.0.1", "10.0.0.2"),
             ("10.0.0.1", "10.0.0.7"), ("10.0.0.1", "10.0.0.2"), ("10.0.0.1", "10.0.0.2")]
    cap = _capture(tmp_path, records, pairs)
    src, dst = Host("10.0.0.1", 25000, 1, TS), Host("10.0.0.2", 25001, 1, TS)
    index, ts, notes, _ = rig_datagrams(cap, "plant out", src, dst, 0)
    assert index.tolist() == [0, 2, 4, 5] and notes == []
    nat = Host("192.168.1.1", 25000, 1, TS)
    index, ts, notes, _ = rig_datagrams(cap, "plant out", nat, dst, 0)
    assert index.tolist() == [0, 1, 2, 3, 4, 5]
    assert notes == ["plant out: no packet has the profile's addresses 192.168.1.1 -> 10.0.0.2; "
                     "matched on ports 25000 -> 25001 alone"]


# --- counters as read (select._to_counter, _unwrap) ------------------------------------------------

def test_a_float_counter_rounds_to_the_nearest_count_and_bad_values_are_none() -> None:
    v = np.array([np.nan, -1.0, np.inf, -np.inf, 2.4, 2.6, 0.0, -0.5, 7.0], dtype="<f4")
    out, none = _to_counter(v, FieldSpec(0, "f32"))
    assert out.dtype == np.int64 and out.tolist() == [-1, -1, -1, -1, 2, 3, 0, -1, 7]
    assert none.tolist() == [True, True, True, True, False, False, False, True, False]


@pytest.mark.parametrize(("ftype", "sentinel"), [("u16", 2**16 - 1), ("u32", 2**32 - 1), ("u64", 2**64 - 1),
                                                  ("i32", -1)])
def test_none_yet_is_the_sentinel_only_before_the_first_value(ftype: str, sentinel: int) -> None:
    """All ones (unsigned) or -1 (signed) means "none yet" up to the first real value; after it,
    the same bits are a value (an unsigned counter about to wrap).  Without that meaning
    (``has_none=False``) nothing is none."""
    spec = FieldSpec(0, ftype)
    v = np.array([sentinel, sentinel, 5, sentinel, 6, 0], dtype=spec.dtype)
    out, none = _to_counter(v, spec)
    assert none.tolist() == [True, True, False, False, False, False]
    as_int = int(np.array([sentinel], dtype=spec.dtype).astype(np.int64)[0])  # u64's all ones: -1
    assert out.dtype == np.int64 and out[2:].tolist() == [5, as_int, 6, 0]
    out, none = _to_counter(v, spec, has_none=False)
    assert not none.any() and out.tolist() == [as_int, as_int, 5, as_int, 6, 0]
    v = np.array([5, sentinel, 6], dtype=spec.dtype)  # a value first: the sentinel is a value
    assert not _to_counter(v, spec)[1].any()
    if ftype == "i32":  # another negative number is a value (the sign is no "none")
        assert not _to_counter(np.array([-2, 1, 2], dtype=spec.dtype), spec)[1].any()


@pytest.mark.parametrize("bits", [8, 16, 32, 48])
def test_unwrap_takes_the_shortest_signed_step_of_the_wrapped_width(bits: int) -> None:
    """Steps written as Python ints, wrapped to ``bits`` and unwrapped: the steps come back as long
    as each lies within half the width, backwards too."""
    mod = 1 << bits
    steps = [1, 1, mod // 2 - 1, -(mod // 2), 3, -(mod // 2) + 1, 2, mod // 2 - 1, -1]
    truth = np.cumsum([mod - 2, *steps])
    wrapped = np.array([int(x) % mod for x in truth], dtype=np.int64)
    assert wrapped[0] == truth[0] and _unwrap(wrapped, bits).tolist() == truth.tolist()
    assert _unwrap(wrapped[:1], bits).tolist() == wrapped[:1].tolist()
    assert _unwrap(wrapped[:0], bits).size == 0


def test_a_64_bit_counter_is_read_as_written() -> None:
    """A u64 (or i64) counter: its int64 steps wrap at 2**64 by themselves.  Before, the width of
    64 bits made the modulus 1 << 64 == 0, and every value after the first became the first."""
    v = np.array([1, 2, 3, 10, 9, 2**62], dtype=np.int64)
    assert _unwrap(v, 64).tolist() == v.tolist()


def test_a_u64_round_field_is_selected_as_written(tmp_path: Path) -> None:
    """The plant's round as u64 (a profile may say so): the rounds come out as the datagrams say."""
    layout = PayloadLayout({"round": FieldSpec(0, "u64")}, 16)
    rounds = [7, 8, 9, 11, 12, 2**40]
    cap = _capture(tmp_path, [(i * TS, layout.encode(round=r)) for i, r in enumerate(rounds)])
    src, dst = Host("10.0.0.1", 25000, 1, TS), Host("10.0.0.2", 25001, 1, TS)
    d = select_direction(cap, "plant out", src, dst, layout, dedupe_window_ns=0, replies=False)
    assert d.round.tolist() == rounds and d.ts_ns.tolist() == [i * TS for i in range(6)]


def test_wrap_bits_is_the_fields_width() -> None:
    assert [wrap_bits(FieldSpec(0, t)) for t in ("u16", "u32", "u64", "i32", "f32", "f64")] == [
        16, 32, 64, 32, None, None]


def test_a_u16_round_that_wraps_is_selected_as_consecutive_rounds(tmp_path: Path) -> None:
    layout = PayloadLayout({"round": FieldSpec(2, "u16", "big")}, 8)
    truth = [65533, 65534, 65535, 65536, 65537, 65539]
    cap = _capture(tmp_path, [(i * TS, layout.encode(round=r % 65536)) for i, r in enumerate(truth)])
    src, dst = Host("10.0.0.1", 25000, 1, TS), Host("10.0.0.2", 25001, 1, TS)
    d = select_direction(cap, "plant out", src, dst, layout, dedupe_window_ns=0, replies=False)
    assert d.round.tolist() == truth


SRC, DST = Host("10.0.0.1", 25000, 1, TS), Host("10.0.0.2", 25001, 1, TS)
U32_MAX = 2**32 - 1


def test_select_direction_ignores_datagrams_too_short_for_the_round(tmp_path: Path) -> None:
    """A round at offset 4: two 6-byte datagrams have none; they are ignored, counted and noted.
    A datagram with the round but too short for the seq (10 bytes) has seq -1 (unknown)."""
    layout = PayloadLayout({"round": FieldSpec(4, "u32"), "seq": FieldSpec(8, "u32")}, 12)
    full = [layout.encode(round=r, seq=100 + r) for r in range(5)]
    payloads = [full[0], full[1][:6], full[2], full[3][:6], full[4][:10]]
    cap = _capture(tmp_path, [(i * TS, p) for i, p in enumerate(payloads)])
    d = select_direction(cap, "plant out", SRC, DST, layout, dedupe_window_ns=0, replies=False)
    assert d.round.tolist() == [0, 2, 4] and d.ts_ns.tolist() == [0, 2 * TS, 4 * TS]
    assert d.seq is not None and d.seq.tolist() == [100, 102, -1]
    assert d.short_payloads == 2 and d.duplicates == 0
    assert d.notes == ["plant out: 2 datagram(s) too short for the payload layout; ignored"]
    nat = Host("192.168.1.1", 25000, 1, TS)  # the name is in the address note too
    d = select_direction(cap, "plant out", nat, DST, layout, dedupe_window_ns=0, replies=False)
    assert d.notes[0].startswith("plant out: no packet has the profile's addresses 192.168.1.1")


def test_none_yet_is_read_only_in_replies_and_consumed(tmp_path: Path) -> None:
    """All ones before the first value: in the plant's round and in seq it is a value (there is no
    "none yet" for them: here a u32 about to wrap); in a reply's round and in consumed it is none
    yet (NONE, -1)."""
    layout = PayloadLayout({"round": FieldSpec(0, "u32"), "seq": FieldSpec(4, "u32"),
                            "consumed": FieldSpec(8, "u32")}, 12)
    vals = [U32_MAX, 0, 1, 2]
    cap = _capture(tmp_path, [(i * TS, layout.encode(round=v, seq=v, consumed=v)) for i, v in enumerate(vals)])
    plant = select_direction(cap, "plant out", SRC, DST, layout, dedupe_window_ns=0, replies=False)
    wrapped = [U32_MAX, U32_MAX + 1, U32_MAX + 2, U32_MAX + 3]
    assert plant.round.tolist() == wrapped
    assert plant.seq is not None and plant.seq.tolist() == wrapped
    assert plant.consumed is not None and plant.consumed.tolist() == [-1, 0, 1, 2]
    reply = select_direction(cap, "controller out", SRC, DST, layout, dedupe_window_ns=0, replies=True)
    assert reply.round.tolist() == [int(NONE), 0, 1, 2]


def test_two_datagrams_one_a_copy(tmp_path: Path) -> None:
    layout = PayloadLayout({"round": FieldSpec(0, "u32")}, 8)
    p = layout.encode(round=5)
    cap = _capture(tmp_path, [(0, p), (1_000, p)])
    d = select_direction(cap, "plant out", SRC, DST, layout, dedupe_window_ns=1_000, replies=False)
    assert d.round.tolist() == [5] and d.duplicates == 1
    assert d.notes == ["plant out: 1 duplicate datagram(s) removed"]


def test_rig_records_are_the_rigs_ports_both_in_time_order(tmp_path: Path) -> None:
    """Only datagrams from the source port to the destination port are the rig's (not one of the
    two); a capture out of time order (a multi-interface pcapng) is put in time order, records
    with the same time keeping their file order."""
    ts = [0, 2 * TS, TS, 3 * TS, 3 * TS, 4 * TS, 5 * TS]
    ports = [(25000, 25001), (25000, 25001), (25000, 25001), (25000, 25001), (25000, 25001),
             (25000, 9999), (9999, 25001)]
    cap = _capture(tmp_path, [(t, bytes([i]) * 8) for i, t in enumerate(ts)], ports=ports)
    index, t, notes, _ = rig_datagrams(cap, "plant out", SRC, DST, 0)
    assert index.tolist() == [0, 2, 1, 3, 4] and t.tolist() == [0, TS, 2 * TS, 3 * TS, 3 * TS] and notes == []


def test_copies_are_the_same_counters_and_bytes_within_the_window(tmp_path: Path) -> None:
    """With a seq: a copy 1 us later is removed; the same bytes 10 ms later are a datagram of
    their own (outside the window)."""
    layout = PayloadLayout({"round": FieldSpec(0, "u32"), "seq": FieldSpec(4, "u32")}, 8)
    a, b = layout.encode(round=5, seq=1), layout.encode(round=6, seq=2)
    cap = _capture(tmp_path, [(0, a), (1_000, a), (10_000_000, a), (20_000_000, b), (20_001_000, b)])
    d = select_direction(cap, "plant out", SRC, DST, layout, dedupe_window_ns=1_000, replies=False)
    assert d.name == "plant out" and d.round.tolist() == [5, 5, 6] and d.duplicates == 2
    assert d.ts_ns.tolist() == [0, 10_000_000, 20_000_000]


def test_rig_records_sort_two_and_many_stably(tmp_path: Path) -> None:
    """Two records out of order are put in order; forty at five times, out of order, are sorted
    by time with those of one time in file order (a quicksort would not keep that order)."""
    cap = _capture(tmp_path, [(TS, bytes([1]) * 8), (0, bytes([2]) * 8)])
    assert rig_datagrams(cap, "plant out", SRC, DST, 0)[0].tolist() == [1, 0]
    ts = [(i * 7) % 5 * TS for i in range(40)]
    cap = _capture(tmp_path, [(t, i.to_bytes(8, "little")) for i, t in enumerate(ts)])
    want = sorted(range(40), key=lambda i: (ts[i], i))
    assert rig_datagrams(cap, "plant out", SRC, DST, 0)[0].tolist() == want


def test_on_ports_alone_the_ports_still_decide(tmp_path: Path) -> None:
    """Matched on the ports alone (no packet has the profile's addresses): a datagram to another
    port is still not the rig's."""
    ports = [(25000, 25001), (25000, 9999), (25000, 25001), (9999, 25001)]
    cap = _capture(tmp_path, [(i * TS, bytes([i]) * 8) for i in range(4)], ports=ports)
    nat = Host("192.168.1.1", 25000, 1, TS)
    index, _, notes, _ = rig_datagrams(cap, "plant out", nat, DST, 0)
    assert index.tolist() == [0, 2] and len(notes) == 1


def _ipv4_piece(ip_payload: bytes, frag_field: int) -> bytes:
    """Ethernet + one IPv4 fragment (``frag_field``: MF flag and offset) carrying ``ip_payload``."""
    ip = struct.pack(">BBHHHBBH4s4s", 0x45, 0, 20 + len(ip_payload), 7, frag_field, 64, 17, 0,
                     ipaddress.IPv4Address("10.0.0.1").packed, ipaddress.IPv4Address("10.0.0.2").packed)
    return b"\x02\x00\x00\x00\x00\x02" + b"\x02\x00\x00\x00\x00\x01" + b"\x08\x00" + ip + ip_payload


def test_fragments_without_a_udp_payload_are_not_the_rigs(tmp_path: Path) -> None:
    """IP fragments are not reassembled: a first fragment that ends with the UDP header (its payload
    in the next fragments) is left out, a first fragment with one or more payload bytes is kept, and
    so is a datagram that is not a fragment, even an empty one.  A later fragment has no UDP header:
    not the rig's either."""
    udp = struct.pack(">HHHH", 25000, 25001, 8 + 24, 0)  # the whole datagram: 24 payload bytes
    body = bytes(range(24))
    mf = 0x2000
    frames = [
        _udp_frame("10.0.0.1", "10.0.0.2", 25000, 25001, body),  # whole: kept
        _ipv4_piece(udp, mf),                                # header only: left out
        _ipv4_piece(body, 1),                                    # offset 8 bytes, no UDP header
        _ipv4_piece(udp + body[:1], mf),                     # one payload byte: kept
        _ipv4_piece(udp + body[:8], mf),                     # eight: kept
        _udp_frame("10.0.0.1", "10.0.0.2", 25000, 25001, b""),   # an empty datagram: kept
    ]
    off = np.concatenate([[0], np.cumsum([len(f) for f in frames])]).astype(np.int64)
    write_pcap(tmp_path / "f.pcap", np.arange(6, dtype=np.int64) * TS, b"".join(frames), off)
    cap = read_capture(tmp_path / "f.pcap")
    assert cap.fragment.tolist() == [False, True, True, True, True, False]
    assert cap.payload_len.tolist()[:2] + cap.payload_len.tolist()[3:] == [24, 0, 1, 8, 0]
    index, ts, notes, _ = rig_datagrams(cap, "plant out", SRC, DST, 0)
    assert index.tolist() == [0, 3, 4, 5] and ts.tolist() == [0, 3 * TS, 4 * TS, 5 * TS] and notes == []
