"""VILLASnode binary samples: VILLASnode's own recorded lab capture, and samples laid out as
VILLASnode's msg_format.hpp / villas_binary.cpp define them (built here with struct)."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from hiltime.io import villas
from hiltime.io.capture import read_capture

REAL = next((p / "shared" / "corpus" / "real" for p in Path(__file__).resolve().parents[1:4]
             if (p / "shared" / "corpus" / "real" / "README.md").is_file()),
            Path(__file__).resolve().parents[1] / ".." / "shared" / "corpus" / "real")
LAB3 = REAL / "VILLASnode-lab3.pcap"


def sample(seq: int, sec: int, nsec: int, values: list[float], first: int = 0x20, source: int = 0) -> bytes:
    return struct.pack(f">BBHIII{len(values)}f", first, source, len(values), seq, sec, nsec, *values)


@pytest.mark.skipif(not LAB3.is_file(), reason=f"real corpus not found at {REAL}")
def test_lab3_capture_as_its_readme_says() -> None:
    cap = read_capture(LAB3)
    t = villas.decode_capture(cap)
    assert len(t) == 10 and t.bad_datagrams == 0 and t.garbage_bytes == 0
    assert t.sequence.tolist() == list(range(10)) and t.record.tolist() == list(range(10))
    assert (t.version == 2).all() and (t.type == 0).all() and (t.n_values == 1).all()
    delay_us = (cap.ts_ns[t.record] - t.origin_ns) / 1e3
    assert 15_000 < delay_us[0] < 17_000
    assert (delay_us[1:] > 110).all() and (delay_us[1:] < 206).all()
    # the bytes, read independently: payload bytes 8..15 are the big-endian sec/nsec
    p = cap.payload(int(t.record[3]))
    sec, nsec = struct.unpack(">II", p[8:16])
    assert int(t.origin_ns[3]) == sec * 10**9 + nsec


def test_several_samples_per_datagram_both_nibbles() -> None:
    a = sample(5, 100, 7, [1.5, -2.0])
    b = sample(6, 100, 9, [], first=0x02, source=3)
    c = sample(7, 101, 0, [3.25], first=0x24)  # type 1: start
    t = villas.decode_bytes(a + b + c)
    assert t.sequence.tolist() == [5, 6, 7] and t.n_values.tolist() == [2, 0, 1]
    assert t.type.tolist() == [0, 0, 1] and t.source_index.tolist() == [0, 3, 0]
    assert t.origin_ns.tolist() == [100 * 10**9 + 7, 100 * 10**9 + 9, 101 * 10**9]
    np.testing.assert_array_equal(t.values(0), np.array([1.5, -2.0], np.float32))
    assert t.values(2).tolist() == [3.25]


@pytest.mark.parametrize("bad", [
    sample(1, 1, 1, [1.0])[:-1],                # not a multiple of 4
    sample(1, 1, 1, [1.0]) + b"\x20\x00\x00",   # a cut header
    sample(1, 1, 1, [1.0, 2.0])[:-4],           # length says more values than sent
    b"\xfd" + sample(1, 1, 1, [1.0])[1:],       # not a version byte (a MAVLink v2 marker)
])
def test_datagrams_that_are_not_whole_samples_counted(bad: bytes) -> None:
    good = sample(9, 2, 3, [0.0])
    buf = np.frombuffer(good + bad, np.uint8)
    t = villas.decode(buf, [0, len(good)], [len(good), len(bad)])
    assert t.sequence.tolist() == [9] and t.bad_datagrams == 1 and t.garbage_bytes == len(bad)
    assert not villas.is_villas(bad)
