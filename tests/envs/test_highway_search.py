"""Exact searches: solvable (fixed seed) and P*_φ (expectimax) against brute force and runs."""

from __future__ import annotations

import numpy as np
import pytest

from envs.highway.adapter import HighwayAdapter
from envs.highway.dynamics import Action, HighwayState, StepOutcome, step_scalar
from envs.highway.search import Expectimax, canonical_node
from pifuzz_dsl.engine.adapter import CandidateRejected
from tests.envs.highway_fixtures import load, walked_states


def _brute_force_solvable(s: HighwayState, seed: int, steps_left: int) -> bool:
    """Plain enumeration of all action sequences, no memo (only for short horizons)."""
    for a in Action:
        nxt, outcome = step_scalar(s, a, seed)
        if outcome == StepOutcome.SUCCESS:
            return True
        if (outcome == StepOutcome.RUNNING and steps_left > 1
                and _brute_force_solvable(nxt, seed, steps_left - 1)):
            return True
    return False


def _replay(s: HighwayState, seed: int, actions: list[int], max_steps: int) -> StepOutcome:
    assert 0 < len(actions) <= max_steps
    outcome = StepOutcome.RUNNING
    for a in actions:
        assert outcome == StepOutcome.RUNNING
        s, outcome = step_scalar(s, a, seed)
    return outcome


def _near_the_end(n: int, seed: int) -> list[HighwayState]:
    ad = HighwayAdapter()
    rng = np.random.default_rng(seed)
    out = []
    for s in walked_states(4 * n, seed=seed):
        view = ad.to_view(s)
        view["ego"]["cell"] = int(rng.integers(86, 98))
        view["ego"]["lane"] = int(rng.integers(0, 2))
        view["cars"] += [{"lane": int(rng.integers(0, 2)), "cell": int(rng.integers(80, 100)),
                          "speed": int(rng.integers(1, 6))} for _ in range(3)]
        try:
            out.append(ad.from_view(s, view))
        except CandidateRejected:
            continue
        if len(out) == n:
            break
    return out


def test_fixture_verdicts() -> None:
    ad = HighwayAdapter()
    assert not ad.solvable(load("blocked_unsolvable"), 0)
    assert ad.min_failure_probability(load("blocked_unsolvable")) == 1.0
    assert ad.solvable(load("empty_road"), 0)
    assert ad.min_failure_probability(load("empty_road")) == 0.0
    s = load("needs_lane_change")
    actions = ad.winning_actions(s, 4)
    assert actions is not None and actions[:2] != [Action.KEEP, Action.KEEP]
    assert _replay(s, 4, actions, ad.max_steps) == StepOutcome.SUCCESS


def test_solvable_agrees_with_brute_force() -> None:
    ad = HighwayAdapter()
    verdicts = []
    for i, s in enumerate(_near_the_end(60, seed=3)):
        expected = _brute_force_solvable(s, i, steps_left=ad.max_steps)
        assert ad.solvable(s, i) == expected
        verdicts.append(expected)
    assert any(verdicts) and not all(verdicts)


def test_witnesses_replay_and_horizon_binds() -> None:
    ad = HighwayAdapter()
    n_solvable = 0
    for i, s in enumerate(walked_states(80, seed=6)):
        actions = ad.winning_actions(s, 1000 + i)
        if actions is not None:
            n_solvable += 1
            assert _replay(s, 1000 + i, actions, ad.max_steps) == StepOutcome.SUCCESS
    assert n_solvable > 40
    short = HighwayAdapter(max_steps=5)  # 89 cells cannot be driven in 5 steps
    assert not short.solvable(load("empty_road"), 0)
    assert short.min_failure_probability(load("empty_road")) == 0.0  # truncation ≠ failure
    assert short.min_failure_probability(load("blocked_unsolvable")) == 1.0


def test_pstar_zero_and_one_are_seed_free_verdicts() -> None:
    """P* = 0 ⇒ an adaptive policy never fails ⇒ every seed is solvable; P* = 1 ⇒ every run
    fails ⇒ no seed is solvable (a clairvoyant plan is at least as good as any policy)."""
    ad = HighwayAdapter()
    seen = set()
    for s in walked_states(60, seed=8):
        p = ad.min_failure_probability(s)
        assert 0.0 <= p <= 1.0
        if p in (0.0, 1.0):
            seen.add(p)
            assert all(ad.solvable(s, r) == (p == 0.0) for r in range(30))
    assert seen == {0.0, 1.0}


@pytest.mark.parametrize("name", ["fractional_pstar_0", "fractional_pstar_1"])
def test_fractional_pstar_matches_runs(name: str) -> None:
    """Clairvoyant ≤ optimal ≤ any policy: the fraction of unsolvable seeds is at most P*, and
    the expectimax policy, run under many seeds, fails at rate ≈ P*."""
    ad = HighwayAdapter()
    s = load(name)
    p = ad.min_failure_probability(s)
    assert 0.0 < p < 1.0
    n = 400
    sigma = np.sqrt(p * (1 - p) / n)
    unsolvable = np.mean([not ad.solvable(s, r) for r in range(n)])
    assert unsolvable <= p + 4 * sigma
    planner = Expectimax()
    failures = 0
    keep_going_failures = 0
    for r in range(n):
        cur, outcome, k = s, StepOutcome.RUNNING, 0
        while outcome == StepOutcome.RUNNING and k < ad.max_steps:
            cur, outcome = step_scalar(cur, planner.best_action(cur, ad.max_steps - k), r)
            k += 1
        failures += outcome == StepOutcome.CRASH
        cur, outcome = s, StepOutcome.RUNNING
        while outcome == StepOutcome.RUNNING:
            cur, outcome = step_scalar(cur, Action.KEEP, r)
        keep_going_failures += outcome == StepOutcome.CRASH
    assert abs(failures / n - p) <= 4 * sigma
    assert failures >= np.sum(unsolvable * n) - 1e-9  # a plan per seed beats any policy
    assert keep_going_failures / n >= p - 4 * sigma


def test_canonical_node_ignores_slots_time_and_harmless_cars() -> None:
    ad = HighwayAdapter()
    s = load("waiting_cars")
    view = ad.to_view(s)
    view["cars"] = list(reversed(view["cars"]))
    for car in view["cars"]:
        car.pop("_slot")
    shuffled = ad.from_view(s, view)
    assert canonical_node(shuffled, 50) == canonical_node(s, 50)
    later = ad.state_from_json({**ad.state_to_json(s), "t": s.t + 11})
    assert canonical_node(later, 50) == canonical_node(s, 50)
    view = ad.to_view(s)
    view["cars"].append({"lane": 1, "cell": s.ego_cell - 3, "speed": 1})  # slow, behind
    assert canonical_node(ad.from_view(s, view), 50) == canonical_node(s, 50)
    assert ad.min_failure_probability(ad.from_view(s, view)) == ad.min_failure_probability(s)
