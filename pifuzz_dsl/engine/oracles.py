"""The eight oracles of the paper (Algorithm 1 and the baselines of §9.1).

All oracles of one pool state share one ``StateEvaluation``: a memo of runs keyed by
(which state, seed) and the two candidate streams. Oracles therefore see the same
candidates and the same runs, and the paper's guaranteed relations hold on the records:
RuleSeedBug ⊆ MMSeedBugBasic ⊆ PerfectSeedBug ⊆ FailureSeedBug, MMBug ⊆ PerfectBug,
MMSeedBug2Bug ⊆ MMSeedBugBasic ∩ MMBug. MMBugSound (not in the paper; docs/oracles.md)
selects its witness among MMBug's hits, so MMBugSound ⊆ MMBug ⊆ PerfectBug as well.

Candidates are examined in order, in chunks: with a batching adapter a chunk of runs
costs about as much as one, and the verdict is the one the one-at-a-time loop reaches
(its first qualifying candidate), because the chunk is scanned in candidate order.

P_φ is estimated on the state's ``phi_seeds`` (the same seeds for s and every t: paired,
common random numbers). PerfectBug's P*_φ is the per-seed optimum on those same seeds
(a state is counted as failing under r only if no action sequence succeeds under r);
this is the published oracle and a lower bound on the true P*_φ. When the adapter can
compute the true P*_φ, its value is recorded beside the verdict.
"""

from __future__ import annotations

import json
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, Literal

import numpy as np
from pydantic import BaseModel

from pifuzz_dsl.engine.adapter import (
    BoundedSearch,
    EnvAdapter,
    ExhaustiveSearch,
    Run,
    SearchBudget,
    State,
)
from pifuzz_dsl.engine.candidates import Candidate, CandidateStream, Operator, Rejection
from pifuzz_dsl.engine.fuzzer import PoolEntry
from pifuzz_dsl.engine.records import (
    BugRecord,
    PerfectEvidence,
    PerfectSeedEvidence,
    PhiEvidence,
    RuleEvidence,
    RunEvidence,
    SeedAndPhiEvidence,
    SoundEvidence,
    WitnessRunEvidence,
)
from pifuzz_dsl.engine.rollout import Rollouts, run_failed, to_jsonable_action
from pifuzz_dsl.engine.seeds import derive_seeds, generator

if TYPE_CHECKING:
    from pifuzz_dsl.engine.replay import Verifier


@dataclass(frozen=True)
class OracleSettings:
    oracle_budget: int
    phi_seeds: int
    truncation: str
    chunk: int = 64
    """Candidates examined per batch; 1 gives the plain one-rollout-at-a-time path."""
    alpha: float = 0.05
    """MMBugSound's significance level: its chance of reporting a state that is no bug."""
    confirm_seeds: int = 100
    """Fresh seeds, disjoint from ``phi_seeds``, on which MMBugSound tests its witness."""
    compose: int = 1
    """Longest chain of operations a candidate may be (the spec's ``compose``)."""
    distinct: bool = False
    """No candidate of a stream drawn twice (``candidates distinct``, or ``compose`` > 1)."""
    early_stop: bool = True
    """Leave out the runs that cannot change a verdict (``StateEvaluation.scan``'s
    ``refute`` and ``pure_accept``); False runs every one (the path before, for benches)."""
    record_duplicates: bool = False
    """Report every MMSeedBugExt hit, also a candidate that realises a state an earlier
    candidate of the same pool state already realised (a duplicate record); False: such
    repeats are counted (``OracleResult.duplicates_skipped``), not reported."""
    action_tolerance: float = 0.0
    """RuleSeedBug's "different first action" for continuous actions: two actions count
    as the same when no component differs by more than this (the spec's
    ``action_tolerance``; 0: any difference counts, the exact comparison)."""


@dataclass
class Finding:
    """One bug an oracle reports: the state that shows it, and what proves it."""

    oracle: str
    kind: str
    """``seed-bug`` (a failing run under one seed) or ``bug`` (P_φ higher than possible)."""
    bug_state: State
    seed: int | None
    evidence: dict[str, Any]
    witness: Candidate | None = None
    witness_role: str | None = None
    """``unrelaxed`` (a harder state the policy solves) or ``relaxed-from`` (the pool state)."""


@dataclass
class OracleResult:
    flagged: bool
    findings: list[Finding] = field(default_factory=list)
    candidates_tried: int = 0
    duplicates_skipped: int = 0
    """Hits not reported because an earlier candidate realised the same state."""


@dataclass
class OracleContext:
    adapter: EnvAdapter
    rollouts: Rollouts
    relaxations: list[Operator]
    unrelaxations: list[Operator]
    helpers: dict[str, Callable[..., Any]]
    settings: OracleSettings
    master_seed: int


class StateEvaluation:
    """What the oracles learn about one pool state, computed once."""

    def __init__(self, ctx: OracleContext, entry: PoolEntry) -> None:
        self.ctx = ctx
        self.entry = entry
        budget = ctx.settings.oracle_budget
        self.unrelaxed = CandidateStream(
            ctx.adapter,
            ctx.unrelaxations,
            ctx.helpers,
            entry.state,
            generator(ctx.master_seed, "unrelax", entry.index),
            budget,
            compose=ctx.settings.compose,
            distinct=ctx.settings.distinct,
        )
        self.relaxed = CandidateStream(
            ctx.adapter,
            ctx.relaxations,
            ctx.helpers,
            entry.state,
            generator(ctx.master_seed, "relax", entry.index),
            budget,
            compose=ctx.settings.compose,
            distinct=ctx.settings.distinct,
        )
        self.phi_seeds = derive_seeds(ctx.master_seed, ctx.settings.phi_seeds, "phi", entry.index)
        self._runs: dict[tuple[Any, int], Run] = {}
        self.first_of: dict[str, dict[int, int]] = {}
        """Per stream direction, candidate index -> the earlier candidate that realised the
        same state (filled by ``scan(distinct=True)``)."""
        self._seen: dict[str, dict[str, int]] = {}
        self._state_keys: dict[int, str] = {}
        """JSON key by ``id`` of a candidate state (the streams keep every candidate alive
        while this evaluation lives, so an id is never reused meanwhile)."""
        self._solvable: dict[int, bool] = {}
        self._confirm_seeds: list[int] | None = None

    @property
    def confirm_seeds(self) -> list[int]:
        """MMBugSound's confirmation seeds: derived under the key ``("confirm", index)``
        and stripped of any selection seed, so that the confirmation runs are independent
        of the runs the witness was chosen by (a 31-bit collision is rare but possible)."""
        if self._confirm_seeds is None:
            self._confirm_seeds = confirmation_seeds(
                self.ctx.master_seed, self.entry.index, self.ctx.settings.confirm_seeds,
                self.phi_seeds,
            )
        return self._confirm_seeds

    # -- runs ----------------------------------------------------------------------
    def runs_until(self, requests: list[tuple[Any, State, int]], stop: _ScanStop
                   ) -> list[Run | None]:
        """``runs`` that leaves out the missing runs ``stop`` no longer wants (``None``);
        known runs are told to ``stop`` first. Left-out runs are not memoised: an oracle
        that asks for one later gets it computed then, the same run."""
        out: list[Run | None] = [self._runs.get((key, seed)) for key, _, seed in requests]
        for i, run in enumerate(out):
            if run is not None:
                stop.finished(i, run)
        todo = [i for i, run in enumerate(out) if run is None]
        if len({(requests[i][0], requests[i][2]) for i in todo}) != len(todo):
            raise ValueError("runs_until needs distinct (key, seed) requests")
        if todo:
            computed = self.ctx.rollouts.run_until(
                [requests[i][1] for i in todo], [requests[i][2] for i in todo],
                _Positions(stop, todo),
            )
            for i, run in zip(todo, computed, strict=True):
                if run is not None:
                    out[i] = self._runs[(requests[i][0], requests[i][2])] = run
        return out

    def runs(self, requests: list[tuple[Any, State, int]]) -> list[Run]:
        """Runs for (key, state, seed) triples; missing ones are computed in one batch."""
        missing: dict[tuple[Any, int], State] = {}
        for key, state, seed in requests:
            if (key, seed) not in self._runs:
                missing[(key, seed)] = state
        if missing:
            keys = list(missing)
            computed = self.ctx.rollouts.run_many([missing[k] for k in keys], [k[1] for k in keys])
            self._runs.update(zip(keys, computed, strict=False))
        return [self._runs[(key, seed)] for key, _, seed in requests]

    def failed(self, run: Run) -> bool:
        return run_failed(run, self.ctx.settings.truncation)

    def pool_run(self) -> Run:
        return self.runs([("s", self.entry.state, self.entry.seed)])[0]

    def failures_over_seeds(self, key: Any, state: State) -> int:
        runs = self.runs([(key, state, seed) for seed in self.phi_seeds])
        return sum(self.failed(run) for run in runs)

    def first_action(self, state: State) -> Any:
        self.ctx.adapter.set_state(state)
        return self.ctx.rollouts.act(self.ctx.adapter.observe()[None])[0].tolist()

    def solvable(self, seed: int) -> bool:
        adapter = self.ctx.adapter
        if not isinstance(adapter, ExhaustiveSearch):
            raise OracleUnavailable("the perfect oracles need an adapter with exhaustive search")
        if seed not in self._solvable:
            self._solvable[seed] = adapter.solvable(self.entry.state, seed)
        return self._solvable[seed]

    # -- scanning candidates in chunks -----------------------------------------------
    def scan(
        self,
        stream: CandidateStream,
        direction: str,
        seeds: list[int],
        accept: Callable[[Candidate, list[Run]], bool],
        *,
        stop_at_first: bool,
        distinct: bool = False,
        refute: Callable[[list[Run]], bool] | None = None,
        pure_accept: bool = False,
    ) -> tuple[list[tuple[int, Candidate, list[Run]]], int]:
        """Candidates (in order) whose runs under ``seeds`` satisfy ``accept``.

        A search that stops at its first hit grows its batches 1, 2, 4, … up to the
        chunk: a full chunk of 64 would run up to 63 candidates past an early hit, more
        work than the one-at-a-time loop does, while the doubling wastes at most as many
        runs as it needed. Batch sizes never change the verdict: candidates are judged
        in stream order either way.

        ``distinct``: a candidate whose state equals an earlier candidate's (same JSON,
        ``first_of``) is not rolled out again: it takes the earlier one's runs, which are
        the runs it would get (a run is a function of state and seed), so the hits are the
        same, at the cost of one JSON key per candidate instead of its rollouts.

        Early stopping (``refute``, ``pure_accept``; not with ``distinct``): ``refute(runs)``
        says from some of a candidate's runs that ``accept`` cannot hold whatever its other
        runs are, and those are left out; with ``pure_accept`` (``accept`` only reads the
        runs) a search that stops at its first hit leaves out the candidates after the
        earliest one already accepted. Every candidate the loop below reaches is either
        complete or refuted, so the hits are the same, with fewer rollouts."""
        early = (refute is not None or (pure_accept and stop_at_first)) and not distinct \
            and self.ctx.settings.early_stop
        hits: list[tuple[int, Candidate, list[Run]]] = []
        chunk = max(1, self.ctx.settings.chunk)
        size = 1 if stop_at_first else chunk
        tried = 0
        start = 0
        while start < len(stream):
            items = [(k, c) for k, c in stream.chunk(start, size) if isinstance(c, Candidate)]
            tried = min(start + size, len(stream))
            start += size
            size = min(chunk, size * 2)
            alias = self._distinct(direction, items) if distinct else {}
            requests = [((direction, alias.get(k, k)), c.state, seed)
                        for k, c in items for seed in seeds]
            n = len(seeds)
            stop = _ScanStop([c for _, c in items], n, accept, refute,
                             stop_at_first and pure_accept) if early else None
            runs = self.runs_until(requests, stop) if stop else self.runs(requests)
            for j, (k, cand) in enumerate(items):
                cand_runs = runs[j * n : (j + 1) * n]
                if stop and any(r is None for r in cand_runs):
                    if j in stop.refuted:
                        continue  # accept cannot hold: some of its runs decided it
                    raise RuntimeError(f"candidate {k}'s runs were left out before a hit")
                if accept(cand, cand_runs):  # type: ignore[arg-type]
                    hits.append((k, cand, cand_runs))
                    if stop_at_first:
                        return hits, k + 1
        return hits, tried


    def _distinct(self, direction: str, items: list[tuple[int, Candidate]]) -> dict[int, int]:
        """``{k: first}`` for the candidates of ``items`` whose state an earlier one
        (of this pool state and stream) already realised."""
        seen = self._seen.setdefault(direction, {})
        first_of = self.first_of.setdefault(direction, {})
        to_json = self.ctx.adapter.state_to_json
        for k, cand in items:
            # A repeated draw is the very same Candidate (CandidateStream): its key is known.
            key = self._state_keys.get(id(cand.state))
            if key is None:
                key = json.dumps(to_json(cand.state), sort_keys=True, separators=(",", ":"),
                                 default=_plain_json)
                self._state_keys[id(cand.state)] = key
            first = seen.setdefault(key, k)
            if first != k:
                first_of[k] = first
        return first_of


class _ScanStop:
    """The runs a chunk of ``StateEvaluation.scan`` still needs (a ``RunStop`` over the
    chunk's requests, ``n`` per candidate in candidate order): none of a refuted candidate
    (``refute`` on its ended runs), none of a candidate after the earliest one accepted
    on all its runs (``after_hit``: a search that stops at its first hit)."""

    def __init__(self, cands: list[Candidate], n: int,
                 accept: Callable[[Candidate, list[Run]], bool],
                 refute: Callable[[list[Run]], bool] | None, after_hit: bool) -> None:
        self.cands, self.n, self.accept, self.refute = cands, n, accept, refute
        self.after_hit = after_hit
        self.ended: list[dict[int, Run]] = [{} for _ in cands]
        self.refuted: set[int] = set()
        self.first_hit: int | None = None

    def wanted(self, i: int) -> bool:
        j = i // self.n
        return j not in self.refuted and (self.first_hit is None or j < self.first_hit)

    def finished(self, i: int, run: Run) -> None:
        j = i // self.n
        ended = self.ended[j]
        ended[i % self.n] = run
        if j in self.refuted:
            return
        if len(ended) < self.n:
            if self.refute is not None and self.refute(list(ended.values())):
                self.refuted.add(j)
        elif self.after_hit and (self.first_hit is None or j < self.first_hit):
            if self.accept(self.cands[j], [ended[m] for m in range(self.n)]):
                self.first_hit = j


class _Positions:
    """A ``RunStop`` on a subset of a ``_ScanStop``'s requests (the missing ones)."""

    def __init__(self, stop: _ScanStop, positions: list[int]) -> None:
        self.stop, self.positions = stop, positions

    def wanted(self, i: int) -> bool:
        return self.stop.wanted(self.positions[i])

    def finished(self, i: int, run: Run) -> None:
        self.stop.finished(self.positions[i], run)


def _plain_json(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"{type(x).__name__} is not JSON")


def confirmation_seeds(master: int, index: int, n: int, exclude: list[int]) -> list[int]:
    """``n`` seeds for pool state ``index``, none of them in ``exclude`` (replay derives
    them the same way from the record's ``confirm_seeds_derivation``)."""
    banned = set(exclude)
    extra = 0
    while True:
        seeds = [r for r in derive_seeds(master, n + extra, "confirm", index) if r not in banned]
        unique = list(dict.fromkeys(seeds))
        if len(unique) >= n:
            return unique[:n]
        extra += n - len(unique)


SELECTION_BLOCK = 16
"""MMBugSound chooses its witness among the candidates of the first aligned block of this
many (in stream order) that holds one MMBug would accept. A fixed block, not the executor's
chunk, keeps the verdict independent of batching; it divides the default chunk (64), so
beside MMBug with default batching the selection reuses MMBug's runs and costs nothing
extra, and one-at-a-time (``--plain``) it costs at most 16 candidates' runs beyond MMBug's."""

SOUND_TEST = (
    "one-sided exact McNemar test (sign test on the discordant pairs): "
    "scipy.stats.binomtest(b, b + c, 0.5, alternative='greater')"
)


def mcnemar_one_sided(b: int, c: int) -> float:
    """P-value of H0 "t fails at least as often as s" against H1 "t fails less often".

    Under common seeds the pairs (s fails?, t fails?) are i.i.d.; P_φ(s) − P_φ(t) equals
    P(s fails, t succeeds) − P(s succeeds, t fails), so under H0 a discordant pair is of
    the first kind with probability ≤ 1/2, and b given b + c is at most Binomial(n, 1/2)."""
    n = b + c
    if n == 0:
        return 1.0
    from scipy.stats import binomtest

    return float(binomtest(b, n, 0.5, alternative="greater").pvalue)


class OracleUnavailable(Exception):
    """The adapter lacks a capability this oracle needs (e.g. exhaustive search)."""


# -- the oracles: one class each, one registry ----------------------------------------------
class Oracle(ABC):
    """One bug oracle: what it is called, how it judges a pool state, what its records
    hold, how replay re-checks them, how reports rank it, and how it relates to the other
    oracles (the §9.1 subset relations). Adding an oracle is one subclass and one line in
    ``REGISTRY``; nothing else branches on oracle names.

    Instances hold no state: ``judge`` reads everything from the ``StateEvaluation``."""

    name: ClassVar[str]
    """The name records, ``--oracle`` and ``summary.json`` use (never changes)."""
    paper_name: ClassVar[str]
    kind: ClassVar[Literal["seed-bug", "bug"]]
    """``seed-bug``: a failing run under one seed; ``bug``: P_φ higher than possible."""
    needs_exhaustive: ClassVar[bool] = False
    """Needs an adapter with exhaustive search (``ExhaustiveSearch``)."""
    witness_role: ClassVar[Literal["unrelaxed", "relaxed-from"] | None] = None
    """The role of the witness its records hold (None: no witness)."""
    seed_run: ClassVar[bool] = False
    """Its records hold a failing run of the bug state under the record's seed."""
    evidence_model: ClassVar[type[BaseModel]]
    """The shape of its records' ``evidence`` (checked by replay and regress)."""
    outcome_fields: ClassVar[tuple[str, ...]] = ()
    """Evidence fields a ``bug`` record repeats in ``outcomes`` (the reports' summary)."""
    rank: ClassVar[int]
    """Which of a pool state's bugs a report shows (and replays) first: lowest first,
    the most specific claim with a witness before the weaker ones."""
    subset_of: ClassVar[tuple[str, ...]] = ()
    """Oracles whose flagged pool states include this one's (guaranteed by
    construction when both run on one ``StateEvaluation``; see the module's notes)."""

    @abstractmethod
    def judge(self, ev: StateEvaluation) -> OracleResult:
        """Judge one pool state: the verdict, the findings and what they cost."""

    @property
    def reports_relaxed(self) -> bool:
        """Its bug state is a relaxation of the pool state (the pool state is the witness)."""
        return self.witness_role == "relaxed-from"

    @property
    def witness_direction(self) -> Literal["unrelax", "relax"] | None:
        """The candidate stream its witness comes from."""
        if self.witness_role is None:
            return None
        return "relax" if self.reports_relaxed else "unrelax"

    def finding(self, state: State, seed: int | None, evidence: dict[str, Any],
                witness: Candidate | None = None) -> Finding:
        return Finding(self.name, self.kind, state, seed, evidence, witness=witness,
                       witness_role=self.witness_role if witness is not None else None)

    def outcomes(self, evidence: dict[str, Any]) -> dict[str, Any]:
        """What a record's ``outcomes`` says, from its evidence: the run outcomes of a
        seed-bug, the estimates of a bug. Replay checks a record's against this."""
        if self.kind == "seed-bug":
            out = {"bug": evidence.get("outcome")}
            if "witness_outcome" in evidence:
                out["witness"] = evidence["witness_outcome"]
            return out
        return {key: evidence[key] for key in self.outcome_fields
                if evidence.get(key) is not None}

    def recheck(self, v: Verifier, rec: BugRecord, ev: Any,  # noqa: B027 - none by default
                state: State, witness: State | None) -> None:
        """The checks of this oracle's own condition, beyond the ones every record gets
        (provenance, the seed runs, the recomputed witness, the order): ``v`` is replay's
        verifier, whose building blocks recompute counts, tests and searches."""

    def __repr__(self) -> str:
        return f"<oracle {self.name}>"


class FailureSeedBug(Oracle):
    name = "failureseedbug"
    paper_name = "FailureSeedBug"
    kind = "seed-bug"
    seed_run = True
    evidence_model = RunEvidence
    rank = 8
    subset_of = ()

    def judge(self, ev: StateEvaluation) -> OracleResult:
        """FailureSeedBug: every failing run is reported (no avoidability check)."""
        run = ev.pool_run()
        if not ev.failed(run):
            return OracleResult(False)
        finding = self.finding(
            ev.entry.state,
            ev.entry.seed,
            {"outcome": run.outcome.value, "steps": run.steps, "actions": run.actions},
        )
        return OracleResult(True, [finding])


class RuleSeedBug(Oracle):
    name = "ruleseedbug"
    paper_name = "RuleSeedBug"
    kind = "seed-bug"
    witness_role = "unrelaxed"
    seed_run = True
    evidence_model = RuleEvidence
    rank = 5
    subset_of = ("mmseedbugbasic",)
    """Its acceptance is MMSeedBugBasic's plus a changed first action, on one stream."""

    def judge(self, ev: StateEvaluation) -> OracleResult:
        """RuleSeedBug ("change nothing"): a harder t succeeds under r and π(s) ≠ π(t).
        Only its true positives are reported (s itself fails under r), as in the paper."""
        run = ev.pool_run()
        if not ev.failed(run):
            return OracleResult(False)
        seed = ev.entry.seed
        action_s = ev.first_action(ev.entry.state)
        tolerance = ev.ctx.settings.action_tolerance

        def accept(cand: Candidate, runs: list[Run]) -> bool:
            return not ev.failed(runs[0]) and actions_differ(
                ev.first_action(cand.state), action_s, tolerance)

        hits, tried = ev.scan(ev.unrelaxed, "unrelax", [seed], accept, stop_at_first=True)
        if not hits:
            return OracleResult(False, candidates_tried=tried)
        k, cand, runs = hits[0]
        finding = self.finding(
            ev.entry.state,
            seed,
            {
                "outcome": run.outcome.value,
                "actions": run.actions,
                "witness_outcome": runs[0].outcome.value,
                "witness_actions": runs[0].actions,
                "first_action": action_s,
                "witness_first_action": ev.first_action(cand.state),
                **({"action_tolerance": tolerance} if tolerance else {}),
                "candidate_index": k,
            },
            witness=cand,
        )
        return OracleResult(True, [finding], candidates_tried=tried)

    def recheck(self, v: Verifier, rec: BugRecord, ev: Any, state: State,
                witness: State | None) -> None:
        from pifuzz_dsl.engine.replay import canonical

        assert isinstance(ev, RuleEvidence) and witness is not None
        a_s, a_t = v.first_action(state), v.first_action(witness)
        v.check("the first actions reproduce",
                [a_s, a_t] == canonical([ev.first_action, ev.witness_first_action]),
                f"got {a_s} and {a_t}")
        tolerance = ev.action_tolerance
        v.check("the policy's first action differs on the witness",
                actions_differ(a_s, a_t, tolerance),
                f"{a_s} and {a_t} differ by no more than {tolerance}" if tolerance else "")


def actions_differ(a: Any, b: Any, tolerance: float = 0.0) -> bool:
    """RuleSeedBug's π(s) ≠ π(t). With ``tolerance`` 0 any difference counts (``!=``, as
    always: discrete actions, and continuous ones compared exactly). With a positive
    tolerance (continuous actions; the spec's ``action_tolerance``) the actions differ
    when some component differs by more than it: a terrain edit inside a lidar's range
    changes every continuous action by a little, which ``!=`` would always call a
    different action."""
    if tolerance <= 0.0:
        return bool(a != b)
    x = np.asarray(a, dtype=float).ravel()
    y = np.asarray(b, dtype=float).ravel()
    if x.shape != y.shape:
        return True
    return bool(np.max(np.abs(x - y), initial=0.0) > tolerance)


class MMSeedBugBasic(Oracle):
    name = "mmseedbugbasic"
    paper_name = "MMSeedBugBasic"
    kind = "seed-bug"
    witness_role = "unrelaxed"
    seed_run = True
    evidence_model = WitnessRunEvidence
    rank = 1
    subset_of = ("perfectseedbug",)
    """A harder state solved under the seed proves the seed solvable (operations that are
    relaxations under every seed)."""

    def judge(self, ev: StateEvaluation) -> OracleResult:
        """BASICSEEDBUGORACLE: s fails under r, some harder t succeeds under r (Prop. 3 (ii))."""
        run = ev.pool_run()
        if not ev.failed(run):
            return OracleResult(False)
        seed = ev.entry.seed
        hits, tried = ev.scan(
            ev.unrelaxed, "unrelax", [seed], lambda c, runs: not ev.failed(runs[0]),
            stop_at_first=True, pure_accept=True,
        )
        if not hits:
            return OracleResult(False, candidates_tried=tried)
        k, cand, runs = hits[0]
        finding = self.finding(
            ev.entry.state,
            seed,
            {
                "outcome": run.outcome.value,
                "steps": run.steps,
                "actions": run.actions,
                "witness_outcome": runs[0].outcome.value,
                "witness_actions": runs[0].actions,
                "candidate_index": k,
                "proof": "Proposition 3 (ii): the harder state is solved under the same seed, "
                "so this failing run was avoidable",
                "claim": "a proof under this one seed (no estimate, no error probability): the "
                "policy's failure from the state under the seed was avoidable, provided the "
                "operation is a relaxation under every seed (Definition 2)",
            },
            witness=cand,
        )
        return OracleResult(True, [finding], candidates_tried=tried)


class MMSeedBugExt(Oracle):
    name = "mmseedbugext"
    paper_name = "MMSeedBugExt"
    kind = "seed-bug"
    witness_role = "relaxed-from"
    seed_run = True
    evidence_model = WitnessRunEvidence
    rank = 4

    def judge(self, ev: StateEvaluation) -> OracleResult:
        """EXTSEEDBUGORACLE: s succeeds under r; every easier t that fails under r is a seed-bug."""
        run = ev.pool_run()
        if ev.failed(run):
            return OracleResult(False)
        seed = ev.entry.seed
        hits, tried = ev.scan(
            ev.relaxed, "relax", [seed], lambda c, runs: ev.failed(runs[0]), stop_at_first=False,
            distinct=True,
        )
        repeats = ev.first_of.get("relax", {})
        kept = [h for h in hits if ev.ctx.settings.record_duplicates or h[0] not in repeats]
        findings = [
            self.finding(
                cand.state,
                seed,
                {
                    "outcome": runs[0].outcome.value,
                    "steps": runs[0].steps,
                    "actions": runs[0].actions,
                    "witness_outcome": run.outcome.value,
                    "witness_actions": run.actions,
                    "candidate_index": k,
                    "proof": "Proposition 3 (ii): the pool state it relaxes is solved under the "
                    "same seed",
                },
                witness=cand,
            )
            for k, cand, runs in kept
        ]
        return OracleResult(bool(findings), findings, candidates_tried=tried,
                            duplicates_skipped=len(hits) - len(kept))


class MMBug(Oracle):
    name = "mmbug"
    paper_name = "MMBug"
    kind = "bug"
    witness_role = "unrelaxed"
    evidence_model = PhiEvidence
    outcome_fields = ("p_phi", "witness_p_phi")
    rank = 2
    subset_of = ("perfectbug",)
    """A harder state failing less often on the same seeds bounds P*_φ on those seeds."""

    def judge(self, ev: StateEvaluation) -> OracleResult:
        """BUGORACLE: some harder t has a lower estimated P_φ than s (Prop. 3 (i))."""
        n = len(ev.phi_seeds)
        fails_s = ev.failures_over_seeds("s", ev.entry.state)
        if fails_s == 0:
            return OracleResult(False)  # P(t) < 0 is impossible: no bug can be shown
        hits, tried = ev.scan(
            ev.unrelaxed,
            "unrelax",
            ev.phi_seeds,
            lambda c, runs: sum(ev.failed(r) for r in runs) < fails_s,
            stop_at_first=True,
            # as many failures as s: the candidate cannot fail less often, whatever the rest
            refute=lambda runs: sum(ev.failed(r) for r in runs) >= fails_s,
            pure_accept=True,
        )
        if not hits:
            return OracleResult(False, candidates_tried=tried)
        k, cand, runs = hits[0]
        fails_t = sum(ev.failed(r) for r in runs)
        finding = self.finding(
            ev.entry.state,
            None,
            {
                "phi_seeds": ev.phi_seeds,
                "failures": fails_s,
                "witness_failures": fails_t,
                "p_phi": fails_s / n,
                "witness_p_phi": fails_t / n,
                "candidate_index": k,
            },
            witness=cand,
        )
        return OracleResult(True, [finding], candidates_tried=tried)

    def recheck(self, v: Verifier, rec: BugRecord, ev: Any, state: State,
                witness: State | None) -> None:
        assert isinstance(ev, PhiEvidence) and witness is not None
        v.check_phi(rec, ev, state, witness, show_runs=True)


class MMBugSound(Oracle):
    name = "mmbugsound"
    paper_name = "MMBugSound (not in the paper)"
    kind = "bug"
    witness_role = "unrelaxed"
    evidence_model = SoundEvidence
    outcome_fields = ("p_phi", "witness_p_phi", "p_value")
    rank = 3
    subset_of = ("mmbug",)
    """Its witness is chosen among MMBug's hits on the same selection seeds."""

    def judge(self, ev: StateEvaluation) -> OracleResult:
        """MMBug with a stated confidence: select a witness on ``phi_seeds``, test it on fresh
        ``confirm_seeds``.

        MMBug reports s as soon as one of up to ORACLE_BUDGET harder states t has a lower
        frequency on the same 30 seeds — the maximum of many noisy estimates, so its error
        rate is unknown. Here the selection seeds only choose t (the lowest selection count
        in the first block of candidates that holds an MMBug hit); the claim P_φ(π, t) <
        P_φ(π, s) is then tested once, on seeds the choice never saw, with a one-sided exact
        paired test at level ``alpha``. One test per state needs no correction for the
        candidates. A significant result implies a bug: P_φ(π, s) > P_φ(π, t) ≥ P*_φ(t) ≥
        P*_φ(s) when the operation is a relaxation (Prop. 3 (i)); so among states that are no
        bug, at most a share ``alpha`` is reported (per state, not per campaign)."""
        n_sel = len(ev.phi_seeds)
        fails_s = ev.failures_over_seeds("s", ev.entry.state)
        if fails_s == 0:
            return OracleResult(False)
        stream = ev.unrelaxed
        chosen: tuple[int, int, Candidate] | None = None
        scanned = block_start = 0
        for start in range(0, len(stream), SELECTION_BLOCK):
            block_start = start
            items = [
                (k, c) for k, c in stream.chunk(start, SELECTION_BLOCK) if isinstance(c, Candidate)
            ]
            scanned = min(start + SELECTION_BLOCK, len(stream))
            requests = [(("unrelax", k), c.state, r) for k, c in items for r in ev.phi_seeds]
            runs = ev.runs(requests)
            block = []
            for j, (k, cand) in enumerate(items):
                fails_t = sum(ev.failed(r) for r in runs[j * n_sel : (j + 1) * n_sel])
                if fails_t < fails_s:
                    block.append((fails_t, k, cand))
            if block:
                chosen = min(block, key=lambda x: (x[0], x[1]))
                break
        if chosen is None:
            return OracleResult(False, candidates_tried=scanned)
        sel_fails_t, k, cand = chosen
        seeds = ev.confirm_seeds
        runs = ev.runs(
            [("s", ev.entry.state, r) for r in seeds]
            + [(("unrelax", k), cand.state, r) for r in seeds]
        )
        out_s = [ev.failed(r) for r in runs[: len(seeds)]]
        out_t = [ev.failed(r) for r in runs[len(seeds) :]]
        b = sum(fs and not ft for fs, ft in zip(out_s, out_t, strict=True))
        c = sum(ft and not fs for fs, ft in zip(out_s, out_t, strict=True))
        p_value = mcnemar_one_sided(b, c)
        alpha = ev.ctx.settings.alpha
        if not p_value <= alpha:
            return OracleResult(False, candidates_tried=scanned)
        n = len(seeds)
        finding = self.finding(
            ev.entry.state,
            None,
            {
                "test": SOUND_TEST,
                "hypothesis": "H0: P_φ(π, t) ≥ P_φ(π, s); H1: P_φ(π, t) < P_φ(π, s), "
                "t the witness (harder than s)",
                "alpha": alpha,
                "p_value": p_value,
                "b": b,
                "c": c,
                "n_discordant": b + c,
                "n": n,
                "selection_seeds": ev.phi_seeds,
                "selection_seeds_derivation": {
                    "fn": "derive_seeds", "master": ev.ctx.master_seed, "n": n_sel,
                    "key": ["phi", ev.entry.index],
                },
                "selection_failures": fails_s,
                "selection_witness_failures": sel_fails_t,
                "selection_block": [block_start, scanned],
                "confirm_seeds": seeds,
                "confirm_seeds_derivation": {
                    "fn": "confirmation_seeds", "master": ev.ctx.master_seed, "n": n,
                    "key": ["confirm", ev.entry.index], "excluding": "selection_seeds",
                },
                "failures": sum(out_s),
                "witness_failures": sum(out_t),
                "p_phi": sum(out_s) / n,
                "witness_p_phi": sum(out_t) / n,
                "candidate_index": k,
                "claim": f"the policy fails on the state more often than necessary, at "
                f"significance level {alpha:g} (per state); sound if the operation is a "
                "relaxation under every seed",
            },
            witness=cand,
        )
        return OracleResult(True, [finding], candidates_tried=scanned)

    def recheck(self, v: Verifier, rec: BugRecord, ev: Any, state: State,
                witness: State | None) -> None:
        assert isinstance(ev, SoundEvidence) and witness is not None
        v.check_sound(rec, ev, state, witness)


class MMSeedBug2Bug(Oracle):
    name = "mmseedbug2bug"
    paper_name = "MMSeedBug2Bug"
    kind = "bug"
    witness_role = "unrelaxed"
    seed_run = True
    evidence_model = SeedAndPhiEvidence
    outcome_fields = ("p_phi", "witness_p_phi")
    rank = 0
    subset_of = ("mmseedbugbasic", "mmbug")
    """A MMSeedBugBasic report whose witness also passes MMBug's test: in both."""

    def judge(self, ev: StateEvaluation) -> OracleResult:
        """MMSeedBug2Bug: a MMSeedBugBasic report whose witness t also has P_φ(t) < P_φ(s)."""
        basic = REGISTRY["mmseedbugbasic"].judge(ev)
        if not basic.flagged:
            return OracleResult(False, candidates_tried=basic.candidates_tried)
        seed_finding = basic.findings[0]
        witness = seed_finding.witness
        assert witness is not None
        k = seed_finding.evidence["candidate_index"]
        fails_s = ev.failures_over_seeds("s", ev.entry.state)
        fails_t = ev.failures_over_seeds(("unrelax", k), witness.state)
        if not fails_t < fails_s:
            return OracleResult(False, candidates_tried=basic.candidates_tried)
        n = len(ev.phi_seeds)
        evidence = dict(seed_finding.evidence)
        evidence.update(
            phi_seeds=ev.phi_seeds,
            failures=fails_s,
            witness_failures=fails_t,
            p_phi=fails_s / n,
            witness_p_phi=fails_t / n,
            confirmation="MMBug's check adds the claim that the policy fails on the state more "
            "often than necessary (Prop. 3 (i)), read from point estimates on phi_seeds with no "
            "stated confidence; the seed-bug part stays a proof. mmbugsound gives that claim "
            "a significance level",
        )
        finding = self.finding(
            ev.entry.state,
            ev.entry.seed,
            evidence,
            witness=witness,
        )
        return OracleResult(True, [finding], candidates_tried=basic.candidates_tried)

    def recheck(self, v: Verifier, rec: BugRecord, ev: Any, state: State,
                witness: State | None) -> None:
        assert isinstance(ev, PhiEvidence) and witness is not None
        v.check_phi(rec, ev, state, witness, show_runs=False)


WINNING_SEARCH_NODES = 1_000_000
"""Node budget of the search that records PerfectSeedBug's winning sequence (a node
budget, not a time one, so the record does not depend on the machine's speed)."""


class PerfectSeedBug(Oracle):
    name = "perfectseedbug"
    paper_name = "PerfectSeedBug"
    kind = "seed-bug"
    needs_exhaustive = True
    seed_run = True
    evidence_model = PerfectSeedEvidence
    rank = 7
    subset_of = ("failureseedbug",)
    """It reports failing runs only."""

    def judge(self, ev: StateEvaluation) -> OracleResult:
        """PerfectSeedBug: π fails under r although some action sequence succeeds under r.

        When the adapter can also return a winning sequence (``BoundedSearch``; the own
        Highway answers it exactly in milliseconds), the record keeps it, so that replay
        checks the claim by playing the sequence instead of trusting a search's verdict."""
        run = ev.pool_run()
        if not ev.failed(run) or not ev.solvable(ev.entry.seed):
            return OracleResult(False)
        evidence: dict[str, Any] = {"outcome": run.outcome.value, "actions": run.actions,
                                    "solvable": True}
        adapter = ev.ctx.adapter
        if isinstance(adapter, BoundedSearch):
            found = adapter.search_winning_actions(
                ev.entry.state, ev.entry.seed,
                SearchBudget(max_seconds=None, max_nodes=WINNING_SEARCH_NODES),
            )
            if found.found and found.actions is not None:
                evidence["winning_actions"] = [to_jsonable_action(a) for a in found.actions]
        finding = self.finding(ev.entry.state, ev.entry.seed, evidence)
        return OracleResult(True, [finding])

    def recheck(self, v: Verifier, rec: BugRecord, ev: Any, state: State,
                witness: State | None) -> None:
        assert isinstance(ev, PerfectSeedEvidence)
        v.check_perfect_seed(rec, ev, state)


class PerfectBug(Oracle):
    name = "perfectbug"
    paper_name = "PerfectBug"
    kind = "bug"
    needs_exhaustive = True
    evidence_model = PerfectEvidence
    outcome_fields = ("p_phi", "p_star_per_seed", "p_star_exact")
    rank = 6

    def judge(self, ev: StateEvaluation) -> OracleResult:
        """PerfectBug: P_φ(π, s) exceeds the per-seed optimum P*_φ(s) on the same seeds."""
        n = len(ev.phi_seeds)
        fails_s = ev.failures_over_seeds("s", ev.entry.state)
        if fails_s == 0:
            return OracleResult(False)
        unsolvable = sum(not ev.solvable(seed) for seed in ev.phi_seeds)
        if not fails_s > unsolvable:
            return OracleResult(False)
        evidence: dict[str, Any] = {
            "phi_seeds": ev.phi_seeds,
            "failures": fails_s,
            "unsolvable_seeds": unsolvable,
            "p_phi": fails_s / n,
            "p_star_per_seed": unsolvable / n,
        }
        adapter = ev.ctx.adapter
        if isinstance(adapter, ExhaustiveSearch):
            try:
                evidence["p_star_exact"] = adapter.min_failure_probability(ev.entry.state)
            except NotImplementedError:  # no exact value for this state (Highway-v1's budget)
                pass
        finding = self.finding(ev.entry.state, None, evidence)
        return OracleResult(True, [finding])

    def recheck(self, v: Verifier, rec: BugRecord, ev: Any, state: State,
                witness: State | None) -> None:
        assert isinstance(ev, PerfectEvidence)
        v.check_perfect(rec, ev, state)


@dataclass(frozen=True)
class Relation:
    """``sub ⊆ sup``: every pool state ``sub`` flags, ``sup`` flags too (when both run)."""

    sub: str
    sup: str

    def __str__(self) -> str:
        return f"{REGISTRY[self.sub].paper_name} ⊆ {REGISTRY[self.sup].paper_name}"


class OracleRegistry:
    """The oracles in their canonical order (records, tables and ``--oracle`` use it)."""

    def __init__(self, oracles: list[Oracle]) -> None:
        self._by_name = {o.name: o for o in oracles}
        if len(self._by_name) != len(oracles):
            raise ValueError("two oracles share a name")
        self._ranks = sorted(o.rank for o in oracles)
        for o in oracles:
            unknown = [n for n in o.subset_of if n not in self._by_name]
            if unknown:
                raise ValueError(f"{o.name} is declared a subset of unknown {unknown}")

    def __getitem__(self, name: str) -> Oracle:
        return self._by_name[name]

    def __contains__(self, name: object) -> bool:
        return name in self._by_name

    def __iter__(self) -> Iterator[Oracle]:
        return iter(self._by_name.values())

    def __len__(self) -> int:
        return len(self._by_name)

    def get(self, name: str) -> Oracle | None:
        return self._by_name.get(name)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._by_name)

    def relations(self) -> list[Relation]:
        """Every guaranteed ``sub ⊆ sup``: the declared ones and what follows from them
        (⊆ is transitive), in registry order."""
        out: list[Relation] = []
        for o in self:
            seen: list[str] = []
            todo = list(o.subset_of)
            while todo:
                sup = todo.pop(0)
                if sup in seen or sup == o.name:
                    continue
                seen.append(sup)
                todo.extend(self[sup].subset_of)
            out.extend(Relation(o.name, sup) for sup in sorted(seen, key=self.names.index))
        return out

    def rank(self, name: str) -> int:
        """A report's order of preference (unknown names, another version's, last)."""
        oracle = self.get(name)
        return oracle.rank if oracle is not None else len(self)


REGISTRY = OracleRegistry([
    FailureSeedBug(),
    RuleSeedBug(),
    MMSeedBugBasic(),
    MMSeedBugExt(),
    MMBug(),
    MMBugSound(),
    MMSeedBug2Bug(),
    PerfectSeedBug(),
    PerfectBug(),
])

ORACLE_NAMES: tuple[str, ...] = REGISTRY.names
PERFECT_ORACLES: tuple[str, ...] = tuple(o.name for o in REGISTRY if o.needs_exhaustive)
ORACLES: dict[str, Callable[[StateEvaluation], OracleResult]] = {
    o.name: o.judge for o in REGISTRY
}
"""Each oracle's ``judge`` by name (the executors' table)."""

__all__ = [
    "ORACLES",
    "ORACLE_NAMES",
    "PERFECT_ORACLES",
    "REGISTRY",
    "Candidate",
    "Finding",
    "Oracle",
    "OracleContext",
    "OracleRegistry",
    "OracleResult",
    "OracleSettings",
    "OracleUnavailable",
    "Rejection",
    "Relation",
    "StateEvaluation",
]
