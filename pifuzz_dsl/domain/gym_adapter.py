"""The generic adapter for a gymnasium env: a spec plus a short class, nothing else.

For an env that restores by replay (``reset(seed)`` and the actions fix the episode) and
whose layout -- what a spec's operations change -- comes from constructor arguments,
reset options or an edit right after ``reset``, a user writes one subclass::

    class FrozenLakeAdapter(GymAdapter):
        env_id = "FrozenLake-v1"
        schema = SCHEMA                           # the spec's variables, marks included
        terminated = "success if reward > 0"      # what `terminated` means (one line)

        def read(self, env):                      # the spec's variables, read from the env
            ...
        def build(self, layout):                  # constructor arguments for a layout
            ...

A *layout* is the writable part of a view (read-only variables and ``_`` keys left out):
what an operation may change, and what a recipe stores after an edit. Say how the env
realises it with one or more of

* ``build(layout) -> dict``: constructor arguments (an env per layout, cached);
* ``reset_options(layout) -> dict``: the ``options`` of ``reset``;
* ``edit(env, layout) -> obs | None``: change the env right after ``reset`` (return the
  new observation when the edit changes it). Set the whole layout: the simulator may
  have been edited for another layout before (never for an unedited state, though).

``observation(env, obs)`` (with an ``observation_space`` class attribute) gives the
policy more than the env's own observation, e.g. the map.

``build``, ``reset_options`` and ``edit`` are called only for an edited state; an
unedited one is the env as ``reset`` draws it. Constructor arguments that every layout
shares come from ``env_kwargs`` (a class attribute) and from the spec's adapter binding
(``adapter "adapter.py:FrozenLakeAdapter" { is_slippery: true }``), the binding's winning.

Everything else comes from `ReplayAdapter`: exact restore by replay, keyed randomness for
the continuation (``set_seed`` replaces ``env.np_random``), JSON recipes, rendering
through ``render_mode="rgb_array"``, rejection of an edit that changes the replayed
prefix or that the env does not show back through ``read``, parked simulators and
batched rollouts. Hooks receive the *unwrapped* env; ``max_steps`` defaults to the
registered time limit. ``terminated`` is ``"success"``, ``"failure"`` or ``"success if
reward > 0"``; override ``outcome`` for anything else. An env that truncates itself
gives a truncation.
"""

from __future__ import annotations

from typing import Any, ClassVar, Literal, get_args

import gymnasium as gym
import numpy as np

from pifuzz_dsl.domain.replay import Recipe, ReplayAdapter, canonical_json
from pifuzz_dsl.engine.adapter import Outcome, View

Terminated = Literal["success", "failure", "success if reward > 0"]
TERMINATED_CHOICES: tuple[str, ...] = get_args(Terminated)


class GymAdapter(ReplayAdapter):
    """A `ReplayAdapter` for ``gym.make(env_id, **env_kwargs)`` (see the module doc)."""

    env_id: ClassVar[str]
    env_kwargs: ClassVar[dict[str, Any]] = {}
    terminated: ClassVar[Terminated]

    def __init_subclass__(cls, **kwargs: Any) -> None:
        """Check a concrete adapter's declarations when its module is imported, so a
        mistake is one message naming the class (not a failure in the first rollout)."""
        super().__init_subclass__(**kwargs)
        if not isinstance(getattr(cls, "env_id", None), str):
            return  # an intermediate base
        where = f"{cls.__qualname__} (env_id {cls.env_id!r})"
        if getattr(cls, "schema", None) is None:
            raise TypeError(f"{where} declares no `schema`")
        if cls.read is GymAdapter.read:
            raise TypeError(f"{where} defines no `read(env)` (the schema view of the env)")
        rule = getattr(cls, "terminated", None)
        if rule not in TERMINATED_CHOICES:
            raise TypeError(
                f"{where}: `terminated` must be one of {', '.join(map(repr, TERMINATED_CHOICES))}"
                f" (what the env's `terminated` flag means), not {rule!r}"
            )
        if not isinstance(getattr(cls, "max_steps", None), int):
            try:
                limit = gym.spec(cls.env_id).max_episode_steps
            except gym.error.Error as err:
                raise TypeError(f"{where}: {err}") from None
            if limit is None:
                raise TypeError(f"{where} has no registered time limit: set `max_steps`")
            cls.max_steps = int(limit)

    def __init__(self, **options: Any) -> None:
        self._keys: dict[str, str] = {}
        super().__init__(**options)

    # -- what the user writes ------------------------------------------------------------
    def read(self, env: Any) -> View:
        """The schema view of the (unwrapped) env's current state, in plain Python values."""
        raise NotImplementedError(f"{type(self).__qualname__} must define read(env)")

    def build(self, layout: dict[str, Any]) -> dict[str, Any]:
        """Constructor arguments (added to ``env_kwargs``) that realise ``layout``."""
        return {}

    def edit(self, env: Any, layout: dict[str, Any]) -> np.ndarray | None:
        """Change the env right after ``reset`` to realise ``layout``; the new observation
        if the edit changed it."""
        return None

    def random_layout(self, rng: np.random.Generator) -> dict[str, Any] | None:
        """A random layout for ``random_init`` drawn from ``rng`` only (``None``: the env's
        own, as ``reset`` draws it)."""
        return None

    # -- ReplayAdapter's hooks, from the above -----------------------------------------------
    def make_env(self, layout: dict[str, Any] | None, render_mode: str | None) -> Any:
        kwargs = {**self.env_kwargs, **self._options}
        if layout is not None:
            kwargs.update(self.build(layout))
        return gym.make(self.env_id, render_mode=render_mode, **kwargs).unwrapped

    def env_key(self, layout: dict[str, Any] | None) -> str:
        """An unedited recipe never replays in a simulator an ``edit`` touched (an edit
        after reset may persist through the next reset); edited ones share simulators
        by their constructor arguments."""
        if layout is None:
            return ""
        text = canonical_json(layout)
        key = self._keys.get(text)
        if key is None:
            key = self._keys[text] = "layout:" + canonical_json(self.build(layout))
            if len(self._keys) > 4096:
                self._keys.pop(next(iter(self._keys)))
        return key

    def after_reset(self, env: Any, layout: dict[str, Any] | None) -> np.ndarray | None:
        return None if layout is None else self.edit(env, layout)

    def snapshot(self, env: Any) -> View:
        return self.read(env)

    def outcome(self, env: Any, obs: np.ndarray, reward: float, terminated: bool,
                truncated: bool) -> Outcome | None:
        if terminated:
            if self.terminated == "success":
                return Outcome.SUCCESS
            if self.terminated == "failure":
                return Outcome.FAILURE
            return Outcome.SUCCESS if reward > 0 else Outcome.FAILURE
        return Outcome.TRUNCATED if truncated else None

    def random_init(self, rng: np.random.Generator) -> Recipe:
        state = super().random_init(rng)
        layout = self.random_layout(rng)
        return state if layout is None else self.with_layout(state, layout)


__all__ = ["TERMINATED_CHOICES", "GymAdapter"]
