"""Train the shipped BipedalWalker-v3 PPO policy (issue 4, part 3).

PPO with normalised observations and rewards (``VecNormalize``) is the fastest route to a
walking policy on two shared cores: SAC/TD3 reach ~300 in fewer environment steps but run
at 40-60 steps/s here, PPO at ~1,000 (``/work/shared/DESIGN.md`` §6). Settings follow the
RL Baselines3 Zoo PPO entry for this env (gamma 0.999, GAE 0.95, clip 0.18, 10 epochs,
lr 3e-4, 5M steps) with 16 environments in one process and batch 128 instead of 64 to
halve the optimiser's share of the CPU.

The shipped policy must work on raw observations, so ``fold`` writes the VecNormalize
mean/variance into the first layer of the actor and critic networks:
``W (o - m) / s + b = (W / s) o + (b - W m / s)``. The only difference from the trained
pipeline is VecNormalize's clip at 10 standard deviations, which never binds on
observations the policy meets. The statistics are also saved beside the zip
(``bipedal_walker_vecnormalize.pkl``) for anyone who wants the exact pipeline.

Checkpoints (model + VecNormalize statistics) go to
``policies/_checkpoints/bipedal_walker/`` every ~100k steps; ``--resume`` continues from
the newest one.

    nice -n 10 nohup .venv/bin/python policies/train_bipedal_walker.py \
        > policies/_checkpoints/bipedal_walker.log 2>&1 &
    .venv/bin/python policies/train_bipedal_walker.py --export   # fold newest checkpoint
    .venv/bin/python policies/train_bipedal_walker.py --evaluate policies/bipedal_walker_ppo.zip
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
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

ENV_ID = "BipedalWalker-v3"
ROOT = Path(__file__).resolve().parent
CKPT_DIR = ROOT / "_checkpoints" / "bipedal_walker"
OUT = ROOT / "bipedal_walker_ppo.zip"
OUT_STATS = ROOT / "bipedal_walker_vecnormalize.pkl"
TOTAL_STEPS = 5_000_000
N_ENVS = 16
CKPT_EVERY = 100_000
PREFIX = "ppo"
HYPER = dict(
    n_steps=2048,
    batch_size=128,
    n_epochs=10,
    gamma=0.999,
    gae_lambda=0.95,
    learning_rate=3e-4,
    clip_range=0.18,
    ent_coef=0.0,
    max_grad_norm=0.5,
    vf_coef=0.5,
)


def checkpoint_steps(path: Path) -> int:
    match = re.search(r"_(\d+)_steps\.zip$", path.name)
    return int(match.group(1)) if match else -1


def latest_checkpoint(directory: Path) -> Path | None:
    """The checkpoint with the most steps that also has its VecNormalize statistics."""
    found = [p for p in directory.glob(f"{PREFIX}_*_steps.zip") if stats_path(p).exists()]
    return max(found, key=checkpoint_steps) if found else None


def stats_path(checkpoint: Path) -> Path:
    return checkpoint.with_name(checkpoint.name.replace(".zip", "_vecnormalize.pkl"))


class Checkpoints(BaseCallback):
    """Saves model and VecNormalize statistics together every ``every`` steps and logs the
    mean training return, so the log shows progress without a separate evaluation."""

    def __init__(self, every: int) -> None:
        super().__init__()
        self.every = every
        self.next_save = 0

    def _on_training_start(self) -> None:
        self.next_save = (self.num_timesteps // self.every + 1) * self.every

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.next_save:
            save_checkpoint(self.model)
            self.next_save += self.every
        return True


def save_checkpoint(model: PPO) -> Path:
    path = CKPT_DIR / f"{PREFIX}_{model.num_timesteps}_steps.zip"
    model.save(path)
    venv = model.get_vec_normalize_env()
    assert venv is not None
    venv.save(str(stats_path(path)))
    recent = [e["r"] for e in model.ep_info_buffer]
    mean = np.mean(recent) if recent else float("nan")
    print(f"checkpoint {path.name}: training return (last 100) {mean:.1f}", flush=True)
    return path


def train(total_steps: int, resume: bool, seed: int) -> None:
    CKPT_DIR.mkdir(parents=True, exist_ok=True)
    venv = make_vec_env(ENV_ID, n_envs=N_ENVS, seed=seed, vec_env_cls=DummyVecEnv)
    checkpoint = latest_checkpoint(CKPT_DIR) if resume else None
    if checkpoint is not None:
        print(f"resuming from {checkpoint}", flush=True)
        venv = VecNormalize.load(str(stats_path(checkpoint)), venv)
        venv.training = True
        model = PPO.load(checkpoint, env=venv, device="cpu")
    else:
        venv = VecNormalize(venv, norm_obs=True, norm_reward=True, gamma=HYPER["gamma"])
        model = PPO("MlpPolicy", venv, seed=seed, device="cpu", verbose=1, **HYPER)
    remaining = total_steps - model.num_timesteps
    print(f"training {remaining} more steps (done {model.num_timesteps})", flush=True)
    start = time.time()
    if remaining > 0:
        model.learn(
            remaining, callback=Checkpoints(CKPT_EVERY), reset_num_timesteps=checkpoint is None
        )
    final = save_checkpoint(model)
    print(f"trained to {model.num_timesteps} steps in {time.time() - start:.0f} s", flush=True)
    export(final)


def fold(model: PPO, stats: VecNormalize) -> PPO:
    """Fold observation normalisation into the first actor and critic layers (in place)."""
    mean = torch.as_tensor(stats.obs_rms.mean, dtype=torch.float32)
    std = torch.as_tensor(np.sqrt(stats.obs_rms.var + stats.epsilon), dtype=torch.float32)
    extractor = model.policy.mlp_extractor
    with torch.no_grad():
        for net in (extractor.policy_net, extractor.value_net):
            first = net[0]
            first.weight.div_(std)
            first.bias.sub_(first.weight @ mean)
    return model


def export(checkpoint: Path) -> None:
    """Write the raw-observation policy and the statistics next to it, then evaluate."""
    model = PPO.load(checkpoint, device="cpu")
    stats = VecNormalize.load(str(stats_path(checkpoint)), DummyVecEnv([lambda: gym.make(ENV_ID)]))
    stats.save(str(OUT_STATS))
    fold(model, stats).save(OUT)
    print(f"exported {checkpoint.name} -> {OUT.name}, {OUT_STATS.name}", flush=True)
    report(PPO.load(OUT, device="cpu"), 20)


def evaluate(model: PPO, episodes: int, first_seed: int = 10_000) -> list[float]:
    """Undiscounted returns of the deterministic policy on raw observations."""
    env = gym.make(ENV_ID)
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=first_seed + i)
        done, total = False, 0.0
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    env.close()
    return returns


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
    parser.add_argument("--export", nargs="?", const="latest", help="fold a checkpoint and ship it")
    parser.add_argument("--evaluate", type=Path, help="only evaluate this raw-observation zip")
    parser.add_argument("--episodes", type=int, default=20)
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.evaluate is not None:
        report(PPO.load(args.evaluate, device="cpu"), args.episodes)
    elif args.export is not None:
        chosen = latest_checkpoint(CKPT_DIR) if args.export == "latest" else Path(args.export)
        if chosen is None:
            raise SystemExit(f"no checkpoint with statistics in {CKPT_DIR}")
        export(chosen)
    else:
        train(args.steps, args.resume, args.seed)


if __name__ == "__main__":
    main()
