"""The policies shipped in ``policies/`` are the trained ones their JSON records describe.

Loaded the way ``pifuzz fuzz`` loads them (weights only, spaces checked against the
adapter) and played on fresh episodes, so a stale, untrained or mismatched file fails here.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from envs.highway.adapter import HighwayAdapter
from pifuzz_dsl.engine.adapter import Outcome
from pifuzz_dsl.policies import load_policy

POLICIES = Path(__file__).resolve().parents[2] / "policies"


@pytest.mark.parametrize(("name", "traffic"), [("highway_dqn", "stochastic"),
                                              ("highway_dqn_v0", "entry")])
def test_shipped_highway_dqn_wins_most_fresh_episodes(name: str, traffic: str) -> None:
    """The v1 DQN on Highway-v1's traffic, the v0 one (kept for v0 campaigns) on v0's."""
    record = json.loads((POLICIES / f"{name}.json").read_text())
    assert record["env"] == ("pifuzz/Highway-v1" if traffic == "stochastic"
                             else "pifuzz/Highway-v0")
    adapter = HighwayAdapter(traffic=traffic)
    policy = load_policy(str(POLICIES / f"{name}.zip"), adapter.observation_space,
                         adapter.action_space)
    rng = np.random.default_rng(2026)
    states = [adapter.random_init(rng) for _ in range(100)]
    runs = adapter.rollout_batch(states, list(range(100)), policy.act)
    wins = sum(run.outcome is Outcome.SUCCESS for run in runs) / len(runs)
    # The recorded evaluations (500 episodes) found win rates of 0.952 (v1), 0.972 (v0); 100
    # episodes drawn here differ, so allow for sampling error, not for an untrained file.
    assert record["win_rate"] > 0.9
    assert wins >= 0.85, wins
