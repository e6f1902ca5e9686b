"""TorchScript policies follow the declared output convention."""

from __future__ import annotations

import hashlib
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from pifuzz_dsl.policies import PolicyLoadError, load_policy
from tests.policies.policy_testutil import env_spaces, fixture_path, random_obs


def _module(name: str) -> torch.jit.ScriptModule:
    return torch.jit.load(fixture_path(name), map_location="cpu")


@pytest.mark.parametrize("name", ["cartpole_logits.ts", "cartpole_logits_nometa.pt"])
def test_discrete_scores_give_argmax_and_softmax(name: str) -> None:
    policy = load_policy(fixture_path(name), *env_spaces("cartpole"))
    obs = random_obs(env_spaces("cartpole")[0], 256, seed=21)
    with torch.no_grad():
        scores = _module(name)(torch.as_tensor(obs))
    np.testing.assert_array_equal(policy.act(obs), scores.argmax(-1).numpy())
    expected = torch.softmax(scores.double(), -1).numpy()
    np.testing.assert_allclose(policy.action_probabilities(obs), expected, atol=1e-6)
    assert policy.sha256 == hashlib.sha256(Path(fixture_path(name)).read_bytes()).hexdigest()
    assert policy.metadata["has_space_metadata"] is name.endswith(".ts")


def test_box_actions_are_deterministic() -> None:
    policy = load_policy(fixture_path("pendulum_actions.ts"), *env_spaces("pendulum"))
    obs = random_obs(env_spaces("pendulum")[0], 64, seed=22)
    with torch.no_grad():
        expected = _module("pendulum_actions.ts")(torch.as_tensor(obs)).numpy()
    np.testing.assert_allclose(policy.act(obs), expected, atol=1e-6)
    np.testing.assert_array_equal(policy.sample(obs, np.random.default_rng(0)), policy.act(obs))
    assert policy.action_probabilities(obs) is None


def test_box_mean_log_std_is_a_gaussian() -> None:
    policy = load_policy(fixture_path("lunar_gaussian.ts"), *env_spaces("lunar"))
    obs = random_obs(env_spaces("lunar")[0], 1, seed=23)
    with torch.no_grad():
        mean, log_std = _module("lunar_gaussian.ts")(torch.as_tensor(obs))
    np.testing.assert_allclose(policy.act(obs), np.clip(mean.numpy(), -1, 1), atol=1e-6)
    draws = policy.sample(np.repeat(obs, 20000, axis=0), np.random.default_rng(3))
    assert draws.min() >= -1.0 and draws.max() <= 1.0
    inside = np.abs(draws) < 1.0
    # Far from the bounds the draws are plain N(mean, exp(log_std)): check the median.
    median = np.median(draws, axis=0)
    std = float(np.exp(log_std[0].item()))
    assert np.all(np.abs(median - mean.numpy()[0]) < 0.05 * std) and inside.mean() > 0.5


def test_metadata_mismatch_is_checked_before_running() -> None:
    obs_space, _ = env_spaces("cartpole")
    with pytest.raises(
        PolicyLoadError, match=r"action space mismatch.*Discrete\(2\).*Discrete\(5\)"
    ):
        load_policy(fixture_path("cartpole_logits.ts"), obs_space, gym.spaces.Discrete(5))


def test_output_shape_mismatch_without_metadata() -> None:
    obs_space, _ = env_spaces("cartpole")
    with pytest.raises(PolicyLoadError) as info:
        load_policy(fixture_path("cartpole_logits_nometa.pt"), obs_space, gym.spaces.Discrete(5))
    message = str(info.value)
    assert "output (2, 2)" in message and "expected a tensor (2, 5) of scores" in message
    assert "action Discrete(5)" in message
