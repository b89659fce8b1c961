"""Truth files next to a synthetic capture pair: what really happened, in ns.

``truth.json`` holds every parameter (model config, seed, clock, epoch start,
scope zero, MACs, counts, hiltime version); ``truth.parquet`` the model's
per-round table and ``truth_ticks.parquet`` its per-controller-tick table,
both in model time (int64 ns; true time for plant-side columns, the
controller's clock for controller-side ones).  A capture timestamp is
``epoch_start_ns`` + the model time in the capturing host's clock.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .. import __version__
from ..outdir import atomic_path, atomic_write_text


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.floating):
        return float(x)
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    return x


def table_frame(table: dict[str, np.ndarray]) -> pd.DataFrame:
    """A column dict -> DataFrame keeping int64 / bool dtypes."""
    return pd.DataFrame({k: np.asarray(v) for k, v in table.items()})


def write_truth_json(path: Path, doc: dict[str, Any]) -> None:
    """Write ``doc`` (plus ``hiltime_version``) as indented JSON."""
    full = {"hiltime_version": __version__, **doc}
    atomic_write_text(path, json.dumps(_jsonable(full), indent=2, sort_keys=False) + "\n")


def write_parquet(path: Path, table: dict[str, np.ndarray]) -> None:
    """Write a column dict as Parquet (pyarrow; delta-encoded integers + zstd: ~4x smaller).

    Examples
    --------
    >>> import tempfile, numpy as np, pandas as pd
    >>> p = Path(tempfile.mkdtemp()) / "t.parquet"
    >>> write_parquet(p, {"t": np.arange(3, dtype=np.int64) * 5_000_000, "ok": np.ones(3, bool)})
    >>> pd.read_parquet(p)["t"].tolist()
    [0, 5000000, 10000000]
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    df = table_frame(table)
    ints = [c for c in df.columns if df[c].dtype.kind in "iu"]
    with atomic_path(path) as tmp:
        pq.write_table(
            pa.Table.from_pandas(df, preserve_index=False),
            tmp,
            compression="zstd",
            compression_level=9,
            use_dictionary=[c for c in df.columns if c not in ints],
            column_encoding={c: "DELTA_BINARY_PACKED" for c in ints},
        )
