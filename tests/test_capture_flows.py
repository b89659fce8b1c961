"""UDP flow grouping: the hashing path agrees with the exact sorting path, and with a plain dict."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from hiltime.io.capture.table import _group_flows, _group_flows_exact, ip_to_bytes16

ADDRS = ["127.0.0.1", "10.0.0.1", "192.168.7.2", "::1", "fe80::1", "2001:db8::ff"]

rows = st.lists(st.tuples(st.sampled_from(ADDRS), st.integers(0, 65535),
                          st.sampled_from(ADDRS), st.integers(0, 65535)), min_size=1, max_size=200)


def _arrays(r: list[tuple[str, int, str, int]]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    src = np.array([ip_to_bytes16(x[0]) for x in r], dtype="S16")
    dst = np.array([ip_to_bytes16(x[2]) for x in r], dtype="S16")
    return src, np.array([x[1] for x in r], np.int32), dst, np.array([x[3] for x in r], np.int32)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(0, 7), min_size=1, max_size=300), rows)
def test_hash_grouping_equals_exact_and_a_dict(picks: list[int], pool: list[tuple[str, int, str, int]]) -> None:
    r = [pool[p % len(pool)] for p in picks]  # repeated rows make real groups
    arrays = _arrays(r)
    codes, first = _group_flows(*arrays)
    codes_x, first_x = _group_flows_exact(*arrays)
    assert np.array_equal(codes, codes_x) and np.array_equal(first, first_x)
    seen: dict[tuple[str, int, str, int], int] = {}
    expect = [seen.setdefault(row, len(seen)) for row in r]  # numbered by first appearance
    assert codes.tolist() == expect
    assert first.tolist() == [r.index(k) for k in seen]
