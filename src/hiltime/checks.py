"""Naming the mistakes people make with capture files, instead of turning them into numbers.

Each check looks for the fingerprint a mistake leaves in physically meaningful quantities and
either raises an :class:`~hiltime.errors.AnalysisError` (one line: the mistake and the fix)
when no result can be right, or issues a :class:`~hiltime.errors.HiltimeWarning` when the
result may still be meaningful.  The fingerprints (issue 8 §2):

- the same capture given twice (or one merged capture of both hosts given as both): every
  datagram has the same timestamp in both files, so the "delivery" is exactly 0;
- plant and controller captures the other way round: every round's delivery time
  ``T_d = dt_P - dt_B`` -- the sum of the two one-way delays, which no clock offset can
  change -- is negative, since each packet is "received" before it is "sent";
- captures of two different runs: ``T_d`` negative for many rounds, ``T_d`` spread over a
  sample time (it is then one run's dt_P minus the other's dt_B), a delivery time beyond
  half the sample time, no overlap in time;
- a payload layout that does not fit the datagrams (a field beyond the payload's end, a
  ``size`` other than the datagrams');
- too few matched rounds for a clock fit or statistics.

One-way delays below zero while ``T_d`` is plausible are no mistake of the user's: they are a
clock fit that missed a step or drift change of the controller clock (anywhere in the run), so
they warn, and never refuse the pair.

No check fires on correct input: the thresholds sit far from every bundled capture
(tests/test_user_mistakes.py runs them all).
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import numpy.typing as npt

from .errors import AnalysisError, HiltimeWarning
from .units import format_duration

if TYPE_CHECKING:  # types only: checks run inside the analyzer, on what it read
    from .io.capture import CaptureTable
    from .rig import Host, PayloadLayout
    from .timeline.select import Direction


class _TwoDirections(Protocol):
    """One host's capture as the analyzer keeps it: its two rig directions."""

    @property
    def fwd(self) -> Direction: ...
    @property
    def rev(self) -> Direction: ...

I64 = npt.NDArray[np.int64]

#: Fewer matched rounds than this: no clock fit or statistic means anything.
MIN_MATCHED_ROUNDS = 10
#: A one-way delay below -this (after the clock fit) is a packet received before it was sent.
NEGATIVE_TOLERANCE_NS = 50_000
#: Fraction of rounds with such impossible delays that names the captures as not belonging together.
IMPOSSIBLE_FRACTION = 0.01
#: A swap makes every T_d minus a network's delivery time: its interquartile range stays below
#: this fraction of the sample time (bundled captures swapped: <= 0.021); two runs spread it wider (>= 0.24).
SWAP_MAX_IQR = 0.1
#: Two runs that overlap in time (simulations from one epoch): T_d spread over more than this fraction
#: of the sample time (measured: 1.1) with a median above half of it.  Bundled captures: <= 0.021.
RUNS_MIN_IQR = 0.5
#: |drift| above this is no crystal oscillator (typical: < 100 ppm; the worst boards ~ 300 ppm).
MAX_PLAUSIBLE_DRIFT_PPM = 1000.0
#: Datagrams seen twice in this fraction of a one-host capture: a merge of two hosts' captures.
MERGED_DUPLICATE_FRACTION = 0.4


def same_file(plant: str | Path | CaptureTable | None, controller: str | Path | CaptureTable | None) -> None:
    """Refuse one file given as both captures."""
    if not isinstance(plant, str | Path) or not isinstance(controller, str | Path):
        return  # a table already read is no file
    p, c = Path(plant), Path(controller)
    try:
        same = os.path.samefile(p, c)
    except OSError:
        return
    if same:
        raise AnalysisError(
            f"{p}: given as both the plant's and the controller's capture: give each host's own capture "
            f"(or '-' for the missing one, to analyse one capture)"
        )


def payload_fits(cap: CaptureTable, direction: str, src: Host, dst: Host, layout: PayloadLayout, path: str) -> None:
    """Refuse a layout whose fields lie beyond the datagrams' payload; warn on another ``size``.

    Looks at the datagrams between the rig's ports in this direction (the ones the profile
    is about); nothing to say when there are none.
    """
    sel = (np.asarray(cap.sport) == src.port) & (np.asarray(cap.dport) == dst.port)
    lens = np.asarray(cap.payload_len)[sel]
    lens = lens[lens > 0]
    if lens.size == 0:
        return
    sizes, counts = np.unique(lens, return_counts=True)
    common = int(sizes[np.argmax(counts)])
    longest = int(sizes.max())
    for name in ("round", "seq", "consumed"):
        spec = layout.get(name)
        if spec is None:
            continue
        end = int(spec.offset) + int(spec.size)
        if end > longest:
            raise AnalysisError(
                f"{path}: {direction} payloads (port {src.port} -> {dst.port}) are {_sizes(sizes, counts)} long, "
                f"but the rig profile's '{name}' field at offset {spec.offset} ({spec.type}) ends at byte {end}: "
                f"a field beyond the end of the payload; fix the payload layout in the rig profile"
            )
    if common != int(layout.size):
        warnings.warn(
            f"{path}: {direction} payloads (port {src.port} -> {dst.port}) are {_sizes(sizes, counts)} long, "
            f"the rig profile says size = {layout.size}: check the payload layout (offsets and types) in the rig profile",
            HiltimeWarning, stacklevel=2,
        )


def _sizes(sizes: npt.NDArray[Any], counts: npt.NDArray[Any]) -> str:
    order = np.argsort(-counts)[:3]
    parts = [f"{int(sizes[i])} bytes" + (f" ({int(counts[i])})" if sizes.size > 1 else "") for i in order]
    return ", ".join(parts) + (", ..." if sizes.size > 3 else "")


def same_timestamps(po: Direction, pd_: Direction, plant: str, controller: str) -> None:
    """Refuse two captures whose rig datagrams carry the very same timestamps (one capture twice)."""
    if po.empty or pd_.empty:
        return
    a = po.round >= 0
    b = pd_.round >= 0
    r, ia, ib = np.intersect1d(po.round[a], pd_.round[b], return_indices=True)
    if r.size < MIN_MATCHED_ROUNDS:
        return
    equal = float(np.mean(po.ts_ns[a][ia] == pd_.ts_ns[b][ib]))
    if equal >= 0.5:
        raise AnalysisError(
            f"{plant} and {controller}: {100 * equal:.0f} % of the plant's packets have the same timestamp in both "
            f"captures: one capture given as both (or one capture holding both hosts' traffic); give the plant's "
            f"capture and the controller's capture, each taken on its own host"
        )


def merged_single(side: _TwoDirections, path: str) -> None:
    """Warn when one capture shows most rig datagrams twice in both directions (a merge of two hosts)."""
    fr = [d.duplicates / max(len(d) + d.duplicates, 1) for d in (side.fwd, side.rev)]
    if min(fr) >= MERGED_DUPLICATE_FRACTION:
        warnings.warn(
            f"{path}: {100 * fr[0]:.0f} % of the plant->controller and {100 * fr[1]:.0f} % of the controller->plant "
            f"datagrams appear twice: if this capture was merged from both hosts' captures (mergecap), it mixes two "
            f"clocks: give each host's own capture; if one host saw each datagram on two interfaces, the first "
            f"copy of each is kept and the results hold",
            HiltimeWarning, stacklevel=2,
        )


def matched_rounds(n: int, what: str, sources: str) -> None:
    """Refuse fewer than :data:`MIN_MATCHED_ROUNDS` usable rounds."""
    if n < MIN_MATCHED_ROUNDS:
        raise AnalysisError(
            f"{sources}: only {n} round(s) {what} (need at least {MIN_MATCHED_ROUNDS}): the capture(s) are too short "
            f"or do not overlap; capture at least a few seconds of the running rig"
        )


def plausible_pair(cols: dict[str, npt.NDArray[Any]], sample_time_ns: int, drift_ppm: float | None,
                   coverage: tuple[tuple[int, int] | None, tuple[int, int] | None],
                   plant: str, controller: str) -> None:
    """Name captures given the other way round, or of two different runs (after the clock fit).

    ``T_d = dt_P - dt_B`` is the sum of the one-way delays: no clock offset changes it, and it
    cannot be negative.
    """
    known = (cols["dt_P"] >= 0) & (cols["dt_B"] >= 0)
    td = cols["T_d"][known]
    if td.size < MIN_MATCHED_ROUNDS:
        return
    q1, med, q3 = (float(v) for v in np.percentile(td, (25, 50, 75)))
    iqr = q3 - q1  # a network's spread; two runs' T_d = dt_P(run 1) - dt_B(run 2) spreads over a sample
    neg = float(np.mean(td < 0))
    both = f"{plant} (as plant) and {controller} (as controller)"
    # a swap turns every round's T_d into minus the network's delivery time: negative in every
    # round, and (reversed) no longer than a network's; two runs give T_d of any size and sign
    if neg >= 0.99 and iqr <= sample_time_ns * SWAP_MAX_IQR:
        raise AnalysisError(
            f"{both}: packets arrive before they are sent in {100 * neg:.0f} % of the rounds (median delivery time "
            f"{format_duration(med)}, whatever the clocks): the captures are given the other way round; "
            f"give the plant's capture first"
        )
    # Only T_d, which no clock changes, can prove two runs: one-way delays below zero while T_d holds
    # are a clock fit that does not follow the controller clock (a step or drift change it missed,
    # anywhere in the run), not captures that do not belong together -- they only warn (below).
    impossible = float(np.mean(td < -NEGATIVE_TOLERANCE_NS))
    if med < 0 or impossible >= IMPOSSIBLE_FRACTION:
        raise AnalysisError(
            f"{both}: in {100 * impossible:.0f} % of the rounds a packet arrives before it is sent, whatever the "
            f"clocks' offset and drift (median delivery time {format_duration(med)}): the captures come from two "
            f"different runs (or, with a slow network, are given the other way round); give two captures of the "
            f"same run, the plant's first"
        )
    d_f, d_r = cols["d_fwd"][known], cols["d_rev"][known]
    off_clock = float(np.mean((d_f < -NEGATIVE_TOLERANCE_NS) | (d_r < -NEGATIVE_TOLERANCE_NS)))
    if off_clock >= IMPOSSIBLE_FRACTION:
        warnings.warn(
            f"{both}: a one-way delay is below zero in {100 * off_clock:.0f} % of the rounds while the delivery time "
            f"T_d, which no clock changes, is plausible (median {format_duration(med)}): the clock fit does not follow "
            f"the controller clock (a clock step or drift change it missed); T_d, dt_P, dt_B and T_r hold, the "
            f"one-way delays and the controller clock's offset, drift and steps do not",
            HiltimeWarning, stacklevel=2,
        )
    slow = med > sample_time_ns / 2
    if slow and iqr > sample_time_ns * RUNS_MIN_IQR:
        raise AnalysisError(
            f"{both}: the delivery time would be {format_duration(med)} (median) and spread over "
            f"{format_duration(iqr)} (interquartile), a whole sample time ({format_duration(sample_time_ns)}) "
            f"where a network spreads it little: the captures come from two different runs; give two captures "
            f"of the same run"
        )
    cp, cc = coverage
    apart = None
    if cp is not None and cc is not None and (cc[0] > cp[1] or cp[0] > cc[1]):
        apart = (cc[0] - cp[0]) / 1e9
    if slow and apart is not None:
        raise AnalysisError(
            f"{both}: the captures do not overlap in time (the controller's starts {apart:+.1f} s after the plant's) "
            f"and the median delivery time would be {format_duration(med)}, more than half the sample time "
            f"({format_duration(sample_time_ns)}): the captures come from two different runs; give two captures of the same run"
        )
    if slow:
        warnings.warn(
            f"{both}: the median delivery time (both ways) is {format_duration(med)}, more than half the sample time "
            f"({format_duration(sample_time_ns)}): unusual for a network; check that both captures are of the same run",
            HiltimeWarning, stacklevel=2,
        )
    if apart is not None:
        warnings.warn(
            f"{both}: the captures do not overlap in time (the controller's starts {apart:+.1f} s after the plant's): "
            f"if they are of two different runs the results mean nothing; if the controller's clock is that far off, "
            f"the results hold",
            HiltimeWarning, stacklevel=2,
        )
    if drift_ppm is not None and abs(drift_ppm) > MAX_PLAUSIBLE_DRIFT_PPM:
        warnings.warn(
            f"{both}: the controller clock's drift {drift_ppm:+.0f} ppm is beyond any crystal oscillator "
            f"(|drift| > {MAX_PLAUSIBLE_DRIFT_PPM:g} ppm): check that both captures are of the same run",
            HiltimeWarning, stacklevel=2,
        )


def _counter_like(values: npt.NDArray[Any]) -> bool:
    v = values.astype(np.float64)
    if v.size < 8:
        return False
    steps = np.diff(v)
    return bool(np.isin(steps, (0.0, 1.0)).mean() >= 0.8 and np.ptp(v) > 0)


def counter_layout(cap: CaptureTable, direction: str, src: Host, dst: Host, layout: PayloadLayout, path: str) -> None:
    """Name a round counter read at the wrong byte order or offset, with the fix.

    When the profile's ``round`` field does not count up but the same type at another byte
    order, or at another offset of the payload, does, say which (a wrong layout otherwise
    only shows as nonsense rounds).  Silent when the field counts, or when nothing does.
    """
    spec = layout.get("round")
    if spec is None or spec.is_float:
        return
    sel = np.flatnonzero((np.asarray(cap.sport) == src.port) & (np.asarray(cap.dport) == dst.port))
    if sel.size < 8:
        return
    idx = sel[np.argsort(np.asarray(cap.ts_ns)[sel], kind="stable")][:4000]
    dt = spec.dtype

    def counts(offset: int, dtype: np.dtype[Any]) -> bool:
        vals, ok = cap.udp_field(idx, offset, dtype)
        return bool(ok.mean() > 0.9) and _counter_like(np.asarray(vals)[np.asarray(ok)])

    if counts(spec.offset, dt):
        return
    what = f"{path}: {direction}: the round counter ('round' at offset {spec.offset}, {spec.type} {spec.endian}-endian)"
    other = "big" if spec.endian == "little" else "little"
    if dt.itemsize > 1 and counts(spec.offset, dt.newbyteorder()):
        raise AnalysisError(f"{what} does not count up, but reads as a counter {other}-endian: "
                            f"set endian = \"{other}\" for it in the rig profile")
    plen = np.asarray(cap.payload_len)[idx]
    longest = int(plen.max()) if plen.size else 0
    k = dt.itemsize
    # the bytes of the other declared fields are not the round's
    taken = [(int(f.offset), int(f.offset) + int(f.size)) for name in ("seq", "consumed") if (f := layout.get(name)) is not None]
    found: list[tuple[int, str]] = []
    for off in range(0, max(longest - k + 1, 0)):
        if off == spec.offset or any(off < b and a < off + k for a, b in taken + [(o, o + k) for o, _ in found]):
            continue
        for d, endian in ((dt, spec.endian), (dt.newbyteorder(), other)):
            if len(found) < 3 and counts(off, d):
                found.append((off, endian))
    if found:
        alts = " or ".join(f"offset = {off}" + (f", endian = \"{e}\"" if e != spec.endian else "") for off, e in found)
        raise AnalysisError(f"{what} does not count up, but a {spec.type} at another place does: set {alts} "
                            f"for it in the rig profile")
