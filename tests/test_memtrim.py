"""``hiltime.memtrim``: numpy's huge-page advice off inside ``small_pages`` and as it was after."""

from __future__ import annotations

from pathlib import Path

import pytest

from hiltime import memtrim
from hiltime.io.capture import read_capture


@pytest.mark.parametrize("before", [True, False])
def test_small_pages_switches_the_advice_off_and_back(before: bool) -> None:
    setter = memtrim._hugepage_setter()
    if setter is None:
        pytest.skip("this numpy has no huge-page switch")
    old = setter(before)
    try:
        with memtrim.small_pages():
            assert setter(False) is False  # off inside (the call returns the setting it replaces)
        assert setter(before) is before  # as it was after
        with pytest.raises(KeyError), memtrim.small_pages():
            raise KeyError("x")
        assert setter(before) is before  # also after an error inside
    finally:
        setter(old)


def test_reading_a_capture_leaves_the_advice_as_it_was() -> None:
    setter = memtrim._hugepage_setter()
    if setter is None:
        pytest.skip("this numpy has no huge-page switch")
    old = setter(True)
    try:
        cap = read_capture(Path(__file__).resolve().parents[1] / "captures" / "sim-slow" / "plant.pcap")
        assert cap.ts_ns.size > 0
        assert setter(True) is True
    finally:
        setter(old)


def test_trim_answers() -> None:
    assert memtrim.trim() in (True, False)
