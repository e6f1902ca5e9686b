"""The batched rollout kernel: many Highway runs at once, bit for bit ``step_scalar``'s.

``step_batch`` (``envs.highway.dynamics``) is the readable batched step, checked against
the scalar one in the tests; a rollout of it costs about 130 numpy calls a step, and on
batches of 30 to 400 runs each call costs its fixed overhead (a few µs), not its work.
This kernel runs the same dynamics on a representation chosen for a whole rollout, in
about half as many calls a step:

* a car's position is ``SENTINEL`` (far behind the road) while it is not on the road, so
  one subtraction finds the cars near the agent and the visible ones, without a status
  test; a boolean ``waiting`` marks the cars that may re-enter;
* everything that does not change during a run is computed once per batch: a car's lane
  and speed, its column in the crash table and in the observation, the seed's hash;
* the agent's move is one table lookup by (lane, speed, action), the crash test one
  lookup per car by (agent's lanes and speed, car's lane and speed, distance), giving the
  cells the agent has moved when it first shares the car's cell (``NO_CONTACT`` if it
  never does), compared with the cells left to the road's end;
* the hash of the re-entry draws is computed for the waiting cars only, not for every
  slot of every run.

The tables are built from the scalar functions (``agent_move``, ``first_contact`` via
``FIRST_CONTACT``, ``observe``'s layout), so the kernel cannot disagree with them
without a test noticing (``tests/envs/test_highway_batched.py`` compares runs with the
one-at-a-time loop on arbitrary states, seeds and policies).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from envs.highway.dynamics import (
    EGO_CELLS,
    FIRST_CONTACT,
    N_ACTIONS,
    OFFSETS,
    P_ENTER,
    REACH,
    TRAFFIC_ENTRY,
    WAITING,
    HighwayState,
    StepOutcome,
    _splitmix_np,
    agent_move,
    check_traffic,
    entry_table,
)
from envs.highway.observation import (
    BEHIND,
    DIST_INDEX,
    LANE_OFFSET,
    MIN_SPEED,
    OBS_SIZE,
    SPEED_OFFSET,
    WINDOW,
)
from envs.highway.schema import MAX_CARS, N_LANES, ROAD_LENGTH
from pifuzz_dsl.engine.adapter import ActFn

SENTINEL = -(1 << 40)
"""Position of a car that is not on the road (empty or waiting slot). Moving it on by up
to six cells a step for any horizon keeps it far from every window and below the road's
end, so no test needs the slot's status."""
NO_CONTACT = 1 << 20
"""Crash table entry of a car the agent never meets in a step (more than any cells left)."""

N_SPEED_ROWS = OFFSETS.shape[0]  # speeds 0..5 index the tables (agent 2..4, cars 0..5)
_LANE_CODES = N_LANES + 2  # a target lane -1..N_LANES (off-road changes included)
_D_CODES = 2 * REACH + 3  # distance clipped to -REACH-1..REACH+1, the ends never meet


def _move_tables() -> dict[str, np.ndarray]:
    """By ``(lane * N_SPEED_ROWS + speed) * N_ACTIONS + action``: the agent's move."""
    size = N_LANES * N_SPEED_ROWS * N_ACTIONS
    out = {k: np.zeros(size, dtype=np.int64) for k in ("lane", "speed", "advance", "row")}
    out["off_road"] = np.zeros(size, dtype=bool)
    for lane in range(N_LANES):
        for v in range(N_SPEED_ROWS):
            for a in range(N_ACTIONS):
                i = (lane * N_SPEED_ROWS + v) * N_ACTIONS + a
                target, v_act, off = agent_move(lane, v, a)
                out["off_road"][i] = off
                out["lane"][i] = lane if off else target
                out["speed"][i] = v if off else v_act
                out["advance"][i] = 0 if off else v_act + 1
                # the crash table's row: (lane before, lane after, speed of this step)
                row = (lane * _LANE_CODES + target + 1) * N_SPEED_ROWS + v_act
                out["row"][i] = row * (N_LANES * N_SPEED_ROWS * _D_CODES)
    return out


def _crash_table() -> np.ndarray:
    """Flat, by (row, car lane, car speed, clipped distance): cells the agent has moved at
    its first shared cell with the car (``crash_scalar``'s test), or ``NO_CONTACT``."""
    table = np.full(
        (N_LANES, _LANE_CODES, N_SPEED_ROWS, N_LANES, N_SPEED_ROWS, _D_CODES),
        NO_CONTACT, dtype=np.int64,
    )
    for lane in range(N_LANES):
        for t in range(-1, N_LANES + 1):
            for v in range(N_SPEED_ROWS):
                for c_lane in range(N_LANES):
                    first, second = int(c_lane == lane), int(c_lane == t)
                    if not (first or second):
                        continue
                    for w in range(N_SPEED_ROWS):
                        for d in range(-REACH, REACH + 1):
                            k = int(FIRST_CONTACT[first, second, v, w, d + REACH])
                            if k >= 0:
                                table[lane, t + 1, v, c_lane, w, d + REACH + 1] = OFFSETS[v, k]
    return table.reshape(-1)


def _ego_tail() -> np.ndarray:
    """``observe``'s entries from ``LANE_OFFSET`` on, by (lane, speed, cell), written in
    the same order as ``observe`` writes them (so odd speeds land where they land there)."""
    tail = np.zeros((N_LANES, N_SPEED_ROWS, EGO_CELLS, OBS_SIZE), dtype=np.float32)
    for lane in range(N_LANES):
        for v in range(N_SPEED_ROWS):
            for c in range(EGO_CELLS):
                row = tail[lane, v, c]
                row[LANE_OFFSET + lane] = 1.0
                if 0 <= SPEED_OFFSET + v - MIN_SPEED < OBS_SIZE:
                    row[SPEED_OFFSET + v - MIN_SPEED] = 1.0
                row[DIST_INDEX] = max(0, ROAD_LENGTH - c) / ROAD_LENGTH
    return tail.reshape(-1, OBS_SIZE)[:, LANE_OFFSET:].copy()


_MOVE = _move_tables()
_CRASH = _crash_table()
_TAIL = _ego_tail()
_U53 = float(2**-53)


def _columns(states: Sequence[HighwayState]) -> tuple[np.ndarray, ...]:
    """(t, ego (n, 3), status, lane, cell, speed (n, MAX_CARS)) of ``states``; a state
    repeated in the list (a candidate under 30 seeds) is converted once."""
    first: dict[int, int] = {}
    order = [first.setdefault(id(s), len(first)) for s in states]
    unique = list({id(s): s for s in states}.values())
    rows = np.array(
        [(s.t, s.ego_lane, s.ego_cell, s.ego_speed, *s.status, *s.lane, *s.cell, *s.speed)
         for s in unique],
        dtype=np.int64,
    ).reshape(len(unique), 4 + 4 * MAX_CARS)
    if len(unique) != len(states):
        rows = rows[np.asarray(order)]
    cars = rows[:, 4:].reshape(-1, 4, MAX_CARS)
    return rows[:, 0], rows[:, 1:4], cars[:, 0], cars[:, 1], cars[:, 2], cars[:, 3]


DISTINCT_MIN = 16
"""From this many live runs on, the policy is called on the distinct observations only."""


def _act(act: ActFn, obs: np.ndarray) -> np.ndarray:
    a = np.asarray(act(obs)).reshape(-1).astype(np.int64)
    if a.shape[0] != obs.shape[0]:
        raise ValueError(f"act returned {a.shape[0]} actions for {obs.shape[0]} runs")
    return a


def _act_distinct(act: ActFn, obs: np.ndarray, r: np.ndarray, j: np.ndarray,
                  col: np.ndarray, tail: np.ndarray) -> np.ndarray:
    """``_act(act, obs)``, with the policy called once per distinct row of ``obs``.

    Runs of one state under many seeds see the same road until their traffic draws
    differ, and a candidate and its pool state often look alike: in the benchmark's
    batches only about a quarter of the rows are distinct, and the policy's cost grows
    with its rows. The policy is a function of its observation (π(s), the engine's
    greedy action), so a repeated row gets its first occurrence's action. An observation
    is determined exactly by its occupied cells (``col`` of the cars ``(r, j)``, at most 62
    bits) and its agent entries (``tail``, a row of ``_TAIL``): the two keys are sorted
    together and compared, no hashing."""
    m = obs.shape[0]
    cells = np.zeros((m, MAX_CARS), dtype=np.uint64)
    cells[r, j] = np.left_shift(
        np.uint64(1), col.astype(np.uint64))
    bits = np.bitwise_or.reduce(cells, axis=1)
    order = np.lexsort((bits, tail))
    b, t = bits[order], tail[order]
    new = np.empty(m, dtype=bool)
    new[0] = True
    np.not_equal(b[1:], b[:-1], out=new[1:])
    new[1:] |= t[1:] != t[:-1]
    firsts = order[new]
    if firsts.size == m:
        return _act(act, obs)
    inverse = np.empty(m, dtype=np.int64)
    inverse[order] = np.cumsum(new) - 1
    return _act(act, obs[firsts])[inverse]


def run_batch(
    states: Sequence[HighwayState],
    seeds: np.ndarray,
    act: ActFn,
    max_steps: int,
    traffic: str = TRAFFIC_ENTRY,
    *,
    wanted: Callable[[int], bool] | None = None,
    finished: Callable[[int, list[int], int, int], None] | None = None,
) -> tuple[list[list[int] | None], list[int], list[int]]:
    """Run every ``(states[i], seeds[i])`` with the policy ``act`` (one call per step for
    the live runs) until it crashes, succeeds or reaches ``max_steps``. Returns per run its
    actions, its number of steps and the last step's ``StepOutcome`` code (``RUNNING``:
    cut at the horizon).

    Early stopping (``rollout_batch_until``): ``finished(i, actions, steps, code)`` is
    told of each run as it ends (in index order within a step), and a run ``wanted(i)``
    no longer wants is left out (``None`` actions, ``-1`` steps). ``wanted`` is asked
    before the runs start and after every step in which some run ended: only an ended run
    can change its answer, so asking after the other steps too would drop the same runs."""
    check_traffic(traffic)
    n = len(states)
    t0, ego, status, c_lane, cell, c_speed = _columns(states)
    lane, ego_cell, v = ego[:, 0].copy(), ego[:, 1].copy(), ego[:, 2].copy()
    pos = np.where(status == 1, cell, SENTINEL)
    waiting = status == WAITING
    step_len = c_speed + 1
    crash_col = (c_lane * N_SPEED_ROWS + c_speed) * _D_CODES + REACH + 1
    obs_col = c_lane * WINDOW
    with np.errstate(over="ignore"):
        seed_hash = _splitmix_np(np.asarray(seeds, dtype=np.uint64).reshape(-1))
    stochastic = traffic != TRAFFIC_ENTRY
    table = entry_table() if stochastic else None
    live = np.arange(n)
    if wanted is not None:
        live = np.array([i for i in range(n) if wanted(i)], dtype=np.int64)
        lane, ego_cell, v, t0 = lane[live], ego_cell[live], v[live], t0[live]
        pos, waiting, step_len = pos[live], waiting[live], step_len[live]
        c_speed, crash_col, obs_col = c_speed[live], crash_col[live], obs_col[live]
        seed_hash = seed_hash[live]
    taken: list[np.ndarray] = []
    end_step = np.full(n, -1, dtype=np.int64)
    end_code = np.full(n, int(StepOutcome.RUNNING), dtype=np.int64)
    steps = 0
    while live.size:
        m = live.size
        # -- the observation (``observe``)
        rel = pos - (ego_cell - BEHIND)[:, None]
        r, j = np.nonzero(rel.view(np.uint64) < WINDOW)  # 0 <= rel < WINDOW
        col = obs_col[r, j] + rel[r, j]
        tail = (lane * N_SPEED_ROWS + v) * EGO_CELLS + np.minimum(ego_cell, EGO_CELLS - 1)
        obs = np.empty((m, OBS_SIZE), dtype=np.float32)
        obs[:, :LANE_OFFSET] = 0.0
        obs[r, col] = 1.0
        obs[:, LANE_OFFSET:] = _TAIL[tail]
        a = _act_distinct(act, obs, r, j, col, tail) if m >= DISTINCT_MIN else _act(act, obs)
        if a.min() < 0 or a.max() >= N_ACTIONS:
            raise ValueError(f"actions must be in 0..{N_ACTIONS - 1}")
        # -- the agent's move and the crash test (``advance``)
        move = (lane * N_SPEED_ROWS + v) * N_ACTIONS + a
        dist = pos - ego_cell[:, None]
        np.clip(dist, -REACH - 1, REACH + 1, out=dist)
        met = _CRASH[_MOVE["row"][move][:, None] + crash_col + dist]
        crash = (met < (ROAD_LENGTH - ego_cell)[:, None]).any(axis=1) | _MOVE["off_road"][move]
        lane = _MOVE["lane"][move]
        v = _MOVE["speed"][move]
        ego_cell = ego_cell + _MOVE["advance"][move]
        # -- the traffic moves on; cars past the end wait
        pos += step_len
        leaving = pos >= ROAD_LENGTH
        if leaving.any():
            pos[leaving] = SENTINEL
            waiting |= leaving
        # -- re-entries (``step_scalar``), drawn for the waiting cars only
        wr, wj = np.nonzero(waiting)
        if wr.size:
            tt = (t0[wr] + steps).astype(np.uint64)
            with np.errstate(over="ignore"):
                h = _splitmix_np(_splitmix_np(seed_hash[wr] ^ tt) ^ wj.astype(np.uint64))
            u = (h >> np.uint64(11)).astype(np.float64) * _U53
            w = c_speed[wr, wj]
            if stochastic:
                drawn = (u * ROAD_LENGTH).astype(np.int64)
                ok = table[v[wr], w, np.minimum(ego_cell[wr], EGO_CELLS - 1), drawn]  # type: ignore[index]
                where = drawn[ok]
            else:
                ok = (ego_cell[wr] >= 4 * (w + 1)) & (u < P_ENTER)
                where = 0
            er, ej = wr[ok], wj[ok]
            pos[er, ej] = where
            waiting[er, ej] = False
        steps += 1
        column = np.full(n, -1, dtype=np.int64)
        column[live] = a
        taken.append(column)
        code = np.where(crash, int(StepOutcome.CRASH),
                        np.where(ego_cell >= ROAD_LENGTH, int(StepOutcome.SUCCESS), 0))
        ended = code != StepOutcome.RUNNING
        if steps >= max_steps:
            ended[:] = True
        if ended.any():
            done = live[ended]
            end_step[done] = steps
            end_code[done] = code[ended]
            keep = np.nonzero(~ended)[0]
            if finished is not None:
                rows = np.stack(taken, axis=1)[done].tolist()
                for i, row, c in zip(done.tolist(), rows, code[ended].tolist(), strict=True):
                    finished(i, row, steps, c)
            if wanted is not None:
                keep = keep[np.array([wanted(i) for i in live[keep].tolist()], dtype=bool)]
            live = live[keep]
            lane, ego_cell, v, t0 = lane[keep], ego_cell[keep], v[keep], t0[keep]
            pos, waiting, step_len = pos[keep], waiting[keep], step_len[keep]
            c_speed, crash_col, obs_col = c_speed[keep], crash_col[keep], obs_col[keep]
            seed_hash = seed_hash[keep]
    history = np.stack(taken, axis=1).tolist() if taken else [[] for _ in range(n)]
    ends = end_step.tolist()
    return ([h[:k] if k >= 0 else None for h, k in zip(history, ends, strict=True)], ends,
            end_code.tolist())


__all__ = ["NO_CONTACT", "SENTINEL", "run_batch"]
