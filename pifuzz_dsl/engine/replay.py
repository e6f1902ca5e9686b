"""Re-checking a bug from its record alone.

A bug record holds the state, the seed(s), the witness state and the verdict's counts.
``verify_bug`` re-runs exactly the runs that the oracle's verdict rests on and says
whether they come out the same. A seed-bug that does not reproduce means the
environment is not deterministic under state + seed — the defect DESIGN.md §4 warns of.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pifuzz_dsl.engine.adapter import EnvAdapter, ExhaustiveSearch, Run
from pifuzz_dsl.engine.rollout import Rollouts, run_failed


@dataclass
class ReplayResult:
    reproduced: bool
    checks: list[tuple[str, bool]] = field(default_factory=list)
    runs: dict[str, Run] = field(default_factory=dict)
    """The runs a picture shows: ``bug`` (failing) and ``witness`` (succeeding)."""


def verify_bug(
    record: dict[str, Any], adapter: EnvAdapter, rollouts: Rollouts, truncation: str
) -> ReplayResult:
    oracle = record["oracle"]
    state = adapter.state_from_json(record["state"])
    witness = record.get("witness")
    witness_state = adapter.state_from_json(witness["state"]) if witness else None
    evidence = record.get("evidence", {})
    result = ReplayResult(False)

    def failed(run: Run) -> bool:
        return run_failed(run, truncation)

    def check(name: str, ok: bool) -> None:
        result.checks.append((name, bool(ok)))

    def failures(s: Any) -> int:
        runs = rollouts.run_many([s] * len(evidence["phi_seeds"]), evidence["phi_seeds"])
        return sum(failed(r) for r in runs)

    seed = record.get("seed")
    if seed is not None:
        run = rollouts.run(state, seed)
        result.runs["bug"] = run
        check("the policy fails on the bug state under its seed", failed(run))
        if witness_state is not None:
            wrun = rollouts.run(witness_state, seed)
            result.runs["witness"] = wrun
            check("the policy succeeds on the witness under the same seed", not failed(wrun))
    if oracle == "ruleseedbug" and witness_state is not None:
        adapter.set_state(state)
        a_s = rollouts.act(adapter.observe()[None])[0].tolist()
        adapter.set_state(witness_state)
        a_t = rollouts.act(adapter.observe()[None])[0].tolist()
        check("the policy's first action differs on the witness", a_s != a_t)
    if oracle in ("mmbug", "mmseedbug2bug"):
        fails_s = failures(state)
        fails_t = failures(witness_state)
        check("P_φ(bug state) counts reproduce", fails_s == evidence["failures"])
        check("P_φ(witness) counts reproduce", fails_t == evidence["witness_failures"])
        check("the harder witness fails less often", fails_t < fails_s)
        if oracle == "mmbug" and "bug" not in result.runs:
            result.runs["bug"] = rollouts.run(state, evidence["phi_seeds"][0])
            result.runs["witness"] = rollouts.run(witness_state, evidence["phi_seeds"][0])
    if oracle == "mmbugsound" and witness_state is not None:
        _verify_sound(evidence, state, witness_state, rollouts, failed, check, result)
    if oracle in ("perfectseedbug", "perfectbug"):
        if not isinstance(adapter, ExhaustiveSearch):
            check("the adapter can search exhaustively", False)
        elif oracle == "perfectseedbug":
            check("some action sequence succeeds under the seed", adapter.solvable(state, seed))
        else:
            fails_s = failures(state)
            unsolvable = sum(not adapter.solvable(state, r) for r in evidence["phi_seeds"])
            check("P_φ(bug state) counts reproduce", fails_s == evidence["failures"])
            check("the per-seed optimum reproduces", unsolvable == evidence["unsolvable_seeds"])
            check("the policy fails more often than the optimum", fails_s > unsolvable)
            result.runs["bug"] = rollouts.run(state, evidence["phi_seeds"][0])
    result.reproduced = bool(result.checks) and all(ok for _, ok in result.checks)
    return result


def _verify_sound(
    evidence: dict[str, Any],
    state: Any,
    witness_state: Any,
    rollouts: Rollouts,
    failed: Callable[[Run], bool],
    check: Callable[[str, bool], None],
    result: ReplayResult,
) -> None:
    """MMBugSound: the selection counts, the confirmation pairs and the test's verdict.

    The seeds are the record's own; that they are the ones the derivation gives (and
    disjoint) is checked too, so a record cannot pass with hand-picked seeds."""
    from pifuzz_dsl.engine.oracles import confirmation_seeds, mcnemar_one_sided

    sel, conf = evidence["selection_seeds"], evidence["confirm_seeds"]
    deriv = evidence.get("confirm_seeds_derivation") or {}
    if "master" in deriv and "key" in deriv:
        again = confirmation_seeds(int(deriv["master"]), int(deriv["key"][1]), len(conf), sel)
        check("the confirmation seeds are the derived ones", again == conf)
    check("selection and confirmation seeds are disjoint", not set(sel) & set(conf))
    sel_s = sum(failed(r) for r in rollouts.run_many([state] * len(sel), sel))
    sel_t = sum(failed(r) for r in rollouts.run_many([witness_state] * len(sel), sel))
    recorded = (evidence["selection_failures"], evidence["selection_witness_failures"])
    check("selection counts reproduce", (sel_s, sel_t) == recorded)
    runs_s = rollouts.run_many([state] * len(conf), conf)
    runs_t = rollouts.run_many([witness_state] * len(conf), conf)
    out_s = [failed(r) for r in runs_s]
    out_t = [failed(r) for r in runs_t]
    b = sum(fs and not ft for fs, ft in zip(out_s, out_t, strict=True))
    c = sum(ft and not fs for fs, ft in zip(out_s, out_t, strict=True))
    check("the discordant pairs reproduce", (b, c) == (evidence["b"], evidence["c"]))
    p = mcnemar_one_sided(b, c)
    check("the p-value reproduces", abs(p - evidence["p_value"]) <= 1e-12)
    check("the test rejects at the record's alpha", p <= evidence["alpha"])
    if conf:
        result.runs["bug"] = runs_s[0]
        result.runs["witness"] = runs_t[0]
