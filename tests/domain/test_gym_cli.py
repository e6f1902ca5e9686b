"""A user's view of the generic adapter: the FrozenLake fixture domain (spec, 35-line
adapter and policy beside it, no PYTHONPATH) lints strictly, compiles, fuzzes for a few
seconds and every bug it records replays."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from pifuzz_dsl.cli.main import app

SPEC = Path(__file__).resolve().parents[1] / "fixtures" / "domains" / "frozen_lake" / \
    "frozen_lake.relax"
runner = CliRunner()


def test_lint_compile_fuzz_replay(tmp_path: Path) -> None:
    r = runner.invoke(app, ["lint", "--strict", str(SPEC)])
    assert r.exit_code == 0, r.output
    ir = tmp_path / "frozen_lake.json"
    r = runner.invoke(app, ["compile", str(SPEC), "-o", str(ir)])
    assert r.exit_code == 0, r.output
    out = tmp_path / "run"
    r = runner.invoke(app, ["fuzz", str(ir), "--out", str(out), "--time-limit", "20",
                            "--seed", "1"])
    assert r.exit_code == 0, r.output
    pool = [json.loads(line) for line in (out / "pool.jsonl").read_text().splitlines()]
    assert pool and all(rec["state"]["reset_seed"] >= 0 for rec in pool)
    r = runner.invoke(app, ["replay", str(out), "--all"])
    assert r.exit_code == 0, r.output
    assert "failed" in r.output and " 0 failed" in r.output
