"""The generic adapter with continuous actions and an edit after ``reset``
(MountainCarContinuous-v0, ``tests/fixtures/domains/mountain_car.py``): float actions
replay bit for bit (also from JSON, in a fresh adapter, batched), a start edit is
accepted on a state with no prefix and rejected on one with a prefix."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest

from pifuzz_dsl.domain import wrap
from pifuzz_dsl.engine.adapter import CandidateRejected, EnvAdapter
from pifuzz_dsl.engine.rollout import single_rollout
from tests.fixtures.domains.mountain_car import MountainCarAdapter


def push(obs: np.ndarray) -> np.ndarray:
    """Push with the velocity, a little noisy in the last bits (float32 actions)."""
    v = obs[:, 1:2].astype(np.float32)
    return np.where(v >= 0, np.float32(0.7), np.float32(-0.9)) + v * np.float32(3.3)


@pytest.fixture(scope="module")
def adapter() -> Any:
    a = wrap(MountainCarAdapter())
    yield a
    a.close()


def walked(adapter: EnvAdapter, seed: int, steps: int) -> Any:
    adapter.set_state(adapter.random_init(np.random.default_rng(seed)))
    adapter.set_seed(seed)
    for _ in range(steps):
        adapter.step(push(adapter.observe()[None])[0])
    return adapter.get_state()


def test_continuous_actions_replay_bit_for_bit(adapter: EnvAdapter) -> None:
    states = [walked(adapter, s, 5 * s) for s in range(6)]
    assert all(isinstance(a, tuple) for s in states for a in s.actions)
    fresh = wrap(MountainCarAdapter())
    try:
        for i, state in enumerate(states):
            run = single_rollout(adapter, push, state, i)
            assert run.steps > 1
            copy = fresh.state_from_json(json.loads(json.dumps(adapter.state_to_json(state))))
            assert copy == state
            assert single_rollout(fresh, push, copy, i) == run
            fresh.set_state(copy)
            adapter.set_state(state)
            assert np.array_equal(fresh.observe(), adapter.observe())
        seeds = list(range(len(states)))
        assert adapter.rollout_batch(states, seeds, push) == [
            single_rollout(fresh, push, s, r) for s, r in zip(states, seeds, strict=True)]
    finally:
        fresh.close()


def test_a_start_edit_is_the_edit_without_a_prefix_and_rejected_with_one(
        adapter: EnvAdapter) -> None:
    start = walked(adapter, 1, 0)
    view = adapter.to_view(start)
    view["start"] = -0.45
    moved = adapter.from_view(start, view)
    got = adapter.to_view(moved)
    assert got["start"] == -0.45
    assert got["car"]["position"] == pytest.approx(-0.45, abs=1e-6)
    assert got["car"]["velocity"] == 0.0
    run = single_rollout(adapter, push, moved, 3)
    fresh = wrap(MountainCarAdapter())
    try:
        again = fresh.state_from_json(adapter.state_to_json(moved))
        assert single_rollout(fresh, push, again, 3) == run
    finally:
        fresh.close()
    later = walked(adapter, 1, 4)
    view = adapter.to_view(later)
    view["start"] = -0.45
    with pytest.raises(CandidateRejected, match="changes the replayed episode"):
        adapter.from_view(later, view)
