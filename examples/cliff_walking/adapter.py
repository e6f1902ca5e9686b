"""CliffWalking-v1, slippery, with random cliffs, through pifuzz's generic gymnasium adapter.

The layout is the set of cliff cells. CliffWalking builds its cliff and transition table
in the constructor and has no option for them, so the adapter edits the env right after
``reset`` (``edit``: ``set_cliff``). A fall is a failure (gymnasium puts the agent back at
the start with reward -100; pifuzz ends the run there). The policy sees the whole map:
``observe`` is ``encode`` (the cliff map and the agent's cell, one-hot), what ``train.py``
trained it on. Everything else is the generic adapter's.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.envs.toy_text.cliffwalking import CliffWalkingEnv

from pifuzz_dsl.domain.gym_adapter import GymAdapter
from pifuzz_dsl.engine.adapter import Outcome, StepResult
from pifuzz_dsl.schema import IntType, RecordType, SetType, StateSchema

ROWS, COLS = 4, 12
P_CLIFF = 0.3
FALL = -100


def random_cliff(rng: np.random.Generator) -> np.ndarray:
    """A cliff map: cells of rows 2 and 3, columns 1..10, each a cliff with ``P_CLIFF``;
    rows 0 and 1 and the outer columns stay safe, so a path to the goal always exists."""
    cliff = np.zeros((ROWS, COLS), bool)
    cliff[2:, 1:-1] = rng.random((2, COLS - 2)) < P_CLIFF
    return cliff


def set_cliff(env: CliffWalkingEnv, cliff: np.ndarray) -> None:
    """Give ``env`` this cliff map (gymnasium builds the transition table from it)."""
    env._cliff = np.array(cliff, bool)
    env.P = {s: {a: env._calculate_transition_prob(np.unravel_index(s, env.shape), a)
                 for a in range(env.nA)} for s in range(env.nS)}


def encode(cliff: np.ndarray, cell: int) -> np.ndarray:
    """The policy's observation: the cliff map, then the agent's cell, both one-hot."""
    agent = np.zeros(ROWS * COLS, np.float32)
    agent[cell] = 1.0
    return np.concatenate([np.asarray(cliff, np.float32).reshape(-1), agent])


class CliffWalkingAdapter(GymAdapter):
    env_id = "CliffWalking-v1"
    env_kwargs = {"is_slippery": True}  # noqa: RUF012 (read only)
    terminated = "success"  # only the goal terminates
    max_steps = 100  # CliffWalking-v1 registers no time limit
    schema = StateSchema(domain="cliff_walking", variables={
        "agent": RecordType(readonly=True, fields={
            "row": IntType(lo=0, hi=ROWS - 1), "col": IntType(lo=0, hi=COLS - 1)}),
        "cliff": SetType(max_size=2 * (COLS - 2), element=RecordType(fields={
            "row": IntType(lo=2, hi=ROWS - 1), "col": IntType(lo=1, hi=COLS - 2)})),
    })

    def __init__(self, **options):
        super().__init__(**options)
        self.observation_space = gym.spaces.Box(0.0, 1.0, (2 * ROWS * COLS,), np.float32)

    def read(self, env):
        cells = zip(*np.nonzero(env._cliff), strict=True)
        row, col = divmod(int(env.s), COLS)
        return {"agent": {"row": row, "col": col},
                "cliff": [{"row": int(r), "col": int(c)} for r, c in cells]}

    def after_reset(self, env, layout):  # also for an unedited state: envs are reused
        cliff = np.zeros((ROWS, COLS), bool)
        cliff[3, 1:-1] = layout is None  # gymnasium's own cliff
        for c in (layout or {}).get("cliff", []):
            cliff[c["row"], c["col"]] = True
        set_cliff(env, cliff)

    def random_layout(self, rng):
        cells = zip(*np.nonzero(random_cliff(rng)), strict=True)
        return {"cliff": [{"row": int(r), "col": int(c)} for r, c in cells]}

    def outcome(self, env, obs, reward, terminated, truncated):
        fell = reward <= FALL  # gymnasium puts the agent back at the start: pifuzz ends here
        return Outcome.FAILURE if fell else super().outcome(env, obs, reward, terminated, truncated)

    def observe(self):  # what the policy was trained on, not the env's cell index
        super().observe()  # checks there is a live state
        return encode(self._env._cliff, int(self._env.s))

    def step(self, action):
        result = super().step(action)
        return StepResult(self.observe(), result.reward, result.outcome)
