"""What the Box2D adapters (LunarLander, BipedalWalker) share: exact restore by replay.

Box2D worlds cannot be copied: ``copy.deepcopy`` and pickle silently return an empty,
never-reset env. Setting body positions and velocities by hand is only approximate
(about 1e-5 on LunarLander) and diverges on BipedalWalker (contacts, joints). Replaying
``reset(seed)`` and the action prefix is bit-identical in any process and cheap (a few
milliseconds for 200 steps; DESIGN.md §6). So a state here is a *recipe*: the reset seed,
the terrain (``None``: as drawn by ``reset``), the action prefix, and the points in the
prefix where the engine re-seeded the environment; ``set_state`` replays it.

``ReplayAdapter`` holds everything about such recipes that does not depend on the domain:
replaying, caching a state's observation and view, the live run (``set_state`` /
``set_seed`` / ``step`` / ``get_state``), checking a terrain edit by comparing body traces
with the original prefix, batched rollouts with worker adapters, JSON round-trips and
closing. A domain adapter names its replay env and recipe classes and supplies the rest:
how a recipe configures the env's terrain, actions and outcomes, the schema view and the
checks a terrain edit must pass.
"""

from __future__ import annotations

import copy
import math
from abc import abstractmethod
from collections import Counter
from dataclasses import replace
from typing import Any, ClassVar

import Box2D
import numpy as np
from gymnasium.utils import seeding
from pydantic import BaseModel, ValidationError

from pifuzz_dsl.engine.adapter import (
    ActFn,
    CandidateRejected,
    EnvAdapter,
    Outcome,
    Run,
    StepResult,
    View,
)
from pifuzz_dsl.engine.rollout import to_jsonable_action

BATCH_WORKERS = 64
"""Simulators stepped side by side in ``rollout_batch`` (larger batches go in chunks)."""
TRACE_CACHE = 8
"""States whose prefix trace ``from_view`` keeps for comparisons."""
PARKED_LIMIT = 2 * BATCH_WORKERS
"""Checked candidates whose simulator is kept where the check left it, ready to roll out:
an oracle rolls a candidate out right after checking it, and without this every
candidate's prefix would be replayed twice (1.16× on LunarLander's MMSeedBugBasic,
``bench/bench_replay_once.py``)."""
CONTACT_SKIN = 0.25
"""World units beyond Box2D's per-step motion bounds within which a changed terrain piece
counts as near: both fat AABB margins (2 × 0.1), the polygon skin (0.01) and slack."""


def _boxes(body: Any) -> list[tuple[float, float, float, float]]:
    boxes = []
    for fixture in body.fixtures:
        for child in range(fixture.shape.childCount):
            aabb = fixture.GetAABB(child)
            boxes.append(
                (aabb.lowerBound.x, aabb.lowerBound.y, aabb.upperBound.x, aabb.upperBound.y)
            )
    return boxes


def _static_boxes(env: Any) -> Counter[tuple[float, float, float, float]]:
    """The terrain's pieces as bounding boxes (a multiset): what a terrain edit changes."""
    return Counter(
        box for body in env.world.bodies if body.type == Box2D.b2_staticBody
        for box in _boxes(body)
    )


def _may_touch_changed_terrain(env: Any, reference: Counter[Any]) -> bool:
    """Could the agent's bodies reach a terrain piece that differs from ``reference``
    within one world step? Box2D moves a body at most ``b2_maxTranslation`` and turns it
    at most ``b2_maxRotation`` per step, so a fixture's box grown by that motion (plus
    the contact margins) bounds everything it can touch. ``False`` proves the probe step
    past the prefix would match the original's; ``True`` only means it has to be run."""
    changed = list((_static_boxes(env) - reference).elements())
    if not changed:
        return False
    for body in env.agent_bodies():
        px, py = body.position
        for lx, ly, ux, uy in _boxes(body):
            radius = math.hypot(max(abs(lx - px), abs(ux - px)), max(abs(ly - py), abs(uy - py)))
            reach = Box2D.b2_maxTranslation + Box2D.b2_maxRotation * radius + CONTACT_SKIN
            lx, ly, ux, uy = lx - reach, ly - reach, ux + reach, uy + reach
            for clx, cly, cux, cuy in changed:
                if clx <= ux and lx <= cux and cly <= uy and ly <= cuy:
                    return True
    return False


class _Diverged(Exception):
    def __init__(self, step: int) -> None:
        super().__init__(step)
        self.step = step


def _record(env: Any, step: int, trace: list[Any] | None, reference: list[Any] | None) -> None:
    """Append the bodies' state to ``trace`` and/or compare it with ``reference``."""
    if trace is None and reference is None:
        return
    bodies = env.body_trace()
    if trace is not None:
        trace.append(bodies)
    if reference is not None and (step >= len(reference) or bodies != reference[step]):
        raise _Diverged(step)


class ReplayAdapter(EnvAdapter):
    """``EnvAdapter`` for a gymnasium Box2D env restored by replaying a recipe.

    A recipe (``state_class``) is a frozen dataclass with ``reset_seed``, ``terrain``,
    ``actions``, ``reseeds`` and the uncompared caches ``_obs`` and ``_view``. The replay
    env (``env_class``) is a gymnasium env with a ``body_trace()`` of everything physical
    about the agent's bodies, for exact trajectory checks, and ``agent_bodies()``, the
    Box2D bodies that trace covers."""

    env_class: ClassVar[type]
    """The replay env; built with no arguments, or ``render_mode="rgb_array"``."""
    state_class: ClassVar[type]
    """The recipe dataclass."""
    json_model: ClassVar[type[BaseModel]]
    """The campaign-store form of a recipe (validated at the boundary)."""
    env_name: ClassVar[str]
    """The domain's name in messages (``"LunarLander"``)."""
    body: ClassVar[str]
    """The view key of the agent's read-only body state, also its name in messages."""
    terrain_points: ClassVar[int]
    """How many points the terrain has, in a view and in a recipe."""
    probe_action: ClassVar[Any]
    """The action of the probe step past a prefix (no-op / zero torque)."""
    batch_policy_calls: ClassVar[bool] = True
    """Whether ``rollout_batch`` asks the policy for all live runs in one call. A torch
    network's output for one observation can differ by ~1e-7 with the batch's size; a
    domain whose dynamics amplify that (continuous actions into contacts) sets this to
    False, so that batched runs equal one-at-a-time runs and every bug replays."""

    keep_checked_simulators: bool = True
    """Roll a checked candidate out from the simulator its check left (see
    ``PARKED_LIMIT``); ``bench/bench_replay_once.py`` turns it off to time the difference."""

    def __init__(self) -> None:
        self._env = self.env_class()
        self._scratch_env: Any = None
        self._traces: dict[Any, tuple[list[Any], Counter[Any]]] = {}
        self._parked: dict[Any, tuple[Any, np.ndarray]] = {}
        """Checked candidate → (its simulator at the end of its prefix, observation)."""
        self._spare_envs: list[Any] = []
        self._workers: list[ReplayAdapter] = []
        self._render_env: Any = None
        self.observation_space = self._env.observation_space
        self.action_space = self._env.action_space
        self._base: Any = None
        self._actions: list[Any] = []
        self._reseeds: list[tuple[int, int]] = []
        self._obs: np.ndarray | None = None

    @property
    def _scratch(self) -> Any:
        """A second simulator for replays that must not disturb the live run."""
        if self._scratch_env is None:
            self._scratch_env = self.env_class()
        return self._scratch_env

    # -- what each domain supplies ----------------------------------------------------
    @staticmethod
    @abstractmethod
    def _configure(env: Any, state: Any) -> None:
        """Set ``env``'s terrain overrides from ``state`` before its reset."""

    @staticmethod
    def _replay_action(action: Any) -> Any:
        """A recipe's action as the simulator receives it on replay."""
        return action

    @staticmethod
    @abstractmethod
    def _sim_action(action: Any) -> Any:
        """A policy's action as the simulator receives it in ``step``."""

    @staticmethod
    def _stored_action(action: Any) -> Any:
        """A simulator action as the recipe stores it."""
        return action

    @staticmethod
    @abstractmethod
    def _outcome(env: Any, obs: np.ndarray) -> Outcome | None:
        """The outcome after a step, ``None`` while the episode goes on."""

    @staticmethod
    @abstractmethod
    def _snapshot(env: Any) -> View:
        """The schema view of the state ``env`` is in."""

    @abstractmethod
    def _terrain_candidate(self, state: Any, view: View, base: View) -> Any:
        """The recipe of ``state`` with ``view``'s terrain (``None``: the terrain is
        unchanged), after the domain's checks of the edit; the body state is already
        checked unchanged and the terrain has ``terrain_points`` points."""

    @staticmethod
    @abstractmethod
    def _json_fields(state: Any) -> dict[str, Any]:
        """The ``json_model`` fields of ``state`` besides seed, terrain and reseeds."""

    @abstractmethod
    def _state_fields(self, parsed: Any) -> dict[str, Any]:
        """The recipe fields of a validated ``json_model`` besides seed, terrain and
        reseeds; raises ``ValueError`` for what the model does not check."""

    # -- replay ---------------------------------------------------------------------
    @classmethod
    def _replay(
        cls,
        env: Any,
        state: Any,
        trace: list[Any] | None = None,
        reference: list[Any] | None = None,
    ) -> np.ndarray:
        """Rebuild ``state`` in ``env``; returns the observation. ``trace`` collects the
        body state after every world step when given; ``reference`` raises ``_Diverged``
        at the first world step whose bodies differ from it."""
        cls._configure(env, state)
        obs, _ = env.reset(seed=state.reset_seed)
        _record(env, 0, trace, reference)
        reseeds = dict(state.reseeds)
        for i, action in enumerate(state.actions):
            if i in reseeds:
                env.np_random = seeding.np_random(reseeds[i])[0]
            obs, _, _, _, _ = env.step(cls._replay_action(action))
            _record(env, i + 1, trace, reference)
        return obs

    def _cached(self, state: Any) -> Any:
        """``state`` with its observation and view filled in (replayed in the scratch env)."""
        if state._obs is not None and state._view is not None:
            return state
        obs = self._replay(self._scratch, state)
        view = self._snapshot(self._scratch)
        object.__setattr__(state, "_obs", obs)
        object.__setattr__(state, "_view", view)
        return state

    # -- the paper's simulator interface ----------------------------------------------
    def random_init(self, rng: np.random.Generator) -> Any:
        return self.state_class(reset_seed=int(rng.integers(0, 2**31 - 1)))

    def set_state(self, state: Any) -> None:
        parked = self._parked.pop(state, None)
        if parked is None:
            self._obs = self._replay(self._env, state)
        else:
            self._spare_envs.append(self._env)
            self._env, obs = parked
            self._obs = np.array(obs)
        self._base = state
        self._actions = []
        self._reseeds = []

    def set_seed(self, seed: int) -> None:
        base = self._require_state()
        self._env.np_random = seeding.np_random(int(seed))[0]
        index = len(base.actions) + len(self._actions)
        self._reseeds = [(i, r) for i, r in self._reseeds if i != index]
        self._reseeds.append((index, int(seed)))

    def step(self, action: Any) -> StepResult:
        self._require_state()
        a = self._sim_action(action)
        obs, reward, _, _, _ = self._env.step(a)
        self._actions.append(self._stored_action(a))
        self._obs = obs
        return StepResult(obs, float(reward), self._outcome(self._env, obs))

    def get_state(self) -> Any:
        base = self._require_state()
        actions = base.actions + tuple(self._actions)
        own = {i for i, _ in self._reseeds}
        reseeds = [(i, r) for i, r in base.reseeds if i not in own] + self._reseeds
        reseeds = [(i, r) for i, r in reseeds if i < len(actions)]
        state = replace(base, actions=actions, reseeds=tuple(sorted(reseeds)))
        object.__setattr__(state, "_obs", np.array(self._obs))
        object.__setattr__(state, "_view", self._snapshot(self._env))
        return state

    def observe(self) -> np.ndarray:
        self._require_state()
        return np.array(self._obs)

    def _require_state(self) -> Any:
        if self._base is None:
            raise RuntimeError(f"{self.env_name}Adapter: call set_state before stepping")
        return self._base

    # -- what the engine needs around it ---------------------------------------------
    def state_vector(self, state: Any) -> np.ndarray:
        return np.asarray(self._cached(state)._obs, dtype=np.float64).copy()

    def to_view(self, state: Any) -> View:
        return copy.deepcopy(self._cached(state)._view)

    def from_view(self, state: Any, view: View) -> Any:
        base = self.to_view(state)
        body = self.body
        if view[body] != base[body]:
            old = base[body]
            changed = sorted(k for k in old if view[body].get(k) != old[k])
            fields = f", {body}.".join(changed)
            raise CandidateRejected(
                f"{body}.{fields} is read-only: the {body}'s state is the result of replaying "
                "the episode"
            )
        terrain = view["terrain"]
        if len(terrain) != self.terrain_points:
            raise ValueError(f"terrain must have {self.terrain_points} points, got {len(terrain)}")
        candidate = self._terrain_candidate(state, view, base)
        if candidate is None:
            return state
        self._check_and_cache(state, candidate)
        return candidate

    def _reference_trace(self, state: Any) -> tuple[list[Any], Counter[Any]]:
        """The body trace of ``state``'s prefix plus one probe step, and its terrain's
        pieces at the end of the prefix; memoised for the few most recent states (an
        oracle checks hundreds of candidates of one state)."""
        reference = self._traces.pop(state, None)
        if reference is None:
            trace: list[Any] = []
            obs = self._replay(self._scratch, state, trace=trace)
            if state._obs is None or state._view is None:
                object.__setattr__(state, "_obs", obs)
                object.__setattr__(state, "_view", self._snapshot(self._scratch))
            terrain = _static_boxes(self._scratch)
            self._scratch.step(self.probe_action)
            trace.append(self._scratch.body_trace())
            reference = (trace, terrain)
        self._traces[state] = reference
        while len(self._traces) > TRACE_CACHE:
            self._traces.pop(next(iter(self._traces)))
        return reference

    def _check_and_cache(self, state: Any, candidate: Any) -> None:
        """Replay ``candidate`` once, stopping at the first world step whose bodies differ
        from ``state``'s, and fill its caches. Past the prefix a surface raised into the
        agent's path would only act on the next step: where the agent could reach a
        changed terrain piece within that step, one probe step is compared too; where it
        cannot, the simulator is parked as it is, and the candidate's rollout starts
        from it instead of replaying the prefix again."""
        trace, terrain = self._reference_trace(state)
        env = self._spare_envs.pop() if self._spare_envs else self.env_class()
        parked = False
        try:
            obs = self._replay(env, candidate, reference=trace)
            view = self._snapshot(env)
            if (
                self.keep_checked_simulators
                and candidate.actions
                and not _may_touch_changed_terrain(env, terrain)
            ):
                self._park(candidate, env, obs)
                parked = True
            else:
                env.step(self.probe_action)
                _record(env, len(trace) - 1, None, trace)
        except _Diverged as err:
            raise CandidateRejected(
                f"the {self.body} touched the changed terrain at world step {err.step} of the "
                f"{len(state.actions)}-step prefix (or would on the next step)"
            ) from None
        finally:
            if not parked:
                self._spare_envs.append(env)
        object.__setattr__(candidate, "_obs", obs)
        object.__setattr__(candidate, "_view", view)

    def _park(self, candidate: Any, env: Any, obs: np.ndarray) -> None:
        old = self._parked.pop(candidate, None)
        if old is not None:
            self._spare_envs.append(old[0])
        self._parked[candidate] = (env, obs)
        while len(self._parked) > PARKED_LIMIT:
            self._spare_envs.append(self._parked.pop(next(iter(self._parked)))[0])
        del self._spare_envs[PARKED_LIMIT:]

    def rollout_batch(self, states: list[Any], seeds: list[int], act: ActFn) -> list[Run]:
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

    def _rollout_chunk(self, pairs: list[tuple[Any, int]], act: ActFn) -> list[Run]:
        while len(self._workers) < len(pairs):
            self._workers.append(type(self)())
        workers = self._workers[: len(pairs)]
        runs = [Run(outcome=Outcome.TRUNCATED, steps=0) for _ in pairs]
        discount = [1.0] * len(pairs)
        for worker, (state, seed) in zip(workers, pairs, strict=True):
            parked = self._parked.pop(state, None)
            if parked is not None:
                worker._parked[state] = parked  # its set_state starts from it
            worker.set_state(state)
            worker.set_seed(seed)
            self._spare_envs += worker._spare_envs
            worker._spare_envs.clear()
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

    def state_to_json(self, state: Any) -> dict[str, Any]:
        return self.json_model(
            reset_seed=state.reset_seed,
            terrain=None if state.terrain is None else list(state.terrain),
            reseeds=[tuple(p) for p in state.reseeds],
            **self._json_fields(state),
        ).model_dump()

    def state_from_json(self, data: Any) -> Any:
        try:
            parsed: Any = self.json_model.model_validate(data)
        except ValidationError as err:
            raise ValueError(f"not a {self.env_name} state: {err}") from None
        if parsed.terrain is not None and len(parsed.terrain) != self.terrain_points:
            raise ValueError(
                f"not a {self.env_name} state: terrain needs {self.terrain_points} heights"
            )
        return self.state_class(
            reset_seed=parsed.reset_seed,
            terrain=None if parsed.terrain is None else tuple(parsed.terrain),
            reseeds=tuple((int(i), int(r)) for i, r in parsed.reseeds),
            **self._state_fields(parsed),
        )

    def render(self, state: Any) -> np.ndarray:
        if self._render_env is None:
            self._render_env = self.env_class(render_mode="rgb_array")
        self._replay(self._render_env, state)
        return np.asarray(self._render_env.render(), dtype=np.uint8)

    def close(self) -> None:
        parked = [env for env, _ in self._parked.values()]
        for env in (self._env, self._scratch_env, self._render_env, *parked, *self._spare_envs):
            if env is not None:
                env.close()
        self._parked.clear()
        self._spare_envs.clear()
        for worker in self._workers:
            worker.close()
