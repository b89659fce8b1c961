"""The scapy and pyshark (tshark) backends agree with the native reader.

Compared: timestamps, captured and original lengths, IP version and addresses,
UDP ports and payload bytes.  On real captures only well-formed ones are
compared: on fuzzed files the tools legitimately differ (scapy keeps a pcap
link type's FCS bits and then cannot dissect, stops at malformed upper layers,
...), and the native reader follows tcpdump there (see test_capture_corpus).
"""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from hiltime.cli import main
from hiltime.io.capture import read_capture
from test_capture_frames import (
    Iface,
    Section,
    eth,
    frag6,
    ipv4,
    ipv6,
    pcap_file,
    pcapng_file,
    sll,
    udp,
)

# ../shared beside the clone (CI), or a level or two above (a worktree), as conftest looks for it
CORPUS = next((p / "shared" / "corpus" / "tcpdump" for p in Path(__file__).resolve().parents[1:4]
               if (p / "shared" / "corpus" / "tcpdump").is_dir()),
              Path(__file__).resolve().parents[1] / ".." / "shared" / "corpus" / "tcpdump")
WELL_FORMED = [
    "syslog_udp.pcap", "ahcp.pcapng", "dhcpv6-ia-pd.pcap", "RADIUS-RFC4675.pcap", "babel_rtt.pcap",
    "LINKTYPE_IPV4.pcap", "LINKTYPE_IPV6.pcap", "geneve-gcp.pcap", "ntp-control.pcap", "ptp.pcap",
    "afs.pcap", "ikev2pI2-segfault.pcapng", "sflow_expanded.pcap", "gso-ipv6-geneve-ipv6.pcap",
]


def _frames() -> list[bytes]:
    big = udp(4000, 4001, b"F" * 40)
    return [
        eth(0x0800, ipv4("10.0.0.1", "10.0.0.2", 17, udp(5000, 6000, b"\x00\x00\x00\x01hello"))),
        eth(0x0800, ipv4("10.0.0.2", "10.0.0.1", 17, udp(6000, 5000, b"ok")), pad_to=60),  # padded
        eth(0x0800, ipv4("10.0.0.1", "10.0.0.2", 17, udp(5000, 6000, b"vlan!")), vlans=[(0x8100, 7)]),
        eth(0x86DD, ipv6("2001:db8::1", "2001:db8::2", 17, udp(7000, 7001, b"six"))),
        eth(0x86DD, ipv6("fe80::1", "ff02::1", 17, udp(547, 546, b"hbh"), ext=[(0, b"\x01\x04\x00\x00\x00\x00")])),
        eth(0x0800, ipv4("10.0.0.1", "10.0.0.3", 6, b"\x00" * 20)),  # TCP
        eth(0x0806, bytes(28)),  # ARP
        eth(0x0800, ipv4("10.0.0.1", "10.0.0.2", 17, big[:24], mf=True, total_length=44)),  # first fragment
        eth(0x86DD, ipv6("2001:db8::1", "2001:db8::2", 17, big[16:], ext=[frag6(16, False)])),  # later fragment
        eth(0x0800, ipv4("10.0.0.1", "10.0.0.2", 17, udp(5000, 6000, b"")),),  # empty payload
    ]


TS = [1_700_000_000_000_000_000 + i * 5_000_123 for i in range(10)]


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("backends")
    out = {}
    fr = _frames()
    out["us.pcap"] = pcap_file(list(zip(TS, fr, strict=True)))
    out["ns-be.pcap"] = pcap_file(list(zip(TS, fr, strict=True)), nano=True, big=True)
    cooked = [sll(0x0800, fr[0][14:]), sll(0x0800, fr[1][14:]), sll(0x86DD, fr[3][14:])]
    out["sll.pcap"] = pcap_file(list(zip(TS[:3], cooked, strict=True)), linktype=113)
    out["two.pcapng"] = pcapng_file([
        Section(interfaces=[Iface(1, tsresol=9)], blocks=[("epb", 0, t, f) for t, f in zip(TS[:5], fr[:5], strict=True)]),
        Section(big=True, interfaces=[Iface(1, tsresol=9)],
                blocks=[("epb", 0, t, f) for t, f in zip(TS[5:], fr[5:], strict=True)]),
    ])
    paths = {}
    for name, data in out.items():
        paths[name] = d / name
        paths[name].write_bytes(data)
    return paths


def assert_agree(a, b, *, fields=("ts_ns", "caplen", "origlen", "ip_version", "src_ip", "dst_ip",
                                  "sport", "dport", "payload_len")) -> None:
    assert a.n_records == b.n_records
    for f in fields:
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    assert [a.payload(i) for i in range(a.n_records)] == [b.payload(i) for i in range(b.n_records)]


@pytest.mark.parametrize("name", ["us.pcap", "ns-be.pcap", "sll.pcap", "two.pcapng"])
def test_scapy_agrees_on_built_captures(files, name) -> None:
    a = read_capture(files[name])
    b = read_capture(files[name], backend="scapy")
    assert_agree(a, b)
    assert np.array_equal(a.fragment, b.fragment)
    assert np.array_equal(a.link_type, b.link_type)
    if name != "sll.pcap":
        assert a.sport.tolist() == [5000, 6000, 5000, 7000, 547, -1, -1, 4000, -1, 5000]


@pytest.mark.skipif(not CORPUS.is_dir(), reason=f"tcpdump corpus not found at {CORPUS}")
@pytest.mark.parametrize("name", WELL_FORMED)
def test_scapy_agrees_on_real_captures(name) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a = read_capture(CORPUS / name)
        b = read_capture(CORPUS / name, backend="scapy")
    assert (a.sport >= 0).any()
    assert_agree(a, b)


@pytest.mark.skipif(shutil.which("tshark") is None, reason="tshark not installed (apt package tshark)")
def test_pyshark_agrees(files) -> None:
    # tshark is slow to start: one small pcap and one two-section pcapng
    for name in ("us.pcap", "two.pcapng"):
        a = read_capture(files[name])
        b = read_capture(files[name], backend="pyshark")
        assert_agree(a, b)
        assert not b.damage


def test_capinfo_backend_option(files, capsys) -> None:
    import json

    assert main(["capinfo", "--json", "--backend", "scapy", str(files["us.pcap"])]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["records"] == 10 and doc["first_ns"] == TS[0] // 1000 * 1000
    assert {(f["sport"], f["dport"]) for f in doc["udp_flows"]} == {(5000, 6000), (6000, 5000), (7000, 7001),
                                                                   (547, 546), (4000, 4001)}


def test_backends_on_a_cut_file(files, tmp_path) -> None:
    """A capture cut inside its last record: all three keep the complete records before it."""
    from hiltime.errors import HiltimeWarning

    data = files["us.pcap"].read_bytes()
    cut = tmp_path / "cut.pcap"
    cut.write_bytes(data[:-5])
    with pytest.warns(HiltimeWarning, match="truncated record data"):
        a = read_capture(cut)
    b = read_capture(cut, backend="scapy")
    assert a.n_records == 9 and a.damage[0].stopped
    # scapy hands out the cut record too (5 bytes short), without a word; libpcap and we do not
    assert b.n_records == 10 and b.caplen[9] == len(_frames()[9]) - 5
    for f in ("ts_ns", "caplen", "sport", "dport", "src_ip", "payload_len"):
        assert np.array_equal(getattr(a, f), getattr(b, f)[:9]), f
    if shutil.which("tshark"):
        with pytest.warns(HiltimeWarning, match="cut short"):
            c = read_capture(cut, backend="pyshark")
        assert_agree(a, c)
        assert c.damage[0].stopped and "9 packets before it kept" in c.damage[0].message
