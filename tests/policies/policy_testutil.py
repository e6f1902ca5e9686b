"""Helpers for the policy tests: fixture paths, env spaces, spread-out observations."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "policies"

ENV_IDS = {
    "cartpole": "CartPole-v1",
    "pendulum": "Pendulum-v1",
    "lunar": "LunarLanderContinuous-v3",
}


def fixture_path(name: str) -> str:
    path = FIXTURES / name
    assert path.exists(), f"missing fixture {path}; run tests/fixtures/policies/make_fixtures.py"
    return str(path)


_SPACES: dict[str, tuple[gym.Space, gym.Space]] = {}


def env_spaces(env: str) -> tuple[gym.Space, gym.Space]:
    """(observation_space, action_space) of a gymnasium env, made once per session."""
    if env not in _SPACES:
        e = gym.make(ENV_IDS[env])
        _SPACES[env] = (e.observation_space, e.action_space)
        e.close()
    return _SPACES[env]


def random_obs(space: gym.Space, n: int, seed: int) -> np.ndarray:
    """Observations spread over the space: uniform inside finite bounds, N(0, 1) else."""
    rng = np.random.default_rng(seed)
    assert isinstance(space, gym.spaces.Box)
    low = np.where(np.isfinite(space.low), space.low, -1.0)
    high = np.where(np.isfinite(space.high), space.high, 1.0)
    u = rng.uniform(low, high, size=(n, *space.shape))
    free = ~(np.isfinite(space.low) & np.isfinite(space.high))
    u = np.where(free, rng.normal(size=(n, *space.shape)), u)
    return u.astype(space.dtype)
