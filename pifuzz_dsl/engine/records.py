"""The formats of a campaign folder's records, and the one way every command reads them.

A campaign folder is a file anyone can edit, so every file in it is a boundary: the
models here say what each record holds, and ``read_campaign_meta`` / ``load_folder`` are
the only parsers of ``campaign.json`` and ``summary.json`` (``fuzz --resume``,
``report``, ``replay``, ``regress``, ``crosscheck --pool`` all call them). A bad value is a
``RecordError`` (``store.CampaignFileError``): one line naming the file, the line of a
JSONL file and the field, never a traceback.

Versions (``record_version`` in ``campaign.json`` and ``summary.json``):

* **1** — folders written before the records were versioned: no ``record_version``
  field (its absence means 1). Every bug record found was written, duplicates included.
* **2** — ``campaign.json`` and ``summary.json`` carry ``record_version: 2``; the line
  formats (``pool.jsonl``, ``bugs.jsonl``, ``errors.jsonl``) are version 1's with optional
  fields added, so one reader reads both, and a version 1 folder resumed by this pifuzz
  (which keeps its ``campaign.json`` at version 1) stays readable as a whole. A version 2
  campaign leaves duplicate MMSeedBugExt records out unless ``options.record_duplicates``
  (``fuzz --record-duplicates``): a candidate that realises a state an earlier candidate
  of the same pool state realised is counted in its pool record
  (``judgement.duplicates_skipped``) and the summary (``oracles.*.duplicates_skipped``)
  instead; ``bugs`` counts the records written. A duplicate that is not an exact repeat
  (equal within the dedup tolerance only) is still written and marked ``duplicate_of``.

A version newer than this pifuzz knows is refused with a message (its fields may mean
something this reader cannot check). The JSONL records are kept as plain dicts where
they are read in bulk (a pool of 100,000 states); ``parse_pool_record`` and
``parse_bug_record`` type one record where its fields are used.

Writers validate what they write against the same models (``Campaign`` checks every pool
and bug record before the store appends it) and write the dict they built, byte for byte,
so a record's JSON never depends on the model's coercions.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationError

from pifuzz_dsl.engine.store import (
    BUGS_FILE,
    CAMPAIGN_FILE,
    ERRORS_FILE,
    POOL_FILE,
    SUMMARY_FILE,
    CampaignFileError,
    StoreError,
    read_json_file,
    read_jsonl,
)

RECORD_VERSION = 2
"""The version this pifuzz writes (see the module's notes)."""
OLDEST_VERSION = 1

RecordError = CampaignFileError
"""The one error type of a bad campaign record (``path``, ``line``, ``field``)."""

__all__ = [
    "OLDEST_VERSION",
    "RECORD_VERSION",
    "BugRecord",
    "CampaignFolder",
    "CampaignMeta",
    "ErrorRecord",
    "PerfectEvidence",
    "PerfectSeedEvidence",
    "PhiEvidence",
    "PoolRecord",
    "RecordError",
    "RuleEvidence",
    "RunEvidence",
    "SeedAndPhiEvidence",
    "SoundEvidence",
    "StoreError",
    "Summary",
    "WitnessRecord",
    "WitnessRunEvidence",
    "field_error",
    "load_folder",
    "parse_bug_record",
    "parse_campaign_meta",
    "parse_pool_record",
    "parse_summary",
    "read_campaign_meta",
]


class _Record(BaseModel):
    """Strict (no string for a number, no ``true`` for an int) and open: a newer writer's
    extra fields are kept, not refused."""

    model_config = ConfigDict(extra="allow", strict=True)


class _File(_Record):
    """A whole JSON file's record: it keeps the value it was parsed from, so that a
    reader that rewrites the file (``fuzz --resume``) writes back what it read."""

    _raw: dict[str, Any] | None = PrivateAttr(default=None)

    def as_dict(self) -> dict[str, Any]:
        """The record as it was read (a copy), or as built."""
        if self._raw is not None:
            return json_copy(self._raw)
        return self.model_dump(mode="json", exclude_unset=True)


_Alpha = Annotated[float, Field(gt=0, lt=1, allow_inf_nan=False)]
_NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
_Positive = Annotated[int, Field(gt=0)]
_Count = Annotated[int, Field(ge=0)]
_Version = Annotated[int, Field(ge=OLDEST_VERSION, le=RECORD_VERSION)]


# -- campaign.json ----------------------------------------------------------------------------
class CampaignOptions(_Record):
    alpha: _Alpha | None = None
    dedup_tolerance: _NonNegative | None = None
    pool_size: _Positive | None = None
    time_limit: _NonNegative | None = None
    total_time_limit: _NonNegative | None = None
    max_trials: _Count | None = None
    chunk: _Positive | None = None
    batched: bool = True
    record_duplicates: bool = True
    """Every duplicate bug record is written (version 1, which has no such field, always
    did); false: repeated MMSeedBugExt hits are counted, not written."""
    diversity: Literal["adaptive", "fixed"] = "fixed"
    """The fuzzer's diversity rule (``engine.diversity``); absent in folders recorded
    before the adaptive rule, whose pools were grown at a fixed DIV_THRESH."""
    allowed_adapter_modules: list[str] = []
    allowed_policy_modules: list[str] = []


class CampaignPolicy(_Record):
    source: str
    sha256: str | None = None
    resolved: str | None = None


class CampaignSpec(_Record):
    ir_hash: str | None = None
    source: str | None = None
    sha256: str | None = None
    adapter: str | None = None
    domain: str | None = None
    adapter_kwargs: dict[str, Any] | None = None


class CampaignMeta(_File):
    """``campaign.json``: enough to reproduce, resume and replay the campaign."""

    record_version: _Version = OLDEST_VERSION
    master_seed: _Count
    oracles: list[str]
    options: CampaignOptions = CampaignOptions()
    policy: CampaignPolicy
    spec: CampaignSpec
    settings: dict[str, Any] | None = None
    trust: dict[str, Any] | None = None
    versions: dict[str, Any] | None = None
    pifuzz_version: str | None = None


# -- pool.jsonl -------------------------------------------------------------------------------
class Judgement(_Record):
    rollouts: _Count = 0
    steps: _Count = 0
    rejections: dict[str, int] = {}
    errors: _Count = 0
    bugs: _Count
    """Bug records written for this state (what ``reopen`` checks a cut file against)."""
    duplicates_skipped: dict[str, int] = {}
    """Per oracle, repeated hits counted but not written (version 2, absent when none)."""


class PoolRecord(_Record):
    """One pool state, written after its bug records: it marks the state as judged."""

    index: _Count
    trial: _Count
    seed: int
    state: Any
    vector: list[float]
    verdicts: dict[str, bool]
    origin: str
    walk: str
    walk_actions: list[Any]
    counts_before: dict[str, int] = {}
    judgement: Judgement | None = None
    """Absent in the oldest records (before bug counts per state were kept)."""
    oracle_seconds: dict[str, float] | None = None
    elapsed_s: float | None = None


# -- bugs.jsonl -------------------------------------------------------------------------------
class ChainStep(_Record):
    """One operation of a composed witness (``compose`` > 1), as it was applied."""

    operation: str
    params: dict[str, Any]
    picked: dict[str, Any]


class WitnessRecord(_Record):
    """How the witness (or MMSeedBugExt's bug state) was made from the pool state.
    ``operation``, ``params``, ``picked`` are the (first) operation applied; ``chain``,
    present only when several were, lists every one in order. Records without it (all
    records before ``compose``) describe a single operation, as they always did."""

    role: Literal["unrelaxed", "relaxed-from"]
    operation: str
    direction: Literal["unrelax", "relax"]
    params: dict[str, Any]
    picked: dict[str, Any]
    state: Any
    chain: list[ChainStep] | None = None

    def steps(self) -> list[ChainStep]:
        """The operations applied, in order (one or more)."""
        if self.chain:
            return list(self.chain)
        return [ChainStep(operation=self.operation, params=self.params, picked=self.picked)]


class BugRecord(_Record):
    """One reported bug: what replay re-checks. ``evidence`` is typed by the oracle's
    own model (``Oracle.evidence_model``), since its fields depend on the oracle."""

    id: str = "?"
    oracle: str
    kind: str | None = None
    pool_index: int | None = None
    pool_size: int | None = None
    seed: int | None = None
    state: Any
    witness: WitnessRecord | None = None
    outcomes: dict[str, Any] | None = None
    evidence: dict[str, Any] = {}
    identity: str | None = None
    unique: bool = True
    duplicate_of: str | None = None
    elapsed_s: float | None = None


# -- the evidence of each oracle (``Oracle.evidence_model`` names its own) ---------------------
class RunEvidence(_Record):
    outcome: str
    actions: list[Any]
    steps: int | None = None


class WitnessRunEvidence(RunEvidence):
    witness_outcome: str
    witness_actions: list[Any]
    candidate_index: int | None = None


class RuleEvidence(WitnessRunEvidence):
    first_action: Any
    witness_first_action: Any
    action_tolerance: _NonNegative = 0.0
    """The spec's ``action_tolerance`` the actions were compared with (absent: 0, exact)."""


class PhiEvidence(_Record):
    phi_seeds: list[int]
    failures: int
    witness_failures: int
    p_phi: float
    witness_p_phi: float
    candidate_index: int | None = None


class SeedAndPhiEvidence(WitnessRunEvidence, PhiEvidence):
    pass


class SoundEvidence(_Record):
    alpha: float
    p_value: float
    b: int
    c: int
    n_discordant: int
    n: int
    selection_seeds: list[int]
    selection_failures: int
    selection_witness_failures: int
    selection_block: list[int]
    confirm_seeds: list[int]
    confirm_seeds_derivation: dict[str, Any] | None = None
    failures: int
    witness_failures: int
    p_phi: float
    witness_p_phi: float
    candidate_index: int | None = None


class PerfectSeedEvidence(RunEvidence):
    solvable: bool = True
    winning_actions: list[Any] | None = None
    """Recorded since the winning sequence is kept (adapters with ``BoundedSearch``)."""


class PerfectEvidence(_Record):
    phi_seeds: list[int]
    failures: int
    unsolvable_seeds: int
    p_phi: float
    p_star_per_seed: float
    p_star_exact: float | None = None


# -- errors.jsonl -----------------------------------------------------------------------------
class ErrorRecord(_Record):
    pool_index: int | None
    trial: int | None = None
    oracle: str | None = None
    phase: str
    kind: str
    error: str
    elapsed_s: float | None = None


# -- summary.json ---------------------------------------------------------------------------
class OracleSummary(_Record):
    bugs: _Count = 0
    unique_bugs: _Count = 0
    flagged_states: _Count = 0
    seconds: float | None = None
    seconds_per_state: float | None = None
    duplicates_skipped: _Count = 0
    """Repeated hits counted but not written (not in ``bugs``); version 2."""


class Summary(_File):
    """``summary.json``, written when a session ends. Only ``oracles`` is required:
    reports read any subset of the rest."""

    record_version: _Version = OLDEST_VERSION
    oracles: dict[str, OracleSummary]
    pool_size: _Count | None = None
    elapsed_s: float | None = None
    stopped_by: str | None = None
    trials: _Count | None = None
    fuzzer: dict[str, int | float] | None = None
    """Trial counts; since the adaptive diversity rule also ``threshold`` (the DIV_THRESH
    in force at the end) and ``threshold_shrinks``."""
    rollouts: _Count | None = None
    rollout_steps: _Count | None = None
    rollouts_per_s: float | None = None
    rejections: dict[str, int] | None = None
    environment_errors: dict[str, Any] | None = None
    resumed_from_pool_size: int | None = None


# -- parsing: one error type ----------------------------------------------------------------
def field_error(err: ValidationError) -> tuple[str, str]:
    """``(field, message)`` of ``err``'s first error: ``("options.alpha", "Input should
    be less than 1 (got 5.0)")``."""
    first = err.errors()[0]
    where = ".".join(str(part) for part in first["loc"]) or "(the record)"
    got = repr(first.get("input"))
    got = got if len(got) <= 60 else got[:57] + "..."
    return where, f"{first['msg']} (got {got})"


M = TypeVar("M", bound=BaseModel)


def _parse(model: type[M], value: Any, path: Path, what: str, line: int | None = None) -> M:
    where = f"{path}:{line}" if line is not None else str(path)
    if not isinstance(value, dict):
        raise RecordError(f"{where}: not {what} (not a JSON object)", path=path, line=line)
    if model in (CampaignMeta, Summary):
        version = value.get("record_version", OLDEST_VERSION)
        if isinstance(version, int) and not isinstance(version, bool) \
                and version > RECORD_VERSION:
            raise RecordError(
                f"{where}: record_version {version} is newer than this pifuzz reads "
                f"(up to {RECORD_VERSION}); upgrade pifuzz to read this campaign",
                path=path, line=line, field="record_version")
    try:
        parsed = model.model_validate(value)
    except ValidationError as err:
        name, message = field_error(err)
        raise RecordError(f"{where}: {name}: {message}", path=path, line=line,
                          field=name) from None
    if isinstance(parsed, _File):
        parsed._raw = value
    return parsed


def json_copy(value: Any) -> Any:
    """A deep copy of a JSON value (dicts and lists copied, scalars shared)."""
    if isinstance(value, dict):
        return {k: json_copy(v) for k, v in value.items()}
    if isinstance(value, list):
        return [json_copy(v) for v in value]
    return value


def parse_campaign_meta(value: Any, path: Path) -> CampaignMeta:
    """``campaign.json``'s value (read from ``path``) as a ``CampaignMeta``."""
    return _parse(CampaignMeta, value, path, "a campaign record")


def parse_summary(value: Any, path: Path) -> Summary:
    return _parse(Summary, value, path, "a campaign summary")


def parse_pool_record(value: Any, path: Path, line: int | None = None) -> PoolRecord:
    return _parse(PoolRecord, value, path, "a pool record", line)


def parse_bug_record(value: Any, path: Path, line: int | None = None) -> BugRecord:
    return _parse(BugRecord, value, path, "a bug record", line)


def parse_error_record(value: Any, path: Path, line: int | None = None) -> ErrorRecord:
    return _parse(ErrorRecord, value, path, "an error record", line)


# -- the loader -------------------------------------------------------------------------------
def read_campaign_meta(root: Path) -> CampaignMeta:
    """``root``'s ``campaign.json``: a regular file under a size limit, checked field by
    field. No folder or no file is a ``StoreError`` saying so."""
    root = Path(root)
    path = root / CAMPAIGN_FILE
    if not os.path.lexists(path):
        if not root.is_dir():
            raise StoreError(f"{root}: no such campaign folder")
        raise StoreError(f"{root} holds no campaign (no {CAMPAIGN_FILE})")
    return parse_campaign_meta(read_json_file(path), path)


def read_summary(root: Path) -> Summary | None:
    """``root``'s ``summary.json`` (None: the campaign has not finished a session)."""
    path = Path(root) / SUMMARY_FILE
    if not os.path.lexists(path):
        return None
    return parse_summary(read_json_file(path, "summary file"), path)


@dataclass
class CampaignFolder:
    """A campaign folder as read: ``meta`` and ``summary`` typed, the JSONL records as
    the plain dicts they were written as (complete lines only; a torn last line is
    dropped, as the store's notes say)."""

    root: Path
    meta: CampaignMeta
    pool: list[dict[str, Any]]
    bugs: list[dict[str, Any]]
    errors: list[dict[str, Any]]
    summary: Summary | None

    @property
    def record_version(self) -> int:
        return self.meta.record_version


def load_folder(root: Path, *, errors: bool = True) -> CampaignFolder:
    """Read a whole campaign folder through the regular-file, size-limited readers
    (``errors=False`` leaves ``errors.jsonl`` unread)."""
    root = Path(root)
    meta = read_campaign_meta(root)
    summary = read_summary(root)
    return CampaignFolder(
        root=root,
        meta=meta,
        pool=read_jsonl(root / POOL_FILE),
        bugs=read_jsonl(root / BUGS_FILE),
        errors=read_jsonl(root / ERRORS_FILE) if errors else [],
        summary=summary,
    )
