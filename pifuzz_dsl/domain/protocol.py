"""The narrow adapter protocol: only the simulator, nothing the schema can derive.

`EnvAdapter` (``pifuzz_dsl.engine.adapter``) is what the engine talks to, and it has
twelve abstract methods, several of which every adapter wrote the same way (copy a view,
re-check the schema in ``from_view``, flatten a state into a vector). A `NarrowAdapter`
writes only what depends on its simulator:

* the paper's ``random_init / set_state / step / set_seed``, plus ``get_state`` (a
  snapshot of the live run) and ``observe`` (the policy's observation);
* ``read_view(state)``: the schema view of a state (a fresh or a cached one: callers
  never mutate it);
* ``apply_diff(state, diff)``: the state ``state`` changed as a validated `ViewDiff`
  says; it may raise `CandidateRejected` for what the schema cannot express (an edit the
  simulator cannot realise, a terrain change that alters the replayed prefix);
* ``state_to_json`` / ``state_from_json``: the campaign store's form of a state.

Optional: ``helpers`` (functions a spec may call), ``render`` (default: a bar picture of
the view), ``state_vector`` (default: the schema's flat vector,
`pifuzz_dsl.domain.vector`), ``close``, and the engine's capabilities, which are offered
by defining them (``rollout_batch``, ``solvable`` + ``min_failure_probability``,
``search_winning_actions``; see ``pifuzz_dsl.engine.adapter``).

The engine never sees a narrow adapter: `pifuzz_dsl.domain.wrapper` turns its class into
an `EnvAdapter` class (``to_view`` copies ``read_view``; ``from_view`` validates, diffs,
checks read-only marks and calls ``apply_diff``). The randomness contract is the
engine's: ``set_seed(r)`` after ``set_state(s)`` fixes every draw of the run that
follows, keyed so that an operation on one entity leaves the draws of the others alone.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from pifuzz_dsl.domain.diff import ViewDiff
from pifuzz_dsl.domain.vector import default_state_vector, fallback_render
from pifuzz_dsl.engine.adapter import State, StepResult, View
from pifuzz_dsl.schema import StateSchema


class NarrowAdapter(ABC):
    """Base class of an adapter that writes only its simulator (see the module doc)."""

    schema: ClassVar[StateSchema]
    observation_space: gym.Space
    action_space: gym.Space
    max_steps: int
    """Horizon of a run from any state; reaching it is a truncation."""
    gamma: float = 1.0

    # -- the paper's simulator interface ------------------------------------------
    @abstractmethod
    def random_init(self, rng: np.random.Generator) -> State:
        """A random initial state s0 ∈ S0, drawn from ``rng`` only."""

    @abstractmethod
    def set_state(self, state: State) -> None:
        """Make ``state`` the live run's state (exactly: same state, same future)."""

    @abstractmethod
    def set_seed(self, seed: int) -> None:
        """Fix the environment's randomness for the run that follows ``set_state``."""

    @abstractmethod
    def step(self, action: Any) -> StepResult: ...

    @abstractmethod
    def get_state(self) -> State:
        """A snapshot of the live run that ``set_state`` restores exactly."""

    @abstractmethod
    def observe(self) -> np.ndarray:
        """The policy's observation of the live state."""

    # -- views ------------------------------------------------------------------------
    @abstractmethod
    def read_view(self, state: State) -> View:
        """The schema view of ``state``. Callers do not mutate it, so it may be cached."""

    @abstractmethod
    def apply_diff(self, state: State, diff: ViewDiff) -> State:
        """``state`` changed as ``diff`` says (never empty; already validated against the
        schema and its read-only marks). Raise ``CandidateRejected`` when the change
        cannot be realised; everything outside the schema comes from ``state``."""

    # -- the campaign store ------------------------------------------------------------
    @abstractmethod
    def state_to_json(self, state: State) -> Any: ...

    @abstractmethod
    def state_from_json(self, data: Any) -> State:
        """The state of ``state_to_json``'s output; ``ValueError`` for anything else."""

    # -- optional ------------------------------------------------------------------------
    def helpers(self) -> dict[str, Callable[..., Any]]:
        """Implementations of ``schema.helpers``: ``fn(view, *args)``."""
        return {}

    def state_vector(self, state: State) -> np.ndarray:
        """A flat float vector for Euclidean diversity; default: the schema's."""
        return default_state_vector(self.schema, self.read_view(state))

    def render(self, state: State) -> np.ndarray:
        """An RGB image ``(H, W, 3) uint8`` of ``state``; default: a bar picture of its view."""
        return fallback_render(self.schema, self.read_view(state))

    def close(self) -> None:  # noqa: B027 - most adapters hold nothing to release
        """Release simulator resources."""


__all__ = ["NarrowAdapter"]
