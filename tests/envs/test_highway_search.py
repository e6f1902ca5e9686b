"""Exact searches: solvable (fixed seed) and P*_φ (expectimax) against brute force and runs."""

from __future__ import annotations

import functools
import itertools

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from envs.highway.adapter import HighwayAdapter
from envs.highway.dynamics import (
    ON,
    TRAFFIC_ENTRY,
    TRAFFIC_STOCHASTIC,
    WAITING,
    Action,
    HighwayState,
    StepOutcome,
    advance,
    entry_table,
    make_state,
    step_scalar,
)
from envs.highway.search import (
    ExactValueUnavailable,
    Expectimax,
    StochasticExpectimax,
    canonical_node,
    canonical_node_stochastic,
    min_failure_probability,
    winning_actions,
)
from pifuzz_dsl.engine.adapter import CandidateRejected
from tests.envs.highway_fixtures import load, walked_states


def _brute_force_solvable(s: HighwayState, seed: int, steps_left: int,
                          traffic: str = TRAFFIC_ENTRY) -> bool:
    """Plain enumeration of all action sequences, no memo (only for short horizons)."""
    for a in Action:
        nxt, outcome = step_scalar(s, a, seed, traffic)
        if outcome == StepOutcome.SUCCESS:
            return True
        if (outcome == StepOutcome.RUNNING and steps_left > 1
                and _brute_force_solvable(nxt, seed, steps_left - 1, traffic)):
            return True
    return False


def _replay(s: HighwayState, seed: int, actions: list[int], max_steps: int,
            traffic: str = TRAFFIC_ENTRY) -> StepOutcome:
    assert 0 < len(actions) <= max_steps
    outcome = StepOutcome.RUNNING
    for a in actions:
        assert outcome == StepOutcome.RUNNING
        s, outcome = step_scalar(s, a, seed, traffic)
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


# -- stochastic traffic (pifuzz/Highway-v1) ------------------------------------------------


@st.composite
def end_states(draw: st.DrawFn) -> HighwayState:
    """The agent in the last cells of the road, a few cars near it, maybe one waiting: a
    tree that plain enumeration of all 100 re-entry cells can still value."""
    ego = (draw(st.integers(0, 1)), draw(st.integers(88, 97)), draw(st.integers(2, 4)))
    car = st.tuples(st.integers(0, 1), st.integers(78, 99), st.integers(1, 5)).filter(
        lambda c: (c[0], c[1]) != (ego[0], ego[1]))
    cars = draw(st.lists(car, max_size=4))
    waiting = draw(st.lists(st.tuples(st.integers(0, 1), st.integers(1, 5)), max_size=1))
    return make_state(ego, cars, waiting, t=draw(st.integers(0, 9)))


def _exact(s: HighwayState, horizon: int) -> float:
    """``StochasticExpectimax`` with room enough for the small trees of these tests."""
    return StochasticExpectimax(budget=10**6).value(canonical_node_stochastic(s, horizon))


@functools.cache
def _naive_pstar(s: HighwayState, remaining: int) -> float:
    """P*_φ by plain expectimax over raw states: every waiting car's 100 equally likely
    cells enumerated, the exclusion zone read from the dynamics' table (independent of
    ``StochasticExpectimax``'s canonical nodes, timers and merged children)."""
    best = 1.0
    for a in Action:
        nxt, outcome = advance(s, a)
        if outcome == StepOutcome.CRASH:
            continue
        if outcome == StepOutcome.SUCCESS or remaining <= 1:
            return 0.0
        waiting = [j for j in range(len(nxt.status)) if nxt.status[j] == WAITING]
        total = 0.0
        for cells in itertools.product(range(100), repeat=len(waiting)):
            status, cell = list(nxt.status), list(nxt.cell)
            for j, c in zip(waiting, cells, strict=True):
                if entry_table()[nxt.ego_speed, nxt.speed[j], min(nxt.ego_cell, 104), c]:
                    status[j], cell[j] = ON, c
            child = HighwayState(t=0, ego_lane=nxt.ego_lane, ego_cell=nxt.ego_cell,
                                 ego_speed=nxt.ego_speed, status=tuple(status),
                                 lane=nxt.lane, cell=tuple(cell), speed=nxt.speed)
            total += _naive_pstar(child, remaining - 1) / 100 ** len(waiting)
        best = min(best, total)
    return best


def _leaving(s: HighwayState, horizon: int) -> int:
    """Cars that wait or may leave the road within ``horizon`` steps (each multiplies the
    plain enumeration by 100 per step)."""
    return sum(st == WAITING or (st == ON and c + (w + 1) * horizon >= 100)
               for st, c, w in zip(s.status, s.cell, s.speed, strict=True))


@settings(max_examples=30, deadline=None)
@given(s=end_states(), horizon=st.integers(1, 3))
def test_stochastic_pstar_matches_plain_enumeration(s: HighwayState, horizon: int) -> None:
    assume(_leaving(s, horizon) <= 2)
    assert _exact(s, horizon) == pytest.approx(_naive_pstar(s, horizon), abs=1e-12)


def test_stochastic_pstar_seed_free_verdicts() -> None:
    """A state no action survives is 1 under any traffic; an empty road is 0."""
    assert min_failure_probability(load("blocked_unsolvable"), 50, TRAFFIC_STOCHASTIC) == 1.0
    assert min_failure_probability(load("empty_road"), 50, TRAFFIC_STOCHASTIC) == 0.0


def test_stochastic_pstar_beyond_the_budget_is_refused_not_guessed() -> None:
    s = make_state((1, 20, 2), [(1, 30, 1), (1, 60, 1), (0, 40, 5), (1, 90, 1)],
                   waiting=[(1, 1), (0, 5)])
    with pytest.raises(ExactValueUnavailable, match="node values"):
        StochasticExpectimax(budget=50).value(canonical_node_stochastic(s, 50))
    assert isinstance(ExactValueUnavailable("x"), NotImplementedError)


@settings(max_examples=40, deadline=None)
@given(s=end_states(), seed=st.integers(0, 2**64 - 1))
def test_stochastic_solvable_agrees_with_brute_force(s: HighwayState, seed: int) -> None:
    """Per seed the run is deterministic given the actions: the memoised search is exact."""
    found = winning_actions(s, seed, 5, TRAFFIC_STOCHASTIC)
    assert (found is not None) == _brute_force_solvable(s, seed, 5, TRAFFIC_STOCHASTIC)
    if found is not None:
        assert _replay(s, seed, found, 5, TRAFFIC_STOCHASTIC) == StepOutcome.SUCCESS


@settings(max_examples=10, deadline=None)
@given(s=end_states())
def test_stochastic_per_seed_optimum_is_below_pstar(s: HighwayState) -> None:
    assume(_leaving(s, 3) <= 1)
    """The per-seed optimum (PerfectBug's) is clairvoyant: over many seeds its failure
    share stays at most P*_φ, up to sampling error."""
    p = _exact(s, 3)
    unsolvable = np.mean([winning_actions(s, r, 3, TRAFFIC_STOCHASTIC) is None
                          for r in range(200)])
    assert unsolvable <= p + 4 * np.sqrt(max(p, 1e-2) / 200)
