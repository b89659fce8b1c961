"""Ctrl-C at any moment of a real ``hiltime`` process (issue 9): one line, exit 130, nothing left.

The processes are the installed console script (``hiltime``, as a user starts it), interrupted
when they have used a given amount of CPU time: CPU, not wall time, is the same moment of the
run however busy the machine is.  Python's own start (before the first line of hiltime runs,
about 5-10 ms of CPU) is outside hiltime's reach: the earliest moment used here is past it.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from hiltime.cli import main
from hiltime.model import ModelConfig, engine, generate_trace

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = Path(sys.executable).with_name("hiltime")
LOOPBACK = str(ROOT / "rigs" / "loopback.toml")

pytestmark = [
    pytest.mark.skipif(not os.path.exists("/proc/self/stat"), reason="needs /proc (CPU time of a process)"),
    pytest.mark.skipif(not SCRIPT.exists(), reason="the hiltime console script is not installed beside python"),
]


def _cpu_s(pid: int) -> float:
    """CPU seconds (user + system) a running process has used (from /proc; 0 once it is gone)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            f = fh.read().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def _run_cpu(cmd: list[str]) -> float:
    """CPU seconds of a whole run of ``cmd`` (which must succeed)."""
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    err = proc.stderr.read().decode() if proc.stderr else ""
    assert os.waitstatus_to_exitcode(status) == 0, err
    return usage.ru_utime + usage.ru_stime


def interrupt_at_cpu(cmd: list[str], cpu_s: float) -> tuple[int, str, bool]:
    """Run ``cmd``, SIGINT it once it has used ``cpu_s`` of CPU; (exit code, stderr, sent)."""
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    sent = False
    while proc.poll() is None:
        if _cpu_s(proc.pid) >= cpu_s:
            proc.send_signal(signal.SIGINT)
            sent = True
            break
        time.sleep(0.001)
    _, err = proc.communicate(timeout=600)
    return proc.returncode, err.decode(), sent


@pytest.mark.slow
@pytest.mark.parametrize("which", ["capinfo", "simulate"])
def test_ctrl_c_while_hiltime_starts(tmp_path: Path, which: str) -> None:
    """While hiltime is being imported (numpy, pandas, numba ...: most of a short command's CPU),
    Ctrl-C gave a KeyboardInterrupt traceback from inside an import and exit -SIGINT."""
    if which == "capinfo":
        cmd = [str(SCRIPT), "capinfo", str(ROOT / "captures/sim-slow/plant.pcap")]
    else:
        cmd = [str(SCRIPT), "simulate", LOOPBACK, "--rounds", "200", "--out", str(tmp_path / "sim"), "--quiet",
               "--no-scope", "--force"]
    # the shorter of two runs, and moments up to 80 % of it: a first, cold run used more CPU than
    # the interrupted ones later needed to finish (seen with a core busy: 4 of 8 moments after
    # the end, rc 0)
    full = min(_run_cpu(cmd), _run_cpu(cmd))
    # and from twice what Python needs before hiltime's first line (interpreter start-up, the
    # venv's .pth files, finding `_hiltime_entry`): a Ctrl-C then is Python's own traceback,
    # as for any Python program (seen at 0.02 s with a core busy); plus one tick of /proc's clock
    first = 2 * max(_run_cpu([sys.executable, "-c", "import _hiltime_entry"]) for _ in range(2)) + 0.01
    moments = [first + k * (0.8 * full - first) / 7 for k in range(8)]
    outcomes = []
    for m in moments:
        rc, err, sent = interrupt_at_cpu(cmd, m)
        outcomes.append((round(m, 3), rc, sent))
        assert "Traceback" not in err and "Fatal Python error" not in err, (m, err[-800:])
        if sent and rc != 0:  # rc 0: the command had just finished (its last CPU tick)
            assert rc == 130, (m, rc, err[-400:])
            assert err.strip().splitlines()[-1] == "hiltime: interrupted", err[-400:]
    # most moments landed inside the run (else this test tested nothing)
    assert sum(rc == 130 for _, rc, _ in outcomes) >= 5, outcomes


def test_a_ctrl_c_python_could_not_raise_is_raised_again() -> None:
    """A KeyboardInterrupt raised where Python can only print it (a ``__del__`` here; a ctypes
    callback inside numba's compiler in a real run) is delivered again, in the main flow, under
    the SIGINT handler ``python -m hiltime.cli`` takes over.  Tripped from inside the unraisable hook, it was raised
    inside the hook itself, every time: "Exception ignored in sys.unraisablehook", a traceback,
    and the run went on (seen in test_ctrl_c_while_hiltime_starts[simulate])."""
    script = (
        "import signal, sys\n"
        "from hiltime import cli\n"
        "cli._console[0] = True\n"  # as `python -m hiltime.cli` starts (test_sigint_stops_fit_promptly's way)
        "cli.take_over_sigint()\n"
        "sys.unraisablehook = cli._redeliver_lost_interrupt(sys.unraisablehook)\n"
        "class Lost:\n"
        "    def __del__(self):\n"
        "        raise KeyboardInterrupt\n"
        "try:\n"
        "    lost = Lost()\n"
        "    del lost\n"
        "    for _ in range(10**9):\n"
        "        pass\n"
        "    print('went on')\n"
        "except KeyboardInterrupt:\n"
        "    print('interrupted')\n"
    )
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert res.stdout.strip() == "interrupted", (res.stdout, res.stderr)
    assert res.stderr == ""


def test_main_in_process_leaves_sigint_alone(tmp_path: Path) -> None:
    """In-process (tests, notebooks), main() leaves SIGINT as it found it: Python's default."""
    before = signal.getsignal(signal.SIGINT)
    assert main(["simulate", LOOPBACK, "--rounds", "50", "--out", str(tmp_path / "s"), "--quiet", "--no-scope"]) == 0
    assert signal.getsignal(signal.SIGINT) is before


def _ctrl_c_in_a_kernel_callback(*args: object, **kwargs: object) -> None:
    """What numba's dispatcher raises when Ctrl-C lands in its ``_numba_unpickle`` callback
    (seen in test_model_chunks under a busy machine): a SystemError chained to the interrupt."""
    try:
        raise KeyboardInterrupt
    except KeyboardInterrupt as exc:
        raise SystemError("<function _numba_unpickle> returned a result with an exception set") from exc


def test_ctrl_c_inside_a_kernel_callback_is_an_interrupt(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    """The library raises it as KeyboardInterrupt (a notebook's Ctrl-C), the CLI exits 130 with its line;
    any other SystemError stays what it is."""
    cfg = ModelConfig(5_000_000, 4_000_000)
    tr = generate_trace(cfg, 100, 1)
    monkeypatch.setattr(engine, "_core", _ctrl_c_in_a_kernel_callback)
    with pytest.raises(KeyboardInterrupt):
        engine.run_engine(tr, cfg)
    rc = main(["simulate", LOOPBACK, "--rounds", "50", "--out", str(tmp_path / "s"), "--quiet", "--no-scope"])
    assert rc == 130
    assert capsys.readouterr().err.strip().splitlines()[-1] == "hiltime: interrupted"
    assert not (tmp_path / "s").exists() or not any((tmp_path / "s").iterdir())

    def _other(*args: object, **kwargs: object) -> None:
        raise SystemError("a real internal error")

    monkeypatch.setattr(engine, "_core", _other)
    with pytest.raises(SystemError, match="a real internal error"):
        engine.run_engine(tr, cfg)


# -- SIGINT at many moments of a large analyze ----------------------------------------------------

def _analyze_cmd(src: Path, out: Path) -> list[str]:
    return [str(SCRIPT), "analyze", str(src), "--json", str(out / "s.json"), "--rounds-out", str(out / "r.parquet"),
            "--pdf", str(out / "r.pdf"), "--no-validate", "-q"]


def _pages(pdf: Path) -> int:
    b = pdf.read_bytes()
    return b.count(b"/Type /Page\n") or b.count(b"/Type /Page")


def _interrupt_when(cmd: list[str], ready: object) -> tuple[int, str, bool]:
    """Run ``cmd`` and SIGINT it as soon as ``ready()`` holds; (exit code, stderr, sent)."""
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    sent = False
    while proc.poll() is None:
        if ready():  # type: ignore[operator]
            proc.send_signal(signal.SIGINT)
            sent = True
            break
        time.sleep(0.002)
    _, err = proc.communicate(timeout=600)
    return proc.returncode, err.decode(), sent


@pytest.mark.slow
def test_sigint_at_any_moment_of_a_large_analyze(tmp_path: Path) -> None:
    """Every SIGINT before the outputs are in place: exit 130, one line, no file at all (not even
    a temporary one); after they are in place (the interpreter shutting down, ~0.5 s of a large
    analyze): exit 0 with all of them complete.  Never -SIGINT (1 in 4 at 65-85 % of the run
    before: Python's shutdown restores the default action), never a traceback, never a part."""
    src = tmp_path / "big"
    assert main(["simulate", LOOPBACK, "--rounds", "12000", "--seed", "5", "--out", str(src), "--quiet",
                 "--no-scope"]) == 0
    runs: list[tuple[str, list[str], int, str, bool]] = []  # name, files left, exit code, stderr, sent

    def run(name: str, ready: object) -> None:
        out = tmp_path / name
        out.mkdir(exist_ok=True)
        rc, err, sent = _interrupt_when(_analyze_cmd(src, out), ready)
        runs.append((name, sorted(p.name for p in out.iterdir()), rc, err, sent))

    # as soon as the run staged its outputs (hidden temporary files beside them)
    run("staged", lambda: any((tmp_path / "staged").glob(".hiltime-*")))
    # the reference: a whole run, in the directory the interrupted one used (no leftover blocks it)
    ref = tmp_path / "staged"
    proc = subprocess.Popen(_analyze_cmd(src, ref), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0, proc.stderr.read().decode() if proc.stderr else ""
    full = usage.ru_utime + usage.ru_stime
    ref_json, ref_rows, ref_pages = json.loads((ref / "s.json").read_text()), len(pd.read_parquet(ref / "r.parquet")), \
        _pages(ref / "r.pdf")
    # while the PDF is being written (matplotlib's temporary file beside the staged one has bytes)
    pdf_dir = tmp_path / "writing-pdf"
    run("writing-pdf", lambda: any(p.stat().st_size > 0 for p in pdf_dir.glob(".hiltime-*-r.pdf*")
                                   if p.name.count(".hiltime-") == 2))
    # at fractions of the reference's CPU time (the same moment however busy the machine is)
    for frac in (0.25, 0.5, 0.7, 0.85):
        out = tmp_path / f"cpu-{frac}"
        out.mkdir()
        rc, err, sent = interrupt_at_cpu(_analyze_cmd(src, out), frac * full)
        runs.append((f"cpu-{frac}", sorted(p.name for p in out.iterdir()), rc, err, sent))
    # once every output is in place: the run is complete, the process only shutting down
    done = tmp_path / "committed"
    run("committed", lambda: all((done / f).exists() for f in ("s.json", "r.parquet", "r.pdf")))

    outcomes = [(name, rc, sent) for name, _, rc, _, sent in runs]
    for name, left, rc, err, _ in runs:
        out = tmp_path / name
        assert "Traceback" not in err, (name, err[-800:])
        assert rc in (0, 130), (name, rc, err[-400:], outcomes)
        if rc == 130:
            assert err.strip().splitlines()[-1] == "hiltime: interrupted", (name, err[-400:])
            assert left == [], (name, left)  # no partial, no complete leftover, no temporary file
        else:
            assert left == ["r.parquet", "r.pdf", "s.json"], (name, left)
            assert json.loads((out / "s.json").read_text()) == ref_json
            assert len(pd.read_parquet(out / "r.parquet")) == ref_rows and _pages(out / "r.pdf") == ref_pages
    by = {name: (rc, sent) for name, rc, sent in outcomes}
    # the early moments landed inside the work; the last one after it
    assert [by[n] for n in ("staged", "cpu-0.25", "cpu-0.5")] == [(130, True)] * 3, outcomes
    assert by["committed"] == (0, True), outcomes
    print(outcomes)


# -- SIGKILL: the next run into the directory removes what the killed one left ---------------------

def test_temporaries_of_a_killed_analyze_go_with_the_next_run(tmp_path: Path) -> None:
    """SIGKILL cannot be handled: the killed run's hidden temporary files stay beside its outputs.
    The next run that writes into that directory removes those whose process is gone (with a
    note), keeps those of a live process, and removes those of a pid reused since."""
    src = tmp_path / "big"
    assert main(["simulate", LOOPBACK, "--rounds", "4000", "--seed", "2", "--out", str(src), "--quiet",
                 "--no-scope"]) == 0
    out = tmp_path / "out"
    out.mkdir()
    proc = subprocess.Popen(_analyze_cmd(src, out), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    while proc.poll() is None and not list(out.glob(".hiltime-*")):
        time.sleep(0.002)
    proc.kill()
    assert proc.wait() == -signal.SIGKILL
    left = sorted(p.name for p in out.glob(".hiltime-*"))
    assert left and all(n.startswith(f".hiltime-{proc.pid}-") for n in left), left
    # a live process's temporary file (written after it started), and one of a pid reused since
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        time.sleep(0.05)
        mine = out / f".hiltime-{live.pid}-abc-s.json"
        mine.write_text("being written")
        reused = out / f".hiltime-{live.pid}-old-r.pdf"
        reused.write_text("left long ago")
        os.utime(reused, (time.time() - 3600, time.time() - 3600))
        run = subprocess.run(_analyze_cmd(src, out), cwd=ROOT, capture_output=True, text=True, timeout=600)
        assert run.returncode == 0, run.stderr
        notes = [x for x in run.stderr.splitlines() if x.startswith("hiltime: note:")]
        assert len(notes) == 1 and f"removed {len(left) + 1} temporary file(s) left by killed runs" in notes[0], \
            run.stderr
        assert sorted(p.name for p in out.iterdir()) == sorted(["r.parquet", "r.pdf", "s.json", mine.name])
    finally:
        live.kill()
        live.wait()
