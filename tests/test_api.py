"""The public Python API as a user calls it: its results equal the CLI's outputs (issue 11 §3).

``hiltime.analyze(d).summary`` is the JSON ``hiltime analyze d --json`` writes, ``.rounds``
the ``--rounds-out`` Parquet file, ``hiltime.diagnose(d).to_dict()`` the ``diagnose --json``
ledger, ``hiltime.fit(d).to_dict()`` the ``fit`` model file; on a simulated pair whose
truth (drift, round count) is known, and with bad input raising a one-line HiltimeError.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import warnings
from html import escape as html_escape
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import hiltime
from hiltime.cli import main
from hiltime.errors import (
    HiltimeError,
    HiltimeWarning,
    InputFileError,
    OptionError,
    OutputError,
    ParameterError,
)

pytestmark = pytest.mark.xdist_group("api")

ROOT = Path(__file__).resolve().parents[1]
DRIFT_PPM = 30.0


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("pair")
    assert main(["simulate", str(ROOT / "rigs/loopback.toml"), "--rounds", "1500", "--drift-ppm", str(DRIFT_PPM),
                 "--seed", "2", "--out", str(d), "--force", "--quiet"]) == 0
    return d


@pytest.fixture(scope="module")
def cli_out(pair: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``hiltime analyze DIR --json --rounds-out`` (the model is fitted and validated: 1500 rounds)."""
    out = tmp_path_factory.mktemp("cli")
    assert main(["analyze", str(pair), "--json", str(out / "s.json"), "--rounds-out", str(out / "r.parquet"),
                 "--quiet"]) == 0
    return out


@pytest.fixture(scope="module")
def analysis(pair: Path) -> hiltime.Analysis:
    return hiltime.analyze(str(pair))


def test_summary_is_the_json_the_cli_writes(analysis: hiltime.Analysis, cli_out: Path) -> None:
    written = json.loads((cli_out / "s.json").read_text())
    assert analysis.summary == written
    # the later stages ran and are typed results, not keys of a bag
    assert analysis.validation is not None and "validation" in written
    assert written["validation"] == analysis.validation.to_dict()
    assert analysis.control is None and "control" not in written  # no trajectory: not a quadcopter run
    # the values can be wrong: the simulation's truth
    assert written["rounds"] == 1500
    assert abs(written["clock"]["drift_ppm"] - DRIFT_PPM) < 0.2
    assert analysis.warnings == written["warnings"] == []  # correct input: no warnings


def test_rounds_are_the_parquet_the_cli_writes(analysis: hiltime.Analysis, cli_out: Path) -> None:
    written = pd.read_parquet(cli_out / "r.parquet")
    pd.testing.assert_frame_equal(analysis.rounds, written)
    assert len(analysis.rounds) == 1500 and str(analysis.rounds["T_r"].dtype) == "Int64"


@pytest.mark.slow  # a real 60 s quadcopter run, analysed twice
def test_control_prediction_of_a_quadcopter_run_equals_the_cli(tmp_path: Path) -> None:
    run = str(ROOT / "captures" / "rig-quadcopter")
    js = tmp_path / "s.json"
    assert main(["analyze", run, "--no-validate", "--json", str(js), "--quiet"]) == 0
    a = hiltime.analyze(run, validate=False)
    assert a.control is not None
    assert a.summary == json.loads(js.read_text())
    assert a.summary["control"] == a.control.summary()
    # the run's roll pulses, each with the round-trip latency the captures show during it
    pulses = a.control.to_pandas()
    assert len(pulses) == a.summary["control"]["pulses"] > 0
    assert pulses["latency_samples"].between(0.5, 12).all()


def test_two_files_and_rig_equal_the_cli(pair: Path, tmp_path: Path) -> None:
    plant, ctrl, rig = str(pair / "plant.pcap"), str(pair / "controller.pcap"), str(pair / "rig.toml")
    js = tmp_path / "s.json"
    assert main(["analyze", plant, ctrl, "--rig", rig, "--no-validate", "--json", str(js), "--quiet"]) == 0
    a = hiltime.analyze(plant, ctrl, rig=rig, validate=False)
    assert a.summary == json.loads(js.read_text())
    assert a.validation is None and "validation" not in a.summary
    assert "scope" not in a.sources  # two files name no scope: none is taken from their directory


@pytest.mark.slow  # draws the report
def test_write_report_is_atomic_and_refuses_to_overwrite(analysis: hiltime.Analysis, tmp_path: Path) -> None:
    html = tmp_path / "r.html"
    assert analysis.write_report(html=html) == [html]
    text = html.read_text()
    drift = f"{analysis.summary['clock']['drift_ppm']:+.3f}"
    assert "Findings" in text and drift in text
    before = html.stat().st_mtime_ns
    with pytest.raises(OutputError, match="already exists"):
        analysis.write_report(html=html)
    assert html.stat().st_mtime_ns == before and [p.name for p in tmp_path.iterdir()] == ["r.html"]  # no temporary left
    with pytest.raises(ParameterError):
        analysis.write_report()


def test_repr_html_shows_the_findings_and_key_figures(analysis: hiltime.Analysis) -> None:
    from hiltime.report.assemble import report_data
    from hiltime.report.findings import findings

    shown = analysis._repr_html_()
    for f in findings(report_data(analysis)):
        assert f.text.replace("'", "&#x27;").replace("\"", "&quot;") in shown
    assert "clock drift" in shown and '<table class="key">' in shown


def test_warnings_on_the_result_and_through_the_warnings_module(pair: Path, tmp_path: Path) -> None:
    cut = tmp_path / "plant.pcap"
    cut.write_bytes((pair / "plant.pcap").read_bytes()[:-7])  # the last record loses 7 bytes
    for name in ("controller.pcap", "rig.toml"):
        shutil.copy(pair / name, tmp_path / name)
    js = tmp_path / "s.json"
    assert main(["analyze", str(tmp_path), "--no-validate", "--json", str(js), "--quiet"]) == 0
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        a = hiltime.analyze(str(tmp_path), validate=False)
    listed = json.loads(js.read_text())["warnings"]
    assert a.warnings == a.summary["warnings"] == listed and len(listed) == 1
    assert "truncated record" in listed[0]
    assert [str(w.message) for w in caught if issubclass(w.category, HiltimeWarning)] == listed


def test_bad_input_raises_one_line_errors(pair: Path, tmp_path: Path) -> None:
    with pytest.raises(InputFileError, match="no such file or directory") as e:
        hiltime.analyze(str(tmp_path / "nope"))
    assert "\n" not in str(e.value)
    with pytest.raises(ParameterError, match="--rig"):
        hiltime.analyze(str(pair / "plant.pcap"), str(pair / "controller.pcap"))
    with pytest.raises(ParameterError, match="both captures"):
        hiltime.analyze(str(pair / "plant.pcap"), None, rig=str(pair / "rig.toml"), validate=True)
    junk = tmp_path / "junk.pcap"
    junk.write_bytes(b"not a capture at all" * 4)
    with pytest.raises(HiltimeError) as e:
        hiltime.analyze(str(junk), str(pair / "controller.pcap"), rig=str(pair / "rig.toml"))
    assert str(junk) in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(ParameterError, match="seed"):
        hiltime.fit(str(pair), seed=-1)


def test_read_capture_is_one_row_per_record_as_tcpdump_reads_it(pair: Path) -> None:
    tcpdump = shutil.which("tcpdump")
    if tcpdump is None:
        pytest.skip("tcpdump not installed")
    cap = hiltime.read_capture(pair / "plant.pcap")
    df = cap.to_pandas()
    r = subprocess.run([tcpdump, "-nn", "-tt", "-r", str(pair / "plant.pcap")], capture_output=True, text=True, check=True)
    lines = r.stdout.splitlines()
    assert len(df) == cap.n_records == len(lines)
    # tcpdump -tt prints each record's epoch time: the same instants, to the microsecond
    first, last = (int(round(float(x.split()[0]) * 1e6)) for x in (lines[0], lines[-1]))
    assert (int(cap.ts_ns[0]) // 1000, int(cap.ts_ns[-1]) // 1000) == (first, last)


def test_read_scope_reads_every_sample(pair: Path) -> None:
    trace = hiltime.read_scope(pair / "scope.csv")
    rows = [x for x in (pair / "scope.csv").read_text().splitlines()[1:] if x.strip()]
    (name,) = trace.channels
    t_ns, level = trace.digital[name]
    assert len(t_ns) == len(rows)  # a digital export: one row per transition
    assert [int(v) for v in level[:4]] == [int(r.split(",")[1]) for r in rows[:4]]


def test_fit_equals_the_model_file_hiltime_fit_writes(pair: Path, tmp_path: Path) -> None:
    out = tmp_path / "model.json"
    assert main(["fit", str(pair), "--out", str(out), "--quiet"]) == 0
    fm = hiltime.fit(str(pair))
    assert json.loads(json.dumps(fm.to_dict())) == json.loads(out.read_text())
    assert abs(fm.config.clock.drift_ppm - DRIFT_PPM) < 0.5  # the simulation's truth


@pytest.mark.slow  # two diagnoses (simulations of every candidate effect)
def test_diagnose_ledger_equals_diagnose_json(pair: Path, tmp_path: Path) -> None:
    js = tmp_path / "ledger.json"
    assert main(["diagnose", str(pair), "--base", "no-drift", "--json", str(js), "--quiet"]) == 0
    led = hiltime.diagnose(str(pair), base="no-drift")
    assert json.loads(json.dumps(led.to_dict(), default=str)) == json.loads(js.read_text())
    # the pair was simulated with a drifting controller clock: the no-drift base misses it first
    assert [s.effect for s in led.steps][:1] == ["clock-drift"]


@pytest.mark.slow  # two diagnoses, an HTML and a PDF report
def test_analyze_diagnose_fills_the_summary_and_page_one_quotes_it(pair: Path, tmp_path: Path) -> None:
    if shutil.which("pdftotext") is None:
        pytest.skip("pdftotext not installed (poppler-utils)")
    js, html, pdf = tmp_path / "s.json", tmp_path / "r.html", tmp_path / "r.pdf"
    assert main(["analyze", str(pair), "--diagnose", "--base", "no-drift", "--no-validate", "--json", str(js),
                 "--html", str(html), "--pdf", str(pdf), "--quiet"]) == 0
    a = hiltime.analyze(str(pair), diagnose=True, base="no-drift", validate=False)
    written = json.loads(js.read_text())
    assert a.summary == written and a.diagnosis is not None
    dg = written["diagnosis"]
    assert dg == a.diagnosis.summary() and dg["base"] == "no-drift"
    # the same diagnosis `hiltime diagnose` makes (its own analysis of the same captures)
    assert hiltime.diagnose(str(pair), base="no-drift").summary() == dg
    plain = hiltime.analyze(str(pair), validate=False).summary
    assert {k: v for k, v in written.items() if k != "diagnosis"} == plain  # the rest: analyze's own
    # the pair's controller clock drifts: the no-drift base misses it first, and says by how much
    assert dg["effects"][:1] == ["clock-drift"] and f"{DRIFT_PPM:.1f} ppm" in dg["steps"][0]["explanation"]
    words = [st["explanation"] for st in dg["steps"]]
    assert all(words)
    top = html.read_text().split('id="appendix"', 1)[0].replace("&#x27;", "'")
    page1 = " ".join(subprocess.run(["pdftotext", "-f", "1", "-l", "1", str(pdf), "-"], capture_output=True,
                                    text=True, check=True).stdout.split())
    for w in words:  # each effect's finding, in its words, on the first page
        assert w[1:60] in top and w[1:40] in page1, w
    assert "Diagnosis (from the no-drift model)" in top and "Diagnosis (from the no-drift model)" in page1
    shown = a.diagnosis._repr_html_()  # a notebook shows each step's words too
    assert "diagnosis from the no-drift model" in shown and all(html_escape(w) in shown for w in words)
    with pytest.raises(ParameterError, match="--base: give --diagnose too"):
        hiltime.analyze(str(pair), base="no-drift")  # a base without a diagnosis: said, not ignored
    assert main(["analyze", str(pair), "--base", "no-drift", "--quiet"]) == 2
    with pytest.raises(ParameterError, match="--diagnose: .*both captures"):
        hiltime.analyze(str(pair / "plant.pcap"), None, rig=str(pair / "rig.toml"), diagnose=True)


def test_simulate_writes_what_the_command_writes(tmp_path: Path) -> None:
    rig = str(ROOT / "rigs/loopback.toml")
    opts = ["--drift-ppm=-55", "--clock-step", "5:1ms", "--loss", "0.01", "--delivery", "gamma:min=80us,mean=120us,shape=2"]
    assert main(["simulate", rig, "--rounds", "2000", "--seed", "4", "--out", str(tmp_path / "cli"), "--quiet", *opts]) == 0
    sim = hiltime.simulate(rig, rounds=2000, seed=4, out=tmp_path / "api", drift_ppm=-55, clock_step=["5:1ms"],
                           loss=0.01, delivery="gamma:min=80us,mean=120us,shape=2")
    assert sim.out_dir == tmp_path / "api"
    for name in ("plant.pcap", "controller.pcap", "scope.csv", "rig.toml", "truth.parquet", "truth_ticks.parquet"):
        assert (tmp_path / "cli" / name).read_bytes() == (sim.out_dir / name).read_bytes(), name
    truth_cli, truth_api = (json.loads((d / "truth.json").read_text()) for d in (tmp_path / "cli", sim.out_dir))
    assert truth_cli.pop("command").startswith("hiltime simulate")
    assert truth_api.pop("command").startswith("hiltime.simulate(")
    assert truth_cli == truth_api
    # and what was asked for is what the analyzer measures
    s = hiltime.analyze(sim.out_dir, validate=False).summary
    assert abs(s["clock"]["drift_ppm"] - (-55)) < 0.3
    assert [(st["round"], st["size_s"]) for st in s["clock"]["steps"]] == [(1000, pytest.approx(1e-3, abs=5e-6))]
    with pytest.raises(OptionError, match="unknown keyword 'drift' .did you mean 'drift_ppm'.."):
        hiltime.simulate(rig, rounds=10, drift=1.0)
    with pytest.raises(ParameterError, match="--rounds"):
        hiltime.simulate(rig, rounds=0)
    with pytest.raises(OutputError):
        hiltime.simulate(rig, rounds=10, out=sim.out_dir)  # files there: refused without force


def test_whatif_equals_the_json_hiltime_whatif_writes(pair: Path, tmp_path: Path) -> None:
    out = tmp_path / "w"
    assert main(["whatif", str(pair), "--plant-sample-time", "4.9ms", "--out", str(out), "--quiet"]) == 0
    w = hiltime.whatif(str(pair), plant_sample_time="4.9ms")
    assert json.loads(json.dumps(w.to_dict())) == json.loads((out / "whatif.json").read_text())
    assert (out / "whatif.png").stat().st_size > 1000
    # the values can be wrong: a plant 2 % faster than a controller reading one packet per tick
    # into a 1-packet buffer loses the surplus, 1500 x (1 - 4.9 / 5) = 30 packets; now ~none
    assert w.changes == {"plant_period_ns": 4_900_000} and w.n_rounds == 1500
    assert abs(w.predicted["ctrl_dropped"] - 30) <= 3 and w.current["ctrl_dropped"] <= 2
    assert w.measured is not None and w.measured["ctrl_dropped"] == w.current["ctrl_dropped"]  # the model, as measured
    df = w.to_pandas()
    assert list(df["quantity"]) == [r["quantity"] for r in w.to_dict()["rows"]]
    assert df.set_index("quantity").loc["ctrl_dropped", "predicted"] == w.predicted["ctrl_dropped"]
    shown = w._repr_html_()
    assert "plant sample time 5.000 ms -&gt; 4.900 ms" in shown
    assert f"<td>{w.predicted['ctrl_dropped']:.0f}</td>" in shown
    assert w.warnings == []  # a clean simulated pair the fitted model explains
    with pytest.raises(ParameterError, match="nothing to change"):
        hiltime.whatif(str(pair))
    with pytest.raises(ParameterError, match="--plant-sample-time"):
        hiltime.whatif(str(pair), plant_sample_time="-1ms")
    with pytest.raises(ParameterError, match="--stall-policy: must be one of catch-up, skip"):
        hiltime.whatif(str(pair), stall_policy="catchup")  # before the fit, not a minute later


@pytest.mark.slow  # a real 60 s quadcopter run, analysed twice, with a SIL curve each
def test_predict_control_equals_hiltime_control_predict(tmp_path: Path) -> None:
    run = ROOT / "captures" / "rig-quadcopter"
    out = tmp_path / "p"
    assert main(["control", "predict", str(run), "--latency", "1..3", "--out", str(out)]) == 0
    p = hiltime.predict_control(run, latencies=[1, 2, 3])
    assert p.to_dict() == json.loads((out / "predict.json").read_text())
    pd.testing.assert_frame_equal(p.to_pandas(), pd.read_csv(out / "predict.csv"), check_dtype=False)
    # each pulse under the latency the captures show during it (the analyzer's T_r / T_s)
    assert p.to_pandas()["latency_samples"].between(0.5, 3.5).all() and p.to_dict()["pulses"] > 0
    assert f"{len(p.to_pandas())} roll pulses" in p._repr_html_()
    with pytest.raises(ParameterError, match="--latency"):
        hiltime.predict_control(run, latencies="3..1")


def test_an_unknown_keyword_is_named_with_its_close_match(pair: Path) -> None:
    for call, wrong, right in ((hiltime.analyze, "scope_chanel", "scope_channel"), (hiltime.fit, "sede", "seed"),
                               (hiltime.diagnose, "bsae", "base"), (hiltime.whatif, "plant_bufer", "plant_buffer"),
                               (hiltime.predict_control, "trajectroy", "trajectory"),
                               (hiltime.read_capture, "engin", "engine"), (hiltime.read_scope, "fromat", "format"),
                               (hiltime.batch, "diagnsoe", "diagnose"), (hiltime.sweep, "replicatons", "replications")):
        with pytest.raises(OptionError) as e:
            call(str(pair), **{wrong: 1})
        msg = str(e.value)
        assert isinstance(e.value, TypeError) and isinstance(e.value, HiltimeError) and "\n" not in msg
        assert msg.startswith(f"{call.__name__}(): unknown keyword {wrong!r} (did you mean {right!r}?); allowed: ")
        assert right in msg.split("allowed: ")[1].split(", ")
    with pytest.raises(OptionError, match="allowed: dir_or_plant, controller, rig, scope"):
        hiltime.analyze(str(pair), zzz=1)  # nothing close: the allowed ones alone
    with pytest.raises(OptionError, match="missing a required argument"):
        hiltime.analyze()  # type: ignore[call-arg]
    assert main(["analyze", str(pair), "--scope-chanel", "x"]) == 2  # argparse names it the same way


def test_a_campaign_run_is_the_public_api(pair: Path) -> None:
    """``hiltime batch``'s worker calls :func:`hiltime.analyze`: its summary and row are the API's."""
    from hiltime.campaign import process_run

    r = process_run(pair)
    a = hiltime.analyze(str(pair), validate=False, control=False)
    assert r.status == "ok" and r.summary == a.summary and "diagnosis" not in a.summary
    t_r = a.rounds["T_r"].dropna().to_numpy("int64")
    assert r.row["roundtrip_median_s"] == pytest.approx(float(np.median(t_r)) / 1e9, rel=1e-12)
    assert r.row["roundtrip_p99_s"] == pytest.approx(float(np.percentile(t_r, 99)) / 1e9, rel=1e-12)
    assert r.row["drift_ppm"] == a.summary["clock"]["drift_ppm"] and abs(r.row["drift_ppm"] - DRIFT_PPM) < 0.2


@pytest.mark.slow  # a local Dask cluster
def test_sweep_equals_the_parquet_hiltime_sweep_writes(tmp_path: Path) -> None:
    rig, grid = str(ROOT / "rigs/loopback.toml"), "plant_sample_time=4.9ms,5ms"
    assert main(["sweep", rig, "--grid", grid, "--rounds", "1000", "--replications", "1", "--workers", "1",
                 "--out", str(tmp_path / "cli"), "--quiet"]) == 0
    sw = hiltime.sweep(rig, grid=grid, rounds=1000, replications=1, workers=1, out=tmp_path / "api")
    df = sw.to_pandas()
    pd.testing.assert_frame_equal(df, pd.read_parquet(tmp_path / "cli" / "sweep.parquet"))
    assert sorted(p.name for p in sw.written) == ["sweep.html", "sweep.json", "sweep.parquet", "sweep.pdf"]
    # a plant 2 % faster than the controller's one read per tick into its 1-packet buffer: ~20 drops per 1000
    by = df.set_index("plant_sample_time_s")["ctrl_dropped_per_1000"]
    assert abs(by[0.0049] - 20) <= 3 and by[0.005] <= 2


def test_import_hiltime_stays_light() -> None:
    heavy = ("pandas", "numba", "scipy", "matplotlib", "pyarrow")
    code = ("import sys, hiltime; names = hiltime.__all__; "
            f"print(','.join(m for m in {heavy!r} if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.strip() == ""
    assert {"analyze", "read_capture", "read_scope", "simulate", "fit", "diagnose", "whatif", "predict_control",
            "Analysis", "WhatIf", "ControlPrediction"} <= set(dir(hiltime))
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = hiltime.nope  # type: ignore[attr-defined]


@pytest.mark.slow  # simulates, analyses and validates a 2000-round pair
def test_readme_python_api_session(monkeypatch: pytest.MonkeyPatch) -> None:
    """The README's "Python API" block, run as a doctest from the repository's root."""
    import doctest

    text = (ROOT / "README.md").read_text()
    block = text.split("## Python API", 1)[1].split("```python\n", 1)[1].split("```", 1)[0]
    monkeypatch.chdir(ROOT)
    globs: dict[str, object] = {}
    test = doctest.DocTestParser().get_doctest(block, globs, "README.md", "README.md", 0)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a clean simulated pair: the block shows a.warnings == []
            runner.run(test)
    finally:
        sim = globs.get("sim")
        if isinstance(sim, hiltime.synth.SimulationOutput):
            shutil.rmtree(sim.out_dir, ignore_errors=True)
    assert runner.failures == 0
