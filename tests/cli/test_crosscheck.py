"""`pifuzz crosscheck` through the CLI: the JSON's keys and numbers, the report, and a bad
--pool as one `error:` line with exit status 2."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from pifuzz_dsl.cli.main import app

ROOT = Path(__file__).resolve().parents[2]
POOL = ROOT / "tests" / "fixtures" / "crosscheck" / "campaign"
KEYS = {"n", "agreement", "confusion", "crash_step", "per_kind", "disagreements",
        "consistency", "transcription", "runs", "disagreement_classes"}


@pytest.fixture(scope="module")
def result(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    out = tmp_path_factory.mktemp("crosscheck") / "out"
    res = CliRunner().invoke(app, ["crosscheck", "--n", "8", "--seed", "3", "--pool", str(POOL),
                                   "--out", str(out), "--figures", "2"])
    return out, res


def test_crosscheck_writes_json_and_report(result: tuple[Path, object]) -> None:
    out, res = result
    assert res.exit_code == 0, res.output
    data = json.loads((out / "crosscheck.json").read_text())
    assert KEYS <= set(data)
    assert data["n"] == 8 and data["runs"] == 8 * 4
    assert set(data["per_kind"]) == {"keep", "speed_up", "weave", "policy"}
    assert "4 init, 4 pool" == data["sources"]
    matrix = data["confusion"]["matrix"]
    total = sum(sum(row.values()) for row in matrix.values())
    diagonal = sum(matrix[o][o] for o in matrix)
    assert total == data["runs"]
    assert 0.0 <= data["agreement"] <= 1.0
    assert data["agreement"] == pytest.approx(diagonal / total)
    assert len(data["disagreements"]) == total - diagonal
    for d in data["disagreements"]:
        assert {"state", "seed", "actions", "own", "highway_env", "class"} <= set(d)
    cons = data["consistency"]
    assert cons["violation_counts"]["own"] == 0
    assert set(cons["violations"]) == {"own", "highway_env"}
    report = (out / "crosscheck.md").read_text()
    assert "Confusion matrix" in report and "consistency" in report
    assert (out / "crosscheck.png").stat().st_size > 1000


@pytest.mark.parametrize("kind", ["missing", "not a campaign", "other domain"])
def test_bad_pool_is_one_error_line(tmp_path: Path, kind: str) -> None:
    pool = tmp_path / "pool"
    if kind == "not a campaign":
        pool.mkdir()
    elif kind == "other domain":
        pool.mkdir()
        (pool / "campaign.json").write_text(json.dumps({"spec": {"domain": "lunar_lander"}}))
        (pool / "pool.jsonl").write_text((POOL / "pool.jsonl").read_text())
    res = CliRunner().invoke(app, ["crosscheck", "--n", "2", "--pool", str(pool),
                                   "--out", str(tmp_path / "out")])
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output
    lines = [line for line in res.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), res.output
    assert "--pool" in lines[0]
    assert not (tmp_path / "out").exists()
