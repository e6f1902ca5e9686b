"""The unrelaxations of specs/highway.relax against the dynamics they claim to respect.

The guards of ``add_car_behind`` and ``add_fast_car_ahead`` are arithmetic in the spec;
these tests hold them to the simulator exhaustively: every car ``add_car_behind`` may add
is one the traffic itself may put there (``entry_table``: it cannot catch an agent that
speeds up every step), and every car ``add_fast_car_ahead`` may add never meets the agent,
whatever it does, because it starts ahead of it and is faster than the agent can drive
(right beside the agent, at gap 0, it could: a lane change into its lane meets it)."""

from __future__ import annotations

from pathlib import Path

from envs.highway.adapter import HighwayAdapter
from envs.highway.dynamics import (
    LANE_SPEEDS,
    MAX_SPEED,
    MIN_SPEED,
    REACH,
    Action,
    agent_move,
    crash_scalar,
    entry_table,
    make_state,
)
from pifuzz_dsl.compiler.runtime import compile_file

ROOT = Path(__file__).resolve().parents[2]
SPEC = compile_file(ROOT / "specs" / "highway.relax")
OPS = {op.name: op for op in SPEC.unrelaxations}
ADAPTER = HighwayAdapter(traffic="stochastic")
HELPERS = ADAPTER.helpers()


def accepted(name: str, ego: tuple[int, int, int], lane: int, gap: int) -> bool:
    view = ADAPTER.to_view(make_state(ego, []))
    result = OPS[name].apply(view, None, HELPERS, given=({"lane": lane, "gap": gap}, {}))
    return getattr(result, "kind", None) is None


def test_add_car_behind_adds_only_where_traffic_may_enter() -> None:
    table = entry_table()
    allowed = 0
    for speed in range(MIN_SPEED, MAX_SPEED + 1):
        for cell in range(100):
            for lane in (0, 1):
                for gap in range(1, 21):
                    if accepted("add_car_behind", (1, cell, speed), lane, gap):
                        allowed += 1
                        assert table[speed, LANE_SPEEDS[lane], cell, cell - gap], \
                            (speed, cell, lane, gap)
    assert allowed > 1000  # the guard is not vacuous


def test_a_fast_car_ahead_of_the_agent_is_never_met() -> None:
    """One step from every relative position a fast car may be added at (and may later
    be at: the gap only grows), every agent action and lane: no contact, and the car
    ends the step farther ahead. By induction it is never met."""
    fast = max(LANE_SPEEDS)
    assert fast > MAX_SPEED
    for speed in range(MIN_SPEED, MAX_SPEED + 1):
        for lane in (0, 1):
            for car_lane in (0, 1):
                for delta in range(1, REACH + 1):
                    for action in Action:
                        lane_new, v, off = agent_move(lane, speed, action)
                        if off:
                            continue
                        assert not crash_scalar(50, lane, lane_new, v, [(car_lane, 50 + delta,
                                                                         fast)])
                        assert (50 + delta + fast + 1) - (50 + v + 1) >= delta + 1


def test_add_fast_car_ahead_adds_only_fast_cars_ahead() -> None:
    seen = 0
    for speed in range(MIN_SPEED, MAX_SPEED + 1):
        for cell in range(0, 100, 7):
            for lane in (0, 1):
                for gap in range(0, 21):
                    if accepted("add_fast_car_ahead", (1, cell, speed), lane, gap):
                        seen += 1
                        assert LANE_SPEEDS[lane] > MAX_SPEED and gap >= 1
    assert seen > 100


def test_beside_the_agent_a_fast_car_can_be_met() -> None:
    """Why ``add_fast_car_ahead`` keeps a gap of 1: a lane change meets a car right beside."""
    fast = max(LANE_SPEEDS)
    assert crash_scalar(50, 0, 1, MAX_SPEED, [(1, 50, fast)])
    assert not accepted("add_fast_car_ahead", (0, 50, MAX_SPEED), 0, 0)


def test_a_slow_car_behind_the_agent_is_never_met() -> None:
    slow = min(LANE_SPEEDS)
    assert slow + 1 < MIN_SPEED + 1
    for speed in range(MIN_SPEED, MAX_SPEED + 1):
        for lane in (0, 1):
            for car_lane in (0, 1):
                for delta in range(-REACH, 0):
                    for action in Action:
                        lane_new, v, off = agent_move(lane, speed, action)
                        if not off:
                            assert not crash_scalar(50, lane, lane_new, v,
                                                    [(car_lane, 50 + delta, slow)])
