"""Each oracle is one object (engine/oracles.py): its name, judging, evidence, re-check,
report rank and §9.1 relations; one registry holds them.

The relations are read from the objects and checked on campaigns of many master seeds
(toy domain, exhaustive search: every oracle runs); the records' ``outcomes`` and
evidence are checked against each oracle's own model on the version 1 fixtures.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Any, ClassVar

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import BaseModel

from pifuzz_dsl.engine.oracles import (
    ORACLE_NAMES,
    PERFECT_ORACLES,
    REGISTRY,
    Oracle,
    OracleRegistry,
    OracleResult,
    Relation,
)
from pifuzz_dsl.engine.store import load_campaign
from pifuzz_dsl.reports.report import _rank
from tests.engine.conftest import run_toy_campaign

ROOT = Path(__file__).resolve().parents[2]
V1 = ROOT / "tests" / "fixtures" / "campaigns" / "v1"

PUBLIC_NAMES = ("failureseedbug", "ruleseedbug", "mmseedbugbasic", "mmseedbugext", "mmbug",
                "mmbugsound", "mmseedbug2bug", "perfectseedbug", "perfectbug")
"""What records, ``--oracle`` and summaries call the oracles: never renamed."""

PAPER_RELATIONS = {
    ("ruleseedbug", "mmseedbugbasic"), ("mmseedbugbasic", "perfectseedbug"),
    ("perfectseedbug", "failureseedbug"), ("mmbug", "perfectbug"),
    ("mmseedbug2bug", "mmseedbugbasic"), ("mmseedbug2bug", "mmbug"),
    ("mmbugsound", "mmbug"),
}
"""§9.1 (and docs/oracles.md for MMBugSound), as the paper states them."""


def flagged(bugs: list[dict[str, Any]], oracle: str) -> set[int]:
    return {b["pool_index"] for b in bugs if b["oracle"] == oracle}


def test_the_registry_keeps_the_public_names_in_their_order() -> None:
    assert ORACLE_NAMES == PUBLIC_NAMES == tuple(o.name for o in REGISTRY)
    assert PERFECT_ORACLES == ("perfectseedbug", "perfectbug")
    assert all(REGISTRY[name].name == name for name in PUBLIC_NAMES)


@pytest.mark.parametrize("oracle", list(REGISTRY), ids=lambda o: o.name)
def test_every_oracle_says_what_it_is(oracle: Oracle) -> None:
    assert oracle.paper_name and oracle.kind in ("seed-bug", "bug")
    assert issubclass(oracle.evidence_model, BaseModel)
    assert all(name in REGISTRY for name in oracle.subset_of)
    assert oracle.witness_direction == {None: None, "unrelaxed": "unrelax",
                                        "relaxed-from": "relax"}[oracle.witness_role]
    if oracle.kind == "seed-bug":
        assert oracle.seed_run and not oracle.outcome_fields
    else:
        assert oracle.outcome_fields


def test_ranks_are_a_strict_order_and_the_report_follows_them() -> None:
    ranks = [o.rank for o in REGISTRY]
    assert sorted(ranks) == list(range(len(REGISTRY)))
    shown = sorted(ORACLE_NAMES, key=_rank)
    assert shown[0] == "mmseedbug2bug" and shown[-1] == "failureseedbug"
    assert _rank("an-oracle-of-another-version") == len(REGISTRY)


def test_the_declared_relations_are_the_papers_and_their_consequences() -> None:
    declared = {(o.name, sup) for o in REGISTRY for sup in o.subset_of}
    assert declared == PAPER_RELATIONS
    closure = {(r.sub, r.sup) for r in REGISTRY.relations()}
    assert PAPER_RELATIONS <= closure
    # ⊆ is transitive: RuleSeedBug ⊆ MMSeedBugBasic ⊆ PerfectSeedBug ⊆ FailureSeedBug
    assert {("ruleseedbug", "failureseedbug"), ("mmseedbugbasic", "failureseedbug"),
            ("mmseedbug2bug", "perfectbug"), ("mmbugsound", "perfectbug")} <= closure
    assert all(sub != sup for sub, sup in closure)
    assert str(Relation("mmbug", "perfectbug")) == "MMBug ⊆ PerfectBug"


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000))
def test_the_relations_read_from_the_objects_hold_on_every_campaign(seed: int) -> None:
    """Toy campaigns (every oracle, exhaustive search) of random master seeds: every
    relation the registry derives holds on the records."""
    with tempfile.TemporaryDirectory(prefix="relations-") as tmp:
        run_toy_campaign(Path(tmp) / "run", pool_size=25, seed=seed)
        bugs = load_campaign(Path(tmp) / "run")["bugs"]
    assert {b["oracle"] for b in bugs} & {"mmbug", "mmseedbugbasic", "perfectbug"}
    for relation in REGISTRY.relations():
        assert flagged(bugs, relation.sub) <= flagged(bugs, relation.sup), (str(relation), seed)


# -- one class and one registry line -----------------------------------------------------------
class _NeverBug(Oracle):
    name = "neverbug"
    paper_name = "NeverBug"
    kind = "bug"
    evidence_model = BaseModel
    outcome_fields = ("p_phi",)
    rank = 9
    subset_of: ClassVar[tuple[str, ...]] = ("mmbug",)

    def judge(self, ev: Any) -> OracleResult:
        return OracleResult(False)


def test_adding_an_oracle_is_one_class_and_one_registry_line() -> None:
    registry = OracleRegistry([*REGISTRY, _NeverBug()])
    assert registry.names == (*ORACLE_NAMES, "neverbug")
    closure = {(r.sub, r.sup) for r in registry.relations()}
    assert {("neverbug", "mmbug"), ("neverbug", "perfectbug")} <= closure
    assert registry.rank("neverbug") == 9


def test_a_registry_refuses_a_relation_to_an_unknown_oracle_and_a_repeated_name() -> None:
    class Orphan(_NeverBug):
        subset_of = ("nosuchoracle",)

    with pytest.raises(ValueError, match="unknown"):
        OracleRegistry([*REGISTRY, Orphan()])
    with pytest.raises(ValueError, match="share a name"):
        OracleRegistry([*REGISTRY, REGISTRY["mmbug"]])


# -- the records' fields come from the oracle objects --------------------------------------------
def _v1_bugs() -> list[dict[str, Any]]:
    return [json.loads(line) for folder in sorted(V1.iterdir()) if folder.is_dir()
            for line in (folder / "bugs.jsonl").read_text().splitlines()]


def test_a_records_kind_outcomes_witness_and_evidence_are_its_oracles() -> None:
    bugs = _v1_bugs()
    assert len({b["oracle"] for b in bugs}) >= 6
    for bug in bugs:
        oracle = REGISTRY[bug["oracle"]]
        assert bug["kind"] == oracle.kind
        assert bug["outcomes"] == oracle.outcomes(bug["evidence"])
        oracle.evidence_model.model_validate(bug["evidence"])
        role = bug["witness"]["role"] if bug["witness"] else None
        assert role == oracle.witness_role
        assert (bug["seed"] is not None) == (oracle.seed_run or oracle.name == "mmseedbug2bug")


def test_replay_runs_each_oracles_own_recheck(monkeypatch: pytest.MonkeyPatch,
                                              toy_campaign) -> None:
    """The verifying re-check asks the record's oracle object for its own checks: an
    oracle whose recheck refuses makes its records fail, the others' stay verified."""
    from pifuzz_dsl.engine.replay import verify_bug
    from pifuzz_dsl.engine.rollout import Rollouts
    from tests.fixtures.toy_domain import GreedyToyPolicy, ToyAdapter

    out, _, _ = toy_campaign
    adapter = ToyAdapter()
    rollouts = Rollouts(adapter, GreedyToyPolicy().act)
    bugs = load_campaign(out)["bugs"]
    target = REGISTRY["mmbug"]
    calls: list[str] = []

    def refuse(v: Any, rec: Any, ev: Any, state: Any, witness: Any) -> None:
        calls.append(rec.id)
        v.check("planted refusal", False)

    monkeypatch.setattr(target, "recheck", refuse)
    for bug in bugs[:40]:
        result = verify_bug(bug, adapter, rollouts, "failure")
        assert result.reproduced == (bug["oracle"] != "mmbug"), (bug["oracle"], result.checks)
    assert calls == [b["id"] for b in bugs[:40] if b["oracle"] == "mmbug"]
    assert calls, "the campaign must hold mmbug records"
