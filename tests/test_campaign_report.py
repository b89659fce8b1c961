"""The campaign's and the sweep's HTML in headless Chromium (no console errors, nothing
fetched from anywhere, the table sorts on click), and their PDFs read back by pdftotext."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from hiltime.campaign import process_run
from hiltime.campaign.batch import Campaign
from hiltime.campaign.report import write_campaign_reports, write_sweep_reports
from hiltime.campaign.sweep import Sweep, parse_grid
from hiltime.model import ModelConfig
from test_report_chromium import CHROMIUM, _Pipe, load_in_chromium

ROOT = Path(__file__).resolve().parents[1]
CAPTURES = ROOT / "captures"

pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed; .ci/run installs it")

SORT_JS = """(function () {
  var th = document.querySelectorAll('table.sortable')[0].querySelectorAll('thead th')[%d];
  th.click();
  var first = Array.prototype.map.call(document.querySelectorAll('table.sortable')[0].tBodies[0].rows,
                                       function (r) { return r.cells[0].textContent; });
  th.click();
  var second = Array.prototype.map.call(document.querySelectorAll('table.sortable')[0].tBodies[0].rows,
                                        function (r) { return r.cells[0].textContent; });
  return JSON.stringify([first, second]);
})()"""


def _sorted_by(url: str, profile: Path, column: int) -> list[list[str]]:
    pipe = _Pipe(profile)
    try:
        target = pipe.send("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = pipe.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        pipe.send("Page.enable", session=session)
        pipe.send("Page.navigate", {"url": url}, session=session)
        pipe.wait_for("Page.loadEventFired")
        res = pipe.send("Runtime.evaluate", {"expression": SORT_JS % column, "returnByValue": True}, session=session)
        return json.loads(res["result"]["value"])
    finally:
        pipe.close()


def _campaign(tmp: Path) -> Campaign:
    broken = tmp / "broken"
    broken.mkdir()
    (broken / "plant.pcap").write_bytes(b"\x00" * 10)
    (broken / "rig.toml").write_text((CAPTURES / "sim-fast" / "rig.toml").read_text())
    results = [process_run(CAPTURES / r) for r in ("rig-echo-fast", "rig-echo-slow", "rig-quadcopter")]
    results.append(process_run(broken))
    return Campaign(out=tmp, results=results, total=4)


def _text(pdf: Path) -> str:
    return subprocess.run(["pdftotext", "-layout", str(pdf), "-"], capture_output=True, text=True, check=True).stdout


@pytest.mark.skipif(shutil.which("pdftotext") is None, reason="poppler-utils not installed")
def test_campaign_report_in_chromium_and_pdf(tmp_path: Path) -> None:
    camp = _campaign(tmp_path)
    html, pdf = write_campaign_reports(camp, tmp_path / "campaign.html", tmp_path / "campaign.pdf")
    page = load_in_chromium(html.as_uri(), tmp_path / "profile")
    assert page.console == [] and page.log == []
    assert [u for u in page.requests if not u.startswith("data:image/png;base64,")] == [html.as_uri()]
    imgs = page.state["images"]
    assert len(imgs) == 3 and all(ok and w > 500 for ok, w, _ in imgs)  # drift, boxes, counts (no diagnose)
    # column 3 = drift (ppm): ascending, then descending on a second click, the failed run last both times
    drift = {r.name: r.row["drift_ppm"] for r in camp.results if r.status == "ok"}
    up, down = _sorted_by(html.as_uri(), tmp_path / "profile2", 3)
    assert up == [*sorted(drift, key=drift.__getitem__), "broken"]
    assert down == [*sorted(drift, key=drift.__getitem__, reverse=True), "broken"]
    text = _text(pdf)
    assert "4 runs: 3 analyzed, 1 failed" in text and "broken:" in text
    assert "rig-quadcopter" in text


def test_sweep_report_in_chromium(tmp_path: Path) -> None:
    from hiltime.campaign.sweep import apply_point, grid_points, simulate_point

    axes = parse_grid("controller_buffer=1,2; plant_sample_time=4.9ms,5ms; drift_ppm=0,100")
    base = ModelConfig(5_000_000, 5_000_000)
    rows = []
    for i, pt in enumerate(grid_points(axes)):
        for r in range(2):
            row = {"point": i, "replication": r, "seed": 1 + r, **{a.column: a.stored(pt[a.name]) for a in axes}}
            row.update(simulate_point(apply_point(base, pt), 300, 1 + r))
            rows.append(row)
    sw = Sweep(axes=axes, rows=rows, rounds=300, replications=2, seed=1, base=base,
               heat_axes=("controller_buffer", "plant_sample_time"), total=len(rows))
    html, pdf = write_sweep_reports(sw, tmp_path / "sweep.html", tmp_path / "sweep.pdf")
    page = load_in_chromium(html.as_uri(), tmp_path / "profile")
    assert page.console == [] and page.log == []
    assert [u for u in page.requests if not u.startswith("data:image/png;base64,")] == [html.as_uri()]
    # one heatmap figure per drift value (the axis not in the heatmaps), then the spread
    assert len(page.state["images"]) == 3
    up, down = _sorted_by(html.as_uri(), tmp_path / "profile2", 7)  # T_r p99 (s), ties kept in table order
    p99 = [r["point"] for r in sorted(rows, key=lambda r: r["T_r_p99_s"])]
    assert [int(x) for x in up] == p99
    assert [int(x) for x in down] == [r["point"] for r in sorted(rows, key=lambda r: -r["T_r_p99_s"])]
    assert pdf.stat().st_size > 10_000
