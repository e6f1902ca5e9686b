"""Sampling the relaxation relation: RANDOMSTATE({t | R(t, s)}) of Algorithm 1.

A candidate is one compiled metamorphic operation, chosen uniformly among those of the
wanted direction, applied once with random parameters (the paper never chains
operations: small steps find more bugs). A sample that a guard, a bound or the adapter
refuses still uses up one unit of ORACLE_BUDGET and is counted by reason.

The stream for (pool state, direction) is drawn from a generator keyed by the master
seed, the direction and the pool index, and memoised: every oracle that asks for the
k-th unrelaxed candidate of pool state i gets the same one. That is what makes the
paper's guaranteed inclusions (RuleSeedBug ⊆ MMSeedBugBasic, MMSeedBug2Bug ⊆ MMBug)
hold exactly on a campaign's records.

An operation applied with the same parameters and picks as an earlier sample of the
stream gives the same view, so its state is not built again (``adapter.from_view``, the
dearest part of a sample): the earlier outcome is reused, counted again if it was a
rejection. The draws are the same either way, so the stream does not change.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from pifuzz_dsl.engine.adapter import CandidateRejected, EnvAdapter, State


class Operator(Protocol):
    """What the engine needs of a compiled operation (see pifuzz_dsl.compiler)."""

    name: str
    direction: str

    def apply(
        self, view: dict[str, Any], rng: np.random.Generator, helpers: dict[str, Callable[..., Any]]
    ) -> Any: ...


@dataclass(frozen=True)
class Candidate:
    state: State
    operation: str
    params: dict[str, Any]
    picked: dict[str, Any]


@dataclass(frozen=True)
class Rejection:
    operation: str
    kind: str
    """``guard``, ``not_applicable``, ``bounds`` (from the operator) or ``adapter``."""
    reason: str


@dataclass
class CandidateStream:
    adapter: EnvAdapter
    operators: list[Operator]
    helpers: dict[str, Callable[..., Any]]
    state: State
    rng: np.random.Generator
    budget: int
    _items: list[Candidate | Rejection] = field(default_factory=list)
    rejections: Counter[str] = field(default_factory=Counter)
    by_operation: Counter[tuple[str, str]] = field(default_factory=Counter)
    """Rejections per (operation, kind), for the report's breakdown per operation."""
    _view: dict[str, Any] | None = None
    _realised: dict[str, Candidate | Rejection] = field(default_factory=dict)
    """Outcome of ``from_view`` by (operation, params, picks): a repeat is not rebuilt."""

    def __len__(self) -> int:
        return self.budget if self.operators else 0

    def get(self, k: int) -> Candidate | Rejection:
        while len(self._items) <= k:
            self._items.append(self._sample())
        return self._items[k]

    def chunk(self, start: int, size: int) -> list[tuple[int, Candidate | Rejection]]:
        stop = min(start + size, len(self))
        return [(k, self.get(k)) for k in range(start, stop)]

    def _sample(self) -> Candidate | Rejection:
        if self._view is None:
            self._view = self.adapter.to_view(self.state)
        op = self.operators[int(self.rng.integers(len(self.operators)))]
        result = op.apply(self._view, self.rng, self.helpers)
        kind = getattr(result, "kind", None)
        if kind is not None:
            self.rejections[kind] += 1
            self.by_operation[op.name, kind] += 1
            return Rejection(op.name, kind, result.reason)
        key = _draw_key(op.name, result.params, result.picked)
        earlier = self._realised.get(key)
        if earlier is not None:
            if isinstance(earlier, Rejection):
                self.rejections["adapter"] += 1
                self.by_operation[op.name, "adapter"] += 1
            return earlier
        try:
            state = self.adapter.from_view(self.state, result.view)
        except CandidateRejected as err:
            self.rejections["adapter"] += 1
            self.by_operation[op.name, "adapter"] += 1
            outcome: Candidate | Rejection = Rejection(op.name, "adapter", err.reason)
        else:
            outcome = Candidate(state, op.name, dict(result.params), dict(result.picked))
        if key is not None:
            self._realised[key] = outcome
        return outcome


def _draw_key(operation: str, params: Any, picked: Any) -> str | None:
    """What determines an operation's result on the stream's state (None: a value that
    has no JSON form, never reused)."""
    try:
        return json.dumps([operation, params, picked], sort_keys=True, separators=(",", ":"),
                          default=_plain)
    except (TypeError, ValueError):
        return None


def _plain(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"{type(x).__name__} is not JSON")
