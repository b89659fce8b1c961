"""``hiltime --help`` stays fast: building the parser imports no heavy library."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

HEAVY = ("pandas", "numba", "scipy", "matplotlib", "pyarrow", "simpy", "control", "dask", "distributed")


def test_building_the_parser_imports_no_heavy_library() -> None:
    code = ("import sys; from hiltime.cli import build_parser; build_parser(); "
            f"print(','.join(m for m in {HEAVY!r} if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.strip() == "", f"imported at parser build: {r.stdout.strip()}"


def test_capinfo_backends_spelled_as_the_readers() -> None:
    from hiltime.commands.capinfo import BACKENDS as listed
    from hiltime.io.capture import BACKENDS

    assert tuple(listed) == tuple(BACKENDS)


ROOT = Path(__file__).resolve().parents[1]
#: what a short command must not load: each costs 0.1-1 s and tens of MB at every start
NOT_FOR_SHORT = ("numba", "pandas", "matplotlib", "pyarrow", "scipy")

#: runs the CLI as the `hiltime` script does, then names the packages above that it loaded
_WRAPPER = ("import sys; from hiltime.cli import main; rc = main(sys.argv[1:]); "
            f"print('LOADED:' + ','.join(sorted({{m.split('.')[0] for m in sys.modules}} & set({NOT_FOR_SHORT!r}))), "
            "file=sys.stderr); sys.exit(rc)")


def _loaded(*argv: str) -> set[str]:
    r = subprocess.run([sys.executable, "-c", _WRAPPER, *argv], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    line = [s for s in r.stderr.splitlines() if s.startswith("LOADED:")][-1]
    return {m for m in line.removeprefix("LOADED:").split(",") if m}


def test_capinfo_loads_no_heavy_library() -> None:
    for cap in ("sim-slow/plant.pcap", "rig-echo-impaired/controller.pcap"):
        assert _loaded("capinfo", "--json", str(ROOT / "captures" / cap)) == set(), cap


def test_analyze_json_of_a_raw_payload_pair_loads_no_heavy_library(tmp_path: Path) -> None:
    """``analyze --json`` (the measurement alone: --no-validate; a pair this small is otherwise
    also validated against the latency model, which runs its compiled engine and loads numba,
    pandas and pyarrow on purpose).  No scipy either: the controller clock's lower-envelope
    programme for one line is solved on the hulls; scipy's HiGHS comes only for a clock with
    steps or drift changes (a general LP), which this pair has not."""
    out = tmp_path / "s.json"
    loaded = _loaded("analyze", str(ROOT / "captures" / "sim-slow"), "--json", str(out), "--no-validate", "--quiet")
    assert out.exists()
    assert loaded == set()
