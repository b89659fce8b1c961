"""A user's mistakes are named, doubtful results say so (stderr and JSON `warnings`), and every
analysing command takes the same inputs (issue 8 §2, §4)."""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import pytest

from hiltime.analysis import analyze
from hiltime.cli import main
from hiltime.errors import HiltimeWarning

pytestmark = pytest.mark.xdist_group("user-mistakes")

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("pair")
    assert main(["simulate", str(ROOT / "rigs/loopback.toml"), "--rounds", "600", "--drift-ppm", "-40",
                 "--seed", "3", "--out", str(d), "--force", "--quiet"]) == 0
    return d


def _warnings(err: str) -> list[str]:
    return [x[len("hiltime: warning: "):] for x in err.splitlines() if x.startswith("hiltime: warning: ")]


def test_clean_pair_has_an_empty_warnings_list(pair: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    js = tmp_path / "s.json"
    assert main(["analyze", str(pair), "--json", str(js), "--quiet"]) == 0
    assert json.loads(js.read_text())["warnings"] == []
    assert _warnings(capsys.readouterr().err) == []


def test_a_damaged_capture_warns_on_stderr_and_in_the_json(pair: Path, tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    cut = tmp_path / "plant_cut.pcap"
    data = (pair / "plant.pcap").read_bytes()
    cut.write_bytes(data[:-7])  # the last record loses 7 bytes
    js = tmp_path / "s.json"
    assert main(["analyze", str(cut), str(pair / "controller.pcap"), "--rig", str(pair / "rig.toml"),
                 "--json", str(js), "--no-validate", "--quiet"]) == 0
    printed = _warnings(capsys.readouterr().err)
    listed = json.loads(js.read_text())["warnings"]
    assert listed == printed and len(listed) == 1
    assert "truncated record" in listed[0] and str(cut) in listed[0]
    # the API: the same on the result object, and still issued as a HiltimeWarning
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        a = analyze(cut, pair / "controller.pcap", pair / "rig.toml")
    assert a.warnings == listed
    assert [str(w.message) for w in caught if issubclass(w.category, HiltimeWarning)] == listed


def test_fit_and_diagnose_take_explicit_files_and_write_their_warnings(
        pair: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    # Wireshark's own names, in another directory than the rig profile
    wd = tmp_path / "wireshark"
    wd.mkdir()
    shutil.copy(pair / "plant.pcap", wd / "bbb-eth0.pcapng")
    shutil.copy(pair / "controller.pcap", wd / "pc-enp3s0.pcapng")
    out_dir = tmp_path / "cwd"
    out_dir.mkdir()
    monkeypatch.chdir(out_dir)
    assert main(["fit", str(wd / "bbb-eth0.pcapng"), str(wd / "pc-enp3s0.pcapng"), "--rig", str(pair / "rig.toml"),
                 "--scope", str(pair / "scope.csv"), "--quiet"]) == 0
    by_name = json.loads((out_dir / "model.json").read_text())  # default: the current directory
    assert by_name["warnings"] == []
    assert main(["fit", str(pair), "--out", str(tmp_path / "dir.json"), "--quiet"]) == 0
    by_dir = json.loads((tmp_path / "dir.json").read_text())
    assert by_name["model"]["clock"] == by_dir["model"]["clock"]
    assert abs(by_dir["model"]["clock"]["drift_ppm"] + 40) < 3
    assert not (pair / "model.json").exists()  # never into the input directory
    # run from inside the capture directory, the default output would land there: refused
    monkeypatch.chdir(pair)
    assert main(["fit", ".", "--quiet"]) == 2
    assert "give --out" in capsys.readouterr().err
    monkeypatch.chdir(out_dir)
    led = tmp_path / "ledger.json"
    assert main(["diagnose", str(wd / "bbb-eth0.pcapng"), str(wd / "pc-enp3s0.pcapng"), "--rig", str(pair / "rig.toml"),
                 "--json", str(led), "--quiet"]) == 0
    assert json.loads(led.read_text())["warnings"] == []
    # one capture is not enough to fit: a one-line error that says which is missing
    assert main(["fit", str(wd / "bbb-eth0.pcapng"), "-", "--rig", str(pair / "rig.toml"), "--out", "x.json"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "controller capture is missing" in err
