"""Composed witnesses (``compose k``): the record keeps the whole chain, old records
without one still load, and replay verifies a chain by recomputing the stream and by
re-applying the recorded steps one by one."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from pifuzz_dsl.engine.records import BugRecord, ChainStep, WitnessRecord
from pifuzz_dsl.engine.store import BUGS_FILE

ROOT = Path(__file__).resolve().parents[2]
SPEC = ROOT / "specs" / "highway.relax"  # compose 3, candidates distinct
WEAK_DQN = ROOT / "tests" / "fixtures" / "policies" / "highway_dqn_50k.zip"
V1 = ROOT / "tests" / "fixtures" / "campaigns" / "v1"

CHAIN = [
    {"operation": "add_car_ahead", "params": {"lane": 1, "gap": 12}, "picked": {}},
    {"operation": "add_car_behind", "params": {"lane": 1, "gap": 3}, "picked": {}},
]


def witness(**extra: object) -> dict:
    return {"role": "unrelaxed", "operation": "add_car_ahead", "direction": "unrelax",
            "params": {"lane": 1, "gap": 12}, "picked": {}, "state": {"any": "state"},
            **extra}


def test_a_chain_witness_round_trips() -> None:
    w = WitnessRecord.model_validate(witness(chain=CHAIN))
    assert [s.operation for s in w.steps()] == ["add_car_ahead", "add_car_behind"]
    again = WitnessRecord.model_validate(json.loads(w.model_dump_json()))
    assert again == w
    assert again.chain is not None and again.chain[1].params == {"lane": 1, "gap": 3}


def test_a_witness_without_chain_is_one_operation() -> None:
    w = WitnessRecord.model_validate(witness())
    assert w.chain is None
    assert w.steps() == [ChainStep(operation="add_car_ahead", params={"lane": 1, "gap": 12},
                                   picked={})]


@pytest.mark.parametrize("folder", sorted(p for p in V1.iterdir() if p.is_dir()),
                         ids=lambda p: p.name)
def test_version_1_witnesses_still_load_as_one_operation(folder: Path) -> None:
    for line in (folder / BUGS_FILE).read_text().splitlines():
        rec = BugRecord.model_validate(json.loads(line))
        if rec.witness is not None:
            assert rec.witness.chain is None and len(rec.witness.steps()) == 1


def test_a_malformed_chain_step_is_refused() -> None:
    with pytest.raises(ValueError):
        WitnessRecord.model_validate(witness(chain=[{"operation": "x", "params": {}}]))


@pytest.fixture(scope="module")
def composed_campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A budget below the ~150 single operations of a state: chains are sampled at once."""
    out = tmp_path_factory.mktemp("composed") / "c"
    done = subprocess.run(
        [sys.executable, "-m", "pifuzz_dsl.cli.main", "fuzz", str(SPEC), "--policy",
         str(WEAK_DQN), "--pool-size", "12", "--seed", "4", "--oracle",
         "mmseedbugbasic,mmbug", "--set", "oracle_budget=40", "--quiet", "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return out


def chained(root: Path) -> list[dict]:
    bugs = [json.loads(line) for line in (root / BUGS_FILE).read_text().splitlines()]
    return [b for b in bugs if b.get("witness") and b["witness"].get("chain")]


@pytest.mark.timeout(600)
def test_a_composed_campaign_records_chains_that_replay(composed_campaign: Path) -> None:
    assert chained(composed_campaign), "the campaign found no witness made by a chain"
    for b in chained(composed_campaign):
        steps = b["witness"]["chain"]
        assert 2 <= len(steps) <= 3
        assert b["witness"]["operation"] == steps[0]["operation"]
    done = subprocess.run(
        [sys.executable, "-m", "pifuzz_dsl.cli.main", "replay", str(composed_campaign),
         "--all"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    n = len((composed_campaign / BUGS_FILE).read_text().splitlines())
    assert f"{n} of {n} bug records reproduced" in " ".join(done.stdout.split())


@pytest.mark.timeout(600)
def test_an_edited_chain_step_fails_replay(composed_campaign: Path, tmp_path: Path) -> None:
    import shutil

    copy = tmp_path / "edited"
    shutil.copytree(composed_campaign, copy, ignore=shutil.ignore_patterns("campaign.lock"))
    lines = (copy / BUGS_FILE).read_text().splitlines()
    for i, line in enumerate(lines):
        b = json.loads(line)
        if b.get("witness") and b["witness"].get("chain"):
            step = b["witness"]["chain"][-1]
            key = next(iter(step["params"]))
            step["params"][key] = step["params"][key] + 1
            lines[i] = json.dumps(b, sort_keys=True, separators=(",", ":"))
            index = i
            break
    (copy / BUGS_FILE).write_text("\n".join(lines) + "\n")
    done = subprocess.run(
        [sys.executable, "-m", "pifuzz_dsl.cli.main", "replay", str(copy), "--index",
         str(index)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode != 0
    text = " ".join((done.stdout + done.stderr).split())
    assert "chain" in text, text[-2000:]


@pytest.mark.timeout(600)
def test_composed_candidates_are_the_same_with_worker_processes(composed_campaign: Path,
                                                                tmp_path: Path) -> None:
    """Same spec, policy and seed: the same bugs, chains included, with two workers."""
    out = tmp_path / "workers"
    done = subprocess.run(
        [sys.executable, "-m", "pifuzz_dsl.cli.main", "fuzz", str(SPEC), "--policy",
         str(WEAK_DQN), "--pool-size", "12", "--seed", "4", "--oracle",
         "mmseedbugbasic,mmbug", "--set", "oracle_budget=40", "--workers", "2",
         "--executor", "process", "--quiet", "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )
    assert done.returncode == 0, done.stderr[-3000:]

    def bugs(root: Path) -> list[str]:
        return sorted(json.dumps({k: v for k, v in json.loads(line).items() if k != "elapsed_s"},
                                 sort_keys=True)
                      for line in (root / BUGS_FILE).read_text().splitlines())

    assert bugs(out) == bugs(composed_campaign)
    assert chained(out)
