"""Continue training a stable-baselines3 model on a campaign's bug states (``pifuzz retrain``).

The model is rebuilt the way ``pifuzz_dsl.policies.sb3_zip`` loads one without running
code from the file: the algorithm and policy class from the zip's JSON ``data``, the
weights with ``torch.load(weights_only=True)``; a fresh SB3 algorithm object of that kind
is built on a ``BugStartEnv`` and given those weights. Training-only hyper-parameters SB3
stores only as pickles (schedules, ``train_freq``) are not read: this module sets its
own, small-step fine-tuning values (``FineTuneConfig``). ``trust_pickle`` uses SB3's own
``load`` instead (the file's pickles run) and keeps the saved hyper-parameters but the
learning rate and exploration the config names.

Evaluation (``evaluate``) runs the greedy policy, as the fuzzer loads it, on episodes
from the adapter's own initial states: episode ``i`` starts at
``random_init(default_rng(base + i))`` under seed ``base + i``. The record of a retrained
policy evaluates the original the same way, so the two win rates compare like for like.
"""

from __future__ import annotations

import io
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pifuzz_dsl.engine.adapter import BatchedRollouts, EnvAdapter, Outcome, Run
from pifuzz_dsl.engine.rollout import single_rollout
from pifuzz_dsl.policies.base import PolicyLoadError, check_space, read_policy_file, space_info
from pifuzz_dsl.training.env import make_vec_env
from pifuzz_dsl.training.starts import StartState

EVAL_SEED_BASE = 1_000_000
"""Evaluation episodes use seeds ``EVAL_SEED_BASE + i``; keep training seeds below it."""

ALGORITHMS = ("DQN", "PPO")
ProgressFn = Callable[[int, int], None]


@dataclass(frozen=True)
class FineTuneConfig:
    """How to continue training. Small steps and little exploration: the model is already
    good almost everywhere, and large updates would lose states it wins (regressions)."""

    steps: int
    share: float = 0.5
    seed: int = 0
    n_envs: int = 1
    learning_rate: float = 1e-4
    exploration: float = 0.05
    """DQN: the constant ε of the fine-tuning run."""
    learning_starts: int = 1_000
    checkpoint_every: int = 0
    checkpoint_dir: Path | None = None


@dataclass
class FineTuneResult:
    algorithm: str
    seconds: float
    steps: int
    checkpoints: list[str] = field(default_factory=list)


def read_sb3_model(source: str) -> tuple[str, type, dict[str, Any], dict[str, Any], dict[str, Any]]:
    """(algorithm, policy class, policy kwargs, weights, data) of an SB3 zip, nothing
    unpickled. ``PolicyLoadError`` for a file that is not one, or of another algorithm."""
    from pifuzz_dsl.policies import sb3_zip

    raw = read_policy_file(source)
    try:
        archive = zipfile.ZipFile(io.BytesIO(raw))
    except (zipfile.BadZipFile, OSError, ValueError) as err:
        raise PolicyLoadError(f"policy {source}: not a readable zip file ({err})") from None
    with archive:
        if not sb3_zip.is_sb3_zip(archive):
            raise PolicyLoadError(f"policy {source}: not a stable-baselines3 model zip "
                                  "(retrain continues training SB3 models only)")
        data = sb3_zip._read_data(source, archive)
        algorithm = sb3_zip._algorithm(data)
        if algorithm not in ALGORITHMS:
            raise PolicyLoadError(f"policy {source}: saved by SB3 {algorithm}; retrain "
                                  f"supports {' and '.join(ALGORITHMS)}")
        cls, _family, _name = sb3_zip._policy_class(source, data)
        kwargs = sb3_zip._policy_kwargs(source, data)
        weights = sb3_zip._read_weights(source, archive)
    return algorithm, cls, kwargs, weights, data


def check_spaces(source: str, data: dict[str, Any], adapter: EnvAdapter) -> None:
    """The saved spaces must be the adapter's (``PolicyLoadError`` names the difference)."""
    from pifuzz_dsl.policies import sb3_zip

    for role, key, space in (("observation", "observation_space", adapter.observation_space),
                             ("action", "action_space", adapter.action_space)):
        saved = sb3_zip._saved_space(data.get(key))
        if saved is not None:
            check_space(source, role, saved, space)


def _number(data: dict[str, Any], key: str, default: Any) -> Any:
    value = data.get(key, default)
    return value if isinstance(value, int | float) and not isinstance(value, bool) else default


def build_model(source: str, vec_env: Any, config: FineTuneConfig, *,
                trust_pickle: bool = False) -> tuple[str, Any]:
    """The SB3 model of ``source`` on ``vec_env``, ready to ``learn``."""
    import stable_baselines3 as sb3

    algorithm, cls, kwargs, weights, data = read_sb3_model(source)
    if trust_pickle:
        model = getattr(sb3, algorithm).load(source, env=vec_env, device="cpu")
        model.learning_rate = config.learning_rate
        model._setup_lr_schedule()
        if algorithm == "DQN":
            model.exploration_initial_eps = model.exploration_final_eps = config.exploration
            model.learning_starts = config.learning_starts
            from stable_baselines3.common.utils import LinearSchedule

            model.exploration_schedule = LinearSchedule(config.exploration, config.exploration,
                                                        1.0)
        return algorithm, model
    common = dict(learning_rate=config.learning_rate, policy_kwargs=kwargs,
                  gamma=_number(data, "gamma", 0.99), seed=config.seed, device="cpu",
                  verbose=0)
    if algorithm == "DQN":
        model = sb3.DQN(
            cls, vec_env,
            buffer_size=int(_number(data, "buffer_size", 100_000)),
            learning_starts=config.learning_starts,
            batch_size=int(_number(data, "batch_size", 64)),
            tau=float(_number(data, "tau", 1.0)),
            train_freq=4,
            gradient_steps=int(_number(data, "gradient_steps", 1)),
            target_update_interval=int(_number(data, "target_update_interval", 2_000)),
            exploration_fraction=1e-9,
            exploration_initial_eps=config.exploration,
            exploration_final_eps=config.exploration,
            max_grad_norm=float(_number(data, "max_grad_norm", 10)),
            **common,
        )
    else:
        model = sb3.PPO(
            cls, vec_env,
            n_steps=int(_number(data, "n_steps", 2048)),
            batch_size=int(_number(data, "batch_size", 64)),
            n_epochs=int(_number(data, "n_epochs", 10)),
            gae_lambda=float(_number(data, "gae_lambda", 0.95)),
            ent_coef=float(_number(data, "ent_coef", 0.0)),
            vf_coef=float(_number(data, "vf_coef", 0.5)),
            max_grad_norm=float(_number(data, "max_grad_norm", 0.5)),
            **common,
        )
    try:
        model.policy.load_state_dict(weights, strict=True)
    except RuntimeError as err:
        raise PolicyLoadError(f"policy {source}: the saved weights do not fit a "
                              f"{cls.__name__} for the environment's spaces: "
                              f"{str(err).splitlines()[0]}") from None
    return algorithm, model


def fine_tune(
    source: str,
    adapter_factory: Callable[[], EnvAdapter],
    starts: list[StartState],
    config: FineTuneConfig,
    out: Path,
    *,
    trust_pickle: bool = False,
    progress: ProgressFn | None = None,
) -> FineTuneResult:
    """Train ``source`` for ``config.steps`` steps on bug starts; save the model to ``out``."""
    import torch
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList

    # One thread: a fine-tuning run shares the machine, and torch's thread pool on a
    # loaded machine costs more than it gains for these small networks.
    torch.set_num_threads(1)
    torch.manual_seed(config.seed)
    vec = make_vec_env(adapter_factory, starts, config.share, config.n_envs, config.seed)
    algorithm, model = build_model(source, vec, config, trust_pickle=trust_pickle)
    saved: list[str] = []

    class _Hook(BaseCallback):
        def _on_step(self) -> bool:
            n = self.num_timesteps
            if progress is not None:
                progress(n, config.steps)
            every = config.checkpoint_every
            if every and config.checkpoint_dir is not None and n % every < config.n_envs:
                path = config.checkpoint_dir / f"{out.stem}_{n}_steps.zip"
                path.parent.mkdir(parents=True, exist_ok=True)
                self.model.save(str(path))
                saved.append(str(path))
            return True

    started = time.perf_counter()
    model.learn(total_timesteps=config.steps, callback=CallbackList([_Hook()]),
                progress_bar=False)
    seconds = time.perf_counter() - started
    out.parent.mkdir(parents=True, exist_ok=True)
    model.save(str(out))
    vec.close()
    return FineTuneResult(algorithm=algorithm, seconds=seconds, steps=config.steps,
                          checkpoints=saved)


def evaluate(adapter: EnvAdapter, act: Callable[[np.ndarray], np.ndarray], episodes: int,
             *, base: int = EVAL_SEED_BASE) -> dict[str, Any]:
    """Greedy evaluation on ``episodes`` episodes from the adapter's initial states."""
    states = [adapter.random_init(np.random.default_rng(base + i)) for i in range(episodes)]
    seeds = [base + i for i in range(episodes)]
    if isinstance(adapter, BatchedRollouts):
        runs: list[Run] = adapter.rollout_batch(states, seeds, act)
    else:
        runs = [single_rollout(adapter, act, s, r) for s, r in zip(states, seeds, strict=True)]
    returns = np.array([r.discounted_return for r in runs], dtype=float)
    count = {o: sum(r.outcome is o for r in runs) for o in Outcome}
    return {
        "episodes": episodes,
        "mean_discounted_return": float(returns.mean()),
        "std_discounted_return": float(returns.std()),
        "win_rate": count[Outcome.SUCCESS] / episodes,
        "crash_rate": count[Outcome.FAILURE] / episodes,
        "truncation_rate": count[Outcome.TRUNCATED] / episodes,
        "mean_episode_length": float(np.mean([r.steps for r in runs])),
        "evaluation": f"greedy policy, adapter random_init(default_rng({base} + i)) under "
                      f"seed {base} + i, i < {episodes}",
    }


def spaces_of(model: Any) -> tuple[Any, Any]:
    return space_info(model.observation_space), space_info(model.action_space)
