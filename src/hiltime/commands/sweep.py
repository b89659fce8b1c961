"""``hiltime sweep``: the latency model over a grid of parameters x replications, on Dask."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from ..argtypes import seed

HELP = """\
Run the latency model (thesis ch. 3) on every point of a parameter grid, each point
--replications times, as Dask tasks, and write into --out S:

  S/sweep.parquet  one row per point and replication: point, replication, seed, the
                   parameters (durations in s), T_r median and p99 (s), mean queuing
                   delays D_q1, D_q2 (s), drops and empty reads per 1,000 rounds
  S/sweep.html     heatmaps over two axes (--axes) and the spread across replications
  S/sweep.pdf      the same for print
  S/sweep.json     the grid, the base model and the seeds

The base model is the one `hiltime simulate RIG.toml` runs with its defaults, or a
model file (--model, e.g. from `hiltime fit`).  Grid: 'NAME=V1,V2,...; NAME=...' with
NAME one of controller_buffer, plant_buffer, sample_time, plant_sample_time,
controller_sample_time, drift_ppm, loss, loss_fwd, loss_rev, phase (durations take a
unit: 4.9ms; a bare number is seconds).  Replication r of every point uses seed
--seed + r (common random numbers), so any row can be reproduced alone.
"""


def register(sub: Any) -> None:
    p = sub.add_parser("sweep", help="run the latency model over a parameter grid on a Dask cluster",
                       description=HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("rig", nargs="?", metavar="RIG.toml", help="rig profile whose default model is the base")
    p.add_argument("--model", metavar="FILE", help="base model file (JSON, as `hiltime fit` writes it) instead of RIG.toml")
    p.add_argument("--grid", required=True, metavar="SPEC", help="e.g. 'controller_buffer=1,2,4; plant_sample_time=4.9ms,5ms; drift_ppm=-200,0,200'")
    p.add_argument("--replications", type=int, default=3, metavar="R", help="simulations per point (default: 3)")
    p.add_argument("--rounds", type=int, default=2000, metavar="N", help="rounds per simulation (default: 2000)")
    p.add_argument("--seed", type=seed, default=1, metavar="K", help="seed of replication 0; replication r uses K + r (default: 1)")
    p.add_argument("--axes", metavar="A,B", help="the two grid parameters of the heatmaps (default: the first two with several values)")
    p.add_argument("--out", required=True, metavar="S", help="output directory")
    p.add_argument("--scheduler", metavar="ADDRESS", help="use this running Dask scheduler instead of a local cluster")
    p.add_argument("--workers", type=int, metavar="N",
                   help="local cluster: worker processes (default: the core count); with --scheduler: wait for N workers")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar and no summary on stdout")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..api import sweep
    from .batch import progress_bar

    state: dict[str, Any] = {"bar": None}

    def progress(done: int, total: int, failed: int) -> None:
        if state["bar"] is None:
            state["bar"] = progress_bar(total, args.quiet, "sim") or False
        bar = state["bar"]
        if bar:
            bar.set_postfix_str(f"failed {failed}", refresh=False)
            bar.update(done - bar.n)
            if done == total:
                bar.refresh()  # the last state shown, whatever tqdm's redraw interval

    try:
        sw = sweep(args.rig, grid=args.grid, model=args.model, replications=args.replications, rounds=args.rounds,
                   seed=args.seed, axes=args.axes.split(",") if args.axes else None, out=args.out, force=args.force,
                   scheduler=args.scheduler, workers=args.workers, progress=progress)
    finally:
        if state["bar"]:
            state["bar"].close()
    if sw.interrupted:
        print(f"hiltime: interrupted: {len(sw.rows)} of {sw.total} simulations done, kept in {args.out}/sweep.parquet",
              file=sys.stderr)
        return 130
    if not args.quiet:
        df = sw.to_pandas()
        n_fail = int((df["status"] != "ok").sum())
        print(f"{len(df)} simulations ({len(df) // max(args.replications, 1)} points x {args.replications} replications, "
              f"{args.rounds} rounds): {len(df) - n_fail} ok, {n_fail} failed")
        for p in sw.written:
            print(f"wrote {p}")
    return 0
