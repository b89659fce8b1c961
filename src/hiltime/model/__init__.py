"""The latency model of network-based HIL simulation (thesis §3.2-3.4).

Two periodic processes on unrelated clocks exchange packets through finite FIFO
receive buffers.  The model has two stages:

1. **trace generation** (random draws; the effects live here):
   :func:`generate_trace` turns a :class:`ModelConfig` and a seed into a
   :class:`Trace` — tick times, execution times, arrival times, loss flags, all in
   true time.  :func:`trace_from_measurements` builds one from measured arrays.
2. **queue core** (deterministic): :func:`run_engine` (numba) and
   :func:`run_oracle` (SimPy, an independent implementation used as the test
   oracle) turn a trace into a :class:`ModelResult`.

Examples
--------
>>> from hiltime.model import ModelConfig, ClockModel, simulate
>>> cfg = ModelConfig(5_000_000, 5_000_000, plant_buffer=8, controller_buffer=1,
...                   clock=ClockModel(drift_ppm=-40.0))
>>> res = simulate(cfg, n_rounds=2000, seed=1)
>>> df = res.to_pandas()
>>> bool((df["T_r"][df["applied"]] > 0).all())
True
"""

from __future__ import annotations

from .clock import ClockModel
from .config import ModelConfig
from .distribution import Distribution
from .effects import EFFECTS, CoreParams, Effect
from .engine import run_engine
from .oracle import run_oracle
from .result import ModelResult
from .trace import Trace, generate_trace, trace_from_measurements


def simulate(config: ModelConfig, n_rounds: int, seed: int) -> ModelResult:
    """Generate a trace from ``config`` and ``seed`` and run the fast engine on it.

    Examples
    --------
    >>> from hiltime.model import ModelConfig, simulate
    >>> simulate(ModelConfig(5_000_000, 5_000_000), 100, seed=0).n_rounds
    100
    """
    return run_engine(generate_trace(config, n_rounds, seed), config)


__all__ = [
    "EFFECTS",
    "ClockModel",
    "CoreParams",
    "Distribution",
    "Effect",
    "ModelConfig",
    "ModelResult",
    "Trace",
    "generate_trace",
    "run_engine",
    "run_oracle",
    "simulate",
    "trace_from_measurements",
]
