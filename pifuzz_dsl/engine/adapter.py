"""The environment adapter protocol: the only thing the engine knows about a domain.

It is the paper's simulator interface (``randomInit / setState / step / setSeed``) plus
what a generic engine needs around it: the state schema for the compiler, a state view
for compiled operators, a flat vector for Euclidean diversity, JSON round-trips for the
campaign store, and optional capabilities an adapter may offer (batched rollouts,
exhaustive search, a bounded search for a winning action sequence). Nothing outside
``envs/`` may branch on a domain's name; whatever a domain does differently it does
behind these methods.

Randomness contract: ``set_seed(r)`` called after ``set_state(s)`` fixes every random
draw of the run that follows, so that the same ``(s, r)`` gives a bit-identical run in
any process. Two states that differ only by a metamorphic operation must see the same
environment behaviour under the same seed (draws keyed by seed, step and slot, not by
position in one stream).
"""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

from pifuzz_dsl.schema import StateSchema

State = Any
"""An adapter's own state object; the engine treats it as opaque."""

View = dict[str, Any]
"""A state as nested dicts/lists, shaped by the schema (see ``pifuzz_dsl.schema``)."""

ActFn = Callable[[np.ndarray], np.ndarray]
"""A batched policy call: observations ``(B, *obs_shape)`` to actions ``(B, ...)``."""


class Outcome(str, enum.Enum):
    """How an episode ended. A truncation (time limit) is neither a success nor a failure;
    the spec's ``truncation counts as`` setting decides how oracles read it."""

    SUCCESS = "success"
    FAILURE = "failure"
    TRUNCATED = "truncated"


@dataclass(frozen=True)
class StepResult:
    observation: np.ndarray
    reward: float
    outcome: Outcome | None
    """``None`` while the episode goes on."""


@dataclass
class Run:
    """One run ``E^r.σ[π, s]``: what the oracles compare."""

    outcome: Outcome
    steps: int
    actions: list[Any] = field(default_factory=list)
    discounted_return: float = 0.0


class CandidateRejected(Exception):
    """``from_view`` refuses a modified view, e.g. a terrain change that would alter the
    trajectory that led to the state. Counted by the engine as a rejection, like a guard."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class EnvAdapter(ABC):
    """Base class of every domain adapter. Subclasses live in ``envs/``."""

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
    def set_state(self, state: State) -> None: ...

    @abstractmethod
    def set_seed(self, seed: int) -> None:
        """Fix the environment's randomness for the run that follows ``set_state``."""

    @abstractmethod
    def step(self, action: Any) -> StepResult: ...

    @abstractmethod
    def get_state(self) -> State: ...

    @abstractmethod
    def observe(self) -> np.ndarray:
        """The policy's observation of the current state."""

    # -- what the engine needs around it -------------------------------------------
    @abstractmethod
    def state_vector(self, state: State) -> np.ndarray:
        """A flat float vector for Euclidean diversity (paper §7)."""

    @abstractmethod
    def to_view(self, state: State) -> View:
        """A fresh view of ``state``; the caller may mutate it."""

    @abstractmethod
    def from_view(self, state: State, view: View) -> State:
        """The state ``state`` with the schema variables replaced by ``view``.

        Everything not in the schema (time, randomness, an action prefix) is taken from
        ``state``. Raises ``CandidateRejected`` when the view cannot be realised."""

    def helpers(self) -> dict[str, Callable[..., Any]]:
        """Implementations of ``schema.helpers``: ``fn(view, *args)``."""
        return {}

    @abstractmethod
    def state_to_json(self, state: State) -> Any: ...

    @abstractmethod
    def state_from_json(self, data: Any) -> State: ...

    @abstractmethod
    def render(self, state: State) -> np.ndarray:
        """An RGB image ``(H, W, 3) uint8`` of ``state`` (replays and reports show it)."""

    def close(self) -> None:  # noqa: B027 - most adapters hold nothing to release
        """Release simulator resources."""


@runtime_checkable
class BatchedRollouts(Protocol):
    """Optional: run many (state, seed) pairs at once, one policy call per step for all
    live runs. Must give exactly the runs the one-at-a-time path gives."""

    def rollout_batch(self, states: list[State], seeds: list[int], act: ActFn) -> list[Run]: ...


@runtime_checkable
class ExhaustiveSearch(Protocol):
    """Optional: exact answers the perfect oracles need (tractable on small domains)."""

    def solvable(self, state: State, seed: int) -> bool:
        """Does some action sequence succeed from ``state`` under ``seed``?"""
        ...

    def min_failure_probability(self, state: State) -> float:
        """P*_φ(s): the least failure probability any policy achieves from ``state``."""
        ...


@dataclass(frozen=True)
class SearchBudget:
    """How long a bounded search may run. ``None`` leaves that bound off; at least one
    must be set. Only a node budget makes a search reproducible: where a time budget
    stops depends on the machine's speed."""

    max_seconds: float | None = 10.0
    max_nodes: int | None = None
    """What a node is belongs to the adapter (e.g. one macro-action of k steps)."""

    def __post_init__(self) -> None:
        if self.max_seconds is None and self.max_nodes is None:
            raise ValueError("a search budget needs max_seconds or max_nodes")
        if self.max_seconds is not None and not self.max_seconds > 0:
            raise ValueError(f"max_seconds must be > 0, got {self.max_seconds}")
        if self.max_nodes is not None and self.max_nodes < 1:
            raise ValueError(f"max_nodes must be ≥ 1, got {self.max_nodes}")


@dataclass
class SearchResult:
    """What a bounded search for a winning action sequence found.

    Only two answers are conclusive: ``found`` (the failure was avoidable: ``actions``
    succeed from the state under the seed) and ``exhausted and not found`` (the whole
    search space was covered: no action sequence succeeds, the failure was unavoidable).
    ``not found and not exhausted`` means "not shown avoidable within the budget"."""

    found: bool
    actions: list[Any] | None
    nodes: int
    elapsed_s: float
    exhausted: bool
    """True only when the search covered every action sequence (a proof)."""
    detail: str = ""
    """How the answer was reached (which phase found it, or why it stopped)."""


@runtime_checkable
class BoundedSearch(Protocol):
    """Optional: look for an action sequence that succeeds from ``state`` under ``seed``
    within ``budget``: how many FailureSeedBug reports were avoidable, on domains too
    large for ``ExhaustiveSearch``.

    ``act`` (the policy under test) and ``reference`` (the actions of its failing run
    from ``state`` under ``seed``) are hints an adapter may use to search near the
    policy's own run first; an exact search may ignore them."""

    def search_winning_actions(
        self,
        state: State,
        seed: int,
        budget: SearchBudget,
        *,
        act: ActFn | None = None,
        reference: Sequence[Any] | None = None,
    ) -> SearchResult: ...
