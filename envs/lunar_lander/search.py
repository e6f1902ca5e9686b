"""A bounded search for a landing from a LunarLander state under a fixed seed.

Under a fixed seed a run is a function of its actions, so "was this failure avoidable?"
is "does some action sequence land?". The full tree (4 actions, up to 1000 steps) is
hopeless, so the search works on **macro-actions**: a macro is held for
``MACRO_STEPS`` = 10 world steps (0.2 s of flight, about what the engines need to change
the lander's motion visibly), which cuts the depth of a landing from ~300 decisions to
~30. The macros are "hold action a" for a in 0..3 and, first, ``PILOT``: gymnasium's
heuristic lander controller for the same 10 steps (closed loop; the actions it takes
are recorded like any others). At every node the holds are ordered by the pilot's vote.

Two phases, both returning a concrete action list that the caller can replay:

1. **The policy with one deviation** (when the policy ``act`` is given): follow the
   policy's own failing run (``reference``) up to step j, hold one action for a macro,
   then let the policy fly on. Deviation points go from the crash backwards. This asks
   the question closest to the policy: would a different choice at one moment have
   saved the run? Candidates run side by side with one policy call per step.
2. **Depth-first search over macros**, iterated on the number of *discrepancies* (choices
   other than a node's first child, i.e. other than the pilot): iteration d is a plain
   depth-first search that leaves the heuristic order at most d times (limited
   discrepancy search). Plain DFS would spend any budget permuting the last few macros
   before the first crash; bounding discrepancies spreads it over the whole horizon.
   When the whole tree of k-step macros is covered without a landing (every branch
   crashes: typical when the crash is a few dozen steps away), the search repeats with
   shorter macros (k = 5, 2) and finally with k = 1 as one plain DFS over all four
   actions, which enumerates *every* action sequence.

Restoring a node is exact: Box2D worlds cannot be copied, so a simulator goes back to a
node by the adapter's own replay (``set_state``, ``set_seed``, then the node's actions);
it only moves forward without a replay while descending. Measured here: one world step
≈ 60 µs, a replay of 200 steps ≈ 13 ms, so a restore costs about as much as the flight it
repeats; no snapshot is cheaper and still exact.

What the answer means: ``found=True`` is conclusive (the failure was avoidable; the
actions land). A covered tree of k > 1 macros proves nothing (macros do not cover all
sequences), so ``exhausted`` is True only when the final k = 1 search covered every
action sequence without a landing: a proof that the failure was unavoidable, within reach
only when every sequence fails within a few steps. Otherwise "not found" means "not
shown avoidable within the budget". A node is one macro (≤ 10 steps) in one simulator; under a
node budget alone the search is deterministic, under a time budget it stops wherever the
clock says. A landing is ``Outcome.SUCCESS`` (the lander at rest); a run that only
survives until the time limit is not counted, so with ``truncation success`` the count of
avoidable failures is a lower bound.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from gymnasium.envs.box2d.lunar_lander import heuristic

from pifuzz_dsl.engine.adapter import ActFn, Outcome, SearchBudget, SearchResult

if TYPE_CHECKING:
    from envs.lunar_lander.adapter import LanderState, LunarLanderAdapter

MACRO_STEPS = 10
"""World steps a macro-action lasts (see the module docstring)."""
PILOT = -1
"""The macro that flies gymnasium's heuristic controller for ``MACRO_STEPS`` steps."""
HOLD_ORDER = (2, 0, 1, 3)
"""Tie order of the held actions after the pilot's vote: main engine, noop, left, right."""
REFINE = (5, 2)
"""Shorter macros tried when the tree of longer ones is covered without a landing."""
DEVIATION_CHUNK = 16
"""Phase-1 candidates flown side by side (one policy call per step for all of them)."""

Macro = int
"""``PILOT`` or an action 0..3 to hold."""


class _BudgetSpent(Exception):
    """The node or time budget ran out; the search stops where it is."""


class _Clock:
    """Counts nodes and checks both bounds before a node is spent."""

    def __init__(self, budget: SearchBudget) -> None:
        self.budget = budget
        self.start = time.perf_counter()
        self.nodes = 0

    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    def charge(self, n: int = 1) -> None:
        limit = self.budget.max_nodes
        if limit is not None and self.nodes + n > limit:
            raise _BudgetSpent
        if self.budget.max_seconds is not None and self.elapsed() >= self.budget.max_seconds:
            raise _BudgetSpent
        self.nodes += n


class _Sim:
    """One simulator (a private adapter) positioned at an action sequence from the state.

    ``goto`` restores a node by replay unless the simulator is already on the way to it,
    in which case it only steps forward."""

    def __init__(self, worker: LunarLanderAdapter, state: LanderState, seed: int) -> None:
        self.worker = worker
        self.state = state
        self.seed = seed
        self.at: list[int] = []
        self.restores = 0
        self._fresh()

    def _fresh(self) -> None:
        self.worker.set_state(self.state)
        self.worker.set_seed(self.seed)
        self.at = []

    def goto(self, actions: Sequence[int]) -> Outcome | None:
        n = len(self.at)
        if not (n <= len(actions) and list(actions[:n]) == self.at):
            self.restores += 1
            self._fresh()
            n = 0
        outcome = None
        for a in actions[n:]:
            outcome = self.step(a)
        return outcome

    def step(self, action: int) -> Outcome | None:
        self.at.append(int(action))
        return self.worker.step(int(action)).outcome

    def observe(self) -> np.ndarray:
        return self.worker.observe()

    def pilot_action(self) -> int:
        return int(heuristic(self.worker._env, self.observe()))


@dataclass
class LandingSearch:
    """The two-phase search of the module docstring, for one adapter.

    ``workers`` are private simulators (the adapter's own run is never disturbed); they
    are created on first use and reused across searches."""

    adapter: LunarLanderAdapter
    macro_steps: int = MACRO_STEPS
    use_pilot: bool = True

    def __post_init__(self) -> None:
        self._workers: list[LunarLanderAdapter] = []

    def _worker(self, i: int) -> LunarLanderAdapter:
        while len(self._workers) <= i:
            self._workers.append(type(self.adapter)())
        return self._workers[i]

    def close(self) -> None:
        for worker in self._workers:
            worker.close()
        self._workers = []

    # -- entry point ------------------------------------------------------------------
    def search(
        self,
        state: LanderState,
        seed: int,
        budget: SearchBudget,
        *,
        act: ActFn | None = None,
        reference: Sequence[int] | None = None,
    ) -> SearchResult:
        clock = _Clock(budget)
        horizon = self.adapter.max_steps
        detail = ""
        try:
            if act is not None:
                ref = list(reference) if reference is not None else None
                found = self._one_deviation(state, seed, act, ref, horizon, clock)
                if found is not None:
                    return self._result(clock, found, "policy with one deviation")
            for k in self._schedule():
                found, depth = self._discrepancy_dfs(state, seed, horizon, clock, k)
                if found is not None:
                    return self._result(clock, found, f"macro DFS, k={k}, {depth} discrepancies")
            return SearchResult(
                False, None, clock.nodes, clock.elapsed(), True,
                "every action sequence fails (complete 1-step search): unavoidable",
            )
        except _BudgetSpent:
            detail = "budget spent"
        return SearchResult(False, None, clock.nodes, clock.elapsed(), False, detail)

    def _schedule(self) -> list[int]:
        """Macro lengths to try in turn, coarse to fine, ending with 1 (every sequence)."""
        return sorted({k for k in REFINE if k < self.macro_steps} | {self.macro_steps, 1},
                      reverse=True)

    @staticmethod
    def _result(clock: _Clock, actions: list[int], how: str) -> SearchResult:
        return SearchResult(True, actions, clock.nodes, clock.elapsed(), False, how)

    # -- phase 1: the policy with one deviation ----------------------------------------
    def _one_deviation(
        self,
        state: LanderState,
        seed: int,
        act: ActFn,
        reference: list[int] | None,
        horizon: int,
        clock: _Clock,
    ) -> list[int] | None:
        k = self.macro_steps
        if reference is None:
            reference = self._policy_run(state, seed, act, horizon)
        candidates: list[list[int]] = []
        for j in range((max(len(reference), 1) - 1) // k * k, -1, -k):
            span = min(k, horizon - j)
            for a in HOLD_ORDER:
                if reference[j : j + span] != [a] * span:
                    candidates.append(reference[:j] + [a] * span)
        for start in range(0, len(candidates), DEVIATION_CHUNK):
            found = self._fly_policy(
                state, seed, candidates[start : start + DEVIATION_CHUNK], act, horizon, clock
            )
            if found is not None:
                return found
        return None

    def _policy_run(self, state: LanderState, seed: int, act: ActFn, horizon: int) -> list[int]:
        sim = _Sim(self._worker(0), state, seed)
        for _ in range(horizon):
            if sim.step(int(np.asarray(act(sim.observe()[None])[0]).item())) is not None:
                break
        return sim.at

    def _fly_policy(
        self,
        state: LanderState,
        seed: int,
        prefixes: list[list[int]],
        act: ActFn,
        horizon: int,
        clock: _Clock,
    ) -> list[int] | None:
        """Replay each prefix in its own simulator, then let the policy fly them side by
        side; the first prefix (in order) whose run lands wins."""
        k = self.macro_steps
        clock.charge(len(prefixes))  # the deviating macro of each candidate
        sims = [_Sim(self._worker(i), state, seed) for i in range(len(prefixes))]
        ends: list[Outcome | None] = [sim.goto(p) for sim, p in zip(sims, prefixes, strict=True)]
        live = [i for i, end in enumerate(ends) if end is None and len(sims[i].at) < horizon]
        steps = 0
        while live:
            if steps % k == 0:
                clock.charge(len(live))
            obs = np.stack([sims[i].observe() for i in live])
            actions = np.asarray(act(obs)).reshape(len(live), -1)[:, 0]
            still = []
            for i, a in zip(live, actions, strict=True):
                ends[i] = sims[i].step(int(a))
                if ends[i] is None and len(sims[i].at) < horizon:
                    still.append(i)
            live = still
            steps += 1
        for sim, end in zip(sims, ends, strict=True):
            if end is Outcome.SUCCESS:
                return list(sim.at)
        return None

    # -- phase 2: depth-first search over macros, by discrepancies ---------------------
    def _children(self, sim: _Sim, k: int) -> list[Macro]:
        """The pilot first, then the holds by the pilot's vote. With k = 1 the pilot's one
        step equals one of the holds, so it is left out and the children are exactly the
        four actions (the search then enumerates every sequence)."""
        vote = sim.pilot_action()
        holds = [vote] + [a for a in HOLD_ORDER if a != vote]
        return ([PILOT] if self.use_pilot and k > 1 else []) + holds

    def _apply(self, sim: _Sim, macro: Macro, horizon: int, k: int) -> Outcome | None:
        for _ in range(k):
            action = sim.pilot_action() if macro == PILOT else macro
            outcome = sim.step(action)
            if outcome is not None:
                return outcome
            if len(sim.at) >= horizon:
                return Outcome.TRUNCATED
        return None

    def _discrepancy_dfs(
        self, state: LanderState, seed: int, horizon: int, clock: _Clock, k: int
    ) -> tuple[list[int] | None, int]:
        """(landing or None, discrepancies used); returns None only once the whole tree
        of k-step macros is covered (every branch failed or hit the horizon)."""
        sim = _Sim(self._worker(0), state, seed)
        # With 1-step macros the aim is completeness: one plain DFS visits each node once,
        # where iterating on discrepancies would revisit the upper tree every round.
        limit = 0 if k > 1 else horizon
        while True:
            cut = [False]
            found = self._dfs(sim, (), 0, limit, horizon, clock, cut, k)
            if found is not None or not cut[0]:
                return found, limit
            limit += 1

    def _dfs(
        self,
        sim: _Sim,
        node: tuple[int, ...],
        used: int,
        limit: int,
        horizon: int,
        clock: _Clock,
        cut: list[bool],
        k: int,
    ) -> list[int] | None:
        sim.goto(node)
        children = self._children(sim, k)
        for i, macro in enumerate(children):
            spent = used + (i > 0)
            if spent > limit:
                cut[0] = True
                break
            clock.charge()
            sim.goto(node)
            outcome = self._apply(sim, macro, horizon, k)
            if outcome is Outcome.SUCCESS:
                return list(sim.at)
            if outcome is None:
                found = self._dfs(sim, tuple(sim.at), spent, limit, horizon, clock, cut, k)
                if found is not None:
                    return found
        return None


def search_landing(
    adapter: LunarLanderAdapter,
    state: LanderState,
    seed: int,
    budget: SearchBudget,
    *,
    act: ActFn | None = None,
    reference: Sequence[int] | None = None,
    macro_steps: int = MACRO_STEPS,
    use_pilot: bool = True,
) -> SearchResult:
    """One search with a throw-away ``LandingSearch`` (for experiments with the knobs)."""
    searcher = LandingSearch(adapter, macro_steps=macro_steps, use_pilot=use_pilot)
    try:
        return searcher.search(state, seed, budget, act=act, reference=reference)
    finally:
        searcher.close()
