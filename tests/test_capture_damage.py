"""Damaged captures: a warning or a one-line error naming the file and offset; every
complete record before the damage is kept; never a traceback."""

from __future__ import annotations

import struct
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hiltime.errors import CaptureFormatError, HiltimeWarning
from hiltime.io.capture import pcapng, read_capture
from test_capture_frames import (
    Iface,
    Section,
    eth,
    ipv4,
    libpcap,
    libpcap_read,
    pcap_file,
    pcapng_file,
    udp,
)

LIB = libpcap()

N = 5
FRAMES = [eth(0x0800, ipv4("10.0.0.1", "10.0.0.2", 17, udp(9000, 9001, bytes([i]) * (10 + i)))) for i in range(N)]
TS = [1_700_000_000_000_000_000 + i * 5_000_000 for i in range(N)]
GOOD_PCAP = pcap_file(list(zip(TS, FRAMES, strict=True)), snaplen=1500)
PCAP_BOUNDS = [24]
for f in FRAMES:
    PCAP_BOUNDS.append(PCAP_BOUNDS[-1] + 16 + len(f))

GOOD_NG = pcapng_file([Section(interfaces=[Iface(1, tsresol=9)],
                               blocks=[("epb", 0, t, f) for t, f in zip(TS, FRAMES, strict=True)])])


def _ng_packet_bounds(data: bytes) -> tuple[list[int], list[int]]:
    """Start offsets of all blocks and of the EPBs (little-endian file)."""
    starts, epbs, p = [], [], 0
    while p < len(data):
        bt, tl = struct.unpack_from("<II", data, p)
        starts.append(p)
        if bt == 6:
            epbs.append(p)
        p += tl
    return starts, epbs


NG_BLOCKS, NG_EPBS = _ng_packet_bounds(GOOD_NG)
NG_ENDS = dict(zip(NG_BLOCKS, NG_BLOCKS[1:] + [len(GOOD_NG)], strict=True))


def _read(tmp_path, data: bytes, name: str = "cap.pcap"):
    p = tmp_path / name
    p.write_bytes(data)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        cap = read_capture(p)
    return p, cap, [x for x in w if issubclass(x.category, HiltimeWarning)]


def test_every_pcap_truncation(tmp_path) -> None:
    for cut in range(len(GOOD_PCAP) + 1):
        data = GOOD_PCAP[:cut]
        p = tmp_path / "cut.pcap"
        p.write_bytes(data)
        if cut < 24:
            with pytest.raises(CaptureFormatError) as exc:
                read_capture(p)
            msg = str(exc.value)
            assert msg.startswith(f"{p}: offset 0: ") and "\n" not in msg
            continue
        _, cap, w = _read(tmp_path, data, "cut.pcap")
        complete = sum(1 for b in PCAP_BOUNDS[1:] if b <= cut)
        assert cap.n_records == complete, cut
        assert cap.ts_ns.tolist() == [t // 1000 * 1000 for t in TS[:complete]]
        assert cap.sport.tolist() == [9000] * complete
        if cut in PCAP_BOUNDS:
            assert not w and not cap.damage
        else:
            at = PCAP_BOUNDS[complete]
            assert len(w) == 1 and len(cap.damage) == 1 and cap.damage[0].stopped
            assert cap.damage[0].offset == at
            assert str(w[0].message).startswith(f"{p}: offset {at}: truncated record")
            assert f"{complete} records before it kept" in str(w[0].message)


def test_every_pcapng_truncation(tmp_path) -> None:
    for cut in range(len(GOOD_NG) + 1):
        data = GOOD_NG[:cut]
        p = tmp_path / "cut.pcapng"
        p.write_bytes(data)
        if cut < NG_BLOCKS[1]:  # inside the first section header: not readable at all
            with pytest.raises(CaptureFormatError, match=r"offset 0: "):
                read_capture(p)
            continue
        _, cap, w = _read(tmp_path, data, "cut.pcapng")
        complete = sum(1 for b in NG_EPBS if NG_ENDS[b] <= cut)
        assert cap.n_records == complete, cut
        assert cap.ts_ns.tolist() == TS[:complete]
        if cut in NG_BLOCKS or cut == len(GOOD_NG):
            assert not w
        else:
            at = max(b for b in NG_BLOCKS if b < cut)
            assert len(w) == 1 and cap.damage[0].offset == at and cap.damage[0].stopped
            assert str(w[0].message).startswith(f"{p}: offset {at}: ")


def test_zero_length_and_garbage(tmp_path) -> None:
    p = tmp_path / "empty.pcap"
    p.write_bytes(b"")
    with pytest.raises(CaptureFormatError, match=r"empty\.pcap: offset 0: empty file"):
        read_capture(p)
    p.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(CaptureFormatError, match="supported: pcap, pcapng"):
        read_capture(p)


def test_garbage_after_good_records(tmp_path) -> None:
    junk = b"\xff" * 40
    p, cap, w = _read(tmp_path, GOOD_PCAP + junk)
    assert cap.n_records == N
    assert cap.damage[0].offset == len(GOOD_PCAP) and "larger than the maximum" in cap.damage[0].message
    p, cap, w = _read(tmp_path, GOOD_NG + junk, "g.pcapng")
    assert cap.n_records == N and cap.damage[0].offset == len(GOOD_NG)


def test_caplen_over_snaplen_is_cut_and_reading_goes_on(tmp_path) -> None:
    data = pcap_file(list(zip(TS, FRAMES, strict=True)), snaplen=50)  # frames are 52..56 bytes
    p, cap, w = _read(tmp_path, data)
    # libpcap: keep snaplen bytes, skip the rest of the record, continue
    assert cap.n_records == N and cap.caplen.tolist() == [50] * N
    assert cap.origlen.tolist() == [len(f) for f in FRAMES]
    assert cap.payload_len.tolist() == [50 - 42] * N
    assert len(w) == 1 and f"{N} records with caplen larger than the snapshot length 50" in str(w[0].message)
    assert not cap.damage[0].stopped


def test_records_cut_then_a_truncated_one_in_file_order(tmp_path) -> None:
    """Both kinds of damage, in the order they sit in the file, each at its offset; the truncated
    record's message counts the bytes of it that are there."""
    data = pcap_file(list(zip(TS, FRAMES, strict=True)), snaplen=50)
    at = 24 + sum(16 + len(f) for f in FRAMES[:3])
    for left in (0, 1, 30):
        p, cap, w = _read(tmp_path, data[:at + 16 + left])
        assert cap.n_records == 3
        assert [(d.offset, d.stopped) for d in cap.damage] == [(24, False), (at, True)]
        assert cap.damage[0].message == f"{p}: offset 24: 3 records with caplen larger than the snapshot length 50, cut to it"
        assert cap.damage[1].message == (f"{p}: offset {at}: truncated record data (caplen {len(FRAMES[3])}, "
                                         f"{left} bytes left); 3 records before it kept")


def test_absurd_caplen_stops_reading(tmp_path) -> None:
    data = bytearray(GOOD_PCAP)
    at = PCAP_BOUNDS[3]
    struct.pack_into("<I", data, at + 8, 0x7FFFFFF0)
    p, cap, w = _read(tmp_path, bytes(data))
    assert cap.n_records == 3 and cap.damage[0].offset == at and cap.damage[0].stopped
    assert f"offset {at}: record caplen {0x7FFFFFF0}" in str(w[0].message)


def test_pcapng_block_damage(tmp_path) -> None:
    third = NG_EPBS[2]
    cases = {
        "length not a multiple of 4": lambda d: struct.pack_into("<I", d, third + 4, 33),
        "trailer": lambda d: struct.pack_into("<I", d, NG_EPBS[3] - 4, 12),
        "no interface": lambda d: struct.pack_into("<I", d, third + 8, 3),
        "does not fit": lambda d: struct.pack_into("<I", d, third + 20, 200),
    }
    for what, patch in cases.items():
        data = bytearray(GOOD_NG)
        patch(data)
        p, cap, w = _read(tmp_path, bytes(data), "d.pcapng")
        assert cap.n_records == 2, what
        assert cap.damage[-1].offset == third and cap.damage[-1].stopped, what
        assert len(w) == 1 and f"offset {third}: " in str(w[0].message), what


def test_packet_before_any_interface(tmp_path) -> None:
    data = pcapng_file([Section(interfaces=[], blocks=[("epb", 0, 1, FRAMES[0]), ("idb", Iface()),
                                                       ("epb", 0, 2, FRAMES[1])])])
    p, cap, w = _read(tmp_path, data, "early.pcapng")
    assert cap.n_records == 0 and cap.damage[0].offset == NG_BLOCKS[1]
    assert "no interface description block" in cap.damage[0].message


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(["pcap", "pcapng"]), st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255)),
                                                      min_size=1, max_size=8), st.integers(0, 400))
def test_random_corruption_never_crashes(tmp_path_factory, fmt, edits, cut) -> None:
    data = bytearray(GOOD_PCAP if fmt == "pcap" else GOOD_NG)
    for pos, val in edits:
        data[pos % len(data)] = val
    data = data[: max(1, len(data) - cut)]
    p = tmp_path_factory.mktemp("fuzz") / f"x.{fmt}"
    p.write_bytes(bytes(data))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HiltimeWarning)
        try:
            cap = read_capture(p)
        except CaptureFormatError as exc:
            assert str(p) in str(exc) and "\n" not in str(exc)
            return
    assert cap.n_records <= N + 10
    has = cap.payload_off >= 0
    end = cap.payload_off[has] + cap.payload_len[has]
    assert (end <= len(data)).all()
    for d in cap.damage:
        assert d.message.startswith(f"{p}: offset {d.offset}: ")


_SHB = 0x0A0D0D0A


def _later_shb(body: bytes) -> bytes:
    """A pcapng file: a section with one interface and two packets, then a raw SHB with ``body``
    (little-endian), an interface and a third packet in the section it starts."""
    return pcapng_file([Section(blocks=[("epb", 0, 1, FRAMES[0]), ("epb", 0, 2, FRAMES[1]), ("raw", _SHB, body),
                                        ("idb", Iface()), ("epb", 0, 3, FRAMES[2])])])


@pytest.mark.parametrize(("body", "kept", "why"), [
    (struct.pack("<IHH", 0x1A2B3C4D, 1, 0), 2, "section header block too short"),  # 20 bytes
    (struct.pack("<IHHq", 0x1A2B3C4D, 2, 0, -1), 2, "section header block unsupported version 2"),  # 28
    (struct.pack("<IHHq", 0x1A2B3C4D, 1, 0, -1), 3, None),  # 28 bytes, no options: a good one
])
def test_a_later_section_header_is_checked_as_the_first(tmp_path, body, kept, why) -> None:
    """A section header after the first one that is too short (20 bytes) or of another major
    version stops reading there, the packets before it kept; one of 28 bytes without options is a
    section header (libpcap reads the same, or stops there too)."""
    data = _later_shb(body)
    at = data.index(struct.pack("<I", _SHB), 4)
    p, cap, w = _read(tmp_path, data, "later.pcapng")
    assert cap.n_records == kept and cap.ts_ns.tolist() == [1000, 2000, 3000][:kept]
    if why is None:
        assert not cap.damage and not w and "2 sections" in cap.notes
    else:
        assert len(cap.damage) == 1 and cap.damage[0].stopped and cap.damage[0].offset == at
        assert cap.damage[0].message == f"{p}: offset {at}: {why}; reading stopped, 2 packets before it kept"
    if LIB is not None:
        ref, error = libpcap_read(LIB, p)
        assert [r[0] for r in ref] == cap.ts_ns.tolist() and error == (why is not None)


@pytest.mark.parametrize(("patch", "why"), [
    (lambda d: struct.pack_into("<I", d, 4, 30), "first section header block: block total length 30 is < 12 "
                                                 "or not a multiple of 4"),
    (lambda d: struct.pack_into("<H", d, 12, 2), "section header block unsupported version 2"),
])
def test_a_bad_first_section_header_is_an_error_that_says_why(tmp_path, patch, why) -> None:
    data = bytearray(GOOD_NG)
    patch(data)
    p = tmp_path / "first.pcapng"
    p.write_bytes(bytes(data))
    with pytest.raises(CaptureFormatError) as exc:
        read_capture(p)
    assert str(exc.value) == f"{p}: offset 0: {why}"


def test_an_interface_of_an_earlier_section_is_not_this_ones(tmp_path) -> None:
    """Interface ids count from 0 in each section: a packet on interface 1 in a section with one
    interface is damage, though the section before had two (libpcap stops there too)."""
    data = pcapng_file([Section(interfaces=[Iface(), Iface()], blocks=[("epb", 1, 1, FRAMES[0])]),
                        Section(interfaces=[Iface()], blocks=[("epb", 0, 2, FRAMES[1]), ("epb", 1, 3, FRAMES[2])])])
    p, cap, w = _read(tmp_path, data, "ids.pcapng")
    assert cap.n_records == 2 and cap.interface.tolist() == [1, 2]
    assert len(cap.damage) == 1 and "packet on interface 1, but no interface description block for it" \
        in cap.damage[0].message
    if LIB is not None:
        ref, error = libpcap_read(LIB, p)
        assert error and [r[0] for r in ref] == cap.ts_ns.tolist()


def test_parse_refuses_what_is_not_pcapng() -> None:
    with pytest.raises(CaptureFormatError, match=r"^x\.pcap: offset 0: not a pcapng file$"):
        pcapng.parse(np.frombuffer(GOOD_PCAP, dtype=np.uint8), "x.pcap")


def test_block_damage_says_the_length_it_read(tmp_path) -> None:
    third = NG_EPBS[2]
    data = bytearray(GOOD_NG)
    struct.pack_into("<I", data, third + 4, 33)
    p, cap, w = _read(tmp_path, bytes(data), "len.pcapng")
    assert cap.damage[-1].message == (f"{p}: offset {third}: block total length 33 is < 12 or not a multiple "
                                      "of 4; reading stopped, 2 packets before it kept")


def _third_patched(offset: int, value: int) -> bytes:
    data = bytearray(GOOD_NG)
    struct.pack_into("<I", data, NG_EPBS[2] + offset, value)
    return bytes(data)


def test_packet_damage_says_what(tmp_path) -> None:
    """Each kind of bad packet block is named, with the numbers read: a caplen over its block's room
    (the block less its 32 bytes of header, fields and trailer), over the link type's maximum, and a
    packet block too short for its fields."""
    third = NG_EPBS[2]
    room = NG_ENDS[third] - third - 32
    short = pcapng_file([Section(interfaces=[Iface()], blocks=[("epb", 0, 1, FRAMES[0]), ("raw", 6, bytes(16))])])
    cases = [(_third_patched(20, 200), third, 2, f"packet caplen 200 does not fit in its block ({room} bytes)"),
             (_third_patched(20, 300_000), third, 2, "packet caplen 300000 is larger than the maximum for its link type"),
             (short, _ng_packet_bounds(short)[0][-1], 1, "packet block of type 6 too short (28 bytes)")]
    for data, at, kept, why in cases:
        p, cap, w = _read(tmp_path, data, "pkt.pcapng")
        assert cap.n_records == kept and len(cap.damage) == 1, why
        assert cap.damage[0].message == f"{p}: offset {at}: {why}; reading stopped, {kept} packets before it kept"


def test_caplen_over_the_interfaces_snapshot_length_is_cut(tmp_path) -> None:
    """An interface with a snapshot length of 40: packets of 52 and 54 bytes are cut to 40 (one
    damage for both, at the first of them), one of exactly 40 before them is not over it; reading goes on (libpcap stops
    at the first with an error: the module's documented choice, as for pcap)."""
    data = pcapng_file([Section(interfaces=[Iface(snaplen=40)],
                                blocks=[("epb", 0, 2, FRAMES[1][:40], 53), ("epb", 0, 1, FRAMES[0]),
                                        ("epb", 0, 3, FRAMES[2])])])
    p, cap, w = _read(tmp_path, data, "snap.pcapng")
    assert cap.caplen.tolist() == [40, 40, 40] and cap.origlen.tolist() == [53, 52, 54]
    first = _ng_packet_bounds(data)[1][1]
    assert len(cap.damage) == 1 and not cap.damage[0].stopped and cap.damage[0].offset == first
    assert cap.damage[0].message == (f"{p}: offset {first}: 2 packets with caplen larger than their interface's "
                                     "snapshot length, cut to it")
    assert [cap.payload_off[i] >= 0 for i in range(3)] == [False] * 3  # 40 bytes: the UDP header cut
    if LIB is not None:
        ref, error = libpcap_read(LIB, p)
        assert error and [r[1] for r in ref] == [40]  # libpcap 1.10: "invalid packet capture length 52, ..."


@pytest.mark.parametrize(("linktype", "size"), [(249, 300_000), (1, 262_144)])
def test_a_snapshot_length_of_0_is_the_link_types_maximum(tmp_path, linktype, size) -> None:
    """libpcap's maxima: 1 MiB for USBPCAP (a 300 000-byte packet is whole), 262 144 bytes for
    Ethernet (a packet of exactly that is kept whole)."""
    data = pcapng_file([Section(interfaces=[Iface(linktype=linktype, snaplen=0)],
                                blocks=[("epb", 0, 1, bytes(size)), ("epb", 0, 2, bytes(64))])])
    p, cap, w = _read(tmp_path, data, "max.pcapng")
    assert cap.caplen.tolist() == [size, 64] and not cap.damage and not w
    if LIB is not None:
        ref, error = libpcap_read(LIB, p)
        assert not error and [r[1] for r in ref] == [size, 64]


def test_the_wrap_note_counts_each_interfaces_timestamps_past_2262(tmp_path) -> None:
    """Whole-second units: 9.3e9 s is past 2262 (int64 ns end at 9 223 372 036.85 s), but not
    with an if_tsoffset of -1e8 s; in ns, 9 223 372 035.999999999 s is still before it."""
    ifaces = [Iface(tsresol=0), Iface(tsresol=0, tsoffset=-100_000_000), Iface(tsresol=9)]
    blocks = [("epb", 0, 9_300_000_000, FRAMES[0]), ("epb", 1, 9_300_000_000, FRAMES[1]),
              ("epb", 2, 9_223_372_035_999_999_999, FRAMES[2])]
    p, cap, w = _read(tmp_path, pcapng_file([Section(interfaces=ifaces, blocks=blocks)]), "wrap.pcapng")
    assert cap.ts_ns.tolist()[1:] == [9_200_000_000 * 10**9, 9_223_372_035_999_999_999]
    assert cap.notes == ["1 timestamps before 1677 or beyond 2262 (outside int64 nanoseconds) wrapped around"]


@pytest.mark.parametrize("n", [0, 2])
def test_pcapng_columns_have_their_dtypes(n) -> None:
    """The records' columns are int64 (times, offsets, lengths) and int32 (link type, interface),
    with packets or none."""
    data = pcapng_file([Section(blocks=[("epb", 0, i + 1, FRAMES[i]) for i in range(n)])])
    rec = pcapng.parse(np.frombuffer(data, dtype=np.uint8), "d.pcapng")
    for col in (rec.ts_ns, rec.data_off, rec.caplen, rec.origlen):
        assert col.dtype == np.int64 and col.size == n
    for col in (rec.link_type, rec.interface):
        assert col.dtype == np.int32 and col.size == n


@pytest.mark.parametrize(("offset", "t", "wrapped"), [
    (None, 2**63 - 1, False),                        # the last ns of int64: 2262-04-11 23:47:16.854775807
    (None, 9_223_372_036 * 10**9, False),            # the start of that second
    (None, 2**63, True),                             # one ns later
    (-2 * 9_223_372_036 - 1, 9_223_372_036_145_224_192, False),  # the first ns of int64 (1677)
    (-2 * 9_223_372_036 - 1, 9_223_372_036_145_224_191, True),   # one ns before
])
def test_the_wrap_note_at_the_ends_of_int64_ns(tmp_path, offset, t, wrapped) -> None:
    """Nanosecond units (and an if_tsoffset for 1677): a timestamp is noted as wrapped exactly when
    it is outside int64 ns; before, every time in 2262's last second and 1677's first was noted."""
    data = pcapng_file([Section(interfaces=[Iface(tsresol=9, tsoffset=offset)], blocks=[("epb", 0, t, FRAMES[0])])])
    p, cap, w = _read(tmp_path, data, "end.pcapng")
    want = (t // 10**9 + (offset or 0)) * 10**9 + t % 10**9
    assert (cap.notes == ["1 timestamps before 1677 or beyond 2262 (outside int64 nanoseconds) wrapped around"]) == wrapped
    if not wrapped:
        assert cap.ts_ns.tolist() == [want] and cap.notes == []
