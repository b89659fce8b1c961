"""Long kernels in chunks (issue 9 §1): the eq. 3.4 terms do not depend on how many rounds each
compiled call does, the identity still holds, and Ctrl-C stops a real command at once."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hiltime.model import ModelConfig, eq34, generate_trace, run_engine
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


def _cpu_s(pid: int) -> float:
    """CPU seconds (user + system) a running process has used (from /proc)."""
    with open(f"/proc/{pid}/stat") as fh:
        f = fh.read().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def _interrupt(cmd: list[str], after_cpu_s: float) -> tuple[int, float, str]:
    """Exit code, CPU seconds from SIGINT to exit and stderr of ``cmd``, interrupted once it has
    used ``after_cpu_s`` of CPU (CPU, not wall time: the same moment of the run however busy
    the machine is)."""
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    while proc.poll() is None and _cpu_s(proc.pid) < after_cpu_s:
        time.sleep(0.01)
    c0 = _cpu_s(proc.pid) if proc.poll() is None else None
    if c0 is not None:
        os.kill(proc.pid, signal.SIGINT)
    _, status, usage = os.wait4(proc.pid, 0)
    err = proc.stderr.read() if proc.stderr else ""
    proc.returncode = os.waitstatus_to_exitcode(status)
    return proc.returncode, (usage.ru_utime + usage.ru_stime - c0) if c0 is not None else 0.0, err


@pytest.mark.slow
@pytest.mark.skipif(not os.path.exists("/proc/self/stat"), reason="needs /proc")
def test_sigint_stops_fit_promptly(tmp_path: Path) -> None:
    """`hiltime fit` runs many simulations of the captured run: Ctrl-C at two moments ends it with
    exit 130 and one line, within a second of CPU."""
    cmd = [sys.executable, "-m", "hiltime.cli", "fit", str(ROOT / "captures/sim-slow"), "--out",
           str(tmp_path / "m.json"), "--force", "--quiet"]
    ref = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _, _, usage = os.wait4(ref.pid, 0)
    full = usage.ru_utime + usage.ru_stime
    for frac in (0.45, 0.7):
        out = tmp_path / f"m-{frac}.json"
        rc, latency, err = _interrupt([*cmd[:-3], str(out), "--quiet"], frac * full)
        assert rc == 130, (frac, full, rc, err[-400:])
        assert err.strip().splitlines()[-1] == "hiltime: interrupted" and "Traceback" not in err
        assert latency < 1.0, latency
        assert not out.exists()  # nothing half-done left behind
