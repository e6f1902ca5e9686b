"""Checks before a campaign is resumed: the folder must hold a campaign, no other process
may be writing it, the spec and the policy must be the very ones it was started with, and
``campaign.json`` must agree with the records it is to continue.

A resumed campaign only continues the records faithfully if every input of the
deterministic fuzzer (spec, policy, master seed, oracles, batching) is unchanged, so
each is compared with what ``campaign.json`` recorded — and what it recorded with what
the pool and bug records show — and any difference is refused with a message naming the
field, before the folder is touched. The limits (``--pool-size``, ``--time-limit``) are
remembered from the campaign's start unless given anew.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np

from pifuzz_dsl.engine import records
from pifuzz_dsl.engine.diversity import DIVERSITY_RULES, AdaptiveThreshold, NearestNeighbourIndex
from pifuzz_dsl.engine.loading import LoadedSpec, LoadError, load_spec_or_ir
from pifuzz_dsl.engine.seeds import derive_seed
from pifuzz_dsl.engine.store import (
    BUGS_FILE,
    CAMPAIGN_FILE,
    IR_FILE,
    POOL_FILE,
    CampaignLock,
    StoreError,
    scan_jsonl,
    write_json_atomic,
)


@dataclass
class ResumePlan:
    meta: dict[str, Any]
    loaded: LoadedSpec
    spec_source: str


def read_campaign_meta(root: Path) -> dict[str, Any]:
    """``campaign.json`` of the campaign to resume, as read (``records.read_campaign_meta``
    checks every field; spec, policy, master seed and oracles are required there)."""
    path = root / CAMPAIGN_FILE
    if not root.is_dir():
        raise LoadError(f"{root}: no such campaign folder; nothing to resume")
    if not path.exists():
        raise LoadError(f"{root} holds no campaign (no {CAMPAIGN_FILE}); nothing to resume")
    try:
        meta = records.read_campaign_meta(root)  # a regular file, its fields checked
    except StoreError as err:
        raise LoadError(str(err)) from None
    if "options" not in meta.model_fields_set:
        raise LoadError(f"{path}: options: Field required (got none); not a campaign record "
                        "pifuzz fuzz wrote, cannot resume")
    return meta.as_dict()


def plan_resume(
    root: Path, spec: Path | None, allowed_prefixes: tuple[str, ...] | None
) -> ResumePlan:
    """The campaign's record and its spec: ``spec`` if given (it must compile to the
    recorded IR hash), else the IR copy kept in the folder."""
    meta = read_campaign_meta(root)
    recorded = meta["spec"].get("ir_hash")
    if not isinstance(recorded, str):
        raise LoadError(f"{root / CAMPAIGN_FILE}: records no spec.ir_hash, so the spec "
                        "cannot be checked against the campaign's; cannot resume")
    loaded = load_spec_or_ir(spec if spec is not None else root / IR_FILE, allowed_prefixes)
    if loaded.compiled.ir_hash != recorded:
        raise LoadError(
            f"{spec if spec is not None else root / IR_FILE}: IR hash {loaded.compiled.ir_hash} "
            f"differs from the campaign's {recorded}; a resumed campaign must use the same "
            "spec (start a new campaign for a changed spec)"
        )
    source = str(spec) if spec is not None else str(meta["spec"].get("source"))
    return ResumePlan(meta, loaded, source)


def check_resume_inputs(
    meta: dict[str, Any],
    policy: Any,
    seed: int | None,
    oracles: list[str] | None,
    plain: bool | None,
) -> None:
    """Refuse a resume whose policy, seed, oracles or batching differ from the record's."""
    recorded_sha = meta["policy"].get("sha256")
    if recorded_sha is not None and getattr(policy, "sha256", None) != recorded_sha:
        raise LoadError(
            f"policy {policy.source}: sha256 {policy.sha256} differs from the campaign's "
            f"{recorded_sha} ({meta['policy'].get('source')}); resume with the same policy"
        )
    if seed is not None and seed != meta["master_seed"]:
        raise LoadError(f"--seed {seed} differs from the campaign's seed {meta['master_seed']}")
    if oracles is not None and list(oracles) != list(meta["oracles"]):
        raise LoadError(
            f"--oracle {','.join(oracles)} differs from the campaign's oracles "
            f"({','.join(meta['oracles'])})"
        )
    batched = bool(meta["options"].get("batched", True))
    if plain is not None and plain == batched:
        raise LoadError("--plain differs from the campaign's setting; resume without it")


# -- the folder's own consistency, before anything is appended ----------------------------
def lock_for_resume(root: Path) -> CampaignLock:
    """The campaign folder's lock, taken before anything of it is read: a second
    ``--resume`` (or a ``fuzz`` still writing) is refused with the holder's pid."""
    if not root.is_dir():
        raise LoadError(f"{root}: no such campaign folder; nothing to resume")
    if not (root / CAMPAIGN_FILE).exists():
        raise LoadError(f"{root} holds no campaign (no {CAMPAIGN_FILE}); nothing to resume")
    return CampaignLock.acquire(root)


def _disagree(root: Path, field: str, recorded: Any, what: str) -> LoadError:
    return LoadError(
        f"{root / CAMPAIGN_FILE}: {field} ({recorded}) disagrees with {what}; the folder was "
        "edited or mixes two campaigns, so it is not resumed (start a new campaign)"
    )


def check_records(root: Path, meta: dict[str, Any], compiled: Any) -> None:
    """``campaign.json``'s master seed, oracles and settings against what the records
    show (read only; a disagreement is a ``LoadError`` naming the field).

    A resumed campaign continues the records with the recorded inputs; if those were
    edited, the new records would silently belong to another campaign than the old ones.
    What the records pin down: every pool state's seed is derived from the master seed;
    every pool state was judged by exactly the recorded oracles, and every bug names one
    of them; walks are at most ``walk_length`` long and pool states lie farther apart than
    ``div_thresh``; φ and confirmation seeds number ``phi_seeds`` and ``confirm_seeds``,
    candidates lie within ``oracle_budget``, and MMBugSound tested at the recorded alpha.
    ``settings`` must also equal the IR copy's (whose hash ``plan_resume`` checked)."""
    settings = compiled.settings.model_dump()
    recorded = meta.get("settings")
    if isinstance(recorded, dict):
        # Only settings both know: a newer pifuzz may have settings an older record lacks.
        for key in sorted(set(recorded) & set(settings)):
            if recorded[key] != settings[key]:
                raise _disagree(root, f"settings.{key}", recorded[key],
                                f"the campaign's IR copy ({IR_FILE}: {settings[key]!r})")
    try:
        typed = records.parse_campaign_meta(meta, root / CAMPAIGN_FILE)
    except StoreError as err:
        raise LoadError(str(err)) from None
    master, oracles = typed.master_seed, typed.oracles
    pool = scan_jsonl(root / POOL_FILE).records
    vectors: list[np.ndarray] = []
    walk_length = settings.get("walk_length")
    for record in pool:
        index = record.get("index")
        if not isinstance(index, int) or isinstance(index, bool) or index < 0:
            raise LoadError(f"{root / POOL_FILE}: a pool record has index {index!r}")
        seed = record.get("seed")
        if seed != derive_seed(master, "pool-seed", index):
            raise _disagree(root, "master_seed", master,
                            f"{POOL_FILE}: pool state {index} has seed {seed}, which this "
                            "master seed does not give")
        judged = set((record.get("verdicts") or {}).keys())
        if judged != set(oracles):
            also, never = sorted(judged - set(oracles)), sorted(set(oracles) - judged)
            how = "; ".join(part for part in (
                f"also by {', '.join(also)}" if also else "",
                f"not by {', '.join(never)}" if never else "") if part)
            raise _disagree(root, "oracles", ",".join(oracles),
                            f"{POOL_FILE}: pool state {index} was judged {how}")
        walk = record.get("walk_actions") or []
        if isinstance(walk_length, int) and len(walk) > walk_length:
            raise _disagree(root, "settings.walk_length", walk_length,
                            f"{POOL_FILE}: pool state {index} was reached by a walk of "
                            f"{len(walk)} steps")
        try:
            vectors.append(np.asarray(record.get("vector"), dtype=np.float64).ravel())
        except (TypeError, ValueError):
            raise LoadError(f"{root / POOL_FILE}: pool state {index} has no vector") from None
    _check_diversity(root, vectors, [record.get("trial") for record in pool],
                     settings.get("div_thresh"), diversity_rule(meta))
    alpha = typed.options.alpha
    alpha = settings.get("alpha", 0.05) if alpha is None else alpha
    for bug in scan_jsonl(root / BUGS_FILE).records:
        _check_bug(root, bug, oracles, settings, alpha)


def diversity_rule(meta: dict[str, Any]) -> str:
    """The campaign's diversity rule: ``fixed`` for folders recorded before the rule."""
    recorded = meta.get("options") if isinstance(meta.get("options"), dict) else {}
    rule = recorded.get("diversity", "fixed")
    return rule if rule in DIVERSITY_RULES else "fixed"


def _check_diversity(root: Path, vectors: list[np.ndarray], trials: list[Any],
                     div_thresh: Any, rule: str) -> None:
    """Every pool state lies farther than the threshold its trial was judged at from the
    states before it (the rule's thresholds follow from the trial numbers alone). An index
    query per state, so a 10⁵-state pool is checked in seconds, not hours."""
    if not isinstance(div_thresh, (int, float)) or len(vectors) < 2:
        return
    if len({v.size for v in vectors}) != 1:
        raise LoadError(f"{root / POOL_FILE}: pool vectors differ in length")
    if rule == "fixed":
        thresholds = [float(div_thresh)] * len(vectors)
    else:
        if not all(isinstance(t, int) and not isinstance(t, bool) for t in trials) or any(
                b <= a for a, b in pairwise(trials)):
            raise LoadError(f"{root / POOL_FILE}: pool trial numbers are not increasing")
        thresholds = AdaptiveThreshold(float(div_thresh), rule).thresholds_of(trials)
    index = NearestNeighbourIndex(vectors[0].size)
    index.add(vectors[0])
    for i in range(1, len(vectors)):
        # the fuzzer keeps a state only beyond the threshold (a hair of float slack)
        limit = thresholds[i] - 1e-9
        if limit >= 0 and index.within(vectors[i], limit):
            nearest = index.min_distance(vectors[i])
            raise _disagree(root, "settings.div_thresh", div_thresh,
                            f"{POOL_FILE}: pool state {i} lies {nearest:.4g} from an earlier "
                            f"one (its trial's threshold: {thresholds[i]:.4g})")
        index.add(vectors[i])


def _check_bug(root: Path, bug: dict[str, Any], oracles: list[str], settings: dict[str, Any],
               alpha: Any) -> None:
    name = bug.get("oracle")
    where = f"{BUGS_FILE}: bug {bug.get('id')!r}"
    if name not in oracles:
        raise _disagree(root, "oracles", ",".join(oracles), f"{where} is a {name!r} bug")
    ev = bug.get("evidence") if isinstance(bug.get("evidence"), dict) else {}
    seeds = ev.get("phi_seeds", ev.get("selection_seeds"))
    if isinstance(seeds, list) and len(seeds) != settings.get("phi_seeds"):
        raise _disagree(root, "settings.phi_seeds", settings.get("phi_seeds"),
                        f"{where} estimates P_φ on {len(seeds)} seeds")
    k = ev.get("candidate_index")
    budget = settings.get("oracle_budget")
    if isinstance(k, int) and isinstance(budget, int) and not 0 <= k < budget:
        raise _disagree(root, "settings.oracle_budget", budget,
                        f"{where} names candidate {k}")
    if name == "mmbugsound":
        confirm = ev.get("confirm_seeds")
        if isinstance(confirm, list) and len(confirm) != settings.get("confirm_seeds", 100):
            raise _disagree(root, "settings.confirm_seeds", settings.get("confirm_seeds", 100),
                            f"{where} was confirmed on {len(confirm)} seeds")
        if ev.get("alpha") != alpha:
            raise _disagree(root, "options.alpha", alpha,
                            f"{where} was tested at alpha {ev.get('alpha')}")


def campaign_elapsed(records: dict[str, Any]) -> float:
    """Campaign time before this session: the latest stamp of the kept records (what
    ``Campaign.restore`` continues from)."""
    pool = [*records.get("pool", []), *records.get("rejudge", [])]
    last = pool[-1:] + records.get("bugs", [])[-1:] + records.get("errors", [])[-1:]
    stamps = [r.get("elapsed_s") for r in last]
    return max([0.0, *(float(s) for s in stamps if isinstance(s, (int, float)))])


def remember_limits(root: Path, meta: dict[str, Any], options: Any, records: dict[str, Any],
                    pool_size: int | None, time_limit: float | None) -> list[str]:
    """Limits of a resumed campaign: ``--pool-size`` and ``--time-limit`` as given now,
    else the ones the campaign was started (or last resumed) with; ``record_duplicates``
    always the campaign's. ``campaign.json``'s
    ``options.time_limit`` is the campaign's total time: a remembered one continues
    until the campaign as a whole has run that long, and a new ``--time-limit T`` (this
    session's, as ``--help`` says) is recorded as the time so far plus T. Sets
    ``options.pool_size`` / ``options.total_time_limit``, rewrites ``campaign.json`` when
    a limit changed, and returns what to tell the user."""
    recorded = meta.get("options") if isinstance(meta.get("options"), dict) else {}
    elapsed = campaign_elapsed(records)
    found = len(records.get("pool", [])) + len(records.get("rejudge", []))
    notes: list[str] = []
    old_pool, old_time = recorded.get("pool_size"), recorded.get("time_limit")
    if pool_size is None and isinstance(old_pool, int) and not isinstance(old_pool, bool):
        options.pool_size = old_pool
        notes.append(f"--pool-size {old_pool}, remembered from the campaign "
                     "(give --pool-size to change it)")
    if options.pool_size is not None and found >= options.pool_size:
        notes.append(f"the pool already holds {found} states (--pool-size "
                     f"{options.pool_size}); give a larger --pool-size to grow it")
    total: float | None
    if time_limit is None:
        total = float(old_time) if isinstance(old_time, (int, float)) else None
        if total is not None:
            options.total_time_limit = total
            left = max(0.0, total - elapsed)
            notes.append(f"--time-limit {total:g} s for the whole campaign, remembered from "
                         f"it: {left:.0f} s left (give --time-limit to run longer)")
    else:
        total = round(elapsed + float(time_limit), 3)
    # Records are written one way through a campaign: a folder that kept duplicates (all
    # version 1 folders did) keeps them, one that counted them goes on counting.
    # (``fuzz --help`` says so; no note: the user asked for nothing else).
    record_duplicates = recorded.get("record_duplicates", True)
    if isinstance(record_duplicates, bool):
        options.record_duplicates = record_duplicates
    # The pool grows on under the rule it was grown with (absent: before the adaptive rule).
    options.diversity = diversity_rule(meta)
    updated = dict(recorded, pool_size=options.pool_size, time_limit=total)
    if updated != recorded:
        write_json_atomic(root / CAMPAIGN_FILE, {**meta, "options": updated})
    return notes
