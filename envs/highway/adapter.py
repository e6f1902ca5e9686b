"""``HighwayAdapter``: the own Highway as a narrow adapter (``pifuzz_dsl.domain``).

``HighwaySimulator`` writes only the simulator: the paper's interface, the view of a state
and how a validated `ViewDiff` changes one. The schema (``envs/highway/schema.py``) does
the rest: bounds, the number of cars and the identity of a car (its ``_slot``) are checked
before ``apply_diff`` runs. ``HighwayAdapter`` is the same class as an ``EnvAdapter``,
the name specs and campaign folders use. Both optional capabilities stay: ``rollout_batch``
(numpy-batched, bit-identical to the one-at-a-time loop) and the exact searches of
``envs.highway.search`` (``solvable``, ``min_failure_probability``).

Views (see ``envs/highway/schema.py``)::

    {"ego": {"lane": 1, "cell": 14, "speed": 2},
     "cars": [{"lane": 0, "cell": 46, "speed": 5, "_slot": 0}, ...]}

``cars`` lists the cars *on the road*; a car's ``_slot`` names its random stream. A car
missing from a view is removed (its slot becomes EMPTY and never re-enters); a car without
``_slot`` takes the lowest EMPTY slot. Cars that left the road and wait to re-enter are not
part of the view and are kept from the base state.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from envs.highway import search
from envs.highway.batched import run_batch
from envs.highway.dynamics import (
    DEFAULT_MAX_STEPS,
    EMPTY,
    GAMMA,
    LANE_SPEEDS,
    N_ACTIONS,
    ON,
    REWARD_CRASH,
    REWARD_SUCCESS,
    TRAFFIC_ENTRY,
    HighwayState,
    StepOutcome,
    check_traffic,
    normalize_seed,
    random_initial_state,
    step_scalar,
)
from envs.highway.observation import AHEAD, BEHIND, OBS_SIZE, observe
from envs.highway.render import render_state
from envs.highway.schema import MAX_CARS, N_LANES, SCHEMA
from envs.highway.serialize import state_from_json, state_to_json
from pifuzz_dsl.domain import SnapshotAdapter, ViewDiff
from pifuzz_dsl.domain.wrapper import wrapper_class
from pifuzz_dsl.engine.adapter import (
    ActFn,
    CandidateRejected,
    Outcome,
    Run,
    SearchBudget,
    SearchResult,
    View,
)
from pifuzz_dsl.engine.rollout import RunStop

_REWARD = {StepOutcome.CRASH: REWARD_CRASH, StepOutcome.SUCCESS: REWARD_SUCCESS}
_OUTCOME = {StepOutcome.CRASH: Outcome.FAILURE, StepOutcome.SUCCESS: Outcome.SUCCESS}
_OUTCOME_BY_CODE = {int(StepOutcome.RUNNING): Outcome.TRUNCATED} | {
    int(code): outcome for code, outcome in _OUTCOME.items()
}
"""A batched run's outcome by its last step's code (still running: cut at the horizon)."""
_REWARD_BY_CODE = {int(code): reward for code, reward in _REWARD.items()}


def _run(actions: list[int] | None, steps: int, code: int) -> Run:
    """The run the batched kernel describes by its actions, length and last step's code."""
    run = Run(outcome=_OUTCOME_BY_CODE[code], steps=steps, actions=actions or [])
    if code != StepOutcome.RUNNING:
        run.discounted_return += GAMMA ** (steps - 1) * _REWARD_BY_CODE[code]
    return run


def lane_speed(view: View, lane: int) -> int:
    """The constant traffic speed of ``lane`` (0: 5, 1: 1)."""
    if not 0 <= int(lane) < N_LANES:
        raise ValueError(f"lane must be 0..{N_LANES - 1}, got {lane}")
    return LANE_SPEEDS[int(lane)]


def free(view: View, lane: int, cell: int) -> bool:
    """True when neither a car nor the agent occupies ``(lane, cell)`` in ``view``."""
    ego = view["ego"]
    if ego["lane"] == lane and ego["cell"] == cell:
        return False
    return not any(c["lane"] == lane and c["cell"] == cell for c in view["cars"])


def diversity_vector(state: HighwayState) -> np.ndarray:
    """``[lane, cell, speed, gap ahead and behind in lane 0, the same in lane 1]``.

    Gaps count cells from the agent to the nearest car on the road, capped at the
    observation window (``AHEAD`` ahead, ``BEHIND`` behind), so traffic the policy cannot
    see does not make two states different. In cell units a DIV_THRESH of 3.6 means "about
    four cells or one lane and a speed step apart"."""
    gaps = [float(AHEAD), float(BEHIND)] * N_LANES
    for _, lane, cell, _ in state.cars_on_road():
        d = cell - state.ego_cell
        if d >= 0:
            gaps[2 * lane] = min(gaps[2 * lane], float(d))
        else:
            gaps[2 * lane + 1] = min(gaps[2 * lane + 1], float(-d))
    return np.array([state.ego_lane, state.ego_cell, state.ego_speed, *gaps], dtype=np.float64)


class HighwaySimulator(SnapshotAdapter):
    """The Highway simulator and its views; the engine uses it as ``HighwayAdapter``.
    A state is a frozen value, so it is its own snapshot (``restore``/``capture``)."""

    schema: ClassVar = SCHEMA
    gamma: float = GAMMA
    ends_at_horizon = True

    def __init__(self, max_steps: int = DEFAULT_MAX_STEPS, traffic: str = TRAFFIC_ENTRY) -> None:
        """``traffic``: ``"entry"`` (``pifuzz/Highway-v0``) or ``"stochastic"`` (``-v1``;
        a spec selects it with ``adapter "...:HighwayAdapter" { traffic: "stochastic" }``)."""
        super().__init__()
        if max_steps < 1:
            raise ValueError(f"max_steps must be ≥ 1, got {max_steps}")
        self.max_steps = max_steps
        self.traffic = check_traffic(traffic)
        self.observation_space = gym.spaces.Box(0.0, 1.0, shape=(OBS_SIZE,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(N_ACTIONS)
        self._view_of: HighwayState | None = None
        self._view: View = {}

    # -- the paper's simulator interface -------------------------------------------
    def random_init(self, rng: np.random.Generator) -> HighwayState:
        return random_initial_state(rng)

    def restore(self, state: HighwayState) -> HighwayState:
        if not isinstance(state, HighwayState):
            raise TypeError(f"expected a HighwayState, got {type(state).__name__}")
        return state

    def capture(self, live: HighwayState) -> HighwayState:
        return live

    def set_seed(self, seed: int) -> None:
        """The traffic seed of the run; 0 until set."""
        super().set_seed(normalize_seed(seed))

    def advance(
        self, state: HighwayState, action: Any
    ) -> tuple[HighwayState, float, Outcome | None]:
        nxt, outcome = step_scalar(state, int(np.asarray(action).reshape(())), self.seed,
                                   self.traffic)
        return nxt, _REWARD.get(outcome, 0.0), _OUTCOME.get(outcome)

    def observation(self, state: HighwayState) -> np.ndarray:
        return observe(state)

    # -- what the engine needs around it -------------------------------------------
    def state_vector(self, state: HighwayState) -> np.ndarray:
        """Where the agent is and how close traffic is, in cells (see ``diversity_vector``).

        Not the observation: its 62 one-hot occupancy entries make two states whose cars
        sit one cell apart look as far apart as states with different traffic, and a
        distance of 3.6 then needs thirteen differing entries, so almost every walk is
        rejected as too close (measured: 717,665 trials for a pool of 20)."""
        return diversity_vector(state)

    def read_view(self, state: HighwayState) -> View:
        """The view of ``state``; the last one is kept, because an oracle diffs hundreds
        of candidates against the view of one state."""
        if self._view_of is not state:
            self._view = {
                "ego": {"lane": state.ego_lane, "cell": state.ego_cell, "speed": state.ego_speed},
                "cars": [
                    {"lane": ln, "cell": c, "speed": w, "_slot": j}
                    for j, ln, c, w in state.cars_on_road()
                ],
            }
            self._view_of = state
        return self._view

    def apply_diff(self, state: HighwayState, diff: ViewDiff) -> HighwayState:
        """The candidate state: the schema has checked bounds, the number of cars and every
        ``_slot``; what is left is what only the road knows (a car on the agent's cell, a
        car added when no slot is free). Waiting cars and ``t`` come from ``state``."""
        ego = diff.new["ego"]
        e_lane, e_cell = ego["lane"], ego["cell"]
        for i, car in enumerate(diff.new["cars"]):
            if car["lane"] == e_lane and car["cell"] == e_cell:
                raise CandidateRejected(f"cars[{i}] occupies the agent's cell ({e_lane}, {e_cell})")
        status, lane = list(state.status), list(state.lane)
        cell, speed = list(state.cell), list(state.speed)
        cars = diff.set_change("cars")
        if cars is not None:
            for car in cars.removed:
                j = car["_slot"]
                status[j], lane[j], cell[j], speed[j] = EMPTY, 0, 0, 0
            for edit in cars.changed:
                j = edit.key
                lane[j], cell[j], speed[j] = edit.new["lane"], edit.new["cell"], edit.new["speed"]
            for car in cars.added:
                j = next((k for k in range(MAX_CARS) if status[k] == EMPTY), None)
                if j is None:
                    raise CandidateRejected(f"no free car slot (all {MAX_CARS} in use)")
                status[j], lane[j], cell[j], speed[j] = ON, car["lane"], car["cell"], car["speed"]
        return HighwayState(
            t=state.t,
            ego_lane=e_lane,
            ego_cell=e_cell,
            ego_speed=ego["speed"],
            status=tuple(status),
            lane=tuple(lane),
            cell=tuple(cell),
            speed=tuple(speed),
        )

    def helpers(self) -> dict[str, Callable[..., Any]]:
        return {"lane_speed": lane_speed, "free": free}

    def state_to_json(self, state: HighwayState) -> Any:
        return state_to_json(state)

    def state_from_json(self, data: Any) -> HighwayState:
        return state_from_json(data)

    def render(self, state: HighwayState) -> np.ndarray:
        return render_state(state)

    # -- optional capabilities -------------------------------------------------------
    def rollout(self, state: HighwayState, seed: int, act: ActFn) -> Run:
        """One run through ``set_state/set_seed/step`` (the reference for ``rollout_batch``)."""
        self.set_state(state)
        self.set_seed(seed)
        run = Run(outcome=Outcome.TRUNCATED, steps=0)
        while True:
            a = int(np.asarray(act(self.observe()[None, :])).reshape(-1)[0])
            res = self.step(a)
            run.actions.append(a)
            run.discounted_return += GAMMA**run.steps * res.reward
            run.steps += 1
            if res.outcome is not None:
                run.outcome = res.outcome
                return run

    def rollout_batch(self, states: list[HighwayState], seeds: list[int], act: ActFn) -> list[Run]:
        """All runs at once: one ``act`` call per step for the live runs, finished runs
        dropped (``envs.highway.batched``, the numpy kernel). Returns exactly what
        ``rollout`` returns for each (state, seed)."""
        if len(states) != len(seeds):
            raise ValueError(f"{len(states)} states but {len(seeds)} seeds")
        if not states:
            return []
        seed_arr = np.array([normalize_seed(s) for s in seeds], dtype=np.uint64)
        histories, ends, codes = run_batch(states, seed_arr, act, self.max_steps, self.traffic)
        return [_run(a, k, code) for a, k, code in zip(histories, ends, codes, strict=True)]

    def rollout_batch_until(self, states: list[HighwayState], seeds: list[int], act: ActFn,
                            stop: RunStop) -> list[Run | None]:
        """``rollout_batch`` that leaves out the runs ``stop`` no longer wants (``None``):
        an oracle that has decided a candidate from some of its runs drops the others at
        the next step, as the one-at-a-time loop skips them. Each run returned is the run
        ``rollout_batch`` gives for its pair."""
        if len(states) != len(seeds):
            raise ValueError(f"{len(states)} states but {len(seeds)} seeds")
        out: list[Run | None] = [None] * len(states)
        if not states:
            return out

        def finished(i: int, actions: list[int], k: int, code: int) -> None:
            out[i] = _run(actions, k, code)
            stop.finished(i, out[i])  # type: ignore[arg-type]

        seed_arr = np.array([normalize_seed(s) for s in seeds], dtype=np.uint64)
        run_batch(states, seed_arr, act, self.max_steps, self.traffic, wanted=stop.wanted,
                  finished=finished)
        return out

    def solvable(self, state: HighwayState, seed: int) -> bool:
        """Does some action sequence reach cell 100 within the horizon under ``seed``?"""
        return self.winning_actions(state, seed) is not None

    def winning_actions(self, state: HighwayState, seed: int) -> list[int] | None:
        """A succeeding action sequence under ``seed`` (a witness for ``solvable``)."""
        return search.winning_actions(state, normalize_seed(seed), self.max_steps, self.traffic)

    def search_winning_actions(
        self,
        state: HighwayState,
        seed: int,
        budget: SearchBudget,
        *,
        act: ActFn | None = None,
        reference: Sequence[Any] | None = None,
    ) -> SearchResult:
        """``BoundedSearch`` answered exactly by the memoised exhaustive search: found is
        ``solvable`` and the space is always covered (``exhausted``), so a generic driver
        can be checked against ground truth. The budget, ``act`` and ``reference`` are
        ignored: the exact search takes milliseconds (nodes are simulated steps)."""
        del budget, act, reference
        start = time.perf_counter()
        actions, nodes = search.winning_actions_counted(
            state, normalize_seed(seed), self.max_steps, self.traffic
        )
        return SearchResult(
            found=actions is not None,
            actions=actions,
            nodes=nodes,
            elapsed_s=time.perf_counter() - start,
            exhausted=True,
            detail="exact memoised depth-first search",
        )

    def min_failure_probability(self, state: HighwayState) -> float:
        """P*_φ(s), exact (expectimax over the re-entry events; see ``search``). Under
        stochastic traffic only within a node budget, else ``ExactValueUnavailable``."""
        return search.min_failure_probability(state, self.max_steps, self.traffic)


class HighwayAdapter(wrapper_class(HighwaySimulator)):  # type: ignore[misc]
    """``HighwaySimulator`` as an ``EnvAdapter``: what specs name, the engine builds and
    the tests hold (``from_view`` validates against the schema, then ``apply_diff``)."""
