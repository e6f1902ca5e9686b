"""Loading of the hand-made Highway states in ``tests/envs/fixtures/highway/``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from envs.highway.dynamics import HighwayState, StepOutcome, random_initial_state, step_scalar
from envs.highway.serialize import state_from_json

FIXTURES = Path(__file__).parent / "fixtures" / "highway"


def load(name: str) -> HighwayState:
    return state_from_json(json.loads((FIXTURES / f"{name}.json").read_text())["state"])


def fixture_names() -> list[str]:
    return sorted(p.stem for p in FIXTURES.glob("*.json"))


def walked_states(n: int, seed: int, max_walk: int = 12) -> list[HighwayState]:
    """Random initial states advanced by a few random actions (mid-episode states)."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        s = random_initial_state(rng)
        for _ in range(int(rng.integers(0, max_walk))):
            nxt, outcome = step_scalar(s, int(rng.integers(5)), int(rng.integers(1000)))
            if outcome != StepOutcome.RUNNING:
                break
            s = nxt
        out.append(s)
    return out
