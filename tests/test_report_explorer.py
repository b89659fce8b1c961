"""The HTML round explorer's data: every round of a short run, a decimated long run that keeps its spikes."""

from __future__ import annotations

import json
import re

import numpy as np

from hiltime.report.example import example_report_data
from hiltime.report.explorer import (
    EVENT_FATES,
    SERIES,
    explorer_html,
    explorer_payload,
    kept_rounds,
)


def test_short_run_embeds_every_round_with_its_values() -> None:
    data = example_report_data(2_000, drift_ppm=-250.0, seed=4)
    p = explorer_payload(data)
    assert p["rounds"] == [int(r) for r in data.round_numbers()]
    t_r = next(s for s in p["series"] if s["key"] == "T_r")  # type: ignore[attr-defined]
    want = data.ns("T_r") / 1e6  # ms (the example's T_r are milliseconds)
    got = np.array([np.nan if v is None else v for v in t_r["values"]])
    assert t_r["unit"] == "ms"
    assert np.array_equal(np.isnan(got), np.isnan(want))
    assert np.nanmax(np.abs(got - want)) <= 0.5e-4 + 1e-12  # 0.1 µs: the printed resolution


def test_long_run_is_decimated_and_keeps_each_series_extremes() -> None:
    data = example_report_data(30_000, drift_ppm=-250.0, seed=5)
    keep = kept_rounds(data, max_points=4_000)
    assert keep.size <= 4_000 + 2 and keep[0] == 0 and keep[-1] == data.n_rounds - 1
    for col in SERIES:
        v = data.ns(col)
        if np.isfinite(v).any():
            assert int(np.nanargmax(v)) in set(keep.tolist()) and int(np.nanargmin(v)) in set(keep.tolist())


def test_block_is_valid_json_that_cannot_close_its_script() -> None:
    data = example_report_data(500, drift_ppm=40.0, seed=1)
    data.rounds.loc[3, "fate"] = "</script><b>"
    block = explorer_html(data)
    blob = re.search(r'<script type="application/json" id="explorer-data">(.*?)</script>', block, re.S)
    assert blob is not None and "</script><b>" not in blob.group(1)
    assert json.loads(blob.group(1))["fate"][3] == "</script><b>"


def test_lost_and_dropped_rounds_are_kept_and_marked() -> None:
    data = example_report_data(30_000, drift_ppm=-250.0, seed=5)
    events = np.flatnonzero(data.fate_is(*EVENT_FATES))
    assert events.size > 0
    keep = kept_rounds(data, max_points=4_000)
    assert set(events.tolist()) <= set(keep.tolist())
    p = explorer_payload(data, max_points=4_000)
    assert sum(f in EVENT_FATES for f in p["fate"]) == events.size  # type: ignore[attr-defined]
