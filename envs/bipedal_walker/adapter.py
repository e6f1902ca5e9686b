"""BipedalWalker-v3 adapter: exact restore by replay, terrain profile as a scenario parameter.

A state is a replay recipe (``envs.box2d_replay`` on ``pifuzz_dsl.domain.replay``): the
reset seed, the terrain heights (``None``: as drawn by ``reset``), the action prefix and
the points where the engine re-seeded the environment. The schema
(``envs/bipedal_walker/schema.py``) marks the walker and the terrain's x read-only and
bounds the heights, so any edit that reaches ``apply_diff`` is a valid profile; whether
the walker touched the change is the replay base's trace check.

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
from collections.abc import Sequence
from typing import Any

import Box2D
import numpy as np
from gymnasium.envs.box2d import bipedal_walker as gym_walker
from gymnasium.envs.box2d.bipedal_walker import BipedalWalker

from envs.bipedal_walker.schema import FINISH_X, SCHEMA, TERRAIN_LENGTH
from envs.box2d_replay import Box2DReplay, KeepCheckedSwitch, bodies_trace
from pifuzz_dsl.domain import Recipe, ViewDiff
from pifuzz_dsl.domain.wrapper import wrapper_class
from pifuzz_dsl.engine.adapter import Outcome, View

MAX_STEPS = 1600
"""BipedalWalker-v3's time limit, used as the horizon of a run from any state."""
TERRAIN_DRAWS_KEPT = 64
"""Reset seeds whose terrain draws ``ReplayWalker`` keeps (a pool state's candidates all
replay one reset seed)."""
_TERRAIN_DRAWS: dict[int, tuple[list[Any], list[Any], dict[str, Any]]] = {}


class WalkerState(Recipe):
    """A BipedalWalker recipe; its layout is ``{"terrain": the 200 heights}`` (``None``:
    the drawn ones), its actions four float32 values each (stored as Python floats)."""


class ReplayWalker(BipedalWalker):
    """gymnasium's BipedalWalker with a fresh world per reset and terrain edges built
    from given or drawn heights."""

    def __init__(self, render_mode: str | None = None) -> None:
        super().__init__(render_mode=render_mode, hardcore=False)
        self.terrain_override: Sequence[float] | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self._destroy()
        self.world = Box2D.b2World()
        self._reset_seed = seed
        return super().reset(seed=seed, options=options)

    def _generate_terrain(self, hardcore: bool) -> None:
        # gymnasium's terrain is drawn first after the reset seeds the generator, so the
        # drawn heights and the generator's state after them are a function of the seed:
        # kept per seed, a replay of the same seed sets both instead of drawing again
        # (the draws ran in a scratch world anyway, which the real world never sees)
        seed = getattr(self, "_reset_seed", None)
        kept = None if seed is None or hardcore else _TERRAIN_DRAWS.get(seed)
        if kept is None:
            real_world = self.world
            self.world = Box2D.b2World()
            try:
                super()._generate_terrain(hardcore)
            finally:
                self.world = real_world
            if seed is not None and not hardcore:
                while len(_TERRAIN_DRAWS) >= TERRAIN_DRAWS_KEPT:
                    _TERRAIN_DRAWS.pop(next(iter(_TERRAIN_DRAWS)))
                _TERRAIN_DRAWS[seed] = (list(self.terrain_x), list(self.terrain_y),
                                        copy.deepcopy(self.np_random.bit_generator.state))
        else:
            xs, ys, after = kept
            self.terrain_x, self.terrain_y = list(xs), list(ys)
            self.np_random.bit_generator.state = copy.deepcopy(after)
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

    def replay_physics(self, action: np.ndarray) -> None:
        """``step`` for a replayed prefix step whose outputs nobody reads: the same motor
        settings (the same float operations as gymnasium's ``step``) and the same world
        step, without the ten lidar ray casts, the observation and the reward. Ray casts
        only read the world. A full ``step`` must follow before an observation or a reward
        is read (the replay base makes the last prefix step a full one)."""
        if self.render_mode is not None:
            self.step(action)
            return
        assert self.hull is not None
        g = gym_walker
        joints = self.joints
        for j, speed in enumerate((g.SPEED_HIP, g.SPEED_KNEE, g.SPEED_HIP, g.SPEED_KNEE)):
            joints[j].motorSpeed = float(speed * np.sign(action[j]))
            joints[j].maxMotorTorque = float(g.MOTORS_TORQUE * np.clip(np.abs(action[j]), 0, 1))
        self.world.Step(1.0 / g.FPS, 6 * 30, 2 * 30)

    def agent_bodies(self) -> tuple[Any, ...]:
        return (self.hull, *self.legs)

    def body_trace(self) -> tuple[Any, ...]:
        """Everything physical about hull and legs, for exact trajectory checks."""
        legs = self.legs
        return bodies_trace(self.game_over, (self.hull, *legs),
                            (legs[1].ground_contact, legs[3].ground_contact))


class BipedalWalkerSimulator(Box2DReplay):
    """BipedalWalker-v3 (normal terrain, continuous 4-d actions). Success: the hull passes
    ``FINISH_X``; failure: hull contact or ``x < 0``; truncation: ``max_steps`` steps
    from the state. The engine uses it as ``BipedalWalkerAdapter``."""

    schema = SCHEMA
    max_steps = MAX_STEPS
    gamma = 0.99
    env_class = ReplayWalker
    state_class = WalkerState
    name = "BipedalWalker"
    body = "walker"
    terrain_points = TERRAIN_LENGTH
    probe_action = np.zeros(4, dtype=np.float32)
    # Measured: actions differing by 7e-7 between batch sizes 1 and 16 turned a won run into
    # a fall at step 421, so the policy is asked one observation at a time.
    batch_policy_calls = False

    def configure(self, env: ReplayWalker, layout: dict[str, Any] | None) -> None:
        env.terrain_override = None if layout is None else layout["terrain"]

    def outcome(self, env: ReplayWalker, obs: np.ndarray, reward: float, terminated: bool,
                truncated: bool) -> Outcome | None:
        """φ first: hull contact or walking off the left edge is a failure."""
        x = float(env.hull.position.x)
        if env.game_over or x < 0:
            return Outcome.FAILURE
        if x > FINISH_X:
            return Outcome.SUCCESS
        return None

    def snapshot(self, env: ReplayWalker) -> View:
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

    def layout_from_diff(self, state: Recipe, diff: ViewDiff) -> dict[str, Any]:
        """Any terrain height may change (the schema bounds it; the x grid is read-only)."""
        return {"terrain": [float(t["y"]) for t in diff.new["terrain"]]}


class BipedalWalkerAdapter(KeepCheckedSwitch, wrapper_class(BipedalWalkerSimulator)):  # type: ignore[misc]
    """``BipedalWalkerSimulator`` as an ``EnvAdapter``: what specs name, the engine builds
    and the tests hold (``from_view`` validates against the schema, then ``apply_diff``)."""

    batch_policy_calls = BipedalWalkerSimulator.batch_policy_calls
    """How its batched rollouts ask the policy, readable on the class as before."""


__all__ = ["BipedalWalkerAdapter", "BipedalWalkerSimulator", "ReplayWalker", "WalkerState"]
