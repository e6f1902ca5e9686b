"""Exact searches over the Highway dynamics, for the perfect oracles (paper §9.1).

``winning_actions(s, r, H)`` — PerfectSeedBug's question: under the fixed seed ``r`` the run
is deterministic given the actions, so a depth-first search over action sequences with a
memo of dead states (``HighwayState`` is hashable and carries ``t``, hence also the depth)
decides whether some sequence reaches cell 100 within the horizon, and returns one.

``min_failure_probability(s, H)`` — P*_φ(s) for PerfectBug: the least failure probability
any (state-feedback) policy achieves, by memoised expectimax. The only randomness is the
re-entry of waiting cars: independent Bernoulli(P_ENTER) events per (step, slot), with the
same law at every step, so values do not depend on ``t`` or on slot identities. Nodes are
canonicalised to a multiset of *relevant* cars:

* a car with speed ≤ MIN_SPEED strictly behind the agent can never touch it again (the
  agent is never slower, so the gap never closes below one cell) and is dropped;
* a waiting car with speed ≤ MIN_SPEED re-enters at cell 0, behind the agent (the entry
  guard keeps the agent ≥ 8 cells in), so it is dropped too;
* waiting cars of equal (lane, speed) are interchangeable; the number of them that enter
  in a step is Binomial(n, P_ENTER).

The horizon enters the memo key only when it can bind: from cell c the agent finishes
within ceil((100 − c) / 3) steps whatever it does, so the remaining budget is capped there.
A truncated run is not a failure. The result is exact up to float rounding of the sums.
"""

from __future__ import annotations

import functools
import math
from itertools import product

from envs.highway.dynamics import (
    MIN_SPEED,
    P_ENTER,
    WAITING,
    Action,
    HighwayState,
    StepOutcome,
    agent_move,
    crash_scalar,
    entry_allowed,
    step_scalar,
)
from envs.highway.schema import ROAD_LENGTH

SEARCH_ORDER = (
    Action.SPEED_UP,
    Action.KEEP,
    Action.CHANGE_LEFT,
    Action.CHANGE_RIGHT,
    Action.SLOW_DOWN,
)
"""Depth-first order: fast actions first, so winning sequences are found early."""

MIN_CELLS_PER_STEP = MIN_SPEED + 1


def _steps_to_finish(cell: int) -> int:
    return max(1, math.ceil((ROAD_LENGTH - cell) / MIN_CELLS_PER_STEP))


# -- PerfectSeedBug: fixed seed ------------------------------------------------------------


def winning_actions(state: HighwayState, seed: int, max_steps: int) -> list[int] | None:
    """A shortest-found action sequence that succeeds from ``state`` under ``seed`` within
    ``max_steps`` steps, or None when every sequence crashes or is truncated."""
    return winning_actions_counted(state, seed, max_steps)[0]


def winning_actions_counted(
    state: HighwayState, seed: int, max_steps: int
) -> tuple[list[int] | None, int]:
    """``winning_actions`` and the number of simulated steps (search nodes) it took."""
    t_end = state.t + max_steps
    dead: set[HighwayState] = set()
    nodes = 0

    def dfs(s: HighwayState) -> list[int] | None:
        nonlocal nodes
        if s in dead:
            return None
        for a in SEARCH_ORDER:
            nodes += 1
            nxt, outcome = step_scalar(s, int(a), seed)
            if outcome == StepOutcome.SUCCESS:
                return [int(a)]
            if outcome == StepOutcome.CRASH or nxt.t >= t_end:
                continue
            rest = dfs(nxt)
            if rest is not None:
                return [int(a), *rest]
        dead.add(s)
        return None

    found = dfs(state)
    return found, nodes


# -- PerfectBug: expectimax ------------------------------------------------------------

Car = tuple[int, int, int]  # lane, cell, speed
Wait = tuple[int, int]  # lane, speed
Node = tuple[int, int, int, tuple[Car, ...], tuple[Wait, ...], int]


def _canonical(
    lane: int, cell: int, speed: int, cars: list[Car], waiting: list[Wait], remaining: int
) -> Node:
    kept = sorted(c for c in cars if not (c[1] < cell and c[2] <= MIN_SPEED))
    wait = sorted(w for w in waiting if w[1] > MIN_SPEED)
    return (lane, cell, speed, tuple(kept), tuple(wait), min(remaining, _steps_to_finish(cell)))


def canonical_node(state: HighwayState, remaining: int) -> Node:
    """The memo key of ``state`` with ``remaining`` steps of horizon left."""
    cars = [(ln, c, w) for _, ln, c, w in state.cars_on_road()]
    waiting = [(state.lane[j], state.speed[j]) for j in range(len(state.status))
               if state.status[j] == WAITING]
    return _canonical(state.ego_lane, state.ego_cell, state.ego_speed, cars, waiting, remaining)


@functools.cache
def _binomial(n: int) -> list[float]:
    return [math.comb(n, k) * P_ENTER**k * (1.0 - P_ENTER) ** (n - k) for k in range(n + 1)]


class Expectimax:
    """Memoised expectimax; one instance may answer many queries (the memo is shared)."""

    def __init__(self) -> None:
        self.memo: dict[Node, float] = {}

    def q_value(self, node: Node, action: int) -> float:
        """Least failure probability after taking ``action`` in ``node``."""
        lane, cell, speed, cars, waiting, remaining = node
        lane_new, v, off_road = agent_move(lane, speed, action)
        if off_road or crash_scalar(cell, lane, lane_new, v, list(cars)):
            return 1.0
        new_cell = cell + v + 1
        if new_cell >= ROAD_LENGTH or remaining <= 1:
            return 0.0  # success, or truncation (not a failure)
        moved: list[Car] = []
        waits = list(waiting)
        for ln, c, w in cars:
            if c + w + 1 >= ROAD_LENGTH:
                waits.append((ln, w))
            else:
                moved.append((ln, c + w + 1, w))
        groups: dict[Wait, int] = {}
        for wt in waits:
            groups[wt] = groups.get(wt, 0) + 1
        entering = [g for g in sorted(groups) if entry_allowed(new_cell, g[1])]
        fixed = [wt for wt in waits if wt not in entering]
        total = 0.0
        for counts in product(*(range(groups[g] + 1) for g in entering)):
            p = 1.0
            new_cars = list(moved)
            new_waits = list(fixed)
            for g, k in zip(entering, counts, strict=True):
                p *= _binomial(groups[g])[k]
                new_cars.extend([(g[0], 0, g[1])] * k)
                new_waits.extend([g] * (groups[g] - k))
            child = _canonical(lane_new, new_cell, v, new_cars, new_waits, remaining - 1)
            total += p * self.value(child)
        return total

    def value(self, node: Node) -> float:
        hit = self.memo.get(node)
        if hit is not None:
            return hit
        best = 1.0
        for a in SEARCH_ORDER:
            q = self.q_value(node, int(a))
            if q < best:
                best = q
                if best == 0.0:
                    break
        self.memo[node] = best
        return best

    def best_action(self, state: HighwayState, remaining: int) -> int:
        """An action that attains P*_φ from ``state`` (ties: SEARCH_ORDER)."""
        node = canonical_node(state, remaining)
        qs = [(self.q_value(node, int(a)), i, int(a)) for i, a in enumerate(SEARCH_ORDER)]
        return min(qs)[2]


def min_failure_probability(state: HighwayState, max_steps: int) -> float:
    """P*_φ(state) over runs of at most ``max_steps`` steps."""
    return Expectimax().value(canonical_node(state, max_steps))

