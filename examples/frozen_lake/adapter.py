"""FrozenLake-v1, slippery (0.8), on random 6x6 maps, through pifuzz's generic gymnasium adapter.

The layout is the set of holes, given to the env as its constructor ``desc``; the agent's
cell is read-only (the result of the replayed episode). The policy sees the whole map:
``observe`` is ``encode`` (the hole map and the agent's cell, one-hot), the observation
``train.py`` trained it on. Everything else -- restore by replay, keyed re-seeding,
rejection of an edit that changes the replayed prefix, JSON states, batched rollouts,
rendering -- is the generic adapter's.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium.envs.toy_text.frozen_lake import generate_random_map

from pifuzz_dsl.domain.gym_adapter import GymAdapter
from pifuzz_dsl.engine.adapter import StepResult
from pifuzz_dsl.schema import IntType, RecordType, SetType, StateSchema

SIZE = 6
P_FROZEN = 0.8
"""gymnasium's ``generate_random_map(SIZE, P_FROZEN)``: each cell frozen with 0.8."""
SUCCESS_RATE = 0.8
"""The slip: the intended move with 0.8, each perpendicular one with 0.1."""
CELL = RecordType(fields={"row": IntType(lo=0, hi=SIZE - 1), "col": IntType(lo=0, hi=SIZE - 1)})


def encode(holes: np.ndarray, cell: int) -> np.ndarray:
    """The policy's observation: the hole map, then the agent's cell, both one-hot."""
    agent = np.zeros(SIZE * SIZE, np.float32)
    agent[cell] = 1.0
    return np.concatenate([np.asarray(holes, np.float32).reshape(-1), agent])


def desc_of(holes: list[dict[str, int]]) -> list[str]:
    """A FrozenLake map with these holes (start top left, goal bottom right)."""
    grid = [["F"] * SIZE for _ in range(SIZE)]
    for h in holes:
        grid[h["row"]][h["col"]] = "H"
    grid[0][0], grid[-1][-1] = "S", "G"
    return ["".join(row) for row in grid]


class FrozenLakeAdapter(GymAdapter):
    env_id = "FrozenLake-v1"
    env_kwargs: ClassVar[dict[str, Any]] = {"is_slippery": True, "success_rate": SUCCESS_RATE,
                  "desc": generate_random_map(SIZE, P_FROZEN, seed=0)}
    terminated = "success if reward > 0"  # the goal pays 1, a hole 0
    schema = StateSchema(domain="frozen_lake", variables={
        "agent": CELL.model_copy(update={"readonly": True}),
        "holes": SetType(element=CELL, max_size=SIZE * SIZE - 2),
    })

    def __init__(self, **options):
        super().__init__(**options)
        self.observation_space = gym.spaces.Box(0.0, 1.0, (2 * SIZE * SIZE,), np.float32)

    def read(self, env):
        rows, cols = np.nonzero(env.desc == b"H")
        holes = [{"row": int(r), "col": int(c)} for r, c in zip(rows, cols, strict=True)]
        row, col = divmod(int(env.s), SIZE)
        return {"agent": {"row": row, "col": col}, "holes": holes}

    def build(self, layout):
        return {"desc": desc_of(layout["holes"])}

    def random_layout(self, rng):
        desc = generate_random_map(SIZE, P_FROZEN, seed=int(rng.integers(2**31 - 1)))
        return {"holes": [{"row": r, "col": c} for r in range(SIZE) for c in range(SIZE)
                          if desc[r][c] == "H"]}

    def observe(self):  # what the policy was trained on, not the env's cell index
        super().observe()  # checks there is a live state
        return encode(self._env.desc == b"H", int(self._env.s))

    def step(self, action):
        result = super().step(action)
        return StepResult(self.observe(), result.reward, result.outcome)
