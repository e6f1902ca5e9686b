"""Fixtures for the policy tests (helpers live in policy_testutil)."""

from __future__ import annotations

import gymnasium as gym
import pytest

from tests.policies.policy_testutil import env_spaces


@pytest.fixture
def cartpole() -> tuple[gym.Space, gym.Space]:
    return env_spaces("cartpole")


@pytest.fixture
def pendulum() -> tuple[gym.Space, gym.Space]:
    return env_spaces("pendulum")


@pytest.fixture
def lunar() -> tuple[gym.Space, gym.Space]:
    return env_spaces("lunar")
