"""Preflight health checks: each catches its problem, names it, and can be skipped."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from pifuzz_dsl.engine.adapter import Outcome, StepResult
from pifuzz_dsl.engine.preflight import CHECKS, run_preflight
from tests.fixtures.toy_domain import GreedyToyPolicy, Rejected, ToyAdapter, toy_compiled


class WindyAdapter(ToyAdapter):
    """Ignores set_seed: a hidden, ever-advancing generator crashes the agent now and then."""

    def __init__(self) -> None:
        super().__init__()
        self._hidden = np.random.default_rng(0)

    def step(self, action: Any) -> StepResult:
        result = super().step(action)
        if result.outcome is None and self._hidden.random() < 0.2:
            return StepResult(result.observation, -1.0, Outcome.FAILURE)
        return result


class CoinPolicy(GreedyToyPolicy):
    """π(s) that flips a coin: not a function of the observation."""

    def __init__(self) -> None:
        self._rng = np.random.default_rng(1)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self._rng.integers(0, 3, size=obs.shape[0])


class RejectAll:
    name = "reject_all"
    direction = "unrelax"

    def apply(self, view: Any, rng: np.random.Generator, helpers: Any) -> Any:
        return Rejected("guard", "never")


def names(problems: list) -> set[str]:
    return {p.check for p in problems}


def test_a_healthy_setup_passes() -> None:
    assert run_preflight(toy_compiled(), ToyAdapter(), GreedyToyPolicy(), 0) == []


def test_a_nondeterministic_environment_is_caught() -> None:
    problems = run_preflight(toy_compiled(), WindyAdapter(), GreedyToyPolicy(), 0)
    assert names(problems) == {"env-determinism"}
    assert "same state and seed gave two different runs" in problems[0].render()
    assert run_preflight(toy_compiled(), WindyAdapter(), GreedyToyPolicy(), 0,
                         {"env-determinism"}) == []


def test_a_nondeterministic_policy_is_caught() -> None:
    problems = run_preflight(toy_compiled(), ToyAdapter(), CoinPolicy(), 0,
                             {"env-determinism"})
    assert names(problems) == {"policy-determinism"}


def test_guards_that_reject_almost_everything_are_caught() -> None:
    compiled = toy_compiled()
    compiled.unrelaxations = [RejectAll()]
    problems = run_preflight(compiled, ToyAdapter(), GreedyToyPolicy(), 0)
    assert names(problems) == {"guards"}
    assert "198 of 198 unrelax candidates were rejected (guard 198)" in problems[0].message


def test_slow_rollouts_are_caught() -> None:
    problems = run_preflight(toy_compiled(), ToyAdapter(), GreedyToyPolicy(), 0,
                             slow_rollout_s=0.0)
    assert names(problems) == {"rollout-speed"}
    assert run_preflight(toy_compiled(), ToyAdapter(), GreedyToyPolicy(), 0,
                         {"rollout-speed"}, slow_rollout_s=0.0) == []


def test_unknown_check_names_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown check"):
        run_preflight(toy_compiled(), ToyAdapter(), GreedyToyPolicy(), 0, {"nosuch"})
    assert len(CHECKS) == 4
