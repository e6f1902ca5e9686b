"""An empirical check of Definition 2: does each operation really go the way it claims?

The static checker proves an operation's direction against the spec's own ``harder when``
entries; if those entries are wrong (``fewer cars`` is harder), every proof is a proof of
the wrong thing, and the oracles' reports stop being sound. This check asks the simulator
instead. It samples states (random initial states, then a short random walk), applies
each operation once to get a pair (harder, easier) — ``relax``: (s, relax(s)); ``unrelax``:
(unrelax(t), t), t a sampled state or one of its relaxations — and takes action sequences
that *succeed from the harder state* under a seed r: the policy's own run, a few random
ones, and, where the adapter searches exhaustively, a searched one. Definition 2 asks for
a policy on the easier state that succeeds wherever one on the harder state does; the
paper's argument for its relaxations is "take the same decisions". So:

* the same actions failing from the easier state under r is a counterexample to that
  argument (``kind="actions"``): the operation is probably not a relaxation;
* ``solvable(harder, r)`` and not ``solvable(easier, r)`` (exact search only) refutes
  Definition 2 outright (``kind="solvability"``): a state-feedback policy can follow any
  winning action sequence under a fixed seed, so the easier state would have to be
  solvable too.

Everything is drawn from generators keyed by the check's seed, so a report is
reproducible; each counterexample carries both states, the seed and the actions.
Passing the check is evidence, not proof: only the pairs it tried were checked.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from pifuzz_dsl.engine.adapter import (
    ActFn,
    CandidateRejected,
    EnvAdapter,
    ExhaustiveSearch,
    Outcome,
    State,
)
from pifuzz_dsl.engine.rollout import run_failed, sample_action, single_rollout, to_jsonable_action
from pifuzz_dsl.engine.seeds import derive_seed, generator

DYNAMIC_CODE = "RLX801"
RANDOM_SEQUENCES = 3
"""Random action sequences tried from each harder state (only winning ones are replayed)."""


@dataclass
class OperationTally:
    """What the check did with one operation."""

    operation: str
    direction: str
    source: str
    pairs: int = 0
    rejected: int = 0
    """Applications a guard, a bound or the adapter refused (no pair)."""
    sequences: int = 0
    """Winning action sequences from the harder state that were replayed."""
    inconclusive: int = 0
    """Replays that ran out of actions before the episode ended."""
    irreproducible: int = 0
    """Winning sequences that did not win again when replayed from the harder state."""
    counterexamples: int = 0
    solvability_checked: int = 0
    solvability_counterexamples: int = 0


@dataclass
class Counterexample:
    operation: str
    direction: str
    source: str
    kind: str
    """``actions`` (the same actions fail from the easier state) or ``solvability``."""
    origin: str
    """Where the actions came from: ``policy``, ``random`` or ``search``."""
    sample: int
    seed: int
    harder_state: Any
    easier_state: Any
    actions: list[Any]
    easier_outcome: str
    easier_steps: int


@dataclass
class DynamicReport:
    samples: int
    seed: int
    policy: str | None
    exhaustive: bool
    truncation: str
    tallies: dict[str, OperationTally] = field(default_factory=dict)
    counterexamples: list[Counterexample] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {
            "samples": self.samples,
            "seed": self.seed,
            "policy": self.policy,
            "exhaustive_search": self.exhaustive,
            "truncation": self.truncation,
            "operations": [asdict(t) for t in self.tallies.values()],
            "counterexamples": [asdict(c) for c in self.counterexamples],
            "notes": self.notes,
        }


def _as_action(space: gym.Space, action: Any) -> Any:
    if isinstance(space, gym.spaces.Box):
        return np.asarray(action, dtype=space.dtype)
    return action


def replay(
    adapter: EnvAdapter, state: State, seed: int, actions: Sequence[Any], truncation: str
) -> tuple[str, int]:
    """Play ``actions`` from ``state`` under ``seed``: ``("success"|"failure"|
    "truncated"|"unfinished", steps)``; a truncation is read as the spec says."""
    adapter.set_state(state)
    adapter.set_seed(seed)
    for i, action in enumerate(actions):
        outcome = adapter.step(_as_action(adapter.action_space, action)).outcome
        if outcome is Outcome.SUCCESS:
            return "success", i + 1
        if outcome is Outcome.FAILURE:
            return "failure", i + 1
        if outcome is Outcome.TRUNCATED:
            return ("failure" if truncation == "failure" else "truncated"), i + 1
    return "unfinished", len(actions)


def _random_run(
    adapter: EnvAdapter, state: State, seed: int, rng: np.random.Generator
) -> tuple[Outcome, list[Any]]:
    adapter.set_state(state)
    adapter.set_seed(seed)
    actions: list[Any] = []
    for _ in range(adapter.max_steps):
        a = sample_action(adapter.action_space, rng)
        actions.append(to_jsonable_action(a))
        outcome = adapter.step(a).outcome
        if outcome is not None:
            return outcome, actions
    return Outcome.TRUNCATED, actions


def sample_state(adapter: EnvAdapter, rng: np.random.Generator, walk_length: int) -> State:
    """A random initial state, then up to ``walk_length`` random steps (the fuzzer's
    mutations are walks too); a walk that ends the episode keeps its last live state."""
    state = adapter.random_init(rng)
    steps = int(rng.integers(0, walk_length + 1))
    adapter.set_state(state)
    adapter.set_seed(int(rng.integers(2**31)))
    for _ in range(steps):
        result = adapter.step(sample_action(adapter.action_space, rng))
        if result.outcome is not None:
            break
        state = adapter.get_state()
    return state


def _apply(adapter: EnvAdapter, op: Any, state: State, rng: np.random.Generator,
           helpers: dict[str, Callable[..., Any]]) -> State | None:
    result = op.apply(adapter.to_view(state), rng, helpers)
    if getattr(result, "kind", None) is not None:
        return None
    try:
        return adapter.from_view(state, result.view)
    except CandidateRejected:
        return None


def check_operations(
    compiled: Any,
    adapter: EnvAdapter,
    act: ActFn | None,
    *,
    samples: int,
    seed: int,
    policy_name: str | None = None,
    walk_length: int | None = None,
) -> DynamicReport:
    """Run the check for every operation of ``compiled`` on ``samples`` sampled states."""
    s = compiled.settings
    if s.max_steps:
        adapter.max_steps = int(s.max_steps)
    truncation = s.truncation
    walk = int(walk_length if walk_length is not None else s.walk_length)
    exhaustive = isinstance(adapter, ExhaustiveSearch)
    searcher = getattr(adapter, "winning_actions", None) if exhaustive else None
    report = DynamicReport(samples, seed, policy_name, exhaustive, truncation)
    if act is None:
        report.notes.append("no policy: only random (and searched) action sequences are used")
    if not exhaustive:
        report.notes.append(
            f"the {type(adapter).__name__} adapter has no exhaustive search: no searched "
            "sequences and no solvability check"
        )
    helpers = adapter.helpers()
    ops = list(compiled.operators)
    for op in ops:
        report.tallies[op.name] = OperationTally(op.name, op.direction, op.source)
    relaxations = [op for op in ops if op.direction == "relax"]

    for i in range(samples):
        rng = generator(seed, "dynamic-lint", "state", i)
        base = sample_state(adapter, rng, walk)
        # unrelax also starts from relaxed states: the pairs (t, unrelax(t)) of the brief.
        starts = [base]
        for j, op in enumerate(relaxations):
            t = _apply(adapter, op, base, generator(seed, "dynamic-lint", "start", i, j), helpers)
            if t is not None:
                starts.append(t)
        for j, op in enumerate(ops):
            tally = report.tallies[op.name]
            origins = [base] if op.direction == "relax" else starts
            for m, x in enumerate(origins):
                op_rng = generator(seed, "dynamic-lint", "apply", i, j, m)
                y = _apply(adapter, op, x, op_rng, helpers)
                if y is None:
                    tally.rejected += 1
                    continue
                harder, easier = (x, y) if op.direction == "relax" else (y, x)
                r = derive_seed(seed, "dynamic-lint", "seed", i, j, m)
                tally.pairs += 1
                _check_pair(adapter, act, searcher, op, tally, report, i, r, harder, easier,
                            generator(seed, "dynamic-lint", "random", i, j, m), truncation)
    return report


def _check_pair(
    adapter: EnvAdapter,
    act: ActFn | None,
    searcher: Callable[[State, int], list[Any] | None] | None,
    op: Any,
    tally: OperationTally,
    report: DynamicReport,
    sample: int,
    r: int,
    harder: State,
    easier: State,
    rng: np.random.Generator,
    truncation: str,
) -> None:
    sequences: list[tuple[str, list[Any]]] = []
    if act is not None:
        run = single_rollout(adapter, act, harder, r)
        if not run_failed(run, truncation):
            sequences.append(("policy", list(run.actions)))
    for _ in range(RANDOM_SEQUENCES):
        outcome, actions = _random_run(adapter, harder, r, rng)
        if outcome is Outcome.SUCCESS:
            sequences.append(("random", actions))
    searched: list[Any] | None = None
    if searcher is not None:
        searched = searcher(harder, r)
        if searched:
            sequences.append(("search", list(searched)))

    def record(kind: str, origin: str, actions: list[Any], outcome: str, steps: int) -> None:
        report.counterexamples.append(Counterexample(
            op.name, op.direction, op.source, kind, origin, sample, r,
            adapter.state_to_json(harder), adapter.state_to_json(easier), actions, outcome,
            steps,
        ))

    easier_won = False
    failed_once = False
    for origin, actions in sequences:
        # The sequence must win again from the harder state when replayed open-loop;
        # otherwise (state + seed do not fix the run) a failure from the easier state
        # would prove nothing, and the check says so instead of blaming the operation.
        if replay(adapter, harder, r, actions, truncation)[0] == "failure":
            tally.irreproducible += 1
            continue
        outcome, steps = replay(adapter, easier, r, actions, truncation)
        tally.sequences += 1
        if outcome == "unfinished":
            tally.inconclusive += 1
        elif outcome == "failure":
            if not failed_once:  # one counterexample per pair is enough to show it
                tally.counterexamples += 1
                record("actions", origin, actions, outcome, steps)
            failed_once = True
        else:
            easier_won = easier_won or outcome == "success"
    if searcher is not None and searched:
        tally.solvability_checked += 1
        if not easier_won and not adapter.solvable(easier, r):  # type: ignore[attr-defined]
            tally.solvability_counterexamples += 1
            record("solvability", "search", list(searched), "unsolvable", 0)


def diagnostics(report: DynamicReport, file: str) -> list[Any]:
    """One RLX801 warning per operation with counterexamples, at the operation's name."""
    from pifuzz_dsl.language.diagnostics import Diagnostic

    out = []
    for tally in report.tallies.values():
        mine = [c for c in report.counterexamples if c.operation == tally.operation]
        if not mine:
            continue
        first = mine[0]
        line, col = _position(tally.source)
        easier = "relaxed" if tally.direction == "relax" else "original"
        if first.kind == "solvability":
            what = (f"under seed {first.seed} the harder state is solvable but the {easier} "
                    "one is not, which Definition 2 rules out")
        else:
            what = (f"the actions that win from the harder state under seed {first.seed} "
                    f"({first.origin}) end in {first.easier_outcome} from the {easier} state, "
                    "so 'take the same decisions' does not carry over and the operation "
                    "may not be a relaxation (Definition 2)")
        parts = [f"{tally.counterexamples} of {tally.pairs} pairs"]
        if tally.solvability_counterexamples:
            parts.append(f"{tally.solvability_counterexamples} solvability counterexamples")
        claim = "easier" if tally.direction == "relax" else "harder"
        message = (f"`{tally.operation}` (declared `{tally.direction}`) does not make states "
                   f"{claim} in the simulator: {'; '.join(parts)}; first (sample "
                   f"{first.sample}): {what}")
        out.append(Diagnostic(
            code=DYNAMIC_CODE, severity="warning", message=message, line=line, column=col,
            help="check the `harder when` entries and this operation's guards; pass "
            "--out FILE for reproducers (both states, seed, actions)",
            file=file,
        ))
    return out


def _position(source: str) -> tuple[int, int]:
    """``file:line:col`` (the IR's source map) to ``(line, col)``; (1, 1) if absent."""
    parts = source.rsplit(":", 2)
    try:
        return int(parts[1]), int(parts[2])
    except (IndexError, ValueError):
        return 1, 1


def summary_lines(report: DynamicReport, file: str) -> list[str]:
    """A per-operation table for the terminal."""
    head = (f"dynamic check of {file}: {report.samples} sampled states, seed {report.seed}, "
            f"policy {report.policy or 'none'}")
    rows = [head, f"  {'operation':<28} {'dir':<8} {'pairs':>6} {'rejected':>8} "
            f"{'sequences':>9} {'counterex.':>10} {'solv. checked':>13} {'solv. cex.':>10}"]
    for t in report.tallies.values():
        rows.append(f"  {t.operation:<28} {t.direction:<8} {t.pairs:>6} {t.rejected:>8} "
                    f"{t.sequences:>9} {t.counterexamples:>10} {t.solvability_checked:>13} "
                    f"{t.solvability_counterexamples:>10}")
    bad = sum(t.irreproducible for t in report.tallies.values())
    if bad:
        rows.append(f"  note: {bad} winning sequences did not replay from the harder state "
                    "(state + seed do not fix the run); they were skipped")
    rows += [f"  note: {n}" for n in report.notes]
    return rows
