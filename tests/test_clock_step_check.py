"""A controller clock step anywhere in a run is measured, never taken for captures that do not
belong together (the plausibility check judges on T_d, which no clock changes; issue: stepcheck)."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from hiltime import checks
from hiltime.analysis import analyze
from hiltime.cli import main
from hiltime.errors import AnalysisError, HiltimeWarning

ROOT = Path(__file__).resolve().parents[1]
SAMPLE_S = 0.005  # rigs/loopback.toml
#: The fit places a step from the delay floors on either side: its size within a few us (the
#: floors' resolution; measured: <= 1 us), its round within one of the truth's.
STEP_TOL_NS = 10_000


def _pair(tmp: Path, rounds: int, step_round: int, size: str, seed: int = 4) -> Path:
    assert main(["simulate", str(ROOT / "rigs/loopback.toml"), "--rounds", str(rounds), "--drift-ppm=-55",
                 "--loss", "0.01", "--seed", str(seed), "--clock-step", f"{step_round * SAMPLE_S}:{size}",
                 "--no-scope", "--no-background", "--out", str(tmp), "--force", "--quiet"]) == 0
    return tmp


@pytest.mark.parametrize(("rounds", "step_round", "size"), [
    (2000, 1000, "1ms"),     # the middle
    (2000, 150, "-1ms"),     # near the start, backwards
    (2000, 1850, "1ms"),     # near the end
    (2000, 700, "-200us"),   # small, backwards
    (3000, 1500, "5ms"),     # a whole sample time
    (800, 400, "1ms"),       # a short run: the step was taken for drift, the pair for two runs
    (400, 80, "-3ms"),       # short, near the start (0.4 s in), backwards
    (600, 520, "500us"),     # short, near the end (0.4 s before it)
])
def test_a_clock_step_is_measured_against_the_truth(tmp_path: Path, rounds: int, step_round: int, size: str) -> None:
    d = _pair(tmp_path, rounds, step_round, size)
    truth = json.loads((d / "truth.json").read_text())["clock"]
    with warnings.catch_warnings():
        warnings.simplefilter("error", HiltimeWarning)  # correct input: no warning either
        a = analyze(d / "plant.pcap", d / "controller.pcap", d / "rig.toml")
    assert a.clock is not None
    (t_ns, size_ns), = truth["steps"]
    assert len(a.clock.steps) == 1
    s = a.clock.steps[0]
    assert abs(s.size_ns - size_ns) <= STEP_TOL_NS
    assert abs(s.index - step_round) <= 1
    assert abs(a.clock.drift_ppm - truth["drift_ppm"]) < 5.0


def test_a_step_the_fit_misses_warns_and_is_not_taken_for_two_runs(tmp_path: Path) -> None:
    # What a step the clock fit missed leaves: from the step on, the controller's clock is read
    # off by its size, so d_fwd loses it and d_rev gains it, T_d (their sum) unchanged.  Before
    # the fit measured short runs' steps, a 1 ms step at round 400 of 800 did this to 53-59 % of
    # the rounds and the pair was refused as "two different runs".
    d = _pair(tmp_path, 800, 400, "1ms")
    a = analyze(d / "plant.pcap", d / "controller.pcap", d / "rig.toml")
    cols = {k: np.array(v, copy=True) for k, v in a.timeline.cols.items()}
    after = cols["round"] >= 400
    missed = np.int64(1_000_000)
    known = (cols["dt_P"] >= 0) & (cols["dt_B"] >= 0)
    cols["d_fwd"][after & known] -= missed
    cols["d_rev"][after & known] += missed
    with pytest.warns(HiltimeWarning, match="the clock fit does not follow the controller clock") as rec:
        checks.plausible_pair(cols, 5_000_000, -55.0, (None, None), "p.pcap", "c.pcap")
    assert len(rec) == 1
    # the same columns with T_d negative, as swapped captures or two runs give it, are refused
    cols["T_d"] = -cols["T_d"]
    with pytest.raises(AnalysisError, match="other way round"):
        checks.plausible_pair(cols, 5_000_000, -55.0, (None, None), "p.pcap", "c.pcap")


@pytest.mark.parametrize(("rounds", "step_round", "size"), [(400, 20, "1ms"), (600, 590, "-1ms")])
def test_a_step_too_near_an_end_to_place_warns_and_is_analysed(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                               rounds: int, step_round: int, size: str) -> None:
    # within ~0.4 s (a few detection windows) of a capture's end the fit cannot place a step; the
    # one-way delays then say so, and the pair is analysed, not refused
    d = _pair(tmp_path, rounds, step_round, size)
    js = tmp_path / "s.json"
    assert main(["analyze", str(d), "--no-validate", "--json", str(js), "--force", "--quiet"]) == 0
    w = json.loads(js.read_text())["warnings"]
    err = capsys.readouterr().err
    assert "two different runs" not in err and "other way round" not in err
    assert any("the clock fit does not follow the controller clock" in x for x in w)
    assert all(f"hiltime: warning: {x}" in err for x in w)
