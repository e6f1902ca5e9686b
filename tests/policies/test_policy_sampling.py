"""sample() draws from action_probabilities / the Gaussian, reproducibly in any process."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from scipy import stats

from pifuzz_dsl.policies import load_policy
from tests.policies.policy_testutil import env_spaces, fixture_path, random_obs

N_DRAWS = 20000


@pytest.mark.parametrize("name", ["cartpole_dqn.zip", "cartpole_ppo.zip", "cartpole_logits.ts"])
def test_categorical_frequencies_follow_the_probabilities(name: str) -> None:
    policy = load_policy(fixture_path(name), *env_spaces("cartpole"))
    states = random_obs(env_spaces("cartpole")[0], 4, seed=11)
    rng = np.random.default_rng(2024)
    for state in states:
        batch = np.repeat(state[None], N_DRAWS, axis=0)
        probs = policy.action_probabilities(batch[:1])[0]
        draws = policy.sample(batch, rng)
        counts = np.bincount(draws, minlength=2)
        # Fixed seed: this is a deterministic check that the sampler is the distribution.
        assert stats.chisquare(counts, probs * N_DRAWS).pvalue > 1e-3, (counts, probs)


def test_ppo_gaussian_samples_are_clipped_normal_draws() -> None:
    policy = load_policy(fixture_path("lunar_continuous_ppo.zip"), *env_spaces("lunar"))
    state = random_obs(env_spaces("lunar")[0], 1, seed=12)
    mean, std = policy.gaussian(state)
    draws = policy.sample(np.repeat(state, N_DRAWS, axis=0), np.random.default_rng(7))
    assert draws.dtype == np.float32 and draws.shape == (N_DRAWS, 2)
    assert draws.min() >= -1.0 and draws.max() <= 1.0
    for dim in range(2):
        mu, sigma = mean[0, dim], std[0, dim]
        for cut in (-0.5, 0.0, 0.5):  # inside the bounds, clipping does not move the CDF
            expected = stats.norm.cdf(cut, mu, sigma)
            observed = float(np.mean(draws[:, dim] <= cut))
            assert abs(observed - expected) < 4 * np.sqrt(expected * (1 - expected) / N_DRAWS)
        at_high = float(np.mean(draws[:, dim] == 1.0))
        assert abs(at_high - stats.norm.sf(1.0, mu, sigma)) < 0.01


def test_same_generator_state_same_draws() -> None:
    policy = load_policy(fixture_path("cartpole_ppo.zip"), *env_spaces("cartpole"))
    obs = random_obs(env_spaces("cartpole")[0], 256, seed=13)
    a = policy.sample(obs, np.random.default_rng(5))
    b = policy.sample(obs, np.random.default_rng(5))
    c = policy.sample(obs, np.random.default_rng(6))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


_CHILD = """
import json, sys
import numpy as np
from pifuzz_dsl.policies import load_policy
from tests.policies.policy_testutil import env_spaces, fixture_path, random_obs
out = {}
for name, env in (("cartpole_ppo.zip", "cartpole"), ("lunar_continuous_ppo.zip", "lunar")):
    p = load_policy(fixture_path(name), *env_spaces(env))
    obs = random_obs(env_spaces(env)[0], 64, seed=14)
    out[name] = [p.act(obs).tolist(), p.sample(obs, np.random.default_rng(9)).tolist()]
print(json.dumps(out))
"""


def test_draws_are_identical_in_a_fresh_process() -> None:
    child = subprocess.run(
        [sys.executable, "-c", _CHILD], capture_output=True, text=True, check=True, timeout=120
    )
    theirs = json.loads(child.stdout)
    for name, env in (("cartpole_ppo.zip", "cartpole"), ("lunar_continuous_ppo.zip", "lunar")):
        p = load_policy(fixture_path(name), *env_spaces(env))
        obs = random_obs(env_spaces(env)[0], 64, seed=14)
        assert theirs[name][0] == p.act(obs).tolist()
        assert theirs[name][1] == p.sample(obs, np.random.default_rng(9)).tolist()
