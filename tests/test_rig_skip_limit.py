"""The rig session's skip limit (tests/conftest.py): a skipped real-rig test is counted, and
more than one skipped in a session fails the session instead of passing it silently."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

CONFTEST = Path(__file__).with_name("conftest.py")

RIG_TESTS = """
import pytest

pytestmark = pytest.mark.rig

def test_ok():
    pass

@pytest.mark.parametrize("i", range({n}))
def test_too_loaded(i):
    pytest.skip(f"machine too loaded: lateness {{i}} ms")

@pytest.mark.xfail(reason="an expected failure is not a skip")
def test_xfail():
    raise AssertionError
"""

PLAIN_TESTS = """
import pytest

@pytest.mark.parametrize("j", range(3))
def test_plain_skip_is_not_counted(j):
    pytest.skip("not a rig test")
"""


def _session(tmp_path: Path, n_skips: int, *args: str, limit: str | None = None) -> subprocess.CompletedProcess[str]:
    (tmp_path / "conftest.py").write_text(CONFTEST.read_text())
    (tmp_path / "test_inner_rig.py").write_text(RIG_TESTS.format(n=n_skips))
    (tmp_path / "test_inner_plain.py").write_text(PLAIN_TESTS)
    (tmp_path / "pytest.ini").write_text("[pytest]\nmarkers =\n    rig: real rig\n")
    env = {"PATH": "/usr/bin:/bin"} | ({"HILTIME_RIG_MAX_SKIPS": limit} if limit is not None else {})
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *args],
                          cwd=tmp_path, capture_output=True, text=True, env=env, timeout=120)


@pytest.mark.parametrize("n, limit, rc", [(1, None, 0), (2, None, 1), (2, "2", 0)])
def test_more_than_the_limit_fails_the_session(tmp_path: Path, n: int, limit: str | None, rc: int) -> None:
    res = _session(tmp_path, n, limit=limit)
    assert res.returncode == rc, res.stdout
    if rc == 0:
        assert "rig tests skipped" not in res.stdout
    else:  # says so, with each skip's measured figure; plain-test skips are not counted
        assert "FAILED: 2 real-rig tests skipped (at most 1 allowed" in res.stdout
        tail = res.stdout.split("rig tests skipped", 1)[1]
        assert "machine too loaded: lateness 0 ms" in tail and "machine too loaded: lateness 1 ms" in tail
        assert "not a rig test" not in tail


def test_counted_under_xdist_too(tmp_path: Path) -> None:
    res = _session(tmp_path, 3, "-n", "2")
    assert res.returncode == 1 and "FAILED: 3 real-rig tests skipped" in res.stdout, res.stdout
