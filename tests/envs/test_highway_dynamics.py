"""The exact Highway dynamics: movement, crash timing, departures, keyed re-entry, guards."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from envs.highway.dynamics import (
    EMPTY,
    FIRST_CONTACT,
    LANE_SPEEDS,
    MAX_CARS,
    N_INITIAL_CARS,
    N_SAMPLES,
    ON,
    P_ENTER,
    REACH,
    START_CELL,
    START_CLEAR,
    TRAFFIC_STOCHASTIC,
    WAITING,
    Action,
    HighwayState,
    StateBatch,
    StepOutcome,
    ahead_gap,
    crash_scalar,
    entry_guard,
    entry_table,
    entry_uniform,
    entry_uniform_batch,
    first_contact,
    make_state,
    random_initial_state,
    reentry_cell,
    step_batch,
    step_scalar,
)
from tests.envs.highway_fixtures import load, walked_states


def test_cars_move_speed_plus_one_cells_and_leave_into_waiting() -> None:
    s = make_state((1, 20, 2), [(0, 50, 5), (1, 60, 1), (0, 97, 5)])
    nxt, outcome = step_scalar(s, Action.KEEP, seed=0)
    assert outcome == StepOutcome.RUNNING
    assert nxt.t == 1
    assert (nxt.ego_lane, nxt.ego_cell, nxt.ego_speed) == (1, 23, 2)
    assert nxt.cell[:2] == (56, 62)
    assert nxt.status[2] == WAITING and nxt.cell[2] == 0 and nxt.lane[2] == 0


@pytest.mark.parametrize(
    ("action", "lane", "speed"),
    [
        (Action.KEEP, 1, 3),
        (Action.SPEED_UP, 1, 4),
        (Action.SLOW_DOWN, 1, 2),
        (Action.CHANGE_LEFT, 0, 3),
    ],
)
def test_agent_actions(action: Action, lane: int, speed: int) -> None:
    s = make_state((1, 20, 3), [])
    nxt, outcome = step_scalar(s, action, seed=0)
    assert outcome == StepOutcome.RUNNING
    assert (nxt.ego_lane, nxt.ego_cell, nxt.ego_speed) == (lane, 20 + speed + 1, speed)


def test_speed_stays_in_range() -> None:
    fast = make_state((0, 20, 4), [])
    slow = make_state((0, 20, 2), [])
    assert step_scalar(fast, Action.SPEED_UP, 0)[0].ego_speed == 4
    assert step_scalar(slow, Action.SLOW_DOWN, 0)[0].ego_speed == 2


def test_changing_off_the_road_is_a_crash() -> None:
    assert step_scalar(make_state((1, 20, 2), []), Action.CHANGE_RIGHT, 0)[1] == StepOutcome.CRASH
    assert step_scalar(make_state((0, 20, 2), []), Action.CHANGE_LEFT, 0)[1] == StepOutcome.CRASH
    assert step_scalar(make_state((0, 20, 2), []), Action.CHANGE_RIGHT, 0)[1] != StepOutcome.CRASH


def test_blocked_fixture_crashes_whatever_the_action() -> None:
    s = load("blocked_unsolvable")
    assert all(step_scalar(s, a, 0)[1] == StepOutcome.CRASH for a in Action)


def test_a_faster_agent_cannot_jump_over_a_car() -> None:
    """Overtaking in the same lane always shares a cell at some τ (crash), wherever the car."""
    for gap in range(1, 6):
        s = make_state((1, 20, 4), [(1, 20 + gap, 1)])
        outcomes = []
        for _ in range(6):
            s, outcome = step_scalar(s, Action.KEEP, 0)
            outcomes.append(outcome)
            if outcome != StepOutcome.RUNNING:
                break
        assert outcomes[-1] == StepOutcome.CRASH, gap


def test_lane_change_happens_halfway() -> None:
    # A speed-2 agent covers cells 20 (τ<1/3), 21 (τ<2/3), 22 (τ<1), so at τ = 1/2 it is in 21.
    # A car in cell 21 of the old lane (occupied for τ < 1/2) is hit before the change...
    first_half = make_state((1, 20, 2), [(1, 21, 1)])
    assert step_scalar(first_half, Action.CHANGE_LEFT, 0)[1] == StepOutcome.CRASH
    # ...a car at cell 22 of the old lane is not (the agent has left when it gets there)...
    left_in_time = make_state((1, 20, 2), [(1, 22, 1)])
    assert step_scalar(left_in_time, Action.CHANGE_LEFT, 0)[1] == StepOutcome.RUNNING
    # ...and a car in the target lane counts only from τ = 1/2 on.
    target_late = make_state((1, 20, 2), [(0, 19, 1)])  # in cell 20 for τ ≥ 1/2 (agent in 21)
    assert step_scalar(target_late, Action.CHANGE_LEFT, 0)[1] == StepOutcome.RUNNING
    target_hit = make_state((1, 20, 2), [(0, 20, 1)])  # in cell 21 for τ ≥ 1/2, like the agent
    assert step_scalar(target_hit, Action.CHANGE_LEFT, 0)[1] == StepOutcome.CRASH


def test_rear_end_by_a_fast_car() -> None:
    s = load("rear_fast_car")
    outcome = StepOutcome.RUNNING
    for _ in range(5):
        s, outcome = step_scalar(s, Action.KEEP, 0)
        if outcome != StepOutcome.RUNNING:
            break
    assert outcome == StepOutcome.CRASH


def test_reaching_cell_100_is_success_and_cells_beyond_do_not_collide() -> None:
    assert step_scalar(make_state((1, 97, 2), []), Action.KEEP, 0)[1] == StepOutcome.SUCCESS
    assert step_scalar(make_state((1, 96, 2), []), Action.KEEP, 0)[1] == StepOutcome.RUNNING
    # speed-1 car in 99 until τ = 1/2; the agent is in 99 during [0.4, 0.6): a crash
    met_in_99 = make_state((1, 97, 4), [(1, 99, 1)])
    assert step_scalar(met_in_99, Action.KEEP, 0)[1] == StepOutcome.CRASH
    # speed-2 car leaves 99 at τ = 1/3; both are in cell 100 during [0.6, 2/3): off the road
    met_in_100 = make_state((1, 97, 4), [(1, 99, 2)])
    assert step_scalar(met_in_100, Action.KEEP, 0)[1] == StepOutcome.SUCCESS


def test_random_initial_state_matches_the_domain() -> None:
    for seed in range(50):
        s = random_initial_state(np.random.default_rng(seed))
        assert s == random_initial_state(np.random.default_rng(seed))
        cars = s.cars_on_road()
        for lane, n in enumerate(N_INITIAL_CARS):
            in_lane = [c for c in cars if c[1] == lane]
            assert len(in_lane) == n
            assert all(c[3] == LANE_SPEEDS[lane] for c in in_lane)
            assert len({c[2] for c in in_lane}) == n
        assert (s.ego_lane, s.ego_speed, s.t) == (1, 2, 0)
        assert s.ego_cell >= START_CELL
        lane1 = {c[2] for c in cars if c[1] == 1}
        assert not lane1 & set(range(s.ego_cell, s.ego_cell + START_CLEAR))
        # first such cell: every earlier candidate is blocked
        for c in range(START_CELL, s.ego_cell):
            assert lane1 & set(range(c, c + START_CLEAR))
        assert sum(st == EMPTY for st in s.status) == MAX_CARS - sum(N_INITIAL_CARS)


def test_hash_draws_scalar_equal_batch_and_are_uniform() -> None:
    seeds = np.array([0, 1, 12345, 2**63 + 7, 2**64 - 1], dtype=np.uint64)
    ts = np.array([0, 3, 17, 1000, 5])
    batch = entry_uniform_batch(seeds, ts, MAX_CARS)
    for i in range(len(seeds)):
        for j in range(MAX_CARS):
            assert batch[i, j] == entry_uniform(int(seeds[i]), int(ts[i]), j)
    many = entry_uniform_batch(np.arange(2000, dtype=np.uint64), np.arange(2000), MAX_CARS)
    assert 0.0 <= many.min() and many.max() < 1.0
    assert abs(many.mean() - 0.5) < 0.01
    assert abs((many < P_ENTER).mean() - P_ENTER) < 0.01


def _trajectory(s: HighwayState, actions: list[int], seed: int) -> list[HighwayState]:
    out = [s]
    for a in actions:
        s, _ = step_scalar(s, a, seed)  # keep going past a crash: compare traffic only
        out.append(s)
    return out


def _remove_slot(s: HighwayState, j: int) -> HighwayState:
    def put(xs: tuple[int, ...], v: int) -> tuple[int, ...]:
        return tuple(v if k == j else x for k, x in enumerate(xs))

    return HighwayState(
        t=s.t, ego_lane=s.ego_lane, ego_cell=s.ego_cell, ego_speed=s.ego_speed,
        status=put(s.status, EMPTY), lane=put(s.lane, 0), cell=put(s.cell, 0),
        speed=put(s.speed, 0),
    )


def test_removing_a_car_leaves_every_other_car_identical() -> None:
    """Slot-keyed randomness: same seed + same actions ⇒ same traffic minus the removed car."""
    rng = np.random.default_rng(3)
    checked_entries = 0
    for s in [*walked_states(40, seed=11), load("waiting_cars")]:
        actions = [int(a) for a in rng.choice([0, 1, 4], size=30)]
        seed = int(rng.integers(0, 2**63))
        base = _trajectory(s, actions, seed)
        occupied = [j for j in range(MAX_CARS) if s.status[j] != EMPTY]
        j = int(rng.choice(occupied))
        relaxed = _trajectory(_remove_slot(s, j), actions, seed)
        for a, b in zip(base, relaxed, strict=True):
            assert (a.ego_lane, a.ego_cell, a.ego_speed, a.t) == (b.ego_lane, b.ego_cell,
                                                                  b.ego_speed, b.t)
            assert b.status[j] == EMPTY
            for k in range(MAX_CARS):
                if k != j:
                    assert (a.status[k], a.lane[k], a.cell[k], a.speed[k]) == (
                        b.status[k], b.lane[k], b.cell[k], b.speed[k])
        checked_entries += sum(
            1 for x, y in itertools.pairwise(base) for k in range(MAX_CARS)
            if x.status[k] == WAITING and y.status[k] == ON
        )
    assert checked_entries > 5  # re-entries did happen in the compared runs


def test_entries_respect_the_guard_and_a_full_speed_agent_is_never_caught() -> None:
    """An entry needs the agent ≥ entry_guard(speed) cells in; from there speeding up
    always escapes the entering car, so no entry makes a crash unavoidable."""
    for cell in range(0, 40):
        s = make_state((0, cell, 2), [], waiting=[(0, 5)])
        nxt, _ = step_scalar(s, Action.SPEED_UP, seed=0)
        for seed in range(40):
            entered = step_scalar(s, Action.SPEED_UP, seed)[0].status[0] == ON
            if nxt.ego_cell < entry_guard(5):
                assert not entered
    for cell in range(entry_guard(5), entry_guard(5) + 8):
        for speed in (2, 3, 4):
            s = make_state((0, cell, speed), [(0, 0, 5)])
            outcome = StepOutcome.RUNNING
            while outcome == StepOutcome.RUNNING:
                s, outcome = step_scalar(s, Action.SPEED_UP, seed=1)
            assert outcome == StepOutcome.SUCCESS, (cell, speed)


def test_entry_frequency_matches_p_enter() -> None:
    s = make_state((1, 40, 2), [], waiting=[(0, 5)] * 8)
    entered = [step_scalar(s, Action.KEEP, seed)[0].status[:8] for seed in range(500)]
    rate = np.mean([[x == ON for x in row] for row in entered])
    assert abs(rate - P_ENTER) < 0.03


def test_the_first_contact_table_is_the_scalar_search() -> None:
    for first, second, v, w in itertools.product((0, 1), (0, 1), range(6), range(6)):
        for delta in range(-REACH, REACH + 1):
            k = int(FIRST_CONTACT[first, second, v, w, delta + REACH])
            assert k == first_contact(bool(first), bool(second), v, w, delta)
            assert -1 <= k < N_SAMPLES
        for beyond in range(REACH + 1, REACH + 12):  # REACH is far enough
            for delta in (beyond, -beyond):
                assert first_contact(bool(first), bool(second), v, w, delta) == -1


def test_a_batched_step_is_the_scalar_step_for_every_action() -> None:
    """Walked states (cars near and far, in both lanes, near the road's end) under all
    five actions, off-road changes included: new states and outcomes agree one by one."""
    near_the_end = [
        make_state((lane, cell, speed), [(1, 99, 1), (0, 95, 5)])
        for lane, cell, speed in itertools.product((0, 1), (93, 95, 97, 98), (2, 4))
    ]
    fixtures = [load(n) for n in ("blocked_unsolvable", "rear_fast_car", "waiting_cars")]
    states = walked_states(120, seed=8) + fixtures + near_the_end
    rng = np.random.default_rng(2)
    pairs = [(s, a) for s in states for a in Action]
    seeds = rng.integers(0, 2**63, size=len(pairs), dtype=np.uint64)
    batch = StateBatch.from_states([s for s, _ in pairs])
    nxt, codes = step_batch(batch, np.array([int(a) for _, a in pairs]), seeds)
    outcomes = set()
    for i, ((s, a), seed) in enumerate(zip(pairs, seeds, strict=True)):
        expected, outcome = step_scalar(s, a, int(seed))
        assert nxt.state(i) == expected and codes[i] == outcome, (s, a)
        outcomes.add(outcome)
    assert outcomes == set(StepOutcome)


# -- stochastic traffic (pifuzz/Highway-v1) ------------------------------------------------

STOCH = TRAFFIC_STOCHASTIC


@st.composite
def highway_states(draw: st.DrawFn) -> HighwayState:
    """Any valid state: the agent anywhere, up to MAX_CARS cars of any lane and speed on
    the road (stacked cells included, as re-entry can make them), some of them waiting."""
    ego = (draw(st.integers(0, 1)), draw(st.integers(0, 99)), draw(st.integers(2, 4)))
    car = st.tuples(st.integers(0, 1), st.integers(0, 99), st.integers(1, 5)).filter(
        lambda c: (c[0], c[1]) != (ego[0], ego[1]))
    cars = draw(st.lists(car, max_size=12))
    waiting = draw(st.lists(st.tuples(st.integers(0, 1), st.integers(1, 5)),
                            max_size=MAX_CARS - len(cars)))
    return make_state(ego, cars, waiting, t=draw(st.integers(0, 60)))


SEEDS = st.integers(0, 2**64 - 1)
ACTIONS = st.lists(st.sampled_from([int(a) for a in Action]), min_size=1, max_size=40)


def _run(s: HighwayState, actions: list[int], seed: int, traffic: str) -> list[HighwayState]:
    out = [s]
    for a in actions:
        s, _ = step_scalar(s, a, seed, traffic)  # past a crash too: compare traffic only
        out.append(s)
    return out


@settings(max_examples=150, deadline=None)
@given(states=st.lists(highway_states(), min_size=1, max_size=8), seed=SEEDS,
       actions=st.lists(st.sampled_from([int(a) for a in Action]), min_size=8, max_size=8))
def test_stochastic_batched_step_is_the_scalar_step(
    states: list[HighwayState], seed: int, actions: list[int]
) -> None:
    """Bit for bit, step after step (runs stepped past their end included)."""
    seeds = np.array([seed ^ i for i in range(len(states))], dtype=np.uint64)
    batch = StateBatch.from_states(states)
    scalar = list(states)
    for a in actions:
        acts = np.full(len(states), a)
        batch, codes = step_batch(batch, acts, seeds, STOCH)
        for i, s in enumerate(scalar):
            scalar[i], outcome = step_scalar(s, a, int(seeds[i]), STOCH)
            assert batch.state(i) == scalar[i] and codes[i] == outcome


@settings(max_examples=120, deadline=None)
@given(s=highway_states(), seed=SEEDS, actions=ACTIONS, data=st.data())
def test_stochastic_removing_a_car_leaves_every_other_car_identical(
    s: HighwayState, seed: int, actions: list[int], data: st.DataObject
) -> None:
    """A car's re-entries depend on its own slot's draws and the agent only: the relaxed
    state's traffic is the base traffic minus one car, at every step (so a winning action
    sequence of the harder state wins the easier one)."""
    occupied = [j for j in range(MAX_CARS) if s.status[j] != EMPTY]
    assume(occupied)
    j = data.draw(st.sampled_from(occupied))
    base = _run(s, actions, seed, STOCH)
    relaxed = _run(_remove_slot(s, j), actions, seed, STOCH)
    for a, b in zip(base, relaxed, strict=True):
        assert (a.ego_lane, a.ego_cell, a.ego_speed, a.t) == (b.ego_lane, b.ego_cell,
                                                              b.ego_speed, b.t)
        assert b.status[j] == EMPTY
        for k in range(MAX_CARS):
            if k != j:
                assert (a.status[k], a.lane[k], a.cell[k], a.speed[k]) == (
                    b.status[k], b.lane[k], b.cell[k], b.speed[k])


@settings(max_examples=200, deadline=None)
@given(s=highway_states(), seed=SEEDS, action=st.sampled_from([int(a) for a in Action]))
def test_stochastic_entries_stay_out_of_the_exclusion_zone(
    s: HighwayState, seed: int, action: int
) -> None:
    """An entering car lands at its slot's drawn cell, never on the agent's cell, never
    ahead of it closer than the brakeable gap, and a fast one behind never where a
    full-speed agent alone on the road would be caught."""
    nxt, _ = step_scalar(s, action, seed, STOCH)
    for j in range(MAX_CARS):
        if not (s.status[j] != EMPTY and nxt.status[j] == ON and (
                s.status[j] == WAITING or s.cell[j] + s.speed[j] + 1 >= 100)):
            continue
        c, e = nxt.cell[j], nxt.ego_cell
        assert c == reentry_cell(seed, s.t, j)
        assert c != e
        if c > e:
            assert c - e >= ahead_gap(nxt.ego_speed)
        else:
            alone = make_state((nxt.lane[j], min(e, 99), nxt.ego_speed),
                               [(nxt.lane[j], c, nxt.speed[j])]) if e < 100 else None
            outcome = StepOutcome.RUNNING
            while alone is not None and outcome == StepOutcome.RUNNING:
                alone, outcome = step_scalar(alone, Action.SPEED_UP, seed, STOCH)
                # later entries of this car are judged when they happen; keep it gone
                alone = _remove_slot(alone, 0) if alone.status[0] != ON else alone
            assert outcome != StepOutcome.CRASH, (c, e, nxt.ego_speed, nxt.speed[j])


def test_the_entry_table_is_the_scalar_chase() -> None:
    """``entry_table`` (built with numpy) against a chase stepped with ``crash_scalar``."""
    table = entry_table()
    rng = np.random.default_rng(5)
    for _ in range(3000):
        v, w = int(rng.integers(2, 5)), int(rng.integers(1, 6))
        e, c = int(rng.integers(0, 105)), int(rng.integers(0, 100))
        if c > e:
            expected = c - e >= ahead_gap(v)
        elif c == e:
            expected = False
        else:
            a, b, speed, caught = e, c, v, False
            while a < 100 and b < 100 and not caught:
                speed = min(speed + 1, 4)
                caught = crash_scalar(a, 0, 0, speed, [(0, b, w)])
                a, b = a + speed + 1, b + w + 1
            expected = not caught
        assert bool(table[v, w, e, c]) == expected, (v, w, e, c)
    # slow cars may enter anywhere behind; a fast car needs the agent ≥ 19 cells from it
    assert table[2, 1, 50, :50].all()
    assert not table[2, 5, 18, 0] and table[2, 5, 19, 0]


def test_stochastic_entries_land_anywhere_allowed_ahead_included() -> None:
    """One waiting slow car, many seeds: it enters at once unless its cell is excluded,
    at every allowed cell (ahead of the agent too) about equally often."""
    s = make_state((1, 30, 2), [], waiting=[(1, 1)])
    cells = []
    for seed in range(20_000):
        nxt, _ = step_scalar(s, Action.KEEP, seed, STOCH)
        if nxt.status[0] == ON:
            cells.append(nxt.cell[0])
        else:
            assert nxt.status[0] == WAITING and not entry_table()[2, 1, 33,
                                                                   reentry_cell(seed, 0, 0)]
    allowed = [c for c in range(100) if entry_table()[2, 1, 33, c]]
    counts = np.bincount(cells, minlength=100)
    assert set(np.nonzero(counts)[0]) == set(allowed)
    assert any(c > 33 for c in allowed)
    expected = 20_000 / 100
    assert np.all(np.abs(counts[allowed] - expected) < 5 * np.sqrt(expected))


def test_unknown_traffic_is_a_clear_error() -> None:
    s = make_state((1, 20, 2), [])
    with pytest.raises(ValueError, match="traffic must be one of"):
        step_scalar(s, Action.KEEP, 0, "chaotic")
    with pytest.raises(ValueError, match="traffic must be one of"):
        step_batch(StateBatch.from_states([s]), np.array([0]), np.array([0], np.uint64),
                   "chaotic")
