"""Every CLI option of every command fed extreme values: exit 0 or 2, one line, never a traceback
(issue 9 §3).

Runs in-process through :func:`hiltime.cli.main` on small inputs.  The option list is read
from the parser itself, so an option added later is covered without editing this file.
``rig run`` gets an output directory that refuses its first file, so a value that passes
validation stops there, before anything starts (no rig is run here).  ``batch`` and ``sweep``
start Dask clusters: their numeric options are checked at the parser only.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import itertools
import os
import tomllib
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hiltime.cli import build_parser, main
from hiltime.rig import load_rig, parse_rig, toml_string

pytestmark = pytest.mark.xdist_group("cli-extremes")

ROOT = Path(__file__).resolve().parents[1]
LOOPBACK = ROOT / "rigs" / "loopback.toml"
QUAD = ROOT / "captures" / "rig-quadcopter"

EXTREMES = ["inf", "-inf", "nan", "-1", "0", "-0", str(2**63), str(-(2**63) - 1), "1e300", "-1e300",
            "1e-300", "", " ", "18446744073709551616", "0x10", "1e9999"]
UNITS = ["", "s", "ms", "us", "ns"]
SKIP_COMMANDS = {"batch", "sweep"}  # Dask clusters: see test_batch_and_sweep_numbers_are_bounded


def _options() -> list[tuple[tuple[str, ...], str, argparse.Action]]:
    """(command path, option string, action) for every option that takes a value."""
    found: list[tuple[tuple[str, ...], str, argparse.Action]] = []

    def walk(parser: argparse.ArgumentParser, prefix: tuple[str, ...]) -> None:
        for a in parser._actions:
            if isinstance(a, argparse._SubParsersAction):
                for name, sp in a.choices.items():
                    walk(sp, (*prefix, name))
            elif a.option_strings and a.nargs != 0 and not isinstance(a, argparse._HelpAction | argparse._VersionAction):
                found.append((prefix, a.option_strings[-1] if a.option_strings[-1].startswith("--") else a.option_strings[0], a))

    walk(build_parser(), ())
    return found


OPTIONS = [o for o in _options() if o[0][0] not in SKIP_COMMANDS]


def _composite(option: str, metavar: str | None, x: str, y: str) -> list[str]:
    """Values in an option's own syntax with extremes inside (T:SIZE, key=value, DIST ...)."""
    m = (metavar or "").upper()
    out = [x, f"{x}{y}" if y in UNITS else x]
    if ":" in m:  # T:SIZE, T:PPM, AT:STEP, RATE:DIST
        out += [f"{x}:{y}", f"1s:{x}", f"{x}:1ms", f"0.1:const:{x}"]
    if option == "--impair":
        out += [f"delay={x}", f"jitter={x}", f"loss={x}", f"spikes={x}@1ms", f"spikes=1%@{x}", f"seed={x}"]
    if "DIST" in m or option in ("--exec", "--plant-exec", "--delivery"):
        out += [f"const:{x}", f"normal:mean={x},std={y}", f"gamma:min={x},mean={y},shape={x}",
                f"lognormal:median={x},sigma={y}", f"uniform:low={x},high={y}", f"empirical:{x},{y}"]
    if option == "--latency":
        out += [f"{x}", f"0,{x}", f"{x}-{y}"]
    if option == "--grid":
        out += [f"controller_buffer={x}"]
    return out


@contextlib.contextmanager
def _captured() -> Iterator[tuple[io.StringIO, io.StringIO]]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        yield out, err


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("extremes")
    pair = d / "pair"
    with _captured():
        assert main(["simulate", str(LOOPBACK), "--rounds", "300", "--seed", "1", "--out", str(pair), "--quiet"]) == 0
    blocked = d / "blocked"  # rig run stops here: its first output exists and there is no --force
    blocked.mkdir()
    (blocked / "rig.toml").write_text("mine")
    return {"pair": pair, "blocked": blocked, "root": d}


def _argv(cmd: tuple[str, ...], option: str, value: str, inp: dict[str, Path], fresh: Path) -> list[str]:
    pair = str(inp["pair"])
    base: dict[tuple[str, ...], tuple[list[str], dict[str, str]]] = {
        ("analyze",): ([pair], {"--no-validate": "", "-q": ""}),
        ("simulate",): ([str(LOOPBACK)], {"--out": str(fresh / "sim"), "--rounds": "60", "--quiet": ""}),
        ("capinfo",): ([str(inp["pair"] / "plant.pcap")], {}),
        ("scopeinfo",): ([str(inp["pair"] / "scope.csv")], {}),
        ("rig", "run"): ([str(LOOPBACK)], {"--out": str(inp["blocked"]), "--duration": "1s"}),
        ("control", "sil"): ([str(LOOPBACK)], {"--out": str(fresh / "sil"), "--duration": "2s", "--latency": "0"}),
        ("control", "predict"): ([str(QUAD)], {"--out": str(fresh / "pred")}),
        ("fit",): ([pair], {"--out": str(fresh / "model.json"), "-q": ""}),
        ("diagnose",): ([pair], {"-q": ""}),
        ("whatif",): ([pair], {"--controller-buffer": "2", "--rounds": "100", "-q": ""}),
    }
    pos, opts = base[cmd]
    opts = {**opts, option: value}
    argv = [*cmd, *pos]
    for k, v in opts.items():
        argv += [k] if v == "" and k in ("--no-validate", "-q", "--quiet") else [f"{k}={v}"]
    return argv


def _check(argv: list[str], cwd: Path) -> int:
    old = os.getcwd()
    os.chdir(cwd)  # a value taken as a relative output path lands here
    try:
        with _captured() as (_, err):
            rc = main(argv)
    finally:
        os.chdir(old)
    text = err.getvalue()
    assert "Traceback" not in text, (argv, text)
    assert rc in (0, 2), (argv, rc, text)
    if rc == 2:
        errors = [ln for ln in text.splitlines() if "error:" in ln]
        assert len(errors) == 1 and errors[0] == text.strip().splitlines()[-1], (argv, text)
    return rc


_counter = itertools.count()


# 60 examples keep this near 30 s on a loaded 2-core machine; HILTIME_EXTREMES=2000 for a long hunt
@settings(max_examples=int(os.environ.get("HILTIME_EXTREMES", "60")), deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(which=st.sampled_from(OPTIONS), x=st.sampled_from(EXTREMES), y=st.sampled_from(EXTREMES + UNITS), pick=st.integers(0, 30))
def test_every_option_with_extreme_values_exits_0_or_2(inputs: dict[str, Path], which: tuple[tuple[str, ...], str, argparse.Action],
                                                       x: str, y: str, pick: int) -> None:
    cmd, option, action = which
    values = _composite(option, action.metavar if isinstance(action.metavar, str) else None, x, y)
    value = values[pick % len(values)]
    fresh = inputs["root"] / f"run{next(_counter)}"
    fresh.mkdir()
    _check(_argv(cmd, option, value, inputs, fresh), fresh)


@pytest.mark.parametrize(("argv", "needle"), [
    (["simulate", str(LOOPBACK), "--rounds", "50", "--offset", "inf"], "--offset"),
    (["simulate", str(LOOPBACK), "--rounds", "50", "--offset", "1e300"], "--offset"),
    (["simulate", str(LOOPBACK), "--rounds", "50", "--clock-step", "1:inf"], "--clock-step"),
    (["simulate", str(LOOPBACK), "--rounds", "50", "--seed", "-1"], "--seed"),
    (["simulate", str(LOOPBACK), "--rounds", "100000000000"], "--rounds"),
    (["rig", "run", str(LOOPBACK), "--duration", "inf"], "--duration"),
    (["rig", "run", str(LOOPBACK), "--duration", "1e300"], "--duration"),
    (["rig", "run", str(LOOPBACK), "--impair", "delay=inf"], "delay=inf"),
    (["rig", "run", str(LOOPBACK), "--impair", "delay=1e6s"], "delay"),
    (["rig", "run", str(LOOPBACK), "--clock-step", "inf:1ms"], "--clock-step"),
    (["rig", "run", str(LOOPBACK), "--clock-step", "1s:1e300"], "--clock-step"),
    (["rig", "run", str(LOOPBACK), "--seed", "-1"], "--seed"),
    (["rig", "run", str(LOOPBACK), "--rt-priority", "99"], "--rt-priority"),
    (["rig", "run", str(LOOPBACK), "--rt-priority", "-1"], "--rt-priority"),
    (["rig", "run", str(LOOPBACK), "--spin", "inf"], "--spin"),
    (["rig", "run", str(LOOPBACK), "--spin", "5ms"], "busy-wait over the whole run"),
    (["rig", "run", str(LOOPBACK), "--spin", "3ms"], "half the sample time"),
    (["rig", "run", str(LOOPBACK), "--spin", "5ms", "--rt-priority", "0"], "below the sample time"),
    (["rig", "run", str(LOOPBACK), "--duration", "1000000s"], "at most 10,000,000 sample times"),
    (["rig", "run", str(LOOPBACK), "--drift-ppm", "nan"], "--drift-ppm"),
    (["fit", "PAIR", "--seed", "-1"], "--seed"),
    (["scopeinfo", "SCOPE", "--min-glitch", "inf"], "--min-glitch"),
    (["scopeinfo", "SCOPE", "--min-glitch", "1e300"], "--min-glitch"),
    (["whatif", "PAIR", "--plant-sample-time", "inf"], "--plant-sample-time"),
    (["control", "sil", str(LOOPBACK), "--duration", "inf"], "--duration"),
])
def test_named_bad_values_are_one_line_naming_the_option(inputs: dict[str, Path], argv: list[str], needle: str) -> None:
    fresh = inputs["root"] / f"named{next(_counter)}"
    fresh.mkdir()
    argv = [str(inputs["pair"]) if a == "PAIR" else str(inputs["pair"] / "scope.csv") if a == "SCOPE" else a for a in argv]
    if argv[:2] == ["rig", "run"]:
        argv += ["--out", str(inputs["blocked"])]
    elif argv[0] in ("simulate", "control"):
        argv += ["--out", str(fresh / "o")]
    old = os.getcwd()
    os.chdir(fresh)
    try:
        with _captured() as (_, err):
            rc = main(argv)
    finally:
        os.chdir(old)
    text = err.getvalue().strip()
    assert rc == 2 and "Traceback" not in text, (argv, text)
    assert len(text.splitlines()) == 1 and needle in text, (argv, text)
    assert not (fresh / "o").exists() or not any((fresh / "o").iterdir())


def test_rig_run_values_that_pass_validation_stop_before_anything_starts(inputs: dict[str, Path]) -> None:
    """The property test relies on this: a valid rig run with a refused output does nothing."""
    with _captured() as (_, err):
        assert main(["rig", "run", str(LOOPBACK), "--out", str(inputs["blocked"]), "--duration", "1s"]) == 2
    assert "rig.toml: already exists" in err.getvalue()
    assert sorted(p.name for p in inputs["blocked"].iterdir()) == ["rig.toml"]


@pytest.mark.parametrize("cmd", [["batch", "DIR", "--out", "C"], ["sweep", str(LOOPBACK), "--grid", "controller_buffer=1", "--out", "S"]])
@pytest.mark.parametrize("value", ["-1", str(2**63), "1e300", "inf", ""])
def test_batch_and_sweep_numbers_are_bounded(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, cmd: list[str], value: str) -> None:
    numeric = [a.option_strings[-1] for (c, _, a) in _options() if c == (cmd[0],) and a.type in (int, float) or
               (c == (cmd[0],) and getattr(a.type, "__name__", "").startswith(("integer", "seed", "number")))]
    monkeypatch.chdir(tmp_path)  # C and S are relative: nothing lands in the source tree
    for option in numeric:
        with _captured() as (_, err):
            rc = main([*cmd, f"{option}={value}"])
        assert rc == 2 and "Traceback" not in err.getvalue() and option in err.getvalue(), (option, value, err.getvalue())


# -- §5: the rig profile written back is valid TOML whatever the name -----------------------------

@settings(max_examples=200, deadline=None)
@given(name=st.text(min_size=1, max_size=40))
def test_to_toml_round_trips_any_name(name: str) -> None:
    rig = load_rig(LOOPBACK)
    import dataclasses

    named = dataclasses.replace(rig, name=name)
    doc = tomllib.loads(named.to_toml())
    assert doc["name"] == name
    back = parse_rig(doc, source="x.toml")
    assert back.name == name and back.plant == rig.plant and back.controller == rig.controller
    assert back.plant_to_controller == rig.plant_to_controller and back.controller_to_plant == rig.controller_to_plant


@given(text=st.text(max_size=30))
def test_toml_string_is_a_toml_basic_string(text: str) -> None:
    assert tomllib.loads(f"k = {toml_string(text)}")["k"] == text


def test_payload_over_one_udp_datagram_is_refused(tmp_path: Path) -> None:
    text = LOOPBACK.read_text()
    doc = tomllib.loads(text)
    for size, ok in ((65_507, True), (65_508, False)):
        doc["payload"]["plant_to_controller"]["size"] = size
        if ok:
            assert parse_rig(doc, "x.toml").plant_to_controller.size == size
        else:
            with pytest.raises(ValueError, match=r"payload.plant_to_controller.size: 65,508 bytes do not fit one UDP datagram over IPv4 \(at most 65,507"):
                parse_rig(doc, "x.toml")
    big = tmp_path / "big.toml"
    big.write_text(text.replace("size = 48", "size = 70000", 1))
    with _captured() as (_, err):
        assert main(["simulate", str(big), "--rounds", "10", "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert "65,507" in err.getvalue() and not (tmp_path / "o").exists()


@pytest.mark.parametrize("value", ["inf", "nan", "1e300", "-inf"])
def test_profile_sample_time_extremes_are_one_line(tmp_path: Path, value: str) -> None:
    p = tmp_path / "r.toml"
    p.write_text(LOOPBACK.read_text().replace("sample_time = 0.005", f"sample_time = {value}", 1))
    assert f"sample_time = {value}" in p.read_text()
    with _captured() as (_, err):
        assert main(["simulate", str(p), "--rounds", "10", "--out", str(tmp_path / "o"), "--quiet"]) == 2
    line = err.getvalue().strip()
    assert len(line.splitlines()) == 1 and "r.toml: sample_time" in line and "Traceback" not in line


@pytest.mark.slow  # a real allocation failure under an address-space limit: ~15 s on a loaded machine
def test_memory_error_is_one_line_and_leaves_no_output(tmp_path: Path) -> None:
    import subprocess
    import sys

    script = (
        "import resource, sys\n"
        "resource.setrlimit(resource.RLIMIT_AS, (3 * 2**30, 3 * 2**30))\n"
        "from hiltime.cli import main\n"
        f"sys.exit(main(['simulate', {str(LOOPBACK)!r}, '--rounds', '10000000', '--out', {str(tmp_path / 'o')!r},"
        " '--quiet', '--no-scope', '--no-background']))\n"
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines() == [
        "hiltime: error: out of memory: the input or the options need more memory than is available "
        "(fewer rounds, a shorter run or a smaller file)"]
    assert list((tmp_path / "o").iterdir()) == []  # no partial pair, no temporary file
