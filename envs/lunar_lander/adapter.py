"""LunarLander-v3 adapter: exact restore by replay, terrain as a scenario parameter.

Box2D worlds cannot be copied (``copy.deepcopy`` silently returns an empty env) and
setting body states by hand is only approximate, so a state here is a *recipe*: the
reset seed, the surface heights (``None``: as drawn by ``reset``), the action prefix, and
the points in the prefix where the engine re-seeded the environment. ``set_state``
replays the recipe, which is bit-identical in any process.

The surface is rebuilt inside ``reset`` (just before its internal first step) on every
replay, also for an unmodified surface. ``reset`` still makes all its random draws
(terrain, initial push), so everything else about the episode is unchanged, and original
and modified states are built the same way, so their physics agree bit for bit until
the lander touches ground that differs.

The only randomness while stepping is the engine dispersion (two uniforms per step from
``np_random``); ``set_seed(r)`` replaces that generator for the steps that follow.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from Box2D.b2 import edgeShape
from gymnasium.envs.box2d.lunar_lander import LunarLander
from gymnasium.utils import seeding
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from envs.lunar_lander.schema import (
    CHUNK_X,
    CHUNKS,
    HELIPAD_CHUNKS,
    SCHEMA,
    SMOOTH,
    H,
    W,
)
from envs.lunar_lander.search import LandingSearch
from pifuzz_dsl.engine.adapter import (
    ActFn,
    CandidateRejected,
    EnvAdapter,
    Outcome,
    Run,
    SearchBudget,
    SearchResult,
    StepResult,
    View,
)
from pifuzz_dsl.engine.rollout import to_jsonable_action

BATCH_WORKERS = 64
"""Simulators stepped side by side in ``rollout_batch`` (larger batches go in chunks)."""
TRACE_CACHE = 8
"""States whose prefix trace ``from_view`` keeps for comparisons."""
PROBE_ACTION = 0
"""The action of the probe step past a prefix (no-op / zero torque)."""
MAX_STEPS = 1000
"""LunarLander-v3's time limit, used as the horizon of a run from any state."""
PAD_FACTOR = 3 * SMOOTH
"""The pad surface is ``PAD_FACTOR * helipad_y`` (three smoothed copies of helipad_y)."""
_PAD_TOL = 1e-9


@dataclass(frozen=True)
class LanderState:
    """A replay recipe. Equality and hashing use the recipe only, not the caches."""

    reset_seed: int
    terrain: tuple[float, ...] | None = None
    """The 11 surface heights; ``None`` keeps the heights ``reset`` drew."""
    helipad_y: float | None = None
    """``None`` keeps gymnasium's ``H / 4``."""
    actions: tuple[int, ...] = ()
    reseeds: tuple[tuple[int, int], ...] = ()
    """``(i, r)``: ``np_random`` was re-seeded with ``r`` before ``actions[i]``."""
    _obs: np.ndarray | None = field(default=None, compare=False, repr=False)
    _view: View | None = field(default=None, compare=False, repr=False)


class _StateJSON(BaseModel):
    """The campaign-store form of a ``LanderState`` (validated at the boundary)."""

    model_config = ConfigDict(extra="forbid")
    reset_seed: int = Field(ge=0)
    terrain: list[float] | None = None
    helipad_y: float | None = None
    actions: list[int] = Field(default_factory=list)
    reseeds: list[tuple[int, int]] = Field(default_factory=list)


class ReplayLander(LunarLander):
    """gymnasium's LunarLander whose surface is rebuilt, from given or drawn heights,
    before the first world step of every reset."""

    def __init__(self, render_mode: str | None = None) -> None:
        super().__init__(render_mode=render_mode, continuous=False)
        self.surface_override: tuple[float, ...] | None = None
        self.helipad_override: float | None = None
        self._rebuild_pending = False

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self._rebuild_pending = True
        return super().reset(seed=seed, options=options)

    def step(self, action):
        if self._rebuild_pending:
            self._rebuild_pending = False
            self._rebuild_surface()
        return super().step(action)

    def drawn_surface(self) -> list[float]:
        """The surface heights ``reset`` built (its smoothed heights at the 11 chunks)."""
        heights = [poly[0][1] for poly in self.sky_polys]
        heights.append(self.sky_polys[-1][1][1])
        return [float(h) for h in heights]

    def surface(self) -> list[float]:
        return self.drawn_surface()

    def _rebuild_surface(self) -> None:
        heights = (
            list(self.surface_override)
            if self.surface_override is not None
            else self.drawn_surface()
        )
        if self.helipad_override is not None:
            self.helipad_y = self.helipad_override
        self.world.DestroyBody(self.moon)
        self.moon = self.world.CreateStaticBody(shapes=edgeShape(vertices=[(0, 0), (W, 0)]))
        self.sky_polys = []
        for i in range(CHUNKS - 1):
            p1 = (CHUNK_X[i], heights[i])
            p2 = (CHUNK_X[i + 1], heights[i + 1])
            self.moon.CreateEdgeFixture(vertices=[p1, p2], density=0, friction=0.1)
            self.sky_polys.append([p1, p2, (p2[0], H), (p1[0], H)])
        self.moon.color1 = (0.0, 0.0, 0.0)
        self.moon.color2 = (0.0, 0.0, 0.0)

    def body_trace(self) -> tuple[Any, ...]:
        """Everything physical about the lander and legs, for exact trajectory checks."""
        items: list[Any] = [self.game_over]
        for body in (self.lander, *self.legs):
            items += [
                tuple(body.position),
                body.angle,
                tuple(body.linearVelocity),
                body.angularVelocity,
                body.awake,
            ]
        items += [leg.ground_contact for leg in self.legs]
        return tuple(items)


class _Diverged(Exception):
    def __init__(self, step: int) -> None:
        super().__init__(step)
        self.step = step


def _record(
    env: ReplayLander, step: int, trace: list[Any] | None, reference: list[Any] | None
) -> None:
    """Append the bodies' state to ``trace`` and/or compare it with ``reference``."""
    if trace is None and reference is None:
        return
    bodies = env.body_trace()
    if trace is not None:
        trace.append(bodies)
    if reference is not None and (step >= len(reference) or bodies != reference[step]):
        raise _Diverged(step)


def _outcome(env: ReplayLander, obs: np.ndarray) -> Outcome | None:
    """φ first: a crash or leaving the screen is a failure even if the body also sleeps."""
    if env.game_over or abs(float(obs[0])) >= 1.0:
        return Outcome.FAILURE
    if not env.lander.awake:
        return Outcome.SUCCESS
    return None


class LunarLanderAdapter(EnvAdapter):
    """``EnvAdapter`` for LunarLander-v3 with discrete actions (0 noop, 1 left, 2 main,
    3 right). Success: the lander comes to rest; failure: body contact or off-screen;
    truncation: ``max_steps`` steps from the state."""

    schema = SCHEMA
    max_steps = MAX_STEPS
    gamma = 0.99

    def __init__(self) -> None:
        self._env = ReplayLander()
        self._scratch_env: ReplayLander | None = None
        self._traces: dict[Any, list[Any]] = {}
        self._workers: list[LunarLanderAdapter] = []
        self._render_env: ReplayLander | None = None
        self.observation_space = self._env.observation_space
        self.action_space = self._env.action_space
        self._base: LanderState | None = None
        self._actions: list[int] = []
        self._reseeds: list[tuple[int, int]] = []
        self._obs: np.ndarray | None = None
        self._searcher: LandingSearch | None = None

    @property
    def _scratch(self) -> ReplayLander:
        """A second simulator for replays that must not disturb the live run."""
        if self._scratch_env is None:
            self._scratch_env = ReplayLander()
        return self._scratch_env

    # -- replay ---------------------------------------------------------------------
    @staticmethod
    def _replay(
        env: ReplayLander,
        state: LanderState,
        trace: list[Any] | None = None,
        reference: list[Any] | None = None,
    ) -> np.ndarray:
        """Rebuild ``state`` in ``env``; returns the observation. ``trace`` collects the
        body state after every world step when given."""
        env.surface_override = state.terrain
        env.helipad_override = state.helipad_y
        obs, _ = env.reset(seed=state.reset_seed)
        _record(env, 0, trace, reference)
        reseeds = dict(state.reseeds)
        for i, action in enumerate(state.actions):
            if i in reseeds:
                env.np_random = seeding.np_random(reseeds[i])[0]
            obs, _, _, _, _ = env.step(action)
            _record(env, i + 1, trace, reference)
        return obs

    def _snapshot(self, env: ReplayLander, obs: np.ndarray) -> View:
        lander = env.lander
        return {
            "lander": {
                "x": float(lander.position.x),
                "y": float(lander.position.y),
                "vx": float(lander.linearVelocity.x),
                "vy": float(lander.linearVelocity.y),
                "angle": float(lander.angle),
                "angular_velocity": float(lander.angularVelocity),
                "left_leg_contact": bool(env.legs[0].ground_contact),
                "right_leg_contact": bool(env.legs[1].ground_contact),
            },
            "terrain": [
                {"x": float(x), "height": h} for x, h in zip(CHUNK_X, env.surface(), strict=True)
            ],
            "helipad_y": float(env.helipad_y),
        }

    def _cached(self, state: LanderState) -> LanderState:
        """``state`` with its observation and view filled in (replayed in the scratch env)."""
        if state._obs is not None and state._view is not None:
            return state
        obs = self._replay(self._scratch, state)
        view = self._snapshot(self._scratch, obs)
        object.__setattr__(state, "_obs", obs)
        object.__setattr__(state, "_view", view)
        return state

    # -- the paper's simulator interface ----------------------------------------------
    def random_init(self, rng: np.random.Generator) -> LanderState:
        return LanderState(reset_seed=int(rng.integers(0, 2**31 - 1)))

    def set_state(self, state: LanderState) -> None:
        self._obs = self._replay(self._env, state)
        self._base = state
        self._actions = []
        self._reseeds = []

    def set_seed(self, seed: int) -> None:
        self._require_state()
        self._env.np_random = seeding.np_random(int(seed))[0]
        index = len(self._base.actions) + len(self._actions)  # type: ignore[union-attr]
        self._reseeds = [(i, r) for i, r in self._reseeds if i != index]
        self._reseeds.append((index, int(seed)))

    def step(self, action: Any) -> StepResult:
        self._require_state()
        a = int(np.asarray(action).item())
        obs, reward, _, _, _ = self._env.step(a)
        self._actions.append(a)
        self._obs = obs
        return StepResult(obs, float(reward), _outcome(self._env, obs))

    def get_state(self) -> LanderState:
        base = self._require_state()
        actions = base.actions + tuple(self._actions)
        own = {i for i, _ in self._reseeds}
        reseeds = [(i, r) for i, r in base.reseeds if i not in own] + self._reseeds
        reseeds = [(i, r) for i, r in reseeds if i < len(actions)]
        state = replace(base, actions=actions, reseeds=tuple(sorted(reseeds)))
        object.__setattr__(state, "_obs", np.array(self._obs))
        object.__setattr__(state, "_view", self._snapshot(self._env, self._obs))
        return state

    def observe(self) -> np.ndarray:
        self._require_state()
        return np.array(self._obs)

    def _require_state(self) -> LanderState:
        if self._base is None:
            raise RuntimeError("LunarLanderAdapter: call set_state before stepping")
        return self._base

    # -- what the engine needs around it ---------------------------------------------
    def state_vector(self, state: LanderState) -> np.ndarray:
        return np.asarray(self._cached(state)._obs, dtype=np.float64).copy()

    def to_view(self, state: LanderState) -> View:
        return copy.deepcopy(self._cached(state)._view)

    def from_view(self, state: LanderState, view: View) -> LanderState:
        base = self.to_view(state)
        if view["lander"] != base["lander"]:
            old = base["lander"]
            changed = sorted(k for k in old if view["lander"].get(k) != old[k])
            raise CandidateRejected(
                f"lander.{', lander.'.join(changed)} is read-only: the lander's state is the "
                "result of replaying the episode"
            )
        terrain = view["terrain"]
        if len(terrain) != CHUNKS:
            raise ValueError(f"terrain must have {CHUNKS} points, got {len(terrain)}")
        if any(t["x"] != b["x"] for t, b in zip(terrain, base["terrain"], strict=True)):
            raise CandidateRejected("terrain[i].x is read-only (the chunks are fixed)")
        heights = tuple(float(t["height"]) for t in terrain)
        old = tuple(b["height"] for b in base["terrain"])
        if heights == old and view["helipad_y"] == base["helipad_y"]:
            return state
        if not all(0.0 <= h <= H for h in heights):
            raise CandidateRejected(f"a terrain height left the schema's bounds 0..{H:.3f}")
        pad = [heights[i] for i in HELIPAD_CHUNKS]
        if max(pad) - min(pad) > _PAD_TOL:
            raise CandidateRejected("the helipad (terrain[4..6]) must stay level")
        pad_moved = pad != [old[i] for i in HELIPAD_CHUNKS]
        helipad_y = pad[1] / PAD_FACTOR if pad_moved else base["helipad_y"]
        if view["helipad_y"] != base["helipad_y"] and not math.isclose(
            view["helipad_y"], helipad_y, rel_tol=0.0, abs_tol=_PAD_TOL
        ):
            raise CandidateRejected(
                f"helipad_y {view['helipad_y']:.6f} disagrees with the pad surface "
                f"(terrain[4..6].height / {PAD_FACTOR} = {helipad_y:.6f})"
            )
        candidate = LanderState(
            reset_seed=state.reset_seed,
            terrain=heights,
            helipad_y=helipad_y if pad_moved or state.helipad_y is not None else None,
            actions=state.actions,
            reseeds=state.reseeds,
        )
        self._check_and_cache(state, candidate)
        return candidate

    def _reference_trace(self, state: LanderState) -> list[Any]:
        """The body trace of ``state``'s prefix plus one probe step, memoised for the few
        most recent states (an oracle checks hundreds of candidates of one state)."""
        trace = self._traces.pop(state, None)
        if trace is None:
            trace = []
            obs = self._replay(self._scratch, state, trace=trace)
            if state._obs is None or state._view is None:
                object.__setattr__(state, "_obs", obs)
                object.__setattr__(state, "_view", self._snapshot(self._scratch, obs))
            self._scratch.step(PROBE_ACTION)
            trace.append(self._scratch.body_trace())
        self._traces[state] = trace
        while len(self._traces) > TRACE_CACHE:
            self._traces.pop(next(iter(self._traces)))
        return trace

    def _check_and_cache(self, state: LanderState, candidate: LanderState) -> None:
        """Replay ``candidate`` once, stopping at the first world step whose bodies differ
        from ``state``'s (including one probe step past the prefix: a surface raised into
        the lander's path would only act on the next step), and fill its caches."""
        reference = self._reference_trace(state)
        try:
            obs = self._replay(self._scratch, candidate, reference=reference)
            view = self._snapshot(self._scratch, obs)
            self._scratch.step(PROBE_ACTION)
            _record(self._scratch, len(reference) - 1, None, reference)
        except _Diverged as err:
            raise CandidateRejected(
                f"the lander touched the changed terrain at world step {err.step} of the "
                f"{len(state.actions)}-step prefix (or would on the next step)"
            ) from None
        object.__setattr__(candidate, "_obs", obs)
        object.__setattr__(candidate, "_view", view)

    def rollout_batch(self, states: list[LanderState], seeds: list[int], act: ActFn) -> list[Run]:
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

    def _rollout_chunk(self, pairs: list[tuple[LanderState, int]], act: ActFn) -> list[Run]:
        while len(self._workers) < len(pairs):
            self._workers.append(type(self)())
        workers = self._workers[: len(pairs)]
        runs = [Run(outcome=Outcome.TRUNCATED, steps=0) for _ in pairs]
        discount = [1.0] * len(pairs)
        for worker, (state, seed) in zip(workers, pairs, strict=True):
            worker.set_state(state)
            worker.set_seed(seed)
        live = list(range(len(pairs)))
        for step in range(self.max_steps):
            if not live:
                break
            actions = act(np.stack([workers[i].observe() for i in live]))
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

    def search_winning_actions(
        self,
        state: LanderState,
        seed: int,
        budget: SearchBudget,
        *,
        act: ActFn | None = None,
        reference: Sequence[Any] | None = None,
    ) -> SearchResult:
        """``BoundedSearch``: a landing from ``state`` under ``seed`` within ``budget``, by
        the policy with one deviation (given ``act``) and a depth-first search over
        10-step macro-actions, refined down to single steps (see
        ``envs.lunar_lander.search``). ``found`` proves the failure avoidable;
        ``exhausted`` (a proof of unavoidability) only comes from a complete 1-step
        search, so mostly an unfound landing is "not shown avoidable within the budget"."""
        if self._searcher is None:
            self._searcher = LandingSearch(self)
        ref = None if reference is None else [int(a) for a in reference]
        return self._searcher.search(state, int(seed), budget, act=act, reference=ref)

    def state_to_json(self, state: LanderState) -> dict[str, Any]:
        return _StateJSON(
            reset_seed=state.reset_seed,
            terrain=None if state.terrain is None else list(state.terrain),
            helipad_y=state.helipad_y,
            actions=list(state.actions),
            reseeds=[tuple(p) for p in state.reseeds],
        ).model_dump()

    def state_from_json(self, data: Any) -> LanderState:
        try:
            parsed = _StateJSON.model_validate(data)
        except ValidationError as err:
            raise ValueError(f"not a LunarLander state: {err}") from None
        if parsed.terrain is not None and len(parsed.terrain) != CHUNKS:
            raise ValueError(f"not a LunarLander state: terrain needs {CHUNKS} heights")
        if any(a not in range(4) for a in parsed.actions):
            raise ValueError("not a LunarLander state: actions must be 0..3")
        return LanderState(
            reset_seed=parsed.reset_seed,
            terrain=None if parsed.terrain is None else tuple(parsed.terrain),
            helipad_y=parsed.helipad_y,
            actions=tuple(parsed.actions),
            reseeds=tuple((int(i), int(r)) for i, r in parsed.reseeds),
        )

    def render(self, state: LanderState) -> np.ndarray:
        if self._render_env is None:
            self._render_env = ReplayLander(render_mode="rgb_array")
        self._replay(self._render_env, state)
        return np.asarray(self._render_env.render(), dtype=np.uint8)

    def close(self) -> None:
        for env in (self._env, self._scratch_env, self._render_env):
            if env is not None:
                env.close()
        for worker in self._workers:
            worker.close()
        if self._searcher is not None:
            self._searcher.close()
