"""Every per-round column a writer emits is in hiltime.schema, and every schema column is emitted:
the analyzer's timeline, --rounds-out (Parquet with field metadata, CSV), the JSON summary, the
report's tables and the model's result; the README's table is generated from the schema; the
unknown value agrees across the layers (-1, pd.NA, NaN, null) on one real analysis."""

from __future__ import annotations

import ast
import json
import math
from pathlib import Path
from typing import Any, get_args

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from hiltime import schema
from hiltime.analysis import Analysis, analyze
from hiltime.cli import main
from hiltime.errors import AnalysisError
from hiltime.model import ClockModel, ModelConfig, run_oracle, simulate
from hiltime.report import data as report_data_mod
from hiltime.report import explorer, summary
from hiltime.report.assemble import report_data
from hiltime.timeline.write import write_rounds

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "hiltime"


@pytest.fixture(scope="module")
def analysis(tmp_path_factory: pytest.TempPathFactory) -> Analysis:
    d = tmp_path_factory.mktemp("schema")
    assert main(["simulate", str(ROOT / "rigs/loopback.toml"), "--rounds", "1500", "--drift-ppm", "80",
                 "--seed", "7", "--loss", "0.02", "--out", str(d), "--quiet"]) == 0
    return analyze(d / "plant.pcap", d / "controller.pcap", d / "rig.toml")


def test_timeline_and_frame_columns_are_the_schema(analysis: Analysis) -> None:
    assert tuple(analysis.timeline.cols) == schema.MEASURED_COLUMNS
    df = analysis.to_pandas()
    assert tuple(df.columns) == schema.MEASURED_COLUMNS
    assert tuple(analysis.rounds.columns) == schema.MEASURED_COLUMNS  # the public API's table
    for name in df.columns:
        col = schema.COLUMNS[name]
        if col.dtype == "int64" and name != "round":
            assert str(df[name].dtype) == "Int64", name
        elif col.dtype == "bool":
            assert df[name].dtype == bool, name
    assert set(df["fate"].cat.categories) == set(schema.FATES)
    assert set(df["fate"].astype(str)) <= set(schema.FATES)
    assert df["fate"].astype(str).isin(["applied", "lost_fwd"]).any()  # the simulated loss shows


def test_unknown_is_one_value_per_layer(analysis: Analysis) -> None:
    cols, df, data = analysis.timeline.cols, analysis.to_pandas(), report_data(analysis)
    some_unknown = False
    for name in schema.NS_COLUMNS:
        arr_unknown = cols[name] == schema.UNKNOWN_INT
        assert not (cols[name] < schema.UNKNOWN_INT).any(), name  # no second spelling in the arrays
        assert np.array_equal(arr_unknown, df[name].isna().to_numpy()), name
        assert np.array_equal(arr_unknown, np.isnan(data.ns(name))), name  # type: ignore[arg-type]
        known = df[name].dropna().to_numpy(np.int64)
        assert np.array_equal(known, cols[name][~arr_unknown]), name
        some_unknown |= bool(arr_unknown.any())
    assert some_unknown  # the lost datagrams leave unknowns: the comparison above can fail
    s = analysis.summary
    for path, (column, _) in schema.SUMMARY_STATS.items():
        node: Any = s
        for key in path:
            node = node[key]
        all_unknown = bool((cols[column] == schema.UNKNOWN_INT).all())
        assert all(v is None for v in node.values()) == all_unknown, path


def test_rounds_out_parquet_carries_the_schema(analysis: Analysis, tmp_path: Path) -> None:
    p = analysis.write_rounds(tmp_path / "r.parquet")
    sch = pq.read_schema(p)
    assert tuple(sch.names) == schema.MEASURED_COLUMNS
    for field in sch:
        meta = {k.decode(): v.decode() for k, v in (field.metadata or {}).items()}
        assert meta == schema.COLUMNS[field.name].metadata(), field.name
    back = pd.read_parquet(p)
    df = analysis.to_pandas()
    for name in schema.NS_COLUMNS:
        assert np.array_equal(back[name].isna().to_numpy(), df[name].isna().to_numpy()), name
        assert (back[name].dropna().to_numpy(np.int64) == df[name].dropna().to_numpy(np.int64)).all(), name
    csv = analysis.write_rounds(tmp_path / "r.csv")
    assert tuple(pd.read_csv(csv, nrows=1).columns) == schema.MEASURED_COLUMNS


def test_a_column_outside_the_schema_is_refused(tmp_path: Path) -> None:
    with pytest.raises(AnalysisError, match="not in hiltime.schema"):
        write_rounds(pd.DataFrame({"round": [1], "latency": [2]}), tmp_path / "x.parquet")
    assert not (tmp_path / "x.parquet").exists()


def test_json_summary_statistics_are_the_schema(analysis: Analysis, tmp_path: Path) -> None:
    s = json.loads(analysis.write_json(tmp_path / "s.json").read_text())
    stat_paths: set[tuple[str, ...]] = set()

    def walk(node: Any, path: tuple[str, ...]) -> None:
        if isinstance(node, dict):
            if node and set(node) <= {"min", "median", "mean", "p99", "max"}:
                stat_paths.add(path)
            else:
                for k, v in node.items():
                    walk(v, (*path, k))

    walk(s, ())
    stat_paths.discard(("exec_s",))  # per controller step (the scope's pulses), not per round: T_e
    assert stat_paths == set(schema.SUMMARY_STATS)
    for path, (column, which) in schema.SUMMARY_STATS.items():
        node: Any = s
        for key in path:
            node = node[key]
        assert tuple(node) == which
        known = analysis.timeline.cols[column][analysis.timeline.cols[column] != -1]
        if known.size and "median" in which:
            assert math.isclose(node["median"], float(np.median(known)) / 1e9, rel_tol=1e-9, abs_tol=1e-12)
    assert set(s["fates"]) <= set(schema.FATES)
    assert sum(s["fates"].values()) == s["rounds"]


def test_report_tables_take_their_columns_from_the_schema() -> None:
    assert set(report_data_mod.REQUIRED_COLUMNS) <= set(schema.MEASURED_COLUMNS)
    assert set(get_args(report_data_mod.NsColumn)) == set(schema.NS_COLUMNS)
    assert report_data_mod.FATES is schema.FATES
    assert set(explorer.SERIES) <= set(schema.NS_COLUMNS)
    assert set(explorer.EVENT_FATES) <= set(schema.FATES)
    stats_by_key = {path[-1] if len(path) > 1 else path[0]: col for path, (col, _) in schema.SUMMARY_STATS.items()}
    for key, (_, symbol) in {**summary._TIME_GROUPS, **summary._QUEUES}.items():
        assert symbol == stats_by_key.get(key, "T_e"), key  # exec_s: the scope's T_e


def test_model_result_columns_are_the_schema() -> None:
    cfg = ModelConfig(5_000_000, 5_000_000, plant_buffer=2, controller_buffer=1, clock=ClockModel(drift_ppm=-300.0))
    res = simulate(cfg, n_rounds=600, seed=3)
    assert tuple(res.rounds) == schema.MODEL_COLUMNS
    assert tuple(res.to_pandas().columns) == schema.MODEL_COLUMNS
    assert tuple(run_oracle(res.trace, cfg).rounds) == schema.MODEL_COLUMNS


def test_readme_table_is_generated_from_the_schema() -> None:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert schema.markdown_table("measured") in text
    assert schema.update_readme(text) == text, "regenerate: python -m hiltime.schema README.md"


def test_fates_and_columns_are_defined_only_in_the_schema() -> None:
    """No other module spells out a FATES tuple or a list of the round columns."""
    offenders = []
    for path in SRC.rglob("*.py"):
        if path.name == "schema.py":
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) else []
            value = getattr(node, "value", None)
            for t in targets:
                if isinstance(t, ast.Name) and t.id.endswith("FATES") and isinstance(value, (ast.Tuple, ast.List)):
                    if len(value.elts) > 5:
                        offenders.append(f"{path.relative_to(SRC)}: {t.id}")
                if (isinstance(t, ast.Name) and t.id in ("ROUND_COLUMNS", "NS_COLUMNS", "FLAG_COLUMNS")
                        and isinstance(value, (ast.Tuple, ast.List))):
                    offenders.append(f"{path.relative_to(SRC)}: {t.id}")
    assert offenders == []


def test_the_schema_is_a_leaf() -> None:
    """hiltime.schema imports the standard library only: any layer may take its names from it."""
    tree = ast.parse((SRC / "schema.py").read_text(encoding="utf-8"))
    imported = {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    imported |= {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert not any(isinstance(n, ast.ImportFrom) and n.level for n in ast.walk(tree))  # nothing of hiltime
    assert imported <= {"__future__", "dataclasses", "typing", "sys", "pathlib"}
