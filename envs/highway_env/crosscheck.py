"""Cross-check of the own Highway against highway-env (``pifuzz crosscheck``).

The same action sequences run from the same states in both simulators
(``envs.highway_env.transcribe``): three scripted kinds (keep the lane, always speed up,
weave between the lanes) and the shipped policy's own action sequence in the own Highway,
replayed open-loop in highway-env. Outcomes (crash / success / truncation) and their steps
are compared; every disagreement keeps what it takes to reproduce it (state JSON, seed,
actions) and a class name saying which difference between the simulators decided it.

The metamorphic consistency check takes pairs (s, t) with t = s minus one car ahead (the
compiled ``remove_car_ahead`` of ``specs/highway.relax``) and checks, in each simulator,
that a sequence succeeding on s under a seed also succeeds on t under that seed. In both
simulators the agent's trajectory does not depend on the traffic (open-loop actions, no
reactive traffic) and the traffic's entries are keyed by (seed, step, slot), so fewer
cars can only mean fewer contacts: a violation would be a bug in the transcription or in
the own dynamics.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from envs.highway.dynamics import (
    DEFAULT_MAX_STEPS,
    N_ACTIONS,
    TRAFFIC_ENTRY,
    Action,
    HighwayState,
    StepOutcome,
    random_initial_state,
    step_scalar,
)
from envs.highway.observation import observe
from envs.highway.schema import ROAD_LENGTH
from envs.highway.serialize import state_from_json, state_to_json
from envs.highway_env.transcribe import (
    CRASH,
    DEFAULT,
    LANE_SHIFT,
    OUTCOMES,
    SUCCESS,
    SimRun,
    Transcription,
    run_highway_env,
    run_own,
)

SCRIPTED_KINDS: tuple[str, ...] = ("keep", "speed_up", "weave")
POLICY_KIND = "policy"
KINDS: tuple[str, ...] = (*SCRIPTED_KINDS, POLICY_KIND)
MAX_WALK = 15
"""Longest random walk that makes a mid-episode state when no pool is given."""

ActFn = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Case:
    """A state to transcribe, the seed of its runs and where it came from."""

    index: int
    source: str
    """``init`` (a random initial state), ``pool`` (a campaign's pool) or ``walk``."""
    state: HighwayState
    seed: int
    origin: str | None = None
    """Where in the source: ``pool.jsonl:<index>`` or ``init+<walk length>``."""


@dataclass
class Comparison:
    """One action sequence from one case in both simulators."""

    case: Case
    kind: str
    actions: list[int]
    own: SimRun
    he: SimRun
    category: str = ""

    @property
    def agree(self) -> bool:
        return self.own.outcome == self.he.outcome

    def used_actions(self) -> list[int]:
        """The actions either run executed (enough to reproduce both)."""
        return [int(a) for a in self.actions[: max(self.own.steps, self.he.steps)]]

    def to_json(self) -> dict[str, Any]:
        return {
            "case": self.case.index,
            "source": self.case.source,
            "origin": self.case.origin,
            "kind": self.kind,
            "seed": self.case.seed,
            "state": state_to_json(self.case.state),
            "actions": self.used_actions(),
            "own": self.own.to_json(),
            "highway_env": self.he.to_json(),
            "class": self.category,
            "entries": {
                "own": [list(e) for e in self.own.entries],
                "highway_env": [list(e) for e in self.he.entries],
            },
        }


# -- states and sequences ---------------------------------------------------------------


def _seed(rng: np.random.Generator) -> int:
    return int(rng.integers(0, 2**63))


def walk_state(rng: np.random.Generator, act: ActFn | None, max_walk: int = MAX_WALK,
               traffic: str = TRAFFIC_ENTRY) -> tuple[HighwayState, int]:
    """A mid-episode state: a random initial state advanced by 1..max_walk steps of the
    policy (``act``; half the steps) or random actions, redrawn until the walk is still
    running at its end. Returns the state and the walk length."""
    while True:
        state = random_initial_state(rng)
        seed = _seed(rng)
        length = int(rng.integers(1, max_walk + 1))
        for _ in range(length):
            if act is not None and rng.random() < 0.5:
                a = int(np.asarray(act(observe(state)[None, :])).reshape(-1)[0])
            else:
                a = int(rng.integers(0, N_ACTIONS))
            state, outcome = step_scalar(state, a, seed, traffic)
            if outcome != StepOutcome.RUNNING:
                break
        else:
            return state, length


def sample_cases(
    n: int,
    rng: np.random.Generator,
    pool: Sequence[dict[str, Any]] | None = None,
    act: ActFn | None = None,
    traffic: str = TRAFFIC_ENTRY,
) -> list[Case]:
    """``n`` cases: ``n - n // 2`` random initial states, ``n // 2`` states of a campaign
    pool (with their records' seeds; drawn without replacement unless the pool is smaller
    than that) or, without a pool, of random walks. Every other seed is drawn from ``rng``."""
    n_init = n - n // 2
    cases = [
        Case(i, "init", random_initial_state(rng), _seed(rng), "init") for i in range(n_init)
    ]
    n_rest = n - n_init
    if pool:
        replace = n_rest > len(pool)
        picks = rng.choice(len(pool), size=n_rest, replace=replace)
        for k, p in enumerate(picks):
            rec = pool[int(p)]
            cases.append(Case(
                n_init + k, "pool", state_from_json(rec["state"]), int(rec["seed"]),
                f"pool.jsonl:{rec.get('index', int(p))}",
            ))
    else:
        for k in range(n_rest):
            state, length = walk_state(rng, act, traffic=traffic)
            cases.append(Case(n_init + k, "walk", state, _seed(rng), f"init+{length}"))
    return cases


def weave_actions(lane: int, period: int, offset: int, length: int = DEFAULT_MAX_STEPS
                  ) -> list[int]:
    """Lane changes to the other lane at steps ``offset, offset + period, …``, KEEP between.

    With two lanes every change goes to the lane the agent is not in, so a weave never
    asks for a lane off the road."""
    out = []
    for k in range(length):
        if k >= offset and (k - offset) % period == 0:
            out.append(int(Action.CHANGE_LEFT if lane == 1 else Action.CHANGE_RIGHT))
            lane = 1 - lane
        else:
            out.append(int(Action.KEEP))
    return out


def scripted_actions(kind: str, state: HighwayState, rng: np.random.Generator,
                     length: int = DEFAULT_MAX_STEPS) -> list[int]:
    """A scripted sequence of ``kind``; a weave draws its period (2..4) and first change
    (0..period-1) from ``rng`` so that lane changes meet the traffic at varied moments."""
    if kind == "keep":
        return [int(Action.KEEP)] * length
    if kind == "speed_up":
        return [int(Action.SPEED_UP)] * length
    if kind == "weave":
        period = int(rng.integers(2, 5))
        return weave_actions(state.ego_lane, period, int(rng.integers(0, period)), length)
    raise ValueError(f"unknown scripted kind {kind!r}")


# -- classification of a disagreement ------------------------------------------------------


LAG_CELLS = 0.25
"""A highway-env ego this many cells off the own agent's position at the start of the
decisive step counts as lagging (the contact timing has shifted)."""
SETTLED_LANES = 0.05
"""A highway-env ego farther than this from a lane centre is still changing lanes."""
CLASSES: dict[str, str] = {
    "off_road": "a lane change off the road: a crash in the own Highway, ignored by "
    "highway-env (only when offroad_is_crash is off)",
    "entry_events": "a car re-entered in one simulator only (the egos' positions differed "
    "at the entry guard)",
    "position_lag": "the highway-env ego was at least a quarter cell away from the own "
    "agent when the runs parted (accumulated continuous lag)",
    "lane_change/highway_env_crash": "during a lane change the highway-env ego, crossing "
    "gradually and turned, touched a car in the lane the own agent had already left or "
    "not yet entered",
    "lane_change/own_crash": "during a lane change the own agent shared a cell with a "
    "car that the highway-env ego did not touch (cell sharing vs rectangle overlap, and "
    "the timing of the lane switch)",
    "speed_change": "the decisive step changed speed",
    "finish_line": "the runs parted at the finish line",
    "other": "none of the above",
}
"""Disagreement classes and what each means (the report prints these)."""


def classify(cmp: Comparison) -> str:
    """Which difference between the simulators decided a disagreement: a rule over the
    step where the runs part (the earlier end), in the order of ``CLASSES``."""
    own, he = cmp.own, cmp.he
    k = min(own.steps, he.steps)  # the decisive step, 1-based
    if any(r.steps == k and r.crash_cause == "off_road" for r in (own, he)):
        return "off_road"
    t_last = cmp.case.state.t + k - 1  # entries at the end of the decisive step come too late
    if {e for e in own.entries if e[0] < t_last} != {e for e in he.entries if e[0] < t_last}:
        return "entry_events"
    own_cell, _ = own.ego_track[k - 1]
    he_cell, he_lane = he.ego_track[k - 1]
    if abs(own_cell - he_cell) >= LAG_CELLS:
        return "position_lag"
    a = cmp.actions[k - 1] if k - 1 < len(cmp.actions) else int(Action.KEEP)
    if a in LANE_SHIFT or abs(he_lane - round(he_lane)) > SETTLED_LANES:
        return "lane_change/highway_env_crash" if he.outcome == CRASH else "lane_change/own_crash"
    if a in (Action.SPEED_UP, Action.SLOW_DOWN):
        return "speed_change"
    if own_cell + 6 >= ROAD_LENGTH:
        return "finish_line"
    return "other"


# -- running -----------------------------------------------------------------------------


def compare(case: Case, kind: str, actions: list[int], tr: Transcription = DEFAULT,
            max_steps: int = DEFAULT_MAX_STEPS) -> Comparison:
    own = run_own(case.state, case.seed, actions, max_steps, traffic=tr.traffic)
    he = run_highway_env(case.state, case.seed, actions, tr, max_steps)
    cmp = Comparison(case, kind, list(actions), own, he)
    if not cmp.agree:
        cmp.category = classify(cmp)
    return cmp


def sequences_for(
    cases: Sequence[Case],
    rng: np.random.Generator,
    policy_actions: Sequence[list[int]] | None,
    max_steps: int = DEFAULT_MAX_STEPS,
) -> list[tuple[Case, str, list[int]]]:
    """Every (case, kind, actions) to run: the scripted kinds, and the policy's own
    sequence when ``policy_actions`` (one list per case) is given."""
    jobs = []
    for i, case in enumerate(cases):
        for kind in SCRIPTED_KINDS:
            jobs.append((case, kind, scripted_actions(kind, case.state, rng, max_steps)))
        if policy_actions is not None:
            jobs.append((case, POLICY_KIND, [int(a) for a in policy_actions[i]]))
    return jobs


@dataclass
class ConsistencyResult:
    """Per simulator: pairs checked, sequences succeeding on s, and the violations."""

    pairs: int = 0
    not_applicable: int = 0
    premises: dict[str, int] = field(default_factory=lambda: {"own": 0, "highway_env": 0})
    violations: dict[str, list[dict[str, Any]]] = field(
        default_factory=lambda: {"own": [], "highway_env": []}
    )

    def to_json(self) -> dict[str, Any]:
        return {
            "operation": "remove_car_ahead",
            "pairs": self.pairs,
            "not_applicable": self.not_applicable,
            "premises": dict(self.premises),
            "violation_counts": {k: len(v) for k, v in self.violations.items()},
            "violations": {k: list(v) for k, v in self.violations.items()},
        }


RelaxFn = Callable[[HighwayState, np.random.Generator], HighwayState | None]
"""s ↦ t = one relaxation of s, or None when it does not apply."""


def check_consistency(
    comparisons: Sequence[Comparison],
    relax: RelaxFn,
    rng: np.random.Generator,
    tr: Transcription = DEFAULT,
    max_steps: int = DEFAULT_MAX_STEPS,
    on_pair: Callable[[], None] | None = None,
    simulators: Sequence[str] = ("own", "highway_env"),
) -> ConsistencyResult:
    """For each case (the first comparison of it in order gives the case), t = relax(s);
    every sequence that succeeded on s in a simulator is run on t in that simulator under
    the same seed and must succeed again. ``simulators`` limits the check (tests)."""
    by_case: dict[int, list[Comparison]] = {}
    for cmp in comparisons:
        by_case.setdefault(cmp.case.index, []).append(cmp)
    result = ConsistencyResult()
    for cmps in by_case.values():
        case = cmps[0].case
        t_state = relax(case.state, rng)
        if on_pair is not None:
            on_pair()
        if t_state is None:
            result.not_applicable += 1
            continue
        result.pairs += 1
        for cmp in cmps:
            for sim, run_s in (("own", cmp.own), ("highway_env", cmp.he)):
                if sim not in simulators or run_s.outcome != SUCCESS:
                    continue
                result.premises[sim] += 1
                if sim == "own":
                    run_t = run_own(t_state, case.seed, cmp.actions, max_steps,
                                    traffic=tr.traffic)
                else:
                    run_t = run_highway_env(t_state, case.seed, cmp.actions, tr, max_steps)
                if run_t.outcome != SUCCESS:
                    result.violations[sim].append({
                        "case": case.index,
                        "kind": cmp.kind,
                        "seed": case.seed,
                        "s": state_to_json(case.state),
                        "t": state_to_json(t_state),
                        "actions": [int(a) for a in cmp.actions[: max(run_s.steps,
                                                                      run_t.steps)]],
                        "on_s": run_s.to_json(),
                        "on_t": run_t.to_json(),
                    })
    return result


# -- summary -----------------------------------------------------------------------------


def _share(part: int, whole: int) -> float | None:
    return part / whole if whole else None


def summarize(comparisons: Sequence[Comparison]) -> dict[str, Any]:
    """Agreement, confusion matrix (own × highway-env), crash-step agreement, per-kind and
    per-source agreement, and the disagreement classes."""
    total = len(comparisons)
    agree = sum(c.agree for c in comparisons)
    confusion = {o: {h: 0 for h in OUTCOMES} for o in OUTCOMES}
    for c in comparisons:
        confusion[c.own.outcome][c.he.outcome] += 1
    both_crash = [c for c in comparisons if c.own.outcome == c.he.outcome == CRASH]
    both_success = [c for c in comparisons if c.own.outcome == c.he.outcome == SUCCESS]
    same_crash_step = sum(c.own.steps == c.he.steps for c in both_crash)
    same_success_step = sum(c.own.steps == c.he.steps for c in both_success)

    def group(key: Callable[[Comparison], str], names: Sequence[str]) -> dict[str, Any]:
        out = {}
        for name in names:
            sel = [c for c in comparisons if key(c) == name]
            if sel:
                ok = sum(c.agree for c in sel)
                out[name] = {"runs": len(sel), "agree": ok, "agreement": _share(ok, len(sel))}
        return out

    classes = Counter(c.category for c in comparisons if not c.agree)
    return {
        "runs": total,
        "agree": agree,
        "agreement": _share(agree, total),
        "confusion": {"rows": "own", "columns": "highway_env", "matrix": confusion},
        "crash_step": {
            "both_crash": len(both_crash),
            "same_step": same_crash_step,
            "agreement": _share(same_crash_step, len(both_crash)),
        },
        "success_step": {
            "both_success": len(both_success),
            "same_step": same_success_step,
            "agreement": _share(same_success_step, len(both_success)),
        },
        "per_kind": group(lambda c: c.kind, KINDS),
        "per_source": group(lambda c: c.case.source, ("init", "pool", "walk")),
        "disagreement_classes": dict(sorted(classes.items(), key=lambda kv: -kv[1])),
    }
