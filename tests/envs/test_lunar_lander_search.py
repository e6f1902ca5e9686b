"""LunarLander's bounded search: a found landing replays, budgets stop it, node budgets
make it deterministic.

The failing states are random initial states under a policy that never fires an engine
(always action 0): it crashes from every start, and gymnasium's heuristic pilot shows that
most of those crashes were avoidable.
"""

from __future__ import annotations

import numpy as np
import pytest

from envs.lunar_lander.adapter import LanderState, LunarLanderAdapter
from envs.lunar_lander.search import search_landing
from pifuzz_dsl.engine.adapter import BoundedSearch, Outcome, SearchBudget
from pifuzz_dsl.engine.rollout import single_rollout
from pifuzz_dsl.engine.search import replay_succeeds


def do_nothing(obs: np.ndarray) -> np.ndarray:
    return np.zeros(len(obs), dtype=np.int64)


@pytest.fixture(scope="module")
def adapter() -> LunarLanderAdapter:
    return LunarLanderAdapter()


@pytest.fixture(scope="module")
def failing(adapter: LunarLanderAdapter) -> list[tuple[LanderState, int, list[int]]]:
    rng = np.random.default_rng(0)
    cases = []
    for _ in range(3):
        state, seed = adapter.random_init(rng), int(rng.integers(1 << 30))
        run = single_rollout(adapter, do_nothing, state, seed)
        assert run.outcome is Outcome.FAILURE
        cases.append((state, seed, run.actions))
    return cases


def test_the_adapter_offers_bounded_search(adapter: LunarLanderAdapter) -> None:
    assert isinstance(adapter, BoundedSearch)


def test_found_landings_replay_to_success(adapter, failing) -> None:
    for state, seed, reference in failing:
        result = adapter.search_winning_actions(
            state, seed, SearchBudget(max_seconds=None, max_nodes=3000),
            act=do_nothing, reference=reference,
        )
        assert result.found and not result.exhausted, result.detail
        assert replay_succeeds(adapter, state, seed, result.actions)
        # ... and through a fresh adapter, from the state's JSON form.
        fresh = LunarLanderAdapter()
        again = fresh.state_from_json(adapter.state_to_json(state))
        assert replay_succeeds(fresh, again, seed, result.actions)
        fresh.close()


def test_a_tiny_budget_gives_no_answer(adapter, failing) -> None:
    state, seed, _ = failing[0]
    result = adapter.search_winning_actions(state, seed, SearchBudget(None, max_nodes=1))
    assert (result.found, result.exhausted, result.actions) == (False, False, None)
    assert result.nodes <= 1 and result.detail == "budget spent"
    quick = adapter.search_winning_actions(state, seed, SearchBudget(max_seconds=1e-6))
    assert not quick.found and not quick.exhausted


def test_node_budget_search_is_deterministic(adapter, failing) -> None:
    state, seed, reference = failing[0]
    budget = SearchBudget(max_seconds=None, max_nodes=3000)
    first = adapter.search_winning_actions(state, seed, budget, act=do_nothing,
                                           reference=reference)
    other = LunarLanderAdapter()
    second = other.search_winning_actions(state, seed, budget, act=do_nothing)
    other.close()
    assert first.found
    assert (first.actions, first.nodes, first.detail) == (
        second.actions, second.nodes, second.detail,
    )


def test_holds_only_search_finds_a_landing_too(adapter, failing) -> None:
    """Without the pilot macro, held actions ordered by the pilot's vote still land."""
    state, seed, _ = failing[1]
    result = search_landing(adapter, state, seed, SearchBudget(None, 3000), use_pilot=False)
    assert result.found and replay_succeeds(adapter, state, seed, result.actions)
    assert set(result.actions) <= {0, 1, 2, 3}


def test_an_imminent_crash_is_proven_unavoidable(adapter, failing) -> None:
    """Two steps before the do-nothing crash every sequence crashes: the final 1-step
    search covers all 4² of them, the only way ``exhausted`` becomes True."""
    state, seed, reference = failing[0]
    late = LanderState(reset_seed=state.reset_seed, actions=tuple(reference[:-2]))
    result = adapter.search_winning_actions(late, seed, SearchBudget(None, max_nodes=5000))
    assert (result.found, result.exhausted) == (False, True), result.detail
