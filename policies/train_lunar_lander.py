"""Train the shipped LunarLander-v3 PPO policy (issue 4, part 3).

Hyper-parameters are the well-known good PPO settings for LunarLander (RL Baselines3 Zoo):
16 environments, 1024 steps each per update, batch 64, 4 epochs, gamma 0.999,
GAE lambda 0.98, entropy 0.01, 1M steps. Everything runs in one process
(``DummyVecEnv``) with one torch thread, because the machine's two cores are shared.

Checkpoints go to ``policies/_checkpoints/lunar_lander/`` every ~100k steps;
``--resume`` continues from the newest one, so a stopped run loses at most one interval.

    nice -n 10 nohup .venv/bin/python policies/train_lunar_lander.py \
        > policies/_checkpoints/lunar_lander.log 2>&1 &
    .venv/bin/python policies/train_lunar_lander.py --evaluate policies/lunar_lander_ppo.zip
"""

from __future__ import annotations

import argparse
import re
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import CheckpointCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv

ENV_ID = "LunarLander-v3"
ROOT = Path(__file__).resolve().parent
CKPT_DIR = ROOT / "_checkpoints" / "lunar_lander"
OUT = ROOT / "lunar_lander_ppo.zip"
TOTAL_STEPS = 1_000_000
N_ENVS = 16
CKPT_EVERY = 100_000
PREFIX = "ppo"
HYPER = dict(
    n_steps=1024,
    batch_size=64,
    n_epochs=4,
    gamma=0.999,
    gae_lambda=0.98,
    ent_coef=0.01,
)


def latest_checkpoint(directory: Path) -> Path | None:
    """The checkpoint with the most steps (SB3 names them ``<prefix>_<steps>_steps.zip``)."""
    best: tuple[int, Path] | None = None
    for path in directory.glob(f"{PREFIX}_*_steps.zip"):
        match = re.search(r"_(\d+)_steps\.zip$", path.name)
        if match and (best is None or int(match.group(1)) > best[0]):
            best = (int(match.group(1)), path)
    return None if best is None else best[1]


def evaluate(model: PPO, episodes: int, first_seed: int = 10_000) -> list[float]:
    """Undiscounted returns of the deterministic policy, one seed per episode."""
    env = gym.make(ENV_ID)
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=first_seed + i)
        done, total = False, 0.0
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(int(action))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    env.close()
    return returns


def train(total_steps: int, resume: bool, seed: int) -> None:
    CKPT_DIR.mkdir(parents=True, exist_ok=True)
    venv = make_vec_env(ENV_ID, n_envs=N_ENVS, seed=seed, vec_env_cls=DummyVecEnv)
    checkpoint = latest_checkpoint(CKPT_DIR) if resume else None
    if checkpoint is not None:
        print(f"resuming from {checkpoint}", flush=True)
        model = PPO.load(checkpoint, env=venv, device="cpu")
    else:
        model = PPO("MlpPolicy", venv, seed=seed, device="cpu", verbose=1, **HYPER)
    remaining = total_steps - model.num_timesteps
    print(f"training {remaining} more steps (done {model.num_timesteps})", flush=True)
    start = time.time()
    if remaining > 0:
        callback = CheckpointCallback(
            save_freq=max(CKPT_EVERY // N_ENVS, 1), save_path=str(CKPT_DIR), name_prefix=PREFIX
        )
        model.learn(remaining, callback=callback, reset_num_timesteps=checkpoint is None)
    model.save(CKPT_DIR / f"{PREFIX}_{model.num_timesteps}_steps.zip")
    model.save(OUT)
    print(f"trained to {model.num_timesteps} steps in {time.time() - start:.0f} s", flush=True)
    report(model, 100)


def report(model: PPO, episodes: int) -> None:
    returns = evaluate(model, episodes)
    print(
        f"evaluation over {episodes} episodes: mean {np.mean(returns):.1f} "
        f"std {np.std(returns):.1f} min {np.min(returns):.1f}",
        flush=True,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=TOTAL_STEPS, help="total training steps")
    parser.add_argument("--resume", action="store_true", help="continue from the newest checkpoint")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--evaluate", type=Path, help="only evaluate this zip")
    parser.add_argument("--episodes", type=int, default=100)
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.evaluate is not None:
        report(PPO.load(args.evaluate, device="cpu"), args.episodes)
    else:
        train(args.steps, args.resume, args.seed)


if __name__ == "__main__":
    main()
