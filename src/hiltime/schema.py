"""The per-round schema: every per-round column, fate and summary statistic, defined once.

Each :class:`Column` has a name, a unit, the clock its times are read on, its
definition (with the thesis equation), a dtype, its unknown value, and the tables
that carry it: the analyzer's timeline (``"measured"``: :class:`hiltime.timeline.Timeline`,
``Analysis.to_pandas()``, ``--rounds-out``, the report's rounds) and the model's result
(``"model"``: :attr:`hiltime.model.ModelResult.rounds`).  A column in both tables
means the same thing in both: ``T_r`` ends at the plant's *send* of the round that
first applies the reply, in the captures and in the model alike; the model's
tick-based variants, which the captures cannot see, are named ``t_apply_tick``,
``T_r_tick`` and ``D_q2_tick``.

"Unknown" has one representation per layer, never a guess:

=================================================  ===============================
layer                                              unknown
=================================================  ===============================
int64 arrays (``Timeline.cols``, ``ModelResult``)  :data:`UNKNOWN_INT` (-1)
DataFrames (``to_pandas()``, ``--rounds-out``,     ``pd.NA`` (nullable ``Int64``)
``ReportData.rounds``)
float arrays (``Observables.values``,              NaN
``ReportData.ns()``)
JSON summary                                       ``null``
=================================================  ===============================

Bool flags have no unknown (an unknown flag is ``False``); ``fate`` uses ``"unknown"``.

This module is a leaf: it imports nothing but the standard library, so any layer may
take its names from here.

Examples
--------
>>> from hiltime.schema import COLUMNS, FATES
>>> COLUMNS["T_d"].definition
'delivery time, both directions: dt_P - dt_B_corr (eq. 3.5)'
>>> FATES[0]
'applied'
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

Clock = Literal["plant", "controller", "none"]
Dtype = Literal["int64", "bool", "category"]
Table = Literal["measured", "model"]

#: The unknown value of an int64 array column.
UNKNOWN_INT = -1


@dataclass(frozen=True)
class Column:
    """One per-round column.

    Attributes
    ----------
    name : str
    unit : str
        ``"ns"`` (durations and times), ``"round"``, ``"seq"``, ``"tick"``, ``"count"`` or ``""``.
    clock : {"plant", "controller", "none"}
        The clock a time is read on (``"none"`` for durations corrected to the plant's
        clock, counters and flags).
    definition : str
        What the value is, with the thesis equation where there is one.
    dtype : {"int64", "bool", "category"}
    tables : tuple of {"measured", "model"}
        The tables that carry the column.
    """

    name: str
    unit: str
    clock: Clock
    definition: str
    dtype: Dtype
    tables: tuple[Table, ...] = ("measured", "model")

    @property
    def unknown(self) -> int | str | None:
        """The value meaning "unknown" in an array: -1 (int64), ``"unknown"`` (fate), None (flags)."""
        return UNKNOWN_INT if self.dtype == "int64" else ("unknown" if self.dtype == "category" else None)

    def metadata(self) -> dict[str, str]:
        """The column's description as strings (Parquet field metadata)."""
        return {"unit": self.unit, "clock": self.clock, "definition": self.definition,
                "unknown": "" if self.unknown is None else str(self.unknown)}


M: tuple[Table, ...] = ("measured",)
S: tuple[Table, ...] = ("model",)

_COLUMNS = (
    Column("round", "round", "none", "plant round r (the counter the plant's datagram carries)", "int64"),
    Column("t_PI", "ns", "plant", "plant tick that computes round r", "int64", S),
    Column("t_PO", "ns", "plant", "plant sends round r", "int64"),
    Column("t_PD", "ns", "controller", "round r reaches the controller host", "int64"),
    Column("t_BI", "ns", "controller", "controller tick that reads round r from its buffer", "int64", S),
    Column("t_BO", "ns", "controller", "controller sends the first reply carrying r", "int64"),
    Column("t_BD", "ns", "plant", "that first reply reaches the plant host", "int64"),
    Column("t_apply", "ns", "plant",
           "plant sends the first round whose tick applies a reply carrying r "
           "(the tick itself is not in the captures)", "int64"),
    Column("t_apply_tick", "ns", "plant", "plant tick that first applies a reply carrying r", "int64", S),
    Column("ctrl_tick", "tick", "none", "controller tick j that read round r (= seq of its first reply)", "int64", S),
    Column("apply_tick", "round", "none", "plant round whose tick first applies a reply carrying r", "int64", S),
    Column("reply_seq", "seq", "none",
           "seq of the first reply carrying r (measured) / of the reply applied (model)", "int64"),
    Column("dt_P", "ns", "plant", "seen from the plant: t_BD - t_PO (Fig. 4.4b)", "int64", M),
    Column("dt_B", "ns", "controller", "seen from the controller: t_BO - t_PD (Fig. 4.4a)", "int64", M),
    Column("dt_B_corr", "ns", "none", "dt_B corrected for the controller clock's drift and steps", "int64", M),
    Column("d_fwd", "ns", "none", "one-way delay plant -> controller of round r", "int64"),
    Column("d_rev", "ns", "none", "one-way delay controller -> plant of the first reply carrying r", "int64"),
    Column("T_d", "ns", "none", "delivery time, both directions: dt_P - dt_B_corr (eq. 3.5)", "int64"),
    Column("D_q1", "ns", "none", "time in the controller's receive buffer: dt_P - T_d - T_e (eq. 4.2)", "int64"),
    Column("D_q2", "ns", "none", "time in the plant's buffer, to the send of the applying round: T_r - dt_P (eq. 4.2)",
           "int64"),
    Column("D_q2_tick", "ns", "none", "time in the plant's buffer, to the applying tick: t_apply_tick - arrival",
           "int64", S),
    Column("T_r", "ns", "none", "round-trip time: t_apply - t_PO (eq. 3.2: T_e + T_d + D_q1 + D_q2)", "int64"),
    Column("T_r_tick", "ns", "none", "round trip to the applying tick: t_apply_tick - t_PO (eq. 3.3, 3.4)", "int64", S),
    Column("T_e", "ns", "none", "controller execution time of the step that sent the first reply (scope)", "int64"),
    Column("consumed", "seq", "none", "seq of the reply the plant's tick r uses (unknown: none yet, or not reported)", "int64"),
    Column("fate", "", "none", "what became of round r: one of FATES", "category", M),
    Column("controller_empty", "", "none", "the controller read an empty buffer just before its first reply carrying r",
           "bool", M),
    Column("plant_empty", "", "none", "plant tick r applied nothing new (empty buffer)", "bool"),
    Column("stale", "", "none", "the same as controller_empty (kept for old readers)", "bool", M),
    Column("fwd_lost", "", "none", "round r lost on the wire plant -> controller", "bool", S),
    Column("ctrl_dropped", "", "none", "round r dropped at the controller's full buffer (or discarded by the read policy)",
           "bool", S),
    Column("rev_lost", "", "none", "the first reply carrying r lost on the wire", "bool", S),
    Column("plant_dropped", "", "none", "the first reply carrying r dropped at the plant's full buffer", "bool", S),
    Column("applied", "", "none", "some reply carrying r was applied", "bool", S),
    Column("n1", "count", "none", "eq. 3.4 at tick r: replies waiting in the plant's buffer", "int64", S),
    Column("n2", "count", "none", "eq. 3.4 at tick r: plant packets waiting in the controller's buffer", "int64", S),
    Column("n_f", "count", "none", "eq. 3.4 at tick r: messages in flight ahead of round r", "int64", S),
    Column("n_e", "count", "none", "eq. 3.4: plant ticks between r and its applying tick that apply nothing new",
           "int64", S),
    Column("n_d", "count", "none", "eq. 3.4: items ahead of round r that never consume a plant tick", "int64", S),
)

#: Every per-round column, by name.
COLUMNS: dict[str, Column] = {c.name: c for c in _COLUMNS}


def columns(table: Table) -> tuple[str, ...]:
    """The column names of one table, in order.

    >>> columns("measured")[:3]
    ('round', 't_PO', 't_PD')
    """
    return tuple(c.name for c in _COLUMNS if table in c.tables)


#: The analyzer's per-round columns (``Timeline.cols``, ``--rounds-out``), in order.
MEASURED_COLUMNS = columns("measured")
#: The model's per-round columns (``ModelResult.rounds``), in order.
MODEL_COLUMNS = columns("model")
#: The measured nanosecond columns (``ReportData.ns`` takes these).
NS_COLUMNS = tuple(c for c in MEASURED_COLUMNS if COLUMNS[c].unit == "ns")
#: The measured bool flags.
FLAG_COLUMNS = tuple(c for c in MEASURED_COLUMNS if COLUMNS[c].dtype == "bool")

#: What became of a round (the ``fate`` column), with what each means.
FATE_MEANINGS: dict[str, str] = {
    "applied": "a reply carrying the round was applied by the plant",
    "delivered": "its reply reached the plant host (whether it was applied is not measurable)",
    "lost_fwd": "lost on the wire plant -> controller",
    "dropped_controller": "reached the controller host, never used (full buffer / discarded)",
    "lost_rev": "its reply was lost on the wire controller -> plant",
    "dropped_plant": "its reply reached the plant host and was dropped at the full buffer",
    "in_flight": "still under way when a capture ended",
    "outside_capture": "sent while the other host was not capturing",
    "unknown": "the captures do not tell",
}
#: The values of ``fate``, in order.
FATES: tuple[str, ...] = tuple(FATE_MEANINGS)
#: Fates whose round's path is settled inside both captures: its latencies can be compared
#: with a model's (``in_flight``, ``outside_capture`` and ``unknown`` are not; ``lost_fwd``
#: never reached the controller, so nothing downstream of it exists).
SETTLED_FATES: tuple[str, ...] = ("applied", "delivered", "dropped_controller", "lost_rev", "dropped_plant")

#: The JSON summary's per-round statistics: key path -> (column, statistics).  Values in s.
SUMMARY_STATS: dict[tuple[str, ...], tuple[str, tuple[str, ...]]] = {
    ("dt_P_s",): ("dt_P", ("median", "p99", "max")),
    ("dt_B_s",): ("dt_B", ("median", "p99", "max")),
    ("delivery_s",): ("T_d", ("median", "p99", "max")),
    ("roundtrip_s",): ("T_r", ("median", "p99", "max")),
    ("queue_s", "controller"): ("D_q1", ("mean", "max")),
    ("queue_s", "plant"): ("D_q2", ("mean", "max")),
    ("one_way_s", "plant_to_controller"): ("d_fwd", ("min", "median", "p99", "max")),
    ("one_way_s", "controller_to_plant"): ("d_rev", ("min", "median", "p99", "max")),
}


def markdown_table(table: Table = "measured") -> str:
    """The columns of one table as a Markdown table (the README's is generated by this).

    >>> print(markdown_table().splitlines()[0])
    | column | unit | clock | definition |
    """
    rows = ["| column | unit | clock | definition |", "|---|---|---|---|"]
    for name in columns(table):
        c = COLUMNS[name]
        rows.append(f"| `{c.name}` | {c.unit or '-'} | {c.clock if c.clock != 'none' else '-'} | {c.definition} |")
    rows.append("")
    rows.append("`fate`: " + "; ".join(f"`{f}` {m}" for f, m in FATE_MEANINGS.items()) + ".")
    return "\n".join(rows)


__all__ = [
    "COLUMNS", "FATES", "FATE_MEANINGS", "FLAG_COLUMNS", "MEASURED_COLUMNS", "MODEL_COLUMNS", "NS_COLUMNS",
    "SETTLED_FATES", "SUMMARY_STATS", "UNKNOWN_INT", "Column", "columns", "markdown_table",
]


def update_readme(text: str) -> str:
    """``text`` (the README) with its generated column table replaced by :func:`markdown_table`'s.

    Run ``python -m hiltime.schema README.md`` after changing a column.
    """
    begin, end = "<!-- schema:measured", "<!-- /schema:measured -->"
    i = text.index("\n", text.index(begin)) + 1
    return text[:i] + markdown_table("measured") + "\n" + text[text.index(end):]


if __name__ == "__main__":
    import sys
    from pathlib import Path

    readme = Path(sys.argv[1])
    readme.write_text(update_readme(readme.read_text(encoding="utf-8")), encoding="utf-8")
