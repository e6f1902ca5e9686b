"""The generic gymnasium adapter end to end on a real env: FrozenLake-v1 (4x4, slippery)
through the 35-line fixture adapter in ``tests/fixtures/domains/frozen_lake``.

What an oracle's verdict rests on is pinned here: a state and a seed fix a run exactly
(again, after a JSON round trip, in a fresh adapter); a hole added where the replayed
episode went is rejected, one added elsewhere leaves the prefix as it was; an edit the
env does not realise is rejected; batched runs are the one-at-a-time runs."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pifuzz_dsl.domain import ViewError, wrap
from pifuzz_dsl.domain.gym_adapter import GymAdapter
from pifuzz_dsl.engine.adapter import (
    BatchedRollouts,
    CandidateRejected,
    EnvAdapter,
    ExhaustiveSearch,
    Run,
)
from pifuzz_dsl.engine.rollout import single_rollout
from tests.fixtures.domains.frozen_lake.adapter import FrozenLakeAdapter
from tests.fixtures.domains.frozen_lake.policy import act

SEEDS = st.integers(0, 2**31 - 2)
SETTINGS = settings(max_examples=20, deadline=None)


@pytest.fixture(scope="module")
def adapter() -> EnvAdapter:
    a = wrap(FrozenLakeAdapter())
    yield a
    a.close()


def noisy(rng: np.random.Generator) -> Any:
    """A policy that sometimes errs (so prefixes wander), from its own generator."""
    def pick(obs: np.ndarray) -> np.ndarray:
        actions = act(obs)
        flip = rng.random(len(actions)) < 0.3
        return np.where(flip, rng.integers(0, 4, len(actions)), actions)
    return pick


def walked(adapter: EnvAdapter, init: int, steps: int) -> tuple[Any, list[int]]:
    """A state ``steps`` policy steps into an episode (fewer if it would end) and the cells
    its replayed prefix visits, the start cell first."""
    rng = np.random.default_rng(init)
    state = adapter.random_init(rng)
    adapter.set_state(state)
    adapter.set_seed(int(rng.integers(2**31)))
    cells = [int(adapter.observe())]
    pick = noisy(rng)
    for _ in range(steps):
        result = adapter.step(pick(adapter.observe()[None])[0])
        if result.outcome is not None:
            break
        state = adapter.get_state()
        cells.append(int(result.observation))
    return state, cells


def runs_of(adapter: EnvAdapter, state: Any, seed: int) -> tuple[Run, list[int]]:
    """The run and the cells it visits (the observations step by step)."""
    run = single_rollout(adapter, act, state, seed)
    adapter.set_state(state)
    adapter.set_seed(seed)
    cells = [int(adapter.step(a).observation) for a in run.actions]
    return run, cells


@SETTINGS
@given(SEEDS, st.integers(1, 8))
def test_a_snapshot_restores_what_the_live_run_showed(adapter: EnvAdapter, init: int,
                                                      steps: int) -> None:
    _, cells = walked(adapter, init, steps)
    rng = np.random.default_rng(init)
    adapter.set_state(adapter.random_init(rng))
    adapter.set_seed(int(rng.integers(2**31)))
    pick = noisy(rng)
    for cell in cells[1:]:
        adapter.step(pick(adapter.observe()[None])[0])
        snapshot = adapter.get_state()
        assert int(adapter.observe()) == cell
        fresh = wrap(FrozenLakeAdapter())
        try:
            fresh.set_state(fresh.state_from_json(adapter.state_to_json(snapshot)))
            assert int(fresh.observe()) == cell
            assert fresh.to_view(snapshot)["agent"] == dict(zip(("row", "col"), divmod(cell, 4),
                                                                strict=True))
        finally:
            fresh.close()
        adapter.set_state(snapshot)  # the live run goes on from its own snapshot


@SETTINGS
@given(SEEDS, st.integers(0, 6), SEEDS, SEEDS)
def test_a_state_and_a_seed_fix_the_run_everywhere(adapter: EnvAdapter, init: int, steps: int,
                                                   seed: int, other: int) -> None:
    state, _ = walked(adapter, init, steps)
    first = runs_of(adapter, state, seed)
    single_rollout(adapter, act, state, other)  # another run in between
    assert runs_of(adapter, state, seed) == first
    data = json.loads(json.dumps(adapter.state_to_json(state)))
    assert adapter.state_from_json(data) == state
    assert runs_of(adapter, adapter.state_from_json(data), seed) == first
    fresh = wrap(FrozenLakeAdapter())
    try:
        assert runs_of(fresh, fresh.state_from_json(data), seed) == first
    finally:
        fresh.close()


def test_the_seed_decides_the_slippery_moves(adapter: EnvAdapter) -> None:
    state, _ = walked(adapter, 1, 0)
    runs = {tuple(runs_of(adapter, state, seed)[1]) for seed in range(12)}
    assert len(runs) > 1


def _with_hole(adapter: EnvAdapter, state: Any, row: int, col: int) -> dict[str, Any]:
    view = adapter.to_view(state)
    view["holes"].append({"row": row, "col": col})
    return view


@SETTINGS
@given(SEEDS, st.integers(1, 8))
def test_a_hole_where_the_episode_went_is_rejected_and_elsewhere_accepted(
        adapter: EnvAdapter, init: int, steps: int) -> None:
    state, cells = walked(adapter, init, steps)
    view = adapter.to_view(state)
    holes = {(h["row"], h["col"]) for h in view["holes"]}
    visited = {divmod(c, 4) for c in cells}
    for row, col in sorted(visited - {(0, 0)}):
        with pytest.raises(CandidateRejected, match="changes the replayed episode"):
            adapter.from_view(state, _with_hole(adapter, state, row, col))
    free = [(r, c) for r in range(4) for c in range(4)
            if (r, c) not in holes | visited | {(3, 3)}]
    for row, col in free:
        candidate = adapter.from_view(state, _with_hole(adapter, state, row, col))
        assert candidate != state and len(candidate.actions) == len(state.actions)
        got = adapter.to_view(candidate)
        assert got["agent"] == view["agent"]
        assert {"row": row, "col": col} in got["holes"]
        seed = init + row
        assert runs_of(adapter, candidate, seed) == runs_of(wrap(FrozenLakeAdapter()),
                                                            candidate, seed)


def test_edits_the_schema_or_the_env_refuse_are_rejected(adapter: EnvAdapter) -> None:
    state, _ = walked(adapter, 3, 2)
    view = adapter.to_view(state)
    view["agent"]["col"] = (view["agent"]["col"] + 1) % 4
    with pytest.raises(ViewError, match=r"^agent\.col: is read-only"):
        adapter.from_view(state, view)
    view = adapter.to_view(state)
    view["holes"].append(dict(view["holes"][0]))  # the env has one hole per cell
    with pytest.raises(CandidateRejected, match="does not realise the edit"):
        adapter.from_view(state, view)
    with pytest.raises(CandidateRejected, match="start or the goal"):
        adapter.from_view(state, _with_hole(adapter, state, 3, 3))
    view = adapter.to_view(state)
    view["holes"][0]["row"] = 4
    with pytest.raises(ViewError, match=r"^holes\[0\]\.row"):
        adapter.from_view(state, view)


def test_removing_every_hole_keeps_the_prefix(adapter: EnvAdapter) -> None:
    state, _ = walked(adapter, 5, 4)
    view = adapter.to_view(state)
    view["holes"] = []
    candidate = adapter.from_view(state, view)
    assert adapter.to_view(candidate)["holes"] == []
    assert adapter.to_view(candidate)["agent"] == adapter.to_view(state)["agent"]


@settings(max_examples=5, deadline=None)
@given(SEEDS)
def test_batched_runs_are_the_one_at_a_time_runs(adapter: EnvAdapter, init: int) -> None:
    assert isinstance(adapter, BatchedRollouts) and not isinstance(adapter, ExhaustiveSearch)
    states = [walked(adapter, init + i, i % 5)[0] for i in range(12)]
    view = adapter.to_view(states[0])
    view["holes"] = view["holes"][1:]
    states.append(adapter.from_view(states[0], view))  # a parked candidate among them
    seeds = [init % 1000 + i for i in range(len(states))]
    batched = adapter.rollout_batch(states, seeds, act)
    fresh = wrap(FrozenLakeAdapter())
    try:
        assert batched == [single_rollout(fresh, act, s, r) for s, r in zip(states, seeds,
                                                                              strict=True)]
    finally:
        fresh.close()


def test_recorded_states_are_checked_at_the_boundary(adapter: EnvAdapter) -> None:
    good = adapter.state_to_json(walked(adapter, 7, 3)[0])
    for bad in ({**good, "reset_seed": -1}, {**good, "actions": [0, 4]},
                {**good, "actions": [True]}, {**good, "extra": 1}, [1, 2]):
        with pytest.raises(ValueError, match="not a FrozenLakeAdapter state"):
            adapter.state_from_json(bad)


def test_render_draws_the_env(adapter: EnvAdapter) -> None:
    image = adapter.render(walked(adapter, 8, 2)[0])
    assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3
    assert image.std() > 0


def test_a_declaration_mistake_is_one_message_at_import() -> None:
    with pytest.raises(TypeError, match="`terminated` must be one of"):
        type("Bad", (GymAdapter,), {"env_id": "FrozenLake-v1", "schema": FrozenLakeAdapter.schema,
                                    "read": FrozenLakeAdapter.read, "terminated": "win"})
    with pytest.raises(TypeError, match="defines no `read"):
        type("Bad", (GymAdapter,), {"env_id": "FrozenLake-v1", "schema": FrozenLakeAdapter.schema,
                                    "terminated": "success"})
    with pytest.raises(TypeError, match="No-Such-Env"):
        type("Bad", (GymAdapter,), {"env_id": "No-Such-Env-v0", "terminated": "success",
                                    "schema": FrozenLakeAdapter.schema,
                                    "read": FrozenLakeAdapter.read})


class SeeingLake(FrozenLakeAdapter):
    """The policy also sees the map: one-hot cell, then the holes."""

    observation_space = __import__("gymnasium").spaces.Box(0.0, 1.0, (32,), np.float32)

    def observation(self, env: Any, obs: Any) -> np.ndarray:
        out = np.zeros(32, np.float32)
        out[int(obs)] = 1.0
        out[16:] = (env.desc == b"H").reshape(-1)
        return out


def test_the_observation_hook_is_what_every_path_shows() -> None:
    adapter = wrap(SeeingLake())
    try:
        def pick(obs: np.ndarray) -> np.ndarray:
            return act(np.argmax(obs[:, :16], axis=1))

        plain = wrap(FrozenLakeAdapter())
        state = next(s for s in (walked(plain, i, 3)[0] for i in range(50))
                     if plain.to_view(s)["holes"])
        plain.close()
        adapter.set_state(state)
        first = adapter.observe()
        assert first.shape == (32,) and first[:16].sum() == 1.0
        view = adapter.to_view(state)
        view["holes"] = view["holes"][:-1]
        edited = adapter.from_view(state, view)  # parked: its rollout starts from the check
        adapter.set_state(edited)
        assert adapter.observe()[16:].sum() == first[16:].sum() - 1
        states, seeds = [state, edited] * 3, [1, 1, 2, 2, 3, 3]
        fresh = wrap(SeeingLake())
        assert adapter.rollout_batch(states, seeds, pick) == [
            single_rollout(fresh, pick, s, r) for s, r in zip(states, seeds, strict=True)]
        fresh.close()
    finally:
        adapter.close()


class OverridingLake(FrozenLakeAdapter):
    """An adapter written before the observation hook: it overrides ``observe`` and
    ``step`` (as examples/frozen_lake does) to show the policy a one-hot cell."""

    observation_space = __import__("gymnasium").spaces.Box(0.0, 1.0, (16,), np.float32)

    def _one_hot(self, cell: Any) -> np.ndarray:
        out = np.zeros(16, np.float32)
        out[int(np.asarray(cell).item())] = 1.0
        return out

    def observe(self) -> np.ndarray:
        return self._one_hot(super().observe())

    def step(self, action: Any) -> Any:
        result = super().step(action)
        return type(result)(self._one_hot(result.observation), result.reward, result.outcome)


@settings(max_examples=5, deadline=None)
@given(SEEDS)
def test_an_adapter_overriding_observe_and_step_batches_through_them(init: int) -> None:
    """The batched path steps its workers by ``observe``/``step`` when a subclass
    overrides them (its own shortcut skipped them once, and the policy saw raw cells)."""
    adapter = wrap(OverridingLake())
    fresh = wrap(OverridingLake())
    try:
        def pick(obs: np.ndarray) -> np.ndarray:
            assert obs.shape[1:] == (16,)
            return act(np.argmax(obs, axis=1))

        plain = wrap(FrozenLakeAdapter())
        states = [walked(plain, init + i, i % 4)[0] for i in range(6)]
        plain.close()
        seeds = [init % 1000 + i for i in range(len(states))]
        one_at_a_time = [single_rollout(fresh, pick, s, r)
                         for s, r in zip(states, seeds, strict=True)]
        assert adapter.rollout_batch(states, seeds, pick) == one_at_a_time
        assert adapter.rollout_batch_until(states, seeds, pick, _WantAll()) == one_at_a_time
    finally:
        adapter.close()
        fresh.close()


class _WantAll:
    """A ``RunStop`` that wants every run (early stopping's path, nothing left out)."""

    def wanted(self, i: int) -> bool:
        return True

    def finished(self, i: int, run: Any) -> None:
        pass
