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

Stochastic traffic (``pifuzz/Highway-v1``): the per-seed search is unchanged — a seed
fixes every re-entry cell, so the run is still a function of the actions — and stays exact
and memoised. ``min_failure_probability`` becomes ``StochasticExpectimax``: a waiting car
now draws one of 100 cells every step (uniform, i.i.d. over steps and slots), so a node
branches into up to 100 children per waiting car. Canonicalisation keeps the tree as
small as it can while staying exact:

* a slow car (speed ≤ MIN_SPEED) strictly behind the agent is dropped, as before — it
  also leaves the road only after the agent finished, so it never re-enters in time;
* a car strictly ahead that is at least as fast as the agent can be (speed ≥ MAX_SPEED)
  never meets it; all that matters about it is *when* it leaves the road and draws, so it
  is kept as ``(lane, speed, steps until it leaves)``;
* a slow car that enters behind the agent is dropped at once; equal children are merged
  (their probabilities add) before they are valued.

That is still exponential in the number of cars that leave during a run (each leaving
car multiplies the tree by up to ~100), so the exact value has a work budget
(``STOCHASTIC_NODE_BUDGET`` nodes valued or children built, a count, not a time: the
answer does not depend on the machine). A state that needs more raises
``ExactValueUnavailable`` (a ``NotImplementedError``): PerfectBug then records no
``p_star_exact`` for it; its verdict, the per-seed optimum over the φ seeds, never needs
P*_φ. Measured on the pool of a v1 campaign (seed 1): states early on the road exceed any
budget that fits a campaign (2,000 node values took 10–60 s per state under load), so in
practice only states near the end of the road, or with no car left to re-enter in time,
get an exact P*_φ.
"""

from __future__ import annotations

import functools
import math
from itertools import product

from envs.highway.dynamics import (
    EGO_CELLS,
    MAX_SPEED,
    MIN_SPEED,
    P_ENTER,
    TRAFFIC_ENTRY,
    TRAFFIC_STOCHASTIC,
    WAITING,
    Action,
    HighwayState,
    StepOutcome,
    agent_move,
    check_traffic,
    crash_scalar,
    entry_allowed,
    entry_table,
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


def winning_actions(
    state: HighwayState, seed: int, max_steps: int, traffic: str = TRAFFIC_ENTRY
) -> list[int] | None:
    """A shortest-found action sequence that succeeds from ``state`` under ``seed`` within
    ``max_steps`` steps, or None when every sequence crashes or is truncated."""
    return winning_actions_counted(state, seed, max_steps, traffic)[0]


def winning_actions_counted(
    state: HighwayState, seed: int, max_steps: int, traffic: str = TRAFFIC_ENTRY
) -> tuple[list[int] | None, int]:
    """``winning_actions`` and the number of simulated steps (search nodes) it took."""
    check_traffic(traffic)
    t_end = state.t + max_steps
    dead: set[HighwayState] = set()
    nodes = 0

    def dfs(s: HighwayState) -> list[int] | None:
        nonlocal nodes
        if s in dead:
            return None
        for a in SEARCH_ORDER:
            nodes += 1
            nxt, outcome = step_scalar(s, int(a), seed, traffic)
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


# -- PerfectBug under stochastic traffic ------------------------------------------------

STOCHASTIC_NODE_BUDGET = 20_000
"""Work (node values plus children built) ``StochasticExpectimax`` may spend on one query
before it gives up: about 0.1–0.3 s."""

Timer = tuple[int, int, int]  # lane, speed, steps until the car leaves the road
SNode = tuple[int, int, int, tuple[Car, ...], tuple[Timer, ...], tuple[Wait, ...], int]


class ExactValueUnavailable(NotImplementedError):
    """The exact P*_φ of this state needs more than the node budget (stochastic traffic)."""


def _leave_steps(cell: int, speed: int) -> int:
    """Steps until a car at ``cell`` with ``speed`` passes cell 99 (≥ 1)."""
    return max(1, math.ceil((ROAD_LENGTH - cell) / (speed + 1)))


def _canonical_stochastic(
    lane: int, cell: int, speed: int, cars: list[Car], timers: list[Timer],
    waiting: list[Wait], remaining: int,
) -> SNode:
    kept: list[Car] = []
    timed = list(timers)
    for ln, c, w in cars:
        if c < cell and w <= MIN_SPEED:
            continue  # never meets the agent, and leaves only after it has finished
        if c > cell and w >= MAX_SPEED:
            timed.append((ln, w, _leave_steps(c, w)))  # never meets it until it re-enters
        else:
            kept.append((ln, c, w))
    return (lane, cell, speed, tuple(sorted(kept)), tuple(sorted(timed)),
            tuple(sorted(waiting)), min(remaining, _steps_to_finish(cell)))


def canonical_node_stochastic(state: HighwayState, remaining: int) -> SNode:
    """The memo key of ``state`` under stochastic traffic."""
    cars = [(ln, c, w) for _, ln, c, w in state.cars_on_road()]
    waiting = [(state.lane[j], state.speed[j]) for j in range(len(state.status))
               if state.status[j] == WAITING]
    return _canonical_stochastic(state.ego_lane, state.ego_cell, state.ego_speed, cars, [],
                                 waiting, remaining)


Outcomes = dict[tuple[tuple[Car, ...], tuple[Wait, ...]], float]


class StochasticExpectimax:
    """Memoised expectimax over stochastic re-entries, exact within a node budget."""

    def __init__(self, budget: int = STOCHASTIC_NODE_BUDGET) -> None:
        self.memo: dict[SNode, float] = {}
        self.budget = budget
        self.nodes = 0
        self.work = 0
        self._draws: dict[tuple[int, int, int, int], Outcomes] = {}

    def _spend(self, work: int) -> None:
        self.work += work
        if self.work > self.budget:
            raise ExactValueUnavailable(
                f"the exact P*_φ of this state needs more than {self.budget} node values "
                "and children under stochastic traffic"
            )

    def _draw(self, wait: Wait, ego_cell: int, ego_speed: int) -> Outcomes:
        """What one waiting car's draw does: ``{(entered cars, still waiting): p}``."""
        key = (*wait, ego_cell, ego_speed)
        hit = self._draws.get(key)
        if hit is not None:
            return hit
        ln, w = wait
        allowed = entry_table()[ego_speed, w, min(ego_cell, EGO_CELLS - 1)]
        out: Outcomes = {}
        p = 1.0 / ROAD_LENGTH
        for c in range(ROAD_LENGTH):
            if not allowed[c]:
                k = ((), (wait,))
            elif c < ego_cell and w <= MIN_SPEED:
                k = ((), ())  # enters behind, harmless for good
            else:
                k = (((ln, c, w),), ())
            out[k] = out.get(k, 0.0) + p
        self._draws[key] = out
        return out

    def q_value(self, node: SNode, action: int, bound: float = 1.0) -> float:
        """Least failure probability after ``action`` in ``node``; stops early (returning a
        value ≥ ``bound``) once the action cannot beat ``bound``."""
        lane, cell, speed, cars, timers, waiting, remaining = node
        lane_new, v, off_road = agent_move(lane, speed, action)
        if off_road or crash_scalar(cell, lane, lane_new, v, list(cars)):
            return 1.0
        new_cell = cell + v + 1
        if new_cell >= ROAD_LENGTH or remaining <= 1:
            return 0.0
        moved: list[Car] = []
        waits = list(waiting)
        for ln, c, w in cars:
            if c + w + 1 >= ROAD_LENGTH:
                waits.append((ln, w))
            else:
                moved.append((ln, c + w + 1, w))
        ticking: list[Timer] = []
        for ln, w, k in timers:
            if k <= 1:
                waits.append((ln, w))
            else:
                ticking.append((ln, w, k - 1))
        outcomes: Outcomes = {((), ()): 1.0}
        for wt in sorted(waits):
            draw = self._draw(wt, new_cell, v)
            self._spend(len(outcomes) * len(draw))  # before the product, not after
            merged: Outcomes = {}
            for (cs, ws), p in outcomes.items():
                for (dc, dw), q in draw.items():
                    key = (cs + dc, ws + dw)
                    merged[key] = merged.get(key, 0.0) + p * q
            outcomes = merged
        children: dict[SNode, float] = {}
        for (cs, ws), p in outcomes.items():
            child = _canonical_stochastic(lane_new, new_cell, v, [*moved, *cs], ticking,
                                          list(ws), remaining - 1)
            children[child] = children.get(child, 0.0) + p
        total = 0.0
        for child, p in sorted(children.items(), key=lambda kv: -kv[1]):
            total += p * self.value(child)
            if total >= bound:
                return total
        return total

    def value(self, node: SNode) -> float:
        hit = self.memo.get(node)
        if hit is not None:
            return hit
        self.nodes += 1
        self._spend(1)
        best = 1.0
        for a in SEARCH_ORDER:
            q = self.q_value(node, int(a), best)
            if q < best:
                best = q
                if best == 0.0:
                    break
        self.memo[node] = best
        return best


def min_failure_probability(
    state: HighwayState, max_steps: int, traffic: str = TRAFFIC_ENTRY
) -> float:
    """P*_φ(state) over runs of at most ``max_steps`` steps (stochastic traffic: exact or
    ``ExactValueUnavailable``)."""
    if check_traffic(traffic) == TRAFFIC_STOCHASTIC:
        return StochasticExpectimax().value(canonical_node_stochastic(state, max_steps))
    return Expectimax().value(canonical_node(state, max_steps))

