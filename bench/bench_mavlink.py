"""Benchmark: MAVLink field decoding, hiltime's frame table + fields() against pymavlink's parser.

A PX4 HIL exchange as UDP datagrams, one frame each, in one buffer: per tick HIL_SENSOR and
HIL_ACTUATOR_CONTROLS (MAVLink v2, as pymavlink packs them, trailing zeros truncated), every
tenth tick a TIMESYNC, every hundredth a HEARTBEAT.  Timed, in the same run:

* hiltime: ``mavlink.decode`` (every frame: header, CRC with CRC_EXTRA) then ``fields`` for
  HIL_SENSOR.time_usec, HIL_ACTUATOR_CONTROLS.time_usec/flags and TIMESYNC.tc1/ts1;
* pymavlink: its parser (``parse_buffer``, robust parsing) on each datagram and the same
  fields read from the message objects, on a slice of the datagrams (it is far slower).

Both are CPU time of this process (``time.process_time``, best of ``--repeat``); the machine
is shared, so wall time is noisy and is printed only beside it.  The values of the slice
are compared between the two readers (they must be equal).

Usage: .venv/bin/python bench/bench_mavlink.py [--frames 2000000] [--ref-frames 40000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from pymavlink.dialects.v20 import common as mav2  # noqa: E402

from hiltime.io import mavlink  # noqa: E402
from mavlink_ref import build, hil_messages  # noqa: E402

WANT = {"HIL_SENSOR": ["time_usec"], "HIL_ACTUATOR_CONTROLS": ["time_usec", "flags"],
        "TIMESYNC": ["tc1", "ts1"]}


def datagrams(ticks: int) -> list[bytes]:
    out = []
    for i in range(ticks):
        sens, _, _, act, ts, hb = hil_messages(i)
        out.append(build(sens, seq=len(out) % 256))
        out.append(build(act, seq=i % 256, sysid=1, compid=1))
        if i % 10 == 0:
            out.append(build(ts, seq=len(out) % 256))
        if i % 100 == 0:
            out.append(build(hb, seq=len(out) % 256))
    return out


def hiltime_read(buf: np.ndarray, starts: np.ndarray, lengths: np.ndarray) -> dict[str, dict[str, np.ndarray]]:
    t = mavlink.decode(buf, starts, lengths)
    return {m: mavlink.fields(t, m, f).values for m, f in WANT.items()}


def pymavlink_read(parts: list[bytes]) -> dict[str, dict[str, list[int]]]:
    out: dict[str, dict[str, list[int]]] = {m: {f: [] for f in fs} for m, fs in WANT.items()}
    for p in parts:
        parser = mav2.MAVLink(None)
        parser.robust_parsing = True
        for msg in parser.parse_buffer(p) or []:
            name = msg.get_type()
            if name in out:
                for f in WANT[name]:
                    out[name][f].append(getattr(msg, f))
    return out


def best(fn, repeat: int) -> tuple[float, float, object]:  # type: ignore[no-untyped-def]
    cpu, wall, res = float("inf"), float("inf"), None
    for _ in range(repeat):
        c0, w0 = time.process_time(), time.perf_counter()
        res = fn()
        cpu, wall = min(cpu, time.process_time() - c0), min(wall, time.perf_counter() - w0)
    return cpu, wall, res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=2_000_000, help="frames decoded by hiltime")
    ap.add_argument("--ref-frames", type=int, default=40_000, help="frames decoded by pymavlink")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    base = datagrams(10_000)  # ~20k distinct frames, tiled to the size asked
    reps = max(1, -(-args.frames // len(base)))
    parts = (base * reps)[: args.frames]
    lengths = np.array([len(p) for p in parts], np.int64)
    starts = (np.cumsum(lengths) - lengths).astype(np.int64)
    buf = np.frombuffer(b"".join(parts), np.uint8)
    hiltime_read(buf[: starts[10]], starts[:10], lengths[:10])  # compile (cached) outside the timing

    h_cpu, h_wall, _ = best(lambda: hiltime_read(buf, starts, lengths), args.repeat)
    ref_n = min(args.ref_frames, len(parts))
    p_cpu, p_wall, ref = best(lambda: pymavlink_read(parts[:ref_n]), 1)
    mine = hiltime_read(buf, starts[:ref_n], lengths[:ref_n])
    same = all(np.array_equal(mine[m][f], np.asarray(ref[m][f], dtype=mine[m][f].dtype))  # type: ignore[index]
               for m, fs in WANT.items() for f in fs)
    n = len(parts)
    h_rate, p_rate = n / h_cpu, ref_n / p_cpu
    print(f"{n} frames ({buf.size / 1e6:.1f} MB, one per datagram); fields: "
          + ", ".join(f"{m}.{'/'.join(f)}" for m, f in WANT.items()))
    print(f"{'reader':12s}{'frames':>10s}{'CPU s':>9s}{'wall s':>9s}{'frames/s (CPU)':>17s}")
    print(f"{'hiltime':12s}{n:>10d}{h_cpu:>9.3f}{h_wall:>9.3f}{h_rate:>17,.0f}")
    print(f"{'pymavlink':12s}{ref_n:>10d}{p_cpu:>9.3f}{p_wall:>9.3f}{p_rate:>17,.0f}")
    print(f"hiltime / pymavlink: {h_rate / p_rate:.0f}x (CPU time, same run); target >= 2,000,000 frames/s: "
          f"{'met' if h_rate >= 2e6 else 'NOT met'}; values of the first {ref_n} frames equal: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
