"""``hiltime capinfo`` and reading captures written by ``hiltime simulate`` (known truth)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from hiltime.cli import main
from hiltime.io.capture import read_capture
from test_capture_frames import eth, ipv4, pcap_file, udp

ROUNDS = 400


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """A simulated loopback run (pcap) and the same run as pcapng at microsecond precision."""
    out = {}
    for fmt, extra in (("pcap", []), ("pcapng", ["--precision", "us"])):
        d = tmp_path_factory.mktemp(f"sim-{fmt}")
        rc = main(["simulate", "rigs/loopback.toml", "--rounds", str(ROUNDS), "--out", str(d), "--force",
                   "--quiet", "--no-scope", "--seed", "3", "--format", fmt, *extra])
        assert rc == 0
        out[fmt] = d
    return out


def _plant_file(d):
    return next(p for p in d.iterdir() if p.name.startswith("plant."))


def test_simulated_capture_matches_truth(sim) -> None:
    d = sim["pcap"]
    truth = json.loads((d / "truth.json").read_text())
    rounds = pd.read_parquet(d / "truth.parquet")
    cap = read_capture(_plant_file(d))
    assert cap.n_records == truth["counts"]["plant_frames"] and not cap.damage
    flows = cap.udp_flows()
    fwd = flows[flows.packets == truth["counts"]["plant_rig_fwd"]]
    assert len(fwd) >= 1
    # the plant's sends: captured at epoch + t_PO (plant clock = true time), 5 ms apart
    row = fwd.iloc[0]
    sel = (cap.sport == row.sport) & (cap.dport == row.dport)
    sent = rounds.loc[~rounds.t_PO.isna(), "t_PO"].to_numpy(np.int64) + truth["epoch_start_ns"]
    assert np.array_equal(np.sort(cap.ts_ns[sel]), np.sort(sent))
    assert row.rate_pps == pytest.approx(200.0, rel=0.01)


def test_pcapng_at_us_precision_matches_pcap(sim) -> None:
    a = read_capture(_plant_file(sim["pcap"]))
    b = read_capture(_plant_file(sim["pcapng"]))
    assert b.format == "pcapng" and a.n_records == b.n_records
    assert np.array_equal(a.ts_ns // 1000, b.ts_ns // 1000) and (b.ts_ns % 1000 == 0).all()
    assert np.array_equal(a.sport, b.sport) and np.array_equal(a.payload_len, b.payload_len)


def test_capinfo_json_one_and_several(sim, capsys) -> None:
    p1, p2 = _plant_file(sim["pcap"]), _plant_file(sim["pcapng"])
    assert main(["capinfo", "--json", str(p1)]) == 0
    doc = json.loads(capsys.readouterr().out)
    truth = json.loads((sim["pcap"] / "truth.json").read_text())
    for key in ("records", "first_ns", "last_ns", "link_types", "udp_flows", "damage"):
        assert key in doc
    cap = read_capture(p1)
    assert doc["records"] == truth["counts"]["plant_frames"]
    assert doc["first_ns"] == int(cap.ts_ns.min()) and doc["last_ns"] == int(cap.ts_ns.max())
    assert doc["link_types"] == [{"link_type": 1, "name": "EN10MB", "records": doc["records"]}]
    assert doc["damage"] == [] and doc["format"] == "pcap"
    assert sum(f["packets"] for f in doc["udp_flows"]) == int((cap.sport >= 0).sum())
    assert main(["capinfo", "--json", str(p1), str(p2)]) == 0
    docs = json.loads(capsys.readouterr().out)
    assert isinstance(docs, list) and [x["format"] for x in docs] == ["pcap", "pcapng"]
    assert docs[0]["records"] == docs[1]["records"]


def test_capinfo_text(sim, capsys) -> None:
    assert main(["capinfo", str(_plant_file(sim["pcap"]))]) == 0
    out = capsys.readouterr().out
    assert "File format:         pcap" in out and "Damage:              none" in out
    assert "pkt/s" in out and "Records:" in out


def test_capinfo_damaged_file(tmp_path, capsys) -> None:
    recs = [(10**18 + i * 5_000_000, eth(0x0800, ipv4("10.0.0.1", "10.0.0.2", 17, udp(1, 2, b"abcd"))))
            for i in range(4)]
    data = pcap_file(recs)
    p = tmp_path / "killed.pcap"
    p.write_bytes(data[:-7])  # the writer was killed inside the last record
    at = 24 + 3 * (16 + len(recs[0][1]))
    rc = main(["capinfo", "--json", str(p)])  # the CLI prints its warnings itself, one line each
    assert rc == 0
    out = capsys.readouterr()
    assert out.err.startswith(f"hiltime: warning: {p}: offset {at}: truncated record data")
    doc = json.loads(out.out)
    assert doc["records"] == 3 and doc["damage"][0]["offset"] == at and doc["damage"][0]["stopped"]
    # from a shell: the warning is one line on stderr, the exit code 0
    r = subprocess.run([sys.executable, "-c", "from hiltime.cli import console_main; console_main()",
                        "capinfo", str(p)], capture_output=True, text=True)
    assert r.returncode == 0 and "Records:             3" in r.stdout
    assert r.stderr == f"hiltime: warning: {p}: offset {at}: truncated record data (caplen 46, 39 bytes left); " \
                       "3 records before it kept\n"


def test_capinfo_errors_are_one_line(tmp_path, capsys) -> None:
    junk = tmp_path / "junk.pcap"
    junk.write_bytes(b"\x00" * 100)
    assert main(["capinfo", str(junk)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"hiltime: error: {junk}: offset 0: ")
    assert "Traceback" not in err
    assert main(["capinfo", str(tmp_path / "missing.pcap")]) == 2
    assert "missing.pcap" in capsys.readouterr().err
    empty = tmp_path / "empty.pcapng"
    empty.write_bytes(b"")
    assert main(["capinfo", str(empty)]) == 2
    assert "empty file" in capsys.readouterr().err
    assert main(["capinfo", "--help"]) == 0
    assert "--json" in capsys.readouterr().out
