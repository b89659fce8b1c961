"""Write the per-round table (``--rounds-out``): Parquet with the schema in its field metadata, or CSV.

Each Parquet field carries its :class:`hiltime.schema.Column` description (``unit``,
``clock``, ``definition``, ``unknown``) as field metadata, so that a reader of the file
alone knows what every column means; unknown values are Parquet nulls.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import AnalysisError
from ..outdir import atomic_path
from ..schema import COLUMNS

if TYPE_CHECKING:  # pandas and pyarrow load in ~0.5 s and ~150 MB: only when a table is written
    import pandas as pd
    import pyarrow as pa


def rounds_arrow(df: pd.DataFrame) -> pa.Table:
    """The per-round DataFrame as an Arrow table whose fields carry the schema's metadata.

    Raises
    ------
    AnalysisError
        When a column is not in :data:`hiltime.schema.COLUMNS` (a writer may emit only those).
    """
    import pyarrow as pa

    unknown = [c for c in df.columns if c not in COLUMNS]
    if unknown:
        raise AnalysisError(f"per-round table: column(s) {', '.join(map(str, unknown))} not in hiltime.schema")
    table = pa.Table.from_pandas(df, preserve_index=False)
    fields = [f.with_metadata({k.encode(): v.encode() for k, v in COLUMNS[f.name].metadata().items()})
              for f in table.schema]
    return table.cast(pa.schema(fields, metadata=table.schema.metadata))


def write_rounds(df: pd.DataFrame, path: str | Path) -> Path:
    """Write ``df`` (one row per round) atomically as ``.parquet`` or ``.csv``.

    Examples
    --------
    >>> import pandas as pd, pyarrow.parquet as pq, tempfile, os
    >>> p = os.path.join(tempfile.mkdtemp(), "r.parquet")
    >>> _ = write_rounds(pd.DataFrame({"round": [0, 1], "T_r": pd.array([5, None], dtype="Int64")}), p)
    >>> pq.read_schema(p).field("T_r").metadata[b"unit"]
    b'ns'
    """
    p = Path(path)
    if p.suffix not in (".parquet", ".csv"):
        raise AnalysisError(f"{p}: --rounds-out must end in .parquet or .csv")
    with atomic_path(p) as tmp:  # the temporary file keeps the suffix
        if p.suffix == ".parquet":
            import pyarrow.parquet as pq

            pq.write_table(rounds_arrow(df), tmp)
        else:
            df.to_csv(tmp, index=False)
    return p
