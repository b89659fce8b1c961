"""The numpy pcap walk (guess, verify) equals the compiled sequential walk on any record sizes and damage;
the numpy decoder's plain Ethernet/IPv4/UDP fast path equals the compiled decoder byte for byte."""

from __future__ import annotations

import struct

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from hiltime.io.capture import walk
from hiltime.io.capture.pcap import _compiled_walk
from test_capture_decode import V4, run
from test_capture_frames import eth

PLAIN = eth(0x0800, V4)  # Ethernet, IPv4 without options, UDP: the decoder's fast path


def _pcap(sizes: list[int], hdrsize: int = 16, big: bool = False, seed: int = 0) -> np.ndarray:
    """A pcap body (after a 24-byte file header) with records of these caplens (origlen = caplen + 3)."""
    rng = np.random.default_rng(seed)
    o = ">" if big else "<"
    parts = [bytes(24)]
    for i, n in enumerate(sizes):
        head = struct.pack(f"{o}IiII", 1_700_000_000 + i, int(rng.integers(-5, 1_000_000)), n, n + 3)
        parts.append(head + bytes(hdrsize - 16) + rng.integers(0, 256, n, dtype=np.uint8).tobytes())
    return np.frombuffer(b"".join(parts), dtype=np.uint8).copy()


def _same(buf: np.ndarray, hdrsize: int, big: bool, snapshot: int, lengths_mode: int) -> None:
    args = (buf, 24, big, hdrsize, True, snapshot, 262144, lengths_mode)
    want = _compiled_walk(*args)
    for fallback in (None, lambda pos: _compiled_walk(buf, pos, *args[2:])):
        got = walk.walk_pcap(*args, fallback=fallback)
        assert got[:6] == want[:6]
        for a, b in zip(got[6:], want[6:], strict=True):
            assert np.array_equal(a, b)


sizes = st.one_of(
    # a repeating pattern with rare breaks (a rig's datagrams), long enough to grow the guesses
    st.tuples(st.lists(st.integers(0, 120), min_size=1, max_size=5), st.integers(1, 3000),
              st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 120)), max_size=6)).map(
        lambda t: _broken(t[0], t[1], t[2])),
    st.lists(st.integers(0, 200), max_size=400),  # no pattern at all
)


def _broken(pattern: list[int], n: int, breaks: list[tuple[int, int]]) -> list[int]:
    out = (pattern * (n // len(pattern) + 1))[:n]
    for where, size in breaks:
        out[where % n] = size
    return out


@settings(max_examples=120, deadline=None)
@given(sizes, st.sampled_from([16, 24]), st.booleans(), st.sampled_from([0, 1, 2]),
       st.sampled_from([262144, 64]), st.one_of(st.none(), st.integers(1, 200)),
       st.one_of(st.none(), st.tuples(st.integers(0, 10**6), st.integers(262145, 2**32 - 1))))
def test_walk_equals_compiled_walk(rec_sizes, hdrsize, big, lengths_mode, snapshot, cut, absurd) -> None:
    buf = _pcap(rec_sizes, hdrsize, big)
    if absurd is not None and rec_sizes:  # a caplen libpcap refuses: the walk stops at that record
        i = absurd[0] % len(rec_sizes)
        pos = 24 + sum(hdrsize + s for s in rec_sizes[:i])
        buf[pos + 8 : pos + 16] = np.frombuffer(struct.pack(">II" if big else "<II", absurd[1], absurd[1]), np.uint8)
    if cut is not None:  # the file ends inside a record header or its data
        buf = buf[: max(24, buf.size - cut)].copy()
    _same(buf, hdrsize, big, snapshot, lengths_mode)


def test_walk_of_a_long_steady_file_keeps_guessing() -> None:
    """Two sizes alternating, with a few reordered pairs: no fallback needed, every record right."""
    sizes_ = [90, 82] * 20_000
    for i in (777, 5_001, 30_000):
        sizes_[i], sizes_[i + 1] = sizes_[i + 1], sizes_[i]
    buf = _pcap(sizes_)

    def refuse(pos: int) -> walk.WalkResult:
        raise AssertionError(f"fell back to the compiled walk at {pos}")

    got = walk.walk_pcap(buf, 24, False, 16, True, 262144, 262144, 0, fallback=refuse)
    want = _compiled_walk(buf, 24, False, 16, True, 262144, 262144, 0)
    assert got[:6] == want[:6] and all(np.array_equal(a, b) for a, b in zip(got[6:], want[6:], strict=True))


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.integers(12, len(PLAIN) - 1), st.integers(0, 255)), max_size=3),
       st.integers(0, len(PLAIN)), st.integers(1, 30))
def test_fast_path_agrees_with_compiled_decoder(edits, cut, copies) -> None:
    """Plain UDP frames with one to three header bytes changed or cut short, among unchanged ones."""
    odd = bytearray(PLAIN)
    for pos, val in edits:
        odd[pos] = val
    frames = [(1, PLAIN)] * copies + [(1, bytes(odd[:cut] if cut < 42 else odd))] + [(1, PLAIN)] * 2
    a, na, _ = run(frames, "numba")
    b, nb, _ = run(frames, "numpy")
    for name in a.__dataclass_fields__:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert na == nb
