"""Suite-wide hooks.

Real-rig tests (marker ``rig``) measure their own precondition (the machine's scheduling
noise) and skip, with the measured figure, where the machine is too loaded for them to mean
anything.  A skip must not turn into a silent pass: more than ``HILTIME_RIG_MAX_SKIPS``
(default 1) skipped rig tests in one session fail the session.
"""

from __future__ import annotations

import ctypes.util
import os
import shutil
import signal
from pathlib import Path

import pytest

# A shell starts background jobs (`make test &`, a CI runner without job control) with SIGINT
# ignored, and an ignored signal stays ignored across exec: every hiltime process a test starts
# would then shrug off the SIGINT the test sends it.  A caught signal is reset to the default on
# exec, so catching it here gives each child the SIGINT a user's terminal gives it.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

_rig_skips: list[tuple[str, str]] = []
_tool_skips: list[tuple[str, str]] = []

#: The independent references some tests check hiltime against.  Where one is missing those tests
#: skip; with ``HILTIME_REQUIRE_TOOLS=1`` (set by ``.ci/run``, which installs them all) a missing
#: reference stops the session at its start, and a skip that names one fails it.
TOOLS = ("tcpdump", "tshark", "editcap", "chromium", "pdftotext", "pdftoppm", "pdfinfo")
TOOL_SKIP_WORDS = ("not installed", "not found")


def require_tools() -> bool:
    return os.environ.get("HILTIME_REQUIRE_TOOLS") == "1"


def missing_references() -> list[str]:
    """What of :data:`TOOLS`, libpcap and ``../shared``'s tcpdump corpus this machine lacks."""
    missing = [t for t in TOOLS if shutil.which(t) is None]
    if ctypes.util.find_library("pcap") is None:
        missing.append("libpcap")
    here = Path(__file__).resolve()  # ../shared beside the clone (CI), or a level or two above
    if not any((p / "shared" / "corpus" / "tcpdump").is_dir() for p in here.parents[1:4]):
        missing.append(f"the tcpdump corpus ({here.parents[1].parent}/shared/corpus/tcpdump)")
    if os.geteuid() != 0:
        missing.append("root")
    return missing


def pytest_sessionstart(session: pytest.Session) -> None:
    if require_tools() and not os.environ.get("PYTEST_XDIST_WORKER") and (missing := missing_references()):
        pytest.exit("HILTIME_REQUIRE_TOOLS=1 but this machine lacks " + ", ".join(missing)
                    + ": the tests that check against them would only skip", returncode=3)


def rig_skip_limit() -> int:
    """How many rig tests one session may skip (``HILTIME_RIG_MAX_SKIPS``, default 1)."""
    try:
        return max(0, int(os.environ.get("HILTIME_RIG_MAX_SKIPS", "1")))
    except ValueError:
        return 1


def _reason(report: pytest.TestReport) -> str:
    longrepr = report.longrepr
    if isinstance(longrepr, tuple) and len(longrepr) == 3:
        return str(longrepr[2]).removeprefix("Skipped: ")
    return str(longrepr)


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    # under xdist the controller receives every worker's reports here too; count only there
    # (or in a plain session), where the session's exit status is decided
    if os.environ.get("PYTEST_XDIST_WORKER"):
        return
    if report.skipped and not hasattr(report, "wasxfail") and "rig" in report.keywords:
        _rig_skips.append((report.nodeid, _reason(report)))
    if report.skipped and require_tools() and any(w in _reason(report) for w in TOOL_SKIP_WORDS):
        _tool_skips.append((report.nodeid, _reason(report)))


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    too_many_rig_skips = len(_rig_skips) > rig_skip_limit()
    if (too_many_rig_skips or _tool_skips) and exitstatus == pytest.ExitCode.OK:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    if len(_rig_skips) > rig_skip_limit():
        terminalreporter.section("rig tests skipped", sep="=", red=True, bold=True)
        terminalreporter.line(
            f"FAILED: {len(_rig_skips)} real-rig tests skipped (at most {rig_skip_limit()} allowed, "
            "HILTIME_RIG_MAX_SKIPS): the machine was too loaded for them to mean anything")
        for nodeid, reason in _rig_skips:
            terminalreporter.line(f"  {nodeid}: {reason}")
    if _tool_skips:
        terminalreporter.section("independent checks skipped", sep="=", red=True, bold=True)
        terminalreporter.line(f"FAILED: {len(_tool_skips)} tests skipped for a missing reference tool "
                              "although HILTIME_REQUIRE_TOOLS=1 (.ci/run installs every one)")
        for nodeid, reason in _tool_skips:
            terminalreporter.line(f"  {nodeid}: {reason}")
