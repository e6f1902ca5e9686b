"""The policies shipped in ``policies/`` are the trained ones their JSON records describe.

Loaded the way ``pifuzz fuzz`` loads them (weights only, spaces checked against the
adapter) and played on fresh episodes, so a stale, untrained or mismatched file fails here.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from envs.highway.adapter import HighwayAdapter
from pifuzz_dsl.engine.adapter import Outcome
from pifuzz_dsl.policies import load_policy

POLICIES = Path(__file__).resolve().parents[2] / "policies"


def test_shipped_highway_dqn_wins_most_fresh_episodes() -> None:
    record = json.loads((POLICIES / "highway_dqn.json").read_text())
    adapter = HighwayAdapter()
    policy = load_policy(str(POLICIES / "highway_dqn.zip"), adapter.observation_space,
                         adapter.action_space)
    rng = np.random.default_rng(2026)
    states = [adapter.random_init(rng) for _ in range(100)]
    runs = adapter.rollout_batch(states, list(range(100)), policy.act)
    wins = sum(run.outcome is Outcome.SUCCESS for run in runs) / len(runs)
    # The recorded evaluation (500 episodes) found a win rate of 0.972; 100 episodes
    # drawn here differ, so allow for sampling error, but not for an untrained file.
    assert record["win_rate"] > 0.9
    assert wins >= 0.85, wins
