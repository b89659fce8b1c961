"""``hiltime control sil``: outputs, trends in the CSV, refusals with exit code 2."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from hiltime.cli import main

RIG = Path(__file__).resolve().parent.parent / "rigs" / "thesis-bbb.toml"


def test_control_sil_writes_csv_and_plots(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sil"
    assert main(["control", "sil", str(RIG), "--latency", "1,4,8,14", "--out", str(out)]) == 0
    df = pd.read_csv(out / "sil.csv")
    assert list(df.latency_samples) == [1, 4, 8, 14]
    assert {"latency_samples", "rise_time_s", "overshoot_pct", "stable"} <= set(df.columns)
    stable = df[df.stable]
    assert list(stable.latency_samples) == [1, 4, 8]
    assert stable.overshoot_pct.is_monotonic_increasing
    assert stable.rise_time_s.is_monotonic_decreasing
    for name in ("sil_responses.png", "sil_latency.png"):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    text = capsys.readouterr().out
    assert "unstable at latency 14" in text
    # every printed quantity has its unit: the rise time of latency 1 in ms, as the CSV has it in s
    assert "rise time [ms]" in text and "overshoot [%]" in text
    row = next(line.split() for line in text.splitlines() if line.split()[:1] == ["1"])
    assert abs(float(row[1]) - 1e3 * float(df.rise_time_s[0])) < 1e-3


def test_control_sil_never_overwrites_without_force(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "o"
    assert main(["control", "sil", str(RIG), "--latency", "1", "--out", str(out), "--duration", "3s"]) == 0
    before = (out / "sil.csv").read_bytes()
    assert main(["control", "sil", str(RIG), "--latency", "2", "--out", str(out), "--duration", "3s"]) == 2
    assert "already exists (use --force" in capsys.readouterr().err
    assert (out / "sil.csv").read_bytes() == before
    assert main(["control", "sil", str(RIG), "--latency", "2", "--out", str(out), "--duration", "3s", "--force"]) == 0
    assert pd.read_csv(out / "sil.csv").latency_samples.tolist() == [2]


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--latency", "x"], "--latency"),
        (["--latency", "4..2"], "runs backwards"),
        (["--duration", "soon"], "--duration"),
        (["--duration", "1s"], "first pulse"),
        (["--jitter=-1ms"], "--jitter"),
        (["--amplitude", "2"], "--amplitude"),
    ],
)
def test_control_sil_bad_options_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], message: str) -> None:
    assert main(["control", "sil", str(RIG), "--out", str(tmp_path / "x"), *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hiltime: error: ") and message in err
    assert len(err.strip().splitlines()) == 1


def test_control_sil_missing_rig(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["control", "sil", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "x")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_control_help(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["control", "sil", "--help"]) == 0
    assert "--latency" in capsys.readouterr().out
    assert main(["control"]) == 2
