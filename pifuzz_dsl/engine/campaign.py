"""A fuzzing campaign: the fuzzer grows the pool, the oracles judge each new state, the
store keeps everything as it is found.

Oracles run on each state as soon as it joins the pool (rather than once at the end, as
Algorithm 2 is written), so a campaign stopped by its time limit or by Ctrl-C has a
verdict for every pool state it kept, and bugs can be plotted against pool size
(paper Fig. 3). The pool record of a state is written after its bugs: it marks the state
as complete.

Faults: a pool state whose oracle rollouts raised or hung gets an ``errors.jsonl`` record
per aborted oracle (written, like its bugs, before its pool record) and no verdict from
that oracle; a fuzzer trial whose walk raised or hung is recorded and adds nothing.
Resuming (``restore``) rebuilds every counter from the kept records, so a killed and
resumed deterministic campaign writes the same records as one that never stopped.
"""

from __future__ import annotations

import platform
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from pifuzz_dsl import __version__
from pifuzz_dsl.engine.adapter import EnvAdapter, ExhaustiveSearch
from pifuzz_dsl.engine.dedup import DEFAULT_TOLERANCE, DuplicateFilter
from pifuzz_dsl.engine.executors import Executor, SerialExecutor, StateJudgement
from pifuzz_dsl.engine.faults import deadline, describe
from pifuzz_dsl.engine.fuzzer import Fuzzer, FuzzSettings, PoolEntry
from pifuzz_dsl.engine.oracles import (
    ORACLE_NAMES,
    REGISTRY,
    Finding,
    OracleContext,
    OracleSettings,
)
from pifuzz_dsl.engine.records import (
    RECORD_VERSION,
    parse_bug_record,
    parse_error_record,
    parse_pool_record,
)
from pifuzz_dsl.engine.rollout import Rollouts
from pifuzz_dsl.engine.store import BUGS_FILE, ERRORS_FILE, POOL_FILE, CampaignStore
from pifuzz_dsl.policies.base import PolicyCallError

if TYPE_CHECKING:
    from pifuzz_dsl.compiler.runtime import CompiledSpec
    from pifuzz_dsl.engine.candidates import Operator
    from pifuzz_dsl.policies.base import Policy


class CampaignError(Exception):
    """A campaign cannot start as configured (a user-facing message)."""


class CompiledOperations(Protocol):
    """What a campaign reads of a compiled spec: its settings and operators
    (``compiler.runtime.CompiledSpec``; tests hand in lighter specs of their own)."""

    @property
    def settings(self) -> Any: ...

    @property
    def relaxations(self) -> list[Operator]: ...

    @property
    def unrelaxations(self) -> list[Operator]: ...


class Actor(Protocol):
    """What a campaign calls of a policy (``policies.base.Policy`` has more)."""

    def act(self, obs: np.ndarray) -> np.ndarray: ...


@dataclass
class CampaignOptions:
    oracles: list[str]
    master_seed: int = 0
    time_limit: float | None = None
    pool_size: int | None = None
    max_trials: int | None = None
    chunk: int = 64
    batched: bool = True
    dedup_tolerance: float = DEFAULT_TOLERANCE
    step_timeout: float | None = None
    """Seconds per step of the horizon before a rollout counts as hung (None: no limit)."""
    alpha: float | None = None
    """MMBugSound's significance level; ``None`` keeps the spec's ``alpha`` setting."""
    total_time_limit: float | None = None
    """Stop when the campaign's time over all its sessions reaches this (a resumed
    campaign's remembered ``--time-limit``); ``time_limit`` is this session's."""
    record_duplicates: bool = False
    """Write a bug record for every MMSeedBugExt candidate that realises an already judged
    state (a duplicate); False counts them in the summary instead (``--record-duplicates``
    turns it on; a resumed campaign keeps what it started with)."""
    diversity: str = "adaptive"
    """The diversity rule (``engine.diversity``): ``adaptive`` shrinks DIV_THRESH as the
    pool fills; ``fixed`` keeps it (a resumed campaign keeps the rule it was recorded
    with; folders from before the rule are ``fixed``)."""


def available_oracles(adapter: EnvAdapter) -> list[str]:
    """The oracles this adapter supports: the perfect ones need exhaustive search."""
    exhaustive = isinstance(adapter, ExhaustiveSearch)
    return [o.name for o in REGISTRY if exhaustive or not o.needs_exhaustive]


def resolve_oracles(requested: list[str] | None, adapter: EnvAdapter) -> list[str]:
    available = available_oracles(adapter)
    if not requested:
        return available
    names = [n.strip().lower() for n in requested if n.strip()]
    for name in names:
        if name not in ORACLE_NAMES:
            raise CampaignError(f"unknown oracle {name!r}; choose from {', '.join(ORACLE_NAMES)}")
        if name not in available:
            raise CampaignError(
                f"oracle {name!r} needs exhaustive search, which the "
                f"{adapter.schema.domain!r} adapter does not offer"
            )
    # Keep the canonical order so records do not depend on how the user listed them.
    return [n for n in ORACLE_NAMES if n in names]


def build_oracle_context(
    compiled: CompiledOperations, adapter: EnvAdapter, policy: Actor, options: CampaignOptions
) -> OracleContext:
    """The oracles' view of a campaign; built the same way in the campaign's process and
    in every worker, so that all of them judge states identically."""
    s = compiled.settings
    if s.max_steps:
        adapter.max_steps = int(s.max_steps)
    return OracleContext(
        adapter=adapter,
        rollouts=Rollouts(
            adapter, policy.act, batched=options.batched, step_timeout=options.step_timeout
        ),
        relaxations=list(compiled.relaxations),
        unrelaxations=list(compiled.unrelaxations),
        helpers=adapter.helpers(),
        settings=OracleSettings(
            oracle_budget=s.oracle_budget,
            phi_seeds=s.phi_seeds,
            truncation=s.truncation,
            chunk=options.chunk if options.batched else 1,
            alpha=options.alpha if options.alpha is not None else getattr(s, "alpha", 0.05),
            confirm_seeds=getattr(s, "confirm_seeds", 100),
            compose=getattr(s, "compose", 1),
            distinct=bool(getattr(s, "distinct_candidates", False)),
            record_duplicates=options.record_duplicates,
            action_tolerance=float(getattr(s, "action_tolerance", 0.0)),
        ),
        master_seed=options.master_seed,
    )


@dataclass
class OracleTally:
    bugs: int = 0
    unique_bugs: int = 0
    flagged_states: int = 0
    seconds: float = 0.0
    states: int = 0
    duplicates_skipped: int = 0
    """Repeated hits counted, not written (``CampaignOptions.record_duplicates`` off)."""


@dataclass
class Progress:
    pool_size: int
    trials: int
    elapsed_s: float
    rollouts: int
    rollouts_per_s: float
    rejections: dict[str, int]
    oracles: dict[str, OracleTally]


@dataclass
class Campaign:
    compiled: CompiledOperations
    adapter: EnvAdapter
    policy: Actor
    options: CampaignOptions
    store: CampaignStore | None = None
    tallies: dict[str, OracleTally] = field(default_factory=dict)
    rejections: Counter[str] = field(default_factory=Counter)
    rejections_by_operation: Counter[tuple[str, str]] = field(default_factory=Counter)
    stopped_by: str | None = None
    executor: Executor | None = None
    """Where oracles run; by default in this process."""
    judged: int = 0
    worker_rollouts: int = 0
    worker_steps: int = 0
    _stop_requested: str | None = None
    _bug_count: int = 0
    env_errors: Counter[str] = field(default_factory=Counter)
    """Environment faults by oracle (``fuzzer`` for walks)."""
    resumed_from: int | None = None
    """Pool size the campaign was resumed at (None: never resumed)."""
    _elapsed_offset: float = 0.0
    _pending: list[PoolEntry] = field(default_factory=list)
    """Recorded pool states whose bug records were lost (a torn or missing line): judged
    again, in pool order, before the fuzzer goes on."""

    def __post_init__(self) -> None:
        s = self.compiled.settings
        self.fuzzer = Fuzzer(
            self.adapter,
            self.policy,
            FuzzSettings(s.inc_prob, s.pol_prob, s.div_thresh, s.walk_length,
                         self.options.diversity),
            self.options.master_seed,
        )
        self.context = build_oracle_context(self.compiled, self.adapter, self.policy, self.options)
        self.rollouts = self.context.rollouts
        self.tallies = {name: OracleTally() for name in self.options.oracles}
        if self.executor is None:
            self.executor = SerialExecutor(self.context, self.options.oracles)
        self.dedup = DuplicateFilter(self.options.dedup_tolerance)
        self._started = time.monotonic()

    # -- control -----------------------------------------------------------------------
    @property
    def stop_requested(self) -> str | None:
        return self._stop_requested

    def request_stop(self, reason: str = "interrupted") -> None:
        """Ask the campaign to stop after the state it is judging (signal-safe)."""
        self._stop_requested = reason

    def restore(self, records: dict[str, list[dict[str, Any]]]) -> None:
        """Continue from a repaired folder's records (``CampaignStore.reopen``): the
        fuzzer's pool and trial counter, bug ids and duplicate filter, every tally.

        The fuzzer restarts at the trial after the last kept pool state's: later trials
        added nothing or were interrupted, and being deterministic they run again the
        same way. ``records["rejudge"]`` (pool records after ``pool`` whose bug records
        were lost) rejoin the pool as they are and are judged again first: the judgement
        is a pure function of the state, so the same bugs come back with the same ids."""
        pool, bugs, errors = records["pool"], records["bugs"], records["errors"]
        rejudge = list(records.get("rejudge") or [])
        entries = [
            PoolEntry(
                index=r["index"],
                state=self.adapter.state_from_json(r["state"]),
                vector=np.asarray(r["vector"], dtype=np.float64),
                seed=r["seed"],
                origin=r["origin"],
                walk=r["walk"],
                walk_actions=r["walk_actions"],
                trial=r["trial"],
                counts_before=dict(r.get("counts_before") or {}),
            )
            for r in [*pool, *rejudge]
        ]
        self.fuzzer.restore(entries, entries[-1].trial + 1 if entries else 0)
        self._pending = entries[len(pool):]
        for r in pool:
            judged = r.get("judgement") or {}
            for name, flagged in r["verdicts"].items():
                if name not in self.tallies:
                    raise CampaignError(f"the campaign's records name an unknown oracle {name!r}")
                tally = self.tallies[name]
                tally.states += 1
                tally.flagged_states += bool(flagged)
                tally.seconds += float((r.get("oracle_seconds") or {}).get(name, 0.0))
                tally.duplicates_skipped += int(
                    (judged.get("duplicates_skipped") or {}).get(name, 0))
            self.rejections.update(judged.get("rejections") or {})
            self.rejections_by_operation.update(_flat(judged.get("rejections_by_operation")))
            self.worker_rollouts += int(judged.get("rollouts", 0))
            self.worker_steps += int(judged.get("steps", 0))
        for bug in bugs:
            tally = self.tallies[bug["oracle"]]
            tally.bugs += 1
            tally.unique_bugs += bool(bug["unique"])
            if bug["unique"]:
                self.dedup._first[bug["identity"]] = bug["id"]
        self.env_errors.update(e["oracle"] or "fuzzer" for e in errors)
        self._bug_count = len(bugs)
        self.judged = len(pool)
        self.resumed_from = len(pool)
        stamps = [r.get("elapsed_s", 0.0)
                  for r in ([*pool, *rejudge][-1:] + bugs[-1:] + errors[-1:])]
        self._elapsed_offset = max([0.0, *stamps])

    def _should_stop(self) -> str | None:
        if self._stop_requested:
            return self._stop_requested
        o = self.options
        if o.pool_size is not None and len(self.fuzzer.pool) >= o.pool_size:
            return "pool-size"
        if o.max_trials is not None and self.fuzzer.stats.trials >= o.max_trials:
            return "max-trials"
        if o.time_limit is not None and self.elapsed() - self._elapsed_offset >= o.time_limit:
            return "time-limit"
        if o.total_time_limit is not None and self.elapsed() >= o.total_time_limit:
            return "time-limit"
        return None

    def elapsed(self) -> float:
        """Campaign time: earlier sessions' (before a resume) plus this one's."""
        return self._elapsed_offset + time.monotonic() - self._started

    def _trial(self) -> PoolEntry | None:
        """One fuzzer trial; a walk whose environment raises or hangs is recorded and
        adds nothing (policy errors propagate: they are the user's to fix)."""
        number = self.fuzzer.stats.trials
        timeout = self.options.step_timeout
        limit = None if timeout is None else timeout * (self.fuzzer.settings.walk_length + 2)
        try:
            with deadline(limit):
                return self.fuzzer.trial()
        except PolicyCallError:
            raise
        except Exception as err:
            kind, text = describe(err)
            self.fuzzer.stats.trials = number + 1
            self.env_errors["fuzzer"] += 1
            self._write_error(
                {
                    "pool_index": None,
                    "trial": number,
                    "oracle": None,
                    "phase": "fuzzer",
                    "kind": kind,
                    "error": text,
                    "elapsed_s": round(self.elapsed(), 3),
                }
            )
            return None

    def _write_error(self, record: dict[str, Any]) -> None:
        if self.store is not None:
            parse_error_record(record, self.store.root / ERRORS_FILE)  # the readers' model
            self.store.add_error(record)

    # -- the loop ------------------------------------------------------------------------
    def run(self, on_progress: Callable[[Progress], None] | None = None) -> dict[str, Any]:
        self._started = time.monotonic()
        while self._pending and not self._stop_requested:
            # Repair before progress: states already found are judged whatever the limits.
            self.executor.submit(self._pending.pop(0))
            for judgement in self.executor.ready():
                self._record(judgement)
        self._pending = []
        while True:
            reason = self._should_stop()
            if reason:
                self.stopped_by = reason
                break
            entry = self._trial()
            if entry is not None:
                self.executor.submit(entry)
            for judgement in self.executor.ready():
                self._record(judgement)
            if on_progress is not None:
                on_progress(self.progress())
        for judgement in self.executor.finish():
            self._record(judgement)
        summary = self.summary()
        if self.store is not None:
            self.store.write_summary(summary)
        return summary

    def _record(self, judgement: StateJudgement) -> None:
        entry = self.fuzzer.pool[judgement.index]
        for name, flagged in judgement.verdicts.items():
            tally = self.tallies[name]
            tally.seconds += judgement.seconds[name]
            tally.states += 1
            tally.duplicates_skipped += judgement.duplicates_skipped.get(name, 0)
            if flagged:
                tally.flagged_states += 1
        for finding in judgement.findings:
            self._record_bug(finding, entry)
        for error in judgement.errors:
            self.env_errors[error["oracle"]] += 1
            self._write_error(
                {
                    "pool_index": entry.index,
                    "trial": entry.trial,
                    "phase": "oracle",
                    **error,
                    "elapsed_s": round(self.elapsed(), 3),
                }
            )
        self.rejections.update(judgement.rejections)
        self.rejections_by_operation.update(judgement.by_operation)
        self.worker_rollouts += judgement.rollouts
        self.worker_steps += judgement.steps
        self.judged += 1
        if self.store is not None:
            record = self.pool_record(entry, judgement.verdicts)
            record["judgement"] = {
                "rollouts": judgement.rollouts,
                "steps": judgement.steps,
                "rejections": dict(sorted(judgement.rejections.items())),
                "rejections_by_operation": _nested(judgement.by_operation),
                "errors": len(judgement.errors),
                "bugs": len(judgement.findings),
            }
            if judgement.duplicates_skipped:
                record["judgement"]["duplicates_skipped"] = dict(
                    sorted(judgement.duplicates_skipped.items()))
            record["oracle_seconds"] = {k: round(v, 6) for k, v in judgement.seconds.items()}
            parse_pool_record(record, self.store.root / POOL_FILE)  # the readers' model
            self.store.add_pool_state(record)

    def pool_record(self, entry: PoolEntry, verdicts: dict[str, bool]) -> dict[str, Any]:
        return {
            "index": entry.index,
            "trial": entry.trial,
            "counts_before": entry.counts_before,
            "origin": entry.origin,
            "walk": entry.walk,
            "walk_actions": entry.walk_actions,
            "seed": entry.seed,
            "state": self.adapter.state_to_json(entry.state),
            "vector": [float(v) for v in entry.vector],
            "verdicts": verdicts,
            "elapsed_s": round(self.elapsed(), 3),
        }

    def _record_bug(self, finding: Finding, entry: PoolEntry) -> None:
        bug_id = f"B{self._bug_count:06d}"
        self._bug_count += 1
        state_json = self.adapter.state_to_json(finding.bug_state)
        identity, duplicate_of = self.dedup.check(bug_id, finding.oracle, finding.seed, state_json)
        tally = self.tallies[finding.oracle]
        tally.bugs += 1
        if duplicate_of is None:
            tally.unique_bugs += 1
        witness = None
        if finding.witness is not None:
            w = finding.witness
            witness = {
                "role": finding.witness_role,
                "operation": w.operation,
                "direction": "unrelax" if finding.witness_role == "unrelaxed" else "relax",
                "params": w.params,
                "picked": w.picked,
                "state": (
                    self.adapter.state_to_json(w.state)
                    if finding.witness_role == "unrelaxed"
                    else self.adapter.state_to_json(entry.state)
                ),
            }
            if w.chain:  # a composed candidate: every operation, in order
                witness["chain"] = [step.to_json() for step in w.chain]
        record = {
            "id": bug_id,
            "oracle": finding.oracle,
            "kind": finding.kind,
            "pool_index": entry.index,
            "pool_size": entry.index + 1,
            "seed": finding.seed,
            "state": state_json,
            "witness": witness,
            "outcomes": REGISTRY[finding.oracle].outcomes(finding.evidence),
            "evidence": finding.evidence,
            "identity": identity,
            "unique": duplicate_of is None,
            "duplicate_of": duplicate_of,
            "elapsed_s": round(self.elapsed(), 3),
        }
        if self.store is not None:
            parse_bug_record(record, self.store.root / BUGS_FILE)  # the readers' model
            self.store.add_bug(record)

    # -- reporting ---------------------------------------------------------------------
    def progress(self) -> Progress:
        elapsed = self.elapsed()
        rollouts = self.worker_rollouts
        return Progress(
            pool_size=len(self.fuzzer.pool),
            trials=self.fuzzer.stats.trials,
            elapsed_s=elapsed,
            rollouts=rollouts,
            rollouts_per_s=rollouts / elapsed if elapsed > 0 else 0.0,
            rejections=dict(self.rejections),
            oracles=self.tallies,
        )

    def summary(self) -> dict[str, Any]:
        progress = self.progress()
        stats = self.fuzzer.stats
        return {
            "record_version": RECORD_VERSION,
            "pool_size": progress.pool_size,
            "elapsed_s": round(progress.elapsed_s, 3),
            "stopped_by": self.stopped_by,
            "trials": stats.trials,
            "fuzzer": {
                "added": stats.added,
                "too_close": stats.too_close,
                "walk_ended": stats.walk_ended,
                "threshold": round(self.fuzzer.threshold.value, 6),
                "threshold_shrinks": self.fuzzer.threshold.shrinks,
            },
            "rollouts": progress.rollouts,
            "rollout_steps": self.worker_steps,
            "rollouts_per_s": round(progress.rollouts_per_s, 1),
            "rejections": dict(sorted(self.rejections.items())),
            "rejections_by_operation": _nested(self.rejections_by_operation),
            "environment_errors": {
                "total": sum(self.env_errors.values()),
                "by_oracle": dict(sorted(self.env_errors.items())),
            },
            "resumed_from_pool_size": self.resumed_from,
            "oracles": {
                name: {
                    "bugs": t.bugs,
                    "unique_bugs": t.unique_bugs,
                    "flagged_states": t.flagged_states,
                    "seconds": round(t.seconds, 3),
                    "seconds_per_state": round(t.seconds / t.states, 5) if t.states else None,
                    "duplicates_skipped": t.duplicates_skipped,
                }
                for name, t in self.tallies.items()
            },
        }


def _nested(counts: Counter[tuple[str, str]]) -> dict[str, dict[str, int]]:
    """``{operation: {kind: n}}`` of rejection counts per (operation, kind): what
    ``summary.json`` and a pool record's judgement keep for the report's breakdown."""
    out: dict[str, dict[str, int]] = {}
    for (op, kind), n in sorted(counts.items()):
        out.setdefault(op, {})[kind] = n
    return out


def _flat(nested: Any) -> Counter[tuple[str, str]]:
    """The counts `_nested` wrote (a record written before them has none: empty)."""
    out: Counter[tuple[str, str]] = Counter()
    if isinstance(nested, dict):
        for op, kinds in nested.items():
            if isinstance(kinds, dict):
                for kind, n in kinds.items():
                    if isinstance(n, int) and not isinstance(n, bool):
                        out[str(op), str(kind)] += n
    return out


def _resolved(source: str) -> str | None:
    """The policy's absolute path, so that a replay from another folder finds it too."""
    path = Path(source)
    return str(path.resolve()) if path.exists() else None


def campaign_metadata(
    compiled: CompiledSpec, options: CampaignOptions, policy: Policy, spec_source: str,
    policy_source: str,
) -> dict[str, Any]:
    """What ``campaign.json`` says: enough to reproduce the campaign."""
    import gymnasium
    import torch

    return {
        "record_version": RECORD_VERSION,
        "pifuzz_version": __version__,
        "versions": {
            "python": platform.python_version(),
            "numpy": np.__version__,
            "torch": torch.__version__,
            "gymnasium": gymnasium.__version__,
        },
        "spec": {
            "source": spec_source,
            "sha256": compiled.spec_sha256,
            "ir_hash": compiled.ir_hash,
            "domain": compiled.domain,
            "adapter": compiled.adapter,
            "adapter_kwargs": compiled.adapter_kwargs,
        },
        "policy": {
            "source": policy_source,
            "resolved": _resolved(policy_source),
            "sha256": getattr(policy, "sha256", None),
        },
        "master_seed": options.master_seed,
        "oracles": options.oracles,
        "settings": compiled.settings.model_dump(),
        "options": {
            "time_limit": options.time_limit,
            "pool_size": options.pool_size,
            "max_trials": options.max_trials,
            "batched": options.batched,
            "chunk": options.chunk,
            "dedup_tolerance": options.dedup_tolerance,
            "alpha": options.alpha,
            "record_duplicates": options.record_duplicates,
            "diversity": options.diversity,
        },
    }
