"""The `Policy` interface the engine calls, its errors, and space comparison.

The engine calls policies in hot loops on whole batches of states, so the interface is
batched: observations ``(B, *obs_shape)`` in, actions ``(B, *action_shape)`` out. It
exposes both the deterministic policy π(s) (``act``) and the action distribution π̂(s)
that the fuzzer's POL_PROB walk and the MM oracles sample from (``sample``), plus the
explicit probabilities when the action space is finite (``action_probabilities``).

Space checks compare a *description* of the space a policy was made for with the
environment's space, so that a policy trained for another environment is rejected at
load time with a message naming both spaces, not with a shape error deep in a rollout.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np


class PolicyLoadError(Exception):
    """A policy cannot be loaded or does not fit the environment.

    ``str(err)`` is a complete, user-facing message (it names the source and, for a space
    mismatch, both spaces); the CLI prints it without a traceback."""


class PolicyCallError(Exception):
    """A loaded policy was called wrongly (bad observation batch) or returned an invalid
    action. Raised from the hot loop; the message names the policy and what was wrong."""


@runtime_checkable
class Policy(Protocol):
    """What the engine needs from a policy. All methods are batched and side-effect free.

    ``observation_space``/``action_space`` are the environment's spaces the policy was
    checked against; ``source`` is what the user passed; ``sha256`` is the hash of the
    file the policy came from (for the campaign record)."""

    observation_space: gym.Space
    action_space: gym.Space
    source: str
    sha256: str

    def act(self, obs: np.ndarray) -> np.ndarray:
        """π(s): deterministic actions for an observation batch ``(B, *obs_shape)``."""
        ...

    def sample(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """One draw per row from π̂(s); all randomness comes from ``rng``."""
        ...

    def action_probabilities(self, obs: np.ndarray) -> np.ndarray | None:
        """``(B, n)`` probabilities for a ``Discrete(n)`` action space, else ``None``."""
        ...


# -- space descriptions -----------------------------------------------------------------


@dataclass(frozen=True)
class SpaceInfo:
    """The parts of a space that decide whether a policy fits an environment.

    Built either from a live gymnasium space or from the JSON fields stable-baselines3
    writes beside its pickled spaces, so both sides compare the same way. ``low``/``high``
    are ``None`` when unknown (e.g. SB3 printed a summarised array)."""

    kind: str
    shape: tuple[int, ...]
    dtype: str | None
    n: int | None = None
    start: int = 0
    low: np.ndarray | None = None
    high: np.ndarray | None = None

    def describe(self) -> str:
        if self.kind == "Discrete":
            start = f", start={self.start}" if self.start else ""
            return f"Discrete({self.n}{start})"
        if self.kind == "Box":
            parts = [f"shape={self.shape}", f"dtype={self.dtype}"]
            if self.low is not None and self.high is not None and self.low.size <= 8:
                parts.append(f"low={_fmt_array(self.low)}, high={_fmt_array(self.high)}")
            return f"Box({', '.join(parts)})"
        return f"{self.kind}(shape={self.shape})"


def _fmt_array(a: np.ndarray) -> str:
    values = np.asarray(a, dtype=float).ravel()
    return "[" + ", ".join(np.format_float_positional(v, 4, trim="-") for v in values) + "]"


def space_info(space: gym.Space) -> SpaceInfo:
    """Describe a gymnasium space. Only Box and Discrete are supported by the loaders."""
    if isinstance(space, gym.spaces.Discrete):
        return SpaceInfo(
            kind="Discrete",
            shape=(),
            dtype=str(space.dtype),
            n=int(space.n),
            start=int(space.start),
        )
    if isinstance(space, gym.spaces.Box):
        return SpaceInfo(
            kind="Box",
            shape=tuple(int(d) for d in space.shape),
            dtype=str(space.dtype),
            low=np.asarray(space.low),
            high=np.asarray(space.high),
        )
    shape = tuple(space.shape) if space.shape is not None else ()
    return SpaceInfo(kind=type(space).__name__, shape=shape, dtype=None)


def describe_space(space: gym.Space) -> str:
    return space_info(space).describe()


def require_supported(source: str, observation_space: gym.Space, action_space: gym.Space) -> None:
    """Policies here take array observations and Box/Discrete actions; say so up front."""
    if not isinstance(observation_space, (gym.spaces.Box, gym.spaces.Discrete)):
        raise PolicyLoadError(
            f"policy {source}: the environment's observation space "
            f"{describe_space(observation_space)} is not supported (only Box and Discrete)"
        )
    if not isinstance(action_space, (gym.spaces.Box, gym.spaces.Discrete)):
        raise PolicyLoadError(
            f"policy {source}: the environment's action space "
            f"{describe_space(action_space)} is not supported (only Box and Discrete)"
        )


def check_space(source: str, role: str, policy: SpaceInfo, env: gym.Space) -> None:
    """Raise `PolicyLoadError` naming both spaces when ``policy`` does not fit ``env``.

    Observation spaces must agree in kind, shape and dtype (bounds are not compared: a
    policy reads values, it does not enforce them). Action spaces must also agree in
    ``n``/``start`` or, for Box, in the bounds when those are known, because actions are
    clipped or rescaled to them."""
    env_info = space_info(env)
    problem = _space_difference(policy, env_info, compare_bounds=(role == "action"))
    if problem:
        raise PolicyLoadError(
            f"policy {source}: {role} space mismatch ({problem}): the policy expects "
            f"{policy.describe()} but the environment has {env_info.describe()}"
        )


def _space_difference(p: SpaceInfo, e: SpaceInfo, *, compare_bounds: bool) -> str:
    if p.kind != e.kind:
        return "different kinds"
    if p.kind == "Discrete":
        if p.n != e.n:
            return "different number of actions" if compare_bounds else "different n"
        if p.start != e.start:
            return "different start"
        return ""
    if p.shape != e.shape:
        return "different shapes"
    if p.dtype is not None and e.dtype is not None and p.dtype != e.dtype:
        return "different dtypes"
    if compare_bounds and p.low is not None and p.high is not None:
        assert e.low is not None and e.high is not None
        same_low = np.allclose(p.low, e.low, rtol=1e-6, atol=1e-6, equal_nan=True)
        same_high = np.allclose(p.high, e.high, rtol=1e-6, atol=1e-6, equal_nan=True)
        if not (same_low and same_high):
            return "different bounds"
    return ""


# -- helpers shared by the loaders -------------------------------------------------------


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def read_policy_file(source: str, max_bytes: int = 2**31) -> bytes:
    """Read a policy file whole (the hash must be of exactly the bytes that are loaded)."""
    import os

    if not os.path.exists(source):
        raise PolicyLoadError(f"policy file not found: {source}")
    if os.path.isdir(source):
        raise PolicyLoadError(f"policy path is a directory, not a file: {source}")
    try:
        size = os.path.getsize(source)
        if size > max_bytes:
            raise PolicyLoadError(f"policy file {source} is too large ({size} bytes)")
        with open(source, "rb") as f:
            return f.read()
    except OSError as err:
        raise PolicyLoadError(f"cannot read policy file {source}: {err.strerror or err}") from None


def probe_observations(space: gym.Space, batch: int = 2) -> np.ndarray:
    """A deterministic, valid observation batch for load-time checks: zeros moved into
    the space's bounds (no random draw, so loading never touches any RNG)."""
    if isinstance(space, gym.spaces.Discrete):
        return np.full((batch,), space.start, dtype=space.dtype)
    assert isinstance(space, gym.spaces.Box)
    low = np.where(np.isfinite(space.low), space.low, -1.0)
    high = np.where(np.isfinite(space.high), space.high, 1.0)
    one = np.clip(np.zeros(space.shape), low, high).astype(space.dtype)
    return np.broadcast_to(one, (batch, *space.shape)).copy()


def check_obs_batch(source: str, space: gym.Space, obs: Any) -> np.ndarray:
    """Turn ``obs`` into an array and check it is a batch ``(B, *obs_shape)``."""
    arr = np.asarray(obs)
    shape = tuple(space.shape) if space.shape is not None else ()
    if arr.ndim != len(shape) + 1 or tuple(arr.shape[1:]) != shape:
        raise PolicyCallError(
            f"policy {source}: observation batch of shape {tuple(arr.shape)} does not fit "
            f"{describe_space(space)}; expected (B, {', '.join(map(str, shape))})"
        )
    return arr


def metadata_dict(policy: Any) -> dict[str, Any]:
    """JSON-ready facts about a loaded policy for the campaign record."""
    return {
        "source": policy.source,
        "sha256": policy.sha256,
        "kind": getattr(policy, "kind", type(policy).__name__),
        **dict(getattr(policy, "metadata", {}) or {}),
    }


def check_actions(source: str, space: gym.Space, actions: Any, batch: int) -> np.ndarray:
    """Validate actions ``(B, *shape)`` returned by code pifuzz does not control."""
    try:
        arr = np.asarray(actions)
    except Exception as err:  # an object numpy cannot convert
        raise PolicyCallError(
            f"policy {source}: returned {type(actions).__name__}: {err}"
        ) from None
    shape = tuple(space.shape) if space.shape is not None else ()
    if arr.shape != (batch, *shape):
        raise PolicyCallError(
            f"policy {source}: returned actions of shape {arr.shape} for a batch of {batch}; "
            f"expected {(batch, *shape)} for the action space {space}"
        )
    if isinstance(space, gym.spaces.Discrete):
        if not np.issubdtype(arr.dtype, np.integer):
            if not (np.issubdtype(arr.dtype, np.floating) and np.all(arr == np.round(arr))):
                raise PolicyCallError(
                    f"policy {source}: returned non-integer actions (dtype {arr.dtype}) for {space}"
                )
        arr = arr.astype(np.int64)
        lo, hi = int(space.start), int(space.start + space.n - 1)
        bad = (arr < lo) | (arr > hi)
        if bad.any():
            raise PolicyCallError(
                f"policy {source}: returned action {arr[bad][0]} outside {space} "
                f"(valid: {lo}..{hi})"
            )
        return arr
    assert isinstance(space, gym.spaces.Box)
    if not np.issubdtype(arr.dtype, np.number):
        raise PolicyCallError(f"policy {source}: returned non-numeric actions (dtype {arr.dtype})")
    arr = arr.astype(space.dtype)
    if not np.isfinite(arr).all():
        raise PolicyCallError(f"policy {source}: returned a NaN or infinite action")
    if (arr < space.low).any() or (arr > space.high).any():
        raise PolicyCallError(f"policy {source}: returned an action outside the bounds of {space}")
    return arr
