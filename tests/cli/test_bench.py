"""`pifuzz bench` runs end to end and writes the JSON it documents (no timing asserts:
the machine is shared, so only the structure and the signs of the numbers are checked)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import typer
from typer.testing import CliRunner

from pifuzz_dsl.cli import bench_commands
from pifuzz_dsl.engine.bench import BENCH_ORACLES


def _app() -> typer.Typer:
    app = typer.Typer()
    bench_commands.register(app)
    app.command("noop")(lambda: None)  # two commands, so `bench` is a sub-command
    return app


def test_tiny_bench_writes_positive_ratios(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    done = CliRunner().invoke(_app(), ["bench", "--tiny", "--out", str(out)])
    assert done.exit_code == 0, done.output
    data = json.loads(out.read_text())
    assert data["preset"] == "tiny"
    ratios = data["ratios"]
    expected = {f"highway.{o}.batched_over_plain" for o in BENCH_ORACLES} | {
        "fuzzer.kdtree_over_scan",
        "fuzzer.div0.kdtree_over_scan",
        "fuzzer.div0_over_spec_thresh",
        "executor.highway.process2_over_serial",
        "executor.highway.process2_over_serial_warm",
        "box2d.lunar_lander.mmbug.new_over_all_runs",
        "box2d.lunar_lander.mmbug.new_over_full_replay",
        "box2d.lunar_lander.mmbug.batched_over_plain",
        "fuzzer.per_state_1500_over_1k",
        "store.group_commit_over_fsync_each",
        "store.records_gap0ms.group_commit_over_fsync_each",
    }
    assert expected <= set(ratios)
    for name, value in ratios.items():
        assert isinstance(value, float) and math.isfinite(value) and value > 0, name
    highway = data["raw"]["oracles"]["highway"]
    for oracle in BENCH_ORACLES:
        entry = highway["oracles"][oracle]
        assert entry["verdicts_agree"]
        # one at a time, a candidate refuted by its first runs skips the rest (early
        # stopping), while Highway's batch runs whole chunks: never fewer batched
        assert entry["batched_rollouts"] >= entry["plain_rollouts"]
    assert highway["overrides"] == {"oracle_budget": 10, "phi_seeds": 3}
    box2d = data["raw"]["box2d"]["lunar_lander"]["oracles"]["mmbug"]
    assert all(box2d[p]["same_findings_as_new"] for p in ("all_runs", "full_replay", "plain"))
    assert box2d["all_runs"]["rollouts"] >= box2d["new"]["rollouts"] > 0
    fuzzer = data["raw"]["fuzzer"]["runs"]
    assert fuzzer["div0.kdtree"]["same_pool_as_scan"]
    pool = data["raw"]["pool"]
    assert pool["pool_size"] >= 1500 and set(pool["windows"]) == {"1k", "1500"}
    assert pool["heap_bytes_per_state"] > 0 and pool["rss_mb"]["1k"] > 0
    executors = data["raw"]["executors"]["highway"]
    assert set(executors["runs"]) == {"serial", "process"}
    assert all(run["same_bugs_as_serial"] for run in executors["runs"].values())
    store = data["raw"]["store"]
    assert store["same_records"]  # group commit writes what fsync-each writes
    assert store["group_commit_fsyncs"] <= store["fsync_each_fsyncs"]
    machine = data["machine"]
    assert machine["cpu_count"] >= 1 and machine["python"] and machine["torch"]
    assert data["memory"]["peak_rss_mb"] > 0
