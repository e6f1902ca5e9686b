"""Train the example's small PPO policy for slippery FrozenLake on random 6x6 maps.

Each training episode draws a new map with gymnasium's ``generate_random_map`` (the same
distribution the adapter's ``random_init`` draws from), so the policy has to read the map:
its observation is the adapter's ``observe`` (``encode`` in ``adapter.py``: the hole map
and the agent's cell, one-hot). The budget is deliberately small: a policy that falls
into avoidable holes is what a fuzzing example needs.

    nice -n 10 .venv/bin/python examples/frozen_lake/train.py            # ~5 min, 2 cores
    cd examples/frozen_lake && ../../.venv/bin/python train.py --evaluate frozen_lake_ppo.zip
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.envs.toy_text.frozen_lake import FrozenLakeEnv, generate_random_map
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import CheckpointCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv

HERE = Path(__file__).resolve().parent
OUT = HERE / "frozen_lake_ppo.zip"
RECORD = HERE / "frozen_lake_ppo.json"


def _adapter_module() -> Any:
    """``adapter.py`` beside this script, for its map size and observation encoding:
    the policy must be trained on exactly what the adapter will show it."""
    spec = importlib.util.spec_from_file_location("frozen_lake_adapter", HERE / "adapter.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


ADAPTER = _adapter_module()


GAMMA = 0.97
SHAPING = 0.05


def _potential(s: int) -> float:
    """Potential-based shaping (Ng et al. 1999: it keeps the optimal policies): minus a
    small multiple of the cell's Manhattan distance to the goal."""
    row, col = divmod(int(s), ADAPTER.SIZE)
    return -SHAPING * (2 * (ADAPTER.SIZE - 1) - row - col)


class RandomLake(gym.Env):
    """FrozenLake-v1 (slippery as the adapter's) on a fresh random map each episode,
    observed as the adapter observes it, with a shaped reward; 100 steps, as
    ``gym.make("FrozenLake-v1")`` allows. ``info["env_reward"]`` is the env's own."""

    def __init__(self) -> None:
        n = ADAPTER.SIZE
        self.observation_space = gym.spaces.Box(0.0, 1.0, (2 * n * n,), np.float32)
        self.action_space = gym.spaces.Discrete(4)
        self.lake: FrozenLakeEnv | None = None
        self.steps = 0

    def _obs(self, s: int) -> np.ndarray:
        assert self.lake is not None
        return ADAPTER.encode(self.lake.desc == b"H", s)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        map_seed = int(self.np_random.integers(2**31 - 1))
        desc = generate_random_map(ADAPTER.SIZE, ADAPTER.P_FROZEN, seed=map_seed)
        self.lake = FrozenLakeEnv(**{**ADAPTER.FrozenLakeAdapter.env_kwargs, "desc": desc})
        s, info = self.lake.reset(seed=int(self.np_random.integers(2**31 - 1)))
        self.steps = 0
        return self._obs(s), info

    def step(self, action: Any):
        assert self.lake is not None
        before = self.lake.s
        s, reward, terminated, _, info = self.lake.step(int(action))
        self.steps += 1
        info["env_reward"] = reward
        shaped = reward + GAMMA * _potential(s) * (not terminated) - _potential(before)
        return self._obs(s), float(shaped), terminated, self.steps >= 100, info


def evaluate(model: PPO, episodes: int, first_seed: int = 10_000) -> dict[str, Any]:
    """Outcome rates of the deterministic policy, one seed (map and slips) per episode."""
    env = RandomLake()
    won = fell = 0
    for i in range(episodes):
        obs, _ = env.reset(seed=first_seed + i)
        while True:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(int(action))
            reward = info["env_reward"]
            if terminated:
                won += reward > 0
                fell += reward <= 0
                break
            if truncated:
                break
    return {
        "episodes": episodes,
        "success_rate": won / episodes,
        "hole_rate": fell / episodes,
        "truncation_rate": (episodes - won - fell) / episodes,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--evaluate", type=Path, help="only evaluate this zip")
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--checkpoints", type=Path, help="save a checkpoint every 50k steps here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.evaluate is not None:
        print(json.dumps(evaluate(PPO.load(args.evaluate, device="cpu"), args.episodes)))
        return
    venv = make_vec_env(RandomLake, n_envs=8, seed=args.seed, vec_env_cls=DummyVecEnv)
    model = PPO(
        "MlpPolicy", venv, seed=args.seed, device="cpu", verbose=0,
        n_steps=256, batch_size=256, n_epochs=4, gamma=GAMMA, ent_coef=0.01, learning_rate=5e-4,
    )
    start = time.time()
    callback = None
    if args.checkpoints is not None:
        callback = CheckpointCallback(50_000 // 8, str(args.checkpoints), name_prefix="ppo")
    model.learn(args.steps, callback=callback)
    seconds = time.time() - start
    model.save(OUT)
    record = {
        "algorithm": "PPO (stable-baselines3), MlpPolicy 64x64, 8 envs in one process",
        "command": f".venv/bin/python examples/frozen_lake/train.py --steps {args.steps}",
        "timesteps": args.steps,
        "seed": args.seed,
        "training_seconds": round(seconds, 1),
        "machine": "2 cores shared with other jobs, torch 1 thread",
        "evaluation": "deterministic policy, map and slip seeds 10000..10499",
        **evaluate(model, args.episodes),
    }
    RECORD.write_text(json.dumps(record, indent=2) + "\n")
    print(json.dumps(record, indent=2))


if __name__ == "__main__":
    main()
