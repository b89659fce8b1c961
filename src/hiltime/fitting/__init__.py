"""Fit the latency model to captures, validate it, diagnose what it misses, predict remedies.

- :mod:`.observe`   the compared quantities, measured (analyzer) and simulated (model) alike
- :mod:`.gap`       the gap in [0, 1] between a measurement and a simulation
- :mod:`.fit`       parameter estimation, the thesis base model, model files
- :mod:`.catalog`   candidate effects (evidence, fit, add to the model)
- :mod:`.diagnose`  greedy effect search with a ledger
- :mod:`.validate`  replay and stochastic validation, report figures
- :mod:`.whatif`    predictions under another buffer size or sample time
"""

from __future__ import annotations

from .basics import base_model, estimate_basics, evaluate
from .diagnose import Ledger, LedgerStep, diagnose
from .fit import FittedModel, fit_model, load_model
from .gap import Gap, compute_gap
from .observe import (
    Measurement,
    Observables,
    load_measurement,
    measurement_from_analysis,
    observe_result,
)

__all__ = [
    "FittedModel", "Gap", "Ledger", "LedgerStep", "Measurement", "Observables", "base_model", "compute_gap",
    "diagnose", "estimate_basics", "evaluate", "fit_model", "load_measurement", "load_model",
    "measurement_from_analysis", "observe_result",
]
