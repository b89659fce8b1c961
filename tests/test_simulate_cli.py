"""``hiltime simulate``: the command end to end, its help, and every kind of bad input."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import pandas as pd
import pytest

from hiltime.cli import build_parser, main
from hiltime.commands.simulate import parse_start_ns

ROOT = Path(__file__).resolve().parents[1]
BBB = str(ROOT / "rigs" / "thesis-bbb.toml")
LOOPBACK = str(ROOT / "rigs" / "loopback.toml")

GOOD_RIG = """\
name = "t"
sample_time = {ts}
[plant]
address = "10.0.0.1"
port = 25000
receive_buffer = {plant_buf}
[controller]
address = "10.0.0.2"
port = 25001
receive_buffer = 1
[payload.plant_to_controller]
size = 16
round = {{ offset = 0, type = "u32" }}
[payload.controller_to_plant]
size = 16
round = {{ offset = 0, type = "u32" }}
"""


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    rc = main(argv)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def assert_one_line_error(rc: int, err: str, *needles: str) -> None:
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("hiltime: error: ")
    assert "Traceback" not in err
    for n in needles:
        assert n in lines[0], (n, lines[0])


def test_simulate_writes_everything_and_prints_a_summary(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sim"
    rc, stdout, err = run(["simulate", BBB, "--rounds", "400", "--drift-ppm", "-60", "--offset", "0.75", "--seed", "4", "--out", str(out)], capsys)
    assert rc == 0, err
    names = {"plant.pcap", "controller.pcap", "scope.csv", "rig.toml", "truth.json", "truth.parquet", "truth_ticks.parquet"}
    assert names <= {p.name for p in out.iterdir()}
    assert "400 rounds" in stdout and "drift -60 ppm" in stdout
    assert re.search(r"T_r: median \d+\.\d{3} ms, p99 \d+\.\d{3} ms", stdout)
    assert "dropped at the controller buffer" in stdout and "empty reads" in stdout
    doc = json.loads((out / "truth.json").read_text())
    assert doc["clock"]["offset_ns"] == 750_000_000 and doc["clock"]["drift_ppm"] == -60.0
    assert doc["seed"] == 4
    df = pd.read_parquet(out / "truth.parquet")
    assert len(df) == 400
    # the summary's counts are the truth's
    m = re.search(r"forward: (\d+) lost on the wire, (\d+) dropped", stdout)
    assert m and int(m.group(2)) == int(df["ctrl_dropped"].sum()) and int(m.group(1)) == int(df["fwd_lost"].sum())
    # the scope CSV: 2 rows per controller tick plus the initial one
    ticks = pd.read_parquet(out / "truth_ticks.parquet")
    assert len((out / "scope.csv").read_text().splitlines()) == 1 + 1 + 2 * len(ticks)


def test_options_reach_the_model_and_the_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "o"
    argv = [
        "simulate", LOOPBACK, "--rounds", "300", "--out", str(out), "--quiet",
        "--clock-step", "0.5:-2ms", "--drift-change", "1:25", "--delivery-fwd", "const:300us",
        "--delivery-rev", "uniform:low=100us,high=200us", "--spikes", "none", "--loss-fwd", "0.1",
        "--loss-rev", "0", "--exec", "const:40us", "--plant-exec", "const:10us", "--controller-buffer", "2",
        "--plant-buffer", "3", "--phase", "1ms", "--precision", "us", "--format", "pcapng",
        "--no-background", "--no-scope", "--start", "2024-01-02T03:04:05.123456789Z", "--sample-time", "4ms",
    ]
    rc, stdout, err = run(argv, capsys)
    assert rc == 0, err
    assert stdout == ""
    assert not (out / "scope.csv").exists() and (out / "plant.pcapng").exists()
    doc = json.loads((out / "truth.json").read_text())
    model = doc["model"]
    assert model["plant_period_ns"] == model["controller_period_ns"] == 4_000_000
    assert (model["plant_buffer"], model["controller_buffer"]) == (3, 2)
    assert model["clock"]["steps"] == [[500_000_000, -2_000_000]]
    assert model["clock"]["drift_changes"] == [[1_000_000_000, 25.0]]
    assert model["delivery_fwd"] == {"kind": "constant", "value": 300_000.0}
    assert model["exec_controller"] == {"kind": "constant", "value": 40_000.0}
    assert model["controller_phase_ns"] == 1_000_000 and model["loss_fwd"] == 0.1 and model["loss_rev"] == 0.0
    assert model["effects"] == []
    assert doc["epoch_start_ns"] == 1_704_164_645_123_456_789
    df = pd.read_parquet(out / "truth.parquet")
    assert (df.loc[~df["fwd_lost"], "d_fwd"] >= 300_000).all()
    assert df["fwd_lost"].mean() > 0.03
    head = (out / "plant.pcapng").read_bytes()
    assert head[:4] == bytes.fromhex("0a0d0d0a")
    if shutil.which("tcpdump"):
        lines = subprocess.run(["tcpdump", "-nn", "-r", str(out / "plant.pcapng")], capture_output=True, text=True, check=True).stdout.splitlines()
        assert len(lines) == doc["counts"]["plant_frames"]
        assert doc["counts"]["plant_background"] == 0


def test_help_is_complete(capsys: pytest.CaptureFixture[str]) -> None:
    rc, stdout, _ = run(["simulate", "--help"], capsys)
    assert rc == 0
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    sim = sub.choices["simulate"]  # type: ignore[attr-defined]
    for action in sim._actions:
        if action.dest == "help":
            continue
        assert action.help, action.dest
        for opt in action.option_strings:
            assert opt in stdout
        if action.nargs != 0 and action.default is not None and action.dest not in ("out",):
            assert "default" in action.help, action.dest
    for word in ("ppm", "seconds", "duration", "packets", "plant.pcap", "controller.pcap", "scope.csv", "truth.parquet"):
        assert word in stdout


@pytest.mark.parametrize(
    ("rig_text", "needle"),
    [
        (None, "no such file"),
        ("name = 'x'\nsample_time = [", "not valid TOML"),
        ("name = 'x'\nsample_time = 0.005\n", "[plant]"),
        (GOOD_RIG.format(ts="0", plant_buf=8), "sample_time"),
        (GOOD_RIG.format(ts="-0.005", plant_buf=8), "sample_time"),
        (GOOD_RIG.format(ts="0.005", plant_buf=0), "plant.receive_buffer"),
    ],
)
def test_bad_rig_profiles(tmp_path: Path, capsys: pytest.CaptureFixture[str], rig_text: str | None, needle: str) -> None:
    rig = tmp_path / "rig.toml"
    if rig_text is not None:
        rig.write_text(rig_text)
    out = tmp_path / "out"
    rc, _, err = run(["simulate", str(rig), "--rounds", "10", "--out", str(out)], capsys)
    assert_one_line_error(rc, err, needle)
    assert not out.exists()


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--rounds", "0"], "--rounds"),
        (["--rounds", "-5"], "--rounds"),
        (["--sample-time", "0"], "--sample-time"),
        (["--sample-time=-1ms"], "--sample-time"),
        (["--controller-buffer", "0"], "--controller-buffer"),
        (["--plant-buffer", "0"], "--plant-buffer"),
        (["--drift-ppm", "-1000000"], "backwards"),
        (["--drift-ppm=-2e6"], "backwards"),
        (["--drift-change", "1:-1500000"], "backwards"),
        (["--drift-change", "oops"], "--drift-change"),
        (["--clock-step", "1:banana"], "--clock-step"),
        (["--loss", "1.0"], "loss"),
        (["--loss-fwd", "-0.1"], "loss"),
        (["--delivery", "gamma:mean=200us"], "--delivery"),
        (["--exec", "weird:1"], "--exec"),
        (["--spikes", "2:const:1ms"], "--spikes"),
        (["--start", "yesterday"], "--start"),
        (["--offset", "soon"], "--offset"),
    ],
)
def test_impossible_parameters(tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], needle: str) -> None:
    out = tmp_path / "out"
    rc, _, err = run(["simulate", BBB, "--rounds", "10", "--out", str(out), *extra], capsys)
    assert_one_line_error(rc, err, needle)
    assert not out.exists() or not any(out.iterdir())


def test_unwritable_output(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    afile = tmp_path / "afile"
    afile.write_text("x")
    rc, _, err = run(["simulate", BBB, "--rounds", "10", "--out", str(afile)], capsys)
    assert_one_line_error(rc, err, "not a directory")
    rc, _, err = run(["simulate", BBB, "--rounds", "10", "--out", str(afile / "sub")], capsys)
    assert_one_line_error(rc, err, "afile: is a regular file, not a directory (needed as a directory for")
    if os.path.isdir("/proc/self"):
        rc, _, err = run(["simulate", BBB, "--rounds", "10", "--out", "/proc/self/hiltime-out"], capsys)
        assert_one_line_error(rc, err, "/proc/self/hiltime-out")


def test_nothing_is_overwritten_without_force(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    out.mkdir()
    keep = out / "truth.json"
    keep.write_text("mine")
    other = out / "notes.txt"
    other.write_text("unrelated")
    rc, _, err = run(["simulate", BBB, "--rounds", "10", "--out", str(out)], capsys)
    assert_one_line_error(rc, err, "truth.json", "--force")
    assert keep.read_text() == "mine"
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt", "truth.json"]  # nothing else written either
    rc, _, err = run(["simulate", BBB, "--rounds", "10", "--out", str(out), "--force", "--quiet"], capsys)
    assert rc == 0, err
    assert json.loads(keep.read_text())["rounds"] == 10
    assert other.read_text() == "unrelated"


def test_parse_start() -> None:
    assert parse_start_ns("2025-06-02T10:00:00Z") == 1_748_858_400_000_000_000
    assert parse_start_ns("2025-06-02T12:00:00+02:00") == 1_748_858_400_000_000_000
    assert parse_start_ns("2025-06-02T10:00:00.000000001") == 1_748_858_400_000_000_001
    assert parse_start_ns("1748858400.25") == 1_748_858_400_250_000_000


def test_timestamps_before_1970_are_refused_before_writing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    rc, _, err = run(["simulate", BBB, "--rounds", "10", "--out", str(out), "--start", "1", "--offset=-5"], capsys)
    assert_one_line_error(rc, err, "controller capture", "1970")
    assert not any(out.iterdir())


def test_model_options_are_applied_or_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`simulate --model M --drift-ppm X` runs M with drift X (issue 8 §6: it was ignored); what cannot
    be applied to a fitted model is refused, not dropped."""
    from hiltime.analysis import analyze

    base = tmp_path / "base"
    assert main(["simulate", LOOPBACK, "--rounds", "800", "--drift-ppm", "-40", "--seed", "2", "--out", str(base),
                 "--quiet"]) == 0
    model = tmp_path / "m.json"
    assert main(["fit", str(base), "--out", str(model), "--quiet"]) == 0
    runs = {}
    for name, extra in (("as-is", []), ("drift", ["--drift-ppm", "120", "--loss", "0.05"])):
        d = tmp_path / name
        assert main(["simulate", LOOPBACK, "--model", str(model), "--rounds", "800", "--seed", "3", "--out", str(d),
                     "--quiet", *extra]) == 0
        runs[name] = (json.loads((d / "truth.json").read_text()), analyze(d / "plant.pcap", d / "controller.pcap",
                                                                         d / "rig.toml"))
    truth, a = runs["as-is"]
    assert abs(a.clock.drift_ppm + 40) < 5  # the model's own (fitted) drift
    truth, a = runs["drift"]
    assert truth["model"]["clock"]["drift_ppm"] == 120.0 and truth["model"]["loss_fwd"] == 0.05
    assert abs(a.clock.drift_ppm - 120) < 5  # measured back from the captures
    tr = pd.read_parquet(tmp_path / "drift" / "truth.parquet")
    tt = pd.read_parquet(tmp_path / "drift" / "truth_ticks.parquet")
    # the losses measured back are the simulated ones, exactly (none falls at the captures' edges:
    # the last is 34 ticks before the end)
    assert 15 < int(tr.fwd_lost.sum()) < 70  # 5 % of 800
    assert a.timeline.counts["wire_loss_fwd"] == int(tr.fwd_lost.sum())
    assert a.timeline.counts["wire_loss_rev"] == int(tt.rev_lost.sum())
    for extra in (["--spikes", "0.01:1ms"], ["--sample-time", "4ms"]):
        assert main(["simulate", LOOPBACK, "--model", str(model), "--out", str(tmp_path / "x"), *extra]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "cannot be applied to the model file" in err
