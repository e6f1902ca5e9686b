"""`BugStartEnv` over the Highway adapter and the fixture campaign's starts.

Hypothesis draws the share and seed: the episodes' starts are a pure function of the
reset seed (two environments agree step for step), share 0 never and share 1 always
starts at a bug, and the empirical share stays within binomial bounds. A bug start under
its seed is the campaign's own run: replaying the recorded failing actions fails again.
SB3's vectorised env steps it."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from envs.highway.adapter import HighwayAdapter
from pifuzz_dsl.engine.adapter import Outcome
from pifuzz_dsl.training import BugStartEnv, load_starts, make_vec_env

ROOT = Path(__file__).resolve().parents[2]
CAMPAIGN = ROOT / "tests" / "fixtures" / "training" / "highway_v1_seed31"
STARTS = load_starts(CAMPAIGN)


def make_env(share: float) -> BugStartEnv:
    return BugStartEnv(HighwayAdapter(traffic="stochastic"), STARTS, share)


def episode_trace(env: BugStartEnv, seed: int, episodes: int) -> list[tuple]:
    """(start kind, run seed, first obs, outcome) per episode, acting with a fixed rule."""
    trace = []
    obs, info = env.reset(seed=seed)
    for _ in range(episodes):
        first = obs.tobytes()
        outcome = None
        for k in range(200):
            obs, _r, term, trunc, step_info = env.step(k % env.action_space.n)
            if term or trunc:
                outcome = step_info["outcome"]
                break
        trace.append((info["start"], info["seed"], first, outcome))
        obs, info = env.reset()
    return trace


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(share=st.floats(0.0, 1.0), seed=st.integers(0, 2**31 - 1))
def test_same_seed_same_episodes(share: float, seed: int) -> None:
    assert episode_trace(make_env(share), seed, 4) == episode_trace(make_env(share), seed, 4)


@settings(max_examples=20, deadline=None)
@given(share=st.sampled_from([0.0, 1.0]), seed=st.integers(0, 2**31 - 1))
def test_share_zero_never_share_one_always(share: float, seed: int) -> None:
    env = make_env(share)
    kinds = set()
    for k in range(30):
        _obs, info = env.reset(seed=seed if k == 0 else None)
        kinds.add(info["start"])
    if share == 0:
        assert kinds == {"initial"}
    else:
        assert kinds and kinds <= {"bug", "witness"}


@settings(max_examples=10, deadline=None)
@given(share=st.floats(0.05, 0.95), seed=st.integers(0, 2**31 - 1))
def test_empirical_share_within_binomial_bounds(share: float, seed: int) -> None:
    env = make_env(share)
    n = 400
    hits = 0
    for k in range(n):
        _obs, info = env.reset(seed=seed if k == 0 else None)
        hits += info["start"] != "initial"
    sd = math.sqrt(n * share * (1 - share))
    assert abs(hits - n * share) <= 5 * sd + 1


def test_a_bug_start_replays_the_campaign_run() -> None:
    """Each FailureSeedBug start under its seed, driven by the recorded actions, fails as
    recorded; its first observation is the adapter's observation of the recorded state."""
    recs = [json.loads(line) for line in (CAMPAIGN / "bugs.jsonl").read_text().splitlines()]
    fsb = {r["seed"]: r for r in recs if r["oracle"] == "failureseedbug"}
    env = make_env(1.0)
    checked = 0
    env.reset(seed=0)
    for _ in range(300):
        obs, _info = env.reset()
        start = env.last_start
        assert start is not None
        rec = fsb.get(start.seed)
        if start.kind != "bug" or rec is None or rec["state"] != start.state:
            continue
        probe = HighwayAdapter(traffic="stochastic")
        probe.set_state(probe.state_from_json(rec["state"]))
        assert np.array_equal(obs, probe.observe())
        outcome = None
        for action in rec["evidence"]["actions"]:
            _obs, _r, term, trunc, step_info = env.step(action)
            if term or trunc:
                outcome = step_info["outcome"]
                break
        assert outcome == rec["evidence"]["outcome"] == Outcome.FAILURE.value
        checked += 1
    assert checked >= 5


def test_step_after_the_end_is_refused() -> None:
    env = make_env(0.0)
    env.reset(seed=3)
    with pytest.raises(RuntimeError):
        for _ in range(500):
            env.step(0)


@pytest.mark.parametrize("share", [-0.1, 1.5])
def test_share_out_of_range(share: float) -> None:
    with pytest.raises(ValueError):
        make_env(share)


def test_sb3_vec_env_steps_and_is_seeded() -> None:
    def run(seed: int) -> list[bytes]:
        vec = make_vec_env(lambda: HighwayAdapter(traffic="stochastic"), STARTS, 0.5,
                           n_envs=3, seed=seed)
        out = [vec.reset().tobytes()]
        for k in range(60):
            obs, _r, _done, _info = vec.step(np.array([k % 3, (k + 1) % 3, 1]))
            out.append(obs.tobytes())
        vec.close()
        return out

    a, b = run(11), run(11)
    assert a == b
    assert run(12) != a


def test_adapter_space_subclasses_become_gymnasium_spaces() -> None:
    """A saved model records the env's space classes: they must be gymnasium's own."""
    import gymnasium as gym

    class FastDiscrete(gym.spaces.Discrete):
        pass

    class FastActions(HighwayAdapter):
        @property
        def action_space(self) -> gym.Space:
            return FastDiscrete(5)

    adapter = FastActions(traffic="stochastic")
    assert type(adapter.action_space) is FastDiscrete
    env = BugStartEnv(adapter, STARTS, 0.5)
    assert type(env.action_space) is gym.spaces.Discrete
    assert env.action_space.n == adapter.action_space.n
    assert type(env.observation_space) is gym.spaces.Box
    assert env.observation_space == adapter.observation_space
