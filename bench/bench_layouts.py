"""Benchmark: one model run written in the four payload layouts, each through `hiltime analyze`.

The same run (same seed and options: 2 % loss each way, delivery spikes past a period) is
written as round only, + seq, + consumed, and both; each pair goes through
`hiltime analyze --json --no-validate` in a fresh process.  Printed per layout: wall time
and peak RSS, their ratio to the full layout (replies joined by seq, against matched by
round and order), and whether every count the layout determines equals the simulation's
truth (README "Counts").

Usage: .venv/bin/python bench/bench_layouts.py [--rounds 120000] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT / "tests"))

from bench_analyze import HILTIME, run  # noqa: E402

LAYOUTS = ("round", "round+seq", "round+consumed", "round+seq+consumed")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rounds", type=int, default=120_000)
    ap.add_argument("--keep", help="keep the capture pairs in this directory")
    args = ap.parse_args()
    from test_layouts import Truth, rig_toml

    base = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="hiltime-layouts-"))
    base.mkdir(parents=True, exist_ok=True)
    sim = ["--rounds", str(args.rounds), "--seed", "2", "--drift-ppm=-150", "--loss", "0.02",
           "--spikes", "0.01:uniform:low=1ms,high=7ms", "--no-scope", "--force", "--quiet"]
    rows = []
    try:
        for lay in LAYOUTS:
            rig = base / f"{lay}.toml"
            rig.write_text(rig_toml(lay))
            d = base / lay
            run([*HILTIME, "simulate", str(rig), *sim, "--out", str(d)])
            out = d / "summary.json"
            wall, rss = run([*HILTIME, "analyze", str(d), "--no-validate", "--json", str(out), "--force", "--quiet"])
            s = json.loads(out.read_text())
            want = Truth(d).counts()
            exact = all(v == want[k] for k, v in s["counts"].items() if k not in s["layout"]["unknown"])
            rows.append((lay, wall, rss, exact, sum(v is None for v in s["counts"].values())))
    finally:
        if not args.keep:
            shutil.rmtree(base, ignore_errors=True)
    full = rows[-1]
    print(f"{args.rounds} rounds, analyze --json --no-validate (fresh process)")
    print(f"{'layout':20s}{'wall s':>9s}{'peak MB':>9s}{'x full':>8s}{'RSS x':>7s}  counts")
    for lay, wall, rss, exact, unknown in rows:
        print(f"{lay:20s}{wall:9.2f}{rss:9.0f}{wall / full[1]:8.2f}{rss / full[2]:7.2f}  "
              f"{'exact' if exact else 'WRONG'} ({unknown} unknown)")
    return 0 if all(r[3] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
