"""Train the example's small PPO policy for slippery CliffWalking on random cliff maps.

Each training episode draws a new cliff map with ``random_cliff`` from ``adapter.py`` (the
distribution the adapter's ``random_init`` draws from), so the policy has to read the map:
its observation is the adapter's ``observe`` (``encode``: the cliff map and the agent's
cell, one-hot). A fall ends the episode here (reward -100), as it is a failure for pifuzz;
gymnasium's env would put the agent back at the start. The budget is deliberately small: a
policy that walks into avoidable falls is what a fuzzing example needs.

    nice -n 10 .venv/bin/python examples/cliff_walking/train.py            # ~5 min, 2 cores
    cd examples/cliff_walking && ../../.venv/bin/python train.py --evaluate cliff_walking_ppo.zip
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
from gymnasium.envs.toy_text.cliffwalking import CliffWalkingEnv
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import CheckpointCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv

HERE = Path(__file__).resolve().parent
OUT = HERE / "cliff_walking_ppo.zip"
RECORD = HERE / "cliff_walking_ppo.json"


def _adapter_module() -> Any:
    """``adapter.py`` beside this script, for its map size and observation encoding:
    the policy must be trained on exactly what the adapter will show it."""
    spec = importlib.util.spec_from_file_location("cliff_walking_adapter", HERE / "adapter.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


ADAPTER = _adapter_module()


GAMMA = 0.99


def _potential(s: int) -> float:
    """Potential-based shaping (Ng et al. 1999: it keeps the optimal policies): minus a
    multiple of the cell's Manhattan distance to the goal."""
    row, col = divmod(int(s), ADAPTER.COLS)
    return -0.2 * float((ADAPTER.ROWS - 1 - row) + (ADAPTER.COLS - 1 - col))


class RandomCliff(gym.Env):
    """CliffWalking-v1 (slippery) with a fresh random cliff map each episode, observed as
    the adapter observes it, with a training reward (+10 at the goal, -10 for a fall,
    -0.1 a step, shaped); a fall ends the episode; 100 steps at most.
    ``info["env_reward"]`` is the env's own."""

    def __init__(self) -> None:
        n = ADAPTER.ROWS * ADAPTER.COLS
        self.observation_space = gym.spaces.Box(0.0, 1.0, (2 * n,), np.float32)
        self.action_space = gym.spaces.Discrete(4)
        self.cliffs = CliffWalkingEnv(is_slippery=True)
        self.steps = 0

    def _obs(self, s: int) -> np.ndarray:
        return ADAPTER.encode(self.cliffs._cliff, s)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        ADAPTER.set_cliff(self.cliffs, ADAPTER.random_cliff(self.np_random))
        s, info = self.cliffs.reset(seed=int(self.np_random.integers(2**31 - 1)))
        self.steps = 0
        return self._obs(s), info

    def step(self, action: Any):
        before = self.cliffs.s
        s, reward, terminated, _, info = self.cliffs.step(int(action))
        self.steps += 1
        info["env_reward"] = reward
        end = terminated or reward <= ADAPTER.FALL
        # gymnasium's rewards (-1 a step, -100 a fall) make hiding in a safe corner for
        # 100 steps as good as anything: train on a goal bonus and a milder step cost
        base = -10.0 if reward <= ADAPTER.FALL else 10.0 if terminated else -0.1
        shaped = base + GAMMA * _potential(s) * (not end) - _potential(before)
        return self._obs(s), float(shaped), end, self.steps >= 100, info


def evaluate(model: PPO, episodes: int, first_seed: int = 10_000) -> dict[str, Any]:
    """Outcome rates of the deterministic policy, one seed (map and slips) per episode."""
    env = RandomCliff()
    won = fell = 0
    for i in range(episodes):
        obs, _ = env.reset(seed=first_seed + i)
        while True:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(int(action))
            reward = info["env_reward"]
            if terminated:
                won += reward > ADAPTER.FALL
                fell += reward <= ADAPTER.FALL
                break
            if truncated:
                break
    return {
        "episodes": episodes,
        "success_rate": won / episodes,
        "fall_rate": fell / episodes,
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
    venv = make_vec_env(RandomCliff, n_envs=8, seed=args.seed, vec_env_cls=DummyVecEnv)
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
        "command": f".venv/bin/python examples/cliff_walking/train.py --steps {args.steps}",
        "timesteps": args.steps,
        "seed": args.seed,
        "training_seconds": round(seconds, 1),
        "machine": "2 cores shared with other jobs, torch 1 thread",
        "evaluation": "deterministic policy, cliff map and slip seeds 10000..10499",
        **evaluate(model, args.episodes),
    }
    RECORD.write_text(json.dumps(record, indent=2) + "\n")
    print(json.dumps(record, indent=2))


if __name__ == "__main__":
    main()
