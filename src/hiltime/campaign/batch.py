"""``hiltime batch``: many run directories, each analyzed (and diagnosed) as its own Dask task.

The campaign directory ``C`` holds

- ``campaign.json``   what was asked (runs, options, hiltime version): marks ``C`` as a campaign
- ``runs/<run>.json`` each run's result as it arrives (:meth:`RunResult.to_dict`)
- ``runs.parquet``    one row per run (:data:`hiltime.campaign.runs.COLUMNS`)
- ``campaign.html``, ``campaign.pdf``  the campaign at a glance (:mod:`hiltime.campaign.report`)

Every file is written atomically.  A run whose ``runs/<run>.json`` says it is done (same
directory, same options) is not run again unless ``force``: a campaign interrupted by
Ctrl-C, a crash or a lost cluster is finished by giving the same command again.

Examples
--------
>>> c = run_batch(["captures/sim-fast", "captures/sim-slow"], "campaign", workers=2)   # doctest: +SKIP
>>> c.to_pandas()[["run", "status", "drift_ppm"]]                                       # doctest: +SKIP
"""

from __future__ import annotations

import json
import re
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd

from .. import __version__
from ..errors import OutputError, ParameterError
from ..inputs import CAPTURE_NAMES
from ..outdir import remove_stale_temps
from ._files import check_target, write_atomic, write_text_atomic
from .cluster import check_workers, dask_client, default_workers
from .columns import COLUMNS, COUNTS, DIAGNOSE_COLUMNS
from .runs import RunResult, empty_row, process_run

if TYPE_CHECKING:
    from distributed import Client

MARKER = "campaign.json"
#: A run is given this many extra tries when the task itself fails (not counting worker losses,
#: which the scheduler reschedules on its own).
RETRIES = 2

#: ``progress(result, done, total)``; called once with ``result=None`` before the first run.
Progress = Callable[[RunResult | None, int, int], Any]


@dataclass
class Campaign:
    """The result of :func:`run_batch`.

    Attributes
    ----------
    out : Path
        The campaign directory.
    results : list of RunResult
        One per run, in the order given (fewer if ``interrupted``).
    reused : list of str
        Runs already done in ``out`` by an earlier invocation, not run again.
    interrupted : bool
        Ctrl-C stopped the campaign; the runs done so far are kept.
    total : int
        The number of runs asked for.
    """

    out: Path
    results: list[RunResult]
    reused: list[str] = field(default_factory=list)
    interrupted: bool = False
    total: int = 0
    diagnose: bool = False

    @property
    def failed(self) -> list[RunResult]:
        return [r for r in self.results if r.status != "ok"]

    @property
    def warnings(self) -> list[str]:
        """Every run's warnings, as ``"<run>: <warning>"`` (also in ``campaign.json``)."""
        return [f"{r.name}: {w}" for r in self.results for w in r.warnings]

    def to_pandas(self) -> pd.DataFrame:
        """One row per run: :data:`~hiltime.campaign.runs.COLUMNS` (and the diagnosis columns)."""
        return runs_frame(self.results, self.diagnose)


def runs_frame(results: Sequence[RunResult], diagnose: bool) -> pd.DataFrame:
    """The ``runs.parquet`` table of ``results`` (nullable dtypes: unknown is null, not NaN)."""
    cols = list(COLUMNS) + (list(DIAGNOSE_COLUMNS) if diagnose else [])
    data = {c: [r.row.get(c) for r in results] for c in cols}
    df = pd.DataFrame(data, columns=cols)
    ints = {"rounds", "clock_steps", *COUNTS}
    for c in cols:
        if c in ints:
            df[c] = df[c].astype("Int64")
        elif c in ("run", "path", "status", "error", "effects"):
            df[c] = df[c].astype("string")
        elif c == "unexplained":
            df[c] = df[c].astype("boolean")
        elif c != "warnings":
            df[c] = df[c].astype("Float64")
    return df


# ------------------------------------------------------------------------------ the runs
def _has_captures(d: Path) -> bool:
    return any((d / n).exists() for n in CAPTURE_NAMES)


def expand_runs(dirs: Sequence[str | Path]) -> list[Path]:
    """The run directories: each DIR, or, for a DIR without captures whose subdirectories
    have them, those subdirectories (sorted); the same directory only once."""
    out: list[Path] = []
    seen: set[Path] = set()
    for d in dirs:
        p = Path(d)
        found = [p]
        if p.is_dir() and not _has_captures(p):
            subs = sorted(s for s in p.iterdir() if s.is_dir() and _has_captures(s))
            if subs:
                found = subs
        for f in found:
            key = f.resolve()
            if key not in seen:
                seen.add(key)
                out.append(f)
    return out


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("._") or "run"


def run_names(paths: Sequence[Path]) -> list[str]:
    """Unique file-safe names: the directory's name, with as many parent names as it takes
    to tell two runs apart (``a/run1``, ``b/run1`` -> ``a_run1``, ``b_run1``).

    Examples
    --------
    >>> from pathlib import Path
    >>> run_names([Path("/x/a/run1"), Path("/x/b/run1"), Path("/x/run2")])
    ['a_run1', 'b_run1', 'run2']
    """
    parts = [Path(p).resolve().parts for p in paths]
    depth = [1] * len(parts)
    while True:
        names = [_safe("_".join(pt[-k:])) for pt, k in zip(parts, depth, strict=True)]
        seen: dict[str, list[int]] = {}
        for i, n in enumerate(names):
            seen.setdefault(n, []).append(i)
        clash = [i for idx in seen.values() if len(idx) > 1 for i in idx]
        if not clash:
            return names
        grew = False
        for i in clash:
            if depth[i] < len(parts[i]):
                depth[i] += 1
                grew = True
        if not grew:  # only if sanitizing made different paths equal: number them
            return [n if len(seen[n]) == 1 else f"{n}-{seen[n].index(i) + 1}" for i, n in enumerate(names)]


# ------------------------------------------------------------------------------ the directory
def prepare_campaign_dir(out: str | Path, force: bool) -> Path:
    """Create ``out`` (and ``out/runs``), or accept it as an earlier campaign's directory.

    A directory that exists, is not empty and has no ``campaign.json`` is refused: it is not
    a campaign and its files are not ours to overwrite.
    """
    c = Path(out)
    if c.is_symlink() and not force:
        raise OutputError(f"{c}: is a symbolic link; refusing to write through it (use --force)")
    if c.exists() and not c.is_dir():
        raise OutputError(f"{c}: exists and is not a directory")
    if c.is_dir() and not (c / MARKER).exists() and any(c.iterdir()):
        raise OutputError(f"{c}: exists and is not a hiltime campaign directory (no {MARKER}); give a new or empty directory")
    try:
        (c / "runs").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{c}: cannot create directory: {exc.strerror or exc}") from None
    if (c / "runs").is_symlink() and not force:
        raise OutputError(f"{c / 'runs'}: is a symbolic link; refusing to write through it (use --force)")
    for d in (c, c / "runs"):  # what a campaign killed with SIGKILL left half-written
        remove_stale_temps(d)
    return c


def _previous(c: Path, name: str, path: str, diagnose: bool, seed: int) -> RunResult | None:
    f = c / "runs" / f"{name}.json"
    if not f.is_file() or f.is_symlink():
        return None
    try:
        r = RunResult.from_dict(json.loads(f.read_text(encoding="utf-8")))
    except (ValueError, KeyError, TypeError, OSError):
        return None  # damaged (e.g. by hand): run it again
    if r.status != "ok" or r.path != path or (diagnose and (not r.diagnose or r.seed != seed)):
        return None
    if not diagnose and r.diagnose:  # done with more than asked: keep the ledger in the JSON, not the row
        for k in DIAGNOSE_COLUMNS:
            r.row.pop(k, None)
        r.diagnose = False
    return r


def write_run(c: Path, r: RunResult, force: bool = False) -> Path:
    """Write ``c/runs/<run>.json`` atomically."""
    text = json.dumps(r.to_dict(), indent=2, default=str) + "\n"
    return write_text_atomic(c / "runs" / f"{r.name}.json", text, force)


# ------------------------------------------------------------------------------ the campaign
def run_batch(
    dirs: Sequence[str | Path],
    out: str | Path,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    diagnose: bool = False,
    seed: int = 1,
    force: bool = False,
    reports: bool = True,
    progress: Progress | None = None,
    client: Client | None = None,
) -> Campaign:
    """Analyze (and diagnose) every run directory as a Dask task; write the campaign into ``out``.

    Parameters
    ----------
    dirs
        Run directories (see :func:`expand_runs`).
    out
        The campaign directory (created; an earlier campaign's is resumed).
    scheduler, workers
        See :func:`hiltime.campaign.cluster.dask_client`; ignored when ``client`` is given.
    diagnose, seed
        Also diagnose each run (:func:`hiltime.fitting.diagnose`, simulations with ``seed``).
    force
        Run every run again and overwrite.
    reports
        Write ``campaign.html`` and ``campaign.pdf`` besides ``runs.parquet``.
    progress
        Called as ``progress(result, done, total)`` after each run (and once with ``None`` at the start).
    client
        An open :class:`distributed.Client` to use instead of opening one.

    Returns
    -------
    Campaign
    """

    check_workers(workers)
    paths = expand_runs(dirs)
    if not paths:
        raise ParameterError("no run directory given")
    names = run_names(paths)
    c = prepare_campaign_dir(out, force)
    for n in ("runs.parquet", "campaign.html", "campaign.pdf", MARKER, *(f"runs/{n}.json" for n in names)):
        check_target(c / n, force)  # refuse before doing the work
    abs_paths = [str(p.resolve()) for p in paths]
    meta = {"hiltime": __version__, "created": datetime.now(UTC).isoformat(timespec="seconds"),
            "diagnose": diagnose, "seed": seed, "runs": [{"run": n, "path": p} for n, p in zip(names, abs_paths, strict=True)]}
    write_text_atomic(c / MARKER, json.dumps(meta, indent=2) + "\n", force)

    results: dict[str, RunResult] = {}
    if not force:
        for n, p in zip(names, abs_paths, strict=True):
            prev = _previous(c, n, p, diagnose, seed)
            if prev is not None:
                results[n] = prev
    reused = list(results)
    todo = [(n, p) for n, p in zip(names, abs_paths, strict=True) if n not in results]
    total = len(names)
    done = len(results)
    if progress is not None:
        progress(None, done, total)  # the campaign starts (the cluster may take a few seconds)
        for n in reused:
            progress(results[n], done, total)
    interrupted = False
    if todo:
        try:
            if client is not None:
                _run_tasks(client, todo, diagnose, seed, c, force, results, progress, total)
            else:
                # a local cluster: no more workers than runs; an existing one: wait for --workers
                size = workers if scheduler else min(workers or default_workers(), len(todo))
                with dask_client(scheduler, size) as cl:
                    _run_tasks(cl, todo, diagnose, seed, c, force, results, progress, total)
        except KeyboardInterrupt:
            interrupted = True
    ordered = [results[n] for n in names if n in results]
    camp = Campaign(out=c, results=ordered, reused=reused, interrupted=interrupted, total=total, diagnose=diagnose)
    df = camp.to_pandas()
    write_atomic(c / "runs.parquet", lambda t: df.to_parquet(t, index=False), force=True)
    meta.update(finished=datetime.now(UTC).isoformat(timespec="seconds"), interrupted=interrupted,
                done=len(ordered), failed=[{"run": r.name, "error": r.error} for r in camp.failed],
                warnings=camp.warnings)
    write_text_atomic(c / MARKER, json.dumps(meta, indent=2) + "\n", force=True)
    if reports and not interrupted:
        from .report import write_campaign_reports

        write_campaign_reports(camp, c / "campaign.html", c / "campaign.pdf")
    return camp


def _run_tasks(client: Client, todo: list[tuple[str, str]], diagnose: bool, seed: int, c: Path, force: bool,
               results: dict[str, RunResult], progress: Progress | None, total: int) -> None:
    from distributed import as_completed

    tag = uuid.uuid4().hex[:8]
    futures = {}
    for n, p in todo:
        fut = client.submit(process_run, p, n, diagnose, seed, key=f"hiltime-run-{n}-{tag}", pure=False, retries=RETRIES)
        futures[fut] = (n, p)
    try:
        for fut in as_completed(list(futures)):
            n, p = futures[fut]
            try:
                r = fut.result()
            except Exception as exc:  # noqa: BLE001 - the task itself failed on every try (e.g. workers killed)
                error = f"task failed on the cluster: {type(exc).__name__}: " + " ".join(str(exc).split())
                row = empty_row(n, p, diagnose)
                row.update(status="error", error=error)
                r = RunResult(name=n, path=p, status="error", error=error, row=row, diagnose=diagnose, seed=seed)
            fut.release()
            # its file first: a Ctrl-C inside the write must not leave the run in the table
            # without its runs/<run>.json (seen: night-04 in runs.parquet, its JSON never replaced)
            write_run(c, r, force=True)
            results[n] = r
            if progress is not None:
                progress(r, len(results), total)
    except BaseException:
        client.cancel(list(futures), force=True)
        raise
