"""Benchmark: a one-hour capture pair (720,000 rounds, ~2.9 million packets) through `hiltime analyze`.

The peer, in the same run: a minimal script that walks both pcap files with ``struct``, keeps
the plant's datagrams (round counter) on each side, matches the rounds and fits the clock drift
by ordinary least squares -- a fraction of what ``analyze`` does, the usual hand-written start.
The two run interleaved ``--repeat`` times in fresh processes (imports and numba cache loads
included, as a user sees them); medians of wall time, CPU time (user + system) and peak RSS
from the kernel's rusage.  Targets (issue 11 §5): analyze --json >= 2x faster than the peer,
peak memory <= 600 MB.  ``--report`` also times the full HTML+PDF report once.

The pair has a scope CSV (``hiltime simulate`` writes one), which ``analyze`` reads and aligns
(execution times) and the peer does not: ``--no-scope`` runs ``analyze --no-scope`` as well, so
that both are measured (interleaved with the same peer runs).

Usage: .venv/bin/python bench/bench_analyze.py [--rounds 720000] [--repeat 3] [--keep DIR] [--report] [--no-scope]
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
HILTIME = [sys.executable, "-m", "hiltime.cli"]


PEER = r'''
import struct, sys
import numpy as np

def sends(path, sport, dport):
    """{round: first timestamp (ns)} of the UDP datagrams sport -> dport (round: u32 LE at payload 0)."""
    data = open(path, "rb").read()
    scale = 1 if data[:4] == b"\x4d\x3c\xb2\xa1" else 1000
    unpack = struct.unpack_from
    out = {}
    pos, end = 24, len(data)
    while pos + 16 <= end:
        sec, frac, cl, _ = unpack("<IIII", data, pos)
        p = pos + 16
        if cl >= 46 and data[p + 12] == 8 and data[p + 13] == 0 and data[p + 23] == 17:
            u = p + 14 + (data[p + 14] & 15) * 4
            if unpack("!HH", data, u) == (sport, dport):
                out.setdefault(unpack("<I", data, u + 8)[0], sec * 1_000_000_000 + frac * scale)
        pos = p + cl
    return out

sent = sends(sys.argv[1], 25000, 25001)
recv = sends(sys.argv[2], 25000, 25001)
common = sorted(sent.keys() & recv.keys())
t = np.array([sent[r] for r in common], np.int64)
d = np.array([recv[r] for r in common], np.int64) - t
x = (t - t[0]) / 1e9
slope = np.polyfit(x, (d - d[0]) / 1e9, 1)[0]
print(len(common), slope * 1e6)
'''


def run(cmd: list[str]) -> tuple[float, float, float, str]:
    """Wall seconds, CPU seconds (user + system), peak RSS (MB) and stdout of one child process (wait4)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, text=True)
    out = proc.stdout.read() if proc.stdout else ""
    _, status, usage = os.wait4(proc.pid, 0)
    dt = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode:
        raise SystemExit(f"failed ({proc.returncode}): {' '.join(cmd)}")
    return dt, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024.0, out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rounds", type=int, default=720_000)
    ap.add_argument("--keep", help="keep the capture pair in this directory (reused when it is there)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--report", action="store_true", help="also time the full HTML+PDF report once")
    ap.add_argument("--no-scope", action="store_true",
                    help="also time analyze --no-scope (the peer reads no scope either)")
    args = ap.parse_args()
    # hiltime's bytecode as an installed copy has it (with PYTHONDONTWRITEBYTECODE set and a stale
    # cache, every run would compile the changed modules again: ~0.1-0.3 s that no user pays)
    subprocess.run([sys.executable, "-m", "compileall", "-q", str(ROOT / "src")], check=True, stdout=subprocess.DEVNULL,
                   env={k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"})
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="hiltime-bench-"))
    pair = work / "pair"
    try:
        if not (pair / "plant.pcap").exists():
            t0 = time.perf_counter()
            subprocess.run(
                [*HILTIME, "simulate", "rigs/loopback.toml", "--rounds", str(args.rounds), "--drift-ppm", "35",
                 "--seed", "7", "--out", str(pair), "--force", "--quiet"],
                check=True, cwd=ROOT,
            )
            print(f"simulate: {args.rounds} rounds, {time.perf_counter() - t0:.1f} s")
        size = sum(f.stat().st_size for f in pair.glob("*.pcap")) / 1e6
        print(f"captures {size:.0f} MB")
        # warm the numba cache once so the timed runs measure the analyzer, not the compiler
        subprocess.run([*HILTIME, "analyze", str(pair), "--json", str(work / "warm.json"), "--force", "--quiet"],
                       check=True, cwd=ROOT)
        contenders = {
            "hiltime analyze --json": [*HILTIME, "analyze", str(pair), "--json", str(work / "s.json"), "--force", "--quiet"],
            "struct loop: match rounds + OLS drift": [sys.executable, "-c", PEER, str(pair / "plant.pcap"),
                                                      str(pair / "controller.pcap")],
        }
        if args.no_scope:
            contenders["hiltime analyze --json --no-scope"] = [
                *HILTIME, "analyze", str(pair), "--json", str(work / "s-noscope.json"), "--no-scope", "--force", "--quiet"]
        res: dict[str, list[tuple[float, float, float, str]]] = {c: [] for c in contenders}
        orders = list(itertools.permutations(contenders))  # each contender after each other one, as often
        for i in range(args.repeat):  # interleaved: a load spike slows both alike
            for name in orders[i % len(orders)]:  # every order in turn
                res[name].append(run(contenders[name]))
        peer_drift = float(res["struct loop: match rounds + OLS drift"][-1][3].split()[1])
        ours = json.loads((work / "s.json").read_text())["clock"]
        print(f"drift: hiltime {ours['drift_ppm']:+.3f} ppm (OLS {ours.get('drift_ppm_ols')}), "
              f"struct loop OLS {peer_drift:+.3f} ppm (simulated: +35)")
        print(f"{args.repeat} interleaved runs each, medians      wall s    cpu s   peak RSS MB")
        med = {c: [statistics.median(r[i] for r in v) for i in range(3)] for c, v in res.items()}
        for c, (w, cpu, mb) in med.items():
            print(f"{c:40s} {w:8.2f} {cpu:8.2f} {mb:10.0f}")
        (pw, pc, _) = med["struct loop: match rounds + OLS drift"]
        for c, (hw, hc, hm) in med.items():
            if c.startswith("hiltime"):
                print(f"{c} faster than the struct loop: {pw / hw:.2f}x wall, {pc / hc:.2f}x cpu (target >= 2x); "
                      f"peak RSS {hm:.0f} MB (target <= 600)")
        if args.report:
            full, _, full_mb, _ = run([*HILTIME, "analyze", str(pair), "--json", str(work / "s.json"), "--html",
                                       str(work / "r.html"), "--pdf", str(work / "r.pdf"), "--force", "--quiet"])
            print(f"analyze -> JSON+HTML+PDF:   {full:6.2f} s   peak RSS {full_mb:7.0f} MB")
            print(f"html {os.path.getsize(work / 'r.html') / 1e6:.1f} MB, pdf {os.path.getsize(work / 'r.pdf') / 1e6:.1f} MB")
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
