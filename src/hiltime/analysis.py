"""The analyzer: from a capture pair (and a scope CSV) to every timing quantity of thesis ch. 3–4.

>>> from hiltime.analysis import analyze                       # doctest: +SKIP
>>> a = analyze("captures/sim-slow/plant.pcap", "captures/sim-slow/controller.pcap",
...             rig="captures/sim-slow/rig.toml", scope="captures/sim-slow/scope.csv")
>>> a.summary["clock"]["drift_ppm"]                             # doctest: +SKIP
-40.0
>>> df = a.rounds                                              # one row per plant round

The later stages (the control prediction, the model fit and its validation) and the
report are in :mod:`hiltime.pipeline`; :func:`hiltime.analyze` runs them all.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from html import escape
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypedDict

import numpy as np
import numpy.typing as npt

from . import checks, intsets, memtrim
from .errors import AnalysisError, InputFileError, ParameterError
from .inputs import (
    CAPTURE_NAMES as CAPTURE_NAMES,  # re-exported: where they were before hiltime.inputs
)
from .inputs import find_capture_dir as find_capture_dir
from .outdir import Outputs, atomic_write_text
from .rig import RigProfile, load_rig
from .schema import FATES, SUMMARY_STATS
from .timeline.layout import layout_of
from .timeline.outliers import round_range, set_aside_outliers
from .timeline.rounds import (
    Replies,
    Timeline,
    align_epoch,
    build_timeline,
    check_counters,
    join_replies,
)
from .timeline.select import Direction, select_direction, wrap_bits
from .timeline.write import write_rounds
from .units import ns_to_s
from .warnlog import collect_warnings

if TYPE_CHECKING:  # types only: these modules need the analyzer, not the other way round
    import pandas as pd  # loads in ~0.3 s and ~100 MB: only for the tables, not for --json

    from .clock import ClockFit
    from .fitting.diagnose import Ledger
    from .fitting.validate import Validation
    from .io.capture import CaptureTable
    from .io.scope import Alignment
    from .quad.predict import ControlPrediction
    from .timeline.protocol import ProtocolFindings  # MAVLink/VILLAS: numba, pymavlink (~0.7 s)

I64 = npt.NDArray[np.int64]
Progress = Callable[[str], object]


class ScopeOptions(TypedDict, total=False):
    """How :func:`analyze` reads the scope CSV (see :func:`hiltime.io.scope.extract_pulses`)."""

    scope_format: str | None
    scope_semantics: str
    scope_channel: str | None
    scope_threshold: float | None
    scope_hysteresis: float | None
    scope_min_glitch_ns: int | None


class _PulseOptions(TypedDict):
    """:func:`hiltime.io.scope.extract_pulses`' detection options (None: from the signal)."""

    threshold: float | None
    hysteresis: float | None
    min_glitch_ns: int | None



@dataclass
class Analysis:
    """Everything ``hiltime analyze`` measured, as a result object.

    Attributes
    ----------
    rig : RigProfile
    timeline : Timeline
        The per-round columns (int64 ns, -1 = unknown) and counts.
    clock : ClockFit or None
        The controller clock's offset, drift and steps (None: not estimable).
    alignment : Alignment or None
        The scope's timebase against the controller's captured replies.
    exec_ns : ndarray or None
        Every execution time the scope measured (int64 ns).
    sources : dict
        Role (``plant``, ``controller``, ``rig``, ``scope``) -> file.
    control : ControlPrediction or None
        The control performance predicted from the latency (a quadcopter run's trajectory;
        :func:`hiltime.pipeline.predict`).
    validation : Validation or None
        The latency model fitted to these captures and validated against them
        (:func:`hiltime.pipeline.validate`).
    diagnosis : Ledger or None
        When asked for (``diagnose=True``): the effects the base model misses, named one by one
        (:func:`hiltime.pipeline.diagnose`); the summary's ``diagnosis`` holds their words.
    warnings : list of str
        Every :class:`~hiltime.errors.HiltimeWarning` raised while analysing (and while
        validating / predicting for the same summary), once each: the JSON's ``warnings``.
    """

    rig: RigProfile
    timeline: Timeline
    clock: ClockFit | None
    alignment: Alignment | None
    exec_ns: I64 | None
    sources: dict[str, str]
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    control: ControlPrediction | None = None
    validation: Validation | None = None
    diagnosis: Ledger | None = None
    #: Protocol rigs (MAVLink): lockstep, the board clock's own estimate (the summary's ``protocol``).
    protocol: ProtocolFindings | None = None

    def to_pandas(self) -> pd.DataFrame:
        """One row per plant round (ns, nullable Int64; ``<NA>`` = not measurable)."""
        return self.timeline.to_pandas()

    @property
    def rounds(self) -> pd.DataFrame:
        """The per-round table, exactly as ``--rounds-out`` writes it (see :meth:`to_pandas`)."""
        return self.to_pandas()

    @property
    def summary(self) -> dict[str, Any]:
        """The JSON summary, as ``--json`` writes it (times in seconds, unknown = None)."""
        c = self.timeline.cols
        later: dict[str, Any] = {}
        if self.control is not None:
            later["control"] = self.control.summary()
        if self.validation is not None:
            later["validation"] = self.validation.to_dict()
        if self.diagnosis is not None:
            later["diagnosis"] = self.diagnosis.summary()
        if self.protocol is not None:
            later["protocol"] = self.protocol.to_dict()
        return {
            "rounds": self.timeline.n_rounds,
            "layout": self.timeline.layout.to_dict(),
            "sample_time_s": ns_to_s(self.rig.sample_time_ns),
            "clock": self.clock_summary(),
            "captures": [r for r in ("plant", "controller") if r in self.sources],
            **_round_stats(c),
            "exec_s": _stats(self.exec_ns if self.exec_ns is not None else np.empty(0, np.int64), ("median", "max")),
            "counts": dict(self.timeline.counts),
            "fates": {f: n for f in FATES if (n := int((c["fate"] == f).sum()))},
            "scope": self._scope_summary(),
            "sources": dict(self.sources),
            "notes": list(self.notes) + list(self.timeline.notes),
            **later,
            "warnings": list(self.warnings),
        }

    def clock_summary(self) -> dict[str, Any]:
        """The summary's ``clock``: drift, offset at the first matched round, steps by round."""
        if self.clock is None:
            return {"drift_ppm": None, "offset_s": None, "steps": [], "method": None}
        c = self.timeline.cols
        po = c["t_PO"]
        matched = np.flatnonzero((po >= 0) & (c["t_PD"] >= 0))
        t_first = int(po[matched[0]]) if matched.size else int(self.clock.t0_ref_ns)
        offset = int(np.asarray(self.clock.offset_at(np.array([t_first], dtype=np.int64)))[0])
        return {
            "drift_ppm": float(self.clock.drift_ppm),
            "offset_s": ns_to_s(offset),
            "steps": [
                {"round": self.round_at(int(s.ref_time_ns)), "size_s": ns_to_s(int(s.size_ns))}
                for s in self.clock.steps
            ],
            "method": self.clock.method,
            "drift_ppm_ols": _float_or_none(self.clock.drift_ppm_ols),
        }

    def round_at(self, ref_ns: int) -> int:
        """The plant round sent at (or next after) reference time ``ref_ns``; -1 without one."""
        c = self.timeline.cols
        po = c["t_PO"]
        ok = np.flatnonzero(po >= 0)
        if ok.size == 0:
            return -1
        i = int(np.searchsorted(po[ok], ref_ns))
        i = min(i, ok.size - 1)
        return int(c["round"][ok[i]])

    def _scope_summary(self) -> dict[str, Any] | None:
        a = self.alignment
        if a is None:
            return None
        return {
            "offset_s": ns_to_s(int(a.offset_ns)),
            "rate_ppm": _float_or_none(a.rate_ppm),
            "residual_median_s": ns_to_s(int(a.residual_median_ns)),
            "residual_max_s": ns_to_s(int(a.residual_max_ns)),
            "matched_fraction": float(a.matched_fraction),
        }

    def write_json(self, path: str | Path) -> Path:
        """Write :attr:`summary` as JSON (atomically), as ``--json`` does."""
        return atomic_write_text(path, json.dumps(self.summary, indent=2) + "\n")

    def write_report(self, html: str | Path | None = None, pdf: str | Path | None = None, *,
                     title: str | None = None, force: bool = False) -> list[Path]:
        """Write the timing report as HTML and/or PDF (atomically; an existing file only with ``force``).

        Returns the paths written.  Refused (:class:`~hiltime.errors.OutputError`) before any
        drawing: an existing file without ``force``, a symbolic link at an output, one path twice.
        """
        # the report draws with matplotlib: imported only when a report is written
        from .report.assemble import render

        if html is None and pdf is None:
            raise ParameterError("write_report: give html=PATH and/or pdf=PATH")
        outs = Outputs(force=force)
        tmp_html = outs.add(html, "html") if html is not None else None
        tmp_pdf = outs.add(pdf, "pdf") if pdf is not None else None
        with outs:
            render(self, tmp_html, tmp_pdf, title=title)
        return outs.paths

    def _repr_html_(self) -> str:
        """What a notebook shows: the findings in sentences and the key figures (the report's top)."""
        from .report.assemble import report_data
        from .report.html import findings_html

        rounds = self.timeline.n_rounds
        head = f"<p><b>hiltime analysis</b> of {escape(self.rig.name)}: {rounds:,} rounds</p>"
        return head + findings_html(report_data(self))

    def write_rounds(self, path: str | Path) -> Path:
        """Write the per-round table as Parquet (``.parquet``, the schema in its field metadata) or CSV."""
        return write_rounds(self.to_pandas(), path)


def _round_stats(cols: dict[str, npt.NDArray[Any]]) -> dict[str, Any]:
    """The summary's per-round statistics, as :data:`hiltime.schema.SUMMARY_STATS` lists them."""
    out: dict[str, Any] = {}
    for path, (column, which) in SUMMARY_STATS.items():
        node = out
        for key in path[:-1]:
            node = node.setdefault(key, {})
        node[path[-1]] = _stats(cols[column], which)
    return out


def _float_or_none(x: float | None) -> float | None:
    if x is None:
        return None
    f = float(x)
    return f if np.isfinite(f) else None


def _stats(values: npt.NDArray[Any], which: tuple[str, ...]) -> dict[str, float | None]:
    v = np.asarray(values)
    v = v[v != -1] if v.dtype.kind == "i" else v[np.isfinite(v)]
    out: dict[str, float | None] = {}
    for w in which:
        if v.size == 0:
            out[w] = None
        elif w == "median":
            out[w] = ns_to_s(float(np.median(v)))
        elif w == "mean":
            out[w] = ns_to_s(float(v.mean()))
        elif w == "max":
            out[w] = ns_to_s(int(v.max()))
        elif w == "min":
            out[w] = ns_to_s(int(v.min()))
        elif w.startswith("p"):
            out[w] = ns_to_s(float(np.percentile(v, float(w[1:]))))
    return out


@contextmanager
def _step(progress: Progress | None, what: str) -> Iterator[None]:
    if progress is not None:
        progress(what)
    yield


@dataclass
class _Side:
    """What the analyzer keeps of one host's capture: its two rig directions and its time span."""

    path: str
    fwd: Direction  # plant -> controller datagrams as this host saw them
    rev: Direction  # controller -> plant
    coverage: tuple[int, int] | None


def _read_cap(path: str | Path, backend: str) -> CaptureTable:
    from .io.capture import read_capture

    p = Path(path)
    if not p.exists():
        raise InputFileError(f"{p}: no such file")
    if not p.is_file():
        raise InputFileError(f"{p}: not a file")
    return read_capture(p, backend=backend)


def _coverage(cap: CaptureTable) -> tuple[int, int] | None:
    if cap.n_records == 0:
        return None
    ts = np.asarray(cap.ts_ns)
    return int(ts.min()), int(ts.max())


def _flows_hint(cap: CaptureTable) -> str:
    try:
        flows = cap.udp_flows()
    except Exception:  # noqa: BLE001 - a hint only
        return ""
    if flows is None or len(flows) == 0:
        return "; the file has no UDP datagrams"
    top = flows.sort_values("packets", ascending=False).head(3)
    desc = ", ".join(f"{r.src}:{r.sport}->{r.dst}:{r.dport} ({r.packets})" for r in top.itertuples())
    return f"; UDP flows in the file: {desc}"


def analyze(
    plant: str | Path | CaptureTable | None,
    controller: str | Path | CaptureTable | None,
    rig: str | Path | RigProfile,
    scope: str | Path | None = None,
    *,
    scope_format: str | None = None,
    scope_semantics: str = "level",
    scope_channel: str | None = None,
    scope_threshold: float | None = None,
    scope_hysteresis: float | None = None,
    scope_min_glitch_ns: int | None = None,
    backend: str = "native",
    progress: Progress | None = None,
) -> Analysis:
    """Analyse a capture pair: match rounds, fit the clock, compute every delay.

    Parameters
    ----------
    plant, controller
        Capture files (pcap/pcapng) taken on the plant host and the controller
        host (either may be None: partial data gives what the rest determines),
        or already-read capture tables.
    rig
        The rig profile (path or :class:`~hiltime.rig.RigProfile`).
    scope
        Optional oscilloscope / logic-analyzer CSV of the controller's GPIO.
    scope_format, scope_semantics, scope_channel, scope_threshold, scope_hysteresis, scope_min_glitch_ns
        How to read it (see :func:`hiltime.io.scope.extract_pulses`; None = sniffed / from the signal).

    Returns
    -------
    Analysis
        With ``.to_pandas()`` (per round), ``.summary`` (the JSON), the clock fit, and
        ``.warnings``: every HiltimeWarning raised meanwhile (also issued as warnings).
    """
    caught: list[str] = []
    # small pages: on a loaded machine, huge-page faults on the columns cost more than they save
    with collect_warnings(caught), memtrim.small_pages():
        a = _analyze(plant, controller, rig, scope, scope_format=scope_format, scope_semantics=scope_semantics,
                     scope_channel=scope_channel, backend=backend, progress=progress,
                     scope_pulses={"threshold": scope_threshold, "hysteresis": scope_hysteresis, "min_glitch_ns": scope_min_glitch_ns})
    a.warnings.extend(w for w in caught if w not in a.warnings)
    return a


def _analyze(
    plant: str | Path | CaptureTable | None,
    controller: str | Path | CaptureTable | None,
    rig: str | Path | RigProfile,
    scope: str | Path | None,
    *,
    scope_format: str | None,
    scope_semantics: str,
    scope_channel: str | None,
    backend: str,
    progress: Progress | None,
    scope_pulses: _PulseOptions | None = None,
) -> Analysis:
    profile = rig if isinstance(rig, RigProfile) else load_rig(rig)
    sources: dict[str, str] = {"rig": profile.source}
    notes: list[str] = []

    ts = profile.sample_time_ns
    win = max(ts // 2, 1)
    p, c = profile.plant, profile.controller
    empty = Direction(name="", ts_ns=np.empty(0, np.int64), round=np.empty(0, np.int64))
    if plant is None and controller is None:
        raise InputFileError("no capture given: need the plant's or the controller's capture (or both)")
    checks.same_file(plant, controller)
    # One capture at a time: read it, take the rig's two directions out, let the table go.
    # (A one-hour capture's table is ~130 MB besides the file itself.)
    sides: dict[str, _Side | None] = {}
    kept_rounds: tuple[int, int] | None = None
    with _step(progress, "reading captures and matching packets to rounds"):
        for role, source in (("plant", plant), ("controller", controller)):
            if source is None:
                sides[role] = None
                continue
            cap = source if not isinstance(source, (str, Path)) else _read_cap(source, backend)
            name = Path(str(cap.path)).name
            sources[role] = str(cap.path)
            notes += [f"{name}: {n}" for n in cap.notes]
            notes += [f"{name}: damage at byte {d.offset}: {d.message}" for d in cap.damage]
            out_, in_ = ("plant out", "plant in") if role == "plant" else ("controller in", "controller out")
            if profile.messages is not None:
                # MAVLink/VILLAS decoding loads numba and pymavlink (~0.7 s, ~90 MB): only for their rigs
                from .timeline.protocol import select_protocol

                fwd, rev = select_protocol(cap, role, profile, dedupe_window_ns=win)
            else:
                checks.payload_fits(cap, "plant->controller", p, c, profile.plant_to_controller, str(cap.path))
                checks.payload_fits(cap, "controller->plant", c, p, profile.controller_to_plant, str(cap.path))
                checks.counter_layout(cap, "plant->controller", p, c, profile.plant_to_controller, str(cap.path))
                checks.counter_layout(cap, "controller->plant", c, p, profile.controller_to_plant, str(cap.path))
                fwd = select_direction(cap, out_, p, c, profile.plant_to_controller, dedupe_window_ns=win, replies=False)
                rev = select_direction(cap, in_, c, p, profile.controller_to_plant, dedupe_window_ns=win, replies=True)
            # a stray round or timestamp must not size the arrays or the clock windows;
            # every direction keeps the part of the run the first plant direction kept
            fwd = set_aside_outliers(fwd, ts, str(cap.path), prefer=kept_rounds)
            kept_rounds = kept_rounds or round_range(fwd)
            rev = set_aside_outliers(rev, ts, str(cap.path), prefer=kept_rounds)
            if fwd.empty and rev.empty:
                raise AnalysisError(
                    f"{cap.path}: no UDP datagram between the rig's endpoints "
                    f"{p.address}:{p.port} and {c.address}:{c.port}{_flows_hint(cap)}"
                )
            sides[role] = _Side(path=str(cap.path), fwd=fwd, rev=rev, coverage=_coverage(cap))
            del cap
            memtrim.trim()  # the table's pages back to the OS before the next capture is read
    ps, cs = sides["plant"], sides["controller"]
    single = "plant" if cs is None else "controller" if ps is None else None
    for one in (ps, cs):
        if single is not None and one is not None:
            checks.merged_single(one, one.path)
    po, bd = (ps.fwd, ps.rev) if ps is not None else (empty, empty)
    pd_, bo = (cs.fwd, cs.rev) if cs is not None else (empty, empty)
    for d in (po, bd, pd_, bo):
        notes += d.notes
    if profile.messages is not None:
        fwd_bits = rev_bits = None  # a time key does not wrap; the header seq is unwrapped at selection
        # MAVLink/VILLAS decoding loads numba and pymavlink (~0.7 s, ~90 MB): only for their rigs
        from .timeline.protocol import (
            ProtocolFindings,
            board_clock,
            origin_delays,
            renumber_header_seq,
            replies_without_lockstep,
            timesync_clock,
        )

        renumber_header_seq(bo, bd)
        if bo.lockstep is False or bd.lockstep is False:
            replies_without_lockstep(pd_, bo, bd, c.receive_buffer, notes)
        lockstep = bo.lockstep if bo.lockstep is not None else bd.lockstep
        board: dict[str, object] = (board_clock(bd) if profile.protocol == "mavlink" else
                 {"drift_ppm": None, "pairs": 0, "unknown": "VILLAS replies forward the plant's samples: their "
                  "origin timestamps are the plant's, the controller's clock is in no packet"})
        protocol_summary: ProtocolFindings | None = ProtocolFindings(profile.protocol, lockstep, board, {})
    else:
        protocol_summary = None
        fwd_bits = wrap_bits(profile.plant_to_controller["round"])
        rev_bits = wrap_bits(profile.controller_to_plant["round"])
    ref = po if not po.empty else pd_
    for d, bits in ((pd_, fwd_bits), (bd, rev_bits), (bo, rev_bits)):
        if d is not ref:
            align_epoch(d, ref, bits)
    rdesc = _field_desc(profile)
    if ps is not None:
        check_counters(po, ps.path, rdesc)
    if cs is not None:
        check_counters(pd_, cs.path, rdesc)
    if not po.empty and not pd_.empty:
        common = intsets.intersect(po.round[po.round >= 0], pd_.round[pd_.round >= 0])
        if common.size == 0:
            raise AnalysisError(
                f"{sources.get('plant')} and {sources.get('controller')} cannot belong together: no common rounds "
                f"(plant rounds {int(po.round.min())}..{int(po.round.max())}, "
                f"controller rounds {int(pd_.round.min())}..{int(pd_.round.max())})"
            )
        checks.same_timestamps(po, pd_, str(sources.get("plant")), str(sources.get("controller")))
        checks.matched_rounds(int(common.size), "seen in both captures", f"{sources.get('plant')} and {sources.get('controller')}")

    with _step(progress, "fitting the controller clock"):
        fit = _fit_clock(po, pd_, bo, bd, ts, profile, notes if single is None else [])
        to_ref = fit.to_ref if fit is not None else None
        if protocol_summary is not None and profile.protocol == "villas":
            protocol_summary = dataclasses.replace(protocol_summary, origin=origin_delays(po, pd_, bd, to_ref),
                                                   timesync={"exchanges": 0, "drift_ppm": None,
                                                             "unknown": "VILLASnode has no clock exchange"})
        elif protocol_summary is not None:  # the flight stack's TIMESYNC answers travel plant -> controller
            protocol_summary = dataclasses.replace(protocol_summary, timesync=timesync_clock(
                pd_, bo, capture_drift_ppm=float(fit.drift_ppm) if fit is not None else None))

    alignment = None
    exec_ns: I64 | None = None
    exec_at_bo: tuple[I64, I64] | None = None
    if scope is not None:
        with _step(progress, "aligning the scope"):
            alignment, exec_ns, exec_at_bo = _scope(scope, scope_format, scope_semantics, scope_channel, bo, fit, notes, scope_pulses)
            sources["scope"] = str(scope)

    memtrim.trim()  # the clock fit's and the scope's temporaries: not under the timeline's peak
    with _step(progress, "building the per-round timeline"):
        cov_p = ps.coverage if ps is not None else None
        cov_c = cs.coverage if cs is not None else None
        cov_c_ref = None
        if cov_c is not None and to_ref is not None:
            a, b = to_ref(np.array(cov_c, dtype=np.int64))
            cov_c_ref = (int(a), int(b))
        lay = layout_of(profile)
        tl = build_timeline(
            po, bd, pd_, bo,
            sample_time_ns=ts,
            to_ref=to_ref,
            coverage_plant=cov_p,
            coverage_controller_ref=cov_c_ref,
            exec_at_bo=exec_at_bo,
            consumed=lay.consumed,
            has_seq=lay.has_seq,
        )
    if single is None:
        checks.plausible_pair(tl.cols, ts, float(fit.drift_ppm) if fit is not None else None, (cov_p, cov_c),
                              str(sources.get("plant")), str(sources.get("controller")))
    else:
        col = "dt_P" if single == "plant" else "dt_B"
        checks.matched_rounds(int((tl.cols[col] >= 0).sum()), f"with {col} (a packet and the reply to it) in the capture",
                              str(sources.get(single)))
        notes.append(_single_note(single))
    return Analysis(rig=profile, timeline=tl, clock=fit, alignment=alignment, exec_ns=exec_ns, sources=sources, notes=notes,
                    protocol=protocol_summary)


def _single_note(side: str) -> str:
    if side == "plant":
        return ("one capture, the plant's (one clock): dt_P = t_BD - t_PO measured, the plant's queuing and counts "
                "as the replies show them; no one-way delay, delivery time T_d or controller clock is claimed "
                "(they need the controller's capture too)")
    return ("one capture, the controller's (one clock): dt_B = t_BO - t_PD measured (uncorrected: the controller's "
            "clock), the controller's drops and empty reads; no one-way delay, delivery time T_d, round-trip time or "
            "plant clock is claimed (they need the plant's capture too)")


def _field_desc(profile: RigProfile) -> str:
    if profile.messages is not None:
        msg = profile.messages.plant_to_controller
        return f"{msg.message or 'the sample'}'s {msg.round.field} in {msg.round.unit} over the sample time"
    spec = profile.plant_to_controller["round"]
    return f"'round' at offset {spec.offset} as {spec.type} {spec.endian}-endian"


def _fit_clock(po: Direction, pd_: Direction, bo: Direction, bd: Direction, ts: int, profile: RigProfile,
               notes: list[str]) -> ClockFit | None:
    from .clock import fit_clock

    # forward pairs by round
    fwd_send = fwd_recv = np.empty(0, np.int64)
    fwd_round = np.empty(0, np.int64)
    if not po.empty and not pd_.empty:
        fwd_round, fwd_send, fwd_recv = _pairs_by_round(po, pd_)
    rev_send = rev_recv = np.empty(0, np.int64)
    if not bo.empty and not bd.empty:
        if bo.seq is not None and bd.seq is not None:
            rep = join_replies(bo, bd, None, ts)
        else:
            rep = _join_by_occurrence(bo, bd)
        ok = (rep.t_BO >= 0) & (rep.t_BD >= 0)
        rev_send, rev_recv = rep.t_BO[ok], rep.t_BD[ok]
    if fwd_send.size + rev_send.size < 3:
        notes.append("too few packets matched across the two captures: clock not estimated, controller-clock intervals uncorrected")
        return None
    fit = fit_clock(fwd_send, fwd_recv, rev_send, rev_recv, steps="auto", round_index=fwd_round if fwd_round.size else None)
    if (bo.seq is None or bd.seq is None) and not bo.empty and not bd.empty:
        # replies without seq: re-match them by time with this clock and fit again
        rep = join_replies(bo, bd, fit.to_ref, ts)
        ok = (rep.t_BO >= 0) & (rep.t_BD >= 0)
        fit = fit_clock(fwd_send, fwd_recv, rep.t_BO[ok], rep.t_BD[ok], steps="auto", round_index=fwd_round if fwd_round.size else None)
    return fit


def _first_per_round(d: Direction) -> tuple[I64, I64]:
    """(round, time) of the first datagram carrying each round (>= 0), in capture order."""
    _, first = np.unique(d.round, return_index=True)  # first occurrence of each value
    first.sort()
    first = first[d.round[first] >= 0]
    return d.round[first], d.ts_ns[first]


def _pairs_by_round(po: Direction, pd_: Direction) -> tuple[I64, I64, I64]:
    """Rounds seen on both sides with the plant's send and the controller's receive time, by send time.

    The first datagram of each round on each side (as pandas' ``drop_duplicates`` then an
    inner ``merge`` on the round, sorted by send time with the same quicksort).
    """
    ra, ta = _first_per_round(po)
    rb, tb = _first_per_round(pd_)
    order_b = np.argsort(rb, kind="stable")
    pos = np.clip(np.searchsorted(rb[order_b], ra), 0, max(rb.size - 1, 0))
    hit = rb[order_b][pos] == ra if rb.size else np.zeros(ra.size, bool)
    r, t, u = ra[hit], ta[hit], tb[order_b][pos[hit]]
    order = np.argsort(t, kind="quicksort")
    return r[order].astype(np.int64), t[order].astype(np.int64), u[order].astype(np.int64)


def _join_by_occurrence(bo: Direction, bd: Direction) -> Replies:
    """First-pass reply matching without seq: the k-th reply carrying a round in each capture."""
    import pandas as pd  # only for replies without seq (groupby cumcount, merge)

    def occ(d: Direction) -> pd.DataFrame:
        df = pd.DataFrame({"r": d.round, "t": d.ts_ns})
        df["k"] = df.groupby("r").cumcount()
        return df[df.r >= 0]

    m = occ(bo).merge(occ(bd), on=("r", "k"), suffixes=("_bo", "_bd"))
    # keep only plausible pairs: first occurrences, where loss cannot shift the count
    m = m[m.k == 0]
    n = len(m)
    return Replies(
        seq=np.full(n, -1, np.int64),
        round=m["r"].to_numpy(np.int64),
        t_BO=m["t_bo"].to_numpy(np.int64),
        t_BD=m["t_bd"].to_numpy(np.int64),
        stale=np.zeros(n, bool),
    )


def _without_steps(local_ns: I64, fit: ClockFit | None) -> I64:
    """Controller-clock times with the clock's steps taken out: the oscillator's own timeline.

    A scope or logic analyzer times the GPIO on its own timebase, which follows the
    controller's oscillator but not the jumps of its clock reading."""
    if fit is None or not fit.steps:
        return local_ns
    ref = np.asarray(fit.to_ref(local_ns), dtype=np.int64)
    out = local_ns.copy()
    for st in fit.steps:
        out -= np.where(ref >= int(st.ref_time_ns), np.int64(int(st.size_ns)), np.int64(0))
    return out


def _scope(
    scope: str | Path, fmt: str | None, semantics: str, channel: str | None, bo: Direction, fit: ClockFit | None,
    notes: list[str], pulse_opts: _PulseOptions | None = None,
) -> tuple[Alignment | None, I64 | None, tuple[I64, I64] | None]:
    from .io.scope import align_pulses, extract_pulses, read_scope

    p = Path(scope)
    if not p.exists():
        raise InputFileError(f"{p}: no such file")
    trace = read_scope(p, format=fmt)
    opts = pulse_opts or _PulseOptions(threshold=None, hysteresis=None, min_glitch_ns=None)
    pulses = extract_pulses(trace, channel=channel, semantics=semantics, **opts)
    if (how := pulses.describe()) is not None:
        notes.append(f"{p.name}: {how}")
    widths = (np.asarray(pulses.end_ns) - np.asarray(pulses.start_ns)).astype(np.int64)
    if bo.empty:
        notes.append(f"{p.name}: no controller capture to align the scope with: T_e measured but not attached to rounds")
        return None, widths, None
    reply_ts = np.sort(bo.ts_ns)
    al = align_pulses(pulses, _without_steps(reply_ts, fit))
    mp = np.asarray(al.matched_pulse, dtype=np.int64)
    mr = np.asarray(al.matched_reply, dtype=np.int64)
    order = np.argsort(reply_ts[mr], kind="stable")
    return al, widths, (reply_ts[mr][order], widths[mp][order])
