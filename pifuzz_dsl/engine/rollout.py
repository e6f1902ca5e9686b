"""Runs of a policy from a state under a seed: ``E^r.σ[π, s]``, one at a time or batched.

``Rollouts`` is the one place the engine turns (state, seed) pairs into runs. When the
adapter offers ``rollout_batch`` it hands over whole batches (one policy call per step
for all live runs); otherwise it loops. Both paths give the same runs: the batched path
is an optimisation, never a different semantics.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

from pifuzz_dsl.engine.adapter import ActFn, BatchedRollouts, EnvAdapter, Outcome, Run, State
from pifuzz_dsl.engine.faults import deadline


def to_jsonable_action(action: Any) -> Any:
    """Actions as plain JSON values (ints for Discrete, lists of floats for Box)."""
    arr = np.asarray(action)
    if arr.ndim == 0:
        return arr.item()
    return arr.tolist()


def sample_action(space: gym.Space, rng: np.random.Generator) -> Any:
    """A uniformly random action drawn from ``rng`` (not from the space's own generator,
    so walks stay a function of the master seed)."""
    if isinstance(space, gym.spaces.Discrete):
        return int(space.start + rng.integers(space.n))
    if isinstance(space, gym.spaces.Box):
        return rng.uniform(space.low, space.high).astype(space.dtype)
    if isinstance(space, gym.spaces.MultiDiscrete):
        return (rng.random(space.nvec.shape) * space.nvec).astype(np.int64)
    raise TypeError(f"pifuzz cannot sample actions from a {type(space).__name__} space")


def single_rollout(adapter: EnvAdapter, act: ActFn, state: State, seed: int) -> Run:
    """The reference path: ``setState``, ``setSeed``, then step until the episode ends."""
    adapter.set_state(state)
    adapter.set_seed(seed)
    actions: list[Any] = []
    ret = 0.0
    discount = 1.0
    for step in range(adapter.max_steps):
        obs = adapter.observe()
        action = act(obs[None])[0]
        result = adapter.step(action)
        actions.append(to_jsonable_action(action))
        ret += discount * result.reward
        discount *= adapter.gamma
        if result.outcome is not None:
            return Run(result.outcome, step + 1, actions, ret)
    return Run(Outcome.TRUNCATED, adapter.max_steps, actions, ret)


def run_failed(run: Run, truncation_counts_as: str) -> bool:
    """Did the run satisfy φ? A truncation counts as the spec says."""
    if run.outcome is Outcome.FAILURE:
        return True
    if run.outcome is Outcome.TRUNCATED:
        return truncation_counts_as == "failure"
    return False


class RunStop(Protocol):
    """Which runs of a batch are still needed (``Rollouts.run_until``). An oracle that can
    decide a candidate from some of its runs (MMBug: as many failures as the pool state
    has, and the candidate can no longer fail less often) says so, and the candidate's
    other runs are left out. Indices are positions in the batch."""

    def wanted(self, i: int) -> bool:
        """Is run ``i`` still needed (asked before it starts and after every step)?"""
        ...

    def finished(self, i: int, run: Run) -> None:
        """Run ``i`` ended with ``run``."""
        ...


@runtime_checkable
class StoppableRollouts(Protocol):
    """Optional: ``rollout_batch`` that leaves out the runs ``stop`` no longer wants: the
    runs it returns are the runs ``rollout_batch`` gives, and ``None`` for a run left out."""

    def rollout_batch_until(self, states: list[State], seeds: list[int], act: ActFn,
                            stop: RunStop) -> list[Run | None]: ...


@dataclass
class RolloutStats:
    rollouts: int = 0
    steps: int = 0


class Rollouts:
    """Turns (state, seed) pairs into runs of one policy on one adapter."""

    def __init__(
        self,
        adapter: EnvAdapter,
        act: ActFn,
        *,
        batched: bool = True,
        step_timeout: float | None = None,
    ) -> None:
        self.adapter = adapter
        self.act = act
        self.batched = batched and isinstance(adapter, BatchedRollouts)
        self.stats = RolloutStats()
        self.step_timeout = step_timeout
        """Seconds per step of the horizon a rollout may take before it counts as hung
        (one timer per batch, or per run on the one-at-a-time path; see ``faults``)."""

    def _limit(self) -> float | None:
        if self.step_timeout is None:
            return None
        return self.step_timeout * max(1, int(self.adapter.max_steps))

    def run(self, state: State, seed: int) -> Run:
        return self.run_many([state], [seed])[0]

    def run_many(self, states: Sequence[State], seeds: Sequence[int]) -> list[Run]:
        if len(states) != len(seeds):
            raise ValueError("states and seeds differ in length")
        if not states:
            return []
        if self.batched and len(states) > 1:
            # A batch of one goes the single path: same run (the adapter contract), and
            # a batched simulator's fixed cost per call (≈ 3× a single Highway run) buys
            # nothing there. Stop-at-first scans start with batches of one.
            with deadline(self._limit()):
                runs = self.adapter.rollout_batch(list(states), list(seeds), self.act)  # type: ignore[attr-defined]
        else:
            runs = []
            for s, r in zip(states, seeds, strict=True):
                with deadline(self._limit()):
                    runs.append(single_rollout(self.adapter, self.act, s, r))
        self.stats.rollouts += len(runs)
        self.stats.steps += sum(run.steps for run in runs)
        return runs

    def run_until(self, states: Sequence[State], seeds: Sequence[int], stop: RunStop
                  ) -> list[Run | None]:
        """``run_many`` that leaves out the runs ``stop`` no longer wants (``None`` in their
        place). Every run it returns is the run ``run_many`` gives for its pair; which runs
        are left out depends only on the runs that ended before, so it is the same in
        every process. An adapter without ``rollout_batch_until`` runs the batch whole."""
        if len(states) != len(seeds):
            raise ValueError("states and seeds differ in length")
        out: list[Run | None] = [None] * len(states)
        if self.batched and len(states) > 1 and isinstance(self.adapter, StoppableRollouts):
            with deadline(self._limit()):
                out = self.adapter.rollout_batch_until(list(states), list(seeds), self.act, stop)
        elif self.batched and len(states) > 1:
            todo = [i for i in range(len(states)) if stop.wanted(i)]
            runs = self.run_many([states[i] for i in todo], [seeds[i] for i in todo])
            for i, run in zip(todo, runs, strict=True):
                out[i] = run
                stop.finished(i, run)
            return out  # run_many counted them
        else:
            for i, (s, r) in enumerate(zip(states, seeds, strict=True)):
                if not stop.wanted(i):
                    continue
                with deadline(self._limit()):
                    run = single_rollout(self.adapter, self.act, s, r)
                out[i] = run
                stop.finished(i, run)
        done = [run for run in out if run is not None]
        self.stats.rollouts += len(done)
        self.stats.steps += sum(run.steps for run in done)
        return out
