"""The columns of a campaign's ``runs.parquet``: what a run's row holds (a leaf module).

:mod:`.runs` fills the rows, :mod:`.batch` writes the table and :mod:`.report` draws it;
each takes the column names from here.
"""

from __future__ import annotations

__all__ = ["COLUMNS", "COUNTS", "DIAGNOSE_COLUMNS", "QUANTILES", "QUANTITIES"]

#: The six event counts of an analysis, as the summary names them.
COUNTS = ("wire_loss_fwd", "wire_loss_rev", "controller_buffer_drops", "plant_buffer_drops",
          "controller_empty_reads", "plant_empty_reads")
#: Per-round quantities whose median and p99 go into the row: (column prefix, timeline column).
QUANTITIES = (("delivery", "T_d"), ("roundtrip", "T_r"), ("queue_controller", "D_q1"),
              ("queue_plant", "D_q2"), ("exec", None))
#: Columns of ``runs.parquet`` in order (``diagnose`` adds :data:`DIAGNOSE_COLUMNS`).
COLUMNS = ("run", "path", "status", "error", "rounds", "sample_time_s", "drift_ppm", "offset_s", "clock_steps",
           *(f"{q}_{s}_s" for q, _ in QUANTITIES for s in ("median", "p99")), *COUNTS,
           "warnings")
DIAGNOSE_COLUMNS = ("gap_initial", "gap_final", "effects", "unexplained")
#: Percentiles kept per quantity for the box plots: min, whiskers, quartiles, median, max.
QUANTILES = (0.0, 1.0, 25.0, 50.0, 75.0, 99.0, 100.0)
