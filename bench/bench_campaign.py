"""Benchmark: `hiltime batch` on Dask — 16 runs on 1 against 2 local workers, and Dask's overhead
per run against a plain loop of `analyze` calls, in the same run.

The 16 runs are the four bundled rig-echo captures, four times each (directories of symbolic
links: distinct runs, no copies).  Each configuration runs on a warm cluster (every worker has
imported hiltime and analyzed one run, so numba's cache is loaded), and the cluster's start and
stop are timed apart.  The plain loop runs in this process, warmed the same way.  On a machine of
C cores the 1 -> 2 worker ratio cannot exceed min(2, C); on a shared machine it is lower.

Usage: .venv/bin/python bench/bench_campaign.py [--runs 16] [--repeat 3]
"""

from __future__ import annotations

import argparse
import logging
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from hiltime.analysis import analyze, find_capture_dir  # noqa: E402
from hiltime.campaign import process_run, run_batch  # noqa: E402

SOURCES = ["rig-echo-fast", "rig-echo-slow", "rig-echo-matched", "rig-echo-impaired"]


def make_runs(tmp: Path, n: int) -> list[str]:
    out = []
    for i in range(n):
        src = ROOT / "captures" / SOURCES[i % len(SOURCES)]
        d = tmp / "in" / f"run-{i:02d}"
        d.mkdir(parents=True)
        for f in src.iterdir():
            (d / f.name).symlink_to(f)
        out.append(str(d))
    return out


def plain_loop(runs: list[str]) -> float:
    t0 = time.perf_counter()
    for r in runs:
        f = find_capture_dir(r)
        analyze(f["plant"], f["controller"], f["rig"], f["scope"]).summary()
    return time.perf_counter() - t0


def process_loop(runs: list[str]) -> float:
    t0 = time.perf_counter()
    for r in runs:
        assert process_run(r).status == "ok"
    return time.perf_counter() - t0


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def on_dask(runs: list[str], workers: int, tmp: Path, repeat: int) -> tuple[float, float, float]:
    """(best campaign seconds on a warm cluster, cluster start + stop seconds, worker peak RSS MB)."""
    from distributed import Client, LocalCluster

    t0 = time.perf_counter()
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                           silence_logs=logging.ERROR)
    client = Client(cluster)
    started = time.perf_counter() - t0
    try:
        client.run(process_run, runs[0])  # warm every worker: imports, numba cache
        times = []
        for k in range(repeat):
            t = time.perf_counter()
            camp = run_batch(runs, tmp / f"c{workers}-{k}", client=client, reports=False)
            times.append(time.perf_counter() - t)
            assert len(camp.results) == len(runs) and not camp.failed
        rss = max(client.run(_peak_rss_mb).values())
    finally:
        t = time.perf_counter()
        client.close()
        cluster.close()
        started += time.perf_counter() - t
    return min(times), started, rss


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=16)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        runs = make_runs(tmp, args.runs)
        process_run(runs[0])  # warm this process too
        plain = min(plain_loop(runs) for _ in range(args.repeat))
        proc = min(process_loop(runs) for _ in range(args.repeat))
        rss_plain = _peak_rss_mb()
        one, start1, rss1 = on_dask(runs, 1, tmp, args.repeat)
        two, start2, rss2 = on_dask(runs, 2, tmp, args.repeat)
    n = args.runs
    cores = len(os.sched_getaffinity(0))
    print(f"{n} runs ({', '.join(SOURCES)} x {n // len(SOURCES)}), {cores} cores, best of {args.repeat}")
    print(f"  plain loop of analyze()        {plain:7.2f} s  {plain / n * 1e3:7.1f} ms/run")
    print(f"  plain loop of process_run()    {proc:7.2f} s  {proc / n * 1e3:7.1f} ms/run  (+ row, quantiles, warnings)")
    print(f"  batch on 1 Dask worker         {one:7.2f} s  {one / n * 1e3:7.1f} ms/run  (cluster start+stop {start1:.1f} s)")
    print(f"  batch on 2 Dask workers        {two:7.2f} s  {two / n * 1e3:7.1f} ms/run  (cluster start+stop {start2:.1f} s)")
    print(f"  ratio 1 worker / 2 workers     {one / two:7.2f}  (cannot exceed {min(2, cores)} here)")
    print(f"  Dask overhead per run          {(one - plain) / n * 1e3:7.1f} ms against the plain analyze loop, "
          f"{(one - proc) / n * 1e3:.1f} ms against the process_run loop")
    print(f"  peak RSS: this process {rss_plain:.0f} MB (all runs in turn), worker max {max(rss1, rss2):.0f} MB")


if __name__ == "__main__":
    main()
