"""One run of a campaign: analyze a capture directory (and diagnose it) into a small summary.

:func:`process_run` is what a Dask worker executes for each run directory.  It calls
the public API (:func:`hiltime.analyze`, with ``diagnose=True`` for the ledger), never
the CLI, keeps the run's data on the worker and returns only a
:class:`RunResult` of plain values (the row of ``runs.parquet``, the JSON summary and the
ledger), a few kB.  A broken run is a result with ``status == "error"`` and the one-line
message, never an exception: the campaign goes on.

Examples
--------
>>> r = process_run("captures/sim-fast")                        # doctest: +SKIP
>>> r.status, r.row["rounds"]                                   # doctest: +SKIP
('ok', 12000)
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import HiltimeError, HiltimeWarning, InputFileError
from ..inputs import resolve
from .columns import COLUMNS, COUNTS, DIAGNOSE_COLUMNS, QUANTILES, QUANTITIES

if TYPE_CHECKING:
    from ..analysis import Analysis

@dataclass
class RunResult:
    """What travels back from a worker for one run.

    Attributes
    ----------
    name, path : str
        The run's name (unique in the campaign) and its directory (absolute).
    status : str
        ``"ok"`` or ``"error"``.
    error : str
        The one-line message of a failed run, ``""`` when ok.
    row : dict
        The run's row of ``runs.parquet`` (:data:`COLUMNS`; times in seconds, unknown = None).
    summary : dict or None
        The analysis's JSON summary (as ``hiltime analyze --json`` writes it), with ``warnings``.
    ledger : dict or None
        With ``diagnose``: the ledger (as ``hiltime diagnose --json`` writes it).
    """

    name: str
    path: str
    status: str
    error: str
    row: dict[str, Any]
    summary: dict[str, Any] | None = None
    ledger: dict[str, Any] | None = None
    diagnose: bool = False
    seed: int = 1
    warnings: list[str] = field(default_factory=list)
    #: Per quantity (``T_d``, ``T_r``, ``D_q1``, ``D_q2``, ``T_e``): :data:`QUANTILES` in seconds
    #: (None when not measurable), for the campaign's box plots.
    quantiles: dict[str, list[float] | None] = field(default_factory=dict)
    #: Wall time of the task on its worker (not in the table: it differs from run to run).
    elapsed_s: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """The document written to ``C/runs/<run>.json``."""
        return {"run": self.name, "path": self.path, "status": self.status, "error": self.error,
                "diagnose": self.diagnose, "seed": self.seed, "warnings": list(self.warnings),
                "elapsed_s": self.elapsed_s, "quantiles": self.quantiles,
                "row": self.row, "summary": self.summary, "ledger": self.ledger}

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> RunResult:
        return cls(name=str(doc["run"]), path=str(doc["path"]), status=str(doc["status"]), error=str(doc["error"]),
                   row=dict(doc["row"]), summary=doc.get("summary"), ledger=doc.get("ledger"),
                   diagnose=bool(doc.get("diagnose", False)), seed=int(doc.get("seed", 1)),
                   warnings=[str(w) for w in doc.get("warnings", [])],
                   quantiles=dict(doc.get("quantiles") or {}), elapsed_s=float(doc.get("elapsed_s", 0.0)))


def empty_row(name: str, path: str, diagnose: bool) -> dict[str, Any]:
    row: dict[str, Any] = dict.fromkeys(COLUMNS)
    row.update(run=name, path=path, status="ok", error="", warnings=[])
    if diagnose:
        row.update(dict.fromkeys(DIAGNOSE_COLUMNS))
    return row


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    if isinstance(exc, HiltimeError):
        return text
    # not a user error: say what it was, still in one line
    return f"internal error: {type(exc).__name__}: {text}" if text else f"internal error: {type(exc).__name__}"


def _quantiles(values: Any) -> list[float] | None:
    v = np.asarray(values)
    v = v[v != -1]  # the analyzer's "unknown"
    if v.size == 0:
        return None
    return [float(x) / 1e9 for x in np.percentile(v, QUANTILES)]


def _fill_analysis(row: dict[str, Any], a: Analysis, summary: dict[str, Any]) -> dict[str, list[float] | None]:
    c = a.timeline.cols
    clock = summary["clock"]
    row.update(rounds=int(summary["rounds"]), sample_time_s=summary["sample_time_s"],
               drift_ppm=clock["drift_ppm"], offset_s=clock["offset_s"],
               clock_steps=len(clock["steps"]) if a.clock is not None else None)
    ex = a.exec_ns if a.exec_ns is not None else np.empty(0, np.int64)
    for prefix, col in QUANTITIES:
        v = np.asarray(c[col] if col is not None else ex)
        v = v[v != -1]  # the analyzer's "unknown", left out as its own statistics leave it out
        row[f"{prefix}_median_s"] = float(np.median(v)) / 1e9 if v.size else None
        row[f"{prefix}_p99_s"] = float(np.percentile(v, 99.0)) / 1e9 if v.size else None
    for k in COUNTS:
        v = summary["counts"].get(k)
        row[k] = None if v is None else int(v)
    return {q: _quantiles(c[q] if q != "T_e" else ex) for q in ("T_d", "T_r", "D_q1", "D_q2", "T_e")}


def process_run(path: str | Path, name: str | None = None, diagnose: bool = False, seed: int = 1) -> RunResult:
    """Analyze (and with ``diagnose`` diagnose) one capture directory; never raises for bad input.

    Parameters
    ----------
    path
        A capture directory as ``hiltime analyze DIR`` takes it.
    name
        The run's name in the campaign (default: the directory's name).
    diagnose
        Also run :func:`hiltime.fitting.diagnose` from the thesis base model.
    seed
        Seed of the diagnosis's model simulations.

    Returns
    -------
    RunResult
        ``status`` ``"ok"`` with the row, summary (and ledger), or ``"error"`` with the message.

    Examples
    --------
    >>> process_run("captures/sim-fast").row["drift_ppm"]     # doctest: +SKIP
    250.0...
    """
    from .. import analyze  # the public API (what a user calls; the CLI's analyze is thin over it)

    p = Path(path)
    name = name or p.name
    row = empty_row(name, str(p), diagnose)
    summary: dict[str, Any] | None = None
    ledger: dict[str, Any] | None = None
    status, error = "ok", ""
    quantiles: dict[str, list[float] | None] = {}
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", HiltimeWarning)
        try:
            if not p.exists():
                raise InputFileError(f"{p}: no such directory")
            f = resolve([p])
            missing = [r for r, c in (("plant", f.plant), ("controller", f.controller)) if c is None]
            if diagnose and missing:  # the analysis stands; the diagnosis is unknown, and says why
                warnings.warn(f"{p}: diagnosis needs both captures (plant and controller); the "
                              f"{' and '.join(missing)} capture is missing", HiltimeWarning, stacklevel=1)
            a = analyze(p, validate=False, control=False, diagnose=diagnose and not missing, seed=seed)
            summary = a.summary
            quantiles = _fill_analysis(row, a, summary)
            if a.diagnosis is not None:
                led = a.diagnosis
                ledger = led.to_dict()
                row.update(gap_initial=float(led.gap_initial), gap_final=float(led.gap_final),
                           effects=", ".join(led.named), unexplained=bool(led.unexplained))
        except Exception as exc:  # noqa: BLE001 - a broken run is a row, the campaign goes on
            status, error = "error", _one_line(exc)
    found = [str(w.message) for w in caught if issubclass(w.category, HiltimeWarning)]
    if summary is not None:
        found = list(summary.get("warnings", [])) + found
    warn = list(dict.fromkeys(found))  # each once, in order
    if summary is not None:
        summary["warnings"] = warn
    row.update(status=status, error=error, warnings=warn)
    return RunResult(name=name, path=str(p), status=status, error=error, row=row, summary=summary,
                     ledger=ledger, diagnose=diagnose, seed=seed, warnings=warn, quantiles=quantiles,
                     elapsed_s=round(time.perf_counter() - t0, 3))
