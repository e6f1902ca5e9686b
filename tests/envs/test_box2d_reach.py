"""The probe-step test of the Box2D replay layer: a terrain piece counts as changed
when either the candidate or the original lacks it, so a piece the edit took away from
under the lander makes the probe step run, wherever the edited copy of it lies."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import Box2D
from hypothesis import given, settings
from hypothesis import strategies as st

from envs.box2d_replay import may_touch_changed_terrain, static_boxes


@dataclass
class _World:
    world: Any
    lander: Any

    def agent_bodies(self) -> list[Any]:
        return [self.lander]


def _world(pieces: list[tuple[float, float, float, float]]) -> _World:
    world = Box2D.b2World(gravity=(0, -10))
    ground = world.CreateStaticBody()
    for x1, y1, x2, y2 in pieces:
        ground.CreateEdgeFixture(vertices=[(x1, y1), (x2, y2)])
    lander = world.CreateDynamicBody(position=(10.0, 3.0))
    lander.CreatePolygonFixture(box=(0.5, 0.5), density=1.0)
    return _World(world, lander)


FAR = (0.0, 0.0, 1.0, 0.0)
UNDER = (9.0, 2.4, 11.0, 2.4)  # 0.1 below the lander's box


def test_a_piece_taken_from_under_the_lander_is_a_change() -> None:
    original = _world([FAR, UNDER])
    lowered_far_below = _world([FAR, (9.0, -8.0, 11.0, -8.0)])
    assert may_touch_changed_terrain(lowered_far_below, static_boxes(original))
    removed = _world([FAR])
    assert may_touch_changed_terrain(removed, static_boxes(original))


def test_a_piece_added_under_the_lander_is_a_change_and_an_identical_world_is_not() -> None:
    original = _world([FAR])
    assert may_touch_changed_terrain(_world([FAR, UNDER]), static_boxes(original))
    assert not may_touch_changed_terrain(_world([FAR]), static_boxes(original))


@settings(max_examples=40, deadline=None, derandomize=True)
@given(dy=st.floats(-30.0, 30.0), far_dx=st.floats(5.0, 40.0))
def test_an_edit_far_from_the_lander_needs_no_probe(dy: float, far_dx: float) -> None:
    """A piece moved anywhere far from the lander (both its places out of reach) is no
    reason to run the probe step; one moved from under it always is."""
    piece = (10.0 + far_dx, 0.0, 11.0 + far_dx, 0.0)
    moved = (piece[0], dy, piece[2], dy)
    original = _world([UNDER, piece])
    assert not may_touch_changed_terrain(_world([UNDER, moved]), static_boxes(original))
    shifted_under = (UNDER[0], UNDER[1] + dy - 40.0, UNDER[2], UNDER[3] + dy - 40.0)
    assert may_touch_changed_terrain(_world([shifted_under, piece]), static_boxes(original))
