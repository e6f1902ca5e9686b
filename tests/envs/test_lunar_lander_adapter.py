"""LunarLander adapter: recorded replays, terrain edits, rejections, outcomes, parked
simulators. The protocol's rules (exact restore, resuming from get_state, JSON and view
round trips, batched == one at a time, fresh processes) are checked on every adapter by
the contract suite, tests/engine/test_adapter_contract.py."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from gymnasium.envs.box2d.lunar_lander import heuristic

from envs.lunar_lander.adapter import PAD_FACTOR, LanderState, LunarLanderAdapter
from envs.lunar_lander.schema import CHUNKS, HELIPAD_CHUNKS, SCHEMA
from pifuzz_dsl.engine.adapter import CandidateRejected, Outcome

FIXTURES = json.loads(
    (Path(__file__).parent / "fixtures" / "lunar_lander_states.json").read_text()
)["states"]


@pytest.fixture(scope="module")
def adapter() -> LunarLanderAdapter:
    return LunarLanderAdapter()


def load(adapter: LunarLanderAdapter, name: str) -> LanderState:
    return adapter.state_from_json(FIXTURES[name]["state"])


def heuristic_run(adapter: LunarLanderAdapter, state: LanderState, seed: int, limit: int = 1000):
    """Observations, rewards and outcome of gymnasium's heuristic pilot from ``state``."""
    adapter.set_state(state)
    adapter.set_seed(seed)
    observations, rewards, outcome = [adapter.observe()], [], None
    while outcome is None and len(rewards) < limit:
        result = adapter.step(heuristic(adapter._env, adapter.observe()))
        observations.append(result.observation)
        rewards.append(result.reward)
        outcome = result.outcome
    return np.array(observations), rewards, outcome


@pytest.mark.parametrize("name", sorted(FIXTURES))
def test_replay_matches_recorded_observation(adapter: LunarLanderAdapter, name: str) -> None:
    state = load(adapter, name)
    adapter.set_state(state)
    assert adapter.observe().tolist() == FIXTURES[name]["observation"]
    assert adapter.state_vector(state).tolist() == FIXTURES[name]["observation"]


def test_seed_drives_engine_dispersion(adapter: LunarLanderAdapter) -> None:
    state = load(adapter, "in_flight")
    obs_a, _, _ = heuristic_run(adapter, state, seed=11, limit=40)
    obs_b, _, _ = heuristic_run(adapter, state, seed=12, limit=40)
    assert not np.array_equal(obs_a, obs_b)


def test_view_matches_schema_and_state(adapter: LunarLanderAdapter) -> None:
    state = load(adapter, "in_flight")
    view = adapter.to_view(state)
    assert set(view) == set(SCHEMA.variables)
    assert len(view["terrain"]) == CHUNKS
    for i in HELIPAD_CHUNKS:
        assert view["terrain"][i]["height"] == pytest.approx(PAD_FACTOR * view["helipad_y"])
    obs = adapter.state_vector(state)
    # The observation is the state, in normalised units (gymnasium's conversion).
    assert obs[0] == pytest.approx((view["lander"]["x"] - 10.0) / 10.0, abs=1e-6)
    assert obs[1] == pytest.approx(
        (view["lander"]["y"] - (view["helipad_y"] + 18 / 30)) / (400 / 30 / 2), abs=1e-6
    )
    assert obs[4] == pytest.approx(view["lander"]["angle"], abs=1e-6)


def test_terrain_edit_changes_only_the_terrain(adapter: LunarLanderAdapter) -> None:
    state = load(adapter, "in_flight")
    view = adapter.to_view(state)
    view["terrain"][0]["height"] -= 0.5
    view["terrain"][10]["height"] += 0.25
    edited = adapter.from_view(state, view)
    new_view = adapter.to_view(edited)
    old_view = adapter.to_view(state)
    assert new_view["lander"] == old_view["lander"]
    assert new_view["helipad_y"] == old_view["helipad_y"]
    assert [t["height"] for t in new_view["terrain"]] == [t["height"] for t in view["terrain"]]
    assert np.array_equal(adapter.state_vector(edited), adapter.state_vector(state))
    assert edited.actions == state.actions and edited.reseeds == state.reseeds


def test_lowering_the_pad_moves_helipad_and_observation(adapter: LunarLanderAdapter) -> None:
    state = load(adapter, "in_flight")
    view = adapter.to_view(state)
    for t in view["terrain"]:
        t["height"] -= 0.3
    edited = adapter.from_view(state, view)
    new_view = adapter.to_view(edited)
    assert new_view["helipad_y"] == pytest.approx(view["helipad_y"] - 0.3 / PAD_FACTOR)
    assert new_view["lander"] == view["lander"]
    dy = adapter.state_vector(edited)[1] - adapter.state_vector(state)[1]
    assert dy == pytest.approx((0.3 / PAD_FACTOR) / (400 / 30 / 2), abs=1e-6)


def test_edit_the_lander_touched_is_rejected(adapter: LunarLanderAdapter) -> None:
    state = load(adapter, "touched_down")
    view = adapter.to_view(state)
    assert view["lander"]["left_leg_contact"] or view["lander"]["right_leg_contact"]
    assert 8.0 <= view["lander"]["x"] <= 12.0  # above the pad
    for i in HELIPAD_CHUNKS:
        view["terrain"][i]["height"] -= 0.4
    with pytest.raises(CandidateRejected, match="touched the changed terrain"):
        adapter.from_view(state, view)


def test_surface_raised_into_the_lander_is_rejected(adapter: LunarLanderAdapter) -> None:
    """The lander never flew through the raised pad, but its legs reach into it now: the
    probe step past the prefix sees the contact."""
    state = load(adapter, "in_flight")
    view = adapter.to_view(state)
    for i in HELIPAD_CHUNKS:
        view["terrain"][i]["height"] = view["lander"]["y"] - 0.3
    with pytest.raises(CandidateRejected, match="touched the changed terrain"):
        adapter.from_view(state, view)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda v: v["lander"].__setitem__("y", v["lander"]["y"] + 1.0), "read-only"),
        (lambda v: v["terrain"][3].__setitem__("x", 7.0), "read-only"),
        (lambda v: v["terrain"][5].__setitem__("height", 2.0), "level"),
        (lambda v: v.__setitem__("helipad_y", 1.0), "disagrees"),
        (lambda v: v["terrain"][0].__setitem__("height", -0.5), "bounds"),
    ],
)
def test_invalid_views_are_rejected(adapter: LunarLanderAdapter, edit, match: str) -> None:
    state = load(adapter, "in_flight")
    view = adapter.to_view(state)
    edit(view)
    with pytest.raises(CandidateRejected, match=match):
        adapter.from_view(state, view)


def test_bad_json_is_a_clear_error(adapter: LunarLanderAdapter) -> None:
    with pytest.raises(ValueError, match="not a LunarLander state"):
        adapter.state_from_json({"reset_seed": 1, "actions": [7]})
    with pytest.raises(ValueError, match="not a LunarLander state"):
        adapter.state_from_json({"seed": 1})


def test_outcomes(adapter: LunarLanderAdapter) -> None:
    state = load(adapter, "in_flight")
    _, _, landed = heuristic_run(adapter, state, seed=11)
    assert landed is Outcome.SUCCESS
    adapter.set_state(state)
    adapter.set_seed(0)
    outcome, steps = None, 0
    while outcome is None:
        result = adapter.step(0)
        outcome, steps = result.outcome, steps + 1
    assert outcome is Outcome.FAILURE and adapter._env.game_over
    assert result.reward == -100
    adapter.set_state(state)
    adapter.set_seed(0)
    outcome = None
    while outcome is None:
        result = adapter.step(1)
        outcome = result.outcome
    assert outcome is Outcome.FAILURE


def test_random_init_is_a_function_of_rng(adapter: LunarLanderAdapter) -> None:
    a = adapter.random_init(np.random.default_rng(4))
    b = adapter.random_init(np.random.default_rng(4))
    assert a == b and a.actions == ()
    adapter.set_state(a)
    assert np.array_equal(adapter.observe(), adapter.state_vector(b))


def test_render_is_an_rgb_image(adapter: LunarLanderAdapter) -> None:
    image = adapter.render(load(adapter, "touched_down"))
    assert image.shape == (400, 600, 3) and image.dtype == np.uint8
    assert image.min() < image.max()


def linear_pilot(obs: np.ndarray) -> np.ndarray:
    """A batch-independent policy (row-wise products and sums, no BLAS)."""
    weights = np.random.default_rng(0).normal(size=(8, 4))
    return ((obs[:, :, None] * weights[None]).sum(axis=1)).argmax(axis=1)


def test_a_checked_candidate_rolls_out_from_the_simulator_its_check_left(
    adapter: LunarLanderAdapter,
) -> None:
    """Where the lander cannot reach the changed surface within a step, the check's
    replay is kept and the candidate's rollout starts from it (instead of replaying the
    prefix a second time). Its runs must be the runs a fresh replay gives, on the single
    and on the batched path, in this adapter and in a new one."""
    from pifuzz_dsl.engine.rollout import single_rollout

    state = load(adapter, "in_flight")
    view = adapter.to_view(state)
    for i in HELIPAD_CHUNKS:
        view["terrain"][i]["height"] -= 0.5  # some 10 units below the lander
    candidate = adapter.from_view(state, view)
    assert candidate in adapter._parked
    from_check = single_rollout(adapter, linear_pilot, candidate, 7)
    assert candidate not in adapter._parked
    assert single_rollout(adapter, linear_pilot, candidate, 7) == from_check
    fresh = LunarLanderAdapter()
    again = fresh.state_from_json(json.loads(json.dumps(adapter.state_to_json(candidate))))
    assert single_rollout(fresh, linear_pilot, again, 7) == from_check

    candidate = adapter.from_view(state, view)
    assert candidate in adapter._parked
    assert adapter.rollout_batch([candidate, candidate], [7, 8], linear_pilot) == [
        from_check,
        single_rollout(fresh, linear_pilot, again, 8),
    ]
    assert candidate not in adapter._parked


def test_a_candidate_the_lander_could_reach_next_step_gets_the_probe_step(
    adapter: LunarLanderAdapter,
) -> None:
    state = load(adapter, "touched_down")
    view = adapter.to_view(state)
    view["terrain"][7]["height"] -= 0.3  # beside the pad the lander stands on
    assert adapter.from_view(state, view) not in adapter._parked
    view = adapter.to_view(state)
    view["terrain"][0]["height"] -= 0.3  # 9 units to its left
    assert adapter.from_view(state, view) in adapter._parked


def test_a_kept_candidate_would_have_passed_the_probe_step(adapter: LunarLanderAdapter) -> None:
    """Keeping a candidate skips the probe step past its prefix; the reach bound must
    make that safe: for random surface edits of states high and low, every kept
    candidate's probe step matches the original state's."""
    rng = np.random.default_rng(3)
    kept = 0
    for name in ("in_flight", "touched_down"):
        state = load(adapter, name)
        trace, _ = adapter._reference_trace(state)
        for _ in range(25):
            view = adapter.to_view(state)
            for i in rng.choice(CHUNKS, size=3, replace=False):
                view["terrain"][i]["height"] += float(rng.uniform(-1.0, 1.0))
            try:
                candidate = adapter.from_view(state, view)
            except CandidateRejected:
                continue
            if candidate not in adapter._parked:
                continue
            kept += 1
            env = adapter.env_class()
            adapter._replay(env, candidate)
            env.step(adapter.probe_action)
            assert env.body_trace() == trace[-1]
    assert kept >= 10
