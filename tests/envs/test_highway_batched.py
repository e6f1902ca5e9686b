"""The batched rollout kernel (envs/highway/batched.py) against the one-at-a-time loop:
the same runs on any state (waiting and stacked cars included), seed, horizon, traffic law
and policy, and the policy called once per distinct observation of a step."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from envs.highway.adapter import HighwayAdapter
from envs.highway.batched import DISTINCT_MIN, run_batch
from envs.highway.dynamics import (
    MAX_CARS,
    TRAFFIC_ENTRY,
    TRAFFIC_STOCHASTIC,
    HighwayState,
    make_state,
)
from envs.highway.observation import OBS_SIZE, observe
from pifuzz_dsl.engine.adapter import Outcome, Run
from tests.envs.highway_fixtures import fixture_names, load, walked_states


class IntPolicy:
    """A deterministic policy of the observation row alone, in integer arithmetic (exact
    whatever the batch: no float matmul whose rounding could depend on the batch size)."""

    def __init__(self, seed: int) -> None:
        self.w = np.random.default_rng(seed).integers(-7, 8, size=OBS_SIZE - 1)
        self.calls: list[int] = []

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        self.calls.append(len(obs))
        occupied = (obs[:, :-1] > 0.5).astype(np.int64)
        dist = np.rint(obs[:, -1].astype(np.float64) * 100).astype(np.int64)
        return (occupied @ self.w + 3 * dist) % 5


@st.composite
def highway_states(draw: st.DrawFn) -> HighwayState:
    """Any valid state: the agent anywhere, cars of any lane and speed on the road
    (stacked cells included, as re-entry makes them), some waiting, any clock."""
    ego = (draw(st.integers(0, 1)), draw(st.integers(0, 99)), draw(st.integers(2, 4)))
    car = st.tuples(st.integers(0, 1), st.integers(0, 99), st.integers(1, 5)).filter(
        lambda c: (c[0], c[1]) != (ego[0], ego[1]))
    cars = draw(st.lists(car, max_size=12))
    waiting = draw(st.lists(st.tuples(st.integers(0, 1), st.integers(1, 5)),
                            max_size=MAX_CARS - len(cars)))
    return make_state(ego, cars, waiting, t=draw(st.integers(0, 60)))


def _one_at_a_time(ad: HighwayAdapter, states: list[HighwayState], seeds: list[int],
                   act: IntPolicy) -> list:
    return [ad.inner.rollout(s, r, act) for s, r in zip(states, seeds, strict=True)]


@settings(max_examples=60, deadline=None)
@given(
    states=st.lists(highway_states(), min_size=1, max_size=6),
    repeats=st.integers(1, 6),
    seed=st.integers(0, 2**64 - 1),
    max_steps=st.sampled_from([1, 3, 50]),
    traffic=st.sampled_from([TRAFFIC_ENTRY, TRAFFIC_STOCHASTIC]),
    policy_seed=st.integers(0, 50),
)
def test_batched_runs_are_the_one_at_a_time_runs(
    states: list[HighwayState], repeats: int, seed: int, max_steps: int, traffic: str,
    policy_seed: int,
) -> None:
    """Each state under several seeds (so batches of DISTINCT_MIN rows and more, with
    repeated observations, take the distinct-rows path too)."""
    ad = HighwayAdapter(max_steps=max_steps, traffic=traffic)
    pairs = [(s, (seed + 7919 * k) % 2**64) for s in states for k in range(repeats)]
    pairs += pairs[: DISTINCT_MIN]  # the very same (state, seed) again
    batch_states = [s for s, _ in pairs]
    seeds = [r for _, r in pairs]
    batched = ad.rollout_batch(batch_states, seeds, IntPolicy(policy_seed))
    assert batched == _one_at_a_time(ad, batch_states, seeds, IntPolicy(policy_seed))


@pytest.mark.parametrize("traffic", [TRAFFIC_ENTRY, TRAFFIC_STOCHASTIC])
def test_walked_and_fixture_states_match_under_many_seeds(traffic: str) -> None:
    ad = HighwayAdapter(traffic=traffic)
    states = walked_states(40, seed=3) + [load(n) for n in fixture_names()]
    rng = np.random.default_rng(5)
    batch_states = [s for s in states for _ in range(3)]
    seeds = [int(x) for x in rng.integers(0, 2**63, size=len(batch_states))]
    batched = ad.rollout_batch(batch_states, seeds, IntPolicy(1))
    assert batched == _one_at_a_time(ad, batch_states, seeds, IntPolicy(1))


def test_the_policy_sees_each_distinct_observation_of_a_step_once() -> None:
    """One state under 40 seeds: the first step's 40 observations are one row; later
    steps have at most as many rows as live runs, and the runs are still the single ones."""
    s = walked_states(1, seed=11)[0]
    states, seeds = [s] * 40, list(range(40))
    policy = IntPolicy(2)
    runs = HighwayAdapter(traffic=TRAFFIC_STOCHASTIC).rollout_batch(states, seeds, policy)
    assert policy.calls[0] == 1
    assert runs == _one_at_a_time(HighwayAdapter(traffic=TRAFFIC_STOCHASTIC), states, seeds,
                                  IntPolicy(2))
    # a small batch calls the policy on every row
    small = IntPolicy(2)
    HighwayAdapter().rollout_batch([s] * (DISTINCT_MIN - 1), list(range(DISTINCT_MIN - 1)),
                                   small)
    assert small.calls[0] == DISTINCT_MIN - 1


def test_the_observations_handed_to_the_policy_are_observe_of_the_states() -> None:
    states = walked_states(30, seed=2) + [load(n) for n in fixture_names()]
    seen: list[np.ndarray] = []

    def act(obs: np.ndarray) -> np.ndarray:
        if not seen:
            seen.append(obs.copy())
        return np.zeros(len(obs), dtype=np.int64)

    run_batch(states, np.arange(len(states), dtype=np.uint64), act, 1, TRAFFIC_STOCHASTIC)
    expected = np.stack([observe(s) for s in states])
    distinct = np.unique(expected, axis=0)
    assert np.array_equal(np.unique(seen[0], axis=0), distinct)


def test_a_policy_that_answers_badly_is_a_clear_error() -> None:
    s = load(fixture_names()[0])
    with pytest.raises(ValueError, match="2 actions for 1 runs"):
        run_batch([s], np.zeros(1, np.uint64), lambda o: np.zeros(2, np.int64), 5)
    with pytest.raises(ValueError, match="actions must be in"):
        run_batch([s], np.zeros(1, np.uint64), lambda o: np.full(1, 7), 5)


class GroupStop:
    """A ``RunStop`` like MMBug's: runs in groups of ``n`` (a candidate's seeds); a group
    is dropped once ``limit`` of its runs failed."""

    def __init__(self, n: int, limit: int) -> None:
        self.n, self.limit = n, limit
        self.failures: dict[int, int] = {}
        self.told: list[int] = []

    def wanted(self, i: int) -> bool:
        return self.failures.get(i // self.n, 0) < self.limit

    def finished(self, i: int, run: Run) -> None:
        self.told.append(i)
        if run.outcome is not Outcome.SUCCESS:
            self.failures[i // self.n] = self.failures.get(i // self.n, 0) + 1


@settings(max_examples=40, deadline=None)
@given(
    states=st.lists(highway_states(), min_size=1, max_size=5),
    n=st.integers(1, 8),
    limit=st.integers(1, 3),
    seed=st.integers(0, 2**64 - 1),
    traffic=st.sampled_from([TRAFFIC_ENTRY, TRAFFIC_STOCHASTIC]),
)
def test_rollout_batch_until_leaves_out_only_unwanted_runs(
    states: list[HighwayState], n: int, limit: int, seed: int, traffic: str
) -> None:
    """Every run returned is the one-at-a-time run, each is told to the stop once, and a
    run is left out only when its group stopped wanting it."""
    ad = HighwayAdapter(traffic=traffic)
    batch = [s for s in states for _ in range(n)]
    seeds = [(seed + 104729 * k) % 2**64 for k in range(len(batch))]
    stop = GroupStop(n, limit)
    out = ad.rollout_batch_until(batch, seeds, IntPolicy(3), stop)
    reference = _one_at_a_time(ad, batch, seeds, IntPolicy(3))
    assert sorted(stop.told) == [i for i, run in enumerate(out) if run is not None]
    for i, run in enumerate(out):
        if run is None:
            assert not stop.wanted(i)
        else:
            assert run == reference[i]
    everything = GroupStop(n, 10**6)
    assert ad.rollout_batch_until(batch, seeds, IntPolicy(3), everything) == reference


def test_mmbug_with_early_stopping_finds_the_same_bugs_with_fewer_runs() -> None:
    """The batched Highway path with and without early stopping: the same findings on a
    small pool of the shipped spec and policy, and fewer rollouts with it."""
    import dataclasses
    import json

    from pifuzz_dsl.engine import bench
    from pifuzz_dsl.engine.campaign import CampaignOptions, build_oracle_context
    from pifuzz_dsl.engine.executors import judge_state

    compiled, adapter, policy = bench._load(bench.domain("highway"),
                                            {"oracle_budget": 40, "phi_seeds": 10})
    fuzzer = bench._fuzzer(compiled, adapter, policy, 3)
    bench._grow(fuzzer, 6, 1200)
    results = {}
    for early in (True, False):
        context = build_oracle_context(compiled, adapter, policy,
                                       CampaignOptions(oracles=["mmbug"], master_seed=3))
        context.settings = dataclasses.replace(context.settings, early_stop=early)
        judged = [judge_state(context, ["mmbug"], e) for e in fuzzer.pool]
        results[early] = (
            json.dumps([[j.verdicts, [(f.evidence, adapter.state_to_json(f.witness.state))
                                      for f in j.findings if f.witness]] for j in judged],
                       sort_keys=True, default=str),
            context.rollouts.stats.rollouts,
        )
    assert results[True][0] == results[False][0]
    assert results[True][1] < results[False][1], results
