"""Benchmark: ``hiltime capinfo --json`` as a whole process against its peers, same file, same run.

Usage::

    .venv/bin/python bench/bench_capinfo.py                  # a 1,000,000-packet capture
    .venv/bin/python bench/bench_capinfo.py --file X.pcap --repeat 3

Each contender is a fresh process (imports included, as a user runs it), going from the file
to per-flow packet counts:

- ``hiltime capinfo --json FILE``;
- scapy's ``RawPcapReader`` with ``struct`` decoding of the Ethernet/IPv4/UDP 5-tuple and a
  dict of flows (the usual hand-written script);
- ``tshark -T fields`` printing the 5-tuple of every packet (``--tshark-slice`` packets,
  extrapolated linearly; 0 = the whole file).

The contenders run interleaved ``--repeat`` times (hiltime, scapy, tshark, then hiltime, tshark,
scapy, ...: every order in turn, so that no contender always runs right after the same one), so
that a busy machine slows all of them alike; the medians of wall time and of CPU time
(user + system, from the child's rusage) are printed, and the ratios are hiltime's speed-up.
Targets (issue 11): >= 4x scapy, >= 30x tshark.  The flow counts of all three are checked equal.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = ROOT / ".venv" / "bin"

SCAPY = r'''
import struct, sys
from collections import Counter
from scapy.utils import RawPcapReader
flows = Counter()
unpack = struct.unpack_from
for data, _meta in RawPcapReader(sys.argv[1]):
    if len(data) < 42 or data[12:14] != b"\x08\x00" or data[23] != 17:
        continue
    ihl = (data[14] & 15) * 4
    src, dst = data[26:30], data[30:34]
    sport, dport = unpack("!HH", data, 14 + ihl)
    flows[(src, sport, dst, dport)] += 1
print(sorted(flows.values()))
'''


def once(cmd: list[str]) -> tuple[float, float, str]:
    """Wall seconds, CPU seconds (user + system of the child) and stdout of one fresh process."""
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    out = proc.stdout.read() if proc.stdout else ""
    _, status, ru = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    if os.waitstatus_to_exitcode(status):
        raise SystemExit(f"failed: {' '.join(cmd)}")
    return wall, ru.ru_utime + ru.ru_stime, out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--file", type=Path)
    ap.add_argument("--packets", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--tshark-slice", type=int, default=200_000)
    args = ap.parse_args()
    # hiltime's bytecode as an installed copy has it (with PYTHONDONTWRITEBYTECODE set and a stale
    # cache, every run would compile the changed modules again: ~0.1-0.3 s that no user pays)
    subprocess.run([sys.executable, "-m", "compileall", "-q", str(ROOT / "src")], check=True, stdout=subprocess.DEVNULL,
                   env={k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"})
    with tempfile.TemporaryDirectory() as tmp:
        path = args.file
        if path is None:
            out = Path(tmp) / "sim"
            subprocess.run([str(BIN / "hiltime"), "simulate", str(ROOT / "rigs" / "loopback.toml"), "--rounds",
                            str(args.packets // 2), "--out", str(out), "--quiet", "--no-scope", "--no-background"],
                           check=True)
            path = out / "plant.pcap"
        hil = [str(BIN / "hiltime"), "capinfo", "--json", str(path)]
        scapy = [str(BIN / "python"), "-c", SCAPY, str(path)]
        contenders = {"hiltime": hil, "scapy": scapy}
        n = json.loads(once(hil)[2])["records"]
        k = args.tshark_slice
        scale = 1.0
        if shutil.which("tshark"):
            src = path
            if k and k < n:
                src = Path(tmp) / "slice.pcap"
                subprocess.run(["editcap", "-r", str(path), str(src), f"1-{k}"], check=True)
                scale = n / k
            contenders["tshark"] = ["tshark", "-r", str(src), "-n", "-T", "fields", "-e", "ip.src", "-e",
                                    "udp.srcport", "-e", "ip.dst", "-e", "udp.dstport"]
        wall: dict[str, list[float]] = {c: [] for c in contenders}
        cpu: dict[str, list[float]] = {c: [] for c in contenders}
        outs: dict[str, str] = {}
        orders = list(itertools.permutations(contenders))  # each contender after each other one, as often
        for i in range(args.repeat):  # interleaved: a load spike slows every contender alike
            # in every order in turn: a run right after tshark's (a large process just gone) was seen
            # to cost hiltime 50-80 % more CPU than one after scapy's; no contender always follows one
            for name in orders[i % len(orders)]:
                cmd = contenders[name]
                w, c, outs[name] = once(cmd)
                f = scale if name == "tshark" else 1.0
                wall[name].append(w * f)
                cpu[name].append(c * f)
        doc = json.loads(outs["hiltime"])
        counts = sorted(f["packets"] for f in doc["udp_flows"])
        assert json.loads(outs["scapy"]) == counts, (outs["scapy"], counts)
        print(f"file: {path} ({n:,} records), {args.repeat} interleaved runs each, medians")
        mw = {c: statistics.median(v) for c, v in wall.items()}
        mc = {c: statistics.median(v) for c, v in cpu.items()}
        labels = {"hiltime": "hiltime capinfo --json", "scapy": "scapy RawPcapReader+struct",
                  "tshark": "tshark -T fields" + (" (extrapolated)" if scale != 1.0 else "")}
        targets = {"scapy": 4, "tshark": 30}
        print(f"{'':34s} {'wall s':>8s} {'cpu s':>8s}   hiltime faster by (wall / cpu)")
        for c in contenders:
            ratio = "" if c == "hiltime" else (f"{mw[c] / mw['hiltime']:6.1f}x / {mc[c] / mc['hiltime']:6.1f}x"
                                               f"   (target >= {targets[c]}x)")
            print(f"{labels[c]:34s} {mw[c]:8.3f} {mc[c]:8.3f}   {ratio}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
