"""Early stopping in the oracles' scans (``OracleSettings.early_stop``) changes no verdict.

MMBug leaves out a candidate's remaining runs once it has failed as often as the pool
state (it cannot fail less often any more); a search that stops at its first hit leaves
out the candidates after one already accepted. On the toy domain, for generated master
seeds and pool states, each oracle alone reports the same findings with and without it,
on the one-at-a-time path, on a batching adapter without ``rollout_batch_until`` and on
one with it, and never runs more rollouts.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from pifuzz_dsl.engine.adapter import Run
from pifuzz_dsl.engine.campaign import CampaignOptions, build_oracle_context
from pifuzz_dsl.engine.executors import judge_state
from pifuzz_dsl.engine.fuzzer import PoolEntry
from pifuzz_dsl.engine.rollout import RunStop, single_rollout
from tests.fixtures.toy_domain import GreedyToyPolicy, ToyAdapter, toy_compiled


class BatchingToy(ToyAdapter):
    """A batching adapter without early stopping (the Highway case): runs whole batches."""

    def rollout_batch(self, states: list[Any], seeds: list[int], act: Any) -> list[Run]:
        return [single_rollout(self, act, s, r) for s, r in zip(states, seeds, strict=True)]


class StoppingToy(BatchingToy):
    """A batching adapter with ``rollout_batch_until`` (the replay base's case)."""

    def rollout_batch_until(self, states: list[Any], seeds: list[int], act: Any,
                            stop: RunStop) -> list[Run | None]:
        out: list[Run | None] = [None] * len(states)
        for i in range(len(states)):
            if stop.wanted(i):
                out[i] = single_rollout(self, act, states[i], seeds[i])
                stop.finished(i, out[i])  # type: ignore[arg-type]
        return out


def judged(adapter: ToyAdapter, oracle: str, seed: int, entries: list[PoolEntry],
           early: bool) -> tuple[list[Any], int]:
    context = build_oracle_context(
        toy_compiled(oracle_budget=30, phi_seeds=9, truncation="failure"), adapter,
        GreedyToyPolicy(), CampaignOptions(oracles=[oracle], master_seed=seed, chunk=8),
    )
    context.settings = dataclasses.replace(context.settings, early_stop=early)
    out = []
    for entry in entries:
        j = judge_state(context, [oracle], entry)
        out.append((j.verdicts, json.dumps(
            [[f.oracle, f.seed, f.evidence, adapter.state_to_json(f.bug_state),
              None if f.witness is None else adapter.state_to_json(f.witness.state)]
             for f in j.findings], sort_keys=True, default=str)))
    return out, context.rollouts.stats.rollouts


def pool(adapter: ToyAdapter, seed: int, n: int) -> list[PoolEntry]:
    rng = np.random.default_rng(seed)
    return [PoolEntry(index=i, state=adapter.random_init(rng), vector=np.zeros(1),
                      seed=int(rng.integers(2**31 - 1)), origin="init", walk="none")
            for i in range(n)]


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_early_stopping_reports_the_same_bugs(seed: int) -> None:
    for cls in (ToyAdapter, BatchingToy, StoppingToy):
        adapter = cls()
        entries = pool(adapter, seed, 12)
        for oracle in ("mmbug", "mmseedbugbasic"):
            early, n_early = judged(adapter, oracle, seed, entries, True)
            full, n_full = judged(adapter, oracle, seed, entries, False)
            assert early == full, (cls.__name__, oracle)
            assert n_early <= n_full


def test_early_stopping_leaves_out_rollouts_of_decided_candidates() -> None:
    """Over a few pools MMBug needs fewer rollouts (a refuted candidate stops early)."""
    saved = 0
    for seed in range(4):
        adapter = StoppingToy()
        entries = pool(adapter, seed, 12)
        _, n_early = judged(adapter, "mmbug", seed, entries, True)
        _, n_full = judged(adapter, "mmbug", seed, entries, False)
        saved += n_full - n_early
    assert saved > 0
