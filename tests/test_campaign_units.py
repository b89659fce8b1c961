"""The parts of batch and sweep that need no cluster: run discovery and names, the grid."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hiltime.campaign.batch import expand_runs, run_names
from hiltime.campaign.sweep import AXES, apply_point, grid_points, parse_grid
from hiltime.errors import ParameterError
from hiltime.model import ClockModel, ModelConfig

ROOT = Path(__file__).resolve().parents[1]


def _run(d: Path) -> Path:
    d.mkdir(parents=True)
    (d / "plant.pcap").write_bytes(b"")
    return d


def test_a_directory_of_runs_stands_for_its_runs_and_each_run_counts_once(tmp_path: Path) -> None:
    a = _run(tmp_path / "nightly" / "a")
    b = _run(tmp_path / "nightly" / "b")
    (tmp_path / "nightly" / "notes").mkdir()  # no captures: not a run
    single = _run(tmp_path / "other" / "a")
    (tmp_path / "link").symlink_to(a)
    got = expand_runs([tmp_path / "nightly", single, a, tmp_path / "link", tmp_path / "missing"])
    assert got == [a, b, single, tmp_path / "missing"]  # a once (also through the link); missing kept: an error row
    assert run_names(got) == ["nightly_a", "b", "other_a", "missing"]


def test_names_are_file_safe() -> None:
    assert run_names([Path("/x/run 1: night")]) == ["run_1_night"]
    assert run_names([Path("/x/..."), Path("/y/...")]) == ["x", "y"]


def test_grid_parsing() -> None:
    axes = parse_grid(" controller_buffer = 1, 2 ,4 ; plant-sample-time=4.9ms,0.005; drift_ppm=-200,0,2e2 ;")
    assert [(a.name, a.values) for a in axes] == [
        ("controller_buffer", (1, 2, 4)), ("plant_sample_time", (4_900_000, 5_000_000)), ("drift_ppm", (-200.0, 0.0, 200.0))]
    assert [a.column for a in axes] == ["controller_buffer", "plant_sample_time_s", "drift_ppm"]
    for bad, msg in [("controller_buffer=0", ">= 1"), ("controller_buffer=1.5", "not an integer"),
                     ("loss=1", "[0, 1)"), ("drift_ppm=nan", "finite"), ("drift_ppm=1,1", "given twice"),
                     ("sample_time=5ms; plant_sample_time=5ms", "do not combine"), ("x", "expected NAME=V1"),
                     ("controller_buffer=", "no values"), ("", "no parameter")]:
        with pytest.raises(ParameterError, match=f".*{__import__('re').escape(msg)}"):
            parse_grid(bad)


BASE = ModelConfig(5_000_000, 5_000_000, plant_buffer=8, controller_buffer=1, clock=ClockModel(drift_ppm=-40.0),
                   loss_fwd=0.01)


@settings(max_examples=40, deadline=None)
@given(cb=st.integers(1, 64), pb=st.integers(1, 64), tp=st.integers(1_000_000, 20_000_000),
       drift=st.floats(-1e4, 1e4, allow_nan=False), loss=st.floats(0, 0.5))
def test_a_point_changes_what_it_names_and_nothing_else(cb: int, pb: int, tp: int, drift: float, loss: float) -> None:
    cfg = apply_point(BASE, {"controller_buffer": cb, "plant_sample_time": tp, "drift_ppm": drift})
    core = cfg.core_params()
    assert (core.controller_buffer, core.plant_buffer) == (cb, BASE.plant_buffer)
    assert (cfg.plant_period_ns, cfg.controller_period_ns) == (tp, BASE.controller_period_ns)
    assert cfg.clock.drift_ppm == drift and cfg.loss_fwd == BASE.loss_fwd and cfg.delivery_fwd == BASE.delivery_fwd
    cfg2 = apply_point(BASE, {"plant_buffer": pb, "loss": loss})
    assert cfg2.core_params().plant_buffer == pb and cfg2.loss_fwd == cfg2.loss_rev == loss
    assert cfg2.clock == BASE.clock and cfg2.plant_period_ns == BASE.plant_period_ns


@settings(max_examples=40, deadline=None)
@given(st.dictionaries(st.sampled_from(sorted(AXES)), st.integers(1, 4), min_size=1, max_size=4))
def test_the_grid_is_the_product_of_its_axes(sizes: dict[str, int]) -> None:
    if "sample_time" in sizes and ({"plant_sample_time", "controller_sample_time"} & set(sizes)):
        return
    if "loss" in sizes and ({"loss_fwd", "loss_rev"} & set(sizes)):
        return
    value = {"int": lambda i: str(i + 1), "duration": lambda i: f"{5 + i}ms", "time": lambda i: f"{i}ms",
             "ppm": lambda i: str(10 * i), "probability": lambda i: str(i / 10)}
    text = "; ".join(f"{n}=" + ",".join(value[AXES[n].kind](i) for i in range(k)) for n, k in sizes.items())
    axes = parse_grid(text)
    points = grid_points(axes)
    assert len(points) == math.prod(sizes.values())
    assert len({tuple(sorted(p.items())) for p in points}) == len(points)


def test_only_a_summary_travels_back() -> None:
    import pickle

    from hiltime.campaign import process_run

    run = ROOT / "captures" / "rig-echo-fast"
    r = process_run(run)
    data = sum(f.stat().st_size for f in run.iterdir())
    assert r.status == "ok" and r.row["rounds"] == 12000
    assert len(pickle.dumps(r)) < 16_000 < data // 100  # a few kB for megabytes of captures and 12,000 rounds


def test_the_progress_bar_counts_runs_and_failures(tmp_path: Path) -> None:
    """On a terminal (a pty with a size) the bar shows runs done / total and the failures."""
    import fcntl
    import os
    import pty
    import struct
    import subprocess
    import sys
    import termios

    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 30, 120, 0, 0))
    hiltime = Path(sys.executable).parent / "hiltime"
    proc = subprocess.Popen([str(hiltime), "batch", str(ROOT / "captures" / "rig-echo-fast"), str(tmp_path / "missing"),
                             "--out", str(tmp_path / "c"), "--workers", "1"], stdout=subprocess.DEVNULL, stderr=slave)
    os.close(slave)
    out = b""
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:  # the other end closed
            break
        if not chunk:
            break
        out += chunk
    os.close(master)
    assert proc.wait(timeout=120) == 0
    text = out.decode(errors="replace")
    assert "0/2" in text and "2/2" in text and "failed 1" in text and "Traceback" not in text
