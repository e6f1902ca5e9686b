"""LunarLander-v3 adapter: exact restore by replay, terrain as a scenario parameter.

A state is a replay recipe (``envs.box2d_replay`` on ``pifuzz_dsl.domain.replay``): the
reset seed, the surface heights and helipad height (``None``: as drawn by ``reset``), the
action prefix and the points where the engine re-seeded the environment. The schema
(``envs/lunar_lander/schema.py``) marks the lander and the terrain's x read-only and
bounds the heights, so ``apply_diff`` sees only valid edits of the surface; what it
checks itself is what the schema cannot say: the helipad stays level, and ``helipad_y``
follows the pad.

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
from typing import Any

import numpy as np
from Box2D.b2 import edgeShape, fixtureDef
from gymnasium.envs.box2d import lunar_lander as gym_lander
from gymnasium.envs.box2d.lunar_lander import LunarLander
from gymnasium.spaces import Discrete

from envs.box2d_replay import Box2DReplay, KeepCheckedSwitch, TerrainRecipeJSON, bodies_trace
from envs.lunar_lander.guards import raise_limit
from envs.lunar_lander.schema import CHUNK_X, CHUNKS, HELIPAD_CHUNKS, SCHEMA, SMOOTH, H, W
from envs.lunar_lander.search import LandingSearch
from pifuzz_dsl.domain import Recipe, ViewDiff
from pifuzz_dsl.domain.wrapper import wrapper_class
from pifuzz_dsl.engine.adapter import (
    ActFn,
    CandidateRejected,
    Outcome,
    SearchBudget,
    SearchResult,
    View,
)

MAX_STEPS = 1000
"""LunarLander-v3's time limit, used as the horizon of a run from any state."""
PAD_FACTOR = 3 * SMOOTH
"""The pad surface is ``PAD_FACTOR * helipad_y`` (three smoothed copies of helipad_y)."""
_PAD_TOL = 1e-9


class LanderState(Recipe):
    """A LunarLander recipe; its layout is ``{"terrain": 11 heights, "helipad_y": y or
    None}`` (``None`` keeps gymnasium's ``H / 4``), ``None`` as ``reset`` draws both."""


class _StateJSON(TerrainRecipeJSON):
    """The campaign-store form of a ``LanderState``."""

    helipad_y: float | None = None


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
        self.surface_override: Sequence[float] | None = None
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

    def replay_physics(self, action: int) -> None:
        """``step`` for a replayed prefix step whose outputs nobody reads: the same engine
        impulses (the same dispersion draws, the same float operations in the same order
        as gymnasium's ``step``) and the same world step, without the observation, the
        reward and its shaping. A full ``step`` must follow before an observation or a
        reward is read (the replay base makes the last prefix step a full one). Rendering
        (particles) and wind take gymnasium's ``step``."""
        if self.render_mode is not None or self.enable_wind or self._rebuild_pending:
            self.step(action)
            return
        assert self.action_space.contains(action), f"{action!r} ({type(action)}) invalid "
        g = gym_lander
        lander = self.lander
        tip = (math.sin(lander.angle), math.cos(lander.angle))
        side = (-tip[1], tip[0])
        dispersion = [self.np_random.uniform(-1.0, +1.0) / g.SCALE for _ in range(2)]
        if action == 2:
            m_power = 1.0
            ox = (tip[0] * (g.MAIN_ENGINE_Y_LOCATION / g.SCALE + 2 * dispersion[0])
                  + side[0] * dispersion[1])
            oy = (-tip[1] * (g.MAIN_ENGINE_Y_LOCATION / g.SCALE + 2 * dispersion[0])
                  - side[1] * dispersion[1])
            impulse_pos = (lander.position[0] + ox, lander.position[1] + oy)
            lander.ApplyLinearImpulse(
                (-ox * g.MAIN_ENGINE_POWER * m_power, -oy * g.MAIN_ENGINE_POWER * m_power),
                impulse_pos, True,
            )
        if action in (1, 3):
            direction = action - 2
            s_power = 1.0
            ox = tip[0] * dispersion[0] + side[0] * (
                3 * dispersion[1] + direction * g.SIDE_ENGINE_AWAY / g.SCALE
            )
            oy = -tip[1] * dispersion[0] - side[1] * (
                3 * dispersion[1] + direction * g.SIDE_ENGINE_AWAY / g.SCALE
            )
            impulse_pos = (
                lander.position[0] + ox - tip[0] * 17 / g.SCALE,
                lander.position[1] + oy + tip[1] * g.SIDE_ENGINE_HEIGHT / g.SCALE,
            )
            lander.ApplyLinearImpulse(
                (-ox * g.SIDE_ENGINE_POWER * s_power, -oy * g.SIDE_ENGINE_POWER * s_power),
                impulse_pos, True,
            )
        self.world.Step(1.0 / g.FPS, 6 * 30, 2 * 30)

    def surface(self) -> list[float]:
        """The surface heights at the 11 chunks (the smoothed heights ``reset`` drew, or
        the rebuilt ones)."""
        heights = [poly[0][1] for poly in self.sky_polys]
        heights.append(self.sky_polys[-1][1][1])
        return [float(h) for h in heights]

    def _rebuild_surface(self) -> None:
        heights = (
            list(self.surface_override) if self.surface_override is not None else self.surface()
        )
        if self.helipad_override is not None:
            self.helipad_y = self.helipad_override
        self.world.DestroyBody(self.moon)
        self.moon = self.world.CreateStaticBody(shapes=edgeShape(vertices=[(0, 0), (W, 0)]))
        self.sky_polys = []
        # one fixture definition for all edges: what CreateEdgeFixture(vertices=..,
        # density=0, friction=0.1) builds for each, without its keyword machinery
        edge = fixtureDef(shape=edgeShape(vertices=[(0, 0), (1, 0)]), density=0, friction=0.1)
        for i in range(CHUNKS - 1):
            p1 = (CHUNK_X[i], heights[i])
            p2 = (CHUNK_X[i + 1], heights[i + 1])
            edge.shape.vertices = [p1, p2]
            self.moon.CreateFixture(edge)
            self.sky_polys.append([p1, p2, (p2[0], H), (p1[0], H)])
        self.moon.color1 = (0.0, 0.0, 0.0)
        self.moon.color2 = (0.0, 0.0, 0.0)

    def agent_bodies(self) -> tuple[Any, ...]:
        return (self.lander, *self.legs)

    def body_trace(self) -> tuple[Any, ...]:
        """Everything physical about the lander and legs, for exact trajectory checks."""
        legs = self.legs
        return bodies_trace(self.game_over, (self.lander, *legs),
                            (legs[0].ground_contact, legs[1].ground_contact), awake=True)


class LunarLanderSimulator(Box2DReplay):
    """LunarLander-v3 with discrete actions (0 noop, 1 left, 2 main, 3 right). Success:
    the lander comes to rest; failure: body contact or off-screen; truncation:
    ``max_steps`` steps from the state. The engine uses it as ``LunarLanderAdapter``."""

    schema = SCHEMA
    max_steps = MAX_STEPS
    gamma = 0.99
    env_class = ReplayLander
    state_class = LanderState
    json_model = _StateJSON
    name = "LunarLander"
    body = "lander"
    terrain_points = CHUNKS
    probe_action = 0
    # the surface is set exactly by construction and helipad_y is derived from it
    # (checked in layout_from_diff): nothing for the realised-view check to find
    check_realised_view = False

    def __init__(self) -> None:
        super().__init__()
        self._searcher: LandingSearch | None = None

    def helpers(self) -> dict[str, Any]:
        """``raise_limit(x)``: how high a raised surface may lie at ``x`` and still leave
        the lander room to right itself and brake (``envs.lunar_lander.guards``)."""
        return {"raise_limit": raise_limit}

    def configure(self, env: ReplayLander, layout: dict[str, Any] | None) -> None:
        env.surface_override = None if layout is None else layout["terrain"]
        env.helipad_override = None if layout is None else layout["helipad_y"]

    def outcome(self, env: ReplayLander, obs: np.ndarray, reward: float, terminated: bool,
                truncated: bool) -> Outcome | None:
        """φ first: a crash or leaving the screen is a failure even if the body also sleeps."""
        if env.game_over or abs(float(obs[0])) >= 1.0:
            return Outcome.FAILURE
        if not env.lander.awake:
            return Outcome.SUCCESS
        return None

    def snapshot(self, env: ReplayLander) -> View:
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

    def layout_from_diff(self, state: Recipe, diff: ViewDiff) -> dict[str, Any]:
        """The surface heights may change, and the helipad with them if it stays level;
        ``helipad_y`` follows the pad (``PAD_FACTOR``): a view leaves it as it was or
        sets it to that value."""
        heights = [float(t["height"]) for t in diff.new["terrain"]]
        old = [t["height"] for t in diff.old["terrain"]]
        pad = [heights[i] for i in HELIPAD_CHUNKS]
        if max(pad) - min(pad) > _PAD_TOL:
            raise CandidateRejected("the helipad (terrain[4..6]) must stay level")
        pad_moved = pad != [old[i] for i in HELIPAD_CHUNKS]
        was = diff.old["helipad_y"]
        helipad_y = pad[1] / PAD_FACTOR if pad_moved else was
        asked = diff.new["helipad_y"]
        if asked != was and not math.isclose(asked, helipad_y, rel_tol=0.0, abs_tol=_PAD_TOL):
            raise CandidateRejected(
                f"helipad_y {asked:.6f} disagrees with the pad surface "
                f"(terrain[4..6].height / {PAD_FACTOR} = {helipad_y:.6f})"
            )
        recorded = (self.recipe_layout(state) or {}).get("helipad_y")
        keep = pad_moved or recorded is not None
        return {"terrain": heights, "helipad_y": helipad_y if keep else None}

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


class LunarLanderAdapter(KeepCheckedSwitch, wrapper_class(LunarLanderSimulator)):  # type: ignore[misc]
    """``LunarLanderSimulator`` as an ``EnvAdapter``: what specs name, the engine builds
    and the tests hold (``from_view`` validates against the schema, then ``apply_diff``)."""


__all__ = ["PAD_FACTOR", "LanderState", "LunarLanderAdapter", "LunarLanderSimulator",
           "ReplayLander"]
