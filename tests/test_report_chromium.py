"""The HTML report in a real browser: headless Chromium, driven over the DevTools pipe.

We collect console messages, exceptions, log entries (failed loads, blocked
content) and every network request, and ask the page whether its images decoded.
A control page with planted faults proves the harness sees them.
"""

from __future__ import annotations

import json
import os
import select
import shutil
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hiltime.report import SECTIONS, render_html
from hiltime.report.example import example_report_data
from hiltime.report.explorer import EVENT_FATES
from hiltime.report.style import time_unit

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed; .ci/run installs it")

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--remote-debugging-pipe", "--enable-logging=stderr", "--v=0"]
TIMEOUT_S = 60.0

CHECK_JS = """JSON.stringify({
  title: document.title,
  images: Array.from(document.images).map(i => [i.complete, i.naturalWidth, i.naturalHeight]),
  sections: Array.from(document.querySelectorAll('section')).map(s => s.id),
  height: document.body.scrollHeight,
  fonts: Array.from(document.fonts).filter(f => f.status === 'error').length
})"""

#: the sections every report has (optional ones, e.g. control, need extras)
CORE_SECTIONS = [s for s in SECTIONS if s.applies is None]


@dataclass
class PageReport:
    console: list[str] = field(default_factory=list)   # console.* calls, uncaught exceptions
    log: list[str] = field(default_factory=list)       # Log.entryAdded at warning/error level
    requests: list[str] = field(default_factory=list)  # every URL the page asked for
    state: dict[str, Any] = field(default_factory=dict)


class _Pipe:
    """The DevTools protocol over Chromium's fds 3 (commands in) and 4 (replies out)."""

    def __init__(self, profile: Path) -> None:
        to_r, self._to_w = os.pipe()
        self._from_r, from_w = os.pipe()

        def child_fds() -> None:
            os.dup2(to_r, 3)
            os.dup2(from_w, 4)

        self.proc = subprocess.Popen(
            [str(CHROMIUM), *FLAGS, f"--user-data-dir={profile}", "about:blank"],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
            preexec_fn=child_fds, close_fds=False,
        )
        os.close(to_r)
        os.close(from_w)
        self._buf = b""
        self._next = 0
        self.events: list[dict[str, Any]] = []

    def send(self, method: str, params: dict[str, Any] | None = None, session: str | None = None) -> dict[str, Any]:
        self._next += 1
        msg: dict[str, Any] = {"id": self._next, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self._to_w, json.dumps(msg).encode() + b"\0")
        while True:
            reply = self._read()
            if reply.get("id") == self._next:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply["result"]
            self.events.append(reply)

    def _read(self, deadline: float | None = None) -> dict[str, Any]:
        deadline = deadline or time.monotonic() + TIMEOUT_S
        while b"\0" not in self._buf:
            left = deadline - time.monotonic()
            ready, _, _ = select.select([self._from_r], [], [], max(left, 0))
            if not ready:
                raise TimeoutError("chromium did not answer")
            chunk = os.read(self._from_r, 1 << 20)
            if not chunk:
                raise RuntimeError("chromium closed the pipe")
            self._buf += chunk
        raw, self._buf = self._buf.split(b"\0", 1)
        return json.loads(raw)

    def wait_for(self, method: str) -> dict[str, Any]:
        for ev in self.events:
            if ev.get("method") == method:
                return ev
        deadline = time.monotonic() + TIMEOUT_S
        while True:
            ev = self._read(deadline)
            self.events.append(ev)
            if ev.get("method") == method:
                return ev

    def close(self) -> None:
        try:
            self.send("Browser.close")
        except (RuntimeError, TimeoutError, OSError):
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        os.close(self._to_w)
        os.close(self._from_r)
        if self.proc.stderr:
            self.proc.stderr.close()


def load_in_chromium(url: str, profile: Path) -> PageReport:
    pipe = _Pipe(profile)
    try:
        target = pipe.send("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = pipe.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        for domain in ("Page", "Runtime", "Log", "Network"):
            pipe.send(f"{domain}.enable", session=session)
        pipe.send("Page.navigate", {"url": url}, session=session)
        pipe.wait_for("Page.loadEventFired")
        result = pipe.send("Runtime.evaluate", {"expression": CHECK_JS, "returnByValue": True}, session=session)
        report = PageReport(state=json.loads(result["result"]["value"]))
        for ev in pipe.events:
            method, p = ev.get("method"), ev.get("params", {})
            if method == "Runtime.consoleAPICalled":
                report.console.append(f"{p['type']}: " + " ".join(str(a.get("value", a.get("description"))) for a in p["args"]))
            elif method == "Runtime.exceptionThrown":
                report.console.append("exception: " + p["exceptionDetails"].get("text", ""))
            elif method == "Log.entryAdded" and p["entry"]["level"] in ("warning", "error"):
                report.log.append(f"{p['entry']['level']}: {p['entry']['text']} {p['entry'].get('url', '')}")
            elif method == "Network.requestWillBeSent":
                report.requests.append(p["request"]["url"])
        return report
    finally:
        pipe.close()


def test_harness_catches_planted_faults(tmp_path: Path) -> None:
    page = tmp_path / "bad.html"
    page.write_text(
        "<!DOCTYPE html><html><head><title>bad</title></head><body>"
        '<img src="data:image/png;base64,AAAA"><img src="http://127.0.0.1:9/missing.png">'
        "<script>console.error('planted');</script></body></html>", encoding="utf-8")
    report = load_in_chromium(page.as_uri(), tmp_path / "profile")
    assert report.console == ["error: planted"]
    assert "http://127.0.0.1:9/missing.png" in report.requests
    assert any("Failed to load resource" in line for line in report.log)
    assert [w for _, w, _ in report.state["images"]] == [0, 0]  # neither image decoded


def test_report_renders_in_chromium_without_errors(tmp_path: Path) -> None:
    data = example_report_data(6_000, drift_ppm=-250.0, seed=4, missing=("scope",))
    path = render_html(data, tmp_path / "report.html")
    report = load_in_chromium(path.as_uri(), tmp_path / "profile")
    assert report.console == []
    assert report.log == []
    # the document itself and its embedded images, nothing from elsewhere
    assert [u for u in report.requests if not u.startswith("data:image/png;base64,")] == [path.as_uri()]
    state = report.state
    assert state["title"] == data.title
    assert state["sections"] == ["summary", *[s.key for s in CORE_SECTIONS], "appendix"]
    measurable = len(CORE_SECTIONS) - 1  # no scope: no execution-time histogram
    assert len(state["images"]) == measurable
    assert all(complete and w > 800 and h > 300 for complete, w, h in state["images"])
    assert state["fonts"] == 0 and state["height"] > 3000


VIEW_JS = "document.getElementById('explorer').getAttribute('data-view')"
RECT_JS = """(function () {
  var s = document.querySelector('#explorer svg'); s.scrollIntoView({block: 'center'});
  var r = s.getBoundingClientRect(); return JSON.stringify([r.left, r.top, r.width, r.height]);
})()"""
TIP_JS = """JSON.stringify([document.getElementById('explorer-tip').textContent,
  document.getElementById('explorer-tip').getAttribute('data-round'),
  getComputedStyle(document.getElementById('explorer-tip')).display])"""
# the explorer's drawing box (explorer.SCRIPT: viewBox 1000 wide, plot from L=70 to W-R=988)
VB_W, PLOT_L, PLOT_R = 1000.0, 70.0, 988.0


def _mouse(pipe: _Pipe, session: str, kind: str, x: float, y: float, **extra: Any) -> None:
    pipe.send("Input.dispatchMouseEvent", {"type": kind, "x": x, "y": y, **extra}, session=session)


def _eval(pipe: _Pipe, session: str, js: str) -> Any:
    return pipe.send("Runtime.evaluate", {"expression": js, "returnByValue": True}, session=session)["result"]["value"]


def test_round_explorer_hover_zoom_and_pan(tmp_path: Path) -> None:
    """Real mouse events through the DevTools protocol: hover shows that round's values,
    the wheel zooms about the cursor, a drag pans, a double-click shows every round again."""
    data = example_report_data(3_000, drift_ppm=-250.0, seed=4)
    path = render_html(data, tmp_path / "report.html", figures=[])
    pipe = _Pipe(tmp_path / "profile")
    try:
        target = pipe.send("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = pipe.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        for domain in ("Page", "Runtime", "Log"):
            pipe.send(f"{domain}.enable", session=session)
        pipe.send("Emulation.setDeviceMetricsOverride",
                  {"width": 1200, "height": 900, "deviceScaleFactor": 1, "mobile": False}, session=session)
        pipe.send("Page.navigate", {"url": path.as_uri()}, session=session)
        pipe.wait_for("Page.loadEventFired")
        left, top, width, height = json.loads(_eval(pipe, session, RECT_JS))
        view0 = [float(v) for v in _eval(pipe, session, VIEW_JS).split()]
        assert view0 == [0.0, float(data.n_rounds - 1)]

        def round_at(x_px: float, view: list[float]) -> float:
            sx = (x_px - left) / width * VB_W
            return view[0] + (sx - PLOT_L) / (PLOT_R - PLOT_L) * (view[1] - view[0])

        # every round lost or dropped is marked with a tick above the series
        ticks = _eval(pipe, session, "document.querySelector('#explorer path.events').getAttribute('d').split('M').length - 1")
        assert ticks == int(data.fate_is(*EVENT_FATES).sum()) > 0

        # hover: the tooltip names the round under the cursor with its own values
        x, y = left + 0.4 * width, top + 0.5 * height
        _mouse(pipe, session, "mouseMoved", x, y)
        text, shown_round, display = json.loads(_eval(pipe, session, TIP_JS))
        assert display == "block"
        r = int(shown_round)
        assert abs(r - round_at(x, view0)) <= 2 * (view0[1] - view0[0]) / width + 1
        row = int(np.flatnonzero(data.round_numbers() == r)[0])
        lines = text.split("\n")
        assert lines[0] == f"round {r} ({data.rounds['fate'].iloc[row]})"
        values = dict(line.split(" ", 1) for line in lines[1:])
        for col in ("T_r", "T_d", "dt_P", "D_q2"):
            unit, div = time_unit(data.ns(col))  # each series in the unit of its axis
            v = data.ns(col)[row]
            digits = {"µs": 1, "ms": 4}[unit]  # 0.1 µs either way
            assert values[col] == (f"unknown {unit}" if not np.isfinite(v) else f"{v / div:.{digits}f} {unit}")

        # wheel up at the cursor: a fifth narrower, the round under the cursor stays there
        under = round_at(x, view0)
        _mouse(pipe, session, "mouseWheel", x, y, deltaX=0, deltaY=-120)
        view1 = [float(v) for v in _eval(pipe, session, VIEW_JS).split()]
        assert view1[1] - view1[0] == pytest.approx(0.8 * (view0[1] - view0[0]), rel=1e-3)
        assert round_at(x, view1) == pytest.approx(under, abs=(view0[1] - view0[0]) / width)  # within a pixel
        for _ in range(3):
            _mouse(pipe, session, "mouseWheel", x, y, deltaX=0, deltaY=-120)
        view2 = [float(v) for v in _eval(pipe, session, VIEW_JS).split()]
        span = view2[1] - view2[0]
        assert span == pytest.approx(0.8 ** 4 * (view0[1] - view0[0]), rel=1e-3)

        # drag 150 px to the right: the rounds move with the mouse (the view goes left)
        _mouse(pipe, session, "mousePressed", x, y, button="left", buttons=1, clickCount=1)
        _mouse(pipe, session, "mouseMoved", x + 150, y, button="left", buttons=1)
        _mouse(pipe, session, "mouseReleased", x + 150, y, button="left", buttons=0, clickCount=1)
        view3 = [float(v) for v in _eval(pipe, session, VIEW_JS).split()]
        shift = 150 / width * VB_W / (PLOT_R - PLOT_L) * span
        assert view3[0] == pytest.approx(view2[0] - shift, abs=span / width)
        assert view3[1] - view3[0] == pytest.approx(span, rel=1e-6)

        # double-click: every round again
        _mouse(pipe, session, "mousePressed", x, y, button="left", buttons=1, clickCount=2)
        _mouse(pipe, session, "mouseReleased", x, y, button="left", buttons=0, clickCount=2)
        assert [float(v) for v in _eval(pipe, session, VIEW_JS).split()] == view0
        errors = [ev for ev in pipe.events if ev.get("method") in ("Runtime.exceptionThrown",)
                  or (ev.get("method") == "Runtime.consoleAPICalled" and ev["params"]["type"] in ("error", "warning"))]
        assert errors == []
    finally:
        pipe.close()
