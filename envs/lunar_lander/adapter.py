"""LunarLander-v3 adapter: exact restore by replay, terrain as a scenario parameter.

Box2D worlds cannot be copied (``copy.deepcopy`` silently returns an empty env) and
setting body states by hand is only approximate, so a state here is a *recipe*: the
reset seed, the surface heights (``None``: as drawn by ``reset``), the action prefix, and
the points in the prefix where the engine re-seeded the environment. ``set_state``
replays the recipe, which is bit-identical in any process (``envs.box2d_replay`` holds
the replay machinery this module shares with BipedalWalker).

The surface is rebuilt inside ``reset`` (just before its internal first step) on every
replay, also for an unmodified surface. ``reset`` still makes all its random draws
(terrain, initial push), so everything else about the episode is unchanged, and original
and modified states are built the same way, so their physics agree bit for bit until
the lander touches ground that differs.

The only randomness while stepping is the engine dispersion (two uniforms per step from
``np_random``); ``set_seed(r)`` replaces that generator for the steps that follow.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from Box2D.b2 import edgeShape
from gymnasium.envs.box2d.lunar_lander import LunarLander
from gymnasium.spaces import Discrete
from pydantic import BaseModel, ConfigDict, Field

from envs.box2d_replay import BATCH_WORKERS as BATCH_WORKERS
from envs.box2d_replay import TRACE_CACHE as TRACE_CACHE
from envs.box2d_replay import ReplayAdapter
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
    Outcome,
    SearchBudget,
    SearchResult,
    View,
)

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


class _QuickDiscrete(Discrete):
    """``Discrete`` whose membership test answers a plain int without numpy.

    ``LunarLander.step`` asserts ``action_space.contains(action)`` on every step, and
    gymnasium's test builds ``np.iinfo`` each time: about 9 % of a rollout's time in a
    profile. The answer is the same; anything but a plain int takes gymnasium's path."""

    def __init__(self, n: int) -> None:
        super().__init__(n)
        self._lo, self._hi = int(self.start), int(self.start) + int(self.n)

    def contains(self, x: Any) -> bool:
        if type(x) is int:
            return self._lo <= x < self._hi
        return super().contains(x)


class ReplayLander(LunarLander):
    """gymnasium's LunarLander whose surface is rebuilt, from given or drawn heights,
    before the first world step of every reset."""

    def __init__(self, render_mode: str | None = None) -> None:
        super().__init__(render_mode=render_mode, continuous=False)
        self.action_space = _QuickDiscrete(int(self.action_space.n))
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

    def agent_bodies(self) -> tuple[Any, ...]:
        return (self.lander, *self.legs)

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


class LunarLanderAdapter(ReplayAdapter):
    """``EnvAdapter`` for LunarLander-v3 with discrete actions (0 noop, 1 left, 2 main,
    3 right). Success: the lander comes to rest; failure: body contact or off-screen;
    truncation: ``max_steps`` steps from the state."""

    schema = SCHEMA
    max_steps = MAX_STEPS
    gamma = 0.99
    env_class = ReplayLander
    state_class = LanderState
    json_model = _StateJSON
    env_name = "LunarLander"
    body = "lander"
    terrain_points = CHUNKS
    probe_action = PROBE_ACTION

    def __init__(self) -> None:
        super().__init__()
        self._searcher: LandingSearch | None = None

    # -- the domain ---------------------------------------------------------------------
    @staticmethod
    def _configure(env: ReplayLander, state: LanderState) -> None:
        env.surface_override = state.terrain
        env.helipad_override = state.helipad_y

    @staticmethod
    def _sim_action(action: Any) -> int:
        return int(np.asarray(action).item())

    @staticmethod
    def _outcome(env: ReplayLander, obs: np.ndarray) -> Outcome | None:
        """φ first: a crash or leaving the screen is a failure even if the body also sleeps."""
        if env.game_over or abs(float(obs[0])) >= 1.0:
            return Outcome.FAILURE
        if not env.lander.awake:
            return Outcome.SUCCESS
        return None

    @staticmethod
    def _snapshot(env: ReplayLander) -> View:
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

    def _terrain_candidate(self, state: LanderState, view: View, base: View) -> LanderState | None:
        """The surface heights may change, and the helipad with them if it stays level;
        ``helipad_y`` follows the pad (``PAD_FACTOR``)."""
        terrain = view["terrain"]
        if any(t["x"] != b["x"] for t, b in zip(terrain, base["terrain"], strict=True)):
            raise CandidateRejected("terrain[i].x is read-only (the chunks are fixed)")
        heights = tuple(float(t["height"]) for t in terrain)
        old = tuple(b["height"] for b in base["terrain"])
        if heights == old and view["helipad_y"] == base["helipad_y"]:
            return None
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
        return LanderState(
            reset_seed=state.reset_seed,
            terrain=heights,
            helipad_y=helipad_y if pad_moved or state.helipad_y is not None else None,
            actions=state.actions,
            reseeds=state.reseeds,
        )

    @staticmethod
    def _json_fields(state: LanderState) -> dict[str, Any]:
        return {"helipad_y": state.helipad_y, "actions": list(state.actions)}

    def _state_fields(self, parsed: _StateJSON) -> dict[str, Any]:
        if any(a not in range(4) for a in parsed.actions):
            raise ValueError("not a LunarLander state: actions must be 0..3")
        return {"helipad_y": parsed.helipad_y, "actions": tuple(parsed.actions)}

    # -- bounded search ---------------------------------------------------------------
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

    def close(self) -> None:
        super().close()
        if self._searcher is not None:
            self._searcher.close()
