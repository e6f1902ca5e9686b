"""Health checks before a campaign: cheap tests that catch a setup the oracles would
silently misjudge, before hours are spent on it.

π-fuzz's seed-bug oracles compare two runs under the same seed and call the difference
the policy's fault; that is only sound if the environment is a function of (state,
seed) and the policy a function of its observation. A spec whose guards reject almost
every candidate spends the whole oracle budget on rejections and finds nothing, and a
rollout that takes seconds makes a campaign's time limit meaningless. Each check has a
name, so a user who knows better can skip it (``--skip-check NAME``) or all of them
(``--no-preflight``). Nothing here knows a domain: it uses only the adapter protocol.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from pifuzz_dsl.engine.adapter import EnvAdapter, Run
from pifuzz_dsl.engine.candidates import Candidate, CandidateStream
from pifuzz_dsl.engine.faults import deadline, describe
from pifuzz_dsl.engine.rollout import single_rollout
from pifuzz_dsl.engine.seeds import derive_seed, generator
from pifuzz_dsl.policies.base import PolicyCallError

CHECKS = ("env-determinism", "policy-determinism", "guards", "rollout-speed")
GUARD_TRIES = 200
GUARD_MAX_REJECTED = 0.95
SLOW_ROLLOUT_S = 30.0
"""Seconds per rollout above which a campaign is hopeless: an oracle budget of a few
hundred rollouts per state would take hours per state (BipedalWalker takes ~2 s)."""
STATES = 3


@dataclass(frozen=True)
class PreflightProblem:
    check: str
    message: str

    def render(self) -> str:
        return f"preflight check {self.check!r} failed: {self.message}"


def _same_run(a: Run, b: Run) -> bool:
    return (
        a.outcome == b.outcome
        and a.steps == b.steps
        and a.actions == b.actions
        and a.discounted_return == b.discounted_return
    )


def run_preflight(
    compiled: Any,
    adapter: EnvAdapter,
    policy: Any,
    master_seed: int,
    skip: set[str] | frozenset[str] = frozenset(),
    *,
    step_timeout: float | None = None,
    slow_rollout_s: float = SLOW_ROLLOUT_S,
) -> list[PreflightProblem]:
    """Run every check not in ``skip``; returns the problems found (empty: healthy).

    Uses randomness keyed by the master seed under its own key, so it draws nothing a
    campaign's records depend on. Policy errors propagate (``PolicyCallError``)."""
    unknown = set(skip) - set(CHECKS)
    if unknown:
        raise ValueError(f"unknown check {sorted(unknown)[0]!r}; choose from {', '.join(CHECKS)}")
    if compiled.settings.max_steps:
        adapter.max_steps = int(compiled.settings.max_steps)
    problems: list[PreflightProblem] = []
    limit = None if step_timeout is None else step_timeout * max(1, adapter.max_steps)
    states: list[Any] = []
    try:
        for k in range(STATES):
            first = adapter.random_init(generator(master_seed, "preflight-init", k))
            again = adapter.random_init(generator(master_seed, "preflight-init", k))
            if adapter.state_to_json(first) != adapter.state_to_json(again):
                problems.append(
                    PreflightProblem(
                        "env-determinism",
                        "random_init gives different states for the same generator seed",
                    )
                )
            states.append(first)
    except PolicyCallError:
        raise
    except Exception as err:
        return [PreflightProblem("env-determinism", f"random_init raised {describe(err)[1]}")]

    if "env-determinism" not in skip or "rollout-speed" not in skip:
        seconds: list[float] = []
        for k, state in enumerate(states):
            seed = derive_seed(master_seed, "preflight-seed", k)
            try:
                started = time.monotonic()
                with deadline(limit):
                    a = single_rollout(adapter, policy.act, state, seed)
                seconds.append(time.monotonic() - started)
                with deadline(limit):
                    b = single_rollout(adapter, policy.act, state, seed)
            except PolicyCallError:
                raise
            except Exception as err:
                problems.append(
                    PreflightProblem("env-determinism", f"a rollout raised {describe(err)[1]}")
                )
                break
            if "env-determinism" not in skip and not _same_run(a, b):
                problems.append(
                    PreflightProblem(
                        "env-determinism",
                        f"the same state and seed gave two different runs ({a.outcome.value} "
                        f"after {a.steps} steps, then {b.outcome.value} after {b.steps}); "
                        "seed-bug oracles need set_state + set_seed to fix the run",
                    )
                )
                break
        mean = sum(seconds) / len(seconds) if seconds else 0.0
        if "rollout-speed" not in skip and mean > slow_rollout_s:
            problems.append(
                PreflightProblem(
                    "rollout-speed",
                    f"one rollout takes {mean:.1f} s (limit {slow_rollout_s:g} s): a state's "
                    f"oracles need hundreds of rollouts",
                )
            )

    if "policy-determinism" not in skip and states:
        obs = []
        for state in states:
            adapter.set_state(state)
            obs.append(adapter.observe())
        batch = np.stack(obs)
        if not np.array_equal(np.asarray(policy.act(batch)), np.asarray(policy.act(batch))):
            problems.append(
                PreflightProblem(
                    "policy-determinism",
                    "the policy returns different actions for the same observations; "
                    "π(s) must be deterministic",
                )
            )

    if "guards" not in skip and states:
        problems.extend(_check_guards(compiled, adapter, states, master_seed))
    return problems


def _check_guards(
    compiled: Any, adapter: EnvAdapter, states: list[Any], master_seed: int
) -> list[PreflightProblem]:
    """Per direction: the share of GUARD_TRIES candidates (spread over the sample
    states) that a guard, a bound or the adapter rejects."""
    problems: list[PreflightProblem] = []
    helpers = adapter.helpers()
    for direction, operators in (
        ("relax", list(compiled.relaxations)),
        ("unrelax", list(compiled.unrelaxations)),
    ):
        if not operators:
            continue
        per_state = GUARD_TRIES // len(states)
        accepted = tried = 0
        reasons: dict[str, int] = {}
        for k, state in enumerate(states):
            stream = CandidateStream(
                adapter,
                operators,
                helpers,
                state,
                generator(master_seed, "preflight-guards", direction, k),
                per_state,
            )
            try:
                items = [stream.get(i) for i in range(per_state)]
            except Exception as err:
                problems.append(
                    PreflightProblem("guards", f"a {direction} operation raised {describe(err)[1]}")
                )
                return problems
            tried += len(items)
            accepted += sum(isinstance(item, Candidate) for item in items)
            for kind, n in stream.rejections.items():
                reasons[kind] = reasons.get(kind, 0) + n
        if tried and (tried - accepted) / tried > GUARD_MAX_REJECTED:
            top = ", ".join(f"{k} {v}" for k, v in sorted(reasons.items(), key=lambda kv: -kv[1]))
            problems.append(
                PreflightProblem(
                    "guards",
                    f"{tried - accepted} of {tried} {direction} candidates were rejected "
                    f"({top}); the oracles would test almost nothing",
                )
            )
    return problems
