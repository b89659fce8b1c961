"""Long kernels in chunks (issue 9 §1): the queue core and the eq. 3.4 terms do not depend on how
many rounds each compiled call does, the identity still holds, and Ctrl-C stops a real command
(and a long engine run) at once."""

from __future__ import annotations

import _thread
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hiltime.model import ModelConfig, engine, eq34, generate_trace, run_engine
from hiltime.model.effects import ClockDrift, ClockStep, ReadPolicy, Reordering, WireLoss
from hiltime.model.eq34 import TERMS

ROOT = Path(__file__).resolve().parents[1]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(n=st.integers(1, 600), cb=st.integers(1, 4), pb=st.integers(1, 6), chunk=st.integers(1, 50),
       ts_c=st.sampled_from([4_000_000, 5_000_000, 6_000_000]), seed=st.integers(0, 2**16))
def test_terms_do_not_depend_on_the_chunk(monkeypatch: pytest.MonkeyPatch, n: int, cb: int, pb: int,
                                          chunk: int, ts_c: int, seed: int) -> None:
    cfg = ModelConfig(5_000_000, ts_c, plant_buffer=pb, controller_buffer=cb)
    tr = generate_trace(cfg, n, seed)
    whole = run_engine(tr, cfg).rounds
    monkeypatch.setattr(eq34, "CHUNK_ROUNDS", chunk)
    parts = run_engine(tr, cfg).rounds
    for t in TERMS:
        np.testing.assert_array_equal(parts[t], whole[t], err_msg=t)
    # eq. 3.4 (exact, in plant ticks) for every applied round
    app = parts["applied"]
    lhs = parts["apply_tick"] - parts["round"]
    rhs = 1 + parts["n1"] + parts["n2"] + parts["n_f"] + parts["n_e"] - parts["n_d"]
    assert not np.any(app & (lhs != rhs))


EFFECTS = {"newest-controller": ReadPolicy(host="controller"), "newest-plant": ReadPolicy(host="plant"),
           "reordering": Reordering(), "drift": ClockDrift(40.0), "step": ClockStep(((300_000_000, 2_000_000),)),
           "loss": WireLoss(0.05, 0.05)}


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(n=st.integers(1, 500), cb=st.integers(1, 4), pb=st.integers(1, 6), chunk=st.integers(1, 40),
       ts_c=st.sampled_from([4_000_000, 5_000_000, 6_000_000]), seed=st.integers(0, 2**16),
       effects=st.lists(st.sampled_from(sorted(EFFECTS)), unique=True, max_size=3))
def test_queue_core_does_not_depend_on_the_chunk(monkeypatch: pytest.MonkeyPatch, n: int, cb: int, pb: int,
                                                 chunk: int, ts_c: int, seed: int, effects: list[str]) -> None:
    """Every column of both tables (both hosts, the clock, the rounds table) is the same whether the
    compiled passes do all ticks in one call or ``chunk`` at a time (the state carried between
    calls: buffer head/tail, next arrival, last popped, clock segment)."""
    cfg = ModelConfig(5_000_000, ts_c, plant_buffer=pb, controller_buffer=cb,
                      effects=tuple(EFFECTS[e] for e in effects))
    tr = generate_trace(cfg, n, seed)
    whole = run_engine(tr, cfg)
    monkeypatch.setattr(engine, "CHUNK", chunk)
    monkeypatch.setattr(eq34, "CHUNK_ROUNDS", chunk)
    parts = run_engine(tr, cfg)
    for name in whole.rounds:
        np.testing.assert_array_equal(parts.rounds[name], whole.rounds[name], err_msg=name)
    for name in whole.controller_ticks:
        np.testing.assert_array_equal(parts.controller_ticks[name], whole.controller_ticks[name], err_msg=name)


def test_ctrl_c_stops_a_long_engine_run_between_chunks(monkeypatch: pytest.MonkeyPatch) -> None:
    """A Ctrl-C (here from a timer thread, as the signal handler would: ``interrupt_main``) during
    ``run_engine`` on a long trace is raised within a chunk's time, not after the whole run
    (the kernel is compiled: before, nothing could stop it).  Relative to the run's own length,
    measured in the same test (no fixed wall-time bound)."""
    cfg = ModelConfig(5_000_000, 4_000_000, plant_buffer=4, effects=(Reordering(),))
    tr = generate_trace(cfg, 400_000, 1)
    monkeypatch.setattr(engine, "CHUNK", 2_000)
    monkeypatch.setattr(eq34, "CHUNK_ROUNDS", 2_000)
    run_engine(tr, cfg)  # compiled and warm
    # the main thread's CPU time, read from the timer thread too: the moment and the delay in the
    # run's own progress, which the OS's scheduling of a busy machine does not stretch
    clock = time.pthread_getcpuclockid(threading.main_thread().ident or 0)
    late = []
    for frac in (0.1, 0.2, 0.3, 0.4, 0.5):
        t0 = time.clock_gettime(clock)
        run_engine(tr, cfg)
        full = time.clock_gettime(clock) - t0
        sent: list[float] = []

        def _interrupt(sent: list[float] = sent, start: float = time.clock_gettime(clock) + frac * full) -> None:
            while time.clock_gettime(clock) < start:
                time.sleep(0.0005)
            sent.append(time.clock_gettime(clock))
            _thread.interrupt_main()

        timer = threading.Thread(target=_interrupt)
        timer.start()
        with pytest.raises(KeyboardInterrupt):
            run_engine(tr, cfg)
            while True:  # (only reached when the interrupt comes after the run: CPU, so that it comes)
                sum(range(1000))
        caught = time.clock_gettime(clock)
        timer.join()
        late.append((caught - sent[0]) / full)
    # the part of the run still done after the interrupt: a chunk's worth (the old core, one
    # compiled call for both hosts and the tables, kept it waiting for 0.15-0.45 of the run)
    assert float(np.median(late)) < 0.1, late


def _cpu_s(pid: int) -> float:
    """CPU seconds (user + system) a running process has used (from /proc)."""
    with open(f"/proc/{pid}/stat") as fh:
        f = fh.read().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def _interrupt(cmd: list[str], after_cpu_s: float) -> tuple[int, float | None, str]:
    """Exit code, CPU seconds from SIGINT to exit (None: it ended before the moment came) and
    stderr of ``cmd``, interrupted once it has used ``after_cpu_s`` of CPU (CPU, not wall time:
    the same moment of the run however busy the machine is)."""
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    c0 = None
    while c0 is None:
        # wait4 with WNOHANG, not poll(): poll() reaps the child, and the wait4 below lost it
        # ("No child processes", seen when the run ended just before its moment)
        pid, status, _ = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            proc.returncode = os.waitstatus_to_exitcode(status)
            return proc.returncode, None, proc.stderr.read() if proc.stderr else ""
        if _cpu_s(proc.pid) >= after_cpu_s:
            c0 = _cpu_s(proc.pid)
            os.kill(proc.pid, signal.SIGINT)
        else:
            time.sleep(0.01)
    _, status, usage = os.wait4(proc.pid, 0)
    err = proc.stderr.read() if proc.stderr else ""
    proc.returncode = os.waitstatus_to_exitcode(status)
    return proc.returncode, usage.ru_utime + usage.ru_stime - c0, err


@pytest.mark.slow
@pytest.mark.skipif(not os.path.exists("/proc/self/stat"), reason="needs /proc")
def test_sigint_stops_fit_promptly(tmp_path: Path) -> None:
    """`hiltime fit` runs many simulations of the captured run: Ctrl-C at two moments ends it with
    exit 130 and one line, within a second of CPU."""
    cmd = [sys.executable, "-m", "hiltime.cli", "fit", str(ROOT / "captures/sim-slow"), "--out",
           str(tmp_path / "m.json"), "--force", "--quiet"]
    fulls = []
    for _ in range(2):  # the first may compile kernels the next ones find cached: the second is the measure
        ref = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        _, _, usage = os.wait4(ref.pid, 0)
        fulls.append(usage.ru_utime + usage.ru_stime)
    full = fulls[-1]
    for frac in (0.45, 0.7):
        out = tmp_path / f"m-{frac}.json"
        # a run that ends before its moment (a run's CPU varies with the load), or whose Ctrl-C
        # lands once its output is in place (then ignored, by design: exit 0; seen in CI, a run
        # 0.7 of the way through the reference's CPU already done), is run again, interrupted earlier
        for moment in (frac, frac / 2, frac / 4):
            rc, latency, err = _interrupt([*cmd[:-3], str(out), "--quiet"], moment * full)
            if rc != 0:
                break
            assert out.exists() and "Traceback" not in err, (frac, latency, err[-400:])
            out.unlink()
        assert rc == 130, (frac, fulls, rc, latency, err[-400:])
        assert latency is not None
        assert err.strip().splitlines()[-1] == "hiltime: interrupted" and "Traceback" not in err
        assert latency < 1.0, latency
        assert not out.exists()  # nothing half-done left behind
