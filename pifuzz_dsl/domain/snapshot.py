"""A base for simulators whose state can be copied: the state *is* a snapshot.

Where the whole simulator state is a value (a frozen dataclass of cars and an ego, a
deep copy of an env's internals), restore is assignment and nothing has to be replayed.
`SnapshotAdapter` is a `NarrowAdapter` that owns what such adapters all wrote:

* the live run: ``set_state`` installs a private copy (``restore``), ``get_state`` hands
  one out (``capture``), ``observe`` and ``step`` work on it, ``step`` refuses to run
  before ``set_state``;
* keyed randomness: ``set_seed(r)`` records the run's seed, and `keyed_rng` /
  ``self.rng(*key)`` give a generator fixed by ``(r, *key)`` -- e.g. ``(t, slot)`` for the
  draw of one car at one step, so that removing another car changes none of its draws
  (the engine's randomness contract); no sequential stream is shared between entities;
* JSON: with ``state_class`` a dataclass (nested dataclasses, tuples, frozensets) or a
  pydantic model, ``state_to_json`` / ``state_from_json`` come from pydantic's
  ``TypeAdapter`` and every stored state is validated at the boundary.

A domain supplies ``random_init``, ``advance`` (one step of its dynamics from a state
under the run's randomness), ``observation``, ``read_view`` and ``apply_diff``.
"""

from __future__ import annotations

import copy
from abc import abstractmethod
from functools import cached_property
from typing import Any, ClassVar

import numpy as np
from pydantic import TypeAdapter, ValidationError

from pifuzz_dsl.domain.protocol import NarrowAdapter
from pifuzz_dsl.engine.adapter import Outcome, State, StepResult


def keyed_rng(seed: int, *key: int) -> np.random.Generator:
    """A generator fixed by ``(seed, *key)`` alone (non-negative ints), independent of
    every other key: what makes two states that differ by one entity see the same draws
    for all the others."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), *map(int, key)])))


class SnapshotAdapter(NarrowAdapter):
    """`NarrowAdapter` for a simulator whose state is a copyable value (module doc)."""

    state_class: ClassVar[type | None] = None
    """The state's type, for the default JSON round trip (``None``: write your own)."""
    ends_at_horizon: ClassVar[bool] = False
    """``True``: the ``max_steps``-th step of a run (counted from ``set_state``) that does
    not end it otherwise is ``Outcome.TRUNCATED``, and a step after a run ended raises
    ``RuntimeError``, so the adapter's runs end by themselves, as in an adapter that
    counted its steps. ``False``: the engine's loop bounds the run."""

    def __init__(self) -> None:
        self._live: Any = None
        self._seed = 0
        self._steps = 0
        self._ended = False

    # -- what a domain supplies -------------------------------------------------------
    @abstractmethod
    def advance(self, state: State, action: Any) -> tuple[State, float, Outcome | None]:
        """One step from ``state`` under ``action``: the next state, the reward and the
        outcome (``None`` while the episode goes on). Draw randomness from
        ``self.rng(...)`` keyed by what the draw is about. ``state`` is the live copy
        (``restore``'s): a frozen value is left alone, a simulator stepped in place may
        change it and return it."""

    @abstractmethod
    def observation(self, state: State) -> np.ndarray:
        """The policy's observation of ``state``."""

    def restore(self, state: State) -> State:
        """The live copy of ``state`` (default: a deep copy; a frozen value may return itself)."""
        return copy.deepcopy(state)

    def capture(self, live: State) -> State:
        """A snapshot of the live state (default: a deep copy)."""
        return copy.deepcopy(live)

    # -- the live run --------------------------------------------------------------------
    @property
    def seed(self) -> int:
        """The seed of the run (the last ``set_seed``)."""
        return self._seed

    def rng(self, *key: int) -> np.random.Generator:
        """The run's generator for ``key`` (see `keyed_rng`)."""
        return keyed_rng(self._seed, *key)

    def set_state(self, state: State) -> None:
        self._live = self.restore(state)
        self._steps = 0
        self._ended = False

    def set_seed(self, seed: int) -> None:
        self._seed = int(seed)

    def get_state(self) -> State:
        return self.capture(self._require())

    def step(self, action: Any) -> StepResult:
        live = self._require()
        if self._ended:
            raise RuntimeError("the run has ended; set_state() to start another")
        nxt, reward, outcome = self.advance(live, action)
        self._live = nxt
        if self.ends_at_horizon:
            self._steps += 1
            if outcome is None and self._steps >= self.max_steps:
                outcome = Outcome.TRUNCATED
            self._ended = outcome is not None
        return StepResult(self.observation(nxt), float(reward), outcome)

    def observe(self) -> np.ndarray:
        return self.observation(self._require())

    def _require(self) -> State:
        if self._live is None:
            raise RuntimeError(f"{type(self).__name__}: call set_state before stepping")
        return self._live

    # -- the campaign store --------------------------------------------------------------
    @cached_property
    def _json(self) -> TypeAdapter[Any]:
        if self.state_class is None:
            raise NotImplementedError(
                f"{type(self).__name__}: set `state_class` or write state_to_json/state_from_json"
            )
        return TypeAdapter(self.state_class)

    def state_to_json(self, state: State) -> Any:
        return self._json.dump_python(state, mode="json")

    def state_from_json(self, data: Any) -> State:
        try:
            return self._json.validate_python(data)
        except ValidationError as err:
            raise ValueError(f"not a {type(self).__name__} state: {err}") from None


__all__ = ["SnapshotAdapter", "keyed_rng"]
