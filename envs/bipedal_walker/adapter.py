"""BipedalWalker-v3 adapter: exact restore by replay, terrain profile as a scenario parameter.

Box2D worlds cannot be copied and setting the walker's bodies by hand diverges (contacts,
joints), so a state is a *recipe*: the reset seed, the terrain heights (``None``: as
drawn by ``reset``), the action prefix, and the points where the engine re-seeded the
environment. ``set_state`` replays it, bit-identically in any process.

Every reset starts a fresh Box2D world, so a replay does not depend on what the
simulator ran before (gymnasium reuses one world across resets). The terrain edges are
always built by this module: gymnasium's ``_generate_terrain`` runs in a scratch world,
so it makes all its random draws (and the draws after it, clouds and the initial push,
are unchanged), then the edges are created in the real world from the drawn or the
given heights, in gymnasium's order. Original and modified states are built the same
way, so their physics agree bit for bit until the walker touches ground that differs.

BipedalWalker draws no random numbers while stepping, so a run is a function of the state
alone; ``set_seed`` is recorded (the contract) but changes nothing.
Only the normal ("grass") terrain is supported; hardcore obstacles are not modelled.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, replace
from typing import Any

import Box2D
import numpy as np
from gymnasium.envs.box2d.bipedal_walker import BipedalWalker
from gymnasium.utils import seeding
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from envs.bipedal_walker.schema import FINISH_X, SCHEMA, TERRAIN_LENGTH, TERRAIN_X, H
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
PROBE_ACTION = np.zeros(4, dtype=np.float32)
"""The action of the probe step past a prefix (no-op / zero torque)."""
MAX_STEPS = 1600
"""BipedalWalker-v3's time limit, used as the horizon of a run from any state."""

Action = tuple[float, float, float, float]


@dataclass(frozen=True)
class WalkerState:
    """A replay recipe. Equality and hashing use the recipe only, not the caches."""

    reset_seed: int
    terrain: tuple[float, ...] | None = None
    """The 200 terrain heights ``terrain_y``; ``None`` keeps the drawn ones."""
    actions: tuple[Action, ...] = ()
    """Each action as four float32 values (stored as Python floats, exact)."""
    reseeds: tuple[tuple[int, int], ...] = ()
    _obs: np.ndarray | None = field(default=None, compare=False, repr=False)
    _view: View | None = field(default=None, compare=False, repr=False)


class _StateJSON(BaseModel):
    model_config = ConfigDict(extra="forbid")
    reset_seed: int = Field(ge=0)
    terrain: list[float] | None = None
    actions: list[tuple[float, float, float, float]] = Field(default_factory=list)
    reseeds: list[tuple[int, int]] = Field(default_factory=list)


def _canonical(action: Any) -> np.ndarray:
    """Actions always reach the simulator as float32, so replay sees the same arithmetic."""
    return np.asarray(action, dtype=np.float32).reshape(4)


class ReplayWalker(BipedalWalker):
    """gymnasium's BipedalWalker with a fresh world per reset and terrain edges built
    from given or drawn heights."""

    def __init__(self, render_mode: str | None = None) -> None:
        super().__init__(render_mode=render_mode, hardcore=False)
        self.terrain_override: tuple[float, ...] | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self._destroy()
        self.world = Box2D.b2World()
        return super().reset(seed=seed, options=options)

    def _generate_terrain(self, hardcore: bool) -> None:
        real_world = self.world
        self.world = Box2D.b2World()
        try:
            super()._generate_terrain(hardcore)
        finally:
            self.world = real_world
        if self.terrain_override is not None:
            self.terrain_y = list(self.terrain_override)
        self.terrain_y = [float(y) for y in self.terrain_y]
        self.terrain = []
        self.terrain_poly = []
        for i in range(TERRAIN_LENGTH - 1):
            edge = [
                (self.terrain_x[i], self.terrain_y[i]),
                (self.terrain_x[i + 1], self.terrain_y[i + 1]),
            ]
            self.fd_edge.shape.vertices = edge
            body = self.world.CreateStaticBody(fixtures=self.fd_edge)
            color = (76, 255 if i % 2 == 0 else 204, 76)
            body.color1 = color
            body.color2 = color
            self.terrain.append(body)
            self.terrain_poly.append(([*edge, (edge[1][0], 0), (edge[0][0], 0)], (102, 153, 76)))
        self.terrain.reverse()

    def body_trace(self) -> tuple[Any, ...]:
        """Everything physical about hull and legs, for exact trajectory checks."""
        items: list[Any] = [self.game_over]
        for body in (self.hull, *self.legs):
            items += [
                tuple(body.position),
                body.angle,
                tuple(body.linearVelocity),
                body.angularVelocity,
            ]
        items += [self.legs[1].ground_contact, self.legs[3].ground_contact]
        return tuple(items)


class _Diverged(Exception):
    def __init__(self, step: int) -> None:
        super().__init__(step)
        self.step = step


def _record(
    env: ReplayWalker, step: int, trace: list[Any] | None, reference: list[Any] | None
) -> None:
    """Append the bodies' state to ``trace`` and/or compare it with ``reference``."""
    if trace is None and reference is None:
        return
    bodies = env.body_trace()
    if trace is not None:
        trace.append(bodies)
    if reference is not None and (step >= len(reference) or bodies != reference[step]):
        raise _Diverged(step)


def _outcome(env: ReplayWalker) -> Outcome | None:
    """φ first: hull contact or walking off the left edge is a failure."""
    x = float(env.hull.position.x)
    if env.game_over or x < 0:
        return Outcome.FAILURE
    if x > FINISH_X:
        return Outcome.SUCCESS
    return None


class BipedalWalkerAdapter(EnvAdapter):
    """``EnvAdapter`` for BipedalWalker-v3 (normal terrain, continuous 4-d actions).
    Success: the hull passes ``FINISH_X``; failure: hull contact or ``x < 0``;
    truncation: ``max_steps`` steps from the state."""

    schema = SCHEMA
    max_steps = MAX_STEPS
    gamma = 0.99

    def __init__(self) -> None:
        self._env = ReplayWalker()
        self._scratch_env: ReplayWalker | None = None
        self._traces: dict[Any, list[Any]] = {}
        self._workers: list[BipedalWalkerAdapter] = []
        self._render_env: ReplayWalker | None = None
        self.observation_space = self._env.observation_space
        self.action_space = self._env.action_space
        self._base: WalkerState | None = None
        self._actions: list[Action] = []
        self._reseeds: list[tuple[int, int]] = []
        self._obs: np.ndarray | None = None

    @property
    def _scratch(self) -> ReplayWalker:
        """A second simulator for replays that must not disturb the live run."""
        if self._scratch_env is None:
            self._scratch_env = ReplayWalker()
        return self._scratch_env

    # -- replay ---------------------------------------------------------------------
    @staticmethod
    def _replay(
        env: ReplayWalker,
        state: WalkerState,
        trace: list[Any] | None = None,
        reference: list[Any] | None = None,
    ) -> np.ndarray:
        env.terrain_override = state.terrain
        obs, _ = env.reset(seed=state.reset_seed)
        _record(env, 0, trace, reference)
        reseeds = dict(state.reseeds)
        for i, action in enumerate(state.actions):
            if i in reseeds:
                env.np_random = seeding.np_random(reseeds[i])[0]
            obs, _, _, _, _ = env.step(_canonical(action))
            _record(env, i + 1, trace, reference)
        return obs

    @staticmethod
    def _snapshot(env: ReplayWalker) -> View:
        hull = env.hull
        return {
            "walker": {
                "x": float(hull.position.x),
                "y": float(hull.position.y),
                "angle": float(hull.angle),
                "vx": float(hull.linearVelocity.x),
                "vy": float(hull.linearVelocity.y),
                "angular_velocity": float(hull.angularVelocity),
            },
            "terrain": [
                {"x": float(x), "y": float(y)}
                for x, y in zip(env.terrain_x, env.terrain_y, strict=True)
            ],
        }

    def _cached(self, state: WalkerState) -> WalkerState:
        if state._obs is not None and state._view is not None:
            return state
        obs = self._replay(self._scratch, state)
        object.__setattr__(state, "_obs", obs)
        object.__setattr__(state, "_view", self._snapshot(self._scratch))
        return state

    # -- the paper's simulator interface ----------------------------------------------
    def random_init(self, rng: np.random.Generator) -> WalkerState:
        return WalkerState(reset_seed=int(rng.integers(0, 2**31 - 1)))

    def set_state(self, state: WalkerState) -> None:
        self._obs = self._replay(self._env, state)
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
        a = _canonical(action)
        obs, reward, _, _, _ = self._env.step(a)
        self._actions.append(tuple(float(v) for v in a))  # type: ignore[arg-type]
        self._obs = obs
        return StepResult(obs, float(reward), _outcome(self._env))

    def get_state(self) -> WalkerState:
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

    def _require_state(self) -> WalkerState:
        if self._base is None:
            raise RuntimeError("BipedalWalkerAdapter: call set_state before stepping")
        return self._base

    # -- what the engine needs around it ---------------------------------------------
    def state_vector(self, state: WalkerState) -> np.ndarray:
        return np.asarray(self._cached(state)._obs, dtype=np.float64).copy()

    def to_view(self, state: WalkerState) -> View:
        return copy.deepcopy(self._cached(state)._view)

    def from_view(self, state: WalkerState, view: View) -> WalkerState:
        base = self.to_view(state)
        if view["walker"] != base["walker"]:
            old = base["walker"]
            changed = sorted(k for k in old if view["walker"].get(k) != old[k])
            raise CandidateRejected(
                f"walker.{', walker.'.join(changed)} is read-only: the walker's state is the "
                "result of replaying the episode"
            )
        terrain = view["terrain"]
        if len(terrain) != TERRAIN_LENGTH:
            raise ValueError(f"terrain must have {TERRAIN_LENGTH} points, got {len(terrain)}")
        if any(t["x"] != x for t, x in zip(terrain, TERRAIN_X, strict=True)):
            raise CandidateRejected("terrain[i].x is read-only (the profile's x grid is fixed)")
        heights = tuple(float(t["y"]) for t in terrain)
        if heights == tuple(b["y"] for b in base["terrain"]):
            return state
        if not all(0.0 <= y <= H for y in heights):
            raise CandidateRejected(f"a terrain height left the schema's bounds 0..{H:.3f}")
        candidate = WalkerState(
            reset_seed=state.reset_seed,
            terrain=heights,
            actions=state.actions,
            reseeds=state.reseeds,
        )
        self._check_and_cache(state, candidate)
        return candidate

    def _reference_trace(self, state: WalkerState) -> list[Any]:
        """The body trace of ``state``'s prefix plus one probe step, memoised for the few
        most recent states (an oracle checks hundreds of candidates of one state)."""
        trace = self._traces.pop(state, None)
        if trace is None:
            trace = []
            obs = self._replay(self._scratch, state, trace=trace)
            if state._obs is None or state._view is None:
                object.__setattr__(state, "_obs", obs)
                object.__setattr__(state, "_view", self._snapshot(self._scratch))
            self._scratch.step(PROBE_ACTION)
            trace.append(self._scratch.body_trace())
        self._traces[state] = trace
        while len(self._traces) > TRACE_CACHE:
            self._traces.pop(next(iter(self._traces)))
        return trace

    def _check_and_cache(self, state: WalkerState, candidate: WalkerState) -> None:
        """Replay ``candidate`` once, stopping at the first world step whose bodies differ
        from ``state``'s (including one probe step past the prefix: a surface raised into
        the walker's path would only act on the next step), and fill its caches."""
        reference = self._reference_trace(state)
        try:
            obs = self._replay(self._scratch, candidate, reference=reference)
            view = self._snapshot(self._scratch)
            self._scratch.step(PROBE_ACTION)
            _record(self._scratch, len(reference) - 1, None, reference)
        except _Diverged as err:
            raise CandidateRejected(
                f"the walker touched the changed terrain at world step {err.step} of the "
                f"{len(state.actions)}-step prefix (or would on the next step)"
            ) from None
        object.__setattr__(candidate, "_obs", obs)
        object.__setattr__(candidate, "_view", view)

    def rollout_batch(self, states: list[WalkerState], seeds: list[int], act: ActFn) -> list[Run]:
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

    def _rollout_chunk(self, pairs: list[tuple[WalkerState, int]], act: ActFn) -> list[Run]:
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

    def state_to_json(self, state: WalkerState) -> dict[str, Any]:
        return _StateJSON(
            reset_seed=state.reset_seed,
            terrain=None if state.terrain is None else list(state.terrain),
            actions=[tuple(a) for a in state.actions],
            reseeds=[tuple(p) for p in state.reseeds],
        ).model_dump()

    def state_from_json(self, data: Any) -> WalkerState:
        try:
            parsed = _StateJSON.model_validate(data)
        except ValidationError as err:
            raise ValueError(f"not a BipedalWalker state: {err}") from None
        if parsed.terrain is not None and len(parsed.terrain) != TERRAIN_LENGTH:
            raise ValueError(f"not a BipedalWalker state: terrain needs {TERRAIN_LENGTH} heights")
        return WalkerState(
            reset_seed=parsed.reset_seed,
            terrain=None if parsed.terrain is None else tuple(parsed.terrain),
            actions=tuple(tuple(float(v) for v in a) for a in parsed.actions),  # type: ignore[misc]
            reseeds=tuple((int(i), int(r)) for i, r in parsed.reseeds),
        )

    def render(self, state: WalkerState) -> np.ndarray:
        if self._render_env is None:
            self._render_env = ReplayWalker(render_mode="rgb_array")
        self._replay(self._render_env, state)
        return np.asarray(self._render_env.render(), dtype=np.uint8)

    def close(self) -> None:
        for env in (self._env, self._scratch_env, self._render_env):
            if env is not None:
                env.close()
        for worker in self._workers:
            worker.close()
