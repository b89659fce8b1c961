"""Benchmark: scope CSV reading, hiltime's reader vs pandas.read_csv, in the same run.

Usage::

    .venv/bin/python bench/bench_scope.py                     # 2 s at 2 MS/s: 4,000,000 rows
    .venv/bin/python bench/bench_scope.py --rows 1000000 --format tektronix
    .venv/bin/python bench/bench_scope.py --file X.csv --format saleae2-analog

The file is an analog export of a GPIO pulse train (27 µs every 5 ms, 3.3 V,
noise, ringing, glitches; :mod:`hiltime.synth.scope_analog`) in the layout of
``--format``.  Each reader runs in a fresh subprocess, ``--repeat`` times
(best wall time kept); peak memory is the process's peak RSS (``VmHWM``, reset
through ``/proc/self/clear_refs`` after the imports) over its RSS at that point:

* ``hiltime``: :func:`hiltime.io.scope.read_scope` -> int64 ns times (exact) and float64 volts;
* ``hiltime+pulses``: the same plus :func:`extract_pulses` (levels, Schmitt trigger, glitches);
* ``pandas``: ``pandas.read_csv`` of the same rows (C engine, header rows skipped, two float64
  columns; times as float seconds, which lose nanoseconds past ~10^6 s·ns);
* ``pandas+pyarrow``: ``read_csv(engine="pyarrow")`` when pyarrow is installed.

Printed: rows/s, MB/s, peak MB above baseline and the ratios hiltime / pandas.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_SKIP = {"saleae2-analog": 1, "saleae1-analog": 1, "keysight": 2, "rigol": 2, "picoscope": 3, "siglent": 7,
         "tektronix": 11, "tektronix-tds": 0, "sigrok": 5}

_CHILD = r"""
import json, sys, time
mode, path, fmt, skip = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
import numpy as np
if mode.startswith("hiltime"):
    from hiltime.io.scope import extract_pulses, read_scope
else:
    import pandas as pd
def status(key):
    for line in open("/proc/self/status"):
        if line.startswith(key + ":"):
            return int(line.split()[1])  # kB
try:
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")  # reset the peak RSS (VmHWM) to the current RSS: measure this work only
except OSError:
    pass
base = status("VmRSS")
t0 = time.perf_counter()
extra = {}
if mode.startswith("hiltime"):
    tr = read_scope(path)
    t, v = next(iter(tr.analog.values()))
    n = int(t.size)
    if mode == "hiltime+pulses":
        p = extract_pulses(tr)
        extra = {"pulses": len(p), "median_width_ns": float(np.median(p.width_ns)) if len(p) else None}
else:
    kw = {"engine": "pyarrow"} if mode == "pandas+pyarrow" else {}
    cols = [3, 4] if fmt == "tektronix-tds" else [0, 1]
    df = pd.read_csv(path, skiprows=skip, header=None, usecols=cols, **kw)
    n = len(df)
took = time.perf_counter() - t0
peak = status("VmHWM")
print(json.dumps({"rows": n, "seconds": took, "peak_mb": (peak - base) / 1024, **extra}))
"""


def make_file(rows: int, fmt: str, tmp: Path) -> Path:
    from hiltime.synth.scope_analog import analog_export, analog_gpio, pulse_train

    interval = 500  # 2 MS/s
    span = rows * interval
    s, e = pulse_train(5_000_000, 27_000, max(1, span // 5_000_000 - 1), first_ns=1_000_000, jitter_ns=1000)
    path = tmp / f"bench_{fmt}_{rows}.csv"
    with open(path, "wb") as f:
        step = 500_000  # write in slices: the writer formats rows in Python
        for k0 in range(0, rows, step):
            n = min(step, rows - k0)
            t, v = analog_gpio(s, e, interval_ns=interval, n=n, t0_ns=k0 * interval, noise_v=0.03, ring=0.2,
                               glitches=5, quantum_v=0.013, seed=k0)
            data = analog_export(fmt, t, v)
            if k0 and _SKIP[fmt]:  # only the first slice carries the header rows
                data = data.split(b"\n", _SKIP[fmt])[-1]
            f.write(data)
    return path


def run_child(mode: str, path: Path, fmt: str) -> dict[str, float]:
    r = subprocess.run([sys.executable, "-c", _CHILD, mode, str(path), fmt, str(_SKIP[fmt])],
                       capture_output=True, text=True, cwd=ROOT)
    if r.returncode != 0:
        return {"error": r.stderr.strip().splitlines()[-1] if r.stderr.strip() else f"exit {r.returncode}"}  # type: ignore[dict-item]
    return json.loads(r.stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rows", type=int, default=4_000_000)
    ap.add_argument("--format", default="saleae2-analog", choices=sorted(_SKIP))
    ap.add_argument("--file", type=Path, help="an existing analog CSV of --format (not written)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as td:
        if args.file:
            path = args.file
        else:
            t0 = time.perf_counter()
            path = make_file(args.rows, args.format, Path(td))
            print(f"wrote {path.name}: {path.stat().st_size / 1e6:.1f} MB in {time.perf_counter() - t0:.1f} s")
        size_mb = path.stat().st_size / 1e6
        modes = ["hiltime", "hiltime+pulses", "pandas"]
        try:
            import pyarrow  # noqa: F401

            modes.append("pandas+pyarrow")
        except ImportError:
            pass
        res: dict[str, dict[str, float]] = {}
        for mode in modes:
            runs = [run_child(mode, path, args.format) for _ in range(max(1, args.repeat))]
            ok = [r for r in runs if "error" not in r]
            if not ok:
                print(f"{mode:>16}: {runs[0]['error']}")
                continue
            best = min(ok, key=lambda r: r["seconds"])
            best["peak_mb"] = max(r["peak_mb"] for r in ok)
            res[mode] = best
            extra = f", {int(best['pulses'])} pulses, median {best['median_width_ns'] / 1e3:.2f} us" if "pulses" in best else ""
            print(f"{mode:>16}: {best['rows']:,} rows in {best['seconds']:.3f} s = {best['rows'] / best['seconds'] / 1e6:.2f} M rows/s, "
                  f"{size_mb / best['seconds']:.0f} MB/s, peak +{best['peak_mb']:.0f} MB (file {size_mb:.0f} MB){extra}")
        if "hiltime" in res and "pandas" in res:
            h, p = res["hiltime"], res["pandas"]
            print(f"ratio hiltime / pandas.read_csv: time {h['seconds'] / p['seconds']:.2f}x, peak memory {h['peak_mb'] / max(p['peak_mb'], 1e-9):.2f}x")
        if "hiltime" in res and "pandas+pyarrow" in res:
            h, p = res["hiltime"], res["pandas+pyarrow"]
            print(f"ratio hiltime / pandas(pyarrow):  time {h['seconds'] / p['seconds']:.2f}x, peak memory {h['peak_mb'] / max(p['peak_mb'], 1e-9):.2f}x")


if __name__ == "__main__":
    main()
