"""``hiltime batch DIR... --out C``: analyze (and diagnose) many runs, each as a Dask task."""

from __future__ import annotations

import argparse
import sys
import warnings
from typing import Any

from ..argtypes import seed
from ..errors import HiltimeWarning

#: A campaign of hundreds of runs prints this many warnings on stderr; all are in campaign.json.
MAX_WARNINGS_SHOWN = 20

HELP = """\
Analyze many run directories (each as `hiltime analyze DIR` takes it; a directory
without captures stands for its subdirectories that have them), each as its own task
on a Dask cluster, and write the campaign into --out C:

  C/runs.parquet     one row per run: run, path, status (ok/error), error, rounds,
                     drift_ppm, offset_s, medians and p99s of delivery, round trip,
                     both queues and execution time (s), the six counts, warnings;
                     with --diagnose also gap_initial, gap_final, effects, unexplained
  C/runs/<run>.json  each run's JSON summary (and ledger), written as it arrives
  C/campaign.html    the campaign at a glance, with a sortable table
  C/campaign.pdf     the same for print
  C/campaign.json    what was asked, the failed runs and every warning

Without --scheduler a local cluster of --workers processes is started and stopped
by the command; with --scheduler tcp://host:8786 an existing cluster is used (the
run directories must be readable by its workers under the same paths).  A broken run
is a row with status 'error' and the campaign goes on.  Giving the same command again
skips the runs already done (resume after Ctrl-C or a lost cluster) unless --force;
failed runs are tried again.  Each run's summary is that of `hiltime analyze DIR --json
--no-validate --no-control` (with --diagnose, `--diagnose`: the ledger's words in its
'diagnosis'; the full ledger beside it); a run's warnings are in its row, in
C/campaign.json and on stderr.
"""


def register(sub: Any) -> None:
    p = sub.add_parser("batch", help="analyze (and diagnose) many runs on a Dask cluster",
                       description=HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dirs", nargs="+", metavar="DIR", help="run (capture) directories")
    p.add_argument("--out", required=True, metavar="C", help="campaign directory (created; an earlier campaign's is resumed)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="use this running Dask scheduler (e.g. tcp://host:8786) instead of a local cluster")
    p.add_argument("--workers", type=int, metavar="N",
                   help="local cluster: worker processes (default: the core count); with --scheduler: wait for N workers")
    p.add_argument("--diagnose", action="store_true", help="also diagnose each run from the thesis base model")
    p.add_argument("--seed", type=seed, default=1, metavar="K", help="seed of the diagnosis's simulations (default: 1)")
    p.add_argument("--force", action="store_true", help="run every run again and overwrite")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar and no summary on stdout")
    p.set_defaults(func=run)


def progress_bar(total: int, quiet: bool, unit: str) -> Any:
    """A tqdm bar on stderr when it is a terminal (None otherwise)."""
    if quiet or not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    return tqdm(total=total, file=sys.stderr, unit=unit, leave=False, dynamic_ncols=True)


def run(args: argparse.Namespace) -> int:
    from ..api import batch

    state: dict[str, Any] = {"bar": None, "failed": 0}

    def progress(r: Any, done: int, total: int) -> None:
        if state["bar"] is None:
            state["bar"] = progress_bar(total, args.quiet, "run")
            if state["bar"] is None:
                state["bar"] = False
        if r is None:
            return
        state["failed"] += r.status != "ok"
        bar = state["bar"]
        if bar:
            bar.set_postfix_str(f"failed {state['failed']}", refresh=False)
            bar.update(done - bar.n)
            bar.refresh()  # each run shown (runs are far apart next to tqdm's redraw interval)

    try:
        camp = batch(args.dirs, args.out, scheduler=args.scheduler, workers=args.workers, diagnose=args.diagnose,
                     seed=args.seed, force=args.force, progress=progress)
    finally:
        if state["bar"]:
            state["bar"].close()
    failed = camp.failed
    found = camp.warnings
    for w in found[:MAX_WARNINGS_SHOWN]:  # doubtful runs: on stderr too (the CLI prints them)
        warnings.warn(w, HiltimeWarning, stacklevel=1)
    if len(found) > MAX_WARNINGS_SHOWN:
        warnings.warn(f"... and {len(found) - MAX_WARNINGS_SHOWN} more warnings: see {camp.out / 'campaign.json'} "
                      "and the 'warnings' column of runs.parquet", HiltimeWarning, stacklevel=1)
    if camp.interrupted:
        print(f"hiltime: interrupted: {len(camp.results)} of {camp.total} runs done, kept in {camp.out / 'runs'}; "
              "give the same command again to finish", file=sys.stderr)
        return 130
    if not args.quiet:
        reused = f", {len(camp.reused)} already done" if camp.reused else ""
        print(f"{camp.total} runs: {camp.total - len(failed)} ok, {len(failed)} failed{reused}")
        for r in failed:
            print(f"  failed {r.name}: {r.error}")
        print(f"wrote {camp.out / 'runs.parquet'}, {camp.out / 'campaign.html'}, {camp.out / 'campaign.pdf'}")
    return 0
