"""False names and weak effects (issue 10 §2): diagnosis on simulated captures, many seeds.

* ``clean``: ``--clean`` seeds (default 50) of a clean thesis-like pair (5 ms, plant buffer 64,
  controller 1, drift drawn in [-200, 200] ppm, shifted-gamma delivery 150/200 us, no spikes,
  no loss): diagnosis must name nothing and never end "unknown".
* ``weak``: ``--weak`` seeds (default 10) of each weak effect — delivery spikes on 0.4 % of
  the packets, 0.3 % wire loss each way, a 0.3 ms clock step: it must be named (alone) and
  the gap must shrink at least fivefold; the smallest shrink is printed.

5,000 rounds (25 s at 5 ms) per pair, as in the tests.  Exit status 1 on any failure.
Run: ``.venv/bin/python bench/bench_false_names.py [--clean 50] [--weak 10]`` (~2 s per pair).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from hiltime.cli import main as cli
from hiltime.fitting import diagnose, load_measurement
from hiltime.model import ClockModel, ModelConfig
from hiltime.model.effects import DeliveryTail, Effect

RIG = """\
name = "bench"
sample_time = 0.005
[plant]
address = "10.0.0.1"
port = 25000
receive_buffer = 64
[controller]
address = "10.0.0.2"
port = 25001
receive_buffer = 1
[payload.plant_to_controller]
round = { offset = 0, type = "u32", endian = "little" }
consumed = { offset = 4, type = "u32", endian = "little" }
[payload.controller_to_plant]
round = { offset = 0, type = "u32", endian = "little" }
seq = { offset = 4, type = "u32", endian = "little" }
"""


def model(drift: float = -40.0, loss: float = 0.0, steps: tuple[tuple[int, int], ...] = (),
          effects: tuple[Effect, ...] = ()) -> ModelConfig:
    return ModelConfig(
        plant_period_ns=5_000_000, controller_period_ns=5_000_000, plant_buffer=64, controller_buffer=1,
        clock=ClockModel(offset_ns=1_500_000_000, drift_ppm=drift, steps=steps), controller_phase_ns=2_500_000,
        delivery_fwd="gamma:min=150us,mean=200us,shape=2", delivery_rev="gamma:min=150us,mean=200us,shape=2",
        loss_fwd=loss, loss_rev=loss, exec_plant="normal:mean=50us,std=5us",
        exec_controller="normal:mean=27us,std=1us", effects=effects)


WEAK: dict[str, tuple[Callable[[], ModelConfig], str]] = {
    "spikes 0.4 %": (lambda: model(effects=(DeliveryTail(prob=0.004, extra="uniform:low=300us,high=2.8ms"),)),
                     "delivery-tail"),
    "wire loss 0.3 %": (lambda: model(loss=0.003), "wire-loss"),
    "clock step 0.3 ms": (lambda: model(steps=((12_000_000_000, 300_000),)), "clock-step"),
}


def run(work: Path, cfg: ModelConfig, seed: int) -> object:
    work.mkdir(parents=True, exist_ok=True)
    (work / "m.json").write_text(json.dumps({"model": cfg.to_dict()}))
    (work / "rig.toml").write_text(RIG)
    out = work / "cap"
    rc = cli(["simulate", str(work / "rig.toml"), "--model", str(work / "m.json"), "--rounds", "5000",
              "--seed", str(seed), "--out", str(out), "--no-background", "--quiet", "--force"])
    if rc:
        raise SystemExit(f"simulate failed ({rc})")
    return diagnose(load_measurement(out))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clean", type=int, default=50)
    ap.add_argument("--weak", type=int, default=10)
    args = ap.parse_args(argv)
    bad = 0
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        rng = np.random.default_rng(2026)
        false = 0
        for i in range(args.clean):
            seed = 1000 + i
            drift = float(rng.uniform(-200, 200))
            led = run(work / f"clean{i}", model(drift=drift), seed)
            wrong = bool(led.named) or led.unexplained  # type: ignore[attr-defined]
            false += wrong
            print(f"clean seed {seed} ({drift:+.0f} ppm): {'WRONG' if wrong else 'ok   '} named "
                  f"{led.named or '-'} gap {led.gap_final:.4f}{' UNKNOWN' if led.unexplained else ''}",  # type: ignore[attr-defined]
                  flush=True)
        print(f"clean: {false} of {args.clean} seeds name something or end unknown")
        bad += false
        for name, (make, effect) in WEAK.items():
            shrinks, finals, misses = [], [], 0
            for i in range(args.weak):
                led = run(work / f"weak{i}", make(), 2000 + i)
                ok = led.named == [effect] and not led.unexplained  # type: ignore[attr-defined]
                shrink = led.gap_initial / max(led.gap_final, 1e-6)  # type: ignore[attr-defined]
                ok = ok and shrink >= 5
                misses += not ok
                shrinks.append(shrink)
                finals.append(led.gap_final)  # type: ignore[attr-defined]
                if not ok:
                    print(f"  {name} seed {2000 + i}: WRONG named {led.named} shrink {shrink:.1f}x")  # type: ignore[attr-defined]
            print(f"weak {name}: named with shrink >= 5x in {args.weak - misses} of {args.weak} seeds; "
                  f"smallest shrink {min(shrinks):.1f}x (final gaps <= {max(finals):.4f}; a final gap of 0 "
                  f"counts as 1e-6)", flush=True)
            bad += misses
    print(f"total {time.perf_counter() - t0:.0f} s; {'all ok' if not bad else f'{bad} failures'}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
