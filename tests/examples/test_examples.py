"""The example domains in examples/: each spec lints strictly, its adapter keeps the
adapter contract, and a short campaign is deterministic (in-process and with two worker
processes) and finds what the example's README says it finds at that size."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from pifuzz_dsl.cli.main import app

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"
NAMES = ["frozen_lake", "cliff_walking"]
SHORT = ["--pool-size", "20", "--seed", "0", "--oracle", "mmseedbugbasic", "--quiet"]
"""The short campaign each README reports on."""
CLAIM = re.compile(r"`pifuzz fuzz [^`]*--pool-size 20 --seed 0 --oracle mmseedbugbasic`.{0,200}?"
                   r"(\d+) unique MMSeedBugBasic bugs?")

runner = CliRunner()


def _records(folder: Path) -> list[dict]:
    """The campaign's bug records without what depends on the machine's speed."""
    records = []
    for line in (folder / "bugs.jsonl").read_text().splitlines():
        record = json.loads(line)
        record.pop("elapsed_s", None)
        records.append(record)
    return records


def _claimed(name: str) -> int:
    text = (EXAMPLES / name / "README.md").read_text()
    match = CLAIM.search(text.replace("\n", " "))
    assert match, f"examples/{name}/README.md does not state the short campaign's result"
    return int(match.group(1))


@pytest.mark.parametrize("name", NAMES)
def test_spec_lints_strict(name: str) -> None:
    result = runner.invoke(app, ["lint", "--strict", str(EXAMPLES / name / f"{name}.relax")])
    assert result.exit_code == 0, result.output


@pytest.mark.parametrize("name", NAMES)
def test_adapter_keeps_the_contract(name: str) -> None:
    result = runner.invoke(app, ["check-adapter", "--quick",
                                 str(EXAMPLES / name / f"{name}.relax")])
    assert result.exit_code == 0, result.output
    assert " 0 failed" in result.output


@pytest.mark.parametrize("name", NAMES)
def test_adapter_is_short(name: str) -> None:
    """Issue 14: an example adapter wraps the real env in at most 60 lines of code
    (docstrings, comments and blank lines not counted)."""
    import ast

    source = (EXAMPLES / name / "adapter.py").read_text()
    docstrings = set()
    for node in ast.walk(ast.parse(source)):
        body = getattr(node, "body", None)
        first = body[0] if isinstance(body, list) and body else None
        if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) \
                and isinstance(first.value.value, str):
            docstrings |= set(range(first.lineno, (first.end_lineno or first.lineno) + 1))
    lines = source.splitlines()
    code = [i for i, line in enumerate(lines, 1)
            if line.strip() and not line.strip().startswith("#") and i not in docstrings]
    assert len(code) <= 60


@pytest.mark.parametrize("name", NAMES)
def test_short_campaign_is_deterministic_and_finds_what_the_readme_says(
    tmp_path: Path, name: str
) -> None:
    spec = str(EXAMPLES / name / f"{name}.relax")
    serial, workers = tmp_path / "serial", tmp_path / "workers"
    first = runner.invoke(app, ["fuzz", spec, "--out", str(serial), *SHORT])
    assert first.exit_code == 0, first.output
    second = runner.invoke(app, ["fuzz", spec, "--out", str(workers), "--workers", "2", *SHORT])
    assert second.exit_code == 0, second.output
    records = _records(serial)
    assert records == _records(workers)
    unique = [r for r in records if r["oracle"] == "mmseedbugbasic" and r["unique"]]
    assert len(unique) == _claimed(name)
    assert unique, "the example's campaign finds no MMSeedBugBasic bug"
    replay = runner.invoke(app, ["replay", str(serial), "--all"])
    assert replay.exit_code == 0, replay.output
    assert f"{len(records)} of {len(records)} bug records reproduced" in replay.output
