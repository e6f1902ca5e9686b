import json
import subprocess
import sys
from collections import defaultdict

from pifuzz_dsl.engine.oracles import ORACLE_NAMES, REGISTRY
from pifuzz_dsl.engine.store import load_campaign
from tests.engine.conftest import run_toy_campaign

TIMING = {"elapsed_s"}


def flagged(bugs, oracle):
    return {b["pool_index"] for b in bugs if b["oracle"] == oracle}


def strip_timing(records):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in records]


def test_campaign_writes_its_folder(toy_campaign):
    out, _, summary = toy_campaign
    loaded = load_campaign(out)
    assert len(loaded["pool"]) == summary["pool_size"] == 40
    assert set(summary["oracles"]) == set(ORACLE_NAMES)
    for name, tally in summary["oracles"].items():
        assert tally["bugs"] == sum(b["oracle"] == name for b in loaded["bugs"])
        assert tally["unique_bugs"] == sum(
            b["oracle"] == name and b["unique"] for b in loaded["bugs"]
        )
    assert summary["rollouts"] > 0


def test_campaign_finds_avoidable_failures(toy_campaign):
    _, _, summary = toy_campaign
    bugs = {name: tally["bugs"] for name, tally in summary["oracles"].items()}
    # The greedy toy policy never looks two cells ahead: some failures are provably
    # avoidable, and the perfect oracles confirm that not every failure is.
    assert bugs["mmseedbugbasic"] > 0
    assert bugs["mmseedbugext"] > 0
    assert bugs["mmbug"] > 0
    assert bugs["failureseedbug"] > bugs["perfectseedbug"] > 0


def test_guaranteed_relations_of_section_9_1(toy_campaign):
    """The relations each oracle object declares (and what follows from them): RuleSeedBug
    ⊆ MMSeedBugBasic ⊆ PerfectSeedBug ⊆ FailureSeedBug, MMBug ⊆ PerfectBug, MMSeedBug2Bug
    ⊆ MMSeedBugBasic ∩ MMBug, MMBugSound ⊆ MMBug."""
    out, _, _ = toy_campaign
    bugs = load_campaign(out)["bugs"]
    relations = REGISTRY.relations()
    assert len(relations) >= 7
    for relation in relations:
        assert flagged(bugs, relation.sub) <= flagged(bugs, relation.sup), str(relation)
    assert flagged(bugs, "mmseedbugbasic"), "checked on a campaign that found something"


def test_every_seed_bug_names_its_seed_and_witness(toy_campaign):
    out, _, _ = toy_campaign
    for bug in load_campaign(out)["bugs"]:
        assert bug["id"].startswith("B")
        if bug["oracle"] in {"mmseedbugbasic", "ruleseedbug", "mmseedbugext"}:
            assert bug["seed"] is not None
            assert bug["witness"]["operation"] in {"add_obstacle_ahead", "remove_obstacle_ahead"}
            assert bug["outcomes"]["bug"] == "failure"
            assert bug["outcomes"]["witness"] == "success"


def test_duplicates_are_marked_not_dropped(toy_campaign):
    out, _, _ = toy_campaign
    bugs = load_campaign(out)["bugs"]
    by_identity = defaultdict(list)
    for bug in bugs:
        by_identity[bug["identity"]].append(bug)
    for group in by_identity.values():
        assert group[0]["unique"] and group[0]["duplicate_of"] is None
        assert all(b["duplicate_of"] == group[0]["id"] for b in group[1:])


def test_same_seed_same_bugs(tmp_path, toy_campaign):
    out, _, _ = toy_campaign
    run_toy_campaign(tmp_path / "again")
    first = strip_timing(load_campaign(out)["bugs"])
    second = strip_timing(load_campaign(tmp_path / "again")["bugs"])
    assert first == second
    other = run_toy_campaign(tmp_path / "other", seed=4)[1]
    assert (
        strip_timing(load_campaign(tmp_path / "other")["bugs"]) != first or other["pool_size"] == 0
    )


def test_same_bugs_in_a_fresh_process(tmp_path, toy_campaign):
    out, _, _ = toy_campaign
    code = (
        "import sys; from pathlib import Path;"
        "from tests.engine.conftest import run_toy_campaign;"
        "run_toy_campaign(Path(sys.argv[1]))"
    )
    subprocess.run([sys.executable, "-c", code, str(tmp_path / "proc")], check=True, cwd=".")
    assert strip_timing(load_campaign(out)["bugs"]) == strip_timing(
        load_campaign(tmp_path / "proc")["bugs"]
    )


def test_chunk_size_does_not_change_verdicts(tmp_path, toy_campaign):
    out, _, _ = toy_campaign
    run_toy_campaign(tmp_path / "plain", chunk=1)
    plain = load_campaign(tmp_path / "plain")
    chunked = load_campaign(out)
    assert strip_timing(plain["bugs"]) == strip_timing(chunked["bugs"])
    assert [p["verdicts"] for p in plain["pool"]] == [p["verdicts"] for p in chunked["pool"]]


def test_pool_records_round_trip(toy_campaign):
    out, campaign, _ = toy_campaign
    for record, entry in zip(load_campaign(out)["pool"], campaign.fuzzer.pool, strict=True):
        assert campaign.adapter.state_from_json(record["state"]) == entry.state
        assert json.dumps(record["state"])  # plain JSON


def test_every_bug_replays_from_its_record(toy_campaign):
    from pifuzz_dsl.engine.replay import verify_bug
    from pifuzz_dsl.engine.rollout import Rollouts
    from tests.fixtures.toy_domain import GreedyToyPolicy, ToyAdapter

    out, _, _ = toy_campaign
    adapter = ToyAdapter()
    rollouts = Rollouts(adapter, GreedyToyPolicy().act)
    bugs = load_campaign(out)["bugs"]
    assert {b["oracle"] for b in bugs} >= {"mmseedbugbasic", "mmbug", "perfectbug"}
    for bug in bugs:
        result = verify_bug(bug, adapter, rollouts, "failure")
        assert result.reproduced, (bug["id"], bug["oracle"], result.checks)


def test_a_tampered_record_does_not_replay(toy_campaign):
    from pifuzz_dsl.engine.replay import verify_bug
    from pifuzz_dsl.engine.rollout import Rollouts
    from tests.fixtures.toy_domain import GreedyToyPolicy, ToyAdapter

    out, _, _ = toy_campaign
    adapter = ToyAdapter()
    rollouts = Rollouts(adapter, GreedyToyPolicy().act)
    bug = next(b for b in load_campaign(out)["bugs"] if b["oracle"] == "mmseedbugbasic")
    tampered = dict(bug, state=bug["witness"]["state"])  # the witness succeeds: no failure
    assert not verify_bug(tampered, adapter, rollouts, "failure").reproduced


def test_worker_processes_give_the_same_bugs(tmp_path, toy_campaign):
    out, _, serial = toy_campaign
    _, parallel = run_toy_campaign(tmp_path / "workers", workers=2)
    assert strip_timing(load_campaign(out)["bugs"]) == strip_timing(
        load_campaign(tmp_path / "workers")["bugs"]
    )
    assert [p["verdicts"] for p in load_campaign(out)["pool"]] == [
        p["verdicts"] for p in load_campaign(tmp_path / "workers")["pool"]
    ]
    assert parallel["rollouts"] == serial["rollouts"]
