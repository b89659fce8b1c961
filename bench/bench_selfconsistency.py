"""Self-consistency sweep: ``hiltime diagnose`` on ``hiltime simulate`` output (issue 10 §3).

For every bundled rig profile (``rigs/*.toml``), a new user's rig (plant buffer 8,
controller 1, f64 payload with round/consumed/seq, 192.168.7.x, ``--drift-ppm 37``, 20,000
rounds) and rigs with small receive buffers on either side (thesis-bbb with plant/controller
buffers 1/1, 2/1, 1/2, 2/2, 8/2), ``--seeds`` seeds of the *default* simulation each.  The
default simulation contains delivery spikes (``--spikes 0.002:...``) and the clock drift the
thesis base already models, so a correct diagnosis names at most ``delivery-tail`` and never
ends with "an unknown effect remains".  Prints one line per run and a summary; exit status 1
if any run is unknown or names an effect the simulation lacks.

Run: ``.venv/bin/python bench/bench_selfconsistency.py [--seeds 20] [--rounds N] [--only NAME]``
(about 5 s per run on this machine: the full sweep of 9 rigs x 20 seeds takes ~15 min).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from hiltime.cli import main as cli
from hiltime.fitting import diagnose, load_measurement

ROOT = Path(__file__).resolve().parents[1]
ALLOWED = {"delivery-tail"}  # what the default simulation contains beyond the thesis base

USER_RIG = (ROOT / "tests" / "data" / "rigs" / "myrig.toml").read_text()  # the test's user rig


def rigs(work: Path) -> dict[str, tuple[Path, list[str]]]:
    """name -> (rig profile, extra simulate options)."""
    out: dict[str, tuple[Path, list[str]]] = {}
    for p in sorted((ROOT / "rigs").glob("*.toml")):
        out[p.stem] = (p, [])
    user = work / "user.toml"
    user.write_text(USER_RIG)
    out["user-rig"] = (user, ["--drift-ppm", "37", "--rounds", "20000"])
    bbb = (ROOT / "rigs" / "thesis-bbb.toml").read_text()
    for pb, cb in ((1, 1), (2, 1), (1, 2), (2, 2), (8, 2)):
        text = _with_buffers(bbb, pb, cb)
        p = work / f"bbb-p{pb}-c{cb}.toml"
        p.write_text(text)
        out[p.stem] = (p, [])
    return out


def _with_buffers(text: str, plant: int, controller: int) -> str:
    lines, section = [], ""
    for line in text.splitlines():
        s = line.strip()
        if s.startswith("["):
            section = s
        if s.startswith("receive_buffer") and section in ("[plant]", "[controller]"):
            line = f"receive_buffer = {plant if section == '[plant]' else controller}"
        lines.append(line)
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--rounds", type=int, help="override the rounds of every rig (default: simulate's)")
    ap.add_argument("--only", action="append", help="only this rig (repeatable)")
    args = ap.parse_args(argv)
    bad = 0
    total = 0
    t_all = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for name, (rig, extra) in rigs(work).items():
            if args.only and name not in args.only:
                continue
            for seed in range(args.first_seed, args.first_seed + args.seeds):
                out = work / f"{name}-{seed}"
                opts = list(extra)
                if args.rounds:
                    opts = [o for i, o in enumerate(opts) if o != "--rounds" and (i == 0 or opts[i - 1] != "--rounds")]
                    opts += ["--rounds", str(args.rounds)]
                t = time.perf_counter()
                rc = cli(["simulate", str(rig), "--out", str(out), "--seed", str(seed), "--quiet", *opts])
                if rc:
                    print(f"{name} seed {seed}: simulate failed ({rc})")
                    bad += 1
                    continue
                led = diagnose(load_measurement(out))
                wrong = set(led.named) - ALLOWED
                ok = not led.unexplained and not wrong
                total += 1
                bad += not ok
                print(f"{name:14s} seed {seed:3d}: {'ok   ' if ok else 'WRONG'} named {led.named or '-'} "
                      f"gap {led.gap_initial:.3f} -> {led.gap_final:.3f}{' UNKNOWN' if led.unexplained else ''}"
                      f"  ({time.perf_counter() - t:.1f} s)", flush=True)
                if not ok:
                    print("    " + led.text().replace("\n", "\n    "))
    print(f"{total - bad} of {total} runs name only what the simulation contains and are never unknown "
          f"({time.perf_counter() - t_all:.0f} s)")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
