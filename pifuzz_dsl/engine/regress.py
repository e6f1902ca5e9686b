"""Re-judging a finished campaign with another policy: which bugs are fixed, what regressed.

A campaign folder fixes everything a verdict depends on except the policy: the pool
states and their seeds (``pool.jsonl``), every bug's state, witness and seeds
(``bugs.jsonl``). ``regress_campaign`` runs a policy -- a new version, or the campaign's
own -- on exactly those states and seeds, without fuzzing and without drawing any new
candidate, and says for

* every **unique bug** whether it is *fixed* or *still failing*. A seed-bug (a failing
  run under seed *r*) is fixed when the new policy wins the bug state under *r* and, for
  a witness-based one, still wins the witness under *r*: the campaign's policy won the
  witness, so the witness is solvable under *r* and losing it now would be an avoidable
  failure moved next door, not a fix. A P_φ-bug (MMBug, MMBugSound, MMSeedBug2Bug) is
  re-estimated on its recorded seeds: it is fixed when the new policy fails the bug
  state no more often than the witness, and the witness no more often than the
  campaign's policy did (``f'(s) ≤ f'(t) ≤ f(t)``); otherwise the oracle's own comparison
  still shows the bug. PerfectBug is fixed when the new failures do not exceed the
  recorded per-seed optimum. MMSeedBug2Bug needs both its seed part and its P_φ part fixed;
* every **pool state the campaign's policy won** under its seed whether the new policy
  still wins it (*clean*) or fails there (*new failure*: a regression). The campaign's
  winning run already shows such a failure was avoidable; where the adapter has exhaustive
  search the search says so on its own (and, as PerfectSeedBug does, records a winning
  action sequence, replayed before it is believed).

All runs are pure functions of (state, seed, policy), so they are collected first, each
distinct (state, seed) once, and computed in batches through ``Rollouts`` (the adapter's
``rollout_batch``), in this process or in spawned worker processes rebuilt from the
campaign's IR exactly as ``pifuzz fuzz --workers`` builds its oracle workers. The
verdicts do not depend on the batching or the number of workers.

What this module does not do: it takes the records as they are (``pifuzz replay --all``
checks them against the campaign), and it never writes into the campaign folder.
"""

from __future__ import annotations

import json
import multiprocessing
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from pifuzz_dsl.engine.adapter import (
    BoundedSearch,
    EnvAdapter,
    ExhaustiveSearch,
    Outcome,
    Run,
    SearchBudget,
)
from pifuzz_dsl.engine.faults import describe
from pifuzz_dsl.engine.oracles import ORACLE_NAMES, WINNING_SEARCH_NODES, mcnemar_one_sided
from pifuzz_dsl.engine.replay import (
    EVIDENCE,
    WITNESS_ORACLES,
    BugRecord,
    PerfectEvidence,
    PhiEvidence,
    SoundEvidence,
)
from pifuzz_dsl.engine.rollout import Rollouts, run_failed, to_jsonable_action
from pifuzz_dsl.engine.search import replay_succeeds
from pifuzz_dsl.engine.store import BUGS_FILE, ERRORS_FILE, POOL_FILE, StoreError, read_jsonl
from pifuzz_dsl.policies.base import PolicyCallError

REGRESS_FORMAT = "pifuzz-regress/1"
CHUNK = 512
"""Runs handed to one ``run_many`` call (and to one worker task): large enough that a
batching adapter pays its fixed cost per call rarely, small enough for a live progress bar."""

SEED_RUN_ORACLES = ("failureseedbug", "ruleseedbug", "mmseedbugbasic", "mmseedbugext",
                    "mmseedbug2bug", "perfectseedbug")
"""Records that hold a failing run of the bug state under the record's seed."""
PHI_ORACLES = ("mmbug", "mmbugsound", "mmseedbug2bug")
"""Records whose claim is a comparison of failure estimates of the bug state and a witness."""
FAILED_UNDER_SEED = ("failureseedbug", "ruleseedbug", "mmseedbugbasic", "mmseedbug2bug",
                     "perfectseedbug")
"""A record of one of these oracles says its pool state was lost under the pool seed."""

BugStatus = Literal["fixed", "still_failing", "error"]
StateStatus = Literal["clean", "new_failure", "error"]


class RegressInputError(Exception):
    """The campaign folder cannot be re-judged as it is (a user-facing message; exit 2)."""


# -- the result: the JSON boundary ---------------------------------------------------------
class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class RunOutcome(_Model):
    """One run of the policy under test: how it ended, after how many steps, its actions."""

    outcome: str
    steps: int
    actions: list[Any]


class PhiComparison(_Model):
    """Failure counts of a P_φ-bug on its recorded seeds: the record's (the campaign's
    policy) and the new policy's, for the bug state and its witness."""

    seeds: Literal["phi_seeds", "confirm_seeds"]
    """Which of the record's seed lists the counts are over (MMBugSound's estimates are
    its confirmation counts)."""
    n: int
    failures_before: int
    failures_after: int
    p_phi_before: float
    p_phi_after: float
    witness_failures_before: int | None = None
    witness_failures_after: int | None = None
    witness_p_phi_before: float | None = None
    witness_p_phi_after: float | None = None
    unsolvable_seeds: int | None = None
    """PerfectBug: seeds under which no action sequence wins (the record's optimum)."""
    p_value_after: float | None = None
    """MMBugSound: the one-sided exact McNemar p-value of the new policy's paired runs
    (bug state against witness) on the confirmation seeds; informational."""


class BugVerdict(_Model):
    id: str
    line: int
    """0-based line of the record in bugs.jsonl."""
    oracle: str
    kind: str | None
    pool_index: int | None
    seed: int | None
    status: BugStatus
    reason: str
    run: RunOutcome | None = None
    """The new policy on the bug state under the record's seed (seed-bugs)."""
    witness_run: RunOutcome | None = None
    """The new policy on the witness under the record's seed (witness-based seed-bugs)."""
    phi: PhiComparison | None = None
    avoidable: bool | None = None
    """FailureSeedBug still failing: does some action sequence win (exhaustive search)?
    ``None`` where the adapter has no exhaustive search or it was not needed."""


class StateVerdict(_Model):
    pool_index: int
    seed: int
    status: StateStatus
    run: RunOutcome | None = None
    avoidable: bool | None = None
    """A new failure: does some action sequence win under the seed, by exhaustive search
    (``None``: the adapter has none; the campaign's winning run shows it either way)."""
    winning_actions: list[Any] | None = None
    """A winning sequence from the search, replayed to success before it is recorded."""
    error: str | None = None


class OracleBreakdown(_Model):
    bugs: int = 0
    fixed: int = 0
    still_failing: int = 0
    errors: int = 0
    unavoidable: int = 0
    """Still-failing records that exhaustive search proves unavoidable (FailureSeedBug)."""


class PolicyInfo(_Model):
    source: str
    sha256: str | None


class RegressReport(_Model):
    """What ``pifuzz regress --json`` writes."""

    format: str = REGRESS_FORMAT
    campaign: str
    policy: PolicyInfo
    campaign_policy: PolicyInfo
    own_policy: bool
    """The policy under test is the campaign's own (same sha256)."""
    passed: bool
    """Nothing still fails, nothing regressed, nothing could not be judged (exit 0)."""
    fixed: int
    still_failing: int
    new_failures: int
    clean_states: int
    errors: int
    bugs_judged: int
    pool_states: int
    states_judged: int
    """Pool states the campaign's policy won under their seed (clean + new + errors)."""
    states_failed_before: int
    states_unknown: int
    """Pool states whose outcome under the campaign's policy the records do not say."""
    oracles: dict[str, OracleBreakdown]
    oracle_filter: list[str] | None = None
    bugs: list[BugVerdict]
    states: list[StateVerdict]
    rollouts: int
    seconds: float
    seconds_per_pool_state: float | None
    workers: int
    notes: list[str] = Field(default_factory=list)


# -- what the campaign folder holds ---------------------------------------------------------
@dataclass
class CampaignRecords:
    pool: list[dict[str, Any]]
    bugs: list[tuple[int, BugRecord]]
    """The unique bug records to judge, with their 0-based line."""
    failed_before: dict[int, bool | None]
    """Per pool index: did the campaign's policy fail under the pool seed (None: unknown)?"""
    notes: list[str] = field(default_factory=list)


def _read(path: Path) -> list[dict[str, Any]]:
    try:
        records = read_jsonl(path)
    except StoreError as err:
        raise RegressInputError(str(err)) from None
    except (OSError, UnicodeDecodeError) as err:
        raise RegressInputError(f"{path}: unreadable ({err})") from None
    for n, record in enumerate(records):
        if not isinstance(record, dict):
            raise RegressInputError(f"{path}: record {n} is not a JSON object")
    return records


def read_records(root: Path, oracles: Sequence[str] | None = None) -> CampaignRecords:
    """The pool, the unique bug records (of ``oracles``, default all) and what the records
    say about each pool state's run under the campaign's policy.

    A pool state was lost under its seed if FailureSeedBug flagged it (and did not abort
    on an environment fault there), or if any record of an oracle that requires that
    failure names it; it was won if FailureSeedBug did not flag it, or if MMSeedBugExt
    (which requires a won pool state) reported one of its relaxations. Otherwise the
    records do not say, and the state is left out (counted as unknown)."""
    root = Path(root)
    pool = _read(root / POOL_FILE)
    raw_bugs = _read(root / BUGS_FILE)
    errors = _read(root / ERRORS_FILE)
    if not pool:
        raise RegressInputError(f"{root / POOL_FILE}: holds no pool state; nothing to re-judge")
    for n, p in enumerate(pool):
        index, seed = p.get("index"), p.get("seed")
        if not (isinstance(index, int) and isinstance(seed, int)) or isinstance(index, bool) \
                or "state" not in p:
            raise RegressInputError(f"{root / POOL_FILE}:{n + 1}: not a pool record (index, "
                                    "seed and state are needed)")
    wanted = set(oracles) if oracles is not None else None
    bugs: list[tuple[int, BugRecord]] = []
    failed: dict[int, bool] = {}
    won: set[int] = set()
    for line, raw in enumerate(raw_bugs):
        try:
            rec = BugRecord.model_validate(raw)
            if rec.oracle not in EVIDENCE:
                raise ValueError(f"unknown oracle {rec.oracle!r}")
            EVIDENCE[rec.oracle].model_validate(rec.evidence)
        except (ValidationError, ValueError) as err:
            first = err.errors()[0] if isinstance(err, ValidationError) else None
            why = (f"{'.'.join(str(p) for p in first['loc']) or 'record'}: {first['msg']}"
                   if first else str(err))
            raise RegressInputError(
                f"{root / BUGS_FILE}:{line + 1}: not a bug record regress can judge ({why}); "
                "`pifuzz replay --all` names what is wrong with it") from None
        if rec.pool_index is not None:
            if rec.oracle in FAILED_UNDER_SEED:
                failed[rec.pool_index] = True
            elif rec.oracle == "mmseedbugext":
                won.add(rec.pool_index)
        if rec.oracle in WITNESS_ORACLES and rec.witness is None:
            raise RegressInputError(f"{root / BUGS_FILE}:{line + 1}: a {rec.oracle} record "
                                    "without its witness")
        if rec.oracle in SEED_RUN_ORACLES and rec.seed is None:
            raise RegressInputError(f"{root / BUGS_FILE}:{line + 1}: a {rec.oracle} record "
                                    "without its seed")
        unique = raw.get("unique", True) and raw.get("duplicate_of") is None
        if unique and (wanted is None or rec.oracle in wanted):
            bugs.append((line, rec))
    aborted = {e.get("pool_index") for e in errors if e.get("oracle") == "failureseedbug"}
    outcome: dict[int, bool | None] = {}
    for p in pool:
        i = p["index"]
        verdict = (p.get("verdicts") or {}).get("failureseedbug")
        if isinstance(verdict, bool) and i not in aborted:
            outcome[i] = verdict
        elif i in failed:
            outcome[i] = True
        elif i in won:
            outcome[i] = False
        else:
            outcome[i] = None
    notes = []
    unknown = sum(v is None for v in outcome.values())
    if unknown:
        notes.append(f"the records do not say whether the campaign's policy won {unknown} "
                     "pool states under their seeds (the campaign did not run failureseedbug "
                     "there); they are not re-judged as pool states")
    if not (root / "summary.json").exists():
        notes.append("the campaign has no summary.json (still running, or stopped at once): "
                     "regress judges the records it holds so far")
    return CampaignRecords(pool, bugs, outcome, notes)


# -- computing the runs -------------------------------------------------------------------------
RunKey = tuple[str, int]


@dataclass
class RunResult:
    """A run as the verdicts need it; ``error`` when the environment raised or hung."""

    outcome: str | None
    steps: int = 0
    actions: list[Any] = field(default_factory=list)
    error: str | None = None

    @classmethod
    def of(cls, run: Run) -> RunResult:
        return cls(run.outcome.value, run.steps, list(run.actions))


def state_key(state_json: Any) -> str:
    """A state's identity for the run memo: its canonical JSON."""
    return json.dumps(state_json, sort_keys=True, separators=(",", ":"))


def run_chunk(rollouts: Rollouts, adapter: EnvAdapter, items: Sequence[tuple[Any, int]]
              ) -> list[RunResult]:
    """Runs of (state JSON, seed) pairs, batched; if the batch raises, one at a time, so
    that an environment fault (or a record's state or seed the simulator cannot take)
    costs only the runs it hit. A policy error propagates: it is the user's to fix, as in
    ``fuzz``."""
    out: list[RunResult | None] = [None] * len(items)
    states: list[Any] = []
    seeds: list[int] = []
    where: list[int] = []
    for n, (state_json, seed) in enumerate(items):
        try:
            states.append(adapter.state_from_json(state_json))
        except Exception as err:  # whatever the adapter's parser raises on a bad state
            kind, text = describe(err)
            out[n] = RunResult(None, error=f"the state does not load: {kind}: {text}")
            continue
        seeds.append(int(seed))
        where.append(n)
    try:
        for n, run in zip(where, rollouts.run_many(states, seeds), strict=True):
            out[n] = RunResult.of(run)
        return [r for r in out if r is not None]
    except PolicyCallError:
        raise
    except Exception:  # a fault somewhere in the batch: find which runs
        pass
    for n, state, seed in zip(where, states, seeds, strict=True):
        try:
            out[n] = RunResult.of(rollouts.run(state, seed))
        except PolicyCallError:
            raise
        except Exception as err:
            kind, text = describe(err)
            out[n] = RunResult(None, error=f"{kind}: {text}")
    return [r for r in out if r is not None]


class RunPlan:
    """Every (state, seed) pair the verdicts need, each once."""

    def __init__(self) -> None:
        self.items: dict[RunKey, Any] = {}

    def need(self, state_json: Any, seeds: Iterable[int]) -> str:
        key = state_key(state_json)
        for seed in seeds:
            self.items.setdefault((key, int(seed)), state_json)
        return key

    def chunks(self, size: int = CHUNK) -> list[list[RunKey]]:
        keys = list(self.items)
        return [keys[i : i + size] for i in range(0, len(keys), size)]


ProgressFn = Callable[[str, int, int], None]
"""``(phase, done, total)``: told as runs and searches finish."""


class SerialRunner:
    """Computes a plan's runs in this process."""

    workers = 0

    def __init__(self, rollouts: Rollouts, adapter: EnvAdapter) -> None:
        self.rollouts = rollouts
        self.adapter = adapter

    def run(self, plan: RunPlan, progress: ProgressFn | None = None) -> dict[RunKey, RunResult]:
        out: dict[RunKey, RunResult] = {}
        total = len(plan.items)
        for chunk in plan.chunks():
            results = run_chunk(self.rollouts, self.adapter,
                                [(plan.items[k], k[1]) for k in chunk])
            out.update(zip(chunk, results, strict=True))
            if progress is not None:
                progress("runs", len(out), total)
        return out

    def close(self) -> None:
        pass


_WORKER: dict[str, Any] = {}


def _worker_init(factory: Any) -> None:
    """Build the adapter and the policy's rollouts once per worker from the picklable
    factory (``SpecContextFactory``: the IR re-proved, the adapter and policy loaded
    through the trust gate with the hashes the parent verified)."""
    import signal

    import torch

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides how to stop
    torch.set_num_threads(1)
    context, adapter = factory.build()
    _WORKER.update(rollouts=context.rollouts, adapter=adapter)


def _worker_run(items: list[tuple[Any, int]]) -> list[RunResult]:
    return run_chunk(_WORKER["rollouts"], _WORKER["adapter"], items)


class ProcessRunner:
    """Computes a plan's runs in ``workers`` spawned processes, a chunk per task."""

    def __init__(self, factory: Any, workers: int) -> None:
        self.workers = workers
        self._pool = ProcessPoolExecutor(
            max_workers=workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_worker_init,
            initargs=(factory,),
        )

    def run(self, plan: RunPlan, progress: ProgressFn | None = None) -> dict[RunKey, RunResult]:
        # Smaller chunks than in one process, so that every worker gets several.
        size = max(16, min(CHUNK, -(-len(plan.items) // (4 * self.workers))))
        chunks = plan.chunks(size)
        futures = [self._pool.submit(_worker_run, [(plan.items[k], k[1]) for k in chunk])
                   for chunk in chunks]
        out: dict[RunKey, RunResult] = {}
        total = len(plan.items)
        for chunk, future in zip(chunks, futures, strict=True):
            out.update(zip(chunk, future.result(), strict=True))
            if progress is not None:
                progress("runs", len(out), total)
        return out

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


# -- the verdicts ---------------------------------------------------------------------------------
def _outcome(run: RunResult) -> RunOutcome:
    assert run.outcome is not None
    return RunOutcome(outcome=run.outcome, steps=run.steps, actions=run.actions)


def _failed(run: RunResult, truncation: str) -> bool:
    assert run.outcome is not None
    return run_failed(Run(Outcome(run.outcome), run.steps), truncation)


@dataclass
class _Judge:
    runs: dict[RunKey, RunResult]
    truncation: str

    def get(self, state_json: Any, seeds: Sequence[int]) -> list[RunResult]:
        key = state_key(state_json)
        return [self.runs[(key, int(r))] for r in seeds]

    def error(self, runs: Sequence[RunResult]) -> str | None:
        return next((r.error for r in runs if r.error is not None), None)

    def failures(self, runs: Sequence[RunResult]) -> int:
        return sum(_failed(r, self.truncation) for r in runs)


def _phi_seeds(rec: BugRecord) -> tuple[Literal["phi_seeds", "confirm_seeds"], list[int]]:
    if rec.oracle == "mmbugsound":
        return "confirm_seeds", list(SoundEvidence.model_validate(rec.evidence).confirm_seeds)
    if rec.oracle == "perfectbug":
        return "phi_seeds", list(PerfectEvidence.model_validate(rec.evidence).phi_seeds)
    return "phi_seeds", list(PhiEvidence.model_validate(rec.evidence).phi_seeds)


def plan_bug(plan: RunPlan, rec: BugRecord) -> None:
    """Add the runs the record's verdict needs."""
    if rec.oracle in SEED_RUN_ORACLES:
        assert rec.seed is not None
        plan.need(rec.state, [rec.seed])
        if rec.witness is not None:
            plan.need(rec.witness.state, [rec.seed])
    if rec.oracle in PHI_ORACLES or rec.oracle == "perfectbug":
        _, seeds = _phi_seeds(rec)
        plan.need(rec.state, seeds)
        if rec.witness is not None:
            plan.need(rec.witness.state, seeds)


def judge_bug(judge: _Judge, line: int, rec: BugRecord) -> BugVerdict:
    """Fixed or still failing, by the rules in the module's docstring."""
    base: dict[str, Any] = {"id": rec.id, "line": line, "oracle": rec.oracle,
                            "kind": rec.kind, "pool_index": rec.pool_index, "seed": rec.seed}
    problems: list[str] = []
    out: dict[str, Any] = {}
    if rec.oracle in SEED_RUN_ORACLES:
        assert rec.seed is not None
        runs = judge.get(rec.state, [rec.seed])
        wruns = judge.get(rec.witness.state, [rec.seed]) if rec.witness is not None else []
        if (err := judge.error([*runs, *wruns])) is not None:
            return BugVerdict(**base, status="error", reason=f"a run raised: {err}")
        out["run"] = _outcome(runs[0])
        if judge.failures(runs):
            problems.append("still fails on the bug state under its seed")
        if wruns:
            out["witness_run"] = _outcome(wruns[0])
            if judge.failures(wruns):
                problems.append("now fails on the witness under the same seed (which the "
                                "campaign's policy won, so that failure is avoidable)")
    if rec.oracle in PHI_ORACLES or rec.oracle == "perfectbug":
        which, seeds = _phi_seeds(rec)
        runs = judge.get(rec.state, seeds)
        wruns = judge.get(rec.witness.state, seeds) if rec.witness is not None else []
        if (err := judge.error([*runs, *wruns])) is not None:
            return BugVerdict(**base, status="error", reason=f"a run raised: {err}")
        n = len(seeds)
        f_s = judge.failures(runs)
        ev = rec.evidence
        phi: dict[str, Any] = {
            "seeds": which, "n": n,
            "failures_before": int(ev["failures"]), "failures_after": f_s,
            "p_phi_before": float(ev["p_phi"]), "p_phi_after": f_s / n if n else 0.0,
        }
        if rec.oracle == "perfectbug":
            optimum = int(ev["unsolvable_seeds"])
            phi["unsolvable_seeds"] = optimum
            if f_s > optimum:
                problems.append(f"fails on {f_s} of the {n} φ seeds, more than the "
                                f"{optimum} no action sequence wins")
        else:
            f_t, w_before = judge.failures(wruns), int(ev["witness_failures"])
            phi.update(witness_failures_before=w_before, witness_failures_after=f_t,
                       witness_p_phi_before=float(ev["witness_p_phi"]),
                       witness_p_phi_after=f_t / n if n else 0.0)
            if rec.oracle == "mmbugsound":
                fs = [_failed(r, judge.truncation) for r in runs]
                ft = [_failed(r, judge.truncation) for r in wruns]
                b = sum(x and not y for x, y in zip(fs, ft, strict=True))
                c = sum(y and not x for x, y in zip(fs, ft, strict=True))
                phi["p_value_after"] = mcnemar_one_sided(b, c)
            # Fixed iff f'(s) ≤ f'(t) ≤ f(t). f'(s) > f'(t) is MMBug's own condition for
            # the new policy; f'(t) > f(t) has it fail the witness more often than the
            # campaign's policy did, and P*_φ(t) ≤ P_φ(campaign's policy, t).
            if f_s > f_t:
                problems.append(f"fails on the bug state more often ({f_s}/{n}) than on "
                                f"its harder witness ({f_t}/{n})")
            if f_t > w_before:
                problems.append(f"fails on the witness more often ({f_t}/{n}) than the "
                                f"campaign's policy did ({w_before}/{n})")
        out["phi"] = PhiComparison(**phi)
    if problems:
        return BugVerdict(**base, status="still_failing", reason="; ".join(problems), **out)
    reason = ("wins the bug state" + (" and its witness" if rec.witness is not None else "")
              + " under the recorded seed") if rec.oracle in SEED_RUN_ORACLES else ""
    if "phi" in out:
        reason += ("; " if reason else "") + "the recorded seeds no longer show a bug"
    return BugVerdict(**base, status="fixed", reason=reason, **out)


def _search(adapter: EnvAdapter, state_json: Any, seed: int
            ) -> tuple[bool | None, list[Any] | None]:
    """Is the failure avoidable: does some action sequence win under ``seed``? Asked only
    of adapters with exhaustive search, the way PerfectSeedBug asks (with a winning
    sequence from the bounded search where there is one, replayed before it counts)."""
    if not isinstance(adapter, ExhaustiveSearch):
        return None, None
    state = adapter.state_from_json(state_json)
    if isinstance(adapter, BoundedSearch):
        found = adapter.search_winning_actions(
            state, seed, SearchBudget(max_seconds=None, max_nodes=WINNING_SEARCH_NODES))
        if found.found and found.actions is not None \
                and replay_succeeds(adapter, state, seed, found.actions):
            return True, [to_jsonable_action(a) for a in found.actions]
    return bool(adapter.solvable(state, seed)), None


def _avoidability(adapter: EnvAdapter, asks: Sequence[tuple[Any, int]],
                  progress: ProgressFn | None) -> list[tuple[bool | None, list[Any] | None]]:
    """``_search`` for each (state JSON, seed), each distinct pair once; a search that
    raises leaves that answer unknown (it is extra information, not a verdict)."""
    memo: dict[RunKey, tuple[bool | None, list[Any] | None]] = {}
    out = []
    for n, (state_json, seed) in enumerate(asks, start=1):
        key = (state_key(state_json), int(seed))
        if key not in memo:
            try:
                memo[key] = _search(adapter, state_json, int(seed))
            except Exception:
                memo[key] = (None, None)
        out.append(memo[key])
        if progress is not None:
            progress("search", n, len(asks))
    return out


def regress_campaign(
    root: Path,
    records: CampaignRecords,
    adapter: EnvAdapter,
    runner: SerialRunner | ProcessRunner,
    *,
    truncation: str,
    policy: PolicyInfo,
    campaign_policy: PolicyInfo,
    oracle_filter: Sequence[str] | None = None,
    progress: ProgressFn | None = None,
) -> RegressReport:
    """Re-judge ``records`` with the policy ``runner`` runs (see the module docstring)."""
    started = time.perf_counter()
    plan = RunPlan()
    for _, rec in records.bugs:
        plan_bug(plan, rec)
    judged_pool = [p for p in records.pool if records.failed_before.get(p["index"]) is False]
    for p in judged_pool:
        plan.need(p["state"], [p["seed"]])
    runs = runner.run(plan, progress)
    judge = _Judge(runs, truncation)

    verdicts = [judge_bug(judge, line, rec) for line, rec in records.bugs]
    states: list[StateVerdict] = []
    for p in judged_pool:
        run = judge.get(p["state"], [p["seed"]])[0]
        if run.error is not None:
            states.append(StateVerdict(pool_index=p["index"], seed=p["seed"], status="error",
                                       error=run.error))
            continue
        status: StateStatus = "new_failure" if _failed(run, truncation) else "clean"
        states.append(StateVerdict(pool_index=p["index"], seed=p["seed"], status=status,
                                   run=_outcome(run)))

    # Avoidability, where the adapter can search exhaustively: of each new failure, and
    # of each FailureSeedBug report that still fails (whose failure may be unavoidable).
    if isinstance(adapter, ExhaustiveSearch):
        by_index = {p["index"]: p for p in judged_pool}
        regressed = [sv for sv in states if sv.status == "new_failure"]
        failing = [(rec, bv) for (_, rec), bv in zip(records.bugs, verdicts, strict=True)
                   if rec.oracle == "failureseedbug" and bv.status == "still_failing"]
        asks = [(by_index[sv.pool_index]["state"], sv.seed) for sv in regressed]
        asks += [(rec.state, int(rec.seed)) for rec, _ in failing if rec.seed is not None]
        answers = _avoidability(adapter, asks, progress)
        for sv, (ok, actions) in zip(regressed, answers, strict=False):
            sv.avoidable, sv.winning_actions = ok, actions
        for (_, bv), (ok, _) in zip(failing, answers[len(regressed):], strict=True):
            bv.avoidable = ok

    notes = list(records.notes)
    contradicted = [sv.pool_index for sv in states if sv.avoidable is False]
    if contradicted:
        notes.append(f"exhaustive search finds no winning sequence from {len(contradicted)} "
                     f"pool state(s) the campaign's policy won (e.g. {contradicted[0]}): the "
                     "environment is not deterministic, or a truncation counts as success")
    breakdown: dict[str, OracleBreakdown] = {}
    rank = {name: k for k, name in enumerate(ORACLE_NAMES)}
    for bv in sorted(verdicts, key=lambda v: rank.get(v.oracle, len(rank))):
        row = breakdown.setdefault(bv.oracle, OracleBreakdown())
        row.bugs += 1
        if bv.status == "fixed":
            row.fixed += 1
        elif bv.status == "still_failing":
            row.still_failing += 1
            row.unavoidable += bv.avoidable is False
        else:
            row.errors += 1
    seconds = time.perf_counter() - started
    still = sum(v.status == "still_failing" for v in verdicts)
    new = sum(s.status == "new_failure" for s in states)
    errors = sum(v.status == "error" for v in verdicts) + sum(s.status == "error"
                                                            for s in states)
    return RegressReport(
        campaign=str(root),
        policy=policy,
        campaign_policy=campaign_policy,
        own_policy=policy.sha256 is not None and policy.sha256 == campaign_policy.sha256,
        passed=still == 0 and new == 0 and errors == 0,
        fixed=sum(v.status == "fixed" for v in verdicts),
        still_failing=still,
        new_failures=new,
        clean_states=sum(s.status == "clean" for s in states),
        errors=errors,
        bugs_judged=len(verdicts),
        pool_states=len(records.pool),
        states_judged=len(states),
        states_failed_before=sum(v is True for v in records.failed_before.values()),
        states_unknown=sum(v is None for v in records.failed_before.values()),
        oracles=breakdown,
        oracle_filter=list(oracle_filter) if oracle_filter is not None else None,
        bugs=verdicts,
        states=states,
        rollouts=len(runs),
        seconds=round(seconds, 3),
        seconds_per_pool_state=round(seconds / len(records.pool), 6) if records.pool else None,
        workers=runner.workers,
        notes=notes,
    )


# -- opening the campaign and the policy under test --------------------------------------------
@dataclass
class RegressTarget:
    """A campaign opened for re-judging: its adapter and settings, the policy under test
    and how a worker process rebuilds both."""

    root: Path
    meta: dict[str, Any]
    compiled: Any
    adapter: EnvAdapter
    policy: Any
    rollouts: Rollouts
    policy_info: PolicyInfo
    campaign_policy: PolicyInfo
    factory: Any
    """A picklable ``SpecContextFactory`` for ``ProcessRunner``."""

    def runner(self, workers: int) -> SerialRunner | ProcessRunner:
        if workers > 0:
            return ProcessRunner(self.factory, workers)
        return SerialRunner(self.rollouts, self.adapter)

    def close(self) -> None:
        self.adapter.close()


def open_target(
    root: str | Path,
    policy: str | None = None,
    *,
    trust_pickle: bool = False,
    adapter_prefixes: tuple[str, ...] = (),
    policy_prefixes: tuple[str, ...] = (),
    step_timeout: float | None = 10.0,
) -> RegressTarget:
    """The campaign's adapter (through the trust rule for code a record names) and the
    policy under test.

    Without ``policy`` it is the campaign's own, opened by ``loading.open_campaign``: its
    sha256 is compared with ``campaign.json`` before anything is imported or loaded, as
    for ``pifuzz replay``. A ``policy`` the user names is trusted as the user's own
    (``--policy`` of ``pifuzz fuzz``): it need not have the campaign's hash, its spaces
    must fit the environment. Every failure is a ``LoadError`` (exit 2)."""
    from dataclasses import replace

    from pifuzz_dsl import trust
    from pifuzz_dsl.compiler import runtime
    from pifuzz_dsl.engine.campaign import CampaignOptions, build_oracle_context
    from pifuzz_dsl.engine.loading import (
        MAX_IR_BYTES,
        LoadError,
        SpecContextFactory,
        campaign_trust,
        check_ir_settings,
        load_adapter,
        open_campaign,
        read_campaign,
        read_input,
    )
    from pifuzz_dsl.engine.store import CAMPAIGN_FILE, IR_FILE
    from pifuzz_dsl.policies import PolicyLoadError, load_policy

    root = Path(root)
    meta = read_campaign(root)  # a folder with a regular campaign.json naming a policy
    gate = campaign_trust(root, meta, adapter_prefixes=adapter_prefixes,
                          policy_prefixes=policy_prefixes)
    ir_gate = replace(gate, named_by=f"{root / IR_FILE} (adapter)")
    recorded = meta["policy"].get("sha256")
    recorded = recorded if isinstance(recorded, str) else None
    master = meta.get("master_seed")
    if isinstance(master, bool) or not isinstance(master, int) or master < 0:
        raise LoadError(f"{root / CAMPAIGN_FILE}: master_seed {master!r} is not a "
                        "non-negative integer")
    options = meta.get("options") if isinstance(meta.get("options"), dict) else {}
    campaign_options = CampaignOptions(
        oracles=[], master_seed=master, batched=bool(options.get("batched", True)),
        chunk=int(options.get("chunk") or 64), step_timeout=step_timeout)
    pinned: list[tuple[str, str]] = []
    if policy is None:
        opened = open_campaign(root, trust_pickle=trust_pickle,
                               adapter_prefixes=adapter_prefixes,
                               policy_prefixes=policy_prefixes)
        compiled, adapter, loaded = opened.compiled, opened.adapter, opened.policy
        policy_source = str(loaded.source)
        policy_gate = replace(gate, named_by=f"{root / CAMPAIGN_FILE} (policy.source)")
        policy_sha = recorded
    else:
        policy_gate = trust.Trust()
        policy_sha = None
        try:
            if trust.is_code_source(policy) and not Path(policy).is_file():
                code = trust.resolve(policy, "policy", policy_gate)
                policy_sha = code.sha256
                if code.file and code.sha256:
                    pinned.append((code.file, code.sha256))
        except trust.TrustError as err:
            raise LoadError(str(err)) from None
        ir_path = root / IR_FILE
        try:
            ir = json.loads(read_input(ir_path, "IR file", MAX_IR_BYTES).decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as err:
            raise LoadError(f"{ir_path}: cannot read IR: {err}") from None
        if not isinstance(ir, dict):
            raise LoadError(f"{ir_path}: IR must be a JSON object")
        check_ir_settings(ir, str(ir_path))
        try:
            compiled = runtime.load_ir(ir, allowed_prefixes=trust.TrustedPrefixes(ir_gate))
        except runtime.IRError as err:
            raise LoadError(f"{ir_path}: {err}") from None
        except trust.TrustError as err:
            raise LoadError(str(err)) from None
        adapter, adapter_code = load_adapter(compiled.adapter, compiled.adapter_kwargs,
                                             ir_gate)
        if adapter_code.file and adapter_code.sha256:
            pinned.append((adapter_code.file, adapter_code.sha256))
        try:
            loaded = load_policy(policy, adapter.observation_space, adapter.action_space,
                                 trust_pickle=trust_pickle, gate=policy_gate,
                                 expected_sha256=policy_sha)
        except PolicyLoadError as err:
            adapter.close()
            raise LoadError(str(err)) from None
        policy_source = policy
        policy_sha = policy_sha or getattr(loaded, "sha256", None)
    spec = meta.get("spec") if isinstance(meta.get("spec"), dict) else {}
    if spec.get("ir_hash") not in (None, compiled.ir_hash):
        adapter.close()
        raise LoadError(f"{root}: the IR copy's hash {compiled.ir_hash} differs from "
                        f"campaign.json's spec.ir_hash {spec['ir_hash']}; the folder was edited")
    context = build_oracle_context(compiled, adapter, loaded, campaign_options)
    if Path(policy_source).exists():  # workers may start in another folder
        policy_source = str(Path(policy_source).resolve())
    factory = SpecContextFactory(
        compiled.ir, tuple(adapter_prefixes), policy_source, trust_pickle, campaign_options,
        adapter_gate=ir_gate, policy_gate=policy_gate, policy_sha256=policy_sha,
        pinned=tuple(pinned))
    return RegressTarget(
        root=root, meta=meta, compiled=compiled, adapter=adapter, policy=loaded,
        rollouts=context.rollouts,
        policy_info=PolicyInfo(source=str(policy if policy is not None else
                                          meta["policy"]["source"]),
                               sha256=getattr(loaded, "sha256", None)),
        campaign_policy=PolicyInfo(source=str(meta["policy"]["source"]), sha256=recorded),
        factory=factory,
    )
