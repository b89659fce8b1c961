"""The suite's own guards: in CI a check that needs a missing tool fails instead of vanishing."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent

SKIPPER = '''
import pytest

def test_checks_against_tshark():
    pytest.skip("tshark not installed (apt package tshark)")

def test_other_reason():
    pytest.skip("only on big-endian hosts")
'''


def _session(tmp_path: Path, env: dict[str, str], body: str = SKIPPER) -> subprocess.CompletedProcess[str]:
    shutil.copy(HERE / "conftest.py", tmp_path / "conftest.py")
    (tmp_path / "test_inner.py").write_text(body)
    # the inner session finds ../shared where this checkout finds it
    shared = next((p / "shared" for p in HERE.parents[0:3] if (p / "shared").is_dir()), None)
    if shared is not None and not (tmp_path.parent / "shared").exists():
        (tmp_path.parent / "shared").symlink_to(shared)
    # a plain session of its own, even when this one runs under xdist (whose workers' hooks stand aside)
    full = {k: v for k, v in os.environ.items()
            if k != "HILTIME_REQUIRE_TOOLS" and not k.startswith(("PYTEST_XDIST", "PYTEST_CURRENT"))} | env
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:xdist",
                           str(tmp_path)], capture_output=True, text=True, cwd=tmp_path, env=full)


def test_a_tool_skip_is_a_skip_outside_ci(tmp_path: Path) -> None:
    r = _session(tmp_path, {})
    assert r.returncode == 0, r.stdout + r.stderr
    assert "2 skipped" in r.stdout


def test_a_tool_skip_fails_the_session_in_ci(tmp_path: Path) -> None:
    r = _session(tmp_path, {"HILTIME_REQUIRE_TOOLS": "1"})
    if r.returncode == 3:  # this machine lacks a reference: the start-up guard caught it first
        assert "HILTIME_REQUIRE_TOOLS=1 but this machine lacks" in r.stdout + r.stderr
        return
    assert r.returncode == 1, r.stdout + r.stderr
    assert "test_checks_against_tshark: tshark not installed" in r.stdout
    assert "test_other_reason" not in r.stdout.split("independent checks skipped")[1]


def test_a_missing_tool_stops_a_ci_session_at_its_start(tmp_path: Path) -> None:
    r = _session(tmp_path, {"HILTIME_REQUIRE_TOOLS": "1", "PATH": str(Path(sys.executable).parent)},
                 body="def test_nothing():\n    pass\n")
    assert r.returncode == 3, r.stdout + r.stderr
    assert "lacks tcpdump, tshark" in r.stdout + r.stderr
