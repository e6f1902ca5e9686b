"""Bad policy files and mismatched spaces give one clear PolicyLoadError, never code."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from pifuzz_dsl.policies import PolicyLoadError, load_policy
from tests.policies.policy_testutil import FIXTURES, env_spaces, fixture_path

BAD_FILES = [
    ("cartpole_dqn_truncated.zip", "truncated or corrupted"),
    ("cartpole_dqn_corrupt.zip", "corrupted ('policy.pth'"),
    ("not_a_model.zip", "not a complete stable-baselines3 model zip"),
    ("cartpole_dqn_custom_class.zip", "my_project.policies.MyPolicy"),
    ("cartpole_dqn_pickle_payload.zip", "weights_only"),
    ("cartpole_state_dict.pt", "not TorchScript"),
    ("make_fixtures.py", "unknown policy format"),
]


@pytest.mark.parametrize(("name", "expected"), BAD_FILES)
def test_bad_file_is_a_clear_error(name: str, expected: str) -> None:
    with pytest.raises(PolicyLoadError) as info:
        load_policy(fixture_path(name), *env_spaces("cartpole"))
    message = str(info.value)
    assert expected in message
    assert fixture_path(name) in message
    assert "Traceback" not in message


def test_untrusted_classes_point_at_trust_pickle() -> None:
    for name in ("cartpole_dqn_custom_class.zip", "cartpole_dqn_pickle_payload.zip"):
        with pytest.raises(PolicyLoadError, match="trust_pickle"):
            load_policy(fixture_path(name), *env_spaces("cartpole"))


def test_pickle_payload_never_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # the payload would create ./pifuzz_payload_ran
    with pytest.raises(PolicyLoadError):
        load_policy(fixture_path("cartpole_dqn_pickle_payload.zip"), *env_spaces("cartpole"))
    assert not (tmp_path / "pifuzz_payload_ran").exists()


def test_missing_file_and_directory() -> None:
    with pytest.raises(PolicyLoadError, match=r"policy file not found: .*nope\.zip"):
        load_policy(str(FIXTURES / "nope.zip"), *env_spaces("cartpole"))
    with pytest.raises(PolicyLoadError, match="is a directory"):
        load_policy(str(FIXTURES), *env_spaces("cartpole"))


def test_unreadable_file(tmp_path: Path) -> None:
    path = tmp_path / "locked.zip"
    path.write_bytes(Path(fixture_path("cartpole_dqn.zip")).read_bytes())
    path.chmod(0)
    if os.access(path, os.R_OK):  # running as root: permissions do not stop reading
        path.chmod(0o600)
        path.write_bytes(b"PK\x03\x04 not really a zip")
        expected = "truncated or corrupted"
    else:
        expected = "cannot read policy file"
    with pytest.raises(PolicyLoadError, match=expected):
        load_policy(str(path), *env_spaces("cartpole"))


@pytest.mark.parametrize(
    ("name", "env", "role"),
    [
        ("cartpole_dqn.zip", "pendulum", "observation"),
        ("cartpole_ppo.zip", "lunar", "observation"),
        ("pendulum_sac.zip", "cartpole", "observation"),
        ("cartpole_logits.ts", "lunar", "observation"),
    ],
)
def test_observation_space_mismatch_names_both_spaces(name: str, env: str, role: str) -> None:
    with pytest.raises(PolicyLoadError) as info:
        load_policy(fixture_path(name), *env_spaces(env))
    message = str(info.value)
    assert f"{role} space mismatch" in message
    assert "the policy expects Box(shape=(" in message
    assert "but the environment has Box(shape=(" in message
    env_dim = env_spaces(env)[0].shape[0]
    assert f"shape=({env_dim},)" in message


def test_action_space_mismatch_names_both_spaces() -> None:
    import gymnasium as gym

    obs_space, _ = env_spaces("cartpole")
    with pytest.raises(PolicyLoadError) as info:
        load_policy(fixture_path("cartpole_dqn.zip"), obs_space, gym.spaces.Discrete(3))
    assert "action space mismatch" in str(info.value)
    assert "expects Discrete(2) but the environment has Discrete(3)" in str(info.value)
    pend_obs, _ = env_spaces("pendulum")
    wider = gym.spaces.Box(-3.0, 3.0, (1,), dtype="float32")
    with pytest.raises(PolicyLoadError, match="different bounds"):
        load_policy(fixture_path("pendulum_td3.zip"), pend_obs, wider)


def test_weights_that_do_not_fit_are_an_error_naming_the_spaces() -> None:
    import gymnasium as gym

    # This zip has no JSON spaces, so only the strict state_dict load can notice.
    obs_space, _ = env_spaces("cartpole")
    with pytest.raises(PolicyLoadError) as info:
        load_policy(fixture_path("cartpole_dqn_no_spaces.zip"), obs_space, gym.spaces.Discrete(3))
    message = str(info.value)
    assert "saved weights do not fit" in message
    assert "action Discrete(3)" in message and "Box(shape=(4,)" in message
    assert "size mismatch" in message
    lunar_obs, _ = env_spaces("lunar")
    with pytest.raises(PolicyLoadError, match="saved weights do not fit"):
        load_policy(fixture_path("cartpole_dqn_no_spaces.zip"), lunar_obs, gym.spaces.Discrete(2))


def test_unsupported_env_space() -> None:
    import gymnasium as gym

    obs_space, _ = env_spaces("cartpole")
    with pytest.raises(PolicyLoadError, match="not supported"):
        load_policy(fixture_path("cartpole_dqn.zip"), obs_space, gym.spaces.MultiDiscrete([2, 2]))
