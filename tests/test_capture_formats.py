"""pcap and pcapng variants read to the right records (files built from the specs)."""

from __future__ import annotations

import io
import struct
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hiltime.errors import CaptureFormatError, HiltimeWarning, InputFileError, ParameterError
from hiltime.io.capture import FORMATS, ip_to_bytes16, read_capture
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


def _frame(i: int, payload: bytes = b"") -> bytes:
    return eth(0x0800, ipv4("10.0.0.1", "10.0.0.2", 17, udp(5000 + i % 3, 6000, payload or i.to_bytes(4, "big"))))


def _write(tmp_path, name: str, data: bytes):
    p = tmp_path / name
    p.write_bytes(data)
    return p


@settings(max_examples=40, deadline=None)
@given(
    recs=st.lists(st.tuples(st.integers(0, 2**32 - 1), st.integers(0, 999_999_999),
                            st.binary(min_size=0, max_size=40)), min_size=0, max_size=12),
    nano=st.booleans(), big=st.booleans(),
)
def test_pcap_round_trip(tmp_path_factory, recs, nano, big) -> None:
    records = [(sec * 10**9 + frac, _frame(i, pl)) for i, (sec, frac, pl) in enumerate(recs)]
    p = _write(tmp_path_factory.mktemp("p"), "x.pcap", pcap_file(records, nano=nano, big=big))
    cap = read_capture(p)
    assert cap.format == "pcap" and cap.n_records == len(records)
    want = []
    for ts, _ in records:
        sec, frac = divmod(ts, 10**9)
        if not nano:
            frac = frac // 1000 * 1000
        # unsigned 32-bit seconds (the pcap specification; libpcap 1.10 would sign-extend them)
        want.append(sec * 10**9 + frac)
    assert cap.ts_ns.tolist() == want
    assert cap.caplen.tolist() == [len(d) for _, d in records] == cap.origlen.tolist()
    assert (cap.link_type == 1).all() and (cap.interface == 0).all()
    assert cap.link_type.dtype == cap.interface.dtype == np.int32  # the documented columns: 4 bytes a record
    assert cap.sport.tolist() == [5000 + i % 3 for i in range(len(records))]
    assert [cap.payload(i) for i in range(len(records))] == [pl or i.to_bytes(4, "big")
                                                             for i, (_, _, pl) in enumerate(recs)]
    assert not cap.damage


def test_pcap_old_versions_swap_lengths(tmp_path) -> None:
    d = _frame(0)
    # 2.2: caplen and len stored swapped; 2.3: swapped only where caplen > len
    raw = pcap_file([(10**9, d)], version=(2, 2))
    raw = raw[:24 + 8] + (200).to_bytes(4, "little") + len(d).to_bytes(4, "little") + raw[24 + 16:]
    cap = read_capture(_write(tmp_path, "v22.pcap", raw))
    assert (cap.caplen[0], cap.origlen[0]) == (len(d), 200)
    raw23 = raw[:4] + (2).to_bytes(2, "little") + (3).to_bytes(2, "little") + raw[8:]
    cap = read_capture(_write(tmp_path, "v23.pcap", raw23))
    assert (cap.caplen[0], cap.origlen[0]) == (len(d), 200)


def test_pcap_linktype_fcs_bits_masked_and_file_object(tmp_path) -> None:
    raw = pcap_file([(5 * 10**9, _frame(1))], linktype=1 | 0x04000000 | (4 << 28))
    cap = read_capture(io.BytesIO(raw))
    assert cap.link_type.tolist() == [1] and cap.path == "<file object>"
    with open(_write(tmp_path, "f.pcap", raw), "rb") as fh:
        cap2 = read_capture(fh)
    assert cap2.path.endswith("f.pcap") and cap2.ts_ns.tolist() == [5 * 10**9]
    assert cap2.sport.tolist() == [5001]


def test_pcapng_sections_interfaces_resolutions(tmp_path) -> None:
    raw_ip = ipv4("192.0.2.1", "192.0.2.9", 17, udp(1, 2, b"raw!"))
    s1 = Section(
        big=False,
        interfaces=[Iface(1), Iface(101, tsresol=9), Iface(1, tsresol=0x80 | 20, tsoffset=100)],
        blocks=[
            ("epb", 0, 1_500_000_000_123_456, _frame(0)),          # us (default)
            ("raw", 0x0BAD, b"unknown block, skipped"),
            ("epb", 1, 1_500_000_000_123_456_789, raw_ip),          # ns, raw IP
            ("raw", 5, b"\x00" * 20),                               # ISB, skipped
            ("epb", 2, 3 * 2**20 + 2**19, _frame(2), 999),          # 2^-20 s + 100 s offset
            ("spb", _frame(3)),                                     # no timestamp, interface 0
            ("opb", 1, 7_000_000_001, raw_ip),                      # obsolete packet block
        ],
    )
    s2 = Section(
        big=True,
        interfaces=[Iface(1, tsresol=3), Iface(1, tsresol=12)],
        blocks=[
            ("epb", 1, 1000 * 10**12 + 123_456, _frame(4)),        # ps: fraction truncated to ns
            ("epb", 0, 1234, _frame(5)),                            # ms
            ("raw", 4, b"\x00\x00\x00\x00"),                        # NRB, skipped
        ],
    )
    cap = read_capture(_write(tmp_path, "multi.pcapng", pcapng_file([s1, s2])))
    assert cap.format == "pcapng" and cap.n_records == 7 and not cap.damage
    assert cap.ts_ns.tolist() == [
        1_500_000_000_123_456_000,
        1_500_000_000_123_456_789,
        103_500_000_000,
        0,
        7_000_000_001,
        1000 * 10**9 + 123,
        1_234_000_000,
    ]
    assert cap.interface.tolist() == [0, 1, 2, 0, 1, 4, 3]
    assert cap.link_type.tolist() == [1, 101, 1, 1, 101, 1, 1]
    assert cap.origlen.tolist()[2] == 999
    assert cap.sport.tolist() == [5000, 1, 5002, 5000, 1, 5001, 5002]
    assert cap.payload(1) == b"raw!" and cap.payload(4) == b"raw!"
    assert cap.src_ip[1] == ip_to_bytes16("192.0.2.1")
    assert "2 sections" in cap.notes


def test_pcapng_spb_caplen_is_min_of_len_and_snaplen(tmp_path) -> None:
    f = _frame(0, b"x" * 50)
    raw = pcapng_file([Section(interfaces=[Iface(1, snaplen=60)], blocks=[("spb", f[:60], len(f))])])
    cap = read_capture(_write(tmp_path, "spb.pcapng", raw))
    assert (cap.caplen[0], cap.origlen[0]) == (60, len(f))
    assert cap.payload_len[0] == 60 - 14 - 20 - 8  # captured bytes, not the UDP length


def test_unknown_format_lists_supported(tmp_path) -> None:
    p = _write(tmp_path, "notes.txt", b"hello, this is not a capture\n")
    with pytest.raises(CaptureFormatError) as exc:
        read_capture(p)
    msg = str(exc.value)
    assert str(p) in msg and "offset 0" in msg and all(f in msg for f in FORMATS)
    assert "\n" not in msg


def test_missing_file_and_bad_backend(tmp_path) -> None:
    with pytest.raises(InputFileError, match="nothere.pcap"):
        read_capture(tmp_path / "nothere.pcap")
    with pytest.raises(ParameterError, match="native"):
        read_capture(tmp_path / "x.pcap", backend="wireshark")


def test_undecoded_link_type_is_counted(tmp_path) -> None:
    p = _write(tmp_path, "wifi.pcap", pcap_file([(10**9, b"\x08" * 30), (2 * 10**9, b"\x08" * 30)], linktype=105))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an undecoded link type is a note, not damage
        cap = read_capture(p)
    assert cap.n_records == 2 and (cap.ip_version == 0).all() and (cap.sport == -1).all()
    assert cap.notes == ["link type 105 (IEEE802_11) not decoded: 2 records"]


def test_udp_field_and_flows(tmp_path) -> None:
    recs = [(10**9 + i * 5_000_000, _frame(i, i.to_bytes(4, "big") + b"\x01\x02")) for i in range(9)]
    recs.append((2 * 10**9, eth(0x0806, b"\x00" * 28)))  # ARP: not UDP
    cap = read_capture(_write(tmp_path, "f.pcap", pcap_file(recs)))
    seq, ok = cap.udp_field(np.arange(10), 0, ">u4")
    assert ok.tolist() == [True] * 9 + [False]
    assert seq.tolist() == list(range(9)) + [0]
    tail, ok2 = cap.udp_field(np.arange(3), 4, ">u2")
    assert tail.tolist() == [0x0102] * 3 and ok2.all()
    _, ok3 = cap.udp_field(np.arange(3), 5, ">u2")  # runs past the 6-byte payload
    assert not ok3.any()
    flows = cap.udp_flows()
    assert flows[["sport", "packets"]].values.tolist() == [[5000, 3], [5001, 3], [5002, 3]]
    first = flows.iloc[0]
    assert (first.src, first.dst, first.dport) == ("10.0.0.1", "10.0.0.2", 6000)
    assert first.first_ns == 10**9 and first.last_ns == 10**9 + 30_000_000
    assert first.rate_pps == pytest.approx(2 / 0.030)  # 3 packets 15 ms apart
    df = cap.to_pandas()
    assert len(df) == 10 and df["src"].iloc[0] == "10.0.0.1" and df["src"].iloc[9] == ""


def test_kuznetzov_patched_format(tmp_path) -> None:
    # magic a1b2cd34: 24-byte record headers (ifindex, protocol, pkt_type, padding after the usual 16)
    f = _frame(0)
    hdr = struct.pack("<IHHiIII", 0xA1B2CD34, 2, 4, 0, 0, 96, 1)
    rec = struct.pack("<IIII", 1000, 250, len(f), len(f)) + struct.pack("<iHBx", 2, 0x0800, 0) + f
    cap = read_capture(_write(tmp_path, "kuz.pcap", hdr + rec + rec))
    assert cap.n_records == 2 and cap.ts_ns.tolist() == [1000 * 10**9 + 250_000] * 2
    assert cap.sport.tolist() == [5000, 5000] and not cap.damage


def _expected_ns(t: int, tsresol: int | None, tsoffset: int | None) -> int:
    """libpcap's pcapng timestamp conversion, in Python integers."""
    v = 6 if tsresol is None else tsresol
    r = 1 << (v & 0x7F) if v & 0x80 else 10**v
    sec, frac = t // r + (tsoffset or 0), t % r
    if v & 0x80:
        frac = frac * 10**9 // r
    elif r <= 10**9:
        frac *= 10**9 // r
    else:
        frac //= r // 10**9
    return sec * 10**9 + frac


_resol = st.one_of(st.none(), st.integers(0, 12), st.integers(0, 30).map(lambda b: 0x80 | b))
_iface = st.builds(Iface, linktype=st.just(1), tsresol=_resol,
                   tsoffset=st.one_of(st.none(), st.integers(-10**6, 10**6)))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.booleans(), st.lists(_iface, min_size=1, max_size=3),
                          st.lists(st.tuples(st.integers(0, 2), st.integers(0, 2**52),
                                             st.sampled_from(["epb", "opb", "spb"])), max_size=6)),
                min_size=1, max_size=3))
def test_pcapng_timestamps_as_libpcap(tmp_path_factory, spec) -> None:
    sections, expected = [], []
    for big, ifaces, pkts in spec:
        blocks = []
        for k, (itf, t, kind) in enumerate(pkts):
            itf %= len(ifaces)
            data = _frame(k)
            if kind == "spb":
                blocks.append(("spb", data))
                expected.append(_expected_ns(0, ifaces[0].tsresol, ifaces[0].tsoffset))
            else:
                blocks.append((kind, itf, t, data))
                expected.append(_expected_ns(t, ifaces[itf].tsresol, ifaces[itf].tsoffset))
        sections.append(Section(big=big, interfaces=ifaces, blocks=blocks))
    p = _write(tmp_path_factory.mktemp("ng"), "t.pcapng", pcapng_file(sections))
    cap = read_capture(p)
    if not all(-(2**63) <= e < 2**63 for e in expected):  # past 2262 with coarse units
        assert any("wrapped around" in n for n in cap.notes)
        return
    assert cap.ts_ns.tolist() == expected and not cap.damage
    assert not any("wrapped" in n for n in cap.notes)
    # libpcap itself reads the same -- unless a later section changes the byte order:
    # libpcap 1.10.3 reads that SHB's length in the old order and fails
    # ("pcapng block size 536870912 > maximum"); the pcapng spec allows it, we follow the spec
    if LIB is not None and len({big for big, _, _ in spec}) == 1:
        ref, error = libpcap_read(LIB, p)
        assert not error and [r[0] for r in ref] == expected
        assert [r[1] for r in ref] == cap.caplen.tolist()


@pytest.mark.parametrize(("tsresol", "t"), [
    (9, 1_700_000_000 * 10**9 + 999_999_999),   # ns: past a float's 53 bits
    (18, 5 * 10**18 + 10**18 - 1),               # 10^-18 s: the fraction past them too
    (0x80 | 34, 1000 * 2**34 + 9_224_414_099),   # 2^-34 s: frac * 10^9 rounds up in a float
])
def test_pcapng_timestamps_past_a_floats_precision(tmp_path, tsresol, t) -> None:
    """Timestamps whose units, fraction or scaled fraction do not fit a float's 53 bits are
    converted in integers, as libpcap does (checked against it): the last nanosecond is right."""
    sec = [Section(interfaces=[Iface(tsresol=tsresol)], blocks=[("epb", 0, t, _frame(0))])]
    p = _write(tmp_path, "t.pcapng", pcapng_file(sec))
    want = _expected_ns(t, tsresol, None)
    assert read_capture(p).ts_ns.tolist() == [want]
    if LIB is not None:
        ref, error = libpcap_read(LIB, p)
        assert not error and [r[0] for r in ref] == [want]


def _idb(options: list[tuple[int, bytes]], end: bool = True) -> tuple:
    """A raw little-endian IDB (Ethernet, snaplen 65535) with these options, then opt_endofopt."""
    body = struct.pack("<HHI", 1, 0, 65535)
    for code, value in options:
        body += struct.pack("<HH", code, len(value)) + value + b"\x00" * (-len(value) % 4)
    return ("raw", 1, body + (struct.pack("<HH", 0, 0) if end else b""))


def test_idb_options_as_libpcap(tmp_path) -> None:
    """if_tsresol is found after other options (a comment first, as Wireshark may write; options of
    4 and 5 bytes, padded to 4 and 8), an option of another code with a 1-byte value (if_fcslen) is
    not a resolution, nor one with 8 bytes (if_speed) an offset (all as libpcap)."""
    t = 1_700_000_000_123_456_789
    for what, opts, units, want_ns in [("comment first", [(1, b"hi"), (9, bytes([9]))], t, t),
                                       ("padding", [(1, b"four"), (2, b"eth0\x00"), (9, bytes([9]))], t, t),
                                       ("fcslen", [(13, bytes([9]))], t // 1000, t // 1000 * 1000),
                                       ("speed", [(8, struct.pack("<Q", 10**9))], t // 1000, t // 1000 * 1000)]:
        sec = [Section(interfaces=[], blocks=[_idb(opts), ("epb", 0, units, _frame(0))])]
        p = _write(tmp_path, f"{what}.pcapng", pcapng_file(sec))
        cap = read_capture(p)
        assert cap.ts_ns.tolist() == [want_ns] and not cap.damage, what
        if LIB is not None:
            ref, error = libpcap_read(LIB, p)
            assert not error and [r[0] for r in ref] == [want_ns], what


@pytest.mark.parametrize("option", [
    struct.pack("<HH", 1, 200) + b"\xff" * 4,   # a comment of 200 bytes in 4: past the block
    struct.pack("<HH", 14, 8) + b"\x05" * 4,    # if_tsoffset's 8 bytes: 4, then the trailer
], ids=["past", "into the trailer"])
def test_an_idb_option_past_its_block_ends_the_options(tmp_path, option) -> None:
    """An IDB option whose value runs past the block (or into its trailer, which before was read as
    the rest of an if_tsoffset: a wrong time) ends the options: the interface is kept at the default
    resolution and no offset, with damage that says so, and reading goes on.  (libpcap 1.10 refuses
    the file: "block of type 1 in pcapng dump file is too short".)"""
    idb = ("raw", 1, struct.pack("<HHI", 1, 0, 65535) + option)
    sec = [Section(interfaces=[], blocks=[idb, ("epb", 0, 1_700_000_000_123_456, _frame(0))])]
    p = _write(tmp_path, "past.pcapng", pcapng_file(sec))
    with pytest.warns(HiltimeWarning, match="an option runs past the block's end"):
        cap = read_capture(p)
    assert cap.ts_ns.tolist() == [1_700_000_000_123_456_000]
    assert len(cap.damage) == 1 and not cap.damage[0].stopped and cap.damage[0].offset == 32
    assert cap.damage[0].message == (f"{p}: offset 32: interface description block: an option runs past "
                                     "the block's end; the options from it on are ignored")


def test_an_idb_too_short_for_its_fields_stops_reading(tmp_path) -> None:
    """An IDB of 16 bytes (no room for link type and snapshot length): reading stops there, the
    packets before it kept, and the damage says why."""
    sec = [Section(blocks=[("epb", 0, 1, _frame(0)), ("raw", 1, b"\x01\x00\x00\x00"), ("epb", 0, 2, _frame(1))])]
    p = _write(tmp_path, "short.pcapng", pcapng_file(sec))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cap = read_capture(p)
    assert cap.n_records == 1 and len(cap.damage) == 1 and cap.damage[0].stopped
    assert cap.damage[0].message.endswith("interface description block too short; reading stopped, "
                                          "1 packets before it kept")


@pytest.mark.parametrize(("tsresol", "why"), [(0x80 | 63, None), (0x80 | 64, "if_tsresol 2^-64 is too fine"),
                                              (19, None), (20, "if_tsresol 10^-20 is too fine")])
def test_the_finest_timestamp_resolutions(tmp_path, tsresol, why) -> None:
    """2^-63 and 10^-19 s are the finest resolutions read (as libpcap); finer ones are damage that
    stops reading at their IDB."""
    t = (1 << 63) + 5 if tsresol & 0x80 else 10**19 + 7  # one second and a few units
    sec = [Section(interfaces=[Iface(tsresol=tsresol)], blocks=[("epb", 0, t, _frame(0))])]
    p = _write(tmp_path, "fine.pcapng", pcapng_file(sec))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cap = read_capture(p)
    if why is None:
        assert cap.ts_ns.tolist() == [10**9] and not cap.damage
        if LIB is not None:
            ref, error = libpcap_read(LIB, p)
            assert not error and [r[0] for r in ref] == [10**9]
    else:
        assert cap.n_records == 0 and len(cap.damage) == 1 and cap.damage[0].offset == 32
        assert cap.damage[0].message == f"{p}: offset 32: {why}; reading stopped, 0 packets before it kept"


def test_pcapng_is_told_by_its_byte_order_magic() -> None:
    """The first 4 bytes of an SHB and a byte-order magic of either order; with fewer than 12
    bytes the magic cannot be read, and the file is taken for pcapng (to say it is cut short)."""
    shb = bytes.fromhex("0a0d0d0a1c000000")
    assert FORMATS["pcapng"].is_format(shb + bytes.fromhex("4d3c2b1a"))
    assert FORMATS["pcapng"].is_format(shb + bytes.fromhex("1a2b3c4d"))
    assert not FORMATS["pcapng"].is_format(shb + bytes.fromhex("4d3c2b1b"))
    assert FORMATS["pcapng"].is_format(shb + bytes.fromhex("4d3c2b"))


def test_an_option_that_ends_at_the_blocks_end_is_read(tmp_path) -> None:
    """if_tsoffset as the last option, its 8 bytes ending where the trailer starts (no
    opt_endofopt): it is read (as libpcap reads it), with no damage."""
    t = 1_700_000_000_123_456
    sec = [Section(interfaces=[], blocks=[_idb([(14, struct.pack("<q", 100))], end=False), ("epb", 0, t, _frame(0))])]
    p = _write(tmp_path, "last.pcapng", pcapng_file(sec))
    cap = read_capture(p)
    assert cap.ts_ns.tolist() == [(t + 100_000_000) * 1000] and not cap.damage
    if LIB is not None:
        ref, error = libpcap_read(LIB, p)
        assert not error and [r[0] for r in ref] == [(t + 100_000_000) * 1000]


def test_options_before_a_cut_one_are_kept(tmp_path) -> None:
    """A USBPCAP interface (snapshot length 0: 1 MiB) with if_tsresol 2^-20, then an option cut
    by the block's end: the resolution (binary) and the link type's snapshot length still hold."""
    idb = ("raw", 1, struct.pack("<HHI", 249, 0, 0) + struct.pack("<HH", 9, 1) + bytes([0x80 | 20, 0, 0, 0])
           + struct.pack("<HH", 1, 200) + b"\xff" * 4)
    t = 1000 * 2**20 + 2**19  # 1000.5 s
    sec = [Section(interfaces=[], blocks=[idb, ("epb", 0, t, bytes(300_000))])]
    p = _write(tmp_path, "cut.pcapng", pcapng_file(sec))
    with pytest.warns(HiltimeWarning, match="an option runs past the block's end"):
        cap = read_capture(p)
    assert cap.ts_ns.tolist() == [1000_500_000_000] and cap.caplen.tolist() == [300_000]
    assert len(cap.damage) == 1
