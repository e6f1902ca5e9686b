"""Train the shipped Highway policy: SB3 DQN on ``pifuzz/Highway-v1``, then evaluate it.

Usage (from the repository root; single-threaded so it shares the machine):

    nice -n 10 .venv/bin/python policies/train_highway.py --timesteps 300000 \
        --checkpoint-every 50000 --out policies/highway_dqn.zip > /tmp/train_highway.log 2>&1
    .venv/bin/python policies/train_highway.py --eval-only --out policies/highway_dqn.zip

``--env pifuzz/Highway-v0`` trains and evaluates on the old, nearly deterministic traffic
(``policies/highway_dqn_v0.zip`` was trained so, 200k steps, seed 0).

Evaluation runs the greedy policy on ``--episodes`` fresh episodes (reset seeds
``EVAL_SEED_BASE + i``, disjoint from training) and reports the mean discounted return
(γ = 0.95, the paper's measure: its DQN 21, best case ≈ 30) and the win/crash/truncation
rates. The aim is a decent, not perfect policy: the fuzzer needs bugs to find.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import envs.highway  # noqa: F401  (registers pifuzz/Highway-v0 and -v1)
from envs.highway.dynamics import GAMMA

EVAL_SEED_BASE = 1_000_000
CHECKPOINTS = Path("policies/_checkpoints")
DEFAULT_ENV = "pifuzz/Highway-v1"


def evaluate(model_path: Path, episodes: int, env_id: str = DEFAULT_ENV) -> dict[str, float]:
    """Greedy evaluation over ``episodes`` seeded episodes."""
    from stable_baselines3 import DQN

    model = DQN.load(str(model_path), device="cpu")
    env = gym.make(env_id)
    returns, outcomes, lengths = [], [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=EVAL_SEED_BASE + i)
        ret, k = 0.0, 0
        while True:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, info = env.step(int(action))
            ret += GAMMA**k * reward
            k += 1
            if terminated or truncated:
                break
        returns.append(ret)
        outcomes.append(info["outcome"])
        lengths.append(k)
    env.close()
    r = np.asarray(returns)
    return {
        "episodes": episodes,
        "mean_discounted_return": float(r.mean()),
        "std_discounted_return": float(r.std()),
        "win_rate": outcomes.count("success") / episodes,
        "crash_rate": outcomes.count("failure") / episodes,
        "truncation_rate": outcomes.count("truncated") / episodes,
        "mean_episode_length": float(np.mean(lengths)),
    }


def train(
    timesteps: int, seed: int, out: Path, checkpoint_every: int = 0, env_id: str = DEFAULT_ENV
) -> float:
    """Train and save; returns wall-clock training seconds."""
    from stable_baselines3 import DQN

    env = gym.make(env_id)
    model = DQN(
        "MlpPolicy",
        env,
        learning_rate=5e-4,
        buffer_size=100_000,
        learning_starts=5_000,
        batch_size=64,
        gamma=GAMMA,
        train_freq=4,
        gradient_steps=1,
        target_update_interval=2_000,
        exploration_fraction=0.3,
        exploration_final_eps=0.05,
        policy_kwargs={"net_arch": [128, 128]},
        seed=seed,
        device="cpu",
        verbose=1,
    )
    callbacks = []
    if checkpoint_every:
        from stable_baselines3.common.callbacks import CheckpointCallback

        callbacks.append(
            CheckpointCallback(checkpoint_every, str(CHECKPOINTS), name_prefix="highway_dqn")
        )
    t0 = time.perf_counter()
    model.learn(
        total_timesteps=timesteps, log_interval=500, progress_bar=False, callback=callbacks
    )
    elapsed = time.perf_counter() - t0
    model.save(str(out))
    return elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=300_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--out", type=Path, default=Path("policies/highway_dqn.zip"))
    parser.add_argument("--eval-only", action="store_true")
    parser.add_argument("--env", default=DEFAULT_ENV, help="gymnasium id (default %(default)s)")
    parser.add_argument(
        "--checkpoint-every", type=int, default=0,
        help="also save policies/_checkpoints/highway_dqn_<steps>_steps.zip every N steps",
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    result: dict[str, float] = {}
    if not args.eval_only:
        result["training_seconds"] = train(
            args.timesteps, args.seed, args.out, args.checkpoint_every, args.env
        )
        result["timesteps"] = args.timesteps
        print(json.dumps(result), flush=True)
    result.update(evaluate(args.out, args.episodes, args.env))
    print(json.dumps(result, indent=2), flush=True)


if __name__ == "__main__":
    main()
