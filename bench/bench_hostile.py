"""Benchmark: hostile captures against the clean one (issue 9 §1).

Each hostile class is a copy of a bundled capture directory edited the way a bit flip or a
stray packet would (:mod:`hiltime.synth.hostile`): one extra plant packet whose round
counter reads 2e6, 1e8 or 1e12; one plant record timestamped three years late; the plant's
counter jumping by 1e9 halfway and counting on from there.  Each runs `hiltime analyze`
(JSON summary) and `hiltime fit` in a fresh process under an address-space limit (so that a
run asking for terabytes fails instead of taking the machine) and a timeout; the table gives
exit code, peak RSS (from the kernel, wait4) and wall seconds, and the ratio to the clean
capture measured in the same run.  Target: peak memory <= 1.5x and time <= 2x the clean's
(time as CPU seconds, user + system: on a shared machine the wall time says more about the
neighbours than about hiltime; wall seconds are printed too).

Also a bit flip in one reply's ``seq`` and in one plant packet's ``consumed`` (set aside
since issue 9's last part).  ``--before REV`` runs every case a second time with hiltime as
of git revision REV (``git archive``, run from a temporary copy of its ``src``): the table
then gives, per class, before and after side by side (exit code, peak MB, CPU s), each
against the clean capture under the same code.

Usage: .venv/bin/python bench/bench_hostile.py [--capture captures/sim-slow] [--limit-gb 6]
       [--timeout 300] [--commands analyze,fit] [--repeat 2] [--sigint] [--before REV]
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from hiltime.synth.hostile import counter_jump, extra_round, stray_field, timestamp_off  # noqa: E402

HILTIME = [sys.executable, "-m", "hiltime.cli"]


def run(cmd: list[str], limit_bytes: int, timeout: float,
        env: dict[str, str] | None = None) -> tuple[int | str, float, float, str, float]:
    """Exit code (or 'timeout'), peak RSS (MB), wall seconds, the last stderr line and CPU seconds
    (user + system: what the machine's other load does not change much) of one child."""

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (limit_bytes, limit_bytes))

    t0 = time.perf_counter()
    with tempfile.TemporaryFile() as err:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err, preexec_fn=limit, env=env)
        deadline = t0 + timeout
        status = None
        while status is None:
            pid, st, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                status = st
                break
            if time.perf_counter() > deadline:
                proc.kill()
                _, st, usage = os.wait4(proc.pid, 0)
                status = -1
                break
            time.sleep(0.02)
        dt = time.perf_counter() - t0
        err.seek(0)
        lines = [ln for ln in err.read().decode(errors="replace").splitlines() if ln.strip()]
    code: int | str = "timeout" if status == -1 else os.waitstatus_to_exitcode(status)
    cpu = usage.ru_utime + usage.ru_stime
    return code, usage.ru_maxrss / 1024.0, dt, (lines[-1][:90] if lines else ""), cpu


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--capture", default="captures/sim-slow")
    ap.add_argument("--limit-gb", type=float, default=6.0, help="address-space limit per run (GiB)")
    ap.add_argument("--timeout", type=float, default=300.0, help="seconds per run")
    ap.add_argument("--commands", default="analyze,fit")
    ap.add_argument("--repeat", type=int, default=2, help="runs per case; the least time and memory count")
    ap.add_argument("--sigint", action="store_true", help="also: Ctrl-C latency of each command on the clean capture")
    ap.add_argument("--before", metavar="REV", help="also run each case with hiltime as of git revision REV")
    args = ap.parse_args()
    src = ROOT / args.capture
    limit = int(args.limit_gb * 2**30)
    with tempfile.TemporaryDirectory(prefix="hiltime-hostile-") as tmp:
        w = Path(tmp)
        cases = {
            "clean": _copy(src, w / "clean"),
            "round 2e6": extra_round(src, w / "r2e6", 2_000_000),
            "round 1e8": extra_round(src, w / "r1e8", 10**8),
            "round 1e12": extra_round(src, w / "r1e12", 10**12),
            "timestamp +3 years": timestamp_off(src, w / "ts", 3.0),
            "counter jump 1e9": counter_jump(src, w / "jump", 10**9),
            "seq 2^40 (plant in)": stray_field(src, w / "seq", "seq", 2**40),
            "consumed 2^40": stray_field(src, w / "cons", "consumed", 2**40),
        }
        cmds = args.commands.split(",")
        codes: dict[str, dict[str, str] | None] = {"after": None}
        if args.before:
            old = w / "before"
            old.mkdir()
            archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.before, "src"], check=True,
                                     capture_output=True).stdout
            subprocess.run(["tar", "-x", "-C", str(old)], input=archive, check=True)
            codes = {"before": {**os.environ, "PYTHONPATH": str(old / "src")}, **codes}
        # warm the numba cache so that the runs measure hiltime, not the compiler
        for env in codes.values():
            for c in cmds:
                run(_cmd(c, cases["clean"], w), limit, args.timeout, env)
        print(f"capture {args.capture}, RLIMIT_AS {args.limit_gb:g} GiB, timeout {args.timeout:g} s"
              + (f"; before = {args.before}, after = the working tree" if args.before else ""))
        print(f"{'case':20s} {'command':8s} {'code':6s} {'exit':>7s} {'peak MB':>8s} {'x clean':>7s} {'wall s':>7s} "
              f"{'cpu s':>7s} {'x clean':>7s}  last stderr line")
        base: dict[tuple[str, str], tuple[float, float, float]] = {}
        ok = True
        for name, d in cases.items():
            for c in cmds:
                for which, env in codes.items():
                    runs = [run(_cmd(c, d, w), limit, args.timeout, env) for _ in range(max(args.repeat, 1))]
                    code, last = runs[0][0], runs[0][3]
                    mb, dt, cpu = (min(r[k] for r in runs) for k in (1, 2, 4))  # type: ignore[type-var]
                    if name == "clean":
                        base[(which, c)] = (mb, dt, cpu)
                    bm, _, bc = base[(which, c)]
                    rm, rc = mb / bm, cpu / bc
                    if which == "after" and name != "clean" and (code not in (0, 2) or rm > 1.5 or rc > 2.0):
                        ok = False
                    print(f"{name:20s} {c:8s} {which:6s} {code!s:>7s} {mb:8.0f} {rm:7.2f} {dt:7.2f} {cpu:7.2f} "
                          f"{rc:7.2f}  {last}")
        print("target (after: peak <= 1.5x, CPU time <= 2x, exit 0 or 2):", "met" if ok else "NOT met")
        if args.sigint:
            for c in cmds:
                full = base[("after", c)][2]  # CPU seconds of the clean run
                lat = [_sigint(_cmd(c, cases["clean"], w), f * full) for f in (0.2, 0.4, 0.6, 0.8)]
                print(f"Ctrl-C {c:8s}: exit codes {[x[0] for x in lat]}, from SIGINT to exit: wall s "
                      f"{', '.join(f'{x[1]:.2f}' for x in lat)}; cpu s {', '.join(f'{x[2]:.2f}' for x in lat)} "
                      "(target <= 1 s)")
    return 0 if ok else 1


def _cpu_s(pid: int) -> float:
    """CPU seconds (user + system) used so far by a running process (from /proc)."""
    with open(f"/proc/{pid}/stat") as fh:
        f = fh.read().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def _sigint(cmd: list[str], after_s: float) -> tuple[int | str, float, float]:
    """Exit code, wall seconds and CPU seconds of the child from SIGINT to its exit, SIGINT sent
    once the child has used ``after_s`` CPU seconds (the CPU figures are what the machine's
    load does not stretch)."""
    import signal

    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    while proc.poll() is None and _cpu_s(proc.pid) < after_s:  # a moment of the run, in CPU
        time.sleep(0.01)
    t0 = time.perf_counter()
    if proc.poll() is not None:
        return "done", 0.0, 0.0
    c0 = _cpu_s(proc.pid)
    proc.send_signal(signal.SIGINT)
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    return proc.returncode, time.perf_counter() - t0, usage.ru_utime + usage.ru_stime - c0


def _copy(src: Path, dst: Path) -> Path:
    dst.mkdir(parents=True)
    for f in src.iterdir():
        if f.is_file():
            (dst / f.name).write_bytes(f.read_bytes())
    return dst


def _cmd(command: str, d: Path, w: Path) -> list[str]:
    out = w / f"{d.name}-{command}.json"
    if command == "analyze":
        return [*HILTIME, "analyze", str(d), "--json", str(out), "--force", "--quiet"]
    if command == "fit":
        return [*HILTIME, "fit", str(d), "--out", str(out), "--force", "--quiet"]
    raise SystemExit(f"unknown command {command!r}")


if __name__ == "__main__":
    raise SystemExit(main())
