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

Two settings change the stream (both off by default, which is the stream above, draw for
draw, so old specs and campaigns give the same candidates):

* ``compose k`` (``k > 1``): a candidate is a *chain* of up to ``k`` operations of the
  wanted direction, each applied to the previous one's result with its guards checked on
  that intermediate state (a chain of relaxations is a relaxation: each step lies on the
  operation's side of the ``harder when`` order, and the order is transitive). A
  ``Candidate`` then carries every step in ``chain``; bug records keep the whole chain.
* ``candidates distinct`` (implied by ``compose k > 1``): a candidate that is the same
  draw or gives the same view as an earlier one of the stream is drawn again instead of
  spending budget twice. Chains are taken by length, shortest first: while the chains of
  one length (every operation, parameter value and pick; a float parameter makes the
  space infinite) number no more than the budget left, they are *enumerated*, each once,
  in an order shuffled by the stream's generator; from the first length whose chains do
  not fit, the rest of the budget is sampled (a length drawn uniformly from the ones
  left, then each step's operation and parameters), without repeats. The stream ends
  early when every chain was taken or when ``MAX_REPEATS`` draws in a row repeat earlier
  ones (the space is then taken as exhausted). Everything comes from the stream's keyed
  generator, in stream order, so the candidates are the same in any process.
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
class Step:
    """One operation of a candidate's chain, as applied: its parameters and picks."""

    operation: str
    params: dict[str, Any]
    picked: dict[str, Any]

    def to_json(self) -> dict[str, Any]:
        return {"operation": self.operation, "params": dict(self.params),
                "picked": dict(self.picked)}


@dataclass(frozen=True)
class Candidate:
    state: State
    operation: str
    params: dict[str, Any]
    picked: dict[str, Any]
    """``operation``, ``params``, ``picked``: the (first) operation applied."""
    chain: tuple[Step, ...] = ()
    """Every operation applied, in order, when there were several (``compose``); empty for
    one operation, which the fields above describe."""

    @property
    def steps(self) -> tuple[Step, ...]:
        """The operations applied, in order (one or more)."""
        return self.chain or (Step(self.operation, self.params, self.picked),)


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
    compose: int = 1
    """Longest chain of operations a candidate may be (the spec's ``compose``)."""
    distinct: bool = False
    """Draw again instead of repeating a candidate (``candidates distinct``; always with
    ``compose`` > 1)."""
    _seen: set[str] = field(default_factory=set)
    """Draw keys and view keys of the candidates taken so far (distinct mode)."""
    _queue: list[tuple[list[Step], Any] | Rejection] = field(default_factory=list)
    """Enumerated chains of the current length not yet taken (distinct mode)."""
    _length: int = 0
    """The chain length being enumerated; past the last one that fit, sampling."""
    _sampling: bool = False
    _ended: bool = False
    """Distinct mode: every candidate was taken (the stream is shorter than the budget)."""
    _repeats: int = 0
    """Sampled draws in a row that repeated an earlier candidate, by its draw or by the
    view it gave (distinct mode's end once it reaches ``MAX_REPEATS``)."""

    def __post_init__(self) -> None:
        if self.compose < 1:
            raise ValueError(f"compose must be at least 1, got {self.compose}")
        if self.compose > 1:
            self.distinct = True

    def __len__(self) -> int:
        if not self.operators:
            return 0
        return len(self._items) if self._ended else self.budget

    def get(self, k: int) -> Candidate | Rejection:
        """Candidate ``k`` of the stream; an ``IndexError`` past its end."""
        while len(self._items) <= k:
            if len(self._items) >= len(self) or not self._grow():
                raise IndexError(f"the candidate stream holds {len(self._items)} candidates")
        return self._items[k]

    def chunk(self, start: int, size: int) -> list[tuple[int, Candidate | Rejection]]:
        out: list[tuple[int, Candidate | Rejection]] = []
        for k in range(start, start + size):
            if k >= len(self):
                break
            try:
                out.append((k, self.get(k)))
            except IndexError:
                break
        return out

    def _grow(self) -> bool:
        """Append the next candidate; False when the stream has ended."""
        if not self.distinct:
            self._items.append(self._sample())
            return True
        item = self._next_distinct()
        if item is None:
            self._ended = True
            return False
        self._items.append(item)
        return True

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


    # -- distinct mode: enumeration by chain length, then sampling without repeats --------
    def _next_distinct(self) -> Candidate | Rejection | None:
        if self._view is None:
            self._view = self.adapter.to_view(self.state)
        while True:
            if self._queue:
                drawn = self._queue.pop()
            elif not self._sampling:
                if self._length >= self.compose:
                    return None
                self._length += 1
                left = self.budget - len(self._items)
                chains = _enumerate(self.operators, self._view, self.helpers, self._length,
                                    left)
                if chains is None:
                    self._sampling = True
                    self._repeats = 0
                else:
                    order = self.rng.permutation(len(chains)) if chains else []
                    # popped from the end: the shuffled order, first to last
                    self._queue = [chains[int(i)] for i in reversed(order)]
                continue
            else:
                drawn = self._draw_new()
                if drawn is None:
                    return None
            item = self._take(drawn)
            if item is not None:
                return item

    def _draw_new(self) -> tuple[list[Step], Any] | Rejection | None:
        """A sampled chain unlike every earlier one; None after ``MAX_REPEATS`` repeats in
        a row (counted across calls: a draw that repeats an earlier view counts too)."""
        assert self._view is not None
        while self._repeats < MAX_REPEATS:
            length = int(self.rng.integers(self._length, self.compose + 1))
            drawn = _apply_chain(self.operators, self._view, self.helpers, length, self.rng)
            if _keys(drawn, view=False)[0] not in self._seen:
                return drawn
            self._repeats += 1
        return None

    def _take(self, drawn: tuple[list[Step], Any] | Rejection) -> Candidate | Rejection | None:
        """The stream item of a drawn chain, or None when it repeats an earlier one."""
        draw_key, view_key = _keys(drawn)
        if draw_key in self._seen or (view_key is not None and view_key in self._seen):
            # Another order of the same steps gives the same view: remember the draw, so
            # that sampling counts it as the repeat it is (else a space whose every view
            # was taken is drawn from for ever).
            self._seen.add(draw_key)
            self._repeats += 1
            return None
        self._repeats = 0
        self._seen.add(draw_key)
        if isinstance(drawn, Rejection):
            self.rejections[drawn.kind] += 1
            self.by_operation[drawn.operation, drawn.kind] += 1
            return drawn
        if view_key is not None:
            self._seen.add(view_key)
        steps, view = drawn
        first = steps[0]
        try:
            state = self.adapter.from_view(self.state, view)
        except CandidateRejected as err:
            self.rejections["adapter"] += 1
            self.by_operation[first.operation, "adapter"] += 1
            return Rejection(first.operation, "adapter", err.reason)
        chain = tuple(steps) if len(steps) > 1 else ()
        return Candidate(state, first.operation, first.params, first.picked, chain)


MAX_REPEATS = 200
"""Sampled draws in a row that may repeat earlier candidates before a distinct stream
counts as exhausted (with a space barely larger than the budget left, a new candidate
takes a few draws; 200 repeats in a row mean almost every candidate was taken)."""


class _NotFinite(Exception):
    """An operation drew a float: its candidates cannot be enumerated."""


class _Script:
    """A stand-in for the stream's generator that makes an operator's draws follow a
    script (``choices``, then the first value of each further draw) and records how many
    values each draw had: one leaf of the tree of all draws, for ``_enumerate``."""

    def __init__(self, choices: list[int]) -> None:
        self.choices = choices
        self.sizes: list[int] = []

    def integers(self, low: int, high: int | None = None) -> int:
        if high is None:
            low, high = 0, low
        i = len(self.sizes)
        self.sizes.append(int(high) - int(low))
        return int(low) + (self.choices[i] if i < len(self.choices) else 0)

    def random(self) -> float:
        raise _NotFinite


def _enumerate(operators: list[Operator], view: dict[str, Any],
               helpers: dict[str, Callable[..., Any]], length: int, cap: int
               ) -> list[tuple[list[Step], Any] | Rejection] | None:
    """Every chain of ``length`` operations on ``view`` (each operation, parameter value
    and pick), in the order of the draws; None when there are more than ``cap`` or an
    operation draws a float. Walks the tree of draws leaf by leaf, like an odometer."""
    out: list[tuple[list[Step], Any] | Rejection] = []
    choices: list[int] = []
    while True:
        if len(out) >= cap:
            return None
        script = _Script(choices)
        try:
            out.append(_apply_chain(operators, view, helpers, length, script))
        except _NotFinite:
            return None
        taken = choices + [0] * (len(script.sizes) - len(choices))
        j = len(taken) - 1
        while j >= 0 and taken[j] + 1 >= script.sizes[j]:
            j -= 1
        if j < 0:
            return out
        choices = [*taken[:j], taken[j] + 1]


def _apply_chain(operators: list[Operator], view: dict[str, Any],
                 helpers: dict[str, Callable[..., Any]], length: int, rng: Any
                 ) -> tuple[list[Step], Any] | Rejection:
    """``length`` operations drawn from ``rng``, each applied to the previous result (its
    guards checked on that intermediate view): the steps and the final view, or the
    rejection of the first step that refused."""
    steps: list[Step] = []
    for _ in range(length):
        op = operators[int(rng.integers(len(operators)))]
        result = op.apply(view, rng, helpers)
        kind = getattr(result, "kind", None)
        if kind is not None:
            drawn = Step(op.name, dict(getattr(result, "params", None) or {}),
                         dict(getattr(result, "picked", None) or {}))
            return _ChainRejection(op.name, kind, result.reason, (*steps, drawn))
        steps.append(Step(op.name, dict(result.params), dict(result.picked)))
        view = result.view
    return steps, view


@dataclass(frozen=True)
class _ChainRejection(Rejection):
    """A rejection that remembers what was drawn: the steps before it and the refused
    step's parameters so far (its draw key)."""

    before: tuple[Step, ...] = ()


def _keys(drawn: tuple[list[Step], Any] | Rejection, view: bool = True
          ) -> tuple[str, str | None]:
    """(draw key, view key): what was drawn, and the view it gave (None: rejected, or not
    asked for: the view's JSON is most of a draw's cost)."""
    if isinstance(drawn, Rejection):
        before = getattr(drawn, "before", ())
        steps = [[s.operation, s.params, s.picked] for s in before]
        return "draw:" + _json([steps, drawn.operation, drawn.kind, drawn.reason]), None
    steps_, result = drawn
    draw = "draw:" + _json([[s.operation, s.params, s.picked] for s in steps_])
    return draw, ("view:" + _json(result)) if view else None


def _json(x: Any) -> str:
    try:
        return json.dumps(x, sort_keys=True, separators=(",", ":"), default=_plain)
    except (TypeError, ValueError):
        return repr(x)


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


def reapply_chain(adapter: EnvAdapter, operators: dict[str, Operator],
                  helpers: dict[str, Callable[..., Any]], state: State,
                  steps: list[tuple[str, dict[str, Any], dict[str, Any]]]) -> State | str:
    """Apply recorded steps (operation name, params, picked) to ``state`` in order, each
    on the previous result with its guards and the runtime's checks, and build the final
    state: what replay checks a recorded chain with. A string says which step failed."""
    view = adapter.to_view(state)
    for i, (name, params, picked) in enumerate(steps, 1):
        op = operators.get(name)
        if op is None:
            return f"step {i}: the spec has no operation `{name}` of this direction"
        result = op.apply(view, None, helpers, given=(params, picked))  # type: ignore[call-arg]
        kind = getattr(result, "kind", None)
        if kind is not None:
            return f"step {i} (`{name}`) was rejected ({kind}: {result.reason})"
        view = result.view
    try:
        return adapter.from_view(state, view)
    except CandidateRejected as err:
        return f"the adapter refused the chain's final view: {err.reason}"
