"""`make mutation`: mutmut over the modules that produce the numbers a user sees.

Each group mutates one module (or two that share their tests) and runs only the fast test
files that check it (never the slow or real-rig tests), in its own scratch directory
``build/mutation/<group>`` (mutmut works in ``./mutants`` beside a ``pyproject.toml`` that
names what to mutate).  A group keeps its results between runs: mutmut runs again only the
mutants of functions that changed, the survivors, and the new tests' stats; a change to a
group's test files list throws its results away.  mutmut
runs, for each mutant, only the tests that executed the mutated function in a first clean
run, stopping at the first failure.

mutmut does not mutate decorated functions (the trampoline it puts in front of each
function cannot stand between a decorator and its function), so the numba ``@njit``
kernels (``clock/hull.py``, ``timeline/match.py``'s ``_match``, ``io/capture/_kernels.py``)
are left out by the tool itself; so are ``@property`` bodies.

A surviving mutant is either killed by a test in ``tests/`` or listed, with the reason it
cannot change a result, in ``tests/mutation/equivalent.md`` (one ``- `name`: reason`` line
each); the kill rate below counts those out.

Usage::

    python tests/mutation/run_mutmut.py                 # every group, every mutant
    python tests/mutation/run_mutmut.py report clock    # some groups (clock: every clock-* group)
    python tests/mutation/run_mutmut.py --report-only   # the kill rates of the last run
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
BUILD = ROOT / "build" / "mutation"
EQUIVALENT = Path(__file__).with_name("equivalent.md")


@dataclass(frozen=True)
class Group:
    """Modules mutated together and the fast test files that check them."""

    modules: tuple[str, ...]  # paths under src/
    tests: tuple[str, ...]  # test files under tests/
    deselect: tuple[str, ...] = ()  # slow tests of those files (node ids under tests/) left out


# One group per module (or per pair of modules sharing their tests), named family-module: each
# has its own scratch directory, because mutmut throws away every result of a directory when its
# test selection changes.  The tests are the fast files that check that module's numbers.
GROUPS: dict[str, Group] = {
    "report": Group(
        ("hiltime/report/summary.py", "hiltime/report/data.py"),
        ("test_report_findings.py", "test_report_summary_values.py"),
    ),
    "clock-result": Group(("hiltime/clock/result.py",), ("test_clock_result_values.py",)),
    "clock-envelope": Group(("hiltime/clock/envelope.py",), ("test_clock_parts.py", "test_clock_fit.py"),
                            ("test_clock_fit.py::test_one_hour_is_fast",)),
    "clock-detect": Group(("hiltime/clock/detect.py",), ("test_clock_detect_values.py", "test_clock_fit.py"),
                          ("test_clock_fit.py::test_one_hour_is_fast",)),
    "clock-fit": Group(("hiltime/clock/fit.py",), ("test_clock_parts.py", "test_clock_fit.py"),
                       ("test_clock_fit.py::test_one_hour_is_fast",)),
    "timeline-layout": Group(("hiltime/timeline/layout.py",), ("test_timeline_values.py",)),
    "timeline-outliers": Group(("hiltime/timeline/outliers.py",), ("test_outliers.py", "test_timeline_values.py")),
    "timeline-match": Group(("hiltime/timeline/match.py",), ("test_timeline_match_values.py",)),
    "timeline-select": Group(("hiltime/timeline/select.py",), ("test_timeline_values.py", "test_layouts.py")),
    "timeline-rounds": Group(("hiltime/timeline/rounds.py",), ("test_timeline_reference.py", "test_analyze_timeline.py")),
    "timeline-stages": Group(("hiltime/timeline/stages.py",), ("test_timeline_reference.py", "test_analyze_timeline.py")),
    "fitting-diagnose": Group(("hiltime/fitting/diagnose.py",), ("test_ledger_values.py",)),
    "fitting-catalog": Group(("hiltime/fitting/catalog.py",), ("test_diagnose_words.py", "test_diagnose_params.py")),
    "capture-pcap": Group(("hiltime/io/capture/pcap.py",),
                          ("test_capture_pcap_header.py", "test_capture_formats.py", "test_capture_damage.py",
                           "test_capture_walk.py")),
    "capture-pcapng": Group(("hiltime/io/capture/pcapng.py",), ("test_capture_formats.py", "test_capture_damage.py")),
    "capture-decode": Group(("hiltime/io/capture/decode.py",),
                            ("test_capture_decode.py", "test_capture_formats.py", "test_capture_walk.py",
                             "test_capture_corpus.py"),
                            ("test_capture_corpus.py::test_after_2038_reads_as_wireshark",)),
}
#: A family name (``clock``) stands for every group of that family (``clock-*``).
FAMILIES = sorted({g.split("-")[0] for g in GROUPS})

#: Exit codes of mutmut's meta files -> what they mean here (see mutmut.stats).
KILLED = {1, 3, 36, -24, 24, 152, 255, -11, -9, -6}  # a failing test, a timeout, a crash (SEGV, KILL, ABRT)
SURVIVED = {0, 5, 33}  # every test passed, or no test ran the function


def _toml_list(items: list[str]) -> str:
    return "[" + ", ".join(json.dumps(i) for i in items) + "]"


def prepare(name: str, group: Group, only_tests: list[str] | None = None) -> Path:
    """The scratch directory of one group: the project's pyproject with a [tool.mutmut] table,
    ``src``, ``tests`` and ``captures`` linked in, ``shared`` (the tcpdump corpus) beside it."""
    work = BUILD / name
    (work / "mutants").mkdir(parents=True, exist_ok=True)
    text = (ROOT / "pyproject.toml").read_text()
    if "[tool.mutmut]" in text:
        raise SystemExit("pyproject.toml: has its own [tool.mutmut]; the groups are set in " + __file__)
    tests = [f"tests/{t}" for t in only_tests or group.tests if (ROOT / "tests" / t).exists()]
    deselect = [a for d in group.deselect for a in ("--deselect", f"tests/{d}")]
    text += (
        "\n[tool.mutmut]\n"
        'source_paths = ["src"]\n'
        f"only_mutate = {_toml_list(['src/' + m for m in group.modules])}\n"
        f"pytest_add_cli_args_test_selection = {_toml_list(tests)}\n"
        f"pytest_add_cli_args = {_toml_list(['-m', 'not slow and not rig', '-p', 'no:cacheprovider', *deselect])}\n"
        "use_git_change_detection = false\n"
    )
    (work / "pyproject.toml").write_text(text)
    links = {work / "src": ROOT / "src", work / "tests": ROOT / "tests",
             work / "mutants" / "captures": ROOT / "captures", work / "mutants" / "rigs": ROOT / "rigs"}
    # tests look for shared/corpus a few levels above themselves: beside the checkout (/work/main)
    # or a worktree's parent (/work/wt/NAME); without the link the corpus tests skip unseen
    shared = next((p / "shared" for p in ROOT.parents if (p / "shared" / "corpus").is_dir()), None)
    if shared is not None:
        links[work / "shared"] = shared
    for link, target in links.items():
        if not link.is_symlink():
            link.symlink_to(target)
    # mutmut maps each function to the tests that ran it once, in its first clean run, and later
    # only adds new tests: a function added to a module since has only those new tests (its
    # mutants "survive" tests that never ran it).  A changed module: the map is made again.
    digest = hashlib.sha256(b"".join((ROOT / "src" / m).read_bytes() for m in group.modules)).hexdigest()
    stamp, stats = work / "modules.sha256", work / "mutants" / "mutmut-stats.json"
    if stats.exists() and (not stamp.exists() or stamp.read_text() != digest):
        stats.unlink()
    stamp.write_text(digest)
    return work


def survivors(name: str, group: Group) -> list[str]:
    """Mutants of the last run of a group that survived (mutmut keeps a result once it has one;
    these are run again, against the tests as they are now)."""
    out: list[str] = []
    for mod in group.modules:
        meta = BUILD / name / "mutants" / "src" / (mod + ".meta")
        if meta.exists():
            codes = json.loads(meta.read_text())["exit_code_by_key"]
            out += sorted(k for k, c in codes.items() if c in SURVIVED)
    return out


def equivalent() -> dict[str, str]:
    """Mutant name -> why it is equivalent, from equivalent.md."""
    out: dict[str, str] = {}
    for line in EQUIVALENT.read_text().splitlines() if EQUIVALENT.exists() else []:
        if m := re.match(r"- `([^`]+)`: (.+)", line.strip()):
            out[m.group(1)] = m.group(2)
    return out


def results(name: str, group: Group) -> list[tuple[str, int, int, int, int, list[str]]]:
    """Per module: (module, killed, equivalent, checked, mutants, surviving mutant names)."""
    eq = equivalent()
    rows = []
    for mod in group.modules:
        meta = BUILD / name / "mutants" / "src" / (mod + ".meta")
        if not meta.exists():
            rows.append((mod, 0, 0, 0, 0, []))
            continue
        codes: dict[str, int | None] = json.loads(meta.read_text())["exit_code_by_key"]
        checked = {k: c for k, c in codes.items() if c is not None and c != 34}
        killed = sum(c in KILLED for c in checked.values())
        survivors = sorted(k for k, c in checked.items() if c in SURVIVED)
        n_eq = sum(s in eq for s in survivors)
        rows.append((mod, killed, n_eq, len(checked), len(codes), [s for s in survivors if s not in eq]))
    return rows


def report(names: list[str]) -> int:
    """Print the kill rate per module (killed / (checked - equivalent)); 1 if a survivor is
    neither killed nor listed.  ``checked`` < ``mutants``: only a subset was run (--mutants)."""
    open_survivors = 0
    print(f"{'module':40} {'killed':>7} {'equiv':>6} {'checked':>8} {'mutants':>8} {'rate':>7}")
    for name in names:
        for mod, killed, n_eq, checked, total, left in results(name, GROUPS[name]):
            rate = f"{100 * killed / (checked - n_eq):.1f}%" if checked > n_eq else "-"
            print(f"{mod:40} {killed:7d} {n_eq:6d} {checked:8d} {total:8d} {rate:>7}")
            for s in left:
                print(f"    survived: {s}")
            open_survivors += len(left)
    return 1 if open_survivors else 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("groups", nargs="*",
                    help=f"groups to run: {', '.join(GROUPS)}, or a family: {', '.join(FAMILIES)} (default: all)")
    ap.add_argument("--mutants", nargs="+", default=[],
                    help="only these mutant names or globs (e.g. 'hiltime.clock.fit.*')")
    ap.add_argument("--tests", nargs="+", default=None,
                    help="run only these of the group's test files (a quicker run; its kill rate is a lower bound; "
                         "it throws away the group's results of the full selection)")
    ap.add_argument("--report-only", action="store_true", help="print the last run's kill rates")
    ap.add_argument("--max-children", type=int, default=1, help="mutmut workers (default 1)")
    args = ap.parse_args(argv)
    names = [g for n in args.groups or GROUPS for g in GROUPS if g == n or g.startswith(n + "-")]
    if unknown := [n for n in args.groups if not any(g == n or g.startswith(n + "-") for g in GROUPS)]:
        ap.error(f"unknown group(s) {', '.join(unknown)}; the groups are {', '.join(GROUPS)} "
                 f"(or a family: {', '.join(FAMILIES)})")
    names = list(dict.fromkeys(names))
    if not args.report_only:
        mutmut = Path(sys.executable).with_name("mutmut")
        for name in names:
            work = prepare(name, GROUPS[name], args.tests)
            print(f"== mutation group {name}: {', '.join(GROUPS[name].modules)}", flush=True)
            env = dict(os.environ, HILTIME_REQUIRE_TOOLS="0")
            run = [str(mutmut), "run", "--max-children", str(args.max_children)]
            again = [] if args.mutants else survivors(name, GROUPS[name])
            for names_ in ([*args.mutants],) + ((again,) if again else ()):
                rc = subprocess.call([*run, *names_], cwd=work, env=env)
                if rc != 0:  # mutmut's own failure (the clean run failed ...)
                    print(f"mutmut failed in {work} (exit {rc})", file=sys.stderr)
                    return rc
    return report(names)


if __name__ == "__main__":
    sys.exit(main())
