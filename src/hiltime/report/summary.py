"""The counts-and-statistics table, from the analyzer's JSON summary (nothing is computed here)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from .data import ReportData

UNKNOWN = "—"
#: Clock steps listed one by one (the rest are counted).
MAX_STEPS = 12

#: Summary groups of times in seconds -> (label, symbol).
_TIME_GROUPS: dict[str, tuple[str, str]] = {
    "delivery_s": ("Delivery time", "T_d"),
    "roundtrip_s": ("Round-trip time", "T_r"),
    "exec_s": ("Execution time", "T_e"),
}
_QUEUES: dict[str, tuple[str, str]] = {
    "controller": ("Queuing, controller buffer", "D_q1"),
    "plant": ("Queuing, plant buffer", "D_q2"),
}
_COUNTS: dict[str, str] = {
    "wire_loss_fwd": "Lost on the wire, plant → controller",
    "wire_loss_rev": "Lost on the wire, controller → plant",
    "controller_buffer_drops": "Dropped at the full controller buffer",
    "plant_buffer_drops": "Dropped at the full plant buffer",
    "controller_empty_reads": "Controller read an empty buffer",
    "plant_empty_reads": "Plant read an empty buffer",
}
# sources and notes are shown on their own (ReportData.sources, .notes)
_KNOWN = {"rounds", "sample_time_s", "clock", "queue_s", "counts", "sources", "notes", *_TIME_GROUPS}


@dataclass(frozen=True)
class Table:
    """One table of the report: a caption, column headings and rows of strings."""

    caption: str
    header: tuple[str, ...]
    rows: Sequence[tuple[str, ...]]


def _unit_for(values: list[Any]) -> tuple[str, float]:
    """Display unit for times in seconds: µs below 1 ms, ms below 1 s, else s."""
    top = max((abs(float(v)) for v in values if v is not None), default=0.0)
    if top < 1e-3:
        return "µs", 1e6
    if top < 1.0:
        return "ms", 1e3
    return "s", 1.0


def _fmt(value: Any, scale: float = 1.0, digits: int = 4) -> str:
    if value is None:
        return UNKNOWN
    if isinstance(value, bool) or isinstance(value, int) and scale == 1.0:
        return str(value)
    try:
        v = float(value) * scale
    except (TypeError, ValueError):
        return str(value)
    if v != v:  # NaN
        return UNKNOWN
    return f"{v:.{digits}g}"


#: Statistic columns of the latency table, in order.
STAT_COLUMNS: tuple[str, ...] = ("median", "mean", "p99", "max")


def _with_unit(text: str, unit: str) -> str:
    return text if text == UNKNOWN else f"{text} {unit}"


def _stats_row(label: str, symbol: str, stats: Mapping[str, Any] | None) -> tuple[str, ...]:
    stats = stats or {}
    unit, scale = _unit_for(list(stats.values()))
    extra = [f"{k} {_fmt(v, scale)}" for k, v in stats.items() if k not in STAT_COLUMNS]
    cells = tuple(_fmt(stats.get(k), scale) for k in STAT_COLUMNS)
    return (f"{label} {symbol}", *cells, unit if stats else "", ", ".join(extra))


def _flatten(prefix: str, value: Any, seconds: bool = False) -> list[tuple[str, str]]:
    """key.path -> value rows of a nested summary entry; a key ending in ``_s`` holds seconds."""
    if isinstance(value, Mapping):
        return [row for k, v in value.items()
                for row in _flatten(f"{prefix}.{k}" if prefix else str(k), v, seconds or str(k).endswith("_s"))]
    if isinstance(value, list):  # an empty list is known to be empty (no warnings), not unknown
        return [(prefix, ", ".join(str(v) for v in value) if value else "none")]
    if seconds and isinstance(value, int | float) and not isinstance(value, bool):
        unit, scale = _unit_for([value])
        return [(prefix, _with_unit(_fmt(value, scale), unit))]
    return [(prefix, _fmt(value))]


#: Caption of the TIMESYNC comparison (a MAVLink run whose flight stack exchanged TIMESYNC).
TIMESYNC_CAPTION = "Clock: the flight stack's TIMESYNC against hiltime"


def _signed(value: Any, scale: float = 1.0, digits: int = 4) -> str:
    text = _fmt(value, scale, digits)
    return text if text == UNKNOWN or text.startswith("-") else "+" + text


def timesync_table(s: Mapping[str, Any]) -> Table | None:
    """TIMESYNC's drift and offset beside hiltime's, with TIMESYNC's bounds (None: no exchanges).

    The drift is compared (TIMESYNC's minus hiltime's, against the bound its round trips
    allow); TIMESYNC's offset is between the two applications' clocks, not the captures',
    so its difference from hiltime's is not taken.
    """
    sync = ((s.get("protocol") or {}).get("timesync")) or {}
    if not sync.get("exchanges"):
        return None
    clock = s.get("clock") or {}
    ounit, oscale = _unit_for([sync.get("offset_s")])
    bunit, bscale = _unit_for([sync.get("offset_bound_s")])
    cunit, cscale = _unit_for([clock.get("offset_s")])
    runit, rscale = _unit_for([sync.get("round_trip_median_s")])
    rows = [
        ("exchanges (used)", f"{_fmt(sync.get('exchanges'))} ({_fmt(sync.get('used'))})", "", "", ""),
        ("round trip, median", _with_unit(_fmt(sync.get("round_trip_median_s"), rscale), runit), "", "", ""),
        ("drift", _with_unit(_fmt(sync.get("drift_ppm"), digits=6), "ppm"),
         _with_unit(_fmt(clock.get("drift_ppm"), digits=6), "ppm"),
         _with_unit(_signed(sync.get("minus_capture_drift_ppm")), "ppm"),
         _with_unit("±" + _fmt(sync.get("resolution_ppm")), "ppm") if sync.get("resolution_ppm") is not None else UNKNOWN),
        ("offset", _with_unit(_fmt(sync.get("offset_s"), oscale), ounit),
         _with_unit(_fmt(clock.get("offset_s"), cscale, digits=8), cunit),
         "other clocks",
         _with_unit("±" + _fmt(sync.get("offset_bound_s"), bscale), bunit) if sync.get("offset_bound_s") is not None else UNKNOWN),
    ]
    return Table(TIMESYNC_CAPTION, ("quantity", "TIMESYNC", "hiltime", "difference", "TIMESYNC bound"), rows)


def summary_tables(data: ReportData) -> list[Table]:
    """The report's tables: run, clock, latency statistics, counts (and any other summary keys).

    Examples
    --------
    >>> [t.caption for t in summary_tables(data)]  # doctest: +SKIP
    ['Run', 'Clock', 'Latency statistics', 'Counts']
    """
    s = data.summary
    run = Table("Run", ("quantity", "value"), [
        ("rig", data.rig_name),
        ("plant rounds", _fmt(s.get("rounds", data.n_rounds))),
        ("sample time T_s", _with_unit(_fmt(s.get("sample_time_s"), 1e3), "ms")),
    ])
    clock = s.get("clock") or {}
    steps = clock.get("steps") or []
    clock_rows = [
        ("drift", _with_unit(_fmt(clock.get("drift_ppm"), digits=6), "ppm")),
        ("offset", _with_unit(_fmt(clock.get("offset_s"), digits=8), "s")),
        ("clock steps", str(len(steps))),
    ]
    for st in steps[:MAX_STEPS]:
        size = st.get("size_s")
        sign = "+" if size is not None and float(size) > 0 else ""
        clock_rows.append((f"  step at round {st.get('round', UNKNOWN)}", _with_unit(sign + _fmt(size, 1e3), "ms")))
    if len(steps) > MAX_STEPS:
        clock_rows.append((f"  … and {len(steps) - MAX_STEPS} more steps", ""))
    tables = [run, Table("Clock (controller against plant)", ("quantity", "value"), clock_rows)]
    sync = timesync_table(s)
    if sync is not None:
        tables.append(sync)
    stats = [_stats_row(*_TIME_GROUPS[k], s.get(k)) for k in ("delivery_s", "roundtrip_s")]
    queue = s.get("queue_s") or {}
    stats += [_stats_row(*_QUEUES[k], queue.get(k)) for k in ("controller", "plant")]
    stats += [_stats_row(*_TIME_GROUPS["exec_s"], s.get("exec_s"))]
    header: tuple[str, ...] = ("quantity", *STAT_COLUMNS, "unit")
    if any(row[-1] for row in stats):
        header += ("other",)
    else:
        stats = [row[:-1] for row in stats]
    tables.append(Table("Latency statistics", header, stats))
    counts = s.get("counts") or {}
    count_rows = [(label, _fmt(counts.get(k))) for k, label in _COUNTS.items()]
    count_rows += [(k, _fmt(v)) for k, v in counts.items() if k not in _COUNTS]
    tables.append(Table("Counts", ("event", "count"), count_rows))
    shown = dict(s)
    if sync is not None:  # its table shows TIMESYNC
        shown["protocol"] = {k: v for k, v in s["protocol"].items() if k != "timesync"}
    other = [row for k, v in shown.items() if k not in _KNOWN for row in _flatten(k, v, k.endswith("_s"))]
    if other:
        tables.append(Table("Other summary values", ("key", "value"), other))
    return tables
