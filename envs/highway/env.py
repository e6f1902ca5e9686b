"""``pifuzz/Highway-v0`` and ``-v1``: the own Highway as a gymnasium environment (training).

``traffic`` picks the traffic law: ``"entry"`` (v0) or ``"stochastic"`` (v1, see
``envs.highway.dynamics``); everything else is the same.

``reset(seed=s)`` draws the initial state *and* the traffic seed from ``s``, so an episode
is a pure function of ``s`` and the actions. ``reset(options={"state": S, "traffic_seed":
r})`` starts from a given state (a ``HighwayState`` or its JSON form) under traffic seed r.
Crash and success terminate; the horizon truncates (``info["outcome"]`` says which).
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from envs.highway.dynamics import (
    DEFAULT_MAX_STEPS,
    N_ACTIONS,
    REWARD_CRASH,
    REWARD_SUCCESS,
    TRAFFIC_ENTRY,
    HighwayState,
    StepOutcome,
    check_traffic,
    normalize_seed,
    random_initial_state,
    step_scalar,
)
from envs.highway.observation import OBS_SIZE, observe
from envs.highway.render import render_state
from envs.highway.serialize import state_from_json


class HighwayEnv(gym.Env):
    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        render_mode: str | None = None,
        max_steps: int = DEFAULT_MAX_STEPS,
        traffic: str = TRAFFIC_ENTRY,
    ):
        self.traffic = check_traffic(traffic)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if max_steps < 1:
            raise ValueError(f"max_steps must be ≥ 1, got {max_steps}")
        self.render_mode = render_mode
        self.max_steps = max_steps
        self.observation_space = gym.spaces.Box(0.0, 1.0, shape=(OBS_SIZE,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(N_ACTIONS)
        self._state: HighwayState | None = None
        self._traffic_seed = 0
        self._steps = 0

    @property
    def state(self) -> HighwayState:
        if self._state is None:
            raise RuntimeError("call reset() before using the environment")
        return self._state

    @property
    def traffic_seed(self) -> int:
        return self._traffic_seed

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = options or {}
        given = options.get("state")
        if given is None:
            self._state = random_initial_state(self.np_random)
        elif isinstance(given, HighwayState):
            self._state = given
        else:
            self._state = state_from_json(given)
        if "traffic_seed" in options:
            self._traffic_seed = normalize_seed(options["traffic_seed"])
        else:
            self._traffic_seed = int(self.np_random.integers(0, 2**63))
        self._steps = 0
        return observe(self._state), {"t": self._state.t}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        nxt, outcome = step_scalar(self.state, int(action), self._traffic_seed, self.traffic)
        self._state = nxt
        self._steps += 1
        reward = 0.0
        terminated = outcome != StepOutcome.RUNNING
        if outcome == StepOutcome.CRASH:
            reward, name = REWARD_CRASH, "failure"
        elif outcome == StepOutcome.SUCCESS:
            reward, name = REWARD_SUCCESS, "success"
        else:
            name = None
        truncated = not terminated and self._steps >= self.max_steps
        if truncated:
            name = "truncated"
        return observe(nxt), reward, terminated, truncated, {"t": nxt.t, "outcome": name}

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        return render_state(self.state)
