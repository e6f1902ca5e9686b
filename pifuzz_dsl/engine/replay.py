"""Re-checking a bug record: that its claim is true, not only that its runs repeat.

A record says "under seed r the policy fails on s, and t — obtained from s by this
operation — is won". Re-running the two runs only shows determinism: a record whose
witness was replaced by an empty road would still "reproduce". ``verify_bug`` therefore
checks every link of the claim against what the record cannot forge on its own:

* **provenance** — the bug state is the pool state the record names (``pool.jsonl``), its
  seed is that state's seed, and that seed is the one the master seed derives;
* **the witness** — recomputed, not read: the oracle's candidate stream of the pool state
  is regenerated from the master seed (``generator(master, direction, pool_index)``,
  exactly as ``StateEvaluation`` draws it) and its candidate ``candidate_index`` must have
  the recorded operation, parameters, picks and state. The stream is a pure function of
  the spec's operators, the pool state and the master seed, so the records need no rng
  state of their own; a record without ``candidate_index`` cannot be recomputed and is
  reported as *not verifiable* rather than verified;
* **the order** — the witness lies on the required side of the spec's ``harder when``
  order (``pifuzz_dsl.compiler.order``), evaluated on the two concrete views;
* **the runs** — each run reproduces with the recorded actions and outcome;
* **the oracle's condition** — recomputed from fresh rollouts on seeds re-derived from
  the master seed: P_φ counts, MMBugSound's selection, discordant pairs and p-value,
  PerfectBug's per-seed optimum, PerfectSeedBug's winning action sequence.

Without a ``CampaignEvidence`` (a bare record) only the runs and counts are re-checked,
and the claims that need the campaign are listed in ``ReplayResult.unverified``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from pydantic import BaseModel, ValidationError

from pifuzz_dsl.engine.adapter import EnvAdapter, ExhaustiveSearch, Outcome, Run, State
from pifuzz_dsl.engine.candidates import Candidate, CandidateStream, Operator, reapply_chain
from pifuzz_dsl.engine.dedup import DEFAULT_TOLERANCE, bug_identity
from pifuzz_dsl.engine.oracles import REGISTRY, Oracle
from pifuzz_dsl.engine.records import (
    BugRecord,
    PerfectEvidence,
    PerfectSeedEvidence,
    PhiEvidence,
    RuleEvidence,
    RunEvidence,
    SoundEvidence,
    WitnessRecord,
    WitnessRunEvidence,
)
from pifuzz_dsl.engine.rollout import Rollouts, run_failed
from pifuzz_dsl.engine.seeds import derive_seed, derive_seeds, generator
from pifuzz_dsl.policies.base import PolicyCallError

Status = Literal["verified", "failed", "unverifiable"]

OLD_WITNESS = "witness not verifiable (old record)"

# What each oracle's records hold, read from the oracle objects (kept as tables for the
# modules that read records by oracle name: regress, reports).
EVIDENCE: dict[str, type[BaseModel]] = {o.name: o.evidence_model for o in REGISTRY}
SEED_BUG_ORACLES = tuple(o.name for o in REGISTRY if o.kind == "seed-bug")
BUG_ORACLES = tuple(o.name for o in REGISTRY if o.kind == "bug")
WITNESS_ORACLES = tuple(o.name for o in REGISTRY if o.witness_role is not None)

__all__ = [
    "BUG_ORACLES",
    "EVIDENCE",
    "SEED_BUG_ORACLES",
    "WITNESS_ORACLES",
    "BugRecord",
    "CampaignEvidence",
    "PerfectEvidence",
    "PerfectSeedEvidence",
    "PhiEvidence",
    "ReplayResult",
    "RuleEvidence",
    "RunEvidence",
    "SoundEvidence",
    "Verifier",
    "WitnessRecord",
    "WitnessRunEvidence",
    "verify_bug",
]


# -- what the campaign folder adds ----------------------------------------------------------
@dataclass
class CampaignEvidence:
    """What a record is checked against: the campaign's master seed, pool records,
    compiled operators and settings. Built once per replay session; it memoises the
    pool states, candidate streams and runs that several records share (the runs are
    pure functions of state and seed, so a memo changes no verdict)."""

    master_seed: int
    pool: dict[int, dict[str, Any]]
    relaxations: list[Operator]
    unrelaxations: list[Operator]
    helpers: dict[str, Callable[..., Any]]
    oracle_budget: int
    phi_seeds: int
    confirm_seeds: int
    alpha: float
    dedup_tolerance: float = DEFAULT_TOLERANCE
    harder: list[dict[str, Any]] | None = None
    """The IR's ``harder`` entries (None: no IR, e.g. a hand-written test domain)."""
    variables: dict[str, Any] | None = None
    compose: int = 1
    """The spec's ``compose``: the streams are drawn as the campaign drew them."""
    distinct: bool = False
    """``candidates distinct`` (or ``compose`` > 1)."""
    _states: dict[int, State] = field(default_factory=dict)
    _streams: dict[tuple[str, int], CandidateStream] = field(default_factory=dict)
    runs: dict[tuple[str, int], Run] = field(default_factory=dict)

    def pool_state(self, adapter: EnvAdapter, index: int) -> State:
        if index not in self._states:
            self._states[index] = adapter.state_from_json(self.pool[index]["state"])
        return self._states[index]

    def stream(self, adapter: EnvAdapter, direction: str, index: int) -> CandidateStream:
        """The candidate stream the oracles drew for pool state ``index`` (same key)."""
        key = (direction, index)
        if key not in self._streams:
            ops = self.unrelaxations if direction == "unrelax" else self.relaxations
            self._streams[key] = CandidateStream(
                adapter, list(ops), self.helpers, self.pool_state(adapter, index),
                generator(self.master_seed, direction, index), self.oracle_budget,
                compose=self.compose, distinct=self.distinct,
            )
        return self._streams[key]


@dataclass
class ReplayResult:
    reproduced: bool
    """Every check passed (runs, counts and, with a campaign, the claim's provenance)."""
    checks: list[tuple[str, bool]] = field(default_factory=list)
    runs: dict[str, Run] = field(default_factory=dict)
    """The runs a picture shows: ``bug`` (failing) and ``witness`` (succeeding)."""
    details: dict[str, str] = field(default_factory=dict)
    """Why a failed check failed (by check name)."""
    unverified: list[str] = field(default_factory=list)
    """Parts of the claim this record does not hold enough to recompute."""

    @property
    def status(self) -> Status:
        if not self.reproduced:
            return "failed"
        return "unverifiable" if self.unverified else "verified"

    @property
    def failed_checks(self) -> list[str]:
        return [name for name, ok in self.checks if not ok]


def _chain_problem(cand: Candidate, w: WitnessRecord) -> str:
    """What differs between a recomputed candidate's chain and the recorded one ("" if
    nothing; a one-operation candidate and a record without ``chain`` agree)."""
    made = [[s.operation, canonical(s.params), canonical(s.picked)] for s in cand.steps]
    told = [[s.operation, canonical(s.params), canonical(s.picked)] for s in w.steps()]
    if made == told:
        return ""
    return (f"chain {[m[0] for m in made]} ({len(made)} operations), recorded "
            f"{[t[0] for t in told]} ({len(told)})")


def canonical(data: Any) -> Any:
    """``data`` as JSON would give it back (tuples become lists, numpy scalars plain)."""
    return json.loads(json.dumps(data, sort_keys=True, default=_plain))


def _plain(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"{type(x).__name__} is not JSON")


def _key(state_json: Any) -> str:
    return json.dumps(state_json, sort_keys=True, separators=(",", ":"), default=_plain)


def _as_action(space: gym.Space, action: Any) -> Any:
    if isinstance(space, gym.spaces.Discrete):
        return int(action)
    return np.asarray(action, dtype=getattr(space, "dtype", None))


def play_actions(adapter: EnvAdapter, state: State, seed: int, actions: Sequence[Any]
                 ) -> tuple[Outcome | None, int]:
    """Run a fixed action sequence (no policy) from ``state`` under ``seed``: the outcome
    and the number of steps taken (it stops where the episode ends)."""
    adapter.set_state(state)
    adapter.set_seed(seed)
    for n, action in enumerate(actions[: adapter.max_steps], start=1):
        result = adapter.step(_as_action(adapter.action_space, action))
        if result.outcome is not None:
            return result.outcome, n
    return None, min(len(actions), adapter.max_steps)


def verify_bug(
    record: dict[str, Any],
    adapter: EnvAdapter,
    rollouts: Rollouts,
    truncation: str,
    campaign: CampaignEvidence | None = None,
) -> ReplayResult:
    """Check one record's claim; with ``campaign``, against the campaign folder too."""
    verifier = Verifier(record, adapter, rollouts, truncation, campaign)
    verifier.run()
    result = verifier.result
    result.reproduced = bool(result.checks) and all(ok for _, ok in result.checks)
    return result


class _Stop(Exception):
    """A check failed that later checks depend on (e.g. an unreadable state)."""


class Verifier:
    """Checks one record: the checks every record gets here, and building blocks
    (``check``, ``runs``, ``failures``, ``check_phi`` ...) for each oracle's own
    ``Oracle.recheck``."""

    def __init__(self, record: dict[str, Any], adapter: EnvAdapter, rollouts: Rollouts,
                 truncation: str, campaign: CampaignEvidence | None) -> None:
        self.raw = record
        self.adapter = adapter
        self.rollouts = rollouts
        self.truncation = truncation
        self.campaign = campaign
        self.result = ReplayResult(False)
        self._memo: dict[tuple[str, int], Run] = campaign.runs if campaign else {}

    # -- helpers ----------------------------------------------------------------------------
    def check(self, name: str, ok: bool, detail: str = "") -> bool:
        self.result.checks.append((name, bool(ok)))
        if not ok and detail:
            self.result.details[name] = detail
        return bool(ok)

    def require(self, name: str, ok: bool, detail: str = "") -> None:
        if not self.check(name, ok, detail):
            raise _Stop

    def failed(self, run: Run) -> bool:
        return run_failed(run, self.truncation)

    def runs(self, state: State, key: str, seeds: Sequence[int]) -> list[Run]:
        """Runs of ``state`` (canonical JSON ``key``) under ``seeds``, memoised."""
        self.prefetch([(state, key)], seeds)
        return [self._memo[(key, int(r))] for r in seeds]

    def prefetch(self, states: Sequence[tuple[State, str]], seeds: Sequence[int]) -> None:
        """Compute the missing runs of every (state, key) under ``seeds`` in one batch."""
        missing: dict[tuple[str, int], State] = {}
        for state, key in states:
            for r in seeds:
                if (key, int(r)) not in self._memo:
                    missing[(key, int(r))] = state
        if missing:
            keys = list(missing)
            computed = self.rollouts.run_many([missing[k] for k in keys], [k[1] for k in keys])
            self._memo.update(zip(keys, computed, strict=True))

    def failures(self, state: State, key: str, seeds: Sequence[int]) -> int:
        return sum(self.failed(r) for r in self.runs(state, key, seeds))

    def first_action(self, state: State) -> Any:
        self.adapter.set_state(state)
        return canonical(self.rollouts.act(self.adapter.observe()[None])[0].tolist())

    # -- the flow ---------------------------------------------------------------------------
    def run(self) -> None:
        try:
            self._run()
        except _Stop:
            pass
        except PolicyCallError:
            raise  # the policy's fault, not the record's: the CLI reports it
        except Exception as err:  # a forged value the simulator cannot run (a bad seed...)
            self.check("the record's runs can be carried out on this campaign's adapter",
                       False, f"{type(err).__name__}: {err}")

    def _run(self) -> None:
        try:
            rec = BugRecord.model_validate(self.raw)
        except ValidationError as err:
            self.require("the record is well-formed", False, _first_error(err))
        found = REGISTRY.get(rec.oracle)
        self.require("the oracle is known", found is not None, f"unknown oracle {rec.oracle!r}")
        assert found is not None
        oracle = found
        try:
            ev = oracle.evidence_model.model_validate(rec.evidence)
        except ValidationError as err:
            self.require(f"the record holds the evidence a {oracle.name} record needs", False,
                         _first_error(err))
        self._summary_fields(oracle, rec, ev)
        try:
            state = self.adapter.state_from_json(rec.state)
            witness = (self.adapter.state_from_json(rec.witness.state)
                       if rec.witness is not None else None)
        except Exception as err:  # whatever the adapter's parser raises on a forged state
            self.require("the record's states are states of this campaign's domain", False,
                         f"{type(err).__name__}: {err}")
        if oracle.witness_role is not None:
            self.require("the record has a witness", rec.witness is not None)
        self._provenance(oracle, rec)
        if oracle.seed_run:
            self._seed_runs(rec, ev, state, witness)
        if rec.witness is not None and oracle.witness_role is not None:
            self._witness(oracle, rec, ev, state, witness)
        oracle.recheck(self, rec, ev, state, witness)  # the oracle's own condition

    # -- parts of the claim -----------------------------------------------------------------
    def _summary_fields(self, oracle: Oracle, rec: BugRecord, ev: BaseModel) -> None:
        """``kind`` and ``outcomes`` are what reports read: they must say what the
        evidence says (a forged p-value in ``outcomes`` would mislead a table)."""
        kind = oracle.kind
        outcomes = oracle.outcomes(ev.model_dump())
        ok = rec.kind == kind and canonical(rec.outcomes) == canonical(outcomes)
        self.check("the record's kind and outcomes agree with its evidence", ok,
                   f"kind {rec.kind!r}, outcomes {rec.outcomes}; the evidence gives "
                   f"{kind!r}, {outcomes}")

    def _provenance(self, oracle: Oracle, rec: BugRecord) -> None:
        c = self.campaign
        if c is None:
            self.result.unverified.append("provenance not checked (no campaign folder)")
            return
        index = rec.pool_index
        self.require("the record names a pool state of pool.jsonl",
                     index is not None and index in c.pool,
                     f"pool_index {index!r}; pool.jsonl holds {len(c.pool)} states")
        assert index is not None
        pool = c.pool[index]
        pool_json = canonical(pool.get("state"))
        # MMSeedBugExt reports the relaxed state; its witness is the pool state itself.
        shown = rec.witness.state if oracle.reports_relaxed and rec.witness else rec.state
        what = "witness" if oracle.reports_relaxed else "bug state"
        self.check(f"the {what} is pool state {index}", canonical(shown) == pool_json)
        derived = derive_seed(c.master_seed, "pool-seed", index)
        self.check(f"pool state {index}'s seed derives from the master seed",
                   pool.get("seed") == derived,
                   f"pool.jsonl says {pool.get('seed')}, the master seed gives {derived}")
        if oracle.seed_run:
            self.check("the record's seed is the pool state's seed", rec.seed == derived,
                       f"the record says {rec.seed}, pool state {index} has {derived}")
        if rec.identity is not None:
            again = bug_identity(rec.oracle, rec.seed, rec.state, c.dedup_tolerance)
            self.check("the bug's identity is its (oracle, seed, state) hash",
                       rec.identity == again, f"recorded {rec.identity}, computed {again}")

    def _seed_runs(self, rec: BugRecord, ev: BaseModel, state: State,
                   witness: State | None) -> None:
        assert isinstance(ev, RunEvidence)
        seed = rec.seed
        self.require("the record has a seed", seed is not None)
        assert seed is not None
        run = self.runs(state, _key(rec.state), [seed])[0]
        self.result.runs["bug"] = run
        self.check("the policy fails on the bug state under its seed", self.failed(run))
        same = (canonical(run.actions) == canonical(ev.actions)
                and run.outcome.value == ev.outcome
                and (ev.steps is None or ev.steps == run.steps))
        self.check("the failing run reproduces with the recorded actions", same,
                   f"the run took {run.steps} steps ending {run.outcome.value}: {run.actions}")
        if witness is not None and isinstance(ev, WitnessRunEvidence):
            assert rec.witness is not None
            wrun = self.runs(witness, _key(rec.witness.state), [seed])[0]
            self.result.runs["witness"] = wrun
            self.check("the policy succeeds on the witness under the same seed",
                       not self.failed(wrun))
            same = (canonical(wrun.actions) == canonical(ev.witness_actions)
                    and wrun.outcome.value == ev.witness_outcome)
            self.check("the witness run reproduces with the recorded actions", same,
                       f"the run ended {wrun.outcome.value} after {wrun.steps} steps: "
                       f"{wrun.actions}")

    def _witness(self, oracle: Oracle, rec: BugRecord, ev: BaseModel, state: State,
                 witness: State | None) -> None:
        """Recompute the witness (or, for MMSeedBugExt, the relaxed bug state) from the
        pool state: candidate ``candidate_index`` of the stream the oracle drew."""
        w = rec.witness
        assert w is not None and witness is not None
        ext = oracle.reports_relaxed
        role, direction = oracle.witness_role, oracle.witness_direction
        assert direction is not None
        self.check("the witness has its oracle's role", (w.role, w.direction) ==
                   (role, direction), f"role {w.role!r}, direction {w.direction!r}")
        k = getattr(ev, "candidate_index", None)
        c = self.campaign
        if k is None:
            self.result.unverified.append(OLD_WITNESS)
        elif c is None:
            self.result.unverified.append("witness not recomputed (no campaign folder)")
        else:
            assert rec.pool_index is not None
            self._recompute(rec, w, k, c, direction, ext)
        if w.chain:
            self._chain(rec, w, direction, witness if ext else state, ext)
        self._order(rec, state, witness, direction)

    def _recompute(self, rec: BugRecord, w: WitnessRecord, k: int, c: CampaignEvidence,
                   direction: str, ext: bool) -> None:
        assert rec.pool_index is not None
        stream = c.stream(self.adapter, direction, rec.pool_index)
        name = ("the bug state is recomputed from the pool state by the recorded operation"
                if ext else
                "the witness is recomputed from the pool state by the recorded operation")
        if not self.check(f"the candidate index is within the oracle budget "
                          f"({c.oracle_budget})", 0 <= k < len(stream), f"candidate_index {k}"):
            return
        cand = stream.get(k)
        if not isinstance(cand, Candidate):
            self.check(name, False, f"candidate {k} of the {direction} stream was rejected "
                       f"({cand.kind}: {cand.reason})")
            return
        made = canonical(self.adapter.state_to_json(cand.state))
        claimed = canonical(rec.state if ext else w.state)
        problems = [
            f"operation {cand.operation!r}, recorded {w.operation!r}"
            if cand.operation != w.operation else "",
            f"params {canonical(cand.params)}, recorded {canonical(w.params)}"
            if canonical(cand.params) != canonical(w.params) else "",
            f"picked {canonical(cand.picked)}, recorded {canonical(w.picked)}"
            if canonical(cand.picked) != canonical(w.picked) else "",
            "the resulting state differs from the recorded one" if made != claimed else "",
            _chain_problem(cand, w),
        ]
        self.check(name, not any(problems), f"candidate {k} of the {direction} stream: "
                   + "; ".join(p for p in problems if p))

    def _chain(self, rec: BugRecord, w: WitnessRecord, direction: str, start: State,
               ext: bool) -> None:
        """Re-apply a composed witness's chain step by step from the pool state (each
        step's operation with its recorded parameters and picks, guards checked on the
        intermediate state) and compare the result with the recorded state. The stream
        recomputation above finds the chain by its index; this check needs no campaign."""
        ops = {op.name: op for op in (self.campaign.unrelaxations if direction == "unrelax"
                                      else self.campaign.relaxations)} \
            if self.campaign is not None else {}
        if not ops:
            return
        made = reapply_chain(self.adapter, ops, self.campaign.helpers, start,  # type: ignore[union-attr]
                             [(s.operation, s.params, s.picked) for s in w.steps()])
        name = (f"the recorded chain of {len(w.steps())} operations re-applies to the "
                f"{'bug state' if ext else 'witness'}")
        if isinstance(made, str):
            self.check(name, False, made)
            return
        claimed = rec.state if ext else w.state
        self.check(name, canonical(self.adapter.state_to_json(made)) == canonical(claimed),
                   "the re-applied chain gives another state")

    def _order(self, rec: BugRecord, state: State, witness: State, direction: str) -> None:
        c = self.campaign
        if c is None or not c.harder:
            return
        try:
            from pifuzz_dsl.compiler.order import OrderError, compare_views, direction_holds
        except ImportError:  # an older compiler: the proof of the operations stands alone
            return
        # before = the state the operation was applied to, after = its result
        before, after = (witness, state) if direction == "relax" else (state, witness)
        wanted = "easier" if direction == "relax" else "harder"
        name = (f"the {'bug state' if direction == 'relax' else 'witness'} is {wanted} than "
                f"the {'pool state' if direction == 'relax' else 'bug state'} by `harder when`")
        try:
            relation = compare_views(self.adapter.to_view(before), self.adapter.to_view(after),
                                     c.harder, c.variables)
        except OrderError as err:
            self.check(name, False, str(err))
            return
        self.check(name, direction_holds(direction, relation), f"it is {relation}")

    def check_phi(self, rec: BugRecord, ev: PhiEvidence, state: State, witness: State,
                  *, show_runs: bool) -> None:
        """P_φ counts of the bug state and the witness on the φ seeds, and that the
        harder witness fails less often (MMBug, MMSeedBug2Bug)."""
        assert rec.witness is not None
        n = len(ev.phi_seeds)
        self._derived_phi_seeds(rec, ev.phi_seeds)
        fails_s = self.failures(state, _key(rec.state), ev.phi_seeds)
        fails_t = self.failures(witness, _key(rec.witness.state), ev.phi_seeds)
        self.check("P_φ(bug state) counts reproduce", fails_s == ev.failures,
                   f"{fails_s} failures, recorded {ev.failures}")
        self.check("P_φ(witness) counts reproduce", fails_t == ev.witness_failures,
                   f"{fails_t} failures, recorded {ev.witness_failures}")
        self.check("the harder witness fails less often", fails_t < fails_s)
        self.check("the recorded estimates are the counts over the seeds",
                   n > 0 and ev.p_phi == ev.failures / n
                   and ev.witness_p_phi == ev.witness_failures / n)
        if show_runs:
            self.result.runs["bug"] = self.runs(state, _key(rec.state), ev.phi_seeds[:1])[0]
            self.result.runs["witness"] = self.runs(
                witness, _key(rec.witness.state), ev.phi_seeds[:1])[0]

    def _derived_phi_seeds(self, rec: BugRecord, seeds: list[int]) -> None:
        c = self.campaign
        if c is None or rec.pool_index is None:
            return
        again = derive_seeds(c.master_seed, c.phi_seeds, "phi", rec.pool_index)
        # Decisive, and running forged seeds would prove nothing: stop here if they differ.
        self.require("the φ seeds are the pool state's, derived from the master seed",
                     seeds == again, f"{len(seeds)} recorded seeds differ from the "
                     f"{c.phi_seeds} derived ones")

    def check_sound(self, rec: BugRecord, ev: SoundEvidence, state: State,
                    witness: State) -> None:
        """MMBugSound: the seeds are the derived ones, the witness is the one the
        selection seeds choose, and the confirmation counts, p-value and verdict
        recompute. Without a campaign the record's own derivation is used."""
        from pifuzz_dsl.engine.oracles import SELECTION_BLOCK, confirmation_seeds, mcnemar_one_sided

        assert rec.witness is not None
        sel, conf = ev.selection_seeds, ev.confirm_seeds
        c = self.campaign
        if c is not None and rec.pool_index is not None:
            self._derived_phi_seeds(rec, sel)
            again = confirmation_seeds(c.master_seed, rec.pool_index, c.confirm_seeds, sel)
            self.require("the confirmation seeds are the derived ones", again == conf,
                         f"{len(conf)} recorded, {c.confirm_seeds} derived; they differ")
            self.check("the test's level is the campaign's alpha", ev.alpha == c.alpha,
                       f"recorded {ev.alpha}, the campaign ran at {c.alpha}")
        else:
            deriv = ev.confirm_seeds_derivation or {}
            if "master" in deriv and "key" in deriv:
                again = confirmation_seeds(int(deriv["master"]), int(deriv["key"][1]),
                                           len(conf), sel)
                self.check("the confirmation seeds are the derived ones", again == conf)
        self.check("selection and confirmation seeds are disjoint", not set(sel) & set(conf))
        key_s, key_t = _key(rec.state), _key(rec.witness.state)
        sel_s = self.failures(state, key_s, sel)
        sel_t = self.failures(witness, key_t, sel)
        self.check("selection counts reproduce",
                   (sel_s, sel_t) == (ev.selection_failures, ev.selection_witness_failures),
                   f"{sel_s} and {sel_t} failures, recorded {ev.selection_failures} and "
                   f"{ev.selection_witness_failures}")
        k = ev.candidate_index
        if c is not None and k is not None and rec.pool_index is not None:
            self._selection(rec.pool_index, k, sel, sel_s, ev.selection_block, SELECTION_BLOCK)
        runs_s = self.runs(state, key_s, conf)
        runs_t = self.runs(witness, key_t, conf)
        out_s = [self.failed(r) for r in runs_s]
        out_t = [self.failed(r) for r in runs_t]
        b = sum(fs and not ft for fs, ft in zip(out_s, out_t, strict=True))
        cc = sum(ft and not fs for fs, ft in zip(out_s, out_t, strict=True))
        self.check("the discordant pairs reproduce", (b, cc) == (ev.b, ev.c),
                   f"b={b}, c={cc}; recorded b={ev.b}, c={ev.c}")
        n = len(conf)
        self.check("the confirmation counts reproduce",
                   (sum(out_s), sum(out_t), b + cc, n) ==
                   (ev.failures, ev.witness_failures, ev.n_discordant, ev.n)
                   and n > 0 and ev.p_phi == ev.failures / n
                   and ev.witness_p_phi == ev.witness_failures / n)
        p = mcnemar_one_sided(b, cc)
        self.check("the p-value reproduces", abs(p - ev.p_value) <= 1e-12,
                   f"p = {p:.6g}, recorded {ev.p_value:.6g}")
        self.check("the test rejects at the record's alpha", p <= ev.alpha)
        if conf:
            self.result.runs["bug"] = runs_s[0]
            self.result.runs["witness"] = runs_t[0]

    def _selection(self, index: int, k: int, sel: list[int], fails_s: int,
                   block: list[int], size: int) -> None:
        """The stated level needs the witness chosen on the selection seeds alone: the
        first block of ``size`` candidates holding one that fails less often than the
        state, and in it the fewest failures (ties: the first)."""
        c = self.campaign
        assert c is not None
        stream = c.stream(self.adapter, "unrelax", index)
        name = "the witness is the one the selection seeds choose"
        for start in range(0, len(stream), size):
            block_items = [(j, cand.state, _key(self.adapter.state_to_json(cand.state)))
                           for j, cand in stream.chunk(start, size)
                           if isinstance(cand, Candidate)]
            self.prefetch([(s, key) for _, s, key in block_items], sel)
            hits = []
            for j, cand_state, key in block_items:
                fails = self.failures(cand_state, key, sel)
                if fails < fails_s:
                    hits.append((fails, j))
            if hits:
                chosen = min(hits)[1]
                scanned = min(start + size, len(stream))
                self.check(name, chosen == k and list(block) == [start, scanned],
                           f"the selection chooses candidate {chosen} in block "
                           f"[{start}, {scanned}]; recorded {k} in {block}")
                return
        self.check(name, False, "no candidate fails less often on the selection seeds")

    def check_perfect_seed(self, rec: BugRecord, ev: PerfectSeedEvidence,
                           state: State) -> None:
        """PerfectSeedBug: the recorded winning actions win, or the seed is solvable."""
        seed = rec.seed
        assert seed is not None
        if ev.winning_actions is not None:
            outcome, steps = play_actions(self.adapter, state, seed, ev.winning_actions)
            self.check("the recorded winning actions succeed from the bug state under its seed",
                       outcome is Outcome.SUCCESS and steps == len(ev.winning_actions),
                       f"they end {outcome.value if outcome else 'unfinished'} after {steps} "
                       f"of {len(ev.winning_actions)} steps")
            return
        if not isinstance(self.adapter, ExhaustiveSearch):
            self.check("the adapter can search exhaustively", False)
            return
        self.check("some action sequence succeeds under the seed",
                   self.adapter.solvable(state, seed))

    def check_perfect(self, rec: BugRecord, ev: PerfectEvidence, state: State) -> None:
        """PerfectBug: the P_φ counts and the per-seed optimum (and the exact P*_φ)."""
        if not isinstance(self.adapter, ExhaustiveSearch):
            self.check("the adapter can search exhaustively", False)
            return
        self._derived_phi_seeds(rec, ev.phi_seeds)
        n = len(ev.phi_seeds)
        fails_s = self.failures(state, _key(rec.state), ev.phi_seeds)
        unsolvable = sum(not self.adapter.solvable(state, r) for r in ev.phi_seeds)
        self.check("P_φ(bug state) counts reproduce", fails_s == ev.failures,
                   f"{fails_s} failures, recorded {ev.failures}")
        self.check("the per-seed optimum reproduces", unsolvable == ev.unsolvable_seeds,
                   f"{unsolvable} unsolvable seeds, recorded {ev.unsolvable_seeds}")
        self.check("the policy fails more often than the optimum", fails_s > unsolvable)
        self.check("the recorded estimates are the counts over the seeds",
                   n > 0 and ev.p_phi == ev.failures / n
                   and ev.p_star_per_seed == ev.unsolvable_seeds / n)
        if ev.p_star_exact is not None:
            exact = float(self.adapter.min_failure_probability(state))
            self.check("the exact P*_φ reproduces",
                       math.isclose(exact, ev.p_star_exact, rel_tol=1e-9, abs_tol=1e-12),
                       f"P*_φ = {exact:.6g}, recorded {ev.p_star_exact:.6g}")
        if ev.phi_seeds:
            self.result.runs["bug"] = self.runs(state, _key(rec.state), ev.phi_seeds[:1])[0]


def _first_error(err: ValidationError) -> str:
    first = err.errors()[0]
    where = ".".join(str(p) for p in first["loc"]) or "record"
    return f"{where}: {first['msg']}"
