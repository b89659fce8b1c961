"""Outputs (issue 9 §2): atomic, never through a symlink, never two outputs on one path.

Every command's outputs go through :mod:`hiltime.outdir`.  These tests plant
dangling and live symbolic links at each output of analyze, simulate, fit and
diagnose, fill a small real tmpfs, and check the rig runner's private capture
directory with a real tcpdump (SIGINT at many moments of a real ``hiltime analyze``:
tests/test_interrupts.py).
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from hiltime.cli import main
from hiltime.errors import OutputError
from hiltime.outdir import (
    Outputs,
    abort_pending,
    atomic_path,
    atomic_write_bytes,
    check_output_path,
    remove_stale_temps,
)

pytestmark = pytest.mark.xdist_group("outputs")

ROOT = Path(__file__).resolve().parents[1]
LOOPBACK = str(ROOT / "rigs" / "loopback.toml")
SIM_FILES = ("plant.pcap", "controller.pcap", "scope.csv", "rig.toml", "truth.json", "truth.parquet", "truth_ticks.parquet")


def _one_error(capsys: pytest.CaptureFixture[str], *needles: str) -> str:
    err = capsys.readouterr().err
    lines = [x for x in err.strip().splitlines() if not x.startswith("hiltime: warning:")]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def _temps(d: Path) -> list[str]:
    return sorted(p.name for p in d.rglob(".hiltime-*"))


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("pair")
    assert main(["simulate", LOOPBACK, "--rounds", "1500", "--drift-ppm", "30", "--seed", "2",
                 "--out", str(d), "--force", "--quiet"]) == 0
    return d


# -- the helper itself ------------------------------------------------------------------------

@pytest.mark.parametrize("live", [False, True])
def test_a_link_is_refused_then_replaced_never_written_through(tmp_path: Path, live: bool) -> None:
    target = tmp_path / "victim"
    if live:
        target.write_text("precious")
    link = tmp_path / "out.json"
    link.symlink_to(target)
    with pytest.raises(OutputError, match="symbolic link"):
        check_output_path(link, force=False)
    with pytest.raises(OutputError, match="symbolic link"), Outputs(force=False) as outs:
        outs.add(link, "--json")
    with Outputs(force=True) as outs:
        outs.add(link, "--json").write_text("new")
    assert not link.is_symlink() and link.read_text() == "new"
    if live:
        assert target.read_text() == "precious"
    else:
        assert not os.path.lexists(target)  # the dangling link's target was never created
    assert _temps(tmp_path) == []


def test_directory_and_fifo_are_refused_even_with_force(tmp_path: Path) -> None:
    (tmp_path / "d").mkdir()
    os.mkfifo(tmp_path / "f")
    for name, needle in (("d", "is a directory"), ("f", "not a regular file")):
        for force in (False, True):
            with pytest.raises(OutputError, match=needle):
                check_output_path(tmp_path / name, force=force)
        with pytest.raises(OutputError, match=needle), atomic_path(tmp_path / name):
            pass
    assert (tmp_path / "d").is_dir() and stat.S_ISFIFO((tmp_path / "f").stat().st_mode)


def test_the_same_path_twice_is_refused_however_spelled(tmp_path: Path) -> None:
    (tmp_path / "sub").mkdir()
    (tmp_path / "alias").symlink_to(tmp_path / "sub")
    outs = Outputs(force=True)
    outs.add(tmp_path / "sub" / "a.json", "--json")
    with pytest.raises(OutputError, match="given for both --json and --rounds-out"):
        outs.add(tmp_path / "alias" / "." / "a.json", "--rounds-out")
    assert _temps(tmp_path) == []  # the refused run staged nothing that stays


def test_an_exception_or_ctrl_c_leaves_no_output_and_the_old_file(tmp_path: Path) -> None:
    old = tmp_path / "a.json"
    old.write_text("old")
    for exc in (RuntimeError("boom"), KeyboardInterrupt()):
        with pytest.raises(type(exc)), Outputs(force=True) as outs:
            outs.add(old, "--json").write_text("half")
            outs.add(tmp_path / "b.parquet", "--rounds-out").write_bytes(b"PAR1")
            raise exc
        assert old.read_text() == "old" and not (tmp_path / "b.parquet").exists()
        assert _temps(tmp_path) == []


def test_an_interrupt_between_staging_and_the_block_leaves_nothing(tmp_path: Path) -> None:
    """Ctrl-C after ``add`` returned but before ``with outs`` (a command's preamble): the CLI's
    way out removes every staged temporary file."""
    outs = Outputs(force=False)
    outs.add(tmp_path / "a.json", "--json")
    outs.add(tmp_path / "b.pdf", "--pdf")
    assert len(_temps(tmp_path)) == 2
    abort_pending()
    assert _temps(tmp_path) == [] and list(tmp_path.iterdir()) == []


def test_new_files_get_the_umask_mode_not_mkstemp_s(tmp_path: Path) -> None:
    old = os.umask(0o027)
    try:
        atomic_write_bytes(tmp_path / "x", b"1")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "x").stat().st_mode) == 0o640


def test_stale_temporary_files_of_dead_processes_are_removed(tmp_path: Path) -> None:
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f".hiltime-{dead.pid}-abc-plant.pcap"
    mine = tmp_path / f".hiltime-{os.getpid()}-abc-plant.pcap"
    other = tmp_path / ".hiltime-notapid-plant.pcap"
    for p in (stale, mine, other):
        p.write_bytes(b"x")
    assert remove_stale_temps(tmp_path) == [str(stale)]
    assert not stale.exists() and mine.exists() and other.exists()


# -- each command's outputs --------------------------------------------------------------------

ANALYZE_OUTPUTS = {"--json": "s.json", "--rounds-out": "r.parquet", "--html": "r.html", "--pdf": "r.pdf"}


def test_analyze_refuses_links_and_replaces_them_with_force(pair: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    victim = tmp_path / "victim"
    victim.write_text("precious")
    args = []
    for i, (opt, name) in enumerate(ANALYZE_OUTPUTS.items()):
        link = tmp_path / name
        link.symlink_to(victim if i % 2 else tmp_path / f"nowhere-{name}")  # live and dangling
        args += [opt, str(link)]
    for opt, name in ANALYZE_OUTPUTS.items():  # each output alone is refused, before any work
        assert main(["analyze", str(pair), opt, str(tmp_path / name), "-q"]) == 2
        _one_error(capsys, name, "symbolic link", "--force")
    assert main(["analyze", str(pair), *args, "-q", "--no-validate", "--force"]) == 0
    capsys.readouterr()
    assert victim.read_text() == "precious"
    assert not any(tmp_path.glob("nowhere-*"))
    for name in ANALYZE_OUTPUTS.values():
        p = tmp_path / name
        assert p.is_file() and not p.is_symlink() and p.stat().st_size > 0
    assert json.loads((tmp_path / "s.json").read_text())["rounds"] == 1500
    assert len(pd.read_parquet(tmp_path / "r.parquet")) == 1500
    assert (tmp_path / "r.pdf").read_bytes().startswith(b"%PDF") and _temps(tmp_path) == []


@pytest.mark.parametrize(("a", "b"), [("--html", "--pdf"), ("--json", "--rounds-out"), ("--json", "--html")])
def test_analyze_refuses_one_path_for_two_outputs(pair: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], a: str, b: str) -> None:
    x = tmp_path / "x.parquet"
    assert main(["analyze", str(pair), a, str(x), b, str(tmp_path / "." / "x.parquet"), "-q", "--force"]) == 2
    _one_error(capsys, "given for both", a, b)
    assert list(tmp_path.iterdir()) == []


def test_simulate_refuses_links_and_replaces_them_with_force(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sim"
    out.mkdir()
    victim = tmp_path / "victim"
    victim.write_text("precious")
    for i, name in enumerate(SIM_FILES):  # each file alone is refused, before any work
        (out / name).symlink_to(victim if i % 2 else tmp_path / f"nowhere-{name}")
        assert main(["simulate", LOOPBACK, "--rounds", "50", "--out", str(out), "--quiet"]) == 2
        _one_error(capsys, name, "symbolic link")
        (out / name).unlink()
    for i, name in enumerate(SIM_FILES):
        (out / name).symlink_to(victim if i % 2 else tmp_path / f"nowhere-{name}")
    assert main(["simulate", LOOPBACK, "--rounds", "50", "--out", str(out), "--quiet", "--force"]) == 0
    assert victim.read_text() == "precious" and not any(tmp_path.glob("nowhere-*"))
    for name in SIM_FILES:
        assert (out / name).is_file() and not (out / name).is_symlink()
    assert json.loads((out / "truth.json").read_text())["rounds"] == 50 and _temps(out) == []


@pytest.mark.parametrize("live", [False, True])
def test_fit_and_diagnose_refuse_links_and_replace_them_with_force(pair: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], live: bool) -> None:
    victim = tmp_path / "victim"
    if live:
        victim.write_text("precious")
    for argv, name in ((["fit", str(pair), "--out"], "model.json"), (["diagnose", str(pair), "--json"], "ledger.json")):
        link = tmp_path / name
        link.symlink_to(victim)
        assert main([*argv, str(link), "-q"]) == 2
        _one_error(capsys, name, "symbolic link")
        if live and name == "model.json":  # one forced run each way is enough: fit is the cheaper
            assert main([*argv, str(link), "-q", "--force"]) == 0
            assert not link.is_symlink() and json.loads(link.read_text())["model"]
    if not live:
        assert main(["diagnose", str(pair), "--json", str(tmp_path / "ledger.json"), "-q", "--force"]) == 0
        assert not (tmp_path / "ledger.json").is_symlink() and not os.path.lexists(victim)
    else:
        assert victim.read_text() == "precious"
    assert _temps(tmp_path) == []


def test_unwritable_places_are_one_line(pair: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "adir").mkdir()
    cases = [
        (["analyze", str(pair), "--json", str(tmp_path / "adir"), "--force", "-q"], "is a directory"),
        (["fit", str(pair), "--out", str(tmp_path / "adir"), "--force", "-q"], "is a directory"),
        (["analyze", str(pair), "--json", "/proc/hiltime-test.json", "-q"], "/proc"),
        (["diagnose", str(pair), "--json", "/proc/1/hiltime.json", "--force", "-q"], "/proc/1"),
    ]
    for argv, needle in cases:
        assert main(argv) == 2, argv
        _one_error(capsys, needle)


# -- a full disk ------------------------------------------------------------------------------

@pytest.fixture
def small_tmpfs(tmp_path: Path) -> object:
    def mount(size_kib: int) -> Path:
        d = tmp_path / f"tmpfs{size_kib}"
        d.mkdir()
        proc = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_kib}k", "tmpfs", str(d)],
                              capture_output=True, text=True)
        if proc.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here ({proc.stderr.strip() or proc.returncode}): needs root")
        mounted.append(d)
        return d

    mounted: list[Path] = []
    yield mount
    for d in mounted:
        subprocess.run(["umount", "-l", str(d)], capture_output=True)


def test_a_full_disk_keeps_the_old_files(pair: Path, small_tmpfs: object, capsys: pytest.CaptureFixture[str]) -> None:
    sim_bytes = sum((pair / f).stat().st_size for f in SIM_FILES)
    disk = small_tmpfs(int(sim_bytes * 1.6) // 1024)  # type: ignore[operator]
    # the old run fits; the same run again does not fit beside it
    assert main(["simulate", LOOPBACK, "--rounds", "1500", "--drift-ppm", "30", "--seed", "2",
                 "--out", str(disk), "--quiet"]) == 0
    old = {f: (disk / f).read_bytes() for f in SIM_FILES}
    assert main(["simulate", LOOPBACK, "--rounds", "1500", "--drift-ppm", "30", "--seed", "3",
                 "--out", str(disk), "--quiet", "--force"]) == 2
    _one_error(capsys, "No space left on device")
    assert {f: (disk / f).read_bytes() for f in SIM_FILES} == old
    assert _temps(disk) == []
    # analyze's outputs: JSON fits, the per-round table does not; neither appears, the old JSON stays
    (disk / "s.json").write_text("old summary")
    st = os.statvfs(disk)
    (disk / "filler").write_bytes(b"\0" * max(st.f_bavail * st.f_frsize - 16 * 1024, 0))  # 16 KiB left
    assert main(["analyze", str(pair), "--json", str(disk / "s.json"), "--rounds-out", str(disk / "r.csv"),
                 "--no-validate", "--force", "-q"]) == 2
    _one_error(capsys, "No space left on device")
    assert (disk / "s.json").read_text() == "old summary" and not (disk / "r.csv").exists()
    assert _temps(disk) == []


# -- the rig runner's outputs (no rig is run here) ----------------------------------------------

def test_rig_run_output_path_refuses_links_before_anything_starts(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    out.mkdir()
    (out / "plant.pcap").symlink_to(tmp_path / "etc-shadow")
    assert main(["rig", "run", LOOPBACK, "--out", str(out), "--duration", "1s"]) == 2
    _one_error(capsys, "plant.pcap", "symbolic link")
    assert not (tmp_path / "etc-shadow").exists() and sorted(p.name for p in out.iterdir()) == ["plant.pcap"]


def test_rig_run_stale_work_dirs_are_removed(tmp_path: Path) -> None:
    from hiltime.rigrun.outputs import remove_stale_work_dirs

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    tmp, out = tmp_path / "tmp", tmp_path / "out"
    for d in (tmp, out):
        d.mkdir()
    stale = [tmp / f"hiltime-rig-{dead.pid}-x1", out / f".hiltime-rig-{dead.pid}-x2"]
    alive = [tmp / f"hiltime-rig-{os.getpid()}-x3", out / f".hiltime-rig-{os.getpid()}-x4"]
    for d in stale + alive:
        d.mkdir()
        (d / "plant.pcap").write_bytes(b"x")
    (out / f".hiltime-{dead.pid}-k-manifest.json").write_text("{")
    removed = remove_stale_work_dirs(out, tmp_dir=tmp)
    assert sorted(removed) == sorted([*map(str, stale), str(out / f".hiltime-{dead.pid}-k-manifest.json")])
    assert all(d.exists() for d in alive) and not any(d.exists() for d in stale)


@pytest.mark.skipif(os.geteuid() != 0 or shutil.which("tcpdump") is None, reason="needs root and tcpdump")
def test_rig_run_tcpdump_writes_into_a_private_dir_and_files_are_moved_out(tmp_path: Path) -> None:
    from hiltime.io.capture import read_capture
    from hiltime.rigrun.outputs import stage_outputs
    from hiltime.rigrun.tcpdump import Capture

    out = tmp_path / "run"
    out.mkdir()
    victim = tmp_path / "victim"
    victim.write_text("precious")
    (out / "plant.pcap").symlink_to(victim)  # planted; --force replaces the link itself
    stage, outs = stage_outputs(out, ["plant.pcap", "manifest.json"], force=True)
    try:
        assert stat.S_IMODE(stage.stat().st_mode) == 0o700 and stage.parent == out
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
            cap = Capture(stage / "plant.pcap", "lo", f"udp and port {port}", [])
            cap.start()
            try:
                for _ in range(3):
                    s.sendto(b"hello", ("127.0.0.1", port))
                time.sleep(0.3)
            finally:
                stats = cap.stop()
        (stage / "manifest.json").write_text("{}")
        assert not (out / "manifest.json").exists()  # nothing appears before the commit
        outs.commit()
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    assert victim.read_text() == "precious" and not (out / "plant.pcap").is_symlink()
    assert stats["captured"] == 3
    assert len(read_capture(out / "plant.pcap")) == 3
    assert sorted(p.name for p in out.iterdir()) == ["manifest.json", "plant.pcap"]


@pytest.mark.skipif(os.geteuid() != 0 or shutil.which("ip") is None, reason="needs root and iproute2")
def test_rig_run_stale_namespaces_of_dead_runs_are_removed() -> None:
    from hiltime.rigrun.netns import remove_stale_namespaces

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    name = f"ht{dead.pid}p"
    if subprocess.run(["ip", "netns", "add", name], capture_output=True).returncode != 0:
        pytest.skip("ip netns add is not permitted here")
    try:
        assert name in remove_stale_namespaces()
        assert name not in subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout.split()
    finally:
        subprocess.run(["ip", "netns", "del", name], capture_output=True)


def test_a_temporary_file_whose_with_block_never_ran_is_removed_on_the_way_out(tmp_path: Path) -> None:
    # a Ctrl-C landing in contextlib's __enter__ of atomic_path, after the file was made and
    # before the with block: atomic_path's cleanup never runs (seen: a nested ".hiltime-*" PDF
    # temporary left by an interrupted analyze); the CLI's abort_pending on its way out removes it
    from hiltime.outdir import abort_pending, atomic_path

    cm = atomic_path(tmp_path / "r.pdf", what="report")
    tmp = cm.__enter__()  # and no __exit__: the with block was never entered
    assert tmp.exists() and tmp.parent == tmp_path
    with atomic_path(tmp_path / "done.txt") as other:
        other.write_text("x")
    abort_pending()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["done.txt"]
