"""Build the per-round timeline from the four capture points.

For every plant round r (one datagram per plant tick, carrying r):

- ``t_PO`` plant sends r (plant capture), ``t_PD`` it reaches the controller
  host (controller capture, controller clock);
- ``t_BO`` the controller sends the *first* reply carrying r (controller clock),
  ``t_BD`` that same reply reaches the plant host (plant clock);
- ``t_apply`` the plant's send of the round whose tick first applies a reply carrying r,
  known only when the plant reports what it applied (``consumed``).

Then Δt_P = t_BD − t_PO and Δt_B = t_BO − t_PD (thesis §3.5.2), Δt_B corrected
for the controller clock's drift, the delivery time T_d = Δt_P − Δt_B (eq. 3.5),
D_q1 = Δt_P − T_d − T_e and D_q2 = T_r − Δt_P (eq. 4.2), and each round's fate.
A quantity the captures or the profile cannot determine is -1 (unknown) in
the arrays and ``<NA>`` in the DataFrame — never guessed.  The columns, their units,
clocks and definitions are those of :mod:`hiltime.schema` (``MEASURED_COLUMNS``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from .. import intsets
from ..errors import AnalysisError
from ..schema import COLUMNS, FATES, MEASURED_COLUMNS, UNKNOWN_INT
from . import stages as st
from .layout import Layout
from .match import match_by_round
from .select import Direction, wrap_bits

if TYPE_CHECKING:  # pandas loads in ~0.3 s and ~100 MB: only for .to_pandas(), not for --json
    import pandas as pd

I64 = npt.NDArray[np.int64]
B = npt.NDArray[np.bool_]
UNK = np.int64(UNKNOWN_INT)

ClockMap = Callable[[I64], I64]


@dataclass
class Replies:
    """Controller replies, one row per reply, joined across the two captures."""

    seq: I64  # controller seq (or -1 when the profile has none)
    round: I64  # round used (-1 = none yet)
    t_BO: I64  # send, controller clock (-1 not in controller capture)
    t_BD: I64  # arrival, plant clock (-1 not in plant capture)
    stale: B  # repeats the previous reply's round or carries none: the controller read an empty buffer
    #: counted in ``wire_loss_rev``: sent, never reached the plant host, sent while it captured
    lost: B = field(default_factory=lambda: np.zeros(0, dtype=bool))

    def __len__(self) -> int:
        return int(self.seq.size)

    def to_pandas(self) -> pd.DataFrame:
        """One row per reply (ns, nullable Int64; ``<NA>`` = not in that capture / no seq)."""
        import pandas as pd

        data: dict[str, Any] = {}
        for name in ("seq", "round", "t_BO", "t_BD"):
            arr = getattr(self, name)
            data[name] = pd.array(np.where(arr == UNK, 0, arr), dtype="Int64")
            data[name][arr == UNK] = pd.NA
        data["stale"] = self.stale
        data["lost"] = self.lost if self.lost.size == self.seq.size else np.zeros(self.seq.size, dtype=bool)
        return pd.DataFrame(data)


@dataclass
class Timeline:
    """The per-round timeline (arrays indexed by ``round - first_round``)."""

    cols: dict[str, npt.NDArray[Any]]
    replies: Replies
    counts: dict[str, int | None]
    notes: list[str] = field(default_factory=list)
    layout: Layout = field(default_factory=lambda: Layout(has_seq=True, consumed="seq"))

    @property
    def n_rounds(self) -> int:
        return int(self.cols["round"].size)

    def to_pandas(self) -> pd.DataFrame:
        """One row per plant round, the columns of :data:`hiltime.schema.MEASURED_COLUMNS` in order
        (ns as nullable Int64 with ``<NA>`` = unknown; ``fate`` categorical over ``FATES``)."""
        import pandas as pd

        data: dict[str, Any] = {}
        for name in MEASURED_COLUMNS:
            arr = self.cols[name]
            if COLUMNS[name].dtype == "int64" and name != "round":
                data[name] = pd.array(np.where(arr == UNK, 0, arr), dtype="Int64")
                data[name][arr == UNK] = pd.NA
            elif COLUMNS[name].dtype == "category":
                data[name] = pd.Categorical(arr, categories=list(FATES))
            else:
                data[name] = arr
        return pd.DataFrame(data)


def align_epoch(dst: Direction, ref: Direction, bits: int | None) -> None:
    """Shift ``dst`` rounds by whole counter periods to the epoch of ``ref`` (in place)."""
    if bits is None or dst.empty or ref.empty:
        return
    a = dst.round[dst.round >= 0]
    b = ref.round[ref.round >= 0]
    if a.size == 0 or b.size == 0:
        return
    mod = 1 << bits
    k = int(np.rint((np.median(b) - np.median(a)) / mod))
    if k:
        dst.round = np.where(dst.round >= 0, dst.round + k * mod, dst.round)


def check_counters(d: Direction, source: str, field_desc: str) -> None:
    """Raise when a direction's round counter is not a counter (wrong payload layout)."""
    r = d.round[d.round >= 0]
    if r.size < 8:
        return
    steps = np.diff(r)
    good = np.isin(steps, (0, 1)).mean()
    if good < 0.5:
        med = int(np.median(np.abs(steps)))
        raise AnalysisError(
            f"{source}: the round counter makes no sense ({field_desc}): consecutive datagrams "
            f"differ by a median of {med}, not by 1; check the rig profile's payload layout"
        )


def join_replies(bo: Direction, bd: Direction, to_ref: ClockMap | None, ts_ns: int) -> Replies:
    """Join controller-out and plant-in replies: by ``seq`` when replies carry it, else by
    round and time (each plant-in reply to the latest controller-out reply with the same round
    sent before it)."""
    has_seq = (not bo.empty and bo.seq is not None) or (not bd.empty and bd.seq is not None)
    if has_seq:
        s_bo = bo.seq if bo.seq is not None else np.empty(0, np.int64)
        s_bd = bd.seq if bd.seq is not None else np.empty(0, np.int64)
        keys = intsets.union(s_bo[s_bo >= 0], s_bd[s_bd >= 0]).astype(np.int64)
        n = keys.size
        t_bo = np.full(n, UNK, np.int64)
        t_bd = np.full(n, UNK, np.int64)
        rnd = np.full(n, UNK, np.int64)
        if s_bo.size:
            m = s_bo >= 0
            pos = np.searchsorted(keys, s_bo[m])
            # first occurrence wins (duplicates were removed already)
            t_bo[pos[::-1]] = bo.ts_ns[m][::-1]
            rnd[pos[::-1]] = bo.round[m][::-1]
        if s_bd.size:
            m = s_bd >= 0
            pos = np.searchsorted(keys, s_bd[m])
            t_bd[pos[::-1]] = bd.ts_ns[m][::-1]
            fill = rnd[pos[::-1]] == UNK
            rnd[pos[::-1][fill]] = bd.round[m][::-1][fill]
        seq = keys
    else:
        seq, rnd, t_bo, t_bd = _join_by_time(bo, bd, to_ref, ts_ns)
    stale = np.zeros(seq.size, dtype=bool)
    if seq.size:
        stale[0] = rnd[0] < 0
        prev = rnd[:-1]
        cur = rnd[1:]
        # a reply's round is always read from its payload (-1 = none yet), never unknown:
        # two "none yet" replies in a row are two empty reads
        stale[1:] = (cur == prev) | (cur < 0)
        if has_seq:
            # a gap in seq hides replies: only consecutive seqs tell an empty read for sure
            consecutive = np.diff(seq) == 1
            stale[1:] &= consecutive | (cur < 0)
    return Replies(seq=seq, round=rnd, t_BO=t_bo, t_BD=t_bd, stale=stale)


def _join_by_time(bo: Direction, bd: Direction, to_ref: ClockMap | None, ts_ns: int) -> tuple[I64, I64, I64, I64]:
    if bo.empty or bd.empty or to_ref is None:
        src = bo if not bo.empty else bd
        n = len(src)
        t_bo = src.ts_ns.copy() if src is bo else np.full(n, UNK, np.int64)
        t_bd = src.ts_ns.copy() if src is bd else np.full(n, UNK, np.int64)
        return np.full(n, UNK, np.int64), src.round.copy(), t_bo, t_bd
    sent_ref = np.asarray(to_ref(bo.ts_ns), dtype=np.int64)
    # per round, in order, latest send first (see timeline.match): stale replies carry the
    # same round, so a lost one is told from a delivered one by the count, not by time alone
    partner = match_by_round(bo.round, sent_ref, bd.round, bd.ts_ns, 4 * ts_ns)
    ok = partner >= 0
    jj = partner[ok]
    ii = np.flatnonzero(ok)
    t_bd = np.full(len(bo), UNK, np.int64)
    t_bd[jj] = bd.ts_ns[ii]
    matched_bd = np.zeros(len(bd), dtype=bool)
    matched_bd[ii] = True
    # plant-in replies with no controller-out partner (controller capture ended / started later)
    extra = np.flatnonzero(~matched_bd)
    n_extra = extra.size
    seq = np.full(len(bo) + n_extra, UNK, np.int64)
    rnd = np.concatenate([bo.round, bd.round[extra]])
    t_bo = np.concatenate([bo.ts_ns, np.full(n_extra, UNK, np.int64)])
    t_bd_all = np.concatenate([t_bd, bd.ts_ns[extra]])
    # order by best-known time in the reference clock
    key = np.where(t_bo >= 0, np.concatenate([sent_ref, np.zeros(n_extra, np.int64)]), t_bd_all)
    order = np.argsort(key, kind="stable")
    return seq[order], rnd[order], t_bo[order], t_bd_all[order]


def build_timeline(
    po: Direction,
    bd: Direction,
    pd_: Direction,
    bo: Direction,
    *,
    sample_time_ns: int,
    to_ref: ClockMap | None,
    coverage_plant: tuple[int, int] | None,
    coverage_controller_ref: tuple[int, int] | None,
    exec_at_bo: tuple[I64, I64] | None = None,
    consumed: str | None = None,
    has_seq: bool | None = None,
) -> Timeline:
    """Assemble the per-round table from the four selected directions.

    ``to_ref`` maps controller-clock ns to plant-clock ns (from the clock fit);
    ``coverage_*`` are the time spans (plant clock) during which each host was
    capturing, so that a missing packet is told apart from one sent while the
    other side was not listening.  ``consumed`` says what the plant's ``consumed``
    field holds: ``"seq"`` (the applied reply's seq), ``"round"`` (the round the applied
    reply carried: replies without seq) or None (no such field); ``has_seq``: the
    replies carry ``seq`` (default: whether the selected replies have it).  The stages are
    those of :mod:`hiltime.timeline.stages`, in order.
    """
    if has_seq is None:
        has_seq = bo.seq is not None or bd.seq is not None
    lay = Layout(has_seq=bool(has_seq), consumed=consumed)
    notes: list[str] = list(lay.notes(matched=not bo.empty and not bd.empty))
    cov = st.Coverage(coverage_plant, coverage_controller_ref, sample_time_ns)

    r0, n = st.round_span(po, pd_)
    ipo, t_PO, t_PD = st.forward(po, pd_, r0, n)
    rep = join_replies(bo, bd, to_ref, sample_time_ns)
    ifirst, t_BO, t_BD, reply_seq = st.first_replies(rep, r0, n)
    T_e = st.exec_times(exec_at_bo, t_BO)
    iv = st.intervals(t_PO, t_PD, t_BO, t_BD, T_e, to_ref)
    plant = st.plant_side(po, ipo, t_PO, rep, consumed, r0)
    T_r = np.where((plant.t_apply >= 0) & (t_PO >= 0), plant.t_apply - t_PO, UNK)
    D_q2 = np.where((T_r != UNK) & (iv["dt_P"] != UNK), T_r - iv["dt_P"], UNK)
    fate, lost_fwd = st.fates(t_PO, t_PD, t_BO, t_BD, rep, r0, plant, cov, to_ref, controller_captured=not pd_.empty)
    empty = st.controller_empty(rep, ifirst)
    counts = st.counts(po, bd, pd_, bo, rep, fate, lost_fwd, plant, cov, to_ref)
    edge = st.unsure_at_end(fate, t_PO, t_PD, t_BO, t_BD, rep)
    if edge is not None:
        notes.append(edge)
    if bo.empty and not bd.empty and counts["controller_empty_reads"] is not None:
        notes.append("controller capture missing: controller empty reads counted from the replies that reached the plant")

    cols: dict[str, npt.NDArray[Any]] = {
        "round": np.arange(r0, r0 + n, dtype=np.int64),
        "t_PO": t_PO, "t_PD": t_PD, "t_BO": t_BO, "t_BD": t_BD, "t_apply": plant.t_apply, "reply_seq": reply_seq,
        "dt_P": iv["dt_P"], "dt_B": iv["dt_B"], "dt_B_corr": iv["dt_B_corr"], "d_fwd": iv["d_fwd"], "d_rev": iv["d_rev"],
        "T_d": iv["T_d"], "D_q1": iv["D_q1"], "D_q2": D_q2, "T_r": T_r, "T_e": T_e, "consumed": plant.consumed,
        "fate": fate, "controller_empty": empty, "plant_empty": plant.plant_empty, "stale": empty,
    }
    return Timeline(cols=cols, replies=rep, counts=counts, notes=notes, layout=lay)


__all__ = ["Replies", "Timeline", "align_epoch", "build_timeline", "check_counters", "join_replies", "wrap_bits"]
