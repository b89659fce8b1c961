"""hiltime: timing analysis of network-based hardware-in-the-loop simulation.

The public API (imported on first use, so that ``import hiltime`` stays light):

- :func:`analyze` a capture directory or pair -> :class:`Analysis` (``.rounds``, ``.summary``,
  ``.warnings``, ``.write_report()``), as ``hiltime analyze`` measures it;
- :func:`read_capture` a pcap/pcapng file -> :class:`~hiltime.io.capture.CaptureTable`
  (``.to_pandas()``: one row per record); :func:`read_scope` a scope CSV;
- :func:`simulate` a synthetic capture pair with known truth; :func:`fit` the latency model;
  :func:`diagnose` the effects the model misses -> :class:`~hiltime.fitting.Ledger`;
- :func:`whatif` the latency under another buffer or sample time -> :class:`WhatIf`;
  :func:`predict_control` a quadcopter run's pulse responses from its latency -> :class:`ControlPrediction`;
- :func:`batch` many runs on Dask -> :class:`Campaign`; :func:`sweep` the model over a grid -> :class:`Sweep`;
- rig profiles (:func:`load_rig`) and the error family (:class:`HiltimeError` ...).

The layers below: the latency model (:mod:`hiltime.model`), synthetic pairs
(:mod:`hiltime.synth`), readers (:mod:`hiltime.io`), the analyzer (:mod:`hiltime.analysis`),
the pipeline of later stages (:mod:`hiltime.pipeline`) and reports (:mod:`hiltime.report`).

Examples
--------
>>> import hiltime
>>> a = hiltime.analyze("captures/sim-slow")    # doctest: +SKIP
>>> a.summary["clock"]["drift_ppm"]             # doctest: +SKIP
-40.0
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

__version__ = "0.1.0"

from .errors import (
    AnalysisError,
    CaptureFormatError,
    HiltimeError,
    HiltimeWarning,
    InputFileError,
    OptionError,
    OutputError,
    ParameterError,
    RigError,
    RigProfileError,
    ScopeFormatError,
)
from .rig import FieldSpec, Host, PayloadLayout, RigProfile, load_rig, parse_rig

if TYPE_CHECKING:
    from .analysis import Analysis
    from .api import (
        analyze,
        batch,
        diagnose,
        fit,
        predict_control,
        read_capture,
        read_scope,
        sweep,
        whatif,
    )
    from .campaign import Campaign, Sweep
    from .fitting import Ledger
    from .fitting.whatif import WhatIf
    from .quad.predict import ControlPrediction
    from .simulation import simulate

#: Public name -> the module that defines it (imported on first use: pandas, numba ... load then).
_LAZY = {
    "analyze": ".api",
    "diagnose": ".api",
    "fit": ".api",
    "read_capture": ".api",
    "read_scope": ".api",
    "whatif": ".api",
    "batch": ".api",
    "sweep": ".api",
    "Campaign": ".campaign",
    "Sweep": ".campaign",
    "predict_control": ".api",
    "WhatIf": ".fitting.whatif",
    "ControlPrediction": ".quad.predict",
    "simulate": ".simulation",
    "Analysis": ".analysis",
    "Ledger": ".fitting",
}

__all__ = [
    "Analysis",
    "AnalysisError",
    "Campaign",
    "CaptureFormatError",
    "ControlPrediction",
    "FieldSpec",
    "HiltimeError",
    "HiltimeWarning",
    "Host",
    "InputFileError",
    "Ledger",
    "OptionError",
    "OutputError",
    "ParameterError",
    "PayloadLayout",
    "RigError",
    "RigProfile",
    "RigProfileError",
    "ScopeFormatError",
    "Sweep",
    "WhatIf",
    "__version__",
    "analyze",
    "batch",
    "diagnose",
    "fit",
    "load_rig",
    "parse_rig",
    "predict_control",
    "read_capture",
    "read_scope",
    "simulate",
    "sweep",
    "whatif",
]


def __getattr__(name: str) -> object:
    """Import a public name's module on first use (PEP 562)."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'hiltime' has no attribute {name!r}")
    value = getattr(importlib.import_module(module, __name__), name)
    globals()[name] = value  # once: later look-ups are plain attribute reads
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
