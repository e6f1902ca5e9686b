"""module:callable policies in each accepted shape, and their errors."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from pifuzz_dsl.policies import PolicyCallError, PolicyLoadError, load_policy
from tests.policies.policy_testutil import FIXTURES, env_spaces, random_obs

HEURISTIC = FIXTURES / "heuristic_cartpole.py"


def _src(attr: str) -> str:
    return f"{HEURISTIC}:{attr}"


@pytest.fixture
def importable(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(FIXTURES))


def _reference(obs: np.ndarray) -> np.ndarray:
    return (obs[:, 2] + 0.5 * obs[:, 3] > 0).astype(np.int64)


@pytest.mark.usefixtures("importable")
def test_module_form_function() -> None:
    policy = load_policy("heuristic_cartpole:push_towards_pole", *env_spaces("cartpole"))
    obs = random_obs(env_spaces("cartpole")[0], 128, seed=31)
    np.testing.assert_array_equal(policy.act(obs), _reference(obs))
    # A plain function is deterministic: π̂(s) is the point mass at π(s).
    np.testing.assert_array_equal(policy.sample(obs, np.random.default_rng(0)), _reference(obs))
    assert policy.action_probabilities(obs) is None
    assert policy.sha256 == hashlib.sha256(HEURISTIC.read_bytes()).hexdigest()


@pytest.mark.parametrize("attr", ["softened", "make_softened"])
def test_policy_like_object_and_factory(attr: str) -> None:
    policy = load_policy(_src(attr), *env_spaces("cartpole"))
    obs = random_obs(env_spaces("cartpole")[0], 8, seed=32)
    np.testing.assert_array_equal(policy.act(obs), _reference(obs))
    probs = policy.action_probabilities(obs)
    np.testing.assert_allclose(probs[np.arange(8), _reference(obs)], 0.8)
    draws = policy.sample(np.repeat(obs[:1], 10000, axis=0), np.random.default_rng(1))
    share = float(np.mean(draws == _reference(obs[:1])[0]))
    assert abs(share - 0.8) < 4 * np.sqrt(0.8 * 0.2 / 10000)


def test_invalid_actions_are_call_errors() -> None:
    policy = load_policy(_src("invalid_far_right"), *env_spaces("cartpole"))
    obs = np.zeros((3, 4), np.float32)
    obs[1, 0] = 2.0
    with pytest.raises(PolicyCallError, match=r"returned action 2 outside Discrete\(2\)"):
        policy.act(obs)
    raising = load_policy(_src("fails_far_right"), *env_spaces("cartpole"))
    with pytest.raises(PolicyCallError, match="act raised ZeroDivisionError"):
        raising.act(obs)
    with pytest.raises(PolicyCallError, match=r"observation batch of shape \(4,\)"):
        raising.act(np.zeros(4, np.float32))


@pytest.mark.parametrize(
    ("attr", "expected"),
    [
        ("always_invalid", "outside Discrete(2)"),
        ("wrong_space", "action space mismatch"),
        ("two_args", "takes 2 required arguments"),
        ("NOT_CALLABLE", "names a int"),
        ("Softened", "names a class"),
        ("no_such_name", "has no attribute no_such_name"),
    ],
)
def test_bad_callables_are_load_errors(attr: str, expected: str) -> None:
    with pytest.raises(PolicyLoadError) as info:
        load_policy(_src(attr), *env_spaces("cartpole"))
    assert expected in str(info.value)
    assert str(HEURISTIC) in str(info.value)


def test_import_failures_are_load_errors(tmp_path: Path) -> None:
    with pytest.raises(PolicyLoadError, match="ModuleNotFoundError"):
        load_policy("no_such_module_xyz:act", *env_spaces("cartpole"))
    with pytest.raises(PolicyLoadError, match="file not found"):
        load_policy(f"{tmp_path / 'missing.py'}:act", *env_spaces("cartpole"))
