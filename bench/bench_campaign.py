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
from typing import Any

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


def _cpu() -> float:
    """CPU seconds of this process, its threads included (less sensitive to a busy machine than wall time)."""
    return time.process_time()


def plain_loop(runs: list[str]) -> tuple[float, float]:
    t0, c0 = time.perf_counter(), _cpu()
    for r in runs:
        f = find_capture_dir(r)
        _ = analyze(f["plant"], f["controller"], f["rig"], f["scope"]).summary
    return time.perf_counter() - t0, _cpu() - c0


def process_loop(runs: list[str]) -> tuple[float, float]:
    t0, c0 = time.perf_counter(), _cpu()
    for r in runs:
        assert process_run(r).status == "ok"
    return time.perf_counter() - t0, _cpu() - c0


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def start_cluster(workers: int) -> tuple[Any, Any, float]:
    from distributed import Client, LocalCluster

    t0 = time.perf_counter()
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                           silence_logs=logging.ERROR)
    client = Client(cluster)
    return cluster, client, time.perf_counter() - t0


def on_dask(client: Any, runs: list[str], out: Path) -> tuple[float, float]:
    """Wall seconds, and CPU seconds of this process (client and scheduler) plus every worker."""
    w0 = sum(client.run(_cpu).values())
    t, c0 = time.perf_counter(), _cpu()
    camp = run_batch(runs, out, client=client, reports=False)
    dt, dc = time.perf_counter() - t, _cpu() - c0
    assert len(camp.results) == len(runs) and not camp.failed
    return dt, dc + sum(client.run(_cpu).values()) - w0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=16)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        runs = make_runs(tmp, args.runs)
        process_run(runs[0])  # warm this process: imports, numba cache
        clusters = {n: start_cluster(n) for n in (1, 2)}
        for _, client, _ in clusters.values():
            client.run(process_run, runs[0])  # warm every worker the same way
        times: dict[str, list[tuple[float, float]]] = {"plain": [], "process": [], "1": [], "2": []}
        # interleaved, so that a colleague's load on the machine hits every configuration alike
        for k in range(args.repeat):
            times["plain"].append(plain_loop(runs))
            times["1"].append(on_dask(clusters[1][1], runs, tmp / f"c1-{k}"))
            times["process"].append(process_loop(runs))
            times["2"].append(on_dask(clusters[2][1], runs, tmp / f"c2-{k}"))
        rss_plain = _peak_rss_mb()
        rss_workers = max(max(cl.run(_peak_rss_mb).values()) for _, cl, _ in clusters.values())
        stop = {}
        for n, (cluster, client, _) in clusters.items():
            t = time.perf_counter()
            client.close()
            cluster.close()
            stop[n] = time.perf_counter() - t
    n = args.runs
    best = {k: min(v) for k, v in times.items()}  # the best wall time, with its CPU time
    (plain, plain_c), (proc, proc_c), (one, one_c), (two, two_c) = (best[k] for k in ("plain", "process", "1", "2"))
    cores = len(os.sched_getaffinity(0))
    print(f"{n} runs ({', '.join(SOURCES)} x {n // len(SOURCES)}), {cores} cores, best of {args.repeat} "
          f"interleaved; load average {load0:.1f} at start, {os.getloadavg()[0]:.1f} at end")
    print(f"  {'':30s} {'wall s':>8s} {'ms/run':>8s} {'CPU s':>8s} {'CPU ms/run':>10s}")
    for label, (w, c) in (("plain loop of analyze()", (plain, plain_c)), ("plain loop of process_run()", (proc, proc_c)),
                          ("batch on 1 Dask worker", (one, one_c)), ("batch on 2 Dask workers", (two, two_c))):
        print(f"  {label:30s} {w:8.2f} {w / n * 1e3:8.1f} {c:8.2f} {c / n * 1e3:10.1f}")
    for k in (1, 2):
        print(f"  cluster of {k}: start {clusters[k][2]:.1f} s, stop {stop[k]:.1f} s (not included above)")
    print(f"  ratio 1 worker / 2 workers (wall)  {one / two:5.2f}  (cannot exceed {min(2, cores)} here)")
    print(f"  Dask overhead per run: wall {(one - plain) / n * 1e3:+.1f} ms, CPU {(one_c - plain_c) / n * 1e3:+.1f} ms "
          f"against the plain analyze loop (CPU {(one_c - proc_c) / n * 1e3:+.1f} ms against the process_run loop)")
    print(f"  peak RSS: this process {rss_plain:.0f} MB (every run in turn), a worker at most {rss_workers:.0f} MB")

if __name__ == "__main__":
    main()
