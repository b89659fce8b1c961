"""The fuzz step of `make test` (issue 9 §7): mutated real inputs through capinfo, scopeinfo, analyze.

Real inputs (the bundled captures, cut to their first records, their scope CSVs and the sample
scope exports in tests/data/scope) are mutated the way files get damaged: bit flips,
truncations, duplicated and swapped blocks, huge length fields (pcap caplen, pcapng block
lengths, CSV numbers and columns).  Each case runs one command in a fresh process under an
address-space limit, a CPU-time limit and a (long) wall-clock timeout, and must

- exit 0 or 2 (never a signal, never 1), with no traceback and every stderr line a
  ``hiltime: ...`` line;
- keep its peak memory (``ru_maxrss``) within a bound set by the file size: that of its clean
  twin's run (the same command on the unmutated input: imports, mostly), plus a multiple of the
  mutated file's size.  Damage may send a reader down its compiled path (numba) where the clean
  file took the numpy one: the fixed cost of loading the compiler, measured at the start of the
  run, is allowed on top of the clean twin, since it does not grow with the file or its values.

The run lasts a fixed time budget; the seed is printed first and each case is derived from
``(seed, case)``, so a failure is reproduced with ``--seed S --case K``.

Usage: python tests/fuzz_inputs.py [--budget 75] [--seed S] [--case K] [--keep DIR]
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from hiltime.synth.hostile import pcap_records  # noqa: E402

HILTIME = [sys.executable, "-m", "hiltime.cli"]
#: Records kept of each bundled capture (a fuzz case must take a second or two, not ten).
CUT_RECORDS = 1500
#: Address-space limit of each run: a safety net for the machine, far above a sane run.
LIMIT_AS = 3 << 30
#: A case may use this much CPU (a loop that never ends: killed by SIGXCPU) ...
LIMIT_CPU_S = 40
#: ... and this much wall time (a read that blocks forever): both far above a sane run even
#: on a busy machine, where the wall time of a case can be ten times its CPU time.
TIMEOUT_S = 240.0
#: Peak memory allowed: the clean input's run times this, plus this many times the file size.
RSS_FACTOR = 1.3
RSS_PER_BYTE = 16
RSS_SLACK_MB = 48.0

Rng = np.random.Generator


# --- mutations ------------------------------------------------------------------------------


def bit_flips(b: bytearray, rng: Rng) -> str:
    k = int(rng.integers(1, 9))
    for _ in range(k):
        i = int(rng.integers(0, len(b)))
        b[i] ^= 1 << int(rng.integers(0, 8))
    return f"{k} bit flips"


def truncate(b: bytearray, rng: Rng) -> str:
    n = int(rng.integers(0, len(b)))
    del b[n:]
    return f"truncated to {n} bytes"


def duplicate_block(b: bytearray, rng: Rng) -> str:
    n = len(b)
    ln = int(rng.integers(1, max(2, min(n, 8192))))
    a = int(rng.integers(0, max(1, n - ln)))
    at = int(rng.integers(0, n + 1))
    b[at:at] = b[a:a + ln]
    return f"block {a}+{ln} duplicated at {at}"


def swap_blocks(b: bytearray, rng: Rng) -> str:
    n = len(b)
    ln = int(rng.integers(1, max(2, min(n // 2, 4096))))
    if 2 * ln >= n:
        return "no swap (too short)"
    a = int(rng.integers(0, n - 2 * ln))
    c = int(rng.integers(a + ln, n - ln + 1))
    x, y = bytes(b[a:a + ln]), bytes(b[c:c + ln])
    b[a:a + ln], b[c:c + ln] = y, x
    return f"blocks {a} and {c} (+{ln}) swapped"


def duplicate_lines(b: bytearray, rng: Rng) -> str:
    lines = b.split(b"\n")
    a = int(rng.integers(0, len(lines)))
    ln = int(rng.integers(1, max(2, min(len(lines) - a, 200))))
    at = int(rng.integers(0, len(lines) + 1))
    lines[at:at] = lines[a:a + ln]
    b[:] = b"\n".join(lines)
    return f"lines {a + 1}..{a + ln} duplicated before line {at + 1}"


def swap_lines(b: bytearray, rng: Rng) -> str:
    lines = b.split(b"\n")
    i, j = (int(x) for x in rng.integers(0, len(lines), 2))
    lines[i], lines[j] = lines[j], lines[i]
    b[:] = b"\n".join(lines)
    return f"lines {i + 1} and {j + 1} swapped"


HUGE = (0xFFFFFFFF, 0xFFFFFFF0, 0x7FFFFFFF, 0x80000000, 0x10000000, 65536)


def huge_length(b: bytearray, rng: Rng) -> str:
    """A length field set huge: a pcap record's caplen/origlen, a pcapng block length, or a
    random aligned word."""
    v = int(rng.choice(HUGE))
    try:
        end, _, offs, _ = pcap_records(b)
    except Exception:  # noqa: BLE001 - not classic pcap: pcapng or damaged already
        offs, end = np.empty(0, np.int64), "<"
    if offs.size:
        h = int(offs[int(rng.integers(0, offs.size))])
        field = int(rng.choice([8, 12]))
        struct.pack_into(end + "I", b, h + field, v)
        return f"pcap record at {h}: {'caplen' if field == 8 else 'origlen'} = {v:#x}"
    if len(b) >= 12 and b[:4] == b"\x0a\x0d\x0d\x0a":
        pos, blocks = 0, []
        while pos + 8 <= len(b) and len(blocks) < 10_000:
            blocks.append(pos)
            ln = struct.unpack_from("<I", b, pos + 4)[0]
            if ln < 12 or pos + ln > len(b):
                break
            pos += ln
        h = blocks[int(rng.integers(0, len(blocks)))]
        struct.pack_into("<I", b, h + 4, v)
        return f"pcapng block at {h}: length = {v:#x}"
    i = int(rng.integers(0, max(1, len(b) - 4))) & ~3
    struct.pack_into("<I", b, i, v)
    return f"word at {i} = {v:#x}"


def csv_numbers(b: bytearray, rng: Rng) -> str:
    """A number in a CSV replaced by a huge, tiny, infinite or absurdly long one."""
    digits = [i for i in range(len(b)) if 48 <= b[i] <= 57]
    if not digits:
        return "no number"
    i = int(rng.choice(digits))
    j = i
    while j < len(b) and (48 <= b[j] <= 57 or b[j] in b".eE+-"):
        j += 1
    v = [b"1e308", b"-1e308", b"1e-320", b"inf", b"nan", b"9" * 400, b"0", b"-0", b"1e999"][int(rng.integers(0, 9))]
    b[i:j] = v
    return f"number at {i} -> {v[:12].decode()}"


def csv_columns(b: bytearray, rng: Rng) -> str:
    """A line given thousands of extra columns (or made one very long field)."""
    lines = b.split(b"\n")
    k = int(rng.integers(0, len(lines)))
    n = int(rng.choice([1000, 20_000]))
    lines[k] = lines[k] + (b",1" * n if rng.random() < 0.5 else b"x" * (50 * n))
    b[:] = b"\n".join(lines)
    return f"line {k + 1}: +{n} columns/characters"


BINARY: list[Callable[[bytearray, Rng], str]] = [bit_flips, truncate, duplicate_block, swap_blocks, huge_length]
TEXT: list[Callable[[bytearray, Rng], str]] = [bit_flips, truncate, duplicate_block, swap_blocks, duplicate_lines,
                                               swap_lines, csv_numbers, csv_columns]


def mutate(data: bytes, text: bool, rng: Rng) -> tuple[bytes, str]:
    b = bytearray(data)
    ops = TEXT if text else BINARY
    what = []
    for _ in range(int(rng.integers(1, 4))):
        if not b:
            break
        what.append(ops[int(rng.integers(0, len(ops)))](b, rng))
    return bytes(b), "; ".join(what)


# --- inputs ---------------------------------------------------------------------------------


def cut_pcap(data: bytes, n: int) -> bytes:
    _, _, offs, lens = pcap_records(data)
    if offs.size <= n:
        return data
    return data[:int(offs[n])]


def to_pcapng(data: bytes) -> bytes:
    """The same records as a pcapng file (the project's writer), for the pcapng parser's share."""
    import io

    from hiltime.synth.pcapwrite import write_pcapng

    end, ns, offs, lens = pcap_records(data)
    sec = np.array([struct.unpack_from(end + "I", data, int(h))[0] for h in offs], np.int64)
    frac = np.array([struct.unpack_from(end + "I", data, int(h) + 4)[0] for h in offs], np.int64)
    ts = sec * 10**9 + (frac if ns else frac * 1000)
    frames = b"".join(data[int(h) + 16:int(h) + 16 + int(n)] for h, n in zip(offs, lens, strict=True))
    f = io.BytesIO()
    write_pcapng(f, ts, frames, np.concatenate([[0], np.cumsum(lens)]))
    return f.getvalue()


def prepare(work: Path) -> tuple[list[Path], list[Path], list[Path]]:
    """Clean inputs: captures, scope CSVs, analyze directories (cut to a few seconds)."""
    caps, scopes, dirs = [], [], []
    for d in sorted((ROOT / "captures").iterdir()):
        if not (d / "rig.toml").exists():
            continue
        out = work / "clean" / d.name
        out.mkdir(parents=True)
        shutil.copyfile(d / "rig.toml", out / "rig.toml")
        total = 0
        for name in ("plant.pcap", "controller.pcap"):
            data = (d / name).read_bytes()
            total = max(total, len(pcap_records(data)[2]))
            (out / name).write_bytes(cut_pcap(data, CUT_RECORDS))
            caps.append(out / name)
        if (d / "scope.csv").exists():
            lines = (d / "scope.csv").read_bytes().split(b"\n")
            keep = max(50, int(len(lines) * CUT_RECORDS / max(total, 1)))
            (out / "scope.csv").write_bytes(b"\n".join(lines[:keep]) + b"\n")
            scopes.append(out / "scope.csv")
        dirs.append(out)
        if d.name == "sim-slow":  # the same run as pcapng
            ng = work / "clean" / "sim-slow-pcapng"
            ng.mkdir()
            for f in out.iterdir():
                if f.suffix == ".pcap":
                    (ng / (f.stem + ".pcapng")).write_bytes(to_pcapng(f.read_bytes()))
                    caps.append(ng / (f.stem + ".pcapng"))
                else:
                    shutil.copyfile(f, ng / f.name)
            dirs.append(ng)
    scopes += sorted((ROOT / "tests/data/scope").glob("*.csv"))
    return caps, scopes, dirs


# --- running --------------------------------------------------------------------------------


@dataclass
class Outcome:
    code: int | str
    rss_mb: float
    seconds: float
    stderr: str


def run(cmd: list[str]) -> Outcome:
    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (LIMIT_AS, LIMIT_AS))
        resource.setrlimit(resource.RLIMIT_CPU, (LIMIT_CPU_S, LIMIT_CPU_S + 5))

    t0 = time.perf_counter()
    with tempfile.TemporaryFile() as err:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err,
                                preexec_fn=limit)
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                code: int | str = os.waitstatus_to_exitcode(status)
                break
            if time.perf_counter() - t0 > TIMEOUT_S:
                proc.kill()
                _, status, usage = os.wait4(proc.pid, 0)
                code = f"timeout {TIMEOUT_S:g} s"
                break
            time.sleep(0.01)
        err.seek(0)
        text = err.read().decode(errors="replace")
    proc.returncode = 0  # reaped by wait4
    return Outcome(code, usage.ru_maxrss / 1024.0, time.perf_counter() - t0, text)


def compiler_cost_mb() -> float:
    """Peak memory that loading numba and compiling one function adds to a numpy process."""
    light = run([sys.executable, "-c", "import numpy"])
    jit = run([sys.executable, "-c", "import numpy, numba; numba.njit(lambda x: x + 1)(1)"])
    if light.code != 0 or jit.code != 0:
        raise SystemExit(f"fuzz: cannot measure the compiler's memory: {light.stderr[-500:]}{jit.stderr[-500:]}")
    return max(jit.rss_mb - light.rss_mb, 0.0)


def problems(o: Outcome, bound_mb: float) -> list[str]:
    out = []
    if o.code == -24:
        out.append(f"CPU limit ({LIMIT_CPU_S} s) exceeded")
    elif o.code not in (0, 2):
        out.append(f"exit {o.code}")
    lines = [ln for ln in o.stderr.splitlines() if ln.strip()]
    if "Traceback" in o.stderr:
        out.append("traceback")
    elif any(not ln.startswith("hiltime: ") for ln in lines):
        out.append("stderr line not from hiltime: " + next(ln for ln in lines if not ln.startswith("hiltime: "))[:200])
    if "MemoryError" in o.stderr or "Unable to allocate" in o.stderr or "out of memory" in o.stderr.lower():
        out.append("ran out of memory")
    if o.rss_mb > bound_mb:
        out.append(f"peak RSS {o.rss_mb:.0f} MB > bound {bound_mb:.0f} MB")
    return out


def command(kind: str, target: Path, out: Path) -> list[str]:
    if kind == "capinfo":
        return [*HILTIME, "capinfo", str(target)]
    if kind == "scopeinfo":
        return [*HILTIME, "scopeinfo", str(target)]
    return [*HILTIME, "analyze", str(target), "--json", str(out), "--force", "--quiet", "--no-validate"]


def make_case(seed: int, k: int, caps: list[Path], scopes: list[Path], dirs: list[Path],
              work: Path) -> tuple[str, Path, Path, str]:
    """(command kind, clean input, mutated input, what was done) of case ``k``."""
    rng = np.random.default_rng([seed, k])
    kind = ("capinfo", "scopeinfo", "analyze")[k % 3]
    case_dir = work / f"case-{k}"
    case_dir.mkdir()
    if kind == "capinfo":
        src = caps[int(rng.integers(0, len(caps)))]
        data, what = mutate(src.read_bytes(), False, rng)
        dst = case_dir / src.name
        dst.write_bytes(data)
        return kind, src, dst, f"{src.parent.name}/{src.name}: {what}"
    if kind == "scopeinfo":
        src = scopes[int(rng.integers(0, len(scopes)))]
        data, what = mutate(src.read_bytes(), True, rng)
        dst = case_dir / src.name
        dst.write_bytes(data)
        return kind, src, dst, f"{src.name}: {what}"
    src = dirs[int(rng.integers(0, len(dirs)))]
    dst = case_dir / src.name
    shutil.copytree(src, dst)
    names = [n for n in ("plant.pcap", "controller.pcap", "scope.csv") if (dst / n).exists()]
    name = names[int(rng.integers(0, len(names)))]
    data, what = mutate((dst / name).read_bytes(), name.endswith(".csv"), rng)
    (dst / name).write_bytes(data)
    return kind, src, dst, f"{src.name}/{name}: {what}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--budget", type=float, default=float(os.environ.get("HILTIME_FUZZ_BUDGET", 75)),
                    help="seconds of fuzzing (default 75; env HILTIME_FUZZ_BUDGET)")
    ap.add_argument("--seed", type=int, default=int(os.environ.get("HILTIME_FUZZ_SEED", 0)) or None)
    ap.add_argument("--case", type=int, help="run only this case of the seed")
    ap.add_argument("--keep", help="keep the inputs of failing cases in this directory")
    args = ap.parse_args()
    seed = args.seed if args.seed is not None else int.from_bytes(os.urandom(4), "little")
    print(f"fuzz: seed {seed} (reproduce: python tests/fuzz_inputs.py --seed {seed} [--case K]), "
          f"budget {args.budget:g} s", flush=True)
    t_start = time.perf_counter()
    failures = 0
    with tempfile.TemporaryDirectory(prefix="hiltime-fuzz-") as tmp:
        work = Path(tmp)
        caps, scopes, dirs = prepare(work)
        base: dict[tuple[str, Path], float] = {}
        compiler_mb = compiler_cost_mb()
        print(f"fuzz: loading the compiled kernels' compiler costs {compiler_mb:.0f} MB here (allowed on top "
              "of a clean twin)", flush=True)
        counts: dict[str, dict[str, int]] = {}
        cases = [args.case] if args.case is not None else range(10**9)
        for k in cases:
            if args.case is None and time.perf_counter() - t_start > args.budget:
                break
            kind, src, dst, what = make_case(seed, k, caps, scopes, dirs, work)
            if (kind, src) not in base:  # the clean twin's run: the memory reference of this input
                ref = run(command(kind, src, work / "ref.json"))
                if ref.code not in (0, 2):
                    print(f"fuzz: the clean input fails: {kind} {src}: exit {ref.code}\n{ref.stderr[-2000:]}")
                    return 1
                ref_size = sum(f.stat().st_size for f in src.iterdir()) if src.is_dir() else src.stat().st_size
                base[kind, src] = ref.rss_mb - RSS_PER_BYTE * ref_size / 2**20 / 2  # the file's own share out
            size = sum(f.stat().st_size for f in dst.iterdir()) if dst.is_dir() else dst.stat().st_size
            clean = base[kind, src]
            bound = max(RSS_FACTOR * clean, clean + compiler_mb) + RSS_PER_BYTE * size / 2**20 + RSS_SLACK_MB
            o = run(command(kind, dst, work / f"out-{k}.json"))
            bad = problems(o, bound)
            c = counts.setdefault(kind, {"cases": 0, "exit 0": 0, "exit 2": 0})
            c["cases"] += 1
            if o.code in (0, 2):
                c[f"exit {o.code}"] += 1
            if bad or args.case is not None:
                print(f"fuzz: case {k}: {kind} {what}: exit {o.code}, peak {o.rss_mb:.0f} MB "
                      f"(bound {bound:.0f}), {o.seconds:.1f} s" + (f": FAILED: {'; '.join(bad)}" if bad else ""))
            if bad:
                failures += 1
                print("  " + "\n  ".join(o.stderr.strip().splitlines()[-12:]))
                if args.keep:
                    keep = Path(args.keep) / f"{seed}-{k}"
                    if dst.is_dir():
                        shutil.copytree(dst, keep, dirs_exist_ok=True)
                    else:
                        keep.mkdir(parents=True, exist_ok=True)
                        shutil.copyfile(dst, keep / dst.name)
                    print(f"  input kept in {keep}")
            shutil.rmtree(dst.parent, ignore_errors=True)
    total = sum(c["cases"] for c in counts.values())
    desc = ", ".join(f"{k} {c['cases']} (exit 0: {c['exit 0']}, exit 2: {c['exit 2']})" for k, c in counts.items())
    print(f"fuzz: seed {seed}: {total} cases in {time.perf_counter() - t_start:.0f} s: {desc}; "
          f"{failures} failed")
    return 1 if failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
