"""``hiltime --help`` stays fast: building the parser imports no heavy library."""

from __future__ import annotations

import subprocess
import sys

HEAVY = ("pandas", "numba", "scipy", "matplotlib", "pyarrow", "simpy", "control", "dask", "distributed")


def test_building_the_parser_imports_no_heavy_library() -> None:
    code = ("import sys; from hiltime.cli import build_parser; build_parser(); "
            f"print(','.join(m for m in {HEAVY!r} if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.strip() == "", f"imported at parser build: {r.stdout.strip()}"


def test_capinfo_backends_spelled_as_the_readers() -> None:
    from hiltime.commands.capinfo import BACKENDS as listed
    from hiltime.io.capture import BACKENDS

    assert tuple(listed) == tuple(BACKENDS)
