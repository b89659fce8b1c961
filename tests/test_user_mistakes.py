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
    # the report lists it first among its notes; fit's model file carries it too
    html = tmp_path / "r.html"
    assert main(["analyze", str(cut), str(pair / "controller.pcap"), "--rig", str(pair / "rig.toml"),
                 "--html", str(html), "--no-validate", "--quiet"]) == 0
    assert f"<li>warning: {listed[0]}</li>" in html.read_text()
    model = tmp_path / "m.json"
    assert main(["fit", str(cut), str(pair / "controller.pcap"), "--rig", str(pair / "rig.toml"),
                 "--out", str(model), "--quiet"]) == 0
    assert json.loads(model.read_text())["warnings"] == listed
    assert _warnings(capsys.readouterr().err) == listed + listed


def test_fit_and_diagnose_take_explicit_files_and_write_their_warnings(
        pair: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    # Wireshark's own names, in another directory than the rig profile
    wd = tmp_path / "wireshark"
    wd.mkdir()
    shutil.copy(pair / "plant.pcap", wd / "bbb-eth0.pcapng")
    shutil.copy(pair / "controller.pcap", wd / "pc-enp3s0.pcapng")
    # the directory form cannot know which is which: it says so and how to give them
    assert main(["analyze", str(wd), "--rig", str(pair / "rig.toml"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "bbb-eth0.pcapng, pc-enp3s0.pcapng: give them by name" in err and err.count("\n") == 1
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


CAPTURES = ROOT / "captures"


def _one_error(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    lines = [x for x in err.splitlines() if x.startswith("hiltime: error:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_captures_the_other_way_round_are_named(pair: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", str(pair / "controller.pcap"), str(pair / "plant.pcap"), "--rig", str(pair / "rig.toml"),
                 "--quiet"]) == 2
    err = _one_error(capsys)
    assert "the other way round" in err and "give the plant's capture first" in err
    # a real rig run too (10 us of delivery: the swap is seen in every round)
    d = CAPTURES / "rig-echo-fast"
    assert main(["analyze", str(d / "controller.pcap"), str(d / "plant.pcap"), "--rig", str(d / "rig.toml"),
                 "--no-validate", "--quiet"]) == 2
    assert "the other way round" in _one_error(capsys)


def test_one_capture_given_as_both_is_named(pair: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rig = str(pair / "rig.toml")
    assert main(["analyze", str(pair / "plant.pcap"), str(pair / "plant.pcap"), "--rig", rig, "--quiet"]) == 2
    assert "given as both" in _one_error(capsys)
    # a copy under another name: the timestamps give it away
    shutil.copy(pair / "plant.pcap", tmp_path / "controller.pcap")
    assert main(["analyze", str(pair / "plant.pcap"), str(tmp_path / "controller.pcap"), "--rig", rig, "--quiet"]) == 2
    assert "same timestamp in both captures" in _one_error(capsys)
    # a capture directory whose two captures are one merged capture of both hosts (mergecap)
    merged = tmp_path / "merged"
    merged.mkdir()
    both = _merge(pair / "plant.pcap", pair / "controller.pcap")
    for name in ("plant.pcap", "controller.pcap"):
        (merged / name).write_bytes(both)
    shutil.copy(pair / "rig.toml", merged / "rig.toml")
    assert main(["analyze", str(merged), "--quiet"]) == 2
    assert "same timestamp in both captures" in _one_error(capsys)
    # ... and given alone: analysed as one capture, with a warning that names the merge
    js = tmp_path / "m.json"
    assert main(["analyze", str(merged / "plant.pcap"), "-", "--rig", rig, "--json", str(js), "--quiet"]) == 0
    w = json.loads(js.read_text())["warnings"]
    assert len(w) == 1 and "appear twice" in w[0] and "merged from both hosts" in w[0]


def _merge(a: Path, b: Path) -> bytes:
    """Both pcap files' records in time order, under the first one's header (what mergecap writes)."""
    import struct

    recs = []
    for f in (a, b):
        data = f.read_bytes()
        head, off = data[:24], 24
        while off + 16 <= len(data):
            sec, frac, incl, _orig = struct.unpack_from("<IIII", data, off)
            recs.append(((sec, frac), data[off:off + 16 + incl]))
            off += 16 + incl
    recs.sort(key=lambda r: r[0])
    return head + b"".join(r for _, r in recs)


def test_captures_of_two_different_runs_are_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    a, b = CAPTURES / "rig-echo-impaired", CAPTURES / "rig-echo-matched"  # same rig profile, 40 min apart
    assert (a / "rig.toml").read_text() == (b / "rig.toml").read_text()
    assert main(["analyze", str(a / "plant.pcap"), str(b / "controller.pcap"), "--rig", str(a / "rig.toml"),
                 "--no-validate", "--quiet"]) == 2
    assert "two different runs" in _one_error(capsys)
    assert main(["analyze", str(b / "plant.pcap"), str(a / "controller.pcap"), "--rig", str(a / "rig.toml"),
                 "--no-validate", "--quiet"]) == 2
    assert "two different runs" in _one_error(capsys)
    # two runs whose T_d is negative in (nearly) every round, like a swap, but spread over half a sample
    slow = CAPTURES / "rig-echo-slow"
    assert main(["analyze", str(b / "plant.pcap"), str(slow / "controller.pcap"), "--rig", str(b / "rig.toml"),
                 "--no-validate", "--quiet"]) == 2
    err = _one_error(capsys)
    assert "two different runs" in err and "the captures are given the other way round" not in err
    # two simulations from one epoch overlap in time: the delivery time spreads over a whole sample
    s1, s2 = CAPTURES / "sim-slow", CAPTURES / "sim-matched"
    assert main(["analyze", str(s1 / "plant.pcap"), str(s2 / "controller.pcap"), "--rig", str(s1 / "rig.toml"),
                 "--no-validate", "--quiet"]) == 2
    assert "two different runs" in _one_error(capsys)


def test_runs_apart_in_time_but_plausible_give_a_warning(pair: Path, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    """No overlap in time alone may be a controller clock far off: exit 0, with a warning naming both."""
    other = tmp_path / "later"
    assert main(["simulate", str(ROOT / "rigs/loopback.toml"), "--rounds", "600", "--drift-ppm", "-40", "--seed", "3",
                 "--offset", "600", "--out", str(other), "--quiet"]) == 0
    js = tmp_path / "s.json"
    assert main(["analyze", str(other), "--json", str(js), "--no-validate", "--quiet"]) == 0
    s = json.loads(js.read_text())
    assert len(s["warnings"]) == 1 and "do not overlap in time" in s["warnings"][0]
    assert "+600.0 s" in s["warnings"][0]
    assert abs(s["clock"]["offset_s"] - 600) < 1e-3  # and the numbers are still right for a far-off clock
    assert _warnings(capsys.readouterr().err) == s["warnings"]


def _rig_with(pair: Path, tmp_path: Path, old: str, new: str) -> Path:
    text = (pair / "rig.toml").read_text()
    assert old in text
    p = tmp_path / "rig.toml"
    p.write_text(text.replace(old, new))
    return p


def test_a_field_beyond_the_payload_is_named_not_sent_to_the_addresses(
        pair: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = (pair / "rig.toml").read_text()
    # the profile says 64-byte payloads with 'consumed' at byte 56; the datagrams carry 48
    rig = _rig_with(pair, tmp_path, "size = 48\n", "size = 64\n")
    rig.write_text(rig.read_text().replace("consumed = { offset = 4,", "consumed = { offset = 56,"))
    assert "offset = 56" in rig.read_text() and text != rig.read_text()
    assert main(["analyze", str(pair / "plant.pcap"), str(pair / "controller.pcap"), "--rig", str(rig), "--quiet"]) == 2
    err = _one_error(capsys)
    assert "'consumed' field at offset 56" in err and "beyond the end of the payload" in err and "48 bytes" in err
    assert "no UDP datagram" not in err


def test_a_payload_size_other_than_the_profiles_warns(pair: Path, tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    rig = _rig_with(pair, tmp_path, "size = 40\n", "size = 44\n")
    js = tmp_path / "s.json"
    assert main(["analyze", str(pair / "plant.pcap"), str(pair / "controller.pcap"), "--rig", str(rig),
                 "--json", str(js), "--no-validate", "--quiet"]) == 0
    w = json.loads(js.read_text())["warnings"]
    assert len(w) == 2 and all("payloads (port 25001 -> 25000) are 40 bytes long" in x and "size = 44" in x for x in w)
    assert _warnings(capsys.readouterr().err) == w


def test_fewer_than_a_handful_of_rounds_is_an_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = tmp_path / "short"
    assert main(["simulate", str(ROOT / "rigs/loopback.toml"), "--rounds", "6", "--out", str(d), "--quiet"]) == 0
    assert main(["analyze", str(d), "--quiet"]) == 2
    err = _one_error(capsys)
    assert "only 6 round(s) seen in both captures" in err and "need at least 10" in err
    assert main(["analyze", str(d / "plant.pcap"), "-", "--rig", str(d / "rig.toml"), "--quiet"]) == 2
    assert "need at least 10" in _one_error(capsys)


def test_plant_only_gives_dt_p_as_the_truth_and_claims_no_one_way_delay(
        pair: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import numpy as np
    import pandas as pd

    truth = pd.read_parquet(pair / "truth.parquet")
    got = truth[truth.t_BD >= 0]
    dtp = (got.t_BD - got.t_PO).to_numpy(np.int64)
    js = tmp_path / "p.json"
    assert main(["analyze", str(pair / "plant.pcap"), "-", "--rig", str(pair / "rig.toml"), "--json", str(js)]) == 0
    out = capsys.readouterr().out
    s = json.loads(js.read_text())
    assert s["warnings"] == [] and s["captures"] == ["plant"]
    # dt_P within the capture's timestamp precision (1 us) of the simulation's truth
    assert abs(s["dt_P_s"]["median"] - np.median(dtp) / 1e9) < 1.5e-6
    assert abs(s["dt_P_s"]["p99"] - np.percentile(dtp, 99) / 1e9) < 1.5e-6
    assert abs(s["dt_P_s"]["max"] - dtp.max() / 1e9) < 1.5e-6
    assert "plant dt_P" in out and "ms" in out.split("plant dt_P")[1].splitlines()[0]
    # no one-way delay, delivery time or clock claimed; the notes say why, and are true for one capture
    assert s["clock"]["drift_ppm"] is None and s["delivery_s"]["median"] is None
    assert all(v is None for d in s["one_way_s"].values() for v in d.values())
    assert s["dt_B_s"]["median"] is None
    notes = " ".join(s["notes"])
    assert "one capture, the plant's" in notes and "no one-way delay" in notes
    assert "matched across the two captures" not in notes


def test_controller_only_gives_dt_b(pair: Path, tmp_path: Path) -> None:
    import numpy as np
    import pandas as pd

    truth = pd.read_parquet(pair / "truth.parquet")
    js = tmp_path / "c.json"
    assert main(["analyze", "-", str(pair / "controller.pcap"), "--rig", str(pair / "rig.toml"), "--json", str(js),
                 "--quiet"]) == 0
    s = json.loads(js.read_text())
    assert s["warnings"] == [] and s["captures"] == ["controller"]
    # dt_B on the controller's own clock: t_BO - t_PD of the truth, scaled by the clock's rate (-40 ppm)
    ok = (truth.t_BO >= 0) & (truth.t_PD >= 0) & (truth.ctrl_dropped == 0)
    dtb = (truth.t_BO - truth.t_PD)[ok].to_numpy(np.int64) * (1 - 40e-6)
    assert s["dt_B_s"]["median"] == pytest.approx(np.median(dtb) / 1e9, abs=2e-6)
    assert s["dt_P_s"]["median"] is None and s["roundtrip_s"]["median"] is None
    notes = " ".join(s["notes"])
    assert "one capture, the controller's" in notes and "matched across the two captures" not in notes


#: Analysed as a user runs them, with the model fit and validation (and, for the quadcopter run,
#: the control prediction); the others without validation (its cost is the fit: ~12 s each).
FULL = ("rig-echo-impaired", "rig-quadcopter")


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in FULL else n
                                  for n in sorted(p.name for p in CAPTURES.iterdir() if p.is_dir())])
def test_every_bundled_capture_gives_no_warning(name: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """No false alarms: analyze warns of nothing on any bundled capture."""
    js = tmp_path / "s.json"
    extra = [] if name in FULL else ["--no-validate"]
    assert main(["analyze", str(CAPTURES / name), "--json", str(js), "--quiet", *extra]) == 0
    s = json.loads(js.read_text())
    assert s["warnings"] == []
    assert ("validation" in s) == (name in FULL)
    assert "warning" not in capsys.readouterr().err


@pytest.mark.parametrize(("old", "new", "fix"), [
    ('round = { offset = 0, type = "u32", endian = "little" }\nconsumed',
     'round = { offset = 0, type = "u32", endian = "big" }\nconsumed', 'set endian = "little"'),
    ('round = { offset = 0, type = "u32", endian = "little" }\nconsumed',
     'round = { offset = 8, type = "u32", endian = "little" }\nconsumed', "set offset = 0 for it"),
])
def test_a_counter_at_the_wrong_byte_order_or_offset_is_named_with_the_fix(
        pair: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], old: str, new: str, fix: str) -> None:
    rig = _rig_with(pair, tmp_path, old, new)
    assert main(["analyze", str(pair), "--rig", str(rig), "--quiet"]) == 2
    err = _one_error(capsys)
    assert "plant->controller: the round counter" in err and "does not count up" in err and fix in err


def test_control_predict_and_whatif_take_explicit_files(pair: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    run = CAPTURES / "rig-quadcopter"
    before = sorted(p.name for p in run.iterdir())
    monkeypatch.chdir(tmp_path)
    assert main(["control", "predict", str(run / "plant.pcap"), str(run / "controller.pcap"), "--rig",
                 str(run / "rig.toml"), "--trajectory", str(run / "trajectory.parquet")]) == 0
    out = capsys.readouterr().out
    doc = json.loads((tmp_path / "predict.json").read_text())  # default: the current directory
    assert doc["warnings"] == [] and doc["pulses"] == 20 and None not in doc["latency_samples"]
    assert "pred. rise [ms]" in out and "mean abs error: rise time" in out and " ms, overshoot" in out
    assert sorted(p.name for p in run.iterdir()) == before  # nothing written into the bundled run
    monkeypatch.chdir(run)
    assert main(["control", "predict", "."]) == 2
    assert "give --out" in _one_error(capsys)
    monkeypatch.chdir(tmp_path)
    assert main(["control", "predict", str(run / "plant.pcap"), str(run / "controller.pcap"), "--rig",
                 str(run / "rig.toml")]) == 2
    assert "--trajectory" in _one_error(capsys)
    w = tmp_path / "w"
    assert main(["whatif", str(pair / "plant.pcap"), str(pair / "controller.pcap"), "--rig", str(pair / "rig.toml"),
                 "--controller-buffer", "3", "--out", str(w), "--quiet"]) == 0
    doc = json.loads((w / "whatif.json").read_text())
    assert doc["changes"] == {"controller_buffer": 3} and doc["warnings"] == []


def test_whatif_json_carries_the_warnings(pair: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cut = tmp_path / "plant_cut.pcap"
    cut.write_bytes((pair / "plant.pcap").read_bytes()[:-7])
    w = tmp_path / "w"
    assert main(["whatif", str(cut), str(pair / "controller.pcap"), "--rig", str(pair / "rig.toml"),
                 "--plant-buffer", "2", "--out", str(w), "--quiet"]) == 0
    listed = json.loads((w / "whatif.json").read_text())["warnings"]
    assert len(listed) == 1 and "truncated record" in listed[0]
    assert _warnings(capsys.readouterr().err) == listed
