"""Exact discrete dynamics of the own Highway domain (paper §8.1), scalar and batched.

Road: 2 lanes × 100 cells. Lane 0 is the *left* lane of the fast "speed maniacs" (speed 5),
lane 1 the *right* lane of the slow "safety freaks" (speed 1); the agent starts in lane 1.
``CHANGE_LEFT`` moves to the lane with the smaller index, ``CHANGE_RIGHT`` to the larger one;
changing off the road is a crash.

Time within a step: a vehicle at cell ``c`` with speed ``v`` moves ``v + 1`` cells, its
continuous position is ``c + (v + 1)·τ`` for progress ``τ ∈ [0, 1]``, and it occupies cell
``floor(position)``: cell ``c + i`` during ``[i/(v+1), (i+1)/(v+1))``. A lane change takes
effect at ``τ = 1/2``. The agent crashes when it shares a cell (< 100) with a car at the same
``τ`` — including ``τ = 1``, the configuration the step ends in. All breakpoints are
multiples of 1/60 (lcm of 2..6), so sampling ``τ = k/60`` for ``k = 0..60`` is exact.

Other cars keep lane and speed. A car whose position passes cell 99 leaves the road and
*waits*; a waiting car re-enters at cell 0 of its lane at the end of a step with probability
``P_ENTER``. That Bernoulli event is a pure function of ``(seed, t, slot)`` (a SplitMix64
hash), never a position in a shared stream, so removing or adding one car leaves every
other car's behaviour unchanged. An entry is suppressed while the agent is within
``entry_guard(speed)`` cells of the road's start, so an entering car never appears where no
action could avoid it; the guard depends on the agent and the entering car only.

Two traffic laws (``traffic``), a parameter of every step function:

* ``"entry"`` — ``pifuzz/Highway-v0``, as above: re-entry only at cell 0, behind the
  guard. Nearly deterministic: a car that left is far behind the agent when it returns.
* ``"stochastic"`` — ``pifuzz/Highway-v1``, the paper's "other cars may enter or leave the
  highway stochastically while the agent is moving" as its published implementation does
  it: a car that leaves is replaced at once by a car at a uniformly random cell of its
  lane, anywhere on the road, also ahead of the agent. Here every waiting car draws one
  cell per step, ``floor(100 · u)`` with ``u = entry_uniform(seed, t, slot)`` (the same
  keyed hash, so a state and a seed still fix the run and a car's re-entries depend on its
  own slot's draws and the agent's position only), and enters there unless the cell lies
  in the agent's *exclusion zone*; then it waits and draws again next step.

  The exclusion zone is why no re-entry makes a crash unavoidable by itself. A car never
  appears

  - ahead of the agent (either lane) closer than ``2 · (speed + 1)`` cells, the gap the
    spec's ``add_car_ahead`` calls brakeable (``pifuzz lint --dynamic`` checks that claim)
    — a car closer than that, dropped into the agent's path after its move, would be a
    crash no relaxation of the state could remove, as the car is not in the state yet;
  - on the agent's cell;
  - behind the agent where it could catch an agent that speeds up every step before that
    agent reaches cell 100 (exact, per agent cell, speed and car speed: ``entry_table``);
    slow cars (2 cells a step, the agent makes at least 3) may enter anywhere behind.

  The published implementation places the new car on a *free* cell. Here the cell is drawn
  without looking at the other cars, so a car may land on the cell of a car of its lane
  (same lane, same speed: the two move as one until they leave; the observation, which
  marks occupied cells, is unchanged). Looking at the other cars would make one car's
  entry depend on where another is: removing a car could then move another car's entry
  to a cell the harder state never had, and "fewer cars is easier" would fail.

Slots: a state has ``MAX_CARS`` slots, each ``EMPTY`` (no car; never re-enters), ``ON``
(on the road) or ``WAITING`` (left the road; may re-enter). Removing a car marks its slot
``EMPTY``.
"""

from __future__ import annotations

import enum
import functools
import itertools
from dataclasses import dataclass

import numpy as np

from envs.highway.schema import MAX_CARS, N_LANES, ROAD_LENGTH

LANE_SPEEDS: tuple[int, ...] = (5, 1)
"""Constant traffic speed per lane (lane 0 fast, lane 1 slow)."""
N_INITIAL_CARS: tuple[int, ...] = (2, 10)
"""Cars per lane in a random initial state (published implementation's numbers)."""
MIN_SPEED = 2
MAX_SPEED = 4
START_SPEED = 2
START_LANE = 1
START_CELL = 11
"""The agent starts at the first suitable cell with index ≥ START_CELL."""
START_CLEAR = 3
"""Cells ``c .. c + START_CLEAR - 1`` of the start lane must be free at the agent's start,
so that a lane change is possible in the first step (a car right in front of a speed-2
agent would otherwise make the very first step an unavoidable crash)."""
P_ENTER = 0.25
"""Per-step probability that a waiting car re-enters (exact in binary, so the hash-based
Bernoulli draw ``u < P_ENTER`` with a 53-bit ``u`` has exactly this probability)."""
REWARD_CRASH = -100.0
REWARD_SUCCESS = 100.0
GAMMA = 0.95
DEFAULT_MAX_STEPS = 50
"""Horizon of a run. The agent moves ≥ 3 cells per step, so it reaches cell 100 within 34
steps from anywhere: with the default horizon truncation cannot happen, but it is a distinct
outcome for shorter horizons."""

TRAFFIC_ENTRY = "entry"
"""``pifuzz/Highway-v0``: a waiting car re-enters at cell 0 with probability P_ENTER."""
TRAFFIC_STOCHASTIC = "stochastic"
"""``pifuzz/Highway-v1``: a waiting car re-enters at a random cell of its lane."""
TRAFFIC_MODES: tuple[str, ...] = (TRAFFIC_ENTRY, TRAFFIC_STOCHASTIC)


def check_traffic(traffic: str) -> str:
    """``traffic`` itself when it names a traffic law; a ValueError naming the choices."""
    if traffic not in TRAFFIC_MODES:
        choices = ", ".join(repr(m) for m in TRAFFIC_MODES)
        raise ValueError(f"traffic must be one of {choices}, got {traffic!r}")
    return traffic


EMPTY, ON, WAITING = 0, 1, 2
N_SAMPLES = 61
HALF = 30
"""Sample index of τ = 1/2 (first sample in the new lane after a lane change)."""

OFFSETS = np.array(
    [[((v + 1) * k) // 60 for k in range(N_SAMPLES)] for v in range(6)], dtype=np.int64
)
"""OFFSETS[v, k] = cells travelled by a speed-v vehicle at τ = k/60."""
_OFFSETS_PY: tuple[tuple[int, ...], ...] = tuple(tuple(int(x) for x in row) for row in OFFSETS)


class Action(enum.IntEnum):
    KEEP = 0
    SPEED_UP = 1
    CHANGE_RIGHT = 2
    CHANGE_LEFT = 3
    SLOW_DOWN = 4


N_ACTIONS = len(Action)


class StepOutcome(enum.IntEnum):
    """What one step of the dynamics produced (truncation is the horizon's business)."""

    RUNNING = 0
    CRASH = 1
    SUCCESS = 2


def entry_guard(speed: int) -> int:
    """Least agent cell at which a car of ``speed`` may enter at cell 0.

    From ``4·(speed + 1)`` cells in, an agent that only speeds up reaches cell 100 before
    an entering car catches it, whatever its current speed (checked exhaustively in the
    tests; for speed 5 the tight bound is 19, the guard is 24). So an entry never makes a
    crash unavoidable."""
    return 4 * (speed + 1)


@dataclass(frozen=True)
class HighwayState:
    """A complete Highway state. Hashable and exact; the seed of a run is kept apart
    (``set_seed``), and ``t`` keys every random draw, so (state, seed) fixes the run.

    Slot fields of an ``EMPTY`` slot are 0; a ``WAITING`` slot keeps lane and speed and has
    cell 0 (the cell it would re-enter at)."""

    t: int
    ego_lane: int
    ego_cell: int
    ego_speed: int
    status: tuple[int, ...]
    lane: tuple[int, ...]
    cell: tuple[int, ...]
    speed: tuple[int, ...]

    def cars_on_road(self) -> list[tuple[int, int, int, int]]:
        """``(slot, lane, cell, speed)`` of every car on the road."""
        return [
            (j, self.lane[j], self.cell[j], self.speed[j])
            for j in range(MAX_CARS)
            if self.status[j] == ON
        ]


# -- randomness ------------------------------------------------------------------------

_M64 = (1 << 64) - 1
_GOLDEN = 0x9E3779B97F4A7C15
_MUL1 = 0xBF58476D1CE4E5B9
_MUL2 = 0x94D049BB133111EB
_U53 = float(2**-53)


def _splitmix(x: int) -> int:
    z = (x + _GOLDEN) & _M64
    z = ((z ^ (z >> 30)) * _MUL1) & _M64
    z = ((z ^ (z >> 27)) * _MUL2) & _M64
    return z ^ (z >> 31)


def entry_uniform(seed: int, t: int, slot: int) -> float:
    """The uniform draw in [0, 1) of slot ``slot`` at step ``t`` under ``seed``."""
    h = _splitmix(_splitmix(_splitmix(seed & _M64) ^ (t & _M64)) ^ slot)
    return (h >> 11) * _U53


def _splitmix_np(x: np.ndarray) -> np.ndarray:
    z = x + np.uint64(_GOLDEN)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(_MUL1)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(_MUL2)
    return z ^ (z >> np.uint64(31))


def entry_uniform_batch(seeds: np.ndarray, t: np.ndarray, n_slots: int) -> np.ndarray:
    """``(B, n_slots)`` draws, bit-identical to ``entry_uniform`` per element."""
    s = np.asarray(seeds, dtype=np.uint64).reshape(-1, 1)
    tt = np.asarray(t, dtype=np.int64).astype(np.uint64).reshape(-1, 1)
    slots = np.arange(n_slots, dtype=np.uint64).reshape(1, -1)
    with np.errstate(over="ignore"):
        h = _splitmix_np(_splitmix_np(_splitmix_np(s) ^ tt) ^ slots)
    return (h >> np.uint64(11)).astype(np.float64) * _U53


def reentry_cell(seed: int, t: int, slot: int) -> int:
    """The cell a waiting car of ``slot`` draws at step ``t`` under stochastic traffic."""
    return int(entry_uniform(seed, t, slot) * ROAD_LENGTH)


def normalize_seed(seed: int) -> int:
    """Seeds are non-negative integers below 2**64."""
    seed = int(seed)
    if not 0 <= seed <= _M64:
        raise ValueError(f"seed must be in 0..2**64-1, got {seed}")
    return seed


# -- the agent's move and the crash test ---------------------------------------------------


def agent_move(lane: int, speed: int, action: int) -> tuple[int, int, bool]:
    """(target lane, new speed, off_road) for ``action``. Speed changes apply to this step."""
    a = int(action)
    if a == Action.SPEED_UP:
        return lane, min(speed + 1, MAX_SPEED), False
    if a == Action.SLOW_DOWN:
        return lane, max(speed - 1, MIN_SPEED), False
    if a == Action.CHANGE_RIGHT:
        return lane + 1, speed, lane + 1 >= N_LANES
    if a == Action.CHANGE_LEFT:
        return lane - 1, speed, lane - 1 < 0
    if a == Action.KEEP:
        return lane, speed, False
    raise ValueError(f"action must be 0..{N_ACTIONS - 1}, got {action}")


@functools.cache
def first_contact(first_half: bool, second_half: bool, v: int, w: int, delta: int) -> int:
    """Earliest sample k at which an agent (speed v) and a car (speed w, ``delta`` cells
    ahead) share a cell while the agent is in the car's lane; -1 if never this step."""
    oa = _OFFSETS_PY[v]
    oc = _OFFSETS_PY[w]
    for k in range(N_SAMPLES):
        in_lane = first_half if k < HALF else second_half
        if in_lane and oa[k] == delta + oc[k]:
            return k
    return -1


def _first_contact_table() -> np.ndarray:
    """``FIRST_CONTACT[first, second, v, w, delta + REACH]`` = ``first_contact(...)`` for
    every argument, so that the batched step looks up one entry per car instead of
    comparing 61 time samples per car."""
    oa = OFFSETS[:, None, None, :]  # (v, 1, 1, K)
    oc = OFFSETS[None, :, None, :]  # (1, w, 1, K)
    delta = np.arange(-REACH, REACH + 1)[None, None, :, None]
    meet = oa == delta + oc  # (v, w, delta, K)
    first_half = np.arange(N_SAMPLES) < HALF
    table = np.full((2, 2, *meet.shape[:3]), -1, dtype=np.int64)
    for first in (0, 1):
        for second in (0, 1):
            in_lane = np.where(first_half, bool(first), bool(second))
            hit = meet & in_lane
            table[first, second] = np.where(hit.any(axis=3), hit.argmax(axis=3), -1)
    return table


REACH = 7
"""Cells beyond which no car can meet the agent within a step (both move ≤ 6 cells)."""
FIRST_CONTACT = _first_contact_table()


def crash_scalar(
    cell: int, lane_old: int, lane_new: int, v: int, cars: list[tuple[int, int, int]]
) -> bool:
    """Does the agent (from ``cell``, speed ``v``, lane ``lane_old`` → ``lane_new``) share a
    road cell with one of ``cars`` = [(lane, cell, speed)] during this step?"""
    oa = _OFFSETS_PY[v]
    for lane_c, cell_c, w in cars:
        first = lane_c == lane_old
        second = lane_c == lane_new
        if not (first or second):
            continue
        delta = cell_c - cell
        if delta < -REACH or delta > REACH:
            continue
        k = first_contact(first, second, v, w, delta)
        if k >= 0 and cell + oa[k] < ROAD_LENGTH:
            return True
    return False


# -- the exclusion zone of stochastic traffic -------------------------------------------

EGO_CELLS = ROAD_LENGTH + MAX_SPEED + 1
"""Agent cells after a step: 0..104 (a finishing agent may overshoot cell 99). Beyond, on
a run stepped past its end, the answers of cell 104 hold: nothing is ahead, nothing can
catch the agent."""


def ahead_gap(ego_speed: int) -> int:
    """Least gap ahead of the agent at which a car may enter (the spec's brakeable gap)."""
    return 2 * (ego_speed + 1)


def _caught_from_behind() -> np.ndarray:
    """``CAUGHT[v, w, e, c]``: a car of speed ``w`` at cell ``c < e`` in the agent's lane
    meets an agent at ``e`` with speed ``v`` that speeds up every step, before the agent
    reaches cell 100 and before the car leaves the road. All cases at once, stepped with
    the crash test's own table (``FIRST_CONTACT``, the same samples as ``crash_scalar``)."""
    v, w, e, c = np.meshgrid(
        np.arange(MAX_SPEED + 1), np.arange(6), np.arange(EGO_CELLS), np.arange(ROAD_LENGTH),
        indexing="ij",
    )
    agent, car = e.copy(), c.copy()
    speed = np.maximum(v, MIN_SPEED)
    caught = np.zeros(v.shape, dtype=bool)
    live = (c < e) & (v >= MIN_SPEED) & (w >= 1)
    while live.any():
        speed = np.minimum(speed + 1, MAX_SPEED)
        delta = car - agent
        near = live & (delta >= -REACH) & (delta <= REACH)
        k = FIRST_CONTACT[1, 1, speed, w, np.clip(delta + REACH, 0, 2 * REACH)]
        on_road = agent + OFFSETS[speed, np.maximum(k, 0)] < ROAD_LENGTH
        hit = near & (k >= 0) & on_road
        caught |= hit
        agent = agent + speed + 1
        car = car + w + 1
        live = live & ~hit & (agent < ROAD_LENGTH) & (car < ROAD_LENGTH)
    return caught


@functools.cache
def entry_table() -> np.ndarray:
    """``ENTRY[v, w, e, c]`` (bool): may a waiting car of speed ``w`` enter at cell ``c``
    while the agent, after its move, is at cell ``e`` with speed ``v``? False inside the
    exclusion zone (module docstring): ahead closer than ``ahead_gap(v)``, the agent's
    cell, or behind where it would catch a full-speed agent. Built once, on first use;
    the scalar and the batched step both read it, so they cannot disagree."""
    _, _, e, c = np.meshgrid(
        np.arange(MAX_SPEED + 1), np.arange(6), np.arange(EGO_CELLS), np.arange(ROAD_LENGTH),
        indexing="ij",
    )
    gap = (2 * (np.arange(MAX_SPEED + 1) + 1)).reshape(-1, 1, 1, 1)
    ahead_ok = (c > e) & (c - e >= gap)
    behind_ok = (c < e) & ~_caught_from_behind()
    table = ahead_ok | behind_ok
    table.setflags(write=False)
    return table


def stochastic_entry_allowed(ego_cell: int, ego_speed: int, speed: int, cell: int) -> bool:
    """May a car of ``speed`` enter at ``cell`` next to an agent at ``ego_cell`` with
    ``ego_speed`` (after its move)? See ``entry_table``."""
    return bool(entry_table()[ego_speed, speed, min(ego_cell, EGO_CELLS - 1), cell])


# -- scalar step ------------------------------------------------------------------------


def advance(state: HighwayState, action: int) -> tuple[HighwayState, StepOutcome]:
    """The deterministic part of a step: agent move, crash test, traffic moves, departures.

    Returns the state *before* re-entries (with ``t`` not yet incremented)."""
    lane_new, v, off_road = agent_move(state.ego_lane, state.ego_speed, action)
    if off_road:  # the agent stays where it was; the traffic moves on as usual
        crashed, lane_new, v, new_cell = True, state.ego_lane, state.ego_speed, state.ego_cell
    else:
        cars = [(ln, c, w) for _, ln, c, w in state.cars_on_road()]
        crashed = crash_scalar(state.ego_cell, state.ego_lane, lane_new, v, cars)
        new_cell = state.ego_cell + v + 1
    status = list(state.status)
    cell = list(state.cell)
    for j in range(MAX_CARS):
        if status[j] == ON:
            c = cell[j] + state.speed[j] + 1
            if c >= ROAD_LENGTH:
                status[j], c = WAITING, 0
            cell[j] = c
    nxt = HighwayState(
        t=state.t,
        ego_lane=lane_new,
        ego_cell=new_cell,
        ego_speed=v,
        status=tuple(status),
        lane=state.lane,
        cell=tuple(cell),
        speed=state.speed,
    )
    if crashed:
        return nxt, StepOutcome.CRASH
    if new_cell >= ROAD_LENGTH:
        return nxt, StepOutcome.SUCCESS
    return nxt, StepOutcome.RUNNING


def entry_allowed(ego_cell: int, speed: int) -> bool:
    return ego_cell >= entry_guard(speed)


def step_scalar(
    state: HighwayState, action: int, seed: int, traffic: str = TRAFFIC_ENTRY
) -> tuple[HighwayState, StepOutcome]:
    """One full step under ``seed``: ``advance``, then the re-entry draws of step ``t``.

    Re-entries are applied whatever the outcome, so the traffic of a step never depends on
    whether the agent crashed (it depends on the agent's position only, via the guard).
    ``traffic`` picks the law (module docstring); ``"entry"`` is v0's."""
    nxt, outcome = advance(state, action)
    status = list(nxt.status)
    cell = nxt.cell
    if traffic == TRAFFIC_ENTRY:
        for j in range(MAX_CARS):
            if (
                status[j] == WAITING
                and entry_allowed(nxt.ego_cell, nxt.speed[j])
                and entry_uniform(seed, state.t, j) < P_ENTER
            ):
                status[j] = ON
    elif traffic == TRAFFIC_STOCHASTIC:
        table = entry_table()
        cells = list(cell)
        for j in range(MAX_CARS):
            if status[j] == WAITING:
                c = reentry_cell(seed, state.t, j)
                if table[nxt.ego_speed, nxt.speed[j], min(nxt.ego_cell, EGO_CELLS - 1), c]:
                    status[j], cells[j] = ON, c
        cell = tuple(cells)
    else:
        check_traffic(traffic)
    return (
        HighwayState(
            t=state.t + 1,
            ego_lane=nxt.ego_lane,
            ego_cell=nxt.ego_cell,
            ego_speed=nxt.ego_speed,
            status=tuple(status),
            lane=nxt.lane,
            cell=cell,
            speed=nxt.speed,
        ),
        outcome,
    )


# -- batched step ---------------------------------------------------------------------


@dataclass
class StateBatch:
    """B states as arrays, for the numpy-batched step. ``ego`` columns: lane, cell, speed."""

    t: np.ndarray  # (B,) int64
    ego: np.ndarray  # (B, 3) int64
    status: np.ndarray  # (B, MAX_CARS) int64
    lane: np.ndarray
    cell: np.ndarray
    speed: np.ndarray

    @classmethod
    def from_states(cls, states: list[HighwayState]) -> StateBatch:
        def cars(field: str) -> np.ndarray:
            flat = itertools.chain.from_iterable(getattr(s, field) for s in states)
            return np.fromiter(flat, dtype=np.int64, count=len(states) * MAX_CARS).reshape(
                -1, MAX_CARS
            )

        ego = itertools.chain.from_iterable((s.ego_lane, s.ego_cell, s.ego_speed) for s in states)
        return cls(
            t=np.fromiter((s.t for s in states), dtype=np.int64, count=len(states)),
            ego=np.fromiter(ego, dtype=np.int64, count=3 * len(states)).reshape(-1, 3),
            status=cars("status"),
            lane=cars("lane"),
            cell=cars("cell"),
            speed=cars("speed"),
        )

    def state(self, i: int) -> HighwayState:
        return HighwayState(
            t=int(self.t[i]),
            ego_lane=int(self.ego[i, 0]),
            ego_cell=int(self.ego[i, 1]),
            ego_speed=int(self.ego[i, 2]),
            status=tuple(int(x) for x in self.status[i]),
            lane=tuple(int(x) for x in self.lane[i]),
            cell=tuple(int(x) for x in self.cell[i]),
            speed=tuple(int(x) for x in self.speed[i]),
        )

    def take(self, idx: np.ndarray) -> StateBatch:
        return StateBatch(
            self.t[idx], self.ego[idx], self.status[idx], self.lane[idx], self.cell[idx],
            self.speed[idx],
        )

    def __len__(self) -> int:
        return int(self.t.shape[0])


def step_batch(
    batch: StateBatch, actions: np.ndarray, seeds: np.ndarray, traffic: str = TRAFFIC_ENTRY
) -> tuple[StateBatch, np.ndarray]:
    """``step_scalar`` for B states at once; returns the new batch and StepOutcome codes."""
    check_traffic(traffic)
    a = np.asarray(actions, dtype=np.int64).reshape(-1)
    if np.any((a < 0) | (a >= N_ACTIONS)):
        raise ValueError(f"actions must be in 0..{N_ACTIONS - 1}")
    lane, cell, v = batch.ego[:, 0], batch.ego[:, 1], batch.ego[:, 2]
    v_new = np.where(a == Action.SPEED_UP, np.minimum(v + 1, MAX_SPEED), v)
    v_new = np.where(a == Action.SLOW_DOWN, np.maximum(v - 1, MIN_SPEED), v_new)
    lane_new = lane + (a == Action.CHANGE_RIGHT) - (a == Action.CHANGE_LEFT)
    off_road = (lane_new < 0) | (lane_new >= N_LANES)

    # crash_scalar, one table lookup per car: the earliest shared cell, and whether the
    # agent is still on the road there (its position only grows within a step).
    on = batch.status == ON
    first = on & (batch.lane == lane[:, None])  # (B, N)
    second = on & (batch.lane == lane_new[:, None])
    delta = batch.cell - cell[:, None]
    near = (first | second) & (delta >= -REACH) & (delta <= REACH)
    k = FIRST_CONTACT[
        first.astype(np.int64),
        second.astype(np.int64),
        v_new[:, None],
        batch.speed,
        np.clip(delta + REACH, 0, 2 * REACH),
    ]
    contact = near & (k >= 0)
    on_road = cell[:, None] + OFFSETS[v_new[:, None], np.maximum(k, 0)] < ROAD_LENGTH
    crash = off_road | (contact & on_road).any(axis=1)
    # an off-road change leaves the agent where it was; the traffic moves on as usual
    v_new = np.where(off_road, v, v_new)
    lane_new = np.where(off_road, lane, lane_new)
    new_cell = np.where(off_road, cell, cell + v_new + 1)
    success = ~crash & (new_cell >= ROAD_LENGTH)
    outcome = np.where(crash, StepOutcome.CRASH, np.where(success, StepOutcome.SUCCESS, 0))

    moved = batch.cell + batch.speed + 1
    leaving = on & (moved >= ROAD_LENGTH)
    status = np.where(leaving, WAITING, batch.status)
    cells = np.where(on, np.where(leaving, 0, moved), batch.cell)
    u = entry_uniform_batch(seeds, batch.t, MAX_CARS)
    if traffic == TRAFFIC_ENTRY:
        enter = (
            (status == WAITING)
            & (new_cell[:, None] >= 4 * (batch.speed + 1))
            & (u < P_ENTER)
        )
    else:
        drawn = (u * ROAD_LENGTH).astype(np.int64)  # the scalar's int(u * 100), bit for bit
        ego_cell = np.minimum(new_cell, EGO_CELLS - 1)[:, None]
        allowed = entry_table()[v_new[:, None], batch.speed, ego_cell, drawn]
        enter = (status == WAITING) & allowed
        cells = np.where(enter, drawn, cells)
    status = np.where(enter, ON, status)
    ego = np.stack([lane_new, new_cell, v_new], axis=1)
    return (
        StateBatch(batch.t + 1, ego, status, batch.lane.copy(), cells, batch.speed.copy()),
        outcome.astype(np.int64),
    )


# -- initial states ---------------------------------------------------------------------


def random_initial_state(rng: np.random.Generator) -> HighwayState:
    """A random s0: 2 fast cars in lane 0, 10 slow cars in lane 1 at distinct random cells,
    the agent in lane 1 at the first cell ≥ 11 with START_CLEAR free cells, speed 2."""
    while True:
        status = [EMPTY] * MAX_CARS
        lane = [0] * MAX_CARS
        cell = [0] * MAX_CARS
        speed = [0] * MAX_CARS
        slot = 0
        for ln, n in enumerate(N_INITIAL_CARS):
            for c in sorted(int(x) for x in rng.choice(ROAD_LENGTH, size=n, replace=False)):
                status[slot], lane[slot], cell[slot], speed[slot] = ON, ln, c, LANE_SPEEDS[ln]
                slot += 1
        taken = {cell[j] for j in range(slot) if lane[j] == START_LANE}
        for c in range(START_CELL, ROAD_LENGTH - START_CLEAR + 1):
            if all(c + i not in taken for i in range(START_CLEAR)):
                return HighwayState(
                    t=0,
                    ego_lane=START_LANE,
                    ego_cell=c,
                    ego_speed=START_SPEED,
                    status=tuple(status),
                    lane=tuple(lane),
                    cell=tuple(cell),
                    speed=tuple(speed),
                )


def make_state(
    ego: tuple[int, int, int],
    cars: list[tuple[int, int, int]],
    waiting: list[tuple[int, int]] = (),  # type: ignore[assignment]
    t: int = 0,
) -> HighwayState:
    """A hand-made state: ego (lane, cell, speed), cars [(lane, cell, speed)] in slots
    0.., then waiting cars [(lane, speed)], the rest EMPTY. For tests and examples."""
    if len(cars) + len(waiting) > MAX_CARS:
        raise ValueError(f"at most {MAX_CARS} cars")
    status = [EMPTY] * MAX_CARS
    lane = [0] * MAX_CARS
    cell = [0] * MAX_CARS
    speed = [0] * MAX_CARS
    for j, (ln, c, w) in enumerate(cars):
        status[j], lane[j], cell[j], speed[j] = ON, ln, c, w
    for i, (ln, w) in enumerate(waiting):
        j = len(cars) + i
        status[j], lane[j], speed[j] = WAITING, ln, w
    return HighwayState(
        t=t,
        ego_lane=ego[0],
        ego_cell=ego[1],
        ego_speed=ego[2],
        status=tuple(status),
        lane=tuple(lane),
        cell=tuple(cell),
        speed=tuple(speed),
    )
