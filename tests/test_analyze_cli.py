"""`hiltime analyze` as a user runs it: outputs, and one clear line with exit code 2 on bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from hiltime.cli import main

pytestmark = pytest.mark.xdist_group("analyze-cli")

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("pair")
    assert main(["simulate", str(ROOT / "rigs/loopback.toml"), "--rounds", "1500", "--drift-ppm", "30",
                 "--seed", "2", "--out", str(d), "--force", "--quiet"]) == 0
    return d


def _err(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    lines = [x for x in err if x.startswith("hiltime: error:")]
    assert len(lines) == 1, err
    assert "Traceback" not in "\n".join(err)
    return lines[0]


def test_json_and_rounds_out(pair: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    js, pq, csv = tmp_path / "s.json", tmp_path / "r.parquet", tmp_path / "r.csv"
    assert main(["analyze", str(pair), "--json", str(js), "--rounds-out", str(pq), "--quiet"]) == 0
    s = json.loads(js.read_text())
    for key in ("rounds", "sample_time_s", "clock", "delivery_s", "roundtrip_s", "queue_s", "exec_s", "counts"):
        assert key in s
    assert set(s["counts"]) >= {"wire_loss_fwd", "wire_loss_rev", "controller_buffer_drops", "plant_buffer_drops",
                                "controller_empty_reads", "plant_empty_reads"}
    assert s["rounds"] == 1500 and s["sample_time_s"] == 0.005
    assert abs(s["clock"]["drift_ppm"] - 30) < 0.2
    import pandas as pd

    df = pd.read_parquet(pq)
    assert len(df) == 1500 and str(df["t_PO"].dtype) == "Int64"
    # the explicit two-file form gives the same answer, and CSV works
    assert main(["analyze", str(pair / "plant.pcap"), str(pair / "controller.pcap"), "--rig", str(pair / "rig.toml"),
                 "--scope", str(pair / "scope.csv"), "--rounds-out", str(csv), "--quiet"]) == 0
    df2 = pd.read_csv(csv)
    assert np.array_equal(df2["t_BD"].to_numpy(float), df["t_BD"].astype(float).to_numpy(), equal_nan=True)
    # existing outputs are not overwritten without --force
    before = js.read_text()
    assert main(["analyze", str(pair), "--json", str(js), "--quiet"]) == 2
    assert "already exists" in _err(capsys)
    assert js.read_text() == before


def test_summary_printed(pair: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", str(pair)]) == 0
    out = capsys.readouterr().out
    assert "clock drift" in out and "round-trip time" in out


def test_missing_files(pair: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", str(tmp_path / "nope")]) == 2
    assert "no such file" in _err(capsys)
    assert main(["analyze", str(tmp_path / "a.pcap"), str(pair / "controller.pcap"), "--rig", str(pair / "rig.toml")]) == 2
    assert "a.pcap: no such file" in _err(capsys)
    assert main(["analyze", str(pair / "plant.pcap"), str(pair / "controller.pcap")]) == 2
    assert "--rig" in _err(capsys)
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["analyze", str(empty)]) == 2
    assert "no plant.pcap" in _err(capsys)


def test_unreadable_capture(pair: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    junk = tmp_path / "junk.pcap"
    junk.write_bytes(b"this is not a capture at all" * 10)
    assert main(["analyze", str(junk), str(pair / "controller.pcap"), "--rig", str(pair / "rig.toml")]) == 2
    assert "junk.pcap" in _err(capsys)


def test_wrong_ports(pair: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rig = (pair / "rig.toml").read_text().replace("port = 25000", "port = 26000")
    (tmp_path / "rig.toml").write_text(rig)
    assert main(["analyze", str(pair / "plant.pcap"), str(pair / "controller.pcap"), "--rig", str(tmp_path / "rig.toml")]) == 2
    msg = _err(capsys)
    assert "plant.pcap: no UDP datagram between the rig's endpoints" in msg
    assert "25000" in msg  # the flows that are in the file are named


def test_wrong_layout(pair: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # the round counter read from the wrong bytes (a sensor value, not a counter)
    rig = (pair / "rig.toml").read_text()
    rig = rig.replace('round = { offset = 0, type = "u32", endian = "little" }',
                      'round = { offset = 0, type = "u32", endian = "big" }', 1)
    (tmp_path / "rig.toml").write_text(rig)
    assert main(["analyze", str(pair / "plant.pcap"), str(pair / "controller.pcap"), "--rig", str(tmp_path / "rig.toml")]) == 2
    err = _err(capsys)  # the mistake named with its fix
    assert "the round counter" in err and "does not count up" in err and 'set endian = "little"' in err


def test_pair_that_cannot_belong_together(pair: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    other = tmp_path / "other"
    # the same rig simulated later: its rounds start far away from the first pair's
    assert main(["simulate", str(ROOT / "rigs/loopback.toml"), "--rounds", "200", "--seed", "9",
                 "--out", str(other), "--quiet"]) == 0
    from hiltime.io.capture import read_capture

    cap = read_capture(other / "controller.pcap")
    data = bytearray((other / "controller.pcap").read_bytes())
    idx = np.flatnonzero(np.asarray(cap.dport) == 25001)
    for off in np.asarray(cap.payload_off)[idx]:
        v = int.from_bytes(data[off: off + 4], "little") + 1_000_000
        data[off: off + 4] = v.to_bytes(4, "little")
    bad = tmp_path / "controller.pcap"
    bad.write_bytes(bytes(data))  # UDP checksums are now wrong, as after a careless edit; the reader does not care
    assert main(["analyze", str(pair / "plant.pcap"), str(bad), "--rig", str(pair / "rig.toml")]) == 2
    assert "cannot belong together: no common rounds" in _err(capsys)


def test_unknown_scope_format(pair: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = tmp_path / "d"
    shutil.copytree(pair, d)
    (d / "scope.csv").write_text("hello,world\n1,2\n")
    assert main(["analyze", str(d)]) == 2
    assert "scope.csv" in _err(capsys)
    # --no-scope still analyses the rest
    assert main(["analyze", str(d), "--no-scope", "--quiet"]) == 0


def test_make_demo_command_works(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The Makefile's demo line, run as is on its bundled capture directory (outputs in tmp)."""
    text = (ROOT / "Makefile").read_text()
    demo = next(x.split("?=", 1)[1].strip() for x in text.splitlines() if x.startswith("DEMO ?="))
    block = text[text.index("demo: $(STAMP)"):].split("\n\n", 1)[0]
    cmd = " ".join(x.strip().rstrip("\\") for x in block.splitlines()[1:] if "hiltime" in x or x.startswith("\t    "))
    argv = cmd.split("hiltime", 1)[1].split()
    argv = [str(ROOT / demo) if a == "$(DEMO)" else a for a in argv]
    argv = [str(tmp_path / Path(a).name) if a.startswith("reports/") else a for a in argv]
    assert main(argv) == 0, capsys.readouterr().err
    for name in ("demo.html", "demo.pdf", "demo.json", "demo-rounds.parquet"):
        assert (tmp_path / name).stat().st_size > 1000
