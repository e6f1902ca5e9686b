"""The Box2D layer of the replay base: what LunarLander and BipedalWalker share.

Box2D worlds cannot be copied (``copy.deepcopy`` and pickle silently return an empty,
never-reset env) and setting body states by hand is only approximate (about 1e-5 on
LunarLander; it diverges on BipedalWalker), so both domains restore a state by replay:
`pifuzz_dsl.domain.replay.ReplayAdapter` owns the recipes, re-seeding, the check that an
edit leaves the replayed prefix unchanged, parked simulators and batched rollouts. This
module adds only what is particular to Box2D terrain:

* the trace compared step by step is the agent's bodies (``body_trace``), not the
  observation: a lowered surface the lander never touched changes the observed height
  but not the flight;
* the probe step past the prefix is needed only where the agent could reach a changed
  terrain piece within one world step (`may_touch_changed_terrain`, an AABB reach test
  from Box2D's per-step motion bounds); elsewhere the checked simulator is parked;
* the body state is a result (the schema marks it read-only), and so is the start:
  ``reset`` runs one world step of its own, so step 0 is compared for every candidate;
* replayed prefix steps run the physics alone (``replay_physics`` of the env: the
  engine impulses or motor settings and the world step, without observation, reward or
  BipedalWalker's ten lidar ray casts), all but the last, which is a full step;
* the layout is the terrain (plus a domain's own fields, such as the helipad height),
  rebuilt inside every ``reset``; a state's JSON keeps its original form (``reset_seed``,
  ``terrain``, the domain's fields, ``actions``, ``reseeds``), so old campaigns load.

A domain supplies its replay env (``env_class``: a gymnasium env with ``body_trace()``,
``agent_bodies()`` and ``replay_physics(action)`` that applies ``configure``'s overrides
inside ``reset``), its view (``snapshot``), outcomes and the JSON model of its recipe.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Hashable, Iterable
from typing import Any, ClassVar

import Box2D
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from pifuzz_dsl.domain.replay import Recipe, ReplayAdapter
from pifuzz_dsl.domain.wrapper import NarrowEnvAdapter

CONTACT_SKIN = 0.25
"""World units beyond Box2D's per-step motion bounds within which a changed terrain piece
counts as near: both fat AABB margins (2 × 0.1), the polygon skin (0.01) and slack."""
RECIPE_FIELDS = ("reset_seed", "actions", "reseeds")
"""The JSON fields of every recipe; a model's other fields are the layout."""

Box = tuple[float, float, float, float]


def _boxes(body: Any) -> list[Box]:
    boxes = []
    for fixture in body.fixtures:
        for child in range(fixture.shape.childCount):
            aabb = fixture.GetAABB(child)
            boxes.append(
                (aabb.lowerBound.x, aabb.lowerBound.y, aabb.upperBound.x, aabb.upperBound.y)
            )
    return boxes


def static_boxes(env: Any) -> Counter[Box]:
    """The terrain's pieces as bounding boxes (a multiset): what a terrain edit changes."""
    return Counter(
        box for body in env.world.bodies if body.type == Box2D.b2_staticBody
        for box in _boxes(body)
    )


def may_touch_changed_terrain(env: Any, reference: Counter[Box]) -> bool:
    """Could the agent's bodies reach a terrain piece that differs from ``reference``
    within one world step? Box2D moves a body at most ``b2_maxTranslation`` and turns it
    at most ``b2_maxRotation`` per step, so a fixture's box grown by that motion (plus
    the contact margins) bounds everything it can touch. ``False`` proves the probe step
    past the prefix would match the original's; ``True`` only means it has to be run.
    A piece differs when either side lacks it: one the edit added, and one of the
    original's the edit took away (a lowered chunk the lander was about to touch is no
    longer there, wherever its lowered copy lies)."""
    boxes = static_boxes(env)
    changed = list(((boxes - reference) + (reference - boxes)).elements())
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


def bodies_trace(game_over: bool, bodies: Iterable[Any], contacts: tuple[bool, ...],
                 awake: bool = False) -> tuple[Any, ...]:
    """Everything physical about ``bodies`` (position, angle, velocities, and whether each
    is awake when ``awake``), with the episode's ``game_over`` flag and the legs' ground
    contacts: equal traces mean the same trajectory, bit for bit. (Called after every
    replayed step of a checked candidate, so it builds one list and no generators.)"""
    items: list[Any] = [game_over]
    for body in bodies:
        items += (tuple(body.position), body.angle, tuple(body.linearVelocity),
                  body.angularVelocity)
        if awake:
            items.append(body.awake)
    items += contacts
    return tuple(items)


class TerrainRecipeJSON(BaseModel):
    """The campaign-store form of a Box2D recipe (validated at the boundary): the form
    the adapters wrote before the replay base, kept so that old campaigns load. A domain
    subclasses it to add its own layout fields."""

    model_config = ConfigDict(extra="forbid")
    reset_seed: int = Field(ge=0)
    terrain: list[float] | None = None
    actions: list[Any] = Field(default_factory=list)
    reseeds: list[tuple[int, int]] = Field(default_factory=list)


class Box2DReplay(ReplayAdapter):
    """`ReplayAdapter` of a Box2D env whose terrain is the layout (see the module doc)."""

    env_class: ClassVar[type]
    """The replay env; built with ``render_mode`` (``None`` or ``"rgb_array"``)."""
    json_model: ClassVar[type[TerrainRecipeJSON]] = TerrainRecipeJSON
    body: ClassVar[str]
    """The view key of the agent's read-only body state, also its name in messages."""
    terrain_points: ClassVar[int]
    """How many heights a recipe's terrain has."""
    start_is_editable = False
    quiet_replay = True
    """Both envs step their physics alone on replay (``replay_physics``); the trace reads
    the bodies."""

    def make_env(self, layout: dict[str, Any] | None, render_mode: str | None) -> Any:
        return self.env_class(render_mode=render_mode)

    def trace(self, env: Any, *_: Any) -> Hashable:
        return env.body_trace()

    def reference_info(self, env: Any) -> Counter[Box]:
        return static_boxes(env)

    def probe_needed(self, env: Any, reference: Counter[Box]) -> bool:
        return may_touch_changed_terrain(env, reference)

    def diverged_reason(self, step: int, prefix: int) -> str:
        return (f"the {self.body} touched the changed terrain at world step {step} of the "
                f"{prefix}-step prefix (or would on the next step)")

    def _reference_trace(self, state: Recipe) -> tuple[list[Hashable], Any]:
        """The body trace of ``state``'s prefix plus the probe step, and its terrain's
        pieces (the base's memoised reference, under the name tests know it by)."""
        return self._reference(state)

    def state_vector(self, state: Recipe) -> np.ndarray:
        """The observation (normalised units): the diversity every campaign used."""
        obs = self._cached(state)._obs
        return np.asarray(obs, dtype=np.float64).copy()

    # -- the campaign store: the recipe's original JSON form ---------------------------
    def state_to_json(self, state: Recipe) -> dict[str, Any]:
        layout = self.recipe_layout(state) or {}
        return self.json_model(
            reset_seed=state.reset_seed,
            actions=[list(a) if isinstance(a, tuple) else a for a in state.actions],
            reseeds=[tuple(p) for p in state.reseeds],
            **{k: layout.get(k) for k in self._layout_fields()},
        ).model_dump()

    def state_from_json(self, data: Any) -> Recipe:
        try:
            parsed = self.json_model.model_validate(data)
        except ValidationError as err:
            raise ValueError(f"not a {self._name()} state: {err}") from None
        if parsed.terrain is not None and len(parsed.terrain) != self.terrain_points:
            raise ValueError(
                f"not a {self._name()} state: terrain needs {self.terrain_points} heights"
            )
        layout = {k: getattr(parsed, k) for k in self._layout_fields()}
        state = self.state_class(
            reset_seed=parsed.reset_seed,
            actions=tuple(self._action_from_json(a, i) for i, a in enumerate(parsed.actions)),
            reseeds=tuple((int(i), int(r)) for i, r in parsed.reseeds),
        )
        edited = any(v is not None for v in layout.values())
        try:
            return self.with_layout(state, layout if edited else None)
        except ValueError as err:  # a NaN or an infinity in the terrain
            raise ValueError(f"not a {self._name()} state: {err}") from None

    @classmethod
    def _layout_fields(cls) -> tuple[str, ...]:
        return tuple(k for k in cls.json_model.model_fields if k not in RECIPE_FIELDS)


class KeepCheckedSwitch(NarrowEnvAdapter):
    """An `EnvAdapter` wrapper whose ``keep_checked_simulators`` is its replay adapter's,
    so that a benchmark that turns parking off on the engine's adapter really does."""

    @property
    def keep_checked_simulators(self) -> bool:
        return bool(self.inner.keep_checked_simulators)  # type: ignore[attr-defined]

    @keep_checked_simulators.setter
    def keep_checked_simulators(self, value: bool) -> None:
        self.inner.keep_checked_simulators = value  # type: ignore[attr-defined]


__all__ = [
    "CONTACT_SKIN",
    "Box2DReplay",
    "KeepCheckedSwitch",
    "TerrainRecipeJSON",
    "bodies_trace",
    "may_touch_changed_terrain",
    "static_boxes",
]
