"""`regress_campaign` on the toy domain: the verdicts against runs computed by hand.

A toy campaign (greedy policy, 40 pool states, every oracle) is re-judged in-process with
its own policy -- every bug must still fail and no state regress -- and with a policy that
dodges to a free lane, whose fixed bugs, still-failing bugs and new failures are checked
one by one with the reference one-run-at-a-time path (``single_rollout``).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from pifuzz_dsl.engine.adapter import Outcome
from pifuzz_dsl.engine.campaign import CampaignOptions
from pifuzz_dsl.engine.regress import (
    PolicyInfo,
    ProcessRunner,
    RegressInputError,
    RegressReport,
    RunPlan,
    SerialRunner,
    read_records,
    regress_campaign,
)
from pifuzz_dsl.engine.rollout import Rollouts, single_rollout
from pifuzz_dsl.engine.store import BUGS_FILE, POOL_FILE, read_jsonl
from tests.fixtures.toy_domain import LANES, GreedyToyPolicy, ToyAdapter, ToyContextFactory
from tests.reports.toy_helpers import make_toy_campaign


class DodgingToyPolicy:
    """Moves to a free neighbouring lane (down first) when an obstacle is right ahead."""

    sha256 = "toy-dodging"
    source = "tests.engine.test_regress:DodgingToyPolicy"

    def act(self, obs: np.ndarray) -> np.ndarray:
        lanes = np.rint(obs[:, 0] * 2).astype(int)
        ahead = obs[:, 2 : 2 + LANES] > 0.5
        out = np.ones(len(obs), dtype=np.int64)
        for i, lane in enumerate(lanes):
            if ahead[i, lane]:
                if lane > 0 and not ahead[i, lane - 1]:
                    out[i] = 0
                elif lane < LANES - 1 and not ahead[i, lane + 1]:
                    out[i] = 2
        return out


@pytest.fixture(scope="module")
def toy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_toy_campaign(tmp_path_factory.mktemp("regress") / "toy", seed=5, pool_size=40)


def judge(root: Path, policy: object, **kwargs: object) -> RegressReport:
    adapter = ToyAdapter()
    runner = SerialRunner(Rollouts(adapter, policy.act), adapter)  # type: ignore[attr-defined]
    info = PolicyInfo(source=policy.source, sha256=policy.sha256)  # type: ignore[attr-defined]
    return regress_campaign(root, read_records(root, kwargs.pop("oracles", None)), adapter,
                            runner, truncation="failure", policy=info,
                            campaign_policy=PolicyInfo(source="greedy", sha256="toy-greedy"),
                            **kwargs)  # type: ignore[arg-type]


def unique_bugs(root: Path) -> list[dict]:
    return [b for b in read_jsonl(root / BUGS_FILE) if b["unique"]]


def run(policy: object, state_json: dict, seed: int) -> Outcome:
    adapter = ToyAdapter()
    state = adapter.state_from_json(state_json)
    return single_rollout(adapter, policy.act, state, seed).outcome  # type: ignore[attr-defined]


def test_own_policy_every_bug_still_fails_and_nothing_regresses(toy: Path) -> None:
    report = judge(toy, GreedyToyPolicy())
    bugs = unique_bugs(toy)
    assert report.bugs_judged == len(bugs) > 10
    assert report.still_failing == len(bugs) and report.fixed == 0
    assert {b.status for b in report.bugs} == {"still_failing"}
    assert report.new_failures == 0 and report.errors == 0
    pool = read_jsonl(toy / POOL_FILE)
    won = [p for p in pool if not p["verdicts"]["failureseedbug"]]
    assert report.clean_states == report.states_judged == len(won)
    assert report.states_failed_before == len(pool) - len(won)
    assert report.own_policy and not report.passed
    recorded = {o: sum(b["oracle"] == o for b in bugs) for o in {b["oracle"] for b in bugs}}
    assert {o: row.bugs for o, row in report.oracles.items()} == recorded


def test_another_policy_moves_the_counts_consistently(toy: Path) -> None:
    report = judge(toy, DodgingToyPolicy())
    assert not report.own_policy
    assert report.fixed + report.still_failing == report.bugs_judged
    assert report.clean_states + report.new_failures == report.states_judged
    assert sum(r.fixed for r in report.oracles.values()) == report.fixed
    assert sum(r.still_failing for r in report.oracles.values()) == report.still_failing
    assert report.fixed > 0, "the dodging policy avoids the greedy one's top-edge crashes"
    assert report.passed == (report.still_failing == 0 and report.new_failures == 0)

    policy = DodgingToyPolicy()
    records = {b["id"]: b for b in unique_bugs(toy)}
    pool = {p["index"]: p for p in read_jsonl(toy / POOL_FILE)}
    checked = 0
    for bv in report.bugs:
        rec = records[bv.id]
        if rec["seed"] is None:
            continue
        bug_outcome = run(policy, rec["state"], rec["seed"])
        assert bv.run is not None and bv.run.outcome == bug_outcome.value
        witness = run(policy, rec["witness"]["state"], rec["seed"]) if rec["witness"] else None
        if bv.status == "fixed":  # really won by the new policy under the recorded seed
            assert bug_outcome is Outcome.SUCCESS
            assert witness in (None, Outcome.SUCCESS)
        else:
            assert Outcome.FAILURE in (bug_outcome, witness)
        checked += 1
    assert checked >= 10
    for sv in report.states:
        p = pool[sv.pool_index]
        assert p["verdicts"]["failureseedbug"] is False  # the greedy policy won it
        outcome = run(policy, p["state"], p["seed"])
        assert (sv.status == "new_failure") == (outcome is not Outcome.SUCCESS)
        if sv.status == "new_failure":
            assert sv.avoidable is True  # the greedy run won: the search must agree


def test_p_phi_bugs_are_re_estimated_on_their_recorded_seeds(toy: Path) -> None:
    report = judge(toy, DodgingToyPolicy())
    records = {b["id"]: b for b in unique_bugs(toy)}
    policy = DodgingToyPolicy()
    phi_bugs = [b for b in report.bugs if b.phi is not None]
    assert {b.oracle for b in phi_bugs} >= {"mmbug", "perfectbug"}
    for bv in phi_bugs:
        rec = records[bv.id]
        ev = rec["evidence"]
        seeds = ev["confirm_seeds"] if bv.oracle == "mmbugsound" else ev["phi_seeds"]
        f_s = sum(run(policy, rec["state"], r) is not Outcome.SUCCESS for r in seeds)
        assert bv.phi.failures_before == ev["failures"] and bv.phi.failures_after == f_s
        assert bv.phi.p_phi_after == f_s / len(seeds)
        if bv.oracle == "perfectbug":
            assert (bv.status == "fixed") == (f_s <= ev["unsolvable_seeds"])
            continue
        f_t = sum(run(policy, rec["witness"]["state"], r) is not Outcome.SUCCESS for r in seeds)
        assert bv.phi.witness_failures_after == f_t
        phi_fixed = f_s <= f_t <= ev["witness_failures"]
        if bv.oracle != "mmseedbug2bug":
            assert (bv.status == "fixed") == phi_fixed
        elif bv.status == "fixed":
            assert phi_fixed


def test_failureseedbug_reports_are_searched_for_avoidability(toy: Path) -> None:
    report = judge(toy, GreedyToyPolicy())
    perfect = {(b["pool_index"], b["seed"]) for b in unique_bugs(toy)
               if b["oracle"] == "perfectseedbug"}
    failures = [b for b in report.bugs if b.oracle == "failureseedbug"]
    assert failures and all(b.avoidable is not None for b in failures)
    for bv in failures:  # PerfectSeedBug flagged exactly the avoidable ones
        assert bv.avoidable == ((bv.pool_index, bv.seed) in perfect)
    assert report.oracles["failureseedbug"].unavoidable == sum(not b.avoidable for b in failures)


def test_oracle_filter_judges_only_those_bugs(toy: Path) -> None:
    report = judge(toy, GreedyToyPolicy(), oracles=["mmseedbugbasic"],
                   oracle_filter=["mmseedbugbasic"])
    assert set(report.oracles) == {"mmseedbugbasic"}
    assert report.states_judged > 0  # pool states are always re-judged


def test_the_old_outcome_comes_from_other_records_without_failureseedbug(
        toy: Path, tmp_path: Path) -> None:
    root = tmp_path / "c"
    shutil.copytree(toy, root)
    pool = read_jsonl(root / POOL_FILE)
    for p in pool:
        del p["verdicts"]["failureseedbug"]
    (root / POOL_FILE).write_text("".join(json.dumps(p) + "\n" for p in pool))
    bugs = [b for b in read_jsonl(root / BUGS_FILE) if b["oracle"] != "failureseedbug"]
    (root / BUGS_FILE).write_text("".join(json.dumps(b) + "\n" for b in bugs))
    records = read_records(root)
    failed = {b["pool_index"] for b in bugs if b["oracle"] in ("mmseedbugbasic",
                                                                  "perfectseedbug")}
    ext = {b["pool_index"] for b in bugs if b["oracle"] == "mmseedbugext"}
    assert {i for i, v in records.failed_before.items() if v} >= failed
    assert {i for i, v in records.failed_before.items() if v is False} == ext
    assert any("do not say" in n for n in records.notes)


@pytest.mark.parametrize("edit", ["garbled", "no-witness", "no-pool"])
def test_unusable_records_are_input_errors(toy: Path, tmp_path: Path, edit: str) -> None:
    root = tmp_path / "c"
    shutil.copytree(toy, root)
    lines = (root / BUGS_FILE).read_text().splitlines(keepends=True)
    if edit == "garbled":
        lines[1] = '{"id": "B000001", "oracle": "mmbug", "state": {}, "evidence": {}}\n'
        (root / BUGS_FILE).write_text("".join(lines))
        message = "bugs.jsonl:2: not a bug record regress can judge"
    elif edit == "no-witness":
        n = next(k for k, line in enumerate(lines)
                 if json.loads(line)["oracle"] == "mmseedbugbasic")
        record = json.loads(lines[n])
        record["witness"] = None
        lines[n] = json.dumps(record) + "\n"
        (root / BUGS_FILE).write_text("".join(lines))
        message = "a mmseedbugbasic record without its witness"
    else:
        (root / POOL_FILE).write_text("")
        message = "holds no pool state"
    with pytest.raises(RegressInputError, match=message):
        read_records(root)


def test_worker_processes_compute_the_same_runs(toy: Path) -> None:
    records = read_records(toy)
    plan = RunPlan()
    for p in records.pool[:12]:
        plan.need(p["state"], [p["seed"], p["seed"] + 1])
    adapter = ToyAdapter()
    serial = SerialRunner(Rollouts(adapter, GreedyToyPolicy().act), adapter).run(plan)
    options = CampaignOptions(oracles=[], master_seed=5)
    runner = ProcessRunner(ToyContextFactory(options), 2)
    try:
        parallel = runner.run(plan)
    finally:
        runner.close()
    assert parallel == serial and len(serial) == 24


def test_a_state_the_adapter_cannot_load_is_an_error_not_a_crash(toy: Path,
                                                                 tmp_path: Path) -> None:
    root = tmp_path / "c"
    shutil.copytree(toy, root)
    bugs = read_jsonl(root / BUGS_FILE)
    n = next(k for k, b in enumerate(bugs) if b["oracle"] == "failureseedbug" and b["unique"])
    bugs[n]["state"] = {"lane": 1}  # no cell, no obstacles: the toy parser raises
    (root / BUGS_FILE).write_text("".join(json.dumps(b) + "\n" for b in bugs))
    report = judge(root, GreedyToyPolicy())
    broken = next(b for b in report.bugs if b.id == bugs[n]["id"])
    assert broken.status == "error" and "does not load" in broken.reason
    assert report.errors == 1 and not report.passed
    assert report.still_failing == report.bugs_judged - 1
