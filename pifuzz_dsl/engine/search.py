"""How many of a campaign's failures were avoidable: a bounded search per bug record.

FailureSeedBug reports every failing run, avoidable or not. On a domain with an exact
search the perfect oracles separate the two; elsewhere an adapter with the optional
``BoundedSearch`` capability can look for a winning action sequence from each failing
(state, seed) within a budget, as the paper's 15-minute depth-first search did on
LunarLander. Each record ends in one of three verdicts:

* ``avoidable`` — the search returned actions, and replaying them from the state under
  the seed through the plain adapter interface reached ``Outcome.SUCCESS`` (the driver
  never trusts a search's word for it);
* ``unavoidable`` — the search covered its whole space (``exhausted``) without a win:
  a proof, available only from exact searches;
* ``undecided`` — neither (budget spent, or a search that cannot be complete).

Under a node budget alone the verdicts are a function of the campaign; a time budget
stops each search wherever the machine's speed puts it.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from pifuzz_dsl.engine.adapter import (
    ActFn,
    BoundedSearch,
    EnvAdapter,
    Outcome,
    SearchBudget,
    SearchResult,
)
from pifuzz_dsl.engine.store import BUGS_FILE, read_jsonl

SEARCH_FILE = "search.json"
VERDICTS = ("avoidable", "unavoidable", "undecided")


class SearchUnavailable(Exception):
    """The campaign's adapter offers no ``BoundedSearch``, or its records cannot be searched."""


@dataclass
class RecordVerdict:
    """The search's answer for one bug record."""

    line: int
    """0-based line of the record in bugs.jsonl."""
    id: str | None
    pool_index: int | None
    seed: int
    verdict: str
    found: bool
    verified: bool | None
    """Did the found actions replay to SUCCESS? ``None`` when nothing was found."""
    exhausted: bool
    nodes: int
    elapsed_s: float
    detail: str
    actions: list[Any] | None
    perfectseedbug: bool | None = None
    """Whether the campaign's PerfectSeedBug flagged the same (pool state, seed), when the
    campaign ran that oracle (a ground-truth cross-check)."""


@dataclass
class SearchSummary:
    oracle: str
    budget: dict[str, Any]
    records: list[RecordVerdict] = field(default_factory=list)
    oracle_records: int = 0
    """Unique records of the oracle in the campaign (``searched`` may be fewer: --limit)."""
    seconds: float = 0.0

    def count(self, verdict: str) -> int:
        return sum(r.verdict == verdict for r in self.records)

    def totals(self) -> dict[str, Any]:
        n = len(self.records)
        return {
            "oracle_records": self.oracle_records,
            "searched": n,
            "shown_avoidable": self.count("avoidable"),
            "proven_unavoidable": self.count("unavoidable"),
            "undecided": self.count("undecided"),
            "unverified_finds": sum(r.found and not r.verified for r in self.records),
            "share_shown_avoidable": self.count("avoidable") / n if n else None,
            "share_proven_unavoidable": self.count("unavoidable") / n if n else None,
            "seconds": round(self.seconds, 3),
        }

    def to_json(self) -> dict[str, Any]:
        return {
            "oracle": self.oracle,
            "budget": self.budget,
            "deterministic": self.budget.get("max_seconds") is None,
            "totals": self.totals(),
            "records": [asdict(r) for r in self.records],
        }


def replay_succeeds(adapter: EnvAdapter, state: Any, seed: int, actions: Sequence[Any]) -> bool:
    """Do ``actions`` from ``state`` under ``seed`` end in SUCCESS exactly at their last
    step (not earlier, not later), within the adapter's horizon?"""
    if not actions or len(actions) > adapter.max_steps:
        return False
    adapter.set_state(state)
    adapter.set_seed(seed)
    for i, action in enumerate(actions):
        outcome = adapter.step(action).outcome
        if outcome is not None:
            return outcome is Outcome.SUCCESS and i == len(actions) - 1
    return False


def searchable_records(root: Path, oracle: str) -> list[tuple[int, dict[str, Any]]]:
    """The unique seed-bug records of ``oracle`` with their line numbers, in file order."""
    records = read_jsonl(root / BUGS_FILE)
    chosen = [
        (line, r)
        for line, r in enumerate(records)
        if r.get("oracle") == oracle and r.get("unique", True) and r.get("duplicate_of") is None
    ]
    seedless = [r.get("id", f"line {line}") for line, r in chosen if r.get("seed") is None]
    if seedless:
        raise SearchUnavailable(
            f"{oracle} records carry no seed (e.g. {seedless[0]}): only seed-bug oracles "
            "have a fixed-seed failure to search from"
        )
    return chosen


def search_records(
    adapter: EnvAdapter,
    act: ActFn | None,
    records: Sequence[tuple[int, dict[str, Any]]],
    budget: SearchBudget,
    *,
    oracle: str,
    perfect: set[tuple[Any, Any]] | None = None,
    on_record: Callable[[RecordVerdict], None] | None = None,
) -> SearchSummary:
    """Search every record; ``on_record`` is told after each (for a progress display)."""
    if not isinstance(adapter, BoundedSearch):
        raise SearchUnavailable(
            f"the adapter {type(adapter).__name__} offers no bounded search "
            "(BoundedSearch.search_winning_actions)"
        )
    summary = SearchSummary(oracle, {"max_seconds": budget.max_seconds,
                                     "max_nodes": budget.max_nodes})
    summary.oracle_records = len(records)
    start = time.perf_counter()
    for line, record in records:
        state = adapter.state_from_json(record["state"])
        seed = int(record["seed"])
        reference = (record.get("evidence") or {}).get("actions")
        result: SearchResult = adapter.search_winning_actions(
            state, seed, budget, act=act, reference=reference
        )
        verified = None
        if result.found:
            verified = result.actions is not None and replay_succeeds(
                adapter, state, seed, result.actions
            )
        if result.found and verified:
            verdict = "avoidable"
        elif result.exhausted and not result.found:
            verdict = "unavoidable"
        else:
            verdict = "undecided"
        key = (record.get("pool_index"), record.get("seed"))
        item = RecordVerdict(
            line=line,
            id=record.get("id"),
            pool_index=record.get("pool_index"),
            seed=seed,
            verdict=verdict,
            found=result.found,
            verified=verified,
            exhausted=result.exhausted,
            nodes=result.nodes,
            elapsed_s=round(result.elapsed_s, 4),
            detail=result.detail,
            actions=result.actions,
            perfectseedbug=None if perfect is None else key in perfect,
        )
        summary.records.append(item)
        if on_record is not None:
            on_record(item)
    summary.seconds = time.perf_counter() - start
    return summary


def perfect_flags(root: Path, oracles_run: Sequence[str]) -> set[tuple[Any, Any]] | None:
    """(pool_index, seed) pairs PerfectSeedBug flagged, if the campaign ran it."""
    if "perfectseedbug" not in oracles_run:
        return None
    records = read_jsonl(root / BUGS_FILE)
    return {(r.get("pool_index"), r.get("seed")) for r in records
            if r.get("oracle") == "perfectseedbug"}
