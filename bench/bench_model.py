"""Throughput benchmark of the latency model's queue core.

One thesis-like configuration (5 ms both sides, plant buffer 8, controller buffer
1, -40 ppm drift, shifted-gamma delivery 150/200 us, 0.5 % delivery spikes of
1-3 ms, 1 % loss each way, process stalls on both hosts: the plant on 0.1 % of its
ticks for 6-24 ms, catching up; the controller on 0.1 % for 6-12 ms, skipping).  Peers
in the same run, on the same trace:

* ``engine``  :func:`hiltime.model.run_engine` (numba) on all N rounds;
* ``oracle``  :func:`hiltime.model.run_oracle` (SimPy) on the first ``--oracle-rounds``
              rounds of the same trace (a slice; rounds/s extrapolated to N, which is
              fair because the oracle's cost is linear in the rounds);
* ``simulate`` trace generation + engine (what :func:`hiltime.model.simulate` costs).

The engine's and the oracle's tables are compared on the slice (must be identical).
Target: engine >= 5,000,000 rounds/s on one core and >= 100x the oracle.
Exit status 1 if the tables differ.

Run: ``.venv/bin/python bench/bench_model.py [--rounds 1000000] [--oracle-rounds 20000] [--repeat 3]``.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from hiltime.model import ClockModel, ModelConfig, generate_trace, run_engine, run_oracle
from hiltime.model.effects import DeliveryTail, Stall
from hiltime.model.result import CTRL_COLUMNS, ROUND_COLUMNS

TARGET_RPS = 5_000_000
TARGET_RATIO = 100.0


def config() -> ModelConfig:
    return ModelConfig(
        plant_period_ns=5_000_000, controller_period_ns=5_000_000, plant_buffer=8, controller_buffer=1,
        clock=ClockModel(offset_ns=123_456_789, drift_ppm=-40.0), controller_phase_ns=1_300_000,
        delivery_fwd="gamma:min=150us,mean=200us,shape=2", delivery_rev="gamma:min=150us,mean=200us,shape=2",
        loss_fwd=0.01, loss_rev=0.01,
        effects=(DeliveryTail(prob=0.005, extra="uniform:low=1ms,high=3ms"),
                 Stall(prob=0.001, length="uniform:low=6ms,high=24ms", host="plant", policy="catch-up",
                       spacing="uniform:low=70us,high=160us"),
                 Stall(prob=0.001, length="uniform:low=6ms,high=12ms", host="controller", policy="skip")),
    )


def best_of(fn, repeat: int) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    """Best (CPU seconds of this process, wall seconds) over ``repeat`` runs.

    CPU time is what "rounds/s on one core" means on a shared machine; the wall
    time is printed too."""
    best_cpu = best_wall = float("inf")
    for _ in range(repeat):
        c0, w0 = time.process_time(), time.perf_counter()
        fn()
        best_cpu = min(best_cpu, time.process_time() - c0)
        best_wall = min(best_wall, time.perf_counter() - w0)
    return best_cpu, best_wall


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=1_000_000)
    ap.add_argument("--oracle-rounds", type=int, default=20_000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    cfg = config()
    n = args.rounds

    t0 = time.perf_counter()
    run_engine(generate_trace(cfg, 100, args.seed), cfg)  # numba: load from cache or compile
    warm = time.perf_counter() - t0

    t_gen, w_gen = best_of(lambda: generate_trace(cfg, n, args.seed), 1)
    trace = generate_trace(cfg, n, args.seed)
    t_eng, w_eng = best_of(lambda: run_engine(trace, cfg), args.repeat)

    part = trace.head(args.oracle_rounds)
    box: list = []
    t_orc, w_orc = best_of(lambda: box.append(run_oracle(part, cfg)), 1)
    orc = box[0]
    eng_part = run_engine(part, cfg)
    same = all(np.array_equal(eng_part.rounds[c], orc.rounds[c]) for c in ROUND_COLUMNS) and all(
        np.array_equal(eng_part.controller_ticks[c], orc.controller_ticks[c]) for c in CTRL_COLUMNS)

    rps_eng = n / t_eng
    rps_orc = part.n_rounds / t_orc
    rps_sim = n / (t_gen + t_eng)
    print(f"configuration: {n:,} rounds ({n * 5e-3 / 3600:.2f} h at 5 ms), {trace.n_ctrl:,} controller ticks")
    print(f"numba warm-up (cache load or compile): {warm:.2f} s")
    print(f"{'implementation':<12} {'rounds':>10} {'cpu s':>8} {'wall s':>8} {'rounds/s (cpu)':>15} {'vs oracle':>10}")
    print(f"{'engine':<12} {n:>10,} {t_eng:>8.3f} {w_eng:>8.3f} {rps_eng:>15,.0f} {rps_eng / rps_orc:>9.0f}x"
          f"   (best of {args.repeat})")
    print(f"{'simulate':<12} {n:>10,} {t_gen + t_eng:>8.3f} {w_gen + w_eng:>8.3f} {rps_sim:>15,.0f} "
          f"{rps_sim / rps_orc:>9.0f}x   (generate {t_gen:.3f} s + engine)")
    print(f"{'oracle':<12} {part.n_rounds:>10,} {t_orc:>8.3f} {w_orc:>8.3f} {rps_orc:>15,.0f} {1:>9.0f}x   "
          f"(SimPy, slice of the first {part.n_rounds:,} rounds; extrapolated to {n:,}: {n / rps_orc:.0f} s)")
    print(f"engine == oracle on the slice: {'yes' if same else 'NO'}")
    print(f"target engine >= {TARGET_RPS:,} rounds/s: {'met' if rps_eng >= TARGET_RPS else 'MISSED'}; "
          f">= {TARGET_RATIO:.0f}x oracle: {'met' if rps_eng / rps_orc >= TARGET_RATIO else 'MISSED'}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
