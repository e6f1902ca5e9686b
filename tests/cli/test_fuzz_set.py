"""`pifuzz fuzz --set`: the campaign runs with the replaced settings, records them in its
IR copy (so --resume keeps them), and a bad pair stops before any folder is written."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from pifuzz_dsl.cli.main import app

ROOT = Path(__file__).resolve().parents[2]
SPEC = ROOT / "specs" / "highway.relax"
DQN = ROOT / "tests" / "fixtures" / "policies" / "highway_dqn_50k.zip"


def _fuzz(*args: str) -> object:
    return CliRunner().invoke(app, ["fuzz", *args], catch_exceptions=False)


def test_overrides_reach_the_ir_copy_and_survive_resume(tmp_path: Path) -> None:
    out = tmp_path / "run"
    result = _fuzz(str(SPEC), "--out", str(out), "--policy", str(DQN), "--pool-size", "4",
                   "--oracle", "failureseedbug", "--seed", "2", "-q", "--no-preflight",
                   "--set", "pol_prob=0", "--set", "div_thresh=0", "--set", "walk_length=2")
    assert result.exit_code == 0, result.output
    settings = json.loads((out / "spec.ir.json").read_text())["settings"]
    assert (settings["pol_prob"], settings["div_thresh"], settings["walk_length"]) == (0.0, 0.0, 2)
    resumed = _fuzz("--resume", str(out), "--pool-size", "6", "-q", "--no-preflight")
    assert resumed.exit_code == 0, resumed.output
    assert json.loads((out / "spec.ir.json").read_text())["settings"] == settings
    pool = [json.loads(line) for line in (out / "pool.jsonl").read_text().splitlines()]
    assert len(pool) == 6
    refused = _fuzz("--resume", str(out), "--set", "pol_prob=0.5")
    assert refused.exit_code == 2
    assert "keeps the settings" in refused.output


def test_a_bad_override_is_one_error_and_no_folder(tmp_path: Path) -> None:
    for pair, message in (("pol_prob=1.5", "out of range"), ("budget=3", "unknown setting"),
                          ("walk_length", "NAME=VALUE")):
        out = tmp_path / pair.replace("=", "_")
        result = _fuzz(str(SPEC), "--out", str(out), "--policy", str(DQN), "--set", pair)
        assert result.exit_code == 2
        assert message in result.output and "Traceback" not in result.output
        assert not out.exists()
