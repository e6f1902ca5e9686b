"""Replaying one bug record of a campaign: pick it, re-check it, say which runs to draw.

``pifuzz replay`` is a thin layer over this module. The re-check itself is the engine's
``verify_bug``; what this module adds is choosing the record (by line or by id, with a
usage error that says what exists), running it under the campaign's own settings (the
horizon and how a truncation counts, from the campaign's IR copy) and naming the state
and seed of each run ``verify_bug`` returned, so the picture can re-enact them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pifuzz_dsl.engine.adapter import Run
from pifuzz_dsl.engine.loading import OpenedCampaign
from pifuzz_dsl.engine.replay import ReplayResult, verify_bug
from pifuzz_dsl.engine.rollout import Rollouts, run_failed
from pifuzz_dsl.engine.store import BUGS_FILE, StoreError, read_jsonl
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


def replay_bug(
    opened: OpenedCampaign, record: dict[str, Any], line: int = 0, *, for_picture: bool = False
) -> BugReplay:
    """Re-run the bug under the campaign's settings (``for_picture``: also look for the
    runs that show it best, which costs extra rollouts); raises ``ReplayUsageError`` when the
    record is malformed for this campaign's adapter (not a verdict: it cannot be run)."""
    settings = opened.compiled.settings
    adapter = opened.adapter
    if getattr(settings, "max_steps", None):
        adapter.max_steps = int(settings.max_steps)
    options = opened.meta.get("options") if isinstance(opened.meta, dict) else None
    batched = bool((options or {}).get("batched", True))
    rollouts = Rollouts(adapter, opened.policy.act, batched=batched)
    try:
        result = verify_bug(record, adapter, rollouts, settings.truncation)
        contrast = (
            _contrasting_seed(record, opened, rollouts, settings.truncation)
            if for_picture
            else None
        )
        rows = _rows(record, opened, result, contrast)
    except (KeyError, TypeError, ValueError, IndexError) as err:
        raise ReplayUsageError(
            f"record {line} ({record.get('id', '?')}) cannot be replayed on this campaign's "
            f"adapter: {type(err).__name__}: {err}"
        ) from None
    return BugReplay(line, record, result, rows)
