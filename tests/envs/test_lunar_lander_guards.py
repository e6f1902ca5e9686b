"""LunarLander's raise guard (``envs/lunar_lander/guards.py``): the helper's bounds and
monotonicity over every lander state (hypothesis), what the shipped spec's
``raise_surface`` admits, and the model against the simulator: raised to the most the
guard allows, a simple righting-and-braking controller still stops the descent."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from envs.lunar_lander.adapter import LanderState, LunarLanderAdapter
from envs.lunar_lander.guards import (
    BODY_DEPTH,
    BRAKE_TILT,
    MARGIN,
    effective_tilt,
    raise_limit,
    recovery,
    wrapped,
)
from envs.lunar_lander.schema import CHUNK_X, VX_MAX, VY_MAX, H
from pifuzz_dsl.compiler.compile import compile_path
from pifuzz_dsl.compiler.runtime import Applied, load_ir
from pifuzz_dsl.engine.adapter import CandidateRejected, Outcome

SPEC = Path(__file__).resolve().parents[2] / "specs" / "lunar_lander.relax"

landers = st.fixed_dictionaries({
    "x": st.floats(0.0, 20.0),
    "y": st.floats(0.0, 20.0),
    "vx": st.floats(-VX_MAX, VX_MAX),
    "vy": st.floats(-VY_MAX, VY_MAX),
    "angle": st.floats(-6.28, 6.28),
    "angular_velocity": st.floats(-10.0, 10.0),
})


def view_of(lander: dict, heights: list[float] | None = None) -> dict:
    heights = heights if heights is not None else [3.3] * len(CHUNK_X)
    return {"lander": lander,
            "terrain": [{"x": x, "height": h} for x, h in zip(CHUNK_X, heights, strict=True)]}


@settings(max_examples=150, deadline=None)
@given(landers, st.floats(0.0, 20.0))
def test_the_limit_lies_in_the_world(lander: dict, x: float) -> None:
    limit = raise_limit(view_of(lander), x)
    assert 0.0 <= limit <= H


@settings(max_examples=150, deadline=None)
@given(landers, st.floats(0.0, 20.0), st.floats(0.0, 5.0), st.floats(0.0, 5.0))
def test_more_height_never_lowers_and_faster_descent_never_raises_the_limit(
    lander: dict, x: float, up: float, faster: float
) -> None:
    base = raise_limit(view_of(lander), x)
    higher = dict(lander, y=lander["y"] + up)
    assert raise_limit(view_of(higher), x) >= base - 1e-9 or base == H
    falling = dict(lander, vy=lander["vy"] - faster)
    need, reach = recovery(lander)
    need2, reach2 = recovery(falling)
    assert need2 >= need - 1e-9
    assert reach2 >= reach - 1e-9


def test_a_hovering_lander_keeps_only_its_body_and_margin_under_it() -> None:
    lander = {"x": 10.0, "y": 6.0, "vx": 0.0, "vy": 0.0, "angle": 0.0,
              "angular_velocity": 0.0}
    view = view_of(lander)
    assert math.isclose(raise_limit(view, 10.0), 6.0 - BODY_DEPTH - MARGIN)
    assert raise_limit(view, 0.0) == H  # out of reach: only the world's height


def test_a_lander_tilted_beyond_braking_needs_more_room_the_faster_it_spins() -> None:
    base = {"x": 10.0, "y": 12.0, "vx": 0.0, "vy": -1.0, "angle": 0.0,
            "angular_velocity": 0.0}
    upright, _ = recovery(base)
    tilted, _ = recovery(dict(base, angle=1.0))
    spinning, _ = recovery(dict(base, angle=1.0, angular_velocity=1.5))
    assert upright < tilted < spinning
    assert wrapped(2 * math.pi + 0.1) == pytest.approx(0.1)


@pytest.fixture(scope="module")
def adapter() -> LunarLanderAdapter:
    return LunarLanderAdapter()


@pytest.fixture(scope="module")
def raise_op():
    result = compile_path(SPEC)
    assert result.ok, result.bag
    spec = load_ir(result.ir, reprove=False)
    (op,) = spec.unrelaxations
    return op


def fallen(steps: int, seed: int = 3) -> LanderState:
    return LanderState(reset_seed=seed, actions=(0,) * steps)


def test_the_spec_admits_a_raise_under_a_high_lander_and_none_under_a_falling_one(
    adapter: LunarLanderAdapter, raise_op
) -> None:
    helpers = adapter.helpers()
    rng = np.random.default_rng(0)
    high = adapter.to_view(fallen(5))
    assert isinstance(raise_op.apply(high, rng, helpers), Applied)
    low = adapter.to_view(fallen(60))  # in free fall for over a second, near the ground
    assert low["lander"]["vy"] < -8
    assert not any(isinstance(raise_op.apply(low, rng, helpers), Applied) for _ in range(20))


def _controller(env) -> int:
    """Right the lander with the side engines, then brake with the main engine."""
    lander = env.lander
    angle, spin = wrapped(lander.angle), lander.angularVelocity
    if effective_tilt(angle, spin) > 0.8 * BRAKE_TILT or abs(spin) > 1.0:
        return 3 if angle + 0.3 * spin > 0 else 1
    return 2 if lander.linearVelocity.y < 0 else 0


def test_raised_as_far_as_the_guard_allows_the_lander_can_still_stop(
    adapter: LunarLanderAdapter,
) -> None:
    rng = np.random.default_rng(0)
    checked = 0
    while checked < 8:
        seed, steps = int(rng.integers(1 << 30)), int(rng.integers(10, 90))
        prefix = (tuple(int(a) for a in rng.integers(0, 4, steps)) if rng.random() < 0.5
                  else (0,) * steps)
        state = LanderState(reset_seed=seed, actions=prefix)
        try:
            view = adapter.to_view(state)
        except Exception:  # the prefix ended the episode
            continue
        room = min(raise_limit(view, t["x"]) - t["height"] for t in view["terrain"])
        if room <= 0:
            continue
        raised = copy.deepcopy(view)
        for t in raised["terrain"]:
            t["height"] += room
        try:
            candidate = adapter.from_view(state, raised)
        except CandidateRejected:
            continue
        for run_seed in range(2):
            adapter.set_state(candidate)
            adapter.set_seed(run_seed)
            env = adapter.inner._env.unwrapped
            outcome = None
            for _ in range(400):
                outcome = adapter.step(_controller(env)).outcome
                if outcome is not None or env.lander.linearVelocity.y >= 0:
                    break
            assert outcome is not Outcome.FAILURE, (seed, prefix, room, run_seed)
        checked += 1
