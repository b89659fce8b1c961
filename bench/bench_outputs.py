"""Benchmark: the output and bad-value classes of issue 9 §2, §3, §5, before and after.

Each case runs ``hiltime`` in a fresh process (address space limited, timeout) against the
source tree given by ``--src`` (default: this checkout's ``src``; give an older checkout's
``src`` to see "before"), and reports exit code, peak RSS (wait4), wall seconds, whether a
traceback was printed, what the case checks afterwards (a symlink's target written? the old
file intact? leftovers?), and the last stderr line.

Usage: .venv/bin/python bench/bench_outputs.py [--src DIR] [--limit-gb 6] [--timeout 120]
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LOOPBACK = str(ROOT / "rigs" / "loopback.toml")


def child(cmd: list[str], src: str, limit: int, timeout: float, cwd: Path,
          sigint_after: float | None = None) -> tuple[int | str, float, float, str, bool]:
    env = {**os.environ, "PYTHONPATH": src}

    def pre() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))

    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "hiltime.cli", *cmd], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, preexec_fn=pre, env=env, cwd=cwd)
    killer = threading.Timer(timeout, os.kill, (proc.pid, signal.SIGKILL))
    killer.start()
    if sigint_after is not None:
        time.sleep(sigint_after)
        os.kill(proc.pid, signal.SIGINT)  # not send_signal: its poll() may reap the child before wait4
    assert proc.stderr is not None
    err = proc.stderr.read()
    _, status, ru = os.wait4(proc.pid, 0)  # the peak RSS of this child alone
    killer.cancel()
    proc.returncode = os.waitstatus_to_exitcode(status)
    rc: int | str = "timeout" if time.monotonic() - t0 >= timeout else proc.returncode
    wall = time.monotonic() - t0
    peak = ru.ru_maxrss / 1024
    text = err.decode(errors="replace").strip()
    return rc, peak, wall, (text.splitlines() or [""])[-1][:110], "Traceback" in text


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--src", default=str(ROOT / "src"))
    ap.add_argument("--limit-gb", type=float, default=6.0)
    ap.add_argument("--timeout", type=float, default=120.0)
    a = ap.parse_args()
    limit = int(a.limit_gb * 2**30)
    work = Path(tempfile.mkdtemp(prefix="bench-outputs-"))
    pair = work / "pair"
    subprocess.run([sys.executable, "-m", "hiltime.cli", "simulate", LOOPBACK, "--rounds", "20000", "--seed", "3",
                    "--out", str(pair), "--quiet", "--no-scope"], check=True, env={**os.environ, "PYTHONPATH": a.src})

    cases: list[tuple[str, Callable[[Path], tuple[list[str], Callable[[], str], float | None]]]] = []

    def case(name: str) -> Callable[[Callable[[Path], tuple[list[str], Callable[[], str], float | None]]], None]:
        def reg(f: Callable[[Path], tuple[list[str], Callable[[], str], float | None]]) -> None:
            cases.append((name, f))
        return reg

    @case("§2 dangling symlink at --json")
    def _(d: Path) -> tuple[list[str], Callable[[], str], float | None]:
        (d / "s.json").symlink_to(d / "planted-target")
        return (["analyze", str(pair), "--json", str(d / "s.json"), "--no-validate", "-q"],
                lambda: f"target written: {(d / 'planted-target').exists()}", None)

    @case("§2 live symlink at --json, --force")
    def _(d: Path) -> tuple[list[str], Callable[[], str], float | None]:
        (d / "victim").write_text("precious")
        (d / "s.json").symlink_to(d / "victim")
        return (["analyze", str(pair), "--json", str(d / "s.json"), "--no-validate", "-q", "--force"],
                lambda: f"target intact: {(d / 'victim').read_text() == 'precious'}, link kept: {(d / 's.json').is_symlink()}", None)

    @case("§2 --html a --pdf a")
    def _(d: Path) -> tuple[list[str], Callable[[], str], float | None]:
        return (["analyze", str(pair), "--html", str(d / "a"), "--pdf", str(d / "a"), "--no-validate", "-q"],
                lambda: f"files: {sorted(p.name for p in d.iterdir())}", None)

    @case("§2 --json X --rounds-out X")
    def _(d: Path) -> tuple[list[str], Callable[[], str], float | None]:
        return (["analyze", str(pair), "--json", str(d / "x.csv"), "--rounds-out", str(d / "x.csv"), "--no-validate", "-q"],
                lambda: f"files: {sorted(p.name for p in d.iterdir())}", None)

    for frac in (0.35, 0.6, 0.85):
        @case(f"§2 SIGINT at {frac:.0%} of analyze")
        def _(d: Path, frac: float = frac) -> tuple[list[str], Callable[[], str], float | None]:
            return (["analyze", str(pair), "--json", str(d / "s.json"), "--rounds-out", str(d / "r.parquet"),
                     "--pdf", str(d / "r.pdf"), "--no-validate", "-q"],
                    lambda: f"left: {sorted(p.name for p in d.iterdir())}", frac)

    @case("§2 full disk, --force over an old JSON+CSV")
    def _(d: Path) -> tuple[list[str], Callable[[], str], float | None]:
        disk = d / "disk"
        disk.mkdir()
        if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(disk)], capture_output=True).returncode:
            return (["--version"], lambda: "skipped: cannot mount a tmpfs", None)
        (disk / "s.json").write_text("old")
        (disk / "r.csv").write_text("old")
        st = os.statvfs(disk)
        (disk / "fill").write_bytes(b"\0" * (st.f_bavail * st.f_frsize - 8192))

        def after() -> str:
            ok = (disk / "s.json").read_text() == "old" and (disk / "r.csv").read_text() == "old"
            subprocess.run(["umount", "-l", str(disk)], capture_output=True)
            return f"old files intact: {ok}"
        return (["analyze", str(pair), "--json", str(disk / "s.json"), "--rounds-out", str(disk / "r.csv"),
                 "--no-validate", "-q", "--force"], after, None)

    @case("§3 directory as --json with --force")
    def _(d: Path) -> tuple[list[str], Callable[[], str], float | None]:
        (d / "adir").mkdir()
        return (["analyze", str(pair), "--json", str(d / "adir"), "--no-validate", "-q", "--force"], lambda: "", None)

    @case("§3 --json under /proc")
    def _(d: Path) -> tuple[list[str], Callable[[], str], float | None]:
        return (["analyze", str(pair), "--json", "/proc/hiltime.json", "--no-validate", "-q"], lambda: "", None)

    for name, argv in (
        ("§3 simulate --offset inf", ["simulate", LOOPBACK, "--rounds", "50", "--offset", "inf"]),
        ("§3 simulate --offset 1e300", ["simulate", LOOPBACK, "--rounds", "50", "--offset", "1e300"]),
        ("§3 simulate --clock-step 1:inf", ["simulate", LOOPBACK, "--rounds", "50", "--clock-step", "1:inf"]),
        ("§3 simulate --seed -1", ["simulate", LOOPBACK, "--rounds", "50", "--seed", "-1"]),
        ("§3 rig run --duration inf", ["rig", "run", LOOPBACK, "--duration", "inf"]),
        ("§3 rig run --impair delay=inf", ["rig", "run", LOOPBACK, "--impair", "delay=inf"]),
        ("§3 rig run --clock-step inf:1ms", ["rig", "run", LOOPBACK, "--clock-step", "inf:1ms"]),
        ("§3 scopeinfo --min-glitch inf", ["scopeinfo", str(ROOT / "captures/sim-slow/scope.csv"), "--min-glitch", "inf"]),
        ("§3 control predict --latency 0..2^63", ["control", "predict", str(ROOT / "captures/rig-quadcopter"), "--latency", f"0..{2**63}"]),
        ("§5 rig run --spin 5ms (= T_s) at SCHED_FIFO", ["rig", "run", LOOPBACK, "--spin", "5ms", "--duration", "2s"]),
        ("§5 rig run --rt-priority 1000", ["rig", "run", LOOPBACK, "--rt-priority", "1000", "--duration", "2s"]),
    ):
        @case(name)
        def _(d: Path, argv: list[str] = argv) -> tuple[list[str], Callable[[], str], float | None]:
            out = ["--out", str(d / "o")]
            if argv[:2] == ["rig", "run"] and "--spin" not in argv and "--rt-priority" not in argv:
                (d / "o").mkdir()
                (d / "o" / "rig.toml").write_text("blocks the run if the value passes")  # never start a rig
            elif argv[:2] == ["rig", "run"]:
                (d / "o").mkdir()
                (d / "o" / "rig.toml").write_text("blocks the run if the value passes")
            return ([*argv, *out] if argv[0] in ("simulate", "rig", "control") else argv,
                    lambda: "", None)

    @case("§3 profile sample_time = inf")
    def _(d: Path) -> tuple[list[str], Callable[[], str], float | None]:
        (d / "r.toml").write_text(Path(LOOPBACK).read_text().replace("sample_time = 0.005", "sample_time = inf"))
        return (["simulate", str(d / "r.toml"), "--rounds", "50", "--out", str(d / "o")], lambda: "", None)

    @case("§5 payload size 70000")
    def _(d: Path) -> tuple[list[str], Callable[[], str], float | None]:
        (d / "r.toml").write_text(Path(LOOPBACK).read_text().replace("size = 48", "size = 70000"))
        return (["simulate", str(d / "r.toml"), "--rounds", "50", "--out", str(d / "o"), "--no-background"],
                lambda: f"files: {sorted(p.name for p in (d / 'o').iterdir()) if (d / 'o').exists() else []}", None)

    @case("§5 rig name a\"b written to rig.toml")
    def _(d: Path) -> tuple[list[str], Callable[[], str], float | None]:
        (d / "r.toml").write_text(Path(LOOPBACK).read_text().replace('name = "loopback"', 'name = "a\\"b"'))

        def after() -> str:
            try:
                tomllib.loads((d / "o" / "rig.toml").read_text())
                return "rig.toml valid TOML: True"
            except (OSError, tomllib.TOMLDecodeError) as exc:
                return f"rig.toml valid TOML: False ({type(exc).__name__})"
        return (["simulate", str(d / "r.toml"), "--rounds", "50", "--out", str(d / "o")], after, None)

    full = None
    print(f"source: {a.src}")
    print(f"{'case':46s} {'exit':>5s} {'MB':>6s} {'s':>6s} {'tb':>3s}  after / last stderr line")
    for name, make in cases:
        d = work / f"c{len(name)}-{abs(hash(name)) % 10**6}"
        d.mkdir()
        cmd, after, frac = make(d)
        if frac is not None:
            if full is None:
                ref = work / "ref"
                ref.mkdir()
                t0 = time.monotonic()
                child(["analyze", str(pair), "--json", str(ref / "s.json"), "--rounds-out", str(ref / "r.parquet"),
                       "--pdf", str(ref / "r.pdf"), "--no-validate", "-q"], a.src, limit, a.timeout, ref)
                full = time.monotonic() - t0
            frac = frac * full
        rc, peak, wall, last, tb = child(cmd, a.src, limit, a.timeout, d, frac)
        print(f"{name:46s} {rc!s:>5s} {peak:6.0f} {wall:6.2f} {'yes' if tb else 'no':>3s}  {after()} | {last}")
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
