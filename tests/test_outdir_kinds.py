"""A file (or a FIFO) where an output directory must be is named as what it is (issue 9 §4),
not reported as "directory is not writable"."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from hiltime.cli import main

ROOT = Path(__file__).resolve().parents[1]


def _err(capsys: pytest.CaptureFixture[str]) -> str:
    return capsys.readouterr().err.strip()


def test_file_as_the_parent_of_an_output_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "notes").write_text("x")
    out = tmp_path / "notes" / "summary.json"
    assert main(["analyze", str(ROOT / "captures/sim-slow"), "--no-validate", "--quiet", "--json", str(out)]) == 2
    msg = _err(capsys)
    assert f"{tmp_path / 'notes'}: is a regular file, not a directory (needed as a directory for {out})" in msg
    assert "not writable" not in msg
    assert (tmp_path / "notes").read_text() == "x"


def test_file_as_an_output_directory_and_its_parent(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "f").write_text("x")
    rig = str(ROOT / "rigs/loopback.toml")
    assert main(["simulate", rig, "--rounds", "50", "--out", str(tmp_path / "f"), "--quiet"]) == 2
    assert _err(capsys).endswith(f"{tmp_path / 'f'}: is a regular file, not a directory")
    assert main(["simulate", rig, "--rounds", "50", "--out", str(tmp_path / "f" / "a" / "b"), "--quiet"]) == 2
    assert "f: is a regular file, not a directory (needed as a directory for" in _err(capsys)


def test_fifo_as_an_output_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    os.mkfifo(tmp_path / "p")
    out = tmp_path / "p" / "r.json"
    assert main(["analyze", str(ROOT / "captures/sim-slow"), "--no-validate", "--quiet", "--json", str(out)]) == 2
    assert "p: is a FIFO (named pipe), not a directory" in _err(capsys)
