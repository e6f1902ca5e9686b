"""``lint --dynamic``: each operation, run on real adapter states, against what it claims.

The static checker proves an operation's direction over intervals against the spec's own
``harder when``. Two things can still be wrong, and this check looks for both on sampled
states (random initial states, then a short random walk, as the fuzzer makes them):

1. **The proof itself** (no rollout). Every operation is applied to the sampled states
   with the runtime's own checks switched off (``Operator.apply(check=False)``), and the
   spec's ``harder when`` order is evaluated on the concrete before/after views
   (``compiler.order``). A ``relax`` whose candidate is harder, or incomparable, or an
   ``unrelax`` whose candidate is easier, is a hole in the proof: an error at the
   operation (RLX802), as is a candidate outside the declared state. The runtime would
   reject such candidates silently during a campaign; here they are reported. An
   application that raises or runs past its time limit is an error too (RLX803).

2. **The order** (rollouts). ``fewer cars`` declared harder makes adding a car in front of
   the agent a "proven" relaxation. Only the simulator can tell, through Definition 2 of
   the paper: for every seed r, if *some* policy wins the harder state under r, some
   policy wins the easier one under r. For each pair (harder, easier) -- ``relax``:
   (s, relax(s)); ``unrelax``: (unrelax(t), t), t a sampled state or one of its
   relaxations -- and its seed r, the check first establishes that the harder state is
   won under r (the policy's run, a few random runs, the adapter's search), then looks for
   a witness on the easier state, cheapest first:

   * **same actions**: the winning actions, replayed open-loop from the easier state
     (the paper's argument for its relaxations: take the same decisions);
   * **policy**: the policy under test, closed-loop, from the easier state;
   * **search**: the adapter's bounded search (``BoundedSearch``) or exact search
     (``ExhaustiveSearch``) for a winning sequence from the easier state; a found sequence
     counts only after it replays to a success (``ExhaustiveSearch.solvable`` alone gives
     no sequence and is taken at its word).

   Only an easier state the search *proves* unsolvable under r (it covered every action
   sequence) is a counterexample to Definition 2: an error at the operation (RLX801). A
   pair no witness was found for within the budget is *not confirmed*: a count and a note,
   never a warning, because a failure to find a win is not a proof that none exists (on
   LunarLander, a lowered surface delays touchdown, so the replayed engine timings crash
   while a closed-loop policy may well land).

   An ``unrelax`` is also checked for what its guards are for: a harder state proven
   unsolvable under r made from an easier one that is won under r means the guard lets it
   turn avoidable failures into unavoidable ones (RLX804, a warning), which costs the
   oracles their reports but not their soundness.

Everything is drawn from generators keyed by the check's seed, and searches stop on a node
budget first, so a report is reproducible (a search that hits its wall-clock cap instead
depends on the machine's speed; the report says how many did). Every application runs
under a wall-clock limit, every rollout and search too (``faults.deadline``: a SIGALRM
timer, so a hang in Python code is interrupted; a hang inside C code that never returns is
not). Passing the check is evidence, not proof: only the pairs it tried were checked.

On "proven unsolvable": an adapter's search is exhausted when it covered every action
sequence without reaching ``Outcome.SUCCESS``. Under ``truncation success`` a run that
survives to the horizon would be a win too; the shipped searches are exhausted only where
no run can reach the horizon (Highway: every run finishes or crashes within 50 steps;
LunarLander: only when every sequence crashes within a few steps), so their proofs hold.
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from pifuzz_dsl.compiler.order import OrderError, compare_views, direction_holds, set_paths
from pifuzz_dsl.compiler.view_check import view_violation
from pifuzz_dsl.engine.adapter import (
    ActFn,
    BoundedSearch,
    CandidateRejected,
    EnvAdapter,
    ExhaustiveSearch,
    Outcome,
    Run,
    SearchBudget,
    State,
)
from pifuzz_dsl.engine.faults import EnvTimeout, deadline
from pifuzz_dsl.engine.rollout import run_failed, sample_action, single_rollout, to_jsonable_action
from pifuzz_dsl.engine.search import replay_succeeds
from pifuzz_dsl.engine.seeds import derive_seed, generator

COUNTEREXAMPLE_CODE = "RLX801"
ORDER_CODE = "RLX802"
FAULT_CODE = "RLX803"
UNSOLVABLE_CODE = "RLX804"
UNCONFIRMED_CODE = "RLX805"
DYNAMIC_CODE = COUNTEREXAMPLE_CODE  # the name before the other codes existed
SEVERITIES: dict[str, str] = {
    COUNTEREXAMPLE_CODE: "error",
    ORDER_CODE: "error",
    FAULT_CODE: "error",
    UNSOLVABLE_CODE: "warning",
    UNCONFIRMED_CODE: "note",
}
"""The severity of each code this check reports (docs/gen_diagnostics_table.py reads it:
compiling a dynamic fixture shows nothing)."""

CONFIRMATIONS = ("same_actions", "policy", "search", "not_confirmed", "counterexample")
"""How a pair whose harder state is won came out, cheapest witness first."""


@dataclass(frozen=True)
class Limits:
    """Budgets of the check. The defaults keep a shipped spec's check within minutes on
    two cores; tests shrink them."""

    apply_seconds: float = 2.0
    """Wall-clock limit of one application (an operator body runs in microseconds; only
    a hang reaches this)."""
    rollout_seconds: float = 60.0
    """Wall-clock limit of one rollout, replay or realisation of a candidate."""
    search_nodes: int = 300
    """Node budget of one search (what a node is belongs to the adapter); it decides
    where a search stops, so the check is reproducible."""
    search_seconds: float = 20.0
    """Wall-clock cap of one search, in case the node budget is slow to reach."""
    random_runs: int = 2
    """Random runs tried from a harder state the policy did not win."""

    def budget(self) -> SearchBudget:
        return SearchBudget(max_seconds=self.search_seconds, max_nodes=self.search_nodes)


DEFAULT_LIMITS = Limits()
"""What ``check_operations`` uses when given no limits (``lint --dynamic`` does that)."""


@dataclass
class OperationTally:
    """What the check did with one operation. ``pairs`` splits into ``harder_lost``,
    ``errors`` and the five ``CONFIRMATIONS``."""

    operation: str
    direction: str
    source: str
    applications: int = 0
    """Applications tried (one per sampled start state)."""
    rejected: dict[str, int] = field(default_factory=dict)
    """Applications that made no candidate, by reason: ``guard``, ``not_applicable``,
    ``bounds`` (a write left its declared domain), ``adapter`` (``from_view`` refused),
    ``outside_spec`` (the start state does not fit the spec's declared state)."""
    order: dict[str, int] = field(default_factory=dict)
    """The concrete ``harder when`` relation of each candidate to its state."""
    wrong_direction: int = 0
    out_of_bounds: int = 0
    raised: int = 0
    timeouts: int = 0
    unchanged: int = 0
    """Candidates that are the state itself (nothing to compare; not a pair)."""
    pairs: int = 0
    harder_lost: int = 0
    """Pairs whose harder state no policy, random run or search won under the seed:
    Definition 2 asks nothing of them."""
    harder_unsolvable: int = 0
    """... of which the search proved the harder state unsolvable."""
    harder_won_by: dict[str, int] = field(default_factory=dict)
    same_actions: int = 0
    policy: int = 0
    search: int = 0
    not_confirmed: int = 0
    counterexample: int = 0
    made_unsolvable: int = 0
    """``unrelax`` pairs: the easier state is won, the harder one proven unsolvable."""
    errors: int = 0
    """Pairs a rollout or search raised or timed out on (the environment's fault)."""
    searches: int = 0
    searches_capped: int = 0
    """Searches stopped by the wall clock rather than the node budget."""
    seconds: float = 0.0

    def count(self, bucket: dict[str, int], key: str) -> None:
        bucket[key] = bucket.get(key, 0) + 1


@dataclass
class Finding:
    """One reported problem, with what is needed to reproduce it."""

    operation: str
    direction: str
    source: str
    kind: str
    """``wrong_direction``, ``out_of_bounds``, ``raised``, ``timeout``, ``counterexample``
    or ``made_unsolvable``."""
    sample: int
    detail: str
    seed: int | None = None
    state: Any = None
    """The state the operation was applied to (application findings)."""
    harder_state: Any = None
    easier_state: Any = None
    actions: list[Any] | None = None
    """``counterexample``: actions that win the harder state under ``seed``;
    ``made_unsolvable``: actions that win the easier one (None: the policy's run)."""
    origin: str | None = None
    """Where ``actions`` came from: ``policy``, ``random`` or ``search``."""


@dataclass
class Unconfirmed:
    """A pair whose harder state is won under ``seed`` and for whose easier state no
    witness was found within the budget (nor a proof that there is none)."""

    operation: str
    sample: int
    seed: int
    harder_state: Any
    easier_state: Any
    harder_actions: list[Any]
    origin: str
    search: str


@dataclass
class DynamicReport:
    samples: int
    seed: int
    policy: str | None
    search: str
    """Which search the adapter offers: ``exact``, ``bounded`` or ``none``."""
    truncation: str
    limits: Limits
    tallies: dict[str, OperationTally] = field(default_factory=dict)
    findings: list[Finding] = field(default_factory=list)
    unconfirmed: list[Unconfirmed] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    seconds: float = 0.0

    def to_json(self) -> dict[str, Any]:
        return {
            "samples": self.samples,
            "seed": self.seed,
            "policy": self.policy,
            "search": self.search,
            "truncation": self.truncation,
            "limits": asdict(self.limits),
            "operations": [asdict(t) for t in self.tallies.values()],
            "findings": [asdict(f) for f in self.findings],
            "not_confirmed": [asdict(u) for u in self.unconfirmed],
            "notes": self.notes,
            "seconds": round(self.seconds, 3),
        }


# ---- the simulator, under time limits --------------------------------------------------


class _Fault(Exception):
    """A rollout, replay or search raised or ran past its limit (the pair is abandoned)."""


def _describe(exc: BaseException) -> str:
    """An exception and the innermost place it was raised."""
    frames = traceback.extract_tb(exc.__traceback__)
    where = f" (at {frames[-1].filename}:{frames[-1].lineno})" if frames else ""
    return f"{type(exc).__name__}: {exc}{where}"


def _as_action(space: gym.Space, action: Any) -> Any:
    if isinstance(space, gym.spaces.Box):
        return np.asarray(action, dtype=space.dtype)
    return action


def replay(
    adapter: EnvAdapter, state: State, seed: int, actions: Sequence[Any], truncation: str
) -> tuple[str, int]:
    """Play ``actions`` from ``state`` under ``seed``: ``("success"|"failure"|
    "truncated"|"unfinished", steps)``; a truncation is read as the spec says, and
    surviving all of a horizon-long sequence is a truncation."""
    adapter.set_state(state)
    adapter.set_seed(seed)
    for i, action in enumerate(actions):
        outcome = adapter.step(_as_action(adapter.action_space, action)).outcome
        if outcome is Outcome.SUCCESS:
            return "success", i + 1
        if outcome is Outcome.FAILURE:
            return "failure", i + 1
        if outcome is Outcome.TRUNCATED:
            return ("failure" if truncation == "failure" else "truncated"), i + 1
    if len(actions) >= adapter.max_steps:
        return ("failure" if truncation == "failure" else "truncated"), len(actions)
    return "unfinished", len(actions)


def _random_run(
    adapter: EnvAdapter, state: State, seed: int, rng: np.random.Generator
) -> Run:
    adapter.set_state(state)
    adapter.set_seed(seed)
    actions: list[Any] = []
    for step in range(adapter.max_steps):
        a = sample_action(adapter.action_space, rng)
        actions.append(to_jsonable_action(a))
        outcome = adapter.step(a).outcome
        if outcome is not None:
            return Run(outcome, step + 1, actions)
    return Run(Outcome.TRUNCATED, adapter.max_steps, actions)


def sample_state(adapter: EnvAdapter, rng: np.random.Generator, walk_length: int) -> State:
    """A random initial state, then up to ``walk_length`` random steps (the fuzzer's
    mutations are walks too); a walk that ends the episode keeps its last live state."""
    state = adapter.random_init(rng)
    steps = int(rng.integers(0, walk_length + 1))
    adapter.set_state(state)
    adapter.set_seed(int(rng.integers(2**31)))
    for _ in range(steps):
        result = adapter.step(sample_action(adapter.action_space, rng))
        if result.outcome is not None:
            break
        state = adapter.get_state()
    return state


@dataclass
class _Answer:
    """A search's answer about one (state, seed): a verified win, a proof, or neither."""

    found: bool
    actions: list[Any] | None
    exhausted: bool
    detail: str


@dataclass
class _Attempt:
    """One application: ``status`` is ``ok`` (``state`` is the candidate), ``rejected``
    (``kind`` says why), ``wrong_direction``, ``out_of_bounds``, ``raised`` or
    ``timeout``."""

    status: str
    kind: str = ""
    detail: str = ""
    relation: str | None = None
    state: State | None = None


@dataclass(frozen=True)
class _Order:
    harder: list[dict[str, Any]]
    variables: dict[str, Any]
    sets: frozenset[str]


class _Checker:
    """One run of the check: the adapter, the policy and the limits, shared by all pairs."""

    def __init__(self, compiled: Any, adapter: EnvAdapter, act: ActFn | None,
                 limits: Limits, truncation: str, report: DynamicReport) -> None:
        self.adapter = adapter
        self.act = act
        self.limits = limits
        self.truncation = truncation
        self.report = report
        self.helpers = adapter.helpers()
        ir = getattr(compiled, "ir", None)
        self.order: _Order | None = None
        if isinstance(ir, dict) and "harder" in ir and "variables" in ir:
            variables = dict(ir["variables"])
            self.order = _Order(list(ir["harder"]), variables, set_paths(variables))
        self.bounded = isinstance(adapter, BoundedSearch)
        self.exact = isinstance(adapter, ExhaustiveSearch)

    # -- applications -------------------------------------------------------------------
    def attempt(self, op: Any, state: State, rng: np.random.Generator) -> _Attempt:
        """Apply ``op`` to ``state`` with the runtime's checks off, check the candidate
        against the declared state and the concrete order, and realise it."""
        order = self.order
        try:
            with deadline(self.limits.apply_seconds):
                before = self.adapter.to_view(state)
                if order is not None:
                    why = view_violation(before, order.variables)
                    if why is not None:
                        return _Attempt("rejected", "outside_spec", why)
                result = _raw_apply(op, before, rng, self.helpers)
        except EnvTimeout:
            return _Attempt("timeout", detail=f"no result within {self.limits.apply_seconds:g} s"
                            " (a loop in parameter sampling or a helper?)")
        except Exception as exc:  # a helper or the runtime itself raised
            return _Attempt("raised", detail=_describe(exc))
        kind = getattr(result, "kind", None)
        if kind is not None:
            if kind == "error":
                return _Attempt("raised", detail=str(getattr(result, "reason", "")))
            return _Attempt("rejected", str(kind), str(getattr(result, "reason", "")))
        after = result.view
        relation = None
        if order is not None:
            why = view_violation(after, order.variables)
            if why is not None:
                return _Attempt("out_of_bounds", detail=f"the candidate does not fit the "
                                f"declared state: {why}")
            try:
                relation = compare_views(before, after, order.harder, sets=order.sets)
            except OrderError as exc:
                return _Attempt("raised", detail=f"the `harder when` order cannot be "
                                f"evaluated on the candidate: {exc}")
            if not direction_holds(op.direction, relation):
                than = "with" if relation == "incomparable" else "than"
                return _Attempt("wrong_direction", relation=relation,
                                detail=f"the candidate is {relation} {than} its state in the "
                                "spec's own `harder when` order")
        try:
            with deadline(self.limits.rollout_seconds):
                candidate = self.adapter.from_view(state, after)
        except CandidateRejected as exc:
            return _Attempt("rejected", "adapter", exc.reason, relation)
        except EnvTimeout:
            return _Attempt("timeout", detail="the adapter did not realise the candidate within "
                            f"{self.limits.rollout_seconds:g} s")
        except Exception as exc:
            return _Attempt("raised", detail=f"the adapter could not realise the candidate: "
                            f"{_describe(exc)}")
        return _Attempt("ok", relation=relation, state=candidate)

    # -- runs -----------------------------------------------------------------------------
    def _guarded(self, what: str, seconds: float, fn: Callable[[], Any]) -> Any:
        try:
            with deadline(seconds):
                return fn()
        except EnvTimeout:
            raise _Fault(f"{what}: no answer within {seconds:g} s") from None
        except Exception as exc:
            raise _Fault(f"{what}: {_describe(exc)}") from None

    def won(self, run: Run) -> bool:
        return not run_failed(run, self.truncation)

    def policy_run(self, state: State, r: int) -> Run | None:
        act = self.act
        if act is None:
            return None
        return self._guarded("the policy's run", self.limits.rollout_seconds,
                             lambda: single_rollout(self.adapter, act, state, r))

    def random_run(self, state: State, r: int, rng: np.random.Generator) -> Run:
        return self._guarded("a random run", self.limits.rollout_seconds,
                             lambda: _random_run(self.adapter, state, r, rng))

    def replay_wins(self, state: State, r: int, actions: Sequence[Any]) -> bool:
        outcome, _ = self._guarded("a replay", self.limits.rollout_seconds,
                                   lambda: replay(self.adapter, state, r, actions,
                                                  self.truncation))
        return outcome == "success" or outcome == "truncated"

    @property
    def searching(self) -> bool:
        return self.bounded or self.exact

    def search(self, state: State, r: int, tally: OperationTally,
               reference: Sequence[Any] | None) -> _Answer:
        """The adapter's search from ``state`` under ``r``; a found sequence is trusted
        only once it replays to a success."""
        tally.searches += 1
        limit = self.limits.search_seconds * 2 + 5.0  # the search's own cap comes first
        if self.bounded:
            budget = self.limits.budget()
            result = self._guarded("the search", limit, lambda: self.adapter
                                   .search_winning_actions(  # type: ignore[attr-defined]
                                       state, r, budget, act=self.act, reference=reference))
            if not result.found and not result.exhausted and self.limits.search_seconds \
                    and result.elapsed_s >= self.limits.search_seconds:
                tally.searches_capped += 1
            if result.found:
                actions = list(result.actions or [])
                ok = self._guarded("a replay of the search's actions",
                                   self.limits.rollout_seconds,
                                   lambda: replay_succeeds(self.adapter, state, r, actions))
                if ok:
                    return _Answer(True, actions, False, result.detail)
                return _Answer(False, None, False, "the search's actions did not replay to a "
                               "success")
            return _Answer(False, None, bool(result.exhausted), result.detail)
        solvable = self._guarded("the exact search", limit, lambda: self.adapter
                                 .solvable(state, r))  # type: ignore[attr-defined]
        return _Answer(bool(solvable), None, True, "exact search (ExhaustiveSearch.solvable)")

    # -- one pair -------------------------------------------------------------------------
    def pair(self, op: Any, tally: OperationTally, sample: int, r: int, harder: State,
             easier: State, rng: np.random.Generator) -> None:
        """Classify one pair (see the module docstring); a fault abandons it."""
        try:
            self._pair(op, tally, sample, r, harder, easier, rng)
        except _Fault as fault:
            tally.errors += 1
            if tally.errors == 1:
                self.report.notes.append(
                    f"`{op.name}` ({op.source}): sample {sample}, seed {r}: {fault}; "
                    "pairs the environment fails on are counted as errors and skipped")

    def _pair(self, op: Any, tally: OperationTally, sample: int, r: int, harder: State,
              easier: State, rng: np.random.Generator) -> None:
        # 1. Is the harder state won under r? By the policy, a random run, or the search.
        winning: list[Any] | None = None
        origin = ""
        proven_lost = False
        run = self.policy_run(harder, r)
        if run is not None and self.won(run):
            winning, origin = list(run.actions), "policy"
        for _ in range(self.limits.random_runs if winning is None else 0):
            rand = self.random_run(harder, r, rng)
            if self.won(rand):
                winning, origin = list(rand.actions), "random"
                break
        if winning is None and self.searching:
            answer = self.search(harder, r, tally, None if run is None else run.actions)
            if answer.found:
                winning, origin = list(answer.actions or []), "search"
                if not winning:  # an exact search that only says "solvable"
                    origin = "search (no actions)"
            proven_lost = not answer.found and answer.exhausted
        if winning is None:
            tally.harder_lost += 1
            if proven_lost:
                tally.harder_unsolvable += 1
                if op.direction == "unrelax":
                    self._made_unsolvable(op, tally, sample, r, harder, easier)
            return
        tally.count(tally.harder_won_by, origin)
        # 2. A witness on the easier state, cheapest first.
        if winning and self.replay_wins(easier, r, winning):
            tally.same_actions += 1
            return
        run = self.policy_run(easier, r)
        if run is not None and self.won(run):
            tally.policy += 1
            return
        if not self.searching:
            self._unconfirmed(op, tally, sample, r, harder, easier, winning, origin, "no search")
            return
        answer = self.search(easier, r, tally, None if run is None else run.actions)
        if answer.found:
            tally.search += 1
            return
        if answer.exhausted:
            # A proof needs the harder state's win to be real: replay it once more.
            if winning and not self.replay_wins(harder, r, winning):
                self._unconfirmed(op, tally, sample, r, harder, easier, winning, origin,
                                  "the harder state's winning actions did not replay")
                return
            tally.counterexample += 1
            self.report.findings.append(Finding(
                op.name, op.direction, op.source, "counterexample", sample,
                f"the harder state is won under seed {r} ({origin}), the "
                f"{'relaxed' if op.direction == 'relax' else 'original'} state is proven "
                f"unsolvable under it ({answer.detail})",
                seed=r, harder_state=self._json(harder), easier_state=self._json(easier),
                actions=winning, origin=origin,
            ))
            return
        self._unconfirmed(op, tally, sample, r, harder, easier, winning, origin, answer.detail)

    def _made_unsolvable(self, op: Any, tally: OperationTally, sample: int, r: int,
                         harder: State, easier: State) -> None:
        """An unrelax's harder state is proven unsolvable: was the state it came from won?"""
        actions: list[Any] | None = None
        origin = ""
        run = self.policy_run(easier, r)
        if run is not None and self.won(run):
            actions, origin = list(run.actions), "policy"
        else:
            answer = self.search(easier, r, tally, None if run is None else run.actions)
            if answer.found:
                actions, origin = list(answer.actions or []), "search"
        if not origin:
            return
        tally.made_unsolvable += 1
        self.report.findings.append(Finding(
            op.name, op.direction, op.source, "made_unsolvable", sample,
            f"the original state is won under seed {r} ({origin}), the harder state it makes "
            "is proven unsolvable under it: the guards do not keep failures avoidable",
            seed=r, harder_state=self._json(harder), easier_state=self._json(easier),
            actions=actions, origin=origin,
        ))

    def _unconfirmed(self, op: Any, tally: OperationTally, sample: int, r: int, harder: State,
                     easier: State, winning: list[Any], origin: str, why: str) -> None:
        tally.not_confirmed += 1
        self.report.unconfirmed.append(Unconfirmed(
            op.name, sample, r, self._json(harder), self._json(easier), winning, origin, why))

    def _json(self, state: State) -> Any:
        try:
            return self.adapter.state_to_json(state)
        except Exception as exc:  # a report must not fail on one unserialisable state
            return {"error": f"state_to_json raised {_describe(exc)}"}


class ChainOperator:
    """The chains the oracles draw under ``compose k`` (engine/candidates.py), as one
    operation to check: a length drawn from 2..k, then each step's operation and
    parameters, every step applied to the previous result with its guards (and, like the
    single operations here, without the runtime's concrete checks). The check then holds
    the whole chain to the direction its operations declare, on the concrete order and in
    the simulator, like any single operation."""

    def __init__(self, members: list[Any], direction: str, compose: int) -> None:
        self.members = members
        self.direction = direction
        self.compose = compose
        self.name = f"{direction} chains (2..{compose})"
        self.source = members[0].source

    def apply(self, view: dict[str, Any], rng: np.random.Generator,
              helpers: dict[str, Callable[..., Any]]) -> Any:
        length = int(rng.integers(2, self.compose + 1))
        result: Any = None
        for _ in range(length):
            op = self.members[int(rng.integers(len(self.members)))]
            result = _raw_apply(op, view, rng, helpers)
            if getattr(result, "kind", None) is not None:
                return result
            view = result.view
        return result


def _raw_apply(op: Any, view: dict[str, Any], rng: np.random.Generator,
               helpers: dict[str, Callable[..., Any]]) -> Any:
    """The operation alone, without the runtime's concrete checks (which would turn a
    wrong direction into a silent rejection); stand-ins without ``check`` are plain."""
    from pifuzz_dsl.compiler.runtime import Operator

    if isinstance(op, Operator):
        return op.apply(view, rng, helpers, check=False)
    return op.apply(view, rng, helpers)


def _search_kind(adapter: EnvAdapter) -> str:
    """``exact`` where the adapter can decide solvability (its bounded search, if it has
    one, is then exact too: Highway's), else ``bounded`` or ``none``."""
    if isinstance(adapter, ExhaustiveSearch):
        return "exact"
    return "bounded" if isinstance(adapter, BoundedSearch) else "none"


def check_operations(
    compiled: Any,
    adapter: EnvAdapter,
    act: ActFn | None,
    *,
    samples: int,
    seed: int,
    policy_name: str | None = None,
    walk_length: int | None = None,
    limits: Limits | None = None,
) -> DynamicReport:
    """Run the check for every operation of ``compiled`` on ``samples`` sampled states."""
    started = time.perf_counter()
    limits = limits or DEFAULT_LIMITS
    s = compiled.settings
    if s.max_steps:
        adapter.max_steps = int(s.max_steps)
    truncation = s.truncation
    walk = int(walk_length if walk_length is not None else s.walk_length)
    report = DynamicReport(samples, seed, policy_name, _search_kind(adapter), truncation,
                           limits)
    checker = _Checker(compiled, adapter, act, limits, truncation, report)
    if checker.order is None:
        report.notes.append("no `harder when` order in the compiled spec: the order check "
                            "is skipped")
    if act is None:
        report.notes.append("no policy: harder states are won by random runs or the search, "
                            "and easier ones have no policy witness")
    if not checker.searching:
        report.notes.append(
            f"{type(adapter).__name__} offers no search: a pair the same actions "
            "and the policy do not confirm stays not confirmed, and no counterexample can "
            "be proven")
    ops = list(getattr(compiled, "operators", None)
               or [*compiled.relaxations, *compiled.unrelaxations])
    compose = int(getattr(s, "compose", 1) or 1)
    if compose > 1:  # the oracles' chains go the declared direction too (checked as a whole)
        for direction in ("relax", "unrelax"):
            members = [op for op in ops if op.direction == direction]
            if members:
                ops.append(ChainOperator(members, direction, compose))
    for op in ops:
        report.tallies[op.name] = OperationTally(op.name, op.direction, op.source)
    ops.sort(key=lambda op: op.direction != "relax")  # stable: relaxations first
    hung: set[str] = set()
    """Operations that timed out once: not applied again (each try would cost the limit)."""

    for i in range(samples):
        rng = generator(seed, "dynamic-lint", "state", i)
        try:
            with deadline(limits.rollout_seconds):
                base = sample_state(adapter, rng, walk)
        except EnvTimeout:
            report.notes.append(f"sample {i}: drawing a state timed out; skipped")
            continue
        except Exception as exc:
            report.notes.append(f"sample {i}: drawing a state raised {_describe(exc)}; skipped")
            continue
        # An unrelax also starts from the sample's relaxations (the relax operations'
        # own candidates, made first): pairs (unrelax(t), t) with t easier than s.
        starts = [base]
        for j, op in enumerate(ops):
            tally = report.tallies[op.name]
            origins = [base] if op.direction == "relax" else list(starts)
            for m, x in enumerate(origins):
                if op.name in hung:
                    break
                t0 = time.perf_counter()
                y = _one(checker, op, tally, i, j, m, x, seed, hung)
                tally.seconds += time.perf_counter() - t0
                if op.direction == "relax" and y is not None and y is not x:
                    starts.append(y)
    for tally in report.tallies.values():
        tally.seconds = round(tally.seconds, 3)
    capped = sum(t.searches_capped for t in report.tallies.values())
    if capped:
        report.notes.append(f"{capped} searches stopped on the {limits.search_seconds:g} s "
                            "wall clock before their node budget: their results depend on "
                            "this machine's speed")
    report.seconds = time.perf_counter() - started
    return report


def _one(checker: _Checker, op: Any, tally: OperationTally, i: int, j: int, m: int,
         x: State, seed: int, hung: set[str]) -> State | None:
    """One application of ``op`` to start state ``x`` of sample ``i``, and its pair;
    the candidate, if the application made one in the declared direction."""
    report = checker.report
    tally.applications += 1
    got = checker.attempt(op, x, generator(seed, "dynamic-lint", "apply", i, j, m))
    if got.relation is not None:
        tally.count(tally.order, got.relation)
    if got.status == "rejected":
        tally.count(tally.rejected, got.kind)
        return None
    if got.status != "ok":
        counter = "timeouts" if got.status == "timeout" else got.status
        setattr(tally, counter, getattr(tally, counter) + 1)
        if got.status == "timeout":
            hung.add(op.name)
        report.findings.append(Finding(op.name, op.direction, op.source, got.status, i,
                                       got.detail, state=checker._json(x)))
        return None
    y = got.state
    if y is x:
        tally.unchanged += 1
        return y
    tally.pairs += 1
    harder, easier = (x, y) if op.direction == "relax" else (y, x)
    r = derive_seed(seed, "dynamic-lint", "seed", i, j, m)
    checker.pair(op, tally, i, r, harder, easier,
                 generator(seed, "dynamic-lint", "random", i, j, m))
    return y


# ---- what the user sees -------------------------------------------------------------------


def diagnostics(report: DynamicReport, file: str) -> list[Any]:
    """At most one diagnostic per operation and code, at the operation's name. Pairs not
    confirmed are a note (RLX805): not finding a win is no proof that there is none."""
    from pifuzz_dsl.language.diagnostics import Diagnostic

    out = []
    for tally in report.tallies.values():
        mine = [f for f in report.findings if f.operation == tally.operation]
        line, col = _position(tally.source)
        claim = "easier" if tally.direction == "relax" else "harder"
        groups = (
            (ORDER_CODE, ("wrong_direction", "out_of_bounds"),
             "check the operation's effects and guards against the `harder when` entries "
             "(the static proof has a hole here, or the operation is `unchecked`)"),
            (FAULT_CODE, ("raised", "timeout"),
             "an operation must terminate and raise nothing on any state of the declared "
             "state space; --out FILE has the states"),
            (COUNTEREXAMPLE_CODE, ("counterexample",),
             "check the `harder when` entries: the simulator disagrees with them; --out "
             "FILE has both states, the seed and the winning actions"),
            (UNSOLVABLE_CODE, ("made_unsolvable",),
             "strengthen the guards so that a harder state stays solvable; --out FILE has "
             "both states, the seed and the easier state's winning actions"),
        )
        for code, kinds, help_text in groups:
            hits = [f for f in mine if f.kind in kinds]
            if not hits:
                continue
            first = hits[0]
            if code == ORDER_CODE:
                n = tally.wrong_direction + tally.out_of_bounds
                what = (f"`{tally.operation}` (declared `{tally.direction}`) must make states "
                        f"{claim}, but {n} of {tally.applications} applications did not: "
                        f"first (sample {first.sample}): {first.detail}")
            elif code == FAULT_CODE:
                what = (f"applying `{tally.operation}` failed in {tally.raised} and timed out "
                        f"in {tally.timeouts} of {tally.applications} applications: first "
                        f"(sample {first.sample}): {first.detail}")
            elif code == COUNTEREXAMPLE_CODE:
                what = (f"`{tally.operation}` (declared `{tally.direction}`) does not make "
                        f"states {claim} in the simulator (Definition 2): "
                        f"{tally.counterexample} of {tally.pairs} pairs are counterexamples; "
                        f"first (sample {first.sample}): {first.detail}")
            else:
                what = (f"`{tally.operation}` turned a solvable state unsolvable in "
                        f"{tally.made_unsolvable} of {tally.pairs} pairs; first (sample "
                        f"{first.sample}): {first.detail}")
            out.append(Diagnostic(code=code, severity=SEVERITIES[code],  # type: ignore[arg-type]
                                  message=what, line=line, column=col, help=help_text,
                                  file=file))
        if tally.not_confirmed:
            first_u = next(u for u in report.unconfirmed if u.operation == tally.operation)
            won = tally.pairs - tally.harder_lost - tally.errors
            out.append(Diagnostic(
                code=UNCONFIRMED_CODE, severity=SEVERITIES[UNCONFIRMED_CODE],  # type: ignore[arg-type]
                message=f"`{tally.operation}`: {tally.not_confirmed} of {won} pairs whose "
                f"harder state is won were not confirmed: neither the same actions, the "
                f"policy nor {_search_phrase(report.search)} won the easier state, and "
                f"nothing proved it unsolvable; first: sample {first_u.sample}, seed "
                f"{first_u.seed} ({first_u.search})",
                line=line, column=col, file=file,
                help="evidence, not a proof either way; a larger --samples or search budget, "
                "or a policy that is better on the easier states, may settle it"))
    return out


def _search_phrase(kind: str) -> str:
    return {"exact": "the exact search", "bounded": "the bounded search"}.get(
        kind, "a search (the adapter has none)")


def _position(source: str) -> tuple[int, int]:
    """``file:line:col`` (the IR's source map) to ``(line, col)``; (1, 1) if absent."""
    parts = source.rsplit(":", 2)
    try:
        return int(parts[1]), int(parts[2])
    except (IndexError, ValueError):
        return 1, 1


def _rejected_text(rejected: dict[str, int]) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(rejected.items())) or "-"


def summary_lines(report: DynamicReport, file: str) -> list[str]:
    """Two tables per spec: the applications and the order check, then the pairs and how
    each was confirmed; then the notes (not-confirmed pairs among them)."""
    lim = report.limits
    search = {"bounded": f"bounded search ({lim.search_nodes} nodes, {lim.search_seconds:g} s)",
              "exact": "exact search", "none": "no search"}[report.search]
    rows = [f"dynamic check of {file}: {report.samples} sampled states, seed {report.seed}, "
            f"policy {report.policy or 'none'}, {search}, {report.seconds:.1f} s"]
    w = max([9] + [len(t.operation) for t in report.tallies.values()])
    rows.append(f"  {'operation':<{w}} {'dir':<7} {'applied':>7} {'as declared':>11} "
                f"{'equal':>5} {'wrong dir':>9} {'raised':>6} {'timeout':>7}  rejected")
    for t in report.tallies.values():
        good = sum(n for rel, n in t.order.items()
                   if direction_holds(t.direction, rel) and rel != "equal")  # type: ignore[arg-type]
        rows.append(f"  {t.operation:<{w}} {t.direction:<7} {t.applications:>7} {good:>11} "
                    f"{t.order.get('equal', 0):>5} {t.wrong_direction + t.out_of_bounds:>9} "
                    f"{t.raised:>6} {t.timeouts:>7}  {_rejected_text(t.rejected)}")
    rows.append(f"  {'operation':<{w}} {'pairs':>5} {'harder lost':>16} {'same actions':>12} "
                f"{'policy':>6} {'search':>6} {'not confirmed':>13} {'counterex.':>10} "
                f"{'made unsolv.':>12} {'errors':>6} {'seconds':>7}")
    for t in report.tallies.values():
        lost = f"{t.harder_lost}" + (f" ({t.harder_unsolvable} proven)" if t.harder_unsolvable
                                     else "")
        lost = f"{lost:>16}"
        rows.append(f"  {t.operation:<{w}} {t.pairs:>5} {lost} "
                    f"{t.same_actions:>12} {t.policy:>6} {t.search:>6} {t.not_confirmed:>13} "
                    f"{t.counterexample:>10} "
                    f"{(t.made_unsolvable if t.direction == 'unrelax' else '-'):>12} "
                    f"{t.errors:>6} {t.seconds:>7.1f}")
    rows += [f"  note: {n}" for n in report.notes]
    return rows
