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


def _interrupt(cmd: list[str], after_s: float) -> tuple[int, float, str]:
    """Exit code, seconds from SIGINT to exit, stderr of ``cmd`` interrupted ``after_s`` in."""
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    time.sleep(after_s)
    t0 = time.perf_counter()
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    return proc.returncode, time.perf_counter() - t0, err


@pytest.mark.slow
def test_sigint_stops_fit_promptly(tmp_path: Path) -> None:
    """`hiltime fit` runs many simulations of the captured run: Ctrl-C at several moments ends it
    with exit 130 and one line.  (Target: within a second; asserted with room for a busy machine.)"""
    cmd = [sys.executable, "-m", "hiltime.cli", "fit", str(ROOT / "captures/sim-slow"), "--out",
           str(tmp_path / "m.json"), "--force", "--quiet"]
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True)
    full = time.perf_counter() - t0
    for frac in (0.4, 0.7):
        out = tmp_path / f"m-{frac}.json"
        rc, latency, err = _interrupt([*cmd[:-3], str(out), "--quiet"], frac * full)
        if rc == 0:  # it finished first (a busy machine started it late): nothing to stop
            continue
        assert rc == 130, err[-400:]
        assert err.strip().splitlines()[-1] == "hiltime: interrupted" and "Traceback" not in err
        assert latency < max(3.0, 0.25 * full), latency
        assert not out.exists()  # nothing half-done left behind
