"""Replaying bug records of a campaign: pick one, verify its claim, say which runs to draw.

``pifuzz replay`` is a thin layer over this module. The verification itself is the
engine's ``verify_bug``; what this module adds is choosing the record (by line or by id,
with a usage error that says what exists), checking that the policy file is the one the
campaign recorded *before* it is loaded, building the campaign's evidence (master seed,
pool records, operators, settings) that every record is checked against, and naming the
state and seed of each run ``verify_bug`` returned, so the picture can re-enact them.

It only reads the campaign folder: a replay beside a running campaign takes no lock and
changes nothing (a torn last line of a file being appended is skipped like any other).
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pifuzz_dsl.engine.adapter import Run
from pifuzz_dsl.engine.dedup import DEFAULT_TOLERANCE, DuplicateFilter
from pifuzz_dsl.engine.loading import OpenedCampaign
from pifuzz_dsl.engine.replay import CampaignEvidence, ReplayResult, Status, verify_bug
from pifuzz_dsl.engine.rollout import Rollouts, run_failed
from pifuzz_dsl.engine.store import (
    BUGS_FILE,
    CAMPAIGN_FILE,
    IR_FILE,
    POOL_FILE,
    SUMMARY_FILE,
    JsonlScan,
    StoreError,
    read_json_file,
    read_jsonl,
)
from pifuzz_dsl.reports.replay_render import RunToRender


class ReplayUsageError(Exception):
    """The user named a record that does not exist or cannot be replayed (exit 2)."""


@dataclass
class BugReplay:
    line: int
    record: dict[str, Any]
    result: ReplayResult
    rows: list[RunToRender] = field(default_factory=list)

    @property
    def reproduced(self) -> bool:
        return self.result.reproduced

    @property
    def status(self) -> Status:
        return self.result.status


def bugs_file(path: str | Path) -> Path:
    """``DIR/bugs.jsonl`` as given, or ``DIR`` itself (its bugs.jsonl is meant)."""
    p = Path(path)
    if p.is_dir():
        p = p / BUGS_FILE
    if not p.exists():
        raise ReplayUsageError(f"{p}: no such file")
    return p


def read_bug_records(path: Path) -> list[dict[str, Any]]:
    try:
        return read_jsonl(path)
    except StoreError as err:
        raise ReplayUsageError(str(err)) from None
    except (OSError, UnicodeDecodeError) as err:
        raise ReplayUsageError(f"{path}: unreadable ({err})") from None


def select_record(
    records: list[dict[str, Any]], path: Path, index: int | None, bug_id: str | None
) -> tuple[int, dict[str, Any]]:
    """The record at line ``index`` (0-based) or with ``id == bug_id``; both given must agree."""
    if index is None and bug_id is None:
        raise ReplayUsageError("name the bug to replay with --index I or --id B000123")
    if not records:
        raise ReplayUsageError(f"{path}: holds no bug records")
    if index is not None:
        if not 0 <= index < len(records):
            raise ReplayUsageError(
                f"{path}: --index {index} is out of range (0..{len(records) - 1})"
            )
        record = records[index]
        if bug_id is not None and record.get("id") != bug_id:
            raise ReplayUsageError(
                f"{path}:{index + 1}: record {index} is {record.get('id')!r}, not {bug_id!r}"
            )
        line = index
    else:
        found = [n for n, r in enumerate(records) if r.get("id") == bug_id]
        if not found:
            raise ReplayUsageError(f"{path}: no bug with id {bug_id!r}")
        line = found[0]
        record = records[line]
    missing = [k for k in ("oracle", "state") if k not in record]
    if missing:
        raise ReplayUsageError(
            f"{path}:{line + 1}: not a bug record (missing {', '.join(repr(k) for k in missing)})"
        )
    return line, record


def _contrasting_seed(
    record: dict[str, Any], opened: OpenedCampaign, rollouts: Rollouts, truncation: str
) -> tuple[int, Run, Run] | None:
    """For a P_φ-bug with a witness (no single seed in the record): the first of its φ
    seeds under which the bug state fails and the witness succeeds, so the picture shows
    a contrast rather than two runs that happen to end alike."""
    witness = record.get("witness")
    seeds = (record.get("evidence") or {}).get("phi_seeds") or []
    if record.get("seed") is not None or not isinstance(witness, dict) or not seeds:
        return None
    adapter = opened.adapter
    state = adapter.state_from_json(record["state"])
    other = adapter.state_from_json(witness["state"])
    bug_runs = rollouts.run_many([state] * len(seeds), seeds)
    witness_runs = rollouts.run_many([other] * len(seeds), seeds)
    for seed, b, w in zip(seeds, bug_runs, witness_runs, strict=True):
        if run_failed(b, truncation) and not run_failed(w, truncation):
            return int(seed), b, w
    return None


def _rows(
    record: dict[str, Any],
    opened: OpenedCampaign,
    result: ReplayResult,
    contrast: tuple[int, Run, Run] | None,
) -> list[RunToRender]:
    """The state and seed behind each run to draw (``verify_bug``'s choices, or the
    contrasting φ seed when there is one)."""
    adapter = opened.adapter
    runs = dict(result.runs)
    seed = record.get("seed")
    if contrast is not None:
        seed, runs["bug"], runs["witness"] = contrast
    elif seed is None:
        seeds = (record.get("evidence") or {}).get("phi_seeds") or []
        seed = seeds[0] if seeds else None
    rows = []
    if "bug" in runs and seed is not None:
        state = adapter.state_from_json(record["state"])
        rows.append(RunToRender("bug", state, int(seed), runs["bug"]))
    witness = record.get("witness")
    if "witness" in runs and seed is not None and isinstance(witness, dict):
        state = adapter.state_from_json(witness["state"])
        rows.append(RunToRender("witness", state, int(seed), runs["witness"]))
    return rows


def campaign_evidence(opened: OpenedCampaign) -> CampaignEvidence:
    """What every record of ``opened`` is checked against: the master seed, the pool
    records (``pool.jsonl``), the compiled operators and the settings the oracles ran
    with. Raises ``ReplayUsageError`` when the folder cannot give them."""
    meta = opened.meta if isinstance(opened.meta, dict) else {}
    compiled, adapter = opened.compiled, opened.adapter
    settings = compiled.settings
    options = meta.get("options") if isinstance(meta.get("options"), dict) else {}
    master = meta.get("master_seed")
    if isinstance(master, bool) or not isinstance(master, int) or master < 0:
        raise ReplayUsageError(f"{opened.root / CAMPAIGN_FILE}: master_seed {master!r} is "
                               "not a non-negative integer")
    recorded_ir = (meta.get("spec") or {}).get("ir_hash") if isinstance(meta.get("spec"),
                                                                         dict) else None
    actual_ir = getattr(compiled, "ir_hash", None)
    if actual_ir is not None and not isinstance(recorded_ir, str):
        raise ReplayUsageError(
            f"{opened.root / CAMPAIGN_FILE}: records no spec.ir_hash, so the IR copy "
            f"({IR_FILE}) cannot be checked against it; the folder was edited or is not "
            "a campaign"
        )
    if recorded_ir is not None and actual_ir is not None and recorded_ir != actual_ir:
        raise ReplayUsageError(
            f"{opened.root}: the IR copy's hash {actual_ir} differs from campaign.json's "
            f"spec.ir_hash {recorded_ir}; the folder was edited"
        )
    try:
        pool_records = read_jsonl(opened.root / POOL_FILE)
    except StoreError as err:
        raise ReplayUsageError(str(err)) from None
    except (OSError, UnicodeDecodeError) as err:
        raise ReplayUsageError(f"{opened.root / POOL_FILE}: unreadable ({err})") from None
    pool: dict[int, dict[str, Any]] = {}
    for position, record in enumerate(pool_records):
        index = record.get("index", position) if isinstance(record, dict) else position
        if isinstance(index, int) and not isinstance(index, bool):
            pool.setdefault(index, record)
    alpha = options.get("alpha")
    if alpha is None:
        alpha = getattr(settings, "alpha", 0.05)
    ir = getattr(compiled, "ir", None)
    return CampaignEvidence(
        master_seed=master,
        pool=pool,
        relaxations=list(compiled.relaxations),
        unrelaxations=list(compiled.unrelaxations),
        helpers=adapter.helpers(),
        oracle_budget=int(settings.oracle_budget),
        phi_seeds=int(settings.phi_seeds),
        confirm_seeds=int(getattr(settings, "confirm_seeds", 100)),
        alpha=float(alpha),
        dedup_tolerance=float(options.get("dedup_tolerance") or DEFAULT_TOLERANCE),
        harder=ir.get("harder") if isinstance(ir, dict) else None,
        variables=ir.get("variables") if isinstance(ir, dict) else None,
        compose=int(getattr(settings, "compose", 1)),
        distinct=bool(getattr(settings, "distinct_candidates", False)),
    )


def replay_bug(
    opened: OpenedCampaign,
    record: dict[str, Any],
    line: int = 0,
    *,
    for_picture: bool = False,
    evidence: CampaignEvidence | None = None,
) -> BugReplay:
    """Verify the record under the campaign's settings (``for_picture``: also look for
    the runs that show it best, which costs extra rollouts). ``evidence`` is the
    campaign's (``campaign_evidence``), built here when not given; pass one built once
    to replay many records. A forged or malformed record is a failed check, not an error;
    ``ReplayUsageError`` is raised only when the campaign itself cannot be used."""
    settings = opened.compiled.settings
    adapter = opened.adapter
    if getattr(settings, "max_steps", None):
        adapter.max_steps = int(settings.max_steps)
    options = opened.meta.get("options") if isinstance(opened.meta, dict) else None
    batched = bool((options or {}).get("batched", True))
    rollouts = Rollouts(adapter, opened.policy.act, batched=batched)
    if evidence is None:
        evidence = campaign_evidence(opened)
    result = verify_bug(record, adapter, rollouts, settings.truncation, evidence)
    rows: list[RunToRender] = []
    try:
        contrast = (
            _contrasting_seed(record, opened, rollouts, settings.truncation)
            if for_picture and result.reproduced
            else None
        )
        rows = _rows(record, opened, result, contrast)
    except (KeyError, TypeError, ValueError, IndexError, AttributeError):
        rows = []  # nothing to draw from a record that does not parse
    return BugReplay(line, record, result, rows)


@dataclass
class OracleTally:
    verified: int = 0
    failed: int = 0
    unverifiable: int = 0

    @property
    def records(self) -> int:
        return self.verified + self.failed + self.unverifiable


def tally(replays: list[BugReplay]) -> dict[str, OracleTally]:
    """Verified / failed / not verifiable per oracle (the oracles' canonical order, then
    any unknown name a record gives)."""
    from pifuzz_dsl.engine.oracles import ORACLE_NAMES

    out: dict[str, OracleTally] = {}
    for rep in replays:
        name = str(rep.record.get("oracle", "?"))
        counts = out.setdefault(name, OracleTally())
        setattr(counts, rep.status, getattr(counts, rep.status) + 1)
    rank = {name: n for n, name in enumerate(ORACLE_NAMES)}
    return dict(sorted(out.items(), key=lambda kv: (rank.get(kv[0], len(rank)), kv[0])))


# -- the policy's hash, before it is loaded ---------------------------------------------------
_FILE_FORM = re.compile(r"^(?P<file>.+\.py):[A-Za-z_][\w.]*$")
_MODULE_FORM = re.compile(r"^(?P<module>[A-Za-z_]\w*(\.[A-Za-z_]\w*)*):[A-Za-z_][\w.]*$")


def policy_file(source: str, resolved: str | None = None) -> Path | None:
    """The file whose sha256 the policy loader records for ``source``, found without
    importing anything: the file itself, the ``.py`` of a ``path.py:attr`` source, or the
    module file of ``pkg.module:attr`` (located on ``sys.path`` by the import system's
    finder, which reads directories and runs no package's ``__init__``)."""
    for candidate in (source, resolved):
        if not candidate:
            continue
        path = Path(candidate)
        if path.is_file():
            return path
        m = _FILE_FORM.match(candidate)
        if m and Path(m.group("file")).is_file():
            return Path(m.group("file"))
    m = _MODULE_FORM.match(source)
    if not m:
        return None
    search: list[str] | None = None
    spec = None
    for part in m.group("module").split("."):
        spec = importlib.machinery.PathFinder.find_spec(part, search)
        if spec is None:
            return None
        search = list(spec.submodule_search_locations or [])
    if spec is None or not spec.origin or not Path(spec.origin).is_file():
        return None
    return Path(spec.origin)


def check_policy_file(root: Path, meta: dict[str, Any]) -> str | None:
    """Refuse (``ReplayUsageError``) a policy file whose sha256 differs from the one
    ``campaign.json`` recorded, before anything loads it: a replay with another policy
    would check nothing about the recorded bugs. Returns a note when there is nothing to
    compare (an old record without a hash, or a file the loader will not find)."""
    policy = meta.get("policy") if isinstance(meta, dict) else None
    if not isinstance(policy, dict) or not isinstance(policy.get("source"), str):
        raise ReplayUsageError(f"{root / CAMPAIGN_FILE}: names no policy (policy.source)")
    recorded = policy.get("sha256")
    resolved = policy.get("resolved") if isinstance(policy.get("resolved"), str) else None
    path = policy_file(policy["source"], resolved)
    if path is None:
        return None  # the loader reports the missing file
    if not isinstance(recorded, str):
        return f"{root / CAMPAIGN_FILE} records no sha256 for the policy; it is not compared"
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    actual = digest.hexdigest()
    if actual != recorded:
        raise ReplayUsageError(
            f"policy {path}: sha256 {actual} differs from the campaign's {recorded} "
            f"({root / CAMPAIGN_FILE}, policy.sha256); replay needs the policy the campaign "
            "ran with, so it was not loaded"
        )
    return None



# -- the bug file as a whole: nothing torn, repeated, reordered or missing -------------------
RECORD_KEYS = frozenset({"id", "oracle", "kind", "pool_index", "pool_size", "seed", "state",
                         "witness", "outcomes", "evidence", "identity", "unique",
                         "duplicate_of", "elapsed_s"})
"""The keys ``Campaign._record_bug`` writes; any other is an edit replay cannot verify."""

def integrity_problems(root: Path, scan: JsonlScan, pool: dict[int, dict[str, Any]],
                       writing: bool = False,
                       tolerance: float = DEFAULT_TOLERANCE) -> list[str]:
    """What is wrong with ``bugs.jsonl`` as a whole (each a failed integrity check): a
    torn or unreadable line, a repeated id, ids out of sequence (``B000000``, ``B000001``,
    ... in file order), and per pool state a number of bug records other than the pool
    record's ``judgement.bugs`` (where recorded), or a total other than summary.json's;
    and ``unique``/``duplicate_of`` other than the duplicate filter gives (`dedup_problems`).
    ``writing``: a campaign is being written now, so a torn last line is routine and
    only the states before the last one a bug record names are counted."""
    path = root / BUGS_FILE
    problems: list[str] = []
    if scan.damaged_line is not None and not (scan.torn_tail and writing):
        problems.append(f"{path}: line {scan.damaged_line} {scan.reason}"
                        + (f" ({scan.lines_after} lines after it not read)"
                           if scan.lines_after else ""))
    seen: dict[str, int] = {}
    out_of_sequence: list[str] = []
    for position, record in enumerate(scan.records):
        rid = record.get("id")
        key = str(rid)
        if key in seen:
            problems.append(f"{path}: id {rid!r} is repeated (records {seen[key]} and "
                            f"{position})")
        else:
            seen[key] = position
        if rid != f"B{position:06d}":
            out_of_sequence.append(f"record {position} has id {rid!r}")
    if out_of_sequence:
        more = len(out_of_sequence) - 3
        problems.append(f"{path}: ids out of sequence ({'; '.join(out_of_sequence[:3])}"
                        + (f"; {more} more" if more > 0 else "") + ")")
    found: dict[int, int] = {}
    for record in scan.records:
        index = record.get("pool_index")
        if isinstance(index, int) and not isinstance(index, bool):
            found[index] = found.get(index, 0) + 1
    # Beside a writer, the pool was read after bugs.jsonl: states judged in between have
    # bug records this scan did not see. Bugs come before their state's pool record, so
    # the states before the last one a scanned bug names were complete at the scan.
    checked = (max(found, default=-1) if writing else None)
    wrong: list[str] = []
    for index in sorted(pool):
        if checked is not None and index >= checked:
            break
        judged = pool[index].get("judgement")
        expected = judged.get("bugs") if isinstance(judged, dict) else None
        if isinstance(expected, int) and not isinstance(expected, bool) \
                and found.get(index, 0) != expected:
            wrong.append(f"pool state {index}: {found.get(index, 0)} bug records, its pool "
                         f"record counts {expected}")
    if wrong:
        more = len(wrong) - 3
        problems.append(f"{path}: bug records missing or extra ({'; '.join(wrong[:3])}"
                        + (f"; {more} more states" if more > 0 else "") + ")")
    problems.extend(dedup_problems(path, scan.records, tolerance))
    strange = [f"{r.get('id', f'record {n}')}: {', '.join(sorted(map(str, set(r) - RECORD_KEYS)))}"
               for n, r in enumerate(scan.records) if set(r) - RECORD_KEYS]
    if strange:
        more = len(strange) - 3
        problems.append(f"{path}: keys no bug record has, so not verified "
                        f"({'; '.join(strange[:3])}" + (f"; {more} more" if more > 0 else "")
                        + ")")
    summary_path = root / SUMMARY_FILE
    if not writing and summary_path.exists():
        try:
            summary = read_json_file(summary_path, "summary file")
        except StoreError as err:
            raise ReplayUsageError(str(err)) from None
        table = summary.get("oracles") if isinstance(summary, dict) else None
        if isinstance(table, dict):
            counted = [v.get("bugs") for v in table.values() if isinstance(v, dict)]
            if all(isinstance(n, int) and not isinstance(n, bool) for n in counted):
                total = sum(counted)
                if total != len(scan.records):
                    problems.append(f"{summary_path}: counts {total} bugs, {BUGS_FILE} "
                                    f"holds {len(scan.records)} records")
    return problems


def dedup_problems(path: Path, records: list[dict[str, Any]], tolerance: float) -> list[str]:
    """Records whose ``unique`` / ``duplicate_of`` differ from what the campaign's
    duplicate filter (`pifuzz_dsl.engine.dedup`, run over the records in file order,
    on identities computed from each record's oracle, seed and state) gives: the
    report's unique-bug counts are made of these fields."""
    dedup = DuplicateFilter(tolerance)
    wrong: list[str] = []
    for position, record in enumerate(records):
        rid = record.get("id", f"record {position}")
        seed = record.get("seed")
        try:
            _, earlier = dedup.check(str(rid), str(record.get("oracle")),
                                     seed if isinstance(seed, int) else None,
                                     record.get("state"))
        except (TypeError, ValueError, RecursionError):
            wrong.append(f"{rid}: its state cannot be deduplicated")
            continue
        unique, duplicate_of = record.get("unique"), record.get("duplicate_of")
        if unique is not (earlier is None) or duplicate_of != earlier:
            wrong.append(f"{rid}: unique {unique!r}, duplicate_of {duplicate_of!r}; the "
                         f"records give unique {earlier is None}, duplicate_of {earlier!r}")
    if not wrong:
        return []
    more = len(wrong) - 3
    return [f"{path}: duplicate marks not what the duplicate filter gives "
            f"({'; '.join(wrong[:3])}" + (f"; {more} more" if more > 0 else "") + ")"]
