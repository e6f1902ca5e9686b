"""End to end on the own Highway: `pifuzz fuzz` on a real DQN, in fresh processes.

The policy is the 50k-step checkpoint of the shipped DQN's training run (83 % won over
200 episodes): weak enough that a 25-state pool holds avoidable and unavoidable failures,
so the oracle relations below are checked on real findings, not on empty sets.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from pifuzz_dsl.engine.oracles import REGISTRY
from pifuzz_dsl.engine.store import load_campaign

ROOT = Path(__file__).resolve().parents[2]
SPEC = ROOT / "specs" / "highway_v0.relax"  # v0 traffic: the weak DQN was trained on it
WEAK_DQN = ROOT / "tests" / "fixtures" / "policies" / "highway_dqn_50k.zip"
POOL = "25"
SEED = "3"


def pifuzz(*args: str | Path, cwd: Path = ROOT) -> subprocess.CompletedProcess[str]:
    """The CLI in a fresh interpreter, as a user runs it."""
    return subprocess.run(
        [sys.executable, "-m", "pifuzz_dsl.cli.main", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
    )


def fuzz(out: Path, *extra: str) -> None:
    done = pifuzz("fuzz", SPEC, "--policy", WEAK_DQN, "--pool-size", POOL, "--seed", SEED,
                  "--quiet", "--out", out, *extra)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "Traceback" not in done.stderr


def bugs_without_timing(out: Path) -> list[dict]:
    return [{k: v for k, v in b.items() if k != "elapsed_s"} for b in load_campaign(out)["bugs"]]


def flagged(bugs: list[dict], oracle: str) -> set[int]:
    return {b["pool_index"] for b in bugs if b["oracle"] == oracle}


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("highway") / "serial"
    fuzz(out)
    return out


def test_the_campaign_finds_avoidable_and_unavoidable_failures(campaign: Path) -> None:
    summary = json.loads((campaign / "summary.json").read_text())
    assert summary["pool_size"] == int(POOL)
    bugs = {name: tally["bugs"] for name, tally in summary["oracles"].items()}
    assert bugs["mmseedbugbasic"] > 0 and bugs["mmbug"] > 0
    # The exhaustive search shows that some failures could not have been avoided.
    assert bugs["failureseedbug"] > bugs["perfectseedbug"]


def test_relations_of_section_9_1_hold_on_highway(campaign: Path) -> None:
    bugs = load_campaign(campaign)["bugs"]
    for relation in REGISTRY.relations():  # what each oracle object declares
        assert flagged(bugs, relation.sub) <= flagged(bugs, relation.sup), str(relation)


def test_seed_bug_witnesses_come_from_the_compiled_operations(campaign: Path) -> None:
    ops = {"mmseedbugbasic": "add_car_ahead", "ruleseedbug": "add_car_ahead",
           "mmseedbugext": "remove_car_ahead"}
    seen = set()
    for bug in load_campaign(campaign)["bugs"]:
        if bug["oracle"] in ops:
            assert bug["witness"]["operation"] == ops[bug["oracle"]]
            assert bug["outcomes"] == {"bug": "failure", "witness": "success"}
            seen.add(bug["oracle"])
    assert {"mmseedbugbasic", "mmseedbugext"} <= seen


def test_two_workers_in_another_process_give_the_same_bugs(campaign: Path, tmp_path: Path) -> None:
    fuzz(tmp_path / "workers", "--workers", "2")
    assert bugs_without_timing(tmp_path / "workers") == bugs_without_timing(campaign)


def test_one_rollout_at_a_time_gives_the_same_bugs(campaign: Path, tmp_path: Path) -> None:
    fuzz(tmp_path / "plain", "--plain")
    assert bugs_without_timing(tmp_path / "plain") == bugs_without_timing(campaign)


def test_every_bug_replays_in_a_fresh_process(campaign: Path) -> None:
    done = pifuzz("replay", campaign, "--all")
    n = len(load_campaign(campaign)["bugs"])
    assert done.returncode == 0, done.stdout[-2000:]
    assert f"{n} of {n} bug records reproduced" in done.stdout


def test_a_campaign_replays_from_another_folder(tmp_path: Path) -> None:
    """The policy was named relative to the folder the campaign ran in; campaign.json
    also records its absolute path, so a replay from elsewhere still finds it."""
    out = tmp_path / "relative"
    relative = WEAK_DQN.relative_to(ROOT)
    done = pifuzz("fuzz", SPEC, "--policy", relative, "--pool-size", POOL, "--seed", SEED,
                  "--quiet", "--oracle", "failureseedbug", "--out", out)
    assert done.returncode == 0, done.stderr[-2000:]
    meta = json.loads((out / "campaign.json").read_text())
    assert meta["policy"]["source"] == str(relative)
    assert not (tmp_path / relative).exists()
    done = pifuzz("replay", out, "--all", cwd=tmp_path)
    n = len(load_campaign(out)["bugs"])
    assert n > 0
    assert done.returncode == 0, done.stderr[-2000:]
    assert f"{n} of {n} bug records reproduced" in done.stdout


def test_relations_hold_with_the_shipped_policy(tmp_path: Path) -> None:
    """The shipped DQN wins 97 % of fresh episodes, so it takes a larger pool (the
    fuzzer's walks reach harder states) before failures appear."""
    out = tmp_path / "shipped"
    done = pifuzz("fuzz", SPEC, "--pool-size", "300", "--seed", "0", "--quiet", "--out", out)
    assert done.returncode == 0, done.stderr[-2000:]
    bugs = load_campaign(out)["bugs"]
    for relation in REGISTRY.relations():  # what each oracle object declares
        assert flagged(bugs, relation.sub) <= flagged(bugs, relation.sup), str(relation)
    failure, perfect_seed = flagged(bugs, "failureseedbug"), flagged(bugs, "perfectseedbug")
    assert len(failure) > len(perfect_seed) > 0
