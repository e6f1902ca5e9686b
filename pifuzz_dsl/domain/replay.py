"""A base for gymnasium envs restored by replay: the state is a recipe, not a copy.

Many simulators cannot be copied (Box2D worlds: ``copy.deepcopy`` returns an empty env)
or can only be set approximately. Replaying ``reset(seed=..., options=...)`` and the
action prefix is bit-identical in any process and cheap for short prefixes, so a state
here is a `Recipe`: the reset seed, a *layout* edit (JSON; ``None``: the layout ``reset``
draws), the action prefix, and the points in the prefix where the engine re-seeded the
env. `ReplayAdapter` is a `NarrowAdapter` that owns everything about recipes that does
not depend on the domain:

* **restore**: ``set_state`` replays the recipe (``configure`` before the reset, the reset
  options, ``after_reset`` edits, then the prefix with its re-seed points);
* **keyed randomness**: ``set_seed(r)`` replaces the env's ``np_random`` (and each
  generator named in ``extra_generators``) for the steps that follow, and the recipe
  records the point, so a snapshot replays the same draws;
* **edits**: ``apply_diff`` turns a validated `ViewDiff` into a new layout
  (``layout_from_diff``), replays the candidate once and rejects it when the replayed
  prefix differs from the original's (``trace`` after every step, plus one probe step
  past the prefix where ``probe_action`` is set and ``probe_needed`` says so) or when
  the env did not realise the requested view (``check_realised_view``);
* **parked simulators**: a checked candidate's env is kept where its check left it, and
  the candidate's rollout (which comes next in an oracle) starts from it instead of
  replaying the prefix again;
* **batched rollouts** (``rollout_batch``): worker adapters step side by side with one
  policy call per step for all live runs; ``rollout_batch_until`` leaves out the runs an
  oracle no longer needs (early stopping) and keeps the batch full meanwhile;
* **quiet replays** (``quiet_replay``): a domain whose env can step its physics alone
  replays every prefix step but the last that way (no observation, reward or sensors);
* JSON recipes, caching of views and observations, rendering through
  ``render_mode="rgb_array"``, closing.

A domain supplies ``make_env``, ``snapshot`` (the schema view of the env), ``outcome``,
and whichever of ``configure`` / ``reset_options`` / ``after_reset`` its layout needs;
`pifuzz_dsl.domain.gym_adapter` supplies them for a plain ``gym.make`` env.
"""

from __future__ import annotations

import json
import math
from abc import abstractmethod
from collections.abc import Hashable
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from pifuzz_dsl.domain.diff import ViewDiff
from pifuzz_dsl.domain.protocol import NarrowAdapter
from pifuzz_dsl.domain.validation import Step, format_path, is_bookkeeping
from pifuzz_dsl.engine.adapter import (
    ActFn,
    CandidateRejected,
    Outcome,
    Run,
    StepResult,
    View,
)
from pifuzz_dsl.engine.rollout import RunStop, to_jsonable_action
from pifuzz_dsl.schema import FieldType, FloatType, ListType, RecordType, SetType

BATCH_WORKERS = 64
"""Simulators stepped side by side in ``rollout_batch`` (larger batches go in chunks)."""
TRACE_CACHE = 8
"""States whose prefix trace ``apply_diff`` keeps for comparisons (an oracle checks
hundreds of candidates of one state)."""
PARKED_LIMIT = 2 * BATCH_WORKERS
"""Checked candidates whose simulator is kept where the check left it."""
SPARE_LIMIT = PARKED_LIMIT
"""Idle simulators kept per env key (a layout given by constructor arguments has one key
per layout; more idle ones are closed): as many as can be parked, since a batch of parked
candidates' rollouts frees that many at once and the next checks take them again (with 8,
LunarLander built a new env for about every other checked candidate)."""


def canonical_json(value: Any) -> str:
    """One text per JSON value (sorted keys, no spaces): a layout's identity in a recipe."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


@dataclass(frozen=True)
class Recipe:
    """A replay recipe. Equality and hashing use the recipe only, not the caches."""

    reset_seed: int
    edit: str | None = None
    """The layout edit as canonical JSON (`canonical_json`); ``None``: as ``reset`` draws it."""
    actions: tuple[Any, ...] = ()
    """The prefix as the simulator received it (ints, or tuples of floats)."""
    reseeds: tuple[tuple[int, int], ...] = ()
    """``(i, r)``: the env was re-seeded with ``r`` before ``actions[i]``."""
    _obs: np.ndarray | None = field(default=None, compare=False, repr=False)
    _view: View | None = field(default=None, compare=False, repr=False)

    @cached_property
    def layout(self) -> dict[str, Any] | None:
        """The layout edit as a dict (parsed once)."""
        return None if self.edit is None else json.loads(self.edit)


class RecipeJSON(BaseModel):
    """The campaign-store form of a `Recipe` (validated at the boundary)."""

    model_config = ConfigDict(extra="forbid")
    reset_seed: int = Field(ge=0)
    edit: dict[str, Any] | None = None
    actions: list[Any] = Field(default_factory=list)
    reseeds: list[tuple[int, int]] = Field(default_factory=list)


_QUIET = (None, 0.0, False, False)
"""The outputs ``_record`` gets for a physics-only replayed step (``quiet_replay``)."""


class _Diverged(Exception):
    def __init__(self, step: int) -> None:
        super().__init__(step)
        self.step = step


def _unwrapped(env: Any) -> Any:
    return getattr(env, "unwrapped", env)


def writable_part(view: Any, t: FieldType, ro: bool = False) -> Any:
    """``view`` without its read-only leaves and bookkeeping keys (``None`` for a read-only
    value): what an edit may set, and so what a layout holds."""
    ro = ro or t.readonly
    if ro:
        return None
    if isinstance(t, RecordType):
        return {k: writable_part(view[k], sub) for k, sub in t.fields.items()
                if not _all_readonly(sub)}
    if isinstance(t, ListType):
        return [writable_part(e, t.element) for e in view]
    if isinstance(t, SetType):
        return [writable_part(e, t.element) for e in view]
    return view


def _all_readonly(t: FieldType) -> bool:
    if t.readonly:
        return True
    if isinstance(t, RecordType):
        return bool(t.fields) and all(_all_readonly(f) for f in t.fields.values())
    if isinstance(t, (ListType, SetType)):
        return _all_readonly(t.element)
    return False


def _mismatch(asked: Any, got: Any, t: FieldType, steps: tuple[Step, ...], tol: float
              ) -> str | None:
    """Where the realised view ``got`` differs from the requested ``asked`` (both writable
    parts), as ``path: asked x, the env has y``; sets compare as multisets."""
    if asked is None:
        return None
    if isinstance(t, RecordType):
        for k, sub in t.fields.items():
            if k in asked:
                why = _mismatch(asked[k], got.get(k), sub, (*steps, k), tol)
                if why:
                    return why
        return None
    if isinstance(t, ListType):
        for i, (a, g) in enumerate(zip(asked, got, strict=True)):
            why = _mismatch(a, g, t.element, (*steps, i), tol)
            if why:
                return why
        return None
    if isinstance(t, SetType):
        a_keys = sorted(canonical_json(_strip(e)) for e in asked)
        g_keys = sorted(canonical_json(_strip(e)) for e in got)
        if a_keys != g_keys:
            return (f"{format_path(steps)}: the view asked for {len(asked)} element(s) "
                    f"{a_keys}, the env has {len(got)}: {g_keys}")
        return None
    if isinstance(t, FloatType) and isinstance(asked, (int, float)) and isinstance(got, float):
        if math.isclose(asked, got, rel_tol=tol, abs_tol=tol):
            return None
    elif asked == got and type(asked) is type(got):
        return None
    return f"{format_path(steps)}: the view asked for {asked!r}, the env has {got!r}"


def _strip(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _strip(v) for k, v in value.items() if not is_bookkeeping(k)}
    if isinstance(value, list):
        return [_strip(v) for v in value]
    return value


class ReplayAdapter(NarrowAdapter):
    """`NarrowAdapter` for a gymnasium env restored by replaying a `Recipe` (module doc).

    Subclasses with their own ``__init__`` arguments pass them on as keywords
    (``super().__init__(**kwargs)``): batched rollouts build worker adapters with them."""

    state_class: ClassVar[type[Recipe]] = Recipe
    probe_action: ClassVar[Any] = None
    """The action of one probe step past a checked prefix (an edit that would act on the
    very next step is rejected too); ``None``: no probe step."""
    extra_generators: ClassVar[tuple[str, ...]] = ()
    """Attributes of the (unwrapped) env holding further ``np.random.Generator``s that
    ``set_seed`` replaces, each keyed by the seed and its position in this tuple."""
    batch_policy_calls: ClassVar[bool] = True
    """Whether ``rollout_batch`` asks the policy for all live runs in one call. A torch
    network's output for one observation can differ by ~1e-7 with the batch's size; a
    domain whose dynamics amplify that sets this to False, so that batched runs equal
    one-at-a-time runs."""
    check_realised_view: ClassVar[bool] = True
    """Reject an edit whose replayed state does not show the requested writable values."""
    realise_tolerance: ClassVar[float] = 1e-9
    """Relative and absolute tolerance of that check for float variables."""
    name: ClassVar[str] = ""
    """The domain's name in messages (default: the class name)."""
    start_is_editable: ClassVar[bool] = True
    """May an edit of a state without a prefix change what ``reset`` leaves (a start
    position)? False: the start is a result too (Box2D: the bodies after ``reset``'s own
    first world step), so step 0 is compared for every candidate."""

    quiet_replay: ClassVar[bool] = False
    """The (unwrapped) env has ``replay_physics(action)``, a step of its simulation alone
    (no observation, reward or flags), and ``trace`` reads the env, not a step's outputs:
    every replayed prefix step but the last is then such a step (the last is a full one,
    so the observation, and any state the env keeps for its next reward, are as after a
    full replay)."""

    keep_checked_simulators: bool = True
    """Roll a checked candidate out from the simulator its check left (see ``PARKED_LIMIT``)."""

    def __init__(self, **options: Any) -> None:
        self._options = dict(options)
        self._spares: dict[str, list[Any]] = {}
        self._traces: dict[Any, tuple[list[Hashable], Any]] = {}
        self._parked: dict[Any, tuple[str, Any, np.ndarray]] = {}
        self._render_envs: dict[str, Any] = {}
        self._workers: list[ReplayAdapter] = []
        self._env_key = self.env_key(None)
        self._env: Any = self.make_env(None, None)
        if getattr(type(self), "observation_space", None) is None:
            self.observation_space = self._env.observation_space
        if getattr(type(self), "action_space", None) is None:
            self.action_space = self._env.action_space
        self._base: Recipe | None = None
        self._actions: list[Any] = []
        self._reseeds: list[tuple[int, int]] = []
        self._obs: np.ndarray | None = None

    # -- what a domain supplies -------------------------------------------------------
    @abstractmethod
    def make_env(self, layout: dict[str, Any] | None, render_mode: str | None) -> Any:
        """A new simulator for recipes with ``layout`` (see ``env_key``)."""

    def env_key(self, layout: dict[str, Any] | None) -> str:
        """Recipes whose layouts have one key can share a simulator (default: all can;
        a layout given by constructor arguments keys by those arguments)."""
        return ""

    def configure(self, env: Any, layout: dict[str, Any] | None) -> None:
        """Prepare ``env`` for ``layout`` before its reset (e.g. terrain overrides)."""

    def reset_options(self, layout: dict[str, Any]) -> dict[str, Any] | None:
        """The ``options`` of the replay's ``reset`` for an edited ``layout`` (an unedited
        recipe resets with none)."""
        return None

    def after_reset(self, env: Any, layout: dict[str, Any] | None) -> np.ndarray | None:
        """Edit ``env`` right after its reset; return the new observation if it changed."""
        return None

    @abstractmethod
    def snapshot(self, env: Any) -> View:
        """The schema view of the state ``env`` is in (plain Python values)."""

    @abstractmethod
    def outcome(self, env: Any, obs: np.ndarray, reward: float, terminated: bool,
                truncated: bool) -> Outcome | None:
        """How a step ended the episode, ``None`` while it goes on."""

    def observation(self, env: Any, obs: Any) -> np.ndarray:
        """The policy's observation of ``env`` whose own observation is ``obs`` (default:
        ``obs``; e.g. add the map a policy must see). A domain that changes it declares
        ``observation_space`` as a class attribute."""
        return obs

    def trace(self, env: Any, obs: np.ndarray, reward: float, terminated: bool,
              truncated: bool) -> Hashable:
        """What must be equal, step by step, for a candidate's replayed prefix to be the
        original's (default: observation, reward and flags; Box2D: the bodies)."""
        arr = np.asarray(obs)
        return (arr.dtype.str, arr.shape, arr.tobytes(), float(reward), bool(terminated),
                bool(truncated))

    def reference_info(self, env: Any) -> Any:
        """Facts about the original state's env at the end of its prefix that
        ``probe_needed`` reads (e.g. the terrain's pieces)."""
        return None

    def probe_needed(self, env: Any, reference: Any) -> bool:
        """Must a checked candidate (``env`` at the end of its prefix) also match the
        original on a probe step? ``False`` lets its simulator be parked instead."""
        return True

    def layout_from_diff(self, state: Recipe, diff: ViewDiff) -> dict[str, Any] | None:
        """The layout of the candidate ``diff`` describes; default: the writable part of
        the new view. Raise ``CandidateRejected`` for an edit the domain cannot make."""
        return {name: writable_part(diff.new[name], t)
                for name, t in self.schema.variables.items() if not _all_readonly(t)}

    def recipe_layout(self, state: Recipe) -> dict[str, Any] | None:
        """The layout a recipe replays (a recipe class with its own fields overrides)."""
        return state.layout

    def with_layout(self, state: Recipe, layout: dict[str, Any] | None) -> Recipe:
        """``state`` with another layout and everything else kept."""
        edit = None if layout is None else canonical_json(layout)
        return replace(state, edit=edit)

    # -- actions ----------------------------------------------------------------------
    def sim_action(self, action: Any) -> Any:
        """A policy's action as the simulator receives it in ``step``."""
        space = self.action_space
        if isinstance(space, gym.spaces.Discrete):
            if isinstance(action, np.integer):  # what a policy's batch gives, per row
                return int(action)
            return int(np.asarray(action).item())
        return np.asarray(action, dtype=space.dtype).reshape(space.shape)

    def stored_action(self, action: Any) -> Any:
        """A simulator action as the recipe stores it (hashable, JSON)."""
        if isinstance(action, (int, np.integer)):
            return int(action)
        return tuple(np.asarray(action).ravel().tolist())

    def replay_action(self, action: Any) -> Any:
        """A recipe's action as the simulator receives it on replay."""
        if isinstance(action, tuple):
            space = self.action_space
            return np.asarray(action, dtype=space.dtype).reshape(space.shape)
        return action

    # -- simulators ---------------------------------------------------------------------
    def _take(self, key: str, layout: dict[str, Any] | None) -> Any:
        pool = self._spares.get(key)
        return pool.pop() if pool else self.make_env(layout, None)

    def _give(self, key: str, env: Any) -> None:
        pool = self._spares.setdefault(key, [])
        pool.append(env)
        while len(pool) > SPARE_LIMIT:
            pool.pop(0).close()

    def reseed(self, env: Any, seed: int) -> None:
        """Replace ``env``'s randomness by generators keyed by ``seed``."""
        raw = _unwrapped(env)
        raw.np_random = seeding.np_random(int(seed))[0]
        for i, name in enumerate(self.extra_generators):
            setattr(raw, name, np.random.Generator(np.random.PCG64([int(seed), i + 1])))

    def _replay(self, env: Any, state: Recipe, trace: list[Hashable] | None = None,
                reference: list[Hashable] | None = None) -> np.ndarray:
        """Rebuild ``state`` in ``env``; returns the observation. ``trace`` collects
        ``self.trace`` after the reset and every step; ``reference`` raises ``_Diverged``
        at the first step whose trace differs from it."""
        layout = self.recipe_layout(state)
        self.configure(env, layout)
        options = None if layout is None else self.reset_options(layout)
        obs, _ = env.reset(seed=state.reset_seed, options=options)
        edited = self.after_reset(env, layout)
        if edited is not None:
            obs = edited
        # an edit of a state with no prefix may change the start itself: that is the edit,
        # not a change of the past, so step 0 is compared only when a prefix follows it
        self._record(env, 0, (obs, 0.0, False, False), trace,
                     reference if state.actions or not self.start_is_editable else None)
        reseeds = dict(state.reseeds)
        last = len(state.actions) - 1
        physics = _unwrapped(env).replay_physics if self.quiet_replay else None
        for i, action in enumerate(state.actions):
            if i in reseeds:
                self.reseed(env, reseeds[i])
            if physics is not None and i < last:
                physics(self.replay_action(action))
                self._record(env, i + 1, _QUIET, trace, reference)
                continue
            obs, reward, terminated, truncated, _ = env.step(self.replay_action(action))
            self._record(env, i + 1, (obs, reward, terminated, truncated), trace, reference)
        return np.array(self.observation(env, obs))

    def _record(self, env: Any, step: int, result: tuple[Any, Any, Any, Any],
                trace: list[Hashable] | None, reference: list[Hashable] | None) -> None:
        if trace is None and reference is None:
            return
        item = self.trace(env, *result)
        if trace is not None:
            trace.append(item)
        if reference is not None and (step >= len(reference) or item != reference[step]):
            raise _Diverged(step)

    def _cached(self, state: Recipe) -> Recipe:
        """``state`` with its observation and view filled in."""
        if state._obs is not None and state._view is not None:
            return state
        layout = self.recipe_layout(state)
        key = self.env_key(layout)
        env = self._take(key, layout)
        try:
            obs = self._replay(env, state)
            view = self.snapshot(env)
        finally:
            self._give(key, env)
        object.__setattr__(state, "_obs", np.array(obs))
        object.__setattr__(state, "_view", view)
        return state

    # -- the paper's simulator interface --------------------------------------------------
    def random_init(self, rng: np.random.Generator) -> Recipe:
        return self.state_class(reset_seed=int(rng.integers(0, 2**31 - 1)))

    def set_state(self, state: Recipe) -> None:
        parked = self._parked.pop(state, None)
        self._give(self._env_key, self._env)
        if parked is None:
            layout = self.recipe_layout(state)
            self._env_key = self.env_key(layout)
            self._env = self._take(self._env_key, layout)
            self._obs = np.array(self._replay(self._env, state))
        else:
            self._env_key, self._env, obs = parked
            self._obs = np.array(obs)
        self._base = state
        self._actions = []
        self._reseeds = []

    def set_seed(self, seed: int) -> None:
        base = self._require_state()
        self.reseed(self._env, int(seed))
        index = len(base.actions) + len(self._actions)
        self._reseeds = [(i, r) for i, r in self._reseeds if i != index]
        self._reseeds.append((index, int(seed)))

    def step(self, action: Any) -> StepResult:
        reward, outcome = self._advance(action)
        return StepResult(np.array(self._obs), reward, outcome)

    def _advance(self, action: Any) -> tuple[float, Outcome | None]:
        """``step`` without the copy of the observation it hands out: the batched rollouts
        read their workers' observations themselves (one stack per step)."""
        self._require_state()
        a = self.sim_action(action)
        raw, reward, terminated, truncated, _ = self._env.step(a)
        self._actions.append(self.stored_action(a))
        self._obs = np.array(self.observation(self._env, raw))
        reward = float(reward)
        return reward, self.outcome(self._env, raw, reward, bool(terminated), bool(truncated))

    def get_state(self) -> Recipe:
        base = self._require_state()
        actions = base.actions + tuple(self._actions)
        own = {i for i, _ in self._reseeds}
        reseeds = [(i, r) for i, r in base.reseeds if i not in own] + self._reseeds
        reseeds = [(i, r) for i, r in reseeds if i < len(actions)]
        state = replace(base, actions=actions, reseeds=tuple(sorted(reseeds)))
        object.__setattr__(state, "_obs", np.array(self._obs))
        object.__setattr__(state, "_view", self.snapshot(self._env))
        return state

    def observe(self) -> np.ndarray:
        self._require_state()
        return np.array(self._obs)

    def _require_state(self) -> Recipe:
        if self._base is None:
            raise RuntimeError(f"{self._name()}: call set_state before stepping")
        return self._base

    def _name(self) -> str:
        return self.name or type(self).__name__

    # -- views and edits ---------------------------------------------------------------
    def read_view(self, state: Recipe) -> View:
        view = self._cached(state)._view
        assert view is not None
        return view

    def apply_diff(self, state: Recipe, diff: ViewDiff) -> Recipe:
        candidate = self.with_layout(state, self.layout_from_diff(state, diff))
        if candidate == state:
            return state
        self._check_and_cache(state, candidate, diff.new)
        return candidate

    def _reference(self, state: Recipe) -> tuple[list[Hashable], Any]:
        """The trace of ``state``'s prefix (plus a probe step when there is one) and its
        ``reference_info``, memoised for the few most recent states."""
        reference = self._traces.pop(state, None)
        if reference is None:
            layout = self.recipe_layout(state)
            key = self.env_key(layout)
            env = self._take(key, layout)
            try:
                trace: list[Hashable] = []
                obs = self._replay(env, state, trace=trace)
                if state._obs is None or state._view is None:
                    object.__setattr__(state, "_obs", np.array(obs))
                    object.__setattr__(state, "_view", self.snapshot(env))
                info = self.reference_info(env)
                if self.probe_action is not None:
                    result = env.step(self.replay_action(self.probe_action))
                    trace.append(self.trace(env, *result[:4]))
            finally:
                self._give(key, env)
            reference = (trace, info)
        self._traces[state] = reference
        while len(self._traces) > TRACE_CACHE:
            self._traces.pop(next(iter(self._traces)))
        return reference

    def _check_and_cache(self, state: Recipe, candidate: Recipe, requested: View) -> None:
        """Replay ``candidate`` once against ``state``'s trace, check it shows the requested
        view, then park its simulator or compare one probe step; fill its caches."""
        trace, info = self._reference(state)
        layout = self.recipe_layout(candidate)
        key = self.env_key(layout)
        env = self._take(key, layout)
        parked = False
        prefix = len(state.actions)
        try:
            obs = self._replay(env, candidate, reference=trace)
            view = self.snapshot(env)
            if self.check_realised_view:
                self.check_realised(requested, view)
            probe = self.probe_action is not None and (
                not self.keep_checked_simulators or not candidate.actions
                or self.probe_needed(env, info)
            )
            if probe:
                result = env.step(self.replay_action(self.probe_action))
                self._record(env, len(trace) - 1, tuple(result[:4]), None, trace)
            elif self.keep_checked_simulators and candidate.actions:
                self._park(candidate, key, env, obs)
                parked = True
        except _Diverged as err:
            raise CandidateRejected(self.diverged_reason(err.step, prefix)) from None
        finally:
            if not parked:
                self._give(key, env)
        object.__setattr__(candidate, "_obs", np.array(obs))
        object.__setattr__(candidate, "_view", view)

    def diverged_reason(self, step: int, prefix: int) -> str:
        """The rejection reason of a candidate whose replay differs from the original's
        first at ``step`` (0: right after ``reset``; ``prefix + 1``: the probe step). A
        domain may say it in its own words (the lander touched the changed terrain)."""
        where = (f"step {step} of the {prefix}-step prefix" if step <= prefix
                 else "the probe step past the prefix")
        return ("the edit changes the replayed episode: the run differs from the original's "
                f"at {where}")

    def check_realised(self, requested: View, view: View) -> None:
        """Raise ``CandidateRejected`` unless the replayed candidate's ``view`` shows the
        writable values ``requested`` (floats within ``realise_tolerance``, sets as
        multisets). A domain that derives some values from others (a pad height from the
        terrain) overrides this with its own rule."""
        for name, t in self.schema.variables.items():
            if _all_readonly(t):
                continue
            asked = writable_part(requested[name], t)
            got = writable_part(view[name], t)
            why = _mismatch(asked, got, t, (name,), self.realise_tolerance)
            if why:
                raise CandidateRejected(f"the env does not realise the edit: {why}")

    def _park(self, candidate: Recipe, key: str, env: Any, obs: np.ndarray) -> None:
        old = self._parked.pop(candidate, None)
        if old is not None:
            self._give(old[0], old[1])
        self._parked[candidate] = (key, env, np.array(obs))
        while len(self._parked) > PARKED_LIMIT:
            k, e, _ = self._parked.pop(next(iter(self._parked)))
            self._give(k, e)

    # -- batched rollouts ---------------------------------------------------------------
    def rollout_batch(self, states: list[Recipe], seeds: list[int], act: ActFn) -> list[Run]:
        """Runs of many (state, seed) pairs with one ``act`` call per step for all live
        runs. Each run steps its own worker adapter through the same ``set_state`` /
        ``set_seed`` / ``step`` code as the one-at-a-time path, so the runs are the same
        (given a policy whose output for an observation does not depend on the batch)."""
        if len(states) != len(seeds):
            raise ValueError(f"{len(states)} states but {len(seeds)} seeds")
        runs: list[Run] = []
        for start in range(0, len(states), BATCH_WORKERS):
            chunk = list(zip(states[start : start + BATCH_WORKERS], seeds[start:], strict=False))
            runs += self._rollout_chunk(chunk, act)
        return runs

    def _rollout_chunk(self, pairs: list[tuple[Recipe, int]], act: ActFn) -> list[Run]:
        while len(self._workers) < len(pairs):
            self._workers.append(type(self)(**self._options))
        workers = self._workers[: len(pairs)]
        runs = [Run(outcome=Outcome.TRUNCATED, steps=0) for _ in pairs]
        discount = [1.0] * len(pairs)
        for worker, (state, seed) in zip(workers, pairs, strict=True):
            parked = self._parked.pop(state, None)
            if parked is not None:
                worker._parked[state] = parked  # its set_state starts from it
            worker.set_state(state)
            worker.set_seed(seed)
            # the simulator a parked candidate's worker set aside comes back here, where
            # the next checks need one (else every checked candidate builds a new env)
            for key, pool in worker._spares.items():
                while pool:
                    self._give(key, pool.pop())
        live = list(range(len(pairs)))
        for step in range(self.max_steps):
            if not live:
                break
            if self.batch_policy_calls:
                actions = act(np.stack([workers[i].observe() for i in live]))
            else:
                actions = [act(workers[i].observe()[None])[0] for i in live]
            still = []
            for i, action in zip(live, actions, strict=True):
                result = workers[i].step(action)
                run = runs[i]
                run.actions.append(to_jsonable_action(action))
                run.steps = step + 1
                run.discounted_return += discount[i] * result.reward
                discount[i] *= self.gamma
                if result.outcome is not None:
                    run.outcome = result.outcome
                else:
                    still.append(i)
            live = still
        return runs

    def rollout_batch_until(self, states: list[Recipe], seeds: list[int], act: ActFn,
                            stop: RunStop) -> list[Run | None]:
        """``rollout_batch`` that leaves out the runs ``stop`` no longer wants (``None``).

        Up to ``BATCH_WORKERS`` runs step side by side; a worker whose run ends, or is no
        longer wanted, takes the next wanted pair at once, so the batch stays full while
        the oracle drops candidates it has decided. Each run is still one worker's
        ``set_state`` / ``set_seed`` / ``step`` from the pair's start, so it is the run
        ``rollout_batch`` gives."""
        if len(states) != len(seeds):
            raise ValueError(f"{len(states)} states but {len(seeds)} seeds")
        while len(self._workers) < min(len(states), BATCH_WORKERS):
            self._workers.append(type(self)(**self._options))
        out: list[Run | None] = [None] * len(states)
        if self.max_steps < 1:  # nothing to step: every wanted run is an empty truncation
            for i in range(len(states)):
                if stop.wanted(i):
                    out[i] = Run(outcome=Outcome.TRUNCATED, steps=0)
                    stop.finished(i, out[i])  # type: ignore[arg-type]
            return out
        free = list(reversed(self._workers[: min(len(states), BATCH_WORKERS)]))
        cls = type(self)
        direct = cls.observe is ReplayAdapter.observe and cls.step is ReplayAdapter.step
        # a live run: its pair's index, its worker, the run so far, its discount
        live: list[tuple[int, ReplayAdapter, Run, list[float]]] = []
        pending = iter(range(len(states)))
        exhausted = False
        while True:
            while free and not exhausted:
                i = next(pending, None)
                if i is None:
                    exhausted = True
                    break
                if not stop.wanted(i):
                    continue
                worker = free.pop()
                self._start_worker(worker, states[i], seeds[i])
                live.append((i, worker, Run(outcome=Outcome.TRUNCATED, steps=0), [1.0]))
            if not live:
                return out
            # the workers' observations are read in place (the stack, or a copy, is what
            # the policy gets);
            # a worker steps through ``_advance``, ``step`` without its observation copy --
            # unless its class overrides ``observe`` or ``step`` (a user adapter may: then
            # those are what a run is, and the batch calls them)
            if direct:
                observations = [w._obs for _, w, _, _ in live]
            else:
                observations = [w.observe() for _, w, _, _ in live]
            if self.batch_policy_calls:
                actions = act(np.stack(observations))
            else:
                actions = [act(np.array(o)[None])[0] for o in observations]
            still = []
            for (i, worker, run, discount), action in zip(live, actions, strict=True):
                if direct:
                    reward, outcome = worker._advance(action)
                else:
                    result = worker.step(action)
                    reward, outcome = result.reward, result.outcome
                run.actions.append(to_jsonable_action(action))
                run.steps += 1
                run.discounted_return += discount[0] * reward
                discount[0] *= self.gamma
                if outcome is not None or run.steps >= self.max_steps:
                    if outcome is not None:
                        run.outcome = outcome
                    out[i] = run
                    stop.finished(i, run)
                    free.append(worker)
                else:
                    still.append((i, worker, run, discount))
            live = []
            for item in still:
                if stop.wanted(item[0]):
                    live.append(item)
                else:
                    free.append(item[1])

    def _start_worker(self, worker: ReplayAdapter, state: Recipe, seed: int) -> None:
        """Put ``worker`` at ``state`` under ``seed`` (from a parked simulator if there is
        one), and take back the simulators it set aside."""
        parked = self._parked.pop(state, None)
        if parked is not None:
            worker._parked[state] = parked  # its set_state starts from it
        worker.set_state(state)
        worker.set_seed(seed)
        for key, pool in worker._spares.items():
            while pool:
                self._give(key, pool.pop())

    # -- the campaign store --------------------------------------------------------------
    def state_to_json(self, state: Recipe) -> dict[str, Any]:
        return RecipeJSON(
            reset_seed=state.reset_seed,
            edit=self.recipe_layout(state),
            actions=[list(a) if isinstance(a, tuple) else a for a in state.actions],
            reseeds=[tuple(p) for p in state.reseeds],
        ).model_dump()

    def state_from_json(self, data: Any) -> Recipe:
        try:
            parsed = RecipeJSON.model_validate(data)
        except ValidationError as err:
            raise ValueError(f"not a {self._name()} state: {err}") from None
        actions = tuple(self._action_from_json(a, i) for i, a in enumerate(parsed.actions))
        state = self.state_class(
            reset_seed=parsed.reset_seed,
            actions=actions,
            reseeds=tuple((int(i), int(r)) for i, r in parsed.reseeds),
        )
        try:
            return self.with_layout(state, parsed.edit)
        except ValueError as err:  # a NaN or an infinity in the edit
            raise ValueError(f"not a {self._name()} state: edit: {err}") from None

    def _action_from_json(self, action: Any, i: int) -> Any:
        space = self.action_space
        if isinstance(space, gym.spaces.Discrete):
            if isinstance(action, bool) or not isinstance(action, int) \
                    or not space.start <= action < space.start + space.n:
                raise ValueError(f"not a {self._name()} state: actions[{i}] = {action!r} is "
                                 f"not an action of {space}")
            return action
        size = int(np.prod(space.shape)) if space.shape else 1
        if not isinstance(action, list) or len(action) != size or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
            for x in action
        ):
            raise ValueError(f"not a {self._name()} state: actions[{i}] is not {size} numbers")
        return tuple(float(x) for x in action)

    # -- rendering and closing ---------------------------------------------------------
    def render(self, state: Recipe) -> np.ndarray:
        layout = self.recipe_layout(state)
        key = self.env_key(layout)
        env = self._render_envs.get(key)
        if env is None:
            while len(self._render_envs) >= 2:
                self._render_envs.pop(next(iter(self._render_envs))).close()
            env = self._render_envs[key] = self.make_env(layout, "rgb_array")
        self._replay(env, state)
        return np.asarray(env.render(), dtype=np.uint8)

    def close(self) -> None:
        envs = [self._env, *self._render_envs.values(), *(e for _, e, _ in self._parked.values())]
        envs += [e for pool in self._spares.values() for e in pool]
        for env in envs:
            env.close()
        self._parked.clear()
        self._spares.clear()
        self._render_envs.clear()
        for worker in self._workers:
            worker.close()
        self._workers.clear()


__all__ = [
    "BATCH_WORKERS",
    "PARKED_LIMIT",
    "Recipe",
    "RecipeJSON",
    "ReplayAdapter",
    "canonical_json",
    "writable_part",
]
