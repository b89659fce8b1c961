"""No function-local import of a hiltime module hides an import circle: every one outside the
CLI's lazy imports is listed here with its reason, and a new one fails this test.

A function-local import is allowed only to keep something heavy (numba kernels, Dask, pandas,
the quadcopter, the report) out of a run that does not need it, or — as a documented debt — where
a circle remains.  Move the import to the top of the module instead; if that makes a circle, the
modules are in the wrong layers (fitting/ was split into pieces -> basics -> catalog -> diagnose
-> fit for this).  The module-level imports form no circle either (the last test)."""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "hiltime"

#: Modules whose lazy imports keep the command line fast (`hiltime --help` <= 0.3 s).
CLI = ("cli.py", "__init__.py", "commands/")

#: module -> (why its function-local imports are there, the hiltime modules it may import so)
ALLOWED: dict[str, tuple[str, frozenset[str]]] = {
    "analysis.py": ("`analyze --json` of a long capture loads neither the report nor the readers until used, and "
                    "a raw-payload rig not the MAVLink/VILLAS selection (issue 11 §5)",
                    frozenset({"hiltime.clock", "hiltime.io.capture", "hiltime.io.scope", "hiltime.report.assemble",
                               "hiltime.report.html", "hiltime.timeline.protocol"})),
    "pipeline.py": ("each later stage (fit, validation, control prediction) loads scipy, SimPy or the quadcopter "
                    "only when it runs", frozenset({"hiltime.fitting", "hiltime.fitting.basics", "hiltime.fitting.diagnose", "hiltime.fitting.observe",
                                                    "hiltime.fitting.validate", "hiltime.fitting.whatif", "hiltime.model", "hiltime.model.effects",
                                                    "hiltime.quad.predict", "hiltime.quad.sil"})),
    "io/capture/__init__.py": ("the optional backends (scapy, pyshark) load only when asked for",
                               frozenset({"hiltime.io.capture.backends"})),
    "io/capture/decode.py": ("numba kernels compile on first use", frozenset({"hiltime.io.capture._kernels"})),
    "io/capture/pcap.py": ("numba kernels compile on first use", frozenset({"hiltime.io.capture._kernels"})),
    "io/capture/pcapng.py": ("numba kernels compile on first use", frozenset({"hiltime.io.capture._kernels"})),
    "io/mavlink.py": ("numba kernel compiles on first use", frozenset({"hiltime.io._mavlink_kernel"})),
    "campaign/batch.py": ("matplotlib loads only when a campaign report is drawn; the campaign report draws a "
                          "Campaign (circle batch <-> report by type only)", frozenset({"hiltime.campaign.report"})),
    "campaign/sweep.py": ("matplotlib and the model fit load only when a sweep runs; the sweep report draws a Sweep",
                          frozenset({"hiltime.campaign.report", "hiltime.campaign._files",
                                     "hiltime.fitting.fit", "hiltime.fitting.pieces", "hiltime.fitting.whatif",
                                     "hiltime.simulation"})),
    "campaign/cluster.py": ("runs on a Dask worker: imports what the worker has", frozenset({"hiltime", "hiltime.errors"})),
    "campaign/runs.py": ("a worker loads the public API (the analyzer, the fitting) only for the runs it is given",
                         frozenset({"hiltime"})),
    "fitting/whatif.py": ("the quadcopter's SIL curves load only for --trajectory",
                          frozenset({"hiltime.quad.params", "hiltime.quad.predict", "hiltime.quad.reference",
                                     "hiltime.quad.sil"})),
    "rigrun/behave.py": ("the quadcopter loads only in the endpoint that simulates it (endpoints start fast)",
                         frozenset({"hiltime.quad"})),
    "rigrun/outputs.py": ("the quadcopter loads only when a run wrote a trajectory", frozenset({"hiltime.quad"})),
    "synth/run.py": ("the model (numba) loads only when a pair is simulated", frozenset({"hiltime.model"})),
}


def _module(path: Path) -> str:
    parts = list(path.relative_to(SRC.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _targets(node: ast.Import | ast.ImportFrom, module: str, is_pkg: bool) -> set[str]:
    if isinstance(node, ast.Import):
        return {a.name for a in node.names if a.name.split(".")[0] == "hiltime"}
    if node.level == 0:
        return {node.module} if node.module and node.module.split(".")[0] == "hiltime" else set()
    pkg = module.split(".") if is_pkg else module.split(".")[:-1]
    base = ".".join(pkg[: len(pkg) - (node.level - 1)] + ([node.module] if node.module else []))
    out = set()
    for a in node.names:  # "from . import backends" imports the module hiltime.io.capture.backends
        sub = SRC.parent / Path(*f"{base}.{a.name}".split("."))
        out.add(f"{base}.{a.name}" if sub.with_suffix(".py").exists() or sub.is_dir() else base)
    return out


def local_imports() -> dict[str, set[str]]:
    """Source file (relative to src/hiltime) -> the hiltime modules it imports inside a function."""
    found: dict[str, set[str]] = {}
    for path in sorted(SRC.rglob("*.py")):
        rel = path.relative_to(SRC).as_posix()
        module, is_pkg = _module(path), path.name == "__init__.py"
        for fn in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                for node in ast.walk(fn):
                    if isinstance(node, (ast.Import, ast.ImportFrom)):
                        found.setdefault(rel, set()).update(_targets(node, module, is_pkg))
    return {k: v for k, v in found.items() if v}


def test_no_function_local_import_outside_the_allow_list() -> None:
    bad = []
    for rel, targets in local_imports().items():
        if rel in CLI or rel.startswith(CLI[2]):
            continue
        allowed = ALLOWED.get(rel, ("", frozenset()))[1]
        bad += [f"{rel}: imports {t} inside a function" for t in sorted(targets - allowed)]
    assert bad == [], "move these imports to the top of the module (or document why not in ALLOWED)"


def test_the_allow_list_has_no_stale_entry() -> None:
    found = local_imports()
    stale = [f"{rel}: {t}" for rel, (_, targets) in ALLOWED.items() for t in sorted(targets - found.get(rel, set()))]
    assert stale == []


def test_the_scan_sees_a_hidden_import(tmp_path: Path) -> None:
    """The scanner finds a function-local relative import (it is the check above that can fail)."""
    src = "def f():\n    from .fit import x\n    import hiltime.units\n    return x\n"
    tree = ast.parse(src)
    fn = tree.body[0]
    assert isinstance(fn, ast.FunctionDef)
    got: set[str] = set()
    for node in ast.walk(fn):
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            got |= _targets(node, "hiltime.fitting.diagnose", False)
    assert got == {"hiltime.fitting.fit", "hiltime.units"}


def _top_level_graph() -> dict[str, set[str]]:
    """Module -> the hiltime modules it imports at module level (``if TYPE_CHECKING:`` left out)."""
    graph: dict[str, set[str]] = {}
    for path in sorted(SRC.rglob("*.py")):
        module, is_pkg = _module(path), path.name == "__init__.py"
        deps: set[str] = set()
        for node in ast.parse(path.read_text(encoding="utf-8")).body:
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                deps |= _targets(node, module, is_pkg)
            elif isinstance(node, ast.Try):  # optional dependencies
                for sub in node.body:
                    if isinstance(sub, (ast.Import, ast.ImportFrom)):
                        deps |= _targets(sub, module, is_pkg)
        # importing a.b.c runs a and a.b first
        # (a module's own packages are imported before it, not by it: left out)
        own = {".".join(module.split(".")[:i]) for i in range(1, module.count(".") + 2)}
        graph[module] = {".".join(d.split(".")[:i]) for d in deps for i in range(2, d.count(".") + 2)} - own
    return graph


def test_no_import_circle_at_module_level() -> None:
    """The module-level imports form no circle (a package's ``__init__`` re-exporting its
    submodules is no circle: a submodule does not import its package, Python does)."""
    graph = _top_level_graph()
    circles = []
    for start in graph:
        stack, seen = [(start, (start,))], set()
        while stack:
            mod, path = stack.pop()
            for dep in graph.get(mod, ()):
                if dep == start:
                    circles.append(" -> ".join((*path, dep)))
                elif dep not in seen and dep in graph:
                    seen.add(dep)
                    stack.append((dep, (*path, dep)))
    assert circles == []
