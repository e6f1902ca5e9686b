"""SB3 zips read without unpickling give exactly SB3's own inference."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
import torch
from stable_baselines3 import A2C, DQN, PPO, SAC, TD3

from pifuzz_dsl.policies import Policy, load_policy
from tests.policies.policy_testutil import env_spaces, fixture_path, random_obs

MODELS = [
    ("cartpole_dqn.zip", "cartpole", DQN),
    ("cartpole_ppo.zip", "cartpole", PPO),
    ("cartpole_a2c_relu.zip", "cartpole", A2C),
    ("lunar_continuous_ppo.zip", "lunar", PPO),
    ("pendulum_sac.zip", "pendulum", SAC),
    ("pendulum_td3.zip", "pendulum", TD3),
]
DISCRETE = [m for m in MODELS if m[1] == "cartpole"]


def _load(name: str, env: str, **kw) -> Policy:
    obs_space, act_space = env_spaces(env)
    return load_policy(fixture_path(name), obs_space, act_space, **kw)


@pytest.mark.parametrize(("name", "env", "algo"), MODELS)
def test_act_equals_sb3_predict(name: str, env: str, algo: type) -> None:
    policy = _load(name, env)
    assert isinstance(policy, Policy)
    model = algo.load(fixture_path(name), device="cpu")
    obs = random_obs(env_spaces(env)[0], 512, seed=1)
    expected, _ = model.predict(obs, deterministic=True)
    got = policy.act(obs)
    assert got.shape == expected.shape
    assert got.dtype == expected.dtype
    if env == "cartpole":
        np.testing.assert_array_equal(got, expected)
        assert len(np.unique(got)) == 2, "the fixture should use both actions on these states"
    else:
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-6)


@pytest.mark.parametrize(("name", "env", "algo"), MODELS)
def test_trust_pickle_loads_the_same_policy(name: str, env: str, algo: type) -> None:
    safe = _load(name, env)
    trusted = _load(name, env, trust_pickle=True)
    obs = random_obs(env_spaces(env)[0], 256, seed=2)
    np.testing.assert_array_equal(safe.act(obs), trusted.act(obs))
    assert trusted.metadata["trust_pickle"] is True
    assert safe.metadata["trust_pickle"] is False


def test_dqn_probabilities_are_softmax_of_q_values() -> None:
    policy = _load("cartpole_dqn.zip", "cartpole")
    model = DQN.load(fixture_path("cartpole_dqn.zip"), device="cpu")
    obs = random_obs(env_spaces("cartpole")[0], 128, seed=3)
    with torch.no_grad():
        q = model.q_net(torch.as_tensor(obs)).double()
    np.testing.assert_allclose(
        policy.action_probabilities(obs), torch.softmax(q, -1).numpy(), atol=1e-6
    )
    cold = _load("cartpole_dqn.zip", "cartpole", temperature=0.25)
    np.testing.assert_allclose(
        cold.action_probabilities(obs), torch.softmax(q / 0.25, -1).numpy(), atol=1e-6
    )
    np.testing.assert_array_equal(cold.act(obs), policy.act(obs))


@pytest.mark.parametrize("name", ["cartpole_ppo.zip", "cartpole_a2c_relu.zip"])
def test_actor_critic_probabilities_are_the_categorical(name: str) -> None:
    policy = _load(name, "cartpole")
    algo = PPO if "ppo" in name else A2C
    model = algo.load(fixture_path(name), device="cpu")
    obs = random_obs(env_spaces("cartpole")[0], 128, seed=4)
    with torch.no_grad():
        probs = model.policy.get_distribution(torch.as_tensor(obs)).distribution.probs
    np.testing.assert_allclose(policy.action_probabilities(obs), probs.numpy(), atol=1e-6)


def test_ppo_box_gaussian_is_sb3s() -> None:
    policy = _load("lunar_continuous_ppo.zip", "lunar")
    model = PPO.load(fixture_path("lunar_continuous_ppo.zip"), device="cpu")
    obs = random_obs(env_spaces("lunar")[0], 64, seed=5)
    with torch.no_grad():
        dist = model.policy.get_distribution(torch.as_tensor(obs)).distribution
    mean, std = policy.gaussian(obs)
    np.testing.assert_allclose(mean, dist.mean.numpy(), atol=1e-6)
    np.testing.assert_allclose(std, dist.stddev.numpy(), atol=1e-6)
    assert policy.action_probabilities(obs) is None


def test_sac_samples_follow_the_squashed_gaussian() -> None:
    policy = _load("pendulum_sac.zip", "pendulum")
    model = SAC.load(fixture_path("pendulum_sac.zip"), device="cpu")
    obs = np.repeat(random_obs(env_spaces("pendulum")[0], 1, seed=6), 20000, axis=0)
    with torch.no_grad():
        mean, log_std, _ = model.actor.get_action_dist_params(torch.as_tensor(obs[:1]))
    a = policy.sample(obs, np.random.default_rng(0)).astype(np.float64)
    assert a.min() >= -2.0 and a.max() <= 2.0
    z = np.arctanh(np.clip(a / 2.0, -1 + 1e-7, 1 - 1e-7))  # undo the rescale and the tanh
    std = float(torch.exp(log_std).item())
    assert abs(z.mean() - float(mean.item())) < 4 * std / np.sqrt(len(z))
    assert abs(z.std() - std) < 0.03 * std


def test_td3_is_deterministic_so_sample_is_act() -> None:
    policy = _load("pendulum_td3.zip", "pendulum")
    obs = random_obs(env_spaces("pendulum")[0], 32, seed=7)
    np.testing.assert_array_equal(policy.sample(obs, np.random.default_rng(0)), policy.act(obs))
    assert policy.action_probabilities(obs) is None


@pytest.mark.parametrize(("name", "env", "algo"), MODELS[:2])
def test_sha256_is_the_files(name: str, env: str, algo: type) -> None:
    policy = _load(name, env)
    assert policy.sha256 == hashlib.sha256(Path(fixture_path(name)).read_bytes()).hexdigest()
    assert policy.source == fixture_path(name)


def test_loading_leaves_the_global_torch_generator_alone() -> None:
    torch.manual_seed(123)
    before = torch.get_rng_state()
    _load("cartpole_ppo.zip", "cartpole")
    _load("lunar_continuous_ppo.zip", "lunar")
    assert torch.equal(before, torch.get_rng_state())


def test_metadata_names_the_algorithm() -> None:
    algos = {name: _load(name, env).metadata["algorithm"] for name, env, _ in MODELS}
    assert algos == {
        "cartpole_dqn.zip": "DQN",
        "cartpole_ppo.zip": "PPO",
        "cartpole_a2c_relu.zip": "A2C",
        "lunar_continuous_ppo.zip": "PPO",
        "pendulum_sac.zip": "SAC",
        "pendulum_td3.zip": "TD3",
    }
