"""BipedalWalker-v3 adapter: exact restore by replay, terrain profile as a scenario parameter.

Box2D worlds cannot be copied and setting the walker's bodies by hand diverges (contacts,
joints), so a state is a *recipe*: the reset seed, the terrain heights (``None``: as
drawn by ``reset``), the action prefix, and the points where the engine re-seeded the
environment. ``set_state`` replays it, bit-identically in any process
(``envs.box2d_replay`` holds the replay machinery this module shares with LunarLander).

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

from dataclasses import dataclass, field
from typing import Any

import Box2D
import numpy as np
from gymnasium.envs.box2d.bipedal_walker import BipedalWalker
from pydantic import BaseModel, ConfigDict, Field

from envs.bipedal_walker.schema import FINISH_X, SCHEMA, TERRAIN_LENGTH, TERRAIN_X, H
from envs.box2d_replay import BATCH_WORKERS as BATCH_WORKERS
from envs.box2d_replay import TRACE_CACHE as TRACE_CACHE
from envs.box2d_replay import ReplayAdapter
from pifuzz_dsl.engine.adapter import CandidateRejected, Outcome, View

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

    def agent_bodies(self) -> tuple[Any, ...]:
        return (self.hull, *self.legs)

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


class BipedalWalkerAdapter(ReplayAdapter):
    """``EnvAdapter`` for BipedalWalker-v3 (normal terrain, continuous 4-d actions).
    Success: the hull passes ``FINISH_X``; failure: hull contact or ``x < 0``;
    truncation: ``max_steps`` steps from the state."""

    schema = SCHEMA
    max_steps = MAX_STEPS
    gamma = 0.99
    env_class = ReplayWalker
    state_class = WalkerState
    json_model = _StateJSON
    env_name = "BipedalWalker"
    body = "walker"
    # Measured: actions differing by 7e-7 between batch sizes 1 and 16 turned a won run into
    # a fall at step 421, so the policy is asked one observation at a time.
    batch_policy_calls = False
    terrain_points = TERRAIN_LENGTH
    probe_action = PROBE_ACTION

    # -- the domain ---------------------------------------------------------------------
    @staticmethod
    def _configure(env: ReplayWalker, state: WalkerState) -> None:
        env.terrain_override = state.terrain

    _replay_action = staticmethod(_canonical)
    _sim_action = staticmethod(_canonical)

    @staticmethod
    def _stored_action(action: np.ndarray) -> Action:
        return tuple(float(v) for v in action)  # type: ignore[return-value]

    @staticmethod
    def _outcome(env: ReplayWalker, obs: np.ndarray) -> Outcome | None:
        """φ first: hull contact or walking off the left edge is a failure."""
        x = float(env.hull.position.x)
        if env.game_over or x < 0:
            return Outcome.FAILURE
        if x > FINISH_X:
            return Outcome.SUCCESS
        return None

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

    def _terrain_candidate(self, state: WalkerState, view: View, base: View) -> WalkerState | None:
        """Any terrain height may change within the schema's bounds; the x grid is fixed."""
        terrain = view["terrain"]
        if any(t["x"] != x for t, x in zip(terrain, TERRAIN_X, strict=True)):
            raise CandidateRejected("terrain[i].x is read-only (the profile's x grid is fixed)")
        heights = tuple(float(t["y"]) for t in terrain)
        if heights == tuple(b["y"] for b in base["terrain"]):
            return None
        if not all(0.0 <= y <= H for y in heights):
            raise CandidateRejected(f"a terrain height left the schema's bounds 0..{H:.3f}")
        return WalkerState(
            reset_seed=state.reset_seed,
            terrain=heights,
            actions=state.actions,
            reseeds=state.reseeds,
        )

    @staticmethod
    def _json_fields(state: WalkerState) -> dict[str, Any]:
        return {"actions": [tuple(a) for a in state.actions]}

    def _state_fields(self, parsed: _StateJSON) -> dict[str, Any]:
        return {"actions": tuple(tuple(float(v) for v in a) for a in parsed.actions)}
