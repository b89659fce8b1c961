"""Every capture of tcpdump's test suite reads as tcpdump (libpcap 1.10.3) reads it, but for one
difference: a pcap record's tv_sec is unsigned 32-bit (the pcap specification; Wireshark reads it
so), where libpcap 1.10 sign-extends it, so captures made after 2038-01-19 read as 2038..2106 here
and as 1901..1969 in libpcap (time_2038_overflow.pcap and time_2106_max.pcap).

Two references:

* ``manifest.json``: what tcpdump 4.99.3 printed for each file (record count,
  first/last timestamp, sum of timestamps mod 2**61), gathered from its text
  output.  That output omits or mangles a few records which libpcap *does*
  deliver; the rules below turn our table (= libpcap's records) into what the
  manifest saw, each rule checked against tcpdump's source behaviour:

  1. A record with caplen == 0 or len == 0 is printed as
     ``[Invalid header: caplen==0, len==0]`` without a timestamp, so the
     manifest does not count it (bgp_vpn_rt-oobr.pcap: 38 records, 1 counted;
     icmp6_mobileprefix_asan.pcap: 2 records, 1 counted).
  2. A record whose tv_sec is >= 2**31 (negative to libpcap, which sign-extends it) is
     printed as ``[Error converting time]`` and not counted: time_2038_overflow.pcap
     (tv_sec 0x80000000: 2038-01-19T03:14:08Z here, -2**31 s in libpcap) and
     time_2106_max.pcap (0xffffffff: 2106-02-07T06:28:15Z here, -1 s in libpcap) hold one
     record each; the manifest has 0.
  3. timestamp_invalid_nano.pcap has nanosecond fractions 1000000000 and
     0x80000000; libpcap passes them on unnormalised and signed (sec*1e9 +
     frac, frac = -2**31 for the third), while tcpdump prints 10 digits and the
     manifest kept the first 9.  It is checked against the bytes instead.

* libpcap itself, through ctypes (``libpcap.so``, installed with tcpdump): every
  record's timestamp (libpcap's negative pcap seconds taken as the unsigned value they
  are: + 2**32 s), caplen and len must be identical, and we stop reading
  exactly where libpcap reports an error (no file of this corpus makes it
  report one: the damage in these fuzzed files is inside well-framed records,
  or is a caplen above the snapshot length, which libpcap cuts and we note).
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from hiltime.io.capture import read_capture
from test_capture_frames import libpcap, libpcap_read

# beside the checkout (../shared), or beside a worktree's parent (../../shared)
CORPUS = next((p / "shared" / "corpus" / "tcpdump" for p in Path(__file__).resolve().parents[1:4]
               if (p / "shared" / "corpus" / "tcpdump" / "manifest.json").is_file()),
              Path(__file__).resolve().parents[1] / ".." / "shared" / "corpus" / "tcpdump")
MOD = 2**61

if not (CORPUS / "manifest.json").is_file():
    pytest.skip(f"tcpdump corpus not found at {CORPUS}", allow_module_level=True)

MANIFEST: dict[str, dict] = json.loads((CORPUS / "manifest.json").read_text())["files"]
NAMES = sorted(MANIFEST)


def _read(name: str):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # damage in the fuzzed files is expected; checked elsewhere
        return read_capture(CORPUS / name)


def test_corpus_is_complete() -> None:
    assert len(NAMES) == 426
    assert sum(n.endswith(".pcapng") for n in NAMES) == 17


@pytest.mark.parametrize("chunk", range(6))
def test_matches_tcpdump_manifest(chunk: int) -> None:
    failures = []
    for name in NAMES[chunk::6]:
        if name == "timestamp_invalid_nano.pcap":
            continue  # rule 3, see test_timestamp_invalid_nano
        exp = MANIFEST[name]
        cap = _read(name)
        assert cap.format == ("pcapng" if name.endswith(".pcapng") else "pcap")
        # rules 1 and 2: the records tcpdump prints with a timestamp
        printed = (cap.caplen > 0) & (cap.origlen > 0) & (cap.ts_ns >= 0)
        if cap.format == "pcap":
            printed &= cap.ts_ns < 2**31 * 10**9
        ts = cap.ts_ns[printed]
        got = (int(ts.size),
               int(ts[0]) if ts.size else None,
               int(ts[-1]) if ts.size else None,
               int(sum(int(t) for t in ts) % MOD))
        want = (exp["packets"], exp["first_ns"], exp["last_ns"], exp["ts_sum_mod"])
        if got != want:
            failures.append((name, got, want))
    assert not failures


def test_odd_files_read_as_libpcap() -> None:
    # rule 1: zero-length records are delivered
    cap = _read("bgp_vpn_rt-oobr.pcap")
    assert cap.n_records == 38 and int(np.count_nonzero(cap.caplen == 0)) == 37
    # rule 2: tv_sec is unsigned 32-bit (libpcap: signed), in both decode engines' tables
    for engine in ("numba", "numpy"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            one = {n: read_capture(CORPUS / n, engine=engine) for n in (
                "time_2038.pcap", "time_2038_max.pcap", "time_2038_overflow.pcap", "time_2106_max.pcap")}
        assert one["time_2038.pcap"].ts_ns.tolist() == [2145916800 * 10**9]  # 2038-01-01, as tcpdump prints
        assert one["time_2038_max.pcap"].ts_ns.tolist() == [(2**31 - 1) * 10**9]
        assert one["time_2038_overflow.pcap"].ts_ns.tolist() == [2**31 * 10**9]
        assert one["time_2106_max.pcap"].ts_ns.tolist() == [(2**32 - 1) * 10**9]
        stamp = np.datetime64(int(one["time_2106_max.pcap"].ts_ns[0]), "ns")
        assert str(stamp) == "2106-02-07T06:28:15.000000000"
        assert str(np.datetime64(int(one["time_2038_overflow.pcap"].ts_ns[0]), "ns")) == "2038-01-19T03:14:08.000000000"


def test_timestamp_invalid_nano() -> None:
    raw = (CORPUS / "timestamp_invalid_nano.pcap").read_bytes()
    assert raw[:4] == bytes.fromhex("4d3cb2a1")  # nanosecond magic, little-endian
    cap = _read("timestamp_invalid_nano.pcap")
    # frac 999999999, 1000000000 (not normalised), 0x80000000 (signed: -2**31)
    assert cap.ts_ns.tolist() == [
        1418145369 * 10**9 + 999999999,
        1418145370 * 10**9 + 1000000000,
        1418145370 * 10**9 - 2**31,
    ]
    exp = MANIFEST["timestamp_invalid_nano.pcap"]
    assert exp["packets"] == 3 and exp["first_ns"] == cap.ts_ns[0]


LIB = libpcap()


@pytest.mark.skipif(LIB is None, reason="libpcap shared library not found (apt package tcpdump installs it)")
@pytest.mark.parametrize("chunk", range(4))
def test_matches_libpcap_record_by_record(chunk: int) -> None:
    assert LIB is not None
    failures = []
    for name in NAMES[chunk::4]:
        ref, error = libpcap_read(LIB, CORPUS / name)
        if not name.endswith(".pcapng"):  # the one difference: libpcap sign-extends tv_sec
            ref = [(t + 2**32 * 10**9 if t < 0 else t, c, n) for t, c, n in ref]
        cap = _read(name)
        got = list(zip(cap.ts_ns.tolist(), cap.caplen.tolist(), cap.origlen.tolist(), strict=True))
        if got != ref:
            failures.append(name)
        # libpcap reports an error exactly where we record damage that stopped reading
        stopped = any(d.stopped for d in cap.damage)
        if error != stopped:
            failures.append(f"{name}: libpcap error={error}, our stop={stopped}")
    assert not failures


def test_decodes_udp_in_corpus() -> None:
    cap = _read("syslog_udp.pcap")
    flows = cap.udp_flows()
    assert int(flows["packets"].sum()) == 4 and set(flows["dport"]) == {514}
    assert all(cap.payload(i).startswith(b"<") for i in range(cap.n_records))  # syslog "<PRI>"


@pytest.mark.parametrize("chunk", range(2))
def test_decode_engines_agree_on_corpus(chunk: int) -> None:
    """The numba kernel and the numpy gathers decode every real (often malformed) record alike."""
    from hiltime.io.capture.decode import Decoded

    decoded_udp = 0
    for name in NAMES[chunk::2]:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            a = read_capture(CORPUS / name, engine="numba")
            b = read_capture(CORPUS / name, engine="numpy")
        for f in Decoded.__dataclass_fields__:
            assert np.array_equal(getattr(a, f), getattr(b, f)), (name, f)
        assert a.notes == b.notes
        decoded_udp += int((a.sport >= 0).sum())
    assert decoded_udp > 200  # the corpus has plenty of UDP: the comparison is not vacuous


@pytest.mark.skipif(__import__("shutil").which("tshark") is None, reason="tshark not installed (apt package tshark)")
def test_after_2038_reads_as_wireshark(tmp_path: Path) -> None:
    """Wireshark's own reader (wiretap, not libpcap) takes tv_sec as unsigned, as we do; and a rig
    captured in 2039 analyses as one (its capture timestamps are its clock)."""
    import subprocess

    from hiltime.analysis import analyze
    from hiltime.cli import main

    def tshark_ns(path: Path) -> list[int]:
        out = subprocess.run(["tshark", "-r", str(path), "-T", "fields", "-e", "frame.time_epoch"],
                             capture_output=True, text=True, check=True, timeout=120).stdout
        return [int(sec) * 10**9 + int((frac + "000000000")[:9]) for sec, _, frac in
                (line.strip().partition(".") for line in out.splitlines() if line.strip())]

    for name in ("time_2038_overflow.pcap", "time_2106_max.pcap"):
        assert _read(name).ts_ns.tolist() == tshark_ns(CORPUS / name)
    d = tmp_path / "y2039"
    assert main(["simulate", str(Path(__file__).resolve().parents[1] / "rigs/loopback.toml"), "--rounds", "300",
                 "--start", "2039-06-01T00:00:00Z", "--drift-ppm", "25", "--out", str(d), "--quiet"]) == 0
    for engine in ("numba", "numpy"):
        ts = read_capture(d / "plant.pcap", engine=engine).ts_ns
        assert ts.tolist()[:50] == tshark_ns(d / "plant.pcap")[:50]
        assert str(np.datetime64(int(ts[0]), "ns")).startswith("2039-06-01T00:00:00")
    a = analyze(d / "plant.pcap", d / "controller.pcap", d / "rig.toml")
    assert a.warnings == [] and abs(a.clock.drift_ppm - 25) < 2
