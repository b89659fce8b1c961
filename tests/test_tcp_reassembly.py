"""TCP streams: crafted captures (scapy) of MAVLink over TCP, as PX4 SITL speaks it on port 4560.

Truth is the byte stream the sender wrote and the segments it was cut into (so the record
that delivered each frame's last byte is known); tshark's ``-z follow,tcp,raw`` is a second,
independent reassembly of the same files; pymavlink reads the sender's bytes as the reference
for the frames.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scapy.layers.inet import IP, TCP, UDP
from scapy.layers.l2 import Ether
from scapy.utils import wrpcap

from hiltime.io import mavlink
from hiltime.io.capture import read_capture
from hiltime.io.tcp import tcp_streams
from mavlink_ref import build, hil_messages, reference

SIM, PX4 = ("10.0.0.1", 4560), ("10.0.0.2", 50312)
T0 = 1_700_000_000.0


def stream_bytes(n: int) -> bytes:
    return b"".join(build(m, version=2, seq=(6 * i + k) % 256, compid=1 + k)
                    for i in range(n) for k, m in enumerate(hil_messages(i)))


def cut(data: bytes, sizes: list[int]) -> list[tuple[int, bytes]]:
    """(relative seq, bytes) pieces of ``data``, sizes cycling."""
    out, pos, k = [], 0, 0
    while pos < len(data):
        n = sizes[k % len(sizes)]
        out.append((pos, data[pos : pos + n]))
        pos += n
        k += 1
    return out


def write(path: Path, segments: list[tuple[int, bytes]], isn: int = 1000, handshake: bool = True,
          reverse: list[tuple[int, bytes]] | None = None) -> list[int]:
    """A pcap of SIM -> PX4 carrying ``segments`` (in this capture order); returns record numbers."""
    pkts = []
    src, dst = SIM, PX4

    def seg(flags: str, seq: int, load: bytes = b"", back: bool = False) -> None:
        a, b = (dst, src) if back else (src, dst)
        p = Ether() / IP(src=a[0], dst=b[0]) / TCP(sport=a[1], dport=b[1], flags=flags,
                                                   seq=seq % (1 << 32), ack=1) / load
        p.time = T0 + len(pkts) * 1e-3
        pkts.append(p)

    if handshake:
        seg("S", isn)
    rows = []
    for rel, load in segments:
        rows.append(len(pkts))
        seg("PA", isn + 1 + rel, load)
    for rel, load in reverse or []:
        seg("PA", 77 + 1 + rel, load, back=True)
    wrpcap(str(path), pkts)
    return rows


def tshark_follow(path: Path) -> dict[tuple[int, int], bytes]:
    """tshark's reassembly of TCP stream 0, per direction (sport, dport)."""
    out = subprocess.run(["tshark", "-r", str(path), "-q", "-z", "follow,tcp,raw,0"],
                         capture_output=True, text=True, check=True).stdout
    node0 = next(line.split(": ", 1)[1] for line in out.splitlines() if line.startswith("Node 0:"))
    ip0, port0 = node0.rsplit(":", 1)
    got: dict[tuple[int, int], bytes] = {}
    lines = out.split("===================================================================")[1].splitlines()
    for line in lines:
        if not line.strip() or ":" in line:
            continue
        back = line.startswith("\t")
        sp = int(port0)
        key = (PX4[1] if sp == SIM[1] else SIM[1], sp) if back else (sp, PX4[1] if sp == SIM[1] else SIM[1])
        got[key] = got.get(key, b"") + bytes.fromhex(line.strip())
    return got


def delivered_by(segments: list[tuple[int, bytes]], rows: list[int], pos: int) -> int:
    """The record at which the receiver, reading in capture order, first has byte ``pos``."""
    have: set[int] = set()
    nxt = 0
    for (rel, load), row in zip(segments, rows, strict=True):
        have.update(range(rel, rel + len(load)))
        while nxt in have:
            nxt += 1
        if nxt > pos:
            return row
    raise AssertionError("never delivered")


def check(path: Path, data: bytes, segments: list[tuple[int, bytes]], rows: list[int]) -> None:
    (s,) = tcp_streams(read_capture(path))
    assert (s.sport, s.dport) == (SIM[1], PX4[1])
    assert bytes(s.data) == data and s.gaps == []
    frames = mavlink.decode_tcp(s)
    ref = reference([data])
    assert len(frames) == len(ref.messages) and frames.crc_ok.all()
    assert [(m.get_type(), m.get_header().seq) for _, m in ref.messages] == \
        list(zip(frames.names().tolist(), frames.seq.tolist(), strict=True))
    ends = frames.offset + mavlink.frame_length(frames) - 1
    assert frames.record.tolist() == [delivered_by(segments, rows, int(e)) for e in ends]
    if shutil.which("tshark"):
        assert tshark_follow(path)[(SIM[1], PX4[1])] == data


def test_in_order_frames_split_and_packed(tmp_path: Path) -> None:
    data = stream_bytes(8)
    segments = cut(data, [37, 200, 5, 91])  # frames split over segments, several in one
    rows = write(tmp_path / "a.pcap", segments)
    check(tmp_path / "a.pcap", data, segments, rows)
    (s,) = tcp_streams(read_capture(tmp_path / "a.pcap"))
    assert s.syn_seen and s.retransmitted == 0 and s.out_of_order == 0 and s.segments == len(segments)


def test_retransmissions_and_out_of_order(tmp_path: Path) -> None:
    data = stream_bytes(8)
    segments = cut(data, [64, 150, 33])
    seq = list(segments)
    seq[3], seq[5] = seq[5], seq[3]  # out of order
    seq.insert(7, segments[6])  # a plain retransmission
    a, b = segments[9], segments[10]
    seq.insert(12, (a[0] + 10, data[a[0] + 10 : b[0] + 20]))  # one overlapping two, other edges
    rows = write(tmp_path / "b.pcap", seq)
    check(tmp_path / "b.pcap", data, seq, rows)
    (s,) = tcp_streams(read_capture(tmp_path / "b.pcap"))
    assert s.retransmitted == 2 and s.out_of_order == 2  # 5 and 4 came before 3


def test_sequence_wrap_and_no_handshake(tmp_path: Path) -> None:
    data = stream_bytes(6)
    segments = cut(data, [120, 77])
    rows = write(tmp_path / "c.pcap", segments, isn=(1 << 32) - 500, handshake=False)
    check(tmp_path / "c.pcap", data, segments, rows)


def test_lost_capture_data_is_a_gap(tmp_path: Path) -> None:
    data = stream_bytes(8)
    segments = cut(data, [100])
    lost = segments.pop(7)
    rows = write(tmp_path / "d.pcap", segments)
    (s,) = tcp_streams(read_capture(tmp_path / "d.pcap"))
    assert [(g.stream_offset, g.size, g.before_record) for g in s.gaps] == [(lost[0], len(lost[1]), rows[7])]
    assert bytes(s.data) == data[: lost[0]] + data[lost[0] + len(lost[1]):]
    assert s.regions == [(0, lost[0]), (lost[0], len(data) - lost[0] - len(lost[1]))]
    frames = mavlink.decode_tcp(s)
    before = reference([data[: lost[0]]])
    after = reference([data[lost[0] + len(lost[1]):]])
    assert len(frames) == len(before.messages) + len(after.messages) + before.refused + after.refused
    assert frames.garbage_bytes == before.garbage + after.garbage > 0  # the frames the gap cut


def test_both_directions(tmp_path: Path) -> None:
    data = stream_bytes(4)
    back = b"".join(build(hil_messages(i)[3], seq=i) for i in range(4))
    write(tmp_path / "e.pcap", cut(data, [90]), reverse=cut(back, [50]))
    streams = tcp_streams(read_capture(tmp_path / "e.pcap"))
    assert [(s.sport, bytes(s.data)) for s in streams] == [(SIM[1], data), (PX4[1], back)]
    assert not streams[1].syn_seen
    assert mavlink.decode_tcp(streams[1]).names().tolist() == ["HIL_ACTUATOR_CONTROLS"] * 4
    if shutil.which("tshark"):
        assert tshark_follow(tmp_path / "e.pcap") == {(SIM[1], PX4[1]): data, (PX4[1], SIM[1]): back}


def test_udp_only_capture_has_no_streams(tmp_path: Path) -> None:
    p = Ether() / IP(src="10.0.0.1", dst="10.0.0.2") / UDP(sport=1, dport=2) / b"x"
    wrpcap(str(tmp_path / "u.pcap"), [p])
    assert tcp_streams(read_capture(tmp_path / "u.pcap")) == []
    assert np.array_equal(mavlink.decode_capture(read_capture(tmp_path / "u.pcap")).record, [])


@pytest.mark.parametrize("n", [0])
def test_empty_stream_only_handshake(tmp_path: Path, n: int) -> None:
    write(tmp_path / "f.pcap", [])
    (s,) = tcp_streams(read_capture(tmp_path / "f.pcap"))
    assert len(s.data) == n and s.regions == [] and len(mavlink.decode_tcp(s)) == 0


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(ticks=st.integers(1, 5), sizes=st.lists(st.integers(1, 300), min_size=1, max_size=4),
       swaps=st.lists(st.integers(0, 60), max_size=4), dups=st.lists(st.integers(0, 60), max_size=3),
       isn=st.integers(0, (1 << 32) - 1))
def test_any_cutting_order_and_repeats_read_as_sent(tmp_path: Path, ticks: int, sizes: list[int],
                                                    swaps: list[int], dups: list[int], isn: int) -> None:
    """Whatever the segment sizes, reordering, retransmissions and ISN: the sender's bytes, and
    each frame at the record that delivered its last byte."""
    data = stream_bytes(ticks)
    segments = cut(data, sizes)
    order = list(segments)
    for k in swaps:
        i = k % len(order)
        j = min(i + 1 + k % 3, len(order) - 1)
        order[i], order[j] = order[j], order[i]
    for k in dups:
        order.insert((k * 7) % (len(order) + 1), segments[k % len(segments)])
    path = tmp_path / f"h{abs(hash((ticks, tuple(sizes), tuple(swaps), tuple(dups), isn)))}.pcap"
    rows = write(path, order, isn=isn)
    (s,) = tcp_streams(read_capture(path))
    assert bytes(s.data) == data and s.gaps == [] and s.regions == [(0, len(data))]
    frames = mavlink.decode_tcp(s)
    assert len(frames) == 6 * ticks and frames.crc_ok.all()
    ends = frames.offset + mavlink.frame_length(frames) - 1
    assert frames.record.tolist() == [delivered_by(order, rows, int(e)) for e in ends]
