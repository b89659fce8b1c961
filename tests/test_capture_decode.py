"""L2-L4 decoding: each link type, VLANs, IPv4 options, IPv6 extension headers, fragments;
the numba kernel and the numpy gathers agree on arbitrary bytes."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hiltime.io.capture import bytes16_to_ip, ip_to_bytes16
from hiltime.io.capture.decode import ENGINES, Decoded, decode
from test_capture_frames import eth, frag6, ipv4, ipv6, loop, null, sll, sll2, udp

U = udp(40000, 50000, b"PAYLOAD!")
V4 = ipv4("10.1.2.3", "10.9.8.7", 17, U)
V6 = ipv6("2001:db8::1", "2001:db8::", 17, U)


def run(frames: list[tuple[int, bytes]], engine: str = "numba") -> tuple[Decoded, list[str], np.ndarray]:
    buf = np.frombuffer(b"".join(f for _, f in frames), dtype=np.uint8)
    lens = np.array([len(f) for _, f in frames], dtype=np.int64)
    off = np.concatenate([[0], np.cumsum(lens)[:-1]]).astype(np.int64)
    lt = np.array([t for t, _ in frames], dtype=np.int32)
    d, notes = decode(buf, off, lens, lt, engine=engine)
    return d, notes, off


CASES = {
    "ethernet": (1, eth(0x0800, V4), 4),
    "ethernet-v6": (1, eth(0x86DD, V6), 6),
    "vlan-8100": (1, eth(0x0800, V4, vlans=[(0x8100, 10)]), 4),
    "qinq-88a8": (1, eth(0x86DD, V6, vlans=[(0x88A8, 10), (0x8100, 20)]), 6),
    "qinq-9100": (1, eth(0x0800, V4, vlans=[(0x9100, 1), (0x8100, 2)]), 4),
    "sll": (113, sll(0x0800, V4), 4),
    "sll2": (276, sll2(0x86DD, V6), 6),
    "raw-101-v4": (101, V4, 4),
    "raw-101-v6": (101, V6, 6),
    "dlt-raw-12": (12, V4, 4),
    "dlt-raw-14": (14, V6, 6),
    "ipv4-228": (228, V4, 4),
    "ipv6-229": (229, V6, 6),
    "null-le": (0, null(2, V4), 4),
    "null-be": (0, null(2, V4, big=True), 4),
    "null-v6-darwin": (0, null(30, V6), 6),
    "null-v6-freebsd-be": (0, null(28, V6, big=True), 6),
    "loop": (108, loop(24, V6), 6),
    "ipv4-options": (1, eth(0x0800, ipv4("10.1.2.3", "10.9.8.7", 17, U, options=b"\x94\x04\x00\x00" * 3)), 4),
    "ipv6-ext": (1, eth(0x86DD, ipv6("2001:db8::1", "2001:db8::", 17, U,
                                     ext=[(0, b"\x01\x04\x00\x00\x00\x00"), (43, b"\x00" * 6 + b"\x00" * 16),
                                          (60, b"\x01\x04\x00\x00\x00\x00"), (51, b"\x00" * 10)])), 6),
    "ethernet-padding": (1, eth(0x0800, V4, pad_to=80), 4),
    "null-v6-linux": (0, null(10, V6), 6),  # tcpdump 4.99 leaves AF 10 undecoded ("AF Unknown (10)")
    # one 4-byte option (IHL 6) and a TOS byte of 0x45, where IHL 5 would have its version/IHL byte
    "ipv4-ihl6-tos45": (1, eth(0x0800, ipv4("10.1.2.3", "10.9.8.7", 17, U, options=b"\x01\x01\x01\x00", tos=0x45)), 4),
    # tcpdump stops at the mobility header (its payload is meant to be "no next header", 59)
    "ipv6-mobility-hip-shim6": (1, eth(0x86DD, ipv6("2001:db8::1", "2001:db8::", 17, U,
                                                    ext=[(135, bytes(6)), (139, bytes(14)), (140, bytes(6))])), 6),
}


@pytest.mark.parametrize("engine", sorted(ENGINES))
@pytest.mark.parametrize("case", sorted(CASES))
def test_udp_decoded(case: str, engine: str) -> None:
    lt, frame, ver = CASES[case]
    d, notes, off = run([(lt, frame)], engine)
    assert d.ip_version.tolist() == [ver]
    assert (d.sport[0], d.dport[0]) == (40000, 50000)
    assert d.ip_proto[0] == 17 and not d.fragment[0]
    assert d.payload_len[0] == 8
    start = int(d.payload_off[0])
    assert frame[start : start + 8] == b"PAYLOAD!"
    if ver == 4:
        assert bytes16_to_ip(d.src_ip[0]) == "10.1.2.3" and bytes16_to_ip(d.dst_ip[0]) == "10.9.8.7"
        assert d.src_ip[0] == ip_to_bytes16("10.1.2.3")
    else:
        # trailing zero bytes of "2001:db8::" survive the S16 round trip
        assert bytes16_to_ip(d.src_ip[0]) == "2001:db8::1" and bytes16_to_ip(d.dst_ip[0]) == "2001:db8::"
    assert notes == []


@pytest.mark.parametrize("engine", sorted(ENGINES))
def test_fragments(engine: str) -> None:
    big = udp(7, 9, b"A" * 40)
    frames = [
        (1, eth(0x0800, ipv4("1.1.1.1", "2.2.2.2", 17, big[:24], mf=True, total_length=44))),  # first
        (1, eth(0x0800, ipv4("1.1.1.1", "2.2.2.2", 17, big[24:], frag_off=24))),  # last
        (1, eth(0x86DD, ipv6("::1", "::2", 17, big[:16], ext=[frag6(0, True)]))),  # first, v6
        (1, eth(0x86DD, ipv6("::1", "::2", 17, big[16:], ext=[frag6(16, False)]))),  # later, v6
        (1, eth(0x0800, V4)),
    ]
    d, notes, _ = run(frames, engine)
    assert d.fragment.tolist() == [True, True, True, True, False]
    assert d.sport.tolist() == [7, -1, 7, -1, 40000]
    assert d.payload_len.tolist()[:1] == [24 - 8]  # captured bytes of the first fragment
    assert d.ip_proto.tolist() == [17, 17, 17, 17, 17]
    assert any(n.startswith("4 IP fragments (4 UDP)") for n in notes)


@pytest.mark.parametrize("engine", sorted(ENGINES))
def test_not_udp_or_cut(engine: str) -> None:
    frames = [
        (1, eth(0x0806, b"\x00" * 28)),  # ARP
        (1, eth(0x0800, ipv4("1.1.1.1", "2.2.2.2", 6, b"\x00" * 20))),  # TCP
        (1, eth(0x0800, V4)[:14 + 20 + 4]),  # UDP header cut by the snapshot
        (1, eth(0x0800, V4)[:14 + 12]),  # IPv4 header cut
        (1, eth(0x0800, ipv4("1.1.1.1", "2.2.2.2", 17, udp(1, 2, b"", length=4)))),  # UDP length < 8
        (1, eth(0x0800, V4, vlans=[(0x8100, 1)])[:16]),  # VLAN tag cut
        (101, b"\x50" + b"\x00" * 30),  # raw, version 5
        (228, V6),  # LINKTYPE_IPV4 carrying IPv6: not decoded
        (0, null(99, V4)),  # unknown address family
        (1, eth(0x86DD, ipv6("::1", "::2", 0, b"\x11"))),  # hop-by-hop cut off
        (1, b"\x00" * 10),  # shorter than an Ethernet header
        (147, V4),  # a link type we do not decode
    ]
    d, notes, _ = run(frames, engine)
    assert (d.sport == -1).all() and (d.payload_off == -1).all() and (d.payload_len == 0).all()
    assert d.ip_version.tolist() == [0, 4, 4, 0, 4, 0, 0, 0, 0, 6, 0, 0]
    assert d.ip_proto.tolist() == [-1, 6, 17, -1, 17, -1, -1, -1, -1, -1, -1, -1]
    assert notes == ["link type 147 (USER0) not decoded: 1 records"]


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.sampled_from([0, 1, 12, 14, 101, 108, 113, 228, 229, 276, 105]),
                          st.one_of(st.binary(max_size=90),
                                    st.sampled_from([c[1] for c in CASES.values()]).flatmap(
                                        lambda f: st.integers(0, len(f)).map(lambda k: f[:k])))),
                min_size=1, max_size=20))
def test_engines_agree_on_any_bytes(frames) -> None:
    a, na, _ = run(frames, "numba")
    b, nb, _ = run(frames, "numpy")
    for name in Decoded.__dataclass_fields__:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert na == nb
    # payloads never point outside their record
    lens = np.array([len(f) for _, f in frames])
    off = np.concatenate([[0], np.cumsum(lens)[:-1]])
    has = a.payload_off >= 0
    assert ((a.payload_off[has] + a.payload_len[has]) <= (off + lens)[has]).all()
    assert (a.payload_len[has] >= 0).all()


def _fields(d: Decoded, *names: str) -> list[tuple]:
    return list(zip(*(getattr(d, n).tolist() for n in names), strict=True))


@pytest.mark.parametrize("engine", sorted(ENGINES))
def test_records_the_plain_path_must_not_take(engine: str) -> None:
    """Ethernet records of >= 42 bytes that are not plain IPv4 + UDP (the numpy engine's fast path)
    are decoded by the general rules, as the numba kernel decodes them."""
    frames = [
        (1, eth(0x0900, V4)),  # not IPv4's ethertype
        (1, eth(0x0800, ipv4("1.1.1.1", "2.2.2.2", 18, U))),  # protocol 18, not UDP
        (1, eth(0x0800, ipv4("1.1.1.1", "2.2.2.2", 17, U, frag_off=2048))),  # a last fragment at 2048
        (1, eth(0x0800, ipv4("1.1.1.1", "2.2.2.2", 17, U, frag_off=8))),  # a last fragment at 8
        (1, eth(0x0800, ipv4("1.1.1.1", "2.2.2.2", 17, U, frag_off=24, ttl=0))),  # TTL 0, at 24
        (1, eth(0x0800, V4)),
    ]
    d, notes, _ = run(frames, engine)
    assert _fields(d, "ip_version", "ip_proto", "fragment", "sport", "dport") == [
        (0, -1, False, -1, -1), (4, 18, False, -1, -1), (4, 17, True, -1, -1), (4, 17, True, -1, -1),
        (4, 17, True, -1, -1), (4, 17, False, 40000, 50000)]
    assert notes == ["3 IP fragments (3 UDP); only first fragments give UDP ports, datagrams are not reassembled"]


@pytest.mark.parametrize("engine", sorted(ENGINES))
def test_headers_cut_or_beyond_the_rules(engine: str) -> None:
    """Each header exactly as long as captured is read; one byte short is cut; the limits of the
    rules (3 VLAN tags, 16 IPv6 extension headers) hold in both engines.  tcpdump 4.99 walks on past
    both limits (it decodes the 4-tag and 17-header frames here); the limits keep the vectorised
    walk's passes fixed, whatever the file holds."""
    frag = ipv6("::1", "::2", 17, U, ext=[frag6(0, True)])
    hop = ipv6("::1", "::2", 17, U, ext=[(0, bytes(6))])
    many = ipv6("::1", "::2", 17, U, ext=[(60, bytes(6))] * 17)
    frames = [
        (1, eth(0x86DD, V6)[:14 + 40]),  # the IPv6 header and nothing after it
        (1, eth(0x86DD, frag)[:14 + 48]),  # the whole fragment header, no UDP header
        (1, eth(0x86DD, frag)[:14 + 47]),  # the fragment header cut (unread: not known as a fragment)
        (1, eth(0x86DD, hop)[:14 + 42]),  # two bytes of hop-by-hop (its next header and length): read
        (1, eth(0x86DD, hop)[:14 + 41]),  # one byte of it: cut
        (1, eth(0x86DD, many)),  # 17 destination-options headers: the walk stops after 16
        (1, eth(0x86DD, ipv6("::1", "::2", 17, U, ext=[(60, bytes(6))] * 16))),  # 16: UDP found
        (1, eth(0x0800, V4, vlans=[(0x8100, 1)] * 4)),  # a fourth VLAN tag: beyond the rule
        (1, eth(0x0800, V4, vlans=[(0x8100, 1)])[:15]),  # the last record, cut inside its tag
    ]
    d, notes, _ = run(frames, engine)
    assert _fields(d, "ip_version", "ip_proto", "fragment", "sport", "dport") == [
        (6, 17, False, -1, -1), (6, 17, True, -1, -1), (6, -1, False, -1, -1), (6, 17, False, -1, -1),
        (6, -1, False, -1, -1), (6, 60, False, -1, -1), (6, 17, False, 40000, 50000), (0, -1, False, -1, -1),
        (0, -1, False, -1, -1)]


@pytest.mark.parametrize("engine", sorted(ENGINES))
def test_a_fragment_headers_reserved_byte_is_ignored(engine: str) -> None:
    """RFC 8200: the fragment header's reserved byte is ignored on reception (its length is fixed, 8)."""
    frame = bytearray(eth(0x86DD, ipv6("::1", "::2", 17, U, ext=[frag6(0, True)])))
    frame[14 + 40 + 1] = 3  # a generic header of length 3 would be 32 bytes long
    d, _, _ = run([(1, bytes(frame))], engine)
    assert _fields(d, "ip_proto", "fragment", "sport", "dport", "payload_len") == [(17, True, 40000, 50000, 8)]


@pytest.mark.parametrize("engine", sorted(ENGINES))
def test_columns_have_the_documented_dtypes(engine: str) -> None:
    """One 1-d column per record, of the dtype :class:`Decoded` declares (what the table, its memory and
    ``to_pandas`` rely on)."""
    d, _, _ = run([(1, eth(0x0800, V4)), (1, b"\x00" * 10), (101, V6)], engine)
    dtypes = {"ip_version": np.int8, "src_ip": "S16", "dst_ip": "S16", "ip_proto": np.int16, "fragment": np.bool_,
              "sport": np.int32, "dport": np.int32, "payload_off": np.int64, "payload_len": np.int32}
    assert {n: getattr(d, n).dtype for n in dtypes} == {n: np.dtype(t) for n, t in dtypes.items()}
    assert {getattr(d, n).shape for n in dtypes} == {(3,)}


def test_in_place_consumes_the_offsets_and_only_then() -> None:
    """``in_place`` (numba) writes the payload offsets into ``data_off`` (no second column); without it,
    with either engine or the default one (numpy), ``data_off`` is left as it was."""
    frames = [(1, eth(0x0800, V4)), (101, V6), (1, b"\x00" * 10)]
    buf = np.frombuffer(b"".join(f for _, f in frames), dtype=np.uint8)
    lens = np.array([len(f) for _, f in frames], dtype=np.int64)
    off = np.array([0, lens[0], lens[0] + lens[1]], dtype=np.int64)
    lt = np.array([t for t, _ in frames], dtype=np.int32)
    want = [42, int(lens[0]) + 48, -1]
    for kw in ({"engine": "numba"}, {"engine": "numpy"}, {}, {"engine": "numpy", "in_place": True}):
        data_off = off.copy()
        d, _ = decode(buf, data_off, lens, lt, **kw)  # type: ignore[arg-type]
        assert d.payload_off.tolist() == want and data_off.tolist() == off.tolist(), kw
        assert not np.shares_memory(d.payload_off, data_off), kw
    data_off = off.copy()
    d, _ = decode(buf, data_off, lens, lt, engine="numba", in_place=True)
    assert d.payload_off.tolist() == want and np.shares_memory(d.payload_off, data_off)


def test_notes_name_what_was_not_decoded() -> None:
    """An unknown engine, a link type without a name, and the fragments' note, word for word."""
    with pytest.raises(ValueError) as exc:
        run([(1, eth(0x0800, V4))], "gpu")
    assert str(exc.value) == "unknown decode engine 'gpu' (have: numba, numpy)"
    _, notes, _ = run([(300, V4), (1, eth(0x0800, ipv4("1.1.1.1", "2.2.2.2", 17, U, mf=True)))], "numpy")
    assert notes == ["link type 300 (300) not decoded: 1 records",
                     "1 IP fragments (1 UDP); only first fragments give UDP ports, datagrams are not reassembled"]


@pytest.mark.parametrize("mixed", [False, True])
def test_an_undecoded_link_type_is_not_read_as_ethernet(mixed: bool) -> None:
    """Records of link type 2 holding what would be an Ethernet/IPv4/UDP frame stay undecoded (only
    link type 1 is Ethernet), in a file of them alone or among Ethernet records."""
    frames = [(2, eth(0x0800, V4))] * 3 + ([(1, eth(0x0800, V4))] if mixed else [])
    for engine in sorted(ENGINES):
        d, notes, _ = run(frames, engine)
        assert d.sport.tolist() == [-1, -1, -1] + ([40000] if mixed else []), engine
        assert d.ip_version.tolist() == [0, 0, 0] + ([4] if mixed else []), engine
        assert notes == ["link type 2 (2) not decoded: 3 records"]


def test_docstring_examples_run() -> None:
    """The examples (an ARP frame; link type names; IPv6 hop-by-hop then TCP at byte 48) as written."""
    import doctest
    import importlib

    failed, tried = doctest.testmod(importlib.import_module("hiltime.io.capture.decode"))
    assert tried >= 6 and failed == 0
