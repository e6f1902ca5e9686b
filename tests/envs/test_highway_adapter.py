"""HighwayAdapter: views and slots, JSON validation, observation == state, outcomes, the
batched path's policy calls. The protocol's rules (exact restore, JSON and view round
trips, batched == one at a time, fresh processes) are checked on every adapter by the
contract suite, tests/engine/test_adapter_contract.py."""

from __future__ import annotations

import numpy as np
import pytest

from envs.highway.adapter import HighwayAdapter, free, lane_speed
from envs.highway.dynamics import EMPTY, MAX_CARS, ON, WAITING, Action, make_state
from envs.highway.observation import (
    AHEAD,
    BEHIND,
    DIST_INDEX,
    LANE_OFFSET,
    OBS_SIZE,
    SPEED_OFFSET,
    WINDOW,
    observe,
)
from pifuzz_dsl.engine.adapter import CandidateRejected, Outcome
from tests.envs.highway_fixtures import fixture_names, load, walked_states


class LookAheadPolicy:
    """A simple batched heuristic: change lane when a car is close ahead, else speed up;
    a per-instance random tie-break table keeps it from being the same policy every time."""

    def __init__(self, seed: int, reach: int = 6) -> None:
        self.reach = reach
        self.noise = np.random.default_rng(seed).integers(0, 5, size=OBS_SIZE)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        lane = obs[:, LANE_OFFSET + 1].astype(np.int64)
        ahead = np.stack(
            [obs[:, k * WINDOW + BEHIND + 1 : k * WINDOW + BEHIND + 1 + self.reach].sum(axis=1)
             for k in range(2)], axis=1)
        blocked = ahead[np.arange(len(obs)), lane] > 0
        change = np.where(lane == 1, Action.CHANGE_LEFT, Action.CHANGE_RIGHT)
        act = np.where(blocked, change, Action.SPEED_UP)
        odd = (obs @ self.noise.astype(np.float32)).astype(np.int64) % 7 == 0
        return np.where(odd, Action.KEEP, act)


def test_observation_equals_the_state() -> None:
    speeds_seen = set()
    for s in [*walked_states(200, seed=1), *(load(n) for n in fixture_names())]:
        obs = observe(s)
        assert obs.shape == (OBS_SIZE,)
        occupied = {(ln, c) for _, ln, c, _ in s.cars_on_road()}
        for lane in range(2):
            for i in range(WINDOW):
                cell = s.ego_cell - BEHIND + i
                assert obs[lane * WINDOW + i] == float((lane, cell) in occupied), (lane, cell)
        assert obs[LANE_OFFSET + s.ego_lane] == 1.0 and obs[LANE_OFFSET:SPEED_OFFSET].sum() == 1
        assert obs[SPEED_OFFSET + s.ego_speed - 2] == 1.0
        assert obs[SPEED_OFFSET:DIST_INDEX].sum() == 1
        assert obs[DIST_INDEX] == np.float32((100 - s.ego_cell) / 100)
        speeds_seen.add(s.ego_speed)
    assert speeds_seen == {2, 3, 4}  # the real speed, not a constant


def test_window_keeps_both_edge_columns() -> None:
    c = 50
    s = make_state((1, c, 2), [(0, c - BEHIND, 5), (1, c + AHEAD, 1), (0, c - BEHIND - 1, 5),
                               (1, c + AHEAD + 1, 1)])
    obs = observe(s)
    assert obs[0] == 1.0 and obs[WINDOW + WINDOW - 1] == 1.0
    assert obs[: 2 * WINDOW].sum() == 2  # the two cars just outside are not seen


def test_diversity_vector_measures_gaps_in_cells() -> None:
    ad = HighwayAdapter()
    c = 50
    s = make_state((1, c, 3), [(0, c + 7, 5), (0, c + 30, 5), (1, c - 4, 1), (1, c + 2, 1)])
    # lane, cell, speed, then (ahead, behind) for lane 0 and lane 1; unseen traffic caps.
    assert ad.state_vector(s).tolist() == [1, c, 3, 7, BEHIND, 2, 4]
    empty = make_state((0, c, 2), [])
    assert ad.state_vector(empty).tolist() == [0, c, 2, AHEAD, BEHIND, AHEAD, BEHIND]


def test_json_is_validated() -> None:
    """(The exact round trip is the contract suite's, tests/engine/test_adapter_contract.py.)"""
    ad = HighwayAdapter()
    bad = ad.state_to_json(load("waiting_cars"))
    bad["cell"][0] = 150
    with pytest.raises(ValueError, match="slot 0"):
        ad.state_from_json(bad)
    with pytest.raises(ValueError, match="ego"):
        ad.state_from_json({**ad.state_to_json(load("empty_road")), "ego": [1, 20]})


def test_view_slots() -> None:
    ad = HighwayAdapter()
    s = load("waiting_cars")
    view = ad.to_view(s)
    assert all(set(c) == {"lane", "cell", "speed", "_slot"} for c in view["cars"])
    waiting = [j for j in range(MAX_CARS) if s.status[j] == WAITING]
    # remove one car: its slot becomes EMPTY, everything else (waiting cars, t) is kept
    removed = view["cars"].pop(1)
    relaxed = ad.from_view(s, view)
    assert relaxed.status[removed["_slot"]] == EMPTY
    assert [j for j in range(MAX_CARS) if relaxed.status[j] == WAITING] == waiting
    assert relaxed.t == s.t
    # add a car without a slot: it takes the lowest EMPTY slot
    view["cars"].append({"lane": 0, "cell": 70, "speed": 5})
    added = ad.from_view(s, view)
    j = min(k for k in range(MAX_CARS) if relaxed.status[k] == EMPTY)
    assert (added.status[j], added.lane[j], added.cell[j], added.speed[j]) == (ON, 0, 70, 5)


def test_from_view_rejections() -> None:
    ad = HighwayAdapter()
    s = load("empty_road")
    full = {"ego": {"lane": 1, "cell": 11, "speed": 2},
            "cars": [{"lane": 0, "cell": 20 + 4 * k, "speed": 5} for k in range(MAX_CARS)]}
    assert sum(x == ON for x in ad.from_view(s, full).status) == MAX_CARS
    full["cars"].append({"lane": 1, "cell": 90, "speed": 1})
    with pytest.raises(CandidateRejected, match="at most"):
        ad.from_view(s, full)
    busy = load("waiting_cars")
    view = ad.to_view(busy)
    view["cars"] += [{"lane": 0, "cell": 20 + k, "speed": 5} for k in range(9)]  # 8 free slots
    with pytest.raises(CandidateRejected, match="no free car slot"):
        ad.from_view(busy, view)
    off = {"ego": {"lane": 1, "cell": 11, "speed": 2}, "cars": [{"lane": 1, "cell": 100,
                                                                 "speed": 1}]}
    with pytest.raises(CandidateRejected, match="cell"):
        ad.from_view(s, off)
    on_agent = {"ego": {"lane": 1, "cell": 11, "speed": 2}, "cars": [{"lane": 1, "cell": 11,
                                                                      "speed": 1}]}
    with pytest.raises(CandidateRejected, match="agent"):
        ad.from_view(s, on_agent)


def test_helpers() -> None:
    ad = HighwayAdapter()
    view = ad.to_view(load("needs_lane_change"))
    assert lane_speed(view, 0) == 5 and lane_speed(view, 1) == 1
    assert not free(view, 1, 24) and not free(view, 1, 20)  # a car; the agent
    assert free(view, 0, 24)


def test_outcomes_are_distinct() -> None:
    keep = lambda obs: np.zeros(len(obs), dtype=np.int64)  # noqa: E731
    ad = HighwayAdapter()
    assert ad.rollout(load("blocked_unsolvable"), 0, keep).outcome == Outcome.FAILURE
    run = ad.rollout(load("empty_road"), 0, keep)
    assert run.outcome == Outcome.SUCCESS
    assert run.steps == 30 and run.discounted_return == pytest.approx(100 * 0.95**29)
    short = HighwayAdapter(max_steps=5)
    cut = short.rollout(load("empty_road"), 0, keep)
    assert cut.outcome == Outcome.TRUNCATED and cut.steps == 5 and cut.discounted_return == 0
    crash = ad.rollout(load("blocked_unsolvable"), 0, keep)
    assert crash.discounted_return == -100.0
    with pytest.raises(RuntimeError, match="ended"):
        ad.step(Action.KEEP)


@pytest.mark.parametrize("max_steps", [50, 7])
def test_rollout_batch_calls_the_policy_once_per_step_for_the_live_runs(max_steps: int) -> None:
    """(That its runs are the one-at-a-time runs is the contract suite's.) The policy sees
    each distinct observation of a step once (tests/envs/test_highway_batched.py)."""
    ad = HighwayAdapter(max_steps=max_steps)
    states = walked_states(150, seed=4) + [load(n) for n in fixture_names()]
    seeds = [int(x) for x in np.random.default_rng(9).integers(0, 2**63, size=len(states))]
    calls: list[int] = []
    policy = LookAheadPolicy(seed=max_steps)

    def act(obs: np.ndarray) -> np.ndarray:
        calls.append(len(obs))
        return policy(obs)

    batched = ad.rollout_batch(states, seeds, act)
    distinct = len(np.unique(np.stack([observe(s) for s in states]), axis=0))
    assert len(calls) <= max_steps and calls[0] == distinct
    assert len(calls) == max(r.steps for r in batched)
    live = [sum(r.steps > k for r in batched) for k in range(len(calls))]
    assert all(c <= n for c, n in zip(calls, live, strict=True))  # finished runs dropped
    kinds = {r.outcome for r in batched}
    if max_steps == 50:
        assert kinds == {Outcome.FAILURE, Outcome.SUCCESS}
    else:
        assert Outcome.TRUNCATED in kinds


def test_render_draws_agent_and_cars() -> None:
    ad = HighwayAdapter()
    img = ad.render(load("needs_lane_change"))
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    red = (img[:, :, 0] > 200) & (img[:, :, 1] < 60)
    assert red.any()
    blue = (img[:, :, 2] > 200) & (img[:, :, 0] < 100)
    assert blue.any()
    assert not ((ad.render(load("empty_road"))[:, :, 2] > 200)
                & (ad.render(load("empty_road"))[:, :, 0] < 100)).any()
