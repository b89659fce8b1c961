"""The fuzz step's own parts (tests/fuzz_inputs.py): mutations are reproducible from the seed, and
the checks catch what they must (a crash, a traceback, memory beyond the bound)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

import fuzz_inputs as fz  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def test_mutations_are_reproducible_and_change_the_file() -> None:
    data = (ROOT / "captures/sim-slow/plant.pcap").read_bytes()[:20_000]
    a = fz.mutate(data, False, np.random.default_rng([7, 3]))
    b = fz.mutate(data, False, np.random.default_rng([7, 3]))
    assert a == b and a[0] != data


def test_huge_length_hits_a_record_header() -> None:
    data = bytearray((ROOT / "captures/sim-slow/plant.pcap").read_bytes()[:20_000])
    what = fz.huge_length(data, np.random.default_rng(1))
    assert what.startswith("pcap record at") and "0x" in what


def test_checks_catch_crash_traceback_and_memory() -> None:
    ok = fz.run([sys.executable, "-c", "import sys; print('hiltime: error: x: bad', file=sys.stderr); sys.exit(2)"])
    assert fz.problems(ok, 1000.0) == []
    crash = fz.run([sys.executable, "-c", "raise ValueError('boom')"])
    assert {"exit 1", "traceback"} <= set(fz.problems(crash, 1000.0))
    hog = fz.run([sys.executable, "-c", "b = bytearray(300 * 2**20); b[::4096] = b'x' * len(b[::4096])"])
    assert hog.rss_mb >= 300  # measured from the kernel, of the child itself
    assert any("peak RSS" in p for p in fz.problems(hog, 200.0))


def test_a_loop_that_never_ends_is_stopped_by_the_cpu_limit(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(fz, "LIMIT_CPU_S", 1)
    spin = fz.run([sys.executable, "-c", "while True: pass"])
    assert spin.code == -24 and any("CPU limit" in p for p in fz.problems(spin, 1000.0))
