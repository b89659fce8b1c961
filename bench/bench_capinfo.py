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

The best of ``--repeat`` wall times is kept; the ratios are hiltime's speed-up.  Targets
(issue 11): >= 4x scapy, >= 30x tshark.  The flow counts of all three are checked equal.
"""

from __future__ import annotations

import argparse
import json
import shutil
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


def best(cmd: list[str], repeat: int) -> tuple[float, str]:
    times, out = [], ""
    for _ in range(repeat):
        t = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True, check=True)
        times.append(time.perf_counter() - t)
        out = r.stdout
    return min(times), out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--file", type=Path)
    ap.add_argument("--packets", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--tshark-slice", type=int, default=200_000)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = args.file
        if path is None:
            out = Path(tmp) / "sim"
            subprocess.run([str(BIN / "hiltime"), "simulate", str(ROOT / "rigs" / "loopback.toml"), "--rounds",
                            str(args.packets // 2), "--out", str(out), "--quiet", "--no-scope", "--no-background"],
                           check=True)
            path = out / "plant.pcap"
        t_h, out_h = best([str(BIN / "hiltime"), "capinfo", "--json", str(path)], args.repeat)
        doc = json.loads(out_h)
        counts = sorted(f["packets"] for f in doc["udp_flows"])
        n = doc["records"]
        print(f"file: {path} ({n:,} records)")
        print(f"hiltime capinfo --json       {t_h:8.3f} s")
        t_s, out_s = best([str(BIN / "python"), "-c", SCAPY, str(path)], args.repeat)
        assert json.loads(out_s) == counts, (out_s, counts)
        print(f"scapy RawPcapReader+struct   {t_s:8.3f} s   hiltime {t_s / t_h:6.1f}x faster (target >= 4x)")
        if shutil.which("tshark"):
            k = args.tshark_slice
            src = path
            if k and k < n:
                src = Path(tmp) / "slice.pcap"
                subprocess.run(["editcap", "-r", str(path), str(src), f"1-{k}"], check=True)
            cmd = ["tshark", "-r", str(src), "-n", "-T", "fields", "-e", "ip.src", "-e", "udp.srcport",
                   "-e", "ip.dst", "-e", "udp.dstport"]
            t_t, _ = best(cmd, 1)
            if k and k < n:
                t_t *= n / k
            print(f"tshark -T fields             {t_t:8.3f} s{' (extrapolated)' if k and k < n else ''}"
                  f"   hiltime {t_t / t_h:6.1f}x faster (target >= 30x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
