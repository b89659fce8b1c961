"""Findings in words: each ledger step explains itself in the rig's terms and names a remedy
with the ``hiltime whatif`` command that quantifies it; an unknown effect says where, in
which quantity, by how much and in what shape; rejected proposals keep their gap."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from hiltime.cli import main
from hiltime.fitting import diagnose, load_measurement
from hiltime.fitting.explain import classify_shape
from hiltime.model.effects import BufferDepth, Stall
from test_diagnose_hidden import MISMATCH, make_capture, true_model


def test_buffer_depth_in_words(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cap = make_capture(tmp_path, true_model(plant_period=MISMATCH, effects=(BufferDepth(controller=3),)), seed=71)
    out = tmp_path / "ledger.json"
    png = tmp_path / "ledger.png"
    assert main(["diagnose", str(cap), "--json", str(out), "--figure", str(png)]) == 0
    assert png.stat().st_size > 1000
    text = capsys.readouterr().out
    st = json.loads(out.read_text())["steps"][0]
    assert st["effect"] == "buffer-depth"
    ex = st["explanation"]
    assert "the controller's receive buffer holds 3 packets, not the declared 1" in ex, ex
    # the evidence with numbers and units: the wait in the controller's buffer, measured, with the
    # declared depth and with the found one (about two sample times with 3 slots, under one with 1)
    m = re.search(r"D_q1: median ([\d.]+) ms measured, where the model without it gives ([\d.]+) (ms|us) "
                  r"and with it ([\d.]+) ms", ex)
    assert m, ex
    measured, after = float(m.group(1)), float(m.group(4))
    before = float(m.group(2)) / (1 if m.group(3) == "ms" else 1000)
    assert abs(after - measured) < 0.5 < abs(before - measured)
    assert f"hiltime whatif {cap} --controller-buffer 1" in st["remedy"]
    assert "finding: the controller's receive buffer holds 3" in text and "remedy:" in text
    # the other proposals of the step, each with the gap it would have given
    assert st["rejected"] and all(0.0 <= r["gap"] <= 1.0 for r in st["rejected"])
    assert all(r["gap"] >= st["gap_after"] - 0.01 for r in st["rejected"] if r["effect"] != "buffer-depth")


def test_stall_in_words(tmp_path: Path) -> None:
    cfg = true_model(effects=(Stall(host="controller", policy="skip", prob=0.004, length="uniform:low=8ms,high=20ms"),))
    led = diagnose(load_measurement(make_capture(tmp_path, cfg, seed=12)))
    st = led.steps[0]
    assert st.effect == "stall"
    assert st.explanation.startswith(f"the controller process stopped {st.params['stalls']} times in 25 s")
    assert "then dropped the" in st.explanation
    assert "--stall-max 1ms --stall-host controller" in st.remedy
    assert "--stall-policy catch-up --stall-host controller" in st.remedy


def test_unknown_effect_says_where_and_what_shape(tmp_path: Path) -> None:
    """A clock step the catalog may not name: the difference in the offset series is a step
    at the true time (12 s = round 2400)."""
    from hiltime.fitting.catalog import CATALOG

    cap = make_capture(tmp_path, true_model(steps=((12_000_000_000, 2_000_000),)), seed=13)
    catalog = tuple(c for c in CATALOG if c.name != "clock-step")
    led = diagnose(load_measurement(cap), catalog=catalog)
    assert led.unexplained, led.text()
    desc = led.where["description"]
    off = [d for d in desc if d["quantity"] == "offset" and "rounds" in d]
    assert off, desc
    d = off[0]
    assert d["shape"] == "step"
    assert abs(d["rounds"][0] - 2400) < 200  # where the step is
    assert abs(abs(d["difference_ns"]) - 2_000_000) < 600_000
    assert "an unknown effect remains" in led.where["sentence"] and "shaped like a step" in led.where["sentence"]
    assert led.rejected or led.steps  # what was tried last, with its gap
    assert "an unknown effect remains (gap" in led.text()
    from hiltime.report.fitfigures import ledger_figure

    fig = ledger_figure(led)  # the gap per step, and the quantity where the unknown effect shows
    assert len(fig.axes) == 2 and "offset" in fig.axes[1].get_ylabel()


@pytest.mark.parametrize(("shape", "series"), [
    ("step", np.r_[np.zeros(3000), np.full(2000, 5e6)]),
    ("burst", np.r_[np.zeros(2000), np.full(100, 5e6), np.zeros(2900)]),
    ("slow drift", np.linspace(0, 1e6, 5000) + np.random.default_rng(0).normal(0, 2e4, 5000)),
    ("periodic", 1e6 * np.sin(np.arange(5000) * 2 * np.pi / 500)),
])
def test_shapes(shape: str, series: np.ndarray) -> None:
    assert classify_shape(series) == shape
