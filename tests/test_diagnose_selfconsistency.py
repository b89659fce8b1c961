"""``hiltime diagnose`` on ``hiltime simulate`` output with default settings names only what
the simulation contains (issue 10 §3): a few seeds here; the sweep of 20 seeds per bundled
rig and per small-buffer rig is ``bench/bench_selfconsistency.py``."""

from __future__ import annotations

from pathlib import Path

import pytest

from hiltime.cli import main
from hiltime.fitting import diagnose, load_measurement

ROOT = Path(__file__).resolve().parents[1]
ALLOWED = {"delivery-tail"}  # the default simulation's delivery spikes; its drift is in the thesis base

# the new user's rig of the issue (buffers 8 / 1, f64 payload with round/consumed/seq); the bench uses it too
USER_RIG = (ROOT / "tests" / "data" / "rigs" / "myrig.toml").read_text()


def _check(rig: Path, out: Path, seed: int, *opts: str) -> None:
    assert main(["simulate", str(rig), "--out", str(out), "--seed", str(seed), "--quiet", *opts]) == 0
    led = diagnose(load_measurement(out))
    assert not led.unexplained, led.text()
    assert set(led.named) <= ALLOWED, led.text()


@pytest.mark.parametrize(("seed", "rounds"), [(0, 20_000), (2, 20_000), (0, 12_000)])
def test_user_rig_of_the_issue(tmp_path: Path, seed: int, rounds: int) -> None:
    """Seed 0 with 20,000 rounds ended 'an unknown effect remains' (gap 0.038); with 12,000 the
    measured T_r sat a sample higher for long stretches (a standing reply in the plant's buffer)."""
    rig = tmp_path / "user.toml"
    rig.write_text(USER_RIG)
    _check(rig, tmp_path / "cap", seed, "--drift-ppm", "37", "--rounds", str(rounds))


@pytest.mark.parametrize(("plant", "controller", "seed"), [(1, 1, 3), (2, 2, 4), (8, 2, 5)])
def test_small_buffers(tmp_path: Path, plant: int, controller: int, seed: int) -> None:
    text = (ROOT / "rigs" / "thesis-bbb.toml").read_text()
    text = text.replace("receive_buffer = 64", f"receive_buffer = {plant}", 1)
    text = text.replace("receive_buffer = 1\n", f"receive_buffer = {controller}\n", 1)
    rig = tmp_path / "small.toml"
    rig.write_text(text)
    _check(rig, tmp_path / "cap", seed)
