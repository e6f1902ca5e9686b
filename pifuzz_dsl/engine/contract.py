"""The adapter contract as small named checks: what `pifuzz check-adapter` runs.

The oracles' verdicts are only as sound as the adapter under them: a seed-bug is the
difference between two runs under one seed, so a restore that is off by one float, a
random stream that shifts when a car is removed, or a batched path that differs from
the plain one turns into false bug reports that no later stage can tell from real ones.
The protocol's docstrings (`pifuzz_dsl.engine.adapter`) state these rules; this module
tests them on any adapter, the way gymnasium's ``check_env`` tests an ``Env``: each check
has a name, a one-line meaning (``CHECKS``) and a result, pass, fail or skipped, with a
one-line reason.

Every check draws from generators keyed by the master seed and the check's name, so the
same adapter gives the same results in any process; each runs under a time limit, and
whatever an adapter raises inside a check makes that check fail with the message (never
the checker crash). Runs are cut at a horizon of the budget's (`QUICK`, `DEFAULT`), and
use the policy under test when there is one, else a stand-in whose action is a function
of the observation alone (so it is as deterministic and batch-independent as the
contract asks the environment to be).
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import multiprocessing
import pickle
import random
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Literal

import gymnasium as gym
import numpy as np

from pifuzz_dsl.compiler.view_check import view_violation
from pifuzz_dsl.engine import contract_views as views
from pifuzz_dsl.engine.adapter import (
    ActFn,
    BatchedRollouts,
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
from pifuzz_dsl.engine.rollout import sample_action, single_rollout, to_jsonable_action
from pifuzz_dsl.engine.seeds import derive_seed, generator
from pifuzz_dsl.schema import BoolType, IntType, SetType

Status = Literal["pass", "fail", "skip"]

RETURN_TOL = 1e-9
"""How far a batched run's discounted return may lie from the one-at-a-time run's. Only
the return is compared up to rounding: it is a sum that a batched path may form in
another order (``gamma ** k`` against a running product differ in the last bits), and
no verdict or record depends on it; outcomes, steps and actions must be identical."""
PROBE_STEPS = 5
"""Steps a realised candidate is run for in ``view-acceptance`` (does its state run?)."""

CHECKS: dict[str, str] = {
    "random-init": "random_init draws from the generator it is given only: the same "
    "generator seed gives the same state, whatever the global random state",
    "restore": "set_state + set_seed fix the run: the same state and seed give identical "
    "runs (observations, rewards, actions, outcome), also after other runs in between; "
    "get_state right after set_state gives the state back, and set_state(get_state()) "
    "halfway through a run shows what the run showed there",
    "json-round-trip": "state_to_json is JSON, and state_from_json of it gives a state with "
    "the same JSON and the same runs",
    "fresh-adapter": "a state read from JSON by a new adapter instance runs exactly as in "
    "the adapter that made it",
    "fresh-process": "the same in a new process (spawned): what decides a run is the "
    "state and seed, not hash() or a module-level cache (runs there use the stand-in policy)",
    "view-schema": "to_view gives a view that fits the schema, and a fresh one (changing it "
    "does not change the state)",
    "view-round-trip": "from_view of a state's unchanged view gives that state back",
    "view-acceptance": "every view the schema admits (values at random and at their bounds, "
    "sets of every size 0..capacity, whole views drawn from the schema) is realised or "
    "refused with CandidateRejected, never another exception; realised states fit the "
    "schema, round-trip through JSON and run",
    "view-rejection": "a view outside the schema (a number past its bound or not finite, a "
    "set over capacity, a read-only value changed) is refused with CandidateRejected",
    "helpers": "every helper the schema declares is implemented, and on the test states' "
    "views with arguments drawn from its parameter types returns a value of its declared "
    "type and bounds (a helper that raises or hangs breaks every operation that calls it)",
    "keyed-randomness": "removing one element of a set leaves the other elements' random "
    "draws unchanged: their trajectories under the same seed and actions stay the same",
    "state-vector": "state_vector is a finite 1-D float vector of one length for all states",
    "observation-space": "observations fit the adapter's observation_space (shape and "
    "dtype) and the policy's, and the policy accepts them",
    "action-space": "the policy's action space agrees with the adapter's, its actions lie "
    "in it, and actions sampled from it are accepted by step",
    "batched": "where rollout_batch is offered, it gives exactly the runs of the "
    "one-at-a-time path, in any order and with repeated states",
    "search-witness": "where solvable / winning_actions / search_winning_actions are "
    "offered, their witnesses replay to success and agree with successful runs",
}
"""Every check, in the order it runs, with what it means (``--help`` shows these)."""


@dataclass(frozen=True)
class ContractBudget:
    """How much each check does. Counts, not seconds, decide the work, so results do not
    depend on the machine; ``check_seconds`` only stops a check that hangs."""

    name: str
    states: int
    """Test states: ``random_init`` draws, each walked 0..``walk_steps`` random steps."""
    walk_steps: int
    horizon: int
    """Runs in checks stop after this many steps (or the adapter's own, if smaller)."""
    seeds: int
    """Seeds per state for run comparisons."""
    views: int
    """Generated views per state (admitted, and outside the schema)."""
    keyed_steps: int
    """Steps over which set elements are followed for ``keyed-randomness``."""
    search_nodes: int
    search_seconds: float
    pstar_states: int
    """States whose ``min_failure_probability`` is checked (an exact value can be costly)."""
    check_seconds: float


QUICK = ContractBudget("quick", states=2, walk_steps=4, horizon=30, seeds=1, views=12,
                       keyed_steps=12, search_nodes=60, search_seconds=5.0, pstar_states=1,
                       check_seconds=120.0)
DEFAULT = ContractBudget("default", states=6, walk_steps=10, horizon=200, seeds=3, views=40,
                         keyed_steps=30, search_nodes=400, search_seconds=20.0,
                         pstar_states=6, check_seconds=600.0)


@dataclass(frozen=True)
class CheckResult:
    name: str
    status: Status
    reason: str
    seconds: float = 0.0

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "result": self.status, "reason": self.reason,
                "seconds": round(self.seconds, 3)}


@dataclass
class ContractReport:
    results: list[CheckResult]
    budget: str
    seed: int
    seconds: float

    @property
    def ok(self) -> bool:
        """True when no check failed (skipped ones are allowed)."""
        return not self.failed

    @property
    def failed(self) -> list[str]:
        return [r.name for r in self.results if r.status == "fail"]

    def result(self, name: str) -> CheckResult:
        for r in self.results:
            if r.name == name:
                return r
        raise KeyError(name)

    def to_json(self) -> dict[str, Any]:
        return {"ok": self.ok, "budget": self.budget, "seed": self.seed,
                "seconds": round(self.seconds, 3),
                "checks": [r.to_json() for r in self.results]}


class _Fail(Exception):
    """A check's verdict: the contract does not hold (the message says where)."""


class _Skip(Exception):
    """A check that does not apply to this adapter (the message says why)."""


# -- runs ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Trace:
    """A run with everything a bit-identical comparison needs: each step's observation
    (as its bytes' digest), reward and action, and the outcome."""

    outcome: Outcome
    observations: tuple[str, ...]
    rewards: tuple[float, ...]
    actions: tuple[Any, ...]

    def first_difference(self, other: Trace) -> str | None:
        for i, (a, b) in enumerate(zip(self.observations, other.observations, strict=False)):
            if a != b:
                return f"the observation after {i} steps differs"
        for i, (a, b) in enumerate(zip(self.rewards, other.rewards, strict=False)):
            if a != b and not (math.isnan(a) and math.isnan(b)):
                return f"the reward of step {i + 1} differs ({a!r} vs {b!r})"
        if self.actions != other.actions:
            return "the policy's actions differ"
        if len(self.observations) != len(other.observations) or self.outcome != other.outcome:
            return (f"one run ends {self.outcome.value} after {len(self.rewards)} steps, the "
                    f"other {other.outcome.value} after {len(other.rewards)}")
        return None


def _digest(obs: Any) -> str:
    arr = np.asarray(obs)
    h = hashlib.sha256(f"{arr.dtype.str}{arr.shape}".encode())
    h.update(np.ascontiguousarray(arr).tobytes())
    return h.hexdigest()[:24]


def trace(adapter: EnvAdapter, act: ActFn, state: State, seed: int,
          steps: int | None = None) -> Trace:
    """The run from ``state`` under ``seed`` (the reference path of the engine), or its
    first ``steps`` steps."""
    adapter.set_state(state)
    adapter.set_seed(seed)
    observations = [_digest(adapter.observe())]
    rewards: list[float] = []
    actions: list[Any] = []
    outcome = Outcome.TRUNCATED
    limit = adapter.max_steps if steps is None else min(steps, adapter.max_steps)
    for _ in range(limit):
        action = act(adapter.observe()[None])[0]
        result = adapter.step(action)
        actions.append(to_jsonable_action(action))
        observations.append(_digest(result.observation))
        rewards.append(float(result.reward))
        if result.outcome is not None:
            outcome = result.outcome
            break
    return Trace(outcome, tuple(observations), tuple(rewards), tuple(actions))


@dataclass(frozen=True)
class ObservationKeyedPolicy:
    """A stand-in policy: each observation's action drawn from a generator seeded by the
    observation's bytes. Deterministic and batch-independent, as a contract check needs;
    a plain object, so that it can be sent to another process."""

    space: gym.Space

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        out = []
        for row in np.asarray(obs):
            digest = hashlib.sha256(np.ascontiguousarray(row).tobytes()).digest()
            rng = np.random.default_rng(int.from_bytes(digest[:8], "little"))
            out.append(sample_action(self.space, rng))
        return np.asarray(out)


def observation_keyed_policy(space: gym.Space) -> ActFn:
    return ObservationKeyedPolicy(space)


def _json_text(adapter: EnvAdapter, state: State) -> str:
    return json.dumps(adapter.state_to_json(state), sort_keys=True)


def _same_run(a: Run, b: Run) -> str | None:
    if a.outcome != b.outcome or a.steps != b.steps:
        return (f"{a.outcome.value} after {a.steps} steps vs {b.outcome.value} after "
                f"{b.steps}")
    if a.actions != b.actions:
        first = next(i for i, (x, y) in enumerate(zip(a.actions, b.actions, strict=True))
                     if x != y)
        return f"the actions differ from step {first + 1}"
    if not math.isclose(a.discounted_return, b.discounted_return, rel_tol=RETURN_TOL,
                        abs_tol=RETURN_TOL):
        return f"the returns differ ({a.discounted_return!r} vs {b.discounted_return!r})"
    return None


# -- the context every check reads ---------------------------------------------------------


@dataclass
class _Context:
    adapter: EnvAdapter
    factory: Callable[[], EnvAdapter] | None
    policy: Any
    act: ActFn
    budget: ContractBudget
    seed: int
    horizon: int
    states: list[State] = field(default_factory=list)
    labels: list[str] = field(default_factory=list)
    _runs: dict[tuple[int, int], Trace] = field(default_factory=dict)

    def reference(self, k: int, seed: int) -> Trace:
        """The run of test state ``k`` under ``seed`` in the checked adapter, made once:
        ``restore`` checks that making it again gives the same, so the other checks may
        compare against this one."""
        if (k, seed) not in self._runs:
            self._runs[(k, seed)] = trace(self.adapter, self.act, self.states[k], seed)
        return self._runs[(k, seed)]

    def rng(self, *key: str | int) -> np.random.Generator:
        return generator(self.seed, "contract", *key)

    def run_seeds(self, k: int) -> list[int]:
        return [derive_seed(self.seed, "contract-run", k, j) for j in range(self.budget.seeds)]

    def need_states(self) -> list[State]:
        if not self.states:
            raise _Skip("no test states (random-init failed)")
        return self.states

    def fresh(self) -> EnvAdapter:
        assert self.factory is not None
        adapter = self.factory()
        set_horizon(adapter, self.horizon)
        return adapter


def set_horizon(adapter: EnvAdapter, steps: int) -> bool:
    """Cut ``adapter``'s runs at ``steps``; False where its ``max_steps`` cannot be set
    (a read-only property), and its runs keep their own horizon."""
    try:
        adapter.max_steps = steps
    except AttributeError:
        return False
    return True


@contextmanager
def _horizon(adapter: EnvAdapter, steps: int) -> Iterator[int]:
    """Cut the adapter's runs at ``steps`` for the checks, restored afterwards."""
    # an instance attribute, or a property (a wrapped narrow adapter): assigned back
    own = "max_steps" in vars(adapter) or isinstance(
        getattr(type(adapter), "max_steps", None), property)
    before = adapter.max_steps
    if not set_horizon(adapter, max(1, min(int(before), steps))):
        yield int(before)
        return
    try:
        yield adapter.max_steps
    finally:
        if own:
            adapter.max_steps = before
        else:
            del adapter.max_steps


# -- the checks ----------------------------------------------------------------------------


def _check_random_init(ctx: _Context) -> str:
    adapter = ctx.adapter
    walked = _build_states(ctx)
    py_state, np_state = random.getstate(), np.random.get_state()
    try:
        for k in range(ctx.budget.states):
            random.seed(k)
            np.random.seed(k)
            first = adapter.random_init(ctx.rng("init", k))
            random.seed(k + 1000)
            np.random.seed(k + 1000)
            again = adapter.random_init(ctx.rng("init", k))
            if _json_text(adapter, first) != _json_text(adapter, again):
                raise _Fail(f"two generators with the same seed gave different states (state "
                            f"{k}); random_init must draw from its generator only")
    finally:
        random.setstate(py_state)
        np.random.set_state(np_state)
    return (f"{ctx.budget.states} draws reproducible under another global random state; "
            f"{len(ctx.states)} test states ({walked} reached by random walks)")


def _build_states(ctx: _Context) -> int:
    """The test states: ``random_init`` draws, and where a random walk of up to
    ``walk_steps`` steps (fewer for later draws) does not end at once, the state it
    reaches (a state with a history, as the fuzzer's pool holds). Returns how many were
    reached by walks."""
    adapter = ctx.adapter
    states = [adapter.random_init(ctx.rng("init", k)) for k in range(ctx.budget.states)]
    labels = [f"initial state {k}" for k in range(ctx.budget.states)]
    walked = 0
    for k, start in enumerate(list(states)):
        steps = max(1, ctx.budget.walk_steps - k % max(1, ctx.budget.walk_steps))
        rng = ctx.rng("walk", k)
        adapter.set_state(start)
        adapter.set_seed(derive_seed(ctx.seed, "contract-walk-env", k))
        state, taken = start, 0
        for _ in range(steps):
            result = adapter.step(sample_action(adapter.action_space, rng))
            if result.outcome is not None:
                break
            state, taken = adapter.get_state(), taken + 1
        if taken:
            states.append(state)
            labels.append(f"state {k} after {taken} random steps")
            walked += 1
    ctx.states, ctx.labels = states, labels
    return walked


def _check_restore(ctx: _Context) -> str:
    states = ctx.need_states()
    pairs = 0
    for k, state in enumerate(states):
        ctx.adapter.set_state(state)
        if _json_text(ctx.adapter, ctx.adapter.get_state()) != _json_text(ctx.adapter, state):
            raise _Fail(f"{ctx.labels[k]}: get_state right after set_state gives another state")
        seeds = ctx.run_seeds(k)
        for r in seeds:
            ctx.reference(k, r)
        # Back to back first (nothing in between), then after runs of another state and
        # the other seeds: no run may leave a trace in the next.
        r = seeds[-1]
        why = ctx.reference(k, r).first_difference(trace(ctx.adapter, ctx.act, state, r))
        if why:
            raise _Fail(f"{ctx.labels[k]}, seed {r}: the same state and seed, run again right "
                        f"away, gave another run ({why})")
        trace(ctx.adapter, ctx.act, states[(k + 1) % len(states)], seeds[0] + 1)
        _check_resume(ctx, k, seeds[0])
        for r in reversed(seeds):
            why = ctx.reference(k, r).first_difference(trace(ctx.adapter, ctx.act, state, r))
            if why:
                raise _Fail(f"{ctx.labels[k]}, seed {r}: the same state and seed, run again "
                            f"after other runs, gave another run ({why})")
            pairs += 1
    return f"{pairs} (state, seed) pairs ran bit-identically twice"


def _check_resume(ctx: _Context, k: int, seed: int) -> None:
    """Halfway through the run of state ``k``, ``set_state(get_state())`` must show the
    observation the run showed there (the fuzzer keeps states reached by walks so)."""
    ref = ctx.reference(k, seed)
    middle = len(ref.actions) // 2
    if not middle:
        return
    adapter = ctx.adapter
    adapter.set_state(ctx.states[k])
    adapter.set_seed(seed)
    for action in ref.actions[:middle]:
        adapter.step(np.asarray(action, dtype=adapter.action_space.dtype)
                     if isinstance(action, list) else action)
    adapter.set_state(adapter.get_state())
    if _digest(adapter.observe()) != ref.observations[middle]:
        raise _Fail(f"{ctx.labels[k]}, seed {seed}: set_state(get_state()) after {middle} steps "
                    "shows another observation than the run did there")


def _round_trip(ctx: _Context, adapter: EnvAdapter, state: State, label: str) -> tuple[str, State]:
    data = ctx.adapter.state_to_json(state)
    try:
        text = json.dumps(data, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as err:
        raise _Fail(f"{label}: state_to_json is not plain JSON ({err})") from None
    back = adapter.state_from_json(json.loads(text))
    if _json_text(adapter, back) != text:
        raise _Fail(f"{label}: state_from_json(state_to_json(s)) has other JSON than s")
    return text, back


def _check_json(ctx: _Context) -> str:
    states = ctx.need_states()
    for k, state in enumerate(states):
        _, back = _round_trip(ctx, ctx.adapter, state, ctx.labels[k])
        r = ctx.run_seeds(k)[0]
        why = ctx.reference(k, r).first_difference(trace(ctx.adapter, ctx.act, back, r))
        if why:
            raise _Fail(f"{ctx.labels[k]}, seed {r}: the state read back from JSON runs "
                        f"differently ({why})")
    return f"{len(states)} states: same JSON and same runs after a JSON round trip"


def _check_fresh(ctx: _Context) -> str:
    states = ctx.need_states()
    if ctx.factory is None:
        raise _Skip("no way to build a second adapter was given")
    fresh = ctx.fresh()
    try:
        for k, state in enumerate(states):
            _, back = _round_trip(ctx, fresh, state, ctx.labels[k])
            r = ctx.run_seeds(k)[0]
            why = ctx.reference(k, r).first_difference(trace(fresh, ctx.act, back, r))
            if why:
                raise _Fail(f"{ctx.labels[k]}, seed {r}: a new adapter runs the state read "
                            f"from JSON differently ({why})")
    finally:
        fresh.close()
    return f"{len(states)} states run identically in a new adapter instance"


def _runs_in_child(factory: Callable[[], EnvAdapter], horizon: int,
                   states: list[str], seeds: list[int]) -> list[Trace]:
    """In a new process: a new adapter from ``factory`` runs the JSON states."""
    adapter = factory()
    set_horizon(adapter, horizon)
    act = ObservationKeyedPolicy(adapter.action_space)
    try:
        return [trace(adapter, act, adapter.state_from_json(json.loads(text)), r)
                for text, r in zip(states, seeds, strict=True)]
    finally:
        adapter.close()


def _check_fresh_process(ctx: _Context) -> str:
    states = ctx.need_states()
    if ctx.factory is None:
        raise _Skip("no way to build a second adapter was given")
    try:
        pickle.dumps(ctx.factory)
    except Exception as err:
        raise _Skip(f"the adapter factory cannot be sent to another process ({err})") from None
    texts = [_json_text(ctx.adapter, s) for s in states]
    seeds = [ctx.run_seeds(k)[0] for k in range(len(states))]
    act = ObservationKeyedPolicy(ctx.adapter.action_space)
    here = [trace(ctx.adapter, act, s, r) if ctx.policy is not None else ctx.reference(k, r)
            for k, (s, r) in enumerate(zip(states, seeds, strict=True))]
    pool = multiprocessing.get_context("spawn").Pool(1)
    try:
        there = pool.apply_async(_runs_in_child,
                                 (ctx.factory, ctx.horizon, texts, seeds)).get()
    finally:
        pool.terminate()
        pool.join()
    for k, (a, b) in enumerate(zip(here, there, strict=True)):
        why = a.first_difference(b)
        if why:
            raise _Fail(f"{ctx.labels[k]}, seed {seeds[k]}: the state read from JSON in a new "
                        f"process runs differently ({why}); process-wide state (hash(), a "
                        "module-level cache or generator) must not decide a run")
    return f"{len(states)} states run identically in a new process"


def _variables(ctx: _Context) -> dict[str, Any]:
    return {name: t.model_dump() for name, t in ctx.adapter.schema.variables.items()}


def _check_view_schema(ctx: _Context) -> str:
    states = ctx.need_states()
    variables = _variables(ctx)
    for k, state in enumerate(states):
        view = ctx.adapter.to_view(state)
        why = view_violation(view, variables)
        if why:
            raise _Fail(f"{ctx.labels[k]}: to_view breaks the schema: {why}")
        before = copy.deepcopy(view)
        _scribble(view)
        if ctx.adapter.to_view(state) != before:
            raise _Fail(f"{ctx.labels[k]}: changing the view to_view returned changed the "
                        "state (to_view must return a fresh copy)")
    return f"{len(states)} views fit the schema and are fresh copies"


def _scribble(value: Any) -> None:
    """Change every mutable part of a view in place."""
    if isinstance(value, dict):
        for key in list(value):
            if isinstance(value[key], (dict, list)):
                _scribble(value[key])
            else:
                value[key] = "changed"
    elif isinstance(value, list):
        for item in value:
            _scribble(item)
        value.append("changed")


def _check_view_round_trip(ctx: _Context) -> str:
    states = ctx.need_states()
    by_run = 0
    for k, state in enumerate(states):
        try:
            back = ctx.adapter.from_view(state, ctx.adapter.to_view(state))
        except CandidateRejected as err:
            raise _Fail(f"{ctx.labels[k]}: from_view rejected the state's own unchanged "
                        f"view: {err.reason}") from None
        if _json_text(ctx.adapter, back) == _json_text(ctx.adapter, state):
            continue
        r = ctx.run_seeds(k)[0]
        why = ctx.reference(k, r).first_difference(trace(ctx.adapter, ctx.act, back, r))
        if why:
            raise _Fail(f"{ctx.labels[k]}: from_view of the unchanged view gave another state "
                        f"(other JSON, and {why} under seed {r})")
        by_run += 1
    note = f" ({by_run} equal in their runs, not their JSON)" if by_run else ""
    return f"{len(states)} unchanged views gave their states back{note}"


def _check_view_acceptance(ctx: _Context) -> str:
    states = ctx.need_states()
    schema = ctx.adapter.schema
    variables = _variables(ctx)
    accepted = rejected = ran = 0
    for k, state in enumerate(states):
        base = ctx.adapter.to_view(state)
        base_json = _json_text(ctx.adapter, state)
        rng = ctx.rng("admitted", k)
        for edit in views.admitted_edits(base, schema, ctx.budget.views, rng):
            try:
                candidate = ctx.adapter.from_view(state, copy.deepcopy(edit.view))
            except CandidateRejected:
                rejected += 1
                continue
            except Exception as err:
                raise _Fail(f"{ctx.labels[k]}, {edit.what}: from_view raised "
                            f"{type(err).__name__}: {err} (only CandidateRejected may refuse "
                            "a view the schema admits)") from None
            accepted += 1
            why = view_violation(ctx.adapter.to_view(candidate), variables)
            if why:
                raise _Fail(f"{ctx.labels[k]}, {edit.what}: the realised state's view "
                            f"breaks the schema: {why}")
            _, back = _round_trip(ctx, ctx.adapter, candidate, f"{ctx.labels[k]}, {edit.what}")
            if ran < 2 * len(states):
                r = ctx.run_seeds(k)[0]
                try:
                    probe = trace(ctx.adapter, ctx.act, candidate, r, PROBE_STEPS)
                except Exception as err:
                    raise _Fail(f"{ctx.labels[k]}, {edit.what}: from_view accepted the view "
                                f"but its state cannot run: {type(err).__name__}: {err}") \
                        from None
                why = probe.first_difference(trace(ctx.adapter, ctx.act, back, r, PROBE_STEPS))
                if why:
                    raise _Fail(f"{ctx.labels[k]}, {edit.what}: the realised state read back "
                                f"from JSON runs differently ({why})")
                ran += 1
        if _json_text(ctx.adapter, state) != base_json or ctx.adapter.to_view(state) != base:
            raise _Fail(f"{ctx.labels[k]}: from_view changed the state it was given")
    return (f"{accepted + rejected} generated views: {accepted} realised ({ran} run), "
            f"{rejected} refused with CandidateRejected")


def _check_view_rejection(ctx: _Context) -> str:
    states = ctx.need_states()
    schema = ctx.adapter.schema
    tried = 0
    for k, state in enumerate(states):
        base = ctx.adapter.to_view(state)
        for edit in views.outside_edits(base, schema, ctx.budget.views, ctx.rng("outside", k)):
            tried += 1
            try:
                ctx.adapter.from_view(state, copy.deepcopy(edit.view))
            except CandidateRejected:
                continue
            except Exception as err:
                raise _Fail(f"{ctx.labels[k]}, {edit.what}: from_view raised "
                            f"{type(err).__name__}: {err} instead of CandidateRejected") \
                    from None
            raise _Fail(f"{ctx.labels[k]}, {edit.what}: from_view accepted a view outside "
                        "the schema (it must refuse it with CandidateRejected)")
    if not tried:
        raise _Skip("the schema has no bound, capacity or read-only mark to step outside of")
    return f"{tried} views outside the schema refused with CandidateRejected"


def _returns_fit(value: Any, t: Any) -> bool:
    if isinstance(t, BoolType):
        return isinstance(value, (bool, np.bool_))
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.number)):
        return False
    if isinstance(t, IntType) and not float(value).is_integer():
        return False
    return bool(math.isfinite(float(value)) and t.lo <= value <= t.hi)


def _check_helpers(ctx: _Context) -> str:
    states = ctx.need_states()
    declared = ctx.adapter.schema.helpers
    if not declared:
        raise _Skip("the schema declares no helper")
    implemented = ctx.adapter.helpers()
    missing = sorted(set(declared) - set(implemented))
    if missing:
        raise _Fail(f"the schema declares helper {missing[0]!r}, which helpers() does not "
                    f"implement (it has: {', '.join(sorted(implemented)) or 'none'})")
    calls = 0
    for k, state in enumerate(states):
        view = ctx.adapter.to_view(state)
        rng = ctx.rng("helpers", k)
        for name, sig in declared.items():
            fn = implemented[name]
            for j in range(max(1, ctx.budget.views // 4)):
                args = [views.random_value(p.type, rng) if j % 2 else
                        views.boundary_value(p.type, None, rng) for p in sig.params]
                shown = f"{name}({', '.join(map(repr, args))})"
                try:
                    value = fn(copy.deepcopy(view), *args)
                except EnvTimeout:
                    raise
                except Exception as err:
                    raise _Fail(f"{ctx.labels[k]}: {shown} raised {type(err).__name__}: "
                                f"{err}") from None
                if not _returns_fit(value, sig.returns):
                    raise _Fail(f"{ctx.labels[k]}: {shown} returned {value!r}, not a value of "
                                f"its declared type {sig.returns.kind}")
                calls += 1
    return f"{len(declared)} helpers, {calls} calls returned values of their declared types"


def _elements(ctx: _Context, path: views.Path) -> list[Any]:
    return list(views.get(ctx.adapter.to_view(ctx.adapter.get_state()), path))


def _follow(ctx: _Context, state: State, seed: int, actions: Sequence[Any],
            path: views.Path) -> list[list[Any]]:
    """The set's elements at ``path`` after each of ``actions`` (until the run ends)."""
    adapter = ctx.adapter
    adapter.set_state(state)
    adapter.set_seed(seed)
    seen = [_elements(ctx, path)]
    for action in actions:
        result = adapter.step(action)
        seen.append(_elements(ctx, path))
        if result.outcome is not None:
            break
    return seen


def _canon(record: Any) -> str:
    return json.dumps(record, sort_keys=True, default=str)


def _check_keyed(ctx: _Context) -> str:
    states = ctx.need_states()
    schema = ctx.adapter.schema
    if not any(isinstance(t, SetType) for t in schema.variables.values()):
        raise _Skip("the schema has no set-typed variable")
    compared = vacuous = 0
    skipped_reasons: set[str] = set()
    for k, state in enumerate(states):
        base = ctx.adapter.to_view(state)
        rng = ctx.rng("keyed", k)
        for path, t in views.sets(base, schema):
            if len(path) != 1:
                continue  # only top-level sets are followed across steps
            elements = views.get(base, path)
            if len(elements) < 2:
                skipped_reasons.add(f"fewer than 2 elements in {views.show(path)}")
                continue
            actions = [sample_action(ctx.adapter.action_space, rng)
                       for _ in range(ctx.budget.keyed_steps)]
            r1, r2 = ctx.run_seeds(k)[0], derive_seed(ctx.seed, "contract-keyed-alt", k)
            one = _follow(ctx, state, r1, actions, path)
            two = _follow(ctx, state, r2, actions, path)
            common = min(len(one), len(two))
            if [sorted(map(_canon, step)) for step in one[:common]] == \
                    [sorted(map(_canon, step)) for step in two[:common]]:
                vacuous += 1  # the elements draw nothing this state's seed decides
                continue
            key = views.identity_key(t, elements)
            for i in rng.permutation(len(elements)).tolist()[:3]:
                view = copy.deepcopy(base)
                removed = views.get(view, path).pop(i)
                try:
                    smaller = ctx.adapter.from_view(state, view)
                except CandidateRejected:
                    continue
                less = _follow(ctx, smaller, r1, actions, path)
                _compare_elements(ctx, k, path, t, key, removed, one, less)
                compared += 1
                break
    if compared:
        return (f"{compared} removals: the other elements kept their trajectories "
                f"({vacuous} states whose elements do not depend on the seed)")
    if vacuous:
        return (f"the set elements' trajectories do not depend on the seed over "
                f"{ctx.budget.keyed_steps} steps ({vacuous} states): no draws to key")
    raise _Skip("no test state had a removable element: " + "; ".join(sorted(skipped_reasons))
                if skipped_reasons else "no test state had a removable element")


def _compare_elements(ctx: _Context, k: int, path: views.Path, t: SetType, key: str | None,
                      removed: Any, full: list[list[Any]], less: list[list[Any]]) -> None:
    name = views.show(path)
    gone = removed.get(key) if key is not None and isinstance(removed, dict) else None
    for step, (a, b) in enumerate(zip(full, less, strict=False)):
        if key is not None:
            by_id = {e.get(key): views.declared(e, t) for e in a if isinstance(e, dict)}
            kept = {e.get(key) for e in b if isinstance(e, dict)}
            lost = sorted(str(i) for i in set(by_id) - kept - {gone})
            if lost:
                raise _Fail(
                    f"{ctx.labels[k]}: removing the {name} element {key}={gone} made element "
                    f"{key}={lost[0]} disappear after {step} steps")
            for e in b:
                ident = e.get(key) if isinstance(e, dict) else None
                if ident == gone:
                    continue
                if ident not in by_id:
                    raise _Fail(
                        f"{ctx.labels[k]}: removing the {name} element {key}={gone} made an "
                        f"element {key}={ident} appear after {step} steps")
                if views.declared(e, t) != by_id[ident]:
                    raise _Fail(
                        f"{ctx.labels[k]}: removing the {name} element {key}={gone} changed "
                        f"element {key}={ident} after {step} steps ({by_id[ident]} became "
                        f"{views.declared(e, t)}): its draws depend on the other elements")
        else:
            have = Counter(_canon(views.declared(e, t)) for e in a)
            for e in b:
                c = _canon(views.declared(e, t))
                if have[c] <= 0:
                    raise _Fail(
                        f"{ctx.labels[k]}: after removing one {name} element, the smaller "
                        f"state has an element the original does not after {step} steps "
                        f"({c}): the others' draws depend on it")
                have[c] -= 1


def _check_state_vector(ctx: _Context) -> str:
    states = ctx.need_states()
    length = None
    for k, state in enumerate(states):
        vec = np.asarray(ctx.adapter.state_vector(state))
        if vec.ndim != 1 or not np.issubdtype(vec.dtype, np.number):
            raise _Fail(f"{ctx.labels[k]}: state_vector has shape {vec.shape} and dtype "
                        f"{vec.dtype}, not a 1-D numeric vector")
        if not np.all(np.isfinite(vec.astype(np.float64))):
            raise _Fail(f"{ctx.labels[k]}: state_vector holds a non-finite value")
        if length is not None and vec.shape[0] != length:
            raise _Fail(f"{ctx.labels[k]}: state_vector has {vec.shape[0]} entries, another "
                        f"state's {length}")
        length = vec.shape[0]
    return f"{len(states)} vectors of {length} finite numbers"


def _fits(obs: Any, space: gym.Space) -> str | None:
    arr = np.asarray(obs)
    shape = getattr(space, "shape", None)
    dtype = getattr(space, "dtype", None)
    if shape is not None and tuple(arr.shape) != tuple(shape):
        return f"shape {arr.shape}, the space's {tuple(shape)}"
    if dtype is not None and arr.dtype != np.dtype(dtype):
        return f"dtype {arr.dtype}, the space's {np.dtype(dtype)}"
    return None


def _check_observations(ctx: _Context) -> str:
    states = ctx.need_states()
    adapter = ctx.adapter
    space = adapter.observation_space
    policy_space = getattr(ctx.policy, "observation_space", None)
    if policy_space is not None:
        why = _same_space(policy_space, space)
        if why is None and getattr(policy_space, "dtype", None) != getattr(space, "dtype", None):
            why = f"dtype {policy_space.dtype} vs {space.dtype}"
        if why:
            raise _Fail(f"the policy's observation space disagrees with the adapter's "
                        f"{space}: {why}")
    seen = 0
    for k, state in enumerate(states):
        adapter.set_state(state)
        adapter.set_seed(ctx.run_seeds(k)[0])
        observed = [("observe()", adapter.observe())]
        result = adapter.step(ctx.act(adapter.observe()[None])[0])
        observed.append(("step().observation", result.observation))
        for where, obs in observed:
            why = _fits(obs, space)
            if why:
                raise _Fail(f"{ctx.labels[k]}: {where} has {why} ({space})")
            seen += 1
        if ctx.policy is not None:
            ctx.policy.act(np.asarray(observed[0][1])[None])  # a PolicyCallError fails it
    who = "the adapter's and the policy's space" if ctx.policy is not None else \
        "the adapter's space (no policy given)"
    return f"{seen} observations fit {who}"


def _same_space(a: gym.Space, b: gym.Space) -> str | None:
    if type(a) is not type(b):
        return f"{type(a).__name__} vs {type(b).__name__}"
    if isinstance(a, gym.spaces.Discrete) and (a.n != b.n or a.start != b.start):
        return f"{a} vs {b}"
    if a.shape != b.shape:
        return f"shape {a.shape} vs {b.shape}"
    return None


def _check_actions(ctx: _Context) -> str:
    states = ctx.need_states()
    adapter = ctx.adapter
    space = adapter.action_space
    rng = ctx.rng("actions")
    for k, state in enumerate(states[:2]):
        adapter.set_state(state)
        adapter.set_seed(ctx.run_seeds(k)[0])
        action = sample_action(space, rng)  # raises for a space pifuzz cannot sample
        adapter.step(action)
    if ctx.policy is None:
        return f"actions sampled from {space} are accepted by step (no policy given)"
    policy_space = getattr(ctx.policy, "action_space", None)
    if policy_space is not None:
        why = _same_space(policy_space, space)
        if why:
            raise _Fail(f"the policy's action space disagrees with the adapter's: {why}")
    n = 0
    for k, state in enumerate(states):
        adapter.set_state(state)
        actions = np.asarray(ctx.policy.act(adapter.observe()[None]))
        if actions.shape[:1] != (1,):
            raise _Fail(f"{ctx.labels[k]}: the policy returned {actions.shape[0]} actions for "
                        "one observation")
        action = actions[0]
        if isinstance(space, gym.spaces.Discrete):
            ok = np.asarray(action).ndim == 0 and space.contains(int(action))
        else:
            ok = space.contains(np.asarray(action, dtype=space.dtype))
        if not ok:
            raise _Fail(f"{ctx.labels[k]}: the policy's action {action!r} lies outside the "
                        f"adapter's action space {space}")
        n += 1
    return f"the policy's {n} actions lie in the adapter's {space}"


def _check_batched(ctx: _Context) -> str:
    states = ctx.need_states()
    if not isinstance(ctx.adapter, BatchedRollouts):
        raise _Skip("the adapter offers no rollout_batch")
    # At least two seeds per state: a batch that mixes up seeds must show it.
    extra = [derive_seed(ctx.seed, "contract-batch", k) for k in range(len(states))]
    pairs = [(s, r) for k, s in enumerate(states) for r in [*ctx.run_seeds(k), extra[k]]]
    pairs += [pairs[0], (pairs[0][0], pairs[-1][1])]  # a repeat, and one state, other seed
    single = [single_rollout(ctx.adapter, ctx.act, s, r) for s, r in pairs]
    for order in (list(range(len(pairs))), list(reversed(range(len(pairs))))):
        runs = ctx.adapter.rollout_batch([pairs[i][0] for i in order],
                                          [pairs[i][1] for i in order], ctx.act)
        if len(runs) != len(order):
            raise _Fail(f"rollout_batch returned {len(runs)} runs for {len(order)} pairs")
        for i, run in zip(order, runs, strict=True):
            why = _same_run(single[i], run)
            if why:
                k = next(j for j, s in enumerate(states) if s is pairs[i][0])
                raise _Fail(f"{ctx.labels[k]}, seed {pairs[i][1]}: the batched run differs "
                            f"from the one-at-a-time run ({why})")
    return f"{len(pairs)} batched runs equal the one-at-a-time runs, in two orders"


def _replay_witness(ctx: _Context, state: State, seed: int, actions: Sequence[Any]) -> str | None:
    """Why ``actions`` from ``state`` under ``seed`` do not succeed (None: they do)."""
    adapter = ctx.adapter
    adapter.set_state(state)
    adapter.set_seed(seed)
    for i, action in enumerate(actions):
        result = adapter.step(np.asarray(action) if isinstance(action, list) else action)
        if result.outcome is Outcome.SUCCESS:
            return None
        if result.outcome is not None:
            return f"it ends {result.outcome.value} at step {i + 1} of {len(actions)}"
    return f"its {len(actions)} actions end before the episode does"


def _check_search(ctx: _Context) -> str:
    states = ctx.need_states()
    adapter = ctx.adapter
    exhaustive = isinstance(adapter, ExhaustiveSearch)
    bounded = isinstance(adapter, BoundedSearch)
    witnesses = getattr(adapter, "winning_actions", None)
    if not (exhaustive or bounded):
        raise _Skip("the adapter offers neither solvable nor search_winning_actions")
    pairs = solvable = replayed = unavailable = 0
    for k, state in enumerate(states):
        label = ctx.labels[k]
        if exhaustive and k < ctx.budget.pstar_states:
            try:
                p = float(adapter.min_failure_probability(state))  # type: ignore[attr-defined]
            except NotImplementedError:
                unavailable += 1  # the engine reads this as "no exact value for this state"
            else:
                if not 0.0 <= p <= 1.0:
                    raise _Fail(f"{label}: min_failure_probability is {p!r}, not in [0, 1]")
        for r in ctx.run_seeds(k)[:2]:
            pairs += 1
            won = ctx.reference(k, r).outcome is Outcome.SUCCESS
            verdict: bool | None = None
            if exhaustive:
                verdict = bool(adapter.solvable(state, r))  # type: ignore[attr-defined]
                solvable += verdict
                if won and not verdict:
                    raise _Fail(f"{label}, seed {r}: solvable says no action sequence "
                                "succeeds, but the policy's run succeeds")
                if callable(witnesses):
                    actions = witnesses(state, r)
                    if (actions is None) == verdict:
                        raise _Fail(f"{label}, seed {r}: solvable is {verdict} but "
                                    f"winning_actions {'found none' if verdict else 'found one'}")
                    if actions is not None:
                        why = _replay_witness(ctx, state, r, actions)
                        if why:
                            raise _Fail(f"{label}, seed {r}: the winning_actions witness does "
                                        f"not succeed when replayed: {why}")
                        replayed += 1
            if bounded:
                budget = SearchBudget(max_seconds=ctx.budget.search_seconds,
                                      max_nodes=ctx.budget.search_nodes)
                res = adapter.search_winning_actions(state, r, budget)  # type: ignore[attr-defined]
                if res.found:
                    if not res.actions:
                        raise _Fail(f"{label}, seed {r}: search_winning_actions found a "
                                    "sequence but returned no actions")
                    why = _replay_witness(ctx, state, r, res.actions)
                    if why:
                        raise _Fail(f"{label}, seed {r}: the search_winning_actions witness "
                                    f"does not succeed when replayed: {why}")
                    replayed += 1
                    if verdict is False:
                        raise _Fail(f"{label}, seed {r}: search_winning_actions found a "
                                    "winning sequence where solvable says there is none")
                elif res.exhausted and (won or verdict):
                    evidence = "the policy's run succeeds" if won else "solvable says one does"
                    raise _Fail(f"{label}, seed {r}: search_winning_actions claims no sequence "
                                f"succeeds (exhausted), but {evidence}")
    what = f", {solvable} solvable" if exhaustive else ""
    if unavailable:
        what += f" ({unavailable} states without an exact P*: NotImplementedError)"
    return f"{pairs} (state, seed) pairs{what}, {replayed} witnesses replayed to success"


_RUNNERS: dict[str, Callable[[_Context], str]] = {
    "random-init": _check_random_init,
    "restore": _check_restore,
    "json-round-trip": _check_json,
    "fresh-adapter": _check_fresh,
    "fresh-process": _check_fresh_process,
    "view-schema": _check_view_schema,
    "view-round-trip": _check_view_round_trip,
    "view-acceptance": _check_view_acceptance,
    "view-rejection": _check_view_rejection,
    "helpers": _check_helpers,
    "keyed-randomness": _check_keyed,
    "state-vector": _check_state_vector,
    "observation-space": _check_observations,
    "action-space": _check_actions,
    "batched": _check_batched,
    "search-witness": _check_search,
}
assert tuple(_RUNNERS) == tuple(CHECKS)


def _one_line(text: str, limit: int = 400) -> str:
    line = " ".join(str(text).split())
    return line if len(line) <= limit else line[: limit - 1] + "…"


def check_adapter(
    adapter: EnvAdapter,
    *,
    factory: Callable[[], EnvAdapter] | None = None,
    policy: Any = None,
    budget: ContractBudget = QUICK,
    seed: int = 0,
    skip: Sequence[str] = (),
    on_start: Callable[[str], None] | None = None,
    on_result: Callable[[CheckResult], None] | None = None,
) -> ContractReport:
    """Run every check of ``CHECKS`` not in ``skip`` on ``adapter``.

    ``factory`` builds another instance like ``adapter`` (for ``fresh-adapter``; without
    it that check is skipped); ``policy`` is the policy under test (its ``act`` drives the
    runs; without it a stand-in keyed by the observation does). ``on_start`` sees each
    check's name before it runs, ``on_result`` its result (progress). Nothing an adapter
    raises escapes: it fails the check it was raised in."""
    unknown = sorted(set(skip) - set(CHECKS))
    if unknown:
        raise ValueError(f"unknown check {unknown[0]!r}; choose from {', '.join(CHECKS)}")
    started = time.perf_counter()
    act = policy.act if policy is not None else observation_keyed_policy(adapter.action_space)
    results: list[CheckResult] = []
    with _horizon(adapter, budget.horizon) as horizon:
        ctx = _Context(adapter, factory, policy, act, budget, seed, horizon)
        for name, runner in _RUNNERS.items():
            if on_start is not None:
                on_start(name)
            if name in skip:
                result = CheckResult(name, "skip", "skipped on request")
                if name == "random-init":
                    result = _build_quietly(ctx, result)
            else:
                result = _run_one(ctx, name, runner)
            results.append(result)
            if on_result is not None:
                on_result(result)
    return ContractReport(results, budget.name, seed, time.perf_counter() - started)


def _build_quietly(ctx: _Context, skipped: CheckResult) -> CheckResult:
    """With ``random-init`` skipped the other checks still need their test states."""
    try:
        _build_states(ctx)
    except Exception as err:
        why = f"building the test states raised {type(err).__name__}: {err}"
        return CheckResult(skipped.name, "fail", _one_line(why))
    return skipped


def _run_one(ctx: _Context, name: str, runner: Callable[[_Context], str]) -> CheckResult:
    began = time.perf_counter()
    status: Status
    try:
        with deadline(ctx.budget.check_seconds):
            reason = runner(ctx)
        status = "pass"
    except _Fail as verdict:
        status, reason = "fail", str(verdict)
    except _Skip as why:
        status, reason = "skip", str(why)
    except EnvTimeout:
        status, reason = "fail", f"did not finish within {ctx.budget.check_seconds:g} s"
    except Exception as err:  # whatever the adapter (or the policy) raises fails the check
        status, reason = "fail", f"raised {type(err).__name__}: {err}"
    return CheckResult(name, status, _one_line(reason), time.perf_counter() - began)


__all__ = [
    "CHECKS",
    "DEFAULT",
    "QUICK",
    "CheckResult",
    "ContractBudget",
    "ContractReport",
    "ObservationKeyedPolicy",
    "Trace",
    "check_adapter",
    "observation_keyed_policy",
    "set_horizon",
    "trace",
]
