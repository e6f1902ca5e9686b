"""Python policies named as ``pkg.module:attr`` or ``path/to/file.py:attr``.

For heuristics, scripted controllers and test doubles. **Importing a module runs its
code**, so the import goes through the trust rule (`pifuzz_dsl.trust`, docs/security.md):
a source the user passes (``--policy``) is imported as given; one that a spec names only
if it is a file beside the spec (or a module the user allows); one that a record names
only if it is also unchanged (its sha256 is checked before it runs).

``attr`` (a dotted path inside the module) is resolved and read as follows:

* an object with an ``act(obs_batch)`` method is used as a policy; its optional
  ``sample(obs_batch, rng)`` and ``action_probabilities(obs_batch)`` are used when present,
  and its optional ``observation_space``/``action_space`` are checked against the
  environment's;
* a callable with no required parameters is a *factory*: it is called once, with no
  arguments, and its result is read by these rules (it may not be another factory);
* a callable with one required parameter is the function ``obs_batch -> actions``.

Without ``sample``, π̂(s) is taken from ``action_probabilities`` when present, else it is
the point mass at π(s). Every returned action batch is checked against the action space
(a wrong shape, an out-of-range index, a NaN, a Box action outside the bounds is a
`PolicyCallError`). ``sha256`` is the hash of the module's source file.
"""

from __future__ import annotations

import hashlib
import inspect
import os
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from pifuzz_dsl import trust
from pifuzz_dsl.policies.base import (
    PolicyCallError,
    PolicyLoadError,
    check_actions,
    check_obs_batch,
    check_space,
    probe_observations,
    space_info,
)
from pifuzz_dsl.policies.distributions import categorical_draw


def is_callable_source(source: str) -> bool:
    return trust.is_code_source(source)


def _import(source: str, gate: trust.Trust | None, expected_sha256: str | None
            ) -> tuple[Any, str, str | None]:
    """Import the module a source names, through the trust gate; returns it, the
    attribute path and the sha256 of the bytes that ran (None: an ordinary import)."""
    try:
        module, resolved = trust.import_code(source, "policy", gate or trust.Trust(),
                                             expected_sha256)
    except trust.TrustError as err:
        raise PolicyLoadError(str(err)) from None
    except Exception as err:  # whatever the user's module raises while importing
        raise PolicyLoadError(
            f"policy {source}: importing the module failed: {type(err).__name__}: {err}"
        ) from None
    return module, resolved.attr, resolved.sha256


def _module_sha256(module: Any, source: str) -> str:
    path = getattr(module, "__file__", None)
    if path and os.path.isfile(path):
        with open(path, "rb") as f:
            return hashlib.sha256(f.read()).hexdigest()
    return hashlib.sha256(source.encode()).hexdigest()


def _required_params(fn: Callable[..., Any]) -> int | None:
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):
        return None
    return sum(
        1
        for p in sig.parameters.values()
        if p.default is inspect.Parameter.empty
        and p.kind in (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
    )


class CallablePolicy:
    """A Python policy, with every output checked (it is code pifuzz does not control)."""

    kind = "callable"

    def __init__(
        self,
        obj: Any,
        *,
        observation_space: gym.Space,
        action_space: gym.Space,
        source: str,
        sha256: str,
    ) -> None:
        self.observation_space = observation_space
        self.action_space = action_space
        self.source = source
        self.sha256 = sha256
        self.metadata: dict[str, Any] = {"format": "callable"}
        if hasattr(obj, "act") and callable(obj.act):
            self._act = obj.act
            self._sample = getattr(obj, "sample", None)
            self._probs = getattr(obj, "action_probabilities", None)
        else:
            self._act, self._sample, self._probs = obj, None, None
        if not isinstance(action_space, gym.spaces.Discrete):
            self._probs = None

    def _call(self, what: str, fn: Callable[..., Any], *args: Any) -> Any:
        try:
            return fn(*args)
        except PolicyCallError:
            raise
        except Exception as err:
            raise PolicyCallError(
                f"policy {self.source}: {what} raised {type(err).__name__}: {err}"
            ) from err

    def act(self, obs: np.ndarray) -> np.ndarray:
        obs = check_obs_batch(self.source, self.observation_space, obs)
        out = self._call("act", self._act, obs)
        return check_actions(self.source, self.action_space, out, obs.shape[0])

    def action_probabilities(self, obs: np.ndarray) -> np.ndarray | None:
        if self._probs is None:
            return None
        obs = check_obs_batch(self.source, self.observation_space, obs)
        p = self._call("action_probabilities", self._probs, obs)
        if p is None:
            return None
        p = np.asarray(p, dtype=np.float64)
        n = int(self.action_space.n)  # type: ignore[attr-defined]
        if p.shape != (obs.shape[0], n) or not np.isfinite(p).all() or (p < 0).any():
            raise PolicyCallError(
                f"policy {self.source}: action_probabilities returned an invalid array of shape "
                f"{p.shape}; expected ({obs.shape[0]}, {n}) of non-negative numbers"
            )
        if not np.allclose(p.sum(axis=1), 1.0, atol=1e-6):
            raise PolicyCallError(
                f"policy {self.source}: action_probabilities rows do not sum to 1"
            )
        return p

    def sample(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        if self._sample is not None:
            obs = check_obs_batch(self.source, self.observation_space, obs)
            out = self._call("sample", self._sample, obs, rng)
            return check_actions(self.source, self.action_space, out, obs.shape[0])
        probs = self.action_probabilities(obs)
        if probs is not None:
            return categorical_draw(probs, rng) + int(self.action_space.start)  # type: ignore[attr-defined]
        return self.act(obs)

    def __repr__(self) -> str:
        return f"CallablePolicy({self.source!r})"


def load_callable(
    source: str,
    observation_space: gym.Space,
    action_space: gym.Space,
    *,
    gate: trust.Trust | None = None,
    expected_sha256: str | None = None,
) -> CallablePolicy:
    """Import and resolve ``source``; check declared spaces and one probe call.

    ``gate`` says who named the source (default: the user, on the command line);
    ``expected_sha256``, when given, must be the hash of the code before it runs."""
    module, attr, verified_sha = _import(source, gate, expected_sha256)
    try:
        obj: Any = trust.resolve_attr(module, attr)
    except AttributeError:
        raise PolicyLoadError(
            f"policy {source}: module {module.__name__} has no attribute {attr}"
        ) from None
    except trust.TrustError as err:
        raise PolicyLoadError(f"policy {source}: {err}") from None
    obj = _resolve(source, obj, allow_factory=True)
    for role, env_space in (("observation", observation_space), ("action", action_space)):
        declared = getattr(obj, f"{role}_space", None)
        if isinstance(declared, gym.Space):
            check_space(source, role, space_info(declared), env_space)
    policy = CallablePolicy(
        obj,
        observation_space=observation_space,
        action_space=action_space,
        source=source,
        sha256=verified_sha or _module_sha256(module, source),
    )
    probe = probe_observations(observation_space)
    try:
        policy.act(probe)
        policy.action_probabilities(probe)
    except PolicyCallError as err:
        raise PolicyLoadError(f"{err} (on a probe batch of shape {probe.shape})") from None
    return policy


def _resolve(source: str, obj: Any, *, allow_factory: bool) -> Any:
    if hasattr(obj, "act") and callable(obj.act) and not isinstance(obj, type):
        return obj
    if isinstance(obj, type) or not callable(obj):
        what = "class" if isinstance(obj, type) else type(obj).__name__
        raise PolicyLoadError(
            f"policy {source}: names a {what}; "
            "expected a function obs_batch -> actions, an object with act(obs_batch), or a "
            "factory taking no arguments"
        )
    required = _required_params(obj)
    if required == 0 and allow_factory:
        try:
            made = obj()
        except Exception as err:
            raise PolicyLoadError(
                f"policy {source}: the factory raised {type(err).__name__}: {err}"
            ) from None
        return _resolve(source, made, allow_factory=False)
    if required == 1:
        return obj
    raise PolicyLoadError(
        f"policy {source}: the callable takes {required} required arguments; expected one "
        "(the observation batch) or none (a factory)"
    )
