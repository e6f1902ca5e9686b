"""Train the shipped highway-env policy: SB3 DQN on ``highway-fast-v0`` (2 lanes, 10 vehicles).

Usage (from the repository root; single-threaded so it shares the machine):

    nohup nice -n 5 .venv/bin/python policies/train_highway_env.py --timesteps 30000 \
        > /tmp/train_highway_env.log 2>&1 &
    .venv/bin/python policies/train_highway_env.py --eval-only

The environment is configured exactly as ``envs.highway_env.adapter.HighwayEnvAdapter``
configures it (``env_config``), so the policy is tested on the distribution it was
trained on. Hyperparameters are the ones highway-env's documentation gives for DQN on
``highway-fast-v0`` (MlpPolicy [256, 256], lr 5e-4, buffer 15 000, learning_starts 200,
batch 32, γ 0.8, train_freq 1, gradient_steps 1, target_update_interval 50,
exploration_fraction 0.7). Evaluation runs the greedy policy on ``--episodes`` fresh
episodes (reset seeds ``EVAL_SEED_BASE + i``, disjoint from the training seed) and
reports the crash rate, the mean (undiscounted and γ-discounted) return and the mean
episode length. The aim is a decent, not perfect policy: the fuzzer needs bugs to find.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import gymnasium as gym
import highway_env  # noqa: F401  (registers highway-fast-v0)
import numpy as np
import torch

from envs.highway_env.adapter import ENV_ID, GAMMA, env_config

EVAL_SEED_BASE = 1_000_000
DEFAULT_OUT = Path("policies/highway_env_dqn.zip")


def make_env(lanes_count: int, vehicles_count: int) -> gym.Env:
    """The environment the adapter simulates (same id and config)."""
    return gym.make(ENV_ID, config=env_config(lanes_count, vehicles_count))


def evaluate(model_path: Path, episodes: int, lanes: int, vehicles: int) -> dict[str, float]:
    """Greedy evaluation over ``episodes`` seeded episodes."""
    from stable_baselines3 import DQN

    model = DQN.load(str(model_path), device="cpu")
    env = make_env(lanes, vehicles)
    returns, disc_returns, lengths, crashes = [], [], [], 0
    for i in range(episodes):
        obs, _ = env.reset(seed=EVAL_SEED_BASE + i)
        ret, disc, k = 0.0, 0.0, 0
        while True:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, info = env.step(int(action))
            ret += float(reward)
            disc += GAMMA**k * float(reward)
            k += 1
            if terminated or truncated:
                crashes += bool(info.get("crashed", False))
                break
        returns.append(ret)
        disc_returns.append(disc)
        lengths.append(k)
    env.close()
    return {
        "episodes": episodes,
        "crash_rate": crashes / episodes,
        "mean_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)),
        "mean_discounted_return": float(np.mean(disc_returns)),
        "mean_episode_steps": float(np.mean(lengths)),
    }


def train(timesteps: int, seed: int, out: Path, lanes: int, vehicles: int) -> float:
    """Train and save; returns wall-clock training seconds."""
    from stable_baselines3 import DQN

    env = make_env(lanes, vehicles)
    env.reset(seed=seed)
    model = DQN(
        "MlpPolicy",
        env,
        policy_kwargs={"net_arch": [256, 256]},
        learning_rate=5e-4,
        buffer_size=15_000,
        learning_starts=200,
        batch_size=32,
        gamma=GAMMA,
        train_freq=1,
        gradient_steps=1,
        target_update_interval=50,
        exploration_fraction=0.7,
        seed=seed,
        device="cpu",
        verbose=1,
    )
    t0 = time.perf_counter()
    model.learn(total_timesteps=timesteps, log_interval=50, progress_bar=False)
    elapsed = time.perf_counter() - t0
    model.save(str(out))
    env.close()
    return elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=30_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--lanes", type=int, default=2)
    parser.add_argument("--vehicles", type=int, default=10)
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    parser.add_argument("--eval-only", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    result: dict[str, object] = {"command": shlex.join([".venv/bin/python", *sys.argv])}
    if not args.eval_only:
        result["training_seconds"] = train(
            args.timesteps, args.seed, args.out, args.lanes, args.vehicles
        )
        result["timesteps"] = args.timesteps
        result["seed"] = args.seed
        print(json.dumps(result), flush=True)
    t0 = time.perf_counter()
    result.update(evaluate(args.out, args.episodes, args.lanes, args.vehicles))
    result["evaluation_seconds"] = time.perf_counter() - t0
    result["evaluation"] = (
        f"greedy policy, reset seeds {EVAL_SEED_BASE}..{EVAL_SEED_BASE + args.episodes - 1}, "
        f"gamma {GAMMA} for the discounted return"
    )
    result["env"] = {"id": ENV_ID, "config": env_config(args.lanes, args.vehicles)}
    result["machine"] = "2 cores shared, torch 1 thread"
    print(json.dumps(result, indent=2), flush=True)
    if not args.eval_only:
        args.out.with_suffix(".json").write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
