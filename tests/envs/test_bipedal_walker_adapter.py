"""BipedalWalker adapter: recorded replays, gymnasium bit for bit, terrain edits,
rejections, outcomes, batch-independent policy calls. The protocol's rules (exact
restore, resuming from get_state, JSON and view round trips, batched == one at a time,
fresh processes) are checked on every adapter by the contract suite,
tests/engine/test_adapter_contract.py."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from envs.bipedal_walker.adapter import BipedalWalkerAdapter, ReplayWalker, WalkerState
from envs.bipedal_walker.schema import (
    LIDAR_RANGE,
    SCHEMA,
    TERRAIN_HEIGHT,
    TERRAIN_LENGTH,
    TERRAIN_STARTPAD,
)
from pifuzz_dsl.engine.adapter import CandidateRejected, Outcome

FIXTURES = json.loads(
    (Path(__file__).parent / "fixtures" / "bipedal_walker_states.json").read_text()
)["states"]


@pytest.fixture(scope="module")
def adapter() -> BipedalWalkerAdapter:
    return BipedalWalkerAdapter()


def load(adapter: BipedalWalkerAdapter, name: str) -> WalkerState:
    return adapter.state_from_json(FIXTURES[name]["state"])


@pytest.mark.parametrize("name", sorted(FIXTURES))
def test_replay_matches_recorded_observation(adapter: BipedalWalkerAdapter, name: str) -> None:
    state = load(adapter, name)
    adapter.set_state(state)
    assert adapter.observe().tolist() == FIXTURES[name]["observation"]
    assert adapter.state_vector(state).tolist() == FIXTURES[name]["observation"]


def test_unmodified_replay_is_gymnasium_bit_for_bit() -> None:
    """The rebuilt terrain and fresh worlds do not change gymnasium's episode."""
    ours, theirs = ReplayWalker(), gym.make("BipedalWalker-v3").unwrapped
    a, _ = ours.reset(seed=5)
    b, _ = theirs.reset(seed=5)
    assert np.array_equal(a, b)
    assert ours.terrain_y == [float(y) for y in theirs.terrain_y]
    rng = np.random.default_rng(0)
    for _ in range(100):
        action = rng.uniform(-1, 1, 4).astype(np.float32)
        assert np.array_equal(ours.step(action)[0], theirs.step(action)[0])


def test_view_matches_schema_and_state(adapter: BipedalWalkerAdapter) -> None:
    state = load(adapter, "walking")
    view = adapter.to_view(state)
    assert set(view) == set(SCHEMA.variables)
    assert len(view["terrain"]) == TERRAIN_LENGTH
    assert all(t["y"] == TERRAIN_HEIGHT for t in view["terrain"][: TERRAIN_STARTPAD + 1])
    obs = adapter.state_vector(state)
    assert obs[0] == pytest.approx(view["walker"]["angle"], abs=1e-6)
    assert obs[2] == pytest.approx(0.3 * view["walker"]["vx"] * 20 / 50, abs=1e-6)


def test_terrain_edit_ahead_changes_only_the_terrain(adapter: BipedalWalkerAdapter) -> None:
    state = load(adapter, "walking")
    view = adapter.to_view(state)
    far = view["walker"]["x"] + LIDAR_RANGE + 2.0
    for t in view["terrain"]:
        if t["x"] > far:
            t["y"] += 0.4
    edited = adapter.from_view(state, view)
    new_view = adapter.to_view(edited)
    assert new_view["walker"] == adapter.to_view(state)["walker"]
    assert [t["y"] for t in new_view["terrain"]] == [t["y"] for t in view["terrain"]]
    # Beyond the lidar's reach the observation is unchanged as well.
    assert np.array_equal(adapter.state_vector(edited), adapter.state_vector(state))


def test_terrain_edit_within_lidar_range_changes_the_observation(
    adapter: BipedalWalkerAdapter,
) -> None:
    state = load(adapter, "walking")
    view = adapter.to_view(state)
    x = view["walker"]["x"]
    for t in view["terrain"]:
        if x + 2.5 < t["x"] < x + LIDAR_RANGE:
            t["y"] -= 0.5
    edited = adapter.from_view(state, view)
    assert not np.array_equal(adapter.state_vector(edited)[14:], adapter.state_vector(state)[14:])
    assert np.array_equal(adapter.state_vector(edited)[:14], adapter.state_vector(state)[:14])


def test_edit_under_the_walker_is_rejected(adapter: BipedalWalkerAdapter) -> None:
    state = load(adapter, "walking")
    view = adapter.to_view(state)
    x = view["walker"]["x"]
    for t in view["terrain"]:
        if abs(t["x"] - x) < 2.0:
            t["y"] -= 0.3
    with pytest.raises(CandidateRejected, match="touched the changed terrain"):
        adapter.from_view(state, view)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda v: v["walker"].__setitem__("x", v["walker"]["x"] + 1.0), "read-only"),
        (lambda v: v["terrain"][150].__setitem__("x", 1.0), "read-only"),
        (lambda v: v["terrain"][150].__setitem__("y", 20.0), "bounds"),
    ],
)
def test_invalid_views_are_rejected(adapter: BipedalWalkerAdapter, edit, match: str) -> None:
    state = load(adapter, "walking")
    view = adapter.to_view(state)
    edit(view)
    with pytest.raises(CandidateRejected, match=match):
        adapter.from_view(state, view)


def test_bad_json_is_a_clear_error(adapter: BipedalWalkerAdapter) -> None:
    with pytest.raises(ValueError, match="not a BipedalWalker state"):
        adapter.state_from_json({"reset_seed": 1, "actions": [[0.0, 1.0]]})


@pytest.mark.parametrize(
    ("name", "expected"), [("before_fall", Outcome.FAILURE), ("near_finish", Outcome.SUCCESS)]
)
def test_outcomes(adapter: BipedalWalkerAdapter, name: str, expected: Outcome) -> None:
    adapter.set_state(load(adapter, name))
    continuation = FIXTURES[name]["continuation"]
    outcomes = [adapter.step(np.array(a, dtype=np.float32)).outcome for a in continuation]
    assert outcomes[-1] is expected
    assert all(o is None for o in outcomes[:-1])


def test_standing_still_is_not_an_outcome(adapter: BipedalWalkerAdapter) -> None:
    adapter.set_state(load(adapter, "walking"))
    assert all(adapter.step(np.zeros(4)).outcome is None for _ in range(200))


def test_render_is_an_rgb_image(adapter: BipedalWalkerAdapter) -> None:
    image = adapter.render(load(adapter, "walking"))
    assert image.shape == (400, 600, 3) and image.dtype == np.uint8
    assert image.min() < image.max()


def linear_walker(obs: np.ndarray) -> np.ndarray:
    """A batch-independent policy (row-wise products and sums, no BLAS)."""
    weights = np.random.default_rng(0).normal(size=(24, 4))
    return np.tanh((obs[:, :, None] * weights[None]).sum(axis=1)).astype(np.float32)


def batch_sensitive_walker(obs: np.ndarray) -> np.ndarray:
    """``linear_walker`` plus a nudge that grows with the batch: an exaggerated stand-in
    for a torch network, whose output for one observation moves ~1e-7 with batch size."""
    return (linear_walker(obs) + np.float32(1e-3) * (len(obs) - 1)).astype(np.float32)


def test_rollout_batch_does_not_depend_on_how_the_policy_batches(
    adapter: BipedalWalkerAdapter,
) -> None:
    """Measured on the shipped PPO: a witness won in a batch of 16 fell at step 421 when
    replayed alone. The adapter therefore asks the policy one observation at a time."""
    from pifuzz_dsl.engine.rollout import single_rollout

    assert BipedalWalkerAdapter.batch_policy_calls is False
    states = [load(adapter, "walking"), load(adapter, "walking"), load(adapter, "before_fall")]
    seeds = [0, 1, 2]
    batched = adapter.rollout_batch(states, seeds, batch_sensitive_walker)
    single = [
        single_rollout(adapter, batch_sensitive_walker, s, r)
        for s, r in zip(states, seeds, strict=True)
    ]
    assert batched == single
