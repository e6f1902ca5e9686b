"""Batched policies built from a torch network head: the π(s) / π̂(s) logic in one place.

Every loader (SB3 zips, TorchScript) reduces a model to a *head*, a torch function of an
observation tensor, and hands it to one of two classes here:

* `CategoricalPolicy` for ``Discrete(n)`` actions: the head gives scores ``(B, n)``
  (logits, or Q-values for DQN). π(s) is the arg-max; π̂(s) is ``softmax(scores / T)``
  with temperature ``T`` (default 1; for logits T = 1 is the trained distribution, for
  Q-values it is the usual Boltzmann reading of a value net).
* `BoxPolicy` for ``Box`` actions: the head gives a mean and optionally a log standard
  deviation. π(s) is the mean, π̂(s) the diagonal Gaussian; both are then mapped to the
  action bounds the way stable-baselines3 does (``clip``, ``tanh_rescale`` for SAC, or
  ``rescale`` for TD3 whose actor already ends in tanh). Without a log std the policy is
  deterministic and π̂(s) is the point mass at π(s).

Torch runs under ``inference_mode`` in float32; sampling runs in numpy float64 from the
caller's generator only, so the same observations and generator state give the same draws
in any process. ``torch.set_num_threads`` is left to the caller.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from pifuzz_dsl.policies.base import check_obs_batch

ToTensor = Callable[[np.ndarray], torch.Tensor]
ScoresHead = Callable[[torch.Tensor], torch.Tensor]
BoxHead = Callable[[torch.Tensor], "tuple[torch.Tensor, torch.Tensor | None]"]

BOX_POST = ("clip", "tanh_rescale", "rescale")


def softmax(scores: np.ndarray, temperature: float = 1.0) -> np.ndarray:
    """Row-wise softmax in float64 (stable: the row maximum is subtracted first)."""
    z = np.asarray(scores, dtype=np.float64) / temperature
    z = z - z.max(axis=-1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=-1, keepdims=True)


def categorical_draw(probs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One index per row of ``probs`` by inverse CDF with a single uniform per row."""
    cdf = np.cumsum(probs, axis=-1)
    u = rng.random(probs.shape[0]) * cdf[:, -1]
    idx = (cdf <= u[:, None]).sum(axis=-1)
    return np.minimum(idx, probs.shape[-1] - 1).astype(np.int64)


class _TorchPolicy:
    """Shared plumbing: identity fields, the observation check and the torch call."""

    def __init__(
        self,
        *,
        observation_space: gym.Space,
        action_space: gym.Space,
        source: str,
        sha256: str,
        kind: str,
        to_tensor: ToTensor,
        metadata: dict[str, Any] | None = None,
    ) -> None:
        self.observation_space = observation_space
        self.action_space = action_space
        self.source = source
        self.sha256 = sha256
        self.kind = kind
        self.metadata: dict[str, Any] = dict(metadata or {})
        self._to_tensor = to_tensor

    def _tensor(self, obs: np.ndarray) -> torch.Tensor:
        return self._to_tensor(check_obs_batch(self.source, self.observation_space, obs))

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.kind}, {self.source!r})"


class CategoricalPolicy(_TorchPolicy):
    """Discrete actions from a scores head; see the module docstring."""

    def __init__(
        self,
        head: ScoresHead,
        *,
        temperature: float = 1.0,
        argmax_of_softmax: bool = False,
        **kw: Any,
    ) -> None:
        super().__init__(**kw)
        if not temperature > 0:
            raise ValueError(f"temperature must be > 0, got {temperature}")
        assert isinstance(self.action_space, gym.spaces.Discrete)
        self._head = head
        self.temperature = float(temperature)
        # SB3's actor-critic policies take the arg-max of the softmax probabilities, not of
        # the logits; the two differ only on float ties, but π(s) must equal SB3's exactly.
        self._argmax_of_softmax = argmax_of_softmax
        self._start = int(self.action_space.start)
        self.metadata.setdefault("temperature", self.temperature)

    def scores(self, obs: np.ndarray) -> np.ndarray:
        """The raw head output ``(B, n)`` (logits or Q-values), float32."""
        with torch.inference_mode():
            return self._head(self._tensor(obs)).float().numpy()

    def act(self, obs: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            s = self._head(self._tensor(obs))
            if self._argmax_of_softmax:
                s = torch.softmax(s, dim=-1)
            a = torch.argmax(s, dim=-1).numpy().astype(np.int64)
        return a + self._start

    def action_probabilities(self, obs: np.ndarray) -> np.ndarray:
        return softmax(self.scores(obs), self.temperature)

    def sample(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return categorical_draw(self.action_probabilities(obs), rng) + self._start


class BoxPolicy(_TorchPolicy):
    """Continuous actions from a (mean, log std) head; see the module docstring."""

    def __init__(self, head: BoxHead, *, post: str = "clip", **kw: Any) -> None:
        super().__init__(**kw)
        if post not in BOX_POST:
            raise ValueError(f"post must be one of {BOX_POST}, got {post!r}")
        assert isinstance(self.action_space, gym.spaces.Box)
        self._head = head
        self.post = post
        self._shape = tuple(self.action_space.shape)
        self._dtype = self.action_space.dtype
        self._low = np.asarray(self.action_space.low)
        self._high = np.asarray(self.action_space.high)
        if post != "clip" and not (np.isfinite(self._low).all() and np.isfinite(self._high).all()):
            raise ValueError("tanh/rescale post-processing needs finite action bounds")
        self.metadata.setdefault("post", post)

    def _mean_log_std(self, obs: np.ndarray) -> tuple[torch.Tensor, torch.Tensor | None]:
        mean, log_std = self._head(self._tensor(obs))
        return mean.reshape((-1, *self._shape)), log_std

    def _to_bounds(self, a: np.ndarray) -> np.ndarray:
        """Map a pre-bounds action to the action space, exactly as SB3's ``predict``."""
        if self.post == "clip":
            return np.clip(a, self._low, self._high).astype(self._dtype)
        scaled = self._low + (0.5 * (a + 1.0) * (self._high - self._low))
        return np.clip(scaled, self._low, self._high).astype(self._dtype)

    def _deterministic(self, mean: torch.Tensor) -> np.ndarray:
        """π(s) from the head's mean, in float32 like SB3's ``predict``."""
        if self.post == "tanh_rescale":
            mean = torch.tanh(mean)
        return self._to_bounds(mean.float().numpy())

    def act(self, obs: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            mean, _ = self._mean_log_std(obs)
            return self._deterministic(mean)

    def sample(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        with torch.inference_mode():
            mean_t, log_std_t = self._mean_log_std(obs)
            if log_std_t is None:  # a deterministic policy: π̂(s) is the point mass at π(s)
                return self._deterministic(mean_t)
            mean = mean_t.double().numpy()
            std = np.broadcast_to(np.exp(log_std_t.double().numpy()), mean.shape)
        z = mean + std * rng.standard_normal(mean.shape)
        if self.post == "tanh_rescale":
            z = np.tanh(z)
        return self._to_bounds(z)

    def action_probabilities(self, obs: np.ndarray) -> None:
        return None

    def gaussian(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """The Gaussian's mean and std before any bounds mapping (std ``None`` when the
        policy is deterministic); for tests and diagnostics."""
        with torch.inference_mode():
            mean_t, log_std_t = self._mean_log_std(obs)
            mean = mean_t.double().numpy()
            if log_std_t is None:
                return mean, None
            return mean, np.broadcast_to(np.exp(log_std_t.double().numpy()), mean.shape).copy()
