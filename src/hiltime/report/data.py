"""What a timing report is made of: :class:`ReportData`, filled by the analyzer.

The report only draws; every statistic it shows comes from here.  Times in
``rounds`` and ``clock`` are int64 nanoseconds; ``summary`` is the analyzer's
JSON summary (seconds, ``None`` = unknown).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import numpy.typing as npt
import pandas as pd

from .. import schema
from ..errors import ParameterError

if TYPE_CHECKING:
    from ..fitting.validate import Validation

#: Nanosecond columns of :attr:`ReportData.rounds` (nullable Int64, ``pd.NA`` = unknown).
NS_COLUMNS: tuple[str, ...] = schema.NS_COLUMNS
#: Boolean flag columns of :attr:`ReportData.rounds`.
FLAG_COLUMNS: tuple[str, ...] = schema.FLAG_COLUMNS
#: Every column :attr:`ReportData.rounds` must have.
REQUIRED_COLUMNS: tuple[str, ...] = ("round", *NS_COLUMNS, "fate", *FLAG_COLUMNS)
#: The values of the ``fate`` column (:data:`hiltime.schema.FATES`).
FATES: tuple[str, ...] = schema.FATES
#: A nanosecond column's name.
NsColumn = Literal[
    "t_PO", "t_PD", "t_BO", "t_BD", "t_apply", "dt_P", "dt_B", "dt_B_corr", "d_fwd", "d_rev",
    "T_d", "D_q1", "D_q2", "T_r", "T_e",
]


@dataclass
class ReportData:
    """Everything a timing report shows, as the analyzer measured it.

    Attributes
    ----------
    title : str
        Report title (first page).
    rig_name : str
        Name of the rig profile the captures come from.
    sources : dict of str to str
        File role (``"plant_pcap"``, ``"scope"`` ...) -> path, listed on the first page.
    summary : dict
        The analyzer's JSON summary (times in seconds, ``None`` = unknown): keys
        ``rounds``, ``sample_time_s``, ``clock``, ``delivery_s``, ``roundtrip_s``,
        ``queue_s``, ``exec_s``, ``counts``; further keys are listed generically.
    rounds : pandas.DataFrame
        One row per plant round, columns :data:`REQUIRED_COLUMNS` (ns as nullable
        Int64, ``pd.NA`` = unknown; ``fate`` str; flags bool).
    clock : dict
        ``t_ref_ns``, ``offset_ns``, ``fit_offset_ns`` (int64 arrays of equal length),
        ``drift_ppm``, ``offset_s`` (float) and ``steps`` (list of dicts with
        ``round``, ``ref_time_ns``, ``size_s``).  Empty when the clock is unknown.
    exec_ns : numpy.ndarray or None
        Every measured controller execution time (int64 ns); ``None`` without a scope.
    notes : list of str
        Warnings and damage found while reading, listed in the report.
    reasons : dict of str to str
        Optional: quantity (``"dt_B"``, ``"T_e"``, ``"clock"`` ...) -> why it is not
        measurable, shown instead of the generic explanation.

    Examples
    --------
    >>> import pandas as pd
    >>> d = ReportData("t", "rig", {}, {}, pd.DataFrame({c: [] for c in REQUIRED_COLUMNS}), {}, None, [])
    >>> d.n_rounds
    0
    """

    title: str
    rig_name: str
    sources: dict[str, str]
    summary: dict[str, Any]
    rounds: pd.DataFrame
    clock: dict[str, Any]
    exec_ns: npt.NDArray[np.int64] | None
    notes: list[str]
    reasons: dict[str, str] = field(default_factory=dict)
    #: The per-pulse control prediction table (:meth:`hiltime.quad.predict.ControlPrediction.to_pandas`);
    #: None: not a quadcopter run, and the control section is left out.
    control: pd.DataFrame | None = None
    #: The fitted model's validation (:class:`hiltime.fitting.validate.Validation`); None: the
    #: validation sections are left out.
    validation: Validation | None = None

    def __post_init__(self) -> None:
        missing = [c for c in REQUIRED_COLUMNS if c not in self.rounds.columns]
        if missing:
            raise ParameterError(f"ReportData.rounds: missing column(s) {', '.join(missing)}")
        if self.rounds["round"].isna().any():
            raise ParameterError("ReportData.rounds: column 'round' has unknown values")
        for c in NS_COLUMNS:
            col = self.rounds[c]
            if not pd.api.types.is_integer_dtype(col.dtype) and not col.isna().all():
                raise ParameterError(f"ReportData.rounds: column {c!r} is {col.dtype}, not int64 ns")
            if (col == schema.UNKNOWN_INT).any():
                raise ParameterError(f"ReportData.rounds: column {c!r} holds -1; unknown is pd.NA in a DataFrame")
        n_ref = len(self.clock.get("t_ref_ns", ()))
        for key in ("offset_ns", "fit_offset_ns"):
            if n_ref and key not in self.clock:
                raise ParameterError(f"ReportData.clock: t_ref_ns given without {key}")
            if key in self.clock and len(self.clock[key]) != n_ref:
                raise ParameterError(f"ReportData.clock: {key} and t_ref_ns differ in length")

    @property
    def n_rounds(self) -> int:
        """Number of plant rounds (rows of :attr:`rounds`)."""
        return len(self.rounds)

    @property
    def sample_time_ns(self) -> int | None:
        """The plant's sample time from the summary, in ns (``None`` if unknown)."""
        ts = self.summary.get("sample_time_s")
        return None if ts is None else int(round(float(ts) * 1e9))

    def round_numbers(self) -> npt.NDArray[np.float64]:
        """The ``round`` column as float64 (the x axis of every per-round plot)."""
        return self.rounds["round"].to_numpy(dtype=np.float64)

    def ns(self, column: NsColumn) -> npt.NDArray[np.float64]:
        """A nanosecond column as float64, NaN for unknown (``pd.NA`` in :attr:`rounds`).

        Raises
        ------
        ParameterError
            When ``column`` is not a nanosecond column of :mod:`hiltime.schema`.
        """
        if column not in NS_COLUMNS:
            raise ParameterError(f"ReportData.ns: {column!r} is not a nanosecond column ({', '.join(NS_COLUMNS)})")
        return self.rounds[column].to_numpy(dtype=np.float64, na_value=np.nan)

    def flag(self, column: str) -> npt.NDArray[np.bool_]:
        """A bool column (unknown counts as ``False``)."""
        return self.rounds[column].to_numpy(dtype=bool, na_value=False)

    def fate_is(self, *fates: str) -> npt.NDArray[np.bool_]:
        """Rows whose ``fate`` is one of ``fates``."""
        return self.rounds["fate"].isin(fates).to_numpy(dtype=bool)

