"""The timeline's hard cases, made from real capture files by editing them as they happen in
the field: counters that wrap, duplicated datagrams, reordering on the wire, captures that start
and stop at different times, and unrelated traffic on the rig's hosts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hiltime.analysis import analyze
from hiltime.cli import main
from hiltime.io.capture import read_capture
from hiltime.synth.pcapwrite import write_pcap

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("tl")
    assert main(["simulate", str(ROOT / "rigs/loopback.toml"), "--rounds", "2000", "--drift-ppm", "150",
                 "--seed", "4", "--loss", "0.01", "--out", str(d), "--quiet"]) == 0
    return d


@pytest.fixture(scope="module")
def base(pair: Path) -> pd.DataFrame:
    return analyze(pair / "plant.pcap", pair / "controller.pcap", pair / "rig.toml").to_pandas()


class Records:
    """The records of a (classic, ns) pcap written by `hiltime simulate`, editable."""

    def __init__(self, path: Path) -> None:
        self.cap = read_capture(path)
        raw = np.asarray(self.cap.buffer)
        n = self.cap.n_records
        caplen = np.asarray(self.cap.caplen)
        starts = 24 + 16 * np.arange(1, n + 1) + np.concatenate([[0], np.cumsum(caplen)[:-1]])
        self.frames = [bytearray(raw[s: s + c].tobytes()) for s, c in zip(starts, caplen, strict=True)]
        self.ts = np.asarray(self.cap.ts_ns).copy()
        self.data_off = starts
        self.payload_rel = np.asarray(self.cap.payload_off) - starts  # payload offset inside each frame

    def udp(self, dport: int) -> np.ndarray:
        return np.flatnonzero(np.asarray(self.cap.dport) == dport)

    def add_to_u32(self, index: np.ndarray, field_offset: int, delta: int) -> None:
        for i in index:
            o = int(self.payload_rel[i]) + field_offset
            v = (int.from_bytes(self.frames[i][o: o + 4], "little") + delta) % 2**32
            self.frames[i][o: o + 4] = v.to_bytes(4, "little")

    def write(self, path: Path, keep: np.ndarray | None = None, extra: list[tuple[int, bytes]] | None = None) -> None:
        items = [(int(self.ts[i]), bytes(self.frames[i])) for i in (range(len(self.frames)) if keep is None else keep)]
        items += extra or []
        items.sort(key=lambda x: x[0])
        buf = b"".join(f for _, f in items)
        off = np.concatenate([[0], np.cumsum([len(f) for _, f in items])])
        write_pcap(path, np.array([t for t, _ in items], dtype=np.int64), buf, off)


def _cols(df: pd.DataFrame, names: tuple[str, ...]) -> pd.DataFrame:
    return df[list(names)].reset_index(drop=True)


def test_counters_that_wrap(pair: Path, base: pd.DataFrame, tmp_path: Path) -> None:
    """u32 counters that pass 2**32 in the middle of the capture unwrap to consecutive rounds."""
    delta = 2**32 - 700
    out = tmp_path / "wrap"
    out.mkdir()
    for name in ("plant", "controller"):
        rec = Records(pair / f"{name}.pcap")
        fwd, rev = rec.udp(25001), rec.udp(25000)
        rec.add_to_u32(fwd, 0, delta)  # round
        rec.add_to_u32(rev, 0, delta)  # round used
        rec.add_to_u32(rev, 4, delta)  # seq
        rec.add_to_u32(fwd, 4, delta)  # consumed (none = all ones wraps to a value: only where set)
        rec.write(out / f"{name}.pcap")
    # 'none yet' (all ones) was shifted too; those few early values are now ordinary numbers
    df = analyze(out / "plant.pcap", out / "controller.pcap", pair / "rig.toml").to_pandas()
    assert df["round"].iloc[0] == base["round"].iloc[0] + delta
    assert df["round"].is_monotonic_increasing and len(df) == len(base)
    assert int(df["round"].iloc[-1]) > 2**32  # it did cross the wrap
    body = slice(20, len(df) - 10)
    for c in ("t_PO", "t_PD", "t_BO", "t_BD", "T_d", "D_q1"):
        assert df[c].iloc[body].equals(base[c].iloc[body]), c
    assert (df["fate"].astype(str).iloc[body] == base["fate"].astype(str).iloc[body]).all()


def test_duplicates_are_removed_and_counted(pair: Path, base: pd.DataFrame, tmp_path: Path) -> None:
    """`tcpdump -i any` sees a datagram twice: the analysis is unchanged and says so."""
    rec = Records(pair / "plant.pcap")
    idx = rec.udp(25001)[::25]
    extra = [(int(rec.ts[i]) + 1_000, bytes(rec.frames[i])) for i in idx]  # the copy, 1 µs later
    rec.write(tmp_path / "plant.pcap", extra=extra)
    a = analyze(tmp_path / "plant.pcap", pair / "controller.pcap", pair / "rig.toml")
    df = a.to_pandas()
    names = ("t_PO", "t_BD", "dt_P", "T_r", "fate")
    pd.testing.assert_frame_equal(_cols(df, names), _cols(base, names))
    assert any(f"{len(idx)} duplicate" in n for n in a.summary["notes"])


def test_reordering_on_the_wire(pair: Path, base: pd.DataFrame, tmp_path: Path) -> None:
    """Round r+1 reaches the controller before round r: each keeps its own arrival time."""
    rec = Records(pair / "controller.pcap")
    fwd = rec.udp(25001)
    swaps = fwd[100:1800:97]
    nxt = {int(i): int(fwd[np.searchsorted(fwd, i) + 1]) for i in swaps}
    for i, j in nxt.items():  # r+1 now arrives 1 µs before r did
        rec.ts[j] = rec.ts[i] - 1_000
    rec.write(tmp_path / "controller.pcap")
    df = analyze(pair / "plant.pcap", tmp_path / "controller.pcap", pair / "rig.toml").to_pandas()
    moved = np.array(list(nxt.values()))
    r_moved = np.asarray(rec.cap.ts_ns)  # original times, for the untouched ones
    t_pd = df["t_PD"].astype("float64").to_numpy()
    want = base["t_PD"].astype("float64").to_numpy().copy()
    # the rounds carried by the moved records
    rounds = [int.from_bytes(rec.frames[j][int(rec.payload_rel[j]): int(rec.payload_rel[j]) + 4], "little") for j in moved]
    r0 = int(df["round"].iloc[0])
    for j, r in zip(moved, rounds, strict=True):
        want[r - r0] = rec.ts[j]
    assert np.array_equal(t_pd, want, equal_nan=True)
    assert r_moved.size > 0
    # reordering is not loss: the fates of the moved rounds did not change
    assert (df["fate"].astype(str).to_numpy()[np.array(rounds) - r0] == base["fate"].astype(str).to_numpy()[np.array(rounds) - r0]).all()


def test_captures_that_start_and_stop_at_different_times(pair: Path, base: pd.DataFrame, tmp_path: Path) -> None:
    rec = Records(pair / "controller.pcap")
    ts = rec.ts
    lo, hi = np.percentile(ts, [25, 70]).astype(np.int64)
    keep = np.flatnonzero((ts >= lo) & (ts <= hi))
    rec.write(tmp_path / "controller.pcap", keep=keep)
    a = analyze(pair / "plant.pcap", tmp_path / "controller.pcap", pair / "rig.toml")
    df = a.to_pandas()
    fate = df["fate"].astype(str).to_numpy()
    want = base["fate"].astype(str).to_numpy()
    # every round still has a fate ...
    assert not (fate == "unknown").any()
    # ... the plant's capture alone shows which rounds were applied ...
    assert np.array_equal(fate == "applied", want == "applied")
    # ... and a round that never came back is a loss or a drop only where the controller was
    # capturing; outside, it is told apart as sent while the other side was not listening
    t_po = df["t_PO"].astype("float64").to_numpy()
    inside_cov = (t_po >= lo - 1_000_000) & (t_po <= hi - 20_000_000)
    lost = want != "applied"
    assert (fate[lost & ~inside_cov & (t_po < lo)] == "outside_capture").all()
    assert np.array_equal(fate[lost & inside_cov], want[lost & inside_cov])
    assert a.summary["counts"]["wire_loss_fwd"] == int((want[inside_cov] == "lost_fwd").sum())
    # inside the overlap the per-round values are those of the full analysis
    inside = df["t_PD"].notna().to_numpy()
    # a reply sent after the controller's capture stopped is not in it (the capture's edge):
    # exactly those rounds lose their reply's send time t_BO; the plant's capture still has
    # the reply's arrival, so t_BD and T_r stay known; nothing else is lost
    t_bo = base["t_BO"].astype("float64").to_numpy()
    after_stop = inside & (t_bo > a.clock.to_ref(int(hi)))
    assert after_stop.sum() >= 1  # the edge case is exercised
    for c in ("t_PO", "t_PD", "t_BO", "t_BD", "T_r"):
        known = inside & df[c].notna().to_numpy()
        gone = inside & base[c].notna().to_numpy() & ~known
        assert np.array_equal(gone, after_stop if c == "t_BO" else np.zeros_like(gone)), (c, np.flatnonzero(gone))
        assert df[c][known].equals(base[c][known]), c
    # the clock is still fitted on the overlap
    assert abs(a.summary["clock"]["drift_ppm"] - 150) < 0.5


def test_unrelated_traffic_is_ignored(pair: Path, base: pd.DataFrame, tmp_path: Path) -> None:
    """More unrelated UDP on the plant host, also from the controller's address on other ports."""
    rec = Records(pair / "plant.pcap")
    i = int(rec.udp(25001)[0])
    extra = []
    for k in range(300):
        f = bytearray(rec.frames[i])
        # same hosts, other ports: bytes 34..37 are the UDP ports of an untagged IPv4 frame
        f[34:36] = (40000 + k).to_bytes(2, "big")
        f[36:38] = (53).to_bytes(2, "big")
        extra.append((int(rec.ts[0]) + k * 7_000_000, bytes(f)))
    rec.write(tmp_path / "plant.pcap", extra=extra)
    df = analyze(tmp_path / "plant.pcap", pair / "controller.pcap", pair / "rig.toml").to_pandas()
    names = ("t_PO", "t_BD", "T_r", "D_q2", "fate")
    pd.testing.assert_frame_equal(_cols(df, names), _cols(base, names))
