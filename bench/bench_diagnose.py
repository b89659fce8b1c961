"""Benchmark of fit + diagnose on a 60-second capture pair, stage by stage.

The pair: ``hiltime simulate rigs/thesis-bbb.toml --model M`` for 12,000 rounds (60 s at
5 ms) of a model whose controller buffer really holds 2 packets (declared: 1), with the
plant at 4.9 ms (packets pile up at the controller) and delivery-time spikes.  Stages
timed: analyze (reading the captures, clock fit, timeline), fit (``fit_model``: the
thesis base plus every effect with evidence), diagnose (the ledger from the thesis base),
validate (replay + stochastic).  Target (issue 10): fit + diagnose (including the analysis)
<= 10 s on this machine.

Peer in the same run: each candidate is judged by simulating the model; the simulation
runs on the numba queue core (:func:`hiltime.model.run_engine`).  The same simulation on
the SimPy oracle (:func:`hiltime.model.run_oracle`) is timed and the ratio printed, with
the diagnose time the oracle would have needed for the same number of simulations.

Run: ``.venv/bin/python bench/bench_diagnose.py [--rounds 12000] [--keep DIR]``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import tempfile
import time
from pathlib import Path

from hiltime.cli import main as cli
from hiltime.fitting import diagnose, fit_model, load_measurement, pieces
from hiltime.fitting.observe import observe_result
from hiltime.fitting.validate import validate
from hiltime.model import ClockModel, ModelConfig, generate_trace, run_engine, run_oracle
from hiltime.model.effects import BufferDepth, DeliveryTail

TARGET_S = 10.0  # issue 10: fit + diagnose of a 60 s pair <= 10 s
RIG = Path(__file__).resolve().parents[1] / "rigs" / "thesis-bbb.toml"


def hidden_model() -> ModelConfig:
    return ModelConfig(
        plant_period_ns=4_900_000, controller_period_ns=5_000_000, plant_buffer=64, controller_buffer=1,
        clock=ClockModel(offset_ns=2_000_000_000, drift_ppm=-40.0), controller_phase_ns=2_500_000,
        delivery_fwd="gamma:min=150us,mean=200us,shape=2", delivery_rev="gamma:min=150us,mean=200us,shape=2",
        exec_plant="normal:mean=50us,std=5us", exec_controller="normal:mean=27us,std=1us",
        effects=(BufferDepth(controller=2), DeliveryTail(prob=0.003, extra="uniform:low=500us,high=2.5ms")),
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=12_000)
    ap.add_argument("--keep", metavar="DIR", help="keep the capture pair here")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(args.keep) if args.keep else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        model = work / "hidden-model.json"
        model.write_text(json.dumps({"model": hidden_model().to_dict()}))
        rig = work / "rig-4.9ms.toml"
        rig.write_text(RIG.read_text().replace("[plant]\n", "[plant]\nsample_time = 0.0049\n", 1))
        cap = work / "pair"
        t = time.perf_counter()
        rc = cli(["simulate", str(rig), "--model", str(model), "--rounds", str(args.rounds), "--seed", "3",
                  "--out", str(cap), "--quiet", "--force"])
        if rc:
            return rc
        print(f"simulate (capture pair, {args.rounds} rounds): {time.perf_counter() - t:7.2f} s (not counted)")

        n_sims = [0]
        real = pieces.simulate_observables
        # every module that runs the model for a comparison (they import the name)
        users = [importlib.import_module(f"hiltime.fitting.{name}") for name in ("basics", "diagnose", "validate")]

        def counting(*a, **k):  # type: ignore[no-untyped-def]
            n_sims[0] += 1
            return real(*a, **k)

        for mod in users:
            mod.simulate_observables = counting  # type: ignore[attr-defined]
        stages: dict[str, float] = {}
        cpu: dict[str, float] = {}

        def timed(name: str, fn):  # type: ignore[no-untyped-def]
            t, c = time.perf_counter(), time.process_time()
            out = fn()
            stages[name], cpu[name] = time.perf_counter() - t, time.process_time() - c
            return out

        m = timed("analyze", lambda: load_measurement(cap))
        fm = timed("fit", lambda: fit_model(m))
        n_before = n_sims[0]
        led = timed("diagnose", lambda: diagnose(m))
        diag_sims = n_sims[0] - n_before
        v = timed("validate", lambda: validate(m, fm.config))
        for mod in users:
            mod.simulate_observables = real  # type: ignore[attr-defined]
        for k, s in stages.items():
            print(f"{k:9s}: {s:7.2f} s wall, {cpu[k]:7.2f} s cpu")
        total = stages["analyze"] + stages["fit"] + stages["diagnose"]
        total_cpu = cpu["analyze"] + cpu["fit"] + cpu["diagnose"]
        # on a machine shared with other work the wall time measures the others too: the target
        # is judged on this process's CPU time (one core), the wall time is printed beside it
        print(f"analyze + fit + diagnose: {total:.2f} s wall, {total_cpu:.2f} s cpu (target <= {TARGET_S:.0f} s "
              f"on one core) -> {'OK' if total_cpu <= TARGET_S else 'SLOW'}")
        print(f"ledger: {led.named}, gap {led.gap_initial:.3f} -> {led.gap_final:.3f}; "
              f"replay agreement T_r {100 * v.replay.agreement['T_r']:.2f} %")

        # peer: one simulation of the fitted model, numba engine vs SimPy oracle
        cfg = fm.config
        trace = generate_trace(cfg, m.n_rounds, 1)
        run_engine(trace, cfg)  # compiled already; warm
        t = time.perf_counter()
        for _ in range(3):
            observe_result(run_engine(trace, cfg))
        eng = (time.perf_counter() - t) / 3
        t = time.perf_counter()
        observe_result(run_oracle(trace, cfg))
        ora = time.perf_counter() - t
        print(f"one simulation of {m.n_rounds} rounds: engine {eng * 1e3:.1f} ms, SimPy oracle {ora * 1e3:.0f} ms "
              f"-> engine {ora / eng:.0f}x faster")
        print(f"diagnose ran {diag_sims} simulations: with the oracle ~{stages['diagnose'] + diag_sims * (ora - eng):.0f} s "
              f"instead of {stages['diagnose']:.1f} s")
        return 0 if total_cpu <= TARGET_S else 1


if __name__ == "__main__":
    sys.exit(main())
