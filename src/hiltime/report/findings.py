"""The findings of a report in sentences, and one table of key figures (the report's first page).

Every number comes from the analyzer's JSON summary (:attr:`ReportData.summary`) or,
for the shares of the round-trip time, from the round table of :class:`ReportData`
(means over the rounds where every part is known: ``T_r = T_e + T_d + D_q1 + D_q2``
holds round by round, Eq. 3.2, so the shares add up).  A finding carries the values
it prints (``Finding.numbers``) so that tests can hold the text to the summary.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .data import ReportData
from .summary import Table

#: A validation gap above this is "not explained" (the level ``hiltime diagnose`` uses).
UNEXPLAINED_GAP = 0.02
#: Gap terms named when the model does not explain the measurement.
WORST_TERMS = 3
#: Parts of the round-trip time (Eq. 3.2): column -> words.
PARTS: dict[str, str] = {
    "T_e": "execution in the controller (T_e)",
    "T_d": "delivery on the wire, both ways (T_d)",
    "D_q1": "waiting in the controller's input buffer (D_q1)",
    "D_q2": "waiting in the plant's input buffer (D_q2)",
}
UNKNOWN = "unknown"
#: Warnings quoted in the findings (the notes list every one).
MAX_WARNINGS = 3


@dataclass(frozen=True)
class Finding:
    """One sentence (or a few) of the first page.

    Attributes
    ----------
    topic : str
        ``"clock"``, ``"latency"``, ``"events"``, ``"model"``, ``"control"`` or ``"warnings"``.
    text : str
        The finding in words, with its numbers and units.
    numbers : dict
        The values printed in ``text``, by name, as printed (rounded), for tests.
    """

    topic: str
    text: str
    numbers: dict[str, Any] = field(default_factory=dict)


def _num(value: Any) -> float | None:
    if value is None or isinstance(value, bool):
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if np.isfinite(v) else None


def _ms(seconds: float) -> str:
    return f"{seconds * 1e3:.3f} ms"


def _minus(text: str) -> str:
    return text.replace("-", "−")


def _clock(s: Mapping[str, Any], data: ReportData) -> Finding:
    clock = s.get("clock") or {}
    drift = _num(clock.get("drift_ppm"))
    ts = _num(s.get("sample_time_s"))
    steps = clock.get("steps") or []
    if drift is None:
        why = data.reasons.get("clock", "it needs forward packets captured at both ends")
        return Finding("clock", f"The controller clock's drift is unknown: {why}.", {"drift_ppm": None})
    d = round(drift, 3)
    nums: dict[str, Any] = {"drift_ppm": d}
    if d == 0:
        text = "The controller clock keeps the plant's pace (drift 0.000 ppm): the two loops keep their phase."
    else:
        slower = drift < 0
        text = (f"The controller clock runs {abs(d):.3f} ppm {'slower' if slower else 'faster'} than the plant's "
                f"(drift {_minus(f'{d:+.3f}')} ppm).")
        if ts:
            period = ts / (abs(drift) * 1e-6)
            rounds = 1.0 / (abs(drift) * 1e-6)
            nums |= {"slip_period_s": float(f"{period:.4g}"), "slip_rounds": float(f"{rounds:.4g}")}
            event = ("a sensor packet too many reaches the controller, dropped at its full buffer, and the plant "
                     "once reads an empty buffer" if slower else
                     "the controller once finds its buffer empty, and the plant receives a command too many")
            text += (f" The two loops slip by one sample period T_s = {ts * 1e3:g} ms every T_s/|drift| = "
                     f"{period:.4g} s ({rounds:.4g} rounds): each time, {event}.")
    if steps:
        sizes = ", ".join("round {}: {} ms".format(st.get("round", "?"), _minus(f"{float(st['size_s']) * 1e3:+.3f}"))
                          for st in steps[:4] if _num(st.get("size_s")) is not None)
        more = f" and {len(steps) - 4} more" if len(steps) > 4 else ""
        text += f" The controller clock stepped {len(steps)} time(s) ({sizes}{more})."
        nums["steps"] = len(steps)
    return Finding("clock", text, nums)


def latency_shares(data: ReportData) -> tuple[dict[str, float], int, bool] | None:
    """Mean of each part of T_r over the rounds where all are known, in ns.

    Returns ``(part -> mean ns, rounds used, execution measured)`` or ``None`` when no
    round has every part.  Without execution times (no scope) the execution share is
    what T_r leaves after T_d, D_q1 and D_q2 (Eq. 3.2), and says so.
    """
    cols = {c: data.ns(c) for c in ("T_r", "T_e", "T_d", "D_q1", "D_q2")}
    base = np.isfinite(cols["T_r"]) & np.isfinite(cols["T_d"]) & np.isfinite(cols["D_q1"]) & np.isfinite(cols["D_q2"])
    with_te = base & np.isfinite(cols["T_e"])
    measured = bool(with_te.any())
    ok = with_te if measured else base
    n = int(ok.sum())
    if n == 0:
        return None
    means = {c: float(cols[c][ok].mean()) for c in ("T_d", "D_q1", "D_q2")}
    t_r = float(cols["T_r"][ok].mean())
    means["T_e"] = float(cols["T_e"][ok].mean()) if measured else t_r - sum(means.values())
    return {c: means[c] for c in PARTS}, n, measured


def rounded_percent(parts: Mapping[str, float], digits: int = 1) -> dict[str, float]:
    """Shares in percent rounded to ``digits`` so that the printed shares add up to exactly 100
    (largest remainder).  Negative parts count as 0."""
    clipped = {k: max(v, 0.0) for k, v in parts.items()}
    total = sum(clipped.values())
    if total <= 0:
        return dict.fromkeys(parts, 0.0)
    unit = 10 ** digits
    raw = {k: v / total * 100 * unit for k, v in clipped.items()}
    floor = {k: int(np.floor(v)) for k, v in raw.items()}
    left = 100 * unit - sum(floor.values())
    for k in sorted(raw, key=lambda k: raw[k] - floor[k], reverse=True)[:left]:
        floor[k] += 1
    return {k: floor[k] / unit for k in parts}


def _latency(s: Mapping[str, Any], data: ReportData) -> Finding:
    rt = s.get("roundtrip_s") or {}
    med = _num(rt.get("median"))
    shares = latency_shares(data)
    if med is None or shares is None:
        why = data.reasons.get("T_r", "T_r needs the plant-side capture of both directions")
        return Finding("latency", f"Where the latency comes from is unknown: {why}.", {})
    means, n, measured = shares
    pct = rounded_percent(means)
    ts = _num(s.get("sample_time_s"))
    order = sorted(PARTS, key=lambda k: -pct[k])
    parts = []
    for k in order:
        word = PARTS[k] if (k != "T_e" or measured) else "execution and the rest (no scope: T_e not measured apart)"
        parts.append(f"{word} {pct[k]:.1f} % ({means[k] / 1e6:.3f} ms)")
    samples = f" = {med / ts:.2f} T_s" if ts else ""
    p99 = _num(rt.get("p99"))
    text = (f"The round-trip time T_r, from a sensor packet leaving the plant to the send of the round that "
            f"applies its command, is {_ms(med)} (median{samples}"
            + (f"; p99 {_ms(p99)}" if p99 is not None else "") + "). "
            f"Of its mean over the {n} rounds where every part is known: " + "; ".join(parts) + ".")
    top = order[0]
    if top in ("D_q1", "D_q2"):
        text += (f" Most of it is buffering, not the network: a packet waits in the "
                 f"{'controller' if top == 'D_q1' else 'plant'}'s buffer until that loop's next tick.")
    nums = {"roundtrip_median_ms": round(med * 1e3, 3), "shares_pct": pct, "rounds": n}
    return Finding("latency", text, nums)


_EVENT_KEYS = (
    ("wire_loss_fwd", "lost on the wire plant → controller"),
    ("wire_loss_rev", "lost on the wire controller → plant"),
    ("controller_buffer_drops", "dropped at the full controller buffer"),
    ("plant_buffer_drops", "dropped at the full plant buffer"),
    ("controller_empty_reads", "empty reads by the controller"),
    ("plant_empty_reads", "empty reads by the plant"),
)


def _events(s: Mapping[str, Any]) -> Finding:
    counts = s.get("counts") or {}
    n_rounds = s.get("rounds")
    known = {k: counts.get(k) for k, _ in _EVENT_KEYS}
    listed = [f"{'unknown' if v is None else v} {w}" for (k, w), v in zip(_EVENT_KEYS, known.values(), strict=True)]
    text = (f"Of {n_rounds} plant rounds: " + ", ".join(listed) + ".")
    wire = [known[k] for k in ("wire_loss_fwd", "wire_loss_rev")]
    buf = [known[k] for k in ("controller_buffer_drops", "plant_buffer_drops", "controller_empty_reads", "plant_empty_reads")]
    wire_n = sum(v for v in wire if isinstance(v, int))
    buf_n = sum(v for v in buf if isinstance(v, int))
    drift = _num((s.get("clock") or {}).get("drift_ppm"))
    causes = []
    if wire_n:
        causes.append(f"{wire_n} packet(s) never arrived (the network lost them)")
    if buf_n:
        if drift is not None and drift != 0 and isinstance(n_rounds, int):
            slips = n_rounds * abs(drift) * 1e-6
            why = (f"the drift alone slips the loops {slips:.3g} time(s) over {n_rounds} rounds"
                   + ("; the rest are most likely packets that jitter carries across the other loop's tick, "
                      "read one period late or two in one period (hiltime diagnose tells)"
                      if buf_n > 2 * max(slips, 1.0) else ", which accounts for them"))
        else:
            why = "jitter carries packets across the other loop's tick"
        causes.append(f"the buffer events come from the two unsynchronized loops: {why}")
    if None in wire + buf:
        causes.append("the counts marked unknown cannot be told from these captures")
    if not causes:
        causes.append("no packet was lost, dropped or missed")
    text += " " + "; ".join(causes)[0].upper() + "; ".join(causes)[1:] + "."
    return Finding("events", text, {k: v for k, v in known.items()})


def _sentence(words: str) -> str:
    """``words`` as a sentence: capital first, full stop last (a ledger's finding is a clause)."""
    w = words.strip()
    return (w[:1].upper() + w[1:] + ("" if w.endswith((".", "!", "?")) else ".")) if w else w


def _model(s: Mapping[str, Any]) -> Finding | None:
    v = s.get("validation")
    diag = s.get("diagnosis")
    if not v and not diag:
        return None
    nums: dict[str, Any] = {}
    text = ""
    gap = _num((v or {}).get("gap"))
    if gap is not None:
        nums["gap"] = round(gap, 3)
        agree = _num(((v or {}).get("replay") or {}).get("agreement", {}).get("T_r"))
        replay = ""
        if agree is not None:
            digits = 1  # enough digits that a round that differs never reads as 100 %
            while agree < 1 and round(100 * agree, digits) >= 100 and digits < 6:
                digits += 1
            nums["replay_T_r_pct"] = round(100 * agree, digits)
            replay = (f" Replayed through the fitted queues, the measured arrivals give the measured T_r "
                      f"in {100 * agree:.{digits}f} % of rounds.")
        if gap <= UNEXPLAINED_GAP:
            text = (f"The fitted latency model explains the measurement: validation gap {gap:.3f} (at most "
                    f"{UNEXPLAINED_GAP}; 0 = a simulation is indistinguishable from the captures, 1 = nothing alike)."
                    + replay)
        else:
            terms = (v or {}).get("gap_terms") or {}
            worst = sorted(((k, float(t)) for k, t in terms.items() if _num(t)), key=lambda kv: -kv[1])[:WORST_TERMS]
            nums["worst_terms"] = [k for k, _ in worst]
            text = (f"The fitted latency model does not fully explain the measurement: validation gap {gap:.3f} "
                    f"(above {UNEXPLAINED_GAP}; 0 = indistinguishable, 1 = nothing alike)." + replay)
            if worst:
                text += " What remains is largest in " + ", ".join(f"{k} {t:.3f}" for k, t in worst) + "."
    if isinstance(diag, Mapping):
        words = [_sentence(str(st.get("explanation"))) for st in diag.get("steps") or [] if st.get("explanation")]
        sentence = (diag.get("where") or {}).get("sentence")
        frm = f" (from the {diag['base']} model)" if diag.get("base") else ""
        if words:
            text += f" Diagnosis{frm}: " + " ".join(words)
        elif not diag.get("steps") and not diag.get("unexplained") and "steps" in diag:
            text += f" Diagnosis{frm}: no effect is missing; the base model explains the captures."
        if sentence:
            text += " " + str(sentence)
        if diag.get("effects"):
            nums["diagnosis_effects"] = list(diag["effects"])
    elif gap is not None and gap > UNEXPLAINED_GAP:
        text += " `hiltime diagnose` names the effect behind it."
    return Finding("model", text.strip(), nums) if text else None


def _control(s: Mapping[str, Any]) -> Finding | None:
    c = s.get("control")
    if not c:
        return None
    lat = [x for x in (_num(v) for v in c.get("latency_samples") or []) if x is not None]
    rise, over = _num(c.get("mae_rise_time_s")), _num(c.get("mae_overshoot_pct"))
    text = f"Control: {c.get('pulses')} roll pulses on the trajectory"
    if lat:
        text += f", each under a measured latency of {min(lat):.2f} to {max(lat):.2f} samples"
    text += (". Read from the SIL curve at that latency, the predicted response misses the measured one by "
             f"{'unknown' if rise is None else f'{rise * 1e3:.2f} ms'} in rise time and "
             f"{'unknown' if over is None else f'{over:.1f} %'} in overshoot (mean absolute error).")
    return Finding("control", text, {"pulses": c.get("pulses"),
                                      "mae_rise_time_ms": None if rise is None else round(rise * 1e3, 2),
                                      "mae_overshoot_pct": None if over is None else round(over, 1)})


def _warnings(s: Mapping[str, Any]) -> Finding:
    w = [str(x) for x in s.get("warnings") or []]
    if not w:
        return Finding("warnings", "No warnings: nothing in these captures made a result doubtful.", {"warnings": 0})
    shown = w[:MAX_WARNINGS]
    more = f" … and {len(w) - MAX_WARNINGS} more (all are in the notes)" if len(w) > MAX_WARNINGS else ""
    return Finding("warnings", f"{len(w)} warning(s): " + " | ".join(shown) + more, {"warnings": len(w)})


def findings(data: ReportData) -> list[Finding]:
    """The report's findings in order: clock, latency, events, model, control, warnings.

    Examples
    --------
    >>> [f.topic for f in findings(data)]  # doctest: +SKIP
    ['clock', 'latency', 'events', 'model', 'control', 'warnings']
    """
    s = data.summary
    out = [_clock(s, data), _latency(s, data), _events(s)]
    out += [f for f in (_model(s), _control(s)) if f is not None]
    out.append(_warnings(s))
    return out


def _stat(stats: Mapping[str, Any] | None, keys: Sequence[str], scale: float, digits: int) -> str:
    stats = stats or {}
    cells = []
    for k in keys:
        v = _num(stats.get(k))
        cells.append(f"{k} {UNKNOWN if v is None else f'{v * scale:.{digits}f}'}")
    return " · ".join(cells)


def key_figures(data: ReportData) -> Table:
    """One table of key figures, each quantity in a fixed unit (times of the loop in ms,
    wire and execution times in µs, drift in ppm)."""
    s = data.summary
    clock = s.get("clock") or {}
    drift = _num(clock.get("drift_ppm"))
    ts = _num(s.get("sample_time_s"))
    counts = s.get("counts") or {}
    queue = s.get("queue_s") or {}
    rows: list[tuple[str, str, str]] = [
        ("plant rounds", str(s.get("rounds", data.n_rounds)), ""),
        ("sample time T_s", UNKNOWN if ts is None else f"{ts * 1e3:g}", "ms"),
        ("clock drift", UNKNOWN if drift is None else _minus(f"{drift:+.3f}"), "ppm"),
        ("clock steps", str(len(clock.get("steps") or [])), ""),
        ("round-trip time T_r", _stat(s.get("roundtrip_s"), ("median", "p99", "max"), 1e3, 3), "ms"),
        ("waiting, controller buffer D_q1", _stat(queue.get("controller"), ("mean", "max"), 1e3, 3), "ms"),
        ("waiting, plant buffer D_q2", _stat(queue.get("plant"), ("mean", "max"), 1e3, 3), "ms"),
        ("delivery time T_d (both ways)", _stat(s.get("delivery_s"), ("median", "p99", "max"), 1e6, 1), "µs"),
        ("execution time T_e", _stat(s.get("exec_s"), ("median", "max"), 1e6, 1), "µs"),
    ]
    for k, words in _EVENT_KEYS:
        v = counts.get(k)
        rows.append((words, UNKNOWN if v is None else str(v), "rounds"))
    v = s.get("validation") or {}
    if _num(v.get("gap")) is not None:
        rows.append(("model validation gap (0 = same, 1 = nothing alike)", f"{float(v['gap']):.3f}", ""))
    c = s.get("control") or {}
    if c:
        rise, over = _num(c.get("mae_rise_time_s")), _num(c.get("mae_overshoot_pct"))
        rows.append(("control: rise time, mean abs error", UNKNOWN if rise is None else f"{rise * 1e3:.2f}", "ms"))
        rows.append(("control: overshoot, mean abs error", UNKNOWN if over is None else f"{over:.1f}", "%"))
    rows.append(("warnings", str(len(s.get("warnings") or [])), ""))
    return Table("Key figures", ("quantity", "value", "unit"), rows)
