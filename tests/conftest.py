"""Suite-wide hooks.

Real-rig tests (marker ``rig``) measure their own precondition (the machine's scheduling
noise) and skip, with the measured figure, where the machine is too loaded for them to mean
anything.  A skip must not turn into a silent pass: more than ``HILTIME_RIG_MAX_SKIPS``
(default 1) skipped rig tests in one session fail the session.
"""

from __future__ import annotations

import os
import signal

import pytest

# A shell starts background jobs (`make test &`, a CI runner without job control) with SIGINT
# ignored, and an ignored signal stays ignored across exec: every hiltime process a test starts
# would then shrug off the SIGINT the test sends it.  A caught signal is reset to the default on
# exec, so catching it here gives each child the SIGINT a user's terminal gives it.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

_rig_skips: list[tuple[str, str]] = []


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


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    if len(_rig_skips) > rig_skip_limit() and exitstatus == pytest.ExitCode.OK:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    if len(_rig_skips) > rig_skip_limit():
        terminalreporter.section("rig tests skipped", sep="=", red=True, bold=True)
        terminalreporter.line(
            f"FAILED: {len(_rig_skips)} real-rig tests skipped (at most {rig_skip_limit()} allowed, "
            "HILTIME_RIG_MAX_SKIPS): the machine was too loaded for them to mean anything")
        for nodeid, reason in _rig_skips:
            terminalreporter.line(f"  {nodeid}: {reason}")
