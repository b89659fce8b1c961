"""`hiltime batch` and `hiltime sweep` on real Dask: a `dask scheduler` and two `dask worker`
processes on 127.0.0.1 (no mocks, no in-process cluster), against the local cluster the
commands start themselves, and against plain in-process calls of the library.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hiltime.analysis import analyze, find_capture_dir
from hiltime.campaign import process_run, run_batch
from hiltime.campaign.sweep import simulate_point
from hiltime.cli import main
from hiltime.errors import HiltimeWarning

ROOT = Path(__file__).resolve().parents[1]
CAPTURES = ROOT / "captures"
DASK = Path(sys.executable).parent / "dask"
RUNS = ["sim-fast", "rig-echo-slow"]
START_TIMEOUT_S = 90.0  # a busy 2-core machine: the processes import numpy, pandas, numba

pytestmark = pytest.mark.xdist_group("dask-cluster")


@dataclass
class Cluster:
    address: str
    scheduler: subprocess.Popen[bytes]
    workers: list[subprocess.Popen[bytes]] = field(default_factory=list)


def _wait_workers(address: str, n: int) -> None:
    from distributed import Client

    with Client(address, timeout="60s") as c:
        c.wait_for_workers(n, timeout=START_TIMEOUT_S)


def _start_worker(address: str, name: str, log: Path) -> subprocess.Popen[bytes]:
    # --no-nanny: the process is the worker itself, so killing it loses the worker (no restart)
    return subprocess.Popen([str(DASK), "worker", address, "--no-nanny", "--nthreads", "1", "--name", name,
                             "--host", "127.0.0.1", "--no-dashboard", "--death-timeout", "60"],
                            stdout=subprocess.DEVNULL, stderr=log.open("wb"), cwd=log.parent)


def _start_cluster(tmp: Path) -> Cluster:
    sfile = tmp / "scheduler.json"
    sched = subprocess.Popen([str(DASK), "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                              "--scheduler-file", str(sfile)],
                             stdout=subprocess.DEVNULL, stderr=(tmp / "scheduler.log").open("wb"), cwd=tmp)
    deadline = time.monotonic() + START_TIMEOUT_S
    while not sfile.exists() or not sfile.read_text().strip():
        if sched.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError("dask scheduler did not start: " + (tmp / "scheduler.log").read_text()[-2000:])
        time.sleep(0.2)
    address = json.loads(sfile.read_text())["address"]
    cl = Cluster(address, sched)
    cl.workers = [_start_worker(address, f"w{i}", tmp / f"worker{i}.log") for i in (1, 2)]
    _wait_workers(address, 2)
    return cl


def _stop(cl: Cluster) -> None:
    # workers first (while their scheduler is there to say goodbye to), then the scheduler
    for group in (cl.workers, [cl.scheduler]):
        for p in group:
            if p.poll() is None:
                p.terminate()
        for p in group:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cluster]:
    cl = _start_cluster(tmp_path_factory.mktemp("dask"))
    try:
        yield cl
    finally:
        _stop(cl)


def _runs(tmp: Path) -> list[str]:
    broken = tmp / "broken"
    broken.mkdir(exist_ok=True)
    (broken / "plant.pcap").write_bytes(b"not a capture at all")
    (broken / "rig.toml").write_text((CAPTURES / "sim-fast" / "rig.toml").read_text())
    trunc = tmp / "trunc"  # the plant capture cut in the middle of a record: a doubtful run
    trunc.mkdir(exist_ok=True)
    src = CAPTURES / "rig-echo-fast"
    for f in ("controller.pcap", "rig.toml", "scope.csv"):
        (trunc / f).symlink_to(src / f)
    (trunc / "plant.pcap").write_bytes((src / "plant.pcap").read_bytes()[:2_000_000])
    return [str(CAPTURES / r) for r in RUNS] + [str(trunc), str(broken)]


def _frame(c: Path) -> pd.DataFrame:
    return pd.read_parquet(c / "runs.parquet")


@pytest.mark.slow
def test_batch_on_a_real_cluster_equals_the_local_cluster_and_the_library(cluster: Cluster, tmp_path: Path) -> None:
    runs = _runs(tmp_path)
    assert main(["batch", *runs, "--out", str(tmp_path / "remote"), "--scheduler", cluster.address, "--quiet"]) == 0
    assert main(["batch", *runs, "--out", str(tmp_path / "local"), "--workers", "2", "--quiet"]) == 0
    remote, local = _frame(tmp_path / "remote"), _frame(tmp_path / "local")
    pd.testing.assert_frame_equal(remote, local)  # row by row, column by column, dtypes too
    assert list(remote["run"]) == [*RUNS, "trunc", "broken"]
    assert list(remote["status"]) == ["ok"] * (len(RUNS) + 1) + ["error"]
    # the doubtful run's warnings are the analyzer's, the correct runs have none
    f = find_capture_dir(tmp_path / "trunc")
    with pytest.warns(HiltimeWarning, match="truncated record"):
        a = analyze(f["plant"], f["controller"], f["rig"], f["scope"])
    assert a.warnings and list(remote["warnings"].iloc[len(RUNS)]) == a.warnings
    assert all(len(w) == 0 for w in remote["warnings"].iloc[:len(RUNS)])
    meta = json.loads((tmp_path / "remote" / "campaign.json").read_text())
    assert meta["warnings"] == [f"trunc: {w}" for w in a.warnings] and meta["done"] == len(RUNS) + 2
    assert [x["run"] for x in meta["failed"]] == ["broken"]
    err = remote["error"].iloc[-1]
    assert err.startswith(f"{tmp_path / 'broken' / 'plant.pcap'}: ") and "\n" not in err
    # the values are the analyzer's: a plain in-process call gives the same numbers
    for i, name in enumerate(RUNS):
        f = find_capture_dir(CAPTURES / name)
        a = analyze(f["plant"], f["controller"], f["rig"], f["scope"])
        s, df = a.summary, a.to_pandas()
        row = remote.iloc[i]
        assert row["drift_ppm"] == pytest.approx(s["clock"]["drift_ppm"], rel=1e-12)
        assert row["rounds"] == s["rounds"] == len(df)
        t_r = df["T_r"].dropna().to_numpy(np.int64)
        assert row["roundtrip_median_s"] == pytest.approx(np.median(t_r) / 1e9, rel=1e-12)
        assert row["roundtrip_p99_s"] == pytest.approx(np.percentile(t_r, 99) / 1e9, rel=1e-12)
        assert row["controller_buffer_drops"] == s["counts"]["controller_buffer_drops"]
        assert row["plant_empty_reads"] == s["counts"]["plant_empty_reads"]
    # the simulated captures' drift is known: the campaign recovers it
    for name in ("sim-fast",):
        truth = json.loads((CAPTURES / name / "truth.json").read_text())
        drift = truth["model"]["clock"]["drift_ppm"]
        got = remote.set_index("run").loc[name, "drift_ppm"]
        assert abs(got - drift) < 0.5
    # each run's JSON has the summary `hiltime analyze DIR --json --no-validate` writes
    doc = json.loads((tmp_path / "remote" / "runs" / "sim-fast.json").read_text())
    assert main(["analyze", str(CAPTURES / "sim-fast"), "--json", str(tmp_path / "a.json"), "--no-validate", "-q"]) == 0
    assert doc["status"] == "ok" and doc["summary"] == json.loads((tmp_path / "a.json").read_text())
    assert doc["summary"]["rounds"] == 12000 and doc["summary"]["warnings"] == []


@pytest.mark.slow
def test_batch_diagnose_on_the_cluster_names_the_simulated_effect(cluster: Cluster, tmp_path: Path) -> None:
    # a capture pair with a known hidden effect: 2 % of the packets lost on the wire
    run = tmp_path / "lossy"
    assert main(["simulate", str(CAPTURES / "sim-fast" / "rig.toml"), "--rounds", "3000", "--drift-ppm", "100",
                 "--loss", "0.02", "--seed", "3", "--out", str(run), "--quiet"]) == 0
    assert main(["batch", str(run), "--out", str(tmp_path / "c"), "--scheduler", cluster.address, "--diagnose", "--quiet"]) == 0
    row = _frame(tmp_path / "c").iloc[0]
    assert row["status"] == "ok" and row["effects"] == "wire-loss" and row["gap_final"] < row["gap_initial"]
    plain = process_run(run, diagnose=True)  # the same library function, in this process
    assert (row["gap_initial"], row["gap_final"], row["effects"]) == (
        plain.row["gap_initial"], plain.row["gap_final"], plain.row["effects"])
    doc = json.loads((tmp_path / "c" / "runs" / "lossy.json").read_text())
    assert [s["effect"] for s in doc["ledger"]["steps"]] == ["wire-loss"]
    html = (tmp_path / "c" / "campaign.html").read_text()
    assert html.count("<img ") == 4 and "Effects named across runs" in html  # drift, boxes, counts, effects


def _copies(tmp: Path, n: int) -> list[str]:
    """``n`` run directories whose files link to one bundled capture (distinct runs, no copying)."""
    src = CAPTURES / "rig-echo-fast"
    out = []
    for i in range(n):
        d = tmp / "runs-in" / f"night-{i:02d}"
        d.mkdir(parents=True)
        for f in ("plant.pcap", "controller.pcap", "rig.toml", "scope.csv"):
            (d / f).symlink_to(src / f)
        out.append(str(d))
    return out


@pytest.mark.slow
def test_killing_a_worker_mid_campaign_loses_and_duplicates_nothing(tmp_path: Path) -> None:
    from distributed import Client

    cl = _start_cluster(tmp_path)
    try:
        runs = _copies(tmp_path, 10)
        seen: list[str] = []
        in_flight: list[object] = []
        with Client(cl.address) as client:
            victim = cl.workers[0]
            info = client.scheduler_info()["workers"]
            victim_addr = next(a for a, w in info.items() if w["name"] == "w1")

            def progress(r: object, done: int, total: int) -> None:
                if r is None:  # the start
                    return
                seen.append(r.name)  # type: ignore[attr-defined]
                if victim.poll() is None and done >= 2:
                    in_flight.extend(client.processing(workers=[victim_addr]).get(victim_addr, []))
                    victim.kill()
                    victim.wait()

            camp = run_batch(runs, tmp_path / "c", client=client, progress=progress)
        assert victim.returncode == -signal.SIGKILL
        assert in_flight, "the killed worker had no task in flight: the test proved nothing"
        df = _frame(tmp_path / "c")
        names = [f"night-{i:02d}" for i in range(10)]
        assert list(df["run"]) == names and sorted(seen) == names  # each once, none lost
        assert (df["status"] == "ok").all()
        assert sorted(p.stem for p in (tmp_path / "c" / "runs").glob("*.json")) == names
        assert len(camp.results) == 10 and not camp.interrupted
        # the same data: every row has the same numbers
        numbers = df.drop(columns=["run", "path", "warnings"])
        assert (numbers.nunique(dropna=False) == 1).all()
    finally:
        _stop(cl)


@pytest.mark.slow
def test_sweep_on_a_real_cluster_equals_the_local_cluster_and_a_point_alone(cluster: Cluster, tmp_path: Path) -> None:
    rig = str(CAPTURES / "sim-fast" / "rig.toml")
    grid = "plant_sample_time=4.9ms,5ms; controller_buffer=1,3"
    common = ["sweep", rig, "--grid", grid, "--replications", "2", "--rounds", "600", "--quiet"]
    assert main([*common, "--out", str(tmp_path / "remote"), "--scheduler", cluster.address]) == 0
    assert main([*common, "--out", str(tmp_path / "local"), "--workers", "2"]) == 0
    remote = pd.read_parquet(tmp_path / "remote" / "sweep.parquet")
    local = pd.read_parquet(tmp_path / "local" / "sweep.parquet")
    pd.testing.assert_frame_equal(remote, local)
    assert len(remote) == 8 and (remote["status"] == "ok").all()
    assert list(remote["seed"]) == [1, 2] * 4
    # a row is reproducible alone from its recorded parameters and seed
    from hiltime.campaign.sweep import apply_point, base_model

    base = base_model(rig, None)
    row = remote.iloc[5]
    cfg = apply_point(base, {"plant_sample_time": round(row["plant_sample_time_s"] * 1e9),
                             "controller_buffer": int(row["controller_buffer"])})
    alone = simulate_point(cfg, 600, int(row["seed"]))
    for k, v in alone.items():
        if k not in ("status", "error"):
            assert row[k] == pytest.approx(v, rel=1e-12), k
    # thesis ch. 5: a plant faster than the controller overflows the controller buffer, a
    # matched one does not; a larger buffer trades the drops for queuing delay
    g = remote.groupby(["plant_sample_time_s", "controller_buffer"])
    drops = g["ctrl_dropped_per_1000"].mean()
    assert drops.loc[(0.0049, 1)] > 10 > drops.loc[(0.005, 1)]
    q = g["D_q1_mean_s"].mean()
    assert q.loc[(0.0049, 3)] > q.loc[(0.0049, 1)]
    meta = json.loads((tmp_path / "remote" / "sweep.json").read_text())
    assert meta["heat_axes"] == ["plant_sample_time", "controller_buffer"] and meta["replications"] == 2


def test_resume_runs_only_what_is_missing(cluster: Cluster, tmp_path: Path) -> None:
    runs = [str(CAPTURES / r) for r in ("rig-echo-fast", "rig-echo-slow")]
    c = tmp_path / "c"
    first = run_batch(runs, c, scheduler=cluster.address, reports=False)
    before = _frame(c)
    (c / "runs" / "rig-echo-slow.json").unlink()
    calls: list[str] = []
    again = run_batch(runs, c, scheduler=cluster.address, reports=False, progress=lambda r, d, t: r and calls.append(r.name))
    assert again.reused == ["rig-echo-fast"] and sorted(calls) == ["rig-echo-fast", "rig-echo-slow"]
    pd.testing.assert_frame_equal(_frame(c), before)
    assert first.results[0].elapsed_s == again.results[0].elapsed_s  # reused, not recomputed


def test_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    rig = str(CAPTURES / "sim-fast" / "rig.toml")
    cases = [
        (["sweep", rig, "--grid", "buffer=1,2", "--out", str(tmp_path / "s")], "--grid: unknown parameter 'buffer'"),
        (["sweep", rig, "--grid", "plant_sample_time=0ms", "--out", str(tmp_path / "s")], "sample time must be > 0"),
        (["sweep", rig, "--grid", "controller_buffer=1; drift_ppm=5,-1e6", "--out", str(tmp_path / "s")],
         "--grid: drift_ppm: '-1e6': drift <= -1e6 ppm stops the controller clock"),
        (["sweep", rig, "--grid", "controller_buffer=1,2", "--axes", "controller_buffer,drift_ppm", "--out", str(tmp_path / "s")],
         "--axes: 'drift_ppm' is not a parameter of --grid"),
        (["sweep", rig, "--grid", "controller_buffer=1,2", "--rounds", "5", "--out", str(tmp_path / "s")], "--rounds: must be in"),
        (["sweep", "--grid", "controller_buffer=1", "--out", str(tmp_path / "s")], "give either RIG.toml or --model FILE"),
        (["sweep", rig, "--grid", "controller_sample_time=5ms,1ns", "--out", str(tmp_path / "s")],
         "point 1 (controller_sample_time=1ns): the controller would tick 10,000,000,000 times"),
        (["batch", str(CAPTURES / "sim-fast"), "--out", str(ROOT / "captures"), "--workers", "1"], "not a hiltime campaign directory"),
        (["batch", str(CAPTURES / "sim-fast"), "--out", str(tmp_path / "c"), "--workers", "0"], "--workers: must be in"),
    ]
    for argv, msg in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("hiltime: error: ") and msg in err and err.count("\n") == 1, (argv, err)
    assert not (tmp_path / "s").exists() and not (tmp_path / "c").exists()
    # a symlink where an output goes is refused before any work
    (tmp_path / "c2").mkdir()
    (tmp_path / "c2" / "campaign.json").write_text("{}")
    (tmp_path / "c2" / "runs.parquet").symlink_to(tmp_path / "elsewhere.parquet")
    assert main(["batch", str(CAPTURES / "sim-fast"), "--out", str(tmp_path / "c2"), "--workers", "1"]) == 2
    assert "is a symbolic link" in capsys.readouterr().err
    # no scheduler there: one line, quickly
    import hiltime.campaign.cluster as cluster_mod

    monkeypatch.setattr(cluster_mod, "CONNECT_TIMEOUT_S", 3.0)
    assert main(["batch", str(CAPTURES / "sim-fast"), "--out", str(tmp_path / "c3"), "--scheduler", "tcp://127.0.0.1:9"]) == 2
    err = capsys.readouterr().err
    assert "tcp://127.0.0.1:9: cannot connect to the Dask scheduler" in err and err.count("\n") == 1


@pytest.mark.slow
def test_sigint_stops_the_local_cluster_and_keeps_what_is_done(tmp_path: Path) -> None:
    import psutil

    runs = _copies(tmp_path, 8)
    c = tmp_path / "c"
    cmd = [str(Path(sys.executable).parent / "hiltime"), "batch", *runs, "--out", str(c), "--workers", "2", "--quiet"]
    # its own process group, which gets the SIGINT, as Ctrl-C in a terminal sends it to every process
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=tmp_path, start_new_session=True)
    deadline = time.monotonic() + 120
    def finished() -> list[str]:  # a run's JSON in place (not a writer's hidden temporary beside it)
        return sorted(p.stem for p in (c / "runs").glob("*.json") if not p.name.startswith("."))

    while len(finished()) < 2:
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.1)
    children = psutil.Process(proc.pid).children(recursive=True)
    assert children, "no worker process: not a local cluster of processes"
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert b"interrupted" in err and b"Traceback" not in err
    gone, alive = psutil.wait_procs(children, timeout=30)
    assert not alive, f"left running: {alive}"
    done = finished()
    assert 2 <= len(done) < 8
    assert sorted(_frame(c)["run"]) == done  # the table has what is done
    # the same command finishes the campaign, reusing what was done
    res = subprocess.run(cmd[:-1], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert f"{len(done)} already done" in res.stdout
    assert len(_frame(c)) == 8 and (_frame(c)["status"] == "ok").all()


def test_sweep_of_a_model_file_over_one_axis(cluster: Cluster, tmp_path: Path) -> None:
    from hiltime.model import ModelConfig

    model = tmp_path / "model.json"
    model.write_text(json.dumps(ModelConfig(5_000_000, 5_000_000, controller_buffer=1).to_dict()))
    out = tmp_path / "s"
    assert main(["sweep", "--model", str(model), "--grid", "drift_ppm=-5000,5000", "--replications", "2",
                 "--rounds", "1000", "--seed", "7", "--out", str(out), "--scheduler", cluster.address, "--quiet"]) == 0
    df = pd.read_parquet(out / "sweep.parquet")
    assert list(df["drift_ppm"]) == [-5000.0, -5000.0, 5000.0, 5000.0] and list(df["seed"]) == [7, 8, 7, 8]
    # 1000 rounds at 5000 ppm: the controller's clock slips 5 sample times; a slow controller
    # (negative drift) finds two packets about 5 times and drops one, a fast one reads nothing about 5 times
    slow, fast = df[df["drift_ppm"] < 0], df[df["drift_ppm"] > 0]
    # (the execution-time jitter adds a few of the other kind near the phase where they swap)
    assert (slow["ctrl_dropped_per_1000"] >= 3).all() and (fast["ctrl_empty_per_1000"] >= 3).all()
    assert slow["ctrl_dropped_per_1000"].mean() > 2 * fast["ctrl_dropped_per_1000"].mean()
    assert fast["ctrl_empty_per_1000"].mean() > 2 * slow["ctrl_empty_per_1000"].mean()
    assert (out / "sweep.html").stat().st_size > 10_000 and (out / "sweep.pdf").exists()


def test_force_replaces_a_symlinked_output_never_its_target(cluster: Cluster, tmp_path: Path) -> None:
    c = tmp_path / "c"
    c.mkdir()
    (c / "campaign.json").write_text("{}")
    target = tmp_path / "precious.parquet"
    target.write_bytes(b"keep me")
    (c / "runs.parquet").symlink_to(target)
    run = str(CAPTURES / "rig-echo-fast")
    assert main(["batch", run, "--out", str(c), "--scheduler", cluster.address, "--quiet"]) == 2
    assert main(["batch", run, "--out", str(c), "--scheduler", cluster.address, "--quiet", "--force"]) == 0
    assert target.read_bytes() == b"keep me" and not (c / "runs.parquet").is_symlink()
    assert list(_frame(c)["status"]) == ["ok"]
    assert not [p for p in c.rglob(".hiltime-*")]  # no temporary file left


@pytest.mark.slow
def test_local_workers_ignore_ctrl_c_and_keep_off_the_terminal() -> None:
    # what a worker logs when the command stops the cluster under it (after a Ctrl-C: "Failed to
    # communicate with scheduler during heartbeat" and a traceback) must not reach the terminal;
    # an ERROR logged in a worker stands in for it (it did reach stderr under silence_logs=ERROR)
    script = (
        "import logging, signal\n"
        "from hiltime.campaign.cluster import dask_client\n"
        "def probe():\n"
        "    logging.getLogger('distributed.worker').error('PROBE-FROM-WORKER')\n"
        "    return signal.getsignal(signal.SIGINT) is signal.SIG_IGN\n"
        "with dask_client(workers=1) as client:\n"
        "    print('ignored' if all(client.run(probe).values()) else 'acts on SIGINT')\n"
    )
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=180, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "ignored"
    assert "PROBE-FROM-WORKER" not in res.stderr and "Traceback" not in res.stderr, res.stderr
