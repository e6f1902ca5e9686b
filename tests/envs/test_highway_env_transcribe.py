"""The transcription of own-Highway states into highway-env scenes: scaling facts, the
action mapping's lane orientation, the re-entry rule, and metamorphic consistency."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from highway_env.vehicle.kinematics import Vehicle

from envs.highway.adapter import HighwayAdapter
from envs.highway.dynamics import Action, HighwayState, make_state, random_initial_state
from envs.highway_env import crosscheck as cc
from envs.highway_env.transcribe import (
    CRASH,
    DEFAULT,
    META_ACTIONS,
    SUCCESS,
    HighwayEnvScene,
    Transcription,
    run_highway_env,
    run_own,
)
from pifuzz_dsl.compiler.runtime import Rejected, compile_file

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("lane", [0, 1])
@pytest.mark.parametrize("speed", [2, 3, 4])
@pytest.mark.parametrize("action", [Action.KEEP, Action.SPEED_UP, Action.SLOW_DOWN])
def test_empty_road_succeeds_at_the_own_step(lane: int, speed: int, action: Action) -> None:
    state = make_state((lane, 11 + 7 * speed, speed), [])
    own = run_own(state, 0, [action] * 50)
    he = run_highway_env(state, 0, [action] * 50)
    assert own.outcome == he.outcome == SUCCESS
    assert he.steps == own.steps


def test_scaling_numbers() -> None:
    tr = DEFAULT
    assert (tr.cell_m, tr.step_s, tr.frames) == (6.0, 1.0, 15)
    assert [tr.speed_mps(v) for v in (1, 2, 3, 4, 5)] == [12.0, 18.0, 24.0, 30.0, 36.0]
    assert tr.speed_mps(5) <= Vehicle.MAX_SPEED  # the fast lane keeps its speed
    assert Vehicle.LENGTH < tr.cell_m  # cars in adjacent cells do not touch
    with pytest.raises(ValueError, match="MAX_SPEED"):
        Transcription(cell_m=8.0)


@pytest.mark.parametrize("gap", [1, 2, 3, 5, 7])
def test_slow_car_ahead_and_keep_crash_at_the_same_step(gap: int) -> None:
    state = make_state((1, 11, 2), [(1, 11 + gap, 1)])
    own = run_own(state, 0, [Action.KEEP] * 50)
    he = run_highway_env(state, 0, [Action.KEEP] * 50)
    assert own.outcome == he.outcome == CRASH
    assert own.steps == he.steps == gap  # the agent gains one cell per step on the car
    assert he.crash_cause == "collision"


def test_adjacent_cells_do_not_touch() -> None:
    # same speed, one cell ahead and one behind, for a whole run: no contact in either
    state = make_state((1, 11, 2), [(1, 12, 2), (1, 10, 2)])
    own = run_own(state, 0, [Action.KEEP] * 50)
    he = run_highway_env(state, 0, [Action.KEEP] * 50)
    assert own.outcome == he.outcome == SUCCESS and own.steps == he.steps


def test_action_mapping_and_lane_orientation() -> None:
    assert META_ACTIONS == {
        Action.KEEP: "IDLE", Action.SPEED_UP: "FASTER", Action.SLOW_DOWN: "SLOWER",
        Action.CHANGE_LEFT: "LANE_LEFT", Action.CHANGE_RIGHT: "LANE_RIGHT",
    }
    scene = HighwayEnvScene(make_state((1, 20, 2), []), 0)
    lane0 = scene.network.get_lane(("0", "1", 0))
    lane1 = scene.network.get_lane(("0", "1", 1))
    assert scene.lateral(scene.ego) == pytest.approx(1.0)
    assert lane0.start[1] < lane1.start[1]  # highway-env lane 0 is the leftmost (y = 0)
    scene.step(Action.CHANGE_LEFT)
    scene.step(Action.KEEP)
    assert scene.ego.target_lane_index[2] == 0
    assert scene.lateral(scene.ego) == pytest.approx(0.0, abs=0.05)
    own = run_own(make_state((1, 20, 2), []), 0, [Action.CHANGE_LEFT, Action.KEEP])
    assert own.ego_track[-1][1] == 0.0  # own CHANGE_LEFT also ends in lane 0
    scene.step(Action.CHANGE_RIGHT)
    scene.step(Action.KEEP)
    assert scene.ego.target_lane_index[2] == 1


@pytest.mark.parametrize(("lane", "action"), [(0, Action.CHANGE_LEFT), (1, Action.CHANGE_RIGHT)])
def test_a_lane_change_off_the_road_crashes_in_both(lane: int, action: Action) -> None:
    state = make_state((lane, 30, 3), [])
    own = run_own(state, 0, [action])
    he = run_highway_env(state, 0, [action])
    assert own.outcome == he.outcome == CRASH and own.steps == he.steps == 1
    assert own.crash_cause == he.crash_cause == "off_road"
    lenient = run_highway_env(state, 0, [action] * 50, replace(DEFAULT, offroad_is_crash=False))
    assert lenient.outcome == SUCCESS  # highway-env itself clips the lane change


def test_speed_changes_keep_pace_with_the_own_agent() -> None:
    state = make_state((1, 11, 2), [])
    actions = [Action.SPEED_UP, Action.SPEED_UP, Action.SLOW_DOWN, Action.CHANGE_LEFT,
               Action.SPEED_UP, Action.CHANGE_RIGHT] + [Action.KEEP] * 40
    own = run_own(state, 0, actions)
    he = run_highway_env(state, 0, actions)
    assert own.steps == he.steps
    for (own_cell, own_lane), (he_cell, he_lane) in zip(own.ego_track, he.ego_track,
                                                         strict=True):
        assert abs(own_cell - he_cell) < 0.01  # speed changes apply at once, as in the own
        if abs(he_lane - round(he_lane)) < 0.05:
            assert round(he_lane) == own_lane


def test_reentries_follow_the_own_draws() -> None:
    rng = np.random.default_rng(4)
    checked = 0
    for _ in range(40):
        s = random_initial_state(rng)
        seed = int(rng.integers(0, 2**63))
        own = run_own(s, seed, [Action.KEEP] * 50)
        he = run_highway_env(s, seed, [Action.KEEP] * 50)
        assert own.outcome == he.outcome and own.steps == he.steps
        assert own.entries == he.entries
        checked += len(own.entries)
    assert checked > 0


def _relax_fn() -> cc.RelaxFn:
    op = next(o for o in compile_file(ROOT / "specs" / "highway.relax").relaxations
              if o.name == "remove_car_ahead")
    adapter = HighwayAdapter()
    helpers = adapter.helpers()

    def relax(state: HighwayState, rng: np.random.Generator) -> HighwayState | None:
        out = op.apply(adapter.to_view(state), rng, helpers)
        return None if isinstance(out, Rejected) else adapter.from_view(state, out.view)

    return relax


def test_own_highway_is_metamorphically_consistent() -> None:
    """remove_car_ahead never turns a success into a failure in the own Highway (a sample
    of 150 states × 3 scripted sequences), nor in highway-env on a smaller sample."""
    relax = _relax_fn()
    rng = np.random.default_rng(11)
    cases = cc.sample_cases(150, rng)
    comparisons = [
        cc.Comparison(case, kind, actions, run_own(case.state, case.seed, actions),
                      run_own(case.state, case.seed, actions))
        for case, kind, actions in cc.sequences_for(cases, rng, None)
    ]
    result = cc.check_consistency(comparisons, relax, rng, simulators=("own",))
    assert result.pairs > 100 and result.premises["own"] > 50
    assert result.violations["own"] == []

    small = cc.sample_cases(16, np.random.default_rng(12))
    jobs = cc.sequences_for(small, np.random.default_rng(13), None)
    both = cc.check_consistency([cc.compare(*job) for job in jobs], relax,
                                np.random.default_rng(14))
    assert both.premises["highway_env"] > 0
    assert both.violations == {"own": [], "highway_env": []}
