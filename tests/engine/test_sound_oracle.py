"""MMBugSound: the record states its test, and the verdict behaves like a test at level α.

A small Highway campaign with the weak 50k-step DQN (its pool holds real bugs) is run in
this process with the oracles mmbug, mmbugsound and perfectbug; the other campaigns rerun
only what a property needs.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from pifuzz_dsl.compiler.compile import compile_bytes
from pifuzz_dsl.engine.campaign import Campaign, CampaignOptions
from pifuzz_dsl.engine.loading import instantiate_adapter, load_spec_or_ir
from pifuzz_dsl.engine.oracles import (
    ORACLE_NAMES,
    REGISTRY,
    SOUND_TEST,
    confirmation_seeds,
    mcnemar_one_sided,
)
from pifuzz_dsl.engine.replay import verify_bug
from pifuzz_dsl.engine.rollout import Rollouts
from pifuzz_dsl.engine.seeds import derive_seeds
from pifuzz_dsl.engine.store import CampaignStore, read_jsonl
from pifuzz_dsl.policies import load_policy

ROOT = Path(__file__).resolve().parents[2]
SPEC = ROOT / "specs" / "highway_v0.relax"  # v0 traffic: the weak DQN was trained on it
WEAK_DQN = ROOT / "tests" / "fixtures" / "policies" / "highway_dqn_50k.zip"
POOL, SEED = 20, 3


def run(out: Path, oracles: list[str], **options: Any) -> list[dict[str, Any]]:
    import torch

    torch.set_num_threads(1)  # as `pifuzz fuzz` does; threads only fight on small batches
    compiled = load_spec_or_ir(SPEC).compiled
    adapter = instantiate_adapter(compiled.adapter, compiled.adapter_kwargs)
    policy = load_policy(str(WEAK_DQN), adapter.observation_space, adapter.action_space)
    opts = CampaignOptions(oracles=oracles, master_seed=SEED, pool_size=POOL, **options)
    meta = {"master_seed": SEED, "oracles": oracles, "policy": {"source": str(WEAK_DQN)},
            "spec": {"domain": compiled.domain}}
    store = CampaignStore.create(out, meta, compiled.ir)
    Campaign(compiled, adapter, policy, opts, store).run()
    store.close()
    return [{k: v for k, v in b.items() if k != "elapsed_s"}
            for b in read_jsonl(out / "bugs.jsonl")]


def flagged(bugs: list[dict[str, Any]], oracle: str) -> set[int]:
    return {b["pool_index"] for b in bugs if b["oracle"] == oracle}


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> list[dict[str, Any]]:
    return run(tmp_path_factory.mktemp("sound") / "run", ["mmbug", "mmbugsound", "perfectbug"])


def sound(bugs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [b for b in bugs if b["oracle"] == "mmbugsound"]


def test_mmbugsound_is_an_oracle_the_cli_knows() -> None:
    assert "mmbugsound" in ORACLE_NAMES and "mmbug" in ORACLE_NAMES


def test_record_carries_test_counts_p_value_alpha_and_seeds(campaign) -> None:
    records = sound(campaign)
    assert records, "the weak policy's pool should hold a confirmed bug"
    for b in records:
        ev = b["evidence"]
        assert ev["test"] == SOUND_TEST
        assert ev["alpha"] == 0.05
        assert ev["n"] == len(ev["confirm_seeds"]) == 100
        assert ev["n_discordant"] == ev["b"] + ev["c"]
        assert ev["p_value"] == pytest.approx(mcnemar_one_sided(ev["b"], ev["c"]))
        assert ev["p_value"] <= ev["alpha"]
        assert b["outcomes"]["p_value"] == ev["p_value"]
        # selection on the spec's phi_seeds, confirmation on fresh, disjoint seeds
        assert ev["selection_seeds"] == derive_seeds(SEED, 30, "phi", b["pool_index"])
        assert ev["confirm_seeds"] == confirmation_seeds(
            SEED, b["pool_index"], 100, ev["selection_seeds"])
        assert not set(ev["selection_seeds"]) & set(ev["confirm_seeds"])
        assert ev["selection_witness_failures"] < ev["selection_failures"]
        assert b["witness"]["role"] == "unrelaxed"


def test_relations_hold_on_the_records(campaign) -> None:
    """MMBugSound picks its witness among MMBug's hits on the same seeds, and MMBug ⊆
    PerfectBug by construction (both read the same 30 seeds), so the chain holds."""
    ran = {"mmbugsound", "mmbug", "perfectbug"}
    relations = [r for r in REGISTRY.relations() if {r.sub, r.sup} <= ran]
    assert {(r.sub, r.sup) for r in relations} == {
        ("mmbugsound", "mmbug"), ("mmbugsound", "perfectbug"), ("mmbug", "perfectbug")}
    for relation in relations:
        assert flagged(campaign, relation.sub) <= flagged(campaign, relation.sup), str(relation)


def test_replay_recomputes_the_test(campaign) -> None:
    compiled = load_spec_or_ir(SPEC).compiled
    adapter = instantiate_adapter(compiled.adapter, compiled.adapter_kwargs)
    policy = load_policy(str(WEAK_DQN), adapter.observation_space, adapter.action_space)
    rollouts = Rollouts(adapter, policy.act)
    record = sound(campaign)[0]
    result = verify_bug(record, adapter, rollouts, compiled.settings.truncation)
    assert result.reproduced, result.checks
    names = [name for name, _ in result.checks]
    assert "the discordant pairs reproduce" in names and "the p-value reproduces" in names
    forged = json.loads(json.dumps(record))
    forged["evidence"]["confirm_seeds"] = forged["evidence"]["selection_seeds"][:100]
    assert not verify_bug(forged, adapter, rollouts, compiled.settings.truncation).reproduced


def test_alpha_near_zero_reports_nothing(tmp_path: Path) -> None:
    """With 100 confirmation seeds no p-value is below 2**-100, so α = 1e-40 never rejects."""
    assert sound(run(tmp_path / "a0", ["mmbugsound"], alpha=1e-40)) == []


def test_verdicts_are_deterministic_and_independent_of_batching(campaign, tmp_path) -> None:
    """Alone, with another chunk size, the oracle gives the same records as in the campaign
    beside MMBug (the selection block is fixed, not the executor's chunk)."""
    alone = run(tmp_path / "alone", ["mmbugsound"], chunk=16)
    strip = [{k: v for k, v in b.items() if k not in ("id", "identity", "duplicate_of")}
             for b in sound(campaign)]
    assert [{k: v for k, v in b.items() if k not in ("id", "identity", "duplicate_of")}
            for b in alone] == strip


def test_exact_test_values() -> None:
    assert mcnemar_one_sided(0, 0) == 1.0
    assert mcnemar_one_sided(10, 0) == pytest.approx(2.0**-10)
    assert mcnemar_one_sided(5, 5) > 0.5
    assert mcnemar_one_sided(0, 7) == 1.0


@pytest.mark.parametrize(("text", "ok"), [
    ("alpha 0.01", True), ("alpha 0", False), ("alpha 1", False), ("alpha 1.5", False),
    ("confirm_seeds 60", True), ("confirm_seeds 0", False), ("confirm_seeds 2.5", False),
])
def test_alpha_and_confirm_seeds_settings(text: str, ok: bool) -> None:
    source = SPEC.read_text().replace("phi_seeds 30", f"phi_seeds 30\n  {text}")
    result = compile_bytes(source.encode(), "spec.relax")
    codes = {d.code for d in result.bag.items}
    if ok:
        assert not result.bag.has_errors
        name, value = text.split()
        assert result.ir["settings"][name] == float(value)
    else:
        assert codes & {"RLX601", "RLX605"}
