"""The pcap file header's refusals name the file, the offset and what was found; its fields
(version, record header size, snapshot length, link type) make the records read as libpcap reads them."""

from __future__ import annotations

import ctypes
import struct
from pathlib import Path

import numpy as np
import pytest

from hiltime.errors import CaptureFormatError
from hiltime.io.capture.pcap import parse
from test_capture_frames import _PktHdr, libpcap


def _buf(b: bytes) -> np.ndarray:
    return np.frombuffer(b, dtype=np.uint8)


def test_not_a_pcap_names_the_four_magic_bytes() -> None:
    with pytest.raises(CaptureFormatError, match=r"^x\.pcap: offset 0: not a pcap file \(magic 0a0b0c0d\)$"):
        parse(_buf(bytes.fromhex("0a0b0c0d0e0f") + bytes(18)), "x.pcap")


def test_an_archaic_version_is_refused_with_its_number() -> None:
    head = bytes.fromhex("d4c3b2a1") + (1).to_bytes(2, "little") + (4).to_bytes(2, "little") + bytes(16)
    with pytest.raises(CaptureFormatError, match=r"^x\.pcap: offset 4: archaic pcap savefile format \(version 1\.4\)$"):
        parse(_buf(head), "x.pcap")


def test_a_short_header_is_refused_with_its_length() -> None:
    with pytest.raises(CaptureFormatError, match=r"^x\.pcap: offset 0: truncated pcap file header \(10 of 24 bytes\)$"):
        parse(_buf(bytes.fromhex("d4c3b2a1") + bytes(6)), "x.pcap")


# --- the header's fields read as libpcap reads them --------------------------------------------

LIB = libpcap()
needs_libpcap = pytest.mark.skipif(LIB is None, reason="libpcap not installed (the reference reader)")


def _libpcap(path: Path) -> tuple[list[tuple[int, int, int, bytes]], bool]:
    """(ts_ns, caplen, len, data) of every record as libpcap delivers it; whether it stopped on an error."""
    assert LIB is not None
    err = ctypes.create_string_buffer(512)
    p = LIB.pcap_open_offline_with_tstamp_precision(str(path).encode(), 1, err)  # 1 = nanoseconds
    assert p, err.value
    hdr, data, out = ctypes.POINTER(_PktHdr)(), ctypes.c_void_p(), []
    try:
        while (r := LIB.pcap_next_ex(p, ctypes.byref(hdr), ctypes.byref(data))) == 1:
            h = hdr.contents
            out.append((h.ts.tv_sec * 10**9 + h.ts.tv_usec, h.caplen, h.len, ctypes.string_at(data, h.caplen)))
        return out, r == -1
    finally:
        LIB.pcap_close(p)


def _ours(buf: np.ndarray) -> tuple[list[tuple[int, int, int, bytes]], bool]:
    rec = parse(buf, "x.pcap")
    got = [(int(t), int(c), int(o), buf[d:d + c].tobytes())
           for t, c, o, d in zip(rec.ts_ns, rec.caplen, rec.origlen, rec.data_off, strict=True)]
    return got, any(d.stopped for d in rec.damage)


def _file(tmp_path: Path, *, magic: int, version: tuple[int, int], snaplen: int, linktype: int,
          records: list[tuple[int, int, int, int]], big: bool = False, hdrsize: int = 16,
          tail: bytes = b"") -> tuple[Path, np.ndarray]:
    """A pcap file: ``records`` = (sec, frac, stored caplen field, stored len field); each record's data
    is as long as libpcap will read it (``_data_len``), its bytes those of its index."""
    o = ">" if big else "<"
    parts = [struct.pack(f"{o}IHHiIII", magic, *version, 0, 0, snaplen, linktype)]
    for i, (sec, frac, f8, f12) in enumerate(records):
        n = _data_len(version, f8, f12)
        parts.append(struct.pack(f"{o}IiII", sec, frac, f8, f12) + bytes(hdrsize - 16) + bytes([i % 251]) * n)
    path = tmp_path / "x.pcap"
    path.write_bytes(b"".join(parts) + tail)
    return path, np.fromfile(path, dtype=np.uint8)


def _data_len(version: tuple[int, int], f8: int, f12: int) -> int:
    """The bytes that follow a record header: its caplen, swapped with len as libpcap's sf-pcap.c does."""
    swapped = version[0] == 543 or version[0] == 2 and (version[1] < 3 or version[1] == 3 and f8 > f12)
    return f12 if swapped else f8


@needs_libpcap
@pytest.mark.parametrize("version", [(2, 0), (2, 1), (2, 2), (2, 3), (2, 4), (543, 0),
                                     (2, 5), (543, 1), (544, 0), (3, 0)])
def test_caplen_and_len_swapped_by_version_as_libpcap(tmp_path: Path, version: tuple[int, int]) -> None:
    """2.0-2.2 and 543.0 store caplen and len the other way round; 2.3 only where caplen > len; libpcap
    refuses any other version, and so does this reader (one line naming the version)."""
    recs = [(1_700_000_000, 1, 30, 60), (1_700_000_001, 2, 60, 30), (1_700_000_002, 3, 45, 45)]
    path, buf = _file(tmp_path, magic=0xA1B2C3D4, version=version, snaplen=65535, linktype=1, records=recs)
    if not (version[0] == 2 and version[1] <= 4 or version == (543, 0)):
        err = ctypes.create_string_buffer(512)
        assert LIB is not None and not LIB.pcap_open_offline_with_tstamp_precision(str(path).encode(), 1, err)
        assert err.value.decode() == "unsupported pcap savefile version {}.{}".format(*version)
        with pytest.raises(CaptureFormatError, match=r"^x\.pcap: offset 4: unsupported pcap savefile version "
                                                     + r"\.".join(map(str, version)) + r" \(.*\)[^\n]*$"):
            parse(buf, "x.pcap")
        return
    want = _libpcap(path)
    assert want[0] and not want[1]
    assert _ours(buf) == want


@needs_libpcap
@pytest.mark.parametrize("linktype", [1, 101])
def test_kuznetzov_records_allow_a_mac_header_beyond_the_snapshot_on_ethernet(tmp_path: Path,
                                                                               linktype: int) -> None:
    """Alexey Kuznetzov's format (24-byte record headers): on Ethernet, libpcap reads 14 bytes past the
    snapshot length (the capture may be cooked); on other link types it cuts at the snapshot length."""
    caplens = [99, 100, 101, 113, 114, 115, 200]
    recs = [(1_700_000_000 + i, 7 * i, c, c + 9) for i, c in enumerate(caplens)]
    path, buf = _file(tmp_path, magic=0xA1B2CD34, version=(2, 4), snaplen=100, linktype=linktype,
                      records=recs, hdrsize=24)
    want = _libpcap(path)
    assert len(want[0]) == len(caplens) and not want[1]
    assert [c for _, c, _, _ in want[0]] == [min(c, 114 if linktype == 1 else 100) for c in caplens]
    assert _ours(buf) == want


@needs_libpcap
def test_a_zero_snapshot_length_means_the_link_types_maximum(tmp_path: Path) -> None:
    """D-Bus (link type 231) allows 128 MiB records: a 300 000-byte one is read whole, not cut at
    262 144 nor refused as larger than the maximum."""
    path, buf = _file(tmp_path, magic=0xA1B2C3D4, version=(2, 4), snaplen=0, linktype=231,
                      records=[(1_700_000_000, 5, 300_000, 300_000), (1_700_000_001, 6, 10, 10)])
    want = _libpcap(path)
    assert [c for _, c, _, _ in want[0]] == [300_000, 10] and not want[1]
    got = parse(buf, "x.pcap")
    assert _ours(buf) == want and not got.damage


def _patternless(n: int, seed: int, nano: bool, swap_23: bool) -> list[tuple[int, int, int, int]]:
    """``n`` records of random sizes 0..79 (no pattern for the walk to guess from), some over
    a snapshot length of 50; ``swap_23``: stored as a 2.3 file may (caplen > len swapped, a third of them)."""
    rng = np.random.default_rng(seed)
    cl = rng.integers(0, 80, n)
    ol = cl + rng.integers(0, 5, n)
    frac = rng.integers(0, 10**9 if nano else 10**6, n)
    f8, f12 = cl, ol
    if swap_23:
        flip = rng.random(n) < 0.33
        f8, f12 = np.where(flip, ol + 1, cl), np.where(flip, cl, ol)
    return [(1_700_000_000 + i // 1000, int(a), int(b), int(c)) for i, (a, b, c) in enumerate(zip(frac, f8, f12, strict=True))]


@needs_libpcap
@pytest.mark.parametrize(("big", "nano", "kuznetzov", "version", "tail"), [
    (True, True, False, (2, 3), struct.pack(">IIII", 1_700_000_999, 0, 300_000, 300_000)),  # too big: stop
    (False, False, True, (2, 2), struct.pack("<IIII", 1_700_000_999, 0, 40, 40) + bytes(24 - 16 + 7)),  # cut
], ids=["big-nano-2.3-too-big", "kuznetzov-2.2-truncated"])
def test_a_long_file_without_a_size_pattern_reads_as_libpcap(tmp_path: Path, big: bool, nano: bool,
                                                             kuznetzov: bool, version: tuple[int, int],
                                                             tail: bytes) -> None:
    """More than 100 000 records of random sizes: the walk gives up guessing and hands the rest of the
    file to the compiled loop with the file's byte order, precision, record header size, snapshot
    length and length rule; every record, and where it stops, is libpcap's."""
    magic = (0xA1B2CD34 if kuznetzov else 0xA1B23C4D if nano else 0xA1B2C3D4)
    recs = _patternless(115_000, 7, nano, version == (2, 3))
    if version == (2, 2):
        recs = [(s, f, b, a) for s, f, a, b in recs]  # 2.2 stores len first
    path, buf = _file(tmp_path, magic=magic, version=version, snaplen=50, linktype=1, big=big,
                      records=recs, hdrsize=24 if kuznetzov else 16, tail=tail)
    want = _libpcap(path)
    assert len(want[0]) == 115_000 and want[1]
    cut_at = 64 if kuznetzov else 50  # the snapshot length (+ 14 on Kuznetzov Ethernet)
    assert sum(c == cut_at for _, c, o, _ in want[0][-5_000:] if o > cut_at) > 100  # cut after the hand-over too
    got, stopped = _ours(buf)
    assert (got, stopped) == want
