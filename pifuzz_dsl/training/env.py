"""A gymnasium environment over any ``EnvAdapter`` that starts some episodes at bug states.

``BugStartEnv.reset`` draws, from its own seeded generator, whether this episode starts
from one of the campaign's start states (probability ``share``) or from the adapter's own
initial state distribution (``random_init``). A start runs under its record's seed
(``set_seed`` after ``set_state``, the adapter's randomness contract), so the episode
replays the very run the campaign judged, until the policy acts differently. The
episode's steps are the adapter's: ``terminated`` on success or failure, ``truncated``
at the adapter's horizon; the reward is the adapter's.

Only the ``EnvAdapter`` methods are used, so any domain works; ``make_vec_env`` builds
SB3's ``DummyVecEnv`` from a factory of adapters (one per sub-environment). The draws
depend only on the seed passed to ``reset`` (SB3 passes ``seed + i`` to sub-env ``i``),
so the same seed gives the same episodes' starts in any process.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from pifuzz_dsl.engine.adapter import EnvAdapter, Outcome
from pifuzz_dsl.training.starts import StartState

SEED_BOUND = 2**31
"""Seeds drawn for episodes from the adapter's own initial states lie in ``[0, 2**31)``."""


def plain_space(space: gym.Space) -> gym.Space:
    """``space`` as gymnasium's own class. An adapter may subclass ``Discrete`` or ``Box``
    (a faster membership test, say); SB3 pickles the class into every zip it saves, so a
    subclass would make the new policy unreadable without the adapter's module, and the
    safe loader compares spaces by class name. Other spaces pass as they are."""
    if isinstance(space, gym.spaces.Discrete):
        return gym.spaces.Discrete(int(space.n), start=int(space.start))
    if isinstance(space, gym.spaces.Box):
        return gym.spaces.Box(space.low, space.high, space.shape, space.dtype)
    return space


class BugStartEnv(gym.Env):
    """Episodes of ``adapter``; a share ``share`` of them starts from ``starts``."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, adapter: EnvAdapter, starts: Sequence[StartState], share: float) -> None:
        if not 0.0 <= share <= 1.0:
            raise ValueError(f"share must lie in [0, 1], got {share}")
        if share > 0 and not starts:
            raise ValueError("a share of bug starts needs at least one start state")
        self.adapter = adapter
        self.starts = list(starts)
        self.share = float(share)
        self.observation_space = plain_space(adapter.observation_space)
        self.action_space = plain_space(adapter.action_space)
        self.last_start: StartState | None = None
        """The start of the current episode (``None``: the adapter's own initial state)."""
        self.episode_seed = 0
        self._running = False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        rng = self.np_random
        # Both draws happen on every reset, so the stream does not depend on which branch
        # the previous episodes took.
        u = float(rng.random())
        pick = int(rng.integers(0, max(len(self.starts), 1)))
        own_seed = int(rng.integers(0, SEED_BOUND))
        if self.starts and u < self.share:
            start = self.starts[pick]
            state = self.adapter.state_from_json(start.state)
            run_seed = start.seed if start.seed is not None else own_seed
            self.last_start = start
        else:
            state = self.adapter.random_init(rng)
            run_seed = own_seed
            self.last_start = None
        self.adapter.set_state(state)
        self.adapter.set_seed(run_seed)
        self.episode_seed = run_seed
        self._running = True
        kind = self.last_start.kind if self.last_start is not None else "initial"
        return np.asarray(self.adapter.observe()), {"start": kind, "seed": run_seed}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not self._running:
            raise RuntimeError("reset() before step(): the episode has ended")
        result = self.adapter.step(action)
        terminated = result.outcome in (Outcome.SUCCESS, Outcome.FAILURE)
        truncated = result.outcome is Outcome.TRUNCATED
        self._running = not (terminated or truncated)
        info: dict[str, Any] = {}
        if result.outcome is not None:
            info["outcome"] = result.outcome.value
        return np.asarray(result.observation), float(result.reward), terminated, truncated, info

    def close(self) -> None:
        self.adapter.close()


def make_vec_env(
    adapter_factory: Callable[[], EnvAdapter],
    starts: Sequence[StartState],
    share: float,
    n_envs: int = 1,
    seed: int = 0,
) -> Any:
    """SB3's ``DummyVecEnv`` of ``n_envs`` ``BugStartEnv``s, seeded ``seed + i``."""
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    if n_envs < 1:
        raise ValueError(f"n_envs must be >= 1, got {n_envs}")

    def one() -> gym.Env:
        return Monitor(BugStartEnv(adapter_factory(), starts, share))

    vec = DummyVecEnv([one] * n_envs)
    vec.seed(seed)
    return vec
